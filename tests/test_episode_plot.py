"""``prioctl eval --plot`` and :func:`prioctl.plots.plot_episode`: the first episode drawn
(a PNG that opens, not one colour, whose hit times are the episode's), the per-tick
recording leaves eval's results bit-identical, bad input is one line and writes nothing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.errors import PrioctlError
from prioctl.evaluation import evaluate
from prioctl.laws.fit import fit_law
from prioctl.plots import plot_episode
from prioctl.preset import Preset
from prioctl.recorder import record
from prioctl.rendering import play_episode
from prioctl.sim.bouncing import BouncingEpisode, OracleController
from prioctl_cli.main import cli

SEED, CAP = 2, 5


@pytest.fixture(scope="module")
def law_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A law learned from 3 s of demonstrations per primitive."""
    folder = tmp_path_factory.mktemp("episode_plot")
    demos = record(folder / "demos.h5", seconds=3, seed=0, progress=False)
    return Path(fit_law(demos, "move,hit,orient").save(folder / "law.h5"))


def _png_text(path: Path) -> tuple[np.ndarray, dict[str, list[float]]]:
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG"
        pixels = np.asarray(im.convert("RGB"))
        text = {k: json.loads(v) for k, v in im.text.items() if k.endswith("hit_times")}
    return pixels, text


def test_eval_plot_draws_the_first_episode_with_its_hit_times(
    law_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "episode.png"
    args = ["eval", str(law_file), "--episodes", "2", "--seed", str(SEED), "--cap", str(CAP)]
    r = CliRunner().invoke(cli, [*args, "--quiet", "--plot", str(out)])
    assert r.exit_code == 0, r.output
    assert f"drawn to {out}" in r.output.splitlines()[-1]
    pixels, drawn = _png_text(out)
    assert pixels.shape[0] > 200 and pixels.shape[1] > 300
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 10  # not one colour
    # the episode eval played first, with its trajectory kept
    first = evaluate(
        law_file, episodes=1, seed=SEED, cap=CAP, keep_trajectories=True, progress=False
    ).episodes[0]
    assert first.hits > 0
    assert drawn["hit_times"] == first.hit_times and len(drawn["hit_times"]) == first.hits
    # each hit came with a plan due within 0.1 s of it (the strategy planned the bounce)
    planned = np.asarray(drawn["planned_hit_times"])
    assert planned.size >= first.hits - 1
    for t in first.hit_times[:-1]:
        assert np.min(np.abs(planned - t)) < 0.1, (t, planned)


def test_plot_episode_draws_what_the_trajectory_holds(tmp_path: Path) -> None:
    """Heights that the plot's data came from: the ball is near the racket at every hit."""
    ep = play_episode(oracle=True, seed=SEED, cap=CAP, level="rough")
    traj = ep.trajectory
    assert traj is not None
    n = len(traj["t"])
    assert traj["racket"].shape == (n, 3) and traj["t_hit"].shape == (n,)
    at_hits = np.searchsorted(traj["t"], ep.hit_times)
    gap = traj["ball"][at_hits, 2] - traj["racket"][at_hits, 2]
    assert np.all((gap > 0) & (gap < 0.06)), gap  # ball radius + racket half-thickness
    drawn = plot_episode(ep, tmp_path / "ep.png")
    assert drawn["hit_times"] == ep.hit_times
    _, text = _png_text(tmp_path / "ep.png")
    assert text == drawn


def test_recording_the_trajectory_and_a_tick_hook_leave_the_episode_bit_identical(
    preset: Preset,
) -> None:
    ep = BouncingEpisode(preset)
    oracle = OracleController(preset, ep.stack)
    ticks: list[float] = []
    plain = ep.run(oracle, seed=SEED, episode=1, cap=CAP)
    kept = ep.run(
        oracle, seed=SEED, episode=1, cap=CAP, keep_trajectory=True,
        on_tick=lambda t, hits: ticks.append(t),
    )  # fmt: skip
    assert plain.trajectory is None and kept.trajectory is not None
    for key in ("hits", "end_reason", "duration", "apex_errors", "task_sq", "hit_times"):
        assert getattr(plain, key) == getattr(kept, key), key
    assert len(ticks) == len(kept.trajectory["t"]) and np.all(np.diff(ticks) > 0)
    assert len(plain.hit_times) == plain.hits


def test_plot_episode_without_a_trajectory_is_one_line(tmp_path: Path) -> None:
    ep = evaluate(oracle=True, episodes=1, cap=1, progress=False).episodes[0]
    with pytest.raises(PrioctlError, match="trajectory") as info:
        plot_episode(ep, tmp_path / "ep.png")
    assert "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["episode.gif", "episode", "missing/episode.png"])
def test_a_bad_plot_path_is_refused_before_the_evaluation(name: str, tmp_path: Path) -> None:
    r = CliRunner().invoke(
        cli, ["eval", "--oracle", "--episodes", "1", "--plot", str(tmp_path / name)]
    )
    assert r.exit_code != 0
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert "hits" not in r.output  # nothing was evaluated
    assert list(tmp_path.iterdir()) == []


def test_eval_plot_without_matplotlib_names_the_plots_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import raises ImportError
    out = tmp_path / "episode.png"
    r = CliRunner().invoke(cli, ["eval", "--oracle", "--episodes", "1", "--plot", str(out)])
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "pip install -e" in lines[0] and ".[plots]" in lines[0], r.output
    assert list(tmp_path.iterdir()) == []
