"""``track``: how well a law (or the analytic teacher) tracks a preset's DMPs, in MuJoCo.

Ball bouncing (:mod:`prioctl.evaluation`) scores a law by hits; a robot and task spaces of
one's own (a preset without a ball) are scored here by tracking error instead.  Each
episode starts at rest at q₀ and plays a sequence of segments: every primitive draws a
variant from its preset ``record`` ranges, as the recorder does (a goal around its task
position at q₀, a goal velocity, a duration: :func:`prioctl.recorder.draw_variant`), and
all primitives move at once on one shared phase, over the longest of the drawn durations
(no primitive faster than its own range), each segment starting from wherever the last
ended.  The desired task acceleration is the DMP's with PD feedback on the DMP state
(:meth:`prioctl.dmp.DMPRunner.desired_acceleration`, the preset's gains); the controller
(:class:`~prioctl.sim.bouncing.LawController` or
:class:`~prioctl.sim.bouncing.OracleController`, without exploration) gives q̈ = u; the
stepper applies computed torque with torque limits (:class:`~prioctl.sim.Simulation`).

Per primitive and episode, over every control tick:

- position error: RMS(x_dmp − x), the DMP's desired position against the achieved one
  [task units, m for positions];
- acceleration error: RMS(J u + J̇q̇ − ẍ) of the commanded u against the desired ẍ
  [task units/s²], and the same divided by RMS(ẍ) (as in ``prioctl eval``).

Episode k draws segment v from ``numpy.random.default_rng([seed, k, 5, v])`` (tag 5: none
of the recorder's or the ball-bouncing episodes' streams), the same for every controller
compared: common random numbers.  No other randomness: the same seed gives the same bits.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import InvalidParameterError, UnknownNameError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.laws.law import PrioritizedLaw
    from prioctl.preset import Preset
    from prioctl.robot import Robot
    from prioctl.sim import Simulation
    from prioctl.sim.bouncing import Controller

    FloatArray = NDArray[np.float64]

STREAM_TAG = 5
"""The third entry of every tracking episode's seed, ``[seed, episode, 5, segment]``."""

ORACLE = "oracle"


@dataclass(frozen=True)
class TaskTracking:
    """One primitive's tracking errors, one entry per episode.

    Attributes:
        name: the primitive.
        position: RMS(x_dmp − x) per episode [task units].
        acceleration: RMS(J u + J̇q̇ − ẍ) per episode [task units/s²].
        relative: RMS(J u + J̇q̇ − ẍ) / RMS(ẍ) per episode [-].
    """

    name: str
    position: list[float]
    acceleration: list[float]
    relative: list[float]

    def mean(self, kind: str = "position") -> float:
        """Mean over episodes of ``position``, ``acceleration`` or ``relative``."""
        return float(np.mean(self._values(kind)))

    def interval(self, kind: str = "position", confidence: float = 0.95) -> tuple[float, float]:
        """BCa bootstrap interval of the mean over episodes (deterministic, as
        :meth:`prioctl.evaluation.Evaluation.interval`)."""
        from prioctl.stats import mean_interval

        return mean_interval(self._values(kind), confidence)

    def _values(self, kind: str) -> list[float]:
        kinds = ("position", "acceleration", "relative")
        if kind not in kinds:
            raise UnknownNameError("tracking error", kind, kinds)
        values: list[float] = getattr(self, kind)
        return values


@dataclass
class TrackingResult:
    """Tracking errors of one controller over seeded episodes.

    Attributes:
        controller: ``"oracle"`` or a description of the law.
        order: the controller's priority order, highest first (for a law: its fitted
            order; the primitives it does not control follow in the preset's order).
        preset: the preset's name.
        seed, episodes, seconds: as passed to :func:`track`.
        tasks: per primitive (in ``order``), its errors per episode.
        clipped: per episode, control ticks whose torque was clipped.
        segments: per episode, the number of goal segments played.
    """

    controller: str
    order: tuple[str, ...]
    preset: str
    seed: int
    episodes: int
    seconds: float
    tasks: dict[str, TaskTracking] = field(default_factory=dict)
    clipped: list[int] = field(default_factory=list)
    segments: list[int] = field(default_factory=list)

    def lines(self, *, scale: float = 1.0, unit: str = "") -> list[str]:
        """A small table: per primitive the mean position and acceleration errors with
        their 95 % intervals (positions multiplied by ``scale``, e.g. 1000 for mm)."""
        u = f" [{unit}]" if unit else ""
        out = [
            f"{self.controller} (order {' > '.join(self.order)}), {self.episodes} episodes "
            f"x {self.seconds:g} s, seed {self.seed}, clipped ticks {sum(self.clipped)}",
            f"  {'task':<10} {'RMS(x_dmp - x)' + u:>30}  {'RMS(J u + Jdot qd - xdd)':>30}"
            f"  {'relative':>8}",
        ]
        for name, t in self.tasks.items():
            lo, hi = t.interval("position")
            alo, ahi = t.interval("acceleration")
            pos = f"{scale * t.mean('position'):.3g} [{scale * lo:.3g}, {scale * hi:.3g}]"
            acc = f"{t.mean('acceleration'):.3g} [{alo:.3g}, {ahi:.3g}]"
            out.append(f"  {name:<10} {pos:>30}  {acc:>30}  {t.mean('relative'):>8.3f}")
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (means, 95 % intervals and the per-episode values)."""
        tasks = {}
        for name, t in self.tasks.items():
            tasks[name] = {
                kind: {
                    "mean": t.mean(kind),
                    "ci95": list(t.interval(kind)),
                    "episodes": list(getattr(t, kind)),
                }
                for kind in ("position", "acceleration", "relative")
            }
        return {
            "controller": self.controller,
            "order": list(self.order),
            "preset": self.preset,
            "seed": self.seed,
            "episodes": self.episodes,
            "seconds": self.seconds,
            "clipped": list(self.clipped),
            "segments": list(self.segments),
            "tasks": tasks,
        }


def track(
    law: str | os.PathLike[str] | PrioritizedLaw | None = None,
    *,
    oracle: bool = False,
    order: Sequence[str] | str | None = None,
    preset: str | os.PathLike[str] | Preset | None = None,
    episodes: int = 10,
    seconds: float = 10.0,
    seed: int = 0,
    metric: str | None = None,
    allow_robot_mismatch: bool = False,
) -> TrackingResult:
    """Run a law, or the analytic teacher, in closed loop on seeded DMP goal sequences and
    measure its task-space tracking error (see the module docstring).

    Args:
        law: a law file or a :class:`~prioctl.laws.law.PrioritizedLaw`.
        oracle: run the analytic teacher (:mod:`prioctl.teacher`) instead of a law.
        order: the teacher's priority order, highest first (default: the preset's);
            only with ``oracle`` (a law runs in its fitted order).
        preset: the robot and tasks (default: the law's embedded preset; for the teacher,
            ``bouncing``).
        episodes: number of episodes; episode k plays the same goals for every controller.
        seconds: simulated time per episode [s].
        seed: seed of the goal sequences.
        metric: the teacher's metric N (default: the preset's ``[record]`` metric).
        allow_robot_mismatch: run a law fitted on another robot anyway.

    Returns:
        the per-episode errors of every primitive, with means and 95 % intervals.

    Raises:
        PrioctlError: bad arguments, an unknown primitive, a law of another robot.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes <= 0:
        raise InvalidParameterError("episodes", "track", "an integer > 0", episodes)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameterError("seed", "track", "an integer ≥ 0", seed)
    if isinstance(seconds, bool) or not (
        isinstance(seconds, int | float) and np.isfinite(seconds) and seconds > 0
    ):
        raise InvalidParameterError("seconds", "track", "a finite number > 0 [s]", seconds)
    if (law is None) == (not oracle):
        raise InvalidParameterError("law", "track", "a law, or oracle=True (not both)", law)
    if order is not None and not oracle:
        raise InvalidParameterError(
            "order", "track", "given only with oracle=True (a law runs in its order)", order
        )
    from prioctl.evaluation import _preset_of
    from prioctl.io.laws import load_law
    from prioctl.laws.law import PrioritizedLaw
    from prioctl.robot import mjcf_sha256

    law_obj: PrioritizedLaw | None = None
    if law is not None:
        law_obj = law if isinstance(law, PrioritizedLaw) else load_law(law)
    source = str(law) if law is not None and not isinstance(law, PrioritizedLaw) else "<law>"
    pre = _preset_of(law_obj, source, preset)
    if law_obj is not None:
        law_obj.check_robot(mjcf_sha256(pre.mjcf_text), allow_mismatch=allow_robot_mismatch)
        names = list(law_obj.order)
        for n in names:
            if n not in pre.primitives:
                raise UnknownNameError(
                    "primitive", n, pre.primitive_names, where=f"the preset {pre.path}"
                )
        label = repr(law_obj) if isinstance(law, PrioritizedLaw) else str(law)
    else:
        names = _order(order, pre)
        label = ORACLE
    names += [n for n in pre.primitive_names if n not in names]
    runner = _TrackingRun(pre, tuple(names))
    ctrl = runner.controller(law_obj, pre.record.metric if metric is None else metric)
    result = TrackingResult(
        controller=label,
        order=tuple(names),
        preset=pre.name,
        seed=int(seed),
        episodes=episodes,
        seconds=float(seconds),
    )
    per: list[tuple[FloatArray, FloatArray, FloatArray]] = []
    for k in range(episodes):
        pos, acc, rel, clipped, segments = runner.episode(ctrl, int(seed), k, float(seconds))
        per.append((pos, acc, rel))
        result.clipped.append(clipped)
        result.segments.append(segments)
    for i, name in enumerate(names):
        result.tasks[name] = TaskTracking(
            name=name,
            position=[float(p[i]) for p, _, _ in per],
            acceleration=[float(a[i]) for _, a, _ in per],
            relative=[float(r[i]) for _, _, r in per],
        )
    return result


def _order(order: Sequence[str] | str | None, preset: Preset) -> list[str]:
    if order is None:
        return list(preset.primitive_names)
    names = [s.strip() for s in order.split(",")] if isinstance(order, str) else list(order)
    for n in names:
        if n not in preset.primitives:
            raise UnknownNameError("primitive", n, preset.primitive_names, where="track order")
    if len(set(names)) != len(names):
        raise InvalidParameterError("order", "track", "distinct primitive names", names)
    return names


class _TrackingRun:
    """The simulation, primitives and task stack of one preset, in a priority order."""

    def __init__(self, preset: Preset, names: tuple[str, ...]) -> None:
        from prioctl.dmp import DMP
        from prioctl.primitives import Primitive
        from prioctl.sim import Simulation
        from prioctl.tasks import TaskStack

        self.preset = preset
        self.robot: Robot = preset.robot()
        self.sim: Simulation = Simulation(preset, self.robot)
        self.prims = [Primitive.from_preset(preset, n) for n in names]
        self.stack = TaskStack([p.spec.task for p in self.prims])
        # one DMP over every component: the primitives share one phase
        self.dmp = DMP.concatenate([p.dmp for p in self.prims])
        self.kp = np.concatenate([np.full(p.spec.task.dim, p.spec.kp) for p in self.prims])
        self.kd = np.concatenate([np.full(p.spec.task.dim, p.spec.kd) for p in self.prims])
        zero = np.zeros(self.robot.nv)
        self.home = self.stack.evaluate_kinematics(self.robot.site_kinematics(preset.q0, zero)).x

    def controller(self, law: PrioritizedLaw | None, metric: str) -> Controller:
        from prioctl.sim.bouncing import LawController, OracleController
        from prioctl.teacher import METRICS

        if law is not None:
            return LawController(law, self.stack)
        if metric not in METRICS:
            raise UnknownNameError("metric", metric, METRICS)
        # the teacher puts the stack's tasks in its order, highest first, then u₀
        return OracleController(self.preset, self.stack, metric)

    def _segment(self, seed: int, episode: int, v: int) -> tuple[float, FloatArray, FloatArray]:
        """Segment v of an episode: every primitive's variant, the longest duration."""
        from prioctl.recorder import draw_variant

        rng = np.random.default_rng([seed, episode, STREAM_TAG, v])
        goal, gd = np.empty(self.stack.dim), np.empty(self.stack.dim)
        duration = 0.0
        for p, sl in zip(self.prims, self.stack.slices, strict=True):
            d, goal[sl], gd[sl] = draw_variant(p.spec.variants, self.home[sl], rng)
            duration = max(duration, d)
        return duration, goal, gd

    def episode(
        self, ctrl: Controller, seed: int, episode: int, seconds: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, int, int]:
        """Play one episode: per stacked component the RMS position error, the RMS
        acceleration error and the latter relative to RMS(ẍ); clipped ticks; segments."""
        from prioctl.recorder import _FAR_AWAY

        sim, robot, stack = self.sim, self.robot, self.stack
        nv, m = robot.nv, stack.dim
        dt = sim.control_dt
        n = max(1, round(seconds / dt))
        sim.reset(self.preset.q0, np.zeros(nv), ball_pos=_FAR_AWAY, ball_vel=np.zeros(3))
        sq_pos, sq_acc, sq_des = np.zeros(m), np.zeros(m), np.zeros(m)
        kp, kd = self.kp, self.kd
        clipped = 0
        k = v = 0
        while k < n:
            st = stack.evaluate_kinematics(robot.site_kinematics(sim.q, sim.qd))
            duration, goal, gd = self._segment(seed, episode, v)
            runner = self.dmp.start(st.x, goal, gd, duration=duration, yd0=st.xd)
            stop = min(n, k + max(1, round(duration / dt)))
            for _ in range(k, stop):
                q, qd = sim.q, sim.qd
                st = stack.evaluate_kinematics(robot.site_kinematics(q, qd))
                xdd = runner.desired_acceleration(st.x, st.xd, kp, kd)
                u = ctrl(q, qd, xdd, st)
                miss = st.jacobian @ u + st.drift - xdd
                lag = runner.x - st.x
                sq_acc += miss * miss
                sq_des += xdd * xdd
                sq_pos += lag * lag
                clipped += sim.step(u, q, qd).clipped
                runner.step(dt)
            k = stop
            v += 1
        pos, acc, des = self._per_task(sq_pos, n), self._per_task(sq_acc, n), sq_des
        rel = np.sqrt(np.array([sq_acc[s].sum() / max(des[s].sum(), 1e-300) for s in stack.slices]))
        return pos, acc, rel, clipped, v

    def _per_task(self, sq: FloatArray, n: int) -> FloatArray:
        """RMS per task (over its components and the n ticks)."""
        out: FloatArray = np.sqrt(
            np.array([sq[s].sum() / (n * (s.stop - s.start)) for s in self.stack.slices])
        )
        return out
