"""``prioctl reproduce``: the paper's Table I study on the embedded defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from . import options
from .fit import order_fit_options, settings_from
from .scheduler import dask_executor


@click.command("reproduce")
@click.option(
    "--quick",
    is_flag=True,
    help="A smoke run (about a minute): 3 s recordings, 3 episodes, cap 5, two λ points. "
    "Its numbers are not a result.",
)
@options.output(
    "Folder for table.md/.json/.csv, the plots (table, levels, survival, ranks, sweep), "
    "levels.csv, sweep.csv, demos.h5, laws/.",
    default=Path("results"),
)
@options.jobs_and_scheduler(2)
@order_fit_options
@options.episodes(
    default=None,
    default_text="60; --quick 3",
    help="The fewest episodes of every linear row and the oracle at each level where the "
    "rows differ (not saturated).",
)
@options.count(
    "--block",
    "Episodes per block: every row of a level plays each block; a level whose first block "
    "every linear row and the oracle kept at the cap is saturated and gets no more.",
    default_text="5; --quick 1",
)
@options.count("--max-episodes", "The most episodes of a level.", default_text="80; --quick 3")
@options.count(
    "--budget",
    "Episodes per row over all levels, first blocks and floors included (those are played "
    "even past it); more blocks go round robin to the levels where rows differ, up to "
    "--max-episodes, while the total stays within it.",
    default_text="200; --quick 12",
)
@options.cap("30; --quick 5")
@options.recording_seconds("30; --quick 3")
@click.option("--no-kernel", is_flag=True, help="Leave out the linear+rbf kernel rows.")
@options.force("Replace a previous study in the output folder.")
@options.quiet("No progress bar and no progress lines.")
def reproduce_cmd(
    quick: bool,
    output: Path,
    jobs: int,
    scheduler: str | None,
    scheduler_timeout: float,
    episodes: int | None,
    block: int | None,
    max_episodes: int | None,
    budget: int | None,
    cap: int | None,
    seconds: float | None,
    no_kernel: bool,
    force: bool,
    quiet: bool,
    **opts: Any,
) -> None:
    """Run the whole Table I study and write its report into the output folder.

    Records hit, move and orient with the teacher, fits the six priority orders and the
    single model (linear; the linear+rbf kernel law as extra rows; lambda of every row by
    one held-out rule), and plays every row and the oracle at every level of the ladder
    and at real (the real-robot column: harsh's ball and camera, model error, encoder
    quantization, a velocity filter, delay and torque noise) on the same seeded episodes,
    in blocks: a
    level where every linear row and the oracle kept the cap in its first block is saturated
    and gets no more,
    the others get at least --episodes each.  table.md decides each of the paper's
    findings per level and pooled over the ladder by paired, Holm-corrected tests (the
    rule is written before the numbers), with the mean ranks, and beside the paper's
    columns; plots: levels.png, survival.png, ranks.png, table.png, sweep.png.

    The fit options are those of `prioctl fit` (--single excepted: the study fits both);
    the kernel rows take them with --model kernel, at most 1000 support samples and the
    lambda grid 0.01,1,100 unless --max-support / --lam-grid say otherwise.  --seed seeds
    the recording, the fits and the episodes.  --scheduler plays the episodes on a Dask
    cluster (the recording and the fits stay here).
    """
    from prioctl.io.atomic import check_output_dir
    from prioctl.study import StudyConfig, reproduce, table_markdown

    settings = settings_from(opts)
    check_output_dir(output)
    changes: dict[str, object] = {"jobs": jobs, "seed": settings.seed, "kernel": not no_kernel}
    ctx = click.get_current_context()
    if quick and ctx.get_parameter_source("folds") is click.core.ParameterSource.DEFAULT:
        settings = settings.replace(folds=3)  # a 3 s recording has few variants
    changes["settings"] = settings
    for key, val in (
        ("episodes", episodes),
        ("block", block),
        ("max_episodes", max_episodes),
        ("budget", budget),
        ("cap", cap),
        ("seconds", seconds),
    ):
        if val is not None:
            changes[key] = val
    cfg = StudyConfig.smoke(**changes) if quick else StudyConfig(**changes)  # type: ignore[arg-type]
    with dask_executor(scheduler, scheduler_timeout, quiet=quiet) as executor:
        rep = reproduce(
            output,
            cfg,
            progress=False if quiet else None,
            log=(lambda s: None) if quiet else None,
            force=force,
            executor=executor,
        )
    click.echo(table_markdown(rep))
