"""Joint-space logs of a robot: CSV and NPZ read and written here, ROS bags and MCAP in
:mod:`prioctl.io.ros`.  What ``prioctl import`` reads and ``prioctl export`` writes.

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
with a warning.  Readers check only the file's form; :func:`check_log` then checks the
numbers (finite, time increasing) and names the sample where a check fails.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import PrioctlError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

FORMATS = ("csv", "npz", "rosbag", "mcap")
_SUFFIX = {".csv": "csv", ".npz": "npz", ".bag": "rosbag", ".mcap": "mcap", ".db3": "rosbag"}
# the joint-space column sets, in the order they are written
JOINT_FIELDS = ("q", "qd", "qdd", "tau")
_FIELD_UNITS = {"q": "rad", "qd": "rad/s", "qdd": "rad/s^2", "tau": "N m"}


class LogError(PrioctlError):
    """A log that cannot be read or that does not hold what an import needs."""


def _default_where(i: int) -> str:
    return f"sample {i}"


@dataclass
class JointLog:
    """A robot's joint-space log as read from a file, before any processing.

    Attributes:
        path: the file (or ROS 2 bag folder) read.
        format: ``csv``, ``npz``, ``rosbag`` or ``mcap``.
        topic: the joint-state topic of a bag, else None.
        t: (T,) time [s], as logged.
        joints: the log's joint names, in column order.
        q: (T, n) joint positions [rad].
        qd, qdd, tau: (T, n) joint velocities [rad/s], commanded accelerations [rad/s²]
            and torques [N m], or None when the log lacks them.
        targets: names ``<primitive>.<component>`` of the logged desired task
            accelerations, in column order (empty when none).
        xdd: (T, len(targets)) those accelerations, or None.
        where: sample index → where that sample is in the file (``line 12``,
            ``message 11 on /joint_states``), for error messages.
    """

    path: Path
    format: str
    t: FloatArray
    joints: tuple[str, ...]
    q: FloatArray
    qd: FloatArray | None = None
    qdd: FloatArray | None = None
    tau: FloatArray | None = None
    targets: tuple[str, ...] = ()
    xdd: FloatArray | None = None
    topic: str | None = None
    where: Callable[[int], str] = field(default=_default_where, repr=False)

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    def subset(self, idx: NDArray[np.intp]) -> JointLog:
        """The samples ``idx`` (in that order) of this log."""

        def take(a: FloatArray | None) -> FloatArray | None:
            return None if a is None else np.ascontiguousarray(a[idx])

        where = self.where
        return JointLog(
            path=self.path,
            format=self.format,
            t=np.ascontiguousarray(self.t[idx]),
            joints=self.joints,
            q=np.ascontiguousarray(self.q[idx]),
            qd=take(self.qd),
            qdd=take(self.qdd),
            tau=take(self.tau),
            targets=self.targets,
            xdd=take(self.xdd),
            topic=self.topic,
            where=lambda i: where(int(idx[i])),
        )

    def columns(self) -> dict[str, FloatArray]:
        """The log as named columns (the CSV/NPZ form), in the order they are written."""
        out: dict[str, FloatArray] = {"t": self.t}
        for key in JOINT_FIELDS:
            arr = getattr(self, key)
            if arr is not None:
                for k, j in enumerate(self.joints):
                    out[f"{key}_{j}"] = arr[:, k]
        if self.xdd is not None:
            for k, name in enumerate(self.targets):
                out[f"xdd_{name}"] = self.xdd[:, k]
        return out


def log_format(path: str | os.PathLike[str], fmt: str | None = None) -> str:
    """The format of a log: ``fmt`` if given, else from the file name (a folder holding a
    ``metadata.yaml`` is a ROS 2 bag)."""
    p = Path(path)
    if fmt is not None:
        if fmt not in FORMATS:
            raise LogError(f"unknown log format {fmt!r}; valid: {', '.join(FORMATS)}")
        return fmt
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            return "rosbag"
        raise LogError(
            f"{p} is a folder without metadata.yaml, not a ROS 2 bag; give a log file "
            f"({', '.join(sorted(_SUFFIX))}) or a ROS 2 bag folder"
        )
    fmt_ = _SUFFIX.get(p.suffix.lower())
    if fmt_ is None:
        raise LogError(
            f"cannot tell the format of {p} from its name; use --format ({', '.join(FORMATS)})"
        )
    return fmt_


# -- columns → JointLog -----------------------------------------------------------------------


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


def check_log(log: JointLog) -> None:
    """Refuse a log whose numbers cannot be used: shapes that disagree, NaN or Inf, time
    that does not strictly increase.  The error names the file and the sample."""
    n = log.n_samples
    if log.t.ndim != 1:
        raise LogError(f"{log.path}: time must be 1-D, got shape {log.t.shape}")
    for key in (*JOINT_FIELDS, "xdd"):
        arr = getattr(log, key)
        if arr is None:
            continue
        width = len(log.targets) if key == "xdd" else len(log.joints)
        if arr.shape != (n, width):
            raise LogError(
                f"{log.path}: {key} has shape {arr.shape}, expected ({n}, {width}) "
                "(one row per time sample)"
            )
    if len(set(log.joints)) != len(log.joints):
        dup = sorted({j for j in log.joints if log.joints.count(j) > 1})
        raise LogError(f"{log.path}: joint name(s) {', '.join(dup)} appear more than once")
    for key in ("t", *JOINT_FIELDS, "xdd"):
        arr = getattr(log, key)
        if arr is None:
            continue
        bad = ~np.isfinite(arr)
        if bad.any():
            flat = int(np.flatnonzero(bad.reshape(n, -1).any(axis=1))[0])
            row = arr.reshape(n, -1)[flat]
            col = int(np.flatnonzero(~np.isfinite(row))[0])
            names = (
                ["t"]
                if key == "t"
                else [f"xdd_{x}" for x in log.targets]
                if key == "xdd"
                else [f"{key}_{j}" for j in log.joints]
            )
            raise LogError(
                f"{log.path}: {log.where(flat)}: {names[col]} is {float(row[col])}; every value "
                "must be a finite number"
            )
    if n >= 2:
        dt = np.diff(log.t)
        bad_t = np.flatnonzero(dt <= 0)
        if bad_t.size:
            i = int(bad_t[0]) + 1
            raise LogError(
                f"{log.path}: {log.where(i)}: time {float(log.t[i])!r} s does not increase (the "
                f"sample before is at {float(log.t[i - 1])!r} s); samples must be in time order"
            )


# -- CSV --------------------------------------------------------------------------------------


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


# -- dispatch ---------------------------------------------------------------------------------


def read_log(
    path: str | os.PathLike[str],
    fmt: str | None = None,
    *,
    topic: str | None = None,
    command_topic: str | None = None,
    target_topic: str | None = None,
    joints: Sequence[str] | None = None,
) -> JointLog:
    """Read a log in any supported format and check its numbers (:func:`check_log`).

    Args:
        path: the log file (a ROS 2 bag may be its folder).
        fmt: ``csv``, ``npz``, ``rosbag`` or ``mcap`` (default: from the file name).
        topic: bags: the ``sensor_msgs/JointState`` topic (default ``/joint_states``).
        command_topic: bags: commanded accelerations, ``trajectory_msgs/JointTrajectory``
            (default ``/joint_commands``, used when present).
        target_topic: bags: desired task accelerations (default ``/task_targets``, used
            when present).
        joints: keep only these joints of the log, in this order (the others are not
            read or checked); default: every joint.
    """
    p = Path(path)
    if not p.exists():
        raise LogError(f"log {p} does not exist")
    kind = log_format(p, fmt)
    if kind in ("csv", "npz") and (topic or command_topic or target_topic):
        raise LogError(f"{p}: topics apply to ROS bags and MCAP, not to {kind} logs")
    if joints is not None:
        dup = sorted({j for j in joints if list(joints).count(j) > 1})
        if dup:
            raise LogError(f"joint {dup[0]!r} is named twice in --joints")
    if kind == "csv":
        log = read_csv(p)
    elif kind == "npz":
        log = read_npz(p)
    else:
        from prioctl.io import ros

        reader = ros.read_rosbag if kind == "rosbag" else ros.read_mcap
        log = reader(
            p, topic=topic, command_topic=command_topic, target_topic=target_topic, joints=joints
        )
    if joints is not None:
        log = select_joints(log, joints)
    check_log(log)
    return log


def select_joints(log: JointLog, joints: Sequence[str]) -> JointLog:
    """The log reduced to ``joints``, in that order (named as in the log)."""
    from prioctl.errors import UnknownNameError

    where = f"{log.path}" + (f" ({log.topic})" if log.topic else "")
    for n in joints:
        if n not in log.joints:
            raise UnknownNameError("joint", n, log.joints, where=f"{where} (--joints)")
    idx = [log.joints.index(n) for n in joints]

    def cols(a: FloatArray | None) -> FloatArray | None:
        return None if a is None else np.ascontiguousarray(a[:, idx])

    return dataclasses.replace(
        log,
        joints=tuple(joints),
        q=np.ascontiguousarray(log.q[:, idx]),
        qd=cols(log.qd),
        qdd=cols(log.qdd),
        tau=cols(log.tau),
    )


def write_log(log: JointLog, path: str | os.PathLike[str], fmt: str, *, comment: str = "") -> None:
    """Write ``log`` to ``path`` in format ``fmt`` (not atomic: the caller stages it)."""
    if fmt == "csv":
        write_csv(log, path, comment=comment)
    elif fmt == "npz":
        write_npz(log, path)
    elif fmt in ("rosbag", "mcap"):
        from prioctl.io import ros

        (ros.write_rosbag if fmt == "rosbag" else ros.write_mcap)(log, Path(path))
    else:
        raise LogError(f"unknown log format {fmt!r}; valid: {', '.join(FORMATS)}")
