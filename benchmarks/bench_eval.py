"""Evaluation speed: ball-bouncing episodes against raw MuJoCo stepping of the same scene.

Anchor: raw MuJoCo stepping (``mj_step``) of the same scene for the same simulated time
(the robot at q₀, the ball dropped on the racket), measured in the same run, repeat by
repeat, interleaved with the episodes so that drifts in machine load hit both alike.

Measured, on one core, for each controller: ``BouncingEpisode.run`` over seeded episodes
(cap 30 at the default level), simulated seconds per wall second, and the ratio raw / wall
(1.0: the episode costs what its physics costs):

- the linear law (the single model fitted on the default recording, λ = 1e-6: it keeps
  the ball bouncing, so episodes run long), on the fast path and on the reference path
  (``fast=False``: every function called on its own, the path the fast one is tested
  against);
- a Nyström kernel law with 3 × 2000 landmarks (``--components``), fitted on the same
  recording (λ = 1);
- the analytic teacher (oracle) on the fast path.

Then an upper bound on what stepping several episodes in lockstep could save: the share of a
fast tick spent in the calls that lockstep would batch (the DMP's desired acceleration, the
law's command, the guard and torque kernel, the DMP step), against the tick's total; and
the wall time of a 20-episode evaluation (cap 100) with ``--jobs 2``.

Goals: linear law ≥ 0.6 of raw MuJoCo; the Nyström law ≥ 0.4.  Medians over ``--repeats``;
the ratio is also given in thread CPU time (less sensitive to other processes).

    python benchmarks/bench_eval.py [--cap 30] [--episodes 3] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
import timeit
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import mujoco
import numpy as np

from prioctl.evaluation import evaluate
from prioctl.io.laws import load_law
from prioctl.laws.fit import fit_law
from prioctl.preset import load_preset
from prioctl.recorder import record
from prioctl.sim.bouncing import BouncingEpisode, Controller, LawController, OracleController


def _play(
    ep: BouncingEpisode, ctrl: Controller, episodes: int, cap: int, fast: bool | None
) -> tuple[float, float, float, list[int]]:
    """Simulated time, wall and thread CPU time of ``episodes`` episodes, and their hits."""
    sim_t = 0.0
    hits = []
    w0, c0 = time.perf_counter(), time.thread_time()
    for k in range(episodes):
        r = ep.run(ctrl, seed=0, episode=k, cap=cap, fast=fast)
        sim_t += r.duration
        hits.append(r.hits)
    return sim_t, time.perf_counter() - w0, time.thread_time() - c0, hits


def _raw(ep: BouncingEpisode, sim_t: float) -> tuple[float, float]:
    """Wall and thread CPU time of raw stepping for ``sim_t`` simulated seconds."""
    p = ep.preset
    ep.sim.reset(p.q0, ball_pos=ep.strategy.target)
    n = round(sim_t / p.physics_timestep)
    w0, c0 = time.perf_counter(), time.thread_time()
    mujoco.mj_step(ep.sim.model, ep.sim.data, n)
    return time.perf_counter() - w0, time.thread_time() - c0


def _lockstep_bound(ep: BouncingEpisode, ctrl: LawController, tick_us: float) -> None:
    """The calls of a fast tick that lockstep would batch, timed alone at one state."""
    core = ep._fast_tick(ctrl)
    assert core is not None
    ep.run(ctrl, seed=0, episode=0, cap=1)
    st = core.observe()
    runner = ep._start(st, None, 0.0)
    desired, buf, kp, kd, xdd, index, v = core._desired
    q, qd = core.q, core.qd
    theta = core._theta
    send = core._send
    tau = np.zeros(ep.robot.nv)
    scratch_ctrl = np.zeros_like(ep.sim.data.ctrl)
    calls = {
        "desired acceleration": lambda: desired(
            buf, runner._y, runner._k, kp, kd, xdd, index, v, q, qd
        ),
        "law command (v θ)": lambda: v @ theta,
        "guard, task error, torque": lambda: send[0](send[1], core.u, *send[2:], tau, scratch_ctrl),
        "DMP step": lambda: runner.step_in_place(0.002),
    }
    total = 0.0
    for name, fn in calls.items():
        us = min(timeit.repeat(fn, number=5000, repeat=5)) / 5000 * 1e6
        total += us
        print(f"    {name:28s} {us:6.2f} us")
    print(
        f"  lockstep bound: these calls are {total:.1f} us of a {tick_us:.1f} us tick "
        f"({100 * total / tick_us:.0f} %); stepping B episodes together shares at most their "
        f"dispatch, so it saves less than {100 * total / tick_us:.0f} % for any B: not built"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cap", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--components", type=int, default=2000)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    preset = load_preset("bouncing")
    print(f"MuJoCo {mujoco.__version__}; one core; {args.episodes} episodes x cap {args.cap}")
    with tempfile.TemporaryDirectory() as tmp:
        demos = Path(tmp) / "demos.h5"
        record(demos, progress=False)
        law_path = fit_law(demos, single=True, lam=1e-6).save(Path(tmp) / "single.h5")
        t0 = time.perf_counter()
        nys = fit_law(demos, model="kernel", approx="nystroem", components=args.components, lam=1.0)
        print(f"Nystroem law fitted in {time.perf_counter() - t0:.0f} s")
        ep = BouncingEpisode(preset)
        linear = LawController(load_law(law_path), ep.stack)
        runs: dict[str, tuple[Controller, bool | None, str]] = {
            "linear law, fast path": (linear, None, "  (goal >= 0.6)"),
            "linear law, reference path": (linear, False, ""),
            f"Nystroem law 3 x {args.components}, fast path": (
                LawController(nys, ep.stack),
                None,
                "  (goal >= 0.4)",
            ),
            "oracle (analytic teacher), fast path": (OracleController(preset, ep.stack), None, ""),
        }
        for ctrl, fast, _ in runs.values():  # compile and warm up
            ep.run(ctrl, seed=0, episode=0, cap=1, fast=fast)
        stats: dict[str, list[tuple[float, float, float]]] = {name: [] for name in runs}
        hits: dict[str, list[int]] = {}
        for _ in range(args.repeats):
            for name, (ctrl, fast, _) in runs.items():
                sim_t, wall, cpu, h = _play(ep, ctrl, args.episodes, args.cap, fast)
                raw_wall, raw_cpu = _raw(ep, sim_t)
                stats[name].append((sim_t / wall, raw_wall / wall, raw_cpu / cpu))
                hits[name] = h
        tick_us = 0.0
        for name, (_, _, goal) in runs.items():
            speed = statistics.median(s[0] for s in stats[name])
            ratio = statistics.median(s[1] for s in stats[name])
            cpu = statistics.median(s[2] for s in stats[name])
            if name == "linear law, fast path":
                tick_us = 1e6 / (speed * preset.control_rate)
            print(
                f"  {name:38s} {speed:6.1f}x real time; raw / wall {ratio:.3f} "
                f"(CPU time {cpu:.3f}){goal}; hits {hits[name]}"
            )
        _lockstep_bound(ep, linear, tick_us)
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
        t0 = time.perf_counter()
        res = evaluate(law_path, episodes=20, cap=100, jobs=2, progress=False)
        wall20 = time.perf_counter() - t0
        print(
            f"20-episode evaluation, cap 100, --jobs 2: {wall20:.1f} s wall; "
            f"{res.mean:.1f} ± {res.std:.1f} hits"
        )


if __name__ == "__main__":
    main()
