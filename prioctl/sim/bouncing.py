"""One ball-bouncing episode in MuJoCo (the paper's Sect. IV; DESIGN.md §3 "Evaluation").

The ball is thrown towards the racket from a seeded distribution.  Its position is observed
at the camera rate with Gaussian noise and filtered by a ballistic Kalman filter; the true
state never reaches the controller.  The strategy layer turns the estimate into the three
primitives' goals, goal velocities and durations for each coming bounce; the DMPs give the
desired task accelerations; the controller (a learned law, the analytic teacher as oracle,
or u₀ alone) gives q̈; the stepper applies computed torque with torque limits.

Score: hits until a miss (the ball below the plane by a margin, or farther from the target
than the reachable workspace) or the cap.  Episode k draws its throw and its camera noise
from ``default_rng([seed, k, 0])`` and ``default_rng([seed, k, 1])``: common random numbers,
the same for every controller compared.

Levels of difficulty (:class:`~prioctl.preset.DisturbanceLevel`, declared in the preset)
add, with their own streams so that episode k of a level is the same for every controller:

- per hit (``default_rng([seed, k, 2])``, one draw per hit in order): a tilt of the
  effective contact normal and a restitution.  When the ball leaves the racket, the
  simulated relative velocity is mapped back to the incoming one with the nominal
  restitution (the frictionless model of :mod:`prioctl.strategy`) and reflected again about
  the tilted normal with the drawn restitution; with no tilt and the nominal restitution
  this is the identity;
- observation latency and another camera noise;
- a robot that differs from the controller's model (``default_rng([seed, k, 3])``): link
  masses and inertias, joint damping and friction, actuation delay (``Simulation.set_mismatch``);
  torque noise (``default_rng([seed, k, 4])``, one draw per control period);
- a controller that reads its joints as a real robot's does (:mod:`prioctl.sim.sensing`):
  encoder-quantized positions and velocities estimated from them by a filtered difference.
  The computed torque, the law and the task rows all see the estimate; the physics, the
  hits and the ball's disturbances use the true state.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from prioctl.kalman import BallKalmanFilter
from prioctl.strategy import BouncingStrategy, HitPlan, apex_of

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.dmp import DMPRunner
    from prioctl.preset import DisturbanceLevel, Preset
    from prioctl.robot import Robot
    from prioctl.sim.sensing import JointSensor
    from prioctl.sim.stepper import Simulation
    from prioctl.tasks import TaskStack, TaskState

    FloatArray = NDArray[np.float64]

END_REASONS = ("cap", "missed", "out of reach", "timeout", "law_out_of_range")
_REPLAN_MIN = 0.06  # [s] no goal updates closer than this to the hit
_QUIET = 3.0  # [s] without a hit: timeout
_SETTLED = 6  # observations after a filter (re)start before its estimate is used


class Controller(Protocol):
    """Maps the robot state and the primitives' desired accelerations to q̈.

    ``xdd`` is every primitive's desired task acceleration stacked in the preset's order
    (the rows of ``tasks``, a :class:`~prioctl.tasks.TaskStack` evaluation).
    """

    def __call__(
        self, q: FloatArray, qd: FloatArray, xdd: FloatArray, tasks: TaskState
    ) -> FloatArray: ...


@dataclass
class EpisodeResult:
    """One episode.

    Attributes:
        hits: racket–ball contacts before the episode ended.
        end_reason: one of :data:`END_REASONS`.
        duration: simulated time [s].
        apex_errors: per bounce, distance of the true apex from the target [m].
        predicted_apex: per bounce, (strategy's apex estimate, true apex) pairs.
        clipped: control ticks whose torque was clipped.
        disturbances: per disturbed hit, the drawn (tilt_x, tilt_y [rad], restitution).
        level: the evaluation level's name.
        task_sq: per task component, Σ over ticks of (J u + J̇q̇ − ẍ)² of the commanded u
            (the closed-loop task-space error's numerator), (M,).
        desired_sq: per task component, Σ over ticks of ẍ², (M,).
        hit_times: the simulated time of each hit [s], in order (``hits`` entries).
        trajectory: with ``keep_trajectory``, per control tick: ``t`` [s], ``q`` (nv,)
            [rad] at t; after the tick's step ``ball`` and ``racket`` (site) positions
            (3,) [m]; ``ball_est`` the filter's ball position (NaN before it is ready);
            ``t_hit`` [s] the hit time of the plan in force (NaN without a plan).
    """

    hits: int
    end_reason: str
    duration: float
    apex_errors: list[float] = field(default_factory=list)
    predicted_apex: list[tuple[list[float], list[float]]] = field(default_factory=list)
    clipped: int = 0
    trajectory: dict[str, Any] | None = None
    disturbances: list[tuple[float, float, float]] = field(default_factory=list)
    level: str = "calm"
    task_sq: list[float] = field(default_factory=list)
    desired_sq: list[float] = field(default_factory=list)
    hit_times: list[float] = field(default_factory=list)

    def task_error(self, slices: list[slice] | None = None) -> list[float]:
        """Closed-loop task-space error: per task (``slices`` of the stacked components; None:
        per component), RMS(J u + J̇q̇ − ẍ) / RMS(ẍ) over the episode's ticks."""
        num, den = np.asarray(self.task_sq), np.asarray(self.desired_sq)
        parts = slices or [slice(i, i + 1) for i in range(num.shape[0])]
        return [float(np.sqrt(num[s].sum() / max(den[s].sum(), 1e-300))) for s in parts]

    @property
    def mean_apex_error(self) -> float:
        return float(np.mean(self.apex_errors)) if self.apex_errors else float("nan")


class BouncingEpisode:
    """Everything one episode needs, built once and reused for several episodes.

    Args:
        preset: the preset (scene, primitives, gains, evaluation settings).
        robot, sim: built from the preset when omitted.
    """

    def __init__(
        self, preset: Preset, robot: Robot | None = None, sim: Simulation | None = None
    ) -> None:
        from prioctl.primitives import Primitive
        from prioctl.sim import Simulation
        from prioctl.tasks import TaskStack

        self.preset = preset
        self.robot = robot if robot is not None else preset.robot()
        self.sim = sim if sim is not None else Simulation(preset, self.robot)
        self.ev = preset.evaluation
        self.prims = [Primitive.from_preset(preset, n) for n in preset.primitive_names]
        self.stack: TaskStack = TaskStack([p.spec.task for p in self.prims])
        from prioctl.dmp import DMP

        # the primitives share one phase (the paper's shared canonical system): one DMP
        # over all their components steps them together
        self.dmp = DMP.concatenate([p.dmp for p in self.prims])
        self.kp = np.concatenate([np.full(p.spec.task.dim, p.spec.kp) for p in self.prims])
        self.kd = np.concatenate([np.full(p.spec.task.dim, p.spec.kd) for p in self.prims])
        nv = self.robot.nv
        home = self.stack.evaluate_kinematics(self.robot.site_kinematics(preset.q0, np.zeros(nv)))
        self.home = home.x.copy()
        self.home_pos, _ = self.robot.site_pose(preset.q0)
        # the ball centre touches the racket this far above the racket centre
        half = self._racket_half_thickness()
        self.contact_offset = preset.ball_radius + half
        plane = float(self.home_pos[2]) + self.contact_offset
        target = np.array([self.home_pos[0], self.home_pos[1], plane + self.ev.apex_height])
        self.strategy = BouncingStrategy(plane, target, restitution=self.ev.restitution)
        self._rows = {p.name: (p, sl) for p, sl in zip(self.prims, self.stack.slices, strict=True)}
        comps = [c for p in self.prims for c in p.spec.task.components]
        from prioctl.tasks import COMPONENTS  # the order of [racket position; normal]

        self._goal_index = np.array([COMPONENTS.index(c) for c in comps], dtype=np.intp)
        from prioctl.sim.sensing import JointSensor

        self.sensor = JointSensor(nv, self.sim.control_dt)  # configured per level by run()

    def _racket_half_thickness(self) -> float:
        m = self.sim.model
        best = 0.0
        for g in range(m.ngeom):
            if (
                m.geom_contype[g] & 1
                and m.geom_bodyid[g] != self.sim.ball_body
                and m.geom_type[g] == 5
            ):
                best = max(best, float(m.geom_size[g, 1]))  # cylinder half-height
        return best

    # -- goals --------------------------------------------------------------------------------
    def _goals(self, plan: HitPlan) -> tuple[FloatArray, FloatArray]:
        """Goal and goal velocity of every primitive's components (stacked) for a hit: the
        racket centre's position and velocity for ``pos_*``, the normal (at rest) for
        ``normal_*``."""
        n0, n1, n2 = plan.normal.tolist()
        i0, i1, i2 = plan.intercept.tolist()
        c, v = self.contact_offset, plan.racket_speed
        # the racket centre at the hit (intercept − c n), the normal; their rates
        values = np.array((i0 - c * n0, i1 - c * n1, i2 - c * n2, n0, n1, n2))
        rates = np.array((v * n0, v * n1, v * n2, 0.0, 0.0, 0.0))
        index = self._goal_index
        return values[index], rates[index]

    def _start(self, st: TaskState, plan: HitPlan | None, t: float) -> DMPRunner:
        """All primitives' DMPs (one runner) from the racket's state towards the plan."""
        if plan is None:
            return self.dmp.start(st.x, self.home, 0.0, duration=1.0, yd0=st.xd)
        g, gd = self._goals(plan)
        return self.dmp.start(st.x, g, gd, duration=max(plan.t_hit - t, 0.05), yd0=st.xd)

    def _fast_tick(self, controller: Controller, sensed: bool = False) -> _FastTick | None:
        """The fast path's per-tick state for ``controller`` (reading :attr:`sensor`'s
        estimate with ``sensed``), None when it does not apply."""
        if self.sim.state_views() is None or self.robot.site_joint_views is None:
            return None
        # exactly these classes (a subclass may change what a call does)
        if type(controller) is OracleController:
            if controller.teacher.metric != "identity" or controller.stack is not self.stack:
                return None
        elif type(controller) is not LawController:
            return None
        cache: dict[tuple[int, bool], tuple[Controller, _FastTick]] = self.__dict__.setdefault(
            "_fast", {}
        )
        key = (id(controller), sensed)
        hit = cache.pop(key, None)
        if hit is not None and hit[0] is controller and hit[1].current(controller):
            cache[key] = hit  # the most recently used goes last
            return hit[1]
        out = _FastTick(self, controller, self.sensor if sensed else None)
        if len(cache) >= 16:  # the least recently used goes (dicts keep insertion order)
            del cache[next(iter(cache))]
        cache[key] = (controller, out)
        return out

    # -- the episode ------------------------------------------------------------------------
    def throw(self, seed: int, episode: int) -> tuple[FloatArray, FloatArray]:
        """The ball's start position and velocity of episode k (common random numbers).

        The ball starts at rest vertically, ``throw_height`` above the plane, and lands
        ``throw_distance`` from the target in a random direction.
        """
        rng = np.random.default_rng([seed, episode, 0])
        ev, tgt = self.ev, self.strategy.target
        vel = np.array([rng.uniform(*ev.throw_velocity), rng.uniform(*ev.throw_velocity), 0.0])
        height = rng.uniform(*ev.throw_height)
        fall = np.sqrt(2 * height / self.strategy.g)  # [s] to the plane
        dist, angle = rng.uniform(*ev.throw_distance), rng.uniform(0.0, 2 * np.pi)
        land = tgt[:2] + dist * np.array([np.cos(angle), np.sin(angle)])
        pos = np.array([*(land - vel[:2] * fall), self.strategy.plane + height])
        return pos, vel

    def _mismatch(self, level: DisturbanceLevel, seed: int, episode: int) -> None:
        """Set (or clear) the simulated robot's mismatch for episode k of a level."""
        if not level.mismatch:
            self.sim.clear_mismatch()
            return
        rng = np.random.default_rng([seed, episode, 3])
        nv = self.robot.nv

        def factors(rng_range: tuple[float, float] | None) -> FloatArray:
            sign = rng.choice((-1.0, 1.0), size=nv)  # drawn always: the streams stay aligned
            size = rng.uniform(0.0, 1.0, size=nv)
            if rng_range is None:
                return np.ones(nv)
            lo, hi = rng_range
            out: FloatArray = 1.0 + sign * (lo + (hi - lo) * size)
            return out

        diag = np.diag(self.robot.mass_matrix(self.preset.q0))  # [kg m²] per joint at q₀
        noise = level.torque_noise * diag if level.on("torque_noise") else None
        self.sim.set_mismatch(
            mass_factor=factors(level.mass_error if level.on("mass_error") else None),
            inertia_factor=factors(level.inertia_error if level.on("inertia_error") else None),
            damping=level.damping * diag if level.on("damping") else 0.0,
            friction=level.friction * diag if level.on("friction") else 0.0,
            delay=level.delay if level.on("delay") else 0,
            torque_noise=noise,
            rng=np.random.default_rng([seed, episode, 4]) if noise is not None else None,
        )

    def _sensing(self, level: DisturbanceLevel) -> bool:
        """Configure :attr:`sensor` for a level; whether the controller reads its estimate."""
        counts = level.encoder_resolution if level.on("encoder") else None
        omega = level.velocity_filter if level.on("velocity_filter") else None
        self.sensor.configure(counts, omega)
        return self.sensor.active

    def _kick(self, draw: tuple[float, float, float], level: DisturbanceLevel) -> None:
        """Apply one hit's disturbance to the ball that just left the racket.

        The racket's velocity is its centre's (the site's); the contact point is within
        the ball's few centimetres of it, and the racket turns slowly, so the rotation's
        share of the contact point's velocity is left out.
        """
        sim, robot = self.sim, self.robot
        kin = robot.site_kinematics(sim.q, sim.qd)
        n = kin.pose[:3, 2].copy()
        v_r = kin.velocity[:3]
        _, v_b = sim.ball_state()
        rel = v_b - v_r
        rn = float(rel @ n)
        if rn <= 0.0:  # not separating along the normal: leave it
            return
        e_nom = self.ev.restitution
        rel_in = rel - rn * n - (rn / e_nom) * n  # the impact model, inverted
        tilt = level.tilt * np.array([draw[0], draw[1], 0.0])
        tilt -= (tilt @ n) * n  # in the racket's plane
        angle = float(np.linalg.norm(tilt))
        n2 = n if angle == 0.0 else np.cos(angle) * n + np.sin(angle) * (tilt / angle)
        e = e_nom if level.restitution is None else draw[2]
        rel_out = rel_in - (1.0 + e) * float(rel_in @ n2) * n2
        sim.set_ball_velocity(v_r + rel_out)

    def run(
        self,
        controller: Controller,
        *,
        seed: int,
        episode: int,
        cap: int | None = None,
        keep_trajectory: bool = False,
        level: DisturbanceLevel | None = None,
        on_tick: Callable[[float, int], object] | None = None,
        fast: bool | None = None,
    ) -> EpisodeResult:
        """Play one episode with ``controller`` at a level of difficulty (default: the
        preset's default level).

        ``on_tick(t, hits)``, when given, is called after every control tick's physics
        step with the simulated time t [s] of the state now in ``self.sim`` and the hits
        so far (a renderer's frame hook).  It must not change the simulation; without it
        the episode runs exactly as before.

        ``fast`` picks the per-tick path: None (default) the fast one (:class:`_FastTick`)
        whenever it applies — a :class:`LawController`, or an :class:`OracleController` with
        the identity metric, on a robot whose joints are contiguous in the MuJoCo state —
        else the reference path, which calls each function on its own
        (``evaluate_kinematics(site_kinematics())``, ``desired_acceleration``, the controller,
        ``Simulation.step``, ``DMPRunner.step``); False forces the reference path.  The two
        give the same hits and trajectories (``tests/test_fast_episode.py``).
        """
        sim, robot, ev, strat = self.sim, self.robot, self.ev, self.strategy
        lvl = ev.level() if level is None else level
        cap = ev.cap if cap is None else cap
        pos, vel = self.throw(seed, episode)
        noise_rng = np.random.default_rng([seed, episode, 1])
        hit_rng = np.random.default_rng([seed, episode, 2])
        self._mismatch(lvl, seed, episode)
        sim.reset(self.preset.q0, np.zeros(robot.nv), ball_pos=pos, ball_vel=vel)
        sensed = self._sensing(lvl)
        sensor = self.sensor if sensed else None
        if sensor is not None:
            sensor.reset(sim.q)
        sigma = ev.camera_noise if lvl.camera_noise is None else lvl.camera_noise
        kf = BallKalmanFilter(sigma)
        dt = sim.control_dt
        lag = round(lvl.latency / dt)
        if abs(lag * dt - lvl.latency) > 1e-9:
            from prioctl.errors import PresetError

            raise PresetError(
                f"level {lvl.name!r}: latency {lvl.latency:g} s is not a whole number of "
                f"control periods ({dt * 1e3:g} ms); use a multiple of {dt:g} s"
            )
        seen: deque[FloatArray] = deque(maxlen=lag + 1)  # true ball positions, oldest first
        pending: tuple[float, float, float] | None = None  # a hit's disturbance to apply
        drawn: list[tuple[float, float, float]] = []
        sq_task = np.zeros(self.stack.dim)  # Σ (J u + J̇q̇ − ẍ)², Σ ẍ² per component
        sq_desired = np.zeros(self.stack.dim)
        cam_every = max(1, round(1.0 / (ev.camera_rate * dt)))
        q, qd = (sim.q, sim.qd) if sensor is None else (sensor.q.copy(), sensor.qd.copy())
        st = self.stack.evaluate_kinematics(robot.site_kinematics(q, qd))
        runner = self._start(st, None, 0.0)
        kp, kd = self.kp, self.kd
        plan: HitPlan | None = None
        epoch = 0  # filter restarts seen when the current plan was made from the model
        from_model = False
        hits, clipped = 0, 0
        hit_times: list[float] = []
        last_hit_t = -1.0
        prev_vz = float(vel[2])
        apex_errors: list[float] = []
        predicted: list[tuple[list[float], list[float]]] = []
        predicted_now: list[float] | None = None
        reason = "timeout"
        traj: dict[str, list[Any]] | None = (
            {"t": [], "q": [], "ball": [], "ball_est": [], "racket": [], "t_hit": []}
            if keep_trajectory
            else None
        )
        site = int(sim.model.site(self.preset.site).id) if keep_trajectory else -1
        guard = getattr(controller, "in_range", None)  # a learned law's command check
        core = self._fast_tick(controller, sensed) if fast is not False else None
        if fast and core is None:
            from prioctl.errors import InvalidParameterError

            raise InvalidParameterError(
                "fast", "BouncingEpisode.run", "False or None for this controller", fast
            )
        if core is not None:
            core.sq[:] = 0.0
        k = 0
        limit = (cap + 2) * (strat.flight + 0.5) + 2.0
        # the episode's end tests, on views of the ball's state (what sim.ball_state() copies)
        ball_p, ball_v = sim.ball_views()
        hit_below, missed_below = strat.plane + 0.1, strat.plane - ev.miss_margin
        target_x, target_y = float(strat.target[0]), float(strat.target[1])
        reach, quiet = ev.workspace_radius, _QUIET + strat.flight
        t = 0.0
        while t < limit:
            t = k * dt
            if core is None:
                q, qd = sim.q, sim.qd
                q_true = q
                if sensor is not None:  # what the controller reads of its joints
                    q, qd = (a.copy() for a in sensor.update(q, qd))
                st = self.stack.evaluate_kinematics(robot.site_kinematics(q, qd))
            else:
                st = core.observe()
                q = q_true = core.q
            if plan is not None and t >= plan.t_hit and not from_model:
                # the hit is due: plan the next bounce from the model's outgoing ball
                p, v = strat.after_hit(plan)
                age = t - plan.t_hit
                p = p + v * age
                p[2] -= 0.5 * strat.g * age * age
                v = v.copy()
                v[2] -= strat.g * age
                nxt = strat.plan(t, p, v)
                if nxt is not None:
                    plan = nxt
                    from_model = True
                    epoch = kf.restarts
                    runner = self._start(st, plan, t)
            if lag:
                seen.append(ball_p.copy())
            if k % cam_every == 0:
                true_p = seen[0] if lag else ball_p  # what the camera saw
                kf.update(t, true_p + noise_rng.normal(scale=sigma, size=3))
                fresh = (
                    kf.ready and kf.updates >= _SETTLED and (not from_model or kf.restarts > epoch)
                )
                if plan is not None and from_model and t >= plan.t_hit + 0.5:
                    plan = None  # a model plan the filter never confirmed: wait for the filter
                if plan is None and fresh:
                    p, v = kf.state(t)
                    plan = strat.plan(t, p, v)
                    from_model = False
                    if plan is not None:
                        runner = self._start(st, plan, t)
                elif plan is not None and fresh and t < plan.t_hit - _REPLAN_MIN:
                    p, v = kf.state(t)
                    new = strat.plan(t, p, v)
                    if new is not None:
                        if predicted_now is None and v[2] > 0 and hits > 0:
                            predicted_now = apex_of(p, v).tolist()
                        from_model = False
                        plan = new
                        g, gd = self._goals(plan)
                        runner.set_goal(g, gd, time_to_go=plan.t_hit - t)
            if core is None:
                xdd = runner.desired_acceleration(st.x, st.xd, kp, kd)
                u = controller(q, qd, xdd, st)
                if guard is not None and not guard(u):
                    reason = "law_out_of_range"  # never sent to the robot (check_output)
                    break
                miss = st.jacobian @ u + st.drift - xdd
                sq_task += miss * miss
                sq_desired += xdd * xdd
                clipped += sim.step(u, q, qd).clipped
                runner.step(dt)
            else:
                if traj is not None:
                    q_true = sim.q  # a copy of the true state, which the step overwrites
                code = core.act(runner)
                if code < 0:
                    reason = "law_out_of_range"
                    break
                clipped += code
            k += 1
            if traj is not None:
                traj["t"].append(t)
                traj["q"].append(q_true)
                traj["ball"].append(ball_p.copy())
                traj["ball_est"].append(kf.state(t)[0] if kf.ready else np.full(3, np.nan))
                traj["racket"].append(sim.data.site_xpos[site].copy())
                traj["t_hit"].append(np.nan if plan is None else plan.t_hit)
            if on_tick is not None:
                on_tick(k * dt, hits)
            vz = float(ball_v[2])
            if prev_vz < 0 <= vz and ball_p[2] < hit_below and t - last_hit_t > 0.1:
                hits += 1
                last_hit_t = t
                hit_times.append(t)
                if hits >= cap:
                    reason = "cap"
                    break
                if lvl.per_hit:
                    tx, ty = hit_rng.standard_normal(2)
                    lo, hi = lvl.restitution or (ev.restitution, ev.restitution)
                    pending = (float(tx), float(ty), float(lo + (hi - lo) * hit_rng.uniform()))
            if pending is not None and not sim.ball_touches():
                self._kick(pending, lvl)
                drawn.append(pending)
                pending = None
                vz = float(ball_v[2])
            if prev_vz > 0 >= vz and hits > 0:
                bp = ball_p.copy()
                apex_errors.append(float(np.linalg.norm(bp - strat.target)))
                if predicted_now is not None:
                    predicted.append((predicted_now, bp.tolist()))
                predicted_now = None
            prev_vz = vz
            if ball_p[2] < missed_below:
                reason = "missed"
                break
            if math.hypot(ball_p[0] - target_x, ball_p[1] - target_y) > reach:
                reason = "out of reach"
                break
            if t - max(last_hit_t, 0.0) > quiet:
                reason = "timeout"
                break
        if core is not None:
            sq_task, sq_desired = core.sq[0], core.sq[1]
        result = EpisodeResult(
            hits=hits,
            end_reason=reason,
            duration=t,
            apex_errors=apex_errors,
            predicted_apex=predicted,
            clipped=clipped,
            disturbances=drawn,
            level=lvl.name,
            task_sq=sq_task.tolist(),
            desired_sq=sq_desired.tolist(),
            hit_times=hit_times,
        )
        if traj is not None:
            result.trajectory = {key: np.asarray(val) for key, val in traj.items()}
        return result


class _FastTick:
    """The per-tick work of :meth:`BouncingEpisode.run` on preallocated buffers (its fast path).

    The same functions as the reference path, fused where they were a dozen small NumPy
    calls: the task rows from one Pinocchio pass and one compiled kernel (the buffers of a
    :class:`~prioctl.teacher.TeacherLoop`, equal to ``evaluate_kinematics(site_kinematics())``
    to the bit); the DMP's desired acceleration, and the law's order of the primitives, in
    one kernel; the law's own :meth:`~prioctl.laws.law.PrioritizedLaw.control_vector` (or
    the teacher's compiled tick, :meth:`TeacherLoop.command`, as ``OracleController``);
    Pinocchio's RNEA; the command guard, the task error and the clipped torque written to
    the controls in one kernel; MuJoCo's step; the DMP step in place
    (:meth:`~prioctl.dmp.DMPRunner.step_in_place`).  Nothing is allocated per tick.
    ``tests/test_fast_episode.py`` holds the two paths to the same hits and trajectories.
    """

    def __init__(
        self,
        episode: BouncingEpisode,
        controller: LawController | OracleController,
        sensor: JointSensor | None = None,
    ) -> None:
        import mujoco

        from prioctl import _kernels as kern
        from prioctl.teacher import PrioritizedTeacher, TeacherLoop

        sim, robot = episode.sim, episode.robot
        p = controller.preset if isinstance(controller, OracleController) else episode.preset
        teacher = controller.teacher if isinstance(controller, OracleController) else None
        self.loop = loop = TeacherLoop(
            sim,
            episode.stack,
            teacher if teacher is not None else PrioritizedTeacher("identity"),
            p.q0,
            p.kp_null,
            p.kd_null,
            state=None if sensor is None else (sensor.q, sensor.qd),
        )
        assert loop._observe_fast is not None  # _fast_tick checked what it needs
        self.sim = sim
        # with a sensor, each tick first reads the joints (the true state's views) into it
        live = sim.state_views()
        assert live is not None
        self._sense = None if sensor is None else (sensor.update, *live)
        m, nv = episode.stack.dim, robot.nv
        self.kp, self.kd = episode.kp, episode.kd
        self.xdd = np.zeros(m)
        self.sq = np.zeros((2, m))  # Σ (J u + J̇q̇ − ẍ)², Σ ẍ² per component
        self.q, self.qd = loop.q, loop.qd  # views of the simulation's state, or the sensor's
        if isinstance(controller, LawController):
            law = controller.law
            self._law = law
            # PrioritizedLaw.control_vector's arithmetic on its own arrays: the stacked input
            # v = [ẍ; q̇; q; 1] (filled by the kernel), u = v θ, plus each kernel plan's offset
            self._theta, self._plans = law._theta, tuple(law._plans)
            self.index = np.asarray(controller.index, dtype=np.int64)
            self.lo, self.hi = law._lo, law._hi
        else:
            self._law = None
            self._theta, self._plans = None, ()
            self.index = np.zeros(0, dtype=np.int64)
            self.lo, self.hi = np.zeros(0), np.zeros(0)  # the teacher's commands: no guard
        self.v = np.empty(self.index.shape[0] + 2 * nv + 1)
        self.dt = sim.control_dt
        self.u: FloatArray = np.zeros(nv)
        fk, jacobians, model, data, q, qd, zero, rows, args = loop._observe_fast
        self._observe = (fk, jacobians, model, data, q, qd, zero, rows, args)
        self._state = loop._buffers
        self._desired = (
            kern.tick_desired,
            loop._buf,
            self.kp,
            self.kd,
            self.xdd,
            self.index,
            self.v,
        )
        self._send = (kern.tick_send, loop._buf, self.xdd, self.lo, self.hi, self.sq)
        self._check = kern.tick_check
        pin = robot._pin
        self._fresh = sim.rnea_fresh  # RNEA hands back a new array (else it is copied)
        self._physics = (
            pin.rnea,
            robot.model,
            robot.data,
            sim.data.ctrl,
            mujoco.mj_step,
            sim.model,
            sim.data,
            sim.substeps,
        )

    def current(self, controller: Controller) -> bool:
        """Whether this state still matches ``controller`` (a law's guard limits are replaced,
        not changed in place, by ``set_command_margin``; so are its parameters)."""
        law = self._law
        if law is None:
            return True
        assert isinstance(controller, LawController)
        return (
            controller.law is law
            and law._lo is self.lo
            and law._hi is self.hi
            and law._theta is self._theta
            and tuple(law._plans) == self._plans
        )

    def observe(self) -> TaskState:
        """The task rows at the simulation's state, or at the sensor's estimate of it after
        reading the joints (:meth:`TeacherLoop.observe`)."""
        if self._sense is not None:
            update, q_true, qd_true = self._sense
            update(q_true, qd_true)
        fk, jacobians, model, data, q, qd, zero, rows, args = self._observe
        fk(model, data, q, qd, zero)
        jacobians(model, data)
        rows(*args)
        self.loop._state = self._state
        return self._state

    def act(self, runner: DMPRunner) -> int:
        """One tick from the observed state: u, the guard, computed torque, physics, the DMP
        step.  Returns -1 when the guard refused u (nothing was sent, nothing stepped), else
        1 when a torque was clipped, 0 when not."""
        desired, buf, kp, kd, xdd, index, v = self._desired
        q, qd = self.q, self.qd
        desired(buf, runner._y, runner._k, kp, kd, xdd, index, v, q, qd)
        if self._theta is not None:
            u = v @ self._theta
            for plan in self._plans:
                u += plan.offset(v)
        else:
            u = self.loop.command(xdd)
        self.u = u
        send, buf, xdd, lo, hi, sq = self._send
        sim = self.sim
        if sim.actuation_effects:  # the delay's queue and the noise live in Simulation.step
            if not self._check(buf, u, xdd, lo, hi, sq):
                return -1
            code = int(sim.step(u, q, qd).clipped)
        else:
            rnea, model, data, ctrl, step, mj_model, mj_data, substeps = self._physics
            tau = rnea(model, data, q, qd, u)  # = Robot.inverse_dynamics
            if not self._fresh:
                tau = tau.copy()  # clipped in place below
            code = send(buf, u, xdd, lo, hi, sq, tau, ctrl)
            if code < 0:
                return -1
            step(mj_model, mj_data, substeps)
        runner.step_in_place(self.dt)
        return int(code)


# -- controllers ------------------------------------------------------------------------------


class LawController:
    """A learned law: u = law.control(q, q̇, ẍ), ẍ reordered from the preset's stack."""

    def __init__(self, law: Any, stack: TaskStack) -> None:
        from prioctl.errors import ShapeMismatchError, UnknownNameError

        self.law = law
        names = [t.name for t in stack.tasks]
        for n, d in law.primitives.items():
            if n not in names:
                raise UnknownNameError("primitive", n, names, where="the evaluation preset")
            task = stack.tasks[names.index(n)]
            if task.dim != d:
                raise ShapeMismatchError(f"task of primitive {n!r} in the preset", d, task.dim)
        self.index = np.concatenate(
            [
                np.arange(stack.slices[names.index(n)].start, stack.slices[names.index(n)].stop)
                for n in law.primitives
            ]
        )

    def __call__(
        self, q: FloatArray, qd: FloatArray, xdd: FloatArray, tasks: TaskState
    ) -> FloatArray:
        out: FloatArray = self.law.control_vector(q, qd, xdd[self.index])
        return out

    def in_range(self, u: FloatArray) -> bool:
        """The law's :meth:`~prioctl.laws.law.PrioritizedLaw.in_range` (command guard)."""
        return bool(self.law.in_range(u))


class OracleController:
    """The analytic teacher: the preset's primitives in priority order, then u₀."""

    def __init__(self, preset: Preset, stack: TaskStack, metric: str = "identity") -> None:
        from prioctl.teacher import PrioritizedTeacher

        self.preset = preset
        self.stack = stack
        self.teacher = PrioritizedTeacher(metric)  # type: ignore[arg-type]
        self.names = [t.name for t in stack.tasks]
        self.robot: Robot | None = preset.robot() if self.teacher.needs_mass else None

    def __call__(
        self, q: FloatArray, qd: FloatArray, xdd: FloatArray, tasks: TaskState
    ) -> FloatArray:
        from prioctl.teacher import nullspace_control

        p = self.preset
        u0 = nullspace_control(q, qd, p.q0, p.kp_null, p.kd_null)
        rhs = xdd - tasks.drift
        mass = None
        if self.teacher.needs_mass:
            assert self.robot is not None
            mass = self.robot.mass_matrix(q)
        return self.teacher.solve_stacked(tasks.jacobian, rhs, self.stack.sizes, u0, mass=mass)


class NullspaceController:
    """u = u₀ only: no primitive at all (a baseline that must fail)."""

    def __init__(self, preset: Preset) -> None:
        self.preset = preset

    def __call__(
        self, q: FloatArray, qd: FloatArray, xdd: FloatArray, tasks: TaskState
    ) -> FloatArray:
        from prioctl.teacher import nullspace_control

        p = self.preset
        return nullspace_control(q, qd, p.q0, p.kp_null, p.kd_null)
