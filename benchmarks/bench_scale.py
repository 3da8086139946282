"""Evaluation at scale, ratios measured in one run.

``--part dask``: episodes per second of one evaluation (a linear law, the single model
fitted on a short recording: it keeps the ball bouncing, so episodes run to the cap) played
three ways on the same episodes:

- ``--jobs 1``: :class:`~prioctl.evaluation.SerialExecutor`, in this process;
- ``--jobs 2``: :class:`~prioctl.evaluation.ProcessExecutor` with 2 processes;
- Dask: :class:`~prioctl.distributed.DaskExecutor` on a ``LocalCluster`` of 2 worker
  processes with 1 thread each.

Start-up is excluded from the timed evaluations, and stated apart: the pool of ``--jobs 2``
and the cluster are started once and warmed (one evaluation that loads the law and compiles
the kernels on every worker) before the repeats, as a search or a long evaluation pays it
once.  The start-up line gives the first evaluation with start-up included: ``evaluate(...,
jobs=2)`` as the CLI runs it (a pool spawned per call), and the cluster's start, its client
and the first evaluation.  Medians over ``--repeats``.  The three results are checked to be
identical, bit for bit.

Goals: Dask ≥ 0.8× the episodes per second of ``--jobs 2`` (the overhead of the distributed
engine) and ≥ 1.6× those of ``--jobs 1``.

``--part nystroem``: Nyström kernel levels against the exact kernel law
(``benchmarks/_scale_nystroem.py`` says what is measured): fit time, held-out task-space
error and closed-loop hits at ``--n`` samples per level with M = ``--components``; a fit at
``--big`` samples per level (peak RSS); ``control()`` latency; the bouncing loop's speed.
Goals: fit ≤ 0.1× the exact fit's time, held-out error within 5 %, hits inside the exact
law's 95 % interval; the big fit under 4 GiB; ``control()`` ≤ 40 µs median and ≤ 200 µs p99
at M = 2000; the loop ≥ 15× real time on one core.

    python benchmarks/bench_scale.py [--part dask|nystroem|all] [--episodes 16] [--cap 20]
        [--repeats 3] [--seconds 10] [--n 20000] [--components 2000] [--lam 10]
        [--big 100000] [--ny-episodes 20] [--ny-cap 30] [--level harsh]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from prioctl.evaluation import Evaluation, ProcessExecutor, SerialExecutor, evaluate
from prioctl.laws.fit import fit_law
from prioctl.recorder import record

GOAL_VS_JOBS2 = 0.8
GOAL_VS_JOBS1 = 1.6


def _same(a: Evaluation, b: Evaluation) -> bool:
    """Every episode's fields equal, floats bit for bit."""
    if a.hits != b.hits or a.end_reasons != b.end_reasons:
        return False
    for x, y in zip(a.episodes, b.episodes, strict=True):
        for name in ("duration", "apex_errors", "task_sq", "desired_sq", "hit_times"):
            u = np.asarray(getattr(x, name), dtype=np.float64)
            v = np.asarray(getattr(y, name), dtype=np.float64)
            if u.tobytes() != v.tobytes():
                return False
    return True


def _timed(run: Callable[[], Evaluation], repeats: int) -> tuple[list[float], Evaluation]:
    walls, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = run()
        walls.append(time.perf_counter() - t0)
    assert res is not None
    return walls, res


def bench_dask(args: argparse.Namespace) -> dict[str, Any]:
    """The Dask part: episodes per second of --jobs 1, --jobs 2 and a 2-worker LocalCluster."""
    try:
        import distributed
    except ImportError:
        print('dask: skipped (pip install -e ".[dask]")')
        return {}
    from prioctl.distributed import DaskExecutor

    n, cap, reps = args.episodes, args.cap, args.repeats
    with tempfile.TemporaryDirectory() as tmp:
        demos = record(Path(tmp) / "demos.h5", seconds=args.seconds, seed=0, progress=False)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            law = fit_law(demos, single=True, lam=1e-6, progress=False).save(Path(tmp) / "l.h5")

        def play(ex: Any = None, jobs: int = 1) -> Evaluation:
            return evaluate(
                law, episodes=n, cap=cap, seed=args.seed, jobs=jobs, executor=ex, progress=False
            )

        print(
            f"{n} episodes at cap {cap} (seed {args.seed}), medians of {reps} repeats, "
            f"{os.cpu_count()} cores; start-up excluded:",
            flush=True,
        )
        # --jobs 1, warmed (the law loaded, the kernels compiled in this process)
        play(SerialExecutor())
        w1, r1 = _timed(lambda: play(SerialExecutor()), reps)
        # --jobs 2 as the CLI runs it (a pool spawned per call): the start-up line
        t0 = time.perf_counter()
        play(jobs=2)
        cold2 = time.perf_counter() - t0
        with ProcessExecutor(2) as pool:
            play(pool)
            w2, r2 = _timed(lambda: play(pool), reps)
        t0 = time.perf_counter()
        with (
            distributed.LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
            ) as cluster,
            distributed.Client(cluster, set_as_default=False) as client,
        ):
            ex = DaskExecutor(client)
            play(ex)
            cold_dask = time.perf_counter() - t0
            wd, rd = _timed(lambda: play(ex), reps)
    rate = {k: n / statistics.median(w) for k, w in (("jobs1", w1), ("jobs2", w2), ("dask", wd))}
    for key, label, walls in (
        ("jobs1", "--jobs 1 (serial)", w1),
        ("jobs2", "--jobs 2 (process pool)", w2),
        ("dask", "Dask LocalCluster 2 x 1 thread", wd),
    ):
        print(
            f"  {label:32s} {rate[key]:6.2f} episodes/s  "
            f"(wall {statistics.median(walls):.2f} s; {', '.join(f'{w:.2f}' for w in walls)})"
        )
    vs2, vs1 = rate["dask"] / rate["jobs2"], rate["dask"] / rate["jobs1"]
    print(f"  Dask / --jobs 2: {vs2:.2f}x (goal >= {GOAL_VS_JOBS2}x)")
    print(f"  Dask / --jobs 1: {vs1:.2f}x (goal >= {GOAL_VS_JOBS1}x)")
    print(
        f"with start-up: the first --jobs 2 evaluation {cold2:.2f} s (spawns its pool); "
        f"the cluster's start, client and first evaluation {cold_dask:.2f} s"
    )
    same = _same(r1, r2) and _same(r1, rd)
    print(f"identical results (jobs 1, jobs 2, Dask): {'yes' if same else 'NO'}; hits {r1.hits}")
    return {
        "episodes_per_s": rate,
        "dask_vs_jobs2": vs2,
        "dask_vs_jobs1": vs1,
        "startup_s": {"jobs2_first_eval": cold2, "dask_cluster_and_first_eval": cold_dask},
        "identical": same,
    }


def bench_nystroem(args: argparse.Namespace) -> dict[str, Any]:
    """The Nyström part: ``benchmarks/_scale_nystroem.py``."""
    sys.path.insert(0, str(Path(__file__).parent))
    from _scale_nystroem import bench_nystroem as run

    ours = {k.removeprefix("ny_"): v for k, v in vars(args).items() if k.startswith("ny_")}
    result: dict[str, Any] = run(argparse.Namespace(seed=args.seed, **ours))
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", choices=["dask", "nystroem", "all"], default="all")
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--cap", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0, help="recording per primitive [s]")
    ap.add_argument("--seed", type=int, default=0, help="seed of the episodes")
    ny = ap.add_argument_group("nystroem")

    def nystroem(flag: str, name: str, **kw: Any) -> None:
        """An option of the Nyström part, ``args.ny_<name>``: ``_scale_nystroem`` reads it as
        ``name`` (``bench_nystroem`` passes every ``ny_`` option on, and ``--seed``)."""
        metavar = flag.lstrip("-").replace("-", "_").upper()  # argparse's own, from the flag
        ny.add_argument(flag, dest=f"ny_{name}", metavar=metavar, **kw)

    nystroem("--n", "n", type=int, default=20000, help="samples per level, exact vs Nystroem")
    nystroem("--components", "components", type=int, default=2000, help="Nystroem landmarks M")
    nystroem("--lam", "lam", type=float, default=10.0, help="lambda of both kernel laws")
    nystroem("--folds", "folds", type=int, default=2, help="held-out folds of both fits")
    nystroem("--ny-episodes", "episodes", type=int, default=20, help="closed-loop episodes")
    nystroem("--ny-cap", "cap", type=int, default=30, help="hits per episode at most")
    nystroem("--level", "level", default="harsh", help="level of the closed-loop episodes")
    nystroem("--jobs", "jobs", type=int, default=2, help="worker processes of the evaluations")
    nystroem("--calls", "calls", type=int, default=20000, help="control() calls timed")
    nystroem(
        "--loop-episodes", "loop_episodes", type=int, default=3, help="episodes of the loop speed"
    )
    nystroem("--big", "big", type=int, default=100000, help="samples per level of the big fit")
    args = ap.parse_args()
    if args.part in ("dask", "all"):
        bench_dask(args)
    if args.part in ("nystroem", "all"):
        bench_nystroem(args)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
