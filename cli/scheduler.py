"""``--scheduler`` and ``--scheduler-timeout``: run a command's episodes on a Dask cluster."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])

DEFAULT_TIMEOUT = 10.0  # [s], as prioctl.distributed.DEFAULT_TIMEOUT (not imported: light)


def scheduler_options(f: F) -> F:
    """Add ``--scheduler ADDRESS`` (or ``DASK_SCHEDULER_ADDRESS``) and
    ``--scheduler-timeout SECONDS`` to a command."""
    f = click.option(
        "--scheduler-timeout",
        type=click.FloatRange(min=0, min_open=True),
        default=DEFAULT_TIMEOUT,
        show_default=True,
        metavar="SECONDS",
        help="How long to try to reach the --scheduler before giving up in one line.",
    )(f)
    f = click.option(
        "--scheduler",
        envvar="DASK_SCHEDULER_ADDRESS",
        default=None,
        metavar="ADDRESS",
        help="Play the episodes on the Dask cluster of this scheduler (tcp://HOST:8786; "
        "default: $DASK_SCHEDULER_ADDRESS; '' plays them here).  --jobs is then ignored.  "
        'Needs the dask extra: pip install -e ".[dask]".  Same seed, same results as '
        "--jobs 1, bit for bit.",
    )(f)
    return f


@contextlib.contextmanager
def dask_executor(
    scheduler: str | None, timeout: float, *, quiet: bool = False
) -> Iterator[Any | None]:
    """A :class:`prioctl.distributed.DaskExecutor` on ``scheduler`` for the ``with`` block
    (its client closed at the end), or None without a scheduler.  Warns in one line when
    ``--jobs`` was also given (it is ignored); on a terminal, says what it reached."""
    if not scheduler:
        yield None
        return
    from prioctl.distributed import DaskExecutor, connect, require_distributed

    require_distributed()  # before anything else: one line naming the extra
    ctx = click.get_current_context()
    if ctx.get_parameter_source("jobs") in (
        click.core.ParameterSource.COMMANDLINE,
        click.core.ParameterSource.ENVIRONMENT,
    ):
        click.echo(
            f"warning: --jobs {ctx.params['jobs']} ignored: the episodes run on the Dask "
            f"cluster at {scheduler}",
            err=True,
        )
    with connect(scheduler, timeout=timeout) as client:
        if not quiet and sys.stderr.isatty():  # as the progress bar
            click.echo(_cluster_line(client, scheduler), err=True)
        yield DaskExecutor(client)


def _cluster_line(client: Any, address: str) -> str:
    """``Dask cluster at ADDRESS: 2 workers, 2 threads`` (or the hint for none)."""
    try:
        workers = client.scheduler_info(n_workers=-1).get("workers", {})
    except TypeError:  # an older distributed: no n_workers
        workers = client.scheduler_info().get("workers", {})
    threads = sum(int(w.get("nthreads", 0)) for w in workers.values())
    if not workers:
        return (
            f"Dask cluster at {address}: no workers yet; the episodes wait for one "
            f"(dask worker {address} --nthreads 1)"
        )
    return f"Dask cluster at {address}: {len(workers)} workers, {threads} threads"
