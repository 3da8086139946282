"""The fast episode path against the reference path.

``BouncingEpisode.run`` plays a tick either through the fused buffers of ``_FastTick``
(compiled kernels around Pinocchio and MuJoCo, nothing allocated) or through the reference
path that calls each function on its own (``evaluate_kinematics(site_kinematics())``,
``DMPRunner.desired_acceleration``, the controller, ``Simulation.step``, ``DMPRunner.step``).
Both must play the same episode: the same hits, end, hit times and disturbances, and the
same trajectories to 1e-9, for the teacher and a learned law, on seeded episodes of every
level of the preset (its actuation delay and robot mismatch included).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prioctl.io.laws import load_law
from prioctl.preset import Preset
from prioctl.sim.bouncing import (
    BouncingEpisode,
    LawController,
    NullspaceController,
    OracleController,
)

EPISODES, CAP = 5, 4


@pytest.fixture(scope="module")
def episode(preset: Preset) -> BouncingEpisode:
    return BouncingEpisode(preset)


def _same(a, b) -> None:  # type: ignore[no-untyped-def]
    assert (a.hits, a.end_reason, a.hit_times, a.disturbances, a.clipped) == (
        b.hits,
        b.end_reason,
        b.hit_times,
        b.disturbances,
        b.clipped,
    )
    assert a.duration == b.duration
    for key in ("q", "ball", "racket", "ball_est", "t_hit", "t"):  # the same arithmetic
        np.testing.assert_array_equal(a.trajectory[key], b.trajectory[key], err_msg=key)
    # the task error's sums: the same terms, summed in another order (J u by BLAS or not)
    scale = max(np.max(a.desired_sq), 1.0)
    np.testing.assert_allclose(a.desired_sq, b.desired_sq, rtol=1e-12)
    np.testing.assert_allclose(a.task_sq, b.task_sq, rtol=1e-9, atol=1e-12 * scale)


def _levels(preset: Preset) -> list[str]:
    return list(preset.evaluation.levels)


@pytest.mark.parametrize("who", ["oracle", "law"])
def test_the_fast_path_plays_the_reference_episodes(
    episode: BouncingEpisode, preset: Preset, default_single: Path, who: str
) -> None:
    ctrl = (
        OracleController(preset, episode.stack)
        if who == "oracle"
        else LawController(load_law(default_single), episode.stack)
    )
    assert episode._fast_tick(ctrl) is not None
    hits = 0
    for name in _levels(preset):
        level = preset.evaluation.level(name)
        for k in range(EPISODES):
            kw = {"seed": 3, "episode": k, "cap": CAP, "level": level, "keep_trajectory": True}
            ref = episode.run(ctrl, fast=False, **kw)
            fast = episode.run(ctrl, fast=True, **kw)
            _same(ref, fast)
            hits += ref.hits
    assert hits > 0  # the episodes did play hits (not all ended at the first bounce)


def test_a_refused_command_ends_both_paths_at_the_same_tick(
    episode: BouncingEpisode, preset: Preset, default_single: Path
) -> None:
    """A law whose trusted range is narrowed ends the episode at law_out_of_range, on the
    same tick in both paths."""
    law = load_law(default_single)
    law._lo, law._hi = np.full(law.nv, -2.0), np.full(law.nv, 2.0)  # [rad/s²]
    ctrl = LawController(law, episode.stack)
    kw = {"seed": 0, "episode": 1, "cap": CAP, "keep_trajectory": True}
    ref, fast = episode.run(ctrl, fast=False, **kw), episode.run(ctrl, fast=True, **kw)
    assert ref.end_reason == "law_out_of_range"
    _same(ref, fast)


def test_other_controllers_take_the_reference_path(
    episode: BouncingEpisode, preset: Preset
) -> None:
    ctrl = NullspaceController(preset)
    assert episode._fast_tick(ctrl) is None
    with pytest.raises(Exception, match="fast"):
        episode.run(ctrl, seed=0, episode=0, cap=1, fast=True)
    a = episode.run(ctrl, seed=0, episode=0, cap=1)
    b = episode.run(ctrl, seed=0, episode=0, cap=1, fast=False)
    assert (a.hits, a.duration, a.end_reason) == (b.hits, b.duration, b.end_reason)


def test_a_dmp_step_in_place_is_the_step(episode: BouncingEpisode) -> None:
    """``step_in_place`` gives step()'s numbers to the bit, across goal changes, and leaves
    the arrays that step() handed out alone."""
    rng = np.random.default_rng(4)
    n = episode.dmp.params.n_dims
    y0, g = rng.normal(size=n), rng.normal(size=n)
    a = episode.dmp.start(y0, g, 0.1, duration=0.4, yd0=rng.normal(size=n))
    b = episode.dmp.start(y0, g, 0.1, duration=0.4, yd0=a.xd.copy())
    kept = b.x
    before = kept.copy()
    for i in range(150):
        if i % 20 == 7:
            g2, gd2 = rng.normal(size=n), rng.normal(size=n)
            a.set_goal(g2, gd2, time_to_go=0.3)
            b.set_goal(g2, gd2, time_to_go=0.3)
        a.step(0.002)
        b.step_in_place(0.002)
        assert np.array_equal(a.x, b.x) and np.array_equal(a.xd, b.xd)
        assert np.array_equal(a.xdd, b.xdd) and a.s == b.s and a.t == b.t
    np.testing.assert_array_equal(kept, before)


def test_a_changed_command_margin_reaches_the_fast_path(
    episode: BouncingEpisode, preset: Preset, default_single: Path
) -> None:
    """The guard's limits are read again when the law's margin changes between two runs of
    one controller (the fast path keeps its buffers per controller)."""
    law = load_law(default_single)
    ctrl = LawController(law, episode.stack)
    kw = {"seed": 0, "episode": 1, "cap": CAP, "keep_trajectory": True}
    first = episode.run(ctrl, **kw)
    assert first.end_reason != "law_out_of_range"
    law.set_command_margin(0.0)  # only the fitted range itself
    law._lo, law._hi = np.full(law.nv, -2.0), np.full(law.nv, 2.0)
    ref, fast = episode.run(ctrl, fast=False, **kw), episode.run(ctrl, **kw)
    assert ref.end_reason == "law_out_of_range"
    _same(ref, fast)


def test_a_law_changed_in_place_is_evaluated_as_it_is_now(default_single: Path) -> None:
    """``evaluate(law)`` keeps a law object's file bytes between calls, and saves it again
    when anything it holds changed (here its order's gains), and the margin of its guard
    travels with the episodes."""
    from prioctl.evaluation import evaluate, law_file_bytes

    law = load_law(default_single)
    a = law_file_bytes(law)
    assert law_file_bytes(law) is a
    law.kd = law.kd * 2.0
    assert law_file_bytes(law) != a
    law.set_command_margin(0.0)  # its fitted range exactly: the first commands leave it
    narrow = evaluate(law, episodes=2, cap=2, progress=False)
    law.set_command_margin(1000.0)
    wide = evaluate(law, episodes=2, cap=2, progress=False)
    assert [e.end_reason for e in narrow.episodes] == ["law_out_of_range"] * 2
    assert [e.end_reason for e in wide.episodes] == ["cap"] * 2
