"""``evaluate``: score a law (or the oracle) on ball bouncing over seeded episodes.

Episodes fan out through one small executor interface (:class:`Executor`): serial or a
process pool here, a Dask cluster in :mod:`prioctl.distributed`; any engine plugs in by
implementing ``map``.  Each episode is a pure function of (controller, preset, seed, episode
index), so the results are the same, bit for bit, whatever the executor and the number of
jobs.

A task never names a file: a law travels as the bytes :func:`evaluate` read and validated
once (:class:`LawBytes`), and workers know a controller by those bytes' SHA-256, so a
worker on another machine, or one started after the file was deleted or rewritten, plays
exactly the law that was validated.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import signal
import sys
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field, replace
from multiprocessing.context import SpawnContext, SpawnProcess
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import numpy as np

from prioctl.environment import environment
from prioctl.errors import InvalidParameterError, PrioctlError

if TYPE_CHECKING:
    from prioctl.laws.law import PrioritizedLaw
    from prioctl.preset import DisturbanceLevel, Preset
    from prioctl.sim.bouncing import EpisodeResult
    from prioctl.stats import EpisodeSet, HitsSummary

T = TypeVar("T")
R = TypeVar("R")

ORACLE = "oracle"
NULLSPACE = "nullspace"


Progress = Callable[[int], object]
"""``progress(n)``: n more items are done (``tqdm.update`` is one)."""


class Executor(Protocol):
    """Maps a picklable function over items, returning results in order.

    An executor whose ``map`` also takes a keyword ``progress`` (:data:`Progress`) is
    told of each item as it finishes; :func:`evaluate` feeds its progress bar that way.
    Items may carry a large part shared by many of them (an :class:`EpisodeTask`'s law,
    see :meth:`EpisodeTask.split_shared`), which an executor may send once per worker.
    """

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]: ...


def _ticks(*progress: Progress | None) -> Progress | None:
    """One callback calling every given one (None when none is)."""
    given = [p for p in progress if p is not None]
    if not given:
        return None

    def tick(n: int) -> None:
        for p in given:
            p(n)

    return tick


def map_with_progress(
    ex: Executor, fn: Callable[[T], R], items: Sequence[T], progress: Progress | None
) -> list[R]:
    """``ex.map(fn, items)``, passing ``progress`` when the executor's ``map`` takes it."""
    if progress is not None:
        try:
            takes = "progress" in inspect.signature(ex.map).parameters
        except (TypeError, ValueError):  # a builtin or C map: no signature to read
            takes = False
        if takes:
            return ex.map(fn, items, progress=progress)  # type: ignore[call-arg]
    return ex.map(fn, items)


class SerialExecutor:
    """Runs in this process, one item after the other."""

    def __init__(self, progress: Progress | None = None) -> None:
        self.progress = progress

    def map(
        self, fn: Callable[[T], R], items: Sequence[T], *, progress: Progress | None = None
    ) -> list[R]:
        tick = _ticks(self.progress, progress)
        out = []
        for it in items:
            out.append(fn(it))
            if tick is not None:
                tick(1)
        return out


def _start_method() -> str:
    """The start method of a pool whose workers must run the parent's ``__main__`` (a
    mapped function defined in the script): ``spawn``, unless the main program is not a
    file that a spawned worker could re-import (a script read from stdin): then ``fork``
    on POSIX.  prioctl's own pools start :class:`_WorkerProcess` instead (no re-import)."""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if path is not None and not Path(path).is_file() and os.name == "posix":
        return "fork"
    return "spawn"


# -- worker processes that never run the user's script --------------------------------------
#
# A spawned worker normally re-runs the parent's ``__main__`` (as ``__mp_main__``) so that
# functions defined there unpickle; in a script without ``if __name__ == "__main__":`` that
# re-runs the script's own ``prioctl.evaluate(..., jobs=2)`` and the pool breaks.  prioctl's
# workers only run functions of prioctl's modules, so they are started without it: while
# one of them is being launched (in the launching thread only), the preparation data that
# multiprocessing sends to the child omits the main module.

_MAIN_KEYS = ("init_main_from_name", "init_main_from_path")
_LAUNCHING = threading.local()  # .on: this thread is launching a _WorkerProcess
_HOOK_LOCK = threading.Lock()


def _install_no_main_hook() -> None:
    """Wrap ``multiprocessing.spawn.get_preparation_data`` (once per process) so that it
    leaves out the main module while this thread launches a :class:`_WorkerProcess`; any
    other process (another thread's, the user's own pools) gets the data unchanged."""
    from multiprocessing import spawn

    with _HOOK_LOCK:
        if getattr(spawn.get_preparation_data, "_prioctl_no_main", False):
            return
        original = spawn.get_preparation_data

        def get_preparation_data(name: str) -> dict[str, Any]:
            data: dict[str, Any] = original(name)
            if getattr(_LAUNCHING, "on", False):
                for key in _MAIN_KEYS:
                    data.pop(key, None)
            return data

        get_preparation_data._prioctl_no_main = True  # type: ignore[attr-defined]
        get_preparation_data.__wrapped__ = original  # type: ignore[attr-defined]
        spawn.get_preparation_data = get_preparation_data


class _WorkerProcess(SpawnProcess):
    """A spawned pool worker started without the parent's ``__main__``, with SIGINT blocked
    from its first instruction (:func:`_worker_init` then ignores it)."""

    @staticmethod
    def _Popen(process_obj: Any) -> Any:
        _install_no_main_hook()
        block = hasattr(signal, "pthread_sigmask")
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if block else None
        _LAUNCHING.on = True
        try:
            return SpawnProcess._Popen(process_obj)
        finally:
            _LAUNCHING.on = False
            if old is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)


class _WorkerContext(SpawnContext):
    """The spawn context of prioctl's pools: every process it makes is a
    :class:`_WorkerProcess`, remembered so that an interrupted pool can stop them all."""

    def __init__(self) -> None:
        self.started: list[BaseProcess] = []

    def Process(self, *args: Any, **kwargs: Any) -> BaseProcess:  # type: ignore[override]
        proc = _WorkerProcess(*args, **kwargs)
        self.started.append(proc)
        return proc


def _worker_init() -> None:
    """In each worker, first: ignore SIGINT (Ctrl-C reaches the whole process group; the
    parent stops the workers), and exit as soon as the parent process is gone, however it
    ended (even SIGKILL), rather than wait forever for work."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # also drops a SIGINT pending since launch
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    import multiprocessing as mp

    parent = mp.parent_process()
    if parent is None or parent.sentinel is None:
        return

    def watch(sentinel: int) -> None:
        from multiprocessing.connection import wait

        wait([sentinel])  # readable (end of file) when the parent has exited
        os._exit(1)

    threading.Thread(target=watch, args=(parent.sentinel,), daemon=True).start()


def _needs_main(fn: Callable[..., object], items: Sequence[object]) -> bool:
    """Whether workers must run ``__main__`` to unpickle ``fn`` or the items' types."""
    mods = {getattr(fn, "__module__", None)} | {type(it).__module__ for it in items}
    return "__main__" in mods


class ProcessExecutor:
    """A pool of ``jobs`` worker processes (spawned, so no state leaks between runs).

    Each ``map`` starts and stops its own pool; inside ``with ProcessExecutor(jobs) as ex:``
    one pool serves every ``map`` (a search evaluates many laws: the workers start once).

    The workers never import the caller's script: ``evaluate(..., jobs=2)`` works from a
    script without ``if __name__ == "__main__":``, from ``python -c`` and from stdin.  (A
    mapped function defined in the script itself, which workers can only find by running
    the script, gets a pool of plain spawned workers: such a script needs the guard.)

    Interrupted (``KeyboardInterrupt``, ``SystemExit``, any exception of a ``map`` with
    its own pool), the workers are terminated at once, not waited for; workers ignore
    SIGINT, and exit by themselves when the parent process is gone.
    """

    def __init__(self, jobs: int, progress: Progress | None = None) -> None:
        self.jobs = jobs
        self.progress = progress
        self._pool: Any = None

    def _new_pool(self, *, keep_main: bool = False) -> Any:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx: Any = mp.get_context(_start_method()) if keep_main else _WorkerContext()
        pool: Any = ProcessPoolExecutor(
            max_workers=self.jobs, mp_context=ctx, initializer=_worker_init
        )
        pool._prioctl_context = ctx  # which processes _stop terminates
        return pool

    def __enter__(self) -> ProcessExecutor:
        if self._pool is not None:
            raise RuntimeError("this ProcessExecutor's pool is already open")
        self._pool = self._new_pool()
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            _stop(pool, kill=exc is not None and not isinstance(exc, Exception))

    def map(
        self, fn: Callable[[T], R], items: Sequence[T], *, progress: Progress | None = None
    ) -> list[R]:
        from concurrent.futures.process import BrokenProcessPool

        tick = _ticks(self.progress, progress)
        keep_main = _needs_main(fn, items)
        if self._pool is not None and not keep_main:
            pool = self._pool
            try:
                return self._collect(pool, fn, items, tick)
            except BrokenProcessPool:
                self._pool = None
                _stop(pool, kill=True)
                raise EvaluationError(_died(pool)) from None
            except BaseException as exc:
                if not isinstance(exc, Exception):  # Ctrl-C, SIGTERM: the pool is done
                    self._pool = None
                    _stop(pool, kill=True)
                raise
        pool = self._new_pool(keep_main=keep_main)
        try:
            result = self._collect(pool, fn, items, tick)
        except BrokenProcessPool:
            _stop(pool, kill=True)  # every worker reaped: their exit codes are known
            raise EvaluationError(_died(pool)) from None
        except BaseException:  # a failing item or an interrupt: the others are not waited for
            _stop(pool, kill=True)
            raise
        _stop(pool, kill=False)
        return result

    @staticmethod
    def _collect(
        pool: Any, fn: Callable[[T], R], items: Sequence[T], tick: Progress | None
    ) -> list[R]:
        from concurrent.futures import as_completed

        futures = [pool.submit(fn, it) for it in items]
        try:
            for f in as_completed(futures):  # ticks as they finish; results in item order
                f.result()
                if tick is not None:
                    tick(1)
        finally:
            for f in futures:
                f.cancel()
        return [f.result() for f in futures]


def _workers(pool: Any) -> list[BaseProcess]:
    """The pool's worker processes, started or not."""
    ctx = getattr(pool, "_prioctl_context", None)
    started = getattr(ctx, "started", None)
    if started is not None:
        return list(started)
    return list((getattr(pool, "_processes", None) or {}).values())


def _died(pool: Any) -> str:
    """One line for a pool whose worker process died (killed, out of memory, a crash)."""
    codes = [p.exitcode for p in _workers(pool) if p.exitcode not in (None, 0)]
    # the pool itself ends the others with SIGTERM once one died: name another cause first
    codes.sort(key=lambda c: c == -signal.SIGTERM)
    code = codes[0] if codes else None
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        how = f"was killed by {name} (out of memory? killed from outside?)"
    elif code is not None:
        how = f"exited with status {code} (its error, if it printed one, is above)"
    else:
        how = "died"
    return f"a worker process {how} while the episodes ran; the evaluation stopped"


def _stop(pool: Any, *, kill: bool) -> None:
    """Shut ``pool`` down: pending items cancelled; with ``kill`` its workers are terminated
    first (running items are not waited for) and every one is reaped before returning."""
    if not kill:
        pool.shutdown(wait=True, cancel_futures=True)
        return
    procs = _workers(pool)
    for p in procs:
        with suppress(Exception):  # not started yet, or already gone
            if p.is_alive():
                p.terminate()
    pool.shutdown(wait=True, cancel_futures=True)
    for p in procs:
        with suppress(Exception):
            p.join(5.0)
            if p.is_alive():
                p.kill()
                p.join(1.0)


@dataclass(frozen=True)
class LawBytes:
    """A law file's bytes, known by their SHA-256 (the controller's identity on workers)."""

    data: bytes = field(repr=False)
    sha256: str

    @classmethod
    def of(cls, data: bytes) -> LawBytes:
        return cls(data, hashlib.sha256(data).hexdigest())

    def check(self) -> None:
        """The bytes are the ones named (a worker checks before it loads them)."""
        if hashlib.sha256(self.data).hexdigest() != self.sha256:
            raise EvaluationError(
                f"the law's bytes do not match their SHA-256 {self.sha256[:12]}…: damaged in "
                "transit"
            )


@dataclass(frozen=True)
class EpisodeTask:
    """What a worker needs to play one episode: plain data (texts, names, numbers and the
    law's bytes), never a path, so it plays the same on a machine that shares no files."""

    controller: str  # "oracle", "nullspace", or the law's name (its file; for messages only)
    preset: str  # the preset's TOML text
    preset_source: str
    mjcf: str
    scene: str
    seed: int
    episode: int
    cap: int
    allow_robot_mismatch: bool = False
    keep_trajectory: bool = False
    level: str = "calm"
    law: LawBytes | None = None  # the law's bytes (None for the oracle and nullspace)
    command_margin: float | None = None  # the law's guard margin (not in its file)

    def split_shared(self) -> tuple[EpisodeTask, str, LawBytes] | None:
        """(this task without the law's bytes, their content key, the bytes), or None when
        there is no law: what an executor may send once per worker rather than per task."""
        if self.law is None:
            return None
        return replace(self, law=None), f"prioctl-law-{self.law.sha256}", self.law

    def join_shared(self, law: LawBytes) -> EpisodeTask:
        """The task again, with the law's bytes :meth:`split_shared` took out."""
        return replace(self, law=law)


class _WorkerCache(threading.local):
    """The episode machinery of the last preset and the controllers of the last few laws,
    per worker thread (a worker with several threads never shares MuJoCo data between
    them).  A study alternates its rows block by block: keeping their controllers saves
    loading and checking each law file again at every block."""

    SIZE = 16  # controllers kept

    def __init__(self) -> None:
        self.preset_key: str | None = None
        self.episode: Any = None
        self.controllers: OrderedDict[tuple[object, ...], Any] = OrderedDict()

    def clear(self) -> None:
        self.preset_key, self.episode = None, None
        self.controllers = OrderedDict()


_CACHE = _WorkerCache()


def _setup_key(task: EpisodeTask) -> tuple[object, ...]:
    """What the machinery and controller depend on: the controller (a law by its bytes'
    SHA-256: a re-fitted file is a new controller), the robot check, the preset texts."""
    texts = hashlib.sha256("\0".join((task.preset, task.mjcf, task.scene)).encode()).hexdigest()
    who = task.controller if task.law is None else f"law:{task.law.sha256}"
    return (who, task.command_margin, task.allow_robot_mismatch, texts)


def _episode_setup(task: EpisodeTask) -> tuple[Any, Any]:
    """The episode machinery and controller for a task, cached per worker thread."""
    from prioctl.preset import load_preset_text
    from prioctl.sim.bouncing import (
        BouncingEpisode,
        LawController,
        NullspaceController,
        OracleController,
    )

    key = _setup_key(task)
    preset_key = str(key[-1])
    if _CACHE.preset_key != preset_key or _CACHE.episode is None:
        _CACHE.clear()
        preset = load_preset_text(
            task.preset, source=task.preset_source, mjcf_text=task.mjcf, scene_text=task.scene
        )
        _CACHE.preset_key, _CACHE.episode = preset_key, BouncingEpisode(preset)
    ep = _CACHE.episode
    ctrl = _CACHE.controllers.get(key)
    if ctrl is None:
        preset = ep.preset
        if task.controller == ORACLE:
            ctrl = OracleController(preset, ep.stack)
        elif task.controller == NULLSPACE:
            ctrl = NullspaceController(preset)
        else:
            from prioctl.io.laws import load_law

            if task.law is None:
                raise EvaluationError(f"the task of {task.controller} carries no law bytes")
            task.law.check()
            law = load_law(
                task.law.data,
                source=task.controller,
                robot_sha256=ep.robot.sha256,
                allow_robot_mismatch=task.allow_robot_mismatch,
            )
            if task.command_margin is not None and task.command_margin != law.command_margin:
                law.set_command_margin(task.command_margin)  # the caller's guard
            ctrl = LawController(law, ep.stack)
        _CACHE.controllers[key] = ctrl
        while len(_CACHE.controllers) > _CACHE.SIZE:
            _CACHE.controllers.popitem(last=False)
    else:
        _CACHE.controllers.move_to_end(key)
    return ep, ctrl


_BLAS_LOCK = threading.Lock()
_BLAS_STATE: list[Any] = [0, None]  # episodes running in this process, the BLAS limiter


@contextmanager
def _one_blas_thread() -> Iterator[None]:
    """BLAS on one thread while any episode of this process runs (a process-wide limit,
    counted so that worker threads do not undo each other's): the products of a large
    kernel law give other bits on 1 and 2 OpenBLAS threads, and Dask's workers run with 1,
    so every executor plays on 1."""
    with _BLAS_LOCK:
        if _BLAS_STATE[0] == 0:
            from prioctl.laws.cholesky import _controller

            _BLAS_STATE[1] = _controller().limit(limits=1, user_api="blas")
        _BLAS_STATE[0] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS_STATE[0] -= 1
            if _BLAS_STATE[0] == 0:
                _BLAS_STATE[1].restore_original_limits()
                _BLAS_STATE[1] = None


def run_episode_task(
    task: EpisodeTask,
    *,
    on_start: Callable[[Any], object] | None = None,
    on_tick: Callable[[Any, float, int], object] | None = None,
) -> EpisodeResult:
    """Play one episode (the function the executors map), with BLAS on one thread;
    ``on_start(sim)`` before it and ``on_tick(sim, t, hits)`` every tick (``render``)."""
    with _one_blas_thread():
        ep, ctrl = _episode_setup(task)
        if on_start is not None:
            on_start(ep.sim)
        hook = None if on_tick is None else (lambda t, hits: on_tick(ep.sim, t, hits))
        result: EpisodeResult = ep.run(
            ctrl,
            seed=task.seed,
            episode=task.episode,
            cap=task.cap,
            keep_trajectory=task.keep_trajectory,
            level=ep.preset.evaluation.level(task.level),
            on_tick=hook,
        )
    return result


@dataclass
class Evaluation:
    """Per-episode hits and end reasons, with their mean and standard deviation."""

    controller: str
    hits: list[int]
    end_reasons: list[str]
    mean_apex_error: list[float]
    seed: int
    cap: int
    episodes: list[EpisodeResult]
    level: str = "calm"
    tasks: dict[str, slice] = field(default_factory=dict)  # primitive → its stacked rows
    first_episode: int = 0  # the episodes played are first_episode, first_episode + 1, …
    preset_sha256: str = ""  # digest of the preset's texts (preset_digest)

    @property
    def mean(self) -> float:
        return float(np.mean(self.hits))

    @property
    def std(self) -> float:
        return float(np.std(self.hits))

    def task_error(self) -> dict[str, float]:
        """Closed-loop task-space error per task, pooled over the episodes:
        RMS(J u + J̇q̇ − ẍ) / RMS(ẍ) of the commands over every tick, with the mean."""
        if not self.episodes or not self.episodes[0].task_sq:
            return {}
        num = np.sum([e.task_sq for e in self.episodes], axis=0)
        den = np.sum([e.desired_sq for e in self.episodes], axis=0)
        out: dict[str, float] = {}
        for name, sl in self.tasks.items():
            out[name] = float(np.sqrt(num[sl].sum() / max(den[sl].sum(), 1e-300)))
        out["mean"] = float(np.mean(list(out.values()))) if out else float("nan")
        return out

    def interval(self, confidence: float = 0.95) -> tuple[float, float]:
        """Confidence interval of the mean hits: the BCa bootstrap over episodes
        (:func:`prioctl.stats.mean_interval`, seeded, so the same hits give the same
        interval).  Episodes are often bimodal (the cap or an early miss), which a normal
        interval would misstate; the bootstrap stays inside [min, max] of the hits."""
        from prioctl.stats import mean_interval

        return mean_interval(self.hits, confidence)

    def summary(self) -> HitsSummary:
        """Mean, interval and the censoring-aware scores (:func:`prioctl.stats.summarize`):
        the per-hit miss rate, the expected hits before a miss."""
        from prioctl.stats import summarize

        return summarize(self.hits, self.cap)

    def episode_set(self) -> EpisodeSet:
        """What a paired comparison checks: seed, level, cap, preset, episodes."""
        from prioctl.stats import EpisodeSet

        start = self.first_episode
        return EpisodeSet(
            self.seed, self.level, self.cap, self.preset_sha256,
            tuple(range(start, start + len(self.hits))),
        )  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of ``prioctl eval --json``."""
        reasons: dict[str, int] = {}
        for r in self.end_reasons:
            reasons[r] = reasons.get(r, 0) + 1
        s = self.summary().to_dict()
        lo, hi = s["ci95"]
        return {
            "controller": self.controller,
            "level": self.level,
            "hits": list(self.hits),
            "mean": self.mean,
            "std": self.std,
            "ci95": [lo, hi],
            "miss_rate": s["miss_rate"],
            "miss_rate_ci95": s["miss_rate_ci95"],
            "expected_hits": s["expected_hits"],
            "at_cap": s["at_cap"],
            "task_error": self.task_error(),
            "end_reasons": list(self.end_reasons),
            "end_reason_counts": reasons,
            "mean_apex_error": [None if np.isnan(x) else x for x in self.mean_apex_error],
            "seed": self.seed,
            "cap": self.cap,
            "first_episode": self.first_episode,
            "preset_sha256": self.preset_sha256,
            "environment": environment(),
        }


def _task_slices(preset: Preset) -> dict[str, slice]:
    """Each primitive's rows in the episode's stacked task components (preset order)."""
    out, start = {}, 0
    for name in preset.primitive_names:
        dim = preset.primitive(name).task.dim
        out[name] = slice(start, start + dim)
        start += dim
    return out


def _preset_of(
    law: PrioritizedLaw | None, source: str, preset: str | os.PathLike[str] | Preset | None
) -> Preset:
    """The preset to evaluate on: the one given, else the law's embedded one, else bouncing."""
    from prioctl.preset import Preset, load_preset, load_preset_text

    if isinstance(preset, Preset):
        return preset
    if preset is not None:
        return load_preset(preset)
    if law is not None:
        m = law.meta
        return load_preset_text(
            m["robot_preset"],
            source=f"{source}:/robot/preset",
            mjcf_text=m["robot_mjcf"],
            scene_text=m["robot_scene"],
        )
    return load_preset("bouncing")


def preset_for(
    law: str | os.PathLike[str] | None, preset: str | os.PathLike[str] | Preset | None
) -> Preset:
    """The preset ``evaluate`` would use: ``preset`` if given, else the law file's embedded
    one, else ``bouncing``."""
    from prioctl.io.laws import load_law

    obj = None if law is None or str(law) == NULLSPACE else load_law(law)
    return _preset_of(obj, str(law), preset)


def episode_tasks(
    name: str,
    law: PrioritizedLaw | None,
    episodes: Sequence[int],
    *,
    preset: str | os.PathLike[str] | Preset | None,
    seed: int,
    cap: int | None,
    level: str | None,
    allow_robot_mismatch: bool,
    keep_trajectory: bool,
    law_bytes: LawBytes | None = None,
) -> tuple[Preset, DisturbanceLevel, int, list[EpisodeTask]]:
    """The preset, level, cap and the :class:`EpisodeTask` of each episode index that
    :func:`evaluate` plays for the controller ``name`` (a law file, ``oracle`` or
    ``nullspace``; ``law`` its loaded law, checked against the preset's robot;
    ``law_bytes`` the bytes it was loaded from, else the file ``name`` is read now)."""
    from prioctl.robot import mjcf_sha256

    if law_bytes is None and name not in (ORACLE, NULLSPACE):
        from prioctl.io.laws import read_law_bytes

        law_bytes = LawBytes.of(read_law_bytes(name))
    pre = _preset_of(law, name, preset)
    if law is not None:
        law.check_robot(mjcf_sha256(pre.mjcf_text), allow_mismatch=allow_robot_mismatch)
    cap_v = pre.evaluation.cap if cap is None else cap
    # an unknown name fails here, listing the valid ones
    lvl = pre.evaluation.level(level, where=f"the preset {pre.path} (--preset to use another)")
    tasks = [
        EpisodeTask(
            controller=name,
            preset=pre.text,
            preset_source=str(pre.path),
            mjcf=pre.mjcf_text,
            scene=pre.scene_text,
            seed=int(seed),
            episode=int(k),
            cap=cap_v,
            allow_robot_mismatch=allow_robot_mismatch,
            keep_trajectory=keep_trajectory,
            level=lvl.name,
            law=law_bytes,
            command_margin=None if law is None else float(law.command_margin),
        )
        for k in episodes
    ]
    return pre, lvl, cap_v, tasks


@contextmanager
def executor_for(executor: Executor | None, jobs: int = 1) -> Iterator[Executor]:
    """``executor`` when one is given, else one of this block's own: a
    :class:`SerialExecutor` for ``jobs == 1``, else a :class:`ProcessExecutor` whose pool
    is open for the whole block (its workers start once for every evaluation in it)."""
    if executor is not None:
        yield executor
        return
    if jobs == 1:
        yield SerialExecutor()
        return
    with ProcessExecutor(jobs) as own:
        yield own


def evaluate(
    law: str | os.PathLike[str] | PrioritizedLaw | None = None,
    *,
    oracle: bool = False,
    preset: str | os.PathLike[str] | Preset | None = None,
    episodes: int = 20,
    seed: int = 0,
    cap: int | None = None,
    jobs: int = 1,
    executor: Executor | None = None,
    allow_robot_mismatch: bool = False,
    keep_trajectories: bool = False,
    progress: bool | None = None,
    level: str | None = None,
    first_episode: int = 0,
) -> Evaluation:
    """Score a law, or the analytic teacher (``oracle=True``), on ball bouncing.

    Args:
        law: a law file (read once, here: the workers get its bytes, never its path), or a
            :class:`PrioritizedLaw` (the bytes of its file); or ``"nullspace"`` for u₀
            alone.
        oracle: evaluate the analytic teacher instead of a law.
        preset: the task (default: the law's embedded preset, else ``bouncing``).
        episodes: number of episodes; episode k uses the same throw for every controller.
        seed: seed of the throws and the camera noise.
        cap: hits per episode at most (default: the preset's, 100).
        jobs: worker processes (ignored when ``executor`` is given).  They are spawned
            without importing the calling script, so a script calling ``evaluate(...,
            jobs=2)`` at its top level, without ``if __name__ == "__main__":``, works as
            written (so do ``python -c``, stdin and notebooks).  On Ctrl-C (or any
            exception) they are terminated at once; they ignore SIGINT themselves and exit
            when the calling process is gone.
        executor: a custom :class:`Executor`, e.g.
            :class:`~prioctl.distributed.DaskExecutor` for a Dask cluster.
        allow_robot_mismatch: evaluate a law fitted on another robot anyway.
        keep_trajectories: keep each episode's trajectory in its result.
        progress: a progress bar over episodes (default: when stderr is a terminal).
        level: the level of difficulty, a name the preset declares under
            ``[eval.levels]`` (default: the preset's default, ``calm``).  Episode k of a
            level is the same for every controller.
        first_episode: play episodes ``first_episode`` … ``first_episode + episodes − 1``
            (blocks of one long run: episode k is the same whichever block plays it).
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes <= 0:
        raise InvalidParameterError("episodes", "evaluate", "an integer > 0", episodes)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs <= 0:
        raise InvalidParameterError("jobs", "evaluate", "an integer > 0", jobs)
    if cap is not None and (not isinstance(cap, int) or cap <= 0):
        raise InvalidParameterError("cap", "evaluate", "an integer > 0", cap)
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameterError("seed", "evaluate", "an integer ≥ 0", seed)
    if isinstance(first_episode, bool) or not isinstance(first_episode, int) or first_episode < 0:
        raise InvalidParameterError("first_episode", "evaluate", "an integer ≥ 0", first_episode)
    if (law is None) == (not oracle):
        raise InvalidParameterError("law", "evaluate", "a law, or oracle=True (not both)", law)
    from prioctl.io.laws import load_law, read_law_bytes
    from prioctl.laws.law import PrioritizedLaw

    law_obj: PrioritizedLaw | None = None
    data: LawBytes | None = None
    if oracle:
        name = ORACLE
    elif isinstance(law, PrioritizedLaw):
        law_obj = law
        name = repr(law)
        data = LawBytes.of(law_file_bytes(law))
    elif str(law) == NULLSPACE:
        name = NULLSPACE
    else:
        name = str(law)
        data = LawBytes.of(read_law_bytes(name))  # read once: these bytes are played
        law_obj = load_law(data.data, source=name)  # fails early, in one line, on a bad file
    pre, lvl, cap_v, tasks = episode_tasks(
        name,
        law_obj,
        range(first_episode, first_episode + episodes),
        preset=preset,
        seed=int(seed),
        cap=cap,
        level=level,
        allow_robot_mismatch=allow_robot_mismatch,
        keep_trajectory=keep_trajectories,
        law_bytes=data,
    )
    show = sys.stderr.isatty() if progress is None else progress
    bar = None
    if show:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"eval {lvl.name}", unit="episode", file=sys.stderr)
    tick = bar.update if bar is not None else None
    try:
        ex = executor or (SerialExecutor() if jobs == 1 else ProcessExecutor(jobs))
        results = map_with_progress(ex, run_episode_task, tasks, tick)
    finally:
        if bar is not None:
            bar.close()
    label = ORACLE if oracle else (NULLSPACE if name == NULLSPACE else str(law))
    return Evaluation(
        controller=label if not isinstance(law, PrioritizedLaw) else repr(law),
        hits=[r.hits for r in results],
        end_reasons=[r.end_reason for r in results],
        mean_apex_error=[r.mean_apex_error for r in results],
        seed=int(seed),
        cap=cap_v,
        episodes=results,
        level=lvl.name,
        tasks=_task_slices(pre),
        first_episode=first_episode,
        preset_sha256=preset_digest(pre),
    )


def preset_digest(preset: Preset) -> str:
    """SHA-256 of a preset's texts (its TOML, robot and scene MJCF): two evaluations with
    the same digest played the same task."""
    h = hashlib.sha256()
    for text in (preset.text, preset.mjcf_text, preset.scene_text):
        h.update(text.encode())
        h.update(b"\0")
    return h.hexdigest()


_LAW_BYTES: weakref.WeakKeyDictionary[PrioritizedLaw, tuple[str, bytes]] = (
    weakref.WeakKeyDictionary()
)


def _fingerprint(value: object, h: Any) -> None:
    """Feed everything public that a law (or a part of it) holds into the hash ``h``."""
    import dataclasses

    if isinstance(value, np.ndarray):
        h.update(f"{value.dtype.str}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            h.update(f.name.encode())
            _fingerprint(getattr(value, f.name), h)
    elif isinstance(value, dict):
        for k in sorted(value, key=str):
            h.update(str(k).encode())
            _fingerprint(value[k], h)
    elif isinstance(value, list | tuple):
        h.update(b"(")
        for v in value:
            _fingerprint(v, h)
        h.update(b")")
    elif hasattr(value, "__dict__") and not isinstance(value, type):
        for k, v in sorted(vars(value).items()):
            if not k.startswith("_"):
                h.update(k.encode())
                _fingerprint(v, h)
    else:
        h.update(repr(value).encode())


def law_file_bytes(law: PrioritizedLaw) -> bytes:
    """The bytes of ``law``'s file (``law.save`` into a temporary folder, read back).

    Kept per law object (weakly) under a digest of everything public it holds (its levels'
    arrays, order, gains, command range, metadata): a study evaluates each fitted law block
    after block, and the same bytes (the same SHA-256) let the workers keep the controller
    they built from them; a law changed in place is saved again.
    """
    import tempfile

    h = hashlib.sha256()
    _fingerprint(law, h)
    digest = h.hexdigest()
    kept = _LAW_BYTES.get(law)
    if kept is not None and kept[0] == digest:
        return kept[1]
    with tempfile.TemporaryDirectory() as tmp:
        data = law.save(Path(tmp) / "law.h5").read_bytes()
    _LAW_BYTES[law] = (digest, data)
    return data


def save_trajectories(evaluation: Evaluation, path: str | os.PathLike[str]) -> Path:
    """Write the episodes' trajectories (``keep_trajectories=True``) to an HDF5 file."""
    from prioctl.io.atomic import atomic_h5

    final = Path(path)
    with atomic_h5(final) as f:
        f.attrs["prioctl_format"] = "trajectories/1"
        f.attrs["controller"] = evaluation.controller
        for k, ep in enumerate(evaluation.episodes):
            g = f.create_group(f"episode_{k:03d}")
            g.attrs["hits"] = np.int64(ep.hits)
            g.attrs["end_reason"] = ep.end_reason
            for key, val in (ep.trajectory or {}).items():
                g.create_dataset(key, data=np.asarray(val, dtype=np.float64))
    return final


class EvaluationError(PrioctlError):
    """An evaluation that cannot run as asked."""
