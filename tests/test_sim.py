"""The MuJoCo stepper: computed torque gives the commanded q̈, limits clip, the ball bounces."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from prioctl.preset import Preset
from prioctl.robot import Robot
from prioctl.sim import Simulation
from prioctl.teacher import nullspace_control


@pytest.fixture(scope="module")
def sim(preset: Preset, robot: Robot) -> Simulation:
    return Simulation(preset, robot)


def test_control_and_physics_rates_follow_the_preset(sim: Simulation, preset: Preset) -> None:
    assert sim.model.opt.timestep == preset.physics_timestep <= 0.0005
    assert sim.substeps * preset.physics_timestep == pytest.approx(1.0 / preset.control_rate)


def test_computed_torque_produces_the_commanded_acceleration(sim: Simulation) -> None:
    """With the torque the stepper applies, MuJoCo's forward dynamics gives q̈ = u."""
    rng = np.random.default_rng(0)
    rob = sim.robot
    for _ in range(20):
        q = rng.uniform(rob.lower + 0.3, rob.upper - 0.3)
        qd = rng.normal(scale=0.5, size=7)
        u = rng.normal(scale=2.0, size=7)
        sim.reset(q, qd, ball_pos=np.array([2.0, 2.0, 2.0]))
        tau, clipped = sim.torque_for(q, qd, u)
        assert not clipped
        sim.data.ctrl[sim.actuator_index] = tau
        mujoco.mj_forward(sim.model, sim.data)
        np.testing.assert_allclose(sim.data.qacc[sim.dof_index], u, rtol=1e-8, atol=1e-8)


def test_one_control_tick_integrates_the_command(sim: Simulation) -> None:
    rob = sim.robot
    q = (rob.lower + rob.upper) / 2
    u = np.linspace(-1.0, 1.0, 7)
    sim.reset(q, np.zeros(7), ball_pos=np.array([2.0, 2.0, 2.0]))
    res = sim.step(u)
    assert not res.clipped
    dt = sim.control_dt
    np.testing.assert_allclose(sim.qd, u * dt, rtol=2e-3, atol=1e-6)
    assert sim.time == pytest.approx(dt)


def test_torque_limits_clip_and_are_flagged(sim: Simulation) -> None:
    rob = sim.robot
    q = (rob.lower + rob.upper) / 2
    sim.reset(q, np.zeros(7))
    u = np.full(7, 1e4)
    wanted = rob.inverse_dynamics(q, np.zeros(7), u)
    res = sim.step(u)
    assert res.clipped
    over = np.abs(wanted) > sim.torque_limit
    assert over.sum() >= 5
    np.testing.assert_allclose(res.torque[over], np.sign(wanted[over]) * sim.torque_limit[over])
    np.testing.assert_allclose(res.torque[~over], wanted[~over])
    np.testing.assert_allclose(sim.data.ctrl[sim.actuator_index], res.torque)
    small = sim.step(np.zeros(7))
    assert not small.clipped


def test_ball_dropped_on_the_held_racket_bounces_with_restitution_near_0_855(
    sim: Simulation, preset: Preset
) -> None:
    """Drop from 0.3 m onto the racket held at q₀: e = −v_after / v_before per impact."""
    rob = sim.robot
    top = rob.site_pose(preset.q0)[0]
    sim.reset(preset.q0, ball_pos=top + np.array([0.0, 0.0, 0.3]), ball_vel=np.zeros(3))
    vz = []
    for _ in range(1500):  # 3 s
        q, qd = sim.q, sim.qd
        sim.step(nullspace_control(q, qd, preset.q0, preset.kp_null, preset.kd_null), q, qd)
        vz.append(sim.ball_state()[1][2])
    v = np.array(vz)
    impacts = np.where((v[:-1] < -0.5) & (v[1:] > 0))[0]
    assert len(impacts) >= 3
    e = []
    for i in impacts[:3]:
        g_dt = 9.81 * sim.control_dt
        before, after = v[i - 1] - g_dt, v[i + 2] + 2 * g_dt  # undo gravity over the gap
        e.append(-after / before)
    assert 0.80 <= float(np.mean(e)) <= 0.90, e


def test_step_clips_and_writes_the_controls_like_torque_for(sim: Simulation) -> None:
    """The compiled clip-and-write path of step equals torque_for (RNEA, clip_in_place)."""
    rng = np.random.default_rng(11)
    rob = sim.robot
    for scale in (1.0, 1e3, 1e5):
        q = rng.uniform(rob.lower + 0.3, rob.upper - 0.3)
        qd = rng.normal(scale=0.5, size=7)
        u = rng.normal(scale=scale, size=7)
        sim.reset(q, qd, ball_pos=np.array([2.0, 2.0, 2.0]))
        tau, clipped = sim.torque_for(q, qd, u)
        res = sim.step(u, q, qd)
        np.testing.assert_array_equal(res.torque, tau)
        assert res.clipped == clipped
        np.testing.assert_array_equal(sim.data.ctrl[sim.actuator_index], tau)
    assert res.clipped  # the largest commands are clipped


def test_state_views_are_the_mujoco_state_not_copies(sim: Simulation, preset: Preset) -> None:
    views = sim.state_views()
    assert views is not None
    q, qd = views
    sim.reset(preset.q0, np.full(7, 0.1), ball_pos=np.array([2.0, 2.0, 2.0]))
    np.testing.assert_array_equal(q, sim.q)
    sim.step(np.zeros(7))
    np.testing.assert_array_equal(q, sim.q)  # moved with the simulation
    np.testing.assert_array_equal(qd, sim.qd)
    assert sim.q is not sim.q  # the properties still copy
