"""The default posture q₀: racket face-up, well away from singularities and joint limits.

DESIGN.md §3: with j5 = 0 a face-up racket needs j2 + j4 + j6 = 0, which leaves a nearly
straight, near-singular elbow; so q₀ is chosen by optimization over all joints.  The same
checks (:func:`posture_report`) hold the preset's q₀ in the tests and are printed by
``prioctl robot check``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from prioctl.tasks import SiteQuantities, TaskSpace, stack_tasks

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.robot import Robot

    FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PostureReport:
    """How good a posture is for the tasks.

    Attributes:
        position: task-site position [m], shape (3,).
        normal: site z axis (racket normal) in world, shape (3,).
        tilt: angle between the normal and world up [rad].
        sigma_min: smallest singular value of the stacked task Jacobian.
        limit_margin: smallest distance of any joint to its limits [rad].
    """

    position: FloatArray
    normal: FloatArray
    tilt: float
    sigma_min: float
    limit_margin: float


def task_jacobian(robot: Robot, q: FloatArray, tasks: Sequence[TaskSpace]) -> FloatArray:
    """The stacked Jacobian of several task spaces at q, shape (Σm, nv)."""
    kin = robot.site_kinematics(q, np.zeros(robot.nv))
    site = SiteQuantities.from_kinematics(kin)
    return site.jacobian[list(stack_tasks(tasks))]


def posture_report(robot: Robot, q: FloatArray, tasks: Sequence[TaskSpace]) -> PostureReport:
    """Measure a posture: racket height and tilt, conditioning, joint-limit margin."""
    p, r = robot.site_pose(q)
    n = r[:, 2]
    sv = np.linalg.svd(task_jacobian(robot, q, tasks), compute_uv=False)
    return PostureReport(
        position=p,
        normal=n,
        tilt=float(np.arccos(np.clip(n[2], -1.0, 1.0))),
        sigma_min=float(sv[-1]),
        limit_margin=float(np.min(robot.limit_margin(q))),
    )


def find_posture(
    robot: Robot,
    tasks: Sequence[TaskSpace],
    rng: np.random.Generator,
    *,
    height: float = 0.45,
    restarts: int = 32,
    margin_cap: float = 0.6,
) -> FloatArray:
    """Search a face-up posture at a given site height by random-restart optimization.

    Minimizes  1000 ‖n − e_z‖² + 1000 (z − height)² + y² + min(x, 0)² − σ_min(J)
    − min(margin, cap)
    over all joints within their limits (L-BFGS-B), from ``restarts`` uniform starts.
    The y² and min(x, 0)² terms place the site in front of the base (towards +x).

    Args:
        robot: the robot.
        tasks: the task spaces whose stacked Jacobian must be well conditioned.
        rng: all random starts come from it.
        height: wanted site height above the base frame [m].
        restarts: number of random starts.
        margin_cap: joint-limit margin beyond which no more is rewarded [rad].

    Returns:
        the best posture found, shape (nq,) [rad].
    """
    import scipy.optimize

    rows = list(stack_tasks(tasks))
    zero = np.zeros(robot.nv)

    def cost(q: FloatArray) -> float:
        kin = robot.site_kinematics(q, zero)
        site = SiteQuantities.from_kinematics(kin)
        n = site.value[3:]
        p = site.value[:3]
        sv = np.linalg.svd(site.jacobian[rows], compute_uv=False)
        margin = min(float(np.min(robot.limit_margin(q))), margin_cap)
        return float(
            1000 * (n[0] ** 2 + n[1] ** 2 + (n[2] - 1.0) ** 2)
            + 1000 * (p[2] - height) ** 2
            + p[1] ** 2
            + min(p[0], 0.0) ** 2
            - sv[-1]
            - margin
        )

    bounds = list(zip(robot.lower, robot.upper, strict=True))
    best_q, best_c = None, np.inf
    for _ in range(restarts):
        start = rng.uniform(robot.lower, robot.upper)
        res = scipy.optimize.minimize(cost, start, method="L-BFGS-B", bounds=bounds)
        if res.fun < best_c:
            best_q, best_c = res.x, float(res.fun)
    assert best_q is not None
    return np.asarray(best_q, dtype=float)
