"""F-Race on synthetic scores with known means and noise (no simulation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prioctl.errors import InvalidParameterError
from prioctl.racing import race
from prioctl.stats import ALPHA


class _Scores:
    """Candidates whose hits on episode k are mean_c + u_k + noise_{c,k}: u_k is the
    episode's common effect (the same throw for everyone), the noise each candidate's own.
    Every value is drawn up front from one seeded generator, so episode k of a candidate
    is the same however often and in whatever blocks it is asked for."""

    def __init__(self, means: list[float], sd: float, episodes: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        common = rng.normal(0.0, 2.0 * sd, size=episodes)
        self.names = [f"c{i}" for i in range(len(means))]
        self.table = {
            n: m + common + rng.normal(0.0, sd, size=episodes)
            for n, m in zip(self.names, means, strict=True)
        }
        self.asked: dict[str, list[int]] = {n: [] for n in self.names}

    def play(self, name: str, start: int, count: int) -> list[float]:
        self.asked[name].extend(range(start, start + count))
        return [float(x) for x in self.table[name][start : start + count]]


K, N, SD = 10, 40, 3.0
GAP = 3.0 * SD * math.sqrt(2.0 / N)  # 3 standard errors of the paired mean difference at N


def _run(seed: int, **kwargs: object):
    means = [10.0] * K
    best = seed % K  # the best is not always the first candidate
    means[best] += GAP
    scores = _Scores(means, SD, N, seed)
    kw: dict[str, object] = {"block": 5, "budget": K * N, "max_episodes": N, **kwargs}
    return scores, f"c{best}", race(scores.names, scores.play, **kw)  # type: ignore[arg-type]


def test_the_race_finds_a_best_3_standard_errors_ahead_in_95_percent_of_200_runs() -> None:
    found = lost = 0
    for seed in range(200):
        scores, best, r = _run(seed)
        found += r.best == best
        lost += best not in r.survivors
        assert r.rounds and r.rounds[0].episodes == 5  # the first test after 5 episodes
        assert r.spent <= r.budget
        assert r.spent == sum(len(v) for v in r.hits.values())
        for rnd in r.rounds:  # nothing dropped but by a test that rejected
            if rnd.dropped:
                assert rnd.p_value < ALPHA
                assert rnd.best not in rnd.dropped
                means = {c: np.mean(r.hits[c][: rnd.episodes]) for c in rnd.alive}
                assert all(means[c] < means[rnd.best] for c in rnd.dropped)
        # common random numbers: every candidate played episodes 0, 1, 2, ... in order
        for name, asked in scores.asked.items():
            assert asked == list(range(len(asked))), name
    assert found >= 0.95 * 200, found
    assert lost <= 0.03 * 200, lost  # the true best dropped by a test: rare


def test_a_clear_best_is_decided_on_far_fewer_episodes_than_exhaustive() -> None:
    """Losers are dropped as soon as the tests can tell: with the rest 9 standard errors
    behind, a race spends well under half of every episode to every candidate."""
    spent = []
    for seed in range(40):
        means = [10.0] * K
        means[seed % K] += 3 * GAP
        scores = _Scores(means, SD, N, seed)
        r = race(scores.names, scores.play, block=5, budget=K * N, max_episodes=N)
        assert r.best == f"c{seed % K}"
        spent.append(r.spent)
    assert float(np.mean(spent)) < 0.5 * K * N, spent


def test_the_budget_is_never_exceeded_and_a_last_short_block_uses_it() -> None:
    for budget in (K * 5, K * 5 + 3, 77, 123, 401):
        scores = _Scores([10.0] * K, SD, 200, seed=budget)
        r = race(scores.names, scores.play, block=5, budget=budget)
        assert r.spent <= budget
        n = {len(v) for n, v in r.hits.items() if n in r.survivors}
        assert len(n) == 1  # the survivors played the same episodes
        leftover = budget - r.spent
        assert leftover < len(r.survivors)  # no survivor could play one more episode


def test_with_every_episode_for_every_candidate_the_race_picks_exhaustives_best() -> None:
    for seed in range(20):
        means = list(np.linspace(10.0, 10.0 + 6 * GAP, K))[::-1]  # well apart
        scores = _Scores(means, SD, N, seed)
        exhaustive = max(scores.names, key=lambda n: scores.table[n].mean())
        r = race(scores.names, scores.play, block=5, budget=K * N, max_episodes=N)
        assert r.best == exhaustive
        if len(r.survivors) > 1:  # undecided: the survivors played every episode
            assert all(len(r.hits[n]) == N for n in r.survivors)


def test_equal_candidates_are_mostly_left_undecided() -> None:
    """With no difference, a drop is a false rejection: Holm's and Friedman's levels keep
    it rare, though repeated tests add up (measured 14 of 60 with the Conover post-hoc test)."""
    dropped_any = 0
    for seed in range(60):
        scores = _Scores([10.0] * 5, SD, 60, seed)
        r = race(scores.names, scores.play, block=10, budget=5 * 60, max_episodes=60)
        dropped_any += len(r.survivors) < 5
    assert dropped_any <= 0.25 * 60


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"block": 5, "budget": 49}, "at least one block of every candidate"),
        ({"block": 0, "budget": 100}, "block"),
        ({"block": 5, "budget": True}, "budget"),
        ({"block": 5, "budget": 100, "max_episodes": 0}, "max_episodes"),
    ],
)
def test_bad_parameters_are_one_line(kwargs: dict[str, object], match: str) -> None:
    scores = _Scores([10.0] * K, SD, 10, 0)
    with pytest.raises(InvalidParameterError, match=match) as info:
        race(scores.names, scores.play, **kwargs)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)
    with pytest.raises(InvalidParameterError, match="distinct"):
        race(["a", "a"], scores.play, block=1, budget=10)


def test_a_candidate_that_wins_most_episodes_is_not_dropped_for_a_lower_mean() -> None:
    """The post-hoc test is one-sided, in the direction of the best: B beats A on 18 of
    20 episodes though A's mean is higher (two episodes of 25); a two-sided signed-rank
    test rejected here and dropped B."""
    table = {"A": [5.0] * 18 + [25.0] * 2, "B": [6.0] * 18 + [5.0] * 2}
    r = race(["A", "B"], lambda c, a, n: table[c][a : a + n], block=20, budget=40, first_test=20)
    assert r.survivors == ("A", "B") and r.rounds[0].dropped == ()


def test_a_budget_or_episodes_that_allow_no_test_are_refused() -> None:
    scores = _Scores([10.0] * K, SD, 10, 0)
    with pytest.raises(InvalidParameterError, match="first test"):
        race(scores.names, scores.play, block=2, budget=K * 4)
    with pytest.raises(InvalidParameterError, match="max_episodes"):
        race(scores.names, scores.play, block=2, budget=K * 10, max_episodes=4)


def _conover_by_hand(table: dict[str, list[float]], best: str) -> dict[str, float]:
    """Conover's §5.8 formulas written out with loops (ranks by scipy, T₁ by scipy's own
    Friedman statistic, which is Conover's tie-corrected T₁)."""
    from scipy import stats

    names = list(table)
    k, b = len(names), len(table[names[0]])
    rank = {n: [0.0] * b for n in names}
    for i in range(b):
        col = stats.rankdata([-table[n][i] for n in names])
        for j, n in enumerate(names):
            rank[n][i] = float(col[j])
    big_r = {n: sum(rank[n]) for n in names}
    a = sum(x * x for n in names for x in rank[n])
    c = b * k * (k + 1) ** 2 / 4
    t1 = float(stats.friedmanchisquare(*[table[n] for n in names]).statistic)
    se = math.sqrt(2 * b * (a - c) * (1 - t1 / (b * (k - 1))) / ((b - 1) * (k - 1)))
    out = {}
    for n in names:
        if n != best:
            t = (big_r[n] - big_r[best]) / se
            out[n] = float(stats.t.sf(t, (b - 1) * (k - 1))) if t > 0 else 1.0
    return out


def test_conovers_post_hoc_test_agrees_with_the_formulas_written_out() -> None:
    from prioctl.stats import conover_vs_best

    rng = np.random.default_rng(7)
    for trial in range(20):
        k, b = 3 + trial % 5, 5 + trial % 7
        # integer hits with ties, as capped episode scores have
        table = {f"c{j}": [float(x) for x in rng.integers(0, 8 + j, size=b)] for j in range(k)}
        best = max(table, key=lambda n: np.mean(table[n]))
        got = conover_vs_best(table, best)
        want = _conover_by_hand(table, best)
        assert got.keys() == want.keys()
        for n in want:
            assert got[n] == pytest.approx(want[n], rel=1e-12, abs=1e-15), (trial, n)


def test_conovers_post_hoc_test_holds_its_level_when_nothing_differs() -> None:
    """Under the null hypothesis a one-sided comparison rejects at about its level."""
    from prioctl.stats import conover_vs_best

    rng = np.random.default_rng(1)
    n = 2000
    rejected = sum(
        conover_vs_best({f"c{j}": list(rng.normal(size=8)) for j in range(6)}, "c0")["c1"] < 0.05
        for _ in range(n)
    )
    assert 0.035 * n <= rejected <= 0.065 * n, rejected


def test_a_race_of_120_candidates_drops_the_clear_losers_at_its_first_test() -> None:
    """What the pooled post-hoc test is for: with 119 comparisons Holm asks for p below
    0.05/119, which a pair's own signed-rank test cannot give on 5 episodes (2⁻⁵ at
    best); the rank sums over all 120 can."""
    means = list(np.linspace(4.0, 28.0, 120))
    scores = _Scores(means, SD, 40, seed=3)
    r = race(scores.names, scores.play, block=5, budget=120 * 6, max_episodes=40)
    first = r.rounds[0]
    assert first.episodes == 5
    assert len(first.dropped) >= 60, len(first.dropped)
    assert "c119" not in first.dropped  # the true best survives
    assert r.spent <= 120 * 6
