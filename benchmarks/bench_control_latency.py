"""Latency of ``PrioritizedLaw.control`` for one state.

Measures median and p99 over many calls of a 3-level linear law and of a 3-level kernel
law with 15 000 support points per level (``linear+rbf``; the latency depends on the
shapes only, so the kernel law is built with random coefficients of the right shapes).
Anchor, measured in the same run: one bare NumPy matrix-vector product of the same size
as the law's work (v @ Θ for the linear law; support @ z for one kernel level).
Goals: linear ≤ 10 µs median; kernel ≤ 250 µs median (a 500 Hz loop has 2000 µs).

    python benchmarks/bench_control_latency.py [--calls 20000]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from prioctl.laws.law import Level, PrioritizedLaw

DIMS = {"hit": 1, "move": 2, "orient": 2}
NV = 7


def _law(
    kind: str, n_support: int, rng: np.random.Generator, kernel_dtype: object = np.float32
) -> PrioritizedLaw:
    levels = []
    for name, m in DIMS.items():
        d = m + 2 * NV + 1
        mean, scale = rng.normal(size=d), rng.uniform(0.5, 2.0, size=d)
        if kind == "linear":
            levels.append(Level(name, (name,), (m,), mean, scale, theta=rng.normal(size=(d, NV))))
        else:
            levels.append(
                Level(
                    name,
                    (name,),
                    (m,),
                    mean,
                    scale,
                    support=rng.normal(size=(n_support, d)),
                    dual_coef=rng.normal(size=(n_support, NV)) * 1e-3,
                    kernel="linear+rbf",
                    bandwidth=2.0,
                )
            )
    return PrioritizedLaw(
        order=tuple(DIMS),
        primitives=DIMS,
        levels=levels,
        q0=np.zeros(NV),
        kp=np.full(NV, 25.0),
        kd=np.full(NV, 10.0),
        robot_sha256="0" * 64,
        kernel_dtype=kernel_dtype,
    )


def _time(fn, calls: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    for _ in range(min(calls, 200)):
        fn()
    out = np.empty(calls)
    clock = time.perf_counter_ns
    for i in range(calls):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out / 1e3  # [µs]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--support", type=int, default=15000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    q, qd = rng.normal(size=NV), rng.normal(size=NV)
    xdd = {n: rng.normal(size=m) for n, m in DIMS.items()}
    lin = _law("linear", 0, rng)
    ker = _law("kernel", args.support, rng)
    ker64 = _law("kernel", args.support, np.random.default_rng(1), kernel_dtype=np.float64)
    v = rng.normal(size=lin._theta.shape[0])
    theta = lin._theta
    sup = ker.levels[0].support
    z = rng.normal(size=sup.shape[1])
    rows = [
        ("linear law control()", _time(lambda: lin.control(q, qd, xdd), args.calls), 10.0),
        ("  anchor: v @ Theta", _time(lambda: v @ theta, args.calls), None),
        (
            f"kernel law control(), 3 x {args.support} support",
            _time(lambda: ker.control(q, qd, xdd), max(2000, args.calls // 10)),
            250.0,
        ),
        (
            "  same law, RBF part in float64 (option)",
            _time(lambda: ker64.control(q, qd, xdd), max(2000, args.calls // 10)),
            None,
        ),
        (
            "  anchor: support @ z (one level)",
            _time(lambda: sup @ z, max(2000, args.calls // 10)),
            None,
        ),
    ]
    print(f"{'':44s} {'median':>9s} {'p99':>9s}   goal")
    med = {}
    for name, t, goal in rows:
        med[name] = float(np.median(t))
        g = f"<= {goal:g} us median" if goal else ""
        print(f"{name:44s} {np.median(t):7.2f}us {np.percentile(t, 99):7.2f}us   {g}")
    names = [r[0] for r in rows]
    print(
        f"ratio linear / anchor: {med[names[0]] / med[names[1]]:.1f};  "
        f"kernel / (3 x anchor): {med[names[2]] / (3 * med[names[4]]):.2f};  "
        f"float64 / float32 kernel: {med[names[3]] / med[names[2]]:.2f}"
    )


if __name__ == "__main__":
    main()
