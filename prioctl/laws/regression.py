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
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_array, check_consistent_length, check_is_fitted

try:  # scikit-learn ≥ 1.6
    from sklearn.utils.validation import validate_data
except ImportError:  # pragma: no cover - older scikit-learn
    validate_data = None

from prioctl.errors import InvalidParameterError, PrioctlError
from prioctl.laws.cholesky import (
    NotPositiveDefiniteError,
    NumericalWarning,
    blas_single_thread,
    check_memory,
    cho_factor_inplace,
    cho_solve_checked,
    cho_solve_inplace,
    normal_equations,
    ridge_from_normal,
    svd_ridge,
)
from prioctl.laws.kernels import KERNEL_NAMES, Kernel, median_bandwidth

FloatArray = NDArray[np.float64]

REGULARIZERS: tuple[str, ...] = ("rwr", "crkr")
"""``rwr``: λW⁻¹ (Woodbury form of Eq. (RWR)); ``crkr``: λ diag(c) (cost form, Eq. (kernel))."""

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
        bandwidth = _check_kernel_params(self, owner)
        Xa, Y, w, one_d = _validate_fit(self, X, y, sample_weight)
        reg, keep = _regularization(self.regularizer, lam, w, sample_cost, owner)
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


class NystroemKernelRidge(WeightedKernelRidge):
    """:class:`WeightedKernelRidge` on M Nyström features of its kernel (Williams & Seeger,
    NIPS 2001): O(n M²) to fit instead of O(n³), and M kernel evaluations per prediction.

    The exact estimator solves ``A = (K + λ diag(r))⁻¹ U``, the dual of the weighted ridge
    ``min_f Σ_t ω_t ‖f(s_t) − u_t‖² + λ ‖f‖²_H`` with ω_t = 1/r_t (``rwr``: r = 1/w, so ω = w;
    ``crkr``: r = c, so ω = 1/c, floored as the linear model's ``crkr`` weights).  Here f is
    restricted to the span of the kernel at M landmarks L (a seeded uniform choice among the
    samples of weight > 0; all of them when M is their number): f(s) = k(s, L) β.  With
    ``K_LL = V Λ Vᵀ`` and the projection ``P = V_r Λ_r^(−½)`` (eigenvalues above
    ε·λ_max kept, r ≤ M of them), the features ``F = K_nL P`` turn the problem into the
    ridge ``w = (Fᵀ Ω F + λ I)⁻¹ Fᵀ Ω U`` (r × r, accumulated over blocks of rows: the n × M
    matrix is never held) and ``β = P w``.  With every sample a landmark and K of full
    rank, β equals the exact A (push-through identity); with the linear kernel and M ≥ d
    landmarks spanning the features, the law equals :class:`WeightedRidge`'s.

    Args:
        kernel: as :class:`WeightedKernelRidge`.
        bandwidth: as :class:`WeightedKernelRidge` (the median heuristic runs on every
            sample of weight > 0, as the exact fit's does, so both use the same bandwidth on
            the same data).
        lam: as :class:`WeightedKernelRidge`.
        regularizer: as :class:`WeightedKernelRidge`.
        n_components: M ≥ 1 landmarks; more than the samples of weight > 0 is clipped to
            them (``n_components_`` is the number used).
        random_state: seed or generator of the landmark choice and the median heuristic's
            subsample.

    Attributes:
        dual_coef_: β = P w, (M, k): the law evaluates k(s, L) β like an exact kernel level.
        support_: the landmarks L, (M, d).
        support_indices_: their rows in the fitted X (sorted), (M,).
        projection_: P, (M, r).
        feature_coef_: w, (r, k), the ridge coefficients of the features F = k(s, L) P.
        n_components_: M used.
        rank_: r, the eigenvalues of K_LL kept.
        bandwidth_, jitter_ (always 0.0), n_features_in_: as :class:`WeightedKernelRidge`.
    """

    projection_: FloatArray
    feature_coef_: FloatArray
    n_components_: int
    rank_: int

    def __init__(
        self,
        kernel: str = "rbf",
        bandwidth: float | None = None,
        lam: float = 1e-6,
        regularizer: str = "rwr",
        n_components: int = 100,
        random_state: int | np.random.Generator | None = 0,
    ) -> None:
        super().__init__(
            kernel=kernel,
            bandwidth=bandwidth,
            lam=lam,
            regularizer=regularizer,
            random_state=random_state,
        )
        self.n_components = n_components

    def fit(
        self,
        X: ArrayLike,
        y: ArrayLike,
        sample_weight: ArrayLike | None = None,
        sample_cost: ArrayLike | None = None,
        *,
        memo: NystroemMemo | None = None,
    ) -> Self:
        """Fit β on ``X`` (n, d), ``y`` (n,) or (n, k) (arguments as the exact fit).

        Args:
            X: as :meth:`WeightedKernelRidge.fit`.
            y: as :meth:`WeightedKernelRidge.fit`.
            sample_weight: as :meth:`WeightedKernelRidge.fit`.
            sample_cost: as :meth:`WeightedKernelRidge.fit`.
            memo: what fits of the same level at other λ formed (:class:`NystroemMemo`):
                P when the landmarks and the bandwidth are the same, FᵀΩF and FᵀΩU when
                the support, its weights and its targets are the same too; updated with
                what this fit forms.  The result is the one without it, to the bit.

        Returns:
            self.
        """
        owner = type(self).__name__
        lam = _check_lam(self.lam, owner)
        bandwidth = _check_kernel_params(self, owner)
        m_req = self.n_components
        if not (isinstance(m_req, numbers.Integral) and not isinstance(m_req, bool)) or m_req < 1:
            raise InvalidParameterError("n_components", owner, "an integer ≥ 1", m_req)
        Xa, Y, w, one_d = _validate_fit(self, X, y, sample_weight)
        _, keep = _regularization(self.regularizer, lam, w, sample_cost, owner)
        idx = np.flatnonzero(keep)  # (n_s,) samples in the objective
        S = np.ascontiguousarray(Xa[idx])  # (n_s, d)
        U = np.ascontiguousarray(Y[idx])  # (n_s, k)
        if self.regularizer == "crkr":
            # ω = 1/c, scaled by c_max with λ (the same minimizer): ω ∈ [1, 1e12], no
            # overflow for tiny costs; all costs 0 is the exact fit's D = 0 (no ridge)
            c = _vector(sample_cost, w.shape[0], "sample_cost", f"{owner}.fit")[idx]
            cmax = float(np.max(c))
            omega = cmax / np.maximum(c, 1e-12 * cmax) if cmax > 0 else np.ones_like(c)
            lam *= cmax
        else:
            omega = w[idx]
        if bandwidth is not None:
            bw = bandwidth
        elif self.kernel == "linear":
            bw = 1.0
        else:
            bw = median_bandwidth(S, self.random_state)
        n_s = S.shape[0]
        m = min(int(m_req), n_s)
        if m == n_s:
            lm = np.arange(n_s)
        else:
            rng = np.random.default_rng(self.random_state)
            lm = np.sort(rng.choice(n_s, size=m, replace=False))
        _check_nystroem_memory(m, S.shape[1], U.shape[1], owner)
        kern = Kernel(self.kernel, bw)
        L = np.ascontiguousarray(S[lm])  # (M, d)
        # every factorization on one thread: OpenBLAS's threads were 10x slower with the
        # other core busy (eigh of 500 x 500: 1.0 s against 0.1 s), and unsafe at large
        # orders (prioctl.laws.cholesky); the O(n M²) part runs on our own threads
        with blas_single_thread():
            if memo is None:
                P = _nystroem_projection(kern, L)  # (M, r)
                A, B = _nystroem_normal(kern, S, L, P, omega, U)  # FᵀΩF (r, r), FᵀΩU (r, k)
            else:
                P = memo.projection(kern, L)
                A, B = memo.normal(kern, S, L, P, omega, U)
                A = A.copy()  # the memo's stays without λ
            A.flat[:: A.shape[0] + 1] += lam
            coef = _sym_solve(A, B, lam)  # w (r, k)
            self.dual_coef_ = P @ coef  # β (M, k)
        self.support_ = L
        self.support_indices_ = idx[lm]
        self.projection_ = P
        self.feature_coef_ = coef
        self.n_components_ = m
        self.rank_ = int(P.shape[1])
        self.bandwidth_ = float(bw)
        self.jitter_ = 0.0
        self._one_d = one_d
        return self


class NystroemMemo:
    """The parts of :meth:`NystroemKernelRidge.fit` that no λ changes, for the fits of one
    level over a λ sweep (``prioctl.laws.fit`` keeps one per level and fold).

    With ``rwr`` the weighted ridge on the Nyström features F = k(S, L) P is
    ``w = (FᵀΩF + λI)⁻¹FᵀΩU``: the projection P depends on the landmarks L and the kernel
    only, and FᵀΩF, FᵀΩU on the support S, its weights Ω and targets U too, not on λ
    (``crkr``: ω = c_max/c and λ c_max, the same).  For the lowest level of an order
    (and the single model) all of them are the same at every λ: each further λ costs one
    r × r solve.  Above it the weights change with λ (through the offsets of the levels
    below), so only P is reused.  Every reuse is checked on the inputs' values (exact
    equality), so a reused part is the part this fit would form, bit for bit.

    The median-heuristic bandwidth of the level's support rows (formed in
    ``prioctl.laws.fit``) is kept the same way.

    Attributes:
        formed, reused: counts per part (``"projection"``, ``"normal"``, ``"bandwidth"``).
    """

    def __init__(self) -> None:
        self._projection: tuple[str, float, FloatArray, FloatArray] | None = None
        self._normal: (
            tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray] | None
        ) = None
        self._bandwidth: tuple[FloatArray, int, float] | None = None
        self.formed: dict[str, int] = {"projection": 0, "normal": 0, "bandwidth": 0}
        self.reused: dict[str, int] = {"projection": 0, "normal": 0, "bandwidth": 0}

    def projection(self, kern: Kernel, L: FloatArray) -> FloatArray:
        """:func:`_nystroem_projection` of the landmarks ``L``, or the kept one for them."""
        p = self._projection
        if (
            p is not None
            and p[0] == kern.name
            and p[1] == kern.bandwidth
            and np.array_equal(p[2], L)
        ):
            self.reused["projection"] += 1
            return p[3]
        P = _nystroem_projection(kern, L)
        self._projection = (kern.name, float(kern.bandwidth), L, P)
        self.formed["projection"] += 1
        return P

    def normal(
        self,
        kern: Kernel,
        S: FloatArray,
        L: FloatArray,
        P: FloatArray,
        omega: FloatArray,
        U: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """:func:`_nystroem_normal` (FᵀΩF, FᵀΩU), or the kept one for the same inputs (the
        caller adds λ to a copy)."""
        q = self._normal
        if (
            q is not None
            and q[0] is P  # the projection kept above: the same kernel and landmarks
            and np.array_equal(q[1], S)
            and np.array_equal(q[2], omega)
            and np.array_equal(q[3], U)
        ):
            self.reused["normal"] += 1
            return q[4], q[5]
        A, B = _nystroem_normal(kern, S, L, P, omega, U)
        self._normal = (P, S, omega, U, A, B)
        self.formed["normal"] += 1
        return A, B

    def median_bandwidth(self, S: FloatArray, seed: int) -> float:
        """:func:`~prioctl.laws.kernels.median_bandwidth` of ``S`` with ``seed``, or the kept
        one for the same rows."""
        b = self._bandwidth
        if b is not None and b[1] == seed and np.array_equal(b[0], S):
            self.reused["bandwidth"] += 1
            return b[2]
        bw = float(median_bandwidth(S, seed))
        self._bandwidth = (S, seed, bw)
        self.formed["bandwidth"] += 1
        return bw


NYSTROEM_EIG_CUT = 1.0
"""Eigenvalues of K_LL kept by the Nyström projection: above this × ε × λ_max (the rounding
level of the eigendecomposition).  Demonstrations sampled at 500 Hz are smooth, so K_LL is
numerically of low rank (about 100 of 750 eigenvalues survive); a cut at M·ε·λ_max, as a
pseudo-inverse would use, dropped directions the exact law still uses at small λ."""

NYSTROEM_STREAMS = 2
"""Partial sums of FᵀΩF accumulated side by side (one thread each), whatever the number of
CPUs: blocks of rows are dealt to them in turn and the partial sums added in a fixed order,
so the same data give the same bits on every machine."""

NYSTROEM_BLOCK_ROWS = 4096
"""Rows of F = k(S, L) P formed at a time by one stream."""


def _check_nystroem_memory(m: int, d: int, k: int, owner: str) -> None:
    """Refuse, before allocating, a Nyström fit whose M × M matrices do not fit."""
    from prioctl.laws.cholesky import MEMORY_FRACTION, MemoryBudgetError, available_memory_bytes

    # K_LL and its eigenvectors, P, FᵀΩF and one partial sum per stream; two blocks of rows
    # (n_rows × M) per stream; the data are the caller's
    estimate = 8 * m * m * (4 + NYSTROEM_STREAMS) + 8 * NYSTROEM_STREAMS * 2 * (
        NYSTROEM_BLOCK_ROWS * m
    )
    avail = available_memory_bytes()
    if estimate > MEMORY_FRACTION * avail:
        raise MemoryBudgetError(
            f"{owner}.fit (M = {m} landmarks)", m, estimate, avail, MEMORY_FRACTION
        )


def _nystroem_projection(kern: Kernel, L: FloatArray) -> FloatArray:
    """P = V_r Λ_r^(−½) of K_LL = V Λ Vᵀ, eigenvalues above ε·λ_max (the pseudo-inverse
    square root: k(s, L) P are features whose inner products are the Nyström kernel)."""
    m = L.shape[0]
    K = kern(L)  # (M, M)
    mu, V = linalg.eigh(K, overwrite_a=True, check_finite=False, driver="evr")
    top = float(mu[-1]) if mu.size else 0.0
    cut = NYSTROEM_EIG_CUT * np.finfo(np.float64).eps * max(top, 0.0)
    kept = mu > cut
    if not kept.any():
        raise NotPositiveDefiniteError(m, 1, 0.0)
    P: FloatArray = np.ascontiguousarray(V[:, kept] / np.sqrt(mu[kept]))
    return P


def _nystroem_normal(
    kern: Kernel,
    S: FloatArray,
    L: FloatArray,
    P: FloatArray,
    omega: FloatArray,
    U: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """FᵀΩF (r, r) and FᵀΩU (r, k) for F = k(S, L) P, over blocks of rows of S."""
    from concurrent.futures import ThreadPoolExecutor

    from prioctl.laws.cholesky import default_workers

    n = S.shape[0]
    r, k = P.shape[1], U.shape[1]
    starts = list(range(0, n, NYSTROEM_BLOCK_ROWS))

    def stream(j: int) -> tuple[FloatArray, FloatArray]:
        A = np.zeros((r, r))
        B = np.zeros((r, k))
        for i in starts[j::NYSTROEM_STREAMS]:
            sl = slice(i, i + NYSTROEM_BLOCK_ROWS)
            sw = np.sqrt(omega[sl])[:, None]
            G = kern(S[sl], L, workers=1) @ P  # F, (b, r)
            G *= sw  # Ω^½ F
            A += G.T @ G  # one symmetric rank-b update (BLAS syrk)
            B += G.T @ (U[sl] * sw)
        return A, B

    with blas_single_thread():  # one thread per stream
        if default_workers() > 1 and len(starts) > 1:
            with ThreadPoolExecutor(max_workers=NYSTROEM_STREAMS) as pool:
                parts = list(pool.map(stream, range(NYSTROEM_STREAMS)))
        else:
            parts = [stream(j) for j in range(NYSTROEM_STREAMS)]
    A, B = parts[0]
    for Aj, Bj in parts[1:]:
        A += Aj
        B += Bj
    A = 0.5 * (A + A.T)  # symmetric to the last bit
    return A, B


def _sym_solve(A: FloatArray, B: FloatArray, lam: float) -> FloatArray:
    """Solve A X = B for a symmetric positive semi-definite A (the ridge's normal matrix,
    λ already on its diagonal): Cholesky, else (singular or badly conditioned) the
    eigendecomposition's pseudo-inverse with a :class:`NumericalWarning`."""
    r = A.shape[0]
    X, reason = cho_solve_checked(A, B)
    if X is not None:
        return X
    if reason == "overflow":
        raise NonFiniteInputError("the Nyström normal matrix", 0, "NystroemKernelRidge.fit")
    warnings.warn(
        f"The {r}×{r} Nyström normal matrix FᵀΩF + λI is {reason} (λ = {lam:g}); solving by "
        "its eigendecomposition (pseudo-inverse).",
        NumericalWarning,
        stacklevel=3,
    )
    mu, V = linalg.eigh(A, check_finite=False)
    cut = r * np.finfo(np.float64).eps * max(float(mu[-1]), 0.0)
    inv = np.where(mu > cut, 1.0 / np.where(mu > cut, mu, 1.0), 0.0)
    X2: FloatArray = V @ (inv[:, None] * (V.T @ B))
    return X2


# --- shared by the exact and the Nyström kernel ridge --------------------------------------


def _check_kernel_params(est: Any, owner: str) -> float | None:
    """Validate ``kernel``, ``regularizer`` and ``bandwidth`` of a kernel estimator; the
    bandwidth (None: the median heuristic)."""
    if not isinstance(est.kernel, str) or est.kernel not in KERNEL_NAMES:
        valid = "a str among {" + ", ".join(repr(k) for k in KERNEL_NAMES) + "}"
        raise InvalidParameterError("kernel", owner, valid, est.kernel)
    if est.regularizer not in REGULARIZERS:
        valid = "a str among {" + ", ".join(repr(r) for r in REGULARIZERS) + "}"
        raise InvalidParameterError("regularizer", owner, valid, est.regularizer)
    bandwidth = est.bandwidth
    if bandwidth is not None and not (
        _is_real(bandwidth) and math.isfinite(bandwidth) and bandwidth > 0
    ):
        raise InvalidParameterError("bandwidth", owner, "a float > 0 or None", bandwidth)
    return None if bandwidth is None else float(bandwidth)


def _regularization(
    regularizer: str,
    lam: float,
    w: FloatArray,
    sample_cost: ArrayLike | None,
    owner: str,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The diagonal D = λ r of the dual system (K + D) per sample, r = 1/w (``rwr``) or the
    cost c (``crkr``), and the samples kept in the support (w > 0 and D finite)."""
    n = w.shape[0]
    if regularizer == "crkr":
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
    return np.asarray(reg, dtype=np.float64), keep


# --- solving ----------------------------------------------------------------------------


def _ridge_solve(Xw: FloatArray, Yw: FloatArray, lam: float) -> FloatArray:
    """θ (d, k) minimizing ‖Xw θ − Yw‖² + λ‖θ‖² (Xw = W^½Φ (n, d), Yw = W^½U (n, k)):
    the normal equations of Eq. (RWR) (:func:`~prioctl.laws.cholesky.normal_equations`)
    solved by Cholesky, or by the SVD of ``Xw`` when they are ill-conditioned
    (:func:`~prioctl.laws.cholesky.ridge_from_normal`)."""
    A, B = normal_equations(Xw, Yw)  # ΦᵀWΦ (d, d), ΦᵀWU (d, k)
    return ridge_from_normal(A, B, lam, lambda: (Xw, Yw), stacklevel=3)


_svd_ridge = svd_ridge  # the ridge from the SVD of W^½Φ (prioctl.laws.cholesky)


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
