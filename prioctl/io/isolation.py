"""Reading a file in a child process, so that a crash of the HDF5 library is a message.

The HDF5 library can crash (SIGSEGV) or loop on corrupt metadata, which no check in Python
can rule out before HDF5 parses the file.  The layout check (:mod:`prioctl.io.layout`) and
the loaders' crash test (:func:`prioctl.io.integrity.crash_test`) therefore run their read
once in a child that announces each read to this process on a pipe (:class:`Sink`): a
crash, or no announcement for :data:`_STALL_SECONDS`, names the read that was going on.

The child is forked where that is safe (:func:`_can_fork`: Linux, no other Python threads),
else a new Python process started afresh (:class:`Spawn`, about 0.3 s more), which runs the
job a ``module:function`` name gives (the job's own module, above this one: this module
imports no other of prioctl).  Either child dies with its parent (``PR_SET_PDEATHSIG``),
never runs ``atexit`` handlers (HDF5's included), and is reaped on every path.

The pipe's protocol: one JSON object a line, ``{"step": [key, path]}`` before a read,
``{"issue": [path, message]}`` for a problem found, and last ``{"result": ..., "done":
true}`` with what the job returned (plain data).
"""

from __future__ import annotations

import contextlib
import faulthandler
import functools
import gc
import importlib
import json
import os
import select
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple, NoReturn, cast

#: A child that sends nothing for this long is stuck in the HDF5 library [s].
_STALL_SECONDS = 30.0
#: ... unless it was runnable all along and got less than this share of a CPU in that time
#: (starved by a loaded machine, not stuck: a looping HDF5 call runs on a CPU, a blocked
#: one sleeps); then it is waited for, up to this many stall periods without a message.
#: A benchmark at nice 19 beside four test runs got about 0.015 of a CPU; a looping child
#: on 2 cores shared with a dozen busy processes still gets about 0.15.
_STARVED_CPU_SHARE = 0.1
_STARVED_LIMIT = 6


def _cpu_seconds(pid: int) -> tuple[str, float] | None:
    """The state letter and CPU time (user + system) [s] of process ``pid`` from
    /proc/PID/stat (Linux); None where it cannot be read."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode("ascii", "replace")
        fields = stat[stat.rindex(")") + 2 :].split()  # after the command name
        ticks = float(os.sysconf("SC_CLK_TCK"))
        return fields[0], (int(fields[11]) + int(fields[12])) / ticks
    except (OSError, ValueError, IndexError):
        return None


def _starved(pid: int, cpu_before: float | None) -> tuple[bool, float | None]:
    """Whether child ``pid``, silent for a stall period, is runnable but was given less
    than :data:`_STARVED_CPU_SHARE` of a CPU in it (and its CPU time now)."""
    now = _cpu_seconds(pid)
    if now is None:
        return False, None
    state, cpu = now
    if cpu_before is None or state != "R":
        return False, cpu
    return cpu - cpu_before < _STARVED_CPU_SHARE * _STALL_SECONDS, cpu


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

_SPAWN_FAILED = 71
"""Exit status of a spawned check that could not start its job (an import failed)."""

_CHILD_FAILED = 70
"""Exit status of a child whose own machinery failed (not the job: its errors are issues)."""


def one_line(text: object) -> str:
    return " ".join(str(text).split())


def error_text(exc: BaseException) -> str:
    """An exception in one line of at most 300 characters (a ``KeyError``'s key unquoted)."""
    raw = exc.args[0] if isinstance(exc, KeyError) and len(exc.args) == 1 else exc
    text = one_line(raw) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


class Sink:
    """Where a check's issues go: a list, and in a child also the pipe to the parent.

    Before each read that could crash or hang the HDF5 library on corrupt bytes, the check
    announces a step (:meth:`step`); the parent reruns a crashed check with that step in
    ``skip``, which turns it into an issue instead of a read.

    Attributes:
        issues: every ``(HDF5 path, message)`` added, in order.
    """

    def __init__(self, skip: Mapping[str, tuple[str, str]], fd: int | None = None) -> None:
        self.issues: list[tuple[str, str]] = []
        self.skip = skip
        self.skipped: set[str] = set()
        self.fd = fd

    def send(self, message: Mapping[str, object]) -> None:
        """Write one JSON line to the parent (in a child only)."""
        if self.fd is None:
            return
        data = (json.dumps(message) + "\n").encode()
        while data:
            data = data[os.write(self.fd, data) :]

    def add(self, path: str, message: str) -> None:
        """Record an issue at an HDF5 path."""
        self.issues.append((path, message))
        self.send({"issue": [path, message]})

    def step(self, kind: str, path: str) -> bool:
        """Announce a read of ``path``; ``False`` when it crashed before and is skipped."""
        key = f"{kind} {path}"
        if key in self.skip:
            if key not in self.skipped:
                self.skipped.add(key)
                self.add(*self.skip[key])
            return False
        self.send({"step": [key, path]})
        return True


Job = Callable[[Sink], object]
"""A check: reads a file, announcing each read on the sink; returns plain data (JSON)."""


def run_job(job: Job, sink: Sink) -> object:
    """What ``job`` returns, or None after an error of its own, which is an issue at ``/``
    (a damaged file never raises out of a check)."""
    try:
        return job(sink)
    except Exception as exc:
        sink.add("/", f"internal error while validating: {error_text(exc)}")
        return None


def _can_fork() -> bool:
    """Whether a check can run in a forked child (Linux, no other Python threads: a child
    forked while another thread holds a lock, of malloc or of the HDF5 library, may wait
    for it for ever)."""
    linux = hasattr(os, "fork") and sys.platform.startswith("linux")
    return linux and threading.active_count() == 1


def _can_isolate(spawn: Spawn | None = None) -> bool:
    """Whether a check can run in a child process: forked (:func:`_can_fork`), or, given
    how to start it afresh (``spawn``), a new Python process (Linux, any threads)."""
    if _can_fork():
        return True
    return spawn is not None and sys.platform.startswith("linux") and bool(sys.executable)


class Spawn(NamedTuple):
    """How to run a check in a new Python process, where forking is not safe (this process
    has other threads): the job's factory as ``module:function``
    (``prioctl.io.layout:_validate_file_job``, a module of prioctl), its arguments (JSON)
    and bytes for the child (a file given as bytes).  In the new process the factory is
    called with the arguments and the bytes, and returns the :data:`Job` to run."""

    job: str
    args: Mapping[str, object]
    data: bytes | None = None


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


class _Stop(NamedTuple):
    """How a check in a child ended when it did not finish."""

    stalled: bool
    signal: int | None
    code: int | None
    started: bool = True  # False: no child could be started, nothing was read


@functools.cache
def _prctl() -> Callable[..., int] | None:
    """libc's ``prctl`` (Linux), looked up once in the parent; None where there is none."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return cast("Callable[..., int]", libc.prctl)
    except (ImportError, OSError, AttributeError):
        return None


def _die_with_parent(parent: int) -> None:
    """In a forked child: be killed (SIGKILL) when the parent ends, however it ends
    (``PR_SET_PDEATHSIG``; SIGKILL of the parent included), and end now if it already
    has (it died between the fork and the ``prctl``: the child is the init's already)."""
    prctl = _prctl()
    if prctl is not None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:
        os._exit(_CHILD_FAILED)


def _serve(job: Job, sink: Sink) -> NoReturn:
    """A child's work, forked or spawned: run the job, send what it returned, and leave at
    once (no ``atexit`` handler runs, HDF5's included)."""
    code = 0
    try:
        sink.send({"result": run_job(job, sink), "done": True})
    except BaseException:
        code = _CHILD_FAILED
    finally:
        os._exit(code)


def _run_child(
    job: Job,
    skip: Mapping[str, tuple[str, str]],
    spawn: Spawn | None = None,
) -> tuple[bool, list[tuple[str, str]], object, tuple[str, str] | None, _Stop]:
    """One run in a child: (finished, issues, result, last step announced, how it stopped).

    The child is forked (:func:`_can_fork`), else started afresh from ``spawn``
    (:func:`_spawned_main`).  It dies with this process, however that ends
    (:func:`_die_with_parent`), and is reaped here on every path (finished, crashed,
    stalled, interrupted)."""
    parent = os.getpid()
    _prctl()  # looked up before the fork: the child does nothing it need not
    read_fd, write_fd = os.pipe()
    proc = None
    try:
        if not _can_fork():
            if spawn is None:
                raise RuntimeError("a check in a child needs fork or a Spawn")
            proc = _spawn(spawn, skip, parent, write_fd)
            if proc is None:  # no Python to start: no child
                return False, [], None, None, _Stop(False, None, None, started=False)
            pid = proc.pid
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # "multi-threaded fork"
                pid = os.fork()
    except BaseException:
        os.close(read_fd)
        os.close(write_fd)
        raise
    if pid == 0:  # the child: never returns
        try:
            _die_with_parent(parent)
            _quiet_child()
            os.close(read_fd)
            sink = Sink(skip, write_fd)
        except BaseException:
            os._exit(_CHILD_FAILED)
        _serve(job, sink)
    os.close(write_fd)
    issues: list[tuple[str, str]] = []
    result: object = None
    last: tuple[str, str] | None = None
    finished = stalled = False
    buffer = b""
    cpu = None if (c := _cpu_seconds(pid)) is None else c[1]
    waited = 0  # stall periods without a message
    try:
        while True:
            ready, _, _ = select.select([read_fd], [], [], _STALL_SECONDS)
            if not ready:
                waited += 1
                starved, cpu = _starved(pid, cpu)
                if starved and waited < _STARVED_LIMIT:
                    continue  # runnable, but the machine gave it no CPU: not stuck
                stalled = True
                os.kill(pid, signal.SIGKILL)
                break
            cpu = None if (c := _cpu_seconds(pid)) is None else c[1]  # count from here
            waited = 0
            chunk = os.read(read_fd, 1 << 16)
            if not chunk:
                break
            buffer += chunk
            *lines, buffer = buffer.split(b"\n")
            for line in lines:
                msg = json.loads(line)
                if "step" in msg:
                    last = (str(msg["step"][0]), str(msg["step"][1]))
                if "issue" in msg:
                    issues.append((str(msg["issue"][0]), str(msg["issue"][1])))
                if msg.get("done"):
                    finished, result = True, msg.get("result")
    finally:
        os.close(read_fd)
        if not finished and not stalled:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if proc is not None:
            proc.wait()
            status = _wait_status(proc.returncode)
        else:
            _, status = os.waitpid(pid, 0)
    if stalled:
        stop = _Stop(True, None, None)
    elif os.WIFSIGNALED(status):
        stop = _Stop(False, os.WTERMSIG(status), None)
    else:
        code = os.waitstatus_to_exitcode(status)
        # a spawned check that could not start its job (an import failed) read nothing
        started = not (proc is not None and code == _SPAWN_FAILED and last is None)
        stop = _Stop(False, None, code, started=started)
    return finished, issues, result, last, stop


def _quiet_child() -> None:
    """A child's setup: a crash is reported by the parent (no dump, no core file), and no
    garbage collection (short-lived; in a forked child it would copy every page)."""
    faulthandler.disable()
    gc.disable()
    import resource  # POSIX only, as are fork and prctl

    with contextlib.suppress(OSError, ValueError):
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def _wait_status(returncode: int) -> int:
    """A ``waitpid`` status from a :class:`subprocess.Popen` return code."""
    if returncode < 0:
        return -returncode  # WIFSIGNALED, WTERMSIG = the signal
    return (returncode & 0xFF) << 8


_SPAWN_CODE = """\
import ctypes, os, signal
try:  # first of all: die with the parent (PR_SET_PDEATHSIG), before any import of weight
    ctypes.CDLL(None).prctl(1, int(signal.SIGKILL), 0, 0, 0)
except (OSError, AttributeError):
    pass
if os.getppid() != int(os.environ["PRIOCTL_SPAWN_PARENT"]):
    os._exit(70)
try:
    import json, sys
    sys.path[:0] = json.loads(os.environ["PRIOCTL_SPAWN_PATH"])
    from prioctl.io.isolation import _spawned_main
except BaseException:
    os._exit(71)  # _SPAWN_FAILED: nothing was read
_spawned_main()
"""
"""The spawned check's program: ``python -P -c`` (neither the working directory nor the
script's folder on ``sys.path``: a ``numpy.py`` beside a downloaded file is never
imported), this process's own ``sys.path`` in front."""


def _spawn(spawn: Spawn, skip: Mapping[str, tuple[str, str]], parent: int, fd: int) -> Any:
    """Start :func:`_spawned_main` in a new Python process that writes to ``fd``; None
    when no process can be started (the caller then reads in this process).  A file given
    as bytes goes to the child in an anonymous memory file (``memfd``), never through a
    pipe the parent could block on."""
    import subprocess

    data_fd = None
    try:
        if spawn.data is not None:
            data_fd = os.memfd_create("prioctl-check", os.MFD_CLOEXEC)
            view = memoryview(spawn.data)
            while view:
                view = view[os.write(data_fd, view[: 1 << 24]) :]
        spec = {
            "job": spawn.job,
            "args": dict(spawn.args),
            "skip": {k: list(v) for k, v in skip.items()},
            "fd": fd,
            "data_fd": data_fd,
        }
        path = [str(Path(x).resolve()) for x in sys.path if x]
        env = {
            **os.environ,
            "PRIOCTL_SPAWNED_CHECK": json.dumps(spec),
            "PRIOCTL_SPAWN_PARENT": str(parent),
            "PRIOCTL_SPAWN_PATH": json.dumps(path),
        }
        return subprocess.Popen(
            [sys.executable, "-P", "-c", _SPAWN_CODE],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            pass_fds=(fd,) if data_fd is None else (fd, data_fd),
            env=env,
            close_fds=True,
        )
    except (OSError, ValueError, subprocess.SubprocessError):
        return None
    finally:
        if data_fd is not None:
            os.close(data_fd)


def _job_factory(name: str) -> Callable[[Mapping[str, Any], bytes | None], Job]:
    """The factory a :class:`Spawn` names (``module:function``, a module of prioctl)."""
    module, _, attr = name.partition(":")
    if not module.startswith("prioctl.") or not attr:
        raise ValueError(f"not the job of a prioctl module: {name!r}")
    factory = getattr(importlib.import_module(module), attr)
    return cast("Callable[[Mapping[str, Any], bytes | None], Job]", factory)


def _spawned_main() -> None:
    """The entry of a spawned check: run the job its spec names, as a forked child would
    (:func:`_serve`, the protocol of :class:`Sink` on the inherited pipe)."""
    try:
        spec = json.loads(os.environ["PRIOCTL_SPAWNED_CHECK"])
        _quiet_child()
        data = None
        if spec["data_fd"] is not None:
            fd = int(spec["data_fd"])
            os.lseek(fd, 0, os.SEEK_SET)
            chunks = []
            while chunk := os.read(fd, 1 << 24):
                chunks.append(chunk)
            data = b"".join(chunks)
            os.close(fd)
        skip = {str(k): (str(v[0]), str(v[1])) for k, v in spec["skip"].items()}
        sink = Sink(skip, int(spec["fd"]))
        job = _job_factory(spec["job"])(spec["args"], data)
    except BaseException:
        os._exit(_SPAWN_FAILED)
    _serve(job, sink)
