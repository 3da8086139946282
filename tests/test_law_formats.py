"""Law files: ``law/2`` round trips (scaling, rule, diagnostics, whitened kernel levels), and
the committed ``law/1`` file of prioctl 0.1 still loads and runs (``tests/data``)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from prioctl.errors import PrioctlError
from prioctl.io.integrity import UnverifiedFileWarning
from prioctl.io.laws import load_law
from prioctl.io.layout import validate_file
from prioctl.laws.fit import fit_law
from prioctl.laws.settings import FitSettings
from prioctl.recorder import record

LAW1 = Path(__file__).parent / "data" / "law1_linear.h5"


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record(tmp_path_factory.mktemp("fmt") / "d.h5", seconds=2.0, seed=8, progress=False)


def _states(rng: np.random.Generator, law, n: int = 40):  # type: ignore[no-untyped-def]
    q = law.q0 + rng.normal(scale=0.05, size=(n, law.nv))
    qd = rng.normal(scale=0.3, size=(n, law.nv))
    xdd = {k: rng.normal(scale=2.0, size=(n, d)) for k, d in law.primitives.items()}
    return q, qd, xdd


def test_the_committed_law1_file_loads_and_runs_as_its_arrays_say() -> None:
    """u = u₀ + Σ_n ((φ_n − μ_n)/σ_n) θ_n, from the file's own arrays read with h5py."""
    assert validate_file(LAW1) == []
    with pytest.warns(UnverifiedFileWarning, match="carries no checksums"):  # prioctl 0.1
        law = load_law(LAW1)
    assert law.meta["format"] == "law/1" and law.meta["scaling"] == "per-level"
    assert law.meta["diagnostics"] is None
    q, qd, xdd = _states(np.random.default_rng(0), law)
    with h5py.File(LAW1, "r") as f:
        nul = f["nullspace"].attrs
        u = -nul["kd"] * qd - nul["kp"] * (q - nul["q0"])
        for key in f["levels"]:
            g = f["levels"][key]
            inputs = [x.decode() if isinstance(x, bytes) else str(x) for x in g.attrs["inputs"]]
            phi = np.concatenate([*(xdd[n] for n in inputs), qd, q, np.ones((len(q), 1))], axis=1)
            u = u + ((phi - g["scaler_mean"][()]) / g["scaler_scale"][()]) @ g["theta"][()]
    np.testing.assert_allclose(law.control_batch(q, qd, xdd), u, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "settings",
    [
        FitSettings(lam=1.0),
        FitSettings(lam=1.0, scaling="whitened", rule="task"),
        FitSettings(lam=1.0, model="kernel", max_support=300, scaling="whitened"),
        FitSettings(lam=1.0, model="kernel", kernel="rbf", max_support=300),
        FitSettings(lam=1.0, single=True, model="kernel", max_support=300),
    ],
)
def test_law2_round_trip_keeps_commands_scaling_rule_and_diagnostics(
    demos: Path, tmp_path: Path, settings: FitSettings
) -> None:
    law = fit_law(demos, "hit,move,orient", settings)
    path = law.save(tmp_path / "law.h5")
    assert validate_file(path) == []
    again = load_law(path, kernel_dtype=np.float64)
    assert again.meta["format"] == "law/2"
    for key in ("scaling", "rule", "folds", "lam", "model"):
        assert again.meta[key] == law.meta[key], key
    d0, d1 = law.meta["diagnostics"], again.meta["diagnostics"]
    assert d1.primitives == d0.primitives
    np.testing.assert_array_equal(d1.relative, d0.relative)
    np.testing.assert_array_equal(d1.joint, d0.joint)
    q, qd, xdd = _states(np.random.default_rng(1), law)
    ref = law.control_batch(q, qd, xdd)
    np.testing.assert_allclose(again.control_batch(q, qd, xdd), ref, rtol=1e-12, atol=1e-12)
    # the one-state path (folded whitening, augmented kernel plan) agrees with the batch
    for t in range(0, len(q), 7):
        one = {k: v[t] for k, v in xdd.items()}
        np.testing.assert_allclose(
            again.control(q[t], qd[t], one), ref[t], rtol=1e-9, atol=1e-9 * np.abs(ref).max()
        )
    whitened = settings.scaling == "whitened"
    for lev in again.levels:
        assert (lev.whitening is not None) == (whitened and lev.is_kernel)


def test_fit_settings_refuse_bad_values_before_any_data_is_read(tmp_path: Path) -> None:
    for kw, match in (
        ({"scaling": "global"}, r"Unknown scaling 'global'.*'shared'"),
        ({"rule": "hits"}, r"Unknown rule 'hits'.*'task'"),
        ({"lam": -1.0}, r"'lam' parameter"),
        ({"alpha": 0.0}, r"'alpha' parameter"),
        ({"folds": 1}, r"'folds' parameter"),
        ({"lam_grid": []}, r"'lam_grid' parameter"),
        ({"max_support": 0}, r"'max_support'"),
    ):
        with pytest.raises(PrioctlError, match=match):
            FitSettings(**kw)  # type: ignore[arg-type]
        with pytest.raises(PrioctlError, match=match):
            fit_law(tmp_path / "missing.h5", "hit", **kw)
    with pytest.raises(PrioctlError, match=r"Unknown fit setting 'lamda'"):
        FitSettings().replace(lamda=1.0)
    assert FitSettings(lam_grid=[1, 10]).lam_candidates == (1.0, 10.0)
