"""The Table I study of the paper, on the embedded defaults: ``prioctl reproduce``.

Records the three primitives of the bouncing preset, fits the six priority orders and the
single model (linear, the paper's rows; the ``linear+rbf`` kernel law as extra rows), and
plays every row and the analytic teacher (the oracle) at **every level** of the preset's
ladder and at ``real`` (the real-robot column), on the same seeded episodes: episode k
of a level is the same throw, ball and camera noise for every row (common random numbers).

Episodes come in blocks (:func:`allocate`).  The first block of every level is played by
every row; a level where every row of the paper (the primary model's) and the oracle kept
the cap in every episode of it is **saturated** (nothing there can tell rows apart) and
gets no more.  The episodes it saves go, block by block, to the levels where rows differ:
each gets at least ``StudyConfig.episodes`` and, while the budget lasts, up to
``max_episodes``.

The paper's findings are decided at each level and pooled over the ladder by **paired**
tests (:mod:`prioctl.stats`: per-episode differences, sign-flip permutation tests, Holm's
correction within each finding) at 5 % (:func:`findings`), with the rule written into
``table.md`` before the numbers; an undecided finding says the smallest difference the run
could have detected.  Every row's λ is chosen by one rule, the fit's
(``FitSettings.rule``, held-out k-fold over the recorded variants); the orders share fitted
levels (Algorithm 1 is bottom-up, see :mod:`prioctl.ordering`).  Nothing is tuned to match
the paper.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.environment import environment, environment_line
from prioctl.errors import InvalidParameterError, PrioctlError

if TYPE_CHECKING:
    from prioctl.evaluation import Executor
    from prioctl.laws.law import PrioritizedLaw
    from prioctl.stats import HitsSummary, Paired

PRIMITIVES = ("hit", "move", "orient")
PAPER_ROWS: tuple[str, ...] = (
    "single",
    *("-".join(p) for p in itertools.permutations(PRIMITIVES)),
)
"""Table I's rows in its order: the single model, then the six orders."""
PAPER_SIM: dict[str, tuple[float, float]] = {
    "single": (5.70, 0.73),
    "hit-move-orient": (11.35, 2.16),
    "hit-orient-move": (10.85, 1.46),
    "move-hit-orient": (9.05, 0.76),
    "move-orient-hit": (7.75, 1.48),
    "orient-hit-move": (5.90, 0.85),
    "orient-move-hit": (5.35, 0.49),
}
"""Kober & Peters 2012, Table I, simulation: mean ± std of hits."""
PAPER_REAL: dict[str, tuple[float, float]] = {
    "single": (1.10, 0.99),
    "hit-move-orient": (2.30, 0.67),
    "hit-orient-move": (1.70, 0.95),
    "move-hit-orient": (1.40, 0.70),
    "move-orient-hit": (1.40, 0.84),
    "orient-hit-move": (1.30, 0.67),
    "orient-move-hit": (1.30, 0.48),
}
"""Kober & Peters 2012, Table I, real robot: mean ± std of hits."""
PAPER_BEAT_SINGLE = 4
"""Sect. IV: "all but two prioritized control laws work significantly better" than the
single model (the finding holds when at least this many of ours beat it)."""
REAL = "real"  # the real-robot column: the level beside the ladder that the study plays
OUTPUT_NAMES: tuple[str, ...] = (
    "table.md", "table.json", "table.csv", "table.png", "sweep.png", "sweep.csv",
    "levels.png", "levels.csv", "survival.png", "ranks.png", "demos.h5", "laws",
)  # fmt: skip
"""What a study writes into its folder."""
DECISION_RULE = (
    "Every row plays the same episodes at each level (episode k is the same throw, ball and "
    "camera noise for every row). Two rows are compared by the per-episode differences of "
    "their hits: the mean difference with its 95 % paired bootstrap interval (BCa) and the "
    "two-sided sign-flip permutation test. Each finding is one family of such comparisons, "
    "Holm-corrected (the best order's: all 15 pairs of orders, since the best is picked from "
    "the same episodes); a comparison counts as separated when its corrected p is below 5 %. "
    "A finding holds when the comparisons it needs are separated in its direction, does not "
    "hold when one is separated against it, and is undecided otherwise (with the smallest "
    "difference the run could have detected: 80 % power at 5 % within the family). A level "
    "where every linear row and the oracle kept the cap in every episode of its first block "
    "is saturated and decides nothing (the kernel rows, extra rows, do not keep a level "
    "open). Pooled: the ladder's levels together, saturated ones included (their episodes "
    "differ by nothing), each (level, episode) one pair of hits."
)
"""The rule, as ``table.md`` states it before the numbers."""


class StudyError(PrioctlError):
    """A study that cannot run as asked."""


@dataclass(frozen=True)
class StudyConfig:
    """What ``reproduce`` runs; :meth:`smoke` is the smoke run.

    Attributes:
        seconds: recording per primitive [s] (the paper's 30 s).
        episodes: the fewest episodes every linear row and the oracle play at each level
            where rows differ (not saturated).
        block: episodes per block: every row of a level plays each block.
        max_episodes: the most episodes of a level.
        budget: episodes per row over every level together, first blocks and floors
            included: the first block of each level and ``episodes`` at each level where
            rows differ are played even past it; more blocks are handed out, round robin, up
            to ``max_episodes``, while the total stays within it.
        kernel_episodes: the kernel rows (extra rows) play at most this many per level.
        cap: hits per episode at most.
        sweep_lams: λ points of the sweep (linear rows).
        sweep_episodes: episodes per point of the sweep.
        kernel: also fit and evaluate the ``linear+rbf`` kernel rows.
        kernel_lam_grid: the kernel rows' λ candidates (the rule chooses among them).
        kernel_max_support: the kernel levels' training subsample.
        seed: seed of the recording and the episodes, and of the fits unless ``settings``
            is given (its own ``seed`` then).
        settings: the fit options of the rows (:class:`~prioctl.laws.settings.FitSettings`,
            the options of ``prioctl fit``; default: the defaults, with ``seed`` and 3
            folds in the smoke run).  The kernel rows use them with ``model="kernel"``,
            ``kernel_max_support`` and ``kernel_lam_grid`` where they leave those unset;
            with ``model="kernel"`` the rows are kernel laws and there are no extra rows.
        jobs: worker processes of the evaluation (unless :func:`reproduce` is given an
            executor).
    """

    seconds: float = 30.0
    episodes: int = 60
    block: int = 5
    max_episodes: int = 80
    budget: int = 200
    kernel_episodes: int = 10
    cap: int = 30
    sweep_lams: tuple[float, ...] = (1e-2, 1.0, 1e2, 1e4)
    sweep_episodes: int = 3
    kernel: bool = True
    kernel_lam_grid: tuple[float, ...] = (1e-2, 1.0, 1e2)
    kernel_max_support: int = 1000
    seed: int = 0
    jobs: int = 2
    quick: bool = False
    settings: Any = None  # FitSettings | None (numpy-only import of this module)

    @classmethod
    def smoke(cls, **changes: Any) -> StudyConfig:
        """``--quick``: a short recording, few episodes and λ points; not a result."""
        base = cls(
            seconds=3.0,
            episodes=3,
            block=1,
            max_episodes=3,
            budget=12,
            kernel_episodes=1,
            cap=5,
            sweep_lams=(1e-2, 1e2),
            sweep_episodes=1,
            kernel_lam_grid=(1.0,),
            kernel_max_support=300,
            quick=True,
        )
        cfg = replace(base, **changes)
        if "episodes" in changes and "max_episodes" not in changes:
            cfg = replace(cfg, max_episodes=max(cfg.episodes, cfg.max_episodes))
        return cfg

    def __post_init__(self) -> None:
        for name in (
            "episodes", "block", "max_episodes", "budget", "kernel_episodes", "cap",
            "sweep_episodes", "jobs",
        ):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InvalidParameterError(name, "reproduce", "an integer ≥ 1", v)
        if self.max_episodes < self.episodes:
            raise InvalidParameterError(
                "max_episodes", "reproduce", f"at least episodes ({self.episodes})",
                self.max_episodes,
            )  # fmt: skip
        if not (isinstance(self.seconds, int | float) and self.seconds > 0):
            raise InvalidParameterError("seconds", "reproduce", "a number > 0", self.seconds)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InvalidParameterError("seed", "reproduce", "an integer ≥ 0", self.seed)
        if self.settings is not None and self.settings.single:
            raise InvalidParameterError(
                "settings", "reproduce", "fit options without single (the study fits both)", True
            )

    def models(self) -> list[tuple[str, Any]]:
        """(label, FitSettings) of the rows: the main rows, then the kernel extra rows."""
        from prioctl.laws.settings import FitSettings

        base = self.settings or FitSettings(seed=self.seed, folds=3 if self.quick else 5)
        out = [(base.model, base)]
        if self.kernel and base.model == "linear":
            kern = base.replace(
                model="kernel",
                max_support=base.max_support or self.kernel_max_support,
                lam_grid=base.lam_grid or self.kernel_lam_grid,
            )
            out.append(("kernel", kern))
        return out


def row_label(name: str) -> str:
    """``hit-move-orient`` → ``hit⪰move⪰orient``; ``single`` and ``oracle`` stay."""
    return name.replace("-", "⪰")


@dataclass
class Cell:
    """One row at one level: the hits of its episodes (the level's first ones, in order)."""

    level: str
    hits: list[int]
    task_error: float = float("nan")
    cap: int | None = None
    task_episodes: int = 0  # episodes whose task error went into task_error
    _summary: tuple[tuple[int, ...], HitsSummary] | None = field(
        default=None, repr=False, compare=False
    )

    def summary(self) -> HitsSummary:
        """:func:`prioctl.stats.summarize` of the hits (computed once per list of hits)."""
        from prioctl.stats import summarize

        key = tuple(self.hits)
        if self._summary is None or self._summary[0] != key:
            self._summary = (key, summarize(self.hits, self.cap))
        return self._summary[1]

    @property
    def mean(self) -> float:
        return float(np.mean(self.hits)) if self.hits else math.nan

    @property
    def std(self) -> float:
        return float(np.std(self.hits)) if self.hits else math.nan

    @property
    def ci95(self) -> tuple[float, float]:
        return self.summary().ci95

    def to_dict(self) -> dict[str, Any]:
        return {
            "level": self.level,
            "hits": list(self.hits),
            **self.summary().to_dict(),
            "task_error": None if not math.isfinite(self.task_error) else self.task_error,
        }


# -- the findings, decided by paired tests ---------------------------------------------------
def _detect_text(family: Sequence[Paired]) -> str:
    """The smallest difference the run could have detected, for an undecided finding."""
    if any(c.detectable is not None and math.isinf(c.detectable) for c in family):
        from prioctl.stats import fewest_episodes

        n = family[0].n
        return (
            f" With {n} episodes no difference can be separated by these tests (they need at "
            f"least {fewest_episodes(max(c.family for c in family))})."
        )
    dets = [c.detectable for c in family if c.detectable is not None]
    if not dets:
        return (
            " The rows' hits do not differ in any episode here: no difference could be detected."
            if all(c.differing == 0 for c in family)
            else ""
        )
    return f" The smallest difference these episodes could detect: about {max(dets):.1f} hits."


def _sep(c: Paired) -> bool:
    from prioctl.stats import ALPHA

    return c.p_holm < ALPHA


def findings(
    hits: dict[str, Sequence[int]], held_out: dict[str, float] | None = None
) -> list[dict[str, Any]]:
    """The paper's findings (Sect. IV, Table I), each decided by paired, Holm-corrected
    tests on ``hits`` (row → per-episode hits, the same episodes for every row) of the
    rows ``single`` and the six orders.

    ``holds`` is True, False, or None where the tests cannot decide (:data:`DECISION_RULE`).
    The best order is the one with the most mean hits; equal means are broken by the lower
    held-out error (``held_out``), never by the paper's order of rows.
    """
    from prioctl.stats import correct, paired

    orders = [r for r in PAPER_ROWS if r != "single"]
    h = {r: list(hits[r]) for r in PAPER_ROWS}
    mean = {r: float(np.mean(h[r])) for r in PAPER_ROWS}
    ho = {k: (v if math.isfinite(v) else math.inf) for k, v in (held_out or {}).items()}
    best = min(orders, key=lambda r: (-mean[r], ho.get(r, math.inf), r))
    paper_best = max(orders, key=lambda r: PAPER_SIM[r][0])
    out: list[dict[str, Any]] = []

    def fam(pairs: Sequence[tuple[str, str]]) -> list[Paired]:
        return correct([paired(h[a], h[b], (row_label(a), row_label(b))) for a, b in pairs])

    # 1. the best order: the best against every other order, Holm-corrected over all 15
    # pairs of orders (the best was picked from these episodes: the whole family guards it)
    from prioctl.stats import compare_all

    every = {(c.a, c.b): c for c in compare_all({row_label(r): h[r] for r in orders})}
    vs_best = {}
    for r in orders:
        if r == best:
            continue
        key = (row_label(best), row_label(r))
        c = every.get(key)
        if c is None:  # stored the other way round: b − a
            from dataclasses import replace

            c = every[(row_label(r), row_label(best))]
            c = replace(
                c, a=c.b, b=c.a, mean_a=c.mean_b, mean_b=c.mean_a, diff=-c.diff,
                ci95=(-c.ci95[1], -c.ci95[0]), differences=tuple(-v for v in c.differences),
            )  # fmt: skip
        vs_best[r] = c
    tied = [r for r, c in vs_best.items() if not _sep(c)]
    if not tied:
        holds: bool | None = best == paper_best
    elif best != paper_best and paper_best not in tied:
        holds = False  # the paper's best is separated below ours
    else:
        holds = None
    equal = [r for r in orders if r != best and mean[r] == mean[best]]
    text = (
        f"Our best order is {row_label(best)} ({mean[best]:.2f} hits"
        + (
            f"; as many as {', '.join(map(row_label, equal))}, the tie broken by the lower "
            "held-out error"
            if equal
            else ""
        )
        + f"); the paper's is {row_label(paper_best)}."
    )
    if tied:
        text += (
            f" The paired tests do not separate it from {', '.join(map(row_label, tied))}"
            + (" (the paper's best among them)." if paper_best in tied else ".")
            + _detect_text([vs_best[r] for r in tied])
        )
    else:
        text += " It is separated from every other order."
    out.append(
        {
            "id": "best_order",
            "claim": "best order",
            "paper": row_label(paper_best),
            "ours": row_label(best),
            "tied": [row_label(r) for r in tied],
            "holds": holds,
            "comparisons": [c.to_dict() for c in vs_best.values()],
            "text": text,
        }
    )
    # 2. hit on top of the best order: of the orders the tests cannot tell from the best
    tops = {r.split("-")[0] for r in [best, *tied]}
    top = best.split("-")[0]
    out.append(
        {
            "id": "hit_on_top",
            "claim": "hit is on top of the best order",
            "paper": True,
            "ours": top == "hit",
            "holds": (top == "hit") if len(tops) == 1 else (False if "hit" not in tops else None),
            "text": f"{'Hit is' if top == 'hit' else f'Hit is not; {top} is'} on top of our "
            "best order"
            + (
                f"; the orders the tests cannot tell from it have {', '.join(sorted(tops))} on top."
                if len(tops) > 1
                else (", and on top of every order the tests cannot tell from it." if tied else ".")
            ),
        }
    )
    # 3. swapping two neighbours of the best order lowers the hits
    prims = best.split("-")
    swaps = []
    for i in range(len(prims) - 1):
        nb = list(prims)
        nb[i], nb[i + 1] = nb[i + 1], nb[i]
        swaps.append("-".join(nb))
    sw = fam([(best, s) for s in swaps])
    lower = [c for c in sw if c.diff > 0 and _sep(c)]
    verdict: bool | None = (
        True
        if len(lower) == len(sw)
        else (False if any(c.diff < 0 and _sep(c) for c in sw) else None)
    )
    out.append(
        {
            "id": "swap_best",
            "claim": "swapping two neighbours of the best order always lowers the hits",
            "paper": True,
            "ours": len(lower) == len(sw),
            "holds": verdict,
            "separated": len(lower) == len(sw),
            "comparisons": [c.to_dict() for c in sw],
            "text": f"Swapping neighbours of {row_label(best)}: "
            + "; ".join(
                f"{row_label(s)} {-c.diff or 0.0:+.2f} hits (Holm p {c.p_holm:.2g})"
                for s, c in zip(swaps, sw, strict=True)
            )
            + f". {len(lower)} of {len(sw)} separated."
            + ("" if verdict is not None else _detect_text([c for c in sw if not _sep(c)])),
        }
    )
    # 4. every inversion of two neighbours that are in the preferred order lowers the hits
    rank = {p: i for i, p in enumerate(prims)}
    edges: list[tuple[str, str]] = []
    for r in orders:
        ps = r.split("-")
        for i in range(len(ps) - 1):
            if rank[ps[i]] > rank[ps[i + 1]]:
                continue  # the other end of this edge
            nb = list(ps)
            nb[i], nb[i + 1] = nb[i + 1], nb[i]
            edges.append((r, "-".join(nb)))
    inv = fam(edges)
    agree = sum(1 for c in inv if c.diff > 0 and _sep(c))
    wrong = sum(1 for c in inv if c.diff < 0 and _sep(c))
    verdict = True if agree == len(inv) else (False if wrong else None)
    out.append(
        {
            "id": "inversions",
            "claim": "inverting two neighbouring primitives that are in the preferred order "
            "always lowers the hits (every order)",
            "paper": True,
            "ours": agree == len(inv),
            "holds": verdict,
            "comparisons": [c.to_dict() for c in inv],
            "text": f"Of the {len(inv)} pairs of orders that differ by inverting two neighbours "
            f"that are in the order of {row_label(best)}, the inversion lowers the hits "
            f"significantly in {agree} and raises them significantly in {wrong}."
            + ("" if verdict is not None else _detect_text([c for c in inv if not _sep(c)])),
        }
    )
    # 5. prioritized laws beat the single model
    vs_single = fam([(r, "single") for r in orders])
    beat = [c for c in vs_single if c.diff > 0 and _sep(c)]
    worse = [c for c in vs_single if c.diff < 0 and _sep(c)]
    higher = sum(1 for r in orders if mean[r] > mean["single"])
    paper_higher = sum(1 for r in orders if PAPER_SIM[r][0] > PAPER_SIM["single"][0])
    verdict = (
        True
        if len(beat) >= PAPER_BEAT_SINGLE
        else (False if len(orders) - len(worse) < PAPER_BEAT_SINGLE else None)
    )
    out.append(
        {
            "id": "beat_single",
            "claim": "prioritized laws beat the single model",
            "paper": PAPER_BEAT_SINGLE,
            "paper_higher_mean": paper_higher,
            "ours": len(beat),
            "higher_mean": higher,
            "worse": len(worse),
            "holds": verdict,
            "comparisons": [c.to_dict() for c in vs_single],
            "text": f"{len(beat)} of the six orders beat the single model ({mean['single']:.2f} "
            f"hits) by the paired tests, {len(worse)} {'is' if len(worse) == 1 else 'are'} "
            f"beaten by it, {higher} {'has' if higher == 1 else 'have'} a higher "
            f'mean. The paper: "all but two" ({PAPER_BEAT_SINGLE}) work significantly better; '
            f"{paper_higher} of its six have a higher mean."
            + ("" if verdict is not None else _detect_text([c for c in vs_single if not _sep(c)])),
        }
    )
    return out


def ladder_verdicts(
    per_level: dict[str, list[dict[str, Any]]], ladder: Sequence[str], saturated: Sequence[str]
) -> dict[str, str]:
    """Finding id → one sentence on where on the ladder it holds: "holds from harsh on; at
    rough and easier no difference is detected", "holds at every rung that is not saturated",
    "holds nowhere"..."""
    ids = [f["id"] for f in next(iter(per_level.values()))] if per_level else []
    word = {True: "holds", False: "does not hold", None: "undecided"}
    out = {}
    for fid in ids:
        v = {
            lv: next(f["holds"] for f in per_level[lv] if f["id"] == fid)
            for lv in ladder
            if lv in per_level
        }
        live = [lv for lv in ladder if lv in v and lv not in saturated]
        sat = [lv for lv in ladder if lv in saturated]
        tail = f" ({', '.join(sat)} saturated)" if sat else ""
        if not live:
            out[fid] = "every rung is saturated: nothing decides" + tail
            continue
        vals = [v[lv] for lv in live]
        if all(x is True for x in vals):
            out[fid] = "holds at every rung that is not saturated" + tail
        elif True in vals:
            first = next(i for i, x in enumerate(vals) if x is True)
            if all(x is True for x in vals[first:]) and first > 0:
                below = ", ".join(f"{lv} {word[v[lv]]}" for lv in live[:first])
                out[fid] = f"holds from {live[first]} on; below it: {below}" + tail
            else:
                out[fid] = "; ".join(f"{lv}: {word[v[lv]]}" for lv in live) + tail
        elif all(x is None for x in vals):
            out[fid] = "undecided at every rung that is not saturated" + tail
        else:
            out[fid] = "; ".join(f"{lv}: {word[v[lv]]}" for lv in live) + tail
    return out


# -- the run -------------------------------------------------------------------------------
@dataclass
class Row:
    name: str  # "single", "hit-move-orient", "oracle"
    model: str  # "linear", "kernel", "oracle"
    hyper: dict[str, Any] = field(default_factory=dict)
    held_out: float = float("nan")
    cells: dict[str, Cell] = field(default_factory=dict)
    sweep: dict[float, Cell] = field(default_factory=dict)

    @property
    def key(self) -> str:
        return self.name if self.model != "kernel" else f"{self.name} (kernel)"


def _hyper(law: PrioritizedLaw) -> dict[str, Any]:
    m = law.meta
    return {
        "model": m["model"],
        "kernel": m.get("kernel", ""),
        "lam": float(m["lam"]),
        "alpha": float(m["alpha"]),
        "alpha_mode": m["alpha_mode"],
        "scaling": m["scaling"],
        "rule": m["rule"],
        "lam_rule": m["lam_rule"],
        "metric": m["metric"],
        "regularizer": m["regularizer"],
    }


@dataclass
class Allocation:
    """Where the episodes went: per level, how many the main rows and the oracle played,
    and whether the level was saturated after its first block."""

    played: dict[str, int]
    saturated: list[str]
    order: list[tuple[str, int, int]]  # (level, first episode, episodes) in the order played


def allocate(
    levels: Sequence[str],
    cfg: StudyConfig,
    play_block: Callable[[str, int, int], bool],
) -> Allocation:
    """Spend the episodes of a study in blocks where they decide.

    ``play_block(level, first, n)`` plays episodes first … first + n − 1 of ``level`` for
    every row and returns whether every linear row and the oracle kept the cap in every
    episode of it.  The first block of every level is played; a level whose first block saturated
    gets no more.  Every other level then gets blocks, round robin, until each has
    ``cfg.episodes``; then, while the budget (``cfg.budget`` episodes per row over every
    level) lasts, more blocks round robin, up to ``cfg.max_episodes`` per level.
    """
    played = dict.fromkeys(levels, 0)
    order: list[tuple[str, int, int]] = []
    saturated: list[str] = []

    def one(lv: str, n: int) -> bool:
        full = play_block(lv, played[lv], n)
        order.append((lv, played[lv], n))
        played[lv] += n
        return full

    for lv in levels:
        if one(lv, min(cfg.block, cfg.max_episodes)):
            saturated.append(lv)
    open_levels = [lv for lv in levels if lv not in saturated]
    spent = sum(played.values())
    for target in (cfg.episodes, cfg.max_episodes):
        progress = True
        while progress:
            progress = False
            for lv in open_levels:
                if played[lv] >= target:
                    continue
                if target > cfg.episodes and spent >= cfg.budget:
                    break
                n = min(cfg.block, target - played[lv])
                if target > cfg.episodes:  # beyond the floor: never past the budget
                    n = min(n, cfg.budget - spent)
                one(lv, n)
                spent += n
                progress = True
    return Allocation(played, saturated, order)


def reproduce(
    out: str | os.PathLike[str],
    config: StudyConfig | None = None,
    *,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    force: bool = False,
    executor: Executor | None = None,
) -> dict[str, Any]:
    """Run the whole study into the folder ``out`` and return the report (table.json).

    Writes ``demos.h5``, ``table.md``/``.json``/``.csv``, ``table.png``, ``levels.png``/
    ``.csv``, ``survival.png``, ``ranks.png``, ``sweep.png``/``.csv`` and the fitted laws
    (``laws/``).  Everything is built in a hidden temporary folder beside ``out`` and moved
    in at the end, so a failed or interrupted run leaves ``out`` as it was.  A previous
    study there is replaced only with ``force=True``.  ``executor`` plays every episode
    (e.g. a :class:`~prioctl.distributed.DaskExecutor`; ``config.jobs`` is then ignored).
    """
    from prioctl.io.atomic import check_free_space, check_output_dir, staged_folder
    from prioctl.preset import load_preset

    cfg = config or StudyConfig()
    final = Path(out)
    check_output_dir(final)
    held = [n for n in OUTPUT_NAMES if (final / n).exists()]
    if held and not force:
        raise StudyError(
            f"{final} holds a previous study ({', '.join(held)}); use --force to replace it, "
            "or -o another folder"
        )
    from prioctl.plots import require_matplotlib

    require_matplotlib()  # before the work, not after it
    say = log or (lambda s: print(s, file=sys.stderr))
    t0 = time.perf_counter()

    def stamp(msg: str) -> None:
        say(f"[{time.perf_counter() - t0:6.0f} s] {msg}")

    ev = load_preset("bouncing").evaluation
    ladder = list(ev.ladder)
    if REAL not in ev.levels:
        raise InvalidParameterError(
            "preset", "reproduce", f"a level named {REAL!r}", list(ev.levels)
        )
    levels = [*ladder, REAL]
    needed = estimated_bytes(cfg)
    check_free_space(final, needed)  # before hours of work, not after them
    with staged_folder(final, size=needed) as root:
        report = _run(cfg, root, levels, ladder, progress, stamp, t0, executor)
    stamp(f"wrote {final}/: table.md, table.json, table.csv, *.png, levels.csv, sweep.csv")
    return report


_LAW_BYTES = 60_000
"""A linear law file of the default preset, about [B] (45–57 kB)."""
_SUPPORT_BYTES = 200
"""A kernel level's bytes per support sample, about [B] (its features and dual
coefficients, and their share of the scaler)."""
_REPORT_BYTES = 1_000_000
"""The tables and figures of a study, about [B] (450 kB for ``--quick``)."""


def estimated_bytes(cfg: StudyConfig) -> int:
    """About how large a study's folder is [B]: the recording
    (:func:`prioctl.io.demos.estimated_bytes`), each row's law (n! orders and the single
    model, per model; a kernel law's levels hold their support samples) and the report.
    5.2 MB for ``--quick``, whose folder is 4.5 MB."""
    from prioctl.io.demos import estimated_bytes as demos_bytes
    from prioctl.preset import load_preset

    pre = load_preset("bouncing")
    names = pre.primitive_names
    total = demos_bytes(pre, names, cfg.seconds, pre.control_rate) + _REPORT_BYTES
    orders = math.factorial(len(names))
    for _, settings in cfg.models():
        support = settings.max_support if settings.model == "kernel" else 0
        support = support or 0
        total += orders * (_LAW_BYTES + len(names) * support * _SUPPORT_BYTES)
        total += _LAW_BYTES + support * _SUPPORT_BYTES  # the single model: one level
    return total


def _run(
    cfg: StudyConfig,
    root: Path,
    levels: list[str],
    ladder: list[str],
    progress: bool | None,
    stamp: Callable[[str], None],
    t0: float,
    executor: Executor | None = None,
) -> dict[str, Any]:
    from prioctl.evaluation import ProcessExecutor, SerialExecutor, evaluate
    from prioctl.io.demos import load_demos
    from prioctl.ordering import _Fitter
    from prioctl.recorder import record

    phases: dict[str, float] = {}
    mark = [time.perf_counter()]

    def phase(name: str) -> None:
        now = time.perf_counter()
        phases[name] = phases.get(name, 0.0) + now - mark[0]
        mark[0] = now

    if cfg.quick:
        stamp("SMOKE RUN (--quick): short recording, few episodes; not a result")
    demos_path = record(
        root / "demos.h5", seconds=cfg.seconds, seed=cfg.seed, overwrite=True, progress=progress
    )
    stamp(f"recorded demos.h5 ({cfg.seconds:g} s per primitive)")
    phase("record")

    ex: Any = executor or (SerialExecutor() if cfg.jobs == 1 else ProcessExecutor(cfg.jobs))
    own_pool = executor is None and isinstance(ex, ProcessExecutor)  # one pool for the study
    rows: list[Row] = []
    oracle = Row("oracle", "oracle", {"controller": "the analytic teacher"})
    laws: dict[str, Any] = {}

    def play(law: Any, level: str, episodes: int, first: int = 0) -> Cell:
        res = evaluate(
            law,
            oracle=law is None,
            episodes=episodes,
            seed=cfg.seed,
            cap=cfg.cap,
            level=level,
            executor=ex,
            progress=False,
            first_episode=first,
        )
        return Cell(level, list(res.hits), res.task_error().get("mean", float("nan")), cfg.cap)

    if own_pool:
        ex.__enter__()
    try:
        # 1. fit every row (orders share levels)
        models = cfg.models()
        primary = models[0][0]
        demos = load_demos(demos_path)
        fitters: dict[str, _Fitter] = {}
        try:
            for model, settings in models:
                fitter = _Fitter(demos, settings, PRIMITIVES)
                fitters[model] = fitter
                for name in PAPER_ROWS:
                    single = name == "single"
                    order = PRIMITIVES if single else tuple(name.split("-"))
                    law = fitter(order, single=single)
                    row = Row(name, model, _hyper(law), _held_mean(law))
                    (root / "laws").mkdir(exist_ok=True)
                    law.save(root / "laws" / f"{name}__{model}.h5")
                    laws[row.key] = law
                    rows.append(row)
                    stamp(f"fitted {row.key}: λ {row.hyper['lam']:g}, held-out {row.held_out:.3f}")
                stamp(
                    f"{model}: {fitter.cache.fits['final']} level fits, "
                    f"{fitter.cache.fits['cv']} held-out level fits"
                )
            phase("fit")
            # 2. every row at every level, in blocks where they decide
            main_rows = [oracle, *(r for r in rows if r.model == primary)]
            extra_rows = [r for r in rows if r.model != primary]

            def play_block(lv: str, first: int, n: int) -> bool:
                full = True
                players = [*main_rows, *(r for r in extra_rows if first < cfg.kernel_episodes)]
                for r in players:
                    k = n if r in main_rows else min(n, cfg.kernel_episodes - first)
                    c = play(None if r is oracle else laws[r.key], lv, k, first)
                    cell = r.cells.setdefault(lv, Cell(lv, [], math.nan, cfg.cap))
                    cell.hits += c.hits
                    if math.isfinite(c.task_error):  # episode-weighted mean of the blocks
                        w, k = cell.task_episodes, len(c.hits)
                        prev = cell.task_error if w else 0.0
                        cell.task_error = (prev * w + c.task_error * k) / (w + k)
                        cell.task_episodes = w + k
                    if r in main_rows:  # the extra (kernel) rows do not keep a level open
                        full = full and all(h >= cfg.cap for h in c.hits)
                stamp(
                    f"{lv} episodes {first}–{first + n - 1}: "
                    + ", ".join(f"{row_label(r.key)} {r.cells[lv].mean:.1f}" for r in main_rows)
                )
                return full

            alloc = allocate(levels, cfg, play_block)
            stamp(
                "episodes per level: "
                + ", ".join(
                    f"{lv} {alloc.played[lv]}" + (" (saturated)" if lv in alloc.saturated else "")
                    for lv in levels
                )
            )
            phase("episodes")
            # 3. the λ sweep at the level the rows differ most (every row; the fits reuse
            # the folds the selection already fitted where λ is on its grid)
            lin = {r.name: r.cells for r in rows if r.model == primary}
            sweep_level = _most_separating(
                lin, [lv for lv in levels if lv not in alloc.saturated] or levels
            )
            sweep_grid = {
                label: (
                    cfg.sweep_lams
                    if label == "linear"
                    else (st.lam_candidates if st.lam == "auto" else cfg.kernel_lam_grid)
                )
                for label, st in models
            }
            for row in rows:
                fitter = fitters[row.model]
                single = row.name == "single"
                order = PRIMITIVES if single else tuple(row.name.split("-"))
                for lam in sweep_grid[row.model]:
                    law = fitter(order, single=single, lam=lam)
                    row.sweep[float(lam)] = play(law, sweep_level, cfg.sweep_episodes)
                stamp(
                    f"sweep {row.key} at {sweep_level}: "
                    + ", ".join(f"λ {k:g} {c.mean:.1f}" for k, c in row.sweep.items())
                )
            phase("sweep")
            level_fits = {m: dict(f.cache.fits) for m, f in fitters.items()}
        finally:
            demos.close()
    finally:
        if own_pool:
            ex.__exit__(None, None, None)
    report = _report(cfg, rows, oracle, levels, ladder, alloc, sweep_level, level_fits, primary)
    _write(root, report, rows, oracle, levels, sweep_level)
    phase("report")
    report["phases"] = {k: round(v, 2) for k, v in phases.items()}
    report["wall_time"] = time.perf_counter() - t0
    from prioctl.io.atomic import atomic_path

    with atomic_path(root / "table.json") as tmp:  # with the report phase's time
        tmp.write_text(
            json.dumps(_finite(report), indent=1, ensure_ascii=False, allow_nan=False) + "\n",
            encoding="utf-8",
        )
    with atomic_path(root / "table.md") as tmp:
        tmp.write_text(table_markdown(report), encoding="utf-8")
    stamp("phases: " + ", ".join(f"{k} {v:.0f} s" for k, v in phases.items()))
    return report


def _most_separating(lin: dict[str, dict[str, Cell]], levels: Sequence[str]) -> str:
    """The level whose Friedman test over the main rows has the smallest p (the first of
    equals)."""
    from prioctl.stats import friedman

    best, best_p = levels[0], math.inf
    for lv in levels:
        p = friedman({r: c[lv].hits for r, c in lin.items()}).p_value
        if p < best_p:
            best, best_p = lv, p
    return best


def _held_mean(law: PrioritizedLaw) -> float:
    d = law.meta.get("diagnostics")
    return float(d.mean) if d is not None else float("nan")


def critical_difference(k: int, n: int, alpha: float = 0.05) -> float:
    """Nemenyi's critical difference of mean ranks for k controllers over n blocks
    (Demšar 2006): q_α √(k(k+1)/(6n)), q_α the studentized range quantile ÷ √2
    (:data:`scipy.stats.studentized_range`)."""
    from scipy import stats

    if k < 2 or n < 1:
        return math.nan
    q = float(stats.studentized_range.ppf(1 - alpha, k, np.inf)) / math.sqrt(2)
    return q * math.sqrt(k * (k + 1) / (6.0 * n))


def _report(
    cfg: StudyConfig,
    rows: list[Row],
    oracle: Row,
    levels: list[str],
    ladder: list[str],
    alloc: Allocation,
    sweep_level: str,
    level_fits: dict[str, dict[str, int]],
    primary: str,
) -> dict[str, Any]:
    import prioctl
    from prioctl.laws.settings import RULE_TEXT
    from prioctl.stats import friedman

    lin = {r.name: r.cells for r in rows if r.model == primary}
    held = {r.name: r.held_out for r in rows if r.model == primary}
    rule = rows[0].hyper["rule"]
    main = {"oracle": oracle.cells, **lin}
    per_level: dict[str, Any] = {}
    for lv in levels:
        fr = friedman({row_label(r): c[lv].hits for r, c in main.items()})
        per_level[lv] = {
            "episodes": alloc.played[lv],
            "saturated": lv in alloc.saturated,
            "friedman": fr.to_dict(),
            "findings": findings({r: c[lv].hits for r, c in lin.items()}, held),
        }
    pooled_levels = [lv for lv in ladder if lv in levels]
    pooled_hits = {r: [h for lv in pooled_levels for h in c[lv].hits] for r, c in main.items()}
    fr_all = friedman({row_label(r): v for r, v in pooled_hits.items()})
    n_blocks = len(next(iter(pooled_hits.values())))
    from prioctl.stats import summarize

    pooled = {
        "rows": {r: summarize(v, cfg.cap).to_dict() for r, v in pooled_hits.items()},
        "levels": pooled_levels,
        "blocks": n_blocks,
        "friedman": fr_all.to_dict(),
        "critical_difference": critical_difference(len(pooled_hits), n_blocks),
        "findings": findings({r: v for r, v in pooled_hits.items() if r != "oracle"}, held),
    }
    verdicts = ladder_verdicts(
        {lv: per_level[lv]["findings"] for lv in pooled_levels}, pooled_levels, alloc.saturated
    )
    out_rows = []
    for r in [*rows, oracle]:
        out_rows.append(
            {
                "row": r.name,
                "label": row_label(r.name),
                "model": r.model,
                "hyperparameters": r.hyper,
                "held_out_task_error": None if not math.isfinite(r.held_out) else r.held_out,
                "levels": {lv: r.cells[lv].to_dict() for lv in levels if lv in r.cells},
                "sweep": {f"{k:g}": c.to_dict() for k, c in r.sweep.items()},
                "paper_simulation": list(PAPER_SIM[r.name]) if r.name in PAPER_SIM else None,
                "paper_real_robot": list(PAPER_REAL[r.name]) if r.name in PAPER_REAL else None,
            }
        )
    return {
        "prioctl": prioctl.__version__,
        "environment": environment(),
        "smoke_run": cfg.quick,
        "config": {
            **{k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()},
            "settings": dict(cfg.models()[0][1].to_dict()),
        },
        "primary_model": primary,
        "levels": levels,
        "ladder": ladder,
        "real_level": REAL,
        "saturated": list(alloc.saturated),
        "episodes_per_level": dict(alloc.played),
        "blocks_played": [list(b) for b in alloc.order],
        "decision_rule": DECISION_RULE,
        "selection_rule": f"{rule}: {RULE_TEXT[rule]} (k-fold over recorded variants, the "
        "same rule for every row)",
        "separating_level": sweep_level,
        "sweep_level": sweep_level,
        "rows": out_rows,
        "per_level": per_level,
        "pooled": pooled,
        "ladder_verdicts": verdicts,
        "level_fits": level_fits,
    }


def _cell_text(c: dict[str, Any] | None, episodes: int | None = None) -> str:
    """``mean [lo, hi] · miss rate``, with ``(n ep.)`` where the row played fewer episodes
    than the level's ``episodes``."""
    if c is None:
        return ""
    lo, hi = c["ci95"]
    rate = c.get("miss_rate")
    fewer = episodes is not None and c.get("episodes", episodes) != episodes
    return (
        f"{c['mean']:.2f} [{lo:.1f}, {hi:.1f}]"
        + (f" · {rate:.3f}" if rate is not None else "")
        + (f" ({c['episodes']} ep.)" if fewer else "")
    )


_WORD = {True: "holds", False: "does not hold", None: "undecided"}


def table_markdown(rep: dict[str, Any]) -> str:
    """``table.md``: the rule, the rows × levels matrix beside the paper's columns, the
    mean ranks, and the findings per level and pooled."""
    cfg = rep["config"]
    primary = rep["primary_model"]
    levels = rep["levels"]
    lines = ["<!-- written by prioctl reproduce -->", "# Table I, reproduced", ""]
    if rep["smoke_run"]:
        lines += ["**SMOKE RUN (`--quick`): short recording, few episodes. Not a result.**", ""]
    lines += [
        "## How this table decides",
        "",
        rep["decision_rule"],
        "",
        f"Episodes: blocks of {cfg['block']} (seed {cfg['seed']}, cap {cfg['cap']}); every "
        f"level's first block for every row, then at least {cfg['episodes']} episodes at each "
        f"level that is not saturated and, within a budget of {cfg['budget']} per row, up to "
        f"{cfg['max_episodes']}; the kernel rows (extra) at most {cfg['kernel_episodes']} per "
        "level. Episodes per level: "
        + ", ".join(
            f"{lv} {rep['episodes_per_level'][lv]}"
            + (" (saturated)" if lv in rep["saturated"] else "")
            for lv in levels
        )
        + ".",
        "",
        "## Hits per episode",
        "",
        "Cells: mean hits [95 % bootstrap interval] · per-hit miss rate (misses ÷ hits "
        "attempted; the cap censors hits, not this rate). The paper's columns are Kober & "
        "Peters 2012, Table I (no cap; their simulator and robot; mean ± std): our numbers "
        "are in another range and are compared by rank, not value. "
        f"{rep.get('real_level', REAL)} is our real-robot column.",
        "",
        "| row | " + " | ".join(levels) + " | paper (simulation) | paper (real robot) | λ |",
        "| --- | " + " | ".join("---" for _ in levels) + " | --- | --- | --- |",
    ]
    for r in rep["rows"]:
        ps, pr = r["paper_simulation"], r["paper_real_robot"]
        label = r["label"] + (f" ({r['model']})" if r["model"] not in (primary, "oracle") else "")
        lam = r["hyperparameters"].get("lam")
        own = r["model"] == primary
        lines.append(
            f"| {label} | "
            + " | ".join(
                _cell_text(r["levels"].get(lv), rep["episodes_per_level"].get(lv)) for lv in levels
            )
            + f" | {'' if ps is None or not own else f'{ps[0]:.2f} ± {ps[1]:.2f}'}"
            + f" | {'' if pr is None or not own else f'{pr[0]:.2f} ± {pr[1]:.2f}'}"
            + f" | {'' if lam is None else f'{lam:g}'} |"
        )
    lin = next(r for r in rep["rows"] if r["model"] == primary)["hyperparameters"]
    lines += [
        "",
        f"Hyperparameters: {primary} rows: scaling {lin['scaling']}, α {lin['alpha']:g} "
        f"({lin['alpha_mode']}), metric {lin['metric']}, regularizer {lin['regularizer']}; "
        f"λ of every row chosen by one rule: {rep['selection_rule']}.",
    ]
    kern = [r for r in rep["rows"] if r["model"] == "kernel" and primary != "kernel"]
    if kern:
        h = kern[0]["hyperparameters"]
        lines.append(
            f"Kernel rows: {h['kernel']} kernel, λ from {cfg['kernel_lam_grid']} by the same "
            f"rule, at most {cfg['kernel_max_support']} support samples per level."
        )
    pooled = rep["pooled"]
    fr = pooled["friedman"]
    ranks = sorted(fr["mean_ranks"].items(), key=lambda kv: kv[1])
    lines += [
        "",
        "## Mean ranks",
        "",
        f"Friedman test over the {pooled['blocks']} (level, episode) pairs of the ladder "
        f"({', '.join(pooled['levels'])}), the oracle and the {primary} rows: p "
        f"{fr['p_value']:.3g}. Mean ranks (1 = most hits): "
        + ", ".join(f"{k} {v:.2f}" for k, v in ranks)
        + f". Rows whose mean ranks differ by less than {pooled['critical_difference']:.2f} "
        "(Nemenyi's critical difference at 5 %) are not told apart by the ranks (ranks.png). "
        "Per level: "
        + ", ".join(f"{lv} p {rep['per_level'][lv]['friedman']['p_value']:.2g}" for lv in levels)
        + ".",
        "",
        f"## The paper's findings in our run ({primary} rows)",
        "",
        "Along the ladder:",
        "",
    ]
    for f in pooled["findings"]:
        lines.append(f"- **{f['claim']}**: {rep['ladder_verdicts'].get(f['id'], '')}.")
    lines += ["", "### Pooled over the ladder", ""]
    for f in pooled["findings"]:
        lines.append(f"- **{f['claim']}**: {_WORD[f['holds']]}. {f['text']}")
    for lv in levels:
        pl = rep["per_level"][lv]
        lines += ["", f"### At {lv} ({pl['episodes']} episodes)", ""]
        if pl["saturated"]:
            lines.append(
                "Saturated: every linear row and the oracle kept the cap in every episode of "
                "the first block; nothing here tells those rows apart."
            )
            continue
        for f in pl["findings"]:
            lines.append(f"- **{f['claim']}**: {_WORD[f['holds']]}. {f['text']}")
    wall = rep.get("wall_time")
    lines += [""]
    if wall is not None:
        ph = rep.get("phases") or {}
        lines.append(
            f"Wall time {wall:.0f} s"
            + (f" ({', '.join(f'{k} {v:.0f} s' for k, v in ph.items())})" if ph else "")
            + f"; prioctl {rep['prioctl']}."
        )
    env = rep.get("environment")
    if env:
        lines += ["", "Made with " + environment_line(env) + "."]
    lines.append("")
    return "\n".join(lines)


def _finite(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float replaced by None (strict JSON)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _json_text(rep: dict[str, Any]) -> str:
    """``table.json``: strict JSON (NaN and ∞ as null)."""
    return json.dumps(_finite(rep), indent=1, ensure_ascii=False, allow_nan=False) + "\n"


def _csv_text(header: list[str], rows: list[list[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _write(
    root: Path,
    rep: dict[str, Any],
    rows: list[Row],
    oracle: Row,
    levels: list[str],
    sweep_level: str,
) -> None:
    from prioctl.io.atomic import atomic_path

    def put(name: str, text: str) -> None:
        with atomic_path(root / name) as tmp:
            tmp.write_text(text, encoding="utf-8")

    put(
        "table.json", json.dumps(_finite(rep), indent=1, ensure_ascii=False, allow_nan=False) + "\n"
    )
    put("table.md", table_markdown(rep))
    table_rows = []
    for r in rep["rows"]:
        for lv in levels:
            c = r["levels"].get(lv)
            if c is None:
                continue
            ps, pr = r["paper_simulation"], r["paper_real_robot"]
            table_rows.append(
                [
                    r["row"], r["model"], lv, c["episodes"], c["mean"], c["std"], *c["ci95"],
                    c["miss_rate"], *c["miss_rate_ci95"], c["at_cap"],
                    None if ps is None else ps[0], None if ps is None else ps[1],
                    None if pr is None else pr[0], None if pr is None else pr[1],
                    r["hyperparameters"].get("lam"), r["held_out_task_error"],
                ]
            )  # fmt: skip
    put(
        "table.csv",
        _csv_text(
            [
                "row", "model", "level", "episodes", "mean", "std", "ci_low", "ci_high",
                "miss_rate", "miss_rate_low", "miss_rate_high", "at_cap",
                "paper_sim_mean", "paper_sim_std", "paper_real_mean", "paper_real_std",
                "lam", "held_out_task_error",
            ],
            table_rows,
        ),
    )  # fmt: skip
    sweep = [
        [r.name, r.model, sweep_level, lam, c.mean, c.std, *c.ci95, len(c.hits)]
        for r in rows
        for lam, c in r.sweep.items()
    ]
    put(
        "sweep.csv",
        _csv_text(
            ["row", "model", "level", "lam", "mean", "std", "ci_low", "ci_high", "episodes"],
            sweep,
        ),
    )
    lv_rows = [
        [r.name, r.model, lv, r.cells[lv].mean, r.cells[lv].std, *r.cells[lv].ci95,
         len(r.cells[lv].hits), lv in rep["saturated"]]
        for r in [oracle, *rows]
        for lv in levels
        if lv in r.cells
    ]  # fmt: skip
    put(
        "levels.csv",
        _csv_text(
            ["row", "model", "level", "mean", "std", "ci_low", "ci_high", "episodes",
             "saturated"],
            lv_rows,
        ),
    )  # fmt: skip
    from prioctl.plots import plot_levels, plot_ranks, plot_survival, plot_sweep, plot_table

    with atomic_path(root / "table.png") as tmp:
        plot_table(rep, tmp)
    with atomic_path(root / "sweep.png") as tmp:
        plot_sweep(rows, sweep_level, tmp)
    with atomic_path(root / "levels.png") as tmp:
        plot_levels([oracle, *rows], levels, tmp)
    with atomic_path(root / "survival.png") as tmp:
        plot_survival(rep, tmp)
    with atomic_path(root / "ranks.png") as tmp:
        plot_ranks(rep, tmp)
