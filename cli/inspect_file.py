"""``prioctl inspect``: a summary of a prioctl file."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("inspect")
@click.argument("file", type=click.Path(path_type=Path))
def inspect_file(file: Path) -> None:
    """Summarize a demonstrations file: primitives, samples, durations, variants, clipped
    samples, ranges of q and of every task, teacher settings."""
    from prioctl.io.summary import summarize_demos

    for line in summarize_demos(file):
        click.echo(line)
