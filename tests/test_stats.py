"""prioctl.stats: the paired comparisons agree with scipy.stats on hand-made hit lists, Holm's
correction with a textbook example, the censoring-aware scores with their definitions and
with simulated geometric episodes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats as sps

from prioctl import stats

LISTS = {
    "spread": ([30, 12, 30, 5, 22, 30, 8, 30, 17, 1], [30, 10, 25, 5, 12, 30, 3, 28, 17, 2]),
    "all equal": ([7, 7, 7, 7, 7, 7], [7, 7, 7, 7, 7, 7]),
    "one differing episode": ([30, 30, 30, 30, 30, 30, 30, 30], [30, 30, 30, 1, 30, 30, 30, 30]),
    "at the cap": ([30] * 12, [30] * 12),
    "both directions": ([5, 9, 2, 30, 14, 3, 30, 8], [6, 4, 2, 21, 16, 3, 11, 8]),
    "long": (list(range(0, 40)), [h + (1 if h % 3 == 0 else -1) for h in range(0, 40)]),
}


def _scipy_paired(a: list[int], b: list[int]) -> tuple[tuple[float, float], float]:
    """The same interval and test, called on scipy directly."""
    d = np.asarray(a, float) - np.asarray(b, float)
    if np.ptp(d) == 0:
        ci = (float(d[0]), float(d[0]))
    else:
        res = sps.bootstrap(
            (d,), np.mean, confidence_level=0.95, n_resamples=stats.RESAMPLES, method="BCa",
            vectorized=True, rng=np.random.default_rng(stats.SEED),
        )  # fmt: skip
        ci = (float(res.confidence_interval.low), float(res.confidence_interval.high))
    if not np.any(d):
        return ci, 1.0
    p = sps.permutation_test(
        (np.asarray(a, float), np.asarray(b, float)),
        lambda x, y, axis: np.mean(x - y, axis=axis),
        permutation_type="samples", vectorized=True, n_resamples=stats.RESAMPLES,
        alternative="two-sided", rng=np.random.default_rng(stats.SEED),
    ).pvalue  # fmt: skip
    return ci, float(p)


@pytest.mark.parametrize("case", list(LISTS))
def test_paired_equals_scipy(case: str) -> None:
    a, b = LISTS[case]
    res = stats.paired(a, b, ("A", "B"))
    ci, p = _scipy_paired(a, b)
    assert res.diff == pytest.approx(np.mean(np.subtract(a, b)), abs=1e-12)
    assert res.ci95[0] == pytest.approx(max(ci[0], min(np.subtract(a, b))), abs=1e-12)
    assert res.ci95[1] == pytest.approx(min(ci[1], max(np.subtract(a, b))), abs=1e-12)
    assert res.p_value == pytest.approx(min(1.0, p), abs=1e-12)
    assert res.differing == int(np.count_nonzero(np.subtract(a, b)))


def test_paired_exact_sign_flip_by_hand() -> None:
    """Up to 13 episodes the permutation test enumerates every sign pattern: the p-value is
    the share of the 2^n patterns whose |mean| reaches the observed one."""
    a, b = [5, 9, 2, 30, 14, 3, 30, 8], [6, 4, 2, 21, 16, 3, 11, 8]
    d = np.subtract(a, b).astype(float)
    obs = abs(d.mean())
    signs = np.array(list(itertools.product([-1, 1], repeat=d.size)))
    share = float(np.mean(np.abs((signs * d).mean(axis=1)) >= obs - 1e-12))
    assert stats.paired(a, b).p_value == pytest.approx(share, abs=1e-12)


def test_identical_lists_decide_nothing() -> None:
    for a in ([30] * 10, [4, 9, 30, 1]):
        res = stats.paired(a, a, ("new", "old"))
        assert res.diff == 0.0 and res.ci95 == (0.0, 0.0) and res.p_value == 1.0
        assert res.verdict == "no difference detected"
        assert "no difference detected" in res.line() and "same hits" in res.line()


def test_separated_lists_give_a_verdict() -> None:
    a = [20, 25, 18, 30, 22, 27, 19, 24, 26, 21]
    b = [h - 6 for h in a]
    assert stats.paired(a, b, ("new", "old")).verdict == "better"
    assert stats.paired(b, a, ("old", "new")).verdict == "worse"


def test_holm_textbook_example() -> None:
    """Holm (1979) step-down on four p-values, by hand: sorted 0.005, 0.01, 0.03, 0.04 are
    multiplied by 4, 3, 2, 1 (0.02, 0.03, 0.06, 0.04) and made non-decreasing (0.06)."""
    p = [0.01, 0.04, 0.03, 0.005]
    assert stats.holm(p) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    # at 5 %: only the smallest two are rejected, though all four are below 5 % alone
    assert [q < 0.05 for q in stats.holm(p)] == [True, False, False, True]
    assert stats.holm([0.2, 0.9]) == pytest.approx([0.4, 0.9])
    assert stats.holm([0.6, 0.7]) == pytest.approx([1.0, 1.0])  # capped at 1
    assert stats.holm([]) == []


def test_friedman_equals_scipy_with_mean_ranks() -> None:
    hits = {"a": [3, 8, 2, 9, 4], "b": [5, 8, 1, 12, 6], "c": [1, 2, 2, 3, 4]}
    res = stats.friedman(hits)
    ref = sps.friedmanchisquare(*hits.values())
    assert res.statistic == pytest.approx(ref.statistic)
    assert res.p_value == pytest.approx(ref.pvalue)
    # per block, rank 1 = most hits, ties share; by hand, block by block:
    # a 2, 1.5, 1.5, 2, 2.5; b 1, 1.5, 3, 1, 1; c 3, 3, 1.5, 3, 2.5
    assert res.mean_ranks == pytest.approx({"a": 1.9, "b": 1.5, "c": 2.6})
    tie = stats.friedman({"a": [5, 5], "b": [5, 5], "c": [5, 5]})
    assert tie.p_value == 1.0 and tie.mean_ranks == {"a": 2.0, "b": 2.0, "c": 2.0}


def test_interval_is_scipys_bca() -> None:
    x = [30, 12, 30, 5, 22, 30, 8, 30, 17, 1]
    res = sps.bootstrap(
        (np.asarray(x, float),), np.mean, n_resamples=stats.RESAMPLES, method="BCa",
        vectorized=True, rng=np.random.default_rng(stats.SEED),
    )  # fmt: skip
    lo, hi = stats.mean_interval(x)
    assert (lo, hi) == pytest.approx(
        (res.confidence_interval.low, res.confidence_interval.high), abs=1e-12
    )
    assert stats.mean_interval([4, 4, 4]) == (4.0, 4.0)
    assert stats.mean_interval(x) == stats.mean_interval(x)  # seeded: same hits, same bits


# -- censoring -----------------------------------------------------------------------------
def test_miss_rate_by_hand() -> None:
    """Episodes of 3, 30 (the cap), 0 and 10 hits: 3 misses in 4 + 30 + 1 + 11 = 46
    attempts; the exact interval is Clopper-Pearson's of 3 in 46."""
    rate, (lo, hi) = stats.miss_rate([3, 30, 0, 10], cap=30)
    assert rate == pytest.approx(3 / 46)
    assert lo == pytest.approx(sps.beta.ppf(0.025, 3, 44))
    assert hi == pytest.approx(sps.beta.ppf(0.975, 4, 43))
    assert stats.expected_hits(rate) == pytest.approx(43 / 3)
    assert stats.expected_hits(0.0) == math.inf


def test_miss_rate_interval_covers_the_truth() -> None:
    """Synthetic geometric episodes (each hit missed with probability p), capped: the 95 %
    interval covers p in at least 93 % of 400 seeded repetitions, for several p and caps."""
    for p, cap, n in ((0.05, 30, 20), (0.2, 10, 20), (0.02, 30, 40)):
        rng = np.random.default_rng(12345)
        covered = 0
        for _ in range(400):
            hits = np.minimum(rng.geometric(p, size=n) - 1, cap)  # hits before the miss
            _, (lo, hi) = stats.miss_rate(hits.tolist(), cap)
            covered += lo <= p <= hi
        assert covered / 400 >= 0.93, (p, cap, covered)


def test_expected_hits_do_not_depend_on_the_cap() -> None:
    """The same geometric process under two caps: the expected hits before a miss agree
    (the mean hits do not: the cap censors them)."""
    rng = np.random.default_rng(7)
    raw = rng.geometric(0.06, size=4000) - 1
    s10 = stats.summarize(np.minimum(raw, 10).tolist(), cap=10)
    s40 = stats.summarize(np.minimum(raw, 40).tolist(), cap=40)
    truth = (1 - 0.06) / 0.06
    assert s10.expected_hits == pytest.approx(truth, rel=0.1)
    assert s40.expected_hits == pytest.approx(truth, rel=0.1)
    assert s10.mean < s40.mean - 3


def test_kaplan_meier_by_hand() -> None:
    """Hits 2, 5, 5 (the cap), 0, 3 with cap 5: misses at attempts 3, 1, 4; two censored
    at 5.  At risk / events: t=1: 5/1, t=3: 4/1, t=4: 3/1, so P(at least t hits) is
    1, 4/5 (t=1, 2), 4/5·3/4 = 3/5 (t=3), 3/5·2/3 = 2/5 (t=4, 5)."""
    t, sf = stats.survival([2, 5, 5, 0, 3], cap=5)
    assert t.tolist() == [0, 1, 2, 3, 4, 5]
    assert sf == pytest.approx([1.0, 0.8, 0.8, 0.6, 0.4, 0.4])
    _, all_cap = stats.survival([5, 5], cap=5)
    assert all_cap.tolist() == [1.0] * 6


# -- pairing -------------------------------------------------------------------------------
BASE = {"seed": 0, "level": "harsh", "cap": 30, "preset_sha256": "ab" * 32, "hits": [1, 2, 3]}


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"seed": 1}, "seed 0 vs 1"),
        ({"level": "rough"}, "level harsh vs rough"),
        ({"cap": 20}, "cap 30 vs 20"),
        ({"preset_sha256": "cd" * 32}, "preset"),
        ({"first_episode": 3}, "episodes 0–2 vs 3–5"),
        ({"hits": [1, 2, 3, 4]}, "episodes 0–2 vs 0–3"),
    ],
)
def test_other_episodes_are_refused_in_one_line(change: dict, named: str) -> None:
    a = stats.EpisodeSet.of(BASE)
    b = stats.EpisodeSet.of({**BASE, **change})
    with pytest.raises(stats.NotPairedError) as exc:
        stats.paired(BASE["hits"], ({**BASE, **change})["hits"][:3], ("old", "new"),
                     episodes=(a, b))  # fmt: skip
    msg = str(exc.value)
    assert named in msg and "old and new" in msg and "\n" not in msg
    assert stats.paired([1, 2, 3], [1, 2, 3], episodes=(a, stats.EpisodeSet.of(BASE))).diff == 0


def test_too_few_episodes_are_said_not_to_detect_anything() -> None:
    """The sign-flip test's smallest p with n episodes is 2/2^n: with a family of m it can
    separate nothing while 2/2^n · m ≥ 5 %, and the detectable difference says so."""
    assert stats.fewest_episodes(1) == 6  # 2/2^6 = 0.031 < 0.05 ≤ 2/2^5
    assert stats.fewest_episodes(6) == 8  # 6 · 2/2^8 = 0.047
    assert stats.fewest_episodes(15) == 10
    assert stats.detectable_difference([1, -1, 2], family=1) == math.inf
    assert stats.sign_flip_p([1, 2, 3, 4, 5]) > 0.05  # five of one sign: still not separated
    assert stats.sign_flip_p([1, 2, 3, 4, 5, 6]) < 0.05
    d = [3, -1, 4, 1, 5, 9, 2, 6, 5, 3, 5, 8]
    one, six = stats.detectable_difference(d, 1), stats.detectable_difference(d, 6)
    assert one is not None and six is not None and math.isfinite(six) and six > one
    z = sps.norm.ppf(1 - 0.05 / 12) + sps.norm.ppf(0.8)
    assert six == pytest.approx(z * np.std(d, ddof=1) / math.sqrt(len(d)))
    (c,) = stats.correct([stats.paired([1, 2, 3], [0, 0, 0])], size=6)
    assert c.detectable == math.inf and "too few" in c.line()
