"""``prioctl record``: teacher demonstrations into an HDF5 file."""

from __future__ import annotations

from pathlib import Path

import click

from . import options


@click.command("record")
@options.preset()
@options.primitives("record", "preset")
@options.recording_seconds("the preset's (bouncing: 30)", range_checked=False)
@options.option(
    "--rate",
    "Sample and control rate [Hz]; must divide the physics rate.",
    type=float,
    default_text="500",
)
@options.option(
    "--noise",
    "RMS of the smooth null-space exploration [rad/s^2].",
    type=float,
    default_text="the preset's",
)
@options.option(
    "--metric", "Teacher metric N.", type=click.Choice(options.METRICS), default_text="the preset's"
)
@options.seed("every random choice (same seed, same bits)")
@options.demos_output
@options.quiet(f"{options.NO_PROGRESS} {options.SILENT}")
def record(
    preset_name: str,
    primitives: tuple[str, ...],
    seconds: float | None,
    rate: float | None,
    noise: float | None,
    metric: str | None,
    seed: int,
    output: Path,
    write: options.DemosWrite,
    quiet: bool,
) -> None:
    """Record teacher demonstrations of each primitive (the paper's Sect. IV-C).

    For each primitive, variants of it run in MuJoCo from varied starts to random goals,
    goal velocities and durations (the preset's [record] ranges) while the other
    primitives hold their goals; the analytic prioritized teacher drives the robot with
    smooth exploration in the null space.  The file embeds the robot, the scene and the
    preset, so it alone is enough to fit and to evaluate.  Writing is atomic: an
    interrupted recording leaves any existing file as it was.
    """
    from prioctl.recorder import record as run_record

    path = run_record(
        output,
        preset=preset_name,
        primitives=primitives or None,
        seconds=seconds,
        rate=rate,
        noise=noise,
        metric=metric,
        seed=seed,
        **write,
        progress=None if not quiet else False,
    )
    if not quiet:
        click.echo(f"wrote {path}")
