"""``prioctl eval``: score a law (or the oracle) on MuJoCo ball bouncing."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from . import options
from .scheduler import dask_executor


@click.command("eval")
@options.law_or_oracle("Evaluate")
@options.preset(from_law=True)
@options.episodes(range_checked=False)
@options.seed(options.EPISODE_SEED, range_checked=False)
@options.cap(range_checked=False)
@options.level()
@click.option(
    "--list-levels", is_flag=True, help="List the preset's levels of difficulty and exit."
)
@options.jobs_and_scheduler(range_checked=False)
@options.as_json
@click.option(
    "--save-trajectories",
    type=click.Path(path_type=Path),
    default=None,
    help="Write every episode's trajectory to this HDF5 file.",
)
@options.allow_robot_mismatch
@click.option(
    "--plot",
    type=click.Path(path_type=Path),
    default=None,
    help="Draw the first episode (episode 0) to this PNG: ball and racket heights, "
    "planned hit times and hits against time.  Needs matplotlib (the plots extra).",
)
@options.quiet()
def eval_cmd(
    law: Path | None,
    oracle: bool,
    preset_name: str | None,
    episodes: int,
    seed: int,
    cap: int | None,
    level: str | None,
    list_levels: bool,
    jobs: int,
    scheduler: str | None,
    scheduler_timeout: float,
    as_json: bool,
    save_trajectories: Path | None,
    allow_robot_mismatch: bool,
    plot: Path | None,
    quiet: bool,
) -> None:
    """Count bounces until a miss, over seeded episodes (the paper's Sect. IV metric).

    The ball is thrown towards the racket; its position is observed with noise and
    filtered by a Kalman filter; the strategy sets the primitives' goals each bounce; the
    law turns the primitives' desired accelerations into joint accelerations; computed
    torque with torque limits drives MuJoCo.  An episode ends when the ball falls below
    the hitting plane, leaves the reachable workspace, or the cap is reached.

    Levels of difficulty add seeded disturbances (a tilted contact normal and a drawn
    restitution per hit, camera noise and latency, a robot that differs from the model);
    episode k of a level is the same for every law, so rows of a table compare alike.
    The mean is printed with a 95 % bootstrap interval over episodes.

    --scheduler plays the episodes on a Dask cluster (docs: cluster.md); the law's bytes
    travel to the workers, which need no shared files; the results are those of --jobs 1.
    """
    from prioctl.evaluation import evaluate
    from prioctl.evaluation import save_trajectories as save

    if list_levels:
        for line in _levels(law, preset_name):
            click.echo(line)
        return
    options.one_controller(law, oracle)
    if save_trajectories is not None:
        from prioctl.io.atomic import check_writable

        check_writable(save_trajectories)
    if plot is not None:
        _check_plot(plot)
    with dask_executor(scheduler, scheduler_timeout, quiet=quiet) as executor:
        res = evaluate(
            law,
            oracle=oracle,
            preset=preset_name,
            episodes=episodes,
            seed=seed,
            cap=cap,
            jobs=jobs,
            executor=executor,
            allow_robot_mismatch=allow_robot_mismatch,
            keep_trajectories=save_trajectories is not None,
            progress=False if quiet else None,
            level=level,
        )
    if save_trajectories is not None:
        save(res, save_trajectories)
    drawn = None
    if plot is not None:
        drawn = _plot_first(
            res, plot, law, oracle, preset_name, seed, cap, level, allow_robot_mismatch
        )
    if as_json:
        if drawn is not None:  # on stderr: stdout stays one JSON object
            click.echo(drawn, err=True)
        click.echo(json.dumps(res.to_dict()))
        return
    d = res.to_dict()
    lo, hi = d["ci95"]
    click.echo(
        f"{d['controller']}: {d['mean']:.2f} ± {d['std']:.2f} hits (95 % interval "
        f"{lo:.1f}–{hi:.1f}) over {episodes} episodes at level {d['level']} "
        f"(cap {d['cap']}, seed {seed})"
    )
    click.echo(f"hits per episode: {' '.join(str(h) for h in d['hits'])}")
    rate, (rlo, rhi) = d["miss_rate"], d["miss_rate_ci95"]
    if rate is not None:
        exp = d["expected_hits"]
        click.echo(
            f"per-hit miss rate {rate:.4f} (95 % {rlo:.4f}–{rhi:.4f}; {d['at_cap']} of "
            f"{len(d['hits'])} episodes kept the cap); expected hits before a miss "
            + ("∞ (no miss)" if exp is None else f"{exp:.1f}")
        )
    te = d.get("task_error") or {}
    if te:
        cells = ", ".join(f"{k} {v:.3f}" for k, v in te.items() if k != "mean")
        click.echo(
            f"closed-loop task-space error RMS(J u + dJ qd - xdd) / RMS(xdd): {cells}; "
            f"mean {te['mean']:.3f}"
        )
    click.echo("end reasons: " + ", ".join(f"{k} {v}" for k, v in d["end_reason_counts"].items()))
    if drawn is not None:
        click.echo(drawn)


def _levels(law: Path | None, preset_name: str | None) -> list[str]:
    """Lines listing the levels of the preset a law (or --preset, or bouncing) evaluates on."""
    from prioctl.evaluation import preset_for

    pre = preset_for(law, preset_name)
    ev = pre.evaluation
    out = [f"levels of preset {pre.name!r} ({pre.path}); default {ev.default_level}"]
    width = max(len(n) for n in ev.levels)
    for name, lvl in ev.levels.items():
        rank = f"ladder {ev.ladder.index(name)}" if name in ev.ladder else "off the ladder"
        out.append(f"  {name:<{width}}  {rank:<14}  {lvl.description}")
    return out


def _check_plot(path: Path) -> None:
    """Before any work: a .png name that can be written, and matplotlib installed."""
    from prioctl.errors import InvalidParameterError
    from prioctl.io.atomic import check_writable
    from prioctl.plots import require_matplotlib

    if path.suffix.lower() != ".png":
        raise InvalidParameterError("--plot", "prioctl eval", "a file name ending in .png", path)
    require_matplotlib()
    check_writable(path)


def _plot_first(
    res: Any,
    path: Path,
    law: Path | None,
    oracle: bool,
    preset_name: str | None,
    seed: int,
    cap: int | None,
    level: str | None,
    allow_robot_mismatch: bool,
) -> str:
    """Draw episode 0 of the evaluation: its kept trajectory, or the episode played again
    (the same episode: same task, same machinery, bit-identical)."""
    from prioctl.plots import plot_episode
    from prioctl.rendering import play_episode

    first = res.episodes[0]
    if first.trajectory is None:
        first = play_episode(
            law,
            oracle=oracle,
            preset=preset_name,
            seed=seed,
            episode=0,
            cap=cap,
            level=level,
            allow_robot_mismatch=allow_robot_mismatch,
        )
    who = "oracle" if oracle else Path(str(law)).name
    title = (
        f"{who}, episode 0 (seed {seed}): {first.hits} hits, ended by {first.end_reason} "
        f"at {first.duration:.2f} s, level {first.level}"
    )
    plot_episode(first, path, title=title)
    return f"episode 0 ({first.hits} hits, {first.end_reason}) drawn to {path}"
