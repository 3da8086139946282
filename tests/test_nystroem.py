"""Nyström kernel levels (``approx="nystroem"``): agreement with the exact Woodbury law when
every sample is a landmark, with the linear law for the linear kernel, with scikit-learn's
``Nystroem`` + ``Ridge`` on the same landmarks; seeded landmarks; the law file's Nyström
group; and the one-line errors of bad settings."""

from __future__ import annotations

import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.errors import InvalidParameterError
from prioctl.io.demos import load_demos
from prioctl.io.laws import LawFileError, load_law
from prioctl.laws.fit import FitError, fit_law
from prioctl.laws.regression import NystroemKernelRidge, WeightedKernelRidge, WeightedRidge
from prioctl.laws.settings import FitSettings
from prioctl.recorder import record
from prioctl_cli.main import cli

ORDER = "hit,move,orient"


def _data(n: int = 300, d: int = 6, k: int = 3, seed: int = 0):  # type: ignore[no-untyped-def]
    """Full-rank synthetic level data: Gaussian features with a constant column."""
    rng = np.random.default_rng(seed)
    X = np.ones((n, d))
    X[:, :-1] = rng.standard_normal((n, d - 1))
    Y = np.tanh(X[:, :3] @ rng.standard_normal((3, k))) + 0.1 * rng.standard_normal((n, k))
    w = np.exp(-rng.random(n))
    cost = rng.random(n) + 0.05
    Xt = rng.standard_normal((80, d))
    Xt[:, -1] = 1.0
    return X, Y, w, cost, Xt


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# --- the estimator --------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", ["rbf", "linear+rbf", "linear"])
@pytest.mark.parametrize("regularizer", ["rwr", "crkr"])
@pytest.mark.parametrize("lam", [1e-3, 1.0])
def test_every_sample_a_landmark_equals_the_exact_woodbury_solution(
    kernel: str, regularizer: str, lam: float
) -> None:
    X, Y, w, cost, Xt = _data()
    kw = {"sample_weight": w} | ({"sample_cost": cost} if regularizer == "crkr" else {})
    exact = WeightedKernelRidge(kernel=kernel, lam=lam, regularizer=regularizer).fit(X, Y, **kw)
    ny = NystroemKernelRidge(
        kernel=kernel, lam=lam, regularizer=regularizer, n_components=len(X)
    ).fit(X, Y, **kw)
    assert ny.n_components_ == len(X)
    np.testing.assert_array_equal(ny.support_indices_, np.arange(len(X)))
    assert ny.bandwidth_ == exact.bandwidth_  # the same median heuristic on the same samples
    assert _rel(ny.predict(Xt), exact.predict(Xt)) < 1e-8
    assert _rel(ny.predict(X), exact.predict(X)) < 1e-8


def test_linear_kernel_on_landmarks_spanning_the_features_equals_weighted_ridge() -> None:
    X, Y, w, _, Xt = _data()
    ridge = WeightedRidge(lam=0.3).fit(X, Y, sample_weight=w)
    ny = NystroemKernelRidge(kernel="linear", lam=0.3, n_components=20).fit(X, Y, sample_weight=w)
    assert ny.rank_ >= X.shape[1]  # K_LL = L Lᵀ: the features span (and rounding-level rest)
    assert _rel(ny.predict(Xt), ridge.predict(Xt)) < 1e-10


@pytest.mark.parametrize("kernel", ["rbf", "linear+rbf"])
def test_equals_sklearn_nystroem_and_ridge_on_the_same_landmarks(kernel: str) -> None:
    from sklearn.kernel_approximation import Nystroem
    from sklearn.linear_model import Ridge
    from sklearn.metrics.pairwise import linear_kernel, rbf_kernel

    X, Y, w, _, Xt = _data(n=400)
    b, lam = 1.7, 0.05
    ny = NystroemKernelRidge(kernel=kernel, bandwidth=b, lam=lam, n_components=60).fit(
        X, Y, sample_weight=w
    )
    L = X[ny.support_indices_]

    def k(A: np.ndarray, B: np.ndarray) -> np.ndarray:
        K = rbf_kernel(A, B, gamma=1.0 / (2 * b * b))
        return K + linear_kernel(A, B) if kernel == "linear+rbf" else K

    feat = Nystroem(kernel="precomputed", n_components=len(L)).fit(k(L, L))
    ridge = Ridge(alpha=lam, fit_intercept=False).fit(feat.transform(k(X, L)), Y, sample_weight=w)
    ref = ridge.predict(feat.transform(k(Xt, L)))
    assert _rel(ny.predict(Xt), ref) < 1e-7


def test_landmarks_are_a_seeded_choice_of_distinct_samples() -> None:
    X, Y, w, _, _ = _data()
    a = NystroemKernelRidge(n_components=50, random_state=3).fit(X, Y, sample_weight=w)
    b = NystroemKernelRidge(n_components=50, random_state=3).fit(X, Y, sample_weight=w)
    c = NystroemKernelRidge(n_components=50, random_state=4).fit(X, Y, sample_weight=w)
    np.testing.assert_array_equal(a.dual_coef_, b.dual_coef_)  # same seed, same bits
    idx = a.support_indices_
    assert len(np.unique(idx)) == 50 and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(a.support_, X[idx])
    assert not np.array_equal(idx, c.support_indices_)


def test_zero_weight_samples_are_never_landmarks_and_change_nothing() -> None:
    X, Y, w, _, Xt = _data()
    w0 = w.copy()
    w0[::3] = 0.0
    keep = w0 > 0
    full = NystroemKernelRidge(n_components=int(keep.sum())).fit(X, Y, sample_weight=w0)
    assert np.all(w0[full.support_indices_] > 0)
    part = NystroemKernelRidge(n_components=int(keep.sum())).fit(
        X[keep], Y[keep], sample_weight=w[keep]
    )
    np.testing.assert_allclose(full.predict(Xt), part.predict(Xt), rtol=0, atol=1e-12)


def test_result_does_not_depend_on_the_number_of_cpus(monkeypatch: pytest.MonkeyPatch) -> None:
    import prioctl.laws.cholesky as chol
    import prioctl.laws.regression as reg

    monkeypatch.setattr(reg, "NYSTROEM_BLOCK_ROWS", 64)  # several blocks per stream
    X, Y, w, _, _ = _data(n=700)
    out = []
    for workers in (1, 2):
        monkeypatch.setattr(chol, "default_workers", lambda workers=workers: workers)
        est = NystroemKernelRidge(n_components=200).fit(X, Y, sample_weight=w)
        out.append(est.dual_coef_)
    np.testing.assert_array_equal(out[0], out[1])


@pytest.mark.parametrize("m", [0, -3, 2.5, True])
def test_bad_component_counts_are_refused_naming_the_parameter(m: object) -> None:
    X, Y, _, _, _ = _data(n=20)
    with pytest.raises(InvalidParameterError, match=r"^The 'n_components' parameter"):
        NystroemKernelRidge(n_components=m).fit(X, Y)  # type: ignore[arg-type]


# --- laws ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("nystroem") / "demos.h5"
    record(out, seconds=1.5, seed=5, progress=False)
    return out


def _samples(path: Path) -> int:
    with load_demos(path) as d:
        return min(len(d[n].t) for n in d.primitives)


def _states(law, seed: int = 0):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    T = 40
    Q = 0.3 * rng.standard_normal((T, law.nv))
    QD = rng.standard_normal((T, law.nv))
    XDD = {k: rng.standard_normal((T, v)) for k, v in law.primitives.items()}
    return Q, QD, XDD


def _fit(demos: Path, **kw):  # type: ignore[no-untyped-def]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # few variants: fewer folds
        return fit_law(demos, ORDER, progress=False, **kw)


@pytest.mark.parametrize(
    ("kernel", "regularizer", "lam"),
    [("linear+rbf", "rwr", 1e-2), ("rbf", "crkr", 1.0), ("linear+rbf", "rwr", 1e-4)],
)
def test_law_with_every_sample_a_landmark_equals_the_exact_kernel_law(
    demos: Path, kernel: str, regularizer: str, lam: float
) -> None:
    n = _samples(demos)
    kw = {"model": "kernel", "kernel": kernel, "regularizer": regularizer, "lam": lam}
    exact = _fit(demos, **kw)
    ny = _fit(demos, approx="nystroem", components=n, **kw)
    for lev_e, lev_n in zip(exact.levels, ny.levels, strict=True):
        assert lev_n.info["components"] == lev_e.support.shape[0]
        assert lev_n.bandwidth == lev_e.bandwidth
    Q, QD, XDD = _states(exact)
    assert _rel(ny.control_batch(Q, QD, XDD), exact.control_batch(Q, QD, XDD)) < 1e-5
    # the held-out diagnostics are of the same law too
    assert ny.meta["diagnostics"].mean == pytest.approx(exact.meta["diagnostics"].mean, rel=1e-5)


def test_nystroem_law_with_the_linear_kernel_equals_the_linear_law(demos: Path) -> None:
    lin = _fit(demos, model="linear", lam=0.5)
    ny = _fit(demos, model="kernel", kernel="linear", lam=0.5, approx="nystroem", components=150)
    Q, QD, XDD = _states(lin, seed=1)
    assert _rel(ny.control_batch(Q, QD, XDD), lin.control_batch(Q, QD, XDD)) < 1e-8


def test_nystroem_law_file_round_trip_and_its_checked_group(demos: Path, tmp_path: Path) -> None:
    law = _fit(demos, model="kernel", lam=0.1, approx="nystroem", components=120, seed=2)
    for lev in law.levels:
        assert lev.support.shape[0] == 120 and lev.nystroem is not None
        np.testing.assert_allclose(
            lev.nystroem.projection @ lev.nystroem.weights, lev.dual_coef, rtol=0, atol=1e-12
        )
    path = law.save(tmp_path / "law.h5")
    back = load_law(path, kernel_dtype=np.float64)  # validates against law/2
    Q, QD, XDD = _states(law, seed=2)
    np.testing.assert_array_equal(back.control_batch(Q, QD, XDD), law.control_batch(Q, QD, XDD))
    q, qd = Q[0], QD[0]
    xdd = {k: v[0] for k, v in XDD.items()}
    np.testing.assert_allclose(
        back.control(q, qd, xdd), law.control_batch(Q, QD, XDD)[0], rtol=1e-9, atol=1e-9
    )
    with h5py.File(path, "r") as f:
        key = next(iter(f["levels"]))
        g = f["levels"][key]
        assert g["nystroem/projection"].shape[0] == g["support"].shape[0] == 120
        idx = g["nystroem/landmark_index"][()]
        assert g.attrs["info_approx"] == "nystroem"
    assert np.all(np.diff(idx) > 0)
    same = _fit(demos, model="kernel", lam=0.1, approx="nystroem", components=120, seed=2)
    np.testing.assert_array_equal(same.levels[0].dual_coef, law.levels[0].dual_coef)
    other = _fit(demos, model="kernel", lam=0.1, approx="nystroem", components=120, seed=3)
    assert not np.array_equal(other.levels[0].nystroem.landmark_index, lev.nystroem.landmark_index)
    # weights that no longer compose to dual_coef: refused, naming the group
    with h5py.File(path, "r+") as f:
        f["levels"][key]["nystroem/weights"][0, 0] += 1.0
    with pytest.raises(LawFileError, match=rf"/levels/{key}/nystroem: dual_coef differs"):
        load_law(path)


def test_more_components_than_samples_is_one_line_naming_the_limit(demos: Path) -> None:
    n = _samples(demos)
    with pytest.raises(FitError, match=rf"components {n + 1} \(--components\).*use {n} or fewer"):
        fit_law(demos, ORDER, model="kernel", lam=1.0, approx="nystroem", components=n + 1)


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"model": "kernel", "approx": "nystroem", "components": 0}, "components"),
        ({"model": "kernel", "approx": "nystroem", "components": -5}, "components"),
        ({"model": "linear", "approx": "nystroem"}, "approx"),
        ({"model": "kernel", "components": 100}, "components"),
        ({"model": "kernel", "approx": "nystrom"}, "approx"),
    ],
)
def test_bad_settings_are_refused_before_any_data_are_read(changes: dict, name: str) -> None:
    with pytest.raises((InvalidParameterError, Exception), match=name) as exc:
        FitSettings(**changes)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--model", "kernel", "--approx", "nystroem", "--components", "999999"], "or fewer"),
        (["--model", "kernel", "--approx", "nystroem", "--components", "0"], "--components"),
        (["--model", "linear", "--approx", "nystroem"], "--model kernel"),
        (["--model", "kernel", "--approx", "exact", "--components", "50"], "--approx nystroem"),
    ],
)
def test_cli_refuses_bad_nystroem_options_in_one_line(
    demos: Path, tmp_path: Path, args: list[str], needle: str
) -> None:
    out = tmp_path / "law.h5"
    res = CliRunner().invoke(cli, ["fit", str(demos), "--lam", "1", *args, "-o", str(out)])
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert any(needle in ln for ln in lines), res.output
    assert not out.exists()


def test_cli_fits_a_nystroem_law(demos: Path, tmp_path: Path) -> None:
    out = tmp_path / "law.h5"
    res = CliRunner().invoke(
        cli,
        [
            "fit",
            str(demos),
            "--model",
            "kernel",
            "--lam",
            "0.1",
            "--approx",
            "nystroem",
            "--components",
            "100",
            "-o",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "Nystroem M = 100, 100, 100" in res.output
    law = load_law(out)
    assert all(lv.support.shape[0] == 100 for lv in law.levels)


# --- the fused one-state path of kernel laws ------------------------------------------------


@pytest.mark.parametrize("kernels", [("rbf", "linear+rbf", "linear"), ("linear+rbf",) * 3])
@pytest.mark.parametrize("whitened", [False, True])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_control_equals_the_float64_batch_path_for_mixed_kernel_levels(
    kernels: tuple[str, ...], whitened: bool, dtype: type
) -> None:
    """control() fuses the RBF parts of every kernel level and folds the linear parts
    into Θ; control_batch evaluates each level whole in float64 (the reference)."""
    from prioctl.laws.law import Level, PrioritizedLaw

    dims, nv = {"a": 1, "b": 2, "c": 3}, 4
    rng = np.random.default_rng(11)
    levels = []
    for (name, m), kern in zip(dims.items(), kernels, strict=True):
        d = m + 2 * nv + 1
        mean, scale = rng.normal(size=d), rng.uniform(0.3, 2.0, size=d)
        white = None
        if whitened:
            Q, _ = np.linalg.qr(rng.normal(size=(d, d)))
            white = Q * rng.uniform(0.5, 1.5, size=d)
        levels.append(
            Level(
                name,
                (name,),
                (m,),
                mean,
                scale,
                support=rng.normal(size=(40 + 10 * m, d)),
                dual_coef=rng.normal(size=(40 + 10 * m, nv)),
                kernel=kern,
                bandwidth=float(rng.uniform(1.0, 3.0)),
                whitening=white,
            )
        )
    levels.append(  # a linear level beside them
        Level(
            "d",
            ("a",),
            (1,),
            np.zeros(2 * nv + 2),
            np.ones(2 * nv + 2),
            theta=rng.normal(size=(2 * nv + 2, nv)),
        )
    )
    law = PrioritizedLaw(
        order=("a", "b", "c", "d"),
        primitives=dims,
        levels=levels,
        q0=rng.normal(size=nv),
        kp=np.full(nv, 25.0),
        kd=np.full(nv, 10.0),
        robot_sha256="0" * 64,
        kernel_dtype=dtype,
    )
    T = 25
    Q = rng.normal(size=(T, nv))
    QD = rng.normal(size=(T, nv))
    XDD = {k: rng.normal(size=(T, m)) for k, m in dims.items()}
    XDD["a"][0] *= 1e3  # far outside the data: nothing overflows
    ref = law.control_batch(Q, QD, XDD)
    one = np.array([law.control(Q[i], QD[i], {k: v[i] for k, v in XDD.items()}) for i in range(T)])
    tol = 1e-5 if dtype is np.float32 else 1e-12
    assert np.all(np.isfinite(one))
    np.testing.assert_allclose(one, ref, rtol=0, atol=tol * np.abs(ref).max())


def test_nystroem_law_control_matches_its_batch_path_by_default(demos: Path) -> None:
    """Nyström coefficients cancel (β = P w is large): control() computes them in float64
    unless float32 is asked for explicitly, so the one-state path the evaluation uses
    matches the float64 reference."""
    law = _fit(demos, model="kernel", kernel="rbf", lam=0.01, approx="nystroem", components=150)
    with load_demos(demos) as d:
        p = d["move"]
        Q, QD = np.array(p.q), np.array(p.qd)
        XDD = {k: np.array(p.xdd[k]) for k in law.primitives}
    ref = law.control_batch(Q, QD, XDD) - law.nullspace(Q, QD)
    idx = np.linspace(0, len(Q) - 1, 40).astype(int)
    one = np.array(
        [law.control(Q[i], QD[i], {k: v[i] for k, v in XDD.items()}) for i in idx]
    ) - law.nullspace(Q[idx], QD[idx])
    assert _rel(one, ref[idx]) < 1e-6


def test_single_model_with_every_sample_a_landmark_uses_the_exact_bandwidth(demos: Path) -> None:
    """The union has more than 2000 samples, where the median heuristic subsamples: the
    Nyström fit must draw that subsample as the exact fit does."""
    with load_demos(demos) as d:
        n = sum(len(d[k].t) for k in d.primitives)
    assert n > 2000
    kw = {"model": "kernel", "kernel": "linear+rbf", "lam": 1.0, "single": True}
    exact = _fit(demos, **kw)
    ny = _fit(demos, approx="nystroem", components=n, **kw)
    assert ny.levels[0].bandwidth == exact.levels[0].bandwidth
    Q, QD, XDD = _states(exact)
    assert _rel(ny.control_batch(Q, QD, XDD), exact.control_batch(Q, QD, XDD)) < 1e-5


def test_crkr_with_every_cost_zero_is_the_unregularized_exact_fit() -> None:
    X, Y, w, _, Xt = _data(n=120)
    zero = np.zeros(len(X))
    exact = WeightedKernelRidge(kernel="rbf", bandwidth=2.0, lam=1.0, regularizer="crkr").fit(
        X, Y, sample_weight=w, sample_cost=zero
    )
    ny = NystroemKernelRidge(
        kernel="rbf", bandwidth=2.0, lam=1.0, regularizer="crkr", n_components=len(X)
    ).fit(X, Y, sample_weight=w, sample_cost=zero)
    assert _rel(ny.predict(Xt), exact.predict(Xt)) < 1e-6


def test_a_kernel_level_without_dual_coefficients_is_refused_in_one_line(
    demos: Path, tmp_path: Path
) -> None:
    law = _fit(demos, model="kernel", lam=1.0, approx="nystroem", components=100)
    path = law.save(tmp_path / "law.h5")
    with h5py.File(path, "r+") as f:
        key = next(iter(f["levels"]))
        del f["levels"][key]["nystroem"]
        del f["levels"][key]["dual_coef"]
    with pytest.raises(LawFileError, match=rf"/levels/{key}: a level needs theta"):
        load_law(path)
