"""Joint-space logs as ROS bags and MCAP files, to and from :class:`~prioctl.io.logs.JointLog`.

ROS bags (ROS 1 ``.bag`` files, ROS 2 bag folders with sqlite3 or mcap storage) are read
with `rosbags <https://gitlab.com/ternaris/rosbags>`_, standalone MCAP files with ``mcap``
and ``mcap-ros2-support``.  Both are optional (``pip install -e ".[ros]"``) and imported
only when a bag is read or written.

Topic layout (what the writers write and the readers look for):

======================  ======================================  ==========================
topic (default)         message type                            content
======================  ======================================  ==========================
``/joint_states``       ``sensor_msgs/msg/JointState``          ``name`` = joints,
                        (ROS 1: ``sensor_msgs/JointState``)     ``position`` = q,
                                                                ``velocity`` = qd or empty,
                                                                ``effort`` = tau or empty
``/joint_commands``     ``trajectory_msgs/msg/JointTrajectory`` ``joint_names`` = joints,
                                                                ``points[0].accelerations``
                                                                = qdd (commanded)
``/task_targets``       ``trajectory_msgs/msg/JointTrajectory`` ``joint_names`` = targets
                                                                (``hit.pos_z``, …),
                                                                ``points[0].accelerations``
                                                                = xdd (desired)
======================  ======================================  ==========================

The joint-state topic is required; the command and target topics are optional (when one
is absent, qdd resp. xdd is None), unless the caller names them explicitly.

Time: the writers give every message ``header.stamp`` = log time = the sample time ``t``
rounded to the nanosecond, ``round(t * 1e9)`` ns.  On reading, a sample's time is its
``header.stamp`` (``sec * 10**9 + nanosec``) or, when the stamp is zero, the message's log
(receive) time; the integer nanoseconds become ``t = ns / 10**9`` seconds (correctly
rounded).  So times round-trip to the nanosecond, not bit-exact; epoch stamps (~1.7e9 s)
keep float64's ~0.2 µs.  Joint values travel as float64 and read back bit-exact.

Zero-order hold: commands and targets are published at their own times; each joint-state
sample takes the latest command (target) message stamped at or before it.  Joint-state
samples earlier than the first command (or target) are dropped, with a
:class:`RuntimeWarning` saying how many.

Messages are numbered from 0 in log-time order on their topic; errors and
:attr:`JointLog.where` name them so (``message 11 on /joint_states``).
"""

from __future__ import annotations

import importlib.util
import os
import warnings
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict, Unpack

import numpy as np

from prioctl.io.logs.joint_log import JointLog, LogError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

__all__ = [
    "DEFAULT_COMMAND_TOPIC",
    "DEFAULT_TARGET_TOPIC",
    "DEFAULT_TOPIC",
    "JOINT_STATE",
    "ROS2_MSGDEFS",
    "TRAJECTORY",
    "BagOptions",
    "read_mcap",
    "read_rosbag",
    "write_mcap",
    "write_rosbag",
]

DEFAULT_TOPIC = "/joint_states"
DEFAULT_COMMAND_TOPIC = "/joint_commands"
DEFAULT_TARGET_TOPIC = "/task_targets"
JOINT_STATE = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"

_SEP = "=" * 80 + "\n"
_HEADER_DEF = (
    "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + _SEP
    + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)
#: The ROS 2 (Humble) ``.msg`` definitions of the two message types with their
#: dependencies, as MCAP ``ros2msg`` schemas hold them (what rosbags'
#: ``generate_msgdef(..., ros_version=2)`` gives).
ROS2_MSGDEFS = {
    JOINT_STATE: (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n" + _SEP + _HEADER_DEF
    ),
    TRAJECTORY: (
        "std_msgs/Header header\nstring[] joint_names\n"
        "trajectory_msgs/JointTrajectoryPoint[] points\n"
        + _SEP
        + _HEADER_DEF
        + _SEP
        + "MSG: trajectory_msgs/JointTrajectoryPoint\nfloat64[] positions\n"
        "float64[] velocities\nfloat64[] accelerations\nfloat64[] effort\n"
        "builtin_interfaces/Duration time_from_start\n"
        + _SEP
        + "MSG: builtin_interfaces/Duration\nint32 sec\nuint32 nanosec\n"
    ),
}

_NEED_ROSBAGS = 'reading ROS bags needs rosbags: pip install -e ".[ros]"'
_NEED_ROSBAGS_W = 'writing ROS bags needs rosbags: pip install -e ".[ros]"'
_NEED_MCAP = 'reading MCAP needs mcap and mcap-ros2-support: pip install -e ".[ros]"'
_NEED_MCAP_W = 'writing MCAP needs mcap and mcap-ros2-support: pip install -e ".[ros]"'
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_ROSBAG1_MAGIC = b"#ROSBAG V2.0\n"
_NS = 1_000_000_000


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _damaged(path: Path, what: str, exc: BaseException) -> LogError:
    return LogError(
        f"{path}: not a readable {what}: truncated or damaged ({type(exc).__name__}: "
        f"{_first_line(exc)})"
    )


def _norm_type(name: str) -> str:
    """``sensor_msgs/JointState`` and ``sensor_msgs/msg/JointState`` → the latter."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


# -- reading: from decoded messages to a JointLog -------------------------------------------


@dataclass
class _Topic:
    """The decoded messages of one topic: (log time [ns], message) in log-time order."""

    name: str
    msgs: list[tuple[int, Any]]
    orig: list[int] | None = None  # each message's index on the topic, when some were skipped

    def index(self, k: int) -> int:
        return k if self.orig is None else self.orig[k]


def _stamp(msg: Any, log_ns: int) -> int:
    """A message's time [ns]: ``header.stamp``, or its log time when the stamp is zero."""
    stamp = msg.header.stamp
    ns = int(stamp.sec) * _NS + int(stamp.nanosec)
    return ns if ns != 0 else int(log_ns)


def _f64(values: Any) -> FloatArray:
    return np.asarray(values, dtype=np.float64).reshape(-1)


def _order(
    path: Path, where: str, names: Sequence[str], first: tuple[str, ...], what: str
) -> list[int] | None:
    """Indices putting ``names`` into the order ``first`` (None: already in that order)."""
    names = tuple(str(x) for x in names)
    if names == first:
        return None
    if len(set(names)) == len(names) and set(names) == set(first):
        pos = {n: k for k, n in enumerate(names)}
        return [pos[n] for n in first]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise LogError(f"{path}: {where}: {what} name(s) {', '.join(dup)} appear more than once")
    lacks = [n for n in first if n not in names]
    extra = [n for n in names if n not in first]
    diff = "; ".join(
        s
        for s in (
            f"lacks {', '.join(lacks)}" if lacks else "",
            f"has {', '.join(extra)}" if extra else "",
        )
        if s
    )
    raise LogError(
        f"{path}: {where}: its {what} names differ from the first message's ({diff}); "
        f"every message must name the same {what}s"
    )


def _select_joint_states(path: Path, topic: _Topic, wanted: tuple[str, ...]) -> _Topic:
    """The messages naming every joint of ``wanted`` (others, such as a gripper's own
    JointState on the same topic, are skipped with a warning), reduced to those joints in
    that order; ``orig`` keeps each kept message's index on the topic."""
    if len(set(wanted)) != len(wanted):
        dup = sorted({j for j in wanted if wanted.count(j) > 1})
        raise LogError(f"{path}: joint name(s) {', '.join(dup)} wanted more than once")
    kept: list[tuple[int, Any]] = []
    orig: list[int] = []
    seen: set[str] = set()
    for k, (log_ns, msg) in enumerate(topic.msgs):
        names = [str(x) for x in msg.name]
        seen.update(names)
        if not all(w in names for w in wanted):
            continue
        pos = [names.index(w) for w in wanted]
        where = f"message {k} on {topic.name}"
        vals = {}
        for key in ("position", "velocity", "effort"):
            v = _f64(getattr(msg, key))
            if v.size not in (0, len(names)) or (key == "position" and v.size != len(names)):
                raise LogError(
                    f"{path}: {where}: {v.size} {key} values for {len(names)} joint names"
                )
            vals[key] = v[pos] if v.size else v
        kept.append((log_ns, _Selected(msg.header, list(wanted), **vals)))
        orig.append(k)
    if not kept:
        missing = [w for w in wanted if w not in seen]
        what = (
            f"no message names joint {missing[0]!r}"
            if missing
            else "no message names all of them together"
        )
        raise LogError(
            f"{path}: {topic.name}: {what} (wanted {', '.join(wanted)}; the topic names "
            f"{', '.join(sorted(seen)) or 'none'})"
        )
    if len(kept) < len(topic.msgs):
        warnings.warn(
            f"{path}: skipped {len(topic.msgs) - len(kept)} of {len(topic.msgs)} messages on "
            f"{topic.name} that do not name every wanted joint (another device's states?)",
            RuntimeWarning,
            stacklevel=5,
        )
    out = _Topic(topic.name, kept)
    out.orig = orig
    return out


@dataclass
class _Selected:
    """A JointState reduced to the wanted joints."""

    header: Any
    name: list[str]
    position: Any
    velocity: Any
    effort: Any


def _joint_states(
    path: Path, topic: _Topic
) -> tuple[list[int], tuple[str, ...], FloatArray, FloatArray | None, FloatArray | None]:
    """Stamps [ns], joint names, q, qd, tau of the joint-state messages."""
    if not topic.msgs:
        raise LogError(f"{path}: {topic.name} holds no messages")
    stamps: list[int] = []
    joints: tuple[str, ...] = ()
    rows: dict[str, list[FloatArray]] = {"position": [], "velocity": [], "effort": []}
    n = 0
    for k, (log_ns, msg) in enumerate(topic.msgs):
        where = f"message {topic.index(k)} on {topic.name}"
        names = [str(x) for x in msg.name]
        if k == 0:
            joints = tuple(names)
            n = len(joints)
            if n == 0:
                raise LogError(f"{path}: {where}: names no joints")
            if len(set(joints)) != n:
                dup = sorted({j for j in joints if joints.count(j) > 1})
                raise LogError(
                    f"{path}: {where}: joint name(s) {', '.join(dup)} appear more than once"
                )
        perm = _order(path, where, names, joints, "joint")
        for key in rows:
            vals = _f64(getattr(msg, key))
            if key == "position" and vals.size != len(names):
                raise LogError(
                    f"{path}: {where}: {vals.size} positions for {len(names)} joint names"
                )
            if vals.size not in (0, n):
                raise LogError(
                    f"{path}: {where}: {vals.size} {key} values for {n} joints (give one "
                    "per joint or none)"
                )
            if perm is not None and vals.size:
                vals = vals[perm]
            rows[key].append(vals)
        stamps.append(_stamp(msg, log_ns))
    out: dict[str, FloatArray | None] = {}
    for key in ("velocity", "effort"):
        have = [r.size > 0 for r in rows[key]]
        if not any(have):
            out[key] = None
            continue
        if not all(have):
            k = have.index(False)
            first = have.index(True)
            raise LogError(
                f"{path}: message {topic.index(k)} on {topic.name} has no {key} although "
                f"message {topic.index(first)} has; give {key} in every message or in none"
            )
        out[key] = np.ascontiguousarray(np.vstack(rows[key]))
    q = np.ascontiguousarray(np.vstack(rows["position"]))
    return stamps, joints, q, out["velocity"], out["effort"]


def _trajectory(
    path: Path, topic: _Topic, names: tuple[str, ...] | None, what: str, subset: bool = False
) -> tuple[NDArray[np.int64], tuple[str, ...], FloatArray]:
    """Stamps [ns] (sorted), names and accelerations (rows in stamp order) of a
    JointTrajectory topic; ``names`` (if given) fixes the names every message must have."""
    if not topic.msgs:
        raise LogError(f"{path}: {topic.name} holds no messages")
    stamps: list[int] = []
    rows: list[FloatArray] = []
    for k, (log_ns, msg) in enumerate(topic.msgs):
        where = f"message {k} on {topic.name}"
        have = [str(x) for x in msg.joint_names]
        if names is None:
            if not have:
                raise LogError(f"{path}: {where}: joint_names is empty")
            names = tuple(have)
            if len(set(names)) != len(names):
                dup = sorted({j for j in names if names.count(j) > 1})
                raise LogError(f"{path}: {where}: name(s) {', '.join(dup)} appear more than once")
        if subset and all(n in have for n in names):  # only the wanted joints count
            perm: list[int] | None = [have.index(n) for n in names]
        else:
            perm = _order(path, where, have, names, what)
        points = list(msg.points)
        if len(points) != 1:
            raise LogError(
                f"{path}: {where}: {len(points)} trajectory points; expected one point whose "
                "accelerations are the values"
            )
        acc = _f64(points[0].accelerations)
        if acc.size != len(have):
            raise LogError(f"{path}: {where}: {acc.size} accelerations for {len(have)} joint_names")
        rows.append(acc if perm is None else acc[perm])
        stamps.append(_stamp(msg, log_ns))
    assert names is not None
    st = np.asarray(stamps, dtype=np.int64)
    order = np.argsort(st, kind="stable")
    return st[order], names, np.ascontiguousarray(np.vstack(rows)[order])


def _assemble(
    path: Path,
    fmt: str,
    topics: dict[str, _Topic | None],
    topic: str,
    command_topic: str,
    target_topic: str,
    joints: Sequence[str] | None = None,
) -> JointLog:
    """The JointLog of the decoded topics (None: the optional topic is absent); with
    ``joints``, only those joints (messages lacking one are skipped)."""
    js = topics[topic]
    assert js is not None
    if joints is not None:
        js = _select_joint_states(path, js, tuple(joints))
    stamps, joints, q, qd, tau = _joint_states(path, js)
    t_ns = np.asarray(stamps, dtype=np.int64)
    index = np.arange(len(stamps))
    keep = np.ones(len(stamps), dtype=bool)
    held: dict[str, tuple[tuple[str, ...], FloatArray, NDArray[np.intp]]] = {}
    for name, names, what in ((command_topic, joints, "joint"), (target_topic, None, "target")):
        tp = topics.get(name)
        if tp is None:
            continue
        c_ns, c_names, values = _trajectory(path, tp, names, what, subset=names is not None)
        # zero-order hold: the latest message stamped at or before each sample
        latest = np.searchsorted(c_ns, t_ns, side="right") - 1
        before = latest < 0
        if before.any():
            n_before = int(before.sum())
            if before[n_before:].any():
                k = int(np.flatnonzero(before[n_before:])[0]) + n_before
                raise LogError(
                    f"{path}: message {k} on {topic} is stamped before the first message on "
                    f"{name} although earlier samples are not; time runs backwards"
                )
            if n_before == len(stamps):
                raise LogError(
                    f"{path}: every message on {topic} is stamped before the first message "
                    f"on {name} ({c_ns[0] / 1e9!r} s); no sample has a {what} value"
                )
            keep[:n_before] = False
            warnings.warn(
                f"{path}: dropping the first {n_before} message(s) on {topic}, stamped "
                f"before the first message on {name}",
                RuntimeWarning,
                stacklevel=4,
            )
        held[name] = (c_names, values, latest)
    idx = index[keep]

    def rows(a: FloatArray | None) -> FloatArray | None:
        return None if a is None else np.ascontiguousarray(a[idx])

    qdd = xdd = None
    targets: tuple[str, ...] = ()
    if command_topic in held:
        _, values, latest = held[command_topic]
        qdd = np.ascontiguousarray(values[latest[idx]])
    if target_topic in held:
        targets, values, latest = held[target_topic]
        xdd = np.ascontiguousarray(values[latest[idx]])
    # ns / 10**9 of Python ints: correctly rounded, also for ns beyond 2**53 (epoch stamps)
    t = np.array([ns / _NS for ns in t_ns[idx].tolist()], dtype=np.float64)
    kept = np.array([js.index(int(i)) for i in idx], dtype=np.int64)
    return JointLog(
        path=path,
        format=fmt,
        t=t,
        joints=joints,
        q=np.ascontiguousarray(q[idx]),
        qd=rows(qd),
        qdd=qdd,
        tau=rows(tau),
        targets=targets,
        xdd=xdd,
        topic=topic,
        where=lambda i: f"message {int(kept[i])} on {topic}",
    )


class BagOptions(TypedDict, total=False):
    """What to read of a bag: the keyword arguments of :func:`read_rosbag` and
    :func:`read_mcap` (topic layout in the module docstring).

    Attributes:
        topic: the ``sensor_msgs/msg/JointState`` topic (default ``/joint_states``).
        command_topic: the ``trajectory_msgs/msg/JointTrajectory`` topic of commanded
            joint accelerations (default ``/joint_commands``; qdd is None when the default
            topic is absent).
        target_topic: its topic of desired task accelerations (default ``/task_targets``).
        joints: read only these joints, in this order: messages on ``topic`` that do not
            name all of them (another device's JointState) are skipped with a warning,
            and commands need only name these (default: every joint of the first message).
    """

    topic: str | None
    command_topic: str | None
    target_topic: str | None
    joints: Sequence[str] | None


@dataclass(frozen=True)
class _Roles:
    """The topics asked for (None: the default) of the joint states, the commands and the
    targets."""

    topic: str | None
    command_topic: str | None
    target_topic: str | None

    @property
    def names(self) -> tuple[str, str, str]:
        """The three topics, the defaults filled in."""
        return (
            self.topic or DEFAULT_TOPIC,
            self.command_topic or DEFAULT_COMMAND_TOPIC,
            self.target_topic or DEFAULT_TARGET_TOPIC,
        )

    def to_read(self, path: Path, types: dict[str, list[str]]) -> list[str]:
        """The topics to read: check the bag has them with the right types.

        ``types`` maps each topic of the bag to its message type(s).  The joint states and
        the topics asked for by name are required, a default command or target topic the
        bag lacks is left out.
        """
        js, cmd, tgt = self.names
        have = ", ".join(f"{n} ({' | '.join(types[n])})" for n in sorted(types)) or "none"
        read: list[str] = []
        for name, expected, explicit, required in (
            (js, JOINT_STATE, self.topic is not None, True),
            (cmd, TRAJECTORY, self.command_topic is not None, False),
            (tgt, TRAJECTORY, self.target_topic is not None, False),
        ):
            if name not in types:
                if required or explicit:
                    raise LogError(f"{path}: no topic {name}; the bag's topics are {have}")
                continue
            got = [_norm_type(x) for x in types[name]]
            if any(g != expected for g in got):
                raise LogError(
                    f"{path}: topic {name} has type {', '.join(types[name])}, expected {expected}"
                )
            if name in read:
                raise LogError(f"{path}: topic {name} is given for two roles")
            read.append(name)
        return read


# -- reading ROS bags (rosbags) ---------------------------------------------------------------


def _bag_path(path: Path) -> Path:
    """What to open with AnyReader: a ``.bag`` file or a ROS 2 bag folder."""
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise LogError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
        return path
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(_ROSBAG1_MAGIC))
    except OSError as exc:
        raise LogError(f"cannot read {path}: {exc.strerror or exc}") from None
    if path.suffix == ".bag":
        return path
    if head == _ROSBAG1_MAGIC:
        raise LogError(f"{path}: a ROS 1 bag must be named *.bag to be read")
    if (path.parent / "metadata.yaml").is_file():
        return path.parent  # a storage file (.db3) of a ROS 2 bag: read the bag's folder
    raise LogError(
        f"{path}: neither a ROS 1 .bag file nor a ROS 2 bag (a folder, or a file in one, "
        "with metadata.yaml)"
    )


def _read_bag(
    path: Path,
    fmt: str,
    messages: Callable[[Path, _Roles], dict[str, _Topic | None]],
    *,
    topic: str | None = None,
    command_topic: str | None = None,
    target_topic: str | None = None,
    joints: Sequence[str] | None = None,
) -> JointLog:
    """What reading a ROS bag and an MCAP file share: ``messages(path, roles)`` decodes
    the topics to read (``roles.to_read``), which become the log (:func:`_assemble`)."""
    p = Path(path)
    roles = _Roles(topic, command_topic, target_topic)
    found = messages(p, roles)
    return _assemble(p, fmt, found, *roles.names, joints)


def read_rosbag(path: Path, **options: Unpack[BagOptions]) -> JointLog:
    """Read a joint-space log from a ROS 1 ``.bag`` file or a ROS 2 bag folder.

    ROS 2 bags may use sqlite3 or mcap storage (a ``.db3`` file inside a bag folder is
    read as its folder).  ROS 1 bags are decoded with the message definitions they hold,
    ROS 2 bags with those they hold or else the ROS 2 Humble definitions.  The topic
    layout, time and zero-order-hold rules are in the module docstring.

    Args:
        path: the ``.bag`` file or the ROS 2 bag folder.
        **options: ``topic``, ``command_topic``, ``target_topic``, ``joints``: what to
            read (:class:`BagOptions`).

    Returns:
        The log, not yet checked (:func:`~prioctl.io.logs.check_log`).

    Raises:
        LogError: one line naming the file: rosbags missing, a topic missing or of the
            wrong type, messages that disagree (naming the message), or a truncated or
            damaged bag (including a ROS 2 bag holding fewer messages than its metadata
            counts).
    """
    return _read_bag(path, "rosbag", _rosbag_messages, **options)


def _rosbag_messages(p: Path, roles: _Roles) -> dict[str, _Topic | None]:
    """The decoded messages of the topics to read of a ROS 1 or ROS 2 bag."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise LogError(_NEED_ROSBAGS) from None
    src = _bag_path(p)
    is2 = src.is_dir()
    what = "ROS 2 bag" if is2 else "ROS 1 bag"
    if is2:
        for db in sorted(src.glob("*.db3")):
            _check_sqlite_size(p, db)
    try:
        reader = AnyReader([src], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        with reader:
            types: dict[str, list[str]] = {}
            for conn in reader.connections:
                types.setdefault(conn.topic, [])
                if conn.msgtype not in types[conn.topic]:
                    types[conn.topic].append(conn.msgtype)
            read = roles.to_read(p, types)
            conns = [c for c in reader.connections if c.topic in read]
            found: dict[str, _Topic | None] = {n: _Topic(n, []) for n in read}
            counts: dict[int, int] = {}
            for conn, log_ns, raw in reader.messages(connections=conns):
                counts[id(conn)] = counts.get(id(conn), 0) + 1
                msg = reader.deserialize(raw, conn.msgtype)
                tp = found[conn.topic]
                assert tp is not None
                tp.msgs.append((int(log_ns), msg))
            for conn in conns:
                # ROS 2: message counts from metadata.yaml; ROS 1: from the bag's index
                if counts.get(id(conn), 0) != conn.msgcount:
                    raise LogError(
                        f"{p}: not a readable {what}: truncated or damaged ({conn.topic} "
                        f"holds {counts.get(id(conn), 0)} messages, the bag's index counts "
                        f"{conn.msgcount})"
                    )
            _check_rosbag1_index(p, reader)
    except LogError:
        raise
    except OSError as exc:
        if isinstance(exc, FileNotFoundError | PermissionError):
            raise LogError(f"cannot read {p}: {_first_line(exc)}") from None
        raise _damaged(p, what, exc) from None
    except Exception as exc:
        raise _damaged(p, what, exc) from None
    return found


def _check_sqlite_size(path: Path, db: Path) -> None:
    """A ROS 2 sqlite3 storage file must be whole: SQLite reads a file cut at a page's
    unused tail as if it were whole, so compare its size with the header's page size and
    page count (https://www.sqlite.org/fileformat.html#the_database_header)."""
    try:
        with open(db, "rb") as fh:
            head = fh.read(100)
            size = os.fstat(fh.fileno()).st_size
    except OSError as exc:
        raise LogError(f"cannot read {db}: {exc.strerror or exc}") from None
    if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
        raise LogError(
            f"{path}: not a readable ROS 2 bag: {db.name} is truncated or damaged (no SQLite "
            "header)"
        )
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(head[28:32], "big")
    valid = pages > 0 and head[24:28] == head[92:96]  # the in-header page count is current
    if page < 512 or size % page or (valid and size < pages * page):
        raise LogError(
            f"{path}: not a readable ROS 2 bag: {db.name} is truncated or damaged ({size} "
            f"bytes, {f'the header counts {pages} pages of' if valid else 'pages of'} {page})"
        )


def _check_rosbag1_index(path: Path, reader: Any) -> None:
    """ROS 1: the per-chunk message counts (chunk-info records) must match the index."""
    for sub in getattr(reader, "readers", ()):
        infos = getattr(sub, "chunk_infos", None)
        indexes = getattr(sub, "indexes", None)
        if not infos or indexes is None:
            continue
        total: dict[int, int] = {}
        for info in infos:
            for cid, count in info.connection_counts.items():
                total[cid] = total.get(cid, 0) + int(count)
        for cid, entries in indexes.items():
            if total.get(cid, 0) != len(entries):
                raise LogError(
                    f"{path}: not a readable ROS 1 bag: truncated or damaged (connection "
                    f"{cid}: the chunk infos count {total.get(cid, 0)} messages, the index "
                    f"{len(entries)})"
                )


# -- reading MCAP (mcap, mcap_ros2) -----------------------------------------------------------


def read_mcap(path: Path, **options: Unpack[BagOptions]) -> JointLog:
    """Read a joint-space log from a standalone MCAP file of ROS 2 (CDR) messages.

    The schemas must be embedded (``ros2msg``, as ROS 2 and :func:`write_mcap` write
    them).  The whole file is scanned and checked: the trailing magic and footer must be
    there, every chunk's CRC must match, the summary's CRC and message counts must match
    the messages found, so a truncated or damaged file is refused rather than read in
    part.  Topics, time and zero-order hold as in the module docstring.

    Args:
        path: the ``.mcap`` file.
        **options: what to read, as for :func:`read_rosbag` (:class:`BagOptions`).

    Raises:
        LogError: one line naming the file (ROS 1 encoded MCAP is refused).
    """
    return _read_bag(path, "mcap", _mcap_messages, **options)


def _mcap_messages(p: Path, roles: _Roles) -> dict[str, _Topic | None]:
    """The decoded messages of the topics to read of an MCAP file, the whole file scanned
    and checked first."""
    try:
        from mcap.exceptions import UnsupportedCompressionError
        from mcap.records import Channel, DataEnd, Footer, Message, Schema, Statistics
        from mcap.stream_reader import StreamReader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError:
        raise LogError(_NEED_MCAP) from None
    candidates = set(roles.names)
    try:
        fh = open(p, "rb")  # noqa: SIM115 (closed below; errors here are not damage)
    except OSError as exc:
        raise LogError(f"cannot read {p}: {exc.strerror or exc}") from None
    with fh:
        try:
            size = os.fstat(fh.fileno()).st_size
            fh.seek(0)
            head = fh.read(len(_MCAP_MAGIC))
            if head != _MCAP_MAGIC:
                raise LogError(f"{p}: not an MCAP file (it does not start with the MCAP magic)")
            fh.seek(max(0, size - len(_MCAP_MAGIC)))
            if size < 2 * len(_MCAP_MAGIC) or fh.read() != _MCAP_MAGIC:
                raise LogError(
                    f"{p}: not a readable MCAP file: truncated or damaged (it does not end "
                    "with the MCAP magic)"
                )
            fh.seek(0)
            schemas: dict[int, Any] = {}
            channels: dict[int, Any] = {}
            raw: dict[int, list[tuple[int, bytes]]] = {}
            seen: dict[int, int] = {}
            stats: Any = None
            footer: Any = None
            data_end = False
            for record in StreamReader(fh, validate_crcs=True, record_size_limit=size).records:
                if isinstance(record, Message):
                    if data_end:
                        raise LogError(
                            f"{p}: not a readable MCAP file: damaged (a message "
                            "after the data section)"
                        )
                    cid = record.channel_id
                    seen[cid] = seen.get(cid, 0) + 1
                    if cid not in channels:
                        raise LogError(
                            f"{p}: not a readable MCAP file: damaged (a message on channel "
                            f"{cid}, which no channel record before it declares)"
                        )
                    if channels[cid].topic in candidates:  # keep only what may be read
                        raw.setdefault(cid, []).append((record.log_time, record.data))
                elif data_end:
                    if isinstance(record, Statistics):
                        stats = record
                    elif isinstance(record, Footer):
                        footer = record
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, DataEnd):
                    data_end = True
            if footer is None or not data_end:
                raise LogError(f"{p}: not a readable MCAP file: truncated or damaged (no footer)")
            _check_mcap_summary(p, fh, size, footer, stats, seen)
        except LogError:
            raise
        except UnsupportedCompressionError as exc:
            raise LogError(
                f"{p}: its chunks need {_first_line(exc).split()[-1]} to be read (pip install "
                f"{_first_line(exc).split()[-1]})"
            ) from None
        except Exception as exc:
            raise _damaged(p, "MCAP file", exc) from None
    types: dict[str, list[str]] = {}
    for ch in channels.values():
        sch = schemas.get(ch.schema_id)
        name = sch.name if sch is not None else "(no schema)"
        types.setdefault(ch.topic, [])
        if name not in types[ch.topic]:
            types[ch.topic].append(name)
    read = roles.to_read(p, types)
    factory = DecoderFactory()
    merged: dict[str, list[tuple[int, int, Any]]] = {n: [] for n in read}
    for cid, ch in channels.items():
        if ch.topic not in read:
            continue
        sch = schemas.get(ch.schema_id)
        if ch.message_encoding != "cdr" or sch is None or sch.encoding != "ros2msg":
            enc = f"{ch.message_encoding}/{sch.encoding if sch is not None else 'no schema'}"
            raise LogError(
                f"{p}: topic {ch.topic} is encoded as {enc}; read_mcap reads ROS 2 MCAP (cdr "
                "messages with ros2msg schemas)"
            )
        try:
            decode = factory.decoder_for(ch.message_encoding, sch)
            assert decode is not None
            for seq, (log_ns, data) in enumerate(raw.get(cid, [])):
                merged[ch.topic].append((int(log_ns), seq, decode(data)))
        except Exception as exc:
            raise LogError(
                f"{p}: a message on {ch.topic} cannot be decoded as {sch.name} (damaged? "
                f"{type(exc).__name__}: {_first_line(exc)})"
            ) from None
    found: dict[str, _Topic | None] = {}
    for name, items in merged.items():
        items.sort(key=lambda x: (x[0], x[1]))  # log-time order (stable per channel)
        found[name] = _Topic(name, [(ns, m) for ns, _, m in items])
    return found


def _check_mcap_summary(
    path: Path, fh: Any, size: int, footer: Any, stats: Any, seen: dict[int, int]
) -> None:
    """The summary's CRC and its message counts must match the messages found."""
    if footer.summary_start and footer.summary_crc:
        start = int(footer.summary_start)
        end = size - len(_MCAP_MAGIC) - 4  # the CRC covers up to the footer's CRC field
        if not 0 < start < end:
            raise LogError(f"{path}: not a readable MCAP file: damaged (bad summary offset)")
        fh.seek(start)
        if zlib.crc32(fh.read(end - start)) != int(footer.summary_crc):
            raise LogError(f"{path}: not a readable MCAP file: damaged (summary CRC mismatch)")
    if stats is not None:
        total = sum(seen.values())
        if int(stats.message_count) != total:
            raise LogError(
                f"{path}: not a readable MCAP file: truncated or damaged ({total} messages, "
                f"the summary counts {int(stats.message_count)})"
            )
        for cid, count in dict(stats.channel_message_counts).items():
            if seen.get(int(cid), 0) != int(count):
                raise LogError(
                    f"{path}: not a readable MCAP file: truncated or damaged (channel {cid} "
                    f"holds {seen.get(int(cid), 0)} messages, the summary counts {count})"
                )


# -- writing ----------------------------------------------------------------------------------


def _stamps(log: JointLog, path: Path, max_sec: int) -> list[int]:
    t = np.asarray(log.t, dtype=np.float64)
    if not np.isfinite(t).all():
        raise LogError(f"cannot write {path}: time holds NaN or Inf")
    ns = [round(float(x) * 1e9) for x in t]
    if ns and (min(ns) < 0 or max(ns) // _NS > max_sec):
        raise LogError(
            f"cannot write {path}: times must lie in [0, {max_sec}] s (ROS time), got "
            f"[{min(ns) / 1e9!r}, {max(ns) / 1e9!r}]"
        )
    return ns


def _records(log: JointLog, path: Path, max_sec: int) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, stamp [ns], fields) of every message, in time order; fields use plain
    Python values (lists of floats, ``sec``/``nanosec`` dicts)."""
    ns = _stamps(log, path, max_sec)
    joints = list(log.joints)
    targets = list(log.targets)
    for i, stamp in enumerate(ns):
        header = {"stamp": {"sec": stamp // _NS, "nanosec": stamp % _NS}, "frame_id": ""}
        yield (
            DEFAULT_TOPIC,
            stamp,
            {
                "header": header,
                "name": joints,
                "position": log.q[i].tolist(),
                "velocity": [] if log.qd is None else log.qd[i].tolist(),
                "effort": [] if log.tau is None else log.tau[i].tolist(),
            },
        )
        for topic, names, arr in (
            (DEFAULT_COMMAND_TOPIC, joints, log.qdd),
            (DEFAULT_TARGET_TOPIC, targets, log.xdd),
        ):
            if arr is None:
                continue
            point = {
                "positions": [],
                "velocities": [],
                "accelerations": arr[i].tolist(),
                "effort": [],
                "time_from_start": {"sec": 0, "nanosec": 0},
            }
            yield topic, stamp, {"header": header, "joint_names": names, "points": [point]}


def _topic_types(log: JointLog) -> list[tuple[str, str]]:
    out = [(DEFAULT_TOPIC, JOINT_STATE)]
    if log.qdd is not None:
        out.append((DEFAULT_COMMAND_TOPIC, TRAJECTORY))
    if log.xdd is not None:
        out.append((DEFAULT_TARGET_TOPIC, TRAJECTORY))
    return out


def write_rosbag(log: JointLog, path: Path) -> None:
    """Write ``log`` as a ROS 1 bag file (``.bag``, bz2-compressed chunks).

    Topics and message types as in the module docstring (ROS 1 Noetic definitions
    embedded); every message's ``header.stamp`` and log time are ``round(t * 1e9)`` ns.
    ``/joint_commands`` and ``/task_targets`` are written only when the log has qdd resp.
    xdd.  bz2 compression also makes a damaged chunk detectable (CRC) when read back.

    Args:
        log: the log.
        path: the bag to create; it must not exist.

    Raises:
        LogError: rosbags missing, ``path`` exists, or times outside ROS 1's range.
    """
    try:
        from rosbags.rosbag1 import Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise LogError(_NEED_ROSBAGS_W) from None
    p = Path(path)
    if p.exists():
        raise LogError(f"cannot write {p}: it exists already")
    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    records = list(_records(log, p, 2**32 - 1))
    made = False
    try:
        writer = Writer(p)
        writer.set_compression(Writer.CompressionFormat.BZ2)
        with writer:
            made = True
            conns = {
                topic: writer.add_connection(topic, msgtype, typestore=store)
                for topic, msgtype in _topic_types(log)
            }
            build = _ros_builder(types, ros1=True)
            for seq, (topic, stamp, fields) in enumerate(records):
                conn = conns[topic]
                msg = build(conn.msgtype, fields, seq)
                writer.write(conn, stamp, store.serialize_ros1(msg, conn.msgtype))
    except Exception as exc:
        if made:
            p.unlink(missing_ok=True)
        raise LogError(f"cannot write {p}: {_first_line(exc)}") from None


def _ros_builder(types: Any, *, ros1: bool) -> Callable[[str, dict[str, Any], int], Any]:
    """A function building rosbags message objects from :func:`_records` fields."""
    Header = types["std_msgs/msg/Header"]
    Time = types["builtin_interfaces/msg/Time"]
    Duration = types["builtin_interfaces/msg/Duration"]
    JointState = types[JOINT_STATE]
    Trajectory = types[TRAJECTORY]
    Point = types["trajectory_msgs/msg/JointTrajectoryPoint"]

    def arr(values: list[float]) -> FloatArray:
        return np.array(values, dtype=np.float64)

    def build(msgtype: str, fields: dict[str, Any], seq: int) -> Any:
        hdr = fields["header"]
        extra = {"seq": seq} if ros1 else {}
        header = Header(**extra, stamp=Time(**hdr["stamp"]), frame_id=hdr["frame_id"])
        if msgtype == JOINT_STATE:
            return JointState(
                header=header,
                name=list(fields["name"]),
                position=arr(fields["position"]),
                velocity=arr(fields["velocity"]),
                effort=arr(fields["effort"]),
            )
        points = [
            Point(
                positions=arr(pt["positions"]),
                velocities=arr(pt["velocities"]),
                accelerations=arr(pt["accelerations"]),
                effort=arr(pt["effort"]),
                time_from_start=Duration(**pt["time_from_start"]),
            )
            for pt in fields["points"]
        ]
        return Trajectory(header=header, joint_names=list(fields["joint_names"]), points=points)

    return build


def write_mcap(log: JointLog, path: Path) -> None:
    """Write ``log`` as a standalone MCAP file of ROS 2 messages.

    Profile ``ros2``, CDR-encoded messages, ``ros2msg`` schemas embedded (the ROS 2 Humble
    definitions, with their dependencies), chunks with CRCs (zstd-compressed when
    ``zstandard`` is installed), and a summary.
    Topics, message types and stamps as :func:`write_rosbag`.

    Args:
        log: the log.
        path: the file to write (replaced if it exists).

    Raises:
        LogError: mcap-ros2-support missing or times outside ROS 2's range.
    """
    try:
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer
    except ImportError:
        raise LogError(_NEED_MCAP_W) from None
    # mcap compresses chunks with zstandard when it is there
    has_zstd = importlib.util.find_spec("zstandard") is not None
    compression = CompressionType.ZSTD if has_zstd else CompressionType.NONE
    p = Path(path)
    records = list(_records(log, p, 2**31 - 1))
    try:
        with open(p, "wb") as fh:
            writer: Any = Writer(fh, compression=compression)
            schemas = {
                topic: writer.register_msgdef(msgtype, ROS2_MSGDEFS[msgtype])
                for topic, msgtype in _topic_types(log)
            }
            for topic, stamp, fields in records:
                writer.write_message(
                    topic, schemas[topic], fields, log_time=stamp, publish_time=stamp
                )
            writer.finish()
    except Exception as exc:
        p.unlink(missing_ok=True)
        raise LogError(f"cannot write {p}: {_first_line(exc)}") from None
