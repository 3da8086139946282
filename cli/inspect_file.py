"""``prioctl inspect``: a summary of a prioctl file."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("inspect")
@click.argument("file", type=click.Path(path_type=Path))
def inspect_file(file: Path) -> None:
    """Summarize a prioctl file.

    Demonstrations: primitives, samples, durations, variants, clipped samples, ranges of q
    and of every task, teacher settings.  Laws: order, model, hyperparameters and how they
    were chosen, and each level.
    """
    from prioctl.io.summary import summarize

    for line in summarize(file):
        click.echo(line)
