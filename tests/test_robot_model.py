"""The one MJCF file: MuJoCo and Pinocchio agree on it, and it is what the generator writes."""

from __future__ import annotations

import importlib.util

import mujoco
import numpy as np
import pytest

from prioctl.preset import Preset, data_dir
from prioctl.robot import Robot
from prioctl.sim.agreement import compare_models

TOL = 1e-8


def test_mujoco_and_pinocchio_agree_on_site_pose_jacobian_and_mass_matrix(robot: Robot) -> None:
    """100 random configurations within the limits, independent of compare_models."""
    model = mujoco.MjModel.from_xml_string(robot.mjcf_text)
    data = mujoco.MjData(model)
    sid = model.site(robot.site).id
    rng = np.random.default_rng(12345)
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    full = np.zeros((model.nv, model.nv))
    for _ in range(100):
        q = rng.uniform(robot.lower, robot.upper)
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        mujoco.mj_jacSite(model, data, jp, jr, sid)
        mujoco.mj_fullM(model, data, full)
        kin = robot.site_kinematics(q, np.zeros(robot.nv))
        np.testing.assert_allclose(kin.position, data.site_xpos[sid], rtol=0, atol=TOL)
        np.testing.assert_allclose(
            kin.rotation, data.site_xmat[sid].reshape(3, 3), rtol=0, atol=TOL
        )
        np.testing.assert_allclose(kin.jacobian, np.vstack([jp, jr]), rtol=0, atol=TOL)
        m_pin = robot.mass_matrix(q)
        assert np.abs(m_pin - full).max() <= TOL * np.abs(full).max()


def test_compare_models_reports_the_same_agreement(robot: Robot) -> None:
    agr = compare_models(robot, n=20, seed=1)
    assert agr.n == 20
    assert agr.worst() < TOL
    assert agr.worst() > 0.0  # exactly zero would mean it compared a model with itself


def test_robot_inverse_dynamics_matches_mujoco_forward_dynamics(robot: Robot) -> None:
    """τ = RNEA(q, q̇, q̈) fed to MuJoCo as joint forces gives back q̈."""
    model = mujoco.MjModel.from_xml_string(robot.mjcf_text)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(robot.lower, robot.upper)
        qd = rng.normal(size=robot.nv)
        qdd = rng.normal(size=robot.nv)
        data.qpos[:], data.qvel[:] = q, qd
        data.qfrc_applied[:] = robot.inverse_dynamics(q, qd, qdd)
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.qacc, qdd, rtol=1e-8, atol=1e-8)


def test_committed_wam_mjcf_is_the_generator_output() -> None:
    spec = importlib.util.spec_from_file_location("generate_wam", data_dir() / "generate_wam.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert (data_dir() / "wam7.xml").read_text(encoding="utf-8") == mod.generate()


def test_mjcf_follows_the_dh_table(robot: Robot) -> None:
    """Site pose at random q equals the product of Spong DH transforms and the racket offset."""
    from prioctl_data import generate_wam as g

    def dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        return np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0, sa, ca, d],
                [0, 0, 0, 1],
            ]
        )

    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(robot.lower, robot.upper)
        t = np.eye(4)
        for i in range(7):
            t = t @ dh(q[i], g.DH_D[i], g.DH_A[i], g.DH_ALPHA[i])
        tool = np.eye(4)
        tool[2, 3] = g.RACKET_HANDLE
        t = t @ tool
        p, r = robot.site_pose(q)
        np.testing.assert_allclose(p, t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(r, t[:3, :3], atol=1e-12)


def test_link_masses_and_joint_limits_are_the_published_ones(robot: Robot) -> None:
    masses = [robot.model.inertias[i].mass for i in range(1, 8)]
    np.testing.assert_allclose(masses, [10.77, 3.87, 1.80, 2.17, 0.357, 0.409, 0.0755])
    np.testing.assert_allclose(robot.lower, [-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0])
    np.testing.assert_allclose(robot.upper, [2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0])


def test_default_posture_is_face_up_well_conditioned_and_inside_limits(
    preset: Preset, robot: Robot
) -> None:
    from prioctl.posture import posture_report

    rep = posture_report(robot, preset.q0, [p.task for p in preset.primitives.values()])
    assert np.degrees(rep.tilt) < 1.0
    assert rep.sigma_min > 0.2
    assert rep.limit_margin > 0.5
    assert 0.3 < rep.position[2] < 0.6


@pytest.mark.slow
def test_find_posture_finds_a_face_up_posture(preset: Preset, robot: Robot) -> None:
    from prioctl.posture import find_posture, posture_report

    tasks = [p.task for p in preset.primitives.values()]
    q = find_posture(robot, tasks, np.random.default_rng(0), height=0.4, restarts=6)
    rep = posture_report(robot, q, tasks)
    assert np.degrees(rep.tilt) < 1.0
    assert abs(rep.position[2] - 0.4) < 0.01
    assert rep.sigma_min > 0.1


def _wam_with_extra_sites() -> str:
    """The WAM with two more sites: one tilted and offset on the last link, one on link 5
    (moved by joints 1-5 only)."""
    text = (data_dir() / "wam7.xml").read_text(encoding="utf-8")
    end = '<site name="racket_centre" pos="0 0 0.08" size="0.01"/>'
    mid = '<geom name="link5_geom" type="capsule" size="0.04" fromto="0 0 0 0 0 0.3"/>'
    assert end in text and mid in text
    text = text.replace(
        end, end + '<site name="tilted" pos="0.03 -0.02 0.08" euler="0.3 -0.2 0.5" size="0.01"/>'
    )
    return text.replace(
        mid, mid + '<site name="elbow" pos="0.02 0.01 0.1" euler="0.1 0.4 -0.3" size="0.01"/>'
    )


@pytest.mark.parametrize("site", ["racket_centre", "tilted", "elbow"])
def test_site_rows_from_pinocchio_joint_data_are_its_frame_functions_to_the_bit(site: str) -> None:
    """The control loop's kernel (``Robot.site_joint_views`` + ``site_rows_from_joint``)
    reproduces Pinocchio's updateFramePlacement / getFrameVelocity / getFrameJacobian /
    getFrameClassicalAcceleration: within 1e-12 and, with this Pinocchio build, to the bit
    (what keeps recordings identical)."""
    from prioctl.tasks import COMPONENTS, TaskSpace, TaskStack

    robot = Robot(_wam_with_extra_sites(), site)
    views = robot.site_joint_views
    assert views is not None
    support = views[5][12:]
    assert support.tolist() == ([1.0] * 5 + [0.0] * 2 if site == "elbow" else [1.0] * 7)
    every = TaskStack([TaskSpace("all", COMPONENTS)])
    rng = np.random.default_rng(7)
    for _ in range(300):
        q = rng.uniform(robot.lower, robot.upper)
        qd = rng.normal(scale=rng.choice([0.01, 1.0, 5.0]), size=robot.nv)
        ref = every.evaluate_kinematics(robot.site_kinematics(q, qd))
        fast = every.evaluate_state(robot, q, qd)
        for name, a, b in zip(ref._fields, ref, fast, strict=True):
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12, err_msg=name)
            np.testing.assert_array_equal(b, a, err_msg=f"{name}: not Pinocchio's bits")
    if site == "elbow":  # the columns of joints 6 and 7 do not move the site
        np.testing.assert_array_equal(fast.jacobian[:, 5:], 0.0)


def test_site_joint_views_look_at_the_pinocchio_data(robot: Robot) -> None:
    """They are views (not copies): joint_kinematics changes what they show."""
    views = robot.site_joint_views
    assert views is not None
    rot, trans, vel, acc, jac, consts = views
    assert rot.shape == (3, 3) and trans.shape == (3,) and vel.shape == acc.shape == (6,)
    assert jac.shape == (6, robot.nv) and consts.shape == (12 + robot.nv,)
    rng = np.random.default_rng(3)
    for _ in range(3):
        q, qd = rng.uniform(robot.lower, robot.upper), rng.normal(size=robot.nv)
        robot.joint_kinematics(q, qd)
        joint = robot.model.frames[robot.frame_id].parentJoint
        np.testing.assert_array_equal(trans, robot.data.oMi[joint].translation)
        np.testing.assert_array_equal(vel, robot.data.v[joint].vector)
        np.testing.assert_array_equal(jac, robot.data.J)
