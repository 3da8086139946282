"""Worked example 3: bring your own robot and task spaces through a preset.

The shipped preset ``planar4`` (``data/planar4.toml``) declares a planar 4-link arm
(``data/planar4.xml``, one MJCF file for MuJoCo and Pinocchio) with two one-dimensional
primitives: ``height`` (the tip's z) and ``reach`` (the tip's x), 2 task dimensions on 4
joints.  There is no ball, so instead of hits the laws are scored by tracking error: run
in closed loop on seeded random goal sequences of the preset's DMPs (both primitives
moving at once), how far the tip lags the DMPs' desired positions, and how far the
commanded task acceleration J u + J̇q̇ is from the desired ẍ.

This script records demonstrations, fits both priority orders (``height,reach`` and
``reach,height``), tracks both laws and the analytic teacher on the same episodes, and
prints the table.

    python docs/examples/own_robot.py [--quick] [--seed 0] [--out DIR]

What the page claims, asserted at the end (held at seeds 0-9 full and 0-15 --quick):

- the teacher tracks to within 0.1 mm, and its commands meet the desired task
  accelerations exactly (below 1e-9 m/s²);
- both learned laws track each task to within 3 mm RMS (the goals move over ±100 mm),
  with no clipped torque;
- the order matters, and ``reach,height`` is the better one: it tracks *both* tasks
  better than ``height,reach`` (mean position error over the same episodes), and its
  position errors are within 50× the teacher's (11-32× measured);
- so ``reach`` is tracked better at the top than at the bottom; ``height`` is not
  (it is tracked better below ``reach`` than at the top; printed, not asserted): a
  priority order is not a promise about each task's error, it is a different fit.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import prioctl

ORDERS = ("height,reach", "reach,height")
TASKS = ("height", "reach")


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a shorter recording, fewer episodes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the recording and the episodes")
    ap.add_argument("--out", type=Path, default=None, help="keep the files here")
    a = ap.parse_args(argv)
    seconds, episodes, length = (10.0, 6, 5.0) if a.quick else (20.0, 20, 10.0)

    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        # 1. record: the analytic teacher demonstrates each primitive ('seconds' of DMP
        #    variants with random goals, the other primitive held at its q0 value)
        demos = prioctl.record(
            out / "demos.h5", preset="planar4", seconds=seconds, seed=a.seed, force=True
        )
        print(f"recorded {demos.name}: planar4, {seconds:g} s per primitive, seed {a.seed}")

        # 2. fit both orders (Algorithm 1, λ by held-out error), print the held-out diagnostics
        laws = {}
        for order in ORDERS:
            law = prioctl.fit_law(demos, order, seed=a.seed)
            laws[order] = law.save(out / f"law_{order.replace(',', '_')}.h5")
            print(f"\nfitted {' ⪰ '.join(law.order)}: lam = {law.meta['lam']:g}")
            print("  held-out task-space error |J du + Jdot qd - xdd| / |xdd| (relative):")
            for line in law.meta["diagnostics"].lines():
                print("    " + line)

        # 3. track: the same seeded goal sequences for both laws and the teacher
        kw = {"episodes": episodes, "seconds": length, "seed": 1000 + a.seed}
        res = {order: prioctl.track(path, **kw) for order, path in laws.items()}
        ref = prioctl.track(oracle=True, preset="planar4", **kw)

    head = f"tracking: {episodes} episodes x {length:g} s, both primitives moving"
    print(f"\n{head} (seed {kw['seed']})")
    cols = ("controller", "task", "RMS(x_dmp - x) [mm]", "RMS(J u + Jdot qd - xdd) [m/s²]")
    print(f"{cols[0]:<20} {cols[1]:<7} {cols[2]:>24}  {cols[3]:>32}  {'relative':>8}")
    rows = [(f"law {o.replace(',', ' ⪰ ')}", r) for o, r in res.items()] + [("teacher", ref)]
    for name, r in rows:
        for task in TASKS:
            t = r.tasks[task]
            lo, hi = t.interval("position")
            alo, ahi = t.interval("acceleration")
            pos = f"{1e3 * t.mean():.3f} [{1e3 * lo:.3f}, {1e3 * hi:.3f}]"
            acc = f"{t.mean('acceleration'):.3g} [{alo:.2g}, {ahi:.2g}]"
            print(f"{name:<20} {task:<7} {pos:>24}  {acc:>32}  {t.mean('relative'):>8.3f}")
    print("(means over episodes, 95 % bootstrap intervals; relative: RMS(J u + Jdot qd - xdd)")
    print(" / RMS(xdd), the closed-loop task-space error of prioctl eval)")

    pos = {(o, t): res[o].tasks[t].mean() for o in ORDERS for t in TASKS}
    teacher = {t: ref.tasks[t].mean() for t in TASKS}
    best = "reach,height"
    ratio = {t: pos[(best, t)] / teacher[t] for t in TASKS}
    print(
        f"\n{best.replace(',', ' ⪰ ')} against the teacher: "
        + ", ".join(f"{t} {ratio[t]:.0f}x" for t in TASKS)
    )

    for t in TASKS:
        assert teacher[t] < 1e-4, (t, teacher[t])
        assert ref.tasks[t].mean("acceleration") < 1e-9, t
        for o in ORDERS:
            assert pos[(o, t)] < 3e-3, (o, t, pos[(o, t)])
        assert pos[(best, t)] < pos[("height,reach", t)], (t, pos)
        assert ratio[t] < 50.0, (t, ratio[t])
    for r in res.values():
        assert sum(r.clipped) == 0, r.clipped
    rel = {f"{o}:{t}:relative": res[o].tasks[t].mean("relative") for o in ORDERS for t in TASKS}
    return (
        {f"{o}:{t}": v for (o, t), v in pos.items()}
        | {f"teacher:{t}": teacher[t] for t in TASKS}
        | rel
    )


if __name__ == "__main__":
    main()
