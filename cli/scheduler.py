"""``--scheduler``: run a command's episodes on a Dask cluster (the options are
:func:`.options.jobs_and_scheduler`)."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import Any

import click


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
