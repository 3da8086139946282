"""Interrupts and concurrent writers.

SIGINT or SIGTERM during a long command: exit 130 or 143, one line on stderr and no
traceback, nothing under the output name, no temporary file left, no worker process left.
Two writers of one path: the file under the name is always one whole file; a writer that
loses a race fails in one line.  The pool's workers stop even when the parent is killed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner

pytestmark = pytest.mark.skipif(
    not Path("/proc/self/task").is_dir(), reason="reads processes from /proc (Linux)"
)

PRIOCTL = [sys.executable, "-m", "prioctl_cli"]


# -- processes, from /proc --------------------------------------------------------------------


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, start time) of a process, None when there is none."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "
    return fields[0], int(fields[19])


def _descendants(pid: int) -> dict[int, int]:
    """Every descendant process of ``pid``: pid → start time (to tell a reused pid)."""
    out: dict[int, int] = {}
    todo = [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(k) for k in (task / "children").read_text().split()]
            except OSError:
                continue
            for k in kids:
                st = _stat(k)
                if st is not None and k not in out:
                    out[k] = st[1]
                    todo.append(k)
    return out


def _alive(procs: dict[int, int]) -> list[int]:
    """The processes of ``procs`` still running (not gone, not a zombie, not reused)."""
    out = []
    for pid, start in procs.items():
        st = _stat(pid)
        if st is not None and st[0] not in "ZX" and st[1] == start:
            out.append(pid)
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text()
    except OSError:
        return ""


def _maps_mujoco(pid: int) -> bool:
    """Whether the process has loaded MuJoCo: it is simulating, past its imports."""
    try:
        return "mujoco" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _wait(what: Callable[[], bool], timeout: float, proc: subprocess.Popen[str]) -> None:
    end = time.monotonic() + timeout
    while not what():
        if proc.poll() is not None:
            raise AssertionError(f"exited early ({proc.returncode}): {proc.communicate()}")
        if time.monotonic() > end:
            proc.kill()
            raise AssertionError(f"not started within {timeout} s")
        time.sleep(0.05)


def _no_survivors(procs: dict[int, int], timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while _alive(procs) and time.monotonic() < end:
        time.sleep(0.05)
    assert _alive(procs) == [], f"orphans left: {_alive(procs)} of {sorted(procs)}"


def _as_a_foreground_job() -> None:
    """In the child: SIGINT at its default, as for a command typed at a terminal.  A test
    run started as a background job of a shell without job control (``cmd &`` in a
    script) inherits SIGINT ignored, and prioctl rightly keeps an inherited SIG_IGN."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args: list[str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*PRIOCTL, *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: killpg is a terminal's Ctrl-C
        preexec_fn=_as_a_foreground_job,
    )


def _one_line(err: str, signame: str) -> None:
    assert err == f"prioctl: interrupted ({signame})\n", err
    assert "Traceback" not in err


# -- the CLI interrupted ----------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_interrupted_record_exits_128_plus_signal_and_writes_nothing(
    tmp_path: Path, sig: signal.Signals
) -> None:
    out = tmp_path / "demos.h5"
    proc = _start(["record", "-o", out.name, "--seconds", "60", "--primitive", "hit"], tmp_path)
    _wait(lambda: _maps_mujoco(proc.pid), 60, proc)
    time.sleep(1.0)  # well inside the simulation (60 s simulated take far longer)
    assert proc.poll() is None
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig
    _one_line(err, sig.name)
    assert list(tmp_path.iterdir()) == []  # no output, no temporary file, no probe


def test_ctrl_c_on_eval_jobs_2_stops_every_worker(tmp_path: Path) -> None:
    """Ctrl-C in a terminal signals the whole process group: the workers ignore it (no
    tracebacks of theirs), the parent terminates them and exits 130 without output."""
    traj = tmp_path / "traj.h5"
    args = ["eval", "--oracle", "--episodes", "40", "--jobs", "2", "--save-trajectories"]
    proc = _start([*args, traj.name], tmp_path)

    def playing() -> bool:  # both workers are simulating episodes
        return sum(_maps_mujoco(p) for p in _descendants(proc.pid)) >= 2

    _wait(playing, 90, proc)
    time.sleep(0.5)
    procs = _descendants(proc.pid)  # the workers and multiprocessing's resource tracker
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    _one_line(err, "SIGINT")
    assert out == ""
    _no_survivors(procs)
    assert list(tmp_path.iterdir()) == []


# -- the pool itself ------------------------------------------------------------------------


def test_interrupted_map_terminates_running_workers_at_once() -> None:
    """A KeyboardInterrupt inside ``map`` does not wait for the running items (60 s)."""
    from prioctl.evaluation import ProcessExecutor

    def tick(n: int) -> None:  # the first item (0 s) is done: "Ctrl-C"
        raise KeyboardInterrupt

    before = _descendants(os.getpid())
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        ProcessExecutor(2).map(time.sleep, [0, 60, 60], progress=tick)
    assert time.monotonic() - t0 < 30
    new = {p: s for p, s in _descendants(os.getpid()).items() if p not in before}
    workers = {p: s for p, s in new.items() if "spawn_main" in _cmdline(p)}
    assert _alive(workers) == []  # reaped before map returned


def test_a_worker_killed_from_outside_fails_in_one_line() -> None:
    """Out of memory, or a stray kill: an EvaluationError naming the signal, not pages of
    BrokenProcessPool tracebacks."""
    from prioctl.evaluation import EvaluationError, ProcessExecutor

    before = _descendants(os.getpid())

    def kill_a_worker() -> None:
        end = time.monotonic() + 60
        while time.monotonic() < end:
            new = [p for p in _descendants(os.getpid()) if p not in before]
            workers = [p for p in new if "spawn_main" in _cmdline(p)]
            if workers:
                time.sleep(0.5)
                os.kill(workers[0], signal.SIGKILL)
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_a_worker)
    killer.start()
    t0 = time.monotonic()
    with pytest.raises(EvaluationError, match=r"^a worker process was killed by SIGKILL"):
        ProcessExecutor(2).map(time.sleep, [30, 30])
    killer.join()
    assert time.monotonic() - t0 < 25


def test_workers_exit_when_their_parent_is_killed(tmp_path: Path) -> None:
    """SIGKILL leaves no clean-up to the parent: the workers notice it is gone."""
    code = (
        "import time; from prioctl.evaluation import ProcessExecutor; "
        "ProcessExecutor(2).map(time.sleep, [60, 60])"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, text=True)

    def two_workers() -> bool:
        return sum("spawn_main" in _cmdline(p) for p in _descendants(proc.pid)) >= 2

    _wait(two_workers, 60, proc)
    time.sleep(1.0)  # past their imports, in the 60 s items
    procs = _descendants(proc.pid)
    proc.kill()
    proc.wait()
    _no_survivors(procs)


# -- two writers of one path ----------------------------------------------------------------


def test_overlapping_writes_the_first_to_finish_wins_the_other_fails(tmp_path: Path) -> None:
    from prioctl.io.atomic import ConcurrentWriteError, atomic_path

    out = tmp_path / "out.bin"
    for existing in (False, True):
        if existing:
            out.write_bytes(b"before")
        with (
            pytest.raises(ConcurrentWriteError, match="written by another process"),
            atomic_path(out) as slow,
        ):
            slow.write_bytes(b"slow")
            with atomic_path(out) as fast:
                fast.write_bytes(b"fast")
        assert out.read_bytes() == b"fast"
        assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_cli_writer_that_loses_the_race_fails_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Another process replaces the output while ``record`` writes it: one line, exit 1,
    the other's file kept, no temporary file."""
    from prioctl.io import atomic
    from prioctl_cli.main import cli

    out = tmp_path / "demos.h5"
    real_fsync = os.fsync

    def fsync_after_a_rival(fd: int) -> None:
        if not out.exists():
            out.write_bytes(b"the other process's file")
        real_fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync_after_a_rival)
    args = ["record", "--quiet", "-o", str(out), "--seconds", "0.2", "--primitive", "hit"]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1, res.output
    assert res.output.count("\n") == 1 and "written by another process" in res.output
    assert out.read_bytes() == b"the other process's file"
    assert [p.name for p in tmp_path.iterdir()] == ["demos.h5"]


def test_two_concurrent_records_leave_one_whole_file(tmp_path: Path) -> None:
    """Two ``record --force`` of one path at once, a reader reading it all along: the
    reader only ever opens whole files; each writer succeeds (the last one wins) or fails
    in one line (its write overlapped the winner's); the file is one writer's, valid."""
    import h5py

    from prioctl.io.layout import validate_file
    from prioctl.recorder import record

    out = tmp_path / "demos.h5"
    record(out, seconds=0.2, primitives=["hit"], seed=0, progress=False)  # what readers find
    common = ["record", "--quiet", "--force", "-o", out.name, "--seconds", "0.3"]
    procs = [_start([*common, "--primitive", "hit", "--seed", str(s)], tmp_path) for s in (1, 2)]
    reads, bad = 0, []
    stop = threading.Event()

    def reader() -> None:
        nonlocal reads
        while not stop.is_set():
            try:
                with h5py.File(out, "r") as f:
                    f["primitives/hit/u"][...]
                reads += 1
            except Exception as exc:
                bad.append(repr(exc))
            time.sleep(0.005)  # leave the writers the CPU

    t = threading.Thread(target=reader)
    t.start()
    try:
        results = [(p.wait(timeout=120), p.communicate()[1]) for p in procs]
    finally:
        stop.set()
        t.join()
    assert bad == [] and reads > 0
    ok = [s for (rc, _), s in zip(results, (1, 2), strict=True) if rc == 0]
    for rc, err in results:
        assert rc == 0 or (rc == 1 and err.count("\n") == 1 and "another process" in err), err
    assert ok, results  # one wins
    assert validate_file(out) == []
    with h5py.File(out, "r") as f:
        assert int(f["primitives/hit"].attrs["seed"]) in ok
    assert [p.name for p in tmp_path.iterdir()] == ["demos.h5"]
