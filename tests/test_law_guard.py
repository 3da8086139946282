"""The command guard: a law knows the range of the commands it was fitted on,
``check_output`` refuses commands far outside it, and the evaluation ends an episode with
reason ``law_out_of_range`` instead of sending such a command to the simulated robot."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from prioctl.laws.law import COMMAND_MARGIN, LawOutOfRangeError, PrioritizedLaw


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from prioctl.recorder import record

    return record(tmp_path_factory.mktemp("guard") / "d.h5", seconds=1.5, seed=5, progress=False)


@pytest.fixture(scope="module")
def law(demos: Path) -> PrioritizedLaw:
    from prioctl.laws.fit import fit_law

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fit_law(demos, "hit,move,orient", lam=10.0, folds=2, progress=False)


def test_the_range_is_that_of_the_demonstrated_commands(demos: Path, law: PrioritizedLaw) -> None:
    from prioctl.io.demos import load_demos

    with load_demos(demos) as d:
        U = np.concatenate([np.asarray(d[n].u) for n in d.primitives])
    assert law.command_range is not None
    np.testing.assert_array_equal(law.command_range, np.stack([U.min(0), U.max(0)]))


def test_the_range_travels_with_the_file(law: PrioritizedLaw, tmp_path: Path) -> None:
    from prioctl.io.laws import load_law

    back = load_law(law.save(tmp_path / "l.h5"))
    assert back.command_range is not None and law.command_range is not None
    np.testing.assert_array_equal(back.command_range, law.command_range)
    lo, hi = back.command_limits
    np.testing.assert_array_equal(lo, law.command_limits[0])
    np.testing.assert_array_equal(hi, law.command_limits[1])


def test_check_output_limits(law: PrioritizedLaw) -> None:
    assert law.command_range is not None
    lo, hi = law.command_range
    width = np.maximum(hi - lo, 1.0)
    law.set_command_margin(COMMAND_MARGIN)
    law.check_output((lo + hi) / 2)  # inside: no error
    law.check_output(hi + 0.99 * COMMAND_MARGIN * width)
    for j in (0, 6):
        u = (lo + hi) / 2
        u[j] = hi[j] + 1.01 * COMMAND_MARGIN * width[j]
        with pytest.raises(LawOutOfRangeError, match=rf"u\[{j}\]") as info:
            law.check_output(u)
        assert "\n" not in str(info.value)
        assert not law.in_range(u)
        u[j] = lo[j] - 1.01 * COMMAND_MARGIN * width[j]
        assert not law.in_range(u)
    for bad in (np.nan, np.inf, -np.inf):
        u = (lo + hi) / 2
        u[3] = bad
        assert not law.in_range(u)
        with pytest.raises(LawOutOfRangeError):
            law.check_output(u)
    law.set_command_margin(0.5)  # a tighter margin for a real robot
    assert not law.in_range(hi + 0.6 * width)
    assert law.in_range(hi + 0.4 * width)
    law.set_command_margin(COMMAND_MARGIN)


def test_the_law_s_own_commands_on_its_data_are_in_range(demos: Path, law: PrioritizedLaw) -> None:
    from prioctl.io.demos import load_demos

    law.set_command_margin(0.0)  # even without margin: the fit reproduces its data roughly
    with load_demos(demos) as d:
        p = d["hit"]
        U = law.control_batch(p.q, p.qd, {n: p.xdd[n] for n in law.primitives})
    lo, hi = law.command_range  # type: ignore[misc]
    inside = np.mean(np.all((lo - (hi - lo) <= U) & (hi + (hi - lo) >= U), axis=1))
    law.set_command_margin(COMMAND_MARGIN)
    assert inside > 0.99
    assert all(law.in_range(u) for u in U)


def _corrupted(law: PrioritizedLaw, factor: float) -> PrioritizedLaw:
    top = law.levels[0]
    assert top.theta is not None
    levels = [dataclasses.replace(top, theta=top.theta * factor), *law.levels[1:]]
    return PrioritizedLaw(
        order=law.order,
        primitives=law.primitives,
        levels=levels,
        q0=law.q0,
        kp=law.kp,
        kd=law.kd,
        robot_sha256=law.robot_sha256,
        meta=law.meta,
        command_range=law.command_range,
    )


def test_evaluation_ends_an_episode_on_a_command_out_of_range(law: PrioritizedLaw) -> None:
    """A law whose top level's coefficients are 10⁴ times too large: every episode ends
    with ``law_out_of_range`` at its first ticks, no hit, and the simulation lives on."""
    from prioctl.evaluation import evaluate

    bad = _corrupted(law, 1e4)
    ev = evaluate(bad, episodes=2, cap=5, jobs=1, progress=False)
    assert ev.end_reasons == ["law_out_of_range", "law_out_of_range"]
    assert ev.hits == [0, 0]
    good = evaluate(law, episodes=2, cap=5, jobs=1, progress=False)
    assert "law_out_of_range" not in good.end_reasons
