"""Crash-safe writes: a file appears under its final name complete, or not at all.

Writers build the file under a temporary name in the same directory, flush and fsync it,
then ``os.replace`` it onto the final name (atomic on POSIX).  A process killed part-way
(SIGKILL included) leaves the final name as it was: either absent or the previous file;
interrupted (an exception, Ctrl-C, the CLI's SIGTERM), it removes its temporary file too.
A reader of the final name sees the previous file or the new one, never a part of one.

Two writers of one path: the rename is checked against the file the writer started from.
When their writes overlap, the first to finish wins whole and the other fails with
:class:`ConcurrentWriteError` (one line; its temporary file removed, the winner's file
kept); when they do not, each is an ordinary write (the later replaces the earlier, as
``--force`` asks).  The check and the rename are one step among prioctl's writers (a lock
on the folder, where the file system has ``flock``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from prioctl.errors import PrioctlError


class OutputPathError(PrioctlError):
    """The output path cannot be written (a directory, no permission, missing parent)."""


class ConcurrentWriteError(OutputPathError):
    """Another process wrote the output path while this one was writing it (theirs won)."""


def check_writable(path: Path) -> None:
    """Fail early, before any work, when ``path`` cannot be created or replaced."""
    if path.is_dir():
        raise OutputPathError(
            f"Output {path} is a directory; give a file name such as {path / 'out.h5'}"
        )
    parent = path.parent if str(path.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise OutputPathError(f"Cannot write {path}: {parent} is not a folder")
    if not parent.is_dir():
        raise OutputPathError(f"Cannot write {path}: folder {parent} does not exist")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputPathError(f"Cannot write {path}: the file is read-only")
    # os.access is no proof (root, read-only mounts): try creating a file there
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=parent)
    except OSError as exc:
        raise OutputPathError(
            f"Cannot write {path}: folder {parent} is not writable ({exc.strerror})"
        ) from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, copy_from: Path | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path``.

    Args:
        path: the final file name.
        copy_from: start the temporary file as a byte copy of this file (for appending).

    On an exception the temporary file is removed and ``path`` is untouched.  When
    another process replaced or created ``path`` since this block began, nothing is
    renamed: :class:`ConcurrentWriteError` (see the module's docstring).
    """
    final = Path(path)
    check_writable(final)
    before = _identity(final)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{final.name}.", suffix=".partial", dir=final.parent or "."
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        if copy_from is not None:
            shutil.copyfile(copy_from, tmp)
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        with _folder_lock(final.parent):
            if _identity(final) != before:
                raise ConcurrentWriteError(
                    f"Not written: {final} was written by another process while this one "
                    "was writing it; that file is kept"
                )
            if final.exists():
                shutil.copymode(final, tmp)
            else:
                os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, final)
            _fsync_dir(final.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _identity(path: Path) -> tuple[int, int, int, int] | None:
    """What tells one file under ``path`` from another (None: no file)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``folder`` for the block (none where there is no flock)."""
    try:
        import fcntl

        fd = os.open(folder if str(folder) else ".", os.O_RDONLY)
    except (ImportError, OSError):
        yield
        return
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder or ".", os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def check_output_dir(path: Path) -> None:
    """Fail early, before any work, when the folder ``path`` cannot be created or written
    into (nothing is created here)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"Output {path} is a file, not a folder; give a folder name")
    probe_dir = path
    while not probe_dir.exists():  # the nearest ancestor that exists
        if probe_dir.parent == probe_dir:
            break
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir():
        raise OutputPathError(f"Cannot create {path}: {probe_dir} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".prioctl.", suffix=".probe", dir=probe_dir)
    except OSError as exc:
        raise OutputPathError(
            f"Cannot write into {path}: folder {probe_dir} is not writable ({exc.strerror})"
        ) from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def staged_folder(final: Path) -> Iterator[Path]:
    """Build a folder's outputs in a hidden temporary folder, then move them into ``final``.

    Yields the temporary folder (beside ``final``, in its nearest existing ancestor).  When
    the block finishes, every member is moved into ``final`` (created then): files
    atomically, sub-folders as a whole, replacing what was there under the same names.  When
    it raises, the temporary folder is removed and ``final`` is left as it was (not even
    created)."""
    final = Path(final)
    anchor = final.parent if str(final.parent) else Path(".")
    while not anchor.exists() and anchor.parent != anchor:
        anchor = anchor.parent
    work = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".partial", dir=anchor))
    try:
        yield work
        final.mkdir(parents=True, exist_ok=True)
        for f in sorted(work.iterdir()):
            target = final / f.name
            if f.is_dir() and target.exists():
                shutil.rmtree(target)
            os.replace(f, target)
    finally:
        shutil.rmtree(work, ignore_errors=True)
