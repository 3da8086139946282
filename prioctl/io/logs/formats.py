"""Any log, whatever its format: which format a file is (:func:`log_format`), reading one
with its numbers checked (:func:`read_log`, what ``prioctl import`` reads) and writing one
(:func:`write_log`, what ``prioctl export`` writes)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from prioctl.io.logs import ros
from prioctl.io.logs.columns import read_csv, read_npz, write_csv, write_npz
from prioctl.io.logs.joint_log import JointLog, LogError, check_log, select_joints

if TYPE_CHECKING:
    import os

__all__ = ["FORMATS", "log_format", "read_log", "write_log"]

FORMATS = ("csv", "npz", "rosbag", "mcap")
_SUFFIX = {".csv": "csv", ".npz": "npz", ".bag": "rosbag", ".mcap": "mcap", ".db3": "rosbag"}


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
        reader = ros.read_rosbag if kind == "rosbag" else ros.read_mcap
        log = reader(
            p, topic=topic, command_topic=command_topic, target_topic=target_topic, joints=joints
        )
    if joints is not None:
        log = select_joints(log, joints)
    check_log(log)
    return log


def write_log(log: JointLog, path: str | os.PathLike[str], fmt: str, *, comment: str = "") -> None:
    """Write ``log`` to ``path`` in format ``fmt`` (not atomic: the caller stages it)."""
    if fmt == "csv":
        write_csv(log, path, comment=comment)
    elif fmt == "npz":
        write_npz(log, path)
    elif fmt in ("rosbag", "mcap"):
        (ros.write_rosbag if fmt == "rosbag" else ros.write_mcap)(log, Path(path))
    else:
        raise LogError(f"unknown log format {fmt!r}; valid: {', '.join(FORMATS)}")
