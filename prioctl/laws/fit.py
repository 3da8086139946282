"""Fitting prioritized control laws: the paper's Algorithm 1, its kernelized form, and the
single-model baseline of Table I.

Algorithm 1 (Sect. III-B), with the order written highest priority first as in Table I
(``hit,move,orient`` = hit ⪰ move ⪰ orient) and the levels learned lowest first: for level
i with primitive i's samples t,

    û_{i,t} = u_{i,t} − Σ_{j<i} φ_j(s_{i,t})ᵀ θ_j − u_{0,t}          (offset controls)
    ŵ_{i,t} = exp(−α û_{i,t}ᵀ N û_{i,t})                             (weights)
    θ_i     = (Φ_iᵀ Ŵ_i Φ_i + λ I)⁻¹ Φ_iᵀ Ŵ_i Û_i                     (Eq. RWR, prioritized)

with φ_j = [ẍ_j, q̇, q, 1] the features of level j evaluated on primitive i's states (ẍ_j
is primitive j's desired acceleration recorded on those samples).  The kernel form replaces
φᵀθ by k(s)ᵀ(K + λŴ⁻¹)⁻¹Û (Woodbury), or by the paper's cost form k(s)ᵀ(K + λ W_U)⁻¹Û with
W_U = diag(ûᵀNû) (CrKR, Eq. kernel).  The single model is one such regression on the union
of all primitives' data with φ = [ẍ_1, …, ẍ_N, q̇, q, 1], no hierarchy.

Features are scaled before λ acts on them (:data:`~prioctl.laws.settings.SCALINGS`): by
default one scaler for every level, from the union of all primitives' demonstrations, so a
column that barely moves in one primitive's data is not blown up (DESIGN.md §3).  α is
absolute, or relative to the data: α = α_rel / mean(ûᵀNû) per level.

Every fit also measures itself on held-out data: k-fold over the recorded variants, the
composed law's task-space error (:mod:`prioctl.laws.diagnostics`) for every primitive's
data and every task, and its joint-space error; the law keeps them (``meta["diagnostics"]``,
the file's ``/diagnostics``).  ``lam="auto"`` / ``alpha="auto"`` choose the grid point that
minimizes one of these held-out numbers (the rule, :data:`~prioctl.laws.settings.RULES`),
the same rule for every law compared.
"""

from __future__ import annotations

import hashlib
import os
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.environment import environment
from prioctl.errors import InvalidParameterError, PrioctlError, UnknownNameError
from prioctl.laws.diagnostics import TaskSpaceErrors, errors_from_sums, task_kinematics
from prioctl.laws.law import Level, PrioritizedLaw
from prioctl.laws.settings import RULE_TEXT, FitSettings

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.io.demos import Demos
    from prioctl.laws.regression import NystroemMemo

    FloatArray = NDArray[np.float64]

# kept for callers of prioctl 0.1 (the lists now live in prioctl.laws.settings)
import itertools

from prioctl.laws.settings import (
    DEFAULT_ALPHA_GRID,
    DEFAULT_LAM_GRID,
    METRICS,
    MODELS,
    REGULARIZERS,
)

__all__ = [
    "DEFAULT_ALPHA_GRID",
    "DEFAULT_LAM_GRID",
    "METRICS",
    "MODELS",
    "REGULARIZERS",
    "FitError",
    "FitSettings",
    "fit_law",
]


class FitError(PrioctlError):
    """Demonstrations that cannot be fitted as asked."""


@dataclass(frozen=True)
class PrimitiveData:
    """One primitive's samples, as the fit needs them (all in memory).

    ``V`` stacks v = [ẍ_1 … ẍ_P, q̇, q, 1] (the law's primitives in order, as
    :class:`~prioctl.laws.law.PrioritizedLaw` stacks its input), so a level's features are a
    column selection of it.  ``jac``/``drift`` are the law's tasks' J (T, M, nv) and J̇q̇
    (T, M) at every sample (for the task-space errors).
    """

    name: str
    V: FloatArray  # (T, M + 2 nv + 1)
    target: FloatArray  # (T, nv) u − u₀
    u0: FloatArray  # (T, nv)
    variant: NDArray[np.int64]  # (T,)
    metric_weight: FloatArray | None  # (T, nv, nv) N per sample, None for identity
    jac: FloatArray  # (T, M, nv)
    drift: FloatArray  # (T, M)

    def subset(self, mask: NDArray[np.bool_]) -> PrimitiveData:
        return PrimitiveData(
            name=self.name,
            V=self.V[mask],
            target=self.target[mask],
            u0=self.u0[mask],
            variant=self.variant[mask],
            metric_weight=None if self.metric_weight is None else self.metric_weight[mask],
            jac=self.jac[mask],
            drift=self.drift[mask],
        )

    @property
    def n(self) -> int:
        return int(self.V.shape[0])


@dataclass(frozen=True)
class _Problem:
    """What every fit of one set of demonstrations and one order shares."""

    order: tuple[str, ...]  # highest priority first
    dims: dict[str, int]  # the law's primitives (order) → task dimension
    data: dict[str, PrimitiveData]
    xdd_rms: FloatArray  # (P,) RMS of ẍ_j over primitive j's own samples
    nv: int

    @property
    def m(self) -> int:
        return int(sum(self.dims.values()))

    def index(self, inputs: Sequence[str]) -> NDArray[np.intp]:
        """Columns of V holding the features [ẍ_inputs…, q̇, q, 1] of a level."""
        offsets = np.cumsum((0, *self.dims.values()))
        names = list(self.dims)
        parts = [
            np.arange(offsets[names.index(n)], offsets[names.index(n)] + self.dims[n])
            for n in inputs
        ]
        parts.append(np.arange(self.m, self.m + 2 * self.nv + 1))
        return np.concatenate(parts)

    @property
    def slices(self) -> list[slice]:
        b = np.cumsum((0, *self.dims.values()))
        return [slice(int(x), int(y)) for x, y in itertools.pairwise(b)]


class LevelCache:
    """Fitted levels shared by the fits of one search (Algorithm 1 is bottom-up).

    A level depends only on its primitive, the ordered primitives below it, λ, α and the
    data it is fitted on (all samples, or the training part of one held-out fold), so
    orders that share a bottom share those levels.  The cache belongs to one set of
    demonstrations and one :class:`FitSettings`; ``fits`` counts the levels actually
    fitted, ``"final"`` (on all samples) and ``"cv"`` (the held-out folds) apart, and
    ``reused`` the lookups it answered.  ``shared`` keeps what the levels' fits share below
    the level: per fold the scalers, the scaled features and, for a level with no level
    below it, the weights and normal equations of Eq. (RWR), which no λ changes
    (:class:`_Shared`), so the orders of a search share their folds' rows too.
    """

    def __init__(self) -> None:
        self._levels: dict[tuple[Any, ...], Level] = {}
        self.fits: dict[str, int] = {"final": 0, "cv": 0}
        self.reused: dict[str, int] = {"final": 0, "cv": 0}
        self.shared = _Shared()

    def lookup(self, key: tuple[Any, ...], fold: int | None) -> Level | None:
        lev = self._levels.get(key)
        if lev is not None:
            self.reused["final" if fold is None else "cv"] += 1
        return lev

    def store(self, key: tuple[Any, ...], fold: int | None, lev: Level) -> None:
        self._levels[key] = lev
        self.fits["final" if fold is None else "cv"] += 1

    @property
    def level_fits(self) -> int:
        """Levels fitted, final and cross-validation together."""
        return self.fits["final"] + self.fits["cv"]


def _reorder(problem: _Problem, seq: tuple[str, ...]) -> _Problem:
    """The same data laid out for another order of the same primitives: the columns of
    V, the rows of J and J̇q̇ and ``xdd_rms`` permuted, so that every array equals what
    :func:`_problem` builds for ``seq`` (without recomputing the kinematics)."""
    if seq == problem.order:
        return problem
    if sorted(seq) != sorted(problem.order):
        raise ValueError(f"{seq} is not an order of {problem.order}")
    old = list(problem.dims)
    offsets = np.cumsum((0, *problem.dims.values()))
    rows = np.concatenate(
        [np.arange(offsets[old.index(n)], offsets[old.index(n) + 1]) for n in seq]
    )
    cols = np.concatenate([rows, np.arange(problem.m, problem.m + 2 * problem.nv + 1)])
    data = {
        n: PrimitiveData(
            name=d.name,
            V=np.ascontiguousarray(d.V[:, cols]),
            target=d.target,
            u0=d.u0,
            variant=d.variant,
            metric_weight=d.metric_weight,
            jac=np.ascontiguousarray(d.jac[:, rows]),
            drift=np.ascontiguousarray(d.drift[:, rows]),
        )
        for n, d in ((n, problem.data[n]) for n in seq)
    }
    return _Problem(
        order=seq,
        dims={n: problem.dims[n] for n in seq},
        data=data,
        xdd_rms=problem.xdd_rms[[old.index(n) for n in seq]],
        nv=problem.nv,
    )


def _metric_matrices(robot: Any, q: FloatArray, metric: str) -> FloatArray | None:
    if metric == "identity":
        return None
    out = np.empty((q.shape[0], q.shape[1], q.shape[1]))
    for t in range(q.shape[0]):
        m = robot.mass_matrix(q[t])
        out[t] = m if metric == "inertia" else np.linalg.inv(m)
    return out


def _cost(uhat: FloatArray, n_mat: FloatArray | None) -> FloatArray:
    """ûᵀ N û per sample."""
    out: FloatArray = (
        np.einsum("ti,ti->t", uhat, uhat)
        if n_mat is None
        else np.einsum("ti,tij,tj->t", uhat, n_mat, uhat)
    )
    return out


def _flat(mean: FloatArray, scale: FloatArray) -> NDArray[np.bool_]:
    """Columns that do not move (the bias, a joint no demonstration moves)."""
    flat: NDArray[np.bool_] = scale < 1e-12 * np.maximum(1.0, np.abs(mean))
    return flat


def _standardizer(rows: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Column mean and standard deviation; a constant column (the bias) keeps mean 0 and
    scale 1 so that it stays a bias."""
    mean = rows.mean(axis=0)
    scale = rows.std(axis=0)
    flat = _flat(mean, scale)
    mean[flat] = 0.0
    scale[flat] = 1.0
    return mean, scale


@dataclass(frozen=True)
class _Scaler:
    """z = ((φ − mean) / scale) @ whitening (whitening None: the identity)."""

    mean: FloatArray
    scale: FloatArray
    whitening: FloatArray | None = None


WHITENING_FLOOR = 1e-8
"""Eigenvalues of the union's correlation matrix below this fraction of the largest are
raised to it before C^(-1/2) is formed (a direction that no demonstration moves)."""


def _whitening(rows: FloatArray, keep: NDArray[np.bool_]) -> FloatArray:
    """C^(-1/2) (symmetric, d × d) of the correlation matrix C of the standardized rows'
    columns ``keep``; the others (the bias, columns that do not move) are left alone."""
    d = rows.shape[1]
    out = np.eye(d)
    if keep.sum() == 0:
        return out
    c = np.atleast_2d(np.cov(rows[:, keep], rowvar=False))
    ev, vec = np.linalg.eigh(c)
    ev = np.maximum(ev, WHITENING_FLOOR * max(float(ev.max()), 1e-300))
    out[np.ix_(keep, keep)] = (vec * ev**-0.5) @ vec.T
    return out


def _level_scalers(
    problem: _Problem, data: dict[str, PrimitiveData], scaling: str
) -> dict[tuple[str, ...], _Scaler] | None:
    """Each level's scaler, from the union of all primitives' samples in ``data`` (None for
    ``per-level``, where each level scales its own training features)."""
    if scaling == "per-level":
        return None
    levels = [tuple(problem.dims)] if len(problem.dims) > 1 else []
    levels += [(n,) for n in problem.order]
    # rows in a fixed order (by name), so that every order of the same primitives gets the
    # same scaler, bit for bit
    union = np.concatenate([data[n].V for n in sorted(data)])
    return {inputs: _union_scaler(union[:, problem.index(inputs)], scaling) for inputs in levels}


def _level_scaler(
    problem: _Problem, data: dict[str, PrimitiveData], scaling: str, inputs: tuple[str, ...]
) -> _Scaler | None:
    """The scaler of one level, as :func:`_level_scalers` makes it (the same array of the
    union's rows and the level's columns, so the same bits), without the other levels'."""
    if scaling == "per-level":
        return None
    idx = problem.index(inputs)
    return _union_scaler(np.concatenate([data[n].V[:, idx] for n in sorted(data)]), scaling)


def _union_scaler(cols: FloatArray, scaling: str) -> _Scaler:
    """The scaler of a level's columns ``cols`` of the union's rows."""
    if scaling == "none":
        return _Scaler(np.zeros(cols.shape[1]), np.ones(cols.shape[1]))
    raw_mean, raw_scale = cols.mean(axis=0), cols.std(axis=0)
    mean, scale = _standardizer(cols)
    white = None
    if scaling == "whitened":
        white = _whitening((cols - mean) / scale, ~_flat(raw_mean, raw_scale))
    return _Scaler(mean, scale, white)


def _sample_weights(
    cost: FloatArray, alpha: float, cfg: FitSettings, name: str
) -> tuple[FloatArray, float, float]:
    """The weights ŵ = exp(−α ûᵀNû) of a level's samples (Algorithm 1; α relative: α divided
    by mean(ûᵀNû)), the α used and that mean; FitError when every weight underflows."""
    mean_cost = float(np.mean(cost))
    alpha_used = alpha / mean_cost if cfg.alpha_mode == "relative" and mean_cost > 0 else alpha
    w: FloatArray = np.exp(-alpha_used * cost)
    if not np.any(w > 0):
        raise FitError(
            f"level {name!r}: every weight exp(-alpha * cost) underflowed to 0"
            f" (alpha {alpha_used:g}); "
            "use a smaller --alpha or --alpha-mode relative"
        )
    return w, alpha_used, mean_cost


def _fit_level(
    problem: _Problem,
    name: str,
    inputs: tuple[str, ...],
    parts: list[PrimitiveData],
    lower: Sequence[tuple[Level, NDArray[np.intp]]],
    cfg: FitSettings,
    lam: float,
    alpha: float,
    scaler: _Scaler | None,
) -> Level:
    """One weighted regression of Algorithm 1 on one primitive's data (or the union)."""
    idx = problem.index(inputs)
    phis, uhats, costs = [], [], []
    for d in parts:
        uhat = d.target.copy()
        for lev, lidx in lower:
            uhat -= _offset(lev, d.V[:, lidx])
        phis.append(d.V[:, idx])
        uhats.append(uhat)
        costs.append(_cost(uhat, d.metric_weight))
    phi = np.concatenate(phis)
    uhat = np.concatenate(uhats)
    cost = np.concatenate(costs)
    n = _enough_samples(phi, parts, name)
    w, alpha_used, mean_cost = _sample_weights(cost, alpha, cfg, name)
    sc, z = _scaled(phi, scaler)
    dims = tuple(problem.dims[n_] for n_ in inputs)
    info = _level_info(alpha_used, lam, n, mean_cost, float(w.sum() ** 2 / np.sum(w * w)))
    if cfg.model == "linear":
        from prioctl.laws.regression import WeightedRidge

        # rwr: (ΦᵀŴΦ + λI)⁻¹ΦᵀŴÛ.  crkr: the primal of k(s)ᵀ(K + λ diag(c))⁻¹Û with K = ΦΦᵀ,
        # by Woodbury (ΦᵀC⁻¹Φ + λI)⁻¹ΦᵀC⁻¹Û: weights 1/c (samples with c = 0 dominate).
        sw = w
        if cfg.regularizer == "crkr":
            floor = 1e-12 * max(float(np.max(cost)), 1e-300)
            sw = 1.0 / np.maximum(cost, floor)
        est = WeightedRidge(lam=lam).fit(z, uhat, sample_weight=sw)
        theta = _linear_theta(sc, est.coef_)
        return Level(name, inputs, dims, sc.mean, sc.scale, theta=theta, info=info)
    return _kernel_level(name, inputs, dims, sc, z, uhat, cost, w, len(lower), cfg, lam, info)


def _enough_samples(phi: FloatArray, parts: list[PrimitiveData], name: str) -> int:
    """The number of samples n of a level's features ``phi`` (n, d); refused unless n > d."""
    n, dim = phi.shape
    if n <= dim:
        where = "the union of all primitives" if len(parts) > 1 else f"primitive {name!r}"
        raise FitError(
            f"{where} has {n} samples, fewer than its {dim} features; record longer demonstrations"
        )
    return int(n)


def _scaled(phi: FloatArray, scaler: _Scaler | None) -> tuple[_Scaler, FloatArray]:
    """The scaler of a level (``scaler``, else standardizing ``phi``) and ``phi`` scaled by
    it (whitened where it whitens)."""
    sc = _Scaler(*_standardizer(phi)) if scaler is None else scaler
    z = (phi - sc.mean) / sc.scale
    if sc.whitening is not None:
        z = z @ sc.whitening
    return sc, z


def _level_info(
    alpha_used: float, lam: float, n: int, mean_cost: float, effective: float
) -> dict[str, Any]:
    """A level's ``info``: what its weighted regression used and saw."""
    return {
        "alpha_used": alpha_used,
        "lam": lam,
        "n_samples": n,
        "mean_cost": mean_cost,
        "effective_samples": effective,
    }


def _linear_theta(sc: _Scaler, coef: Any) -> FloatArray:
    """A linear level's θ (d, nv) from coefficients in ``WeightedRidge.coef_``'s layout,
    fitted on the scaled features ``z`` of ``sc``."""
    theta: FloatArray = np.asarray(coef, dtype=np.float64).T.copy()  # (d, nv), for z
    if sc.whitening is not None:  # z θ = ((φ − μ)/σ) (R θ): stored for standardized φ
        theta = sc.whitening @ theta
    return theta


def _kernel_level(
    name: str,
    inputs: tuple[str, ...],
    dims: tuple[int, ...],
    sc: _Scaler,
    z: FloatArray,
    uhat: FloatArray,
    cost: FloatArray,
    w: FloatArray,
    n_lower: int,
    cfg: FitSettings,
    lam: float,
    info: dict[str, Any],
    memo: NystroemMemo | None = None,
) -> Level:
    """A kernel level, Eq. (kernel): Δu(s) = k(s)ᵀ(K + D)⁻¹Û on the scaled features ``z``
    (n, d) of its training samples, D = λŴ⁻¹ (``rwr``) or λ diag(c) (``crkr``).  ``memo``
    (Nyström only): the bandwidth, projection and normal matrices other λ formed for this
    level on the same rows (:class:`~prioctl.laws.regression.NystroemMemo`, content-checked)."""
    n = z.shape[0]
    from prioctl.laws.regression import NystroemKernelRidge, WeightedKernelRidge

    sel = np.arange(n)
    if cfg.max_support is not None and n > cfg.max_support:
        rng = np.random.default_rng([cfg.seed, n_lower, n])
        sel = np.sort(rng.choice(n, size=cfg.max_support, replace=False))
        info["n_support_subsampled_from"] = n
    kest: WeightedKernelRidge
    if cfg.approx == "nystroem":
        # M landmarks, at most the level's samples (a held-out fold trains on fewer than the
        # whole recording); the choice is seeded by the level's place and sample count.  The
        # bandwidth is the exact fit's: the median heuristic on the same support rows with
        # the same seed
        bw = cfg.bandwidth
        if bw is None and cfg.kernel != "linear":
            from prioctl.laws.kernels import median_bandwidth
            from prioctl.laws.regression import _regularization

            _, keep = _regularization(
                cfg.regularizer,
                lam,
                w[sel],
                cost[sel] if cfg.regularizer == "crkr" else None,
                "NystroemKernelRidge",
            )
            support = z[sel][keep]
            bw = (
                median_bandwidth(support, cfg.seed)
                if memo is None
                else memo.median_bandwidth(support, cfg.seed)
            )
        kest = NystroemKernelRidge(
            kernel=cfg.kernel,
            bandwidth=bw,
            lam=lam,
            regularizer=cfg.regularizer,
            n_components=min(components(cfg, sel.shape[0]), sel.shape[0]),
            random_state=np.random.default_rng([cfg.seed, n_lower, n, 1]),
        )
    else:
        kest = WeightedKernelRidge(
            kernel=cfg.kernel,
            bandwidth=cfg.bandwidth,
            lam=lam,
            regularizer=cfg.regularizer,
            random_state=cfg.seed,
        )
    kw: dict[str, Any] = {"sample_weight": w[sel]}
    if cfg.regularizer == "crkr":
        kw["sample_cost"] = cost[sel]
    if isinstance(kest, NystroemKernelRidge) and memo is not None:
        kw["memo"] = memo
    kest.fit(z[sel], uhat[sel], **kw)
    nystroem = None
    if isinstance(kest, NystroemKernelRidge):
        from prioctl.laws.law import NystroemMap

        info["approx"] = "nystroem"
        info["components"] = int(kest.n_components_)
        info["nystroem_rank"] = int(kest.rank_)
        nystroem = NystroemMap(
            projection=np.asarray(kest.projection_, dtype=np.float64),
            weights=np.asarray(kest.feature_coef_, dtype=np.float64),
            landmark_index=np.asarray(sel[kest.support_indices_], dtype=np.int64),
        )
    return Level(
        name,
        inputs,
        dims,
        sc.mean,
        sc.scale,
        whitening=sc.whitening,
        support=np.asarray(kest.support_, dtype=np.float64),
        dual_coef=np.asarray(kest.dual_coef_, dtype=np.float64).reshape(len(kest.support_), -1),
        kernel=cfg.kernel,
        bandwidth=float(kest.bandwidth_),
        info=info,
        nystroem=nystroem,
    )


# --- held-out folds without waste: what no λ changes is formed once ---------------------
#
# Algorithm 1 at one λ on one fold: level i's offsets û = u − u₀ − Σ_{j<i} φ_jᵀθ_j depend on
# λ through the levels below it (their θ_j), and so do its weights ŵ = exp(−α ûᵀNû) and the
# normal equations ΦᵀŴΦ, ΦᵀŴÛ of Eq. (RWR).  Its features Φ do not: the training rows of a
# fold, their scaler (from the union of the fold's demonstrations) and the scaled Φ are the
# same for every λ (and α), and so are the lower levels' scaled features on the level's
# rows (only their θ_j changes).  A level with no level below it (the lowest of an order,
# the single model) has û = u − u₀ itself: its weights and both normal matrices are the
# same for every λ, and each λ costs one Cholesky factorization of ΦᵀŴΦ + λI.  The
# arithmetic is the from-scratch fit's, operation for operation (the same arrays enter the
# same NumPy/LAPACK calls), so the laws agree to the last bits; ``_fit_problem(...,
# shared=False)`` is that from-scratch fit, kept as the reference.


@dataclass(frozen=True)
class _Design:
    """A level's regression rows on one fold's training samples (or on all samples), the
    parts no λ changes: Φ scaled (z, the rows of Eq. (RWR)), u − u₀ before the lower levels'
    offsets, the metric N, and ûᵀNû with no level below (formed per part, as
    :func:`_fit_level` forms it)."""

    sc: _Scaler
    z: FloatArray  # (n, d)
    target: FloatArray  # (n, nv)
    metric: FloatArray | None  # (n, nv, nv); None: identity
    cost0: FloatArray  # (n,)
    finite: bool  # z and the targets are finite (else _fit_level says where they are not)


@dataclass(frozen=True)
class _Weighted:
    """The weights of one level at one α (Algorithm 1's ŵ), and for a linear level the normal
    equations ΦᵀŴΦ (``gram``) and ΦᵀŴÛ (``rhs``) of Eq. (RWR) without λ."""

    w: FloatArray  # ŵ = exp(−α ûᵀNû), (n,)
    sw: FloatArray  # the regression's weights: ŵ (rwr), 1/c (crkr), (n,)
    alpha_used: float
    mean_cost: float
    effective: float
    gram: FloatArray | None
    rhs: FloatArray | None
    finite: bool  # ŵ and the regression weights are finite


def _root_weighted(
    z: FloatArray, uhat: FloatArray, sw: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """W^½Φ and W^½Û, as :class:`~prioctl.laws.regression.WeightedRidge` forms them."""
    r = np.sqrt(sw)[:, None]
    return z * r, uhat * r


def _weighted(
    name: str,
    uhat: FloatArray,
    cost: FloatArray,
    z: FloatArray | None,
    cfg: FitSettings,
    alpha: float,
) -> _Weighted:
    """ŵ = exp(−α ûᵀNû) (α relative: α / mean(ûᵀNû)) and, given the scaled features ``z``,
    ΦᵀŴΦ and ΦᵀŴÛ (rwr; crkr: the weights 1/c of its primal form)."""
    from prioctl.laws.cholesky import normal_equations

    w, alpha_used, mean_cost = _sample_weights(cost, alpha, cfg, name)
    sw = w
    if cfg.regularizer == "crkr":
        floor = 1e-12 * max(float(np.max(cost)), 1e-300)
        sw = 1.0 / np.maximum(cost, floor)
    finite = bool(np.isfinite(w).all() and np.isfinite(sw).all())
    gram = rhs = None
    if z is not None and finite:
        gram, rhs = normal_equations(*_root_weighted(z, uhat, sw))
    return _Weighted(
        w=w,
        sw=sw,
        alpha_used=alpha_used,
        mean_cost=mean_cost,
        effective=float(w.sum() ** 2 / np.sum(w * w)),
        gram=gram,
        rhs=rhs,
        finite=finite,
    )


class _Shared:
    """The λ-independent parts of the fits of one set of demonstrations and one
    :class:`FitSettings` (see the comment above): per fold the levels' scalers and
    :class:`_Design`, per fold and α the :class:`_Weighted` of the levels without a level
    below, and the linear levels' scaled features on every primitive's rows.  Keyed by
    names, not by an order's column layout, so the orders of a search share them (through
    :class:`LevelCache`); ``formed`` counts what was formed, ``reused`` the lookups it
    answered."""

    def __init__(self) -> None:
        self._store: dict[tuple[Any, ...], Any] = {}
        self.formed: dict[str, int] = {}
        self.reused: dict[str, int] = {}

    def _get(self, key: tuple[Any, ...], make: Callable[[], Any]) -> Any:
        hit = self._store.get(key)
        if hit is None:
            hit = self._store[key] = make()
            self.formed[key[0]] = self.formed.get(key[0], 0) + 1
        else:
            self.reused[key[0]] = self.reused.get(key[0], 0) + 1
        return hit

    @staticmethod
    def _context(problem: _Problem, cfg: FitSettings) -> tuple[Any, ...]:
        """What the shared parts depend on besides the names and the fold."""
        return (
            tuple(sorted(problem.dims)),
            cfg.scaling,
            cfg.metric,
            cfg.alpha_mode,
            cfg.regularizer,
            cfg.model,
            cfg.folds,
        )

    def scaler(
        self,
        problem: _Problem,
        data: dict[str, PrimitiveData],
        cfg: FitSettings,
        inputs: tuple[str, ...],
        fold: int | None,
    ) -> _Scaler | None:
        key = ("scaler", self._context(problem, cfg), inputs, fold)
        box = self._get(key, lambda: [_level_scaler(problem, data, cfg.scaling, inputs)])
        out: _Scaler | None = box[0]
        return out

    def design(
        self,
        problem: _Problem,
        data: dict[str, PrimitiveData],
        name: str,
        inputs: tuple[str, ...],
        parts: list[PrimitiveData],
        cfg: FitSettings,
        fold: int | None,
    ) -> _Design:
        def make() -> _Design:
            idx = problem.index(inputs)
            phi = np.concatenate([d.V[:, idx] for d in parts])
            _enough_samples(phi, parts, name)
            sc, z = _scaled(phi, self.scaler(problem, data, cfg, inputs, fold))
            target = np.concatenate([d.target for d in parts])
            metric = (
                None
                if parts[0].metric_weight is None
                else np.concatenate([d.metric_weight for d in parts])
            )
            cost0 = np.concatenate([_cost(d.target, d.metric_weight) for d in parts])
            finite = bool(np.isfinite(z).all() and np.isfinite(target).all())
            return _Design(sc, z, target, metric, cost0, finite)

        key = ("design", self._context(problem, cfg), name, inputs, fold)
        out: _Design = self._get(key, make)
        return out

    def weighted(
        self,
        problem: _Problem,
        name: str,
        inputs: tuple[str, ...],
        des: _Design,
        cfg: FitSettings,
        alpha: float,
        fold: int | None,
    ) -> _Weighted:
        """The weights (and normal equations) of a level with no level below it."""
        z = des.z if cfg.model == "linear" else None
        key = ("weighted", self._context(problem, cfg), name, inputs, fold, float(alpha))
        out: _Weighted = self._get(
            key, lambda: _weighted(name, des.target, des.cost0, z, cfg, alpha)
        )
        return out

    def nystroem(
        self,
        problem: _Problem,
        name: str,
        inputs: tuple[str, ...],
        cfg: FitSettings,
        fold: int | None,
    ) -> NystroemMemo:
        """The :class:`~prioctl.laws.regression.NystroemMemo` of a level on a fold's rows."""
        from prioctl.laws.regression import NystroemMemo

        key = ("nystroem", self._context(problem, cfg), name, inputs, fold)
        out: NystroemMemo = self._get(key, NystroemMemo)
        return out

    def nystroem_memos(self) -> list[NystroemMemo]:
        """Every Nyström memo kept (one per level and fold)."""
        return [v for k, v in self._store.items() if k[0] == "nystroem"]

    def offset(
        self,
        lev: Level,
        d: PrimitiveData,
        lidx: NDArray[np.intp],
        where: str,
        fold: int | None,
    ) -> FloatArray:
        """Δu of ``lev`` on the rows of ``d`` (``where``: ``"train"`` or ``"test"`` of
        ``fold``), as :func:`_offset`; a linear level's scaled features are kept (only its
        θ changes with λ), keyed by its scaler too."""
        if lev.theta is None:
            return _offset(lev, d.V[:, lidx])
        key = ("features", d.name, where, fold, lev.inputs)
        hit = self._store.get(key)
        if (
            hit is not None
            and np.array_equal(hit[0], lev.mean)
            and np.array_equal(hit[1], lev.scale)
        ):
            self.reused["features"] = self.reused.get("features", 0) + 1
            z = hit[2]
        else:  # as Level.offset_batch forms it
            z = (d.V[:, lidx] - lev.mean) / lev.scale
            if hit is None:
                self._store[key] = (lev.mean, lev.scale, z)
                self.formed["features"] = self.formed.get("features", 0) + 1
        out: FloatArray = z @ lev.theta
        return out


def _fit_level_shared(
    problem: _Problem,
    data: dict[str, PrimitiveData],
    name: str,
    inputs: tuple[str, ...],
    parts: list[PrimitiveData],
    lower: Sequence[tuple[Level, NDArray[np.intp]]],
    cfg: FitSettings,
    lam: float,
    alpha: float,
    share: _Shared,
    fold: int | None,
) -> Level:
    """:func:`_fit_level` from the parts ``share`` keeps over λ (the same arithmetic).

    A linear level without a level below solves Eq. (RWR) from the shared ΦᵀŴΦ and ΦᵀŴÛ
    (one Cholesky factorization per λ, the SVD fallback of an ill-conditioned λ as before);
    a level above others forms its offsets, weights and normal equations at this λ on the
    shared scaled features.  Anything not finite goes to :func:`_fit_level`, which raises
    what it raises."""
    from prioctl.laws.cholesky import normal_equations, ridge_from_normal

    des = share.design(problem, data, name, inputs, parts, cfg, fold)

    def from_scratch() -> Level:
        scaler = share.scaler(problem, data, cfg, inputs, fold)
        return _fit_level(problem, name, inputs, parts, lower, cfg, lam, alpha, scaler)

    if not des.finite:
        return from_scratch()
    if lower:
        (d,) = parts  # only the single model has several parts, and nothing below it
        uhat = des.target.copy()
        for lev, lidx in lower:
            uhat -= share.offset(lev, d, lidx, "train", fold)
        if not np.isfinite(uhat).all():
            return from_scratch()
        cost = _cost(uhat, des.metric)
        wt = _weighted(name, uhat, cost, None, cfg, alpha)
    else:
        uhat, cost = des.target, des.cost0
        wt = share.weighted(problem, name, inputs, des, cfg, alpha, fold)
    if not wt.finite:
        return from_scratch()
    n = des.z.shape[0]
    dims = tuple(problem.dims[n_] for n_ in inputs)
    info = _level_info(wt.alpha_used, lam, n, wt.mean_cost, wt.effective)
    sc = des.sc
    if cfg.model != "linear":
        memo = (
            share.nystroem(problem, name, inputs, cfg, fold) if cfg.approx == "nystroem" else None
        )
        return _kernel_level(
            name, inputs, dims, sc, des.z, uhat, cost, wt.w, len(lower), cfg, lam, info, memo
        )
    # Eq. (RWR): θ = (ΦᵀŴΦ + λI)⁻¹ΦᵀŴÛ (crkr: its primal form, weights 1/c)
    if wt.gram is not None and wt.rhs is not None:
        gram, rhs = wt.gram, wt.rhs
    else:
        gram, rhs = normal_equations(*_root_weighted(des.z, uhat, wt.sw))
    solved = ridge_from_normal(
        gram, rhs, lam, lambda: _root_weighted(des.z, uhat, wt.sw), stacklevel=3
    )
    # the layout of WeightedRidge.coef_, as _fit_level reads it back
    coef = solved[:, 0].copy() if solved.shape[1] == 1 else np.ascontiguousarray(solved.T)
    theta = _linear_theta(sc, coef)
    return Level(name, inputs, dims, sc.mean, sc.scale, theta=theta, info=info)


def components(cfg: FitSettings, n: int) -> int:
    """Nyström landmarks M of a level with ``n`` samples: ``cfg.components``, or
    :data:`~prioctl.laws.settings.DEFAULT_COMPONENTS` capped at ``n``."""
    from prioctl.laws.settings import DEFAULT_COMPONENTS

    return int(cfg.components) if cfg.components is not None else min(DEFAULT_COMPONENTS, n)


def _fit_levels(
    problem: _Problem,
    data: dict[str, PrimitiveData],
    cfg: FitSettings,
    lam: float,
    alpha: float,
    cache: LevelCache | None = None,
    fold: int | None = None,
    share: _Shared | None = None,
) -> list[Level]:
    """Every level of the law (highest priority first) on ``data`` (all samples, or the
    training part of held-out fold ``fold``), through ``cache`` when given: a level is
    keyed by its primitive, the primitives below it (lowest first), λ, α and the fold.
    With ``share``, from the parts it keeps over λ (:func:`_fit_level_shared`); without,
    every level from scratch (:func:`_fit_level`)."""
    memo: list[dict[tuple[str, ...], _Scaler] | None] = []

    def scaler(inputs: tuple[str, ...]) -> _Scaler | None:
        if not memo:  # only when a level is fitted (not when every level comes cached)
            memo.append(_level_scalers(problem, data, cfg.scaling))
        scalers = memo[0]
        return None if scalers is None else scalers[inputs]

    def fit_one(
        name: str, inputs: tuple[str, ...], lower: list[tuple[Level, NDArray[np.intp]]]
    ) -> Level:
        key = (name, inputs, tuple(lev.name for lev, _ in lower), float(lam), float(alpha), fold)
        lev = None if cache is None else cache.lookup(key, fold)
        if lev is None:
            parts = [data[n] for n in problem.order] if cfg.single else [data[name]]
            if share is None:
                lev = _fit_level(
                    problem, name, inputs, parts, lower, cfg, lam, alpha, scaler(inputs)
                )
            else:
                lev = _fit_level_shared(
                    problem, data, name, inputs, parts, lower, cfg, lam, alpha, share, fold
                )
            if cache is not None:
                cache.store(key, fold, lev)
        return lev

    if cfg.single:
        return [fit_one("single", tuple(problem.dims), [])]
    fitted: list[tuple[Level, NDArray[np.intp]]] = []  # lowest priority first
    for name in reversed(problem.order):
        lev = fit_one(name, (name,), fitted)
        fitted.append((lev, problem.index(lev.inputs)))
    return [lev for lev, _ in fitted[::-1]]


OFFSET_BLOCK_ENTRIES = 1 << 22
"""Kernel entries formed at a time when a kernel level is evaluated on many samples."""


def _offset(lev: Level, phi: FloatArray) -> FloatArray:
    """Δu of one level on raw features (T, d): ``Level.offset_batch``, with kernel levels
    through the threaded kernels of :mod:`prioctl.laws.kernels`, in blocks of rows (the
    fit evaluates every lower level on every level's training data)."""
    if not lev.is_kernel:
        return lev.offset_batch(phi)
    from prioctl.laws.kernels import Kernel

    assert lev.support is not None and lev.dual_coef is not None
    z = (phi - lev.mean) / lev.scale
    if lev.whitening is not None:
        z = z @ lev.whitening
    kern = Kernel(lev.kernel, lev.bandwidth)
    out = np.empty((z.shape[0], lev.dual_coef.shape[1]))
    rows = max(1, OFFSET_BLOCK_ENTRIES // max(1, lev.support.shape[0]))
    for i in range(0, z.shape[0], rows):
        out[i : i + rows] = kern(z[i : i + rows], lev.support) @ lev.dual_coef
    return out


def _offsets(problem: _Problem, levels: Sequence[Level], d: PrimitiveData) -> FloatArray:
    """Σ_n Δu_n of the levels on a primitive's samples, (T, nv)."""
    out = np.zeros_like(d.target)
    for lev in levels:
        out += _offset(lev, d.V[:, problem.index(lev.inputs)])
    return out


class _Sums:
    """Summed squares of the held-out errors, accumulated over folds."""

    def __init__(self, P: int) -> None:
        self.task = np.zeros((P, P))
        self.joint = np.zeros(P)
        self.joint_ref = np.zeros(P)
        self.samples = np.zeros(P, dtype=np.int64)

    def add(
        self,
        problem: _Problem,
        levels: Sequence[Level],
        test: dict[str, PrimitiveData],
        share: _Shared | None = None,
        where: tuple[str, int | None] = ("test", None),
    ) -> None:
        """Add the errors of ``levels`` on ``test`` (with ``share``: the rows ``where``,
        ``"test"`` or ``"train"`` of a fold, whose scaled features it keeps)."""
        from prioctl.laws.diagnostics import task_residual_ms

        m = problem.m
        for i, name in enumerate(problem.order):
            d = test[name]
            if d.n == 0:
                continue
            if share is None:
                du = _offsets(problem, levels, d)
            else:  # as _offsets, each level's features kept over λ
                du = np.zeros_like(d.target)
                for lev in levels:
                    du += share.offset(lev, d, problem.index(lev.inputs), *where)
            self.joint[i] += float(np.sum((du - d.target) ** 2))
            self.joint_ref[i] += float(np.sum(d.target**2))
            self.task[i] += task_residual_ms(d.u0 + du, d.jac, d.drift, d.V[:, :m], problem.slices)
            self.samples[i] += d.n

    def errors(self, problem: _Problem) -> TaskSpaceErrors:
        return errors_from_sums(
            problem.order,
            self.task,
            list(problem.dims.values()),
            self.samples.tolist(),
            problem.xdd_rms,
            self.joint,
            self.joint_ref,
        )


_Split = tuple[int, dict[str, PrimitiveData], dict[str, PrimitiveData]]


def _fold_splits(problem: _Problem, k: int) -> Iterator[_Split]:
    """The held-out folds (variant index mod k): (fold, training data, held-out data), the
    folds where every primitive has both."""
    for f in range(k):
        train = {n: d.subset(d.variant % k != f) for n, d in problem.data.items()}
        test = {n: d.subset(d.variant % k == f) for n, d in problem.data.items()}
        if any(t.n == 0 for t in test.values()) or any(t.n == 0 for t in train.values()):
            continue
        yield f, train, test


def _held_out(
    problem: _Problem,
    cfg: FitSettings,
    lam: float,
    alpha: float,
    tick: Callable[[], None] | None = None,
    cache: LevelCache | None = None,
    share: _Shared | None = None,
    splits: Sequence[_Split] | None = None,
) -> TaskSpaceErrors:
    """Task- and joint-space errors of the composed law on held-out variants: k-fold over
    the recorded variants (variant index mod k), each sample predicted by the law fitted
    without its fold.  ``splits``: the folds, formed once for every λ and α (else here);
    ``share``: the levels from the parts that no λ changes (:class:`_Shared`)."""
    k = cfg.folds
    sums = _Sums(len(problem.order))
    used = 0
    for f, train, test in _fold_splits(problem, k) if splits is None else splits:
        levels = _fit_levels(problem, train, cfg, lam, alpha, cache, f, share)
        sums.add(problem, levels, test, share, ("test", f))
        used += 1
        if tick is not None:
            tick()
    if used == 0:
        raise FitError(
            f"too few variants for {k}-fold cross-validation (every primitive needs ≥ {k}); "
            "record longer demonstrations or use fewer --folds"
        )
    if used < k:
        warnings.warn(
            f"only {used} of {k} folds could be held out (a primitive has fewer than "
            f"{k} variants); record longer demonstrations or use fewer folds",
            RuntimeWarning,
            stacklevel=4,
        )
    return sums.errors(problem)


def _check_sizes(problem: _Problem, cfg: FitSettings) -> None:
    """Refuse data with fewer samples than features, and more Nyström landmarks than a
    level has samples (before any fold is tried)."""
    if cfg.single:
        levels = [
            (
                "the union of all primitives",
                sum(d.n for d in problem.data.values()),
                len(problem.index(tuple(problem.dims))),
            )
        ]
    else:
        levels = [
            (f"primitive {name!r}", d.n, len(problem.index((name,))))
            for name, d in problem.data.items()
        ]
    for where, n, dim in levels:
        if n <= dim:
            raise FitError(
                f"{where} has {n} samples, fewer than its {dim} features; "
                "record longer demonstrations"
            )
    if cfg.approx == "nystroem" and cfg.components is not None:
        cap = min(n for _, n, _ in levels)
        if cfg.max_support is not None:
            cap = min(cap, cfg.max_support)
        if cfg.components > cap:
            where, n, _ = min(levels, key=lambda lv: lv[1])
            held = f"{where} has {n} samples" + (
                f" (at most --max-support {cfg.max_support} enter a level)"
                if cfg.max_support is not None and cfg.max_support < n
                else ""
            )
            raise FitError(
                f"components {cfg.components} (--components) is more Nyström landmarks than "
                f"a level has samples: {held}; use {cap} or fewer (landmarks are samples)"
            )


def _pass_on(caught: Sequence[warnings.WarningMessage], *, quiet: bool) -> None:
    """Re-issue recorded warnings, one per kind; ``quiet``: drop the numerical ones (the
    SVD fallback of an ill-conditioned grid point is expected while λ is searched)."""
    from prioctl.laws.cholesky import NumericalWarning

    seen: set[tuple[type[Warning], str]] = set()
    for w in caught:
        if quiet and issubclass(w.category, NumericalWarning):
            continue
        key = (w.category, str(w.message).split(";")[0][:60])
        if key not in seen:
            seen.add(key)
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def _load(demos: str | os.PathLike[str] | Demos) -> tuple[Demos, bool]:
    from prioctl.io.demos import Demos, load_demos

    if isinstance(demos, Demos):
        return demos, False
    return load_demos(demos), True


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_order(
    order: Sequence[str] | str | None,
    demos: Demos,
    *,
    option: str = "--order",
    param: str = "order",
    owner: str = "fit_law",
) -> tuple[str, ...]:
    """The primitives of ``order`` (default: the preset's recorded ones, in its order);
    errors name the ``option`` (CLI), ``param`` and ``owner`` (Python) they came from."""
    names = demos.primitives
    if order is None:
        return tuple(n for n in demos.preset.primitive_names if n in names)
    seq = tuple(s.strip() for s in order.split(",")) if isinstance(order, str) else tuple(order)
    preset_names = demos.preset.primitive_names
    seen: set[str] = set()
    for n in seq:
        if n not in preset_names:
            raise UnknownNameError("primitive", n, preset_names, where=option)
        if n in seen:
            raise InvalidParameterError(
                param, owner, "a list of distinct primitives", ",".join(seq)
            )
        if n not in names:
            raise UnknownNameError(
                "primitive", n, names, where=f"the demonstrations {demos.path} (record it first)"
            )
        seen.add(n)
    if not seq:
        raise InvalidParameterError(param, owner, "at least one primitive", order)
    return seq


def _problem(demos: Demos, seq: tuple[str, ...], metric: str) -> _Problem:
    preset = demos.preset
    dims = {n: preset.primitive(n).task.dim for n in seq}
    tasks = [preset.primitive(n).task for n in seq]
    robot = preset.robot()
    data: dict[str, PrimitiveData] = {}
    for n in seq:
        p = demos[n]
        q, qd = np.asarray(p.q, dtype=np.float64), np.asarray(p.qd, dtype=np.float64)
        u0 = np.asarray(p.u0, dtype=np.float64)
        V = np.concatenate(
            [*(np.asarray(p.xdd[j], dtype=np.float64) for j in seq), qd, q, np.ones((len(q), 1))],
            axis=1,
        )
        jac, drift = task_kinematics(robot, tasks, q, qd)
        data[n] = PrimitiveData(
            name=n,
            V=V,
            target=np.asarray(p.u, dtype=np.float64) - u0,
            u0=u0,
            variant=np.asarray(p.variant),
            metric_weight=_metric_matrices(robot, q, metric),
            jac=jac,
            drift=drift,
        )
    offsets = np.cumsum((0, *dims.values()))
    xdd_rms = np.array(
        [
            float(np.sqrt(np.mean(data[n].V[:, offsets[i] : offsets[i + 1]] ** 2)))
            for i, n in enumerate(seq)
        ]
    )
    return _Problem(order=seq, dims=dims, data=data, xdd_rms=xdd_rms, nv=robot.nv)


def _command_range(problem: _Problem) -> FloatArray:
    """Per joint, the least and greatest command u = û + u₀ of the data fitted on (2, nv)."""
    U = np.concatenate([d.target + d.u0 for d in problem.data.values()], axis=0)
    return np.stack([U.min(axis=0), U.max(axis=0)])


def fit_law(
    demos: str | os.PathLike[str] | Demos,
    order: Sequence[str] | str | None = None,
    settings: FitSettings | None = None,
    *,
    validate: bool = True,
    progress: bool | None = None,
    **overrides: Any,
) -> PrioritizedLaw:
    """Fit a prioritized control law (Algorithm 1) or the single-model baseline.

    Args:
        demos: a demonstrations file or an open :class:`~prioctl.io.demos.Demos`.
        order: primitives highest priority first, as a list or ``"hit,move,orient"``
            (default: the preset's order).  The single model uses the union of these
            primitives' data (and the order for the ``task-priority`` rule only).
        settings: every fit option (:class:`~prioctl.laws.settings.FitSettings`; default:
            its defaults: linear, shared scaling, ``lam="auto"`` by the ``joint`` rule).
        validate: check the demonstrations file against its layout first.
        progress: a progress bar over the held-out fits (default: when stderr is a
            terminal).
        **overrides: fields of ``settings`` to change, e.g. ``lam=1.0, single=True``.

    Returns:
        the fitted law; ``law.meta["selection"]`` holds the λ/α sweep when one ran and
        ``law.meta["diagnostics"]`` the held-out :class:`TaskSpaceErrors` of the chosen law.
    """
    cfg = settings or FitSettings()
    if overrides:
        cfg = cfg.replace(**overrides)
    d, opened = _load(demos)
    try:
        return _fit(d, order, cfg, validate=validate, progress=progress)
    finally:
        if opened:
            d.close()


def _fit(
    demos: Demos,
    order: Sequence[str] | str | None,
    cfg: FitSettings,
    *,
    validate: bool,
    progress: bool | None,
) -> PrioritizedLaw:
    problem = _prepare(demos, order, cfg, validate=validate)
    return _fit_problem(demos, problem, cfg, progress=progress)


def _prepare(
    demos: Demos, order: Sequence[str] | str | None, cfg: FitSettings, *, validate: bool
) -> _Problem:
    """Validate the file and the order, and gather the fit's data (with the kinematics)."""
    if validate:
        from prioctl.io.layout import InvalidFileError, load_layout, require_valid

        try:
            require_valid(demos._f, load_layout("demos/1"), where=str(demos.path))
        except InvalidFileError as exc:
            raise FitError(str(exc)) from None
    seq = _check_order(order, demos)
    problem = _problem(demos, seq, cfg.metric)
    _check_sizes(problem, cfg)
    return problem


def _fit_problem(
    demos: Demos,
    problem: _Problem,
    cfg: FitSettings,
    *,
    progress: bool | None,
    cache: LevelCache | None = None,
    demos_sha256: str | None = None,
    shared: bool = True,
) -> PrioritizedLaw:
    """Select λ/α on held-out folds (when asked), fit the law on all data, and measure it;
    every level through ``cache`` when given (a search's orders share it).

    The folds are split once, and every λ and α of the grid fits its levels from the parts
    of each fold that do not depend on λ (:class:`_Shared`, ``cache.shared`` when a cache
    is given, so orders share them too).  ``shared=False``: the reference, every level of
    every grid point from scratch (the same laws, to the last bits).
    """
    seq = problem.order
    share: _Shared | None = None
    splits: list[_Split] | None = None
    if shared:
        share = cache.shared if cache is not None else _Shared()
        splits = list(_fold_splits(problem, cfg.folds))
    lams, alphas = cfg.lam_candidates, cfg.alpha_candidates
    searched = len(lams) > 1 or len(alphas) > 1
    bar = None
    if sys.stderr.isatty() if progress is None else progress:
        from tqdm import tqdm

        what = "single model" if cfg.single else ",".join(seq)
        bar = tqdm(
            total=len(lams) * len(alphas) * cfg.folds,
            desc=f"fit {what}",
            unit="fit",
            file=sys.stderr,
            leave=False,
        )
    tick = None if bar is None else (lambda: bar.update(1))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if searched:
            grid = [
                [_held_out(problem, cfg, lv, a, tick, cache, share, splits) for lv in lams]
                for a in alphas
            ]
            scores = np.array([[e.score(cfg.rule) for e in row] for row in grid])
            best = np.where(np.isfinite(scores), scores, np.inf)
            ia, il = np.unravel_index(int(np.argmin(best)), scores.shape)
            lam, alpha = lams[int(il)], alphas[int(ia)]
            diagnostics: TaskSpaceErrors | None = grid[int(ia)][int(il)]
        else:
            lam, alpha = lams[0], alphas[0]
            try:
                diagnostics = _held_out(problem, cfg, lam, alpha, tick, cache, share, splits)
            except FitError as exc:  # λ and α given: the law does not need the folds
                warnings.warn(f"no held-out diagnostics: {exc}", RuntimeWarning, stacklevel=2)
                diagnostics = None
    if bar is not None:
        bar.close()
    # the grid's folds repeat each numerical warning many times: pass on one of each kind
    _pass_on(caught, quiet=searched)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        levels = _fit_levels(problem, problem.data, cfg, lam, alpha, cache, None, share)
    _pass_on(caught, quiet=False)
    selection: dict[str, Any] = {}
    if searched:
        selection = {
            "lam_grid": list(lams),
            "alpha_grid": list(alphas),
            "cv_error": scores,
            "task_error": np.array([[e.mean for e in row] for row in grid]),
            "task_priority_error": np.array([[e.priority_weighted for e in row] for row in grid]),
            "joint_error": np.array([[e.joint_mean for e in row] for row in grid]),
            "rule": f"{cfg.folds}-fold over variants: {RULE_TEXT[cfg.rule]}",
            "rule_name": cfg.rule,
        }
    train = _Sums(len(seq))
    train.add(problem, levels, problem.data, share, ("train", None))
    meta: dict[str, Any] = {
        "model": cfg.model,
        "kernel": cfg.kernel if cfg.model == "kernel" else "",
        "regularizer": cfg.regularizer,
        "metric": cfg.metric,
        "alpha_mode": cfg.alpha_mode,
        "lam": lam,
        "alpha": alpha,
        "single": bool(cfg.single),
        "scaling": cfg.scaling,
        "rule": cfg.rule,
        "lam_rule": selection.get("rule", "given"),
        "train_error": train.errors(problem).joint_mean,
        "diagnostics": diagnostics,
        "folds": cfg.folds,
        "created_utc": str(demos._f.attrs.get("created_utc", "")),
        "demos_sha256": demos_sha256 or _file_sha256(demos.path),
        "preset_name": demos.preset.name,
        "robot_mjcf": demos.robot_mjcf,
        "robot_scene": demos.scene_mjcf,
        "robot_preset": demos.preset_text,
        "mjcf_name": demos.mjcf_name,
        "selection": selection,
        "environment": environment(),
    }
    return PrioritizedLaw(
        order=seq,
        primitives=problem.dims,
        levels=levels,
        q0=np.asarray(demos.teacher["q0"], dtype=np.float64),
        kp=np.asarray(demos.teacher["kp_null"], dtype=np.float64),
        kd=np.asarray(demos.teacher["kd_null"], dtype=np.float64),
        robot_sha256=demos.robot_sha256,
        meta=meta,
        command_range=_command_range(problem),
    )
