"""``prioctl import`` and ``prioctl export``: a real robot's logs into demonstrations, and back."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from pathlib import Path

import click

from . import options

_FORMATS = ["csv", "npz", "rosbag", "mcap"]


@contextlib.contextmanager
def _warnings_as_lines() -> Iterator[None]:
    """The library's warnings (dropped samples, few variants) as one line each on stderr."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            for w in caught:
                click.echo(f"warning: {' '.join(str(w.message).split())}", err=True)


@click.command("import")
@click.argument("log", type=click.Path(path_type=Path))
@click.option(
    "--primitive",
    required=True,
    metavar="NAME",
    help="The preset's primitive the log demonstrates.",
)
@options.preset(detail=" (its robot, tasks and null-space gains)")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(_FORMATS),
    default=None,
    help="Log format. Default: from the name (.csv, .npz, .bag, .mcap; a folder with "
    "metadata.yaml is a ROS 2 bag).",
)
@click.option(
    "--topic",
    default=None,
    metavar="TOPIC",
    help="Bags: the sensor_msgs/JointState topic. Default: /joint_states.",
)
@click.option(
    "--command-topic",
    default=None,
    metavar="TOPIC",
    help="Bags: commanded accelerations (trajectory_msgs/JointTrajectory, points[0]."
    "accelerations; held until the next). Default: /joint_commands, if the bag has it.",
)
@click.option(
    "--target-topic",
    default=None,
    metavar="TOPIC",
    help="Bags: desired task accelerations (trajectory_msgs/JointTrajectory, joint_names "
    "'<primitive>.<component>'). Default: /task_targets, if the bag has it.",
)
@click.option(
    "--joints",
    default=None,
    metavar="J1,J2,...",
    help="The log's names for the robot's joints, in the robot's order (other joints of "
    "the log are ignored). Default: the log uses the robot's names.",
)
@click.option(
    "--segments",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="CSV of 'start,stop' times [s], one variant per line (half-open; samples in no "
    "segment are left out). Default: cut the log at pauses of the primitive's task motion "
    "(a stretch of >= 0.1 s with task speed below 5 % of its 95th percentile) and at gaps "
    "in time.",
)
@click.option(
    "--sg-window",
    type=int,
    default=None,
    metavar="SAMPLES",
    help="Savitzky-Golay window (odd number of samples) where velocities or accelerations "
    "are differentiated from the log (scipy.signal.savgol_filter). Default: the odd count "
    "nearest 30 ms (15 at 500 Hz).",
)
@click.option(
    "--sg-order",
    type=int,
    default=3,
    show_default=True,
    help="Savitzky-Golay polynomial order.",
)
@options.demos_output
@options.quiet(options.SILENT)
def import_cmd(
    log: Path,
    primitive: str,
    preset_name: str,
    fmt: str | None,
    topic: str | None,
    command_topic: str | None,
    target_topic: str | None,
    joints: str | None,
    segments: Path | None,
    sg_window: int | None,
    sg_order: int,
    output: Path,
    write: options.DemosWrite,
    quiet: bool,
) -> None:
    """Import a robot's log of one primitive into a demonstrations file.

    LOG is a CSV or NPZ table (columns t, q_<joint>, and optionally qd_<joint>,
    qdd_<joint> commanded accelerations, tau_<joint> torques, xdd_<primitive>.<component>
    desired task accelerations; SI units, radians), a ROS 1 bag, a ROS 2 bag folder or an
    MCAP file (sensor_msgs/JointState).  Missing velocities and accelerations are
    differentiated (Savitzky-Golay); torques become accelerations through the robot's
    dynamics, M(q)^-1 (tau - h(q, qd)).  A log has no DMP: every primitive's desired task
    acceleration is its measured one, J qdd + Jdot qd, unless the log carries them.  The
    file records where every quantity came from; fit, search and inspect read it like a
    recording.  Writing is atomic: on any error nothing is written.
    """
    from prioctl.importing import import_log

    with _warnings_as_lines():
        path = import_log(
            log,
            output,
            primitive=primitive,
            preset=preset_name,
            fmt=fmt,
            topic=topic,
            command_topic=command_topic,
            target_topic=target_topic,
            joints=[j.strip() for j in joints.split(",")] if joints else None,
            segments=segments,
            sg_window=sg_window,
            sg_order=sg_order,
            **write,
        )
    if not quiet:
        click.echo(f"wrote {path} (primitive {primitive} from {log})")


@click.command("export")
@click.argument("demos", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(_FORMATS),
    default="csv",
    show_default=True,
    help="csv, npz, rosbag (a ROS 1 .bag) or mcap (ROS 2 messages).",
)
@options.primitives("export", "file")
@click.option(
    "--columns",
    default="qd,qdd,tau,xdd",
    show_default=True,
    metavar="SETS",
    help="Optional column sets besides t and q: qd, qdd (commanded accelerations), tau "
    "(applied torques), xdd (desired task accelerations). Fewer sets make a log like a "
    "real robot's (e.g. 'qd,tau').",
)
@options.output("Folder to write <primitive>.<ext> and <primitive>.segments.csv into.", folder=True)
@options.force("Replace files of the same names in the folder.")
@options.quiet(options.SILENT)
def export_cmd(
    demos: Path,
    fmt: str,
    primitives: tuple[str, ...],
    columns: str,
    output: Path,
    force: bool,
    quiet: bool,
) -> None:
    """Write each primitive of a demonstrations file as a log that `prioctl import` reads.

    One file per primitive, named after it (hit.csv, hit.bag, ...), with its variants in
    <primitive>.segments.csv: `prioctl import hit.csv --primitive hit --segments
    hit.segments.csv` gives back the same demonstrations and, fitted, the same law.
    """
    from prioctl.importing import export_demos

    fields = [c.strip() for c in columns.split(",") if c.strip()]
    files = export_demos(
        demos, output, fmt=fmt, primitives=primitives or None, fields=fields, force=force
    )
    if not quiet:
        for f in files:
            click.echo(f"wrote {f} and {f.with_name(f.stem + '.segments.csv').name}")
