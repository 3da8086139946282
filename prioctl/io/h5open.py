"""Opening HDF5 files read-only with one-line errors (shared by every reader)."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from prioctl.errors import PrioctlError


def not_a_regular_file(path: Path) -> str | None:
    """Why ``path`` cannot be read as a file (a FIFO, a device, a socket, a folder), or
    None for a regular file (or one that does not exist: the open says so).  A FIFO is
    never opened: with nobody writing to it, the open would block for ever."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return f"{path} is a directory, not an HDF5 file"
    kind = (
        "a FIFO (named pipe)"
        if stat.S_ISFIFO(mode)
        else "a socket"
        if stat.S_ISSOCK(mode)
        else "a device"
        if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
        else "not a regular file"
    )
    return f"{path} is {kind}, not an HDF5 file; give a file"


def read_regular_file(path: Path, error: type[PrioctlError]) -> bytes:
    """The bytes of the file ``path``, or ``error`` in one line: a FIFO, a device or a
    folder is refused before it is opened (:func:`not_a_regular_file`: a FIFO would block,
    a device never end), an OS error names the file."""
    problem = not_a_regular_file(path)
    if problem is not None:
        raise error(problem)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise error(f"Cannot read {path}: {exc.strerror or exc}") from None


def open_readonly(path: Path, error: type[PrioctlError]) -> Any:
    """``h5py.File(path, "r")``, or ``error`` naming the file and what is wrong with it.

    The open file is checked from its metadata before it is returned
    (:func:`prioctl.io.contained.reach_problems`): a file with an object stored in, mapped
    from or linked to another file, or stored through a filter prioctl does not load, is
    closed again and refused in one line naming the HDF5 path."""
    import h5py

    if not path.exists():
        raise error(f"{path} does not exist")
    problem = not_a_regular_file(path)
    if problem is not None:
        raise error(problem)
    if not os.access(path, os.R_OK):
        raise error(f"{path}: permission denied (the file is not readable by this user)")
    try:
        is_h5 = h5py.is_hdf5(path)
    except OSError as exc:
        raise error(f"Cannot read {path}: {exc}") from None
    if not is_h5:
        raise error(f"{path} is not an HDF5 file")
    try:
        f = h5py.File(path, "r")
    except Exception as exc:  # truncated or corrupted: h5py raises OSError and others
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise error(f"Cannot open {path} (truncated or corrupted?): {msg}") from None
    refuse_reach(f, path, error)
    return f


def refuse_reach(f: Any, where: object, error: type[PrioctlError]) -> None:
    """Close ``f`` and raise ``error`` when an object of it reaches outside the file
    (:func:`prioctl.io.contained.reach_problems`); the first problem is the message."""
    from prioctl.io.contained import reach_problems

    problems = reach_problems(f)
    if problems:
        f.close()
        first = problems[0]
        if first.message.startswith("cannot read"):
            raise error(f"{where}:{first.path}: {first.message}")
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise error(
            f"{where}:{first.path}: {first.message}{more}; refused before anything was read"
        )
