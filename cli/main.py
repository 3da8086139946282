"""``prioctl``: record demonstrations, fit prioritized control laws, evaluate them.

The CLI is a thin layer: every command calls the library, and a user mistake
(:class:`prioctl.PrioctlError`) is printed as one line, exit status 1, no traceback.

Ctrl-C (SIGINT) or SIGTERM stops any command: the exception unwinds the library, so worker
pools are terminated and temporary files removed (outputs are written under a temporary
name and renamed when complete: nothing partial appears under the final name); then one
line, ``prioctl: interrupted (SIGINT)``, and exit status 128 + the signal's number (130,
143).  A second signal while that clean-up runs exits at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from types import FrameType
from typing import Any

import click

import prioctl
from prioctl.errors import PrioctlError


class _OneLineUsageError(click.ClickException):
    """A command's usage error in one line (``Error: …``), with click's exit status 2."""

    exit_code = 2


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread by the CLI's handler of SIGINT and SIGTERM (a
    ``KeyboardInterrupt``, so that library code unwinds as it does for Ctrl-C)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _InterruptedExit(click.ClickException):
    """``prioctl: interrupted (SIGINT)`` on stderr, exit status 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"interrupted ({signal.Signals(signum).name})")
        self.exit_code = 128 + signum  # type: ignore[misc]  # click: a class variable

    def show(self, file: Any = None) -> None:
        click.echo(f"prioctl: {self.message}", file=file or sys.stderr)


_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    """The first SIGINT or SIGTERM raises :class:`Interrupted`; a second one, while the
    first's clean-up runs, exits at once."""
    for s in _SIGNALS:
        signal.signal(s, _on_second_signal)
    raise Interrupted(signum)


def _on_second_signal(signum: int, frame: FrameType | None) -> None:
    name = signal.Signals(signum).name
    os.write(2, f"prioctl: interrupted again ({name}); exiting at once\n".encode())
    os._exit(128 + signum)


def install_signal_handlers() -> None:
    """Make SIGINT and SIGTERM raise :class:`Interrupted` in this (main) thread: the CLI's
    entry point only, never the library.  A signal the process was started ignoring (a
    background job's SIGINT, ``nohup``) stays ignored."""
    defaults = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
    for s, default in defaults.items():
        if signal.getsignal(s) is default:
            signal.signal(s, _on_signal)


class PrioctlGroup(click.Group):
    """A click group that turns library errors into one-line CLI errors, and interrupts
    into one line with exit status 130 (SIGINT) or 143 (SIGTERM)."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (Interrupted) under main()
            signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
            raise _InterruptedExit(signum) from None
        except click.UsageError as exc:  # a bad option of a command: one line, exit 2
            if exc.ctx is not None and exc.ctx.command is not self:
                hint = f" (see prioctl {exc.ctx.command.name} --help)"
                raise _OneLineUsageError(exc.format_message() + hint) from None
            raise
        except PrioctlError as exc:
            raise click.ClickException(str(exc)) from None
        except BrokenPipeError:  # `prioctl inspect f.h5 | head`: the reader has gone
            import os
            import sys

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            ctx.exit(141)  # 128 + SIGPIPE, as a shell reports a pipe's writer
        except OSError as exc:
            import errno

            if exc.errno in (errno.ENOSPC, errno.EDQUOT):  # a writer that did not say so
                where = f"{exc.filename}: " if exc.filename else ""
                raise click.ClickException(f"{where}no space left on device") from None
            where = f" {exc.filename}" if exc.filename else ""
            raise click.ClickException(f"{exc.strerror or exc}{where}") from None


@click.group(cls=PrioctlGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(prioctl.__version__, "--version", prog_name="prioctl")
def cli() -> None:
    """Learn prioritized control laws over motor primitives (Kober & Peters 2012).

    The pipeline is record -> fit -> eval.  Start with `prioctl robot check` to see the
    robot model and how closely MuJoCo and Pinocchio agree on it.

    Every output appears whole under its name or not at all.  Ctrl-C or SIGTERM stops any
    command, its worker processes included, in one line with exit status 130 or 143.  Two
    commands writing one file at once: the file is one of theirs, whole; when their
    writes overlap, the one that finishes second fails in one line (exit status 1).
    """


def _register() -> None:
    from .compare import compare_cmd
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
    cli.add_command(compare_cmd)
    cli.add_command(validate)
    cli.add_command(inspect_file)
    cli.add_command(search_cmd)
    cli.add_command(reproduce_cmd)
    cli.add_command(render_cmd)


_register()


def _one_line_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    """Library warnings as ``warning: …`` on one line (no source file and line)."""
    import sys

    text = " ".join(str(message).split())
    with contextlib.suppress(OSError):
        (file or sys.stderr).write(f"warning: {text}\n")


def main() -> None:
    """Console-script entry point."""
    import warnings

    install_signal_handlers()
    warnings.showwarning = _one_line_warning
    cli(prog_name="prioctl")
