"""``prioctl``: record demonstrations, fit prioritized control laws, evaluate them.

The CLI is a thin layer: every command calls the library, and a user mistake
(:class:`prioctl.PrioctlError`) is printed as one line, exit status 1, no traceback.
"""

from __future__ import annotations

from typing import Any

import click

import prioctl
from prioctl.errors import PrioctlError


class _OneLineUsageError(click.ClickException):
    """A command's usage error in one line (``Error: …``), with click's exit status 2."""

    exit_code = 2


class PrioctlGroup(click.Group):
    """A click group that turns library errors into one-line CLI errors."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.UsageError as exc:  # a bad option of a command: one line, exit 2
            if exc.ctx is not None and exc.ctx.command is not self:
                hint = f" (see prioctl {exc.ctx.command.name} --help)"
                raise _OneLineUsageError(exc.format_message() + hint) from None
            raise
        except PrioctlError as exc:
            raise click.ClickException(str(exc)) from None
        except OSError as exc:
            where = f" {exc.filename}" if exc.filename else ""
            raise click.ClickException(f"{exc.strerror or exc}{where}") from None


@click.group(cls=PrioctlGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(prioctl.__version__, "--version", prog_name="prioctl")
def cli() -> None:
    """Learn prioritized control laws over motor primitives (Kober & Peters 2012).

    The pipeline is record -> fit -> eval.  Start with `prioctl robot check` to see the
    robot model and how closely MuJoCo and Pinocchio agree on it.
    """


def _register() -> None:
    from .eval import eval_cmd
    from .files import validate
    from .fit import fit
    from .inspect_file import inspect_file
    from .logs import export_cmd, import_cmd
    from .record import record
    from .render import render_cmd
    from .reproduce import reproduce_cmd
    from .robot import robot
    from .search import search_cmd

    cli.add_command(robot)
    cli.add_command(record)
    cli.add_command(import_cmd)
    cli.add_command(export_cmd)
    cli.add_command(fit)
    cli.add_command(eval_cmd)
    cli.add_command(validate)
    cli.add_command(inspect_file)
    cli.add_command(search_cmd)
    cli.add_command(reproduce_cmd)
    cli.add_command(render_cmd)


_register()


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="prioctl")
