"""The Table I study of the paper, on the embedded defaults: ``prioctl reproduce``.

Records the three primitives of the bouncing preset, fits the six priority orders and the
single model (linear, the paper's rows; the ``linear+rbf`` kernel law as extra rows), and
evaluates every row and the analytic teacher (the oracle) on the same seeded episodes:

- at the **comparison level**, chosen by a rule that does not look at the learned laws: the
  hardest level of the preset's ladder at which the oracle keeps at least 90 % of the cap
  over the study's episodes (:func:`comparison_level`); beside the paper's simulation
  column;
- at the **model-mismatch level** (``mismatch``), beside the paper's real-robot column;
- over a λ grid at the comparison level (fewer episodes per point), and over every level.

Every row's λ is chosen by one rule, the fit's (``FitSettings.rule``, held-out k-fold over
the recorded variants); the orders share fitted levels (Algorithm 1 is bottom-up, see
:mod:`prioctl.ordering`).  The paper's findings are then checked against our numbers
(:func:`findings`); nothing is tuned to match the paper.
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
ORACLE_SHARE = 0.9
"""The comparison level: the hardest rung where the oracle keeps this share of the cap."""
MISMATCH = "mismatch"
OUTPUT_NAMES: tuple[str, ...] = (
    "table.md", "table.json", "table.csv", "table.png", "sweep.png", "sweep.csv",
    "levels.png", "levels.csv", "demos.h5", "laws",
)  # fmt: skip
"""What a study writes into its folder."""


class StudyError(PrioctlError):
    """A study that cannot run as asked."""


@dataclass(frozen=True)
class StudyConfig:
    """What ``reproduce`` runs; :meth:`quick` is the smoke run.

    Attributes:
        seconds: recording per primitive [s] (the paper's 30 s).
        episodes: episodes per row at the comparison and mismatch levels (and the oracle's
            per level, which the comparison rule reads).
        cap: hits per episode at most.
        sweep_lams: λ points of the sweep (linear rows).
        sweep_episodes, level_episodes: episodes per point of the sweep and of the levels
            plot.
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
    episodes: int = 20
    cap: int = 30
    sweep_lams: tuple[float, ...] = (1e-2, 1.0, 1e2, 1e4)
    sweep_episodes: int = 3
    level_episodes: int = 3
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
            cap=5,
            sweep_lams=(1e-2, 1e2),
            sweep_episodes=1,
            level_episodes=1,
            kernel_lam_grid=(1.0,),
            kernel_max_support=300,
            quick=True,
        )
        return replace(base, **changes)

    def __post_init__(self) -> None:
        for name in ("episodes", "cap", "sweep_episodes", "level_episodes", "jobs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InvalidParameterError(name, "reproduce", "an integer ≥ 1", v)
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


def comparison_level(oracle_means: dict[str, float], ladder: Sequence[str], cap: int) -> str:
    """The hardest level of ``ladder`` (easiest first) at which the oracle's mean hits
    are at least :data:`ORACLE_SHARE` of the cap; the easiest when none is."""
    keep = [lv for lv in ladder if oracle_means[lv] >= ORACLE_SHARE * cap]
    return keep[-1] if keep else ladder[0]


def row_label(name: str) -> str:
    """``hit-move-orient`` → ``hit⪰move⪰orient``; ``single`` and ``oracle`` stay."""
    return name.replace("-", "⪰")


@dataclass
class Cell:
    """One row at one level."""

    level: str
    hits: list[int]

    @property
    def mean(self) -> float:
        return float(np.mean(self.hits))

    @property
    def std(self) -> float:
        return float(np.std(self.hits))

    @property
    def ci95(self) -> tuple[float, float]:
        from prioctl.evaluation import bootstrap_interval

        return bootstrap_interval(self.hits)

    task_error: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        lo, hi = self.ci95
        return {
            "level": self.level,
            "hits": list(self.hits),
            "mean": self.mean,
            "std": self.std,
            "ci95": [lo, hi],
            "episodes": len(self.hits),
            "task_error": None if not math.isfinite(self.task_error) else self.task_error,
        }


def _overlap(a: Cell, b: Cell) -> bool:
    (a0, a1), (b0, b1) = a.ci95, b.ci95
    return not (a1 < b0 or b1 < a0)


def findings(
    rows: dict[str, dict[str, Cell]], level: str, held_out: dict[str, float] | None = None
) -> list[dict[str, Any]]:
    """The paper's findings (Sect. IV, Table I), each decided from our numbers at
    ``level`` for the rows ``single`` and the six orders of ``rows``.

    ``holds`` is True or False, or None where our intervals cannot decide (the best order
    tied with another whose answer differs).  Equal means are broken by the lower held-out
    error (``held_out``), never by the paper's order of rows.
    """
    orders = [r for r in PAPER_ROWS if r != "single"]
    cell = {r: rows[r][level] for r in PAPER_ROWS}
    ho = {k: (v if math.isfinite(v) else math.inf) for k, v in (held_out or {}).items()}
    best = min(orders, key=lambda r: (-cell[r].mean, ho.get(r, math.inf), r))
    ties = [r for r in orders if r != best and _overlap(cell[r], cell[best])]
    tied_set = [best, *ties]
    out: list[dict[str, Any]] = []
    paper_best = max(orders, key=lambda r: PAPER_SIM[r][0])
    same = best == paper_best
    decided = not ties
    tie_text = (
        f" Its 95 % interval overlaps those of {', '.join(map(row_label, ties))}, so our "
        f"numbers do not single out a best order"
        + (
            f" (the paper's best, {row_label(paper_best)}, is among the tied)."
            if paper_best in ties
            else "."
        )
        if ties
        else " Its 95 % interval overlaps no other order's."
    )
    out.append(
        {
            "id": "best_order",
            "claim": "best order",
            "paper": row_label(paper_best),
            "ours": row_label(best),
            "tied": [row_label(r) for r in ties],
            "holds": same if decided or (not same and paper_best not in ties) else None,
            "text": f"Our best order is {row_label(best)} ({cell[best].mean:.1f} hits); the "
            f"paper's is {row_label(paper_best)}." + tie_text,
        }
    )
    tops = {r.split("-")[0] for r in tied_set}
    top = best.split("-")[0]
    out.append(
        {
            "id": "hit_on_top",
            "claim": "hit is on top of the best order",
            "paper": True,
            "ours": top == "hit",
            "holds": (top == "hit") if len(tops) == 1 else None,
            "text": f"{'Hit is' if top == 'hit' else f'Hit is not; {top} is'} on top of our "
            "best order"
            + (
                f"; the orders tied with it have {', '.join(sorted(tops))} on top."
                if len(tops) > 1
                else "."
            ),
        }
    )
    prims = best.split("-")
    swaps = []
    for i in range(len(prims) - 1):
        nb = list(prims)
        nb[i], nb[i + 1] = nb[i + 1], nb[i]
        swaps.append("-".join(nb))
    lower = [s for s in swaps if cell[s].mean < cell[best].mean]
    sep = [s for s in lower if not _overlap(cell[s], cell[best])]
    parts = ", ".join(f"{row_label(s)} {cell[s].mean:.1f}" for s in swaps)
    # by construction no neighbour has a higher mean than the best: the claim is decided
    # by the intervals (True: every swap lower and separated; False: a swap at least as
    # good; None: lower but not separated)
    verdict = True if len(sep) == len(swaps) else (False if len(lower) < len(swaps) else None)
    out.append(
        {
            "id": "swap_best",
            "claim": "swapping two neighbours of the best order always lowers the hits",
            "paper": True,
            "ours": len(lower) == len(swaps),
            "holds": verdict,
            "separated": len(sep) == len(swaps),
            "text": f"Swapping neighbours of {row_label(best)} gives {parts} (against "
            f"{cell[best].mean:.1f}): {len(lower)} of {len(swaps)} lower the mean, {len(sep)} "
            "with a 95 % interval that does not overlap the best's.",
        }
    )
    # the paper's wording (Sect. IV): in every order, inverting two neighbours that are in
    # the preferred order (the best order's relative order) lowers the hits
    rank = {p: i for i, p in enumerate(prims)}
    agree = wrong = separated = 0
    edges = 0
    for r in orders:
        ps = r.split("-")
        for i in range(len(ps) - 1):
            if rank[ps[i]] > rank[ps[i + 1]]:
                continue  # the other end of this edge
            nb = list(ps)
            nb[i], nb[i + 1] = nb[i + 1], nb[i]
            inv = "-".join(nb)
            edges += 1
            if cell[inv].mean < cell[r].mean:
                agree += 1
                separated += not _overlap(cell[inv], cell[r])
            elif cell[inv].mean > cell[r].mean and not _overlap(cell[inv], cell[r]):
                wrong += 1
    verdict = True if separated == edges else (False if wrong else None)
    out.append(
        {
            "id": "inversions",
            "claim": "inverting two neighbouring primitives that are in the preferred order "
            "always lowers the hits (every order)",
            "paper": True,
            "ours": agree == edges,
            "holds": verdict,
            "text": f"Of the {edges} pairs of orders that differ by inverting two neighbours "
            f"that are in the order of {row_label(best)}, the inversion lowers the mean in "
            f"{agree}, separated by the 95 % intervals in {separated}; it raises it "
            f"significantly in {wrong}.",
        }
    )
    single = cell["single"]
    higher = [r for r in orders if cell[r].mean > single.mean]
    beat = [r for r in higher if not _overlap(cell[r], single)]
    worse = [r for r in orders if cell[r].mean < single.mean and not _overlap(cell[r], single)]
    paper_higher = sum(1 for r in orders if PAPER_SIM[r][0] > PAPER_SIM["single"][0])
    out.append(
        {
            "id": "beat_single",
            "claim": "prioritized laws beat the single model",
            "paper": PAPER_BEAT_SINGLE,
            "paper_higher_mean": paper_higher,
            "ours": len(beat),
            "higher_mean": len(higher),
            "worse": len(worse),
            # decided by separated intervals only: True when enough orders beat the single
            # model, False when so many are beaten by it that enough can no longer beat it
            "holds": True
            if len(beat) >= PAPER_BEAT_SINGLE
            else (False if len(orders) - len(worse) < PAPER_BEAT_SINGLE else None),
            "text": f"{len(beat)} of the six orders beat the single model ({single.mean:.1f} "
            f'hits; "beat": their 95 % intervals do not overlap), {len(higher)} have a '
            f'higher mean and {len(worse)} are beaten by it. The paper: "all but two" '
            f"({PAPER_BEAT_SINGLE}) work significantly better; {paper_higher} of its six "
            "have a higher mean.",
        }
    )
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

    Writes ``demos.h5``, ``table.md``/``.json``/``.csv``, ``table.png``,
    ``sweep.png``/``.csv``, ``levels.png``/``.csv`` and the fitted laws (``laws/``).
    Everything is built in a hidden temporary folder beside ``out`` and moved in at the
    end, so a failed or interrupted run leaves ``out`` as it was.  A previous study there
    is replaced only with ``force=True``.  ``executor`` plays every episode (e.g. a
    :class:`~prioctl.distributed.DaskExecutor`; ``config.jobs`` is then ignored).
    """
    from prioctl.io.atomic import check_output_dir, staged_folder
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
    levels = [*ladder, *(n for n in ev.levels if n not in ladder)]
    if MISMATCH not in levels:
        raise InvalidParameterError("preset", "reproduce", f"a level named {MISMATCH!r}", levels)
    with staged_folder(final) as root:
        report = _run(cfg, root, levels, ladder, progress, stamp, t0, executor)
    stamp(f"wrote {final}/: table.md, table.json, table.csv, table.png, sweep.*, levels.*")
    return report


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

    if cfg.quick:
        stamp("SMOKE RUN (--quick): short recording, few episodes; not a result")
    demos_path = record(
        root / "demos.h5", seconds=cfg.seconds, seed=cfg.seed, overwrite=True, progress=progress
    )
    stamp(f"recorded demos.h5 ({cfg.seconds:g} s per primitive)")

    ex: Any = executor or (SerialExecutor() if cfg.jobs == 1 else ProcessExecutor(cfg.jobs))
    own_pool = executor is None and isinstance(ex, ProcessExecutor)  # one pool for the study
    rows: list[Row] = []
    oracle = Row("oracle", "oracle", {"controller": "the analytic teacher"})

    def play(law: Any, level: str, episodes: int) -> Cell:
        res = evaluate(
            law,
            oracle=law is None,
            episodes=episodes,
            seed=cfg.seed,
            cap=cfg.cap,
            level=level,
            executor=ex,
            progress=False,
        )
        return Cell(level, list(res.hits), res.task_error().get("mean", float("nan")))

    if own_pool:
        ex.__enter__()
    try:
        # 1. the oracle at every level: the comparison rule reads it
        for lv in levels:
            oracle.cells[lv] = play(None, lv, cfg.episodes)
        comp = comparison_level({lv: oracle.cells[lv].mean for lv in ladder}, ladder, cfg.cap)
        stamp(
            "oracle: "
            + ", ".join(f"{lv} {oracle.cells[lv].mean:.1f}" for lv in levels)
            + f" → comparison level {comp}"
        )
        nxt = ladder[ladder.index(comp) + 1] if ladder.index(comp) + 1 < len(ladder) else None
        table_levels = [lv for lv in dict.fromkeys((comp, nxt, MISMATCH)) if lv is not None]
        # 2. fit every row (orders share levels), evaluate at comp, the next rung and mismatch
        models = cfg.models()
        sweep_grid = {
            label: (
                cfg.sweep_lams
                if label == "linear"
                else (st.lam_candidates if st.lam == "auto" else cfg.kernel_lam_grid)
            )
            for label, st in models
        }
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
                    for lv in table_levels:
                        row.cells[lv] = play(law, lv, cfg.episodes)
                    rows.append(row)
                    stamp(
                        f"{row.key}: λ {row.hyper['lam']:g}, held-out {row.held_out:.3f}; "
                        + ", ".join(f"{lv} {c.mean:.1f}" for lv, c in row.cells.items())
                    )
                stamp(
                    f"{model}: {fitter.cache.fits['final']} level fits, "
                    f"{fitter.cache.fits['cv']} held-out level fits"
                )
            # 3. the λ sweep at the comparison level (every row; the fits reuse the folds
            # the selection already fitted where λ is on its grid)
            for row in rows:
                fitter = fitters[row.model]
                grid = sweep_grid[row.model]
                single = row.name == "single"
                order = PRIMITIVES if single else tuple(row.name.split("-"))
                for lam in grid:
                    law = fitter(order, single=single, lam=lam)
                    row.sweep[float(lam)] = play(law, comp, cfg.sweep_episodes)
                stamp(
                    f"sweep {row.key}: "
                    + ", ".join(f"λ {k:g} {c.mean:.1f}" for k, c in row.sweep.items())
                )
            # 4. every row at every level
            for row in rows:
                order = PRIMITIVES if row.name == "single" else tuple(row.name.split("-"))
                law = fitters[row.model](order, single=row.name == "single")
                for lv in levels:
                    if lv not in row.cells:
                        row.cells[lv] = play(law, lv, cfg.level_episodes)
            stamp("levels done")
            level_fits = {m: dict(f.cache.fits) for m, f in fitters.items()}
        finally:
            demos.close()
    finally:
        if own_pool:
            ex.__exit__(None, None, None)
    report = _report(
        cfg, rows, oracle, comp, nxt, levels, level_fits, time.perf_counter() - t0, models[0][0]
    )
    _write(root, report, rows, oracle, comp, levels)
    return report


def _held_mean(law: PrioritizedLaw) -> float:
    d = law.meta.get("diagnostics")
    return float(d.mean) if d is not None else float("nan")


def _report(
    cfg: StudyConfig,
    rows: list[Row],
    oracle: Row,
    comp: str,
    nxt: str | None,
    levels: list[str],
    level_fits: dict[str, dict[str, int]],
    wall: float,
    primary: str,
) -> dict[str, Any]:
    import prioctl
    from prioctl.laws.settings import RULE_TEXT

    linear = {r.name: r.cells for r in rows if r.model == primary}
    held = {r.name: r.held_out for r in rows if r.model == primary}
    rule = rows[0].hyper["rule"]
    out_rows = []
    for r in [*rows, oracle]:
        out_rows.append(
            {
                "row": r.name,
                "label": row_label(r.name),
                "model": r.model,
                "hyperparameters": r.hyper,
                "held_out_task_error": None if not math.isfinite(r.held_out) else r.held_out,
                "comparison": r.cells[comp].to_dict(),
                "next": None if nxt is None else r.cells[nxt].to_dict(),
                "mismatch": r.cells[MISMATCH].to_dict(),
                "levels": {lv: r.cells[lv].to_dict() for lv in levels},
                "sweep": {f"{k:g}": c.to_dict() for k, c in r.sweep.items()},
                "paper_simulation": list(PAPER_SIM[r.name]) if r.name in PAPER_SIM else None,
                "paper_real_robot": list(PAPER_REAL[r.name]) if r.name in PAPER_REAL else None,
                # the headline numbers of the row, at the comparison level
                "hits": r.cells[comp].hits,
                "mean": r.cells[comp].mean,
                "std": r.cells[comp].std,
                "ci95": list(r.cells[comp].ci95),
                "interval": list(r.cells[comp].ci95),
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
        "comparison_level": comp,
        "next_level": nxt,
        "comparison_rule": f"the hardest level of the ladder at which the oracle keeps at "
        f"least {ORACLE_SHARE:.0%} of the cap ({cfg.cap}) over {cfg.episodes} episodes",
        "mismatch_level": MISMATCH,
        "levels": levels,
        "selection_rule": f"{rule}: {RULE_TEXT[rule]} (k-fold over recorded variants, the "
        "same rule for every row)",
        "rows": out_rows,
        "findings": findings(linear, comp, held),
        "findings_next": None if nxt is None else findings(linear, nxt, held),
        "findings_mismatch": findings(linear, MISMATCH, held),
        "level_fits": level_fits,
        "wall_time": wall,
    }


def _fmt(c: dict[str, Any]) -> str:
    lo, hi = c["ci95"]
    return f"{c['mean']:.2f} ± {c['std']:.2f} [{lo:.1f}, {hi:.1f}]"


def table_markdown(rep: dict[str, Any]) -> str:
    """``table.md``: Table I with ours beside the paper's, the rule, the findings."""
    comp = rep["comparison_level"]
    nxt = rep.get("next_level")
    cfg = rep["config"]
    primary = rep["primary_model"]
    lines = ["<!-- written by prioctl reproduce -->", "# Table I, reproduced", ""]
    if rep["smoke_run"]:
        lines += ["**SMOKE RUN (`--quick`): short recording, few episodes. Not a result.**", ""]
    lines += [
        f"Hits per episode: mean ± std [95 % bootstrap interval] over {cfg['episodes']} "
        f"episodes (cap {cfg['cap']}, seed {cfg['seed']}), the same episodes for every row. "
        f"Comparison level **{comp}** ({rep['comparison_rule']}); mismatch level "
        f"**{rep['mismatch_level']}** (the simulated robot differs from the model)"
        + (
            f"; and the next harder rung, **{nxt}**, where the oracle falls below 90 % of the "
            "cap (shown because the comparison level may not separate the rows)"
            if nxt
            else ""
        )
        + ". The paper's columns are Kober & Peters 2012, Table I (no cap; their simulator "
        "and robot): our numbers are in another range and are compared by rank, not value.",
        "",
        f"| row | ours @ {comp} | paper (simulation) | ours @ {rep['mismatch_level']} | "
        "paper (real robot) | " + (f"ours @ {nxt} | " if nxt else "") + "λ | held-out task error |",
        "| --- | --- | --- | --- | --- | " + ("--- | " if nxt else "") + "--- | --- |",
    ]
    for r in rep["rows"]:
        ps = r["paper_simulation"]
        pr = r["paper_real_robot"]
        label = r["label"] + (f" ({r['model']})" if r["model"] not in (primary, "oracle") else "")
        lam = r["hyperparameters"].get("lam")
        ho = r["held_out_task_error"]
        lines.append(
            f"| {label} | {_fmt(r['comparison'])} | "
            f"{'' if ps is None or r['model'] != primary else f'{ps[0]:.2f} ± {ps[1]:.2f}'} | "
            f"{_fmt(r['mismatch'])} | "
            f"{'' if pr is None or r['model'] != primary else f'{pr[0]:.2f} ± {pr[1]:.2f}'} | "
            + (f"{_fmt(r['next'])} | " if nxt else "")
            + f"{'' if lam is None else f'{lam:g}'} | {'' if ho is None else f'{ho:.3f}'} |"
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
    sections = [(f"at {comp}", "findings"), (f"at {rep['mismatch_level']}", "findings_mismatch")]
    if nxt:
        sections.append((f"at {nxt}, the next rung", "findings_next"))
    for title, key in sections:
        lines += ["", f"## The paper's findings in our run ({title}, {primary} rows)", ""]
        for f in rep[key]:
            verdict = {True: "holds", False: "does not hold", None: "undecided"}[f["holds"]]
            lines.append(f"- **{f['claim']}**: {verdict}. {f['text']}")
    env = rep.get("environment")
    lines += ["", f"Wall time {rep['wall_time']:.0f} s; prioctl {rep['prioctl']}."]
    if env:
        lines += ["", "Made with " + environment_line(env) + "."]
    lines.append("")
    return "\n".join(lines)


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
    comp: str,
    levels: list[str],
) -> None:
    from prioctl.io.atomic import atomic_path

    def put(name: str, text: str) -> None:
        with atomic_path(root / name) as tmp:
            tmp.write_text(text, encoding="utf-8")

    put("table.json", json.dumps(rep, indent=1, ensure_ascii=False) + "\n")
    put("table.md", table_markdown(rep))
    table_rows = []
    for r in rep["rows"]:
        c, m = r["comparison"], r["mismatch"]
        ps, pr = r["paper_simulation"], r["paper_real_robot"]
        table_rows.append(
            [
                r["row"],
                r["model"],
                c["level"],
                c["mean"],
                c["std"],
                *c["ci95"],
                m["mean"],
                m["std"],
                *m["ci95"],
                None if ps is None else ps[0],
                None if ps is None else ps[1],
                None if pr is None else pr[0],
                None if pr is None else pr[1],
                r["hyperparameters"].get("lam"),
                r["held_out_task_error"],
                *(
                    [None] * 5
                    if r["next"] is None
                    else [
                        r["next"]["level"],
                        r["next"]["mean"],
                        r["next"]["std"],
                        *r["next"]["ci95"],
                    ]
                )[:5],
            ]
        )
    put(
        "table.csv",
        _csv_text(
            [
                "row", "model", "level", "mean", "std", "ci_low", "ci_high",
                "mismatch_mean", "mismatch_std", "mismatch_ci_low", "mismatch_ci_high",
                "paper_sim_mean", "paper_sim_std", "paper_real_mean", "paper_real_std",
                "lam", "held_out_task_error",
                "next_level", "next_mean", "next_std", "next_ci_low", "next_ci_high",
            ],
            table_rows,
        ),
    )  # fmt: skip
    sweep = [
        [r.name, r.model, lam, c.mean, c.std, *c.ci95, len(c.hits)]
        for r in rows
        for lam, c in r.sweep.items()
    ]
    put(
        "sweep.csv",
        _csv_text(["row", "model", "lam", "mean", "std", "ci_low", "ci_high", "episodes"], sweep),
    )
    lv_rows = [
        [r.name, r.model, lv, r.cells[lv].mean, r.cells[lv].std, *r.cells[lv].ci95,
         len(r.cells[lv].hits)]
        for r in [oracle, *rows]
        for lv in levels
    ]  # fmt: skip
    put(
        "levels.csv",
        _csv_text(
            ["row", "model", "level", "mean", "std", "ci_low", "ci_high", "episodes"], lv_rows
        ),
    )
    from prioctl.plots import plot_levels, plot_sweep, plot_table

    with atomic_path(root / "table.png") as tmp:
        plot_table(rep, tmp)
    with atomic_path(root / "sweep.png") as tmp:
        plot_sweep(rows, comp, tmp)
    with atomic_path(root / "levels.png") as tmp:
        plot_levels([oracle, *rows], levels, tmp)
