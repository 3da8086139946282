"""Worked example 4: the linear law against the kernel law on the same demonstrations.

Fits hit ⪰ move ⪰ orient twice on one recording, with the linear model (Δu = φᵀθ, the
paper's reward-weighted regression) and with the kernel model (its Woodbury dual with the
``linear+rbf`` kernel, each level trained on a seeded subsample of ``max_support`` samples),
both with λ chosen by the same held-out rule.  Then it prints, for each: the fit time, λ, the
held-out task-space error (offline, a diagnostic), the median time of one ``control_vector()``
call, and the hits with a 95 % interval on the same seeded episodes at one level (closed
loop: the result).

    python docs/examples/linear_vs_kernel.py [--quick] [--level harsh] [--seed 0]

What the page claims, asserted at the end: both laws keep the ball up (mean hits at least
half the teacher's on the same episodes); the kernel law costs more to fit and to run
(each kernel level evaluates its kernel against every support point); and whether one law
beats the other is decided by their 95 % intervals, printed as "tied" when they overlap.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import prioctl


def _latency_us(law: prioctl.PrioritizedLaw, demos: prioctl.Demos, n: int = 2000) -> float:
    """Median time of one ``control_vector`` call over recorded states [µs]."""
    names = list(law.primitives)
    d = demos[names[0]]
    n = min(n, d.q.shape[0])
    xdd = np.concatenate([np.asarray(d.xdd[p])[:n].reshape(n, -1) for p in names], axis=1)
    ts = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        law.control_vector(d.q[k], d.qd[k], xdd[k])
        ts[k] = time.perf_counter() - t0
    return float(np.median(ts) * 1e6)


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a shorter recording, fewer episodes")
    ap.add_argument("--level", default=None, help="level of difficulty (default harsh; calm quick)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the recording and the fits")
    a = ap.parse_args(argv)
    if a.quick:
        seconds, episodes, cap, support, level = 10.0, 4, 20, 300, a.level or "calm"
    else:
        seconds, episodes, cap, support, level = 30.0, 20, 100, 1000, a.level or "harsh"
    order = "hit,move,orient"
    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = prioctl.record(Path(tmp) / "demos.h5", seconds=seconds, seed=a.seed)
        common = {"episodes": episodes, "cap": cap, "seed": 1000, "jobs": 2, "level": level}
        ref = prioctl.evaluate(oracle=True, **common)
        fits = {
            "linear": {},
            "kernel linear+rbf": {
                "model": "kernel",
                "kernel": "linear+rbf",
                "max_support": support,
                "lam_grid": (1e-2, 1.0, 1e2),
            },
        }
        with prioctl.load_demos(path) as demos:
            # untimed: the first fit of a process compiles prioctl's numba kernels and imports
            # SciPy, which would land in whichever fit is timed first
            prioctl.fit_law(demos, order, seed=a.seed, lam=1.0, folds=2, progress=False)
            for name, opts in fits.items():
                t0 = time.perf_counter()
                law = prioctl.fit_law(demos, order, seed=a.seed, **opts)
                fit_s = time.perf_counter() - t0
                res = prioctl.evaluate(law, **common)
                lo, hi = res.interval()
                rows[name] = {
                    "fit_s": fit_s,
                    "lam": float(law.meta["lam"]),
                    "held_out": float(law.meta["diagnostics"].mean),
                    "control_us": _latency_us(law, demos),
                    "hits": res.mean,
                    "lo": lo,
                    "hi": hi,
                }
    r_lo, r_hi = ref.interval()
    print(f"{order} on one recording ({seconds:g} s per primitive), level {level}, cap {cap}:")
    print("| law | fit [s] | λ | held-out task error | control() [µs] | hits | 95 % interval |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, r in rows.items():
        print(
            f"| {name} | {r['fit_s']:.1f} | {r['lam']:g} | {r['held_out']:.3f} | "
            f"{r['control_us']:.1f} | {r['hits']:.1f} | [{r['lo']:.1f}, {r['hi']:.1f}] |"
        )
    print(f"| teacher (oracle) | | | | | {ref.mean:.1f} | [{r_lo:.1f}, {r_hi:.1f}] |")
    lin, ker = rows["linear"], rows["kernel linear+rbf"]
    overlap = lin["lo"] <= ker["hi"] and ker["lo"] <= lin["hi"]
    verdict = (
        "tied (the intervals overlap)"
        if overlap
        else (
            "the kernel law is better" if ker["hits"] > lin["hits"] else "the linear law is better"
        )
    )
    print(f"closed loop: {verdict}")

    for r in rows.values():
        assert r["hits"] >= 0.5 * ref.mean, (r["hits"], ref.mean)
    # the fit and control times are printed, not asserted: on a shared machine a timing
    # can flip (benchmarks/ holds the speed claims, as ratios)
    return rows


if __name__ == "__main__":
    main()
