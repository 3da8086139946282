"""Soft priorities: the blend of strict orders' laws, its law/3 file, its tuning by optuna
and ``search --strategy soft``."""

from __future__ import annotations

import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.io import integrity
from prioctl.io.laws import LawFileError, load_law
from prioctl.laws.fit import fit_law
from prioctl.laws.law import BlendWeightsError, PrioritizedLaw, blend_laws
from prioctl.soft import neighbours, tune_soft, weights_of

ORDERS = ("hit,move,orient", "orient,move,hit", "move,hit,orient")


@pytest.fixture(scope="module")
def strict(default_demos: Path) -> list[PrioritizedLaw]:
    """Three strict orders' laws on the default recording: two linear, one exact kernel."""
    return [
        fit_law(default_demos, ORDERS[0]),
        fit_law(default_demos, ORDERS[1]),
        fit_law(default_demos, ORDERS[2], model="kernel", max_support=300, lam=1.0),
    ]


def _states(law: PrioritizedLaw, n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(-1.5, 1.5, law.nv)
        qd = rng.normal(size=law.nv)
        xdd = {k: rng.normal(scale=5.0, size=d) for k, d in law.primitives.items()}
        yield q, qd, xdd


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def test_all_weight_on_one_order_gives_that_orders_commands(strict: list[PrioritizedLaw]) -> None:
    for k, law in enumerate(strict):
        w = np.zeros(len(strict))
        w[k] = 1.0
        soft = blend_laws(strict, w)
        assert soft.order == law.order  # the order of the largest weight
        for q, qd, xdd in _states(law, 40, seed=k):
            assert _rel(soft.control(q, qd, xdd), law.control(q, qd, xdd)) <= 1e-12
        rng = np.random.default_rng(10 + k)
        Q, QD = rng.uniform(-1.5, 1.5, (25, law.nv)), rng.normal(size=(25, law.nv))
        XDD = {n: rng.normal(size=(25, d)) for n, d in law.primitives.items()}
        assert _rel(soft.control_batch(Q, QD, XDD), law.control_batch(Q, QD, XDD)) <= 1e-12


def test_a_blend_is_the_weighted_sum_of_its_orders_commands(strict: list[PrioritizedLaw]) -> None:
    w = np.array([0.2, 0.3, 0.5])
    soft = blend_laws(strict, w)
    for q, qd, xdd in _states(strict[0], 40, seed=3):
        want = sum(x * law.control(q, qd, xdd) for x, law in zip(w, strict, strict=True))
        # the exact kernel level runs in float32 in control(): ~1e-6 relative
        assert _rel(soft.control(q, qd, xdd), want) <= 1e-5
    rng = np.random.default_rng(4)
    Q, QD = rng.uniform(-1.5, 1.5, (30, 7)), rng.normal(size=(30, 7))
    XDD = {n: rng.normal(size=(30, d)) for n, d in strict[0].primitives.items()}
    want = sum(x * law.control_batch(Q, QD, XDD) for x, law in zip(w, strict, strict=True))
    assert _rel(soft.control_batch(Q, QD, XDD), want) <= 1e-12  # float64 throughout
    offsets = soft.level_offsets(Q, QD, XDD)
    assert len(offsets) == 9  # every order's levels, each times its weight
    u0 = soft.nullspace(Q, QD)
    assert _rel(u0 + sum(offsets.values()), want) <= 1e-12


def test_the_law3_file_round_trips_and_validates(strict, tmp_path: Path) -> None:
    from prioctl.io.layout import validate_file

    tuned = {
        "level": "harsh",
        "episodes": 20,
        "episode_seed": 1,
        "cap": 30,
        "trials": 2,
        "sampler": "tpe",
        "seed": 4,
        "objective": "mean hits",
        "best_trial": 1,
        "trial_weights": np.array([[1.0, 0.0, 0.0], [0.25, 0.25, 0.5]]),
        "trial_mean_hits": np.array([20.5, 21.0]),
    }
    soft = blend_laws(strict, [0.25, 0.25, 0.5], tuned=tuned)
    path = soft.save(tmp_path / "soft.h5")
    with h5py.File(path) as f:
        assert f.attrs["prioctl_format"] == "law/3"
    assert validate_file(path) == []
    back = load_law(path)
    assert back.blend is not None and soft.blend is not None
    assert back.blend.orders == soft.blend.orders
    assert np.array_equal(back.blend.weights, soft.blend.weights)
    assert back.blend.component == soft.blend.component
    for key, val in tuned.items():
        got = back.blend.tuned[key]
        assert np.array_equal(got, val) if isinstance(val, np.ndarray) else got == val, key
    for q, qd, xdd in _states(soft, 10, seed=5):
        assert np.array_equal(back.control(q, qd, xdd), soft.control(q, qd, xdd))
    # a strict law still writes law/2
    with h5py.File(strict[0].save(tmp_path / "strict.h5")) as f:
        assert f.attrs["prioctl_format"] == "law/2"


@pytest.mark.parametrize(
    ("weights", "match"),
    [
        ([0.5, 0.4, 0.2], "sum to 1.1"),  # the reader's own check
        ([0.5, 0.6, -0.1], "-0.1 at index 2"),  # the layout's minimum
        ([0.5, np.nan, 0.5], "index 1"),  # the layout's finite
    ],
)
def test_weights_that_are_not_convex_in_a_file_are_one_line(
    strict, tmp_path: Path, weights: list[float], match: str
) -> None:
    path = blend_laws(strict, [0.2, 0.3, 0.5]).save(tmp_path / "soft.h5")
    with h5py.File(path, "r+") as f:
        f["soft/weights"][...] = np.asarray(weights)
        integrity.write_manifest(f)  # the checksums agree: only the weights are wrong
    with pytest.raises(LawFileError, match=match) as info:
        load_law(path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg and "/soft/weights" in msg
    from prioctl_cli.main import cli

    res = CliRunner().invoke(cli, ["inspect", str(path)])
    assert res.exit_code != 0 and "Traceback" not in res.output


def test_blend_laws_refuses_what_it_cannot_blend(strict, default_single: Path) -> None:
    with pytest.raises(BlendWeightsError, match="sum to"):
        blend_laws(strict, [0.5, 0.5, 0.5])
    with pytest.raises(BlendWeightsError, match="one weight per law"):
        blend_laws(strict, [0.5, 0.5])
    soft = blend_laws(strict, [0.5, 0.5, 0.0])
    with pytest.raises(ValueError, match="already a blend"):
        blend_laws([soft, strict[0]], [0.5, 0.5])
    other = PrioritizedLaw(
        order=strict[0].order,
        primitives=strict[0].primitives,
        levels=strict[0].levels,
        q0=strict[0].q0 + 0.1,  # another posture: another u0
        kp=strict[0].kp,
        kd=strict[0].kd,
        robot_sha256=strict[0].robot_sha256,
    )
    with pytest.raises(ValueError, match="null-space control"):
        blend_laws([strict[0], other], [0.5, 0.5])


def test_weights_of_reaches_every_vertex_and_the_centre() -> None:
    assert np.array_equal(weights_of([0.0, 1.0, 0.0]), [0.0, 1.0, 0.0])
    assert np.allclose(weights_of([0.0, 0.0, 0.0]), 1 / 3)
    assert np.allclose(weights_of([0.2, 0.2, 0.4]), [0.25, 0.25, 0.5])
    assert neighbours(["calm", "mild", "rough", "harsh", "extreme"], "harsh") == [
        "rough",
        "harsh",
        "extreme",
    ]
    assert neighbours(["calm", "mild"], "calm") == ["calm", "mild"]


def _tune(strict, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # optuna's WilcoxonPruner is "experimental"
        return tune_soft(strict, level="harsh", episodes=3, cap=4, trials=5, block=3, **kw)


@pytest.mark.parametrize("sampler", ["cmaes", "tpe"])
def test_the_tuning_is_seeded_same_seed_same_weights(strict, sampler: str) -> None:
    a = _tune(strict, sampler=sampler, seed=3)
    b = _tune(strict, sampler=sampler, seed=3)
    c = _tune(strict, sampler=sampler, seed=4)
    assert np.array_equal(a.trial_weights, b.trial_weights)
    assert np.array_equal(a.weights, b.weights)
    assert np.array_equal(a.trial_mean_hits, b.trial_mean_hits)
    assert not np.array_equal(a.trial_weights[2:], c.trial_weights[2:])  # the seed matters
    # trial 0 is the best order alone, trial 1 the uniform blend
    assert np.array_equal(a.trial_weights[0], [1.0, 0.0, 0.0])
    assert np.allclose(a.trial_weights[1], 1 / 3)
    # the pick played every episode and scored at least the best order alone
    assert not a.pruned[a.best_trial]
    assert a.mean_hits >= a.trial_mean_hits[0]
    free = _tune(strict, sampler=sampler, seed=3, guard=False)  # the trial with most hits
    assert free.mean_hits == max(
        m for m, p in zip(free.trial_mean_hits, free.pruned, strict=True) if not p
    )
    assert a.law.blend is not None and np.array_equal(a.law.blend.weights, a.weights)
    assert a.law.blend.tuned["level"] == "harsh" and a.law.blend.tuned["cap"] == 4


def test_the_guard_keeps_a_blend_only_where_it_beats_the_best_order_alone() -> None:
    from prioctl.soft import _pick

    rng = np.random.default_rng(0)
    base = rng.integers(5, 25, size=20)
    w = np.ones(3) / 3

    def rec(*hits):
        return [(w, float(np.mean(h)), False) for h in hits], [list(h) for h in hits]

    lucky = base + rng.choice([-3, 4], size=20)  # +0.5 in the mean, noise of ±3.5
    better = base + 3  # 3 more hits on every episode
    record, hits = rec(base, lucky, better)
    assert _pick(record, hits, guard=True)[0] == 2  # separated, Holm over two comparisons
    record, hits = rec(base, lucky)
    assert _pick(record, hits, guard=True) == (0, None)  # not separated: the order alone
    assert _pick(record, hits, guard=False)[0] == 1  # the most hits
    record, hits = rec(base, base + 9)
    record[1] = (w, record[1][1], True)  # pruned: never picked
    assert _pick(record, hits, guard=True) == (0, None)


def test_a_soft_law_with_one_order_plays_that_orders_episodes(strict) -> None:
    """In closed loop (the fast path), to the hit."""
    from prioctl.evaluation import evaluate

    soft = blend_laws(strict, [0.0, 1.0, 0.0])
    kw = {"episodes": 3, "cap": 6, "level": "harsh", "progress": False}
    assert evaluate(soft, **kw).hits == evaluate(strict[1], **kw).hits


def test_tune_soft_bad_input(strict) -> None:
    from prioctl.errors import InvalidParameterError, UnknownNameError

    with pytest.raises(InvalidParameterError, match="two or more"):
        tune_soft(strict[:1])
    with pytest.raises(UnknownNameError, match="sampler"):
        tune_soft(strict, sampler="random")
    with pytest.raises(InvalidParameterError, match="trials"):
        tune_soft(strict, trials=0)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--strategy", "soft", "--soft-orders", "1"], "--soft-orders"),
        (["--strategy", "race", "--trials", "3"], "--trials is for --strategy soft"),
        (["--strategy", "greedy", "--sampler", "tpe"], "--sampler is for --strategy soft"),
        (["--strategy", "simulated-annealing"], "--strategy"),
        (["--strategy", "soft", "--episodes", "10", "--budget", "4"], "budget"),
    ],
)
def test_search_soft_bad_input_is_one_line(
    default_demos: Path, args: list[str], match: str
) -> None:
    from prioctl_cli.main import cli

    res = CliRunner().invoke(cli, ["search", str(default_demos), *args])
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    assert match in res.output
    errors = [ln for ln in res.output.splitlines() if "rror" in ln]
    assert len(errors) == 1, res.output


def test_search_soft_writes_the_soft_law_and_its_comparison(
    default_demos: Path, tmp_path: Path
) -> None:
    import json

    from prioctl_cli.main import cli

    out = tmp_path / "s"
    res = CliRunner().invoke(
        cli,
        [
            "search", str(default_demos), "--strategy", "soft", "--level", "harsh",
            "--episodes", "5", "--cap", "3", "--trials", "3", "--soft-orders", "2",
            "--quiet", "-o", str(out),
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    law = load_law(out / "laws" / "soft.h5")
    assert law.blend is not None and len(law.blend.orders) == 2
    data = json.loads((out / "search.json").read_text())
    soft = data["soft"]
    assert soft["compared_with"] == data["pick"]
    assert ",".join(law.blend.orders[0]) == soft["orders"][0]  # the pick first
    assert list(soft["comparison"]) == ["rough", "harsh", "extreme"]
    assert soft["trials"] == len(soft["history"]) == 3  # every trial's weights and mean
    assert soft["history"][0]["weights"] == [1.0, 0.0]
    for c in soft["comparison"].values():
        assert c["episodes"] == 5 and c["a"] == "soft"
    assert "soft −" in res.output


def test_a_law3_whose_levels_disagree_with_its_blend_is_one_line(strict, tmp_path: Path) -> None:
    path = blend_laws(strict, [0.25, 0.25, 0.5]).save(tmp_path / "soft.h5")
    with h5py.File(path, "r+") as f:
        for key in f["levels"]:
            f["levels"][key].attrs["component"] = np.int64(0)  # every level in order 0
        integrity.write_manifest(f)
    with pytest.raises(LawFileError, match="order 0 of the blend is hit,move,orient") as info:
        load_law(path)
    assert "\n" not in str(info.value) and f"{path}:/soft" in str(info.value)
    path = blend_laws(strict, [0.25, 0.25, 0.5]).save(tmp_path / "soft2.h5")
    with h5py.File(path, "r+") as f:
        f["law"].attrs["order"] = ["hit", "move", "orient"]  # not the largest weight's
        integrity.write_manifest(f)
    with pytest.raises(LawFileError, match="not the blend's order of the largest weight"):
        load_law(path)


def test_a_blend_of_one_order_twice_keeps_every_level_apart(strict) -> None:
    """Two laws of the same order (a linear and a kernel one, say) stay two components."""
    soft = blend_laws([strict[0], strict[0]], [0.5, 0.5])
    rng = np.random.default_rng(8)
    Q, QD = rng.uniform(-1.5, 1.5, (10, 7)), rng.normal(size=(10, 7))
    XDD = {n: rng.normal(size=(10, d)) for n, d in strict[0].primitives.items()}
    offsets = soft.level_offsets(Q, QD, XDD)
    assert len(offsets) == 6
    total = soft.nullspace(Q, QD) + sum(offsets.values())
    assert _rel(total, soft.control_batch(Q, QD, XDD)) <= 1e-12
    assert "diagnostics" not in soft.meta or soft.meta["diagnostics"] is None  # law 0's own
