"""Task-space Jacobians and drift terms J̇q̇ against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from prioctl.errors import InvalidParameterError, UnknownNameError
from prioctl.robot import Robot
from prioctl.tasks import COMPONENTS, SiteQuantities, TaskSpace, TaskStack
from tests.conftest import random_states

ALL = TaskSpace("all", COMPONENTS)


def _x(robot: Robot, q: np.ndarray) -> np.ndarray:
    site = SiteQuantities.from_kinematics(robot.site_kinematics(q, np.zeros(robot.nv)))
    return ALL.evaluate(site).x


@pytest.mark.parametrize("seed", [0, 1])
def test_task_jacobian_matches_central_differences(robot: Robot, seed: int) -> None:
    h = 1e-6
    for q, qd in random_states(robot, 10, seed, margin=1e-3):
        st = ALL.evaluate(SiteQuantities.from_kinematics(robot.site_kinematics(q, qd)))
        fd = np.empty_like(st.jacobian)
        for i in range(robot.nv):
            e = np.zeros(robot.nv)
            e[i] = h
            fd[:, i] = (_x(robot, q + e) - _x(robot, q - e)) / (2 * h)
        np.testing.assert_allclose(st.jacobian, fd, rtol=0, atol=1e-8)
        np.testing.assert_allclose(st.xd, st.jacobian @ qd, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", [2, 3])
def test_task_drift_matches_second_difference_along_constant_velocity(
    robot: Robot, seed: int
) -> None:
    """Along q(t) = q + q̇ t (q̈ = 0), ẍ = J̇ q̇: compare with (x(+h) − 2x + x(−h)) / h²."""
    h = 1e-4
    for q, qd in random_states(robot, 10, seed, margin=1e-2):
        st = ALL.evaluate(SiteQuantities.from_kinematics(robot.site_kinematics(q, qd)))
        fd = (_x(robot, q + h * qd) - 2 * _x(robot, q) + _x(robot, q - h * qd)) / h**2
        np.testing.assert_allclose(st.drift, fd, rtol=0, atol=2e-5 * max(1.0, np.abs(fd).max()))


def test_normal_components_are_a_unit_vector(robot: Robot) -> None:
    for q, qd in random_states(robot, 10, 4):
        x = _x(robot, q)
        assert np.linalg.norm(x[3:]) == pytest.approx(1.0, abs=1e-12)
        st = ALL.evaluate(SiteQuantities.from_kinematics(robot.site_kinematics(q, qd)))
        assert float(x[3:] @ st.xd[3:]) == pytest.approx(0.0, abs=1e-12)  # ṅ ⟂ n


def test_task_stack_concatenates_tasks_in_order(robot: Robot) -> None:
    hit = TaskSpace("hit", ("pos_z",))
    orient = TaskSpace("orient", ("normal_x", "normal_y"))
    stack = TaskStack([orient, hit])
    q, qd = next(random_states(robot, 1, 5))
    site = SiteQuantities.from_kinematics(robot.site_kinematics(q, qd))
    st = stack.evaluate(site)
    assert stack.sizes == (2, 1)
    np.testing.assert_array_equal(st.jacobian[stack.slices[0]], orient.evaluate(site).jacobian)
    np.testing.assert_array_equal(st.drift[stack.slices[1]], hit.evaluate(site).drift)


def test_unknown_component_names_the_bad_value_and_lists_valid_ones() -> None:
    with pytest.raises(UnknownNameError, match=r"'pos_w'.*'pos_x'.*'normal_z'"):
        TaskSpace("t", ("pos_w",))


def test_empty_or_repeated_components_are_rejected() -> None:
    with pytest.raises(InvalidParameterError, match="components"):
        TaskSpace("t", ())
    with pytest.raises(InvalidParameterError, match="distinct"):
        TaskSpace("t", ("pos_x", "pos_x"))


def test_compiled_stack_equals_the_numpy_reference(robot: Robot) -> None:
    stack = TaskStack([TaskSpace("a", ("normal_y", "pos_z")), ALL])
    for q, qd in random_states(robot, 20, 6):
        kin = robot.site_kinematics(q, qd)
        ref = stack.evaluate(SiteQuantities.from_kinematics(kin))
        fast = stack.evaluate_kinematics(kin)
        for a, b in zip(ref, fast, strict=True):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-15)


def test_evaluate_state_is_evaluate_kinematics_of_site_kinematics_to_the_bit(
    robot: Robot,
) -> None:
    """The control-loop path (one Pinocchio pass, one kernel) against the reference."""
    stack = TaskStack([TaskSpace("a", ("normal_y", "pos_z")), ALL, TaskSpace("b", ("pos_x",))])
    for q, qd in random_states(robot, 50, 8):
        ref = stack.evaluate_kinematics(robot.site_kinematics(q, qd))
        fast = stack.evaluate_state(robot, q, qd)
        for a, b in zip(ref, fast, strict=True):
            np.testing.assert_array_equal(b, a)
    # fresh arrays each call: an earlier state is not overwritten
    q, qd = next(random_states(robot, 1, 9))
    first = stack.evaluate_state(robot, q, qd)
    kept = first.x.copy()
    stack.evaluate_state(robot, q + 0.1, qd)
    np.testing.assert_array_equal(first.x, kept)
