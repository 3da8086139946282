"""Process pools from scripts: the README's "From Python" block, saved
as a file and run with ``python``, works as written (no ``if __name__ == "__main__":``
guard, though it evaluates and searches with ``jobs=2``)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_python_block() -> str:
    """The ```python block under README.md's "## From Python" heading."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"^## From Python\n(.*?)(?=^## )", text, re.S | re.M)
    assert m, "README.md has no '## From Python' section"
    blocks = re.findall(r"^```python\n(.*?)^```", m.group(1), re.S | re.M)
    assert len(blocks) == 1, "expected one python block under '## From Python'"
    return str(blocks[0])


def test_readme_from_python_block_runs_as_a_script(tmp_path: Path) -> None:
    """The block is an unguarded script whose top-level code evaluates and searches with
    ``jobs=2``: had the workers run it again (spawn's re-import of ``__main__``), it would
    die with BrokenProcessPool and pages of tracebacks; it also runs once (the marker
    printed first appears once)."""
    code = readme_python_block()
    assert "__main__" not in code  # the point: a plain script, no guard
    assert "jobs=2" in code
    # shorter, not other: a short recording and few episodes (the README's take minutes)
    short = {"seconds=30": "seconds=1.5", "episodes=20": "episodes=2"}
    for long, brief in short.items():
        assert long in code, f"the README block no longer has {long}: update this test"
        code = code.replace(long, brief)
    script = tmp_path / "example.py"
    script.write_text("print('script ran', flush=True)\n" + code, encoding="utf-8")
    res = subprocess.run(
        [sys.executable, script.name], cwd=tmp_path, capture_output=True, text=True, timeout=400
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Traceback" not in res.stderr and "BrokenProcessPool" not in res.stderr
    assert res.stdout.count("script ran") == 1
    assert "greedy search" in res.stdout
    assert {p.name for p in tmp_path.iterdir()} == {"example.py", "demos.h5", "law.h5"}
