"""The held-out folds of ``lam="auto"`` share what no λ changes.

Each fold's rows, scalers and scaled features are formed once for the whole λ (and α)
grid, and a level with no level below it (the lowest of an order, the single model) solves
Eq. (RWR) from one ΦᵀŴΦ, ΦᵀŴÛ per fold and α; a search shares them across orders through
its :class:`~prioctl.laws.fit.LevelCache`.  Held here to the from-scratch fit
(``_fit_problem(..., shared=False)``, every level of every grid point formed anew): the same
λ, the same selection grid and the same law to 1e-10 — for several orders, the single
model, the scalings, ``crkr``, the inertia metric, an α grid, the exact kernel and Nyström,
rank-deficient data with λ = 0 (the SVD fallback) — and the sharing itself is counted, so
a fit that quietly assembled everything per λ again would fail too.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from prioctl.io.demos import load_demos
from prioctl.laws import cholesky
from prioctl.laws import fit as fitmod
from prioctl.laws.law import PrioritizedLaw
from prioctl.laws.settings import FitSettings
from prioctl.preset import Preset
from prioctl.recorder import record
from prioctl.robot import Robot
from tests.synthetic import teacher_samples, write_synthetic_demos

TOL = 1e-10
LAMS = (0.0, 1e-4, 1e-2, 1.0, 100.0, 1e4)
FOLDS = 3  # every primitive of the 1.5 s recording has 3 variants or more: all folds used


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record(
        tmp_path_factory.mktemp("shared") / "demos.h5", seconds=1.5, seed=3, progress=False
    )


def _fit(
    path: Path,
    order: str | None,
    cfg: FitSettings,
    *,
    shared: bool,
    cache: fitmod.LevelCache | None = None,
) -> PrioritizedLaw:
    with load_demos(path) as d, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem = fitmod._prepare(d, order, cfg, validate=False)
        return fitmod._fit_problem(d, problem, cfg, progress=False, shared=shared, cache=cache)


def _rel(a: Any, b: Any) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    return float(
        np.max(np.abs(a - b), initial=0.0) / max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    )


def _assert_same_law(got: PrioritizedLaw, ref: PrioritizedLaw) -> None:
    assert got.meta["lam"] == ref.meta["lam"] and got.meta["alpha"] == ref.meta["alpha"]
    sg, sr = got.meta["selection"], ref.meta["selection"]
    assert sg.keys() == sr.keys()
    for key in ("cv_error", "task_error", "joint_error"):
        if key in sr:
            assert _rel(sg[key], sr[key]) <= TOL, key
    assert got.order == ref.order and len(got.levels) == len(ref.levels)
    for lg, lr in zip(got.levels, ref.levels, strict=True):
        assert (lg.name, lg.inputs) == (lr.name, lr.inputs)
        for part in ("theta", "dual_coef", "support", "mean", "scale", "whitening"):
            a, b = getattr(lg, part), getattr(lr, part)
            assert (a is None) == (b is None), part
            if b is not None:
                assert _rel(a, b) <= TOL, (lg.name, part)
        assert lg.bandwidth == pytest.approx(lr.bandwidth, rel=TOL)
        if lr.nystroem is not None:
            assert lg.nystroem is not None
            assert _rel(lg.nystroem.projection, lr.nystroem.projection) <= TOL
            assert np.array_equal(lg.nystroem.landmark_index, lr.nystroem.landmark_index)
        assert lg.info.keys() == lr.info.keys()
        for k, v in lr.info.items():
            assert lg.info[k] == (v if isinstance(v, str) else pytest.approx(v, rel=TOL)), k
    dg, dr = got.meta["diagnostics"], ref.meta["diagnostics"]
    assert _rel(dg.relative, dr.relative) <= TOL and _rel(dg.joint, dr.joint) <= TOL
    assert got.meta["train_error"] == pytest.approx(ref.meta["train_error"], rel=TOL)


@pytest.mark.parametrize(
    ("order", "settings"),
    [
        ("hit,move,orient", {}),
        ("orient,move,hit", {}),
        ("move,orient,hit", {"scaling": "whitened"}),
        ("hit,orient,move", {"scaling": "per-level"}),
        ("hit,move,orient", {"regularizer": "crkr", "metric": "inertia"}),
        ("orient,hit,move", {"alpha": "auto", "alpha_grid": (0.3, 3.0), "alpha_mode": "relative"}),
        ("hit,move,orient", {"single": True}),
        ("hit,move,orient", {"single": True, "scaling": "none", "regularizer": "crkr"}),
    ],
)
def test_shared_folds_pick_the_same_lam_and_law_as_fitting_every_fold_from_scratch(
    demos: Path, order: str, settings: dict[str, Any]
) -> None:
    cfg = FitSettings(lam_grid=LAMS, folds=FOLDS, **settings)
    cache = fitmod.LevelCache()
    got = _fit(demos, order, cfg, shared=True, cache=cache)
    ref = _fit(demos, order, cfg, shared=False)
    _assert_same_law(got, ref)
    # the grid is a real choice here: λ = 0 and λ = 1e4 differ, and one of them lost
    errs = np.asarray(ref.meta["selection"]["cv_error"])
    assert np.nanmax(errs) > 1.01 * np.nanmin(errs)
    # what is shared was formed once per fold (+ the final fit on all samples), not per λ:
    # the scaled rows of every level, and the normal equations of the lowest level (or
    # the single model) once per fold and α
    folds = cfg.folds + 1
    levels = 1 if cfg.single else 3
    alphas = len(cfg.alpha_candidates)
    share = cache.shared
    assert share.formed["design"] == levels * folds
    assert share.formed["weighted"] == alphas * cfg.folds + 1  # the final fit: chosen α
    assert share.reused["weighted"] == alphas * (len(LAMS) - 1) * cfg.folds
    assert cache.fits["cv"] == alphas * len(LAMS) * cfg.folds * levels


def test_a_search_shares_folds_across_orders_and_gets_each_orders_own_law(demos: Path) -> None:
    cfg = FitSettings(lam_grid=LAMS, folds=FOLDS)
    orders = ["hit,move,orient", "move,hit,orient", "orient,hit,move"]
    cache = fitmod.LevelCache()
    with load_demos(demos) as d, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = fitmod._prepare(d, orders[0], cfg, validate=False)
        laws = [
            fitmod._fit_problem(
                d, fitmod._reorder(base, tuple(o.split(","))), cfg, progress=False, cache=cache
            )
            for o in orders
        ]
    for order, law in zip(orders, laws, strict=True):
        _assert_same_law(law, _fit(demos, order, cfg, shared=False))
    # one design per primitive and fold for all three orders (not one per order), and the
    # lowest level's normal equations once per distinct lowest primitive and fold
    folds = cfg.folds + 1
    assert cache.shared.formed["design"] == 3 * folds
    assert cache.shared.reused["design"] > 0
    assert cache.shared.formed["weighted"] == 2 * folds  # orient, then move at the bottom


def _hard_demos(tmp_path: Path, preset: Preset, robot: Robot) -> Path:
    """q̇ = 0 everywhere (seven zero feature columns: Φ rank-deficient) and every sample
    repeated 20 times, for two primitives."""
    rng = np.random.default_rng(11)
    samples = {}
    for name in ("hit", "move"):
        s = teacher_samples(
            preset, robot, name, 30, rng, offset=np.zeros(7), sigma=0.5, qd_scale=0.0
        )
        samples[name] = {k: np.concatenate([v] * 20) for k, v in s.items()}
    return write_synthetic_demos(tmp_path / "hard.h5", preset, samples)


def test_rank_deficient_levels_take_the_same_svd_fallback_in_both_paths(
    tmp_path: Path, preset: Preset, robot: Robot, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _hard_demos(tmp_path, preset, robot)
    calls: list[float] = []
    svd = cholesky.svd_ridge

    def counted(Xw: np.ndarray, Yw: np.ndarray, lam: float) -> np.ndarray:
        calls.append(lam)
        return svd(Xw, Yw, lam)

    monkeypatch.setattr(cholesky, "svd_ridge", counted)
    for settings in (
        {"lam_grid": (0.0, 1e-12, 1e-6, 1.0)},
        {"lam": 0.0},
        {"single": True, "lam_grid": (0.0, 1.0)},
    ):
        cfg = FitSettings(scaling="none", **settings)  # raw zero columns: singular at λ = 0
        calls.clear()
        got = _fit(path, "hit,move", cfg, shared=True)
        shared_calls = sorted(calls)
        calls.clear()
        ref = _fit(path, "hit,move", cfg, shared=False)
        # the same grid points of the same levels fell back to the SVD, and it answered alike
        assert shared_calls == sorted(calls) and 0.0 in shared_calls, settings
        _assert_same_law(got, ref)
        assert all(np.isfinite(lv.theta).all() for lv in got.levels)  # type: ignore[union-attr]


@pytest.mark.parametrize(
    "settings",
    [
        {"approx": "nystroem", "components": 60},
        {"approx": "nystroem", "components": 60, "regularizer": "crkr", "single": True},
        {"approx": "exact", "max_support": 150, "kernel": "rbf"},
    ],
)
def test_kernel_levels_share_folds_with_the_same_law(demos: Path, settings: dict[str, Any]) -> None:
    lams = (1e-3, 1e-1, 10.0)
    cfg = FitSettings(model="kernel", lam_grid=lams, folds=3, **settings)
    cache = fitmod.LevelCache()
    got = _fit(demos, "hit,move,orient", cfg, shared=True, cache=cache)
    _assert_same_law(got, _fit(demos, "hit,move,orient", cfg, shared=False))
    memos = cache.shared.nystroem_memos()
    if cfg.approx != "nystroem":
        assert memos == []
        return
    # the lowest level (or the single model): FᵀΩF, FᵀΩU and P formed once per fold for the
    # whole grid; above it P is reused while only the weights change with λ
    folds = cfg.folds + 1
    assert len(memos) == folds * (1 if cfg.single else 3)
    assert sum(m.reused["normal"] for m in memos) >= cfg.folds * (len(lams) - 1)
    assert sum(m.reused["projection"] for m in memos) >= cfg.folds * (len(lams) - 1) * (
        1 if cfg.single else 3
    )
