"""A Kalman filter for a ball in ballistic flight, observed in position with noise.

State s = [p; v] (6,), model p' = p + v dt − ½ g dt² e_z, v' = v − g dt e_z (air drag
neglected, as in the paper's Sect. IV-B).  Observations are positions with isotropic
Gaussian noise (the paper used stereo vision).  A bounce is not in the model: when an
observation falls outside the gate (Mahalanobis distance of the innovation), the filter
restarts from the last observations.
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
        self._cache: tuple[float, FloatArray, FloatArray] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget everything (the next two observations start the filter)."""
        self.x: FloatArray | None = None  # (6,)
        self.P: FloatArray | None = None  # (6, 6)
        self.t: float | None = None
        self._first: tuple[float, FloatArray] | None = None
        self.restarts = 0
        self.updates = 0  # observations fused since the last (re)start

    @property
    def ready(self) -> bool:
        return self.x is not None

    def _model(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """Transition F and process noise Q for a step dt (cached: the camera rate is fixed)."""
        if self._cache is not None and self._cache[0] == dt:
            return self._cache[1], self._cache[2]
        f: FloatArray = np.eye(6)
        f[:3, 3:] = dt * np.eye(3)
        q = self.accel_noise**2
        qb = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
        big_q: FloatArray = np.asarray(np.kron(qb, np.eye(3)), dtype=np.float64)
        self._cache = (dt, f, big_q)
        return f, big_q

    def _predict(self, dt: float) -> None:
        assert self.x is not None and self.P is not None
        f, big_q = self._model(dt)
        self.x = f @ self.x
        self.x[2] -= 0.5 * self.g * dt * dt
        self.x[5] -= self.g * dt
        self.P = f @ self.P @ f.T + big_q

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
            self.P = np.diag([r2] * 3 + [2 * r2 / dt**2 + (self.g * dt) ** 2 / 4] * 3)
            self.t = t
            return False
        assert self.t is not None and self.P is not None
        self._predict(t - self.t)
        self.t = t
        r = self.sigma**2 * np.eye(3)
        s = self.P[:3, :3] + r
        innov = z - self.x[:3]
        s_inv = np.linalg.inv(s)
        d2 = float(innov @ s_inv @ innov)
        if d2 > self.gate**2:
            restarts = self.restarts + 1
            self.reset()
            self.restarts = restarts
            self.updates = 1
            self._first = (t, z)
            return True
        k = self.P[:, :3] @ s_inv  # (6, 3)
        self.x = self.x + k @ innov
        self.P = self.P - k @ self.P[:3, :]  # (I − K H) P with H = [I 0]
        return False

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
