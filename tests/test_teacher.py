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


# -- the control loop (TeacherLoop) against the per-call API --------------------------------


def _loops(preset: Preset, robot: Robot, metric: str, *, explore: bool, ticks: int, delay: int = 0):
    """The same teacher loop run twice from the same state, through the per-call API and
    through TeacherLoop; each yields (u, u0, tau, clipped, q) per tick."""
    from prioctl.sim import Simulation
    from prioctl.teacher import TeacherLoop

    stack = TaskStack([s.task for s in preset.primitives.values()])
    teacher = PrioritizedTeacher(metric)  # type: ignore[arg-type]
    xi = SmoothNoise(7, 2.0, np.random.default_rng(4))(np.arange(ticks) * 0.002)
    q0 = preset.q0
    out = []
    for fast in (False, True):
        sim = Simulation(preset, robot)
        if delay:
            sim.set_mismatch(delay=delay)
        sim.reset(q0 + 0.05, np.full(7, 0.2), ball_pos=np.array([5.0, 5.0, -0.5]))
        loop = TeacherLoop(sim, stack, teacher, q0, preset.kp_null, preset.kd_null)
        goal = stack.evaluate_state(robot, q0, np.zeros(7)).x + 0.05
        rows = []
        for k in range(ticks):
            e = xi[k] if explore else None
            if fast:
                st = loop.observe()
                q = loop.q.copy()
                u = loop.command(400.0 * (goal - st.x) - 40.0 * st.xd, e)
                u0 = loop.u0.copy()
                u = u.copy()
                res = loop.apply(u)
            else:
                q, qd = sim.q, sim.qd
                st = stack.evaluate_kinematics(robot.site_kinematics(q, qd))
                xdd = 400.0 * (goal - st.x) - 40.0 * st.xd
                u0 = nullspace_control(q, qd, q0, preset.kp_null, preset.kd_null)
                mass = robot.mass_matrix(q) if teacher.needs_mass else None
                u = teacher.solve_stacked(
                    st.jacobian, xdd - st.drift, stack.sizes, u0, mass=mass, exploration=e
                )
                res = sim.step(u, q, qd)
            rows.append((u, u0, res.torque.copy(), res.clipped, q))
        out.append(rows)
    return out


@pytest.mark.parametrize(
    ("metric", "explore"),
    [("identity", True), ("identity", False), *((m, True) for m in METRICS[1:])],
)
def test_teacher_loop_commands_what_the_per_call_api_commands_to_the_bit(
    preset: Preset, robot: Robot, metric: str, explore: bool
) -> None:
    """u, u₀, the applied torque, the clipping flag and the state, tick by tick, equal:
    the kernels do the same arithmetic in the same order (J u₀ by the same BLAS call)."""
    ref, fast = _loops(preset, robot, metric, explore=explore, ticks=300)
    for k, (a, b) in enumerate(zip(ref, fast, strict=True)):
        for name, x, y in zip(("u", "u0", "tau", "clipped", "q"), a, b, strict=True):
            np.testing.assert_array_equal(y, x, err_msg=f"tick {k}: {name}")


def test_teacher_loop_with_actuation_delay_steps_like_the_simulation(
    preset: Preset, robot: Robot
) -> None:
    ref, fast = _loops(preset, robot, "identity", explore=True, ticks=60, delay=2)
    for a, b in zip(ref, fast, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(y, x)


def test_teacher_loop_falls_back_to_the_recursion_when_tasks_conflict(
    preset: Preset, robot: Robot
) -> None:
    """A task repeated below itself makes the stacked system singular: the kernel declines
    and the loop's answer is solve_stacked's (the recursion), which still meets the task."""
    from prioctl.sim import Simulation
    from prioctl.teacher import TeacherLoop

    hit = preset.primitives["hit"].task
    stack = TaskStack([hit, hit])
    teacher = PrioritizedTeacher("identity")
    sim = Simulation(preset, robot)
    sim.reset(preset.q0, np.zeros(7), ball_pos=np.array([5.0, 5.0, -0.5]))
    loop = TeacherLoop(sim, stack, teacher, preset.q0, preset.kp_null, preset.kd_null)
    st = loop.observe()
    xdd, xi = np.array([0.3, 0.3]), np.linspace(-1.0, 1.0, 7)
    u = loop.command(xdd, xi).copy()
    q, qd = sim.q, sim.qd
    u0 = nullspace_control(q, qd, preset.q0, preset.kp_null, preset.kd_null)
    want = teacher.solve_stacked(st.jacobian, xdd - st.drift, stack.sizes, u0, exploration=xi)
    np.testing.assert_array_equal(u, want)
    np.testing.assert_array_equal(loop.u0, u0)
    np.testing.assert_allclose(st.jacobian[:1] @ u + st.drift[:1], xdd[:1], atol=1e-8)


def test_teacher_loop_rejects_bad_shapes_and_a_command_before_observing(
    preset: Preset, robot: Robot
) -> None:
    from prioctl.sim import Simulation
    from prioctl.teacher import TeacherLoop

    stack = TaskStack([s.task for s in preset.primitives.values()])
    sim = Simulation(preset, robot)
    sim.reset(preset.q0)
    loop = TeacherLoop(sim, stack, PrioritizedTeacher(), preset.q0, 25.0, 10.0)
    with pytest.raises(InvalidParameterError, match="observe"):
        loop.command(np.zeros(stack.dim))
    loop.observe()
    with pytest.raises(ShapeMismatchError, match=r"xdd must have shape \(5,\)"):
        loop.command(np.zeros(stack.dim + 1))
    with pytest.raises(ShapeMismatchError, match="exploration must have shape"):
        loop.command(np.zeros(stack.dim), np.zeros(6))


def test_record_reproduces_the_committed_logs_of_an_earlier_prioctl(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """tests/data/logs/hit.npz: 0.3 s of ``record --primitive hit --seed 7`` written by
    prioctl 0.1.0 through the per-call API; the TeacherLoop recording gives the same numbers
    (to 1e-12, and in fact to the bit with these NumPy/OpenBLAS/Pinocchio builds)."""
    from pathlib import Path

    import prioctl
    from prioctl.io.demos import load_demos

    log = np.load(Path(__file__).parent / "data" / "logs" / "hit.npz")
    out = prioctl.record(tmp_path / "d.h5", primitives=["hit"], seconds=0.3, seed=7, progress=False)
    with load_demos(out) as demos:
        rec = demos["hit"]
        for ours, theirs in (("q", "q"), ("qd", "qd"), ("u", "qdd"), ("tau", "tau")):
            want = np.column_stack([log[f"{theirs}_j{i}"] for i in range(1, 8)])
            got = np.asarray(getattr(rec, ours))
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=ours)
            np.testing.assert_array_equal(got, want, err_msg=ours)
