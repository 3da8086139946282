"""DMPs → teacher → computed torque → MuJoCo: a primitive executed on the robot does what
its DMP says while the held primitives stay put."""

from __future__ import annotations

import numpy as np
import pytest

from prioctl.dmp import DMP
from prioctl.errors import ShapeMismatchError
from prioctl.preset import Preset
from prioctl.primitives import Primitive
from prioctl.robot import Robot
from prioctl.sim import Simulation
from prioctl.tasks import SiteQuantities
from prioctl.teacher import PrioritizedTeacher, TaskTarget, nullspace_control


def _run(preset: Preset, robot: Robot, active: str, delta: np.ndarray, gd: np.ndarray, T: float):
    sim = Simulation(preset, robot)
    sim.reset(preset.q0, ball_pos=np.array([3.0, 3.0, 0.0]))
    prims = [Primitive.from_preset(preset, n) for n in preset.primitive_names]
    order = [p for p in prims if p.name == active] + [p for p in prims if p.name != active]
    site = SiteQuantities.from_kinematics(robot.site_kinematics(sim.q, sim.qd))
    runners = []
    starts = {}
    for p in order:
        x0 = p.spec.task.evaluate(site).x
        starts[p.name] = x0
        if p.name == active:
            runners.append(p.start(x0, x0 + delta, gd, duration=T))
        else:
            runners.append(p.start(x0, x0, duration=T))
    teacher = PrioritizedTeacher("identity")
    n = round(T / sim.control_dt)
    track = []
    clipped = 0
    for _ in range(n):
        q, qd = sim.q, sim.qd
        site = SiteQuantities.from_kinematics(robot.site_kinematics(q, qd))
        targets = []
        for p, r in zip(order, runners, strict=True):
            st = p.spec.task.evaluate(site)
            targets.append(TaskTarget(st.jacobian, st.drift, p.desired(r, st)))
        u0 = nullspace_control(q, qd, preset.q0, preset.kp_null, preset.kd_null)
        res = sim.step(teacher.solve(targets, u0), q, qd)
        clipped += res.clipped
        for r in runners:
            r.step(sim.control_dt)
        site = SiteQuantities.from_kinematics(robot.site_kinematics(sim.q, sim.qd))
        track.append(
            [p.spec.task.evaluate(site).x - r.x for p, r in zip(order, runners, strict=True)]
        )
    site = SiteQuantities.from_kinematics(robot.site_kinematics(sim.q, sim.qd))
    final = {p.name: p.spec.task.evaluate(site) for p in order}
    return final, starts, clipped, track


@pytest.mark.parametrize(
    ("active", "delta", "gd"),
    [
        ("hit", np.array([0.08]), np.array([0.6])),
        ("move", np.array([0.10, -0.08]), np.zeros(2)),
        ("orient", np.array([0.15, -0.10]), np.zeros(2)),
    ],
)
def test_a_primitive_on_the_robot_reaches_its_goal_and_the_others_hold(
    preset: Preset, robot: Robot, active: str, delta: np.ndarray, gd: np.ndarray
) -> None:
    T = 0.6
    final, starts, clipped, track = _run(preset, robot, active, delta, gd, T)
    assert clipped == 0
    goal = starts[active] + delta
    # the DMP reaches (g, ġ) at T within 0.1 % of the distance (tests/test_dmp.py); the
    # robot follows the DMP through the PD feedback within a few mm
    np.testing.assert_allclose(final[active].x, goal, atol=5e-3)
    np.testing.assert_allclose(final[active].xd, gd, atol=0.05 + 0.1 * np.abs(gd).max())
    for name, st in final.items():
        if name != active:
            np.testing.assert_allclose(st.x, starts[name], atol=5e-3)
    assert np.max(np.abs(np.concatenate([np.concatenate(t) for t in track]))) < 0.01


def test_primitive_dimensions_must_match_the_task(preset: Preset) -> None:
    with pytest.raises(ShapeMismatchError, match="'move'"):
        Primitive(preset.primitive("move"), DMP.zero(1))
