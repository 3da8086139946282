"""Logs as named columns: CSV and NPZ files, read and written.

A log is a table of samples with these columns (SI units: s, rad, rad/s, rad/s², N m):

========================  =========================================================
``t``                     time [s], strictly increasing
``q_<joint>``             joint position [rad], one column per joint (required)
``qd_<joint>``            joint velocity [rad/s] (optional, all joints or none)
``qdd_<joint>``           commanded joint acceleration [rad/s²] (optional, likewise)
``tau_<joint>``           applied joint torque [N m] (optional, likewise)
``xdd_<prim>.<comp>``     desired task acceleration of a primitive's component,
                          when the controller logged it (optional; otherwise the
                          measured task acceleration is used)
========================  =========================================================

A CSV file has one header line naming the columns, then one line per sample; lines
starting with ``#`` are comments.  An NPZ file holds one 1-D array per column, under the
column's name (read with ``allow_pickle=False``).  Columns of other names are ignored,
with a warning.  Readers check only the file's form; :func:`~prioctl.io.logs.check_log`
then checks the numbers (finite, time increasing) and names the sample where a check fails.
"""

from __future__ import annotations

import csv
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.io.logs.joint_log import JOINT_FIELDS, JointLog, LogError, _default_where

if TYPE_CHECKING:
    import os

    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

__all__ = ["from_columns", "read_csv", "read_npz", "write_csv", "write_npz"]


def from_columns(
    columns: Mapping[str, FloatArray],
    *,
    path: Path,
    fmt: str,
    where: Callable[[int], str] = _default_where,
) -> JointLog:
    """Build a log from named 1-D columns of equal length (the CSV/NPZ form)."""
    if "t" not in columns:
        raise LogError(f"{path}: no column 't' (time [s]); columns are {_list(columns)}")
    groups: dict[str, dict[str, FloatArray]] = {k: {} for k in JOINT_FIELDS}
    targets: dict[str, FloatArray] = {}
    ignored: list[str] = []
    for name, col in columns.items():
        if name == "t":
            continue
        key, sep, rest = name.partition("_")
        if sep and rest and key in groups:
            groups[key][rest] = col
        elif sep and key == "xdd" and "." in rest:
            targets[rest] = col
        else:
            ignored.append(name)
    if not groups["q"]:
        raise LogError(
            f"{path}: no joint position columns (q_<joint>, e.g. q_j1); columns are "
            f"{_list(columns)}"
        )
    joints = tuple(groups["q"])
    arrays: dict[str, FloatArray | None] = {}
    for key in JOINT_FIELDS:
        have = groups[key]
        if not have:
            arrays[key] = None
            continue
        missing = [j for j in joints if j not in have]
        extra = [j for j in have if j not in joints]
        if missing or extra:
            what = (
                f"lacks {', '.join(f'{key}_{j}' for j in missing)}"
                if missing
                else f"has {', '.join(f'{key}_{j}' for j in extra)} without q_ columns"
            )
            raise LogError(
                f"{path}: column {key}_<joint> {what}; a log gives {key} for every joint "
                "of q or for none"
            )
        arrays[key] = np.column_stack([have[j] for j in joints]).astype(np.float64)
    if ignored:
        warnings.warn(
            f"{path}: ignoring column(s) {', '.join(ignored[:8])}"
            f"{' …' if len(ignored) > 8 else ''} (not t, q_, qd_, qdd_, tau_ or xdd_)",
            RuntimeWarning,
            stacklevel=3,
        )
    q = arrays["q"]
    assert q is not None
    return JointLog(
        path=path,
        format=fmt,
        t=np.asarray(columns["t"], dtype=np.float64).reshape(-1),
        joints=joints,
        q=q,
        qd=arrays["qd"],
        qdd=arrays["qdd"],
        tau=arrays["tau"],
        targets=tuple(targets),
        xdd=np.column_stack(list(targets.values())).astype(np.float64) if targets else None,
        where=where,
    )


def _list(columns: Mapping[str, Any]) -> str:
    names = list(columns)
    return ", ".join(names[:10]) + (" …" if len(names) > 10 else "") if names else "none"


def read_csv(path: str | os.PathLike[str]) -> JointLog:
    """Read a CSV log (module docstring).  Raises :class:`LogError` naming the line.

    The file is parsed line by line into a flat float64 buffer (8 bytes per value, about
    the size of the text), so a long log does not need many times its size in memory.
    """
    from array import array

    p = Path(path)
    header: list[str] | None = None
    header_line = 0
    values = array("d")
    lines = array("q")
    lineno = 0
    try:
        with open(p, encoding="utf-8-sig", newline="") as fh:
            reader = csv.reader(fh, strict=True)
            for fields in reader:
                lineno = reader.line_num
                if not fields or (len(fields) == 1 and not fields[0].strip()):
                    continue
                if fields[0].lstrip().startswith("#"):
                    continue
                if header is None:
                    header = [f.strip() for f in fields]
                    header_line = lineno
                    empty = [k + 1 for k, h in enumerate(header) if not h]
                    if empty:
                        raise LogError(f"{p}: line {lineno}: header column {empty[0]} has no name")
                    dup = sorted({h for h in header if header.count(h) > 1})
                    if dup:
                        raise LogError(f"{p}: line {lineno}: column {dup[0]!r} appears twice")
                    continue
                if len(fields) != len(header):
                    raise LogError(
                        f"{p}: line {lineno}: {len(fields)} values, the header (line "
                        f"{header_line}) names {len(header)} columns"
                    )
                try:
                    values.extend(map(float, fields))
                except ValueError:
                    k = next(k for k, c in enumerate(fields) if not _is_float(c))
                    raise LogError(
                        f"{p}: line {lineno}: column {header[k]!r} holds "
                        f"{fields[k].strip()[:40]!r}, not a number"
                    ) from None
                lines.append(lineno)
    except OSError as exc:
        raise LogError(f"cannot read {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise LogError(
            f"{p}: not UTF-8 text (after line {lineno}, byte {exc.start} of a block); "
            "is it a CSV file?"
        ) from None
    except csv.Error as exc:
        raise LogError(f"{p}: line {lineno + 1}: not readable as CSV ({exc})") from None
    if header is None:
        raise LogError(f"{p}: no header line naming the columns (t, q_<joint>, …)")
    if not lines:
        raise LogError(f"{p}: no samples after the header (line {header_line})")
    data = np.frombuffer(values, dtype=np.float64).reshape(len(lines), len(header))
    line_of = np.frombuffer(lines, dtype=np.int64)
    cols = {h: data[:, k] for k, h in enumerate(header)}
    return from_columns(cols, path=p, fmt="csv", where=lambda i: f"line {int(line_of[i])}")


def _is_float(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def write_csv(log: JointLog, path: str | os.PathLike[str], *, comment: str = "") -> None:
    """Write ``log`` as CSV (every value with 17 significant digits: reading it back gives
    the same float64 bits)."""
    cols = log.columns()
    names = list(cols)
    data = np.column_stack([cols[n] for n in names])
    with open(path, "w", encoding="utf-8", newline="") as fh:
        for line in comment.splitlines():
            fh.write(f"# {line}\n")
        fh.write(",".join(names) + "\n")
        for row in data:
            fh.write(",".join(repr(float(v)) for v in row) + "\n")


# -- NPZ --------------------------------------------------------------------------------------


def read_npz(path: str | os.PathLike[str]) -> JointLog:
    """Read an NPZ log: one 1-D numeric array per column, named as in CSV."""
    import zipfile

    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            cols: dict[str, FloatArray] = {}
            for name in z.files:
                try:
                    arr = z[name]
                except ValueError as exc:
                    raise LogError(
                        f"{p}: array {name!r} cannot be read without pickle ({exc}); "
                        "store plain numeric arrays"
                    ) from None
                if arr.dtype.kind not in "fiu" or arr.ndim != 1:
                    raise LogError(
                        f"{p}: array {name!r} has dtype {arr.dtype} and shape {arr.shape}; "
                        "every column must be a 1-D numeric array"
                    )
                cols[name] = arr.astype(np.float64)
    except LogError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise LogError(f"{p}: not a readable NPZ file ({msg})") from None
    lengths = {len(a) for a in cols.values()}
    if len(lengths) > 1:
        t_len = len(cols["t"]) if "t" in cols else None
        odd = next((n for n, a in cols.items() if len(a) != (t_len or len(a))), None)
        raise LogError(
            f"{p}: arrays differ in length ({sorted(lengths)}"
            f"{f'; {odd!r} has {len(cols[odd])}, t has {t_len}' if odd else ''}); "
            "every column has one value per sample"
        )
    if lengths == {0}:
        raise LogError(f"{p}: no samples")
    return from_columns(cols, path=p, fmt="npz")


def write_npz(log: JointLog, path: str | os.PathLike[str]) -> None:
    """Write ``log`` as NPZ (compressed; one array per column)."""
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **log.columns())  # type: ignore[arg-type]
