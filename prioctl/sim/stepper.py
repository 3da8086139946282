"""The 500 Hz control loop on MuJoCo: commanded q̈ → computed torque → clipped → physics.

The command is u = q̈ (DESIGN.md §3).  Each control tick the stepper turns u into joint
torques by inverse dynamics on the Pinocchio model of the same MJCF,
τ = M(q) u + C(q, q̇) q̇ + g(q), clips τ at the per-joint torque limits declared by the
MJCF's motors (``ctrlrange``), holds it for ``physics_rate / control_rate`` physics steps
(zero-order hold) and reports whether any joint was clipped: a law that asks for the
impossible does not get it.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from prioctl._kernels import clip_in_place, clip_to_ctrl
from prioctl.errors import ModelError, ShapeMismatchError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.preset import Preset
    from prioctl.robot import Robot

    FloatArray = NDArray[np.float64]


def load_scene_model(scene_text: str, assets: dict[str, str], *, where: str = "<scene>") -> Any:
    """A MuJoCo model from scene text whose ``<include>``s name entries of ``assets``."""
    import mujoco

    try:
        return mujoco.MjModel.from_xml_string(
            scene_text, assets={k: v.encode("utf-8") for k, v in assets.items()}
        )
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "parse error"
        raise ModelError(f"Cannot load MJCF {where} with MuJoCo: {first}") from None


class StepResult(NamedTuple):
    """What one control tick applied (immutable; a named tuple, cheap to make every tick).

    Attributes:
        torque: the applied (clipped) joint torques, shape (nv,) [N m].
        clipped: True when any joint's requested torque exceeded its limit.
    """

    torque: FloatArray
    clipped: bool


class Simulation:
    """A preset's MuJoCo scene driven at the control rate through computed torque.

    Args:
        preset: the preset (scene, control rate, physics timestep).
        robot: its Pinocchio robot (built from the preset when omitted).
        scene_text, robot_text: override the files' texts (e.g. the MJCF embedded in a
            recording), keeping the preset's file names for ``<include>``.
    """

    def __init__(
        self,
        preset: Preset,
        robot: Robot | None = None,
        *,
        scene_text: str | None = None,
        robot_text: str | None = None,
    ) -> None:
        import mujoco

        self._mj = mujoco
        self.preset = preset
        self.robot = robot if robot is not None else preset.robot()
        scene = scene_text if scene_text is not None else preset.scene_text
        rtext = robot_text if robot_text is not None else self.robot.mjcf_text
        self.model = load_scene_model(
            scene, {preset.mjcf_path.name: rtext}, where=str(preset.scene_path)
        )
        self.model.opt.timestep = preset.physics_timestep
        self.data = mujoco.MjData(self.model)
        m = self.model
        qadr, dadr, act, lim = [], [], [], []
        trn = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
        for name in self.robot.joint_names:
            try:
                j = m.joint(name)
            except KeyError:
                raise ModelError(
                    f"{preset.scene_path}: the scene has no joint {name!r} of the robot"
                ) from None
            qadr.append(int(j.qposadr[0]))
            dadr.append(int(j.dofadr[0]))
            if j.id not in trn:
                raise ModelError(f"{preset.scene_path}: joint {name!r} has no motor actuator")
            a = trn[j.id]
            act.append(a)
            lim.append(float(m.actuator_ctrlrange[a, 1]) if m.actuator_ctrllimited[a] else np.inf)
        self.qpos_index = np.array(qadr)
        self.dof_index = np.array(dadr)
        self.actuator_index = np.array(act)
        self.torque_limit = np.array(lim)  # (nv,) [N m]
        self._contiguous = bool(
            np.all(np.diff(self.qpos_index) == 1)
            and np.all(np.diff(self.dof_index) == 1)
            and np.all(np.diff(self.actuator_index) == 1)
        )
        self._q_sl = slice(int(self.qpos_index[0]), int(self.qpos_index[-1]) + 1)
        self._v_sl = slice(int(self.dof_index[0]), int(self.dof_index[-1]) + 1)
        self._a_sl = slice(int(self.actuator_index[0]), int(self.actuator_index[-1]) + 1)
        # views of the MjData arrays (fixed for the data's lifetime), read every tick
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        zero = np.zeros(self.robot.nv)
        probe = self.robot.inverse_dynamics(zero, zero, zero)
        self.rnea_fresh = bool(probe.flags.owndata) and probe is not self.robot.inverse_dynamics(
            zero, zero, zero
        )
        """Whether Pinocchio's RNEA hands back a new array each call (then it is clipped in
        place, not copied)."""
        ratio = 1.0 / (preset.control_rate * preset.physics_timestep)
        self.substeps = round(ratio)
        self.control_dt = self.substeps * preset.physics_timestep  # [s]
        try:
            self.ball_body = int(m.body(preset.ball_body).id)
        except KeyError:
            self.ball_body = -1
        if self.ball_body >= 0 and m.body_jntnum[self.ball_body] == 1:
            j = int(m.body_jntadr[self.ball_body])
            self._ball_q = int(m.jnt_qposadr[j])
            self._ball_v = int(m.jnt_dofadr[j])
        else:
            self._ball_q = self._ball_v = -1
        # the robot's links (the bodies its joints move) and the nominal values a mismatch
        # changes, restored by clear_mismatch()
        self.link_bodies = np.array(
            [int(m.jnt_bodyid[m.joint(n).id]) for n in self.robot.joint_names]
        )
        self._nominal = (
            m.body_mass.copy(),
            m.body_inertia.copy(),
            m.dof_damping.copy(),
            m.dof_frictionloss.copy(),
        )
        self.delay = 0  # [control periods] of actuation delay
        self.torque_noise: FloatArray | None = None  # (nv,) [N m] standard deviations
        self._noise_rng: np.random.Generator | None = None
        self._queue: deque[FloatArray] = deque()
        self.mismatched = False
        self._ball_geoms = (
            np.flatnonzero(m.geom_bodyid == self.ball_body) if self.ball_body >= 0 else np.zeros(0)
        )

    # -- state ----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> FloatArray:
        """Robot joint positions (nq,) [rad] (a copy)."""
        out: FloatArray = (
            self._qpos[self._q_sl].copy() if self._contiguous else self._qpos[self.qpos_index]
        )
        return out

    @property
    def qd(self) -> FloatArray:
        """Robot joint velocities (nv,) [rad/s] (a copy)."""
        out: FloatArray = (
            self._qvel[self._v_sl].copy() if self._contiguous else self._qvel[self.dof_index]
        )
        return out

    def state_views(self) -> tuple[FloatArray, FloatArray] | None:
        """Views (not copies) of the robot's joint positions and velocities in the MuJoCo
        data, which the next step overwrites; None when the robot's joints are not
        contiguous in it (then use :attr:`q`, :attr:`qd`)."""
        if not self._contiguous:
            return None
        return self._qpos[self._q_sl], self._qvel[self._v_sl]

    def reset(
        self,
        q: FloatArray,
        qd: FloatArray | None = None,
        *,
        ball_pos: FloatArray | None = None,
        ball_vel: FloatArray | None = None,
    ) -> None:
        """Set the robot (and optionally the ball) state and time 0."""
        mj = self._mj
        n = self.robot.nq
        q = np.asarray(q, dtype=float)
        if q.shape != (n,):
            raise ShapeMismatchError("q", (n,), q.shape)
        mj.mj_resetData(self.model, self.data)
        self._queue.clear()
        self.data.qpos[self.qpos_index] = q
        if qd is not None:
            qd = np.asarray(qd, dtype=float)
            if qd.shape != (n,):
                raise ShapeMismatchError("qd", (n,), qd.shape)
            self.data.qvel[self.dof_index] = qd
        if self._ball_q >= 0:
            if ball_pos is not None:
                self.data.qpos[self._ball_q : self._ball_q + 3] = ball_pos
                self.data.qpos[self._ball_q + 3 : self._ball_q + 7] = (1.0, 0.0, 0.0, 0.0)
            if ball_vel is not None:
                self.data.qvel[self._ball_v : self._ball_v + 3] = ball_vel
        mj.mj_forward(self.model, self.data)

    # -- the simulated robot differing from the model --------------------------------------
    def set_mismatch(
        self,
        *,
        mass_factor: FloatArray | None = None,
        inertia_factor: FloatArray | None = None,
        damping: FloatArray | float = 0.0,
        friction: FloatArray | float = 0.0,
        delay: int = 0,
        torque_noise: FloatArray | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        """Make the simulated robot differ from the Pinocchio model that computes torques.

        Call it before :meth:`reset` (``mj_setConst`` uses the data as scratch).  With a
        delay of d periods the first command's torque acts for the first d + 1 periods.

        Args:
            mass_factor, inertia_factor: per link (nv,), multiply the MJCF's mass and
                rotational inertia (None: nominal).
            damping: viscous damping added to each robot joint's [N m s/rad], (nv,) or one
                value.
            friction: Coulomb friction added to each robot joint's (MuJoCo
                ``frictionloss``) [N m], (nv,) or one value.
            delay: actuation delay [control periods].
            torque_noise: per joint (nv,) or one value, the standard deviation [N m] of a Gaussian
                torque added to the applied (clipped) torque, drawn anew every control
                period from ``rng`` (None: no noise).
            rng: the generator of the torque noise (needed with ``torque_noise``).
        """
        self.clear_mismatch()
        if torque_noise is not None:
            if rng is None:
                raise ValueError("set_mismatch: torque_noise needs its rng")
            nv = self.robot.nv
            self.torque_noise = np.broadcast_to(np.asarray(torque_noise, float), (nv,)).copy()
            self._noise_buf = np.empty(nv)
            self._noise_rng = rng
        m = self.model
        b = self.link_bodies
        if mass_factor is not None:
            m.body_mass[b] = self._nominal[0][b] * np.asarray(mass_factor)
        if inertia_factor is not None:
            m.body_inertia[b] = self._nominal[1][b] * np.asarray(inertia_factor)[:, None]
        m.dof_damping[self.dof_index] = self._nominal[2][self.dof_index] + damping
        m.dof_frictionloss[self.dof_index] = self._nominal[3][self.dof_index] + friction
        self.delay = int(delay)
        self._queue.clear()
        self._mj.mj_setConst(m, self.data)
        self.mismatched = True

    def clear_mismatch(self) -> None:
        """Back to the MJCF's robot (the model the controller uses)."""
        if not self.mismatched:
            return
        m = self.model
        m.body_mass[:] = self._nominal[0]
        m.body_inertia[:] = self._nominal[1]
        m.dof_damping[:] = self._nominal[2]
        m.dof_frictionloss[:] = self._nominal[3]
        self.delay = 0
        self.torque_noise = None
        self._noise_rng = None
        self._queue.clear()
        self._mj.mj_setConst(m, self.data)
        self.mismatched = False

    def ball_touches(self) -> bool:
        """Whether the ball is in contact with anything now."""
        d = self.data
        n = int(d.ncon)
        if n == 0 or self._ball_geoms.size == 0:
            return False
        g1, g2 = d.contact.geom1[:n], d.contact.geom2[:n]
        return bool(np.isin(g1, self._ball_geoms).any() or np.isin(g2, self._ball_geoms).any())

    def set_ball_velocity(self, vel: FloatArray) -> None:
        """Set the ball's linear velocity (3,) [m/s] (its spin is kept)."""
        self.data.qvel[self._ball_v : self._ball_v + 3] = vel

    def ball_views(self) -> tuple[FloatArray, FloatArray]:
        """Views (not copies) of the ball's position (3,) [m] and linear velocity (3,) [m/s]
        in the MuJoCo data, which every step overwrites (:meth:`ball_state` copies)."""
        self.ball_state()  # the same error without a ball
        return (
            self.data.qpos[self._ball_q : self._ball_q + 3],
            self.data.qvel[self._ball_v : self._ball_v + 3],
        )

    def ball_state(self) -> tuple[FloatArray, FloatArray]:
        """True ball position (3,) [m] and velocity (3,) [m/s]."""
        if self._ball_q < 0:
            raise ModelError(
                f"{self.preset.scene_path}: the scene has no free ball body (ball bouncing "
                "needs one; for a robot without a ball, score laws with prioctl.track)"
            )
        pos: FloatArray = self.data.qpos[self._ball_q : self._ball_q + 3].copy()
        vel: FloatArray = self.data.qvel[self._ball_v : self._ball_v + 3].copy()
        return pos, vel

    # -- stepping -------------------------------------------------------------------------
    @property
    def actuation_effects(self) -> bool:
        """Whether :meth:`step` delays or perturbs the torque (then every fast loop goes
        through it)."""
        return self.delay > 0 or self.torque_noise is not None

    def torque_for(self, q: FloatArray, qd: FloatArray, u: FloatArray) -> tuple[FloatArray, bool]:
        """Computed torque for command u at (q, q̇), clipped; and whether it was clipped."""
        tau = self.robot.inverse_dynamics(q, qd, u).copy()
        clipped = bool(clip_in_place(tau, self.torque_limit))
        return tau, clipped

    def step(
        self, u: FloatArray, q: FloatArray | None = None, qd: FloatArray | None = None
    ) -> StepResult:
        """Apply command u = q̈ (nv,) [rad/s²] for one control period.

        ``q``/``qd`` may be passed when the caller already read them this tick.
        """
        if q is None:
            q = self.q
        if qd is None:
            qd = self.qd
        if self.actuation_effects:
            tau, clipped = self.torque_for(q, qd, u)
            if self.delay > 0:  # the torque of tick k acts at tick k + delay
                self._queue.append(tau)
                tau = self._queue.popleft() if len(self._queue) > self.delay else self._queue[0]
            if self.torque_noise is not None:
                # = rng.normal(0, sd): NumPy draws loc + scale·z, the same bits, cheaper
                assert self._noise_rng is not None
                z = self._noise_rng.standard_normal(out=self._noise_buf)
                z *= self.torque_noise
                tau = tau + z
            if self._contiguous:
                self._ctrl[self._a_sl] = tau
            else:
                self._ctrl[self.actuator_index] = tau
        else:  # clip and write the controls in one compiled call
            tau = self.robot.inverse_dynamics(q, qd, u)
            if not self.rnea_fresh:
                tau = tau.copy()
            clipped = clip_to_ctrl(tau, self.torque_limit, self._ctrl, self.actuator_index, tau)
        self._mj.mj_step(self.model, self.data, self.substeps)
        return StepResult(tau, clipped)

    def step_physics(self, n: int = 1) -> None:
        """Advance physics n steps with the current controls (raw stepping)."""
        self._mj.mj_step(self.model, self.data, n)
