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

A full disk (``ENOSPC``, or ``EDQUOT``: a quota) is :class:`DiskFullError`, one line naming
the final path and about how much was needed; the temporary is removed and the final path is
left as it was.  HDF5 files are built in memory (:func:`atomic_h5`) and written as plain
bytes, so a full disk meets prioctl's own ``os.write``, never the HDF5 library half-way
through a flush (which printed a traceback from each of h5py's finalizers, then crashed).

From Python without the CLI, SIGTERM (whose default kills at once) unwinds a write while it
runs so that its temporary is removed, and is then delivered again: the process still ends
by SIGTERM, without a ``.partial`` beside the file.  A handler someone installed (the
CLI's, say) is left alone.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from prioctl.errors import PrioctlError

_FULL = (errno.ENOSPC, errno.EDQUOT)
"""The errnos of a full disk: no space left, or the user's quota exhausted."""


class OutputPathError(PrioctlError):
    """The output path cannot be written (a directory, no permission, missing parent)."""


class ConcurrentWriteError(OutputPathError):
    """Another process wrote the output path while this one was writing it (theirs won)."""


class DiskFullError(OutputPathError):
    """No space left on the device (or the quota exhausted) for an output.

    Attributes:
        path: the final path that was not written (a file, or a folder's outputs).
        needed: about how many bytes it needed [B] (None: not known).
        free: the bytes free when checked before starting [B] (None: met while writing).
    """

    def __init__(self, path: Path, needed: int | None, *, free: int | None = None) -> None:
        self.path = Path(path)
        self.needed = needed
        self.free = free
        size = "" if needed is None else f" (needed about {_megabytes(needed)} MB"
        if needed is not None and free is not None:
            size += f", {_megabytes(free)} MB free; nothing was done)"
        elif needed is not None:
            size += ")"
        super().__init__(f"{path}: no space left on device{size}")


def _megabytes(n: int) -> str:
    """``n`` bytes in MB for a message: 0.1 at least, whole MB from 10 on."""
    mb = max(n / 1e6, 0.1)
    return f"{mb:.0f}" if mb >= 10 else f"{mb:.1f}"


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is the OSError of a full disk or an exhausted quota."""
    return isinstance(exc, OSError) and exc.errno in _FULL


def check_free_space(path: Path, needed: int) -> None:
    """Raise :class:`DiskFullError` before any work when the file system that would hold
    ``path`` (a file or a folder, created or not) has less than ``needed`` bytes free."""
    anchor = Path(path)
    while not anchor.exists() and anchor.parent != anchor:
        anchor = anchor.parent
    try:
        free = shutil.disk_usage(anchor).free
    except OSError:  # cannot tell: the write itself will say
        return
    if free < needed:
        raise DiskFullError(Path(path), needed, free=free)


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
        if is_disk_full(exc):  # no inode left
            raise DiskFullError(path, None) from None
        raise OutputPathError(
            f"Cannot write {path}: folder {parent} is not writable ({exc.strerror})"
        ) from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def atomic_path(
    path: str | os.PathLike[str], *, copy_from: Path | None = None, size: int | None = None
) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path``.

    Args:
        path: the final file name.
        copy_from: start the temporary file as a byte copy of this file (for appending).
        size: about how many bytes the file will have [B] (for :class:`DiskFullError`'s
            message; default: what was written when the disk filled).

    On an exception the temporary file is removed and ``path`` is untouched.  When
    another process replaced or created ``path`` since this block began, nothing is
    renamed: :class:`ConcurrentWriteError` (see the module's docstring).  A full disk is
    :class:`DiskFullError`.
    """
    final = Path(path)
    check_writable(final)
    with _replacing(final, _identity(final), copy_from=copy_from, size=size) as tmp:
        yield tmp


@contextlib.contextmanager
def _replacing(
    final: Path,
    before: tuple[int, int, int, int] | None,
    *,
    copy_from: Path | None = None,
    size: int | None = None,
) -> Iterator[Path]:
    """:func:`atomic_path`'s work, the rename checked against ``before`` (the identity of
    the file under ``final`` when the writer started)."""
    with _sigterm_unwinds():
        try:
            fd, tmp_name = tempfile.mkstemp(
                prefix=f".{final.name}.", suffix=".partial", dir=final.parent or "."
            )
        except OSError as exc:
            if is_disk_full(exc):
                raise DiskFullError(final, size) from None
            raise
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
        except BaseException as exc:
            written = _size(tmp)
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            if is_disk_full(exc):
                raise DiskFullError(final, size if size is not None else written) from None
            raise


def _size(path: Path) -> int | None:
    try:
        return path.stat().st_size
    except OSError:
        return None


class _Terminated(BaseException):
    """SIGTERM arrived while a write ran (from Python, without a handler of its own)."""


@contextlib.contextmanager
def _sigterm_unwinds() -> Iterator[None]:
    """While the block runs, a SIGTERM whose handler is the default (the process would die
    at once, leaving the temporary) raises :class:`_Terminated` instead, so that the block
    cleans up; then the old handler is put back and SIGTERM delivered again.  Only in the
    main thread (where Python runs signal handlers); nested blocks share the outer one."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
    ):
        yield
        return

    def handler(signum: int, frame: object) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second one kills at once
        raise _Terminated

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    except _Terminated:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.raise_signal(signal.SIGTERM)  # ends the process, as SIGTERM would have
        raise  # not reached
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def write_atomic(path: str | os.PathLike[str], data: bytes, **kwargs: Any) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_path` (``kwargs`` its own)."""
    final = Path(path)
    with atomic_path(final, size=len(data), **kwargs) as tmp:
        _write_all(tmp, data)
    return final


def _write_all(tmp: Path, data: bytes) -> None:
    """``data`` into ``tmp`` with plain writes (a full disk: an OSError, nothing else)."""
    view = memoryview(data)
    fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC)
    try:
        while view:
            view = view[os.write(fd, view[: 1 << 24]) :]
    finally:
        os.close(fd)


_LIBVER = {"earliest": "LIBVER_EARLIEST", "v108": "LIBVER_V18", "v110": "LIBVER_V110",
           "v112": "LIBVER_V112", "v114": "LIBVER_V114", "latest": "LIBVER_LATEST"}  # fmt: skip


@contextlib.contextmanager
def atomic_h5(
    path: str | os.PathLike[str],
    *,
    append: bool = False,
    libver: tuple[str, str] | None = None,
    **kwargs: Any,
) -> Iterator[Any]:
    """An HDF5 file built in memory, written to ``path`` atomically when the block ends.

    Args:
        path: the final file name.
        append: start from the file at ``path`` (read whole into memory; it is not opened
            by the HDF5 library, so a read-only file system is fine).
        libver: the HDF5 format bounds, as ``h5py.File``'s.
        kwargs: more of ``h5py.File``'s arguments for a new file (``track_order``).

    Yields:
        The open ``h5py.File`` (core driver, no backing store).

    When the block ends, the file's image is written to the temporary with plain
    ``os.write`` calls and renamed onto ``path`` (:func:`atomic_path`); when it raises,
    nothing was written to disk at all.  The HDF5 library never writes a file of prioctl's
    on disk, so a full disk is one :class:`DiskFullError`, with no output from h5py.
    Cost, measured for a 198 MB file shaped as a demos file (5 min of recording per
    primitive, 450 000 samples, chunked float64 datasets): the peak memory grows by twice
    the file (+393 MB: the library's image, then its bytes; 15 MB writing on disk), and
    the write takes 1.25–1.5 s instead of 0.76–1.06 s.  The default recording (20 MB)
    costs 40 MB more memory for a moment.
    """
    final = Path(path)
    check_writable(final)
    with _sigterm_unwinds():
        before = _identity(final)
        f = _open_in_memory(final, append, libver, kwargs)
        try:
            yield f
            f.flush()
            data = f.id.get_file_image()
        finally:
            f.close()
        with _replacing(final, before, size=len(data)) as tmp:
            _write_all(tmp, data)


def _open_in_memory(
    final: Path, append: bool, libver: tuple[str, str] | None, kwargs: dict[str, Any]
) -> Any:
    import uuid

    import h5py

    # the library's name of the file in memory: in a folder that does not exist, as the
    # core driver opens a file image by a name that exists on disk as that file (refused)
    name = os.path.join(tempfile.gettempdir(), f".prioctl-in-memory-{uuid.uuid4().hex}", final.name)
    if not append:  # no backing store: nothing is created or read under that name
        return h5py.File(name, "w", driver="core", backing_store=False, libver=libver, **kwargs)
    from prioctl.io.h5open import read_regular_file

    image = read_regular_file(final, OutputPathError)
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_fapl_core(backing_store=False)
    fapl.set_file_image(image)  # copied: the library holds its own image
    if libver is not None:
        low, high = (getattr(h5py.h5f, _LIBVER[v]) for v in libver)
        fapl.set_libver_bounds(low, high)
    return h5py.File(h5py.h5f.open(os.fsencode(name), h5py.h5f.ACC_RDWR, fapl=fapl))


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
def staged_folder(final: Path, *, size: int | None = None) -> Iterator[Path]:
    """Build a folder's outputs in a hidden temporary folder, then move them into ``final``.

    Yields the temporary folder (beside ``final``, in its nearest existing ancestor).  When
    the block finishes, every member is moved into ``final`` (created then): files
    atomically, sub-folders as a whole, replacing what was there under the same names.  When
    it raises, the temporary folder is removed and ``final`` is left as it was (not even
    created).  A full disk while the block runs is :class:`DiskFullError` naming ``final``
    (``size``: about how many bytes the outputs take [B], when known)."""
    final = Path(final)
    anchor = final.parent if str(final.parent) else Path(".")
    while not anchor.exists() and anchor.parent != anchor:
        anchor = anchor.parent
    with _sigterm_unwinds():
        try:
            work = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".partial", dir=anchor))
        except OSError as exc:
            if is_disk_full(exc):
                raise DiskFullError(final, size) from None
            raise
        try:
            yield work
            final.mkdir(parents=True, exist_ok=True)
            for f in sorted(work.iterdir()):
                target = final / f.name
                if f.is_dir() and target.exists():
                    shutil.rmtree(target)
                os.replace(f, target)
        except (DiskFullError, OSError) as exc:
            if not (isinstance(exc, DiskFullError) or is_disk_full(exc)):
                raise
            written = _folder_bytes(work)
            if isinstance(exc, DiskFullError) and exc.needed is not None:
                written += exc.needed  # the file that did not fit (its temporary is gone)
            shutil.rmtree(work, ignore_errors=True)
            raise DiskFullError(final, max(size or 0, written)) from None
        finally:
            shutil.rmtree(work, ignore_errors=True)


def _folder_bytes(folder: Path) -> int:
    """The bytes of the files under ``folder``."""
    total = 0
    for dirpath, _, files in os.walk(folder):
        for name in files:
            total += _size(Path(dirpath) / name) or 0
    return total
