"""The per-level regressions (Eqs. (RWR), (kernel)), their kernels and the Cholesky solver.

Each estimator is held to an independent reference (scikit-learn's Ridge / KernelRidge, a
dense solve, scipy's Cholesky) on random data with a fixed seed and a stated tolerance.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
import scipy.linalg
from sklearn.exceptions import NotFittedError
from sklearn.kernel_ridge import KernelRidge
from sklearn.linear_model import Ridge
from sklearn.metrics.pairwise import linear_kernel, rbf_kernel
from sklearn.utils.estimator_checks import parametrize_with_checks

from prioctl.errors import InvalidParameterError, PrioctlError, UnknownNameError
from prioctl.laws.cholesky import (
    MemoryBudgetError,
    NotPositiveDefiniteError,
    NumericalWarning,
    check_memory,
    cho_factor_inplace,
    cho_solve_inplace,
    estimate_bytes,
)
from prioctl.laws.kernels import Kernel, median_bandwidth
from prioctl.laws.regression import (
    NonFiniteInputError,
    NystroemKernelRidge,
    SampleWeightError,
    WeightedKernelRidge,
    WeightedRidge,
)

RTOL = 1e-8  # agreement with the reference implementations (relative to the max entry)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _data(n: int = 120, d: int = 6, k: int = 3, seed: int = 0):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, d))
    Y = (
        X @ rng.standard_normal((d, k))
        + 0.3 * np.sin(3 * X[:, :1])
        + 0.1 * rng.standard_normal((n, k))
    )
    w = rng.uniform(0.05, 2.0, n)  # non-uniform weights
    Xt = rng.standard_normal((40, d))  # held-out rows
    return X, Y, w, Xt


# --- equality with the references ---------------------------------------------------------


@pytest.mark.parametrize("lam", [0.0, 1e-6, 1e-2, 1.0, 100.0])
@pytest.mark.parametrize("k", [None, 1, 3])
def test_weighted_ridge_equals_sklearn_ridge(lam: float, k: int | None) -> None:
    X, Y, w, Xt = _data(k=k or 1)
    y = Y[:, 0] if k is None else Y
    ours = WeightedRidge(lam=lam).fit(X, y, sample_weight=w)
    ref = Ridge(alpha=lam, fit_intercept=False, solver="cholesky").fit(X, y, sample_weight=w)
    assert ours.coef_.shape == ref.coef_.shape
    assert _rel(ours.coef_, ref.coef_) < RTOL
    assert ours.predict(Xt).shape == ref.predict(Xt).shape
    assert _rel(ours.predict(Xt), ref.predict(Xt)) < RTOL


# λ ≥ 1e-2 for the linear kernel: its dual K + λW⁻¹ has rank-d K, condition ~‖K‖ w_max/λ,
# so two correct solvers agree only to ~1e-7 at λ = 1e-6.
@pytest.mark.parametrize(
    ("kernel", "lam"),
    [("rbf", 1e-6), ("rbf", 1e-2), ("rbf", 1.0), ("linear", 1e-2), ("linear", 1.0)],
)
def test_weighted_kernel_ridge_equals_sklearn_kernel_ridge(kernel: str, lam: float) -> None:
    X, Y, w, Xt = _data()
    b = 1.7
    ours = WeightedKernelRidge(kernel=kernel, bandwidth=b, lam=lam).fit(X, Y, sample_weight=w)
    ref = KernelRidge(alpha=lam, kernel=kernel, gamma=1 / (2 * b**2))
    ref.fit(X, Y, sample_weight=w)
    assert _rel(ours.predict(Xt), ref.predict(Xt)) < RTOL
    assert _rel(ours.dual_coef_, ref.dual_coef_) < 1e-6  # dual: conditioning of K + λW⁻¹


def test_linear_plus_rbf_equals_kernel_ridge_on_a_precomputed_kernel() -> None:
    X, Y, w, Xt = _data()
    b, lam = 2.0, 1e-2
    gamma = 1 / (2 * b**2)

    def gram(A: np.ndarray, B: np.ndarray) -> np.ndarray:
        return linear_kernel(A, B) + rbf_kernel(A, B, gamma=gamma)

    ours = WeightedKernelRidge(kernel="linear+rbf", bandwidth=b, lam=lam)
    ours.fit(X, Y, sample_weight=w)
    ref = KernelRidge(alpha=lam, kernel="precomputed").fit(gram(X, X), Y, sample_weight=w)
    assert _rel(ours.predict(Xt), ref.predict(gram(Xt, X))) < RTOL


def test_woodbury_dual_equals_primal_for_the_linear_kernel() -> None:
    """(ΦᵀWΦ + λI)⁻¹ΦᵀW = Φᵀ(ΦΦᵀ + λW⁻¹)⁻¹: the linear-kernel rwr law is the linear law."""
    X, Y, w, Xt = _data(n=200)
    X[:, -1] = 1.0  # the constant feature of φ = [ẍ, q̇, q, 1]
    for lam in (1e-2, 1.0, 30.0):
        primal = WeightedRidge(lam=lam).fit(X, Y, sample_weight=w)
        dual = WeightedKernelRidge(kernel="linear", lam=lam).fit(X, Y, sample_weight=w)
        assert _rel(dual.predict(Xt), primal.predict(Xt)) < RTOL
        assert _rel(dual.support_.T @ dual.dual_coef_, primal.coef_.T) < RTOL  # θ = ΦᵀA


def test_crkr_equals_a_dense_solve_with_the_costs_on_the_diagonal() -> None:
    X, Y, _, Xt = _data()
    cost = np.random.default_rng(5).uniform(0.0, 3.0, X.shape[0])  # c_t = ũᵀNũ ≥ 0
    b, lam = 1.3, 0.5
    ours = WeightedKernelRidge(kernel="rbf", bandwidth=b, lam=lam, regularizer="crkr")
    ours.fit(X, Y, sample_cost=cost)
    K = rbf_kernel(X, X, gamma=1 / (2 * b**2))
    A = np.linalg.solve(K + lam * np.diag(cost), Y)  # (K + λ diag(c))⁻¹U
    assert _rel(ours.dual_coef_, A) < 1e-7
    assert _rel(ours.predict(Xt), rbf_kernel(Xt, X, gamma=1 / (2 * b**2)) @ A) < RTOL


def test_zero_weight_samples_leave_the_support_and_change_nothing() -> None:
    X, Y, w, Xt = _data()
    w[::3] = 0.0
    full = WeightedKernelRidge(bandwidth=1.5, lam=1e-3).fit(X, Y, sample_weight=w)
    kept = w > 0
    part = WeightedKernelRidge(bandwidth=1.5, lam=1e-3).fit(X[kept], Y[kept], sample_weight=w[kept])
    assert full.support_.shape[0] == kept.sum()
    np.testing.assert_array_equal(full.support_indices_, np.flatnonzero(kept))
    assert _rel(full.predict(Xt), part.predict(Xt)) < 1e-12


def test_one_dimensional_targets_give_one_dimensional_predictions() -> None:
    X, Y, w, Xt = _data()
    est = WeightedKernelRidge(bandwidth=1.0).fit(X, Y[:, 0], sample_weight=w)
    assert est.dual_coef_.shape == (X.shape[0], 1)
    assert est.predict(Xt).shape == (Xt.shape[0],)


# --- the scikit-learn estimator contract --------------------------------------------------


def _expected_failed_checks(est: object) -> dict[str, str]:
    if isinstance(est, WeightedKernelRidge) and est.bandwidth is None and est.kernel != "linear":
        return {
            "check_sample_weight_equivalence_on_dense_data": (
                "bandwidth=None takes the median pairwise distance of the support set, a "
                "property of the samples, not of their weights: repeating a sample adds "
                "zero distances and changes the bandwidth, weighting it does not. With a "
                "fixed bandwidth the check passes (the other instances below)."
            )
        }
    return {}


@parametrize_with_checks(
    [
        WeightedRidge(),
        WeightedKernelRidge(),
        WeightedKernelRidge(kernel="rbf", bandwidth=2.0),
        WeightedKernelRidge(kernel="linear+rbf", bandwidth=2.0, lam=1e-3),
        WeightedKernelRidge(kernel="linear", lam=1e-3),
        NystroemKernelRidge(kernel="rbf", bandwidth=2.0, n_components=100),
        NystroemKernelRidge(kernel="linear+rbf", bandwidth=2.0, lam=1e-3, n_components=30),
    ],
    expected_failed_checks=_expected_failed_checks,
)
def test_sklearn_estimator_contract(estimator, check) -> None:  # type: ignore[no-untyped-def]
    check(estimator)


# --- numerically hard data ----------------------------------------------------------------


def test_ridge_rank_deficient_lambda_zero_gives_the_minimum_norm_solution() -> None:
    X, Y, w, _ = _data(n=80, d=4)
    Phi = np.column_stack([X, X[:, :2], np.ones(80)])  # duplicated columns: rank 5 of 7
    with pytest.warns(NumericalWarning, match="SVD"):
        est = WeightedRidge(lam=0.0).fit(Phi, Y, sample_weight=w)
    assert np.isfinite(est.coef_).all()
    sw = np.sqrt(w)[:, None]
    ref, *_ = np.linalg.lstsq(Phi * sw, Y * sw, rcond=None)  # the minimum-norm solution
    assert _rel(est.coef_.T, ref) < 1e-8
    res = np.linalg.norm(sw * (Phi @ est.coef_.T - Y))
    assert res <= np.linalg.norm(sw * (Phi @ ref - Y)) * (1 + 1e-10)


def test_ridge_on_duplicated_rows_fewer_than_features_still_interpolates() -> None:
    rng = np.random.default_rng(3)
    base = rng.standard_normal((4, 8))  # 4 distinct samples, 8 features, λ = 0
    Phi = np.repeat(base, 10, axis=0)
    y = np.repeat(rng.standard_normal(4), 10)
    with pytest.warns(NumericalWarning):
        est = WeightedRidge(lam=0.0).fit(Phi, y)
    assert np.isfinite(est.coef_).all()
    np.testing.assert_allclose(est.predict(base), y[::10], atol=1e-9)


def test_kernel_ridge_on_duplicated_rows_with_lambda_zero_adds_jitter_and_fits() -> None:
    rng = np.random.default_rng(4)
    base = rng.standard_normal((30, 3))
    X = np.repeat(base, 3, axis=0)  # every sample three times: K is singular
    y = np.repeat(np.sin(base[:, 0]), 3)
    with pytest.warns(NumericalWarning, match="jitter"):
        est = WeightedKernelRidge(kernel="rbf", bandwidth=1.0, lam=0.0).fit(X, y)
    assert est.jitter_ > 0
    assert np.isfinite(est.dual_coef_).all()
    np.testing.assert_allclose(est.predict(base), y[::3], atol=1e-4)  # interpolates


# --- the Cholesky solver ------------------------------------------------------------------


def _spd(n: int, seed: int) -> np.ndarray:
    X = np.random.default_rng(seed).standard_normal((n, n))
    return X @ X.T + n * np.eye(n)


@pytest.mark.parametrize(
    ("n", "threshold", "block_size", "order"),
    [
        (50, 4096, 256, "C"),
        (500, 4096, 256, "F"),
        (500, 0, 64, "C"),  # blocked path, small blocks
        (1500, 0, 128, "F"),  # blocked path, several trailing column panels
    ],
)
def test_cholesky_equals_scipy_cho_factor(
    n: int, threshold: int, block_size: int, order: str
) -> None:
    A = _spd(n, seed=n)
    ref, _ = scipy.linalg.cho_factor(A, lower=True)
    a = np.array(A, order=order)
    f = cho_factor_inplace(a, threshold=threshold, block_size=block_size)
    assert np.shares_memory(f.c, a)  # in place, no copy
    assert f.path == ("blocked" if n >= threshold else "lapack")
    assert f.jitter == 0.0
    L = np.tril(f.c)
    assert _rel(L, np.tril(ref)) < 1e-12
    np.testing.assert_array_equal(np.triu(f.c, 1), np.triu(A, 1))  # the other triangle kept
    b = np.random.default_rng(1).standard_normal((n, 3))
    x = cho_solve_inplace(f, np.asfortranarray(b))
    assert _rel(A @ x, b) < 1e-10
    x1 = cho_solve_inplace(f, b[:, 0].copy())
    assert x1.shape == (n,)
    assert _rel(x1, x[:, 0]) < 1e-12


@pytest.mark.parametrize("threshold", [4096, 0])
def test_cholesky_of_a_singular_matrix_warns_and_adds_jitter(threshold: int) -> None:
    X = np.random.default_rng(2).standard_normal((300, 5))
    A = X @ X.T  # rank 5: PSD but not numerically PD
    with pytest.warns(NumericalWarning, match="not numerically positive definite"):
        f = cho_factor_inplace(A.copy(), threshold=threshold, block_size=64)
    assert f.jitter > 0
    L = np.tril(f.c)
    np.testing.assert_allclose(L @ L.T, A + f.jitter * np.eye(300), atol=1e-9)


def test_cholesky_jitter_retry_uses_refill_and_reads_one_triangle_only() -> None:
    X = np.random.default_rng(2).standard_normal((300, 5))
    A = X @ X.T  # singular
    a = np.full((300, 300), np.nan)  # C order: the triangle read is the upper one
    calls = []

    def refill() -> None:
        calls.append(1)
        a[np.triu_indices(300)] = A[np.triu_indices(300)]

    refill()
    with pytest.warns(NumericalWarning):
        f = cho_factor_inplace(a, refill=refill, threshold=0, block_size=64)
    assert len(calls) > 1 and f.jitter > 0
    L = np.tril(f.c)
    np.testing.assert_allclose(L @ L.T, A + f.jitter * np.eye(300), atol=1e-9)


def test_cholesky_of_an_indefinite_matrix_raises_after_the_jitter_fallback() -> None:
    A = np.diag([1.0, -1.0, 2.0])
    with (
        pytest.warns(NumericalWarning),
        pytest.raises(NotPositiveDefiniteError, match="not positive definite"),
    ):
        cho_factor_inplace(A)


def test_memory_check_refuses_an_absurd_kernel_matrix_in_one_line() -> None:
    with pytest.raises(MemoryBudgetError) as info:
        check_memory(10**6, 16, 7)
    msg = str(info.value)
    assert "\n" not in msg
    assert "n=1000000" in msg
    assert f"{estimate_bytes(10**6, 16, 7) / 2**30:.3g} GiB" in msg
    assert "available" in msg
    assert "subsample" in msg
    assert "linear model" in msg
    assert isinstance(info.value, PrioctlError)


def test_kernel_fit_refuses_before_allocating_the_kernel_matrix() -> None:
    X = np.zeros((10**6, 2))
    X[:, 0] = np.arange(10**6)
    with pytest.raises(MemoryBudgetError, match=r"WeightedKernelRidge\.fit"):
        WeightedKernelRidge(bandwidth=1.0).fit(X, np.zeros(10**6))


# --- bad input ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("est", "name"),
    [
        (WeightedRidge(lam=-1.0), "lam"),
        (WeightedRidge(lam="big"), "lam"),
        (WeightedRidge(lam=float("nan")), "lam"),
        (WeightedKernelRidge(lam=-1e-3), "lam"),
        (WeightedKernelRidge(kernel="poly"), "kernel"),
        (WeightedKernelRidge(regularizer="l2"), "regularizer"),
        (WeightedKernelRidge(bandwidth=0.0), "bandwidth"),
        (WeightedKernelRidge(bandwidth=-2.0), "bandwidth"),
    ],
)
def test_bad_parameters_raise_naming_the_parameter(est: object, name: str) -> None:
    X, Y, _, _ = _data(n=10)
    owner = type(est).__name__
    with pytest.raises(InvalidParameterError, match=f"^The '{name}' parameter of {owner} must be"):
        est.fit(X, Y)  # type: ignore[attr-defined]


def test_crkr_requires_costs_and_rwr_refuses_them() -> None:
    X, Y, _, _ = _data(n=10)
    with pytest.raises(InvalidParameterError, match="'sample_cost'"):
        WeightedKernelRidge(regularizer="crkr").fit(X, Y)
    with pytest.raises(InvalidParameterError, match="'sample_cost'"):
        WeightedKernelRidge().fit(X, Y, sample_cost=np.ones(10))
    with pytest.raises(SampleWeightError, match="sample_cost"):
        WeightedKernelRidge(regularizer="crkr").fit(X, Y, sample_cost=-np.ones(10))


@pytest.mark.parametrize("cls", [WeightedRidge, WeightedKernelRidge, NystroemKernelRidge])
@pytest.mark.parametrize("where", ["X", "y", "sample_weight"])
def test_nan_or_inf_input_names_the_first_bad_row(cls: type, where: str) -> None:
    X, Y, w, _ = _data(n=20)
    {"X": X, "y": Y, "sample_weight": w}[where][7] = np.nan
    {"X": X, "y": Y, "sample_weight": w}[where][12] = np.inf
    with pytest.raises(NonFiniteInputError, match=f"^{where} contains NaN or inf at row 7 "):
        cls().fit(X, Y, sample_weight=w)


@pytest.mark.parametrize("cls", [WeightedRidge, WeightedKernelRidge, NystroemKernelRidge])
def test_predict_rejects_nan_and_requires_a_fit(cls: type) -> None:
    X, Y, _, Xt = _data(n=20)
    with pytest.raises(NotFittedError):
        cls().predict(Xt)
    est = cls().fit(X, Y)
    Xt[3, 1] = np.inf
    with pytest.raises(NonFiniteInputError, match="row 3"):
        est.predict(Xt)


@pytest.mark.parametrize("cls", [WeightedRidge, WeightedKernelRidge, NystroemKernelRidge])
def test_negative_or_all_zero_weights_raise(cls: type) -> None:
    X, Y, w, _ = _data(n=20)
    w[4] = -1.0
    with pytest.raises(SampleWeightError, match="row 4"):
        cls().fit(X, Y, sample_weight=w)
    with pytest.raises(SampleWeightError, match="zero"):
        cls().fit(X, Y, sample_weight=np.zeros(20))


# --- kernels ------------------------------------------------------------------------------


def test_kernels_equal_sklearn_pairwise_kernels() -> None:
    rng = np.random.default_rng(7)
    X, Y = rng.standard_normal((37, 5)), rng.standard_normal((23, 5))
    g = 1 / (2 * 0.8**2)
    np.testing.assert_allclose(Kernel("linear")(X, Y), linear_kernel(X, Y), rtol=1e-12)
    np.testing.assert_allclose(Kernel("rbf", 0.8)(X, Y), rbf_kernel(X, Y, gamma=g), rtol=1e-12)
    both = linear_kernel(X, Y) + rbf_kernel(X, Y, gamma=g)
    np.testing.assert_allclose(Kernel("linear+rbf", 0.8)(X, Y), both, rtol=1e-12, atol=1e-14)
    for name in ("linear", "rbf", "linear+rbf"):
        k = Kernel(name, 0.8)
        out = np.full((37, 37), np.nan)
        assert k(X, out=out) is out
        np.testing.assert_allclose(np.diag(out), k.diag(X), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(out, out.T, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("name", ["linear", "rbf", "linear+rbf"])
def test_kernel_upper_triangle_and_threads_give_the_same_matrix(name: str) -> None:
    X = np.random.default_rng(6).standard_normal((1100, 4))  # n² > PARALLEL_MIN_ENTRIES
    k = Kernel(name, 1.3)
    full = k(X, workers=1)
    np.testing.assert_array_equal(k(X, workers=2), full)
    up = k(X, out=np.full((1100, 1100), np.nan), upper=True)
    iu = np.triu_indices(1100)
    np.testing.assert_allclose(up[iu], full[iu], rtol=1e-12, atol=1e-13)  # other gemm shapes


def test_kernel_names_and_bandwidths_are_validated() -> None:
    with pytest.raises(UnknownNameError, match="'linear', 'rbf', 'linear\\+rbf'"):
        Kernel("poly")
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(InvalidParameterError, match="'bandwidth' parameter of Kernel"):
            Kernel("rbf", bad)


def test_median_bandwidth_is_the_median_distance_and_seeded() -> None:
    X = np.random.default_rng(8).standard_normal((300, 4))
    assert median_bandwidth(X) == pytest.approx(np.median(scipy.spatial.distance.pdist(X)))
    big = np.random.default_rng(9).standard_normal((5000, 4))
    assert median_bandwidth(big, 1) == median_bandwidth(big, 1)
    assert median_bandwidth(big, 1) == pytest.approx(median_bandwidth(big, 2), rel=0.05)
    assert median_bandwidth(np.ones((10, 3))) == 1.0  # all rows equal: a valid bandwidth


# --- no crash at the size where threaded dpotrf segfaulted --------------------------------

_BIG_FIT = textwrap.dedent(
    """
    import faulthandler, time
    faulthandler.enable()
    import numpy as np
    from prioctl.laws.regression import WeightedKernelRidge
    n, d = 20000, 16
    rng = np.random.default_rng(0)
    X = rng.standard_normal((n, d))
    Y = np.sin(X[:, :3]) + 0.1 * rng.standard_normal((n, 3))
    w = rng.uniform(0.1, 1.0, n)
    t = time.perf_counter()
    est = WeightedKernelRidge(kernel="linear+rbf", bandwidth=4.0, lam=1.0)
    est.fit(X, Y, sample_weight=w)
    pred = est.predict(X[:500])
    assert np.isfinite(pred).all() and np.isfinite(est.dual_coef_).all()
    assert np.abs(pred - Y[:500]).mean() < np.abs(Y[:500]).mean()
    print(f"fit n={n} in {time.perf_counter() - t:.1f} s")
    """
)


@pytest.mark.slow
def test_kernel_fit_at_20000_samples_does_not_crash() -> None:
    """n = 20 000: plain threaded dpotrf (cho_factor) segfaulted at 16 000 on these machines."""
    res = subprocess.run(
        [sys.executable, "-c", _BIG_FIT], capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "fit n=20000" in res.stdout


def test_warnings_are_numerical_runtime_warnings() -> None:
    assert issubclass(NumericalWarning, RuntimeWarning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        WeightedRidge(lam=1e-3).fit(*_data()[:2])  # a well-posed fit warns nothing
