"""The Nyström part of ``bench_scale.py``: Nyström kernel levels against the
exact kernel law at n samples per level, a fit at 10⁵ samples per level, control()
latency and the bouncing loop with a Nyström law.

1. Record ``--n`` samples per primitive (500 Hz: n / 500 s each), fit the exact
   ``linear+rbf`` kernel law and the Nyström law with ``--components`` M on the same data,
   λ and α (``--lam``, α = 1 relative; ``--folds`` of held-out variants for the
   diagnostics, the same for both; the fit time includes them).  Printed: both fit times
   and their ratio (goal ≤ 0.1), both held-out task-space errors (each law's own k-fold
   diagnostics: the composed law's RMS(J u + J̇q̇ − ẍ) / RMS(ẍ), mean over data and tasks;
   goal: Nyström within 5 % of exact), and closed-loop hits of both over the same seeded
   episodes (``--episodes`` at ``--level``, cap ``--cap``; goal: Nyström's mean inside the
   exact law's 95 % interval).
2. ``--big`` samples per primitive (default 10⁵), M = ``--components``, in a subprocess:
   the fit must finish and its peak RSS (the child's ``VmHWM``: recording loaded,
   kinematics, every fold) stay under 4 GiB.
3. ``control()`` of the Nyström law (3 levels × M landmarks) and of the exact law (3 × n
   support points): median and p99 over ``--calls`` calls (goal for M = 2000: ≤ 40 µs
   median, ≤ 200 µs p99).
4. The bouncing loop with the Nyström law on one core: simulated seconds per wall second
   (goal ≥ 15×), beside raw MuJoCo stepping of the same scene for the same simulated time
   and the loop with a linear law (the single model, the cheapest controller) in the same
   run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

_GIB = 2.0**30

_BIG_FIT = r"""
import json, resource, sys, time, warnings
warnings.simplefilter("ignore")


def hwm_kib():
    # this process's own peak RSS: VmHWM of its memory map (ru_maxrss would also count the
    # parent's peak, which Linux carries over at exec: 3.5 GiB of an exact fit, measured)
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


from prioctl.laws.fit import fit_law
demos, m, lam, folds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
t0 = time.perf_counter()
law = fit_law(demos, model="kernel", kernel="linear+rbf", lam=lam, approx="nystroem",
              components=m, folds=folds, progress=False)
wall = time.perf_counter() - t0
print(json.dumps({
    "wall": wall,
    "n": [lv.info["n_samples"] for lv in law.levels],
    "components": [lv.info["components"] for lv in law.levels],
    "rank": [lv.info["nystroem_rank"] for lv in law.levels],
    "task_error": law.meta["diagnostics"].mean if law.meta["diagnostics"] else None,
    "maxrss_kib": hwm_kib(),
}))
"""


def _fit(demos: Path, args: Any, **kw: Any) -> tuple[Any, float]:
    from prioctl.laws.fit import fit_law

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        law = fit_law(
            demos,
            model="kernel",
            kernel="linear+rbf",
            lam=args.lam,
            folds=args.folds,
            progress=False,
            **kw,
        )
    return law, time.perf_counter() - t0


def _timed_calls(fn: Any, calls: int) -> np.ndarray:
    """Per-call times [µs] (``bench_control_latency``'s timer)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_control_latency import _time

    out: np.ndarray = _time(fn, calls)
    return out


def _latency(law: Any, calls: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    q, qd = 0.2 * rng.normal(size=law.nv) + law.q0, rng.normal(size=law.nv)
    xdd = rng.normal(size=sum(law.primitives.values()))
    fn = law.control_vector
    return _timed_calls(lambda: fn(q, qd, xdd), calls)


def _loop_speed(law_path: Path, episodes: int, cap: int) -> tuple[float, float, list[int]]:
    """Simulated seconds per wall second of the law's episodes on this core, and of raw
    MuJoCo stepping of the same scene for the same simulated time (``bench_eval.py``'s
    loop and anchor)."""
    from bench_eval import _play, _raw

    from prioctl.evaluation import preset_for
    from prioctl.io.laws import load_law
    from prioctl.sim.bouncing import BouncingEpisode, LawController

    ep = BouncingEpisode(preset_for(law_path, None))
    ctrl = LawController(load_law(law_path), ep.stack)
    sim_t, wall, _, hits = _play(ep, ctrl, episodes, cap, fast=None)
    raw, _ = _raw(ep, sim_t)
    return sim_t / wall, sim_t / raw, hits


def bench_nystroem(args: Any) -> dict[str, Any]:
    """Run the Nyström benchmark; print as it goes; return the figures."""
    from prioctl.evaluation import evaluate
    from prioctl.recorder import record

    out: dict[str, Any] = {}
    m = args.components
    with tempfile.TemporaryDirectory() as tmp:
        demos = Path(tmp) / "demos.h5"
        t0 = time.perf_counter()
        record(demos, seconds=args.n / 500.0, seed=args.seed, progress=False)
        print(f"recorded {args.n} samples per primitive in {time.perf_counter() - t0:.0f} s")
        exact, t_exact = _fit(demos, args)
        ny, t_ny = _fit(demos, args, approx="nystroem", components=m, seed=args.seed)
        e_exact = exact.meta["diagnostics"].mean
        e_ny = ny.meta["diagnostics"].mean
        ranks = [lv.info["nystroem_rank"] for lv in ny.levels]
        print(
            f"fit at n = {args.n} per level (lam {args.lam:g}, {args.folds} folds): exact "
            f"{t_exact:.1f} s, Nystroem M = {m} {t_ny:.1f} s; ratio {t_ny / t_exact:.3f} "
            f"(goal <= 0.1); ranks of K_LL {ranks}"
        )
        rel = e_ny / e_exact - 1.0
        print(
            f"held-out task-space error: exact {e_exact:.4f}, Nystroem {e_ny:.4f} "
            f"({100 * rel:+.1f} %, goal within 5 %)"
        )
        p_exact = exact.save(Path(tmp) / "exact.h5")
        p_ny = ny.save(Path(tmp) / "nystroem.h5")
        evs = {}
        for name, path in (("exact", p_exact), ("nystroem", p_ny)):
            t0 = time.perf_counter()
            evs[name] = evaluate(
                path,
                episodes=args.episodes,
                cap=args.cap,
                level=args.level,
                seed=args.seed,
                jobs=args.jobs,
                progress=False,
            )
            evs[name + "_wall"] = time.perf_counter() - t0  # type: ignore[assignment]
        lo, hi = evs["exact"].interval()
        inside = lo <= evs["nystroem"].mean <= hi
        nlo, nhi = evs["nystroem"].interval()
        print(
            f"closed loop ({args.episodes} episodes, level {args.level}, cap {args.cap}): "
            f"exact {evs['exact'].mean:.2f} [{lo:.2f}, {hi:.2f}] hits "
            f"({evs['exact_wall']:.0f} s), Nystroem {evs['nystroem'].mean:.2f} "
            f"[{nlo:.2f}, {nhi:.2f}] ({evs['nystroem_wall']:.0f} s); inside the exact "
            f"interval: {inside} (goal: yes)"
        )
        from prioctl.laws.cholesky import blas_single_thread

        with blas_single_thread():  # a control loop's BLAS: one thread
            lat_ny = _latency(ny, args.calls)
            lat_ex = _latency(exact, max(2000, args.calls // 10))
            # anchor: the arithmetic floor of the fused RBF path in bare NumPy, one product
            # of the same shape, one exp and one product with the duals, in the plan's dtype
            # (float64: Nyström levels run in float64 unless a kernel_dtype is given)
            [rbf] = ny._plans  # every Nyström level in one fused plan
            x = np.zeros(rbf.aug.shape[0], dtype=rbf.aug.dtype)
            aug, dual_t = rbf.aug, rbf.duals_t

            def floor() -> None:
                e = x @ aug
                np.exp(e, out=e)
                dual_t @ e

            lat_floor = _timed_calls(floor, args.calls)
        print(
            f"  anchor (bare NumPy: x @ aug, exp, duals @ e over the {aug.shape[1]} landmarks): "
            f"median {np.median(lat_floor):.1f} us; control() / anchor "
            f"{np.median(lat_ny) / np.median(lat_floor):.2f}"
        )
        print(
            f"control(): Nystroem 3 x {m} landmarks median {np.median(lat_ny):.1f} us, p99 "
            f"{np.percentile(lat_ny, 99):.1f} us (goal <= 40 / <= 200 us); exact 3 x "
            f"{args.n} support median {np.median(lat_ex):.1f} us, p99 "
            f"{np.percentile(lat_ex, 99):.1f} us"
        )
        # one core for the loop (the other may run the subprocess below afterwards)
        cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
        if cpus:
            os.sched_setaffinity(0, {min(cpus)})
        from prioctl.laws.fit import fit_law

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            p_lin = fit_law(demos, single=True, lam=1e-6, folds=args.folds, progress=False).save(
                Path(tmp) / "linear.h5"
            )
        try:
            with blas_single_thread():
                speed, raw, hits = _loop_speed(p_ny, args.loop_episodes, args.cap)
                lin_speed, lin_raw, _ = _loop_speed(p_lin, args.loop_episodes, args.cap)
        finally:
            if cpus:
                os.sched_setaffinity(0, cpus)
        print(
            f"bouncing loop with the Nystroem law, one core: {speed:.1f}x real time (goal >= "
            f"15x); raw MuJoCo {raw:.1f}x, ratio {speed / raw:.3f}; hits {hits}; anchor: the "
            f"linear single model's loop {lin_speed:.1f}x (raw {lin_raw:.1f}x), Nystroem / "
            f"linear {speed / lin_speed:.2f}"
        )
        out.update(
            n=args.n,
            components=m,
            fit_exact_s=t_exact,
            fit_nystroem_s=t_ny,
            fit_ratio=t_ny / t_exact,
            task_error_exact=e_exact,
            task_error_nystroem=e_ny,
            hits_exact=evs["exact"].to_dict(),
            hits_nystroem=evs["nystroem"].to_dict(),
            nystroem_inside_exact_interval=inside,
            control_nystroem_us=[float(np.median(lat_ny)), float(np.percentile(lat_ny, 99))],
            control_exact_us=[float(np.median(lat_ex)), float(np.percentile(lat_ex, 99))],
            loop_real_time=speed,
            loop_raw_mujoco=raw,
            loop_linear_law=lin_speed,
        )
        del exact, ny, evs
        if args.big:
            big = Path(tmp) / "big.h5"
            t0 = time.perf_counter()
            record(big, seconds=args.big / 500.0, seed=args.seed, progress=False)
            t_rec = time.perf_counter() - t0
            proc = subprocess.run(
                [sys.executable, "-c", _BIG_FIT, str(big), str(m), str(args.lam), str(args.folds)],
                capture_output=True,
                text=True,
                check=False,
            )
            if proc.returncode != 0:
                print(f"fit at n = {args.big} per level FAILED (exit {proc.returncode}):")
                print(proc.stderr[-2000:])
                out["big"] = {"exit": proc.returncode}
            else:
                r = json.loads(proc.stdout.strip().splitlines()[-1])
                rss = r["maxrss_kib"] * 1024 / _GIB
                print(
                    f"fit at n = {r['n']} per level, M = {m} (recorded in {t_rec:.0f} s): "
                    f"finished in {r['wall']:.0f} s, peak RSS {rss:.2f} GiB (goal < 4 GiB); "
                    f"held-out task-space error {r['task_error']:.4f}; ranks {r['rank']}"
                )
                out["big"] = r | {"peak_rss_gib": rss}
    return out
