"""``import prioctl`` and loading a preset need numpy only.

No MuJoCo, Pinocchio, click or scikit-learn."""

from __future__ import annotations

import subprocess
import sys


def test_import_prioctl_does_not_import_heavy_modules() -> None:
    code = (
        "import sys, prioctl; prioctl.load_preset('bouncing'); "
        "heavy = [m for m in ('mujoco', 'pinocchio', 'click', 'sklearn', 'scipy', 'tqdm', 'numba') "
        "if m in sys.modules]; print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
