"""``record``: demonstrations of each primitive by the analytic teacher, in MuJoCo.

For each primitive i (DESIGN.md §3 "Teacher", the paper's Sect. IV-C): a sequence of
variants, each a DMP execution from wherever the robot is to a random goal, goal
velocity and duration drawn from the preset's ranges around the default posture, while
the other ("held") primitives' DMPs regulate at fixed goals with goal velocity 0 (with
``hold = "home"`` all on one shared phase z; with ``"drawn"`` each held DMP over its own
duration).  Where the held primitives regulate is the preset's ``[record].hold``
(:data:`prioctl.preset.HOLD_MODES`): ``"home"`` (the default) holds each at its task
position at q₀, so every demonstration of primitive i is made with the others near home;
``"drawn"`` sends each, per variant, to a goal drawn from its *own*
``[primitives.NAME].record`` goal_offset range over a duration from its own duration
range, so the demonstrations of i also cover the postures the others reach.  The paper
collects each primitive's data "by executing only one primitive at a time" (Sect. I-A,
step 1), "the parameters corresponding to the other primitives ... kept fixed" (Sect.
IV-C); both modes keep the other primitives' parameters fixed within a variant, and
``"drawn"`` varies them between variants.  Each level of the learned law sees only its
own primitive's data (Sect. III), so at postures those data never reached (the far ones
another primitive drives the arm to in closed loop) it extrapolates.
The teacher puts primitive i first, the held ones below it, and the null-space control
u₀ plus smooth exploration ξ in what is left; the exploration makes the data
inconsistent (many u for one ẍ), which is what the reward-weighted regression resolves.

Every random choice is seeded: the exploration of primitive k (its index in the preset)
comes from ``numpy.random.default_rng([seed, k, 0])`` and the parameters of its variant v
from ``default_rng([seed, k, 1, v])`` (stored per variant as ``variants/seed``; distinct
streams, since a SeedSequence ignores trailing zeros); with ``hold = "drawn"`` the goal of
held primitive j (its index in the preset) during variant v of any demonstrated primitive
comes from ``default_rng([seed, j, 2, v])`` (two draws: the goal offset, then the held
DMP's own duration), a third stream, so the demonstrated primitive's own draws are those
of ``hold = "home"``.  The held goals are not stored: the preset text embedded in the file
names the mode and the ranges, and :func:`held_target` re-draws them from the seed.  So
a primitive's data depend only on the seed and the preset, not on which other primitives
are recorded in the same call, and any variant can be re-drawn from its stored seed.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import InvalidParameterError, PrioctlError, UnknownNameError
from prioctl.io.atomic import check_writable
from prioctl.io.demos import (
    DemosFileError,
    Recording,
    TaskTrace,
    TeacherSettings,
    check_append_target,
    write_demos,
)
from prioctl.preset import Preset, load_preset

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.dmp import DMPRunner
    from prioctl.preset import VariantRanges
    from prioctl.robot import Robot
    from prioctl.sim import Simulation

    FloatArray = NDArray[np.float64]

TEACHER_RCOND = 1e-6
_FAR_AWAY = np.array([5.0, 5.0, -0.5])  # [m] where the ball waits while recording


class OutputExistsError(PrioctlError):
    """The output file exists and neither appending nor replacing was asked for."""


def _check_args(
    preset: Preset, primitives: Sequence[str] | None, seconds: float, rate: float
) -> tuple[str, ...]:
    names = tuple(primitives) if primitives else preset.primitive_names
    seen: set[str] = set()
    for n in names:
        if n not in preset.primitives:
            raise UnknownNameError(
                "primitive", n, preset.primitive_names, where=f"preset {preset.name!r}"
            )
        if n in seen:
            raise InvalidParameterError("primitives", "record", "distinct names", list(names))
        seen.add(n)
    if not (np.isfinite(seconds) and seconds > 0):
        raise InvalidParameterError("seconds", "record", "a finite number > 0", seconds)
    if not (np.isfinite(rate) and rate > 0):
        raise InvalidParameterError("rate", "record", "a finite number > 0 [Hz]", rate)
    physics = 1.0 / preset.physics_timestep
    ratio = physics / rate
    if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        examples = ", ".join(f"{physics / k:g}" for k in range(1, 6))
        raise InvalidParameterError(
            "rate",
            "record",
            f"a divisor of the physics rate {physics:g} Hz (e.g. {examples})",
            rate,
        )
    return names


def record(
    output: str | os.PathLike[str],
    *,
    preset: str | os.PathLike[str] | Preset = "bouncing",
    primitives: Sequence[str] | None = None,
    seconds: float | None = None,
    rate: float | None = None,
    noise: float | None = None,
    metric: str | None = None,
    seed: int = 0,
    append: bool = False,
    overwrite: bool = False,
    force: bool = False,
    progress: bool | None = None,
) -> Path:
    """Record teacher demonstrations of primitives into a ``demos/1`` HDF5 file.

    Args:
        output: the file to write.
        preset: a preset name, path or :class:`Preset`.
        primitives: which primitives (default: all of the preset's).
        seconds: simulated time per primitive [s] (default: the preset's, 30 s).
        rate: sample and control rate [Hz]; must divide the physics rate (default 500).
        noise: RMS of the null-space exploration [rad/s²] (default: the preset's).
        metric: the teacher's metric N (default: the preset's).
        seed: seed of every random choice.
        append: add the primitives to an existing file of the same robot.
        overwrite: with ``append``, record primitives the file already holds again.
        force: replace an existing file.
        progress: show a progress bar (default: when stderr is a terminal).

    Returns:
        the path written.

    Raises:
        PrioctlError: bad arguments or output (checked before anything is simulated).
        DiskFullError: less free space than the file needs (also checked before), or the
            disk filled while writing (the output is then left as it was).
    """
    pre = preset if isinstance(preset, Preset) else load_preset(preset)
    seconds = pre.record.seconds if seconds is None else float(seconds)
    rate = pre.control_rate if rate is None else float(rate)
    noise = pre.record.noise if noise is None else float(noise)
    metric = pre.record.metric if metric is None else metric
    if noise < 0 or not np.isfinite(noise):
        raise InvalidParameterError("noise", "record", "a finite number ≥ 0 [rad/s²]", noise)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidParameterError("seed", "record", "an integer ≥ 0", seed)
    names = _check_args(pre, primitives, seconds, rate)
    if append and force:
        raise InvalidParameterError(
            "force",
            "record",
            "not combined with append (append adds to a file, force replaces it)",
            True,
        )
    from prioctl.teacher import METRICS

    if metric not in METRICS:
        raise UnknownNameError("metric", metric, METRICS)
    teacher = TeacherSettings(
        metric=metric,
        rcond=TEACHER_RCOND,
        control_rate=rate,
        physics_timestep=pre.physics_timestep,
        q0=pre.q0,
        kp_null=pre.kp_null,
        kd_null=pre.kd_null,
    )
    out = Path(output)
    check_writable(out)
    if out.exists():
        if force:
            append = False
        elif append:
            check_append_target(out, pre, names, overwrite, teacher)
            _check_tasks_compatible(out, pre, names)
        else:
            raise OutputExistsError(
                f"{out} exists; use --append to add primitives to it or --force to replace it"
            )
    elif append:
        append = False  # nothing to append to: write a new file
    from prioctl.io.atomic import check_free_space
    from prioctl.io.demos import estimated_bytes

    needed = estimated_bytes(pre, names, seconds, rate)
    # the new file is written beside the old one, which stays until the rename
    check_free_space(out, needed + (out.stat().st_size if append else 0))
    if pre.control_rate != rate:
        pre = _with_rate(pre, rate)
    from prioctl.sim import Simulation

    robot = pre.robot()
    sim = Simulation(pre, robot)
    show = sys.stderr.isatty() if progress is None else progress
    recs = {}
    for name in names:
        k = pre.primitive_names.index(name)
        rng = np.random.default_rng([seed, k, 0])  # exploration; variants use [seed, k, 1, v]
        recs[name] = record_primitive(
            sim,
            robot,
            pre,
            name,
            seconds=seconds,
            noise=noise,
            metric=metric,
            rng=rng,
            seed=seed,
            index=k,
            progress=show,
        )
    return write_demos(out, recs, preset=pre, teacher=teacher, append=append)


def _check_tasks_compatible(path: Path, preset: Preset, names: tuple[str, ...]) -> None:
    """Appending is possible only when the file's primitives are the preset's, held alike
    (its embedded preset's ``[record].hold`` describes every primitive of the file)."""
    from prioctl.io.demos import load_demos

    with load_demos(path) as d:
        missing = [n for n in preset.primitive_names if n not in d[d.primitives[0]].x]
        if missing:
            raise DemosFileError(f"{path} does not trace primitive(s) {missing} of the preset")
        have = d.preset.record.hold
        if have != preset.record.hold:
            raise DemosFileError(
                f"Cannot append to {path}: it was recorded with [record].hold = {have!r}, "
                f"this preset's is {preset.record.hold!r}; write a new file"
            )


def _with_rate(preset: Preset, rate: float) -> Preset:
    import dataclasses

    return dataclasses.replace(preset, control_rate=rate)


def draw_variant(
    ranges: VariantRanges, home: FloatArray, rng: np.random.Generator
) -> tuple[float, FloatArray, FloatArray]:
    """One variant of a primitive, drawn uniformly from its preset ranges.

    Args:
        ranges: the primitive's ``record`` ranges.
        home: the primitive's task position at q₀, shape (m,).
        rng: the variant's generator (three draws, in this order: duration, goal offset,
            goal velocity).

    Returns:
        the duration T [s], the goal g = home + offset (m,) and the goal velocity ġ (m,).
    """
    duration = float(rng.uniform(*ranges.duration))
    goal = home + rng.uniform(ranges.goal_offset[:, 0], ranges.goal_offset[:, 1])
    gd = rng.uniform(ranges.goal_velocity[:, 0], ranges.goal_velocity[:, 1])
    return duration, goal, gd


def held_target(
    preset: Preset, held: str, home: FloatArray, seed: int, v_index: int, duration: float
) -> tuple[FloatArray, float]:
    """Where and over how long held primitive ``held`` goes during variant ``v_index``.

    Args:
        preset: the recording's preset (its ``[record].hold`` decides).
        held: the held primitive's name.
        home: its task position at q₀, shape (m,).
        seed: the recording's seed.
        v_index: the variant of the demonstrated primitive.
        duration: the demonstrated primitive's duration of that variant [s].

    Returns:
        the goal (m,) and the DMP duration [s] (goal velocity 0).  With ``hold = "home"``:
        ``home`` and ``duration`` (every DMP on the variant's phase).  With ``hold =
        "drawn"``: home + an offset, then a duration, drawn uniformly from the held
        primitive's own goal_offset and duration ranges, from
        ``default_rng([seed, j, 2, v_index])`` (j: its index in the preset).  Its own
        duration, not the variant's: a short variant of a fast primitive (``hit``: 0.25 s)
        must not drag a slow one (``move``: ±0.25 m) across the workspace in that time;
        the held DMP restarts from wherever it is at the next variant.
    """
    if preset.record.hold == "home":
        return home, duration
    j = preset.primitive_names.index(held)
    rng = np.random.default_rng([seed, j, 2, v_index])
    ranges = preset.primitive(held).variants
    goal = home + rng.uniform(ranges.goal_offset[:, 0], ranges.goal_offset[:, 1])
    return goal, float(rng.uniform(*ranges.duration))


def record_primitive(
    sim: Simulation,
    robot: Robot,
    preset: Preset,
    name: str,
    *,
    seconds: float,
    noise: float,
    metric: str,
    rng: np.random.Generator,
    seed: int,
    index: int = 0,
    progress: bool = False,
) -> Recording:
    """Demonstrate one primitive for ``seconds`` of simulated time (see module docstring)."""
    from prioctl.primitives import Primitive
    from prioctl.tasks import TaskStack
    from prioctl.teacher import PrioritizedTeacher, SmoothNoise, TeacherLoop

    active = preset.primitive(name)
    order = (name, *(n for n in preset.primitive_names if n != name))  # priority, highest first
    prims = [Primitive.from_preset(preset, n) for n in order]
    stack = TaskStack([p.spec.task for p in prims])
    teacher = PrioritizedTeacher(metric, rcond=TEACHER_RCOND)  # type: ignore[arg-type]
    nv = robot.nv
    dt = sim.control_dt
    n = max(1, round(seconds / dt))
    band = preset.record.noise_band
    grid = np.arange(n, dtype=np.float64) * dt  # [s]
    xi = SmoothNoise(nv, noise, rng, f_min=band[0], f_max=band[1])(grid)  # (n, nv)

    sim.reset(preset.q0, np.zeros(nv), ball_pos=_FAR_AWAY, ball_vel=np.zeros(3))
    home = stack.evaluate_state(robot, preset.q0, np.zeros(nv)).x
    # the control loop (one Pinocchio pass and compiled kernels per tick; its arrays are
    # buffers the next tick overwrites, copied into the sample arrays below)
    loop = TeacherLoop(sim, stack, teacher, preset.q0, preset.kp_null, preset.kd_null)
    m_total = stack.dim
    # sample buffers
    T = {k: np.empty((n, nv)) for k in ("q", "qd", "u", "u0", "tau")}
    Tq, Tqd, Tu, Tu0, Ttau = (T[k] for k in ("q", "qd", "u", "u0", "tau"))
    clipped = np.zeros(n, dtype=bool)
    variant = np.zeros(n, dtype=np.int64)
    X = np.empty((n, m_total))
    XD = np.empty((n, m_total))
    XDD = np.empty((n, m_total))
    Z = np.empty(n)
    vs: dict[str, list[Any]] = {
        k: [] for k in ("start", "stop", "duration", "y0", "g", "gd", "yd0", "seed")
    }
    ranges = active.variants
    sl_a = stack.slices[0]
    kps = [p.spec.kp for p in prims]
    kds = [p.spec.kd for p in prims]
    runners: list[DMPRunner] = []
    k = 0
    v_index = 0
    bar = _progress_bar(n, f"record {name}", progress)
    while k < n:
        st = stack.evaluate_state(robot, sim.q, sim.qd)  # fresh arrays: the runners keep them
        v_seed = np.array([seed, index, 1, v_index], dtype=np.int64)
        v_rng = np.random.default_rng(v_seed.tolist())
        duration, goal, gd = draw_variant(ranges, home[sl_a], v_rng)
        runners = []
        for p, sl in zip(prims, stack.slices, strict=True):
            x0, xd0 = st.x[sl], st.xd[sl]
            if p.name == name:
                runners.append(p.start(x0, goal, gd, duration=duration, xd0=xd0))
            else:  # held: at home, or at a goal of its own ranges ([record].hold)
                g_held, t_held = held_target(preset, p.name, home[sl], seed, v_index, duration)
                runners.append(p.start(x0, g_held, duration=t_held, xd0=xd0))
        steps = max(1, round(duration / dt))
        stop = min(n, k + steps)
        vs["start"].append(np.int64(k))
        vs["stop"].append(np.int64(stop))
        vs["duration"].append(np.float64(duration))
        vs["y0"].append(st.x[sl_a].copy())
        vs["g"].append(goal)
        vs["gd"].append(gd)
        vs["yd0"].append(st.xd[sl_a].copy())
        vs["seed"].append(v_seed)
        per_task = tuple(zip(runners, stack.slices, kps, kds, strict=True))
        lead = runners[0]
        variant[k:stop] = v_index
        for j in range(k, stop):
            st = loop.observe()
            Tq[j] = loop.q  # before apply() moves the state on
            Tqd[j] = loop.qd
            X[j] = st.x
            XD[j] = st.xd
            xdd = XDD[j]
            for r, sl, kp, kd in per_task:
                xdd[sl] = r.desired_acceleration(st.x[sl], st.xd[sl], kp, kd)
            u = loop.command(xdd, xi[j])
            Tu[j] = u
            Tu0[j] = loop.u0
            res = loop.apply(u)
            Ttau[j] = res.torque
            clipped[j] = res.clipped
            Z[j] = lead.z
            for r in runners:
                r.step(dt)
        if bar is not None:
            bar.update(stop - k)
        k = stop
        v_index += 1
    if bar is not None:
        bar.close()
    tasks = {}
    for p, sl in zip(prims, stack.slices, strict=True):
        tasks[p.name] = TaskTrace(
            components=p.spec.task.components,
            x=X[:, sl].copy(),
            xd=XD[:, sl].copy(),
            xdd=XDD[:, sl].copy(),
            z=Z.copy(),
        )
    tasks = {n_: tasks[n_] for n_ in preset.primitive_names}  # file order = preset order
    return Recording(
        name=name,
        seconds=n * dt,
        seed=seed,
        noise_sigma=noise,
        noise_band=band,
        priority=order,
        t=grid,
        q=T["q"],
        qd=T["qd"],
        u=T["u"],
        u0=T["u0"],
        tau=T["tau"],
        clipped=clipped,
        variant=variant,
        tasks=tasks,
        variants={key: np.array(val) for key, val in vs.items()},
    )


def _progress_bar(total: int, desc: str, show: bool):  # type: ignore[no-untyped-def]
    if not show:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="sample", leave=True, file=sys.stderr)
