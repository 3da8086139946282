"""Worked example 5: exhaustive against greedy ordering search.

Runs ``prioctl.search`` twice on one recording, once over every order (``exhaustive``) and
once with ``greedy`` (build the order from the top, then adjacent-swap hill climbing; see
:mod:`prioctl.ordering`), with a fixed λ, the same fits and the same episodes.  Prints both
results and what greedy saved.

    python docs/examples/search.py [--quick] [--preset bouncing5] [--level harsh] [--seed 0]

The full run uses the five-primitive preset ``bouncing5`` (120 orders); ``--quick`` the
three-primitive ``bouncing`` (6 orders, where greedy can save little).

What the page claims, asserted at the end:

- every order greedy evaluated got exactly the score exhaustive gave it (common random
  numbers: episode k is the same for every order, and a fitted level depends only on its
  primitive and the ones below it, so both searches fit the same laws);
- greedy's pick is exhaustive's best order or one the paired test on the same episodes
  (Holm-corrected over every order's comparison with the best) does not separate from it,
  and greedy evaluated at most its stated budget of orders;
- sharing fitted levels between orders with the same bottom made exhaustive fit fewer
  levels than fitting each order from scratch would.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import prioctl
from prioctl.ordering import greedy_budget, order_text


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="three primitives, few episodes")
    ap.add_argument("--preset", default=None, help="default bouncing5 (bouncing with --quick)")
    ap.add_argument("--level", default="harsh", help="level of difficulty (default harsh)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the recording and the episodes")
    a = ap.parse_args(argv)
    if a.quick:
        preset, seconds, episodes, cap = a.preset or "bouncing", 10.0, 3, 10
    else:
        preset, seconds, episodes, cap = a.preset or "bouncing5", 30.0, 6, 20
    with tempfile.TemporaryDirectory() as tmp:
        demos = prioctl.record(Path(tmp) / "d.h5", preset=preset, seconds=seconds, seed=a.seed)
        common = {
            "lam": 100.0,  # fixed: no cross-validation, so the example stays short
            "level": a.level,
            "episodes": episodes,
            "cap": cap,
            "seed": a.seed,
            "jobs": 2,
        }
        ex = prioctl.search(demos, "exhaustive", **common)
        gr = prioctl.search(demos, "greedy", **common)

    n = len(ex.best.order)
    score = {o.order: o for o in ex.evaluated}
    print(f"preset {preset}: {n} primitives, {len(ex.evaluated)} orders, level {a.level}")
    print("exhaustive, the five best:")
    for o in ex.evaluated[:5]:
        lo, hi = o.ci95
        print(f"  {order_text(o.order):<40} {o.mean:5.1f} [{lo:.1f}, {hi:.1f}]")
    best, pick = ex.best, gr.best
    c = ex.comparison(score[pick.order])
    separated = c is not None and c.p_holm < 0.05
    rank = [o.order for o in ex.evaluated].index(pick.order) + 1
    verdict = (
        "the best"
        if pick.order == best.order
        else ("separated from the best" if separated else "not separated from the best")
    )
    print(
        f"greedy picks {order_text(pick.order)}: {pick.mean:.1f} hits, rank {rank} of "
        f"{len(ex.evaluated)} ({verdict})"
    )
    print(
        f"cost: greedy evaluated {len(gr.evaluated)} orders (budget {greedy_budget(n)}), "
        f"{gr.episodes_spent} episodes ({gr.episodes_spent / ex.episodes_spent:.0%} of "
        f"exhaustive's {ex.episodes_spent}), {gr.level_fits} level fits against "
        f"{ex.level_fits} ({ex.level_fits_uncached} without sharing levels); wall "
        f"{gr.wall_time:.0f} s against {ex.wall_time:.0f} s"
    )

    for o in gr.evaluated:
        assert score[o.order].hits == o.hits, order_text(o.order)
    assert pick.order == best.order or not separated
    assert len(gr.evaluated) <= greedy_budget(n)
    assert ex.level_fits < ex.level_fits_uncached
    return {
        "rank": float(rank),
        "orders": float(len(ex.evaluated)),
        "greedy_orders": float(len(gr.evaluated)),
        "episodes_fraction": gr.episodes_spent / ex.episodes_spent,
    }


if __name__ == "__main__":
    main()
