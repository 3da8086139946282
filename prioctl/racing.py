"""Racing candidates on common random numbers: F-Race (Birattari et al., GECCO 2002).

Every candidate (a priority order's law) plays the *same* episodes, block after block:
episode k is the same throw, ball and camera noise for every candidate (common random
numbers, :mod:`prioctl.evaluation`).  After each block, once every survivor has played
``first_test`` episodes, the survivors are tested:

- three or more: the Friedman test over the episodes as blocks
  (:func:`prioctl.stats.friedman`); when it rejects at :data:`~prioctl.stats.ALPHA`, each
  survivor is compared with the best (most mean hits) by Conover's one-sided post-hoc
  test that the best ranks better (:func:`prioctl.stats.conover_vs_best`, F-Race's own
  post-hoc test: the rank sums against the pooled residual variance of every survivor's
  ranks), the p-values Holm-corrected over those comparisons (:func:`prioctl.stats.holm`),
  and every survivor significantly worse than the best is dropped.  With 120 candidates a
  pair's own signed-rank test could not drop anything before about 12 episodes (its
  smallest one-sided p is 2⁻ⁿ against Holm's 0.05/119); the pooled test can after 5;
- two: the one-sided paired Wilcoxon signed-rank test that the best beats the other
  (:func:`scipy.stats.wilcoxon`, zero differences split, ``zsplit``), the worse dropped
  when it rejects.

Tests are repeated after every block, so over a whole race the chance of dropping a
candidate as good as the best is more than one test's level (measured in
``tests/test_racing.py``: 14 of 60 races of five equal candidates dropped one).

The race stops when one survivor is left (decided), when every survivor has played
``max_episodes``, or when the next block would exceed the episode ``budget`` (a last,
shorter block uses what is left, the same episodes for every survivor).  The pick is the
survivor with the most mean hits; the survivors are the set the budget could not separate.

Nothing is dropped before a test rejects, and the budget (episodes summed over candidates)
is never exceeded.  This module plays nothing itself: ``play(candidate, start, count)``
returns a candidate's hits on episodes ``start`` to ``start + count - 1``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from prioctl.errors import InvalidParameterError
from prioctl.stats import ALPHA, conover_vs_best, friedman, holm

__all__ = ["Race", "RaceRound", "race"]

FIRST_TEST = 5
"""Episodes every candidate plays before the first test (irace's ``firstTest``: 5)."""


@dataclass(frozen=True)
class RaceRound:
    """One test of a race.

    Attributes:
        episodes: episodes each survivor had played at the test.
        alive: the survivors tested.
        p_value: the Friedman test's (three or more), else the paired test's.
        dropped: the survivors dropped (significantly worse than ``best``).
        best: the survivor with the most mean hits at the test.
    """

    episodes: int
    alive: tuple[str, ...]
    p_value: float
    dropped: tuple[str, ...]
    best: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "alive": list(self.alive),
            "p_value": self.p_value,
            "dropped": list(self.dropped),
            "best": self.best,
        }


@dataclass(frozen=True)
class Race:
    """How a race went.

    Attributes:
        best: the pick: the survivor with the most mean hits.
        survivors: the candidates never dropped (the set the budget could not separate,
            when more than one).
        hits: every candidate's hits on the episodes it played (episode 0 first).
        spent: episodes played, summed over candidates (≤ ``budget``).
        budget: the episodes the race could spend.
        rounds: the tests, in order.
        stopped: why the race ended: ``decided`` (one survivor), ``episodes`` (the
            survivors played ``max_episodes``) or ``budget``.
    """

    best: str
    survivors: tuple[str, ...]
    hits: dict[str, tuple[float, ...]]
    spent: int
    budget: int
    rounds: tuple[RaceRound, ...]
    stopped: str = "decided"

    @property
    def decided(self) -> bool:
        """Whether one survivor was left (every other candidate dropped by a test)."""
        return len(self.survivors) == 1

    def to_dict(self) -> dict[str, Any]:
        return {
            "best": self.best,
            "survivors": list(self.survivors),
            "decided": self.decided,
            "stopped": self.stopped,
            "spent": self.spent,
            "budget": self.budget,
            "hits": {k: list(v) for k, v in self.hits.items()},
            "rounds": [r.to_dict() for r in self.rounds],
        }


def _paired_p(a: np.ndarray, b: np.ndarray) -> float:
    """One-sided p of the paired Wilcoxon signed-rank test that ``a`` beats ``b`` (1.0
    where a equals b): a candidate is dropped only when the episodes say the best beats
    it, never when they say it beats the best (a two-sided test can reject in the
    direction opposite to the means on skewed, capped hits)."""
    from scipy import stats

    d = a - b
    if not np.any(d):
        return 1.0
    with np.errstate(all="ignore"):
        res = stats.wilcoxon(a, b, zero_method="zsplit", alternative="greater")
    p = float(res.pvalue)
    return p if math.isfinite(p) else 1.0


def _test(hits: dict[str, list[float]], alive: list[str], alpha: float) -> tuple[float, list[str]]:
    """(p-value, the survivors to drop) of one round (module docstring)."""
    m = {c: np.asarray(hits[c], dtype=np.float64) for c in alive}
    best = max(alive, key=lambda c: (float(m[c].mean()), -alive.index(c)))
    if len(alive) == 2:
        other = alive[1] if best == alive[0] else alive[0]
        p = _paired_p(m[best], m[other])
        return p, [other] if p < alpha and m[other].mean() < m[best].mean() else []
    p = friedman({c: hits[c] for c in alive}).p_value
    if not p < alpha:
        return p, []
    others = [c for c in alive if c != best]
    post = conover_vs_best({c: hits[c] for c in alive}, best)
    adjusted = holm([post[c] for c in others])
    return p, [
        c
        for c, q in zip(others, adjusted, strict=True)
        if q < alpha and m[c].mean() < m[best].mean()
    ]


def race(
    candidates: Sequence[str],
    play: Callable[[str, int, int], Sequence[float]],
    *,
    block: int,
    budget: int,
    max_episodes: int | None = None,
    first_test: int = FIRST_TEST,
    alpha: float = ALPHA,
    on_round: Callable[[RaceRound, int], None] | None = None,
) -> Race:
    """Race ``candidates`` on common random numbers (module docstring).

    Args:
        candidates: their names (distinct), in a fixed order (ties of the mean go to the
            earlier).
        play: ``play(candidate, start, count)``: the candidate's hits on episodes
            ``start`` … ``start + count - 1``.
        block: episodes each survivor plays between two tests.
        budget: most episodes to play, summed over candidates; at least one block of
            every candidate.
        max_episodes: most episodes per candidate (default: as many as the budget allows).
        first_test: episodes every candidate plays before the first test.
        alpha: the level of the tests.
        on_round: called after each test with it and the episodes spent so far.

    Raises:
        InvalidParameterError: no candidates or repeated ones, a block or budget that is
            not a positive integer, a budget below one block of every candidate.
    """
    names = list(candidates)
    if not names or len(set(names)) != len(names):
        raise InvalidParameterError("candidates", "race", "distinct names, at least one", names)
    for name, value in (("block", block), ("budget", budget), ("first_test", first_test)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InvalidParameterError(name, "race", "an integer ≥ 1", value)
    if max_episodes is not None and (
        isinstance(max_episodes, bool) or not isinstance(max_episodes, int) or max_episodes < 1
    ):
        raise InvalidParameterError("max_episodes", "race", "an integer ≥ 1", max_episodes)
    if budget < block * len(names):
        raise InvalidParameterError(
            "budget",
            "race",
            f"at least one block of every candidate ({block} × {len(names)} = "
            f"{block * len(names)} episodes)",
            budget,
        )
    if not 0.0 < alpha < 1.0:
        raise InvalidParameterError("alpha", "race", "a level in (0, 1)", alpha)
    if len(names) > 1 and budget < first_test * len(names):
        raise InvalidParameterError(
            "budget",
            "race",
            f"at least {first_test} episodes of every candidate, the first test's "
            f"({first_test} × {len(names)} = {first_test * len(names)}): with less no test "
            "runs and the race is a truncated exhaustive search",
            budget,
        )
    if len(names) > 1 and max_episodes is not None and max_episodes < first_test:
        raise InvalidParameterError(
            "max_episodes",
            "race",
            f"at least {first_test}, the episodes of every candidate before the first test",
            max_episodes,
        )
    cap = max_episodes if max_episodes is not None else budget
    hits: dict[str, list[float]] = {c: [] for c in names}
    alive = list(names)
    rounds: list[RaceRound] = []
    spent = played = 0
    while len(alive) > 1 or played == 0:
        count = min(block, cap - played, (budget - spent) // len(alive))
        if count < 1:
            break
        for c in alive:
            got = [float(x) for x in play(c, played, count)]
            if len(got) != count:
                raise ValueError(f"play({c!r}, {played}, {count}) returned {len(got)} hits")
            hits[c].extend(got)
        spent += count * len(alive)
        played += count
        if played >= first_test and len(alive) > 1:
            p, dropped = _test(hits, alive, alpha)
            best = max(alive, key=lambda c: (float(np.mean(hits[c])), -alive.index(c)))
            rnd = RaceRound(played, tuple(alive), p, tuple(dropped), best)
            rounds.append(rnd)
            alive = [c for c in alive if c not in dropped]
            if on_round is not None:
                on_round(rnd, spent)
    best = max(alive, key=lambda c: (float(np.mean(hits[c])), -alive.index(c)))
    if len(alive) == 1:
        why = "decided"
    elif played >= cap:
        why = "episodes"
    else:
        why = "budget"
    return Race(
        best=best,
        survivors=tuple(alive),
        hits={c: tuple(v) for c, v in hits.items()},
        spent=spent,
        budget=budget,
        rounds=tuple(rounds),
        stopped=why,
    )
