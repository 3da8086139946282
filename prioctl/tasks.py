"""Task spaces: which components of the task site a primitive controls.

A task space is declared by name in a preset (``components = ["pos_x", "pos_y"]``), not
hard-coded, so other robots and tasks are declared the same way.  Components:

- ``pos_x``, ``pos_y``, ``pos_z``: the site origin in the world frame [m].
- ``normal_x``, ``normal_y``, ``normal_z``: the site's z axis n (the racket normal) in the
  world frame [-].  A face-up racket has n = (0, 0, 1); its *tilt* is (n_x, n_y).

For the normal n = R e_z, ṅ = ω × n = −[n]× ω, so its Jacobian is −[n]× J_ω and its
drift is α₀ × n + ω × (ω × n), with α₀ = J̇_ω q̇ the site's angular acceleration at q̈ = 0.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from prioctl.errors import InvalidParameterError, UnknownNameError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.robot import Robot, SiteKinematics

    FloatArray = NDArray[np.float64]

COMPONENTS: tuple[str, ...] = ("pos_x", "pos_y", "pos_z", "normal_x", "normal_y", "normal_z")
"""Every component a task space may name."""

_AXIS = {"x": 0, "y": 1, "z": 2}


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class TaskState(NamedTuple):
    """A task space evaluated at one robot state.

    Attributes:
        x: task position, shape (m,).
        xd: task velocity ẋ = J q̇, shape (m,).
        jacobian: J(q), shape (m, nv).
        drift: J̇ q̇, so that ẍ = J q̈ + J̇ q̇, shape (m,).
    """

    x: FloatArray
    xd: FloatArray
    jacobian: FloatArray
    drift: FloatArray


class SiteQuantities(NamedTuple):
    """The 6 rows [p_x, p_y, p_z, n_x, n_y, n_z] of the task site, with their derivatives.

    Every task component is a slice of these rows.
    """

    value: FloatArray  # (6,)  [p; n]
    rate: FloatArray  # (6,)  [ṗ; ṅ]
    jacobian: FloatArray  # (6, nv)
    drift: FloatArray  # (6,)

    @classmethod
    def from_kinematics(cls, kin: SiteKinematics) -> SiteQuantities:
        """Position rows and normal rows of the site, with their Jacobians and drifts.

        Cross products are written out on Python floats: this runs every control tick,
        and ``np.cross`` on 3-vectors costs more than the rest of it.
        """
        pose, vel, jac, acc = kin.pose, kin.velocity, kin.jacobian, kin.drift
        p0, p1, p2 = pose[:3, 3].tolist()
        n0, n1, n2 = pose[:3, 2].tolist()
        v0, v1, v2, w0, w1, w2 = vel.tolist()
        a0, a1, a2 = acc[3:].tolist()
        # ṅ = ω × n
        d0, d1, d2 = w1 * n2 - w2 * n1, w2 * n0 - w0 * n2, w0 * n1 - w1 * n0
        value = np.array((p0, p1, p2, n0, n1, n2))
        rate = np.array((v0, v1, v2, d0, d1, d2))
        # J_n = −[n]× J_ω
        minus_skew_n = np.array(((0.0, n2, -n1), (-n2, 0.0, n0), (n1, -n0, 0.0)))
        out_j = np.concatenate((jac[:3], minus_skew_n @ jac[3:]))
        # n̈ at q̈ = 0: α₀ × n + ω × ṅ
        drift = np.concatenate(
            (
                acc[:3],
                (
                    a1 * n2 - a2 * n1 + w1 * d2 - w2 * d1,
                    a2 * n0 - a0 * n2 + w2 * d0 - w0 * d2,
                    a0 * n1 - a1 * n0 + w0 * d1 - w1 * d0,
                ),
            )
        )
        return cls(value=value, rate=rate, jacobian=out_j, drift=drift)


@dataclass(frozen=True)
class TaskSpace:
    """A named subset of the site's position/normal components.

    Args:
        name: the primitive's task-space name (e.g. ``"hit"``).
        components: component names from :data:`COMPONENTS`, in order.
    """

    name: str
    components: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.components:
            raise InvalidParameterError(
                "components", f"TaskSpace {self.name!r}", "a non-empty list", list(self.components)
            )
        for c in self.components:
            if c not in COMPONENTS:
                raise UnknownNameError("task component", c, COMPONENTS, where=f"task {self.name!r}")
        if len(set(self.components)) != len(self.components):
            raise InvalidParameterError(
                "components", f"TaskSpace {self.name!r}", "distinct names", list(self.components)
            )

    @property
    def dim(self) -> int:
        """Number of task dimensions m."""
        return len(self.components)

    @property
    def rows(self) -> tuple[int, ...]:
        """Indices into the 6 site rows [p_x, p_y, p_z, n_x, n_y, n_z]."""
        return tuple(
            (0 if c.startswith("pos_") else 3) + _AXIS[c.rsplit("_", 1)[1]] for c in self.components
        )

    def evaluate(self, site: SiteQuantities) -> TaskState:
        """Slice this task's rows out of the site quantities."""
        r = list(self.rows)
        return TaskState(
            x=site.value[r], xd=site.rate[r], jacobian=site.jacobian[r], drift=site.drift[r]
        )


def stack_tasks(tasks: Sequence[TaskSpace]) -> tuple[int, ...]:
    """Site rows of several task spaces, concatenated in order."""
    out: list[int] = []
    for t in tasks:
        out.extend(t.rows)
    return tuple(out)


class TaskStack:
    """Several task spaces in a fixed order, evaluated together (the control-loop path).

    Args:
        tasks: the task spaces, e.g. in priority order (highest first).
    """

    def __init__(self, tasks: Sequence[TaskSpace]) -> None:
        self.tasks = tuple(tasks)
        self.rows = np.array(stack_tasks(self.tasks), dtype=np.intp)
        self.sizes = tuple(t.dim for t in self.tasks)
        bounds = np.cumsum((0, *self.sizes))
        self.slices = tuple(slice(int(a), int(b)) for a, b in itertools.pairwise(bounds))
        self.dim = int(bounds[-1])
        from prioctl._kernels import (  # numba: only on the control path
            site_rows_from_joint,
            site_task_rows,
        )

        self._kernel = site_task_rows
        self._joint_kernel = site_rows_from_joint

    def evaluate_state(self, robot: Robot, q: FloatArray, qd: FloatArray) -> TaskState:
        """All tasks' rows stacked at the robot state (q, q̇): one Pinocchio forward pass and
        one compiled kernel (the control-loop path).

        The same numbers as ``evaluate_kinematics(robot.site_kinematics(q, qd))``: the kernel
        applies the site's placement to Pinocchio's joint kinematics with Pinocchio's own
        formulas (``Robot.site_joint_views``) instead of four Python calls of its frame
        functions.  The four arrays are views of one fresh buffer.
        """
        views = robot.site_joint_views
        if views is None:
            return self.evaluate_kinematics(robot.site_kinematics(q, qd))
        m, nv = self.dim, robot.nv
        robot.joint_kinematics(q, qd)
        ws = np.empty(m * (3 + nv))
        self._joint_kernel(*views, self.rows, ws)
        return TaskState(
            x=ws[:m], xd=ws[m : 2 * m], jacobian=ws[3 * m :].reshape(m, nv), drift=ws[2 * m : 3 * m]
        )

    def evaluate_kinematics(self, kin: SiteKinematics) -> TaskState:
        """All tasks' rows stacked, straight from the site kinematics (compiled kernel).

        The same numbers as ``evaluate(SiteQuantities.from_kinematics(kin))``, without the
        dozen small NumPy calls (this runs every control tick).
        """
        m, nv = self.dim, kin.jacobian.shape[1]
        x, xd, drift = np.empty(m), np.empty(m), np.empty(m)
        jac = np.empty((m, nv))
        self._kernel(kin.pose, kin.velocity, kin.jacobian, kin.drift, self.rows, x, xd, jac, drift)
        return TaskState(x=x, xd=xd, jacobian=jac, drift=drift)

    def evaluate(self, site: SiteQuantities) -> TaskState:
        """All tasks' rows stacked: x (M,), ẋ (M,), J (M, nv), J̇q̇ (M,)."""
        r = self.rows
        return TaskState(
            x=site.value[r], xd=site.rate[r], jacobian=site.jacobian[r], drift=site.drift[r]
        )
