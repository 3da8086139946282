"""Task-space diagnostics of a control law: does u do what every task asks for?

A law is judged by what its command does in task space, not by how close it is to the
teacher's joint accelerations (two commands may differ in the null space and both do the
task).  For a command u at (q, q̇) the task acceleration of task j is ẍ_j = J_j(q) u +
J̇_j(q, q̇) q̇ (J and J̇q̇ from the Pinocchio model of :mod:`prioctl.robot` through
:class:`prioctl.tasks.TaskStack`: the same kinematics the teacher and the simulator use),
and the error against the desired ẍ_j = π_j(x_j, ẋ_j, z) recorded on the sample is

    e_ij = RMS over primitive i's samples of (J_j u + J̇_j q̇ − ẍ_j)
           / RMS of ẍ_j over primitive j's own demonstrations,

one number per primitive i whose data are looked at and task j (RMS over samples and the
task's components).  The mean over i and j is the law's task-space error; a law that does
all tasks everywhere has 0, a law that commands u₀ alone about 1.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import os

    from numpy.typing import NDArray

    from prioctl.io.demos import Demos
    from prioctl.laws.law import PrioritizedLaw
    from prioctl.robot import Robot
    from prioctl.tasks import TaskSpace

    FloatArray = NDArray[np.float64]


def task_kinematics(
    robot: Robot, tasks: Sequence[TaskSpace], Q: FloatArray, QD: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """J (T, M, nv) and J̇q̇ (T, M) of the stacked tasks at every state of a batch."""
    from prioctl.tasks import TaskStack

    stack = TaskStack(tasks)
    T = Q.shape[0]
    jac = np.empty((T, stack.dim, robot.nv))
    drift = np.empty((T, stack.dim))
    for t in range(T):
        st = stack.evaluate_kinematics(robot.site_kinematics(Q[t], QD[t]))
        jac[t] = st.jacobian
        drift[t] = st.drift
    return jac, drift


def task_residual_ms(
    U: FloatArray, jac: FloatArray, drift: FloatArray, xdd: FloatArray, slices: Sequence[slice]
) -> FloatArray:
    """Per task, the sum over samples and components of (J u + J̇q̇ − ẍ)² → (P,).

    Args:
        U: commands (T, nv).
        jac, drift: the stacked tasks' J (T, M, nv) and J̇q̇ (T, M).
        xdd: the stacked desired accelerations (T, M).
        slices: each task's rows in the stack.
    """
    res = np.einsum("tmv,tv->tm", jac, U) + drift - xdd  # (T, M)
    sq = res * res
    return np.array([float(sq[:, sl].sum()) for sl in slices])


@dataclass(frozen=True)
class TaskSpaceErrors:
    """Task-space errors of a law on demonstrations (see the module docstring).

    Attributes:
        primitives: the primitives, in the law's priority order (highest first).
        relative: e_ij, (P, P): row i = primitive i's samples, column j = task j.
        absolute: RMS of the residual itself [task units/s²], (P, P).
        xdd_rms: RMS of ẍ_j over primitive j's own demonstrations, (P,).
        joint: per primitive i, ‖Δu_law − (u − u₀)‖ / ‖u − u₀‖ over its samples, (P,).
        samples: samples per primitive, (P,).
    """

    primitives: tuple[str, ...]
    relative: FloatArray
    absolute: FloatArray
    xdd_rms: FloatArray
    joint: FloatArray
    samples: NDArray[np.int64]

    @property
    def mean(self) -> float:
        """Mean of e_ij over every primitive i and task j."""
        return float(np.mean(self.relative))

    @property
    def priority_weighted(self) -> float:
        """Mean of e_ij with task j weighted by its rank (P for the highest … 1)."""
        P = len(self.primitives)
        w = np.arange(P, 0, -1, dtype=np.float64)
        return float(np.mean(self.relative @ w) / w.sum())

    @property
    def joint_mean(self) -> float:
        """Mean over primitives of the joint-space error."""
        return float(np.mean(self.joint))

    def score(self, rule: str) -> float:
        """The number a selection rule (:data:`prioctl.laws.settings.RULES`) minimizes."""
        if rule == "task":
            return self.mean
        if rule == "task-priority":
            return self.priority_weighted
        if rule == "joint":
            return self.joint_mean
        from prioctl.errors import UnknownNameError
        from prioctl.laws.settings import RULES

        raise UnknownNameError("selection rule", rule, RULES)

    def lines(self) -> list[str]:
        """A small table: one row per primitive's data, one column per task."""
        w = max(8, *(len(n) for n in self.primitives))
        head = "data \\ task".ljust(w + 2) + "".join(f"{n:>{w}}" for n in self.primitives)
        rows = [head + f"{'joint':>{w}}"]
        for i, name in enumerate(self.primitives):
            cells = "".join(f"{x:>{w}.3f}" for x in self.relative[i])
            rows.append(f"{name:<{w + 2}}{cells}{self.joint[i]:>{w}.3f}")
        return rows

    def to_dict(self) -> dict[str, Any]:
        return {
            "primitives": list(self.primitives),
            "relative": self.relative.tolist(),
            "absolute": self.absolute.tolist(),
            "xdd_rms": self.xdd_rms.tolist(),
            "joint": self.joint.tolist(),
            "samples": self.samples.tolist(),
            "mean": self.mean,
            "priority_weighted": self.priority_weighted,
        }


def errors_from_sums(
    primitives: Sequence[str],
    sq_task: FloatArray,
    components: Sequence[int],
    samples: Sequence[int],
    xdd_rms: FloatArray,
    joint_sq: FloatArray,
    joint_ref_sq: FloatArray,
) -> TaskSpaceErrors:
    """Assemble :class:`TaskSpaceErrors` from summed squares.

    Args:
        primitives: names, (P,).
        sq_task: Σ (J_j u + J̇_j q̇ − ẍ_j)² over primitive i's samples, (P, P).
        components: task dimensions m_j, (P,).
        samples: samples per primitive, (P,).
        xdd_rms: RMS of ẍ_j in primitive j's data, (P,).
        joint_sq, joint_ref_sq: Σ‖Δu − (u − u₀)‖² and Σ‖u − u₀‖² per primitive, (P,).
    """
    n = np.asarray(samples, dtype=np.int64)
    m = np.asarray(components, dtype=np.float64)
    absolute = np.sqrt(sq_task / (n[:, None] * m[None, :]))
    relative = absolute / np.maximum(xdd_rms, 1e-300)[None, :]
    joint = np.sqrt(joint_sq / np.maximum(joint_ref_sq, 1e-300))
    return TaskSpaceErrors(
        primitives=tuple(primitives),
        relative=relative,
        absolute=absolute,
        xdd_rms=np.asarray(xdd_rms, dtype=np.float64),
        joint=joint,
        samples=n,
    )


def task_space_errors(
    law: PrioritizedLaw,
    demos: str | os.PathLike[str] | Demos,
    *,
    robot: Robot | None = None,
    primitives: Sequence[str] | None = None,
    masks: Mapping[str, NDArray[np.bool_]] | None = None,
) -> TaskSpaceErrors:
    """The task-space errors of ``law`` on demonstrations (in sample: no held-out folds).

    Args:
        law: a fitted law.
        demos: a demonstrations file, or an open :class:`~prioctl.io.demos.Demos`.
        robot: the robot model (default: the demonstrations' embedded one).
        primitives: whose data and tasks (default: the law's order).
        masks: optional per-primitive sample masks (e.g. held-out variants).

    Returns:
        the errors; e_ij uses the RMS of ẍ_j over *all* of primitive j's samples.
    """
    from prioctl.io.demos import Demos, load_demos

    d = demos if isinstance(demos, Demos) else load_demos(demos)
    try:
        names = tuple(primitives) if primitives is not None else law.order
        preset = d.preset
        rob = robot if robot is not None else preset.robot()
        tasks = [preset.primitive(n).task for n in names]
        dims = [t.dim for t in tasks]
        bounds = np.cumsum((0, *dims))
        slices = [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]
        xdd_rms = np.array([float(np.sqrt(np.mean(np.asarray(d[n].xdd[n]) ** 2))) for n in names])
        P = len(names)
        sq = np.zeros((P, P))
        joint_sq, joint_ref = np.zeros(P), np.zeros(P)
        samples = []
        for i, n in enumerate(names):
            p = d[n]
            sel = slice(None) if masks is None or n not in masks else masks[n]
            Q, QD = np.asarray(p.q)[sel], np.asarray(p.qd)[sel]
            xdd = {j: np.asarray(p.xdd[j])[sel] for j in law.primitives}
            U = law.control_batch(Q, QD, xdd)
            jac, drift = task_kinematics(rob, tasks, Q, QD)
            stacked = np.concatenate([xdd[j] for j in names], axis=1)
            sq[i] = task_residual_ms(U, jac, drift, stacked, slices)
            target = (np.asarray(p.u) - np.asarray(p.u0))[sel]
            joint_sq[i] = float(np.sum((U - law.nullspace(Q, QD) - target) ** 2))
            joint_ref[i] = float(np.sum(target**2))
            samples.append(Q.shape[0])
        return errors_from_sums(names, sq, dims, samples, xdd_rms, joint_sq, joint_ref)
    finally:
        if not isinstance(demos, Demos):
            d.close()
