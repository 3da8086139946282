"""Regenerate ``law1_linear.h5``, a law file of format ``law/1`` (per-level scaling).

Run at commit b60d65a (the last commit that wrote ``law/1``), from the repository root:
``git checkout b60d65a && python tests/data/make_law1.py``.  The file is committed so that
tests hold every later prioctl to reading it (``tests/test_law_formats.py``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import prioctl

here = Path(__file__).parent
with tempfile.TemporaryDirectory() as tmp:
    demos = prioctl.record(Path(tmp) / "demos.h5", seconds=0.6, seed=3, progress=False)
    law = prioctl.fit_law(demos, "hit,move,orient", lam=1.0)
    law.save(here / "law1_linear.h5")
