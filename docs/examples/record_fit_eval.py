"""Worked example 1: record → fit → eval one priority order from Python.

Records teacher demonstrations of the three primitives of the default preset, fits the
paper's best order (hit ⪰ move ⪰ orient) by Algorithm 1 with λ chosen by held-out error,
prints the law's held-out task-space errors (offline, a diagnostic) and then scores it in
closed loop against the analytic teacher on the same seeded episodes (the result).

    python docs/examples/record_fit_eval.py [--quick] [--seed 0] [--out DIR]

What the page claims, asserted at the end: the learned law keeps the ball up about as well
as the teacher it learned from at the default level (`calm`): its mean hits are at least
80 % of the teacher's on the same episodes; its closed-loop task-space error (relative
RMS of J u + J̇q̇ − ẍ over every tick) is below 0.75 for each primitive and below 0.5 on
average, where the teacher scores 0 and the null-space control alone (u₀, which ignores
the tasks) scores 1.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import prioctl


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a shorter recording, fewer episodes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the recording and the fit")
    ap.add_argument("--out", type=Path, default=None, help="keep the files here")
    a = ap.parse_args(argv)
    seconds, episodes, cap = (10.0, 4, 20) if a.quick else (30.0, 20, 100)

    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)

        # 1. record: 'seconds' of teacher demonstrations per primitive (DMP variants with
        #    random goals, the other primitives held, null-space exploration noise)
        demos = prioctl.record(out / "demos.h5", seconds=seconds, seed=a.seed, force=True)
        print(f"recorded {demos.name}: {seconds:g} s per primitive")

        # 2. fit: Algorithm 1 for one order, highest priority first; λ by k-fold held-out
        #    joint-space error (the default rule)
        law = prioctl.fit_law(demos, "hit,move,orient", seed=a.seed)
        print(f"fitted {','.join(law.order)}: lam = {law.meta['lam']:g} ({law.meta['rule']} rule)")
        for line in law.meta["diagnostics"].lines():
            print("  " + line)
        path = law.save(out / "law.h5")

        # 3. eval: the same episodes (same seed) for the law and the teacher
        res = prioctl.evaluate(path, episodes=episodes, cap=cap, seed=1000, jobs=2)
        ref = prioctl.evaluate(oracle=True, episodes=episodes, cap=cap, seed=1000, jobs=2)

    print(f"\n{'controller':<22} {'hits (of ' + str(cap) + ')':>12} {'95 % interval':>16}")
    for name, r in (("law hit⪰move⪰orient", res), ("teacher (oracle)", ref)):
        lo, hi = r.interval()
        print(f"{name:<22} {r.mean:>12.1f} {f'[{lo:.1f}, {hi:.1f}]':>16}")
    err = res.task_error()
    print(
        "\nclosed-loop task-space error of the law: "
        + ", ".join(f"{k} {v:.3f}" for k, v in err.items())
    )

    assert res.mean >= 0.8 * ref.mean, (res.mean, ref.mean)
    for name in ("hit", "move", "orient"):
        assert err[name] < 0.75, (name, err[name])
    assert err["mean"] < 0.5, err
    return {"law": res.mean, "oracle": ref.mean, **{f"error_{k}": v for k, v in err.items()}}


if __name__ == "__main__":
    main()
