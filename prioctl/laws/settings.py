"""Every option of a fit, in one frozen value validated once (``fit``, ``search`` and the CLI
share it).

:class:`FitSettings` holds what Algorithm 1 needs besides the data and the order: the model
of a level, its regularizer, λ and α (or ``"auto"`` with the grids and the selection rule),
the metric N, the feature scaling and the seed.  ``fit_law(demos, order, settings)`` fits
with it; keyword arguments of ``fit_law`` override single fields
(``dataclasses.replace``), and every field is checked in ``__post_init__``, so a bad value
is refused before any data are read.  This module imports numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from prioctl.errors import InvalidParameterError, UnknownNameError

MODELS: tuple[str, ...] = ("linear", "kernel")
KERNELS: tuple[str, ...] = ("linear", "rbf", "linear+rbf")
REGULARIZERS: tuple[str, ...] = ("rwr", "crkr")
METRICS: tuple[str, ...] = ("identity", "inertia", "inverse-inertia")
ALPHA_MODES: tuple[str, ...] = ("relative", "absolute")
APPROXES: tuple[str, ...] = ("exact", "nystroem")
"""How a kernel level is solved: ``exact`` (the n × n dual system, O(n³)) or ``nystroem``
(a weighted ridge on M Nyström features of the same kernel, O(n M²); ``control()`` then
evaluates the kernel at M landmarks)."""

DEFAULT_COMPONENTS = 2000
"""Landmarks M of ``approx="nystroem"`` when ``components`` is not given (at most the
level's samples)."""

SCALINGS: tuple[str, ...] = ("shared", "whitened", "per-level", "none")
"""How features are scaled before the ridge penalty λ‖θ‖² acts on them.

- ``shared`` (default): the scaler of every level (and of the single model) comes from the
  union of all primitives' demonstrations: each column of the level's features
  [ẍ_j, q̇, q, 1] is standardized with the union's mean and standard deviation.  A joint that
  barely moves in one primitive's data keeps the scale it has over all of them, so λ
  restrains its coefficient instead of letting the level extrapolate on the others' states.
- ``whitened``: the same union, and then decorrelated with C^(-1/2), C the union's
  correlation matrix of the level's columns, so that the penalty is λ θᵀΣθ with Σ the
  union's covariance (a combination of joints that each move, but not together, is
  restrained too).  It has the lowest held-out task-space error of the four, but in closed
  loop it scored fewer hits than ``shared`` at the comparison level and the next harder one
  (``docs/study.md``); a likely reason: it trusts the directions in which the
  demonstrations vary little, and the closed loop leaves them.
- ``per-level``: each level standardized on its own primitive's data (prioctl 0.1's
  behaviour, files of format ``law/1``).  A joint that barely moves in primitive i's
  demonstrations is blown up to unit variance, λ no longer restrains it, and the level
  extrapolates wildly on the other primitives' states, where it is evaluated too.
- ``none``: raw features (λ in raw units).
"""

RULES: tuple[str, ...] = ("joint", "task", "task-priority")
"""Selection rules of ``lam="auto"`` / ``alpha="auto"`` (all on held-out variants):

- ``joint`` (default): the composed law's joint-space error ‖Σ_n Δu_n − (u − u₀)‖ / ‖u − u₀‖,
  averaged over primitives (prioctl 0.1's measure; its squares are now pooled over the
  folds instead of averaging the folds' ratios).  It sees what the law does in the null
  space of the tasks as well.
- ``task``: the composed law's task-space acceleration error ‖J_j u + J̇_j q̇ − ẍ_j‖, RMS over
  the held-out samples of primitive i, relative to the RMS of ẍ_j in primitive j's own
  demonstrations, averaged over every primitive i and task j.  Blind to the null space.
- ``task-priority``: the same, task j weighted by its rank (N for the highest priority,
  1 for the lowest).

Which is the default was decided in closed loop (``benchmarks/study_laws.py``,
``docs/study.md``): at the comparison level both chose equally well for the linear laws,
but for the kernel single model the task rule chose a nearly interpolating λ = 1e-5 whose
held-out task error was the lowest of the grid (0.056) while its null-space commands were
off (joint error 0.18 against 0.096 at λ = 1e-2); it scored 1.6 hits where λ = 1e-2 (the
joint rule's choice) scored 98.2 of 100.
"""

RULE_TEXT: dict[str, str] = {
    "task": "mean over primitives i and tasks j of the held-out task-space error "
    "RMS(J_j u + dJ_j qd - xdd_j) on primitive i's samples / RMS(xdd_j) in primitive j's",
    "task-priority": "the held-out task-space error of rule 'task', task j weighted by its "
    "rank (N for the highest priority ... 1 for the lowest)",
    "joint": "held-out joint-space error |sum du - (u - u0)| / |u - u0|, mean over primitives",
}

DEFAULT_LAM_GRID: tuple[float, ...] = tuple(float(x) for x in 10.0 ** np.arange(-6, 5))
"""λ candidates of ``lam="auto"``: 1e-6 … 1e4."""
DEFAULT_ALPHA_GRID: tuple[float, ...] = (0.1, 0.3, 1.0, 3.0, 10.0)
"""α candidates of ``alpha="auto"`` (relative α)."""

_OWNER = "FitSettings"


def _is_int(x: object) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def _is_real(x: object) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)


def _choice(name: str, value: object, valid: Sequence[str]) -> None:
    if value not in valid:
        raise UnknownNameError(name.replace("_", " "), value, valid, where=_OWNER)


def _grid(name: str, value: object, *, positive: bool) -> tuple[float, ...] | None:
    if value is None:
        return None
    valid = "finite numbers > 0" if positive else "finite numbers ≥ 0"
    try:
        out = tuple(float(x) for x in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise InvalidParameterError(name, _OWNER, f"a non-empty list of {valid}", value) from None
    ok = bool(out) and all(math.isfinite(x) and (x > 0 if positive else x >= 0) for x in out)
    if not ok:
        raise InvalidParameterError(name, _OWNER, f"a non-empty list of {valid}", value)
    return out


@dataclass(frozen=True)
class FitSettings:
    """How to fit a law (everything but the demonstrations and the order).

    Attributes:
        model: ``"linear"`` (Δu = φᵀθ, Eq. (RWR)) or ``"kernel"`` (Woodbury dual, Eq. (kernel)).
        kernel: ``"linear"``, ``"rbf"`` or ``"linear+rbf"`` (kernel model only).
        regularizer: ``"rwr"`` (K + λŴ⁻¹) or ``"crkr"`` (K + λ diag(ûᵀNû), the paper's W_U).
        lam: ridge λ ≥ 0 on the scaled features, or ``"auto"`` (chosen by ``rule``).
        alpha: α > 0 of the weights ŵ = exp(−α ûᵀNû), or ``"auto"``.
        alpha_mode: ``"relative"`` (α / mean(ûᵀNû) per level) or ``"absolute"``.
        metric: N: ``"identity"``, ``"inertia"`` (M(q)) or ``"inverse-inertia"``.
        single: fit the single model of Table I (one regression on the union, no hierarchy).
        scaling: feature scaling, one of :data:`SCALINGS` (default ``"shared"``).
        rule: selection rule of ``"auto"``, one of :data:`RULES` (default ``"joint"``).
        bandwidth: RBF bandwidth b > 0 in scaled units; None: the median heuristic.
        max_support: kernel levels train on at most this many samples (seeded subsample).
        approx: ``"exact"`` or ``"nystroem"`` (kernel model only, :data:`APPROXES`).
        components: Nyström landmarks M ≥ 1 per level, drawn uniformly without replacement
            from the level's samples with the seed (all of them when M equals their number);
            None: :data:`DEFAULT_COMPONENTS`, or the level's samples if fewer.
        folds: k ≥ 2 of the k-fold over recorded variants (selection and diagnostics).
        lam_grid, alpha_grid: candidates of ``"auto"`` (None: the defaults).
        seed: seed of every random choice (support subsample, Nyström landmarks, bandwidth
            heuristic).
    """

    model: str = "linear"
    kernel: str = "linear+rbf"
    regularizer: str = "rwr"
    lam: float | str = "auto"
    alpha: float | str = 1.0
    alpha_mode: str = "relative"
    metric: str = "identity"
    single: bool = False
    scaling: str = "shared"
    rule: str = "joint"
    bandwidth: float | None = None
    max_support: int | None = None
    approx: str = "exact"
    components: int | None = None
    folds: int = 5
    lam_grid: tuple[float, ...] | None = None
    alpha_grid: tuple[float, ...] | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        _choice("model", self.model, MODELS)
        _choice("kernel", self.kernel, KERNELS)
        _choice("regularizer", self.regularizer, REGULARIZERS)
        _choice("metric", self.metric, METRICS)
        _choice("alpha_mode", self.alpha_mode, ALPHA_MODES)
        _choice("scaling", self.scaling, SCALINGS)
        _choice("rule", self.rule, RULES)
        lam = self.lam
        if lam != "auto":
            if not (_is_real(lam) and math.isfinite(float(lam)) and float(lam) >= 0):
                raise InvalidParameterError("lam", _OWNER, "a number ≥ 0 or 'auto'", lam)
            object.__setattr__(self, "lam", float(lam))
        alpha = self.alpha
        if alpha != "auto":
            if not (_is_real(alpha) and math.isfinite(float(alpha)) and float(alpha) > 0):
                raise InvalidParameterError("alpha", _OWNER, "a number > 0 or 'auto'", alpha)
            object.__setattr__(self, "alpha", float(alpha))
        if not isinstance(self.single, bool | np.bool_):
            raise InvalidParameterError("single", _OWNER, "True or False", self.single)
        bw = self.bandwidth
        if bw is not None and not (_is_real(bw) and math.isfinite(float(bw)) and float(bw) > 0):
            raise InvalidParameterError("bandwidth", _OWNER, "a number > 0 or None", bw)
        ms = self.max_support
        if ms is not None and not (_is_int(ms) and int(ms) >= 1):
            raise InvalidParameterError("max_support", _OWNER, "an integer ≥ 1 or None", ms)
        _choice("approx", self.approx, APPROXES)
        nc = self.components
        if nc is not None and not (_is_int(nc) and int(nc) >= 1):
            raise InvalidParameterError("components", _OWNER, "an integer ≥ 1 or None", nc)
        if self.approx == "nystroem" and self.model != "kernel":
            raise InvalidParameterError(
                "approx",
                _OWNER,
                "'exact' for model='linear' (Nyström approximates a kernel: use "
                "model='kernel', --model kernel)",
                self.approx,
            )
        if nc is not None and self.approx != "nystroem":
            raise InvalidParameterError(
                "components",
                _OWNER,
                "None unless approx='nystroem' (--approx nystroem)",
                nc,
            )
        if not (_is_int(self.folds) and int(self.folds) >= 2):
            raise InvalidParameterError("folds", _OWNER, "an integer ≥ 2", self.folds)
        if not (_is_int(self.seed) and int(self.seed) >= 0):
            raise InvalidParameterError("seed", _OWNER, "an integer ≥ 0", self.seed)
        object.__setattr__(self, "lam_grid", _grid("lam_grid", self.lam_grid, positive=False))
        object.__setattr__(self, "alpha_grid", _grid("alpha_grid", self.alpha_grid, positive=True))

    @property
    def lam_candidates(self) -> tuple[float, ...]:
        """The λ values a fit tries: the grid for ``"auto"``, else the one given."""
        if self.lam == "auto":
            return self.lam_grid or DEFAULT_LAM_GRID
        return (float(self.lam),)

    @property
    def alpha_candidates(self) -> tuple[float, ...]:
        """The α values a fit tries: the grid for ``"auto"``, else the one given."""
        if self.alpha == "auto":
            return self.alpha_grid or DEFAULT_ALPHA_GRID
        return (float(self.alpha),)

    def replace(self, **changes: Any) -> FitSettings:
        """A copy with some fields changed (validated again); unknown names are refused."""
        import dataclasses

        names = {f.name for f in fields(self)}
        for key in changes:
            if key not in names:
                raise UnknownNameError("fit setting", key, sorted(names), where=_OWNER)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain values (for files, JSON and messages)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
