"""MuJoCo and Pinocchio on the same MJCF must agree: site pose, Jacobian, mass matrix.

``prioctl robot check`` prints these figures; the tests hold them below 1e-8.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from prioctl.robot import Robot


@dataclass(frozen=True)
class Agreement:
    """Largest disagreement over the sampled configurations.

    Attributes:
        n: number of configurations compared.
        position: max |Δ| of the site position [m].
        rotation: max |Δ| of the site rotation matrix entries [-].
        jacobian: max |Δ| of the 6×nv site Jacobian entries.
        mass_matrix: max |Δ| of M(q) entries relative to max |M(q)|.
    """

    n: int
    position: float
    rotation: float
    jacobian: float
    mass_matrix: float

    def worst(self) -> float:
        return max(self.position, self.rotation, self.jacobian, self.mass_matrix)


def compare_models(robot: Robot, *, n: int = 100, seed: int = 0) -> Agreement:
    """Compare MuJoCo and Pinocchio on ``n`` uniform random configurations within limits."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(robot.mjcf_text)
    data = mujoco.MjData(model)
    site_id = model.site(robot.site).id
    qadr = np.array([model.joint(j).qposadr[0] for j in robot.joint_names])
    dadr = np.array([model.joint(j).dofadr[0] for j in robot.joint_names])
    rng = np.random.default_rng(seed)
    worst = np.zeros(4)
    jp = np.zeros((3, model.nv))
    jr = np.zeros((3, model.nv))
    full_m = np.zeros((model.nv, model.nv))
    zero = np.zeros(robot.nv)
    for _ in range(n):
        q = rng.uniform(robot.lower, robot.upper)
        data.qpos[qadr] = q
        mujoco.mj_forward(model, data)
        mujoco.mj_jacSite(model, data, jp, jr, site_id)
        mujoco.mj_fullM(model, data, full_m)
        kin = robot.site_kinematics(q, zero)
        j_mj = np.vstack([jp[:, dadr], jr[:, dadr]])
        m_mj = full_m[np.ix_(dadr, dadr)]
        m_pin = robot.mass_matrix(q)
        errs = (
            np.abs(kin.position - data.site_xpos[site_id]).max(),
            np.abs(kin.rotation - data.site_xmat[site_id].reshape(3, 3)).max(),
            np.abs(kin.jacobian - j_mj).max(),
            np.abs(m_pin - m_mj).max() / np.abs(m_mj).max(),
        )
        worst = np.maximum(worst, errs)
    return Agreement(n, *(float(w) for w in worst))
