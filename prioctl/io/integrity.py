"""Integrity of prioctl's HDF5 files: a checksum manifest, declared sizes, a crash test.

**Checksums.**  Every writer (``save_law``, ``write_demos``, also when appending) ends by
(re)computing the manifest of the whole file, the group ``/integrity``:

- ``path`` (N,) string: every dataset (``/levels/0_hit/theta``) and every attribute
  (``/nullspace@kp``; ``/@robot_sha256`` on the root) of the file except the manifest
  itself, sorted;
- ``sha256`` (N,) string: the hex SHA-256 of each member's canonical bytes, method
  ``sha256/1``: ``kind NUL type NUL shape NUL`` (kind ``dataset`` or ``attribute``; type the
  numpy dtype string such as ``<f8``, or ``string:utf-8:vlen``; shape the sizes joined by
  commas, ``null`` for an empty dataspace), then the values: the C-order bytes of a numeric
  array, or for strings and other variable-length elements each element's byte length (8
  bytes, little-endian) followed by its UTF-8 bytes;
- ``@algorithm`` = ``"sha256/1"``, and ``@path_sha256`` and ``@sha256_sha256``, the digests
  of the two datasets, so damage to the manifest itself is detected (and named) too.

It is generic: whatever a file holds is covered, and a member the manifest does not list,
or a listed member that is missing, is a problem as much as a digest that differs.  The
format strings stay ``demos/1`` and ``law/2``: the manifest is an optional member of both
layouts.  A file without it (written before prioctl had checksums) loads with an
:class:`UnverifiedFileWarning`; :func:`add_checksums` gives it one, trusting its bytes as
they are.

Files are also written in the HDF5 1.10 format (:data:`WRITE_LIBVER`), whose metadata
(superblock, object headers, chunk indexes, fractal heaps) carry HDF5's own checksums, so
HDF5 itself refuses most damaged metadata with an error.  Raw data, the global heap of
variable-length strings and scalar datasets have no such checksum; Fletcher-32 would
cover chunked datasets only, and is not used: the manifest covers everything and names
the member.

**Declared sizes.**  Before any dataset or attribute is read, its declared shape × item
size is checked against the file's real size (the bytes of uncompressed data must be in
the file; filtered chunked data may be up to :data:`COMPRESSION_RATIO` times the file) and
against the memory budget (:func:`memory_budget`: ``PRIOCTL_MEMORY_BUDGET`` in bytes, or
with a suffix ``k``, ``M``, ``G``; default :data:`MEMORY_BUDGET`, 2 GiB); the lengths of
strings, stored with their global-heap references, are added up first
(:func:`vlen_problem`: a flipped length made HDF5 allocate 4 GB).  A file that declares a
10⁹ × 10⁹ matrix is refused in one line without allocating.

**Crash test.**  The HDF5 library can crash (SIGSEGV) or loop on corrupt metadata, which no
check in Python can rule out before HDF5 parses the file.  :func:`crash_test` therefore
runs the whole read once in a child process (:mod:`prioctl.io.isolation`): forked (Linux,
no other Python threads), or where other threads make a fork unsafe, a new Python process
(about 0.3 s more).  A crash or a stall of the child
is a one-line error naming the member being read, and only a file the child read to the
end is read in this process.  The child dies with its parent (``PR_SET_PDEATHSIG``).
``load_law(..., isolate=False)`` and ``load_demos(..., isolate=False)`` skip it.

**Nothing outside the file.**  :class:`Checker` first checks every object from its metadata
(:func:`prioctl.io.contained.reach_problems`): external storage, virtual datasets, external
and user-defined links and filters outside an allow-list are refused before any value is
read.

Measured (ms, minimum of 20 loads, two runs on a shared 2-core machine at a load average
of 2.7-3.1; ``docs/formats.md`` has the table): a linear law (50 kB) loads in 48-55 ms with
every check in-process (``isolate=False``; the checksums 17-24 of them) and in 88-105 ms by
default (the crash test 36-42), against 65-91 before checksums (whose load already
validated the layout in a forked child); a kernel law of 3 x 15 000 support points
(11 MB) in 158-171 and 168-188, against 123-147.  Demonstrations of 30 s x 3 primitives
(20 MB): checking every array at open would take 82-89 ms against 21-22 for the open that
checks the manifest, the members, the attributes and the texts, and 45-69 -> 90-95 ms
for opening and reading every array with their checksums; so arrays are checked when
first read.  The crash test adds 129-138 ms to that open (the child reads all 20 MB): the
safe default, ``isolate=False`` the opt-out.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, NoReturn

import numpy as np

from prioctl.errors import PrioctlError
from prioctl.io import isolation
from prioctl.io.contained import (
    BUDGET_ENV,
    MEMORY_BUDGET,
    READ_ERRORS,
    memory_budget,
    size_text,
)

__all__ = [
    "ALGORITHM",
    "COMPRESSION_RATIO",
    "GROUP",
    "MEMORY_BUDGET",
    "WRITE_LIBVER",
    "Checker",
    "Problem",
    "UnverifiedFileWarning",
    "add_checksums",
    "crash_test",
    "crash_test_file",
    "declared_problem",
    "memory_budget",
    "verify_file",
    "vlen_problem",
    "write_manifest",
]

ALGORITHM = "sha256/1"
"""The method of the digests, stored as ``/integrity@algorithm``."""

GROUP = "integrity"
"""The manifest's group under the root."""

COMPRESSION_RATIO = 1100
"""Most a filtered (compressed) chunked dataset may declare per byte of the file (deflate
compresses at most about 1032:1)."""

WRITE_LIBVER = ("v110", "v110")
"""HDF5 format of the files prioctl writes: 1.10, whose metadata carry checksums (readable
by HDF5 ≥ 1.10, which every supported h5py ships)."""

MISMATCH = "checksum mismatch (the file is corrupted)"
_MISSING = (
    "missing, but the file's checksum manifest lists it (the file is corrupted or was edited)"
)
_UNLISTED = (
    "not in the file's checksum manifest (the file is corrupted, or was edited after it "
    "was written)"
)
CHECKSUM_MESSAGES = frozenset({MISMATCH, _MISSING, _UNLISTED})
"""The problems of checksums proper (the others, of sizes and reading, stop a read at once)."""
_MAX_MEMBERS = 1_000_000
_MAX_DEPTH = 64


class UnverifiedFileWarning(UserWarning):
    """A prioctl file without a checksum manifest: damage to its arrays cannot be detected."""


class Problem(NamedTuple):
    """What is wrong with one member: its HDF5 path (``/a/b``, ``/a/b@attr``) and why."""

    path: str
    message: str


class _BadFileError(Exception):
    """A problem that stops the reading of a file."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(path, message)
        self.problem = Problem(path, message)


# --------------------------------------------------------------------------- sizes


def _dtype_text(dt: np.dtype[Any]) -> str:
    import h5py

    if h5py.check_string_dtype(dt) is not None:
        return "string"
    return str(dt.name) if dt.kind in "biufc" else str(dt)


def declared_problem(
    shape: tuple[int, ...] | None,
    dtype: np.dtype[Any],
    *,
    file_size: int | None,
    filtered: bool = False,
    chunks: tuple[int, ...] | None = None,
) -> str | None:
    """Why a member declaring ``shape`` × ``dtype`` must not be read, or None.

    Args:
        shape: the declared shape (None: an empty dataspace).
        dtype: the declared element type.
        file_size: the file's size in bytes (None: unknown, only the budget is checked).
        filtered: the data are stored through filters (compression).
        chunks: the chunk shape of a chunked dataset.
    """
    if shape is None:
        return None
    itemsize = max(int(dtype.itemsize), 1)
    nbytes = math.prod(shape) * itemsize
    budget = memory_budget()
    cbytes = math.prod(chunks) * itemsize if chunks is not None else 0
    limit = file_size * (COMPRESSION_RATIO if filtered else 1) if file_size is not None else None
    if nbytes <= budget and cbytes <= budget and (limit is None or nbytes <= limit):
        return None  # the common case, without formatting a message
    what = f"declares {' × '.join(str(int(n)) for n in shape) or 'a scalar'} {_dtype_text(dtype)}"
    if file_size is not None:
        limit = COMPRESSION_RATIO * file_size if filtered else file_size
        if nbytes > limit:
            kind = f"{COMPRESSION_RATIO}× the file's" if filtered else "the file's"
            return (
                f"{what} ({size_text(nbytes)}), more than {kind} {size_text(file_size)} "
                "can hold (the file is corrupted)"
            )
    if nbytes > budget:
        return (
            f"{what} ({size_text(nbytes)}), more than the memory budget of "
            f"{size_text(budget)} ({BUDGET_ENV})"
        )
    if chunks is not None and cbytes > budget:
        return (
            f"declares chunks of {' × '.join(str(int(n)) for n in chunks)} "
            f"({size_text(cbytes)}), more than the memory budget of {size_text(budget)}"
        )
    return None


# --------------------------------------------------------------------------- members


@dataclass(frozen=True)
class _Member:
    path: str  # the member's: /a/b (dataset, link, datatype) or /a/b@name (attribute)
    kind: str  # "dataset" | "attribute" | "link" | "other" (a named datatype)
    obj: str  # the HDF5 path of the object (of the link; the attribute's owner)
    name: str = ""  # the attribute's name


def _error_text(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _unreadable(path: str, exc: BaseException) -> _BadFileError:
    return _BadFileError(path, f"cannot read ({_error_text(exc)}): the file is corrupted")


def _attr_path(obj_path: str, name: str) -> str:
    return f"{obj_path.rstrip('/')}/@{name}" if obj_path == "/" else f"{obj_path}@{name}"


def _members(f: Any) -> list[_Member]:
    """Every dataset, attribute, soft or external link and named datatype of an open file,
    except the manifest group's, in sorted order of paths (the links of each group listed
    by the HDF5 library, then the attribute names of the objects that have any)."""
    from h5py import h5g, h5l, h5o

    out: list[_Member] = []
    owners: list[str] = []
    seen: set[int] = set()
    count = 0

    def group(gid: Any, path: str, depth: int) -> None:
        nonlocal count
        links: list[tuple[bytes, int]] = []
        _announce(path)
        try:
            gid.links.iterate(lambda name, info: links.append((name, info.type)), info=True)
        except READ_ERRORS as exc:
            raise _unreadable(path, exc) from None
        count += len(links)
        if count > _MAX_MEMBERS:
            raise _BadFileError(path, f"more than {_MAX_MEMBERS} members (the file is corrupted)")
        for name, link_type in links:
            text = name.decode("utf-8", "surrogateescape")
            if depth == 0 and text == GROUP:
                continue
            sub = f"{path.rstrip('/')}/{text}"
            if link_type != h5l.TYPE_HARD:
                out.append(_Member(sub, "link", sub))
                continue
            _announce(sub)
            try:
                info = h5o.get_info(gid, name)
                is_group = info.type == h5o.TYPE_GROUP
                if is_group and (info.addr in seen or depth >= _MAX_DEPTH):
                    raise _BadFileError(
                        sub,
                        "a second link to a group, or groups nested deeper than "
                        f"{_MAX_DEPTH} (the file is corrupted)",
                    )
                child = h5g.open(gid, name) if is_group else None
                seen.add(info.addr)
            except READ_ERRORS as exc:
                raise _unreadable(sub, exc) from None
            if info.type == h5o.TYPE_DATASET:
                out.append(_Member(sub, "dataset", sub))
            elif not is_group:
                out.append(_Member(sub, "other", sub))
            if info.num_attrs:
                owners.append(sub)
            if child is not None:
                group(child, sub, depth + 1)

    _announce("/")
    try:
        root = h5o.get_info(f.id)
    except READ_ERRORS as exc:
        raise _unreadable("/", exc) from None
    seen.add(root.addr)
    if root.num_attrs:
        owners.append("/")
    group(f.id, "/", 0)
    for path in owners:
        _announce(path)
        try:
            names = sorted(str(n) for n in (f if path == "/" else f[path]).attrs)
        except READ_ERRORS as exc:
            raise _unreadable(path, exc) from None
        out.extend(_Member(_attr_path(path, n), "attribute", path, n) for n in names)
    return sorted(out, key=lambda m: m.path)


def _type_tag(dt: np.dtype[Any]) -> str:
    import h5py

    info = h5py.check_string_dtype(dt)
    if info is not None:
        return f"string:{info.encoding}:{'vlen' if info.length is None else info.length}"
    base = h5py.check_vlen_dtype(dt)
    if base is not None:
        return f"vlen:{np.dtype(base).str}"
    if dt.names:
        return f"compound:{dt.descr!r}"
    return str(dt.str)


def _blob(h: Any, item: Any) -> None:
    if isinstance(item, bytes | np.bytes_):
        data = bytes(item)
    elif isinstance(item, str):
        data = item.encode("utf-8", "surrogatepass")
    elif isinstance(item, np.ndarray):
        data = np.ascontiguousarray(item).tobytes()
    else:
        data = repr(item).encode("utf-8", "surrogatepass")
    h.update(len(data).to_bytes(8, "little"))
    h.update(data)


def _digest(kind: str, dt: np.dtype[Any], shape: tuple[int, ...] | None, value: Any) -> str:
    """The ``sha256/1`` digest of one member's value as h5py read it."""
    import h5py

    dims = "null" if shape is None else ",".join(str(int(n)) for n in shape)
    h = hashlib.sha256(f"{kind}\0{_type_tag(dt)}\0{dims}\0".encode())
    if shape is None or isinstance(value, h5py.Empty):
        return h.hexdigest()
    if isinstance(value, bytes | str | np.bytes_):
        _blob(h, value)
        return h.hexdigest()
    arr = np.asarray(value)
    if arr.dtype.kind == "O":
        for item in arr.reshape(-1):
            _blob(h, item)
    else:
        h.update(np.ascontiguousarray(arr).data)
    return h.hexdigest()


def _file_size(f: Any) -> int | None:
    try:
        return int(f.id.get_filesize())
    except READ_ERRORS:
        return None


_STEP: Callable[[str], object] | None = None
"""Set in a forked check: announces each read to the parent, so that a crash names it."""


def _announce(path: str) -> None:
    """Announce a read of ``path``; a read the parent skips (it crashed before) is a
    problem with no message (the crash is reported where it happened)."""
    if _STEP is not None and _STEP(path) is False:
        raise _BadFileError(path, "")


Raw = Callable[[int, int], bytes]
"""``raw(offset, size)``: bytes of the file as stored (for the lengths of strings)."""


def raw_reader(f: Any, data: bytes | None = None) -> Raw | None:
    """How to read the bytes of an open file: from ``data`` (a file opened from bytes),
    or from its OS file (the default driver); None when neither is possible."""
    if data is not None:
        return lambda offset, size: data[offset : offset + size]
    try:
        fd = f.id.get_vfd_handle()
    except READ_ERRORS:
        return None
    if not isinstance(fd, int):
        return None
    return lambda offset, size: os.pread(fd, size, offset)


def vlen_problem(ds: Any, raw: Raw, file_size: int) -> str | None:
    """Why the variable-length elements of ``ds`` must not be read: the lengths stored in
    its raw data (4 bytes before each global-heap reference) add up to more than the file
    holds, so HDF5 would allocate them (a flipped length: 4 GB).  Compact and filtered
    storage are not inspected (their bytes are in checksummed metadata, or not written by
    prioctl)."""
    import h5py

    info = h5py.check_string_dtype(ds.dtype)
    base = h5py.check_vlen_dtype(ds.dtype)
    if (info is None and base is None) or (info is not None and info.length is not None):
        return None
    itemsize = 1 if info is not None else max(np.dtype(base).itemsize, 1)
    n = math.prod(ds.shape or ())
    if n == 0 or ds.shape is None:
        return None
    addr = int(ds.file.id.get_create_plist().get_sizes()[0])
    heap_id = np.dtype([("length", "<u4"), ("address", f"<u{addr}"), ("index", "<u4")])
    if ds.chunks is None:
        offset = ds.id.get_offset()
        if offset is None:
            return None
        pieces = [(int(offset), n * heap_id.itemsize)]
    else:
        if ds.id.get_create_plist().get_nfilters():
            return None
        pieces = []
        for i in range(ds.id.get_num_chunks()):
            chunk = ds.id.get_chunk_info(i)
            pieces.append((int(chunk.byte_offset), int(chunk.size)))
    total = 0
    for offset, size in pieces:
        if offset + size > file_size:
            return "its references lie beyond the end of the file (the file is corrupted)"
        buf = raw(offset, size)
        usable = len(buf) - len(buf) % heap_id.itemsize
        total += int(np.frombuffer(buf[:usable], dtype=heap_id)["length"].sum(dtype=np.uint64))
    total *= itemsize
    if total > file_size:
        return (
            f"declares variable-length data of {size_text(total)}, more than the file's "
            f"{size_text(file_size)} can hold (the file is corrupted)"
        )
    return None


def read_dataset(ds: Any, path: str, file_size: int | None, raw: Raw | None = None) -> Any:
    """The value of a dataset, after its declared size (and, given ``raw``, the lengths of
    its strings) were checked (else :class:`_BadFileError`)."""
    _announce(path)
    try:
        shape, dt = ds.shape, ds.dtype
        chunks = ds.chunks
        filtered = bool(chunks is not None and ds.id.get_create_plist().get_nfilters())
        problem = declared_problem(shape, dt, file_size=file_size, filtered=filtered, chunks=chunks)
        if problem is None and raw is not None and file_size is not None:
            problem = vlen_problem(ds, raw, file_size)
    except READ_ERRORS as exc:
        raise _unreadable(path, exc) from None
    if problem is not None:
        raise _BadFileError(path, problem)
    try:
        return ds[()]
    except READ_ERRORS as exc:
        raise _unreadable(path, exc) from None


def _attribute(obj: Any, name: str, path: str, file_size: int | None) -> tuple[Any, Any, Any]:
    """(dtype, shape, value) of an attribute, after its declared size was checked; strings
    as the bytes stored (one open of the attribute, as ``h5py.AttributeManager`` reads)."""
    import h5py
    from h5py import h5a, h5t

    _announce(path)
    try:
        aid = h5a.open(obj.id, name.encode("utf-8", "surrogateescape"))
        dt, shape = aid.dtype, aid.shape
    except READ_ERRORS as exc:
        raise _unreadable(path, exc) from None
    problem = declared_problem(shape, dt, file_size=file_size)
    if problem is not None:
        raise _BadFileError(path, problem)
    if shape is None:
        return dt, shape, h5py.Empty(dt)
    try:
        htype = h5t.py_create(dt)
        full, base = (shape + dt.subdtype[1], dt.subdtype[0]) if dt.subdtype else (shape, dt)
        value = np.zeros(full, dtype=base)
        aid.read(value, mtype=htype)
    except READ_ERRORS as exc:
        raise _unreadable(path, exc) from None
    return dt, shape, value


def _member_digest(
    m: _Member,
    get: Callable[[str], Any],
    file_size: int | None,
    values: dict[str, Any] | None,
    raw: Raw | None = None,
) -> str:
    """The digest of a member, reading it (a dataset's value is kept in ``values``);
    ``get(path)`` opens an object."""
    import h5py

    try:
        obj = get(m.obj) if m.kind != "link" else get("/").get(m.obj, getlink=True)
    except READ_ERRORS as exc:
        raise _unreadable(m.path, exc) from None
    if m.kind == "dataset":
        value = read_dataset(obj, m.path, file_size, raw)
        if values is not None:
            values[m.path] = value
        return _digest("dataset", obj.dtype, obj.shape, value)
    if m.kind == "attribute":
        dt, shape, value = _attribute(obj, m.name, m.path, file_size)
        return _digest("attribute", dt, shape, value)
    if m.kind == "link":
        if isinstance(obj, h5py.ExternalLink):
            text = f"external\0{obj.filename}\0{obj.path}"
        else:
            text = f"soft\0{getattr(obj, 'path', '')}"
        return hashlib.sha256(f"link\0{text}".encode("utf-8", "surrogatepass")).hexdigest()
    try:
        tag = _type_tag(obj.dtype)
    except READ_ERRORS as exc:
        raise _unreadable(m.path, exc) from None
    return hashlib.sha256(f"datatype\0{tag}".encode()).hexdigest()


def _opener(f: Any) -> Callable[[str], Any]:
    """``get(path)``: the object at an HDF5 path of ``f``, opened once."""
    cache: dict[str, Any] = {}

    def get(path: str) -> Any:
        if path not in cache:
            cache[path] = f if path == "/" else f[path]
        return cache[path]

    return get


# --------------------------------------------------------------------------- the manifest


def write_manifest(f: Any) -> int:
    """(Re)compute the checksum manifest of a file open for writing, over everything it
    holds; the last step of every writer.  Returns the number of members covered."""
    import h5py

    if GROUP in f:
        del f[GROUP]
    get = _opener(f)
    entries = {m.path: _member_digest(m, get, None, None) for m in _members(f)}
    paths = sorted(entries)
    str_dt = h5py.string_dtype()
    g = f.create_group(GROUP)
    g.attrs["algorithm"] = ALGORITHM
    for name, column in (("path", paths), ("sha256", [entries[p] for p in paths])):
        ds = g.create_dataset(name, data=np.array(column, dtype=object), dtype=str_dt)
        g.attrs[f"{name}_sha256"] = _digest("dataset", ds.dtype, ds.shape, ds[()])
    return len(paths)


def _read_manifest(f: Any, file_size: int | None, raw: Raw | None) -> dict[str, str] | None:
    """The manifest of an open file (path → digest), None when it has none."""
    import h5py

    where = f"/{GROUP}"
    _announce(where)
    try:
        present = GROUP in f
        g = f[GROUP] if present else None
    except READ_ERRORS as exc:
        raise _unreadable(where, exc) from None
    if g is None:
        return None
    if not isinstance(g, h5py.Group):
        raise _BadFileError(where, "is not the checksum manifest group (the file is corrupted)")
    try:
        algorithm = g.attrs.get("algorithm")
    except READ_ERRORS as exc:
        raise _unreadable(f"{where}@algorithm", exc) from None
    if isinstance(algorithm, bytes):
        algorithm = algorithm.decode("utf-8", "replace")
    if algorithm != ALGORITHM:
        raise _BadFileError(
            f"{where}@algorithm",
            f"checksums of kind {algorithm!r}, which this prioctl cannot check (it knows "
            f"{ALGORITHM!r}); the file is corrupted or newer: upgrade prioctl",
        )
    columns = []
    for name in ("path", "sha256"):
        path = f"{where}/{name}"
        try:
            ds = g.get(name)
            stored = g.attrs.get(f"{name}_sha256")
        except READ_ERRORS as exc:
            raise _unreadable(path, exc) from None
        if not isinstance(ds, h5py.Dataset):
            raise _BadFileError(path, "missing from the checksum manifest (the file is corrupted)")
        value = read_dataset(ds, path, file_size, raw)
        if isinstance(stored, bytes):
            stored = stored.decode("utf-8", "replace")
        if stored != _digest("dataset", ds.dtype, ds.shape, value):
            raise _BadFileError(path, MISMATCH)
        arr = np.asarray(value)
        if arr.ndim != 1 or arr.dtype.kind != "O":
            raise _BadFileError(path, "not a list of strings (the file is corrupted)")
        columns.append(
            [x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x) for x in arr.tolist()]
        )
    paths, digests = columns
    if len(paths) != len(digests) or len(set(paths)) != len(paths):
        raise _BadFileError(where, "the checksum manifest is inconsistent (the file is corrupted)")
    return dict(zip(paths, digests, strict=True))


# --------------------------------------------------------------------------- checking


class Checker:
    """Checks the members of an open file against its manifest, as they are read.

    Raises nothing itself for a bad file but for a damaged manifest (at construction):
    :meth:`problems`, :meth:`attributes` and :meth:`structure` return the problems,
    :meth:`dataset` raises :class:`_BadFileError`, which the readers turn into their own
    one-line errors (:func:`raise_as`).

    Attributes:
        manifest: path → digest, or None for a file written before prioctl had checksums.
        file_size: the file's size in bytes (for the declared-size checks).
    """

    def __init__(self, f: Any, *, data: bytes | None = None) -> None:
        from prioctl.io.contained import reach_problems

        self.f = f
        reach = reach_problems(f, announce=_announce)  # nothing outside the file is read
        if reach:
            raise _BadFileError(reach[0].path, reach[0].message)
        self.file_size = _file_size(f)
        self.raw = raw_reader(f, data)
        self.manifest = _read_manifest(f, self.file_size, self.raw)  # raises _BadFileError
        self.values: dict[str, Any] = {}
        self._verified: set[str] = set()
        self._members: list[_Member] | None = None
        self._get = _opener(f)

    @property
    def members(self) -> list[_Member]:
        """Every member of the file but the manifest's (walked once)."""
        if self._members is None:
            self._members = _members(self.f)
        return self._members

    def structure(self) -> list[Problem]:
        """Listed members that are missing, present members that are not listed."""
        if self.manifest is None:
            return []
        present = {m.path for m in self.members}
        out = [Problem(p, _MISSING) for p in self.manifest if p not in present]
        out += [Problem(p, _UNLISTED) for p in sorted(present) if p not in self.manifest]
        return sorted(out)

    def _check(self, m: _Member) -> Problem | None:
        try:
            got = _member_digest(m, self._get, self.file_size, self.values, self.raw)
        except _BadFileError as exc:
            return exc.problem
        if self.manifest is not None and self.manifest.get(m.path, got) != got:
            return Problem(m.path, MISMATCH)
        return None

    def attributes(self) -> list[Problem]:
        """The problems of every attribute (and link) of the file."""
        out = []
        for m in self.members:
            if m.kind != "dataset":
                problem = self._check(m)
                if problem is not None:
                    out.append(problem)
        return out

    def problems(self, *, datasets: bool = True) -> list[Problem]:
        """Every problem of the file: structure, attributes and (``datasets``) datasets.
        The datasets' values read are kept in :attr:`values`."""
        out = self.structure() + self.attributes()
        if datasets:
            for m in self.members:
                if m.kind == "dataset":
                    problem = self._check(m)
                    if problem is not None:
                        out.append(problem)
        return out

    def dataset(self, ds: Any, path: str) -> Any:
        """The value of a dataset, its size checked before and its digest after reading
        (the first time: the file is open, its bytes are those already checked)."""
        if path in self.values:
            return self.values[path]
        value = read_dataset(ds, path, self.file_size, self.raw)
        if self.manifest is not None and path not in self._verified:
            want = self.manifest.get(path)
            if want is None:
                raise _BadFileError(path, _UNLISTED)
            if _digest("dataset", ds.dtype, ds.shape, value) != want:
                raise _BadFileError(path, MISMATCH)
            self._verified.add(path)
        return value


_SKIPPED: tuple[type[Exception], ...] = (_BadFileError, *READ_ERRORS)


def read_all(checker: Checker) -> None:
    """Read every dataset of a checker's file, without checksums and ignoring problems (the
    crash test's job: a reader then meets the problems itself)."""
    for m in checker.members:
        if m.kind == "dataset":
            try:
                read_dataset(checker._get(m.path), m.path, checker.file_size, checker.raw)
            except _SKIPPED:
                continue


def raise_as(problem: Problem, error: type[PrioctlError], where: object, advice: str) -> NoReturn:
    """Raise ``error`` with the one line ``where:path: message; advice``."""
    raise error(f"{where}:{problem.path}: {problem.message}; {advice}")


def warn_unverified(where: object, kind: str, *, stacklevel: int = 3) -> None:
    """The warning for a file without a manifest."""
    warnings.warn(
        f"{where}: this {kind} file carries no checksums (written before prioctl had them), "
        "so damage to its arrays cannot be detected; prioctl.io.integrity.add_checksums"
        f"({str(where)!r}) adds them to a file you trust",
        UnverifiedFileWarning,
        stacklevel=stacklevel,
    )


def verify_file(
    path: str | os.PathLike[str],
    *,
    error: type[PrioctlError] = PrioctlError,
    advice: str = "restore it from a copy",
    isolate: bool = True,
) -> bool:
    """Check every checksum and declared size of a file (in a forked child first when
    ``isolate``, see :func:`crash_test`).

    Returns:
        True when the file has a manifest and it holds, False when it has none.

    Raises:
        ``error``: the first problem, in one line naming the file and the HDF5 path.
    """
    from prioctl.io.h5open import open_readonly

    p = Path(path)

    def check() -> bool:
        with open_readonly(p, error) as f:
            try:
                checker = Checker(f)
                problems = checker.problems()
            except _BadFileError as exc:
                raise_as(exc.problem, error, p, advice)
            if problems:
                raise_as(problems[0], error, p, advice)
            return checker.manifest is not None

    if isolate:
        crash_test(
            check, where=p, error=error, advice=advice, spawn=(_READ_WHOLE, {"path": str(p)}, None)
        )
    return check()


def add_checksums(path: str | os.PathLike[str]) -> int:
    """Give a file written before prioctl had checksums (or edited since) a manifest over
    its members as they are now, atomically.  Check the file first: this trusts its bytes.

    Returns:
        The number of members covered.
    """
    from prioctl.io.atomic import atomic_h5
    from prioctl.io.h5open import open_readonly

    # The file is changed in memory and written whole (atomic_h5): a full disk is one
    # DiskFullError, and SIGTERM while it runs (from Python, with the default handler)
    # removes the temporary before the process ends by it.
    p = Path(path)
    open_readonly(p, PrioctlError).close()
    with atomic_h5(p, append=True) as f:
        return write_manifest(f)


# --------------------------------------------------------------------------- crash test


def crash_test_file(
    open_file: Callable[[], Any],
    data: bytes | None = None,
    *,
    where: object,
    error: type[PrioctlError],
    advice: str,
    path: str | os.PathLike[str] | None = None,
) -> bool:
    """:func:`crash_test` of reading a whole file: in the child, ``open_file()`` and read
    every object header, attribute, string and dataset (the bytes every reader of prioctl
    reads, and the same HDF5 operations on them), without checksums.

    Given the file's ``path`` (or its bytes, ``data``), the child is a new Python process
    where this one has other threads and cannot fork safely."""
    job = _whole_read(open_file, data)
    spawn: tuple[str, dict[str, str], bytes | None] | None = None
    if data is not None:
        spawn = (_READ_WHOLE, {}, data)
    elif path is not None:
        spawn = (_READ_WHOLE, {"path": str(path)}, None)
    key = None
    if spawn is not None and not isolation._can_fork():  # a new Python process: 0.3 s
        key = _spawn_key(data, path)
        if key is not None and key in _SPAWN_CLEARED:
            return True  # these very bytes were read to the end by a child before
    found: list[Any] = []
    ran = crash_test(job, where=where, error=error, advice=advice, result=found, spawn=spawn)
    if found and isinstance(found[0], list) and len(found[0]) == 2:
        # the checksum manifest cannot be read: say so from the child's read, without
        # reading it again here (a read of corrupt HDF5 data that came back in the child
        # may hang in this process: what it does depends on memory the corruption points at)
        raise_as(Problem(str(found[0][0]), str(found[0][1])), error, where, advice)
    if ran and key is not None:
        _SPAWN_CLEARED.add(key)
    return ran


_SPAWN_CLEARED: set[object] = set()
"""Files a spawned child read to the end in this process, by :func:`_spawn_key`: the same
bytes are not read in a new Python process again (an evaluation loads the same law for
every block of episodes while its worker pool's threads run, 0.3 s a spawn)."""


def _spawn_key(data: bytes | None, path: str | os.PathLike[str] | None) -> object:
    """What identifies a file's bytes: their SHA-256, or for a path its device, inode,
    size and modification time (None: unknown)."""
    if data is not None:
        return ("bytes", hashlib.sha256(data).digest())
    try:
        st = os.stat(path) if path is not None else None
    except OSError:
        return None
    if st is None:
        return None
    return ("path", st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def _whole_read(open_file: Callable[[], Any], data: bytes | None) -> Callable[[], object]:
    """The crash test's job: open, then read everything a reader reads."""

    def job() -> list[str] | None:
        with open_file() as f:
            try:
                checker = Checker(f, data=data)
            except _BadFileError as exc:  # the caller's own read stops here too
                return [exc.problem.path, exc.problem.message]
            checker.structure()
            checker.attributes()
            read_all(checker)
        return None

    return job


_READ_WHOLE = "prioctl.io.integrity:_spawned_read"
"""The spawned crash test's job (:class:`prioctl.io.isolation.Spawn`)."""


def _spawned_read(args: Any, data: bytes | None) -> Callable[[Any], object]:
    """:func:`_whole_read` as a job of a spawned check (``prioctl.io.isolation.Spawn``)."""
    import io

    import h5py

    from prioctl.io.h5open import open_readonly

    if data is not None:
        buf = data

        def open_file() -> Any:
            return h5py.File(io.BytesIO(buf), "r")
    else:
        p = Path(str(args["path"]))

        def open_file() -> Any:
            return open_readonly(p, PrioctlError)

    return _child_job(_whole_read(open_file, data))


def _child_job(job: Callable[[], object]) -> Callable[[Any], object]:
    """``job`` as run in a child: each read announced on the sink, errors dropped (the
    caller meets them again, in its process), warnings silenced."""

    def child(sink: Any) -> object:
        global _STEP
        _STEP = lambda path: sink.step("read", path)  # noqa: E731
        warnings.simplefilter("ignore")
        with contextlib.suppress(Exception):
            return job()
        return None

    return child


def crash_test(
    job: Callable[[], object],
    *,
    where: object,
    error: type[PrioctlError],
    advice: str,
    result: list[Any] | None = None,
    spawn: tuple[str, Any, bytes | None] | None = None,
) -> bool:
    """Run ``job`` (a whole read of a file) once in a child process, where that is possible.

    The child is forked; where this process has other threads (a fork is then unsafe), it
    is a new Python process running the job ``spawn`` names (``(job, args, bytes)``, see
    :class:`prioctl.io.isolation.Spawn`), or, without ``spawn``, there is no child.  The
    child's errors are dropped: the caller then reads the file in its own process and meets
    the same errors itself.  What ``job`` returned (plain data, sent as JSON) is appended to
    ``result`` when given.  A crash (a signal) or a stall of the child (no read announced
    for ``prioctl.io.isolation._STALL_SECONDS``) is ``error``, naming the member that was
    being read.

    Returns:
        Whether the job ran in a child (False: no child process is possible here).
    """
    how = isolation.Spawn(*spawn) if spawn is not None else None
    if not isolation._can_isolate(how):
        return False
    finished, _, outcome, last, stop = isolation._run_child(_child_job(job), {}, how)
    if finished:
        if result is not None and outcome is not None:
            result.append(outcome)
        return True
    if not stop.started:
        return False  # no child could be started (no Python to run): the caller reads
    path = last[1] if last is not None else "/"
    if stop.stalled:
        why = (
            f"reading it made no progress for {isolation._STALL_SECONDS:g} s (the HDF5 library "
            "is stuck on corrupt data)"
        )
    elif stop.signal is not None:
        why = f"reading it crashed the HDF5 library ({isolation._signal_name(stop.signal)})"
    else:
        why = f"the process reading it stopped with status {stop.code}"
    raise error(f"{where}:{path}: {why}: the file is corrupted; {advice}")
