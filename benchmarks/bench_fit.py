"""Fit speed of ``--lam auto``: the λ search against a bare weighted
ridge over the same grid and the same folds.

On the default recording (``prioctl record``'s, made here unless ``--demos`` is given) and
one order (default: the preset's), times, interleaved repeat by repeat so that drifts in
machine load hit all alike:

- fit: ``_fit_problem`` on the prepared data, i.e. what ``fit --lam auto`` does after
  reading the file: the k-fold λ search over the default grid (11 points, 5 folds, α = 1
  relative), the final fit on all samples, the held-out task- and joint-space diagnostics
  of every grid point, and the law's metadata;
- fit_law: the whole ``prioctl.fit_law(demos, order)`` (file validation, reading, the
  kinematics of every sample for the task-space errors, then the above);
- anchor: Algorithm 1's λ search written out here with bare NumPy: per fold the rows,
  the union scaler and the scaled features once; per λ and fold every level lowest first,
  its offsets û from the levels below (a product with their θ), ŵ = exp(−α ûᵀû / mean),
  ΦᵀŴΦ + λI and ΦᵀŴÛ, ``numpy.linalg.solve``, and the composed law's held-out joint-space
  error, the score of the default rule; it picks λ from that score;
- scratch (unless ``--no-reference``): the same fit with every level of every grid point
  formed from scratch (``shared=False``, as every fold was fitted before 2026-12-22).

Prints the medians (and the load average), fit / anchor (of the medians and the median of
the per-repeat ratios), scratch / fit, and whether the anchor's λ and error grid agree with
the fit's.  Goals: fit ≤ 3 × anchor; fit_law ≤ 4 s for one order on a quiet machine.

    python benchmarks/bench_fit.py [--demos demos.h5] [--order hit,move,orient]
        [--repeats 5] [--no-reference]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from prioctl.io.demos import load_demos
from prioctl.laws import fit as fitmod
from prioctl.laws.settings import FitSettings

GOAL_RATIO = 3.0
GOAL_SECONDS = 4.0


def anchor(
    problem: fitmod._Problem, lams: tuple[float, ...], alpha: float, k: int
) -> tuple[np.ndarray, float]:
    """The joint-space held-out error per λ (mean over primitives) and the λ it picks, by
    Algorithm 1 with bare NumPy (linear levels, identity metric, α relative, the shared
    scaler from the union of each fold's training rows)."""
    order = problem.order
    low_first = order[::-1]
    cols = {n: problem.index((n,)) for n in order}
    # per fold, λ-independent: the rows, the union scaler of each level's columns, and every
    # level's scaled features on every primitive's training and held-out rows
    folds = []
    for f in range(k):
        tr = {n: d.variant % k != f for n, d in problem.data.items()}
        scaled_tr, scaled_te = {}, {}
        for j in order:
            union = np.concatenate([problem.data[n].V[tr[n]][:, cols[j]] for n in sorted(order)])
            mean, scale = union.mean(axis=0), union.std(axis=0)
            flat = scale < 1e-12 * np.maximum(1.0, np.abs(mean))
            mean[flat], scale[flat] = 0.0, 1.0
            for i in order:
                V = problem.data[i].V
                scaled_tr[i, j] = (V[tr[i]][:, cols[j]] - mean) / scale
                scaled_te[i, j] = (V[~tr[i]][:, cols[j]] - mean) / scale
        targets = {
            i: (problem.data[i].target[tr[i]], problem.data[i].target[~tr[i]]) for i in order
        }
        folds.append((scaled_tr, scaled_te, targets))
    errors = np.empty(len(lams))
    for il, lam in enumerate(lams):
        sq = dict.fromkeys(order, 0.0)
        ref = dict.fromkeys(order, 0.0)
        for scaled_tr, scaled_te, targets in folds:
            theta: dict[str, np.ndarray] = {}
            for i in low_first:  # Algorithm 1: lowest priority first
                uhat = targets[i][0].copy()
                for j in theta:  # the levels below i
                    uhat -= scaled_tr[i, j] @ theta[j]
                cost = np.einsum("ti,ti->t", uhat, uhat)
                w = np.exp(-(alpha / cost.mean()) * cost)
                z = scaled_tr[i, i]
                zw = z * w[:, None]
                G = zw.T @ z
                G.flat[:: G.shape[0] + 1] += lam
                theta[i] = np.linalg.solve(G, zw.T @ uhat)
            for i in order:  # held out: the composed law on primitive i's held-out rows
                du = sum(scaled_te[i, j] @ theta[j] for j in order)
                sq[i] += float(np.sum((du - targets[i][1]) ** 2))
                ref[i] += float(np.sum(targets[i][1] ** 2))
        errors[il] = np.mean([np.sqrt(sq[i] / ref[i]) for i in order])
    return errors, lams[int(np.argmin(errors))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demos", type=Path, default=None, help="default: record one (~10 s)")
    ap.add_argument("--order", default=None, help="default: the preset's order")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-reference", action="store_true", help="skip the from-scratch fit")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        demos = a.demos
        if demos is None:
            from prioctl.recorder import record

            demos = record(Path(tmp) / "demos.h5", seed=0, progress=False)
        run(demos, a.order, a.repeats, reference=not a.no_reference)


def run(demos: Path, order: str | None, repeats: int, *, reference: bool) -> None:
    cfg = FitSettings()  # lam="auto" on the default grid, alpha 1 relative, 5 folds
    lams, alpha, k = cfg.lam_candidates, float(cfg.alpha_candidates[0]), cfg.folds
    times: dict[str, list[float]] = {"fit": [], "fit_law": [], "anchor": []}
    if reference:
        times["scratch"] = []
    with load_demos(demos) as d, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = fitmod._prepare(d, order, cfg, validate=True)
        sha = fitmod._file_sha256(d.path)
        law = fitmod._fit_problem(d, problem, cfg, progress=False, demos_sha256=sha)  # warm-up
        for _ in range(repeats):
            t = time.perf_counter()
            fitmod._fit_problem(d, problem, cfg, progress=False, demos_sha256=sha)
            times["fit"].append(time.perf_counter() - t)
            t = time.perf_counter()
            errors, lam_anchor = anchor(problem, lams, alpha, k)
            times["anchor"].append(time.perf_counter() - t)
            if reference:
                t = time.perf_counter()
                fitmod._fit_problem(d, problem, cfg, progress=False, demos_sha256=sha, shared=False)
                times["scratch"].append(time.perf_counter() - t)
            t = time.perf_counter()
            fitmod.fit_law(demos, order, cfg, progress=False)
            times["fit_law"].append(time.perf_counter() - t)
    med = {key: statistics.median(v) for key, v in times.items()}
    n = {name: dd.n for name, dd in problem.data.items()}
    print(
        f"{demos.name}: order {','.join(problem.order)}, samples {n}; lam grid {len(lams)} "
        f"points, {k} folds, alpha {alpha:g} relative; {repeats} repeats (medians), "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    print(f"anchor (bare NumPy weighted ridge, same grid and folds)  {med['anchor']:6.3f} s")
    print(f"fit (--lam auto on the prepared data)                     {med['fit']:6.3f} s")
    if reference:
        print(f"from scratch (shared=False, every fold on its own)        {med['scratch']:6.3f} s")
    print(f"fit_law (file, kinematics, then the fit)                  {med['fit_law']:6.3f} s")
    ratio = med["fit"] / med["anchor"]
    paired = statistics.median(f / an for f, an in zip(times["fit"], times["anchor"], strict=True))
    print(f"fit / anchor {ratio:.2f} (per repeat {paired:.2f})")
    if reference:
        print(f"from scratch / fit {med['scratch'] / med['fit']:.1f}")
    ours = np.asarray(law.meta["selection"]["joint_error"])[0]
    rel = float(np.max(np.abs(ours - errors) / np.abs(errors)))
    print(
        f"anchor picks lam {lam_anchor:g}, the fit picks {law.meta['lam']:g}; "
        f"their joint-error grids differ by at most {rel:.1e} (relative)"
    )
    print(
        f"goal: fit <= {GOAL_RATIO:g} x anchor: {'met' if ratio <= GOAL_RATIO else 'missed'} "
        f"({ratio:.2f}); fit_law <= {GOAL_SECONDS:g} s: "
        f"{'met' if med['fit_law'] <= GOAL_SECONDS else 'missed'} ({med['fit_law']:.2f} s)"
    )


if __name__ == "__main__":
    main()
