"""Ordering search: which priority order of the primitives does the task best.

The paper enumerates all orders of its three primitives by hand (Table I) and asks for
smarter search (Sect. V).  :func:`search` fits and evaluates orders by one of three
strategies, with one :class:`~prioctl.laws.settings.FitSettings` for every law:

- ``exhaustive``: every one of the n! orders (refused above :data:`EXHAUSTIVE_LIMIT`
  primitives unless ``force=True``).
- ``greedy``: the order is built from the top: for each position in turn, every remaining
  primitive is tried there, the rest completed in the given order of the primitives (the
  preset's by default), and the one whose completed order scores the most hits is kept
  (ties: the earlier in that order); then adjacent-swap hill climbing sweeps the order,
  keeping a swap of neighbours whenever it scores more hits, until a sweep changes
  nothing (at most n sweeps).  At most n(n+1)/2 − (n−1) + n(n−1) evaluations, O(n²); an
  order already evaluated is not evaluated again.
- ``screened`` (ours, not the paper's): every order is fitted, which costs fits only, and
  ranked by the held-out task-space error of its composed law
  (:mod:`prioctl.laws.diagnostics`); episodes go to the ``top`` best only.  Above
  :data:`SCREEN_LIMIT` primitives the ranking runs over greedy's neighbourhood instead,
  with the held-out error as greedy's score.
- ``race``: every order is fitted and the n! orders raced (F-Race, Birattari et al. 2002;
  :mod:`prioctl.racing`): all play the same blocks of episodes, and after each block the
  Friedman test and paired post-hoc tests (Holm-corrected) drop the orders significantly
  worse than the best, until one is left, every survivor has played ``episodes``, or the
  episode ``budget`` is spent.  The survivors are the set the budget could not separate.
- ``greedy-race``: greedy, with each position's candidates (and each hill-climbing swap)
  raced instead of given ``episodes`` each: a race of at most ``episodes`` per candidate.
  An order's episodes are played once and reused by every later race it is in.
- ``soft`` (ours, not the paper's): the race above, then a soft-priority law blending the
  best ``soft_orders`` orders (the race's survivors by mean hits, then the orders it
  dropped) with convex weights tuned in closed loop by optuna (:mod:`prioctl.soft`) on
  episodes of another seed, and compared with the race's pick by the paired test on fresh
  episodes at the level and its neighbours on the preset's ladder.

Ties everywhere mean that the paired test on the common episodes
(:func:`prioctl.stats.paired`, Holm-corrected over the comparisons with the best) cannot
separate an order from the best (:meth:`SearchResult.tied_with_best`).

Algorithm 1 is bottom-up: a level depends only on its primitive and the ordered primitives
below it.  Fitted levels are cached by that sequence (and λ, α and the held-out fold), so
orders that share a bottom share those levels: three primitives need 3 + 6 + 6 = 15 level
fits for all six orders instead of 18.  Every order sees the same episodes (common random
numbers: one seed, episode k is the same throw and the same disturbances for every law).
"""

from __future__ import annotations

import itertools
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.environment import environment
from prioctl.errors import InvalidParameterError, PrioctlError, UnknownNameError

if TYPE_CHECKING:
    from prioctl.evaluation import Evaluation, Executor
    from prioctl.io.demos import Demos
    from prioctl.laws.law import PrioritizedLaw
    from prioctl.laws.settings import FitSettings
    from prioctl.stats import HitsSummary

STRATEGIES: tuple[str, ...] = (
    "exhaustive",
    "greedy",
    "screened",
    "race",
    "greedy-race",
    "soft",
)
RACED: tuple[str, ...] = ("race", "greedy-race", "soft")
"""The strategies that race orders (:mod:`prioctl.racing`)."""
DEFAULT_BLOCK = 5
"""Episodes per block of a race (every survivor plays them between two tests)."""
DEFAULT_BUDGET_SHARE = 0.15
"""``race``'s default budget: this share of exhaustive's episodes (n! × ``episodes``), but
at least the first test's episodes and one block more of every order."""
EXHAUSTIVE_LIMIT = 8
"""``exhaustive`` refuses more primitives than this unless forced (9! = 362 880 orders)."""
SCREEN_LIMIT = 6
"""``screened`` ranks all n! orders up to this many primitives (720), greedy's
neighbourhood above."""
DEFAULT_TOP = 3

Order = tuple[str, ...]


class SearchError(PrioctlError):
    """A search that cannot run as asked."""


def order_text(order: Sequence[str]) -> str:
    """``hit⪰move⪰orient``."""
    return "⪰".join(order)


@dataclass
class OrderScore:
    """One order of a search: its fit and, when it was evaluated, its hits.

    Attributes:
        order: primitives, highest priority first.
        lam, alpha: the hyperparameters its fit used (chosen by the rule, or given).
        held_out: the composed law's held-out task-space error (mean over primitives and
            tasks; a diagnostic, the score of ``screened``).
        hits: hits per episode (None: not evaluated).
        task_error: the closed-loop task-space error of its commands (mean over tasks).
    """

    order: Order
    lam: float
    alpha: float
    held_out: float
    hits: list[int] | None = None
    task_error: float = float("nan")
    law: PrioritizedLaw | None = field(default=None, repr=False)
    _ci: tuple[tuple[int, ...], tuple[float, float]] | None = field(
        default=None, repr=False, compare=False
    )

    @property
    def evaluated(self) -> bool:
        return self.hits is not None

    def summary(self) -> HitsSummary:
        """Mean, std and interval of the hits (:func:`prioctl.stats.summarize`)."""
        from prioctl.stats import summarize

        return summarize(self.hits or [])

    @property
    def mean(self) -> float:
        return float(np.mean(self.hits)) if self.hits else float("nan")

    @property
    def std(self) -> float:
        return float(np.std(self.hits)) if self.hits else float("nan")

    @property
    def ci95(self) -> tuple[float, float]:
        """The BCa interval of the mean hits (computed once per list of hits)."""
        from prioctl.stats import mean_interval

        key = tuple(self.hits or ())
        if self._ci is None or self._ci[0] != key:
            self._ci = (key, mean_interval(list(key)))
        return self._ci[1]

    def to_dict(self) -> dict[str, Any]:
        lo, hi = self.ci95
        return {
            "order": list(self.order),
            "name": order_text(self.order),
            "lam": self.lam,
            "alpha": self.alpha,
            "held_out_task_error": _num(self.held_out),
            "evaluated": self.evaluated,
            "hits": self.hits,
            "mean": _num(self.mean),
            "std": _num(self.std),
            "ci95": [_num(lo), _num(hi)],
            "interval": [_num(lo), _num(hi)],
            "task_error": _num(self.task_error),
        }


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


@dataclass
class SearchResult:
    """What a search found and what it spent.

    Attributes:
        strategy: ``exhaustive``, ``greedy``, ``screened``, ``race``, ``greedy-race`` or
            ``soft``.
        orders: every order fitted, in the order they were first scored (evaluated ones
            have hits).
        best: a race's pick (``pick``), else the evaluated order with the most mean hits
            (ties: the lower held-out error).
        level_fits: levels fitted on all samples (the laws), after the cache.
        cv_level_fits: levels fitted on held-out folds (λ/α selection, diagnostics).
        level_fits_uncached: what the final fits would have cost without the cache.
        episodes_spent: episodes played over all evaluated orders.
        wall_time: seconds.
    """

    strategy: str
    level: str
    episodes: int
    seed: int
    cap: int
    orders: list[OrderScore]
    level_fits: int
    cv_level_fits: int
    level_fits_uncached: int
    wall_time: float
    settings: dict[str, Any]
    top: int | None = None
    races: list[dict[str, Any]] = field(default_factory=list)
    survivors: list[Order] | None = None
    budget: int | None = None
    pick: Order | None = None
    soft: dict[str, Any] | None = None
    soft_law: Any = field(default=None, repr=False, compare=False)
    _ties: dict[Order, Any] | None = field(default=None, repr=False, compare=False)

    @property
    def evaluated(self) -> list[OrderScore]:
        """The evaluated orders, most hits first (a race's survivors before the orders it
        dropped, which played fewer episodes)."""
        ev = [o for o in self.orders if o.evaluated]
        alive = set(self.survivors or ())
        return sorted(
            ev,
            key=lambda o: (
                o.order != self.pick,  # a race's pick first (it played the most episodes)
                bool(alive) and o.order not in alive,
                -o.mean,
                _nan_last(o.held_out),
            ),
        )

    @property
    def best(self) -> OrderScore:
        return self.evaluated[0]

    @property
    def episodes_spent(self) -> int:
        return sum(len(o.hits or []) for o in self.orders)

    def comparison(self, o: OrderScore) -> Any:
        """``o`` against the best by the paired test on the episodes both played
        (:class:`prioctl.stats.Paired`, Holm-corrected over every evaluated order's
        comparison with the best); None for the best itself."""
        from prioctl.stats import correct, paired

        if self._ties is None:
            best = self.best
            family = []
            for other in self.evaluated[1:]:
                n = min(len(best.hits or []), len(other.hits or []))
                names = (order_text(other.order), order_text(best.order))
                family.append(
                    (other.order, paired((other.hits or [])[:n], (best.hits or [])[:n], names))
                )
            fixed = correct([c for _, c in family])
            self._ties = {order: c for (order, _), c in zip(family, fixed, strict=True)}
        return self._ties.get(o.order)

    def tied_with_best(self, o: OrderScore) -> bool:
        """Whether the paired test on the common episodes cannot separate ``o`` from the
        best (Holm-corrected p ≥ :data:`prioctl.stats.ALPHA`; see :meth:`comparison`),
        though the episodes were enough for it to separate anything (else it is
        :meth:`too_few_to_tell`, not tied)."""
        from prioctl.stats import ALPHA

        c = self.comparison(o)
        return c is not None and not c.p_holm < ALPHA and not self.too_few_to_tell(o)

    def too_few_to_tell(self, o: OrderScore) -> bool:
        """Whether the common episodes of ``o`` and the best are too few for the paired
        test to separate anything within its family (the sign-flip test's smallest p,
        Holm-corrected over every comparison, stays above the level)."""
        c = self.comparison(o)
        return c is not None and c.detectable is not None and math.isinf(c.detectable)

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of ``prioctl search --json``."""
        return {
            "strategy": self.strategy,
            "level": self.level,
            "episodes": self.episodes,
            "seed": self.seed,
            "cap": self.cap,
            "top": self.top,
            "best": self.best.to_dict(),
            "orders": [o.to_dict() for o in self.orders],
            "ranking": [order_text(o.order) for o in self.evaluated],
            "orders_fitted": len(self.orders),
            "orders_evaluated": len(self.evaluated),
            "level_fits": self.level_fits,
            "cv_level_fits": self.cv_level_fits,
            "level_fits_uncached": self.level_fits_uncached,
            "episodes_spent": self.episodes_spent,
            "budget": self.budget,
            "pick": None if self.pick is None else order_text(self.pick),
            "survivors": None
            if self.survivors is None
            else [order_text(o) for o in self.survivors],
            "races": self.races,
            "soft": self.soft,
            "ties": [
                {"order": order_text(o.order), **c.to_dict()}
                for o in self.evaluated[1:]
                if (c := self.comparison(o)) is not None
            ],
            "wall_time": self.wall_time,
            "settings": {k: _jsonable(v) for k, v in self.settings.items()},
            "environment": environment(),
        }

    def lines(self) -> list[str]:
        """A plain-text table, most hits first."""
        out = [
            f"{self.strategy} search at level {self.level}: {len(self.evaluated)} of "
            f"{len(self.orders)} fitted orders evaluated, {self.episodes} episodes each "
            f"(seed {self.seed}, cap {self.cap})"
        ]
        if self.strategy in RACED:
            out[0] = (
                f"{self.strategy} search at level {self.level}: {len(self.evaluated)} of "
                f"{len(self.orders)} fitted orders played, at most {self.episodes} episodes "
                f"each, blocks of the same episodes (seed {self.seed}, cap {self.cap})"
            )
        alive = set(self.survivors or ())
        for o in self.evaluated:
            lo, hi = o.ci95
            dropped = bool(alive) and o.order not in alive
            tie = ""
            if o is not self.best and not dropped:
                if self.too_few_to_tell(o):
                    tie = " (too few episodes to tell)"
                elif self.tied_with_best(o):
                    tie = " (tied)"
            n = f" {len(o.hits or []):3d} eps" if self.strategy in RACED else ""
            drop = " dropped by the race" if dropped else ""
            out.append(
                f"  {order_text(o.order):<40} {o.mean:6.1f} ± {o.std:5.1f} hits "
                f"[{lo:.1f}, {hi:.1f}]{n}  held-out {o.held_out:.3f}  λ {o.lam:g}{tie}{drop}"
            )
        if self.survivors is not None and len(self.survivors) > 1 and self.races:
            why = {"episodes": "the --episodes each could", "budget": "the budget could"}.get(
                str(self.races[-1].get("stopped")), "the race could"
            )
            tests = len(self.races[-1].get("rounds", []))
            out.append(
                f"{why} not separate {len(self.survivors)} orders (the survivors, after "
                f"{tests} tests); tied: the paired test cannot separate them from the best"
            )
        if self.soft is not None:
            out.extend(soft_lines(self.soft))
        return out


def _nan_last(x: float) -> float:
    return x if math.isfinite(x) else math.inf


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple):
        return list(v)
    return v


# -- the strategies, over any score (tests use synthetic ones) -----------------------------
def exhaustive_orders(primitives: Sequence[str]) -> list[Order]:
    """All n! orders, in lexicographic order of the positions in ``primitives``."""
    return [tuple(p) for p in itertools.permutations(primitives)]


def greedy_budget(n: int) -> int:
    """The most evaluations greedy makes for n primitives: n(n+1)/2 − (n−1) for building
    the order (each position's first candidate is the previous position's completed
    order), n − 1 per hill-climbing sweep, at most n sweeps."""
    return n * (n + 1) // 2 - (n - 1) + n * (n - 1) if n > 1 else 1


def greedy_order(primitives: Sequence[str], score: Callable[[Order], float]) -> Order:
    """Greedy search for the order with the largest ``score`` (see the module docstring).

    ``score`` is called at most :func:`greedy_budget` times on distinct orders (memoized
    here); ties keep the earlier candidate, so the result is deterministic.
    """
    prims = list(primitives)
    memo: dict[Order, float] = {}

    def s(order: Order) -> float:
        if order not in memo:
            memo[order] = float(score(order))
        return memo[order]

    prefix: list[str] = []
    remaining = list(prims)
    while remaining:
        best_p, best_s = remaining[0], -math.inf
        for p in remaining:
            cand = (*prefix, p, *(r for r in remaining if r != p))
            v = s(cand)
            if v > best_s:
                best_p, best_s = p, v
        prefix.append(best_p)
        remaining.remove(best_p)
    return _swap_climb(tuple(prefix), lambda nb, cur: s(nb) > s(cur))


def _swap_climb(current: Order, better: Callable[[Order, Order], bool]) -> Order:
    """Adjacent-swap hill climbing: sweep the order, keeping a swap of neighbours whenever
    ``better(swapped, current)``, until a sweep changes nothing (at most n sweeps)."""
    for _ in range(len(current)):
        changed = False
        for i in range(len(current) - 1):
            nb = list(current)
            nb[i], nb[i + 1] = nb[i + 1], nb[i]
            if better(tuple(nb), current):
                current, changed = tuple(nb), True
        if not changed:
            break
    return current


def greedy_race_order(primitives: Sequence[str], pick: Callable[[list[Order]], Order]) -> Order:
    """Greedy search where each choice is a race: ``pick(candidates)`` returns the winner
    of a race between the candidate orders (see the module docstring).

    The order is built from the top: at each position, the completed orders with each
    remaining primitive there are raced; then adjacent-swap hill climbing races the
    current order against each swap of neighbours, keeping the swap when it wins (at most
    n sweeps)."""
    prefix: list[str] = []
    remaining = list(primitives)
    while remaining:
        cands = [(*prefix, p, *(r for r in remaining if r != p)) for p in remaining]
        won = pick(cands) if len(cands) > 1 else cands[0]
        prefix.append(won[len(prefix)])
        remaining.remove(won[len(prefix) - 1])
    return _swap_climb(tuple(prefix), lambda nb, cur: pick([cur, nb]) != cur)


def screened_orders(
    primitives: Sequence[str], offline: Callable[[Order], float], top: int
) -> list[Order]:
    """The ``top`` orders with the smallest ``offline`` score (the held-out error): over
    all n! orders up to :data:`SCREEN_LIMIT` primitives, else over the orders greedy visits
    when it maximizes −``offline``.  Ties keep the earlier order; NaN ranks last."""
    memo: dict[Order, float] = {}

    def s(order: Order) -> float:
        if order not in memo:
            v = float(offline(order))
            memo[order] = v if math.isfinite(v) else math.inf
        return memo[order]

    if len(primitives) <= SCREEN_LIMIT:
        for order in exhaustive_orders(primitives):
            s(order)
    else:
        greedy_order(primitives, lambda o: -s(o))
    if not any(math.isfinite(v) for v in memo.values()):
        import warnings

        warnings.warn(
            "screened: no order has a finite held-out error (too few variants for the "
            "folds?); the orders evaluated are simply the first ones",
            RuntimeWarning,
            stacklevel=2,
        )
    ranked = sorted(memo, key=lambda o: memo[o])  # stable: ties keep the earlier
    return ranked[:top]


def _check(strategy: str, n: int, top: int | None, force: bool, episodes: int) -> None:
    if strategy not in STRATEGIES:
        raise UnknownNameError("strategy", strategy, STRATEGIES, where="search")
    if strategy in ("race", "soft") and n > EXHAUSTIVE_LIMIT and not force:
        raise SearchError(
            f"a race over every order of {n} primitives fits {math.factorial(n):,} orders "
            f"(more than {EXHAUSTIVE_LIMIT} primitives); use --strategy greedy-race, or --force"
        )
    if top is not None and (isinstance(top, bool) or not isinstance(top, int) or top < 1):
        raise InvalidParameterError("top", "search", "an integer ≥ 1", top)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise InvalidParameterError("episodes", "search", "an integer ≥ 1", episodes)
    if n < 2:
        raise SearchError(f"an ordering search needs at least 2 primitives, got {n}")
    if strategy == "exhaustive" and n > EXHAUSTIVE_LIMIT and not force:
        raise SearchError(
            f"exhaustive search over {n} primitives is {math.factorial(n):,} orders "
            f"(more than {EXHAUSTIVE_LIMIT} primitives); use --strategy greedy or screened, "
            "or --force"
        )


def _race_budget(strategy: str, n: int, episodes: int, budget: int | None, block: int) -> int:
    """The episode budget of ``race``; the race options checked (before any fit)."""
    from prioctl.racing import FIRST_TEST

    if isinstance(block, bool) or not isinstance(block, int) or block < 1:
        raise InvalidParameterError("block", "search", "an integer ≥ 1", block)
    if strategy not in ("race", "soft") and budget is not None:
        raise InvalidParameterError(
            "budget", "search", "None (a budget is for --strategy race or soft)", budget
        )
    if strategy not in RACED:
        return 0
    least = max(FIRST_TEST, block)
    if episodes < least:
        raise InvalidParameterError(
            "episodes",
            "search",
            f"at least {least} for a race (the first test comes after {FIRST_TEST} "
            f"episodes of every order, and a block is {block})",
            episodes,
        )
    if strategy not in ("race", "soft"):
        return 0
    orders = math.factorial(n)
    first = least * orders
    if budget is None:  # a share of exhaustive's, but at least a test and a block more
        return max(math.ceil(DEFAULT_BUDGET_SHARE * orders * episodes), first + block * orders)
    if isinstance(budget, bool) or not isinstance(budget, int):
        raise InvalidParameterError("budget", "search", "an integer", budget)
    if budget < first:
        raise InvalidParameterError(
            "budget",
            "search",
            f"at least the first test's {least} episodes of every order "
            f"({least} × {orders} = {first} episodes)",
            budget,
        )
    return budget


def _soft_options(
    strategy: str,
    n: int,
    soft_orders: int | None,
    trials: int | None,
    sampler: str,
    soft_episodes: int | None,
) -> int:
    """How many orders ``soft`` blends; its options checked (before any fit)."""
    from prioctl.soft import DEFAULT_COMPONENTS, SAMPLERS

    given = {"soft_orders": soft_orders, "trials": trials, "soft_episodes": soft_episodes}
    for name, value in given.items():
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or value < 1
        ):
            raise InvalidParameterError(name, "search", "an integer ≥ 1", value)
    if strategy != "soft":
        used = [k for k, v in given.items() if v is not None]
        if sampler != "cmaes":
            used.append("sampler")
        if used:
            raise InvalidParameterError(
                used[0],
                "search",
                f"unset ({used[0]} is for --strategy soft)",
                given.get(used[0], sampler),
            )
        return 0
    if sampler not in SAMPLERS:
        raise UnknownNameError("sampler", sampler, SAMPLERS, where="search")
    k = DEFAULT_COMPONENTS if soft_orders is None else soft_orders
    if k < 2:
        raise InvalidParameterError("soft_orders", "search", "an integer ≥ 2 (orders to blend)", k)
    return min(k, math.factorial(n))


SOFT_TUNING_SEED = 1
"""The soft tuning's episodes: the search's episode seed + this."""
SOFT_COMPARE_SEED = 2
"""The soft comparison's fresh episodes: the search's episode seed + this."""


def _soft(
    scores: dict[Order, OrderScore],
    survivors: list[Order],
    pick: Order,
    k: int,
    preset: Any,
    bar: Any,
    tuning: dict[str, Any],
    on_episodes: dict[str, Any],
    *,
    compare_episodes: int,
    ep_seed: int,
) -> tuple[dict[str, Any], Any]:
    """Tune a soft law over the race's best ``k`` orders (``tuning``: episodes, trials,
    sampler, seed), compare it with the pick; ``on_episodes``: the search's level, cap and
    executor."""
    from prioctl.soft import DEFAULT_TRIALS, compare_soft, neighbours, tune_soft

    alive = set(survivors)
    ranked = sorted(
        (o for o in scores.values() if o.evaluated),
        key=lambda o: (o.order != pick, o.order not in alive, -o.mean),
    )
    chosen = ranked[:k]
    laws = [o.law for o in chosen if o.law is not None]
    assert len(laws) == len(chosen)  # every fitted order holds its law
    if bar is not None:
        bar.set_description("soft priorities")
    level, cap, ex = on_episodes["level"], on_episodes["cap"], on_episodes["executor"]
    result = tune_soft(
        laws,
        level=level,
        episodes=tuning["episodes"],
        episode_seed=ep_seed + SOFT_TUNING_SEED,
        cap=cap,
        trials=DEFAULT_TRIALS if tuning["trials"] is None else tuning["trials"],
        sampler=tuning["sampler"],
        seed=tuning["seed"],
        executor=ex,
        progress=False,
    )
    fresh = ep_seed + SOFT_COMPARE_SEED
    cmp = compare_soft(
        result.law,
        laws[0],
        levels=neighbours(list(preset.evaluation.ladder), level),
        episodes=compare_episodes,
        episode_seed=fresh,
        cap=cap,
        executor=ex,
    )
    info = {
        **result.to_dict(),
        "compared_with": order_text(pick),
        "compare_episodes": compare_episodes,
        "compare_episode_seed": fresh,
        "comparison": {lvl: c.to_dict() for lvl, c in cmp.items()},
    }
    return info, result.law


def soft_lines(soft: Mapping[str, Any]) -> list[str]:
    """The soft part of a search's report."""
    w = ", ".join(f"{o} {x:.3f}" for o, x in zip(soft["orders"], soft["weights"], strict=True))
    out = [
        f"soft priorities over the {len(soft['orders'])} best orders ({soft['sampler']}, "
        f"{soft['trials']} trials of {soft['episodes']} episodes, seed {soft['episode_seed']}): "
        f"weights {w}; {soft['mean_hits']:.2f} hits on the tuning episodes "
        f"(trial {soft['best_trial']}; {soft['episodes_spent']} episodes played by the trials)",
        *(
            [
                "  no blend beat the best order alone on the tuning episodes (paired test, "
                "Holm-corrected): the soft law is that order"
            ]
            if soft.get("guard") and soft["best_trial"] == 0
            else []
        ),
        f"soft − {soft['compared_with']} on {soft['compare_episodes']} fresh episodes "
        f"(seed {soft['compare_episode_seed']}), per level:",
    ]
    for lvl, c in soft["comparison"].items():
        lo, hi = c["ci95"]
        d = c["difference"]
        verdict = (
            "not separated"
            if not c["p_value"] < 0.05
            else ("soft better" if d > 0 else "soft worse")
        )
        out.append(
            f"  {lvl:<10} {c['mean_a']:6.2f} against {c['mean_b']:6.2f} hits: "
            f"{d:+.2f} [{lo:+.2f}, {hi:+.2f}], p {c['p_value']:.3g} ({verdict})"
        )
    return out


class _Fitter:
    """Fits orders of one set of demonstrations with one settings object, sharing levels
    (and the single model, on the same cache: its levels have their own keys)."""

    def __init__(self, demos: Demos, settings: FitSettings, primitives: Order) -> None:
        from prioctl.laws import fit as fitmod

        self.F = fitmod
        self.demos = demos
        self.cfg = settings.replace(single=False)
        self.base = fitmod._prepare(demos, primitives, self.cfg, validate=True)
        self.cache = fitmod.LevelCache()
        self.sha = fitmod._file_sha256(demos.path)
        self.laws: dict[tuple[Any, ...], PrioritizedLaw] = {}

    def __call__(
        self, order: Order, *, single: bool = False, lam: float | None = None
    ) -> PrioritizedLaw:
        """The law of ``order`` (or the single model), with the settings' λ or ``lam``."""
        key = (order, single, lam)
        if key not in self.laws:
            cfg = self.cfg.replace(single=single) if single else self.cfg
            if lam is not None:
                cfg = cfg.replace(lam=float(lam))
            if single:
                self.F._check_sizes(self.base, cfg)
            self.laws[key] = self.F._fit_problem(
                self.demos,
                self.F._reorder(self.base, order),
                cfg,
                progress=False,
                cache=self.cache,
                demos_sha256=self.sha,
            )
        return self.laws[key]


def _held_out_mean(law: PrioritizedLaw) -> float:
    d = law.meta.get("diagnostics")
    return float(d.mean) if d is not None else float("nan")


def search(
    demos: str | os.PathLike[str] | Demos,
    strategy: str = "exhaustive",
    settings: FitSettings | None = None,
    *,
    primitives: Sequence[str] | str | None = None,
    level: str | None = None,
    episodes: int = 20,
    seed: int | None = None,
    episode_seed: int | None = None,
    cap: int | None = None,
    jobs: int = 1,
    top: int | None = None,
    force: bool = False,
    budget: int | None = None,
    block: int = DEFAULT_BLOCK,
    executor: Executor | None = None,
    progress: bool | None = None,
    played: Mapping[str, Sequence[int]] | None = None,
    soft_orders: int | None = None,
    trials: int | None = None,
    sampler: str = "cmaes",
    soft_episodes: int | None = None,
    **overrides: Any,
) -> SearchResult:
    """Search the priority orders of the primitives for the one that scores the most hits.

    Args:
        demos: a demonstrations file or an open :class:`~prioctl.io.demos.Demos`.
        strategy: ``exhaustive``, ``greedy``, ``screened``, ``race``, ``greedy-race`` or ``soft``
            (module docstring).
        settings: the fit options of every law (:class:`~prioctl.laws.settings.FitSettings`;
            ``single`` must be False); keyword arguments override fields.
        primitives: which primitives to order (default: every recorded one of the preset).
        level: the level of difficulty of the evaluation (default: the preset's).
        episodes: episodes per evaluated order (the same episodes for every order); the
            most a raced order plays.
        seed: seed of every random choice, the fits' (``FitSettings.seed``) and the
            episodes' (default: the settings' seed, 0).
        episode_seed: the episodes' seed apart (default: ``seed``).
        cap: hits per episode at most (default: the preset's).
        jobs: worker processes of the evaluation (one pool for the whole search).
        top: ``screened``: how many of the best-ranked orders to evaluate (default 3).
        force: allow ``exhaustive`` and ``race`` above :data:`EXHAUSTIVE_LIMIT` primitives.
        budget: ``race``: most episodes, summed over orders (default
            :data:`DEFAULT_BUDGET_SHARE` of exhaustive's n! × ``episodes``; at least one
            block of every order).  ``greedy-race`` races each step within
            ``episodes`` per candidate.
        block: ``race``, ``greedy-race``: episodes per block (between two tests).
        executor: a custom :class:`~prioctl.evaluation.Executor` (``jobs`` is then ignored),
            e.g. a :class:`~prioctl.distributed.DaskExecutor`: each order's law then travels
            once per worker.
        progress: a progress bar over the orders (default: when stderr is a terminal).
        soft_orders: ``soft``: how many orders to blend (default 3, at most n!).
        trials: ``soft``: optuna trials (default :data:`prioctl.soft.DEFAULT_TRIALS`).
        sampler: ``soft``: ``cmaes`` or ``tpe``.
        soft_episodes: ``soft``: episodes per trial (default ``episodes``); the tuning
            plays episode seed + 1, the comparison episode seed + 2 (``episodes`` each, at
            every level of :func:`prioctl.soft.neighbours`).
        played: hits already played by these laws on these episodes (the same demos,
            settings, level, cap and episode seed), keyed by :func:`order_text`, episode 0
            first: an episode found here is taken from it instead of being played (episodes
            are deterministic, so this is what playing it gives; the benchmarks replay a
            cached exhaustive evaluation so).  Taken episodes count as spent.
    """
    from prioctl.evaluation import evaluate, executor_for
    from prioctl.laws.fit import _check_order, _load
    from prioctl.laws.settings import FitSettings

    cfg = settings or FitSettings()
    if overrides:
        cfg = cfg.replace(**overrides)
    if seed is not None:
        cfg = cfg.replace(seed=seed)
    ep_seed = cfg.seed if episode_seed is None else episode_seed
    if isinstance(ep_seed, bool) or not isinstance(ep_seed, int) or ep_seed < 0:
        raise InvalidParameterError("episode_seed", "search", "an integer ≥ 0", ep_seed)
    if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
        raise InvalidParameterError("cap", "search", "an integer ≥ 1", cap)
    if cfg.single:
        raise InvalidParameterError(
            "single", "search", "False (the single model has no order)", True
        )
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise InvalidParameterError("jobs", "search", "an integer ≥ 1", jobs)
    if strategy in STRATEGIES and strategy != "screened" and top is not None:
        if isinstance(top, bool) or not isinstance(top, int) or top < 1:
            raise InvalidParameterError("top", "search", "an integer ≥ 1", top)
        import warnings

        warnings.warn(
            f"top applies to strategy 'screened' only; ignored for {strategy!r}",
            UserWarning,
            stacklevel=2,
        )
        top = None
    t0 = time.perf_counter()
    d, opened = _load(demos)
    try:
        prims = _check_order(
            primitives, d, option="--primitives", param="primitives", owner="search"
        )
        _check(strategy, len(prims), top, force, episodes)
        k_top = DEFAULT_TOP if top is None else top
        race_budget = _race_budget(strategy, len(prims), episodes, budget, block)
        n_soft = _soft_options(strategy, len(prims), soft_orders, trials, sampler, soft_episodes)
        pre = d.preset
        lvl = pre.evaluation.level(level, where=f"the preset {pre.path}")
        fitter = _Fitter(d, cfg, prims)
        cap_v = pre.evaluation.cap if cap is None else cap
        scores: dict[Order, OrderScore] = {}

        def fitted(order: Order) -> OrderScore:
            if order not in scores:
                law = fitter(order)
                scores[order] = OrderScore(
                    order=order,
                    lam=float(law.meta["lam"]),
                    alpha=float(law.meta["alpha"]),
                    held_out=_held_out_mean(law),
                    law=law,
                )
            return scores[order]

        show = sys.stderr.isatty() if progress is None else progress
        bar = None
        if show:
            from tqdm import tqdm

            total = {
                "exhaustive": math.factorial(len(prims)),
                "screened": min(k_top, math.factorial(len(prims))),
                "race": race_budget,
                "soft": race_budget,
            }.get(strategy)
            unit = "episode" if strategy in RACED else "order"
            bar = tqdm(total=total, desc=f"search {strategy}", unit=unit, file=sys.stderr)
        from contextlib import ExitStack

        pool = ExitStack()  # one pool of workers for the whole search
        ex: Any = pool.enter_context(executor_for(executor, jobs))
        # every order's episodes: the same seed, level and cap (common random numbers)
        on_episodes = {
            "seed": ep_seed, "cap": cap_v, "level": lvl.name, "executor": ex, "progress": False
        }  # fmt: skip
        try:

            def evaluated(order: Order) -> OrderScore:
                o = fitted(order)
                known = list((played or {}).get(order_text(order), ()))
                if o.hits is None and len(known) >= episodes:
                    o.hits = [int(h) for h in known[:episodes]]
                    if bar is not None:
                        bar.update(1)
                if o.hits is None:
                    res: Evaluation = evaluate(o.law, episodes=episodes, **on_episodes)
                    o.hits = list(res.hits)
                    o.task_error = res.task_error().get("mean", float("nan"))
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix_str(f"{order_text(order)} {o.mean:.1f}")
                return o

            errors: dict[Order, list[float]] = {}

            def play(order: Order, start: int, count: int) -> list[int]:
                """Hits of ``order`` on episodes start … start + count − 1, each played
                once (a later race reuses them)."""
                o = fitted(order)
                have = o.hits or []
                known = list((played or {}).get(order_text(order), ()))
                if start + count > len(have) and len(known) >= start + count:
                    took = start + count - len(have)
                    o.hits = have + [int(h) for h in known[len(have) : start + count]]
                    have = o.hits
                    if bar is not None:
                        bar.update(took)
                if start + count > len(have):
                    first = len(have)
                    res: Evaluation = evaluate(
                        o.law, episodes=start + count - first, first_episode=first, **on_episodes
                    )
                    o.hits = have + list(res.hits)
                    e = res.task_error().get("mean", float("nan"))
                    acc = errors.setdefault(order, [0.0, 0.0])
                    if math.isfinite(e):  # a block without a finite error adds nothing
                        acc[0] += e * len(res.hits)
                        acc[1] += len(res.hits)
                    o.task_error = acc[0] / acc[1] if acc[1] else float("nan")
                    if bar is not None:
                        bar.update(len(res.hits))
                        bar.set_postfix_str(f"{order_text(order)} {o.mean:.1f}")
                return list((o.hits or [])[start : start + count])

            def raced(cands: list[Order], spend: int) -> Any:
                from prioctl.racing import race

                names = {order_text(c): c for c in cands}
                r = race(
                    list(names),
                    lambda name, a, n: play(names[name], a, n),
                    block=block,
                    budget=spend,
                    max_episodes=episodes,
                )
                races.append(r.to_dict())
                return r, [names[n] for n in r.survivors], names[r.best]

            races: list[dict[str, Any]] = []
            soft: tuple[dict[str, Any], Any] | None = None
            survivors: list[Order] | None = None
            pick: Order | None = None
            if strategy == "exhaustive":
                for order in exhaustive_orders(prims):
                    evaluated(order)
            elif strategy == "greedy":
                greedy_order(prims, lambda o: evaluated(o).mean)
            elif strategy in ("race", "soft"):
                _, survivors, pick = raced(exhaustive_orders(prims), race_budget)
                if strategy == "soft":
                    assert survivors is not None and pick is not None
                    tuning: dict[str, Any] = {"episodes": soft_episodes or episodes}
                    tuning |= {"trials": trials, "sampler": sampler, "seed": cfg.seed}
                    soft = _soft(
                        scores, survivors, pick, n_soft, pre, bar, tuning, on_episodes,
                        compare_episodes=episodes, ep_seed=ep_seed,
                    )  # fmt: skip
            elif strategy == "greedy-race":
                pick = greedy_race_order(
                    prims, lambda cands: raced(cands, episodes * len(cands))[2]
                )
            else:
                for order in screened_orders(prims, lambda o: fitted(o).held_out, k_top):
                    evaluated(order)
        finally:
            pool.close()
            if bar is not None:
                bar.close()
        n_levels = len(prims)
        uncached = len(scores) * n_levels
        return SearchResult(
            strategy=strategy,
            level=lvl.name,
            episodes=episodes,
            seed=int(ep_seed),
            cap=cap_v,
            orders=list(scores.values()),
            level_fits=fitter.cache.fits["final"],
            cv_level_fits=fitter.cache.fits["cv"],
            level_fits_uncached=uncached,
            wall_time=time.perf_counter() - t0,
            settings=cfg.to_dict(),
            top=k_top if strategy == "screened" else None,
            races=races,
            survivors=survivors,
            budget=race_budget if strategy in ("race", "soft") else None,
            pick=pick,
            soft=None if soft is None else soft[0],
            soft_law=None if soft is None else soft[1],
        )
    finally:
        if opened:
            d.close()


SEARCH_OUTPUTS: tuple[str, ...] = ("search.json", "search.md", "laws")
"""What :func:`save_search` writes into its folder."""


def save_search(
    result: SearchResult, out: str | os.PathLike[str], *, overwrite: bool = False
) -> list[Path]:
    """Write ``search.json``, ``search.md`` and every evaluated order's law
    (``laws/hit-move-orient.h5``) into the folder ``out``.

    Everything is written into a hidden temporary folder first and moved in at the end
    (``laws/`` as a whole, so no law of an earlier search stays beside the new ones).  A
    folder that holds a previous search is refused unless ``overwrite``."""
    import json

    from prioctl.io.atomic import check_output_dir, staged_folder

    root = Path(out)
    check_previous_search(root, overwrite)
    check_output_dir(root)
    with staged_folder(root) as work:
        (work / "laws").mkdir()
        for o in result.evaluated:
            if o.law is not None:
                o.law.save(work / "laws" / f"{'-'.join(o.order)}.h5")
        if result.soft_law is not None:
            result.soft_law.save(work / "laws" / "soft.h5")
        (work / "search.json").write_text(
            json.dumps(result.to_dict(), indent=1, ensure_ascii=False) + "\n"
        )
        (work / "search.md").write_text("```\n" + "\n".join(result.lines()) + "\n```\n")
        names = sorted(p.name for p in (work / "laws").iterdir())
    return [root / "laws" / n for n in names] + [root / "search.json", root / "search.md"]


def check_previous_search(out: Path, overwrite: bool) -> None:
    """Refuse a folder that holds a previous search (before any work) unless ``overwrite``."""
    held = [n for n in SEARCH_OUTPUTS if (Path(out) / n).exists()]
    if held and not overwrite:
        raise SearchError(
            f"{out} holds a previous search ({', '.join(held)}); use --overwrite to replace "
            "it, or -o another folder"
        )
