"""Levels of difficulty of the evaluation: seeded per-hit disturbances, latency,
a mismatched robot; common random numbers; the impact model they go through; bad levels."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.errors import PresetError, PrioctlError, UnknownNameError
from prioctl.evaluation import evaluate
from prioctl.preset import DisturbanceLevel, Preset, load_preset_text
from prioctl.sim.bouncing import BouncingEpisode, NullspaceController, OracleController
from prioctl.strategy import reflect
from prioctl_cli.main import cli


@pytest.fixture(scope="module")
def episode(preset: Preset) -> BouncingEpisode:
    return BouncingEpisode(preset)


def test_the_shipped_preset_declares_a_ladder_from_calm_and_a_mismatch_level(
    preset: Preset,
) -> None:
    ev = preset.evaluation
    assert ev.default_level == "calm" and ev.ladder[0] == "calm" and len(ev.ladder) >= 4
    assert not ev.levels["calm"].per_hit and not ev.levels["calm"].mismatch
    assert ev.levels["mismatch"].mismatch and "mismatch" not in ev.ladder
    # each rung is at least as hard as the one below it in every disturbance
    for a, b in zip(ev.ladder, ev.ladder[1:], strict=False):
        la, lb = ev.levels[a], ev.levels[b]
        assert lb.tilt >= la.tilt and lb.latency >= la.latency
        assert (lb.camera_noise or ev.camera_noise) >= (la.camera_noise or ev.camera_noise)


def test_disturbances_are_the_same_for_every_controller(episode: BouncingEpisode) -> None:
    """Episode k of a level draws the same per-hit disturbances, in hit order, whatever
    plays it: a short-lived controller sees a prefix of the oracle's draws."""
    lvl = episode.preset.evaluation.level("rough")
    oracle = OracleController(episode.preset, episode.stack)
    a = episode.run(oracle, seed=11, episode=2, cap=8, level=lvl)
    b = episode.run(NullspaceController(episode.preset), seed=11, episode=2, cap=8, level=lvl)
    c = episode.run(oracle, seed=11, episode=2, cap=8, level=lvl)
    assert a.hits == 8 and len(a.disturbances) == 7  # no draw after the capping hit
    assert b.disturbances == a.disturbances[: len(b.disturbances)]
    assert (a.hits, a.disturbances, a.apex_errors) == (c.hits, c.disturbances, c.apex_errors)
    other = episode.run(oracle, seed=11, episode=3, cap=8, level=lvl)
    assert other.disturbances[0] != a.disturbances[0]
    lo, hi = lvl.restitution or (0, 0)
    assert all(lo <= e <= hi for _, _, e in a.disturbances)


def test_same_seed_same_bits_with_one_or_two_jobs_at_a_disturbed_level() -> None:
    kw = {"oracle": True, "episodes": 3, "seed": 5, "cap": 6, "level": "mismatch"}
    one, two = evaluate(jobs=1, **kw), evaluate(jobs=2, **kw)  # type: ignore[arg-type]
    assert one.hits == two.hits and one.level == two.level == "mismatch"
    for x, y in zip(one.episodes, two.episodes, strict=True):
        assert x.disturbances == y.disturbances
        assert x.apex_errors == y.apex_errors and x.duration == y.duration


def test_a_harder_level_makes_the_oracle_score_no_more(preset: Preset) -> None:
    means = [
        evaluate(oracle=True, episodes=3, seed=2, cap=25, level=lv, jobs=2).mean
        for lv in preset.evaluation.ladder
    ]
    assert all(b <= a for a, b in itertools.pairwise(means)), means
    assert means[-1] < means[0], means


def test_the_hardest_level_takes_the_oracle_below_half_the_cap(preset: Preset) -> None:
    res = evaluate(oracle=True, episodes=8, seed=0, cap=60, level=preset.evaluation.ladder[-1])
    assert res.mean < 30, res.hits


def _ball_leaving(episode: BouncingEpisode, v_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Put the robot at q₀ at rest and the ball just above the racket, leaving it at v_rel."""
    sim, robot = episode.sim, episode.robot
    pos, rot = robot.site_pose(episode.preset.q0)
    n = rot[:, 2]
    sim.reset(episode.preset.q0, np.zeros(robot.nv), ball_pos=pos + 0.05 * n, ball_vel=v_rel)
    return n, sim.ball_state()[1]


def test_a_kick_without_tilt_at_the_nominal_restitution_is_the_identity(
    episode: BouncingEpisode,
) -> None:
    e0 = episode.ev.restitution
    v = np.array([0.3, -0.2, 2.1])
    _, before = _ball_leaving(episode, v)
    episode._kick((0.4, -1.3, e0), DisturbanceLevel("x", restitution=(e0, e0)))
    np.testing.assert_allclose(episode.sim.ball_state()[1], before, atol=1e-12)


def test_a_kick_reflects_about_a_tilted_normal_with_the_drawn_restitution(
    episode: BouncingEpisode,
) -> None:
    """The outgoing velocity is the impact model's (``strategy.reflect``) for the incoming
    velocity recovered with the nominal restitution and a normal tilted by the draw."""
    e0, tilt, draw = episode.ev.restitution, 0.03, (0.8, -0.5, 0.7)
    v_in = np.array([0.1, 0.05, -2.4])
    n, _ = _ball_leaving(episode, np.zeros(3))
    v_out = reflect(v_in, n, 0.0, e0)  # what the simulation gives with a flat racket
    episode.sim.set_ball_velocity(v_out)
    episode._kick(draw, DisturbanceLevel("x", tilt=tilt, restitution=(0.6, 0.9)))
    got = episode.sim.ball_state()[1]
    d = tilt * np.array([draw[0], draw[1], 0.0])
    d -= (d @ n) * n
    a = np.linalg.norm(d)
    n2 = np.cos(a) * n + np.sin(a) * d / a
    np.testing.assert_allclose(got, reflect(v_in, n2, 0.0, draw[2]), rtol=1e-10, atol=1e-12)
    # a normal hit with e = 1 is deflected by twice the tilt
    n, _ = _ball_leaving(episode, np.zeros(3))
    episode.sim.set_ball_velocity(reflect(-2.0 * n, n, 0.0, e0))
    episode._kick((1.0, 0.0, 1.0), DisturbanceLevel("x", tilt=tilt, restitution=(1.0, 1.0)))
    out = episode.sim.ball_state()[1]
    angle = np.arccos(out @ n / np.linalg.norm(out))
    assert angle == pytest.approx(2 * tilt, rel=1e-6)
    assert np.linalg.norm(out) == pytest.approx(2.0, rel=1e-9)


def test_latency_delays_what_the_filter_sees(episode: BouncingEpisode) -> None:
    calm = episode.preset.evaluation.level("calm")
    late = dataclasses.replace(calm, name="late", latency=0.3)
    oracle = OracleController(episode.preset, episode.stack)
    a = episode.run(oracle, seed=3, episode=0, cap=5, level=calm)
    b = episode.run(oracle, seed=3, episode=0, cap=5, level=late)
    assert a.hits == 5 and b.hits < a.hits  # 300 ms late: the racket comes too late


def test_a_mismatched_robot_is_drawn_per_episode_and_restored(episode: BouncingEpisode) -> None:
    sim = episode.sim
    nominal = sim.model.body_mass.copy()
    lvl = episode.preset.evaluation.level("mismatch")
    episode._mismatch(lvl, seed=4, episode=1)
    m1 = sim.model.body_mass.copy()
    ratio = m1[sim.link_bodies] / nominal[sim.link_bodies]
    lo, hi = lvl.mass_error or (0, 0)
    assert np.all((np.abs(ratio - 1) >= lo - 1e-12) & (np.abs(ratio - 1) <= hi + 1e-12))
    assert sim.delay == lvl.delay and np.all(sim.model.dof_frictionloss[sim.dof_index] > 0)
    episode._mismatch(lvl, seed=4, episode=1)
    np.testing.assert_array_equal(sim.model.body_mass, m1)  # the same episode, the same robot
    episode._mismatch(lvl, seed=4, episode=2)
    assert not np.array_equal(sim.model.body_mass, m1)
    episode._mismatch(episode.preset.evaluation.level("calm"), seed=4, episode=2)
    np.testing.assert_array_equal(sim.model.body_mass, nominal)
    assert sim.delay == 0 and np.all(sim.model.dof_frictionloss == 0)


def test_actuation_delay_applies_the_previous_ticks_torque(episode: BouncingEpisode) -> None:
    sim = episode.sim
    q0, nv = episode.preset.q0, episode.robot.nv
    sim.set_mismatch(delay=1)
    try:
        sim.reset(q0, np.zeros(nv))
        u1, u2 = np.full(nv, 0.5), np.full(nv, -0.3)
        first = sim.step(u1)
        second = sim.step(u2)
        tau1, _ = sim.torque_for(sim.q, sim.qd, u1)
        np.testing.assert_allclose(second.torque, first.torque)  # u2's torque not yet
        third = sim.step(u1)
        assert not np.allclose(third.torque, second.torque)
        assert tau1.shape == (nv,)
    finally:
        sim.clear_mismatch()


# -- bad input ------------------------------------------------------------------------------
def _preset_with(preset: Preset, extra: str) -> Preset:
    return load_preset_text(
        preset.text + "\n" + extra,
        source="my.toml",
        mjcf_text=preset.mjcf_text,
        scene_text=preset.scene_text,
    )


def test_an_unknown_level_lists_the_valid_ones() -> None:
    with pytest.raises(UnknownNameError, match=r"'stormy'.*Valid: 'calm', 'mild'"):
        evaluate(oracle=True, episodes=1, level="stormy")
    res = CliRunner().invoke(cli, ["eval", "--oracle", "--episodes", "1", "--level", "stormy"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "'stormy'" in res.output and "'rough'" in res.output


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ("tilt = -0.01", r"\[eval\.levels\.bad\]\.tilt: must be ≥ 0"),
        ("camera_noise = -0.002", r"\[eval\.levels\.bad\]\.camera_noise: must be > 0"),
        ("latency = -1.0", r"\[eval\.levels\.bad\]\.latency"),
        ("restitution = [0.9, 0.8]", r"\[eval\.levels\.bad\]\.restitution: the range .* is empty"),
        ("restitution = []", r"\[eval\.levels\.bad\]\.restitution: the range \[\] is empty"),
        ("restitution = [0.5, 1.5]", r"\[eval\.levels\.bad\]\.restitution: .* within"),
        ("mass_error = [0.2, 0.1]", r"\[eval\.levels\.bad\]\.mass_error: the range .* is empty"),
        ("delay = 1.5", r"\[eval\.levels\.bad\]\.delay"),
        ("tilt = 'big'", r"\[eval\.levels\.bad\]\.tilt: expected a finite number"),
        ("tlit = 0.01", r"Unknown level setting 'tlit' in .*\[eval\.levels\.bad\]"),
        ("latency = 0.005", r"\[eval\.levels\.bad\]\.latency: 0.005 s is not a whole number"),
    ],
)
def test_a_bad_level_is_refused_when_the_preset_loads(
    preset: Preset, table: str, match: str
) -> None:
    with pytest.raises(PresetError if "Unknown" not in match else PrioctlError, match=match):
        _preset_with(preset, f"[eval.levels.bad]\n{table}\n")


def test_a_ladder_or_default_naming_an_unknown_level_is_refused(
    preset: Preset, tmp_path: Path
) -> None:
    text = preset.text.replace('level = "calm"', 'level = "windy"')
    with pytest.raises(UnknownNameError, match=r"'windy'.*\[eval\]\.level"):
        load_preset_text(
            text, source="p.toml", mjcf_text=preset.mjcf_text, scene_text=preset.scene_text
        )
    text = preset.text.replace('ladder = ["calm",', 'ladder = ["calm", "windy",')
    with pytest.raises(UnknownNameError, match=r"'windy'.*ladder"):
        load_preset_text(
            text, source="p.toml", mjcf_text=preset.mjcf_text, scene_text=preset.scene_text
        )
    for bad in ("3", '"calm"', "[]"):
        start = preset.text.index("ladder = ")
        end = preset.text.index("\n", start)
        text = preset.text[:start] + f"ladder = {bad}" + preset.text[end:]
        with pytest.raises(PresetError, match=r"\[eval\]\.ladder: expected a non-empty list"):
            load_preset_text(
                text, source="p.toml", mjcf_text=preset.mjcf_text, scene_text=preset.scene_text
            )


def test_list_levels_prints_every_level() -> None:
    res = CliRunner().invoke(cli, ["eval", "--list-levels"])
    assert res.exit_code == 0, res.output
    for name in ("calm", "mild", "rough", "harsh", "extreme", "mismatch"):
        assert name in res.output
