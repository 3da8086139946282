"""Soft priorities tuned in closed loop: a convex blend of strict orders' laws.

The paper enumerates strict priority orders (its Table I).  A *soft* law blends the commands
of K strict orders' laws, fitted on the same demonstrations (:class:`~prioctl.laws.law.Blend`):

    u = Σ_k w_k u_k = u₀ + Σ_k w_k Σ_n Δu_{k,n},   w_k ≥ 0,  Σ_k w_k = 1,

the form of Dehio & Steil (ICRA 2019), who blend every candidate hierarchy's command by
weights instead of enumerating them, with weights tuned in closed loop as in Modugno et al.
(ICRA 2016; stochastic optimization of task weights) and Su et al. (Humanoids 2018;
Bayesian optimization, fewer trials than CMA-ES).  The candidates here are learned laws
of strict orders (the top K of a race or of an exhaustive evaluation).

**Weights.**  A trial proposes z ∈ [0, 1]^K; its weights are w = z / Σ z (the uniform blend
when Σ z = 0).  Every vertex of the simplex is reachable exactly (z = e_k gives the strict
order k), unlike a softmax.  Trial 0 is the best strict order alone (z = e_0, the first
candidate), trial 1 the uniform blend, so the tuned law scores at least the best strict
order's hits on the tuning episodes.

**Objective.**  Mean hits over ``episodes`` seeded episodes at one level of difficulty: the
same episodes for every trial (common random numbers, :mod:`prioctl.evaluation`), so two
trials differ by their weights only.  With ``prune`` (the default), optuna's
:class:`~optuna.pruners.WilcoxonPruner` stops a trial whose per-episode hits so far are
worse than the best trial's on the same episodes by the signed-rank test (p < 0.1); its
value is then its mean so far, and only trials that played every episode can be picked.

**The pick.**  The best of 20 trials on the same 20 episodes is an optimistic estimate (a
winner's curse): measured at ``extreme``, the blend with the most tuning hits scored 1.85
hits fewer than the best order alone on fresh episodes.  So a blend is kept only where the
tuning episodes say it beats the best order alone (trial 0) by the paired test
(:func:`prioctl.stats.paired`, Holm-corrected over every complete trial's comparison with
trial 0); the pick is the best of those, else trial 0, the best strict order itself
(``guard=False``: the complete trial with the most hits).

**Sampler.**  optuna's CMA-ES (``cmaes``, default) or TPE (``tpe``), seeded: the same seed
and the same candidates give the same trials and the same weights.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import InvalidParameterError, UnknownNameError

if TYPE_CHECKING:
    from prioctl.evaluation import Executor
    from prioctl.laws.law import PrioritizedLaw
    from prioctl.stats import Paired

__all__ = [
    "SAMPLERS",
    "SoftTuning",
    "compare_soft",
    "tune_soft",
    "weights_of",
]

SAMPLERS = ("cmaes", "tpe")
"""optuna's samplers the tuning can use."""
DEFAULT_TRIALS = 30
DEFAULT_EPISODES = 20
DEFAULT_COMPONENTS = 3
PRUNE_P = 0.1
"""The p-value below which :class:`~optuna.pruners.WilcoxonPruner` stops a trial."""


def weights_of(z: Sequence[float]) -> np.ndarray:
    """Convex weights from a trial's z ∈ [0, 1]^K: z / Σ z, uniform when Σ z = 0."""
    v = np.clip(np.asarray(z, dtype=np.float64), 0.0, None)
    total = float(v.sum())
    if not total > 0.0:
        return np.full(v.shape[0], 1.0 / v.shape[0])
    return v / total


@dataclass
class SoftTuning:
    """The outcome of :func:`tune_soft`.

    Attributes:
        law: the soft law with the best complete trial's weights (its
            :attr:`~prioctl.laws.law.PrioritizedLaw.blend` holds them, the trials' weights
            and means, and what they were tuned on).
        weights: those weights, one per candidate.
        orders: the candidates' orders.
        mean_hits: the best complete trial's mean hits on the tuning episodes.
        trial_weights: every trial's weights (T, K), in the order tried.
        trial_mean_hits: every trial's mean hits (its mean so far if pruned).
        pruned: which trials were pruned.
        best_trial: the index of the trial picked.
        episodes_spent: episodes played over all trials.
        settings: level, episodes, episode seed, cap, trials, sampler, seed.
    """

    law: PrioritizedLaw
    weights: np.ndarray
    orders: list[tuple[str, ...]]
    mean_hits: float
    trial_weights: np.ndarray
    trial_mean_hits: np.ndarray
    pruned: list[bool]
    best_trial: int
    episodes_spent: int
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "orders": [",".join(o) for o in self.orders],
            "weights": [float(x) for x in self.weights],
            "mean_hits": self.mean_hits,
            "best_trial": self.best_trial,
            "episodes_spent": self.episodes_spent,
            "history": [
                {
                    "weights": [float(x) for x in w],
                    "mean_hits": float(m) if math.isfinite(m) else None,
                    "pruned": p,
                }
                for w, m, p in zip(
                    self.trial_weights, self.trial_mean_hits, self.pruned, strict=True
                )
            ],
            **self.settings,
        }


def _positive_int(name: str, value: Any, owner: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InvalidParameterError(name, owner, "an integer ≥ 1", value)
    return value


def tune_soft(
    laws: Sequence[PrioritizedLaw],
    *,
    level: str | None = None,
    episodes: int = DEFAULT_EPISODES,
    episode_seed: int = 0,
    cap: int | None = None,
    trials: int = DEFAULT_TRIALS,
    sampler: str = "cmaes",
    seed: int = 0,
    prune: bool = True,
    guard: bool = True,
    executor: Executor | None = None,
    jobs: int = 1,
    block: int = 5,
    progress: bool | None = None,
) -> SoftTuning:
    """Tune the weights of a soft law over the strict ``laws`` in closed loop (module
    docstring).

    Args:
        laws: two or more strict laws fitted on the same demonstrations; the first is the
            best strict order (trial 0 plays it alone).
        level: the level of difficulty of the tuning episodes (default: the preset's).
        episodes: episodes per trial (the same for every trial).
        episode_seed: their seed (keep it apart from the episodes a comparison uses).
        cap: hits per episode at most (default: the preset's).
        trials: optuna trials, the two starting trials included.
        sampler: ``cmaes`` or ``tpe`` (:data:`SAMPLERS`).
        seed: the sampler's seed.
        prune: stop losing trials early (:class:`~optuna.pruners.WilcoxonPruner`).
        guard: keep a blend only where the episodes say it beats the best order alone
            (module docstring); else the pick is the complete trial with the most hits.
        executor, jobs: where the episodes run (:func:`prioctl.evaluate`).
        block: episodes per evaluation call between two pruning checks.
        progress: a progress bar over the trials (default: when stderr is a terminal).

    Raises:
        InvalidParameterError: fewer than two laws, an unknown sampler, counts below one.
    """
    import optuna

    from prioctl.evaluation import evaluate, executor_for
    from prioctl.laws.law import blend_laws

    laws = list(laws)
    if len(laws) < 2:
        raise InvalidParameterError(
            "laws", "tune_soft", "two or more strict laws to blend", len(laws)
        )
    if sampler not in SAMPLERS:
        raise UnknownNameError("sampler", sampler, SAMPLERS, where="tune_soft")
    for name, value in (("episodes", episodes), ("trials", trials), ("block", block)):
        _positive_int(name, value, "tune_soft")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidParameterError("seed", "tune_soft", "an integer ≥ 0", seed)
    k = len(laws)
    names = [f"z{i}" for i in range(k)]
    samp: Any = (
        optuna.samplers.CmaEsSampler(seed=seed)
        if sampler == "cmaes"
        else optuna.samplers.TPESampler(seed=seed)
    )
    import warnings

    with warnings.catch_warnings():  # optuna marks WilcoxonPruner "experimental"
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        pruner: Any = (
            optuna.pruners.WilcoxonPruner(p_threshold=PRUNE_P, n_startup_steps=block)
            if prune
            else optuna.pruners.NopPruner()
        )
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize", sampler=samp, pruner=pruner)
    study.enqueue_trial({n: float(i == 0) for i, n in enumerate(names)})  # the best order
    if trials > 1:
        study.enqueue_trial(dict.fromkeys(names, 1.0))  # the uniform blend
    show = sys.stderr.isatty() if progress is None else progress
    bar = None
    if show:
        from tqdm import tqdm

        bar = tqdm(total=trials, desc="soft priorities", unit="trial", file=sys.stderr)
    record: list[tuple[np.ndarray, float, bool]] = []
    trial_hits: list[list[int]] = []
    spent = 0
    played: dict[str, Any] = {}  # the level and cap the episodes were played at

    def objective(trial: Any, ex: Any) -> float:
        nonlocal spent
        w = weights_of([trial.suggest_float(n, 0.0, 1.0) for n in names])
        law = blend_laws(laws, w)
        hits: list[int] = []
        pruned = False
        on = {"seed": episode_seed, "cap": cap, "level": level, "executor": ex}
        while len(hits) < episodes:
            count = min(block, episodes - len(hits))
            res = evaluate(law, episodes=count, first_episode=len(hits), progress=False, **on)
            played.setdefault("level", res.level)
            played.setdefault("cap", res.cap)
            for i, h in enumerate(res.hits):
                trial.report(float(h), len(hits) + i)
            hits.extend(int(h) for h in res.hits)
            spent += count
            if len(hits) < episodes and trial.should_prune():
                pruned = True
                break
        mean = float(np.mean(hits))
        record.append((w, mean, pruned))
        trial_hits.append(hits)
        if bar is not None:
            bar.update(1)
            best = max((m for _, m, p in record if not p), default=math.nan)
            bar.set_postfix_str(f"best {best:.2f} hits")
        return mean

    try:
        with executor_for(executor, jobs) as ex:
            study.optimize(lambda trial: objective(trial, ex), n_trials=trials)
    finally:
        if bar is not None:
            bar.close()
    best, p_best = _pick(record, trial_hits, guard)
    tw = np.stack([w for w, _, _ in record])
    tm = np.asarray([m for _, m, _ in record])
    settings = {
        "level": played["level"],
        "episodes": episodes,
        "episode_seed": episode_seed,
        "cap": int(played["cap"]),
        "trials": trials,
        "sampler": sampler,
        "seed": seed,
        "prune": prune,
        "guard": guard,
        "p_against_best_order": p_best,
    }
    tuned = {
        **{key: settings[key] for key in ("level", "episodes", "episode_seed", "cap")},
        "trials": trials,
        "sampler": sampler,
        "seed": seed,
        "objective": "mean hits on the same seeded episodes (common random numbers)",
        "best_trial": best,
        "trial_weights": tw,
        "trial_mean_hits": tm,
    }
    law = blend_laws(laws, record[best][0], tuned=tuned)
    return SoftTuning(
        law=law,
        weights=record[best][0],
        orders=[tuple(x.order) for x in laws],
        mean_hits=record[best][1],
        trial_weights=tw,
        trial_mean_hits=tm,
        pruned=[p for _, _, p in record],
        best_trial=best,
        episodes_spent=spent,
        settings=settings,
    )


def _pick(
    record: Sequence[tuple[np.ndarray, float, bool]],
    trial_hits: Sequence[Sequence[int]],
    guard: bool,
) -> tuple[int, float | None]:
    """The trial picked, and its Holm-corrected p against trial 0 (None: trial 0, or no
    guard).  Without the guard, the complete trial with the most mean hits.  With it, the
    best of the complete trials that beat trial 0 (the best order alone) by the paired
    test on the tuning episodes, Holm-corrected over every complete trial's comparison
    with trial 0; trial 0 when none does."""
    from prioctl.stats import ALPHA, holm, paired

    complete = [i for i, (_, _, p) in enumerate(record) if not p]  # trial 0 completes
    if not guard:
        return max(complete, key=lambda i: (record[i][1], -i)), None
    others = [i for i in complete if i != 0]
    if not others:
        return 0, None
    tests = [paired(trial_hits[i], trial_hits[0]) for i in others]
    adjusted = holm([t.p_value for t in tests])
    beat = [
        (i, q) for i, t, q in zip(others, tests, adjusted, strict=True) if q < ALPHA and t.diff > 0
    ]
    if not beat:
        return 0, None
    i, q = max(beat, key=lambda iq: (record[iq[0]][1], -iq[0]))
    return i, float(q)


def compare_soft(
    soft: PrioritizedLaw,
    strict: PrioritizedLaw,
    *,
    levels: Sequence[str],
    episodes: int,
    episode_seed: int,
    cap: int | None = None,
    executor: Executor | None = None,
    jobs: int = 1,
) -> dict[str, Paired]:
    """The soft law against a strict one at each of ``levels`` on the same fresh episodes:
    level → :func:`prioctl.stats.paired` (soft − strict per episode, its 95 % interval and
    the sign-flip test)."""
    from prioctl.evaluation import evaluate, executor_for
    from prioctl.stats import paired

    _positive_int("episodes", episodes, "compare_soft")
    out = {}
    with executor_for(executor, jobs) as ex:
        for lvl in levels:
            kw: dict[str, Any] = {
                "episodes": episodes,
                "seed": episode_seed,
                "cap": cap,
                "level": lvl,
                "executor": ex,
                "progress": False,
            }
            a = evaluate(soft, **kw)
            b = evaluate(strict, **kw)
            out[lvl] = paired(list(a.hits), list(b.hits), ("soft", ",".join(strict.order)))
    return out


def neighbours(ladder: Sequence[str], level: str) -> list[str]:
    """``level`` and the levels next to it on the preset's ladder (easier, harder)."""
    lad = list(ladder)
    if level not in lad:
        return [level]
    i = lad.index(level)
    return lad[max(0, i - 1) : i + 2]
