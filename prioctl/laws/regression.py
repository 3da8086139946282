"""The per-level regressions of the prioritized law (Sect. III, Algorithm 1).

Two scikit-learn-compatible estimators, one per model of a level:

- :class:`WeightedRidge`, the reward-weighted linear regression of Eq. (RWR),
  ``θ = (ΦᵀWΦ + λI)⁻¹ΦᵀWU``;
- :class:`WeightedKernelRidge`, its kernelized (Woodbury) form of Eq. (kernel),
  ``u(s) = k(s)ᵀ(K + λW⁻¹)⁻¹U``, or the paper's cost form ``k(s)ᵀ(K + λ diag(c))⁻¹U``
  (CrKR).  With the linear kernel ``k(s) = Φφ(s)`` and the ``rwr`` regularizer it is
  exactly the linear law, because ``(ΦᵀWΦ + λI)⁻¹ΦᵀW = Φᵀ(ΦΦᵀ + λW⁻¹)⁻¹``.

Neither fits an intercept: the features of a level carry a constant column
(φ = [ẍ, q̇, q, 1]).  Both accept one target (y of shape (n,)) or several ((n, k)).
Numerically hard data never raises: a singular or badly conditioned system is solved by
a stabler fallback with a :class:`NumericalWarning`.  This module imports scikit-learn and
is imported by the fitting code only.
"""

from __future__ import annotations

import math
import numbers
import warnings
from typing import Any, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg
from scipy.linalg import lapack
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_array, check_consistent_length, check_is_fitted

try:  # scikit-learn ≥ 1.6
    from sklearn.utils.validation import validate_data
except ImportError:  # pragma: no cover - older scikit-learn
    validate_data = None

from prioctl.errors import InvalidParameterError, PrioctlError
from prioctl.laws.cholesky import (
    NumericalWarning,
    check_memory,
    cho_factor_inplace,
    cho_solve_inplace,
)
from prioctl.laws.kernels import KERNEL_NAMES, Kernel, median_bandwidth

FloatArray = NDArray[np.float64]

REGULARIZERS: tuple[str, ...] = ("rwr", "crkr")
"""``rwr``: λW⁻¹ (Woodbury form of Eq. (RWR)); ``crkr``: λ diag(c) (cost form, Eq. (kernel))."""

RCOND_MIN = 1e-10
"""Reciprocal condition number of the normal matrix below which the SVD solves instead."""

PREDICT_BLOCK_BYTES = 16 * 2**20
"""Size of the block of kernel rows formed at a time by ``predict`` [bytes]."""


class NonFiniteInputError(PrioctlError, ValueError):
    """An input array holds NaN or inf."""

    def __init__(self, what: str, row: int, where: str) -> None:
        self.what = what
        self.row = row
        super().__init__(
            f"{what} contains NaN or inf at row {row} (the first such row), in {where}; "
            "remove or repair those samples."
        )


class SampleWeightError(PrioctlError, ValueError):
    """Sample weights (or costs) that are negative, or all zero."""


class WeightedRidge(RegressorMixin, BaseEstimator):  # type: ignore[misc]
    """Reward-weighted ridge regression, Eq. (RWR): ``θ = (ΦᵀWΦ + λI)⁻¹ΦᵀWU``.

    The normal matrix (d, d) is factored by Cholesky.  When that fails or its reciprocal
    condition number is below :data:`RCOND_MIN` (duplicated or collinear features, λ = 0
    with fewer informative samples than features), the problem is solved instead from the
    SVD of ``W^½Φ`` with a :class:`NumericalWarning`: the same ridge solution, and for
    λ = 0 the minimum-norm least-squares one.  Samples of weight 0 do not contribute.

    Args:
        lam: ridge factor λ ≥ 0 (in units of weight × feature²).

    Attributes:
        coef_: θᵀ, (k, d) for k > 1 targets, (d,) for one (y (n,) or (n, 1)), as
            scikit-learn's ``Ridge`` (whose ``predict`` then gives (n,) as well).
        n_features_in_: d.
    """

    def __init__(self, lam: float = 1e-6) -> None:
        self.lam = lam

    def fit(self, X: ArrayLike, y: ArrayLike, sample_weight: ArrayLike | None = None) -> Self:
        """Fit θ on features ``X`` (n, d), targets ``y`` (n,) or (n, k), weights (n,).

        Returns:
            self.
        """
        owner = type(self).__name__
        lam = _check_lam(self.lam, owner)
        Xa, Y, w, _ = _validate_fit(self, X, y, sample_weight)
        sw = np.sqrt(w)  # (n,)
        Xw = Xa * sw[:, None]  # W^½Φ, (n, d)
        Yw = Y * sw[:, None]  # W^½U, (n, k)
        theta = _ridge_solve(Xw, Yw, lam)  # (d, k)
        # as scikit-learn's Ridge: (d,) for one target (y (n,) or (n, 1)), else (k, d)
        self.coef_ = theta[:, 0].copy() if theta.shape[1] == 1 else np.ascontiguousarray(theta.T)
        return self

    def predict(self, X: ArrayLike) -> FloatArray:
        """``φ(s)ᵀθ`` for feature rows ``X`` (n, d): (n,) for one target, else (n, k)."""
        check_is_fitted(self, "coef_")
        Xa = _validate_predict(self, X)
        out: FloatArray = Xa @ self.coef_.T
        return out

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        return tags


class WeightedKernelRidge(RegressorMixin, BaseEstimator):  # type: ignore[misc]
    """Kernelized reward-weighted regression, Eq. (kernel), in its Woodbury dual form.

    ``u(s) = k(s)ᵀ A`` with the dual coefficients ``A = (K + D)⁻¹ U`` (n_support, k) and

    - ``regularizer="rwr"``: ``D = λ W⁻¹``, the Woodbury form of Eq. (RWR).  A sample of
      weight 0 has infinite regularization, i.e. no influence: it is dropped from the
      support set.  With ``kernel="linear"`` this is exactly :class:`WeightedRidge`.
    - ``regularizer="crkr"``: ``D = λ diag(c)`` with the per-sample costs
      ``c_t = ũ_tᵀ N ũ_t`` passed to ``fit`` as ``sample_cost`` (required), the paper's
      ``W_U`` of Eq. (kernel) (cost-regularized kernel regression).  Weights then only
      select the support (weight 0 → dropped); their positive values are not used.

    ``K + D`` is factored in place by :mod:`prioctl.laws.cholesky` (after a memory check,
    which refuses a kernel matrix that does not fit); a matrix that is not numerically
    positive definite (λ = 0 with duplicated samples) gets a small diagonal jitter with a
    :class:`NumericalWarning`.

    Args:
        kernel: ``"linear"``, ``"rbf"`` or ``"linear+rbf"`` (:mod:`prioctl.laws.kernels`).
        bandwidth: RBF bandwidth b > 0 [feature units]; None: the median heuristic on the
            support features.
        lam: regularization λ ≥ 0.
        regularizer: ``"rwr"`` or ``"crkr"``.
        random_state: seed or generator of the median heuristic's subsample (it matters
            only above 2000 support samples); the default 0 makes fits reproducible.

    Attributes:
        dual_coef_: A, (n_support, k) (k = 1 for a 1-D y).
        support_: the support features, (n_support, d).
        support_indices_: their rows in the fitted X, (n_support,).
        bandwidth_: the bandwidth used (the given one, or the median heuristic's; 1.0 and
            unused for the linear kernel when none is given).
        jitter_: the diagonal jitter the factorization needed (0.0 normally).
        n_features_in_: d.
    """

    def __init__(
        self,
        kernel: str = "rbf",
        bandwidth: float | None = None,
        lam: float = 1e-6,
        regularizer: str = "rwr",
        random_state: int | np.random.Generator | None = 0,
    ) -> None:
        self.kernel = kernel
        self.bandwidth = bandwidth
        self.lam = lam
        self.regularizer = regularizer
        self.random_state = random_state

    def fit(
        self,
        X: ArrayLike,
        y: ArrayLike,
        sample_weight: ArrayLike | None = None,
        sample_cost: ArrayLike | None = None,
    ) -> Self:
        """Fit the dual coefficients on ``X`` (n, d), ``y`` (n,) or (n, k).

        Args:
            X: features.
            y: targets.
            sample_weight: w (n,) ≥ 0, not all 0; None: all 1.
            sample_cost: c (n,) ≥ 0, for ``regularizer="crkr"`` only (required there).

        Returns:
            self.
        """
        owner = type(self).__name__
        lam = _check_lam(self.lam, owner)
        if not isinstance(self.kernel, str) or self.kernel not in KERNEL_NAMES:
            valid = "a str among {" + ", ".join(repr(k) for k in KERNEL_NAMES) + "}"
            raise InvalidParameterError("kernel", owner, valid, self.kernel)
        if self.regularizer not in REGULARIZERS:
            valid = "a str among {" + ", ".join(repr(r) for r in REGULARIZERS) + "}"
            raise InvalidParameterError("regularizer", owner, valid, self.regularizer)
        bandwidth = self.bandwidth
        if bandwidth is not None and not (
            _is_real(bandwidth) and math.isfinite(bandwidth) and bandwidth > 0
        ):
            raise InvalidParameterError("bandwidth", owner, "a float > 0 or None", bandwidth)
        Xa, Y, w, one_d = _validate_fit(self, X, y, sample_weight)
        n = Xa.shape[0]
        if self.regularizer == "crkr":
            if sample_cost is None:
                raise InvalidParameterError(
                    "sample_cost", f"{owner}.fit", "an array of n costs ≥ 0 for 'crkr'", None
                )
            cost = _vector(sample_cost, n, "sample_cost", f"{owner}.fit")
            if np.any(cost < 0):
                raise SampleWeightError(
                    f"sample_cost must be ≥ 0; row {int(np.argmax(cost < 0))} is negative."
                )
            with np.errstate(over="ignore"):
                reg = lam * cost  # λ c_t, (n,)
        else:
            if sample_cost is not None:
                raise InvalidParameterError(
                    "sample_cost", f"{owner}.fit", "None for regularizer='rwr'", "an array"
                )
            with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
                reg = lam / w  # λ / w_t, (n,); w_t = 0: infinite
            if lam == 0.0:
                reg = np.zeros(n)
        keep = (w > 0) & np.isfinite(reg)  # rows in the support set
        if not keep.any():
            raise SampleWeightError(
                f"No sample has a finite regularization λ/w in {owner}.fit (all weights "
                "underflow); use larger weights or a smaller lam."
            )
        idx = np.flatnonzero(keep)  # (n_s,)
        S = np.ascontiguousarray(Xa[idx])  # (n_s, d)
        U = np.asfortranarray(Y[idx])  # (n_s, k)
        if bandwidth is not None:
            bw = float(bandwidth)
        elif self.kernel == "linear":
            bw = 1.0
        else:
            bw = median_bandwidth(S, self.random_state)
        kern = Kernel(self.kernel, bw)
        n_s = S.shape[0]
        check_memory(n_s, S.shape[1], U.shape[1], what=f"{owner}.fit")
        K = np.empty((n_s, n_s))  # the only n_s × n_s array; its upper triangle is used
        diag = reg[idx]  # D, (n_s,)

        def fill() -> None:  # K + D in the triangle the factorization reads
            kern(S, out=K, upper=True)
            K.flat[:: n_s + 1] += diag

        fill()
        factor = cho_factor_inplace(K, refill=fill)
        dual = cho_solve_inplace(factor, U)  # (K + D)⁻¹ U, (n_s, k)
        jitter = factor.jitter
        del factor  # K (n_s × n_s) is freed when fit returns
        self.dual_coef_ = dual
        self.support_ = S
        self.support_indices_ = idx
        self.bandwidth_ = bw
        self.jitter_ = jitter
        self._one_d = one_d
        return self

    def predict(self, X: ArrayLike) -> FloatArray:
        """``k(s)ᵀA`` for feature rows ``X`` (n, d): (n,) or (n, k) like the fitted y."""
        check_is_fitted(self, "dual_coef_")
        Xa = _validate_predict(self, X)
        kern = Kernel(self.kernel, self.bandwidth_)
        n_s = self.support_.shape[0]
        out = np.empty((Xa.shape[0], self.dual_coef_.shape[1]))  # (n, k)
        rows = max(1, PREDICT_BLOCK_BYTES // (8 * n_s))
        for i in range(0, Xa.shape[0], rows):
            Kb = kern(Xa[i : i + rows], self.support_)  # (r, n_s)
            np.matmul(Kb, self.dual_coef_, out=out[i : i + rows])
        if self._one_d:
            return out[:, 0]
        return out

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        return tags


# --- solving ----------------------------------------------------------------------------


def _ridge_solve(Xw: FloatArray, Yw: FloatArray, lam: float) -> FloatArray:
    """θ (d, k) minimizing ‖Xw θ − Yw‖² + λ‖θ‖² (Xw = W^½Φ (n, d), Yw = W^½U (n, k))."""
    d = Xw.shape[1]
    A = Xw.T @ Xw  # ΦᵀWΦ, (d, d)
    A.flat[:: d + 1] += lam
    B = Xw.T @ Yw  # ΦᵀWU, (d, k)
    if np.isfinite(A).all():
        c, info = lapack.dpotrf(A, lower=1, clean=0)
        if info == 0:
            anorm = float(np.abs(A).sum(axis=0).max())  # 1-norm
            rcond, _ = lapack.dpocon(c, anorm, uplo="L")
            if rcond >= RCOND_MIN:
                theta, _ = lapack.dpotrs(c, B, lower=1)
                if np.isfinite(theta).all():
                    return np.asarray(theta)
        else:
            rcond = 0.0
        reason = f"reciprocal condition number {rcond:.2g}" if info == 0 else "singular"
    else:
        reason = "overflow"
    warnings.warn(
        f"The {d}×{d} normal matrix ΦᵀWΦ + λI is {reason} (λ = {lam:g}); solving by SVD"
        + (" (minimum-norm least squares)." if lam == 0 else "."),
        NumericalWarning,
        stacklevel=3,
    )
    return _svd_ridge(Xw, Yw, lam)


def _svd_ridge(Xw: FloatArray, Yw: FloatArray, lam: float) -> FloatArray:
    """The ridge (λ > 0) or minimum-norm (λ = 0) solution from the SVD of ``Xw``."""
    try:
        Us, s, Vt = linalg.svd(Xw, full_matrices=False, lapack_driver="gesdd")
    except linalg.LinAlgError:  # pragma: no cover - gesdd did not converge
        Us, s, Vt = linalg.svd(Xw, full_matrices=False, lapack_driver="gesvd")
    if lam > 0:
        f = s / (s * s + lam)  # (r,)
    else:
        cutoff = max(Xw.shape) * np.finfo(np.float64).eps * (s[0] if s.size else 0.0)
        f = np.zeros_like(s)
        big = s > cutoff
        f[big] = 1.0 / s[big]
    theta: FloatArray = Vt.T @ (f[:, None] * (Us.T @ Yw))  # (d, k)
    return theta


# --- validation -------------------------------------------------------------------------


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _check_lam(lam: object, owner: str) -> float:
    if not (_is_real(lam) and math.isfinite(float(lam)) and float(lam) >= 0):  # type: ignore[arg-type]
        raise InvalidParameterError("lam", owner, "a float in the range [0, inf)", lam)
    return float(lam)  # type: ignore[arg-type]


def _check_finite(A: FloatArray, what: str, where: str) -> None:
    ok = np.isfinite(A) if A.ndim == 1 else np.isfinite(A).all(axis=1)
    if not ok.all():
        raise NonFiniteInputError(what, int(np.argmin(ok)), where)


def _vector(v: ArrayLike, n: int, what: str, where: str) -> FloatArray:
    if isinstance(v, numbers.Number):
        return np.full(n, float(v))
    a = check_array(v, ensure_2d=False, dtype=np.float64, ensure_all_finite=False, input_name=what)
    if a.ndim != 1 or a.shape[0] != n:
        raise ValueError(f"{what} must have shape ({n},). Got {a.shape} instead.")
    _check_finite(a, what, where)
    return np.asarray(a, dtype=np.float64)


def _validate_fit(
    est: Any, X: ArrayLike, y: ArrayLike, sample_weight: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray, bool]:
    """Features (n, d), targets (n, k), weights (n,), and whether y was 1-D."""
    where = f"{type(est).__name__}.fit"
    if y is None:
        raise ValueError(f"{type(est).__name__} requires y to be passed, but the target y is None.")
    Xa = _validate_X(est, X, reset=True)
    Y = check_array(y, ensure_2d=False, dtype=np.float64, ensure_all_finite=False, input_name="y")
    if Y.ndim not in (1, 2):
        raise ValueError(f"y must be 1-D or 2-D. Got {Y.ndim}-D instead.")
    check_consistent_length(Xa, Y)
    one_d = Y.ndim == 1
    Y2 = Y[:, None] if one_d else Y  # (n, k)
    _check_finite(Xa, "X", where)
    _check_finite(Y2, "y", where)
    n = Xa.shape[0]
    w = np.ones(n) if sample_weight is None else _vector(sample_weight, n, "sample_weight", where)
    if np.any(w < 0):
        raise SampleWeightError(
            f"sample_weight must be ≥ 0; row {int(np.argmax(w < 0))} is negative."
        )
    if not np.any(w > 0):
        raise SampleWeightError(f"Every sample_weight is zero in {where}; nothing to fit.")
    return Xa, np.asarray(Y2, dtype=np.float64), w, one_d


def _validate_predict(est: Any, X: ArrayLike) -> FloatArray:
    Xa = _validate_X(est, X, reset=False)
    _check_finite(Xa, "X", f"{type(est).__name__}.predict")
    return Xa


def _validate_X(est: Any, X: ArrayLike, *, reset: bool) -> FloatArray:
    params: dict[str, Any] = {"dtype": np.float64, "ensure_all_finite": False}
    if validate_data is not None:
        Xa = validate_data(est, X, reset=reset, **params)
    else:  # pragma: no cover - scikit-learn < 1.6
        Xa = est._validate_data(X, reset=reset, **params)
    return np.asarray(Xa, dtype=np.float64)
