"""The strategy layer of ball bouncing (the paper's Sect. IV-B).

A hitting plane at the racket's default height and an imagined target above the default
racket position.  For each coming bounce, from the ball's estimated state and a ballistic +
restitution model, the strategy computes where the ball crosses the plane (the intercept),
when, and the racket normal and normal speed that send the ball's apex to the target height
with its next crossing of the plane directly below the target.

Impact model (DESIGN.md §3): frictionless, the racket moving along its normal n at speed
v_r, restitution e: the tangential relative velocity is kept and the normal one reversed and
scaled by e.  For incoming v_in and wanted outgoing v_out:
n ∝ v_out − v_in and v_r = (v_out·n + e v_in·n) / (1 + e).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from prioctl.errors import InvalidParameterError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

GRAVITY = 9.81  # [m/s²]


@dataclass(frozen=True)
class HitPlan:
    """What the racket must do for one bounce.

    Attributes:
        t_hit: time the ball crosses the plane, descending [s] (absolute).
        intercept: ball (= racket centre) position at t_hit [m], (3,).
        v_in: ball velocity just before the hit [m/s], (3,).
        v_out: wanted velocity just after [m/s], (3,).
        normal: racket normal at the hit, unit (3,).
        racket_speed: racket speed along the normal at the hit [m/s].
        apex: the apex the outgoing ball will reach [m], (3,).
    """

    t_hit: float
    intercept: FloatArray
    v_in: FloatArray
    v_out: FloatArray
    normal: FloatArray
    racket_speed: float
    apex: FloatArray

    @property
    def racket_velocity(self) -> FloatArray:
        out: FloatArray = self.racket_speed * self.normal
        return out


def plane_crossing(p: FloatArray, v: FloatArray, height: float, g: float = GRAVITY) -> float | None:
    """Time [s] from now until a ballistic ball at (p, v) crosses z = height descending."""
    # p_z + v_z t − g t²/2 = height  →  (g/2) t² − v_z t + (height − p_z) = 0, larger root
    a, b, c = 0.5 * g, -float(v[2]), height - float(p[2])
    disc = b * b - 4 * a * c
    if disc < 0:
        return None
    t = (-b + math.sqrt(disc)) / (2 * a)
    return t if t > 0 else None


def apex_of(p: FloatArray, v: FloatArray, g: float = GRAVITY) -> FloatArray:
    """Apex of a ballistic flight from (p, v) with v_z > 0."""
    t = max(float(v[2]) / g, 0.0)
    return np.array([p[0] + v[0] * t, p[1] + v[1] * t, p[2] + v[2] * t - 0.5 * g * t * t])


class BouncingStrategy:
    """Plans hits so that each apex is at the target and the ball comes back under it.

    Args:
        plane_height: height of the hitting plane [m] (the racket's default height).
        target: the imagined target [m], (3,): apex position wanted.
        restitution: the racket–ball restitution e of the model.
        gravity: [m/s²].
    """

    def __init__(
        self,
        plane_height: float,
        target: FloatArray,
        *,
        restitution: float = 0.855,
        gravity: float = GRAVITY,
    ) -> None:
        target = np.asarray(target, dtype=np.float64)
        if target.shape != (3,) or not target[2] > plane_height:
            raise InvalidParameterError(
                "target",
                "BouncingStrategy",
                f"a point (3,) above the plane z = {plane_height}",
                target,
            )
        if not 0 < restitution <= 1:
            raise InvalidParameterError("restitution", "BouncingStrategy", "in (0, 1]", restitution)
        self.plane = float(plane_height)
        self.target = target
        self.e = float(restitution)
        self.g = float(gravity)
        h = float(target[2]) - self.plane
        self.v_up = math.sqrt(2 * self.g * h)  # outgoing vertical speed for the apex height
        self.flight = 2 * self.v_up / self.g  # plane → apex → plane [s]

    def plan(self, t: float, p: FloatArray, v: FloatArray) -> HitPlan | None:
        """The hit for a ball at (p, v) at time t, or None if it never reaches the plane."""
        dt = plane_crossing(p, v, self.plane, self.g)
        if dt is None:
            return None
        # in Python floats (3-vectors: NumPy's per-call cost, not its arithmetic, dominated)
        px, py, vx, vy = float(p[0]), float(p[1]), float(v[0]), float(v[1])
        x0, x1 = px + vx * dt, py + vy * dt
        vin = (vx, vy, float(v[2]) - self.g * dt)
        tx, ty = float(self.target[0]), float(self.target[1])
        vout = ((tx - x0) / self.flight, (ty - x1) / self.flight, self.v_up)
        d = (vout[0] - vin[0], vout[1] - vin[1], vout[2] - vin[2])
        norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        n = (d[0] / norm, d[1] / norm, d[2] / norm)
        vout_n = vout[0] * n[0] + vout[1] * n[1] + vout[2] * n[2]
        vin_n = vin[0] * n[0] + vin[1] * n[1] + vin[2] * n[2]
        speed = (vout_n + self.e * vin_n) / (1 + self.e)
        intercept = np.array([x0, x1, self.plane])
        v_out = np.array(vout)
        return HitPlan(
            t_hit=t + dt,
            intercept=intercept,
            v_in=np.array(vin),
            v_out=v_out,
            normal=np.array(n),
            racket_speed=speed,
            apex=apex_of(intercept, v_out, self.g),
        )

    def after_hit(self, plan: HitPlan) -> tuple[FloatArray, FloatArray]:
        """The model's ball state right after a planned hit: (intercept, v_out)."""
        return plan.intercept.copy(), plan.v_out.copy()


def reflect(v_in: FloatArray, normal: FloatArray, racket_speed: float, e: float) -> FloatArray:
    """Outgoing ball velocity of the impact model (for tests of the strategy's inverse)."""
    vr = racket_speed * normal
    rel = v_in - vr
    vn = float(rel @ normal)
    out: FloatArray = vr + rel - (1 + e) * vn * normal
    return out
