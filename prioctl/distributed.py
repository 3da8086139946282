"""Evaluation on a Dask cluster: :class:`DaskExecutor` and :func:`connect`.

``prioctl eval|search|reproduce --scheduler tcp://HOST:8786`` and
``prioctl.evaluate(..., executor=DaskExecutor(client))`` play their episodes on the workers
of a ``dask.distributed`` cluster.  Workers on other machines share no files with this one:
an episode's task carries no path, and a law's bytes travel once per worker as a
content-addressed Dask key (``prioctl-law-<sha256>``), not once per task.  Episodes are
pure functions of their task, so the results equal ``--jobs 1`` bit for bit, also when a
worker dies and its episodes run again elsewhere.

Dask is an optional extra (``pip install "prioctl[dask]"``); this module imports it only
inside the functions that use it, so ``import prioctl`` stays light.
"""

from __future__ import annotations

import uuid
from collections import OrderedDict
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any, TypeVar

from prioctl.errors import InvalidParameterError, PrioctlError
from prioctl.evaluation import Progress, _ticks

T = TypeVar("T")
R = TypeVar("R")

DEFAULT_TIMEOUT = 10.0
"""Seconds :func:`connect` waits for a scheduler (``--scheduler-timeout``) [s]."""

SHARED_KEPT = 8
"""Shared parts (laws) a :class:`DaskExecutor` keeps on the cluster for later ``map`` calls."""

INSTALL_HINT = 'pip install -e ".[dask]" (or pip install "prioctl[dask]")'


class DaskMissingError(PrioctlError):
    """Dask was asked for, and ``dask.distributed`` is not installed."""

    def __init__(self, what: str = "--scheduler") -> None:
        super().__init__(f"{what} needs Dask: {INSTALL_HINT}")


class SchedulerError(PrioctlError):
    """A Dask scheduler that cannot be reached, or a cluster that lost the work."""


def require_distributed(what: str = "--scheduler") -> ModuleType:
    """The ``distributed`` module, or :class:`DaskMissingError` naming the extra."""
    import importlib

    try:
        return importlib.import_module("distributed")
    except ImportError:
        raise DaskMissingError(what) from None


def connect(address: str, *, timeout: float = DEFAULT_TIMEOUT) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address`` (use it as a context
    manager: ``with connect(addr) as client: ...``).

    Args:
        address: the scheduler, ``tcp://HOST:8786`` (what ``dask scheduler`` prints).
        timeout: how long to try to reach it [s].

    Raises:
        DaskMissingError: ``dask.distributed`` is not installed.
        SchedulerError: no scheduler answered at ``address`` within ``timeout``, the
            address is malformed, or what answered is not a Dask scheduler.
    """
    d = require_distributed()
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not timeout > 0:
        raise InvalidParameterError("timeout", "connect", "a number of seconds > 0", timeout)
    import time

    t0 = time.monotonic()
    try:
        # a first contact on its own: a Client that fails half-way would linger and try
        # to close itself at exit
        _probe(d, address, timeout)
        left = max(timeout - (time.monotonic() - t0), 1.0)
        return d.Client(address, timeout=left, set_as_default=False)
    except (OSError, TimeoutError):
        raise SchedulerError(
            f"Cannot reach the Dask scheduler at {address} within {timeout:g} s: check that "
            "`dask scheduler` runs there and its port is open from here "
            "(--scheduler-timeout to wait longer)"
        ) from None
    except (ValueError, TypeError) as exc:
        raise SchedulerError(
            f"{address!r} is not a Dask scheduler address (tcp://HOST:8786): {_line(exc)}"
        ) from None
    except Exception as exc:  # something answered, and it does not speak Dask
        raise SchedulerError(
            f"Cannot connect to a Dask scheduler at {address} (is it one?): "
            f"{type(exc).__name__}: {_line(exc)}"
        ) from None


def _probe(d: ModuleType, address: str, timeout: float) -> None:
    """Open and close one connection to the scheduler (its handshake included)."""
    import asyncio

    async def go() -> None:
        args = d.security.Security().get_connection_args("client")
        comm = await d.comm.connect(address, timeout=timeout, **args)
        await comm.close()

    try:
        asyncio.get_running_loop()
    except RuntimeError:  # no event loop runs in this thread (the usual case)
        # the whole contact within the timeout: distributed's own timeout covers the TCP
        # connect only, not the handshake (a port that accepts and never answers hung)
        asyncio.run(asyncio.wait_for(go(), timeout))
    # else (a notebook's loop): the Client's own connection is the first contact


def _line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def _joined(fn: Callable[[Any], R], item: Any, shared: Any) -> R:
    """On a worker: ``fn`` of the item with its shared part put back."""
    return fn(item.join_shared(shared))


def _identity(value: T) -> T:
    return value


VERSIONED = ("prioctl", "mujoco", "numpy", "pin", "numba")
"""Packages whose versions decide the episodes' last bits (checked on the workers)."""


def package_versions() -> dict[str, str]:
    """The installed versions of :data:`VERSIONED` (run on each worker, and here)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "missing"
    return out


class DaskExecutor:
    """An :class:`~prioctl.evaluation.Executor` on a Dask cluster: one Dask task per item,
    results in item order, progress as they finish.

    An item that has a shared part (an :class:`~prioctl.evaluation.EpisodeTask`'s law,
    :meth:`~prioctl.evaluation.EpisodeTask.split_shared`) is sent without it; the shared
    part becomes one Dask key named by its content (``prioctl-law-<sha256>``), copied once
    to every worker and reused by every later ``map`` while the executor keeps it (the
    last :data:`SHARED_KEPT`), so a search over many laws sends each law once.  It is a
    task, not scattered data: the scheduler can compute it again if every copy is lost.

    Args:
        client: a ``distributed.Client``: :func:`connect`, or ``Client(cluster)`` of a
            ``LocalCluster`` or a ``dask-jobqueue`` cluster.
        retries: how many more times an item that raised on a worker runs (Dask's
            ``retries``).  The items of a worker that died run again on the others
            whatever this says, up to the scheduler's
            ``distributed.scheduler.allowed-failures`` deaths per item (3 by default).
        progress: ``progress(n)`` as items finish (also per ``map(..., progress=...)``).
    """

    def __init__(self, client: Any, *, retries: int = 3, progress: Progress | None = None) -> None:
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise InvalidParameterError("retries", "DaskExecutor", "an integer ≥ 0", retries)
        self.client = client
        self.retries = retries
        self.progress = progress
        self._shared: OrderedDict[str, Any] = OrderedDict()  # content key → its future
        self._checked: set[str] = set()  # workers whose versions were compared

    def __repr__(self) -> str:
        return f"DaskExecutor({self.address}, retries={self.retries})"

    @property
    def address(self) -> str:
        """The scheduler's address."""
        try:
            return str(self.client.scheduler.address)
        except AttributeError:
            return "?"

    def map(
        self, fn: Callable[[T], R], items: Sequence[T], *, progress: Progress | None = None
    ) -> list[R]:
        """``[fn(it) for it in items]``, on the cluster's workers."""
        d = require_distributed("DaskExecutor")
        self.check_versions()
        tick = _ticks(self.progress, progress)
        name = getattr(fn, "__name__", "task")
        token = uuid.uuid4().hex
        futures = []
        refs: dict[str, Any] = {}  # this map's shared parts: each placed once
        for k, it in enumerate(items):
            split = getattr(it, "split_shared", None)
            parts = split() if callable(split) else None
            key = f"{name}-{token}-{k}"
            if parts is None:
                fut = self.client.submit(fn, it, key=key, retries=self.retries, pure=False)
            else:
                light, shared_key, value = parts
                ref = refs.get(shared_key)
                if ref is None:
                    ref = refs[shared_key] = self._share(shared_key, value)
                fut = self.client.submit(
                    _joined, fn, light, ref, key=key, retries=self.retries, pure=False
                )
            futures.append(fut)
        index = {f.key: k for k, f in enumerate(futures)}
        out: list[Any] = [None] * len(futures)
        done = False
        try:
            for fut, res in d.as_completed(futures, loop=self.client.loop, with_results=True):
                out[index[fut.key]] = res
                if tick is not None:
                    tick(1)
            done = True
        except d.KilledWorker as exc:
            raise SchedulerError(
                f"Dask workers died {exc.allowed_failures + 1} times while running "
                f"{exc.task} (KilledWorker; distributed.scheduler.allowed-failures "
                f"{exc.allowed_failures}); see the workers' logs"
            ) from None
        except d.CancelledError as exc:
            raise SchedulerError(
                f"the Dask cluster at {self.address} dropped the work ({_line(exc)}): did "
                "the scheduler stop?"
            ) from None
        finally:
            if not done:  # a failing item stops the others instead of waiting for them
                self.client.cancel(futures)
        return out

    def check_versions(self) -> dict[str, dict[str, str]]:
        """Warn (once per worker) when a worker runs other versions of :data:`VERSIONED`
        than this machine: its episodes could differ from ``--jobs 1`` in the last bits,
        which a bouncing ball turns into other hits.  Returns the differing workers'
        versions."""
        import warnings

        here = package_versions()
        try:
            there = self.client.run(package_versions, on_error="return")
        except Exception:  # a cluster that cannot answer now: the episodes will tell
            return {}
        new = {w: v for w, v in there.items() if w not in self._checked and isinstance(v, dict)}
        self._checked.update(new)
        odd = {w: v for w, v in new.items() if v != here}
        if odd:
            w, v = next(iter(odd.items()))
            diff = ", ".join(
                f"{k} {v.get(k)} (here {here[k]})" for k in here if v.get(k) != here[k]
            )
            warnings.warn(
                f"{len(odd)} Dask worker(s) run other versions than this machine ({w}: {diff}); "
                "their episodes may differ from --jobs 1",
                UserWarning,
                stacklevel=3,
            )
        return odd

    def _share(self, key: str, value: Any) -> Any:
        """The future of the shared part ``value`` under its content ``key``, on every
        worker (submitted and copied the first time; the cached one afterwards)."""
        fut = self._shared.get(key)
        if fut is None or fut.status in ("error", "cancelled", "lost"):
            fut = self.client.submit(_identity, value, key=key, pure=False)
            self._shared[key] = fut
            while len(self._shared) > SHARED_KEPT:
                self._shared.popitem(last=False)  # the dropped future releases the key
        self._shared.move_to_end(key)
        # every worker holds a copy before the tasks are placed (replicate waits for the
        # key first, and copies only where it is missing: workers that joined since, or
        # whose copy Dask's memory manager dropped): the scheduler places a task on the
        # workers that hold its inputs, so one copy would keep the tasks there
        self.client.replicate([fut])
        return fut
