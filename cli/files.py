"""``prioctl validate FILE``: check a prioctl HDF5 file against its layout."""

from __future__ import annotations

from pathlib import Path

import click

from . import options


@click.command("validate")
@click.argument("file", type=click.Path(dir_okay=True, path_type=Path))
@options.quiet("Print nothing when the file is valid.", short=True)
@click.pass_context
def validate(ctx: click.Context, file: Path, quiet: bool) -> None:
    """Check FILE against the layout its prioctl_format attribute names.

    Prints every problem, one per line as `HDF5-PATH: message`, then a summary line.
    Exits 0 when the file is valid and 1 otherwise (also for a missing, truncated or
    non-HDF5 file).  The layouts are described in schemas/README.md.
    """
    from prioctl.errors import PrioctlError
    from prioctl.io.layout import file_format, validate_file

    try:
        issues = validate_file(file)
    except PrioctlError as exc:
        raise click.ClickException(str(exc)) from None
    except Exception as exc:  # never a traceback: the validator met something unforeseen
        raise click.ClickException(
            f"cannot validate {file}: internal error {type(exc).__name__}: {exc}"
        ) from None
    if not issues:
        if not quiet:
            click.echo(f"{file}: valid {file_format(file)} file")
        return
    for issue in issues:
        click.echo(" ".join(str(issue).split()))
    n = len(issues)
    click.echo(f"{file}: {n} problem{'s' * (n != 1)}")
    ctx.exit(1)
