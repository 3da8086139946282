"""Opening HDF5 files read-only with one-line errors (shared by every reader)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prioctl.errors import PrioctlError


def open_readonly(path: Path, error: type[PrioctlError]) -> Any:
    """``h5py.File(path, "r")``, or ``error`` naming the file and what is wrong with it."""
    import h5py

    if not path.exists():
        raise error(f"{path} does not exist")
    if path.is_dir():
        raise error(f"{path} is a directory, not an HDF5 file")
    try:
        is_h5 = h5py.is_hdf5(path)
    except OSError as exc:
        raise error(f"Cannot read {path}: {exc}") from None
    if not is_h5:
        raise error(f"{path} is not an HDF5 file")
    try:
        return h5py.File(path, "r")
    except Exception as exc:  # truncated or corrupted: h5py raises OSError and others
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise error(f"Cannot open {path} (truncated or corrupted?): {msg}") from None
