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

Features are standardized per level (the scaler is stored in the law) so that λ means the
same for every level; as λ → 0 the fit is plain weighted least squares whatever the scaling.
α is absolute, or relative to the data: α = α_rel / mean(ûᵀNû) per level.

``lam="auto"`` (and ``alpha="auto"``) choose by one rule, applied alike to every law: the
composed law's error on held-out demonstrations of *all* primitives, k-fold over the
recorded variants, on a log grid.  Every level is evaluated on every state at execution,
so how far it extrapolates to the other primitives' states decides the result.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from prioctl.errors import InvalidParameterError, PrioctlError, UnknownNameError
from prioctl.laws.law import KERNELS, Level, PrioritizedLaw

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.io.demos import Demos

    FloatArray = NDArray[np.float64]

METRICS = ("identity", "inertia", "inverse-inertia")
REGULARIZERS = ("rwr", "crkr")
MODELS = ("linear", "kernel")
DEFAULT_LAM_GRID = tuple(10.0 ** np.arange(-6, 5))  # 1e-6 … 1e4
DEFAULT_ALPHA_GRID = (0.1, 0.3, 1.0, 3.0, 10.0)  # relative α
LAM_RULE = "composed-law relative error of u - u0 on held-out variants of every primitive"


class FitError(PrioctlError):
    """Demonstrations that cannot be fitted as asked."""


@dataclass(frozen=True)
class PrimitiveData:
    """One primitive's samples, as the fit needs them (all in memory)."""

    name: str
    q: FloatArray  # (T, nv)
    qd: FloatArray
    u: FloatArray
    u0: FloatArray
    xdd: dict[str, FloatArray]  # every traced primitive's desired ẍ on these samples
    variant: NDArray[np.int64]  # (T,)
    metric_weight: FloatArray | None  # (T, nv, nv) N per sample, None for identity

    def subset(self, mask: NDArray[np.bool_]) -> PrimitiveData:
        return PrimitiveData(
            name=self.name,
            q=self.q[mask],
            qd=self.qd[mask],
            u=self.u[mask],
            u0=self.u0[mask],
            xdd={k: v[mask] for k, v in self.xdd.items()},
            variant=self.variant[mask],
            metric_weight=None if self.metric_weight is None else self.metric_weight[mask],
        )

    @property
    def n(self) -> int:
        return int(self.q.shape[0])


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


def _features(xdd: Sequence[FloatArray], qd: FloatArray, q: FloatArray) -> FloatArray:
    return np.concatenate([*xdd, qd, q, np.ones((q.shape[0], 1))], axis=1)


def _scaler(phi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Column mean and standard deviation; the constant column (and any constant one) keeps
    mean 0 and scale 1 so that it stays a bias."""
    mean = phi.mean(axis=0)
    scale = phi.std(axis=0)
    flat = scale < 1e-12 * np.maximum(1.0, np.abs(mean))
    mean[flat] = 0.0
    scale[flat] = 1.0
    return mean, scale


@dataclass(frozen=True)
class _Settings:
    model: str
    kernel: str
    bandwidth: float | None
    regularizer: str
    lam: float
    alpha: float
    alpha_mode: str
    max_support: int | None
    seed: int


def _fit_level(
    name: str,
    inputs: tuple[str, ...],
    dims: tuple[int, ...],
    data: PrimitiveData | list[PrimitiveData],
    lower: Sequence[Level],
    cfg: _Settings,
) -> Level:
    """One weighted regression of Algorithm 1 on one primitive's data (or the union)."""
    parts = data if isinstance(data, list) else [data]
    phis, uhats, costs = [], [], []
    for d in parts:
        uhat = d.u - d.u0
        for lev in lower:
            uhat = uhat - lev.offset_batch(_features([d.xdd[n] for n in lev.inputs], d.qd, d.q))
        phis.append(_features([d.xdd[n] for n in inputs], d.qd, d.q))
        uhats.append(uhat)
        costs.append(_cost(uhat, d.metric_weight))
    phi = np.concatenate(phis)
    uhat = np.concatenate(uhats)
    cost = np.concatenate(costs)
    n, dim = phi.shape
    if n <= dim:
        where = "the union of all primitives" if isinstance(data, list) else f"primitive {name!r}"
        raise FitError(
            f"{where} has {n} samples, fewer than its {dim} features; record longer demonstrations"
        )
    mean_cost = float(np.mean(cost))
    alpha_used = (
        cfg.alpha / mean_cost if cfg.alpha_mode == "relative" and mean_cost > 0 else cfg.alpha
    )
    w = np.exp(-alpha_used * cost)
    if not np.any(w > 0):
        raise FitError(
            f"level {name!r}: every weight exp(-alpha * cost) underflowed to 0"
            f" (alpha {alpha_used:g}); "
            "use a smaller --alpha or --alpha-mode relative"
        )
    mean, scale = _scaler(phi)
    z = (phi - mean) / scale
    info: dict[str, Any] = {
        "alpha_used": alpha_used,
        "lam": cfg.lam,
        "n_samples": n,
        "mean_cost": mean_cost,
        "effective_samples": float(w.sum() ** 2 / np.sum(w * w)),
    }
    if cfg.model == "linear":
        from prioctl.laws.regression import WeightedRidge

        # rwr: (ΦᵀŴΦ + λI)⁻¹ΦᵀŴÛ.  crkr: the primal of k(s)ᵀ(K + λ diag(c))⁻¹Û with K = ΦΦᵀ,
        # by Woodbury (ΦᵀC⁻¹Φ + λI)⁻¹ΦᵀC⁻¹Û: weights 1/c (samples with c = 0 dominate).
        sw = w
        if cfg.regularizer == "crkr":
            floor = 1e-12 * max(float(np.max(cost)), 1e-300)
            sw = 1.0 / np.maximum(cost, floor)
        est = WeightedRidge(lam=cfg.lam).fit(z, uhat, sample_weight=sw)
        theta = np.asarray(est.coef_, dtype=np.float64).T.copy()  # (d, nv)
        return Level(name, inputs, dims, mean, scale, theta=theta, info=info)
    from prioctl.laws.regression import WeightedKernelRidge

    idx = np.arange(n)
    if cfg.max_support is not None and n > cfg.max_support:
        rng = np.random.default_rng([cfg.seed, len(lower), n])
        idx = np.sort(rng.choice(n, size=cfg.max_support, replace=False))
        info["n_support_subsampled_from"] = n
    est = WeightedKernelRidge(
        kernel=cfg.kernel,
        bandwidth=cfg.bandwidth,
        lam=cfg.lam,
        regularizer=cfg.regularizer,
        random_state=cfg.seed,
    )
    kw: dict[str, Any] = {"sample_weight": w[idx]}
    if cfg.regularizer == "crkr":
        kw["sample_cost"] = cost[idx]
    est.fit(z[idx], uhat[idx], **kw)
    return Level(
        name,
        inputs,
        dims,
        mean,
        scale,
        support=np.asarray(est.support_, dtype=np.float64),
        dual_coef=np.asarray(est.dual_coef_, dtype=np.float64).reshape(len(est.support_), -1),
        kernel=cfg.kernel,
        bandwidth=float(est.bandwidth_),
        info=info,
    )


def _fit_levels(
    data: dict[str, PrimitiveData],
    order: tuple[str, ...],
    dims: dict[str, int],
    cfg: _Settings,
    single: bool,
) -> list[Level]:
    names = tuple(dims)
    if single:
        lev = _fit_level(
            "single", names, tuple(dims[n] for n in names), [data[n] for n in order], [], cfg
        )
        return [lev]
    fitted: list[Level] = []  # lowest priority first
    for name in reversed(order):
        fitted.append(_fit_level(name, (name,), (dims[name],), data[name], fitted, cfg))
    return fitted[::-1]  # highest priority first


def _composed_error(levels: Sequence[Level], data: dict[str, PrimitiveData]) -> float:
    """Mean over primitives of ‖Δu_law − (u − u₀)‖_F / ‖u − u₀‖_F on the given samples."""
    errs = []
    for d in data.values():
        target = d.u - d.u0
        pred = np.zeros_like(target)
        for lev in levels:
            pred += lev.offset_batch(_features([d.xdd[n] for n in lev.inputs], d.qd, d.q))
        scale = max(float(np.linalg.norm(target)), 1e-300)
        errs.append(float(np.linalg.norm(pred - target)) / scale)
    return float(np.mean(errs))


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


def _check_order(order: Sequence[str] | str | None, demos: Demos) -> tuple[str, ...]:
    names = demos.primitives
    if order is None:
        return tuple(n for n in demos.preset.primitive_names if n in names)
    seq = tuple(s.strip() for s in order.split(",")) if isinstance(order, str) else tuple(order)
    preset_names = demos.preset.primitive_names
    seen: set[str] = set()
    for n in seq:
        if n not in preset_names:
            raise UnknownNameError("primitive", n, preset_names, where="--order")
        if n in seen:
            raise InvalidParameterError(
                "order", "fit_law", "a list of distinct primitives", ",".join(seq)
            )
        if n not in names:
            raise UnknownNameError(
                "primitive", n, names, where=f"the demonstrations {demos.path} (record it first)"
            )
        seen.add(n)
    if not seq:
        raise InvalidParameterError("order", "fit_law", "at least one primitive", order)
    return seq


def fit_law(
    demos: str | os.PathLike[str] | Demos,
    order: Sequence[str] | str | None = None,
    *,
    model: Literal["linear", "kernel"] = "linear",
    kernel: str = "rbf",
    regularizer: Literal["rwr", "crkr"] = "rwr",
    lam: float | Literal["auto"] = 1e-6,
    alpha: float | Literal["auto"] = 1.0,
    alpha_mode: Literal["relative", "absolute"] = "relative",
    metric: Literal["identity", "inertia", "inverse-inertia"] = "identity",
    single: bool = False,
    bandwidth: float | None = None,
    max_support: int | None = None,
    folds: int = 5,
    lam_grid: Sequence[float] | None = None,
    alpha_grid: Sequence[float] | None = None,
    seed: int = 0,
    validate: bool = True,
) -> PrioritizedLaw:
    """Fit a prioritized control law (Algorithm 1) or the single-model baseline.

    Args:
        demos: a demonstrations file or an open :class:`~prioctl.io.demos.Demos`.
        order: primitives highest priority first, as a list or ``"hit,move,orient"``
            (default: the preset's order).  Ignored by the single model except for its
            data (the union of these primitives).
        model: ``"linear"`` (φᵀθ) or ``"kernel"`` (Woodbury dual).
        kernel: ``"rbf"``, ``"linear"`` or ``"linear+rbf"`` for the kernel model.
        regularizer: ``"rwr"`` (K + λŴ⁻¹) or ``"crkr"`` (K + λ diag(ûᵀNû)).
        lam: ridge λ ≥ 0, or ``"auto"``.
        alpha: α > 0 of the weights exp(−α ûᵀNû), or ``"auto"``.
        alpha_mode: α as given (``"absolute"``) or ``α / mean(ûᵀNû)`` per level.
        metric: N: ``"identity"``, ``"inertia"`` (M(q)) or ``"inverse-inertia"``.
        single: fit the single model of Table I instead of the hierarchy.
        bandwidth: RBF bandwidth in standardized units (default: median heuristic).
        max_support: kernel levels train on at most this many samples (seeded subsample).
        folds: k of the k-fold over variants used by ``"auto"``.
        lam_grid, alpha_grid: the grids searched by ``"auto"``.
        seed: seed of every random choice (subsampling, bandwidth heuristic).
        validate: check the demonstrations file against its layout first.

    Returns:
        the fitted law; ``law.meta["selection"]`` holds the λ/α sweep when one ran.
    """
    d, opened = _load(demos)
    try:
        return _fit(
            d,
            order,
            model=model,
            kernel=kernel,
            regularizer=regularizer,
            lam=lam,
            alpha=alpha,
            alpha_mode=alpha_mode,
            metric=metric,
            single=single,
            bandwidth=bandwidth,
            max_support=max_support,
            folds=folds,
            lam_grid=lam_grid,
            alpha_grid=alpha_grid,
            seed=seed,
            validate=validate,
        )
    finally:
        if opened:
            d.close()


def _fit(
    demos: Demos,
    order: Sequence[str] | str | None,
    *,
    model: str,
    kernel: str,
    regularizer: str,
    lam: float | str,
    alpha: float | str,
    alpha_mode: str,
    metric: str,
    single: bool,
    bandwidth: float | None,
    max_support: int | None,
    folds: int,
    lam_grid: Sequence[float] | None,
    alpha_grid: Sequence[float] | None,
    seed: int,
    validate: bool,
) -> PrioritizedLaw:
    owner = "fit_law"
    if model not in MODELS:
        raise UnknownNameError("model", model, MODELS)
    if kernel not in KERNELS:
        raise UnknownNameError("kernel", kernel, KERNELS)
    if regularizer not in REGULARIZERS:
        raise UnknownNameError("regularizer", regularizer, REGULARIZERS)
    if metric not in METRICS:
        raise UnknownNameError("metric", metric, METRICS)
    if alpha_mode not in ("relative", "absolute"):
        raise UnknownNameError("alpha mode", alpha_mode, ("relative", "absolute"))

    def _number(x: object) -> bool:
        return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)

    if lam != "auto" and not (_number(lam) and np.isfinite(float(lam)) and float(lam) >= 0):
        raise InvalidParameterError("lam", owner, "a number ≥ 0 or 'auto'", lam)
    if alpha != "auto" and not (
        isinstance(alpha, int | float) and np.isfinite(alpha) and alpha > 0
    ):
        raise InvalidParameterError("alpha", owner, "a number > 0 or 'auto'", alpha)
    if bandwidth is not None and not (np.isfinite(bandwidth) and bandwidth > 0):
        raise InvalidParameterError("bandwidth", owner, "a number > 0 or None", bandwidth)
    if max_support is not None and not (
        isinstance(max_support, int | np.integer)
        and not isinstance(max_support, bool)
        and max_support >= 1
    ):
        raise InvalidParameterError("max_support", owner, "an integer ≥ 1 or None", max_support)
    if not (isinstance(folds, int | np.integer) and not isinstance(folds, bool) and folds >= 2):
        raise InvalidParameterError("folds", owner, "an integer ≥ 2", folds)
    if validate:
        from prioctl.io.layout import InvalidFileError, load_layout, require_valid

        try:
            require_valid(demos._f, load_layout("demos/1"), where=str(demos.path))
        except InvalidFileError as exc:
            raise FitError(str(exc)) from None
    seq = _check_order(order, demos)
    preset = demos.preset
    dims = {n: preset.primitive(n).task.dim for n in seq}
    robot = preset.robot() if metric != "identity" else None
    data: dict[str, PrimitiveData] = {}
    for n in seq:
        p = demos[n]
        q = np.asarray(p.q)
        data[n] = PrimitiveData(
            name=n,
            q=q,
            qd=np.asarray(p.qd),
            u=np.asarray(p.u),
            u0=np.asarray(p.u0),
            xdd={j: np.asarray(p.xdd[j]) for j in seq},
            variant=np.asarray(p.variant),
            metric_weight=_metric_matrices(robot, q, metric) if robot is not None else None,
        )
    lam_values = (
        _grid(lam_grid, DEFAULT_LAM_GRID, "lam_grid", positive=False)
        if lam == "auto"
        else [float(lam)]
    )
    alpha_values = (
        _grid(alpha_grid, DEFAULT_ALPHA_GRID, "alpha_grid", positive=True)
        if alpha == "auto"
        else [float(alpha)]
    )
    selection: dict[str, Any] = {}
    if len(lam_values) > 1 or len(alpha_values) > 1:
        errors = np.empty((len(alpha_values), len(lam_values)))
        for ia, a in enumerate(alpha_values):
            for il, lv in enumerate(lam_values):
                cfg = _Settings(
                    model, kernel, bandwidth, regularizer, lv, a, alpha_mode, max_support, seed
                )
                errors[ia, il] = _cross_validate(data, seq, dims, cfg, single, folds)
        best_a, best_l = np.unravel_index(int(np.argmin(errors)), errors.shape)
        chosen_lam, chosen_alpha = lam_values[int(best_l)], alpha_values[int(best_a)]
        selection = {
            "lam_grid": lam_values,
            "alpha_grid": alpha_values,
            "cv_error": errors,
            "rule": f"{folds}-fold over variants: {LAM_RULE}",
        }
    else:
        chosen_lam, chosen_alpha = lam_values[0], alpha_values[0]
    cfg = _Settings(
        model,
        kernel,
        bandwidth,
        regularizer,
        chosen_lam,
        chosen_alpha,
        alpha_mode,
        max_support,
        seed,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        levels = _fit_levels(data, seq, dims, cfg, single)
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    train_error = _composed_error(levels, data)
    meta: dict[str, Any] = {
        "model": model,
        "kernel": kernel if model == "kernel" else "",
        "regularizer": regularizer,
        "metric": metric,
        "alpha_mode": alpha_mode,
        "lam": chosen_lam,
        "alpha": chosen_alpha,
        "single": single,
        "lam_rule": selection.get("rule", "given"),
        "train_error": train_error,
        "created_utc": str(demos._f.attrs.get("created_utc", "")),
        "demos_sha256": _file_sha256(demos.path),
        "preset_name": preset.name,
        "robot_mjcf": demos.robot_mjcf,
        "robot_scene": demos.scene_mjcf,
        "robot_preset": demos.preset_text,
        "mjcf_name": demos.mjcf_name,
        "selection": selection,
    }
    return PrioritizedLaw(
        order=seq,
        primitives=dims,
        levels=levels,
        q0=np.asarray(demos.teacher["q0"], dtype=np.float64),
        kp=np.asarray(demos.teacher["kp_null"], dtype=np.float64),
        kd=np.asarray(demos.teacher["kd_null"], dtype=np.float64),
        robot_sha256=demos.robot_sha256,
        meta=meta,
    )


def _grid(
    values: Sequence[float] | None, default: Sequence[float], name: str, *, positive: bool
) -> list[float]:
    out = [float(x) for x in (default if values is None else list(values))]
    ok = out and all(np.isfinite(x) and (x > 0 if positive else x >= 0) for x in out)
    if not ok:
        valid = "finite numbers > 0" if positive else "finite numbers ≥ 0"
        raise InvalidParameterError(name, "fit_law", f"a non-empty list of {valid}", values)
    return out


def _cross_validate(
    data: dict[str, PrimitiveData],
    order: tuple[str, ...],
    dims: dict[str, int],
    cfg: _Settings,
    single: bool,
    folds: int,
) -> float:
    """Mean held-out composed-law error over k folds of the recorded variants."""
    errs = []
    for f in range(folds):
        train = {n: d.subset(d.variant % folds != f) for n, d in data.items()}
        test = {n: d.subset(d.variant % folds == f) for n, d in data.items()}
        if any(t.n == 0 for t in test.values()) or any(t.n == 0 for t in train.values()):
            continue
        levels = _fit_levels(train, order, dims, cfg, single)
        errs.append(_composed_error(levels, test))
    if len(errs) < folds:
        warnings.warn(
            f"only {len(errs)} of {folds} folds could be held out (a primitive has fewer than "
            f"{folds} variants); record longer demonstrations or use fewer folds",
            RuntimeWarning,
            stacklevel=3,
        )
    if not errs:
        raise FitError(
            f"too few variants for {folds}-fold cross-validation; record longer or use fewer folds"
        )
    return float(np.mean(errs))
