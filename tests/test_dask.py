"""Evaluation on a Dask cluster: a LocalCluster of 2 worker processes plays the
episodes of ``--jobs 1`` bit for bit, from the law's bytes (the file may be gone), and still
does when a worker is killed mid-run; the CLI's ``--scheduler`` fails in one line without
the extra and on an unreachable address."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.evaluation import Evaluation, evaluate
from prioctl_cli.main import cli

distributed = pytest.importorskip("distributed")

from prioctl.distributed import DaskExecutor, SchedulerError, connect  # noqa: E402

FIELDS = ("hits", "end_reason", "duration", "apex_errors", "predicted_apex", "clipped",
          "disturbances", "level", "task_sq", "desired_sq", "hit_times")  # fmt: skip


def assert_identical(a: Evaluation, b: Evaluation) -> None:
    """Every field of every episode equal, floats bit for bit (NaN where NaN)."""
    assert a.hits == b.hits and a.end_reasons == b.end_reasons
    np.testing.assert_array_equal(a.mean_apex_error, b.mean_apex_error)
    assert len(a.episodes) == len(b.episodes)
    for k, (x, y) in enumerate(zip(a.episodes, b.episodes, strict=True)):
        for name in FIELDS:
            u, v = getattr(x, name), getattr(y, name)
            assert _bits(u) == _bits(v), (k, name, u, v)


def _bits(v: Any) -> Any:
    """A value with its floats as their bytes (so NaN equals NaN, and -0.0 is not 0.0)."""
    if isinstance(v, float | np.floating | np.ndarray):
        return np.asarray(v, dtype=np.float64).tobytes()
    if isinstance(v, dict):
        return {k: _bits(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_bits(x) for x in v]
    return v


@pytest.fixture(scope="module", autouse=True)
def _no_threads_left_behind() -> Iterator[None]:
    """End distributed's offload thread after this module (it lives as long as the
    process): the test worker goes on without threads, so the readers' crash test forks
    (a thread makes it spawn a new Python process for each load, 0.3 s more)."""
    yield
    from concurrent.futures import ThreadPoolExecutor

    import distributed.utils as du

    du._offload_executor.shutdown(wait=True)
    du._offload_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="Dask-Offload")


@pytest.fixture(scope="module")
def laws(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A single-model law that keeps the ball bouncing (long episodes) and a prioritized
    one that drops it early (other end reasons)."""
    from prioctl.laws.fit import fit_law
    from prioctl.recorder import record

    tmp = tmp_path_factory.mktemp("dask")
    demos = record(tmp / "demos.h5", seconds=1.0, seed=1, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # too few variants for held-out diagnostics
        single = fit_law(demos, single=True, lam=1e-3, folds=2, progress=False)
        prio = fit_law(demos, "move,hit,orient", lam=1.0, folds=2, progress=False)
    return {
        "demos": demos,
        "single": single.save(tmp / "single.h5"),
        "prio": prio.save(tmp / "prio.h5"),
    }


@contextlib.contextmanager
def local_client(**cluster: Any) -> Iterator[Any]:
    """A client of a LocalCluster; this process's environment as it was afterwards (Dask's
    nannies set OMP/MKL/OPENBLAS_NUM_THREADS=1 in it, which later child processes of the
    test session would inherit)."""
    env = dict(os.environ)
    try:
        with (
            distributed.LocalCluster(dashboard_address=":0", **cluster) as lc,
            distributed.Client(lc, set_as_default=False) as c,
        ):
            yield c
    finally:
        os.environ.clear()
        os.environ.update(env)


@pytest.fixture(scope="module")
def client() -> Iterator[Any]:
    """2 single-threaded worker processes (with nannies, which restart a killed one)."""
    with local_client(n_workers=2, threads_per_worker=1, processes=True) as c:
        yield c


@pytest.mark.parametrize(
    ("which", "seed", "cap"), [("single", 7, 5), ("prio", 3, 6), ("oracle", 5, 3)]
)
def test_a_local_cluster_plays_jobs_1_bit_for_bit(
    laws: dict[str, Path], client: Any, which: str, seed: int, cap: int
) -> None:
    kw: dict[str, Any] = {"oracle": True} if which == "oracle" else {"law": laws[which]}
    ticks: list[int] = []
    serial = evaluate(**kw, episodes=3, seed=seed, cap=cap, jobs=1, progress=False)
    dask = evaluate(
        **kw, episodes=3, seed=seed, cap=cap, executor=DaskExecutor(client, progress=ticks.append)
    )
    assert_identical(serial, dask)
    assert dask.controller == serial.controller and sum(ticks) == 3  # a tick per episode


class _DeletesFirst:
    """Deletes the law file, then lets the Dask executor run the episodes."""

    def __init__(self, inner: DaskExecutor, path: Path) -> None:
        self.inner, self.path = inner, path

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        self.path.unlink()
        return self.inner.map(fn, items)


class _SpyClient:
    """A Dask client that records what each ``submit`` sends."""

    def __init__(self, client: Any) -> None:
        self._client = client
        self.sent: list[tuple[Any, ...]] = []

    def submit(self, fn: Any, *args: Any, **kwargs: Any) -> Any:
        self.sent.append((kwargs["key"], *args))
        return self._client.submit(fn, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._client, name)


def test_the_workers_play_the_laws_bytes_not_its_file(
    laws: dict[str, Path], client: Any, tmp_path: Path
) -> None:
    from prioctl.evaluation import EpisodeTask, LawBytes, law_file_bytes
    from prioctl.io.laws import load_law

    path = tmp_path / "doomed.h5"
    path.write_bytes(laws["prio"].read_bytes())
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    serial = evaluate(path, episodes=3, seed=11, cap=5, progress=False)
    spy = _SpyClient(client)
    ex = DaskExecutor(spy)
    gone = evaluate(path, episodes=3, seed=11, cap=5, executor=_DeletesFirst(ex, path))
    assert not path.exists()
    assert_identical(serial, gone)
    # the law went once, as its bytes under their content key; the episodes without it
    laws_sent = [s for s in spy.sent if isinstance(s[-1], LawBytes)]
    assert [k for k, *_ in laws_sent] == [f"prioctl-law-{sha}"]
    assert laws_sent[0][-1].data == laws["prio"].read_bytes()
    episodes = [a for s in spy.sent for a in s if isinstance(a, EpisodeTask)]
    assert len(episodes) == 3 and all(t.law is None for t in episodes)
    # the same law again: nothing new sent but its episodes
    spy.sent.clear()
    again = evaluate(laws["prio"], episodes=3, seed=11, cap=5, executor=ex)
    assert_identical(serial, again)
    assert not [s for s in spy.sent if isinstance(s[-1], LawBytes)] and len(spy.sent) == 3
    # a law object: the bytes of its file, played the same
    obj = load_law(laws["prio"])
    spy.sent.clear()
    assert_identical(serial, evaluate(obj, episodes=3, seed=11, cap=5, executor=ex))
    sha_obj = hashlib.sha256(law_file_bytes(obj)).hexdigest()
    assert [s[0] for s in spy.sent if isinstance(s[-1], LawBytes)] == [f"prioctl-law-{sha_obj}"]


def test_a_worker_with_two_threads_plays_jobs_1_bit_for_bit(laws: dict[str, Path]) -> None:
    """Threads of one process: each has its own episode machinery (MuJoCo data)."""
    serial = evaluate(laws["single"], episodes=4, seed=2, cap=4, progress=False)
    with local_client(n_workers=1, threads_per_worker=2, processes=False) as c:
        threaded = evaluate(laws["single"], episodes=4, seed=2, cap=4, executor=DaskExecutor(c))
        # an error on a worker reaches the caller as itself, once the retries are spent
        with pytest.raises(ZeroDivisionError):
            DaskExecutor(c, retries=1).map(_inverse, [1.0, 0.0])
    assert_identical(serial, threaded)


def _inverse(x: float) -> float:
    return 1.0 / x


def test_eval_and_search_with_scheduler_equal_jobs_1(laws: dict[str, Path], client: Any) -> None:
    addr = client.scheduler.address
    run = CliRunner().invoke
    base = ["eval", str(laws["prio"]), "--episodes", "3", "--cap", "4", "--seed", "9", "--json"]
    local = run(cli, [*base, "--quiet"])
    remote = run(cli, [*base, "--jobs", "2"], env={"DASK_SCHEDULER_ADDRESS": addr})
    assert local.exit_code == 0 and remote.exit_code == 0, remote.output
    assert json.loads(local.stdout) == json.loads(remote.stdout)
    assert (
        remote.stderr.strip()
        == f"warning: --jobs 2 ignored: the episodes run on the Dask cluster at {addr}"
    )
    args = ["search", str(laws["demos"]), "--strategy", "screened", "--top", "2", "--lam",
            "1", "--folds", "2", "--episodes", "2", "--cap", "3", "--json", "--quiet"]  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a, b = run(cli, args), run(cli, [*args, "--scheduler", addr])
    assert a.exit_code == 0 and b.exit_code == 0, b.output
    da, db = json.loads(a.stdout), json.loads(b.stdout)
    da.pop("wall_time"), db.pop("wall_time")
    assert da == db and len([o for o in da["orders"] if o["hits"]]) == 2


def test_killing_a_worker_mid_run_still_gives_the_complete_identical_result(
    laws: dict[str, Path], client: Any
) -> None:
    """One worker process is killed once the first episode is back, while both play."""
    episodes, seed, cap = 6, 4, 8
    serial = evaluate(laws["single"], episodes=episodes, seed=seed, cap=cap, progress=False)
    client.wait_for_workers(2, timeout=60)
    pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    killed: list[int] = []

    def kill_once(n: int) -> None:
        if not killed:
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    ex = DaskExecutor(client, progress=kill_once)
    res = evaluate(laws["single"], episodes=episodes, seed=seed, cap=cap, executor=ex)
    assert killed == [victim]
    assert_identical(serial, res)
    # the killed worker was mid-episode: the scheduler ran an episode again elsewhere
    again = client.run_on_scheduler(
        lambda dask_scheduler: dask_scheduler.task_prefixes["run_episode_task"].suspicious
    )
    assert again >= 1
    assert victim not in client.run(os.getpid).values()  # (its nanny starts another)


# -- the CLI's one-line failures -------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


COMMANDS = {
    "eval": ["eval", "--oracle", "--episodes", "1"],
    "search": ["search", "demos.h5", "--episodes", "1"],
    "reproduce": ["reproduce", "--quick"],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_scheduler_without_the_dask_extra_names_the_extra(
    command: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    res = CliRunner().invoke(cli, [*COMMANDS[command], "--scheduler", "tcp://127.0.0.1:8786"])
    lines = res.output.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1, res.output
    assert '--scheduler needs Dask: pip install -e ".[dask]"' in lines[0]
    assert not (tmp_path / "results").exists()  # reproduce stopped before any work


@pytest.mark.parametrize("command", ["eval", "search"])
def test_an_unreachable_scheduler_fails_in_one_line_within_its_timeout(
    command: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)
    addr, timeout = f"tcp://127.0.0.1:{_free_port()}", 1.5
    t0 = time.perf_counter()
    res = CliRunner().invoke(
        cli, [*COMMANDS[command], "--scheduler-timeout", str(timeout)],
        env={"DASK_SCHEDULER_ADDRESS": addr},
    )  # fmt: skip
    elapsed = time.perf_counter() - t0
    lines = res.output.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and "Traceback" not in res.output, res.output
    assert addr in lines[0] and f"within {timeout:g} s" in lines[0]
    assert elapsed < timeout + 3.0, elapsed


def test_connect_refuses_a_malformed_address_and_a_bad_timeout() -> None:
    with pytest.raises(SchedulerError, match="not a Dask scheduler address"):
        connect("127.0.0.1", timeout=1)
    with pytest.raises(Exception, match="'timeout'"):
        connect("tcp://127.0.0.1:8786", timeout=0)


def test_import_prioctl_and_its_dask_executor_import_no_dask() -> None:
    code = (
        "import sys, prioctl; prioctl.DaskExecutor; import prioctl.distributed; "
        "print(','.join(m for m in ('dask', 'distributed', 'tornado') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


class _OtherVersionsClient:
    """A client whose one worker runs another MuJoCo."""

    def run(self, fn: Callable[[], dict[str, str]], **kwargs: Any) -> dict[str, Any]:
        return {"tcp://w:1": fn() | {"mujoco": "0.0.1"}}


def test_a_worker_with_other_versions_is_named_in_one_warning() -> None:
    ex = DaskExecutor(_OtherVersionsClient())
    with pytest.warns(UserWarning, match=r"tcp://w:1: mujoco 0\.0\.1 \(here "):
        assert list(ex.check_versions()) == ["tcp://w:1"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ex.check_versions() == {}  # once per worker
