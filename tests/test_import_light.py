"""``import prioctl`` and loading a preset need numpy only.

No MuJoCo, Pinocchio, click or scikit-learn."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("mujoco", "pinocchio", "click", "sklearn", "scipy", "numba")
"""What loading and running a law or demonstrations must not import."""


def heavy_modules(code: str, *args: str, heavy: tuple[str, ...] = HEAVY) -> str:
    """The modules of ``heavy`` that ``code`` imported, run in a fresh Python with ``args``
    as ``sys.argv[1:]``: their names, comma-separated (empty when none)."""
    script = f"{code}\nimport sys\nprint(','.join(m for m in {heavy!r} if m in sys.modules))"
    res = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, check=True
    )
    return res.stdout.strip()


def test_import_prioctl_does_not_import_heavy_modules() -> None:
    code = "import prioctl; prioctl.load_preset('bouncing')"
    heavy = (*HEAVY, "tqdm", "imageio", "PIL", "matplotlib")
    assert heavy_modules(code, heavy=heavy) == ""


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
        "d['hit'].x['move'].sum()"
    )
    assert heavy_modules(code, str(out)) == ""
