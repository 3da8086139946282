"""Ordering search at scale: greedy, screened, race and greedy-race against exhaustive on
the five-primitive preset ``bouncing5`` (height, x, y, tilt_x, tilt_y: 120 orders).

For every seed (recording, fits and episodes):

- **the truth**: every order evaluated on ``--truth-episodes`` (≥ 40) episodes of another
  episode seed than the searches see (so a pick is judged on episodes it was not chosen
  on), computed once per seed and cached in ``--cache`` (JSON: each order's hits);
- **the searches**: exhaustive (``--episodes`` per order), greedy, screened (``--top``),
  race (``--budget``, default 15 % of exhaustive's episodes: the goal) and greedy-race
  (at most ``--episodes`` per candidate of each step), on the same
  demonstrations and the same episodes.

Printed per seed and summarized per strategy: its pick's rank among the 120 by the truth's
mean hits; whether the paired test on the truth's episodes (:func:`prioctl.stats.paired`,
the sign-flip test, p < 0.05) separates the pick from the truth's best; its episodes as a
fraction of exhaustive's; what a seed costs (wall time).

Goals: race (or greedy-race) picks an order the paired test cannot separate from the best
on ≥ 7 of 8 seeds with ≤ 15 % of exhaustive's episodes.

    python benchmarks/bench_search.py [--seeds 0,...,7] [--episodes 40] [--truth-episodes 40]
        [--cap 30] [--level harsh] [--budget N] [--block 5] [--strategies race,greedy-race]
        [--cache benchmarks/cache] [--jobs 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from prioctl.ordering import order_text, search
from prioctl.recorder import record
from prioctl.stats import ALPHA, paired

STRATEGIES = ("exhaustive", "greedy", "screened", "race", "greedy-race")
TRUTH_SEED_OFFSET = 1000
"""The truth's episodes: seed + this (episodes no search sees)."""


def _cached_exhaustive(
    demos: Path,
    seed: int,
    episode_seed: int,
    episodes: int,
    kind: str,
    a: argparse.Namespace,
    common: dict[str, Any],
) -> dict[str, Any]:
    """Every order's hits on ``episodes`` episodes of ``episode_seed``, from the cache or
    evaluated now (an exhaustive search) and cached.  The cache is keyed by everything the
    hits depend on that the command line sets, and holds the versions it was computed
    with; a cache from other versions is recomputed (MuJoCo's minor versions change hits)."""
    from prioctl.environment import environment

    env = environment()
    versions = {k: env.get(k) for k in ("mujoco", "pinocchio", "numpy", "scipy", "prioctl", "blas")}
    key = (
        f"{kind}_{a.preset}_seed{seed}_{a.level}_cap{a.cap}_eps{episodes}_lam{a.lam}"
        f"_folds{a.folds}_sec{a.seconds:g}.json"
    )
    path = a.cache / key
    if path.exists():
        cached: dict[str, Any] = json.loads(path.read_text())
        if cached.get("versions") == versions:
            return cached
        print(f"{path}: computed with {cached.get('versions')}, recomputing", file=sys.stderr)
    t = time.perf_counter()
    kw = {**common, "episodes": episodes, "episode_seed": episode_seed}
    ex = search(demos, "exhaustive", **kw)
    result = {
        "hits": {order_text(o.order): o.hits for o in ex.orders},
        "wall_time": time.perf_counter() - t,
        "episodes": episodes,
        "episode_seed": episode_seed,
        "versions": versions,
    }
    a.cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".partial")
    tmp.write_text(json.dumps(result))
    tmp.replace(path)
    return result


def _truth(demos: Path, seed: int, a: argparse.Namespace, common: dict[str, Any]) -> dict[str, Any]:
    """Every order's hits on the truth's episodes (seed + :data:`TRUTH_SEED_OFFSET`)."""
    return _cached_exhaustive(
        demos, seed, seed + TRUTH_SEED_OFFSET, a.truth_episodes, "truth", a, common
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0,1,2,3,4,5,6,7")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--truth-episodes", type=int, default=40)
    ap.add_argument("--cap", type=int, default=30)
    ap.add_argument("--level", default="harsh")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--top", type=int, default=3)
    ap.add_argument("--budget", type=int, default=None)
    ap.add_argument("--block", type=int, default=5)
    ap.add_argument("--lam", default="auto")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--preset", default="bouncing5")
    ap.add_argument("--strategies", default=",".join(STRATEGIES))
    ap.add_argument("--cache", type=Path, default=Path(__file__).parent / "cache")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    ap.add_argument(
        "--live",
        action="store_true",
        help="play every strategy's episodes (default: replay them from the cached "
        "exhaustive evaluation on the same episodes, the same hits to the bit)",
    )
    ap.add_argument(
        "--cache-only", action="store_true", help="compute the caches of the seeds and stop"
    )
    a = ap.parse_args()
    lam: float | str = a.lam if a.lam == "auto" else float(a.lam)
    seeds = [int(s) for s in a.seeds.split(",")]
    strategies = [s for s in a.strategies.split(",") if s]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            t_seed = time.perf_counter()
            demos = Path(tmp) / f"demos{seed}.h5"
            record(demos, preset=a.preset, seconds=a.seconds, seed=seed, progress=False)
            common: dict[str, Any] = {
                "lam": lam,
                "folds": a.folds,
                "seed": seed,  # seeds the fits and the searches' episodes
                "cap": a.cap,
                "level": a.level,
                "jobs": a.jobs,
                "progress": sys.stderr.isatty(),
            }
            truth = _truth(demos, seed, a, common)
            searched = _cached_exhaustive(demos, seed, seed, a.episodes, "search", a, common)
            if a.cache_only:
                print(
                    f"seed {seed}: cached (truth {truth['wall_time']:.0f} s, search "
                    f"{searched['wall_time']:.0f} s when computed)",
                    file=sys.stderr,
                )
                continue
            hits = truth["hits"]
            means = {o: sum(h) / len(h) for o, h in hits.items()}
            ranking = sorted(means, key=lambda o: -means[o])
            best = ranking[0]
            print(
                f"seed {seed}: truth's best {best} {means[best]:.2f} hits over "
                f"{a.truth_episodes} episodes ({truth['wall_time']:.0f} s when computed)",
                file=sys.stderr,
            )
            row: dict[str, Any] = {"seed": seed, "best": best, "strategies": {}}
            exhaustive_episodes = len(hits) * a.episodes
            for strategy in strategies:
                kw: dict[str, Any] = {**common, "episodes": a.episodes}
                if strategy == "screened":
                    kw["top"] = a.top
                if strategy in ("race", "greedy-race"):
                    kw["block"] = a.block
                if strategy == "race":  # the goal's share of exhaustive's episodes
                    kw["budget"] = a.budget or math.ceil(0.15 * exhaustive_episodes)
                if not a.live:
                    kw["played"] = searched["hits"]
                t = time.perf_counter()
                r = search(demos, strategy, **kw)
                wall = time.perf_counter() - t
                pick = order_text(r.best.order)
                c = paired(hits[pick], hits[best], (pick, best))
                s = {
                    "pick": pick,
                    "rank": 1 + sum(means[o] > means[pick] for o in means),  # ties share
                    "score_fraction": means[pick] / means[best] if means[best] else None,
                    "separated": means[pick] < means[best] and c.p_value < ALPHA,
                    "p_value": c.p_value,
                    "diff": c.diff,
                    "episodes_fraction": r.episodes_spent / exhaustive_episodes,
                    "episodes": r.episodes_spent,
                    "wall": wall,
                    "survivors": None if r.survivors is None else len(r.survivors),
                }
                row["strategies"][strategy] = s
                print(
                    f"seed {seed}: {strategy:<11} picks {pick}: rank {s['rank']} of "
                    f"{len(ranking)}, {means[pick]:.2f} hits ({c.diff:+.2f} against the best, "
                    f"p {c.p_value:.3g}: {'separated' if s['separated'] else 'not separated'}); "
                    f"{s['episodes_fraction']:.3f} of exhaustive's episodes, {wall:.0f} s",
                    file=sys.stderr,
                )
            row["wall"] = time.perf_counter() - t_seed
            rows.append(row)
            print(f"seed {seed}: {row['wall']:.0f} s in all", file=sys.stderr)
    print(
        f"\n{a.preset}, {len(seeds)} seeds, {a.episodes} episodes per order (truth "
        f"{a.truth_episodes}), cap {a.cap}, level {a.level}"
    )
    print(
        "| strategy | not separated from the best | the best | rank (median) | "
        "score / best (median) | episodes (median fraction) | wall (median s) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    med = statistics.median
    for strategy in strategies:
        ss = [r["strategies"][strategy] for r in rows]
        print(
            f"| {strategy} | {sum(not s['separated'] for s in ss)}/{len(ss)} | "
            f"{sum(s['rank'] == 1 for s in ss)}/{len(ss)} | {med(s['rank'] for s in ss):g} | "
            f"{med(s['score_fraction'] or 0 for s in ss):.2f} | "
            f"{med(s['episodes_fraction'] for s in ss):.3f} | {med(s['wall'] for s in ss):.0f} |"
        )
    print(
        "(goal: race or greedy-race not separated from the best on ≥ 7 of 8 seeds with "
        "≤ 0.15 of exhaustive's episodes)"
    )
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1, ensure_ascii=False))


if __name__ == "__main__":
    main()
