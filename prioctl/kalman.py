"""A Kalman filter for a ball in ballistic flight, observed in position with noise.

State s = [p; v] (6,), model p' = p + v dt − ½ g dt² e_z, v' = v − g dt e_z (air drag
neglected, as in the paper's Sect. IV-B).  Observations are positions with isotropic
Gaussian noise (the paper used stereo vision).  A bounce is not in the model: when an
observation falls outside the gate (Mahalanobis distance of the innovation), the filter
restarts from the last observations.

The covariance keeps the structure P = P₂ ⊗ I₃ (one 2 × 2 position–velocity block shared by
the three axes): the first P is of that form, and F = F₂ ⊗ I₃, Q = Q₂ ⊗ I₃, H = [I₃ 0] and
R = σ² I₃ preserve it.  So the innovation covariance S = (P₂[0,0] + σ²) I₃ is a scalar
times the identity and the update needs no matrix inverse: with s = P₂[0,0] + σ²,

    K = (P₂[:, 0] / s) ⊗ I₃,  d² = ‖z − p̂‖² / s,  P₂ ← P₂ − P₂[:, 0] P₂[0, :] / s,

the textbook filter's numbers to rounding (``tests/test_kalman.py`` holds them equal to
1e-12).  The update runs in one compiled call (``prioctl._kernels.kalman_update``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from prioctl.errors import InvalidParameterError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

GRAVITY = 9.81  # [m/s²]


class BallKalmanFilter:
    """Ballistic Kalman filter with innovation gating and restart.

    Args:
        sigma: observation noise per axis [m].
        accel_noise: process noise, white acceleration spectral density [m/s²/√Hz]: covers
            drag and model error.
        gate: innovation Mahalanobis distance (χ, 3 dof) above which the filter restarts.
        gravity: [m/s²].
    """

    def __init__(
        self,
        sigma: float = 0.003,
        *,
        accel_noise: float = 0.1,
        gate: float = 6.0,
        gravity: float = GRAVITY,
    ) -> None:
        if not sigma > 0:
            raise InvalidParameterError("sigma", "BallKalmanFilter", "> 0 [m]", sigma)
        if not accel_noise >= 0:
            raise InvalidParameterError("accel_noise", "BallKalmanFilter", "≥ 0", accel_noise)
        self.sigma = float(sigma)
        self.accel_noise = float(accel_noise)
        self.gate = float(gate)
        self.g = float(gravity)
        self.reset()

    def reset(self) -> None:
        """Forget everything (the next two observations start the filter)."""
        self.x: FloatArray | None = None  # (6,)
        self.P2: FloatArray | None = None  # (2, 2): P = P2 ⊗ I3
        self.t: float | None = None
        self._first: tuple[float, FloatArray] | None = None
        self.restarts = 0
        self.updates = 0  # observations fused since the last (re)start

    @property
    def ready(self) -> bool:
        return self.x is not None

    @property
    def P(self) -> FloatArray | None:
        """The state covariance (6, 6), P₂ ⊗ I₃ (None before the filter starts)."""
        if self.P2 is None:
            return None
        out: FloatArray = np.asarray(np.kron(self.P2, np.eye(3)), dtype=np.float64)
        return out

    def update(self, t: float, z: FloatArray) -> bool:
        """Fuse an observed position z (3,) at time t [s]; True when the filter restarted."""
        z = np.asarray(z, dtype=np.float64)
        self.updates += 1
        if self.x is None:
            if self._first is None or t <= self._first[0]:
                self._first = (t, z)
                self.updates = 1
                return False
            t0, z0 = self._first
            dt = t - t0
            v = (z - z0) / dt
            v[2] -= 0.5 * self.g * dt  # mean velocity over the gap → velocity at t
            self.x = np.concatenate([z, v])
            r2 = self.sigma**2
            self.P2 = np.diag([r2, 2 * r2 / dt**2 + (self.g * dt) ** 2 / 4])
            self.t = t
            return False
        assert self.t is not None and self.P2 is not None
        from prioctl._kernels import kalman_update

        dt = t - self.t
        self.t = t
        if not kalman_update(
            self.x, self.P2, z, dt, self.sigma**2, self.accel_noise**2, self.g, self.gate**2
        ):
            return False
        restarts = self.restarts + 1
        self.reset()
        self.restarts = restarts
        self.updates = 1
        self._first = (t, z)
        return True

    def state(self, t: float | None = None) -> tuple[FloatArray, FloatArray]:
        """Estimated position and velocity, propagated ballistically to time t."""
        if self.x is None or self.t is None:
            raise InvalidParameterError(
                "state", "BallKalmanFilter", "available after 2 observations", None
            )
        p, v = self.x[:3].copy(), self.x[3:].copy()
        if t is not None and t != self.t:
            dt = t - self.t
            p = p + v * dt
            p[2] -= 0.5 * self.g * dt * dt
            v[2] -= self.g * dt
        return p, v
