"""Ordering search at scale (issue 9's benchmark): greedy and screened against exhaustive
on the five-primitive preset ``bouncing5`` (height, x, y, tilt_x, tilt_y: 120 orders).

For every seed (recording, fits and episodes): exhaustive search is the ground truth
(every order, the same episodes); then greedy and screened run as separate searches on
the same demonstrations and the same episodes.  Printed per seed and summarized: whether
each strategy's pick is exhaustive's best order or statistically tied with it (their 95 %
intervals overlap; the share of the other orders tied with the best is printed beside it,
the base rate of a random pick), the pick's rank in exhaustive's ranking, its exhaustive
score as a fraction of the best's, and its level fits, episodes and wall time as
fractions of exhaustive's.  Greedy evaluates at most 31 of the 120 orders at n = 5 (its
budget); building the order costs 11 of them and the first hill-climbing sweep one or
more, so greedy spends about 10 % of exhaustive's episodes; screened (top 3) spends 3
orders' worth.

Goal: greedy or screened finds the best order (or a statistical tie) in at least 90 % of
the seeds with at most 10 % of exhaustive's episodes.

    python benchmarks/bench_search.py [--seeds 0,1,2] [--episodes 10] [--cap 30]
        [--level NAME] [--seconds 30] [--jobs 2] [--top 3] [--lam auto]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from prioctl.ordering import order_text, search
from prioctl.recorder import record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--cap", type=int, default=30)
    ap.add_argument("--level", default="harsh")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--top", type=int, default=3)
    ap.add_argument("--lam", default="auto")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = ap.parse_args()
    lam: float | str = a.lam if a.lam == "auto" else float(a.lam)
    seeds = [int(s) for s in a.seeds.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            demos = Path(tmp) / f"demos{seed}.h5"
            t = time.perf_counter()
            record(demos, preset="bouncing5", seconds=a.seconds, seed=seed, progress=False)
            print(f"seed {seed}: recorded in {time.perf_counter() - t:.0f} s", file=sys.stderr)
            common = {
                "lam": lam,
                "folds": a.folds,
                "seed": seed,  # seeds the fits and the episodes
                "episodes": a.episodes,
                "cap": a.cap,
                "level": a.level,
                "jobs": a.jobs,
                "progress": sys.stderr.isatty(),
            }
            ex = search(demos, "exhaustive", **common)  # type: ignore[arg-type]
            score = {o.order: o for o in ex.orders}
            best = ex.best
            ranking = [o.order for o in ex.evaluated]
            others = [o for o in ex.evaluated if o is not best]
            tied_share = sum(ex.tied_with_best(o) for o in others) / max(len(others), 1)
            lo, hi = best.ci95
            print(
                f"seed {seed}: exhaustive best {order_text(best.order)} {best.mean:.1f} "
                f"[{lo:.1f}, {hi:.1f}]; {ex.level_fits} level fits "
                f"(uncached {ex.level_fits_uncached}), {ex.episodes_spent} episodes, "
                f"{ex.wall_time:.0f} s",
                file=sys.stderr,
            )
            row = {"seed": seed, "exhaustive": ex.to_dict(), "strategies": {}}
            for strategy in ("greedy", "screened"):
                kw = {"top": a.top} if strategy == "screened" else {}
                r = search(demos, strategy, **common, **kw)  # type: ignore[arg-type]
                pick = r.best.order
                truth = score[pick]
                found = pick == best.order
                tie = ex.tied_with_best(truth)
                row["strategies"][strategy] = {
                    "pick": order_text(pick),
                    "found": found,
                    "tied": tie,
                    "score_fraction": truth.mean / best.mean if best.mean else float("nan"),
                    "level_fits_fraction": (r.level_fits + r.cv_level_fits)
                    / (ex.level_fits + ex.cv_level_fits),
                    "episodes_fraction": r.episodes_spent / ex.episodes_spent,
                    "wall_fraction": r.wall_time / ex.wall_time,
                    "orders_evaluated": len(r.evaluated),
                    "rank": ranking.index(pick) + 1,
                    "tied_share": tied_share,
                }
                s = row["strategies"][strategy]
                print(
                    f"seed {seed}: {strategy:<8} picks {s['pick']} (exhaustive score "
                    f"{truth.mean:.1f}, {s['score_fraction']:.2f} of the best; "
                    f"{'the best' if found else ('tied' if tie else 'not tied')}, rank "
                    f"{s['rank']} of {len(ranking)}; {tied_share:.0%} of the other orders are "
                    "tied with the best); "
                    f"fits {s['level_fits_fraction']:.2f}, episodes "
                    f"{s['episodes_fraction']:.3f}, wall {s['wall_fraction']:.2f} of exhaustive",
                    file=sys.stderr,
                )
            rows.append(row)
    print(f"\nbouncing5, {len(seeds)} seeds, {a.episodes} episodes, cap {a.cap}, level {a.level}")
    print(
        "| strategy | best or tied | best | rank (median) | orders tied with the best "
        "(median) | score / best (median) | fits | episodes | wall |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for strategy in ("greedy", "screened"):
        ss = [r["strategies"][strategy] for r in rows]
        ok = sum(s["found"] or s["tied"] for s in ss)
        med = statistics.median
        print(
            f"| {strategy} | {ok}/{len(ss)} | {sum(s['found'] for s in ss)}/{len(ss)} | "
            f"{med(s['rank'] for s in ss):g} | {med(s['tied_share'] for s in ss):.0%} | "
            f"{med(s['score_fraction'] for s in ss):.2f} | "
            f"{med(s['level_fits_fraction'] for s in ss):.2f} | "
            f"{med(s['episodes_fraction'] for s in ss):.3f} | "
            f"{med(s['wall_fraction'] for s in ss):.2f} |"
        )
    print(
        "(fractions of exhaustive's, medians over seeds; goal: best or tied in ≥ 90 % of "
        "seeds with ≤ 0.10 of the episodes)"
    )
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1, ensure_ascii=False))


if __name__ == "__main__":
    main()
