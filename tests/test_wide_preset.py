"""The ``bouncing_wide`` preset: ball bouncing over a wide workspace.

What the preset claims in its comments, checked: it loads; its q₀ is face-up, well
conditioned and inside the joint limits; every throw's landing point is reachable face-up;
the move demonstrations span postures far apart; and on them the linear law's held-out
task-space error is measurably larger than the kernel law's, and larger than on
``bouncing``'s narrow workspace.  The closed-loop comparison is docs/kernel_task.md's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.optimize

from prioctl.posture import posture_report
from prioctl.preset import Preset, load_preset, shipped_presets


@pytest.fixture(scope="module")
def wide() -> Preset:
    return load_preset("bouncing_wide")


def test_the_preset_is_shipped_and_wider_than_bouncing(wide: Preset) -> None:
    assert "bouncing_wide" in shipped_presets()
    assert wide.name == "bouncing_wide"
    assert wide.primitive_names == ("hit", "move", "orient")
    narrow = load_preset("bouncing")
    ev, ev0 = wide.evaluation, narrow.evaluation
    assert ev.throw_distance[0] >= 1.5 * ev0.throw_distance[1]
    assert ev.workspace_radius > ev.throw_distance[1] + 0.1  # room to return a far ball
    move = wide.primitive("move").variants.goal_offset
    # the move demonstrations reach as far as the throws land, in x and in y
    near = ev.throw_distance[0]
    assert np.all(-move[:, 0] >= near) and np.all(move[:, 1] >= near)
    assert np.all(np.abs(move) >= 2 * np.abs(narrow.primitive("move").variants.goal_offset))
    assert ev.levels.keys() == ev0.levels.keys()  # the same ladder of difficulty


def test_q0_is_face_up_conditioned_and_inside_the_limits(wide: Preset) -> None:
    robot = wide.robot()
    tasks = [p.task for p in wide.primitives.values()]
    rep = posture_report(robot, wide.q0, tasks)
    assert np.all(wide.q0 > robot.lower) and np.all(wide.q0 < robot.upper)
    assert rep.limit_margin >= 0.4
    assert np.degrees(rep.tilt) < 0.1
    assert rep.sigma_min > 0.2
    np.testing.assert_allclose(rep.position, [0.52, 0.0, 0.25], atol=2e-3)


def test_every_throw_lands_where_the_racket_reaches_face_up(wide: Preset) -> None:
    """Eight directions at the farthest throw: a face-up posture with the racket centre
    there, within the joint limits and not singular (found from q₀ by L-BFGS-B)."""
    robot = wide.robot()
    tasks = [p.task for p in wide.primitives.values()]
    p0 = posture_report(robot, wide.q0, tasks).position
    far = wide.evaluation.throw_distance[1]
    bounds = list(zip(robot.lower, robot.upper, strict=True))
    spread = []
    for angle in np.linspace(0.0, 2 * np.pi, 8, endpoint=False):
        goal = p0 + far * np.array([np.cos(angle), np.sin(angle), 0.0])

        def cost(q: np.ndarray, goal: np.ndarray = goal) -> float:
            p, r = robot.site_pose(q)
            return float(
                1000 * np.sum((p - goal) ** 2)
                + 1000 * np.sum((r[:, 2] - [0.0, 0.0, 1.0]) ** 2)
                + 1e-3 * np.sum((q - wide.q0) ** 2)
                - 0.1 * min(float(np.min(robot.limit_margin(q))), 0.5)
            )

        q = scipy.optimize.minimize(cost, wide.q0, method="L-BFGS-B", bounds=bounds).x
        rep = posture_report(robot, q, tasks)
        assert np.linalg.norm(rep.position - goal) < 5e-3, np.degrees(angle)
        assert np.degrees(rep.tilt) < 1.0, np.degrees(angle)
        assert rep.sigma_min > 0.1 and rep.limit_margin > 0.1, np.degrees(angle)
        spread.append(np.max(np.abs(q - wide.q0)))
    assert max(spread) > 0.8  # [rad]: very different postures, not one


def _held_at_home(preset: str, tmp: Path) -> Path:
    """The shipped preset with ``[record].hold = "home"``: the move demonstrations with hit
    and orient at home, so that they measure the move level's nonlinearity alone."""
    from prioctl.preset import data_dir

    for f in ("wam7.xml", "bouncing_scene.xml"):
        (tmp / f).write_text((data_dir() / f).read_text(encoding="utf-8"), encoding="utf-8")
    text = (data_dir() / f"{preset}.toml").read_text(encoding="utf-8")
    text = text.replace('hold = "drawn"', 'hold = "home"')
    path = tmp / f"{preset}_home.toml"
    path.write_text(text, encoding="utf-8")
    assert load_preset(path).record.hold == "home"
    return path


def _move_errors(name: str, tmp: Path) -> tuple[float, float, float]:
    """Held-out task-space error of a one-level move law, linear and kernel, on a second
    recording (another seed), and the widest joint range of the training data [rad]."""
    import prioctl
    from prioctl.laws.diagnostics import task_space_errors

    preset = _held_at_home(name, tmp)

    train = prioctl.record(
        tmp / f"{name}_train.h5", preset=preset, primitives=["move"], seconds=8, seed=0
    )
    test = prioctl.record(
        tmp / f"{name}_test.h5", preset=preset, primitives=["move"], seconds=4, seed=1
    )
    linear = prioctl.fit_law(train, "move", lam=100.0, folds=2, progress=False)
    kernel = prioctl.fit_law(
        train,
        "move",
        model="kernel",
        kernel="linear+rbf",
        lam=0.01,
        max_support=800,
        seed=0,
        folds=2,
        progress=False,
    )
    with prioctl.load_demos(train) as d:
        q_range = float(np.max(np.ptp(d["move"].q, axis=0)))
    return task_space_errors(linear, test).mean, task_space_errors(kernel, test).mean, q_range


def test_on_the_wide_move_demos_the_linear_law_is_worse_than_the_kernel(tmp_path: Path) -> None:
    """Offline, a diagnostic of nonlinearity (the closed loop is docs/kernel_task.md's):
    measured 0.72 (linear) against 0.28 (kernel) on bouncing_wide, 0.30 against 0.08 on
    bouncing (MuJoCo 4.2.0), recorded with hit and orient held at home.  (With the preset's
    hold = "drawn" the move data also move hit and orient, and the two errors were 0.66 and
    0.43: not a measure of the move level's nonlinearity alone.)"""
    lin, ker, q_range = _move_errors("bouncing_wide", tmp_path)
    lin0, _, q_range0 = _move_errors("bouncing", tmp_path)
    assert q_range > 1.5 * q_range0 and q_range > 1.0  # [rad]: the demos span far postures
    assert ker < 0.6 * lin, (lin, ker)
    assert lin > 1.5 * lin0, (lin, lin0)  # the wide workspace is what the linear law pays for
