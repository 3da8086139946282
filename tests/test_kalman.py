"""The ball's Kalman filter against the textbook filter with full matrices.

``BallKalmanFilter`` keeps P = P₂ ⊗ I₃ and updates in closed form (no matrix inverse).  The
textbook filter below is the general one, x ← F x + b, P ← F P Fᵀ + Q, S = H P Hᵀ + R,
K = P Hᵀ S⁻¹, with 6 × 6 matrices and ``numpy.linalg.inv``: the two must agree to 1e-12
on every state, covariance and restart, for any noise, rate and gate.
"""

from __future__ import annotations

import numpy as np
import pytest

from prioctl.kalman import BallKalmanFilter


class TextbookFilter:
    """The general linear Kalman filter (the form before the closed one), for reference."""

    def __init__(self, sigma: float, accel_noise: float, gate: float, g: float = 9.81) -> None:
        self.sigma, self.qa, self.gate, self.g = sigma, accel_noise**2, gate, g
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.t: float | None = None
        self.first: tuple[float, np.ndarray] | None = None
        self.restarts = 0

    def update(self, t: float, z: np.ndarray) -> bool:
        if self.x is None:
            if self.first is None or t <= self.first[0]:
                self.first = (t, z)
                return False
            t0, z0 = self.first
            dt = t - t0
            v = (z - z0) / dt
            v[2] -= 0.5 * self.g * dt
            self.x = np.concatenate([z, v])
            r2 = self.sigma**2
            self.P = np.diag([r2] * 3 + [2 * r2 / dt**2 + (self.g * dt) ** 2 / 4] * 3)
            self.t = t
            return False
        assert self.P is not None and self.t is not None
        dt = t - self.t
        self.t = t
        F = np.eye(6)
        F[:3, 3:] = dt * np.eye(3)
        Q = np.kron(np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * self.qa, np.eye(3))
        b = np.array([0, 0, -0.5 * self.g * dt * dt, 0, 0, -self.g * dt])
        x = F @ self.x + b
        P = F @ self.P @ F.T + Q
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        S = H @ P @ H.T + self.sigma**2 * np.eye(3)
        innov = z - H @ x
        S_inv = np.linalg.inv(S)
        if innov @ S_inv @ innov > self.gate**2:
            self.x = self.P = self.t = None
            self.first = (t, z)
            self.restarts += 1
            return True
        K = P @ H.T @ S_inv
        self.x = x + K @ innov
        self.P = (np.eye(6) - K @ H) @ P
        return False


def _observations(
    rng: np.random.Generator, sigma: float, n: int = 400
) -> list[tuple[float, np.ndarray]]:
    """A ball bouncing on a plane at z = 0.9 with restitution 0.8, seen at jittered times."""
    t, p, v = 0.0, np.array([0.4, -0.2, 1.3]), rng.uniform(-0.5, 0.5, 3)
    out = []
    for _ in range(n):
        dt = rng.uniform(0.006, 0.014)
        p = p + v * dt + np.array([0, 0, -0.5 * 9.81 * dt * dt])
        v = v + np.array([0, 0, -9.81 * dt])
        if p[2] < 0.9 and v[2] < 0:
            v[2] = -0.8 * v[2]
        t += dt
        out.append((t, p + rng.normal(scale=sigma, size=3)))
    return out


@pytest.mark.parametrize(
    ("seed", "sigma", "accel_noise", "gate"),
    [(0, 0.003, 0.1, 6.0), (1, 0.001, 0.0, 6.0), (2, 0.01, 2.0, 4.0), (3, 0.0005, 0.5, 9.0)],
)
def test_closed_form_equals_the_textbook_filter(
    seed: int, sigma: float, accel_noise: float, gate: float
) -> None:
    rng = np.random.default_rng(seed)
    kf = BallKalmanFilter(sigma, accel_noise=accel_noise, gate=gate)
    ref = TextbookFilter(sigma, accel_noise, gate)
    for t, z in _observations(rng, sigma):
        assert kf.update(t, z.copy()) == ref.update(t, z.copy())
        assert (kf.x is None) == (ref.x is None)
        if ref.x is not None:
            assert kf.P is not None and ref.P is not None
            np.testing.assert_allclose(kf.x, ref.x, rtol=1e-12, atol=1e-12)
            scale = np.abs(ref.P).max()
            np.testing.assert_allclose(kf.P, ref.P, rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(
                kf.state(t + 0.01)[1], ref.x[3:] + np.array([0.0, 0.0, -0.0981]), atol=1e-9
            )
    assert kf.restarts == ref.restarts and kf.restarts >= 2  # the bounces were seen as restarts
