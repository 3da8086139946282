"""Fitting prioritized laws: Algorithm 1 to the letter, agreement with scikit-learn and
the Woodbury identity, the consistency of the weighting, files, and bad input."""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.errors import PrioctlError
from prioctl.io.demos import load_demos
from prioctl.io.laws import LawFileError, load_law
from prioctl.laws.fit import fit_law
from prioctl.laws.law import RobotMismatchError
from prioctl.preset import Preset
from prioctl.recorder import record
from prioctl.robot import Robot
from prioctl_cli.main import cli
from tests.synthetic import teacher_samples, write_synthetic_demos
from tests.test_import_light import heavy_modules

ORDER = "hit,move,orient"


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fit") / "demos.h5"
    record(out, seconds=1.5, seed=1, progress=False)
    return out


@pytest.fixture(scope="module")
def heldout(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fit") / "heldout.h5"
    record(out, seconds=0.6, seed=2, progress=False)
    return out


def _states(path: Path) -> list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]]:
    with load_demos(path) as d:
        return [
            (np.array(d[n].q), np.array(d[n].qd), {j: np.array(d[n].xdd[j]) for j in d[n].traced})
            for n in d.primitives
        ]


def _raw_level_data(path: Path, name: str):  # type: ignore[no-untyped-def]
    with load_demos(path) as d:
        p = d[name]
        phi = np.concatenate([p.xdd[name], p.qd, p.q, np.ones((len(p.t), 1))], axis=1)
        return phi, np.array(p.u) - np.array(p.u0), np.array(p.q)


def test_woodbury_kernel_law_with_linear_kernel_equals_the_linear_law(
    demos: Path, heldout: Path
) -> None:
    lin = fit_law(demos, ORDER, lam=1.0)
    ker = fit_law(demos, ORDER, model="kernel", kernel="linear", lam=1.0)
    for q, qd, xdd in _states(heldout):
        ul, uk = lin.control_batch(q, qd, xdd), ker.control_batch(q, qd, xdd)
        assert np.linalg.norm(uk - ul) <= 1e-8 * np.linalg.norm(ul)


def test_linear_level_equals_sklearn_ridge_with_sample_weight(demos: Path) -> None:
    from sklearn.linear_model import Ridge

    law = fit_law(demos, "hit", lam=0.3, alpha=2.0, scaling="shared")
    phi, uhat, _ = _raw_level_data(demos, "hit")
    lev = law.levels[0]
    mean, std = phi.mean(0), phi.std(0)
    np.testing.assert_allclose(lev.mean[:-1], mean[:-1], rtol=1e-12)
    np.testing.assert_allclose(lev.scale[:-1], std[:-1], rtol=1e-12)
    assert (lev.mean[-1], lev.scale[-1]) == (0.0, 1.0)  # the constant column stays a bias
    cost = np.sum(uhat**2, axis=1)
    w = np.exp(-2.0 / cost.mean() * cost)
    z = (phi - lev.mean) / lev.scale
    ref = Ridge(alpha=0.3, fit_intercept=False, solver="cholesky").fit(z, uhat, sample_weight=w)
    np.testing.assert_allclose(
        lev.theta, ref.coef_.T, rtol=1e-8, atol=1e-10 * np.abs(ref.coef_).max()
    )


def test_kernel_level_equals_sklearn_kernel_ridge_with_sample_weight(
    demos: Path, heldout: Path
) -> None:
    from sklearn.kernel_ridge import KernelRidge

    law = fit_law(
        demos, "orient", model="kernel", kernel="rbf", bandwidth=2.0, lam=0.5, scaling="shared"
    )
    phi, uhat, _ = _raw_level_data(demos, "orient")
    lev = law.levels[0]
    cost = np.sum(uhat**2, axis=1)
    w = np.exp(-1.0 / cost.mean() * cost)
    z = (phi - lev.mean) / lev.scale
    ref = KernelRidge(alpha=0.5, kernel="rbf", gamma=1 / (2 * 2.0**2)).fit(z, uhat, sample_weight=w)
    phi_t, _, _ = _raw_level_data(heldout, "orient")
    ours = lev.offset_batch(phi_t)
    theirs = ref.predict((phi_t - lev.mean) / lev.scale)
    assert np.linalg.norm(ours - theirs) <= 1e-8 * np.linalg.norm(theirs)


def _union_scaler(d, order, inputs, scaling):  # type: ignore[no-untyped-def]
    """By hand: the scaler of a level with these inputs over the union of every primitive's
    samples (mean, std; and C^(-1/2) of the standardized columns for 'whitened')."""
    rows = np.concatenate(
        [
            np.concatenate(
                [*(d[n].xdd[j] for j in inputs), d[n].qd, d[n].q, np.ones((len(d[n].t), 1))], axis=1
            )
            for n in order
        ]
    )
    mu, sd = rows.mean(0), rows.std(0)
    mu[-1], sd[-1] = 0.0, 1.0
    white = np.eye(rows.shape[1])
    if scaling == "whitened":
        z = (rows - mu) / sd
        c = np.cov(z[:, :-1], rowvar=False)
        ev, vec = np.linalg.eigh(c)
        white[:-1, :-1] = vec @ np.diag(ev**-0.5) @ vec.T
    return mu, sd, white


@pytest.mark.parametrize("scaling", ["per-level", "shared", "whitened"])
def test_algorithm_1_matches_a_plain_loop_over_samples_and_levels(
    demos: Path, robot: Robot, scaling: str
) -> None:
    """The paper's pseudo-code, literally: levels lowest first, offsets and weights per
    sample; the features scaled on the level's own data (per-level) or on the union of every
    primitive's data (shared: standardized; whitened: and decorrelated)."""
    lam, alpha = 0.7, 0.05
    law = fit_law(
        demos, ORDER, lam=lam, alpha=alpha, alpha_mode="absolute", metric="inertia", scaling=scaling
    )
    with load_demos(demos) as d:
        order = ORDER.split(",")
        thetas: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # name → (θ, μ, σ)
        for i in reversed(order):  # i = 1 … N, lowest priority first
            p = d[i]
            rows_phi, rows_u, rows_w = [], [], []
            for t in range(len(p.t)):
                q, qd = p.q[t], p.qd[t]
                u_hat = p.u[t].copy()
                for j, (th, mu, sd) in thetas.items():  # Σ_{j<i} φ_j(s_{i,t})ᵀ θ_j
                    phi_j = np.concatenate([p.xdd[j][t], qd, q, [1.0]])
                    u_hat -= ((phi_j - mu) / sd) @ th
                u_hat -= p.u0[t]
                n_mat = robot.mass_matrix(q)
                rows_w.append(np.exp(-alpha * u_hat @ n_mat @ u_hat))
                rows_u.append(u_hat)
                rows_phi.append(np.concatenate([p.xdd[i][t], qd, q, [1.0]]))
            phi = np.array(rows_phi)
            if scaling == "per-level":
                mu, sd = phi.mean(0), phi.std(0)
                mu[-1], sd[-1] = 0.0, 1.0
                white = np.eye(phi.shape[1])
            else:
                mu, sd, white = _union_scaler(d, order, [i], scaling)
            big_phi = ((phi - mu) / sd) @ white
            w_mat = np.diag(rows_w)
            theta = np.linalg.solve(
                big_phi.T @ w_mat @ big_phi + lam * np.eye(big_phi.shape[1]),
                big_phi.T @ w_mat @ np.array(rows_u),
            )
            thetas[i] = (white @ theta, mu, sd)  # for standardized features
    for lev in law.levels:
        theta, mu, sd = thetas[lev.name]
        np.testing.assert_allclose(lev.mean, mu, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(lev.scale, sd, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(lev.theta, theta, rtol=1e-7, atol=1e-9 * np.abs(theta).max())


def test_weighting_makes_the_law_consistent_with_the_minimum_norm_teacher(
    tmp_path: Path, preset: Preset, robot: Robot
) -> None:
    """Inconsistent data (half the samples explore the null space with a bias): as α grows
    the learned single-primitive law approaches the teacher's minimum-norm solution u* on
    held-out states of the demonstrated region; plain regression (α → 0) stays biased."""
    rng = np.random.default_rng(0)
    offset = 2.0 * np.array([3.0, -2.0, 2.5, 1.5, -3.0, 2.0, 1.0]) / 3.0
    kw = {"offset": offset, "sigma": 1.0, "spread": 0.05, "qd_scale": 0.1, "explore_fraction": 0.5}
    train = teacher_samples(preset, robot, "hit", 3000, rng, **kw)  # type: ignore[arg-type]
    test = teacher_samples(preset, robot, "hit", 500, rng, **kw)  # type: ignore[arg-type]
    path = write_synthetic_demos(tmp_path / "syn.h5", preset, {"hit": train})
    xdd = {p: test[f"xdd:{p}"] for p in preset.primitive_names}
    target = test["u_star"] - test["u0"]
    errors = []
    for alpha in (1e-4, 1.0, 4.0, 16.0):
        law = fit_law(path, "hit", lam=1e-6, alpha=alpha)
        pred = law.control_batch(test["q"], test["qd"], xdd) - test["u0"]
        errors.append(float(np.linalg.norm(pred - target) / np.linalg.norm(target)))
    assert errors[0] > 0.5, errors  # unweighted: learns u* plus the biased exploration
    assert all(b < a for a, b in itertools.pairwise(errors)), errors
    assert errors[-1] < 0.10, errors


def test_orders_differ_and_same_inputs_give_bit_identical_files(
    demos: Path, tmp_path: Path
) -> None:
    a = fit_law(demos, ORDER, lam=1.0)
    b = fit_law(demos, "orient,move,hit", lam=1.0)
    assert a.order != b.order
    assert not np.allclose(a.levels[0].theta, b.levels[2].theta)  # hit as top vs bottom
    p1, p2 = tmp_path / "1.h5", tmp_path / "2.h5"
    a.save(p1)
    fit_law(demos, ORDER, lam=1.0).save(p2)
    assert p1.read_bytes() == p2.read_bytes()


def test_law_file_round_trip_and_validation(demos: Path, heldout: Path, tmp_path: Path) -> None:
    from prioctl.io.layout import validate_file

    for kw in (
        {},
        {"model": "kernel", "kernel": "linear+rbf", "max_support": 300},
        {"single": True},
    ):
        law = fit_law(demos, ORDER, lam=1.0, **kw)  # type: ignore[arg-type]
        path = law.save(tmp_path / "law.h5")
        assert validate_file(path) == []
        again = load_law(path)
        assert again.order == law.order and again.meta["model"] == law.meta["model"]
        for q, qd, xdd in _states(heldout):
            np.testing.assert_allclose(
                again.control_batch(q, qd, xdd), law.control_batch(q, qd, xdd), rtol=1e-12
            )
            # control() evaluates RBF parts in float32 (latency); float64 on request
            one = {k: v[5] for k, v in xdd.items()}
            ref = law.control_batch(q, qd, xdd)[5]
            np.testing.assert_allclose(again.control(q[5], qd[5], one), ref, rtol=1e-5, atol=1e-6)
            exact = load_law(path, kernel_dtype=np.float64)
            np.testing.assert_allclose(exact.control(q[5], qd[5], one), ref, rtol=1e-10, atol=1e-12)


def test_single_model_is_one_regression_on_the_union(demos: Path) -> None:
    law = fit_law(demos, ORDER, single=True, lam=1.0)
    assert len(law.levels) == 1
    lev = law.levels[0]
    assert lev.inputs == ("hit", "move", "orient")
    assert lev.info["n_samples"] == 3 * 750


def test_execution_is_u0_plus_the_sum_of_level_offsets(demos: Path, heldout: Path) -> None:
    law = fit_law(demos, ORDER, lam=1.0)
    for q, qd, xdd in _states(heldout):
        total = law.nullspace(q, qd) + sum(law.level_offsets(q, qd, xdd).values())
        np.testing.assert_allclose(law.control_batch(q, qd, xdd), total, rtol=1e-10, atol=1e-10)


def test_lam_auto_picks_the_grid_minimum_of_the_held_out_error(demos: Path) -> None:
    law = fit_law(demos, ORDER, lam="auto", lam_grid=[1e-3, 1e-1, 10.0, 1e3], folds=2)
    sel = law.meta["selection"]
    errs = np.asarray(sel["cv_error"])[0]
    assert law.meta["lam"] == sel["lam_grid"][int(np.argmin(errs))]
    assert errs.shape == (4,) and np.all(np.isfinite(errs))


def test_robot_mismatch_at_control_time_and_future_versions(demos: Path, tmp_path: Path) -> None:
    path = fit_law(demos, ORDER, lam=1.0).save(tmp_path / "law.h5")
    with pytest.raises(RobotMismatchError, match="allow_robot_mismatch"):
        load_law(path, robot_sha256="0" * 64)
    load_law(path, robot_sha256="0" * 64, allow_robot_mismatch=True)
    with h5py.File(path, "r+") as f:
        f.attrs["prioctl_format"] = "law/4"
    with pytest.raises(LawFileError, match=r"'law/4' is newer"):
        load_law(path)


def test_loading_and_running_a_law_needs_only_numpy_and_h5py(demos: Path, tmp_path: Path) -> None:
    path = fit_law(demos, ORDER, lam=1.0).save(tmp_path / "law.h5")
    code = (
        "import sys, numpy as np, prioctl; law = prioctl.load_law(sys.argv[1]); "
        "xdd = {'hit': [0.0], 'move': [0.0, 0.0], 'orient': [0.0, 0.0]}; "
        "u = law.control(law.q0, np.zeros(7), xdd); "
        "assert u.shape == (7,)"
    )
    assert heavy_modules(code, str(path)) == ""


def test_numerically_hard_data_warns_and_stays_stable(
    tmp_path: Path, preset: Preset, robot: Robot
) -> None:
    rng = np.random.default_rng(5)
    # q̇ = 0 everywhere: seven all-zero feature columns, so Φ is rank-deficient; and every
    # sample is repeated 40 times: 800 samples, 20 distinct, fitted with λ = 0
    s = teacher_samples(preset, robot, "hit", 20, rng, offset=np.zeros(7), sigma=0.5, qd_scale=0.0)
    dup = {k: np.concatenate([v] * 40) for k, v in s.items()}
    path = write_synthetic_demos(tmp_path / "hard.h5", preset, {"hit": dup})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        law = fit_law(path, "hit", lam=0.0)
    assert any(issubclass(w.category, RuntimeWarning) for w in caught)
    assert all(np.all(np.isfinite(lv.theta)) for lv in law.levels)  # type: ignore[arg-type]
    pred = law.control_batch(
        dup["q"], dup["qd"], {p: dup[f"xdd:{p}"] for p in preset.primitive_names}
    )
    assert np.linalg.norm(pred - dup["u"]) < np.linalg.norm(dup["u"] - dup["u0"])


# -- bad input: one line, non-zero exit, nothing written -----------------------------------


def _fit_cli(args: list[str]) -> tuple[int, str]:
    res = CliRunner().invoke(cli, ["fit", *args])
    return res.exit_code, res.output


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--order", "hit,jump"], "Unknown primitive 'jump'.*'hit', 'move', 'orient'"),
        (["--order", "hit,hit"], "distinct"),
        (["--lam", "-1"], "'lam'.*≥ 0"),
        (["--lam", "soon"], "number or 'auto'"),
        (["--alpha", "0"], "'alpha'.*> 0"),
    ],
)
def test_bad_fit_arguments(demos: Path, tmp_path: Path, args: list[str], match: str) -> None:
    import re

    out = tmp_path / "law.h5"
    code, text = _fit_cli([str(demos), *args, "-o", str(out)])
    assert code != 0 and "Traceback" not in text
    assert re.search(match, text), text
    assert not out.exists()


def test_fit_refuses_missing_primitives_bad_files_and_too_few_samples(
    tmp_path: Path, demos: Path
) -> None:
    only_hit = tmp_path / "hit.h5"
    record(only_hit, seconds=0.1, primitives=["hit"], progress=False)
    code, text = _fit_cli([str(only_hit), "--order", "hit,move", "-o", str(tmp_path / "a.h5")])
    assert code != 0 and "'move'" in text and "record it first" in text, text
    tiny = tmp_path / "tiny.h5"
    record(tiny, seconds=0.02, primitives=["hit"], progress=False)
    code, text = _fit_cli([str(tiny), "--order", "hit", "-o", str(tmp_path / "b.h5")])
    assert code != 0 and "fewer than its 16 features" in text, text
    broken = tmp_path / "nan.h5"
    broken.write_bytes(demos.read_bytes())
    with h5py.File(broken, "r+") as f:
        f["primitives/move/q"][123, 4] = np.nan
    code, text = _fit_cli([str(broken), "-o", str(tmp_path / "c.h5")])
    assert code != 0 and "/primitives/move/q" in text and "123" in text, text
    existing = tmp_path / "exists.h5"
    existing.write_bytes(b"keep")
    code, text = _fit_cli([str(demos), "-o", str(existing)])
    assert code != 0 and "--force" in text and existing.read_bytes() == b"keep"
    assert not any(p.name in ("a.h5", "b.h5", "c.h5") for p in tmp_path.iterdir())


def test_fit_cli_writes_a_law_and_reports_the_selection(demos: Path, tmp_path: Path) -> None:
    out = tmp_path / "law.h5"
    code, text = _fit_cli([str(demos), "--lam", "auto", "--folds", "2", "-o", str(out)])
    assert code == 0, text
    assert "selection" in text and out.exists()
    law = load_law(out)
    assert law.meta["lam_rule"].startswith("2-fold")
    with pytest.raises(PrioctlError):
        load_law(tmp_path / "none.h5")


def test_linear_crkr_is_the_primal_of_the_cost_regularized_dual(demos: Path) -> None:
    """θ from (ΦᵀC⁻¹Φ + λI)⁻¹ΦᵀC⁻¹Û predicts like the dual k(s)ᵀ(K + λ diag(c))⁻¹Û."""
    lam = 2.0
    law = fit_law(demos, "hit", lam=lam, regularizer="crkr", scaling="shared")
    phi, uhat, _ = _raw_level_data(demos, "hit")
    lev = law.levels[0]
    z = (phi - lev.mean) / lev.scale
    cost = np.sum(uhat**2, axis=1)
    dual = np.linalg.solve(z @ z.T + lam * np.diag(cost), uhat)
    np.testing.assert_allclose(z @ lev.theta, z @ (z.T @ dual), rtol=1e-6, atol=1e-8)
    assert not np.allclose(
        lev.theta, fit_law(demos, "hit", lam=lam, scaling="shared").levels[0].theta
    )


def test_grids_and_counts_are_validated(demos: Path) -> None:
    with pytest.raises(PrioctlError, match="'alpha_grid'"):
        fit_law(demos, ORDER, alpha="auto", alpha_grid=[0.0, 1.0])
    with pytest.raises(PrioctlError, match="'lam_grid'"):
        fit_law(demos, ORDER, lam="auto", lam_grid=[-1.0])
    law = fit_law(demos, ORDER, lam="auto", lam_grid=np.array([0.1, 10.0]), folds=2)
    assert law.meta["lam"] in (0.1, 10.0)
    with pytest.raises(PrioctlError, match="'folds'"):
        fit_law(demos, ORDER, folds=2.5)  # type: ignore[arg-type]
    with pytest.raises(PrioctlError, match="'lam'"):
        fit_law(demos, ORDER, lam=True)  # type: ignore[arg-type]


def test_control_batch_refuses_transposed_inputs(demos: Path, heldout: Path) -> None:
    from prioctl.errors import ShapeMismatchError

    law = fit_law(demos, ORDER, lam=1.0)
    q, qd, xdd = _states(heldout)[0]
    bad = dict(xdd)
    bad["move"] = xdd["move"].T.copy()
    with pytest.raises(ShapeMismatchError, match="move"):
        law.control_batch(q, qd, bad)
    with pytest.raises(ShapeMismatchError):
        law.control_vector(q[0], qd[0], np.zeros(3))


def test_kernel_control_far_outside_the_data_matches_the_batch_path(demos: Path) -> None:
    """control() factors exp(−‖z‖²/2b²) out of the RBF sum near the data and subtracts it
    first far away; both branches agree with the float64 batch path."""
    law = fit_law(demos, "hit,move", model="kernel", kernel="rbf", lam=1.0, max_support=200)
    q0 = law.q0
    xdd = {"hit": np.array([0.3]), "move": np.array([0.1, -0.2])}
    for scale in (0.0, 0.5, 40.0):  # near, moderate, far (‖z‖²/2b² ≫ 30)
        qd = np.full(7, scale)
        ref = law.control_batch(q0[None], qd[None], {k: v[None] for k, v in xdd.items()})[0]
        got = law.control(q0, qd, xdd)
        assert np.all(np.isfinite(got))
        # float32 RBF part: round-off relative to the command's size, not to each entry
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5 * np.abs(ref).max())
