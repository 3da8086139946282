"""Recording speed.

Times the default recording (every primitive of the preset, the preset's 30 s each at
500 Hz) pinned to one core, as simulated seconds per wall second, against the anchor: raw
MuJoCo stepping of the same scene for the same simulated time, measured in the same run.
Goal: the default recording (3 × 30 s) in under 15 s of wall time on one core.

    python benchmarks/bench_record.py [--seconds 30] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco
import numpy as np

from prioctl.preset import load_preset
from prioctl.recorder import record
from prioctl.sim import Simulation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=None, help="per primitive (default: preset)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    preset = load_preset("bouncing")
    seconds = preset.record.seconds if args.seconds is None else args.seconds
    total_sim = seconds * len(preset.primitive_names)
    sim = Simulation(preset)
    walls, raws = [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demos.h5"
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            record(out, seconds=seconds, force=True, progress=False)
            walls.append(time.perf_counter() - t0)
            size = out.stat().st_size
            sim.reset(preset.q0, ball_pos=np.array([5.0, 5.0, -0.5]))
            sim.data.ctrl[sim.actuator_index] = sim.robot.inverse_dynamics(
                preset.q0, np.zeros(7), np.zeros(7)
            )
            n = round(total_sim / preset.physics_timestep)
            t0 = time.perf_counter()
            mujoco.mj_step(sim.model, sim.data, n)
            raws.append(time.perf_counter() - t0)
    wall, raw = statistics.median(walls), statistics.median(raws)
    print(
        f"default recording: {len(preset.primitive_names)} primitives x {seconds:g} s at "
        f"{preset.control_rate:g} Hz, one core, {args.repeats} repeats (median)"
    )
    print(
        f"recording      {wall:6.2f} s wall  {total_sim / wall:6.1f} sim-s/wall-s  "
        f"(goal: < 15 s)  file {size / 1e6:.1f} MB"
    )
    print(f"raw MuJoCo     {raw:6.2f} s wall  {total_sim / raw:6.1f} sim-s/wall-s")
    print(f"ratio recording / raw stepping speed: {raw / wall:.3f}")


if __name__ == "__main__":
    main()
