"""Kernel fit speed: ``WeightedKernelRidge.fit`` against its anchors (the kernel law's benchmark).

For each kernel (``rbf``, ``linear+rbf``) and each of 3 levels (15 000 samples, d = 16
features, 7 outputs, non-uniform weights, λ = 1, the median-heuristic bandwidth), times

- ours: the whole ``WeightedKernelRidge.fit`` (median heuristic, memory check, kernel
  matrix, factorization, solve);
- (a) the bare LAPACK Cholesky ``scipy.linalg.lapack.dpotrf`` of the same matrix
  K + λW⁻¹ (built beforehand, not timed), on one thread — the thread setting of every
  BLAS/LAPACK call in our fit — and, in a subprocess, on OpenBLAS's default threads (below
  n = 16 000, where that crashed);
- (b) ``sklearn.kernel_ridge.KernelRidge.fit`` with ``sample_weight`` on the same data
  (kernel ``rbf``; ``linear+rbf`` as ``precomputed`` with the time of sklearn's
  ``linear_kernel + rbf_kernel`` added), in a subprocess, on its default threads.

Goals: ours ≤ 1.3 × bare Cholesky and ≤ 0.7 × KernelRidge (medians over the levels).
Then one fit at each of n = 20 000 and 30 000 in a subprocess: it must finish (exit 0).
The machine's load average is printed with each figure: other work shares the cores.

    python benchmarks/bench_kernel_fit.py [--n 15000] [--levels 3] [--big 20000,30000]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np

D_FEATURES = 16
N_OUTPUTS = 7
LAM = 1.0
_GIB = 2.0**30


def level_data(level: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded stand-in for one level: features (n, 16) with a constant column, (n, 7), (n,)."""
    rng = np.random.default_rng([7, level, n])
    X = np.ones((n, D_FEATURES))
    X[:, :-1] = rng.standard_normal((n, D_FEATURES - 1))  # standardized φ, then the 1
    U = np.tanh(X[:, :N_OUTPUTS] @ rng.standard_normal((N_OUTPUTS, N_OUTPUTS)))
    U += 0.1 * rng.standard_normal((n, N_OUTPUTS))
    cost = np.sum(U**2, axis=1)
    w = np.exp(-cost / cost.mean())  # ŵ = exp(−α ûᵀû), α relative
    return X, U, w


def system_matrix(kernel: str, bandwidth: float, X: np.ndarray, w: np.ndarray) -> np.ndarray:
    """K + λW⁻¹ (n, n), full, Fortran-ordered (C-ordered transpose of a symmetric matrix)."""
    from prioctl.laws.kernels import Kernel

    n = X.shape[0]
    K = Kernel(kernel, bandwidth)(X)
    K.flat[:: n + 1] += LAM / w
    return K.T


def load() -> float:
    return os.getloadavg()[0]


# --- workers run in subprocesses ---------------------------------------------------------


def worker(args: argparse.Namespace) -> None:
    X, U, w = level_data(args.level, args.n)
    if args.worker == "bare_threads":
        from scipy.linalg import lapack

        A = system_matrix(args.kernel, args.bandwidth, X, w)
        t = time.perf_counter()
        _, info = lapack.dpotrf(A, lower=1, overwrite_a=1, clean=0)
        result = {"s": time.perf_counter() - t, "info": int(info)}
    elif args.worker == "sklearn":
        from sklearn.kernel_ridge import KernelRidge
        from sklearn.metrics.pairwise import linear_kernel, rbf_kernel

        gamma = 1.0 / (2.0 * args.bandwidth**2)
        t = time.perf_counter()
        if args.kernel == "rbf":
            KernelRidge(alpha=LAM, kernel="rbf", gamma=gamma).fit(X, U, sample_weight=w)
        else:
            K = linear_kernel(X) + rbf_kernel(X, gamma=gamma)
            KernelRidge(alpha=LAM, kernel="precomputed").fit(K, U, sample_weight=w)
        result = {"s": time.perf_counter() - t}
    else:  # "fit": ours at a large n
        from prioctl.laws.regression import WeightedKernelRidge

        t = time.perf_counter()
        est = WeightedKernelRidge(kernel=args.kernel, lam=LAM).fit(X, U, sample_weight=w)
        ok = bool(np.isfinite(est.dual_coef_).all())
        result = {"s": time.perf_counter() - t, "finite": ok, "jitter": est.jitter_}
    result["load"] = load()
    print(json.dumps(result), flush=True)


def run_worker(kind: str, kernel: str, level: int, n: int, bandwidth: float) -> dict[str, object]:
    cmd = [sys.executable, "-X", "faulthandler", __file__, "--worker", kind]
    cmd += ["--kernel", kernel, "--level", str(level), "--n", str(n)]
    cmd += ["--bandwidth", repr(bandwidth)]
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t
    if res.returncode != 0:
        return {"rc": res.returncode, "wall": wall, "err": res.stderr.strip()[-300:]}
    out: dict[str, object] = json.loads(res.stdout.strip().splitlines()[-1])
    out["rc"] = 0
    return out


# --- the benchmark -----------------------------------------------------------------------


def bench(args: argparse.Namespace) -> None:
    from scipy.linalg import lapack

    from prioctl.laws.cholesky import available_memory_bytes, blas_single_thread, estimate_bytes
    from prioctl.laws.kernels import median_bandwidth
    from prioctl.laws.regression import WeightedKernelRidge

    avail = available_memory_bytes()
    print(f"available RAM (MemAvailable): {avail / _GIB:.1f} GiB; cpus: {os.cpu_count()}")
    for n in (args.n, *args.big):
        est = estimate_bytes(n, D_FEATURES, N_OUTPUTS)
        print(f"  n={n}: kernel fit estimate {est / _GIB:.2f} GiB")
    kernels = args.kernels.split(",")
    ratios: dict[str, list[float]] = {}
    for kernel in kernels:
        rows = []
        for level in range(args.levels):
            X, U, w = level_data(level, args.n)
            bw = median_bandwidth(X, 0)  # what fit uses with bandwidth=None, random_state=0
            l0 = load()
            t = time.perf_counter()
            model = WeightedKernelRidge(kernel=kernel, lam=LAM).fit(X, U, sample_weight=w)
            ours = time.perf_counter() - t
            assert model.bandwidth_ == bw and np.isfinite(model.dual_coef_).all()
            del model
            A = system_matrix(kernel, bw, X, w)
            l1 = load()
            with blas_single_thread():
                t = time.perf_counter()
                _, info = lapack.dpotrf(A, lower=1, overwrite_a=1, clean=0)
                bare1 = time.perf_counter() - t
            assert info == 0
            del A
            bare2 = run_worker("bare_threads", kernel, level, args.n, bw)
            skl = run_worker("sklearn", kernel, level, args.n, bw) if not args.no_sklearn else {}
            row = {
                "level": level,
                "ours": ours,
                "bare1": bare1,
                "bare2": bare2.get("s") if bare2.get("rc") == 0 else None,
                "sklearn": skl.get("s") if skl.get("rc") == 0 else None,
                "load": statistics.mean([l0, l1]),
            }
            rows.append(row)
            fmt = lambda v: "crashed" if v is None else f"{v:6.1f}s"  # noqa: E731
            print(
                f"{kernel:10s} level {level}: ours {ours:6.1f}s | bare dpotrf 1 thread "
                f"{bare1:6.1f}s, {os.cpu_count()} threads {fmt(row['bare2'])} "
                f"(rc {bare2.get('rc')}) | KernelRidge {fmt(row['sklearn'])} "
                f"| load {row['load']:.1f}",
                flush=True,
            )
        for key in ("bare1", "bare2", "sklearn"):
            vals = [r["ours"] / r[key] for r in rows if r[key]]  # type: ignore[operator]
            if vals:
                ratios.setdefault(f"{kernel} ours/{key}", []).extend(vals)
        med = {
            k: statistics.median(vals) if (vals := [r[k] for r in rows if r[k]]) else None
            for k in rows[0]
            if k != "level"
        }
        print(
            f"{kernel:10s} medians: "
            + ", ".join(f"{k} {v:.1f}" if v is not None else f"{k} crashed" for k, v in med.items())
        )
    print("ratios (median over levels; goals: ours/bare ≤ 1.3, ours/sklearn ≤ 0.7):")
    for key, vals in ratios.items():
        print(f"  {key:28s} {statistics.median(vals):.2f}  (levels: "
              + ", ".join(f"{v:.2f}" for v in vals) + ")")  # fmt: skip
    for n in args.big:
        res = run_worker("fit", "rbf", 0, n, 0.0)
        print(
            f"fit at n={n} (rbf, one level, subprocess): rc {res['rc']}, "
            + (
                f"{res['s']:.1f} s, finite {res['finite']}, load {res['load']:.1f}"
                if res["rc"] == 0
                else f"{res['wall']:.1f} s: {res['err']}"
            ),
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=15000, help="samples per level")
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--kernels", default="rbf,linear+rbf")
    ap.add_argument("--big", default="20000,30000", help="n of the large fits ('' for none)")
    ap.add_argument("--no-sklearn", action="store_true")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--kernel", default="rbf", help=argparse.SUPPRESS)
    ap.add_argument("--level", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--bandwidth", type=float, default=1.0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    args.big = [int(v) for v in args.big.split(",") if v]
    if args.worker:
        worker(args)
    else:
        bench(args)


if __name__ == "__main__":
    main()
