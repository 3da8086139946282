"""``import prioctl`` and loading a preset need numpy only.

No MuJoCo, Pinocchio, click or scikit-learn."""

from __future__ import annotations

import subprocess
import sys


def test_import_prioctl_does_not_import_heavy_modules() -> None:
    code = (
        "import sys, prioctl; prioctl.load_preset('bouncing'); "
        "heavy = [m for m in ('mujoco', 'pinocchio', 'click', 'sklearn', 'scipy', 'tqdm', "
        "'numba', 'imageio', 'PIL', 'matplotlib') if m in sys.modules]; print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_lazy_entry_points_resolve_to_the_library_functions() -> None:
    import prioctl
    from prioctl.io.demos import load_demos
    from prioctl.recorder import record

    assert prioctl.record is record
    assert prioctl.load_demos is load_demos


def test_loading_demos_needs_only_numpy_and_h5py(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from prioctl.recorder import record

    out = tmp_path / "d.h5"
    record(out, seconds=0.02, primitives=["hit"], progress=False)
    code = (
        "import sys, prioctl; d = prioctl.load_demos(sys.argv[1]); d['hit'].q.sum(); "
        "d['hit'].x['move'].sum(); "
        "heavy = [m for m in ('mujoco', 'pinocchio', 'click', 'sklearn', 'scipy', 'numba') "
        "if m in sys.modules]; print(','.join(heavy))"
    )
    res = subprocess.run(
        [sys.executable, "-c", code, str(out)], capture_output=True, text=True, check=True
    )
    assert res.stdout.strip() == ""
