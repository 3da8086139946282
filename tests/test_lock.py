"""The environment is the lock's: every distribution ``requirements/lock.txt`` pins is
installed at exactly that version (the README's commands install from the lock, so in CI
this holds unless the lock or the commands drifted).

An environment installed on purpose without the lock (the README's "unlocked" command)
sets ``PRIOCTL_UNLOCKED=1``; the comparison is then reported and skipped.
"""

from __future__ import annotations

import os
import re
from importlib import metadata
from pathlib import Path

import pytest

LOCK = Path(__file__).resolve().parents[1] / "requirements" / "lock.txt"
PIN = re.compile(r"^(?P<name>[A-Za-z0-9][A-Za-z0-9._-]*)(\[[^\]]*\])?==(?P<version>[^\s;\\]+)")


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: Path = LOCK) -> dict[str, str]:
    """{canonical name: version} of the lock's ``name==version`` lines."""
    pins: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        m = PIN.match(line)
        if m:
            pins[_canonical(m["name"])] = m["version"]
    return pins


def installed() -> dict[str, str]:
    """{canonical name: version} of the distributions installed in this interpreter."""
    out: dict[str, str] = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name:
            out.setdefault(_canonical(name), dist.version)
    return out


def lock_mismatches(pins: dict[str, str], have: dict[str, str]) -> list[str]:
    """One line per pinned distribution that is missing or at another version."""
    out = []
    for name, want in sorted(pins.items()):
        got = have.get(name)
        if got is None:
            out.append(f"{name}: locked {want}, not installed")
        elif got != want:
            out.append(f"{name}: locked {want}, installed {got}")
    return out


def test_lock_parses_every_pin() -> None:
    """The parser reads every requirement line of the lock (a line it missed would go
    unchecked): each non-comment, non-hash line is a pin."""
    text = LOCK.read_text(encoding="utf-8").splitlines()
    req_lines = [ln for ln in text if ln and not ln.startswith((" ", "#", "\t"))]
    pins = read_lock()
    assert len(pins) == len(req_lines) > 50
    for name in ("numpy", "mujoco", "pin", "scipy", "numba", "h5py", "scikit-learn"):
        assert name in pins, f"{name} is not in the lock"
    # every pin carries a hash on its continuation lines (pip --require-hashes needs it)
    current, hashed = None, set()
    for ln in text:
        m = PIN.match(ln)
        if m:
            current = _canonical(m["name"])
        elif current and "--hash=sha256:" in ln:
            hashed.add(current)
    assert hashed == set(pins)


def test_mismatch_lines_name_what_differs() -> None:
    pins = {"numpy": "2.4.6", "mujoco": "4.2.0", "h5py": "3.16.0"}
    have = {"numpy": "2.4.6", "mujoco": "4.1.0"}
    assert lock_mismatches(pins, have) == [
        "h5py: locked 3.16.0, not installed",
        "mujoco: locked 4.2.0, installed 4.1.0",
    ]
    assert lock_mismatches(pins, {**have, "mujoco": "4.2.0", "h5py": "3.16.0"}) == []


def test_installed_distributions_are_the_locks() -> None:
    """Every pinned distribution is installed at the lock's version."""
    bad = lock_mismatches(read_lock(), installed())
    if bad and os.environ.get("PRIOCTL_UNLOCKED") == "1":
        pytest.skip(f"PRIOCTL_UNLOCKED=1: {len(bad)} differ from the lock, e.g. {bad[0]}")
    assert not bad, (
        f"{len(bad)} installed distributions differ from requirements/lock.txt: "
        + "; ".join(bad[:12])
        + ". Install from the lock (the README's commands) or, for an unlocked "
        "environment on purpose, set PRIOCTL_UNLOCKED=1."
    )
