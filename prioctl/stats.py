"""How prioctl turns episodes into decisions: one module for every score and test.

Every controller of a comparison plays the *same* episodes (common random numbers: episode
k of a level is the same throw, the same ball and the same camera noise for every
controller, see :mod:`prioctl.evaluation`), so two controllers are compared **paired**, by
the difference of their hits episode by episode, not by whether two marginal intervals
overlap.  Hits are **right-censored** at the cap: an episode that kept the cap says only
that the controller would have made at least that many.

Built on :mod:`scipy.stats`:

- :func:`mean_interval`: the mean with its BCa bootstrap interval
  (:func:`scipy.stats.bootstrap`, seeded, so the same hits give the same interval);
- :func:`summarize`: a controller's hits (mean, std, interval) with the censoring-aware
  scores: the per-hit miss rate with its exact (Clopper–Pearson) interval
  (:func:`scipy.stats.binomtest`), the expected hits before a miss (which does not depend on
  the cap) and the Kaplan–Meier survival curve (:func:`scipy.stats.ecdf` on
  :class:`scipy.stats.CensoredData`);
- :func:`paired`: two controllers on the same episodes: the mean difference, its paired
  bootstrap interval, and the p-value of the exact or Monte-Carlo sign-flip permutation test
  (:func:`scipy.stats.permutation_test`, ``permutation_type="samples"``), with the smallest
  difference the episodes could have detected;
- :func:`holm`: Holm's step-down correction of a family of p-values;
- :func:`compare_all`: every pair of a set of controllers, Holm-corrected, with verdicts;
- :func:`friedman`: the Friedman test over blocks (episode × level) with the mean ranks.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prioctl.errors import PrioctlError

ALPHA = 0.05
"""The level of every test (after Holm's correction)."""
CONFIDENCE = 0.95
"""The confidence of every interval."""
POWER = 0.8
"""The power at which :attr:`Paired.detectable` is stated."""
RESAMPLES = 9999
"""Bootstrap and permutation resamples (exact enumeration where fewer suffice)."""
SEED = 20120101
"""Seed of every resampling: the same hits give the same intervals and p-values."""


class NotPairedError(PrioctlError, ValueError):
    """Two results that were not played on the same episodes."""


# -- one controller ------------------------------------------------------------------------
def mean_interval(
    values: Sequence[float] | np.ndarray, confidence: float = CONFIDENCE, seed: int = SEED
) -> tuple[float, float]:
    """The ``confidence`` interval of the mean of ``values``: BCa bootstrap
    (:func:`scipy.stats.bootstrap`, :data:`RESAMPLES` resamples from ``seed``).

    Lists with one value, or with every value equal, have the interval [x, x] (the
    bootstrap has nothing to resample); where BCa is undefined (its acceleration needs
    spread) the percentile interval stands in.
    """
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return (math.nan, math.nan)
    if x.size == 1 or np.ptp(x) == 0.0:
        return (float(x[0]), float(x[0]))
    lo, hi = math.nan, math.nan
    for method in ("BCa", "percentile"):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # BCa's degenerate-data warnings: handled below
            res = stats.bootstrap(
                (x,),
                np.mean,
                confidence_level=confidence,
                n_resamples=RESAMPLES,
                method=method,
                vectorized=True,
                rng=np.random.default_rng(seed),
            )
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(lo) and math.isfinite(hi):
            break
    # the mean of resampled values stays within their range
    return (max(lo, float(x.min())), min(hi, float(x.max())))


def miss_rate(
    hits: Sequence[int], cap: int, confidence: float = CONFIDENCE
) -> tuple[float, tuple[float, float]]:
    """The per-hit miss rate: misses ÷ hits attempted, with its exact interval.

    An episode that ended below the cap attempted ``hits + 1`` hits and missed the last;
    one at the cap attempted ``cap`` and missed none (it is censored).  For episodes whose
    every hit succeeds with the same probability (geometric hits), misses ÷ attempts is the
    maximum-likelihood rate, and the Clopper–Pearson interval of
    :func:`scipy.stats.binomtest` over the attempts covers it.
    """
    from scipy import stats

    h = np.asarray(hits, dtype=np.int64)
    if h.size == 0:
        return math.nan, (math.nan, math.nan)
    missed = h < cap
    misses = int(missed.sum())
    attempts = int(h.sum() + misses)
    if attempts == 0:
        return math.nan, (math.nan, math.nan)
    ci = stats.binomtest(misses, attempts).proportion_ci(confidence, method="exact")
    return misses / attempts, (float(ci.low), float(ci.high))


def expected_hits(rate: float) -> float:
    """Expected hits before a miss at a per-hit miss rate: (1 − p)/p (∞ at p = 0)."""
    if not math.isfinite(rate):
        return math.nan
    return math.inf if rate <= 0.0 else (1.0 - rate) / rate


def survival(hits: Sequence[int], cap: int) -> tuple[np.ndarray, np.ndarray]:
    """Kaplan–Meier estimate of P(at least t hits), t = 0, 1, …, cap.

    An episode that missed after h hits failed at attempt h + 1; one at the cap is
    right-censored there (its miss, if any, comes after attempt ``cap``).  The curve is
    :func:`scipy.stats.ecdf` of those attempt numbers, its survival function at t being
    P(attempt of the miss > t) = P(at least t hits).
    """
    from scipy import stats

    h = np.asarray(hits, dtype=np.int64)
    t = np.arange(cap + 1)
    if h.size == 0:
        return t, np.full(t.shape, np.nan)
    missed = h < cap
    if not missed.any():
        return t, np.ones(t.shape)
    data = stats.CensoredData(
        uncensored=(h[missed] + 1).astype(np.float64), right=h[~missed].astype(np.float64)
    )
    res = stats.ecdf(data)
    return t, np.asarray(res.sf.evaluate(t.astype(np.float64)), dtype=np.float64)


@dataclass(frozen=True)
class HitsSummary:
    """A controller's hits over its episodes, with the censoring-aware scores.

    Attributes:
        n: episodes.
        mean, std: of the hits (std: the population's, ddof 0).
        ci95: the BCa bootstrap interval of the mean (:func:`mean_interval`).
        cap: the cap the episodes were played with (None: not known).
        at_cap: episodes that kept the cap (censored).
        miss_rate, miss_rate_ci95: misses ÷ hits attempted, exact interval.
        expected_hits, expected_hits_ci95: (1 − p)/p and its interval (from the rate's).
    """

    n: int
    mean: float
    std: float
    ci95: tuple[float, float]
    cap: int | None = None
    at_cap: int = 0
    miss_rate: float = math.nan
    miss_rate_ci95: tuple[float, float] = (math.nan, math.nan)
    expected_hits: float = math.nan
    expected_hits_ci95: tuple[float, float] = (math.nan, math.nan)

    def to_dict(self) -> dict[str, Any]:
        return {
            "episodes": self.n,
            "mean": _num(self.mean),
            "std": _num(self.std),
            "ci95": [_num(v) for v in self.ci95],
            "cap": self.cap,
            "at_cap": self.at_cap,
            "miss_rate": _num(self.miss_rate),
            "miss_rate_ci95": [_num(v) for v in self.miss_rate_ci95],
            "expected_hits": _num(self.expected_hits),
            "expected_hits_ci95": [_num(v) for v in self.expected_hits_ci95],
        }


def summarize(hits: Sequence[int], cap: int | None = None) -> HitsSummary:
    """:class:`HitsSummary` of ``hits`` (with the censoring scores when ``cap`` is known)."""
    x = np.asarray(hits, dtype=np.float64)
    if x.size == 0:
        return HitsSummary(0, math.nan, math.nan, (math.nan, math.nan), cap)
    base: dict[str, Any] = {
        "n": int(x.size),
        "mean": float(x.mean()),
        "std": float(x.std()),
        "ci95": mean_interval(x),
        "cap": cap,
    }
    if cap is None:
        return HitsSummary(**base)
    rate, (lo, hi) = miss_rate(hits, cap)
    return HitsSummary(
        **base,
        at_cap=int((np.asarray(hits) >= cap).sum()),
        miss_rate=rate,
        miss_rate_ci95=(lo, hi),
        expected_hits=expected_hits(rate),
        expected_hits_ci95=(expected_hits(hi), expected_hits(lo)),
    )


# -- two controllers on the same episodes --------------------------------------------------
@dataclass(frozen=True)
class EpisodeSet:
    """What makes two results' episodes the same: the seed, the level, the cap, the preset
    (digest of its texts) and the episode indices."""

    seed: int
    level: str
    cap: int
    preset: str
    episodes: tuple[int, ...]

    @classmethod
    def of(cls, d: Mapping[str, Any]) -> EpisodeSet:
        """From an ``eval --json`` object (or :meth:`Evaluation.to_dict`)."""
        if not d.get("preset_sha256"):
            raise NotPairedError(
                "a result without preset_sha256 (written by an older prioctl) cannot be paired: "
                "evaluate it again"
            )
        try:
            n = len(d["hits"])
            start = int(d.get("first_episode", 0))
            return cls(
                seed=int(d["seed"]),
                level=str(d["level"]),
                cap=int(d["cap"]),
                preset=str(d.get("preset_sha256", "")),
                episodes=tuple(d.get("episodes_played") or range(start, start + n)),
            )
        except KeyError as exc:
            raise NotPairedError(
                f"a result without {exc} cannot be paired (eval --json writes seed, level, "
                "cap, preset_sha256 and hits)"
            ) from None
        except (TypeError, ValueError):
            raise NotPairedError(
                "a result whose seed, cap or first_episode is not a whole number cannot be "
                "paired (eval --json writes them as such)"
            ) from None

    def differences(self, other: EpisodeSet) -> list[str]:
        """What differs between two episode sets, one phrase each."""
        out = []
        for name in ("seed", "level", "cap"):
            a, b = getattr(self, name), getattr(other, name)
            if a != b:
                out.append(f"{name} {a} vs {b}")
        if self.preset != other.preset:
            out.append(f"preset {self.preset[:12] or '?'}… vs {other.preset[:12] or '?'}…")
        if self.episodes != other.episodes:
            out.append(f"episodes {_span(self.episodes)} vs {_span(other.episodes)}")
        return out


def check_paired(a: EpisodeSet, b: EpisodeSet, names: tuple[str, str] = ("A", "B")) -> None:
    """Raise :class:`NotPairedError` in one line naming what differs."""
    diff = a.differences(b)
    if diff:
        raise NotPairedError(
            f"{names[0]} and {names[1]} were not played on the same episodes "
            f"({'; '.join(diff)}): a paired comparison needs one seed, level, cap, preset "
            "and the same episodes; play both with the same options (prioctl compare does)"
        )


@dataclass(frozen=True)
class Paired:
    """Controller ``a`` against ``b`` on the same episodes: ``a − b``.

    Attributes:
        a, b: their names.
        n: episodes.
        mean_a, mean_b: their mean hits.
        diff: mean of the per-episode differences a − b.
        ci95: its paired BCa bootstrap interval (the differences resampled by episode).
        p_value: the two-sided sign-flip permutation test of "no difference" (exact for
            up to 13 episodes, else :data:`RESAMPLES` seeded resamples).
        p_holm: the p-value Holm-corrected within its family (= p_value alone).
        detectable: the smallest mean difference these episodes could have detected at
            :data:`ALPHA` with :data:`POWER` within its family, from the spread of the
            differences (normal approximation, :func:`detectable_difference`); ``inf``
            where the episodes are too few for the test to separate anything; None where
            every episode differs by the same amount (no spread to go by).
        differing: episodes whose hits differ.
    """

    a: str
    b: str
    n: int
    mean_a: float
    mean_b: float
    diff: float
    ci95: tuple[float, float]
    p_value: float
    p_holm: float
    detectable: float | None
    differing: int
    differences: tuple[float, ...] = field(default=(), repr=False)
    family: int = 1  # the comparisons its Holm correction was made over

    @property
    def verdict(self) -> str:
        """``better``, ``worse`` (a than b) or ``no difference detected``, at
        :data:`ALPHA` after the correction."""
        if self.p_holm < ALPHA and self.diff > 0:
            return "better"
        if self.p_holm < ALPHA and self.diff < 0:
            return "worse"
        return "no difference detected"

    def line(self) -> str:
        """``A vs B: +6.60 hits [+2.2, +11.3], p 0.004 (Holm 0.02) over 20 episodes:
        A better``."""
        lo, hi = self.ci95
        head = (
            f"{self.a} vs {self.b}: {self.diff:+.2f} hits [{lo:+.1f}, {hi:+.1f}], "
            f"p {self.p_value:.3g} (Holm {self.p_holm:.3g}) over {self.n} episodes: "
        )
        if self.verdict != "no difference detected":
            return head + f"{self.a} {self.verdict}"
        if self.differing == 0:
            return head + (
                "no difference detected (every episode gave both the same hits: a difference "
                "could show only at a harder level or a higher cap)"
            )
        if self.detectable is None:
            return head + "no difference detected"
        if math.isinf(self.detectable):
            return head + (
                f"no difference detected ({self.n} episodes are too few for this test to "
                "separate any difference)"
            )
        return head + (
            "no difference detected (the smallest these episodes could detect: "
            f"±{self.detectable:.2f} hits)"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "a": self.a,
            "b": self.b,
            "episodes": self.n,
            "mean_a": self.mean_a,
            "mean_b": self.mean_b,
            "difference": self.diff,
            "ci95": list(self.ci95),
            "p_value": self.p_value,
            "p_holm": self.p_holm,
            "detectable": None
            if self.detectable is None or math.isinf(self.detectable)
            else self.detectable,
            "too_few_episodes": self.detectable is not None and math.isinf(self.detectable),
            "differing_episodes": self.differing,
            "verdict": self.verdict,
        }


def sign_flip_p(d: Sequence[float] | np.ndarray, seed: int = SEED) -> float:
    """Two-sided p-value of the paired permutation (sign-flip) test of mean(d) = 0:
    :func:`scipy.stats.permutation_test` on the pairs, ``permutation_type="samples"``."""
    from scipy import stats

    x = np.asarray(d, dtype=np.float64)
    if x.size == 0 or not np.any(x):
        return 1.0
    res = stats.permutation_test(
        (x, np.zeros_like(x)),
        lambda u, v, axis: np.mean(u - v, axis=axis),
        permutation_type="samples",
        vectorized=True,
        n_resamples=RESAMPLES,
        alternative="two-sided",
        rng=np.random.default_rng(seed),
    )
    return float(min(1.0, res.pvalue))


def detectable_difference(d: Sequence[float] | np.ndarray, family: int = 1) -> float | None:
    """(z₁₋α/(2m) + z_power) · s_d / √n: the smallest mean difference a paired test of n
    episodes detects with :data:`POWER` at :data:`ALPHA`, Bonferroni-bounded for a family
    of m comparisons (Holm's first step; s_d the differences' standard deviation).

    ``math.inf`` where no difference could be separated at all: the sign-flip test's
    smallest p-value with n episodes is 2/2ⁿ, and a family of m needs it below α/m.  None
    where the differences have no spread to go by.
    """
    from scipy import stats

    x = np.asarray(d, dtype=np.float64)
    m = max(1, int(family))
    if x.size == 0 or 2.0 ** (1 - x.size) * m >= ALPHA:
        return math.inf
    if x.size < 2 or np.ptp(x) == 0.0:
        return None
    z = float(stats.norm.ppf(1 - ALPHA / (2 * m)) + stats.norm.ppf(POWER))
    return z * float(x.std(ddof=1)) / math.sqrt(x.size)


def fewest_episodes(family: int = 1) -> int:
    """The fewest episodes with which the sign-flip test can separate anything in a
    family of ``family`` comparisons at :data:`ALPHA` (2/2ⁿ < α/m)."""
    n = 1
    while 2.0 ** (1 - n) * max(1, family) >= ALPHA:
        n += 1
    return n


def paired(
    a: Sequence[int],
    b: Sequence[int],
    names: tuple[str, str] = ("A", "B"),
    *,
    episodes: tuple[EpisodeSet, EpisodeSet] | None = None,
) -> Paired:
    """Compare ``a`` with ``b``, per-episode hits of two controllers on the same episodes.

    ``episodes``, when given, are checked first (:func:`check_paired`).
    """
    if episodes is not None:
        check_paired(*episodes, names=names)
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise NotPairedError(
            f"{names[0]} has {x.size} episodes and {names[1]} {y.size}: a paired comparison "
            "needs the same episodes for both"
        )
    d = x - y
    p = sign_flip_p(d)
    return Paired(
        a=names[0],
        b=names[1],
        n=int(x.size),
        mean_a=float(x.mean()) if x.size else math.nan,
        mean_b=float(y.mean()) if y.size else math.nan,
        diff=float(d.mean()) if d.size else math.nan,
        ci95=mean_interval(d),
        p_value=p,
        p_holm=p,
        detectable=detectable_difference(d),
        differing=int(np.count_nonzero(d)),
        differences=tuple(float(v) for v in d),
    )


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (Holm 1979), in the order given: the i-th
    smallest p is multiplied by (m − i + 1), made non-decreasing, capped at 1.  Reject where
    the adjusted p is below α: that controls the family-wise error rate at α."""
    p = np.asarray(pvalues, dtype=np.float64)
    m = p.size
    if m == 0:
        return []
    order = np.argsort(p, kind="stable")
    adj = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adj
    return [float(v) for v in out]


def correct(family: Sequence[Paired], size: int | None = None) -> list[Paired]:
    """The comparisons with their p-values Holm-corrected over the family (of ``size``
    comparisons, default: these), and their detectable differences stated for it.

    Each comparison keeps the differences it was made from (:attr:`Paired.differences`).
    """
    from dataclasses import replace

    m = len(family) if size is None else size
    adj = holm([c.p_value for c in family] + [1.0] * (m - len(family)))[: len(family)]
    return [
        replace(c, p_holm=q, detectable=detectable_difference(c.differences, m), family=m)
        for c, q in zip(family, adj, strict=True)
    ]


def compare_all(hits: Mapping[str, Sequence[int]]) -> list[Paired]:
    """Every pair (a, b) of the controllers, in the order given, Holm-corrected as one
    family."""
    names = list(hits)
    family = [paired(hits[a], hits[b], (a, b)) for a, b in itertools.combinations(names, 2)]
    return correct(family)


@dataclass(frozen=True)
class Friedman:
    """The Friedman test of k controllers over n blocks, with their mean ranks (1: most
    hits; ties share the mean of their ranks).

    Attributes:
        statistic, p_value: Friedman's χ² (tie-corrected) and its p-value (1.0 where every
            block ties every controller: nothing to rank).
        mean_ranks: controller → mean rank over the blocks.
        blocks: n.
    """

    statistic: float
    p_value: float
    mean_ranks: dict[str, float] = field(default_factory=dict)
    blocks: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "statistic": _num(self.statistic),
            "p_value": self.p_value,
            "mean_ranks": self.mean_ranks,
            "blocks": self.blocks,
        }


def friedman(hits: Mapping[str, Sequence[float]]) -> Friedman:
    """:class:`Friedman` of the controllers' hits over the same blocks
    (:func:`scipy.stats.friedmanchisquare`; at least three controllers)."""
    from scipy import stats

    names = list(hits)
    m = np.asarray([np.asarray(hits[n], dtype=np.float64) for n in names])
    if m.ndim != 2 or m.shape[0] < 3:
        raise ValueError("the Friedman test needs at least three controllers on the same blocks")
    ranks = stats.rankdata(-m, axis=0)  # per block, rank 1 = most hits
    mean_ranks = {n: float(r) for n, r in zip(names, ranks.mean(axis=1), strict=True)}
    tied = np.all(m == m[:1], axis=0)
    if m.shape[1] == 0 or tied.all():
        return Friedman(math.nan, 1.0, mean_ranks, int(m.shape[1]))
    with np.errstate(all="ignore"):
        res = stats.friedmanchisquare(*m)
    p = float(res.pvalue) if math.isfinite(res.pvalue) else 1.0
    return Friedman(float(res.statistic), p, mean_ranks, int(m.shape[1]))


def conover_vs_best(hits: Mapping[str, Sequence[float]], best: str) -> dict[str, float]:
    """One-sided p-values of Conover's post-hoc test after the Friedman test that ``best``
    ranks better than each other controller (Conover, *Practical Nonparametric Statistics*,
    3rd ed., 1999, §5.8; the post-hoc test of F-Race, Birattari et al. 2002, and irace).

    With ``R_ij`` the rank of controller ``j`` in block (episode) ``i`` (rank 1 = most hits,
    ties averaged), ``b`` blocks, ``k`` controllers, ``R_j = Σ_i R_ij``,
    ``A = Σ_ij R_ij²``, ``C = b k (k+1)² / 4`` and the Friedman statistic
    ``T₁ = (k−1) Σ_j (R_j − b(k+1)/2)² / (A − C)``, the difference of two rank sums is
    judged against the pooled residual variance of all the ranks:

        t = (R_j − R_best) / sqrt( 2 b (A − C) (1 − T₁ / (b (k−1))) / ((b−1)(k−1)) ),

    Student's t with (b−1)(k−1) degrees of freedom.  Pooling over all k controllers gives
    far more degrees of freedom than one pair's signed ranks, so a race can drop clearly
    worse candidates after a handful of episodes.  The p-values are not corrected for
    multiplicity (:func:`holm` them).  A controller whose rank sum is not worse than the
    best's gets 1.0; so do all when the ranks leave no residual variance.
    """
    from scipy import stats

    names = list(hits)
    if best not in hits:
        raise ValueError(f"best {best!r} is not one of the controllers")
    m = np.asarray([np.asarray(hits[n], dtype=np.float64) for n in names])
    k, b = m.shape
    if k < 2 or b < 2:
        return {n: 1.0 for n in names if n != best}
    ranks = stats.rankdata(-m, axis=0)
    r = ranks.sum(axis=1)
    a = float(np.sum(ranks**2))
    c = b * k * (k + 1) ** 2 / 4.0
    out: dict[str, float] = {}
    if a - c <= 0.0:
        return {n: 1.0 for n in names if n != best}
    t1 = (k - 1) * float(np.sum((r - b * (k + 1) / 2.0) ** 2)) / (a - c)
    df = (b - 1) * (k - 1)
    var = 2.0 * b * (a - c) * (1.0 - t1 / (b * (k - 1))) / df
    ib = names.index(best)
    for j, n in enumerate(names):
        if j == ib:
            continue
        d = float(r[j] - r[ib])  # > 0: n ranks worse than the best
        if d <= 0.0:
            out[n] = 1.0
        elif var <= 0.0:
            out[n] = 0.0  # every block ranks them the same way: no residual variance
        else:
            out[n] = float(stats.t.sf(d / math.sqrt(var), df))
    return out


def _num(v: float) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _span(eps: Sequence[int]) -> str:
    if not eps:
        return "none"
    if list(eps) == list(range(eps[0], eps[0] + len(eps))):
        return f"{eps[0]}–{eps[-1]}"
    return f"{len(eps)} episodes"
