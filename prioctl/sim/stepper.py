"""The 500 Hz control loop on MuJoCo: commanded q̈ → computed torque → clipped → physics.

The command is u = q̈ (DESIGN.md §3).  Each control tick the stepper turns u into joint
torques by inverse dynamics on the Pinocchio model of the same MJCF,
τ = M(q) u + C(q, q̇) q̇ + g(q), clips τ at the per-joint torque limits declared by the
MJCF's motors (``ctrlrange``), holds it for ``physics_rate / control_rate`` physics steps
(zero-order hold) and reports whether any joint was clipped: a law that asks for the
impossible does not get it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl._kernels import clip_in_place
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


@dataclass(frozen=True)
class StepResult:
    """What one control tick applied.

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

    # -- state ----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> FloatArray:
        """Robot joint positions (nq,) [rad] (a copy)."""
        out: FloatArray = (
            self.data.qpos[self._q_sl].copy()
            if self._contiguous
            else self.data.qpos[self.qpos_index].copy()
        )
        return out

    @property
    def qd(self) -> FloatArray:
        """Robot joint velocities (nv,) [rad/s] (a copy)."""
        out: FloatArray = (
            self.data.qvel[self._v_sl].copy()
            if self._contiguous
            else self.data.qvel[self.dof_index].copy()
        )
        return out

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

    def ball_state(self) -> tuple[FloatArray, FloatArray]:
        """True ball position (3,) [m] and velocity (3,) [m/s]."""
        if self._ball_q < 0:
            raise ModelError(f"{self.preset.scene_path}: the scene has no free ball body")
        pos: FloatArray = self.data.qpos[self._ball_q : self._ball_q + 3].copy()
        vel: FloatArray = self.data.qvel[self._ball_v : self._ball_v + 3].copy()
        return pos, vel

    # -- stepping -------------------------------------------------------------------------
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
        tau, clipped = self.torque_for(q, qd, u)
        if self._contiguous:
            self.data.ctrl[self._a_sl] = tau
        else:
            self.data.ctrl[self.actuator_index] = tau
        self._mj.mj_step(self.model, self.data, self.substeps)
        return StepResult(torque=tau, clipped=clipped)

    def step_physics(self, n: int = 1) -> None:
        """Advance physics n steps with the current controls (raw stepping)."""
        self._mj.mj_step(self.model, self.data, n)
