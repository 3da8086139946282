"""Control cost against physics cost in the bouncing scene (issue 2's benchmark).

Anchor: raw MuJoCo stepping of the same scene from the same state (robot at q0 with constant
gravity-compensation torques, the ball dropped on the racket), measured in the same run.
Measured: the 500 Hz loop with the analytic teacher in it (task-site kinematics, three
prioritized tasks, null-space control, exploration, computed torque with clipping), and the
same loop with the three primitives' DMPs stepping as well (what `record` will run).

Prints simulated seconds per wall second for each and the ratio loop / raw (median of
repeats).  Goal: teacher loop / raw ≥ 0.5, i.e. control costs no more than physics.

    python benchmarks/bench_control_loop.py [--seconds 2] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco
import numpy as np

from prioctl.preset import load_preset
from prioctl.primitives import Primitive
from prioctl.sim import Simulation
from prioctl.tasks import TaskStack
from prioctl.teacher import PrioritizedTeacher, SmoothNoise, nullspace_control


def _reset(sim: Simulation, q0: np.ndarray) -> None:
    top = sim.robot.site_pose(q0)[0]
    sim.reset(q0, ball_pos=top + np.array([0.0, 0.0, 0.3]), ball_vel=np.zeros(3))


def raw_rate(sim: Simulation, q0: np.ndarray, seconds: float) -> float:
    _reset(sim, q0)
    sim.data.ctrl[sim.actuator_index] = sim.robot.inverse_dynamics(q0, np.zeros(7), np.zeros(7))
    n = round(seconds / sim.model.opt.timestep)
    t0 = time.perf_counter()
    mujoco.mj_step(sim.model, sim.data, n)  # raw stepping, no Python in the loop
    wall = time.perf_counter() - t0
    return seconds / wall


def loop_rate(sim: Simulation, preset, seconds: float, *, with_dmps: bool) -> float:  # type: ignore[no-untyped-def]
    robot = sim.robot
    q0 = preset.q0
    _reset(sim, q0)
    stack = TaskStack([p.task for p in preset.primitives.values()])
    teacher = PrioritizedTeacher("identity")
    noise = SmoothNoise(7, 0.5, np.random.default_rng(0))
    prims = [Primitive.from_preset(preset, n) for n in preset.primitive_names]
    st = stack.evaluate_kinematics(robot.site_kinematics(sim.q, sim.qd))
    goal = st.x.copy()
    runners = [
        p.start(st.x[sl], st.x[sl], duration=1.0) for p, sl in zip(prims, stack.slices, strict=True)
    ]
    kp, kd = 400.0, 40.0
    dt = sim.control_dt
    n = round(seconds / dt)
    xi = noise(np.arange(n) * dt)  # (n, 7), sampled at once as `record` does
    t0 = time.perf_counter()
    for k in range(n):
        q, qd = sim.q, sim.qd
        st = stack.evaluate_kinematics(robot.site_kinematics(q, qd))
        if with_dmps:
            xdd = np.concatenate(
                [
                    r.desired_acceleration(st.x[sl], st.xd[sl], kp, kd)
                    for r, sl in zip(runners, stack.slices, strict=True)
                ]
            )
            for r in runners:
                r.step(dt)
        else:
            xdd = kp * (goal - st.x) - kd * st.xd
        u0 = nullspace_control(q, qd, q0, preset.kp_null, preset.kd_null)
        u = teacher.solve_stacked(st.jacobian, xdd - st.drift, stack.sizes, u0, exploration=xi[k])
        sim.step(u, q, qd)
    wall = time.perf_counter() - t0
    return seconds / wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    preset = load_preset("bouncing")
    sim = Simulation(preset)
    raw, teach, rec = [], [], []
    for _ in range(args.repeats):  # interleaved, so drifts in machine load hit all alike
        raw.append(raw_rate(sim, preset.q0, args.seconds))
        teach.append(loop_rate(sim, preset, args.seconds, with_dmps=False))
        rec.append(loop_rate(sim, preset, args.seconds, with_dmps=True))
    r, t, d = (statistics.median(x) for x in (raw, teach, rec))
    steps = 1.0 / preset.physics_timestep
    print(
        f"scene {preset.scene_path.name}: physics dt {preset.physics_timestep * 1e3:g} ms, "
        f"control {preset.control_rate:g} Hz, {args.repeats} repeats x {args.seconds:g} s"
    )
    print(f"raw MuJoCo stepping      {r:8.1f} sim-s/wall-s  ({r * steps / 1e3:.0f} k steps/s)")
    print(
        f"500 Hz loop + teacher    {t:8.1f} sim-s/wall-s  ratio to raw {t / r:.2f}  (goal >= 0.5)"
    )
    print(f"  ... + 3 DMPs (record)  {d:8.1f} sim-s/wall-s  ratio to raw {d / r:.2f}")
    tick = 1e6 / (preset.control_rate * t)
    print(
        f"per control tick: {tick:.1f} us with teacher, of which physics "
        f"{1e6 / (preset.control_rate * r):.1f} us"
    )


if __name__ == "__main__":
    main()
