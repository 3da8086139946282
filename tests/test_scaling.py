"""Feature scaling from the union of every primitive's demonstrations: a joint that
one primitive's data barely move must not be blown up and then extrapolated on the
other primitives' states, where every level is evaluated too."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prioctl.laws.diagnostics import task_space_errors
from prioctl.laws.fit import fit_law
from prioctl.laws.settings import FitSettings
from prioctl.preset import Preset
from prioctl.robot import Robot
from tests.synthetic import teacher_samples, write_synthetic_demos

SHIPPED = FitSettings().scaling
BOUND_JOINT = 1.0  # relative joint-space error on B's states
BOUND_TASK = 2.0  # relative task-space error of B's task on B's states


def _data(preset: Preset, robot: Robot, tmp: Path, seed: int, joint: int):  # type: ignore[no-untyped-def]
    """Primitive A (hit) with one joint still up to 1e-5 rad of jitter, B (move) moving every
    joint; each teacher holds the other task (ẍ = 0) below its own, as ``record`` does."""
    rng = np.random.default_rng(seed)
    kw = {"offset": np.zeros(robot.nv), "sigma": 0.3}
    still = {"still": (joint,), "jitter": 1e-5}
    a = teacher_samples(preset, robot, "hit", 1200, rng, hold=("move",), **still, **kw)  # type: ignore[arg-type]
    b = teacher_samples(preset, robot, "move", 1200, rng, hold=("hit",), **kw)  # type: ignore[arg-type]
    a_test = teacher_samples(preset, robot, "hit", 300, rng, hold=("move",), **still, **kw)  # type: ignore[arg-type]
    b_test = teacher_samples(preset, robot, "move", 300, rng, hold=("hit",), **kw)  # type: ignore[arg-type]
    train = write_synthetic_demos(tmp / f"train{seed}.h5", preset, {"hit": a, "move": b})
    test = write_synthetic_demos(
        tmp / f"test{seed}.h5", preset, {"hit": a_test, "move": b_test}, n_variants=2
    )
    return train, test, b_test


def _errors_on_b(law, test: Path, b, robot: Robot) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """(joint-space error against the teacher's consistent u*, task-space error of B's task)
    of the composed law on B's held-out states."""
    xdd = {k: b[f"xdd:{k}"] for k in law.primitives}
    pred = law.control_batch(b["q"], b["qd"], xdd) - b["u0"]
    target = b["u_star"] - b["u0"]
    joint = float(np.linalg.norm(pred - target) / np.linalg.norm(target))
    e = task_space_errors(law, test, robot=robot)
    i = e.primitives.index("move")
    return joint, float(e.relative[i, i])


@pytest.mark.parametrize(("seed", "joint"), [(0, 0), (1, 2), (2, 4)])
def test_a_joint_still_in_one_primitive_is_not_extrapolated_on_the_others(
    tmp_path: Path, preset: Preset, robot: Robot, seed: int, joint: int
) -> None:
    train, test, b = _data(preset, robot, tmp_path, seed, joint)
    # A's level on top: it is evaluated on B's states, where the still joint moves
    shipped = fit_law(train, "hit,move", lam=1.0, scaling=SHIPPED)
    per_level = fit_law(train, "hit,move", lam=1.0, scaling="per-level")
    j_ship, t_ship = _errors_on_b(shipped, test, b, robot)
    j_per, t_per = _errors_on_b(per_level, test, b, robot)
    assert j_ship < BOUND_JOINT and t_ship < BOUND_TASK, (j_ship, t_ship)
    assert j_per > BOUND_JOINT and t_per > BOUND_TASK, (j_per, t_per)
    # the top level's coefficient of the still joint: per-level standardization blew it up
    col = 1 + robot.nv + joint  # φ = [ẍ_hit (1), q̇ (nv), q (nv), 1]
    raw_ship = shipped.levels[0].theta[col] / shipped.levels[0].scale[col]
    raw_per = per_level.levels[0].theta[col] / per_level.levels[0].scale[col]
    assert np.linalg.norm(raw_per) > 10 * np.linalg.norm(raw_ship)


def test_the_shipped_scaling_is_the_union_of_all_primitives(
    tmp_path: Path, preset: Preset, robot: Robot
) -> None:
    """Every level (and the single model) carries the union's column statistics."""
    train, _, _ = _data(preset, robot, tmp_path, 5, 0)
    from prioctl.io.demos import load_demos

    law = fit_law(train, "hit,move", lam=1.0)
    single = fit_law(train, "hit,move", lam=1.0, single=True)
    with load_demos(train) as d:
        q = np.concatenate([d["hit"].q, d["move"].q])
        for lev in (*law.levels, *single.levels):
            k = lev.n_features - 1 - robot.nv  # first q column
            np.testing.assert_allclose(lev.mean[k : k + robot.nv], q.mean(0), rtol=1e-12)
            np.testing.assert_allclose(lev.scale[k : k + robot.nv], q.std(0), rtol=1e-12)
