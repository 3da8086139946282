"""The defaults on a default recording: every order fitted with them does its tasks
offline (held-out task-space error within 2.5× the single model's) and in closed loop (at
least 90 % of the oracle's mean hits at ``calm``, cap 100, 10 episodes)."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import pytest

from prioctl.evaluation import evaluate
from prioctl.io.laws import load_law
from prioctl.laws.fit import fit_law

ORDERS = [",".join(p) for p in itertools.permutations(("hit", "move", "orient"))]
EPISODES, CAP, SEED = 10, 100, 0


@pytest.fixture(scope="module")
def study(default_demos: Path, default_single: Path) -> dict[str, Any]:
    demos = default_demos
    single = load_law(default_single)
    oracle = evaluate(oracle=True, episodes=EPISODES, cap=CAP, seed=SEED, jobs=2)
    return {"demos": demos, "single": single, "oracle": oracle}


@pytest.mark.slow
@pytest.mark.parametrize("order", ORDERS)
def test_each_order_with_the_defaults_does_its_tasks(
    study: dict[str, Any], order: str, tmp_path: Path
) -> None:
    law = fit_law(study["demos"], order)
    assert law.meta["lam_rule"] != "given" and law.meta["scaling"] == "shared"
    ratio = law.meta["diagnostics"].mean / study["single"].meta["diagnostics"].mean
    assert ratio <= 2.5, ratio
    res = evaluate(law.save(tmp_path / "law.h5"), episodes=EPISODES, cap=CAP, seed=SEED, jobs=2)
    assert res.mean >= 0.9 * study["oracle"].mean, (res.hits, study["oracle"].hits)
