"""Synthetic teacher demonstrations written through the real demos/1 writer.

States are sampled around q₀; the teacher meets only the named task (its minimum-N-norm
solution u*) and, on a fraction of the samples, adds exploration ξ = c + σ ε in the N-null
space, so u = u* + S P S⁻¹ ξ there: many u for one ẍ.  With c ≠ 0 the inconsistency is
biased: plain regression learns u* plus a share of S P S⁻¹ c, while the reward-weighted
regression should approach u* as α grows (Peters & Schaal 2008).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prioctl.io.demos import Recording, TaskTrace, TeacherSettings, write_demos
from prioctl.preset import Preset
from prioctl.robot import Robot
from prioctl.tasks import SiteQuantities
from prioctl.teacher import PrioritizedTeacher, TaskTarget, nullspace_control


def teacher_samples(
    preset: Preset,
    robot: Robot,
    name: str,
    n: int,
    rng: np.random.Generator,
    *,
    offset: np.ndarray,
    sigma: float,
    metric: str = "identity",
    spread: float = 0.08,
    qd_scale: float = 0.3,
    xdd_scale: float = 0.5,
    explore_fraction: float = 1.0,
    still: tuple[int, ...] = (),
    jitter: float = 0.0,
    hold: tuple[str, ...] = (),
) -> dict[str, np.ndarray]:
    """n samples of one task: q, qd, xdd (every primitive), u*, u, u0.

    A fraction ``explore_fraction`` of the samples carries the exploration; the others are
    the teacher's consistent command u*.  The joints in ``still`` stay at q₀ up to a
    Gaussian ``jitter`` [rad, rad/s] (a joint that this primitive's data barely move).
    The primitives in ``hold`` are met below the named one with ẍ = 0 (held, as ``record``
    holds the other primitives)."""
    teacher = PrioritizedTeacher(metric)  # type: ignore[arg-type]
    nv = robot.nv
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("q", "qd", "u_star", "u", "u0")}
    xdd_all: dict[str, list[np.ndarray]] = {p: [] for p in preset.primitive_names}
    x_all: dict[str, list[np.ndarray]] = {p: [] for p in preset.primitive_names}
    xd_all: dict[str, list[np.ndarray]] = {p: [] for p in preset.primitive_names}
    for _ in range(n):
        q = preset.q0 + rng.uniform(-spread, spread, nv)
        qd = rng.normal(scale=qd_scale, size=nv)
        for k in still:
            q[k] = preset.q0[k] + jitter * rng.normal()
            qd[k] = jitter * rng.normal()
        site = SiteQuantities.from_kinematics(robot.site_kinematics(q, qd))
        u0 = nullspace_control(q, qd, preset.q0, preset.kp_null, preset.kd_null)
        mass = robot.mass_matrix(q)
        held = []
        for p in preset.primitive_names:
            st = preset.primitive(p).task.evaluate(site)
            x_all[p].append(st.x)
            xd_all[p].append(st.xd)
            if p == name:
                xdd = rng.normal(scale=xdd_scale, size=st.x.shape[0])
                task = TaskTarget(st.jacobian, st.drift, xdd)
            else:
                xdd = np.zeros(st.x.shape[0])
                if p in hold:
                    held.append(TaskTarget(st.jacobian, st.drift, xdd))
            xdd_all[p].append(xdd)
        explore = rng.uniform() < explore_fraction
        xi = (offset + sigma * rng.normal(size=nv)) if explore else np.zeros(nv)
        out["u_star"].append(teacher.solve([task, *held], u0, mass=mass))
        out["u"].append(teacher.solve([task, *held], u0, mass=mass, exploration=xi))
        out["q"].append(q)
        out["qd"].append(qd)
        out["u0"].append(u0)
    res = {k: np.array(v) for k, v in out.items()}
    for p in preset.primitive_names:
        res[f"xdd:{p}"] = np.array(xdd_all[p])
        res[f"x:{p}"] = np.array(x_all[p])
        res[f"xd:{p}"] = np.array(xd_all[p])
    return res


def write_synthetic_demos(
    path: Path,
    preset: Preset,
    samples: dict[str, dict[str, np.ndarray]],
    *,
    n_variants: int = 10,
    metric: str = "identity",
) -> Path:
    """Write per-primitive sample dicts (from :func:`teacher_samples`) as a demos/1 file."""
    recs = {}
    for name, s in samples.items():
        n = s["q"].shape[0]
        bounds = np.linspace(0, n, n_variants + 1).astype(np.int64)
        variant = np.searchsorted(bounds[1:], np.arange(n), side="right").astype(np.int64)
        m = preset.primitive(name).task.dim
        tasks = {
            p: TaskTrace(
                components=preset.primitive(p).task.components,
                x=s[f"x:{p}"],
                xd=s[f"xd:{p}"],
                xdd=s[f"xdd:{p}"],
                z=np.ones(n),
            )
            for p in preset.primitive_names
        }
        recs[name] = Recording(
            name=name,
            seconds=n * 0.002,
            seed=0,
            noise_sigma=1.0,
            noise_band=(0.2, 2.0),
            priority=(name,),
            t=np.arange(n) * 0.002,
            q=s["q"],
            qd=s["qd"],
            u=s["u"],
            u0=s["u0"],
            tau=np.zeros_like(s["u"]),
            clipped=np.zeros(n, dtype=bool),
            variant=variant,
            tasks=tasks,
            variants={
                "start": bounds[:-1],
                "stop": bounds[1:],
                "duration": np.full(n_variants, 1.0),
                "y0": np.zeros((n_variants, m)),
                "g": np.zeros((n_variants, m)),
                "gd": np.zeros((n_variants, m)),
                "yd0": np.zeros((n_variants, m)),
                "seed": np.zeros((n_variants, 4), dtype=np.int64),
            },
        )
    teacher = TeacherSettings(
        metric=metric,
        rcond=1e-6,
        control_rate=500.0,
        physics_timestep=0.0005,
        q0=preset.q0,
        kp_null=preset.kp_null,
        kd_null=preset.kd_null,
    )
    return write_demos(path, recs, preset=preset, teacher=teacher)
