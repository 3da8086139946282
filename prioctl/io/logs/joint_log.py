"""A robot's joint-space log as read from a file (:class:`JointLog`), and the checks of its
numbers: what every reader of :mod:`prioctl.io.logs` returns, whatever the format."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from prioctl.errors import PrioctlError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

__all__ = ["JOINT_FIELDS", "JointLog", "LogError", "check_log", "select_joints"]

# the joint-space column sets, in the order they are written
JOINT_FIELDS = ("q", "qd", "qdd", "tau")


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
