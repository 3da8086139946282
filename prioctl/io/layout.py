"""Check prioctl's HDF5 files against their JSON layouts (``schemas/*.schema.json``).

A layout (vocabulary: ``schemas/README.md``) names the groups, datasets and attributes a
file of one format holds, with their dtypes, shapes and value constraints.  The root
attribute ``prioctl_format`` (e.g. ``demos/1``) names the layout a file follows.

:func:`validate_file` opens a file read-only and lists every deviation as an
:class:`Issue` (an HDF5 path and a message); it never raises for a bad file, whether
missing, not HDF5, truncated or corrupted.  :func:`validate` does the same for a file
that is already open, and :func:`require_valid` turns the issues into one
:class:`InvalidFileError` for the loaders.  :func:`validate_file` also checks the file's
checksum manifest (``prioctl.io.integrity``): a digest that differs, a member it does not
list or lists but the file lacks, a declared size the file cannot hold are issues at the
member's path (a file without a manifest, written before prioctl had one, has none).

Order of the walk, which decides where a dimension symbol is bound (its first use): in
each group the layout's attributes, then its datasets (both in layout order), then its
named groups (layout order), then the groups matching ``pattern_groups`` (in the file's
name order).  Large datasets are read in blocks of at most ``1e6`` elements.

The HDF5 library can crash (SIGSEGV) or loop on some corrupt bytes.  Where it can (Linux,
no other Python threads; else a new Python process), a check therefore runs in a child
that announces each read to the parent (:mod:`prioctl.io.isolation`): a crash, or no
progress for 30 s, becomes an issue at the path being read, and the check is rerun skipping
that read, so the rest of the file is still checked.  ``isolate=False`` checks in this
process.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shlex
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any, cast

import h5py
import numpy as np
import numpy.typing as npt

from prioctl.errors import PrioctlError, UnknownNameError
from prioctl.io import isolation
from prioctl.io.contained import READ_ERRORS
from prioctl.io.integrity import Raw, declared_problem, raw_reader, vlen_problem
from prioctl.io.isolation import Job, Sink, error_text, one_line, run_job

__all__ = [
    "SUPPORTED_FORMATS",
    "InvalidFileError",
    "Issue",
    "file_format",
    "latest_format",
    "layout_problems",
    "load_layout",
    "require_valid",
    "validate",
    "validate_file",
]

FORMAT_ATTRIBUTE = "prioctl_format"
_SCHEMA_PACKAGE = "prioctl_schemas"
_SCHEMA_FILE = re.compile(r"^(?P<kind>[A-Za-z0-9_.-]+)-(?P<version>[0-9]+)\.schema\.json$")
_FORMAT_NAME = re.compile(r"^(?P<kind>[A-Za-z0-9_.-]+)/(?P<version>[0-9]+)$")

#: Most elements read at once from a dataset for the value checks.
_BLOCK_ELEMENTS = 1_000_000
#: Longest value quoted in a message.
_MAX_QUOTE = 80
#: Most reruns of an isolated check after crashes, each skipping one more crashing step.
_MAX_RERUNS = 16

_DTYPE_NAMES = ("float64", "int64", "bool", "string")
_NUMERIC_DTYPES = {"float64": np.dtype("<f8"), "int64": np.dtype("<i8"), "bool": np.dtype(bool)}
_EXPECTED_DTYPE = {
    "float64": "float64 (<f8)",
    "int64": "int64 (<i8)",
    "bool": "bool",
    "string": "a variable-length UTF-8 string",
}


@dataclass(frozen=True)
class Issue:
    """One deviation of a file from its layout.

    Attributes:
        path: the HDF5 path of the object (``/primitives/hit/q``), of an attribute
            (``/primitives/hit/q@unit``, ``/@prioctl_format`` on the root), or ``/`` for a
            problem with the file as a whole.
        message: what is wrong, in one line.
    """

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class InvalidFileError(PrioctlError, ValueError):
    """A prioctl HDF5 file that does not follow its layout.

    Attributes:
        where: the file (or other name) the issues are about.
        issues: every issue found, the first of which is in the message.
    """

    def __init__(self, where: str, issues: Sequence[Issue]) -> None:
        self.where = where
        self.issues = list(issues)
        first = self.issues[0] if self.issues else Issue("/", "invalid file")
        more = len(self.issues) - 1
        tail = f" (and {more} more; run 'prioctl validate {shlex.quote(where)}')" if more else ""
        super().__init__(f"{where}: {first}{tail}")


# --------------------------------------------------------------------------- layouts


def _scan_formats() -> tuple[str, ...]:
    found: list[tuple[str, int]] = []
    for entry in files(_SCHEMA_PACKAGE).iterdir():
        m = _SCHEMA_FILE.match(entry.name)
        if m is not None:
            found.append((m["kind"], int(m["version"])))
    return tuple(f"{kind}/{version}" for kind, version in sorted(found))


#: Every format this prioctl reads, e.g. ``("demos/1",)``, from the shipped layout files.
SUPPORTED_FORMATS: tuple[str, ...] = _scan_formats()


def _parse_format(name: str) -> tuple[str, int] | None:
    m = _FORMAT_NAME.match(name)
    return None if m is None else (m["kind"], int(m["version"]))


def _versions(kind: str) -> list[int]:
    return sorted(v for k, v in filter(None, map(_parse_format, SUPPORTED_FORMATS)) if k == kind)


def _reads(kind: str | None = None) -> str:
    """The formats this prioctl reads (of one kind when given), for messages."""
    names = [f for f in SUPPORTED_FORMATS if kind is None or f.split("/")[0] == kind]
    return ", ".join(names or SUPPORTED_FORMATS)


def latest_format(kind: str) -> str:
    """The newest supported format of a kind.

    Args:
        kind: a format kind such as ``"demos"``, or a full format name (returned as is
            when supported).

    Returns:
        The format name, e.g. ``"demos/1"``.

    Raises:
        UnknownNameError: no supported format is of that kind.
    """
    if kind in SUPPORTED_FORMATS:
        return kind
    versions = _versions(kind)
    if not versions:
        raise UnknownNameError("file format", kind, SUPPORTED_FORMATS)
    return f"{kind}/{versions[-1]}"


def load_layout(fmt: str) -> dict[str, Any]:
    """The layout of a format, parsed from its shipped JSON file.

    Args:
        fmt: a format name such as ``"demos/1"``.

    Returns:
        The layout as a fresh dict (the caller may modify it).

    Raises:
        UnknownNameError: ``fmt`` is not one of :data:`SUPPORTED_FORMATS`.
    """
    if fmt not in SUPPORTED_FORMATS:
        raise UnknownNameError("file format", fmt, SUPPORTED_FORMATS)
    kind, version = fmt.split("/")
    text = files(_SCHEMA_PACKAGE).joinpath(f"{kind}-{version}.schema.json").read_text("utf-8")
    layout: dict[str, Any] = json.loads(text)
    return layout


_TOP_KEYS = {"format", "title", "description", "root"}
_GROUP_KEYS = {
    "description",
    "dims",
    "attributes",
    "datasets",
    "groups",
    "pattern_groups",
    "min_groups",
    "optional",
    "same_keys_as",
    "includes_keys_of",
}
_MEMBER_KEYS = {
    "dtype",
    "shape",
    "optional",
    "const",
    "enum",
    "pattern",
    "minimum",
    "maximum",
    "exclusive_minimum",
    "finite",
    "increasing",
    "unit",
    "description",
}


def layout_problems(layout: Mapping[str, Any]) -> list[str]:
    """Check a layout itself against the vocabulary of ``schemas/README.md``.

    Finds unknown keys (a misspelt ``mininum`` would otherwise be ignored), unknown
    dtypes, bad regexes, shapes that are not lists, dimension symbols that no enclosing
    ``dims`` declares, and a ``same_keys_as`` or ``includes_keys_of`` that is not an
    absolute path.  Keys starting with ``$`` (``$comment``) are allowed anywhere.

    Args:
        layout: a parsed layout.

    Returns:
        One line per problem, each starting with the location in the layout; empty when
        the layout is well formed.
    """
    out: list[str] = []

    def keys(where: str, spec: Mapping[str, Any], allowed: set[str]) -> None:
        for key in spec:
            if key not in allowed and not key.startswith("$"):
                out.append(f"{where}: unknown key {key!r}")

    def member(where: str, spec: Any, dims: set[str], is_dataset: bool) -> None:
        if not isinstance(spec, Mapping):
            out.append(f"{where}: not an object")
            return
        keys(where, spec, _MEMBER_KEYS)
        if spec.get("dtype") not in _DTYPE_NAMES:
            out.append(f"{where}: dtype {spec.get('dtype')!r} is not one of {_DTYPE_NAMES}")
        shape = spec.get("shape")
        if shape is None and is_dataset:
            out.append(f"{where}: a dataset needs a shape")
        if shape is not None:
            if not isinstance(shape, list):
                out.append(f"{where}: shape must be a list")
            else:
                for s in shape:
                    if isinstance(s, str) and s not in dims:
                        out.append(f"{where}: dimension {s!r} is declared by no enclosing dims")
                    elif not (s is None or isinstance(s, str | int)) or isinstance(s, bool):
                        out.append(f"{where}: shape entry {s!r} is not an int, string or null")
        if "pattern" in spec:
            try:
                re.compile(spec["pattern"])
            except (re.error, TypeError) as exc:
                out.append(f"{where}: pattern {spec['pattern']!r} does not compile ({exc})")
        if "enum" in spec and not isinstance(spec["enum"], list):
            out.append(f"{where}: enum must be a list")

    def group(where: str, spec: Any, dims: set[str]) -> None:
        if not isinstance(spec, Mapping):
            out.append(f"{where}: not an object")
            return
        keys(where, spec, _GROUP_KEYS)
        dims = dims | set(spec.get("dims", []))
        for name, sub in spec.get("attributes", {}).items():
            member(f"{where}/attributes/{name}", sub, dims, is_dataset=False)
        for name, sub in spec.get("datasets", {}).items():
            member(f"{where}/datasets/{name}", sub, dims, is_dataset=True)
        for name, sub in spec.get("groups", {}).items():
            group(f"{where}/groups/{name}", sub, dims)
        for pattern, sub in spec.get("pattern_groups", {}).items():
            try:
                re.compile(pattern)
            except re.error as exc:
                out.append(f"{where}/pattern_groups: {pattern!r} does not compile ({exc})")
            group(f"{where}/pattern_groups/{pattern}", sub, dims)
        for rule in ("same_keys_as", "includes_keys_of"):
            ref = spec.get(rule)
            if ref is not None and not (isinstance(ref, str) and ref.startswith("/")):
                out.append(f"{where}: {rule} {ref!r} is not an absolute HDF5 path")

    keys("layout", layout, _TOP_KEYS)
    fmt = layout.get("format")
    if not (isinstance(fmt, str) and _parse_format(fmt)):
        out.append(f"layout: format {fmt!r} is not NAME/VERSION")
    if "root" not in layout:
        out.append("layout: no root")
    else:
        group("root", layout["root"], set())
    return out


# --------------------------------------------------------------------------- messages


def _quote(value: object) -> str:
    if isinstance(value, bytes | np.bytes_):
        value = bytes(value).decode("utf-8", errors="replace")
    if isinstance(value, str | np.str_):
        text = repr(str(value))
        return text if len(text) <= _MAX_QUOTE else text[: _MAX_QUOTE - 4] + "...'"
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, np.integer):
        return str(int(value))
    if isinstance(value, np.floating | float):
        return _float(float(value))
    return one_line(repr(value))[:_MAX_QUOTE]


def _float(x: float) -> str:
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


def _shape_text(shape: Sequence[object]) -> str:
    items = ["*" if s is None else str(s) for s in shape]
    return "(" + items[0] + ",)" if len(items) == 1 else "(" + ", ".join(items) + ")"


def _index_text(index: tuple[int, ...]) -> str:
    return str(index[0]) if len(index) == 1 else _shape_text(index)


def _at(index: tuple[int, ...]) -> str:
    return f" at index {_index_text(index)}" if index else ""


def _more(count: int) -> str:
    return f" (and {count - 1} more)" if count > 1 else ""


def _describe_dtype(dt: np.dtype[Any]) -> str:
    info = h5py.check_string_dtype(dt)
    if info is not None:
        if info.length is None:
            return f"variable-length {info.encoding} string"
        return f"fixed-length {info.encoding} string of {info.length} bytes"
    if h5py.check_vlen_dtype(dt) is not None:
        return "variable-length sequence"
    if dt.names:
        return f"compound {dt.str}"
    if dt.kind == "b":
        return "bool"
    order = ", big-endian" if dt.byteorder == ">" else ""
    return f"{dt.name} ({dt.str}{order})"


def _dtype_problem(dt: np.dtype[Any], want: str) -> str | None:
    if want == "string":
        info = h5py.check_string_dtype(dt)
        ok = info is not None and info.length is None
    elif want in _NUMERIC_DTYPES:
        ok = dt == _NUMERIC_DTYPES[want] and dt.str == _NUMERIC_DTYPES[want].str
    else:
        return None  # not a vocabulary dtype: layout_problems reports it
    return None if ok else f"dtype {_describe_dtype(dt)}, expected {_EXPECTED_DTYPE[want]}"


def _expected(spec: Mapping[str, Any]) -> str:
    dtype = spec.get("dtype", "?")
    shape = spec.get("shape")
    return dtype if not shape else f"{dtype}, shape {_shape_text(shape)}"


def _reader_version() -> str:
    from prioctl import __version__

    return __version__


def _unsupported_format(value: str, expected: str | None = None) -> str:
    """Why a file whose ``prioctl_format`` is ``value`` cannot be read (as ``expected``)."""
    parsed = _parse_format(value)
    want = f" (expected {expected!r})" if expected else f" (this prioctl reads {_reads()})"
    if parsed is None:
        return f"{_quote(value)} is not a prioctl format name NAME/VERSION{want}"
    kind, version = parsed
    if expected is not None:
        exp = _parse_format(expected)
        if exp is not None and exp[0] != kind:
            return f"this is a {value} file, expected a {expected} file"
    versions = _versions(kind)
    if not versions:
        return f"unknown format {value!r}{want}"
    if version > versions[-1]:
        return (
            f"format {value} is newer than this prioctl ({_reader_version()}), which reads "
            f"{_reads(kind)}; upgrade prioctl to read this file"
        )
    if expected is not None:
        return f"format {value}, expected {expected}"
    return f"unknown version {value}; this prioctl reads {_reads(kind)}"


# --------------------------------------------------------------------------- walking


@dataclass
class _Scope:
    """Dimension symbols declared by one group instance, and their bindings."""

    declared: frozenset[str]
    parent: _Scope | None
    bound: dict[str, tuple[int, str]] = field(default_factory=dict)

    def owner(self, symbol: str) -> _Scope:
        """The nearest enclosing scope declaring ``symbol`` (the outermost if none does)."""
        scope = self
        while symbol not in scope.declared and scope.parent is not None:
            scope = scope.parent
        return scope


def _blocks(shape: tuple[int, ...], limit: int) -> Iterator[tuple[slice, ...]]:
    """Selections covering an array of ``shape`` with at most ``limit`` elements each."""
    if not shape:
        yield ()
        return
    inner = math.prod(shape[1:])
    rest = tuple(slice(0, n) for n in shape[1:])
    if inner <= limit:
        step = max(1, limit // max(inner, 1))
        for start in range(0, shape[0], step):
            yield (slice(start, min(start + step, shape[0])), *rest)
    else:
        for i in range(shape[0]):
            for sub in _blocks(shape[1:], limit):
                yield (slice(i, i + 1), *sub)


def _text(value: object) -> str:
    if isinstance(value, bytes | np.bytes_):
        return bytes(value).decode("utf-8", errors="replace")
    return str(value)


class _Values:
    """Streaming value checks of one attribute or dataset, fed block by block."""

    def __init__(self, spec: Mapping[str, Any]) -> None:
        self.spec = spec
        # constraint -> [count, first index, first value, previous value]
        self.found: dict[str, list[Any]] = {}
        self.previous: Any = None
        self.pattern = re.compile(spec["pattern"]) if "pattern" in spec else None

    def _record(
        self, key: str, count: int, index: tuple[int, ...], value: Any, before: Any = None
    ) -> None:
        entry = self.found.get(key)
        if entry is None:
            self.found[key] = [count, index, value, before]
        else:
            entry[0] += count

    def _mask(
        self, key: str, bad: npt.NDArray[np.bool_], block: npt.NDArray[Any], offset: tuple[int, ...]
    ) -> None:
        count = int(np.count_nonzero(bad))
        if count == 0:
            return
        local: tuple[int, ...] = ()
        if bad.ndim:
            flat = int(np.argmax(bad.reshape(-1)))
            local = tuple(int(i) for i in np.unravel_index(flat, bad.shape))
        index = tuple(i + o for i, o in zip(local, offset, strict=True))
        self._record(key, count, index, block[local])

    def feed_numbers(self, block: npt.NDArray[Any], offset: tuple[int, ...]) -> None:
        """Check one block of a numeric (int, float or bool) array."""
        spec = self.spec
        if block.size == 0:
            return
        if spec.get("finite") and block.dtype.kind == "f":
            self._mask("finite", ~np.isfinite(block), block, offset)
        if "minimum" in spec:
            self._mask("minimum", block < spec["minimum"], block, offset)
        if "maximum" in spec:
            self._mask("maximum", block > spec["maximum"], block, offset)
        if "exclusive_minimum" in spec:
            self._mask("exclusive_minimum", block <= spec["exclusive_minimum"], block, offset)
        if "const" in spec:
            self._mask("const", block != spec["const"], block, offset)
        if "enum" in spec:
            self._mask("enum", ~np.isin(block, spec["enum"]), block, offset)
        if spec.get("increasing") and block.ndim == 1:
            start = offset[0]
            seq = block if self.previous is None else np.concatenate(([self.previous], block))
            first = start if self.previous is None else start - 1
            bad = ~(seq[1:] > seq[:-1])
            count = int(np.count_nonzero(bad))
            if count:
                k = int(np.argmax(bad))
                self._record("increasing", count, (first + k + 1,), seq[k + 1], seq[k])
            self.previous = block[-1]

    def feed_strings(self, block: npt.NDArray[Any], offset: tuple[int, ...]) -> None:
        """Check one block of a string array (elements str or bytes)."""
        spec = self.spec
        for local in np.ndindex(block.shape):
            raw = block[local]
            index = tuple(i + o for i, o in zip(local, offset, strict=True))
            value = _text(raw)
            if isinstance(raw, str):
                try:
                    value.encode("utf-8")
                except UnicodeEncodeError:
                    self._record("utf8", 1, index, value)
            if "const" in spec and value != spec["const"]:
                self._record("const", 1, index, value)
            if "enum" in spec and value not in spec["enum"]:
                self._record("enum", 1, index, value)
            if self.pattern is not None and self.pattern.fullmatch(value) is None:
                self._record("pattern", 1, index, value)

    def messages(self) -> list[str]:
        """One message per violated constraint (:data:`_VALUE_MESSAGES`), naming the first
        bad element."""
        spec = self.spec
        const = _quote(spec["const"]) if "const" in spec else ""
        valid = ", ".join(_quote(e) for e in spec.get("enum", ()))
        out: list[str] = []
        for key, (count, index, value, before) in self.found.items():
            fields = {"v": _quote(value), "at": _at(index), "more": _more(count)}
            fields.update(const=const, valid=valid, before=_quote(before))
            out.append(_VALUE_MESSAGES[key].format(spec=spec, **fields))
        return out


_VALUE_MESSAGES = {
    "finite": "not finite: {v}{at}{more}",
    "minimum": "below the minimum {spec[minimum]}: {v}{at}{more}",
    "maximum": "above the maximum {spec[maximum]}: {v}{at}{more}",
    "exclusive_minimum": "not above the exclusive minimum {spec[exclusive_minimum]}: {v}{at}{more}",
    "const": "{v}{at} is not the constant {const}{more}",
    "enum": "{v}{at} is not one of {valid}{more}",
    "pattern": "{v}{at} does not match the pattern {spec[pattern]}{more}",
    "utf8": "not valid UTF-8{at}{more}",
    "increasing": "not strictly increasing: {v}{at} follows {before}{more}",
}
"""The message of each value constraint a dataset or attribute violates: ``v`` the first
bad value, ``at`` its index, ``more`` how many more, ``spec`` the layout's member."""


def _has_value_checks(spec: Mapping[str, Any]) -> bool:
    keys = ("const", "enum", "pattern", "minimum", "maximum", "exclusive_minimum")
    return any(k in spec for k in keys) or bool(spec.get("finite") or spec.get("increasing"))


def _join(group_path: str, name: str) -> str:
    return group_path.rstrip("/") + "/" + name


class _Walker:
    """One validation pass over an open file or group."""

    def __init__(self, root: Any, layout: Mapping[str, Any], sink: Sink) -> None:
        self.root = root
        self.layout = layout
        self.sink = sink
        self.format: str | None = layout.get("format")
        self.file_size: int | None = None
        self.raw: Raw | None = None
        with contextlib.suppress(*READ_ERRORS):
            self.file_size = int(root.file.id.get_filesize())
            self.raw = raw_reader(root.file)

    def add(self, path: str, message: str) -> None:
        self.sink.add(path, one_line(message))

    def step(self, kind: str, path: str) -> bool:
        return self.sink.step(kind, path)

    def unreadable(self, path: str, exc: BaseException) -> None:
        self.add(path, f"cannot read: {error_text(exc)}")

    def dtype(self, path: str, dt: np.dtype[Any], spec: Mapping[str, Any]) -> str:
        """Check a member's dtype against its layout's; the dtype the layout names."""
        want: str = spec.get("dtype", "")
        problem = _dtype_problem(dt, want)
        if problem:
            self.add(path, problem)
        return want

    # ---- members

    def member(self, grp: Any, name: str, path: str) -> tuple[str, Any]:
        """Look a child up: ("missing" | "error" | "dataset" | "group" | "other", object)."""
        if not self.step("member", path):
            return "error", None
        try:
            link = grp.get(name, getlink=True)
        except READ_ERRORS as exc:
            self.unreadable(path, exc)
            return "error", None
        if link is None:
            return "missing", None
        try:
            obj = grp[name]
        except READ_ERRORS as exc:
            if isinstance(link, h5py.SoftLink):
                self.add(path, f"dangling soft link to {link.path}")
            elif isinstance(link, h5py.ExternalLink):
                self.add(path, f"unresolvable external link to {link.filename}:{link.path}")
            else:
                self.unreadable(path, exc)
            return "error", None
        if isinstance(obj, h5py.Dataset):
            return "dataset", obj
        if isinstance(obj, h5py.Group):
            return "group", obj
        return "other", obj

    # ---- shapes

    def shape(self, path: str, actual: tuple[int, ...], spec: Sequence[Any], scope: _Scope) -> None:
        if len(actual) != len(spec):
            values = []
            for s in spec:
                if isinstance(s, str):
                    owner = scope.owner(s)
                    values.append(owner.bound[s][0] if s in owner.bound else s)
                else:
                    values.append(s)
            self.add(path, self._shape_message(actual, spec, values, []))
            return
        values, bad = [], []
        for size, s in zip(actual, spec, strict=True):
            if isinstance(s, str):
                owner = scope.owner(s)
                if s not in owner.bound:
                    owner.bound[s] = (size, path)
                bound = owner.bound[s]
                values.append(bound[0])
                if bound[0] != size:
                    bad.append(f"{s} was bound by {bound[1]}")
            else:
                values.append(s)
                if s is not None and s != size:
                    bad.append("")
        if bad:
            self.add(path, self._shape_message(actual, spec, values, [b for b in bad if b]))

    @staticmethod
    def _shape_message(
        actual: tuple[int, ...], spec: Sequence[Any], values: Sequence[Any], why: Sequence[str]
    ) -> str:
        text = f"shape {_shape_text(actual)} does not match {_shape_text(spec)}"
        if any(isinstance(s, str) for s in spec):
            text += f" = {_shape_text(values)}"
        if why:
            text += "; " + ", ".join(dict.fromkeys(why))
        return text

    # ---- attributes

    def attribute(
        self, grp: Any, gpath: str, name: str, spec: Mapping[str, Any], scope: _Scope
    ) -> None:
        path = f"{gpath}@{name}"
        if not self.step("attribute", path):
            return
        try:
            present = name in grp.attrs
        except READ_ERRORS as exc:
            self.unreadable(path, exc)
            return
        if not present:
            if not spec.get("optional"):
                self.add(path, f"missing required attribute ({_expected(spec)})")
            return
        try:
            aid = grp.attrs.get_id(name)
            dt, shape = aid.dtype, aid.shape
        except READ_ERRORS as exc:
            self.unreadable(path, exc)
            return
        if shape is None:
            self.add(path, f"empty attribute (null dataspace), expected {_expected(spec)}")
            return
        too_big = declared_problem(shape, dt, file_size=self.file_size)
        if too_big is not None:
            self.add(path, too_big)
            return
        want = self.dtype(path, dt, spec)
        self.shape(path, tuple(int(n) for n in shape), spec.get("shape", []), scope)
        try:
            value = np.asarray(grp.attrs[name])
        except READ_ERRORS as exc:
            self.unreadable(path, exc)
            return
        is_format = scope.parent is None and name == FORMAT_ATTRIBUTE and self.format is not None
        if is_format:
            spec = {k: v for k, v in spec.items() if k != "const"}
        self.values(path, spec, want, value, (0,) * value.ndim)
        if is_format and self.format is not None and value.shape == ():
            text = _text(value[()])
            if text != self.format:
                self.add(path, _unsupported_format(text, self.format))

    def values(
        self,
        path: str,
        spec: Mapping[str, Any],
        want: str,
        block: npt.NDArray[Any],
        offset: tuple[int, ...],
    ) -> None:
        """Value checks of an attribute read whole."""
        checks = _Values(spec)
        self._feed(checks, want, block, offset)
        for message in checks.messages():
            self.add(path, message)

    @staticmethod
    def _feed(checks: _Values, want: str, block: npt.NDArray[Any], offset: tuple[int, ...]) -> None:
        kind = block.dtype.kind
        if want == "string" and (kind in "OSU"):
            checks.feed_strings(block, offset)
        elif want in _NUMERIC_DTYPES and kind in "biuf":
            checks.feed_numbers(block, offset)

    # ---- datasets

    def dataset(
        self, path: str, status: str, obj: Any, spec: Mapping[str, Any], scope: _Scope
    ) -> None:
        if status == "missing":
            if not spec.get("optional"):
                self.add(path, f"missing required dataset ({_expected(spec)})")
            return
        if status == "group":
            self.add(path, "expected a dataset, found a group")
            return
        if status == "other":
            self.add(path, "expected a dataset, found a named datatype")
            return
        if status != "dataset" or not self.step("dataset", path):
            return
        try:
            dt, shape = obj.dtype, obj.shape
        except READ_ERRORS as exc:
            self.unreadable(path, exc)
            return
        want = self.dtype(path, dt, spec)
        if shape is None:
            self.add(path, f"empty dataset (null dataspace), expected {_expected(spec)}")
        elif "shape" in spec:
            self.shape(path, tuple(int(n) for n in shape), spec["shape"], scope)
        if "unit" in spec:
            self.unit(obj, path, spec["unit"])
        if shape is None:
            return
        if want == "string" or _has_value_checks(spec):
            self.dataset_values(obj, path, spec, want, tuple(int(n) for n in shape), dt)

    def unit(self, obj: Any, path: str, unit: str) -> None:
        upath = f"{path}@unit"
        if not self.step("attribute", upath):
            return
        try:
            present = "unit" in obj.attrs
            value = obj.attrs["unit"] if present else None
        except READ_ERRORS as exc:
            self.unreadable(upath, exc)
            return
        if not present:
            self.add(upath, f"missing unit attribute, expected {unit!r}")
            return
        if isinstance(value, str | bytes | np.str_ | np.bytes_):
            if _text(value) != unit:
                self.add(upath, f"unit is {_quote(value)}, expected {unit!r}")
        else:
            self.add(upath, f"unit must be the string {unit!r}, got {_quote(value)}")

    def _implausible(self, obj: Any, path: str, shape: tuple[int, ...], dt: np.dtype[Any]) -> bool:
        """Whether the dataset claims far more data than the file can hold (corrupt header)."""
        nbytes = math.prod(shape) * max(dt.itemsize, 1)
        if nbytes <= 1 << 24:
            return False
        try:
            chunked = obj.chunks is not None
            stored = int(obj.id.get_storage_size())
        except READ_ERRORS as exc:
            self.unreadable(path, exc)
            return True
        limit = 1100 * stored if chunked else (self.file_size or 0) + (1 << 20)
        if nbytes > limit:
            self.add(
                path,
                f"claims {nbytes} bytes of data but {stored} bytes are stored; "
                "the file is corrupt or was not completely written",
            )
            return True
        problem = declared_problem(shape, dt, file_size=None)  # the memory budget
        if problem is not None:
            self.add(path, problem)
            return True
        return False

    def dataset_values(
        self,
        obj: Any,
        path: str,
        spec: Mapping[str, Any],
        want: str,
        shape: tuple[int, ...],
        dt: np.dtype[Any],
    ) -> None:
        is_text = h5py.check_string_dtype(dt) is not None
        if want == "string" and not is_text:
            return
        if want in _NUMERIC_DTYPES and dt.kind not in "biuf":
            return
        if self._implausible(obj, path, shape, dt) or not self.step("values", path):
            return
        if is_text and self.raw is not None and self.file_size is not None:
            try:
                too_long = vlen_problem(obj, self.raw, self.file_size)
            except READ_ERRORS as exc:
                self.unreadable(path, exc)
                return
            if too_long is not None:
                self.add(path, too_long)
                return
        checks = _Values(spec)
        reader = obj.asstr() if is_text else obj
        for sel in _blocks(shape, _BLOCK_ELEMENTS):
            self.sink.send({"alive": True})
            try:
                block = np.asarray(reader[sel])
            except UnicodeDecodeError as exc:
                start = tuple(int(s.start) for s in sel)
                where = f" in the block from index {_index_text(start)}" if start else ""
                self.add(path, f"not valid UTF-8{where}: {exc.reason}")
                break
            except READ_ERRORS as exc:
                self.unreadable(path, exc)
                break
            self._feed(checks, want, block, tuple(s.start for s in sel))
        for message in checks.messages():
            self.add(path, message)

    # ---- groups

    def group(self, grp: Any, gpath: str, spec: Mapping[str, Any], parent: _Scope | None) -> None:
        scope = _Scope(frozenset(spec.get("dims", [])), parent)
        members: dict[str, tuple[str, Any]] = {}

        def lookup(name: str) -> tuple[str, Any]:
            if name not in members:
                members[name] = self.member(grp, name, _join(gpath, name))
            return members[name]

        for name, aspec in spec.get("attributes", {}).items():
            self.attribute(grp, gpath, name, aspec, scope)
        datasets: Mapping[str, Any] = spec.get("datasets", {})
        for name, dspec in datasets.items():
            status, obj = lookup(name)
            self.dataset(_join(gpath, name), status, obj, dspec, scope)
        named: Mapping[str, Any] = spec.get("groups", {})
        for name, gspec in named.items():
            path = _join(gpath, name)
            status, obj = lookup(name)
            if status == "missing":
                if not gspec.get("optional"):
                    self.add(path, "missing required group")
            elif status in ("dataset", "other"):
                found = "dataset" if status == "dataset" else "named datatype"
                self.add(path, f"expected a group, found a {found}")
            elif status == "group":
                self.group(obj, path, gspec, scope)
        try:
            names: list[str] | None = [str(n) for n in grp] if self.step("list", gpath) else None
        except READ_ERRORS as exc:
            self.add(gpath, f"cannot list the members: {error_text(exc)}")
            names = None
        if names is None:
            return
        patterns: Mapping[str, Any] = spec.get("pattern_groups", {})
        child_groups: list[str] = []
        for name in names:
            if name in datasets and lookup(name)[0] == "group":
                continue  # reported as "expected a dataset"
            status, obj = lookup(name)
            if status != "group":
                continue
            child_groups.append(name)
            if name in named:
                continue
            path = _join(gpath, name)
            for pattern, gspec in patterns.items():
                if re.fullmatch(pattern, name):
                    self.group(obj, path, gspec, scope)
                    break
            else:
                self.add(path, self._unexpected(gpath, named, patterns))
        if "min_groups" in spec and len(child_groups) < spec["min_groups"]:
            n = len(child_groups)
            self.add(
                gpath,
                f"has {n} child group{'s' * (n != 1)}, expected at least {spec['min_groups']}",
            )
        if "same_keys_as" in spec:
            self.keys_of(gpath, child_groups, spec["same_keys_as"], exact=True)
        if "includes_keys_of" in spec:
            self.keys_of(gpath, child_groups, spec["includes_keys_of"], exact=False)

    @staticmethod
    def _unexpected(gpath: str, named: Mapping[str, Any], patterns: Mapping[str, Any]) -> str:
        options = [repr(n) for n in named] + [f"the pattern {p}" for p in patterns]
        if not options:
            return f"unexpected group: {gpath} holds no groups"
        return f"unexpected group: the name matches none of {', '.join(options)}"

    def keys_of(self, gpath: str, mine: list[str], ref: str, *, exact: bool) -> None:
        """``same_keys_as`` (``exact``) or ``includes_keys_of``: compare child-group names."""
        base = self.root.name if isinstance(self.root.name, str) else "/"
        target = ref if base == "/" else base.rstrip("/") + ref
        if not self.step("list", target):
            return
        try:
            other = self.root[ref.strip("/")] if ref.strip("/") else self.root
            if not isinstance(other, h5py.Group):
                return  # reported where that group is checked
            theirs = [str(n) for n in other if other.get(n, getclass=True) is h5py.Group]
        except READ_ERRORS:
            return  # reported where that group is checked
        rule = f"{gpath} must hold {'the same groups as' if exact else 'every group of'} {target}"
        for name in theirs:
            if name not in mine:
                self.add(_join(gpath, name), f"missing group: {rule}, which has {name!r}")
        for name in mine:
            if exact and name not in theirs:
                self.add(_join(gpath, name), f"unexpected group: {rule}, which has no {name!r}")


# --------------------------------------------------------------------------- isolation


def _isolated(
    job: Job, isolate: bool, spawn: isolation.Spawn | None = None
) -> tuple[list[Issue], object]:
    """Run a check, in a child process when possible (:mod:`prioctl.io.isolation`), so
    that a crash or a hang of the HDF5 library on a corrupt file becomes an issue at the
    path being read.

    After a crash the check is run again, skipping the steps that crashed (each one an
    issue), at most :data:`_MAX_RERUNS` times.

    Returns:
        The issues and the job's result (``None`` when it did not finish).
    """
    if not (isolate and isolation._can_isolate(spawn)):
        return _in_process(job)
    skip: dict[str, tuple[str, str]] = {}
    for _ in range(_MAX_RERUNS + 1):
        finished, found, result, last, stop = isolation._run_child(job, skip, spawn)
        issues = [Issue(*issue) for issue in found]
        if finished:
            return issues, result
        if not stop.started:
            return _in_process(job)
        why = _stop_text(stop)
        key, path = last if last is not None else ("open /", "/")
        if key in skip:
            break
        skip[key] = (path, why)
    else:
        gave_up = Issue("/", f"gave up after {_MAX_RERUNS + 1} crashes of the HDF5 library")
        return [*issues, Issue(path, why), gave_up], None
    return [*issues, Issue(path, why)], None


def _in_process(job: Job) -> tuple[list[Issue], object]:
    """Run a check in this process (no child is possible)."""
    sink = Sink({})
    result = run_job(job, sink)  # as in a child: a damaged file never raises
    return [Issue(*issue) for issue in sink.issues], result


def _stop_text(stop: Any) -> str:
    """Why a check in a child did not finish (``isolation._Stop``), as an issue says it."""
    if stop.stalled:
        return (
            f"reading it made no progress for {isolation._STALL_SECONDS:g} s (the HDF5 "
            "library is stuck on corrupt data); skipped"
        )
    if stop.signal is not None:
        return (
            f"reading it crashed the HDF5 library ({isolation._signal_name(stop.signal)}); "
            "the file is corrupt here"
        )
    return f"the validating process stopped with status {stop.code}"


def _validate_file_job(args: Mapping[str, Any], data: bytes | None) -> Callable[[Sink], object]:
    p, expect = Path(str(args["path"])), args.get("expect")

    def job(sink: Sink) -> None:
        _with_file(p, sink, lambda h5: _check_open(h5, expect, sink))

    return job


def _file_format_job(args: Mapping[str, Any], data: bytes | None) -> Callable[[Sink], object]:
    p = Path(str(args["path"]))

    def job(sink: Sink) -> str | None:
        return cast("str | None", _with_file(p, sink, lambda h5: _read_format(h5, sink)[0]))

    return job


# --------------------------------------------------------------------------- public checks


def _reach(h5: Any, sink: Sink) -> bool:
    """Add an issue for every object of ``h5`` that reaches outside the file
    (:func:`prioctl.io.contained.reach_problems`, from metadata alone); whether any did
    (then nothing of the file is read)."""
    from prioctl.io.contained import reach_problems

    problems = reach_problems(h5, announce=lambda path: sink.step("reach", path))
    for problem in problems:
        sink.add(problem.path, problem.message)
    return bool(problems)


def _walk(h5: Any, layout: Mapping[str, Any], sink: Sink, *, reach: bool = True) -> None:
    if reach and _reach(h5, sink):
        return
    walker = _Walker(h5, layout, sink)
    try:
        gpath = str(h5.name) if h5.name else "/"
    except READ_ERRORS:
        gpath = "/"
    walker.group(h5, gpath, layout.get("root", {}), None)


def validate(
    h5: h5py.File | h5py.Group, layout: Mapping[str, Any], *, isolate: bool = True
) -> list[Issue]:
    """Every deviation of an open file (or group) from a layout.

    Issue paths are the objects' HDF5 paths; the paths of ``same_keys_as`` and
    ``includes_keys_of`` are taken relative to ``h5``.  When the layout names a
    ``format``, a different root ``prioctl_format`` (another kind, a newer version) is
    reported with what this prioctl reads.

    Args:
        h5: the open file or group whose contents the layout's ``root`` describes.
        layout: a layout from :func:`load_layout`.
        isolate: read in a forked child process where possible (Linux, no other Python
            threads), so that a crash or hang of the HDF5 library on corrupt bytes is an
            issue rather than the end of this process.

    Returns:
        The issues in walk order; empty when the file follows the layout.
    """
    return _isolated(lambda sink: _walk(h5, layout, sink), isolate)[0]


def require_valid(
    h5: h5py.File | h5py.Group, layout: Mapping[str, Any], *, where: str, isolate: bool = True
) -> None:
    """Raise unless an open file follows a layout.

    Args:
        h5: the open file or group.
        layout: a layout from :func:`load_layout`.
        where: the file name for the message.
        isolate: as for :func:`validate`.

    Raises:
        InvalidFileError: with the first issue and how many more there are.
    """
    issues = validate(h5, layout, isolate=isolate)
    if issues:
        raise InvalidFileError(where, issues)


def _open_problem(path: Path, exc: OSError) -> str:
    text = one_line(exc)
    if isinstance(exc, FileNotFoundError):
        return f"no such file {str(path)!r}"
    if isinstance(exc, IsADirectoryError) or path.is_dir():
        return f"{str(path)!r} is a directory, not a file"
    if isinstance(exc, PermissionError):
        return f"permission denied reading {str(path)!r}"
    m = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", text)
    if m:
        return (
            f"truncated HDF5 file: {m[1]} of {m[2]} bytes "
            "(an interrupted write or an incomplete copy)"
        )
    if "signature not found" in text:
        try:
            size = path.stat().st_size
        except OSError:
            size = -1
        if size == 0:
            return "empty file (0 bytes), not an HDF5 file"
        return "not an HDF5 file (no HDF5 signature)"
    return f"cannot open as HDF5: {error_text(exc)}"


def _read_format(h5: Any, sink: Sink) -> tuple[str | None, Issue | None]:
    path = f"/@{FORMAT_ATTRIBUTE}"
    if not sink.step("format", path):
        return None, None
    try:
        if FORMAT_ATTRIBUTE not in h5.attrs:
            msg = f"missing: not a prioctl file (this prioctl reads {_reads()})"
            return None, Issue(path, msg)
        value = h5.attrs[FORMAT_ATTRIBUTE]
    except READ_ERRORS as exc:
        return None, Issue(path, f"cannot read: {error_text(exc)}")
    if isinstance(value, str | bytes | np.str_ | np.bytes_):
        return _text(value), None
    got = _quote(value)
    return None, Issue(path, f"must be a string such as {SUPPORTED_FORMATS[0]!r}, got {got}")


def _check_open(h5: Any, expect: str | None, sink: Sink) -> None:
    path = f"/@{FORMAT_ATTRIBUTE}"
    expected = latest_format(expect) if expect else None
    value, problem = _read_format(h5, sink)
    parsed = _parse_format(value) if value is not None else None
    if expect is not None and parsed is not None:
        other_kind = parsed[0] != expect.split("/")[0]
        other_version = "/" in expect and value != expect and value in SUPPORTED_FORMATS
        if other_kind or other_version:
            sink.add(path, f"this is a {value} file, expected a {expect} file")
            return
    if _reach(h5, sink):
        return  # nothing of a file that reaches outside itself is read
    if value is not None and value in SUPPORTED_FORMATS:
        _walk(h5, load_layout(value), sink, reach=False)
        _check_integrity(h5, sink)
    elif expected is not None and parsed is None:
        _walk(h5, load_layout(expected), sink, reach=False)  # reports the bad format itself
    elif problem is not None:
        sink.add(problem.path, problem.message)
    elif value is not None:
        sink.add(path, _unsupported_format(value))


def _check_integrity(h5: Any, sink: Sink) -> None:
    """The issues of the file's checksum manifest (``prioctl.io.integrity``): digests that
    differ, members it does not list or lists but the file lacks, declared sizes the file
    cannot hold.  A file without a manifest (written before prioctl had one) has none."""
    from prioctl.io import integrity

    before = integrity._STEP
    integrity._STEP = lambda path: sink.step("digest", path)
    try:
        try:
            checker = integrity.Checker(h5)
            problems = [] if checker.manifest is None else checker.problems()
        except integrity._BadFileError as exc:
            problems = [exc.problem]
    finally:
        integrity._STEP = before
    for problem in problems:
        if problem.message:  # an empty one: a read skipped after a crash, reported there
            sink.add(problem.path, problem.message)


def _with_file(path: Path, sink: Sink, use: Callable[[Any], object]) -> object:
    """Open ``path`` read-only, ``use`` it and close it; failures are issues at ``/``."""
    if not sink.step("open", "/"):
        return None
    from prioctl.io.h5open import not_a_regular_file

    odd = not_a_regular_file(path)
    if odd is not None and not path.is_dir():  # a folder: _open_problem says so
        sink.add("/", odd.removeprefix(f"{path} is "))
        return None
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        sink.add("/", _open_problem(path, exc))
        return None
    except READ_ERRORS as exc:
        sink.add("/", f"cannot open as HDF5: {error_text(exc)}")
        return None
    try:
        return use(h5)
    finally:
        if sink.step("close", "/"):
            try:
                h5.close()
            except READ_ERRORS as exc:
                sink.add("/", f"cannot close: {error_text(exc)}")


def validate_file(
    path: str | os.PathLike[str], *, expect: str | None = None, isolate: bool = True
) -> list[Issue]:
    """Every deviation of a file from the layout its ``prioctl_format`` names.

    Never raises for a bad file: a missing, unreadable, non-HDF5, truncated or corrupted
    file, a missing or odd ``prioctl_format``, a newer or unknown format are all issues.

    Args:
        path: the HDF5 file, opened read-only.
        expect: a format kind (``"demos"``) or name (``"demos/1"``) the file must be; a
            file of another kind is one issue, and a file without a usable
            ``prioctl_format`` is checked against that kind's newest layout.
        isolate: as for :func:`validate`: a crash or hang of the HDF5 library is an issue
            at the path being read, and the rest of the file is still checked.

    Returns:
        The issues (path ``/`` for the file as a whole); empty when the file is valid.

    Raises:
        UnknownNameError: ``expect`` names no supported format (a caller's mistake).
    """
    if expect is not None:
        latest_format(expect)
    args = {"path": str(Path(path)), "expect": expect}
    how = isolation.Spawn(f"{__name__}:_validate_file_job", args)
    return _isolated(_validate_file_job(args, None), isolate, how)[0]


def file_format(path: str | os.PathLike[str], *, isolate: bool = True) -> str | None:
    """The ``prioctl_format`` of a file, or ``None`` when it cannot be read as a string.

    Args:
        path: the HDF5 file, opened read-only.
        isolate: as for :func:`validate`.

    Returns:
        The format name as stored (not necessarily a supported one).
    """
    args = {"path": str(Path(path))}
    how = isolation.Spawn(f"{__name__}:_file_format_job", args)
    result = _isolated(_file_format_job(args, None), isolate, how)[1]
    return result if isinstance(result, str) else None
