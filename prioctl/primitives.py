"""A motor primitive: a task space, a DMP over it, and PD feedback on the DMP's state.

Its output is the desired task acceleration of the paper's Sect. I-A,
ẍ_i = π_i(x_i, ẋ_i, z) = ẍ_dmp(z) + k_p (x_dmp − x_i) + k_d (ẋ_dmp − ẋ_i),
so the executed motion is pulled back onto the DMP's when the robot lags it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from prioctl.dmp import DMP, DMPRunner
from prioctl.errors import ShapeMismatchError

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import ArrayLike, NDArray

    from prioctl.preset import Preset, PrimitiveSpec
    from prioctl.tasks import TaskState

    FloatArray = NDArray[np.float64]


class Primitive:
    """One primitive of a preset with its DMP.

    Args:
        spec: the preset's declaration (task space, feedback gains).
        dmp: a DMP with as many dimensions as the task space.
    """

    def __init__(self, spec: PrimitiveSpec, dmp: DMP) -> None:
        if dmp.params.n_dims != spec.task.dim:
            raise ShapeMismatchError(
                f"DMP of primitive {spec.name!r} (n_dims)", spec.task.dim, dmp.params.n_dims
            )
        self.spec = spec
        self.dmp = dmp

    @property
    def name(self) -> str:
        return self.spec.name

    @classmethod
    def from_preset(cls, preset: Preset, name: str, dmp: DMP | None = None) -> Primitive:
        """The preset's primitive ``name``; without ``dmp`` a shape-free (f = 0) DMP with the
        preset's constants, i.e. a goal/goal-velocity attractor."""
        spec = preset.primitive(name)
        if dmp is None:
            c = preset.dmp
            dmp = DMP.zero(
                spec.task.dim,
                n_basis=c.n_basis,
                alpha_z=c.alpha_z,
                alpha_g=c.alpha_g,
                beta_g=c.beta_g,
            )
        return cls(spec, dmp)

    def start(
        self,
        x0: ArrayLike,
        goal: ArrayLike,
        goal_velocity: ArrayLike = 0.0,
        *,
        duration: float,
        xd0: ArrayLike = 0.0,
    ) -> DMPRunner:
        """Start the DMP at the task state (x0, ẋ0) towards (g, ġ) over ``duration`` [s]."""
        return self.dmp.start(x0, goal, goal_velocity, duration=duration, yd0=xd0)

    def desired(self, runner: DMPRunner, task: TaskState) -> FloatArray:
        """π(x, ẋ, z): the desired task acceleration at the robot's task state."""
        return runner.desired_acceleration(task.x, task.xd, self.spec.kp, self.spec.kd)
