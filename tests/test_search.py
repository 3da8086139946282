"""Ordering search: the level cache of Algorithm 1, the strategies on synthetic
scores with a known best order, the CLI's bad input."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.laws.fit import fit_law
from prioctl.ordering import (
    SCREEN_LIMIT,
    exhaustive_orders,
    greedy_budget,
    greedy_order,
    screened_orders,
    search,
)
from prioctl.recorder import record

PRIMS = ("hit", "move", "orient")


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("search") / "demos.h5"
    record(out, seconds=1.5, seed=5, progress=False)
    return out


def _same_levels(a, b) -> None:
    assert a.order == b.order and a.primitives == b.primitives
    for la, lb in zip(a.levels, b.levels, strict=True):
        assert la.name == lb.name and la.inputs == lb.inputs
        for key in ("theta", "mean", "scale", "whitening", "support", "dual_coef"):
            x, y = getattr(la, key), getattr(lb, key)
            assert (x is None) == (y is None), key
            if x is not None:
                np.testing.assert_array_equal(x, y, err_msg=key)
        assert la.bandwidth == lb.bandwidth


@pytest.mark.parametrize(
    "extra",
    [
        {"scaling": "whitened"},
        {"scaling": "per-level"},
        {"model": "kernel", "max_support": 150},
    ],
)
def test_cached_laws_equal_fits_from_scratch(demos: Path, extra: dict) -> None:
    res = search(
        demos, "screened", top=1, lam=1.0, folds=2, episodes=1, cap=1, progress=False, **extra
    )
    assert res.level_fits == 15
    for o in res.orders:
        _same_levels(o.law, fit_law(demos, o.order, lam=1.0, folds=2, progress=False, **extra))


def test_exhaustive_fixed_lam_caches_levels(demos: Path) -> None:
    res = search(demos, "exhaustive", lam=1.0, folds=2, episodes=1, cap=2, progress=False)
    assert sorted(o.order for o in res.orders) == sorted(itertools.permutations(PRIMS))
    assert all(o.evaluated for o in res.orders) and len(res.evaluated) == 6
    # bottoms: 3 single primitives; middles: 6 (primitive, one below); tops: 6
    assert res.level_fits == 3 + 6 + 6 == 15
    assert res.level_fits_uncached == 18
    # the diagnostics' folds are cached alike: 15 per fold
    assert res.cv_level_fits == 15 * 2
    for o in res.orders:
        scratch = fit_law(demos, o.order, lam=1.0, folds=2, progress=False)
        _same_levels(o.law, scratch)
        np.testing.assert_array_equal(
            o.law.meta["diagnostics"].relative, scratch.meta["diagnostics"].relative
        )
    d = res.to_dict()
    assert d["level_fits"] == 15 and d["episodes_spent"] == 6


def test_auto_lam_cv_fits_cached_and_reported(demos: Path) -> None:
    grid = (1e-2, 1e2)
    res = search(
        demos, "screened", lam_grid=grid, folds=2, top=1, episodes=1, cap=1, progress=False
    )
    # every (level, λ, fold) fitted once: 15 × 2 λ × 2 folds, not 18 × 2 × 2
    assert res.cv_level_fits == 15 * len(grid) * 2
    # final fits: the distinct (primitive, primitives below, chosen λ) of the six orders
    keys = set()
    for o in res.orders:
        for i, p in enumerate(o.order):
            keys.add((p, o.order[i + 1 :], o.lam))
    assert res.level_fits == len(keys)
    assert len(res.evaluated) == 1
    for o in res.orders:
        scratch = fit_law(demos, o.order, lam_grid=grid, folds=2, progress=False)
        assert scratch.meta["lam"] == o.lam
        _same_levels(o.law, scratch)
    # screened spent its episodes on the order with the lowest held-out error
    best_offline = min(res.orders, key=lambda o: o.held_out)
    assert res.best.order == best_offline.order


def test_same_seed_same_result_for_jobs(demos: Path) -> None:
    kw = {"lam": 1.0, "folds": 2, "episodes": 3, "cap": 20, "progress": False, "level": "harsh"}
    a = search(demos, "greedy", jobs=1, **kw)
    b = search(demos, "greedy", jobs=2, **kw)
    assert [(o.order, o.hits) for o in a.orders] == [(o.order, o.hits) for o in b.orders]
    hits = [h for o in a.orders for h in (o.hits or [])]
    assert len(set(hits)) > 1, "every episode alike: the comparison could not fail"


# -- the strategies on synthetic scores ----------------------------------------------------
def _kendall_score(target: tuple[int, ...]):
    pos = {p: i for i, p in enumerate(target)}

    def score(order: tuple[int, ...]) -> float:
        inv = sum(1 for i, j in itertools.combinations(order, 2) if pos[i] > pos[j])
        return -float(inv)

    return score


def _weighted_score(w: np.ndarray):
    def score(order: tuple[int, ...]) -> float:  # a primitive's weight counts more on top
        n = len(order)
        return float(sum(w[p] * (n - i) for i, p in enumerate(order)))

    return score


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7])
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("kind", ["kendall", "weighted"])
def test_greedy_finds_known_best_within_budget(n: int, seed: int, kind: str) -> None:
    rng = np.random.default_rng([n, seed])
    prims = tuple(range(n))
    if kind == "kendall":
        target = tuple(int(x) for x in rng.permutation(n))
        base = _kendall_score(target)
    else:
        w = rng.normal(size=n)
        target = tuple(int(x) for x in np.argsort(-w))
        base = _weighted_score(w)
    calls: list[tuple[int, ...]] = []

    def score(order: tuple[int, ...]) -> float:
        calls.append(order)
        return base(order)

    best = greedy_order(prims, score)
    assert best == target
    assert len(calls) == len(set(calls)), "an order was scored twice"
    assert len(calls) <= greedy_budget(n)
    assert greedy_budget(n) <= 1.5 * n * n  # O(n²)


@pytest.mark.parametrize("n", [3, 5, SCREEN_LIMIT + 1])
@pytest.mark.parametrize("seed", range(4))
def test_screened_top1_finds_best_when_offline_ranks_perfectly(n: int, seed: int) -> None:
    rng = np.random.default_rng([7, n, seed])
    w = rng.normal(size=n)
    true = _weighted_score(w)
    target = tuple(int(x) for x in np.argsort(-w))
    # an offline error that ranks every order as the true score does (a monotone map)
    picked = screened_orders(tuple(range(n)), lambda o: math.exp(-0.1 * true(o)), 1)
    assert picked == [target]


def test_exhaustive_orders_are_all_permutations() -> None:
    orders = exhaustive_orders(("a", "b", "c", "d"))
    assert len(orders) == 24 == len(set(orders))
    assert all(sorted(o) == ["a", "b", "c", "d"] for o in orders)


# -- bad input -----------------------------------------------------------------------------
def _cli(args: list[str]):
    from cli.main import cli

    return CliRunner().invoke(cli, args)


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--strategy", "bogus"], ["bogus", "exhaustive", "greedy", "screened"]),
        (["--strategy", "screened", "--top", "0"], ["--top", "0"]),
    ],
)
def test_cli_bad_input_one_line(demos: Path, tmp_path: Path, extra: list[str], words) -> None:
    out = tmp_path / "results"
    r = _cli(["search", str(demos), *extra, "-o", str(out)])
    assert r.exit_code != 0
    assert "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert all(w in r.output for w in words), r.output
    assert not out.exists()


def test_top_is_ignored_outside_screened(demos: Path) -> None:
    with pytest.warns(UserWarning, match="screened"):
        res = search(demos, "greedy", lam=1.0, folds=2, episodes=1, cap=1, top=2, progress=False)
    assert res.top is None


def test_cli_refuses_too_many_primitives(demos: Path, tmp_path: Path, monkeypatch) -> None:
    import prioctl.ordering as ordering

    monkeypatch.setattr(ordering, "EXHAUSTIVE_LIMIT", 2)
    out = tmp_path / "results"
    r = _cli(["search", str(demos), "--lam", "1", "-o", str(out)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "3 primitives" in r.output and "6 orders" in r.output and "--force" in r.output
    assert len(r.output.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_output_that_is_a_file_or_unwritable(demos: Path, tmp_path: Path) -> None:
    f = tmp_path / "afile"
    f.write_text("keep")
    r = _cli(["search", str(demos), "--lam", "1", "-o", str(f)])
    assert r.exit_code == 1 and "is a file" in r.output and f.read_text() == "keep"
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        import os

        # as root, permissions do not stop us: /proc takes no new files either
        target = Path("/proc/prioctl-test/out") if os.access(locked, os.W_OK) else locked / "out"
        r = _cli(["search", str(demos), "--lam", "1", "-o", str(target)])
        assert r.exit_code == 1 and "not writable" in r.output and "Traceback" not in r.output
        assert len(r.output.strip().splitlines()) == 1
        assert list(locked.iterdir()) == [] and not target.exists()
    finally:
        locked.chmod(0o700)


def test_library_bad_strategy_and_primitives_name_the_argument(demos: Path) -> None:
    from prioctl.errors import PrioctlError

    with pytest.raises(PrioctlError, match="strategy") as e:
        search(demos, "bogus", lam=1.0, progress=False)
    assert "exhaustive" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(PrioctlError, match="--primitives") as e:
        search(demos, "greedy", primitives="hit,bogus", lam=1.0, progress=False)
    assert "bogus" in str(e.value)
    with pytest.raises(PrioctlError, match="primitives") as e:
        search(demos, "greedy", primitives="hit,hit", lam=1.0, progress=False)
    assert "search" in str(e.value) and "fit_law" not in str(e.value)
    with pytest.raises(PrioctlError, match="top"):
        search(demos, "greedy", lam=1.0, top=0, progress=False)  # refused, not "ignored"


def test_cli_top_outside_screened_is_one_warning_line(demos: Path) -> None:
    args = ["search", str(demos), "--strategy", "greedy", "--primitives", "hit,move"]
    r = _cli([*args, "--lam", "1", "--episodes", "1", "--cap", "1", "--top", "2", "--quiet"])
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.output.splitlines() if "--top" in ln]
    assert len(warn) == 1 and warn[0].startswith("warning:") and "screened" in warn[0]
    assert "UserWarning" not in r.output


def test_save_search_refuses_a_previous_search_and_replaces_it_whole(
    demos: Path, tmp_path: Path
) -> None:
    from prioctl.errors import PrioctlError
    from prioctl.ordering import save_search

    out = tmp_path / "deep" / "res"
    kw = {"lam": 1.0, "episodes": 1, "cap": 1, "progress": False}
    a = search(demos, "exhaustive", primitives="hit,move,orient", **kw)
    save_search(a, out)
    assert len(list((out / "laws").iterdir())) == 6
    before = (out / "search.json").read_bytes()
    b = search(demos, "exhaustive", primitives="hit,move", **kw)
    with pytest.raises(PrioctlError, match="previous search"):
        save_search(b, out)
    assert (out / "search.json").read_bytes() == before
    save_search(b, out, overwrite=True)
    names = sorted(p.name for p in (out / "laws").iterdir())
    assert names == ["hit-move.h5", "move-hit.h5"]  # no law of the earlier search stays
    assert json.loads((out / "search.json").read_text())["orders_evaluated"] == 2
    assert [p.name for p in out.parent.iterdir()] == ["res"]  # no staging folder left


def test_cli_refuses_a_previous_search_before_any_work(demos: Path, tmp_path: Path) -> None:
    out = tmp_path / "res"
    out.mkdir()
    (out / "search.json").write_text("{}")
    r = _cli(["search", str(demos), "--lam", "1", "-o", str(out)])
    assert r.exit_code == 1 and "--overwrite" in r.output and "Traceback" not in r.output
    assert (out / "search.json").read_text() == "{}"


def test_cli_json_and_outputs(demos: Path, tmp_path: Path) -> None:
    out = tmp_path / "res"
    r = _cli(
        [
            "search",
            str(demos),
            "--strategy",
            "screened",
            "--top",
            "2",
            "--lam",
            "1",
            "--folds",
            "2",
            "--episodes",
            "1",
            "--cap",
            "2",
            "--json",
            "--quiet",
            "-o",
            str(out),
        ]
    )
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["level_fits"] == 15 and d["orders_fitted"] == 6 and d["orders_evaluated"] == 2
    assert len(list((out / "laws").glob("*.h5"))) == 2
    assert json.loads((out / "search.json").read_text())["best"] == d["best"]
    from prioctl.environment import environment

    assert d["environment"] == environment()  # what the result was made with


def test_bouncing5_splits_the_three_primitives() -> None:
    from prioctl.preset import load_preset

    three, five = load_preset("bouncing"), load_preset("bouncing5")
    assert len(five.primitive_names) == 5
    comps3 = sorted(c for n in three.primitive_names for c in three.primitive(n).task.components)
    comps5 = sorted(c for n in five.primitive_names for c in five.primitive(n).task.components)
    assert comps3 == comps5
    assert all(five.primitive(n).task.dim == 1 for n in five.primitive_names)
    assert five.evaluation.ladder == three.evaluation.ladder


def test_race_plays_the_same_episodes_as_exhaustive_and_keeps_to_its_budget(
    demos: Path,
) -> None:
    """Common random numbers: a raced order's hits on its episodes are exhaustive's on the
    same episodes (the blocks are episodes 0, 1, 2, ... of one seed), the budget is kept,
    and the pick is a survivor."""
    kw = {"lam": 1.0, "folds": 2, "episodes": 10, "cap": 4, "level": "harsh", "progress": False}
    ex = search(demos, "exhaustive", **kw)
    full = {o.order: o.hits for o in ex.orders}
    r = search(demos, "race", budget=44, block=2, **kw)
    assert r.episodes_spent <= 44 and r.budget == 44
    assert r.survivors and r.best.order in r.survivors and r.pick == r.best.order
    assert r.races[0]["rounds"], "the race ran no test"
    played = {o.order: o.hits for o in r.orders if o.evaluated}
    assert len(played) == 6
    for order, hits in played.items():
        assert hits == full[order][: len(hits)], order
    assert len({len(played[o]) for o in r.survivors}) == 1
    g = search(demos, "greedy-race", block=2, **kw)
    assert g.pick is not None and g.best.order == g.pick  # the order greedy-race chose
    assert all(race["rounds"] for race in g.races)
    for o in g.orders:
        if o.evaluated:
            assert o.hits == full[o.order][: len(o.hits or [])]
    greedy = search(demos, "greedy", **kw)
    assert g.episodes_spent <= greedy.episodes_spent
    assert json.loads(json.dumps(r.to_dict()))["races"][0]["spent"] == r.episodes_spent


def test_tied_means_the_paired_test_cannot_separate_from_the_best(demos: Path) -> None:
    from prioctl.stats import ALPHA, correct, paired

    res = search(
        demos, "exhaustive", lam=1.0, folds=2, episodes=8, cap=6, level="harsh", progress=False
    )
    best, others = res.best, res.evaluated[1:]
    family = correct([paired(o.hits, best.hits) for o in others])
    for o, c in zip(others, family, strict=True):
        assert res.tied_with_best(o) == (c.p_holm >= ALPHA)
        assert res.comparison(o).p_value == c.p_value


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (
            ["--strategy", "race", "--episodes", "10", "--budget", "20", "--block", "2"],
            ["budget", "first test", "30"],
        ),
        (["--strategy", "greedy-race", "--episodes", "3"], ["episodes", "at least 5"]),
        (["--strategy", "greedy", "--budget", "50"], ["budget", "race"]),
        (["--strategy", "fastest"], ["fastest", "race"]),
    ],
)
def test_cli_race_bad_input_one_line(demos: Path, extra: list[str], words: list[str]) -> None:
    from prioctl_cli.main import cli

    res = CliRunner().invoke(cli, ["search", str(demos), *extra])
    assert res.exit_code in (1, 2), res.output
    lines = [x for x in res.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    for w in words:
        assert w in lines[0], lines[0]
