"""Files that cannot reach outside themselves: what HDF5 could open besides the file.

An HDF5 file can make its reader open other files: a dataset's bytes can live in raw files
named in its metadata (*external storage*, ``H5Pset_external``), a *virtual dataset* maps
datasets of other HDF5 files, an *external link* names another file's object, a
*user-defined link* runs a callback registered by some library, and a *filter* the
library does not ship is loaded as a plugin (a shared library, from
``HDF5_PLUGIN_PATH``) when the data are read.  A checksum manifest cannot rule these
out: anyone can write one over such a file (:func:`prioctl.io.integrity.add_checksums`
does).  A FIFO named as external storage blocks the reader for ever; a device or another
user's file becomes the law's numbers.

:func:`reach_problems` therefore checks every object of an open file **from its metadata
alone**, before any dataset or attribute value is read: each group's links are listed
without being followed, each dataset is opened (its object header only) and its creation
properties read (external files, layout, filters, chunk shape).  Every reader of prioctl
runs it first (:func:`prioctl.io.h5open.open_readonly`, the layout check
:func:`prioctl.io.layout.validate_file`, and :class:`prioctl.io.integrity.Checker`, which
the loaders, ``validate`` and the crash test's child all build); each problem is one line
naming the HDF5 path and the kind.

Allowed filters (:data:`ALLOWED_FILTERS`): deflate (gzip), shuffle, Fletcher-32 (built into
every HDF5) and LZF (built into h5py).  prioctl writes none of them; files written by
other tools that use them (a user's own ``h5py`` export with ``compression="gzip"``) load.
Soft links stay inside the file and are left to the layout check (a prioctl file has none).

This is the lowest module of the HDF5 checks (it imports none of the others): the errors
every reader catches on a damaged file (:data:`READ_ERRORS`) and the memory budget
(:func:`memory_budget`, re-exported by :mod:`prioctl.io.integrity`) are defined here.
"""

from __future__ import annotations

import functools
import math
import os
import re
from collections.abc import Callable
from typing import Any, NamedTuple

from prioctl.errors import PrioctlError

__all__ = [
    "ALLOWED_FILTERS",
    "BUDGET_ENV",
    "MEMORY_BUDGET",
    "READ_ERRORS",
    "Reach",
    "memory_budget",
    "reach_problems",
]

ALLOWED_FILTERS: dict[int, str] = {1: "gzip", 2: "shuffle", 3: "fletcher32", 32000: "lzf"}
"""HDF5 filter ids prioctl reads (every other filter is refused before it is loaded)."""

READ_ERRORS: tuple[type[Exception], ...] = (
    OSError,
    LookupError,
    ValueError,
    RuntimeError,
    TypeError,
    ArithmeticError,
    MemoryError,
)
"""What reading a damaged HDF5 file can raise from h5py (its errors subclass these) and
numpy (``UnicodeError`` among them, a ``ValueError``): caught by every reader of the
package (this module, :mod:`prioctl.io.integrity`, :mod:`prioctl.io.layout`)."""

MEMORY_BUDGET = 2 << 30
"""Most bytes one dataset or attribute may declare (2 GiB) unless ``PRIOCTL_MEMORY_BUDGET``
says otherwise."""

BUDGET_ENV = "PRIOCTL_MEMORY_BUDGET"

_MAX_OBJECTS = 1_000_000
_MAX_DEPTH = 64


class Reach(NamedTuple):
    """One object of a file that reaches outside it (or cannot be read safely)."""

    path: str
    message: str


def _text(raw: object) -> str:
    if isinstance(raw, bytes):
        return raw.decode("utf-8", "surrogateescape")
    return str(raw)


def memory_budget() -> int:
    """The most bytes one dataset or attribute may declare: ``PRIOCTL_MEMORY_BUDGET``
    (bytes, or a number with ``k``, ``M``, ``G`` or ``T``: powers of 1024) or 2 GiB."""
    text = os.environ.get(BUDGET_ENV, "").strip()
    if not text:
        return MEMORY_BUDGET
    return _parse_budget(text)


@functools.lru_cache(maxsize=8)
def _parse_budget(text: str) -> int:
    m = re.fullmatch(r"([0-9]+(?:\.[0-9]*)?)\s*([kKmMgGtT]?)i?[bB]?", text)
    if m is None:
        raise PrioctlError(
            f"{BUDGET_ENV}={text!r} is not a size in bytes (for example 2G, 512M or 1000000)"
        )
    scale = 1 << (10 * " kmgt".index(m[2].lower() or " "))
    return int(float(m[1]) * scale)


def size_text(n: float) -> str:
    """A size in bytes for messages: ``20.5 kB``, ``4.29 GB``."""
    for unit, k in (("EB", 1e18), ("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= k:
            return f"{n / k:.3g} {unit}"
    return f"{n / 1e3:.3g} kB" if n >= 1e3 else f"{int(n)} bytes"


def _dataset_problem(dsid: Any, budget: int) -> str | None:
    """Why a dataset must not be read, from its creation properties, or None."""
    from h5py import h5d

    plist = dsid.get_create_plist()
    n_external = int(plist.get_external_count())
    if n_external:
        name = _text(plist.get_external(0)[0])
        more = f" and {n_external - 1} more" if n_external > 1 else ""
        return (
            f"its data are stored in another file, {name!r}{more} (HDF5 external storage), "
            "which prioctl never opens: a prioctl file holds its data itself"
        )
    layout = int(plist.get_layout())
    if layout == h5d.VIRTUAL:
        count = int(plist.get_virtual_count())
        source = (
            f" {_text(plist.get_virtual_filename(0))!r}:{_text(plist.get_virtual_dsetname(0))}"
            if count
            else ""
        )
        return (
            f"a virtual dataset mapping{source} (HDF5 virtual dataset), which prioctl never "
            "opens: a prioctl file holds its data itself"
        )
    for i in range(int(plist.get_nfilters())):
        code, _flags, _values, name = plist.get_filter(i)
        if int(code) not in ALLOWED_FILTERS:
            allowed = ", ".join(ALLOWED_FILTERS.values())
            return (
                f"stored through the HDF5 filter {_text(name)!r} (id {int(code)}), which "
                f"prioctl does not load (it reads {allowed})"
            )
    if layout == h5d.CHUNKED:
        chunks = tuple(int(c) for c in plist.get_chunk())
        nbytes = math.prod(chunks) * max(int(dsid.dtype.itemsize), 1)
        if nbytes > budget:
            return (
                f"declares chunks of {' × '.join(str(c) for c in chunks)} "
                f"({size_text(nbytes)}), more than the memory budget of {size_text(budget)}"
            )
    return None


def reach_problems(
    f: Any, *, budget: int | None = None, announce: Callable[[str], object] | None = None
) -> list[Reach]:
    """Every object of an open HDF5 file that reaches outside the file, from metadata only.

    Nothing is followed, no dataset or attribute value is read: links are listed with
    their types; datasets are opened (object header) and their creation properties read.

    Args:
        f: an open ``h5py.File`` (or group: its objects below it).
        budget: most bytes one chunk may declare (default
            :func:`memory_budget`).
        announce: called with each HDF5 path before it is inspected (the crash test's
            progress).

    Returns:
        The problems in walk order (empty for a file that holds its data itself): external
        links, user-defined links, external storage, virtual datasets, filters outside
        :data:`ALLOWED_FILTERS`, chunks beyond the budget.  Metadata that cannot be read,
        more than a million links or groups nested deeper than 64 end the walk with a
        problem there (nothing past it was checked, so nothing of the file may be read).
    """
    from h5py import h5d, h5g, h5l, h5o

    if budget is None:
        budget = memory_budget()
    out: list[Reach] = []
    seen: set[int] = set()
    count = 0

    def note(path: str) -> None:
        if announce is not None:
            announce(path)

    def group(gid: Any, path: str, depth: int) -> None:
        nonlocal count
        links: list[tuple[bytes, int, int]] = []
        note(path)
        try:
            gid.links.iterate(lambda name, i: links.append((name, i.type, i.u)), info=True)
        except READ_ERRORS as exc:
            raise _UnreadableError(path, exc) from None
        count += len(links)
        if count > _MAX_OBJECTS:
            raise _LimitError(path, f"more than {_MAX_OBJECTS} members (the file is corrupted)")
        if depth > _MAX_DEPTH:
            raise _LimitError(
                path, f"groups nested deeper than {_MAX_DEPTH} (the file is corrupted)"
            )
        for name, link_type, address in links:
            sub = f"{path.rstrip('/')}/{_text(name)}"
            if link_type == h5l.TYPE_SOFT:
                continue
            if link_type == h5l.TYPE_EXTERNAL:
                try:
                    target = gid.links.get_val(name)
                except READ_ERRORS:
                    target = None
                where = f" to {_text(target[0])!r}:{_text(target[1])}" if target else ""
                out.append(
                    Reach(
                        sub,
                        f"an external link{where}, which prioctl never follows: a "
                        "prioctl file holds its data itself",
                    )
                )
                continue
            if link_type != h5l.TYPE_HARD:
                out.append(
                    Reach(
                        sub,
                        f"a user-defined link (HDF5 link type {int(link_type)}), "
                        "which prioctl never follows",
                    )
                )
                continue
            note(sub)
            try:
                obj = h5o.open(gid, name)
                if isinstance(obj, h5g.GroupID):
                    if address in seen and h5o.get_info(obj).addr == address:
                        continue  # a second link to a group: the readers' walk names it
                    seen.add(address)
                    child = obj
                elif isinstance(obj, h5d.DatasetID):
                    child = None
                    problem = _dataset_problem(obj, budget)
                    if problem is not None:
                        out.append(Reach(sub, problem))
                else:
                    continue
            except READ_ERRORS as exc:
                raise _UnreadableError(sub, exc) from None
            if child is not None:
                group(child, sub, depth + 1)

    root = f.id if hasattr(f, "id") else f
    start = str(f.name) if getattr(f, "name", None) else "/"
    try:
        group(root, start, 0)
    except (_UnreadableError, _LimitError) as exc:  # nothing past it was checked: refused
        out.append(Reach(exc.path, exc.message))
    return out


class _LimitError(Exception):
    def __init__(self, path: str, message: str) -> None:
        self.path, self.message = path, message


class _UnreadableError(Exception):
    def __init__(self, path: str, exc: BaseException) -> None:
        text = " ".join(str(exc).split()) or type(exc).__name__
        text = text if len(text) <= 200 else text[:197] + "..."
        self.path, self.message = path, f"cannot read ({text}): the file is corrupted"
