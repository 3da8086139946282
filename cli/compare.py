"""``prioctl compare``: controllers on the same episodes, compared paired."""

from __future__ import annotations

import json
from pathlib import Path

import click

from . import options
from .scheduler import dask_executor


@click.command("compare")
@click.argument("controllers", nargs=-1, type=click.Path(path_type=Path))
@options.oracle("Add the analytic teacher as a controller.")
@options.level("a saved result's, else the preset's")
@options.episodes(default=None, default_text="a saved result's, else 40")
@options.seed(options.EPISODE_SEED, default_text="a saved result's, else 0")
@options.cap("a saved result's, else the preset's")
@options.preset(from_law=True)
@options.jobs_and_scheduler()
@options.as_json
@options.quiet()
def compare_cmd(
    controllers: tuple[Path, ...],
    oracle: bool,
    level: str | None,
    episodes: int | None,
    seed: int | None,
    cap: int | None,
    preset_name: str | None,
    jobs: int,
    scheduler: str | None,
    scheduler_timeout: float,
    as_json: bool,
    quiet: bool,
) -> None:
    """Is my new law better than my old one?  Play CONTROLLERS on the same episodes and
    compare every pair, paired.

    CONTROLLERS are law files (played here) and saved `prioctl eval --json` results (taken
    as they are; the laws are then played on their episodes).  Every pair A − B (A the
    one given first) gets the
    mean of the per-episode differences with its 95 % bootstrap interval, a sign-flip
    permutation test, Holm's correction over all pairs, and a verdict: better, worse, or
    no difference detected (with the smallest difference these episodes could have
    detected).  Results played on other episodes (seed, level, cap, preset) are refused.

    Example: prioctl compare new.h5 old.h5 --level harsh --episodes 40 --jobs 2
    """
    from prioctl.comparing import compare

    with dask_executor(scheduler, scheduler_timeout, quiet=quiet) as executor:
        res = compare(
            [str(c) for c in controllers],
            oracle=oracle,
            level=level,
            episodes=episodes,
            seed=seed,
            cap=cap,
            preset=preset_name,
            jobs=jobs,
            executor=executor,
            progress=False if quiet else None,
        )
    if as_json:
        click.echo(json.dumps(res.to_dict(), ensure_ascii=False))
        return
    for line in res.lines():
        click.echo(line)
