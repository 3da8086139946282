"""Evaluation speed (issue 5's benchmark).

1. Simulated seconds per wall second of ball-bouncing episodes on one core, for a linear
   law (the single model fitted on the default recording: it keeps the ball bouncing, so
   episodes run long) and for a kernel law with 15 000 support points per level (its
   control() is evaluated every tick with random coefficients of the right shapes, since
   its cost depends on the shapes only, while the oracle's command drives the robot so
   that the episode runs as long as the linear one); anchor: raw MuJoCo stepping of the
   same scene for the same simulated time, measured in the same run.
2. Wall time of a 20-episode evaluation (cap 100) of the linear law with --jobs 2.

Goals: ≥ 20× real time on one core with the linear law; the 20-episode evaluation under
30 s on 2 cores.

    python benchmarks/bench_eval.py [--cap 30] [--episodes 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import mujoco
import numpy as np

from prioctl.evaluation import evaluate
from prioctl.laws.fit import fit_law
from prioctl.preset import load_preset
from prioctl.recorder import record
from prioctl.sim.bouncing import BouncingEpisode, LawController, OracleController

sys.path.insert(0, str(Path(__file__).parent))
from bench_control_latency import _law


class KernelCostOracle:
    """The oracle's command, after paying for a kernel law's control() on the same state."""

    def __init__(self, oracle: OracleController, law: object) -> None:
        self.oracle = oracle
        self.law = law

    def __call__(self, q, qd, xdd, tasks):  # type: ignore[no-untyped-def]
        self.law.control_vector(q, qd, xdd)  # type: ignore[attr-defined]
        return self.oracle(q, qd, xdd, tasks)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cap", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--support", type=int, default=15000)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    preset = load_preset("bouncing")
    with tempfile.TemporaryDirectory() as tmp:
        demos = Path(tmp) / "demos.h5"
        record(demos, progress=False)
        law_path = fit_law(demos, single=True, lam=1e-6).save(Path(tmp) / "single.h5")
        ep = BouncingEpisode(preset)
        from prioctl.io.laws import load_law

        runs = {
            "linear law (single model)": LawController(load_law(law_path), ep.stack),
            f"kernel law cost, 3 x {args.support} support": KernelCostOracle(
                OracleController(preset, ep.stack),
                _law("kernel", args.support, np.random.default_rng(0)),
            ),
            "oracle (analytic teacher)": OracleController(preset, ep.stack),
        }
        print(f"one core, {args.episodes} episodes x cap {args.cap}:")
        for name, ctrl in runs.items():
            sim_t = wall = 0.0
            hits = []
            for k in range(args.episodes):
                t0 = time.perf_counter()
                r = ep.run(ctrl, seed=0, episode=k, cap=args.cap)
                wall += time.perf_counter() - t0
                sim_t += r.duration
                hits.append(r.hits)
            # anchor: raw stepping of the same scene for the same simulated time
            ep.sim.reset(preset.q0, ball_pos=ep.strategy.target)
            t0 = time.perf_counter()
            mujoco.mj_step(ep.sim.model, ep.sim.data, round(sim_t / preset.physics_timestep))
            raw = time.perf_counter() - t0
            goal = "  (goal >= 20x)" if name.startswith("linear") else ""
            print(
                f"  {name:42s} {sim_t / wall:6.1f}x real time{goal}; raw MuJoCo "
                f"{sim_t / raw:6.1f}x; ratio {raw / wall:.3f}; hits {hits}"
            )
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
        t0 = time.perf_counter()
        res = evaluate(law_path, episodes=20, cap=100, jobs=2, progress=False)
        wall20 = time.perf_counter() - t0
        print(
            f"20-episode evaluation, cap 100, --jobs 2: {wall20:.1f} s wall (goal < 30 s); "
            f"{res.mean:.1f} ± {res.std:.1f} hits"
        )


if __name__ == "__main__":
    main()
