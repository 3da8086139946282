"""Ball-bouncing evaluation: the task is solvable, the metric can fail, results are
deterministic, the filter and the strategy's model are right, bad input is refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.errors import PrioctlError
from prioctl.evaluation import evaluate
from prioctl.kalman import BallKalmanFilter
from prioctl.preset import Preset
from prioctl.sim.bouncing import BouncingEpisode, NullspaceController, OracleController
from prioctl.strategy import BouncingStrategy, apex_of, plane_crossing, reflect
from prioctl_cli.main import cli


@pytest.fixture(scope="module")
def episode(preset: Preset) -> BouncingEpisode:
    return BouncingEpisode(preset)


def test_the_task_is_solvable_the_oracle_keeps_the_ball_bouncing(preset: Preset) -> None:
    """The analytic teacher through the same strategy: mean ≥ 50 hits over 10 episodes."""
    res = evaluate(oracle=True, episodes=10, cap=100, jobs=2, progress=False)
    assert res.mean >= 50, res.to_dict()


def test_the_oracle_hits_and_sends_the_ball_to_the_target(episode: BouncingEpisode) -> None:
    oracle = OracleController(episode.preset, episode.stack)
    r = episode.run(oracle, seed=3, episode=0, cap=12)
    assert r.hits == 12 and r.end_reason == "cap"
    assert r.mean_apex_error < 0.05


def test_a_law_that_commands_only_u0_scores_at_most_one_hit(episode: BouncingEpisode) -> None:
    null = NullspaceController(episode.preset)
    for k in range(5):
        r = episode.run(null, seed=0, episode=k, cap=20)
        assert r.hits <= 1, (k, r)
        assert r.end_reason in ("missed", "out of reach")


def test_same_law_seed_and_episodes_give_identical_results_with_one_or_two_jobs() -> None:
    a = evaluate(oracle=True, episodes=3, cap=4, seed=5, jobs=1, progress=False)
    b = evaluate(oracle=True, episodes=3, cap=4, seed=5, jobs=2, progress=False)
    assert a.hits == b.hits and a.end_reasons == b.end_reasons
    assert a.mean_apex_error == b.mean_apex_error  # bit-identical floats


def test_episodes_use_common_random_numbers(episode: BouncingEpisode) -> None:
    p1, v1 = episode.throw(7, 2)
    p2, v2 = episode.throw(7, 2)
    p3, _ = episode.throw(7, 3)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(v1, v2)
    assert not np.array_equal(p1, p3)
    # and the ball lands beyond the racket's rim: a racket that stays put misses it
    t = plane_crossing(p1, v1, episode.strategy.plane)
    assert t is not None
    land = p1[:2] + v1[:2] * t
    assert np.hypot(*(land - episode.strategy.target[:2])) > 0.075 + 0.02


def test_kalman_filter_converges_to_the_true_ballistic_state() -> None:
    """σ = 3 mm at 100 Hz for 0.4 s of flight: position within 3 mm, velocity within 3 cm/s."""
    rng = np.random.default_rng(0)
    kf = BallKalmanFilter(0.003)
    p0, v0 = np.array([0.5, -0.1, 1.2]), np.array([0.3, -0.2, 1.0])
    g = np.array([0.0, 0.0, -9.81])
    errs_p, errs_v = [], []
    for k in range(41):
        t = k * 0.01
        p = p0 + v0 * t + 0.5 * g * t * t
        restarted = kf.update(t, p + rng.normal(scale=0.003, size=3))
        assert not restarted
        if kf.ready:
            est_p, est_v = kf.state(t)
            errs_p.append(np.linalg.norm(est_p - p))
            errs_v.append(np.linalg.norm(est_v - (v0 + g * t)))
    assert errs_p[-1] < 0.003 and errs_v[-1] < 0.03
    assert errs_v[-1] < errs_v[0] / 3  # it converged, not just started close


def test_kalman_filter_restarts_at_a_bounce() -> None:
    kf = BallKalmanFilter(0.002)
    for k in range(10):
        t = k * 0.01
        kf.update(t, np.array([0.0, 0.0, 1.0 - 2.0 * t]))
    assert kf.update(0.10, np.array([0.0, 0.0, 0.9 + 0.03]))  # going up again: outside the gate
    assert not kf.ready and kf.restarts == 1


def test_strategy_inverts_the_impact_model(episode: BouncingEpisode) -> None:
    """The planned normal and racket speed, fed to the impact model, give the wanted v_out,
    whose flight peaks at the target height and lands under the target."""
    strat = episode.strategy
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = strat.target + np.array([*rng.uniform(-0.1, 0.1, 2), rng.uniform(0.0, 0.2)])
        v = np.array([*rng.uniform(-0.3, 0.3, 2), rng.uniform(-1.0, 1.0)])
        plan = strat.plan(0.0, p, v)
        assert plan is not None
        out = reflect(plan.v_in, plan.normal, plan.racket_speed, strat.e)
        np.testing.assert_allclose(out, plan.v_out, atol=1e-12)
        np.testing.assert_allclose(plan.apex[2], strat.target[2], atol=1e-12)
        t_back = plane_crossing(plan.intercept, plan.v_out, strat.plane)
        assert t_back is not None
        np.testing.assert_allclose(
            plan.intercept[:2] + plan.v_out[:2] * t_back, strat.target[:2], atol=1e-12
        )


def test_predicted_apex_matches_the_simulated_apex_after_oracle_hits(
    episode: BouncingEpisode,
) -> None:
    oracle = OracleController(episode.preset, episode.stack)
    pairs = []
    for k in range(2):
        pairs += episode.run(oracle, seed=11, episode=k, cap=10).predicted_apex
    assert len(pairs) >= 10
    err = [np.linalg.norm(np.subtract(a, b)) for a, b in pairs]
    assert float(np.mean(err)) < 0.05, err


def test_strategy_rejects_a_target_below_the_plane() -> None:
    with pytest.raises(PrioctlError, match="'target'"):
        BouncingStrategy(0.5, np.array([0.0, 0.0, 0.4]))
    assert apex_of(np.zeros(3), np.array([0.0, 0.0, 1.0]))[2] == pytest.approx(1 / (2 * 9.81))


# -- bad input -----------------------------------------------------------------------------


def _eval(args: list[str]) -> tuple[int, str]:
    res = CliRunner().invoke(cli, ["eval", "--quiet", *args])
    return res.exit_code, res.output


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--oracle", "--episodes", "0"], "'episodes'.*> 0"),
        (["--oracle", "--jobs", "0"], "'jobs'.*> 0"),
        ([], "LAW file or --oracle"),
    ],
)
def test_bad_eval_arguments(args: list[str], match: str) -> None:
    import re

    code, text = _eval(args)
    assert code != 0 and re.search(match, text) and "Traceback" not in text, text


def test_eval_refuses_bad_law_files_and_other_robots(tmp_path: Path) -> None:
    from prioctl.laws.fit import fit_law
    from prioctl.preset import data_dir
    from prioctl.recorder import record

    bad = tmp_path / "bad.h5"
    bad.write_text("not a law")
    code, text = _eval([str(bad)])
    assert code != 0 and "not an HDF5 file" in text and len(text.strip().splitlines()) == 1
    # a law fitted on another robot: the same WAM with a heavier base link
    for name in ("wam7.xml", "bouncing_scene.xml", "bouncing.toml"):
        txt = (data_dir() / name).read_text(encoding="utf-8")
        (tmp_path / name).write_text(txt.replace('mass="10.77"', 'mass="11"'), encoding="utf-8")
    demos = tmp_path / "d.h5"
    record(demos, preset=tmp_path / "bouncing.toml", seconds=0.2, progress=False)
    law = fit_law(demos, lam=1.0).save(tmp_path / "law.h5")
    code, text = _eval([str(law), "--preset", "bouncing", "--episodes", "1"])
    assert code != 0 and "allow-robot-mismatch" in text, text
    code, text = _eval(
        [
            str(law),
            "--preset",
            "bouncing",
            "--episodes",
            "1",
            "--cap",
            "1",
            "--allow-robot-mismatch",
            "--json",
        ]
    )
    assert code == 0, text
    d = json.loads(text)
    assert set(d) >= {"hits", "mean", "std", "end_reasons"} and len(d["hits"]) == 1


def test_eval_refuses_a_law_file_that_fails_validation_and_saves_trajectories(
    tmp_path: Path,
) -> None:
    import h5py

    from prioctl.laws.fit import fit_law
    from prioctl.recorder import record

    demos = tmp_path / "d.h5"
    record(demos, seconds=0.2, progress=False)
    law = fit_law(demos, single=True, lam=1.0).save(tmp_path / "law.h5")
    broken = tmp_path / "broken.h5"
    broken.write_bytes(law.read_bytes())
    with h5py.File(broken, "r+") as f:
        f["levels/0_single/theta"][3, 2] = np.nan
    code, text = _eval([str(broken), "--episodes", "1"])
    assert code != 0 and "theta" in text and len(text.strip().splitlines()) == 1, text
    out = tmp_path / "traj.h5"
    code, text = _eval([str(law), "--episodes", "2", "--cap", "2", "--save-trajectories", str(out)])
    assert code == 0, text
    with h5py.File(out) as f:
        assert sorted(f) == ["episode_000", "episode_001"]
        g = f["episode_000"]
        assert g["q"].shape[1] == 7 and g["ball"].shape == (g["t"].shape[0], 3)
        # the recorded ball is MuJoCo's: it starts where the throw puts it
        assert np.all(np.diff(g["t"][()]) > 0)


def test_a_refitted_law_file_is_evaluated_anew(tmp_path: Path) -> None:
    from prioctl.laws.fit import fit_law
    from prioctl.recorder import record

    demos = tmp_path / "d.h5"
    record(demos, seconds=0.3, progress=False)
    path = tmp_path / "law.h5"
    fit_law(demos, lam=1.0).save(path)
    a = evaluate(path, episodes=1, cap=3, progress=False, keep_trajectories=True)
    import time as _time

    _time.sleep(0.01)
    fit_law(demos, single=True, lam=1.0).save(path)
    b = evaluate(path, episodes=1, cap=3, progress=False, keep_trajectories=True)
    qa, qb = a.episodes[0].trajectory["q"], b.episodes[0].trajectory["q"]  # type: ignore[index]
    n = min(len(qa), len(qb))
    assert not np.array_equal(qa[:n], qb[:n])
