"""The analytic teacher: priorities hold, and it is the paper's minimum-N-norm solution."""

from __future__ import annotations

import numpy as np
import pytest

from prioctl.errors import InvalidParameterError, ShapeMismatchError
from prioctl.preset import Preset
from prioctl.robot import Robot
from prioctl.tasks import SiteQuantities, TaskStack
from prioctl.teacher import METRICS, PrioritizedTeacher, SmoothNoise, TaskTarget, nullspace_control
from tests.conftest import random_states


def _targets(robot: Robot, preset: Preset, q, qd, rng) -> list[TaskTarget]:
    site = SiteQuantities.from_kinematics(robot.site_kinematics(q, qd))
    out = []
    for spec in preset.primitives.values():
        st = spec.task.evaluate(site)
        out.append(TaskTarget(st.jacobian, st.drift, rng.normal(size=spec.task.dim)))
    return out


def _metric_matrix(metric: str, mass: np.ndarray) -> np.ndarray:
    return {"identity": np.eye(len(mass)), "inertia": mass, "inverse-inertia": np.linalg.inv(mass)}[
        metric
    ]


@pytest.mark.parametrize("metric", METRICS)
def test_top_task_acceleration_is_met(robot: Robot, preset: Preset, metric: str) -> None:
    """J₁ q̈ + J̇₁ q̇ = ẍ₁ to 1e-8 at random states, with lower tasks, u₀ and exploration."""
    teacher = PrioritizedTeacher(metric)
    rng = np.random.default_rng(0)
    for q, qd in random_states(robot, 50, 1):
        tasks = _targets(robot, preset, q, qd, rng)
        u = teacher.solve(
            tasks, rng.normal(size=7), mass=robot.mass_matrix(q), exploration=rng.normal(size=7)
        )
        top = tasks[0]
        np.testing.assert_allclose(top.jacobian @ u + top.drift, top.xdd, rtol=0, atol=1e-8)


@pytest.mark.parametrize("metric", METRICS)
def test_lower_tasks_and_nullspace_term_do_not_change_the_top_task(
    robot: Robot, preset: Preset, metric: str
) -> None:
    teacher = PrioritizedTeacher(metric)
    rng = np.random.default_rng(1)
    for q, qd in random_states(robot, 30, 2):
        tasks = _targets(robot, preset, q, qd, rng)
        mass = robot.mass_matrix(q)
        u0 = rng.normal(size=7)
        alone = teacher.solve(tasks[:1], u0, mass=mass)
        full = teacher.solve(tasks, u0, mass=mass, exploration=10 * rng.normal(size=7))
        # a lower task that directly contradicts the top one is overruled
        clash = TaskTarget(tasks[0].jacobian, tasks[0].drift, tasks[0].xdd + 5.0)
        fought = teacher.solve([tasks[0], clash, *tasks[1:]], u0, mass=mass)
        j, d = tasks[0].jacobian, tasks[0].drift
        for u in (full, fought):
            np.testing.assert_allclose(j @ u + d, j @ alone + d, rtol=0, atol=1e-8)


@pytest.mark.parametrize("metric", METRICS)
def test_single_task_equals_the_closed_form_minimum_n_norm_solution(
    robot: Robot, preset: Preset, metric: str
) -> None:
    """u = u₀ + N⁻¹Jᵀ(JN⁻¹Jᵀ)⁻¹(ẍ − J̇q̇ − J u₀) solves min ‖u − u₀‖_N s.t. J u + J̇q̇ = ẍ."""
    teacher = PrioritizedTeacher(metric)
    rng = np.random.default_rng(2)
    for q, qd in random_states(robot, 20, 3):
        site = SiteQuantities.from_kinematics(robot.site_kinematics(q, qd))
        st = TaskStack([s.task for s in preset.primitives.values()]).evaluate(site)
        xdd = rng.normal(size=st.x.shape[0])
        u0 = rng.normal(size=7)
        mass = robot.mass_matrix(q)
        n_inv = np.linalg.inv(_metric_matrix(metric, mass))
        j = st.jacobian
        expected = u0 + n_inv @ j.T @ np.linalg.solve(j @ n_inv @ j.T, xdd - st.drift - j @ u0)
        got = teacher.solve([TaskTarget(j, st.drift, xdd)], u0, mass=mass)
        np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("metric", METRICS)
def test_stacked_fast_path_equals_the_recursion(robot: Robot, preset: Preset, metric: str) -> None:
    teacher = PrioritizedTeacher(metric)
    rng = np.random.default_rng(3)
    for q, qd in random_states(robot, 30, 4):
        tasks = _targets(robot, preset, q, qd, rng)
        mass = robot.mass_matrix(q)
        u0, xi = rng.normal(size=7), rng.normal(size=7)
        fast = teacher.solve(tasks, u0, mass=mass, exploration=xi)
        slow = teacher.solve(tasks, u0, mass=mass, exploration=xi, method="recursive")
        np.testing.assert_allclose(fast, slow, rtol=1e-7, atol=1e-8)


def test_all_compatible_tasks_are_met_and_exploration_stays_in_the_null_space(
    robot: Robot, preset: Preset
) -> None:
    teacher = PrioritizedTeacher("inertia")
    rng = np.random.default_rng(4)
    for q, qd in random_states(robot, 20, 5):
        tasks = _targets(robot, preset, q, qd, rng)
        mass = robot.mass_matrix(q)
        u0 = rng.normal(size=7)
        plain = teacher.solve(tasks, u0, mass=mass)
        explored = teacher.solve(tasks, u0, mass=mass, exploration=rng.normal(size=7))
        assert np.linalg.norm(explored - plain) > 1e-3  # exploration did something
        for t in tasks:
            np.testing.assert_allclose(t.jacobian @ plain + t.drift, t.xdd, atol=1e-7)
            np.testing.assert_allclose(t.jacobian @ (explored - plain), 0.0, atol=1e-8)


def test_conflicting_lower_task_is_met_in_least_squares_within_the_null_space(
    robot: Robot, preset: Preset
) -> None:
    """With more task rows than joints, the lowest task's residual is orthogonal to what is
    left of the null space (the normal equations of the projected least-squares problem)."""
    teacher = PrioritizedTeacher("identity")
    rng = np.random.default_rng(5)
    for q, qd in random_states(robot, 10, 6):
        tasks = _targets(robot, preset, q, qd, rng)
        extra = TaskTarget(rng.normal(size=(4, 7)), rng.normal(size=4), rng.normal(size=4))
        u = teacher.solve([*tasks, extra], np.zeros(7))
        j_high = np.vstack([t.jacobian for t in tasks])
        p = np.eye(7) - np.linalg.pinv(j_high) @ j_high
        residual = extra.jacobian @ u + extra.drift - extra.xdd
        np.testing.assert_allclose(p @ extra.jacobian.T @ residual, 0.0, atol=1e-8)
        for t in tasks:
            np.testing.assert_allclose(t.jacobian @ u + t.drift, t.xdd, atol=1e-8)


def test_nullspace_control_is_the_paper_pd_law() -> None:
    q, qd, q0 = np.array([1.0, 2.0]), np.array([0.5, -1.0]), np.array([0.0, 1.0])
    u0 = nullspace_control(q, qd, q0, np.array([4.0, 4.0]), np.array([2.0, 3.0]))
    np.testing.assert_allclose(u0, [-2.0 * 0.5 - 4.0 * 1.0, 3.0 - 4.0])


def test_smooth_noise_is_seeded_smooth_and_has_the_requested_rms() -> None:
    a = SmoothNoise(3, 2.0, np.random.default_rng(9))
    b = SmoothNoise(3, 2.0, np.random.default_rng(9))
    c = SmoothNoise(3, 2.0, np.random.default_rng(10))
    t = np.arange(0, 200, 0.002)
    xa = np.array([a(s) for s in t[:1000]])
    np.testing.assert_array_equal(xa, np.array([b(s) for s in t[:1000]]))
    np.testing.assert_allclose(a(t[:1000]), xa, rtol=0, atol=1e-12)  # vectorized = per tick
    assert not np.allclose(xa, np.array([c(s) for s in t[:1000]]))
    # bounded rate of change: at most 2π f_max × amplitude sum
    rate = np.abs(np.diff(xa, axis=0)).max() / 0.002
    assert rate <= 2 * np.pi * 2.0 * a.amp * 5
    long = a.amp * np.sin(a.freq[:, None, :] * t[None, ::50, None] + a.phase[:, None, :]).sum(0)
    assert np.sqrt(np.mean(long**2)) == pytest.approx(2.0, rel=0.1)


def test_bad_teacher_arguments_are_rejected() -> None:
    with pytest.raises(InvalidParameterError, match=r"'metric'.*identity"):
        PrioritizedTeacher("euclid")  # type: ignore[arg-type]
    with pytest.raises(InvalidParameterError, match="'rcond'"):
        PrioritizedTeacher(rcond=-1.0)
    t = PrioritizedTeacher("inertia")
    task = TaskTarget(np.ones((1, 7)), np.zeros(1), np.zeros(1))
    with pytest.raises(InvalidParameterError, match="'mass'"):
        t.solve([task], np.zeros(7))
    with pytest.raises(ShapeMismatchError, match="task 0"):
        PrioritizedTeacher().solve(
            [TaskTarget(np.ones((1, 6)), np.zeros(1), np.zeros(1))], np.zeros(7)
        )
