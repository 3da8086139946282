"""Control cost against physics cost in the bouncing scene.

Anchor: raw MuJoCo stepping of the same scene from the same state (robot at q0 with constant
gravity-compensation torques, the ball dropped on the racket), measured in the same run.
Measured: the 500 Hz loop with the analytic teacher in it (task-site kinematics, three
prioritized tasks, null-space control, exploration, computed torque with clipping) as
``record`` runs it (:class:`prioctl.teacher.TeacherLoop`: one Pinocchio forward pass, one
compiled kernel for the task rows, one for u₀ and the prioritized solve, RNEA and one for
clipping per tick), the same loop with the three primitives' DMPs stepping as well (what
``record`` runs), and, as the before, the same teacher loop through the per-call API
(``evaluate_kinematics(site_kinematics(q, q̇))``, ``nullspace_control``, ``solve_stacked``,
``Simulation.step``), whose commands the fast loop must reproduce to the bit (checked first).

All are interleaved repeat by repeat, so that drifts in machine load hit all alike.  Prints
simulated seconds per wall second for each (median of repeats), the ratio loop / raw of the
medians, the median of the per-repeat ratios, and the same ratio in thread CPU time (less
sensitive to other processes on a shared machine).  Goal: teacher loop / raw ≥ 0.5, i.e.
control costs no more than physics.

    python benchmarks/bench_control_loop.py [--seconds 2] [--repeats 11] [--no-reference]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco
import numpy as np

from prioctl.preset import Preset, load_preset
from prioctl.primitives import Primitive
from prioctl.sim import Simulation
from prioctl.tasks import TaskStack
from prioctl.teacher import PrioritizedTeacher, SmoothNoise, TeacherLoop, nullspace_control

GOAL = 0.5
KP, KD = 400.0, 40.0  # task-space PD towards the start pose (the loop without DMPs)


def _reset(sim: Simulation, q0: np.ndarray) -> None:
    top = sim.robot.site_pose(q0)[0]
    sim.reset(q0, ball_pos=top + np.array([0.0, 0.0, 0.3]), ball_vel=np.zeros(3))


def raw_run(sim: Simulation, preset: Preset, seconds: float) -> Callable[[], None]:
    """Raw stepping, no Python in the loop."""
    q0 = preset.q0
    _reset(sim, q0)
    sim.data.ctrl[sim.actuator_index] = sim.robot.inverse_dynamics(q0, np.zeros(7), np.zeros(7))
    n = round(seconds / sim.model.opt.timestep)

    def run() -> None:
        mujoco.mj_step(sim.model, sim.data, n)

    return run


def _setup(
    sim: Simulation, preset: Preset, seconds: float
) -> tuple[TaskStack, PrioritizedTeacher, np.ndarray, int]:
    _reset(sim, preset.q0)
    stack = TaskStack([p.task for p in preset.primitives.values()])
    teacher = PrioritizedTeacher("identity")
    noise = SmoothNoise(7, 0.5, np.random.default_rng(0))
    n = round(seconds / sim.control_dt)
    xi = noise(np.arange(n) * sim.control_dt)  # (n, 7), sampled at once as `record` does
    return stack, teacher, xi, n


def loop_run(
    sim: Simulation,
    preset: Preset,
    seconds: float,
    *,
    with_dmps: bool,
    trace: list[np.ndarray] | None = None,
) -> Callable[[], None]:
    """The teacher loop as ``record`` runs it (TeacherLoop)."""
    stack, teacher, xi, n = _setup(sim, preset, seconds)
    loop = TeacherLoop(sim, stack, teacher, preset.q0, preset.kp_null, preset.kd_null)
    st = loop.observe()
    goal = st.x.copy()
    prims = [Primitive.from_preset(preset, name) for name in preset.primitive_names]
    runners = [
        p.start(st.x[sl].copy(), st.x[sl].copy(), duration=1.0)
        for p, sl in zip(prims, stack.slices, strict=True)
    ]
    dt = sim.control_dt

    def run() -> None:
        for k in range(n):
            st = loop.observe()
            if with_dmps:
                xdd = np.concatenate(
                    [
                        r.desired_acceleration(st.x[sl], st.xd[sl], KP, KD)
                        for r, sl in zip(runners, stack.slices, strict=True)
                    ]
                )
                for r in runners:
                    r.step(dt)
            else:
                xdd = KP * (goal - st.x) - KD * st.xd
            u = loop.command(xdd, xi[k])
            if trace is not None:
                trace.append(u.copy())
            loop.apply(u)

    return run


def reference_run(
    sim: Simulation, preset: Preset, seconds: float, *, trace: list[np.ndarray] | None = None
) -> Callable[[], None]:
    """The same teacher loop (no DMPs) through the per-call API, as before TeacherLoop."""
    stack, teacher, xi, n = _setup(sim, preset, seconds)
    robot, q0 = sim.robot, preset.q0
    goal = stack.evaluate_kinematics(robot.site_kinematics(sim.q, sim.qd)).x.copy()

    def run() -> None:
        for k in range(n):
            q, qd = sim.q, sim.qd
            st = stack.evaluate_kinematics(robot.site_kinematics(q, qd))
            xdd = KP * (goal - st.x) - KD * st.xd
            u0 = nullspace_control(q, qd, q0, preset.kp_null, preset.kd_null)
            u = teacher.solve_stacked(
                st.jacobian, xdd - st.drift, stack.sizes, u0, exploration=xi[k]
            )
            if trace is not None:
                trace.append(u.copy())
            sim.step(u, q, qd)

    return run


def _timed(run: Callable[[], None]) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.thread_time()
    run()
    return time.perf_counter() - w0, time.thread_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument(
        "--no-reference", action="store_true", help="skip the per-call API loop (the before)"
    )
    args = ap.parse_args()
    preset = load_preset("bouncing")
    sim = Simulation(preset)

    # the fast loop must command what the per-call API commands, to the bit
    fast: list[np.ndarray] = []
    ref: list[np.ndarray] = []
    loop_run(sim, preset, 0.5, with_dmps=False, trace=fast)()
    reference_run(sim, preset, 0.5, trace=ref)()
    identical = len(fast) == len(ref) and all(
        np.array_equal(a, b) for a, b in zip(fast, ref, strict=True)
    )
    worst = max(float(np.abs(a - b).max()) for a, b in zip(fast, ref, strict=True))

    names = ["raw", "teacher", "dmps"] + ([] if args.no_reference else ["reference"])
    makers: dict[str, Callable[[], Callable[[], None]]] = {
        "raw": lambda: raw_run(sim, preset, args.seconds),
        "teacher": lambda: loop_run(sim, preset, args.seconds, with_dmps=False),
        "dmps": lambda: loop_run(sim, preset, args.seconds, with_dmps=True),
        "reference": lambda: reference_run(sim, preset, args.seconds),
    }
    wall: dict[str, list[float]] = {k: [] for k in names}
    cpu: dict[str, list[float]] = {k: [] for k in names}
    for _ in range(args.repeats):  # interleaved, so drifts in machine load hit all alike
        for k in names:
            w, c = _timed(makers[k]())
            wall[k].append(w)
            cpu[k].append(c)

    s = args.seconds
    rate = {k: s / statistics.median(v) for k, v in wall.items()}  # sim-s / wall-s

    def ratio(k: str) -> tuple[float, float, float]:
        of_medians = rate[k] / rate["raw"]
        paired = statistics.median(r / w for r, w in zip(wall["raw"], wall[k], strict=True))
        in_cpu = statistics.median(cpu["raw"]) / statistics.median(cpu[k])
        return of_medians, paired, in_cpu

    steps = 1.0 / preset.physics_timestep
    print(
        f"scene {preset.scene_path.name}: physics dt {preset.physics_timestep * 1e3:g} ms, "
        f"control {preset.control_rate:g} Hz, {args.repeats} repeats x {s:g} s (medians)"
    )
    print(
        f"fast loop commands the per-call API's u to the bit: {identical} "
        f"(max |du| {worst:.1e} over {len(ref)} ticks)"
    )
    r = rate["raw"]
    print(f"raw MuJoCo stepping        {r:8.1f} sim-s/wall-s  ({r * steps / 1e3:.0f} k steps/s)")
    label = {
        "teacher": "500 Hz loop + teacher  ",
        "dmps": "  ... + 3 DMPs (record)",
        "reference": "per-call API (before)  ",
    }
    for k in names[1:]:
        a, p, c = ratio(k)
        print(
            f"{label[k]}    {rate[k]:8.1f} sim-s/wall-s  ratio to raw {a:.3f} "
            f"(per repeat {p:.3f}, CPU time {c:.3f})"
        )
    a, p, c = ratio("teacher")
    each = ", ".join(f"{r / w:.2f}" for r, w in zip(wall["raw"], wall["teacher"], strict=True))
    print(
        f"goal: teacher loop / raw >= {GOAL}: {'met' if a >= GOAL else 'missed'} "
        f"({a:.3f}; per-repeat ratios {each})"
    )
    tick = 1e6 / (preset.control_rate * rate["teacher"])
    print(
        f"per control tick: {tick:.1f} us with teacher, of which physics "
        f"{1e6 / (preset.control_rate * r):.1f} us"
    )


if __name__ == "__main__":
    main()
