"""What a real robot's controller reads of its joints: quantized positions, filtered velocities.

On a real WAM the controller never sees q and q̇.  It reads the motors' encoders, a whole
number of counts, and estimates the velocities from them: libbarrett (Barrett's control
library) differentiates the positions and passes them through a first-order low-pass filter
(``joint_velocity_filter``, ``type = "low_pass"``, ``omega_p = 180`` rad/s in its
``wam7w.conf``).  :class:`JointSensor` does the same on the simulated robot, once per
control period:

- q̂_k = Δ · round(q_k / Δ) per joint, Δ = 2π / counts (counts per joint revolution);
- r_k = (q̂_k − q̂_{k−1}) / T, the backward difference over the control period T;
- v̂_k = a v̂_{k−1} + b (r_k + r_{k−1}), the low-pass ω_p / (s + ω_p) discretized by the
  bilinear (Tustin) transform: a = (2 − ω_p T) / (2 + ω_p T), b = ω_p T / (2 + ω_p T).

Either part can be off: without an encoder resolution the positions are exact, without a
filter the velocities are the simulation's own (an exact tachometer).  The filter's lag
(about 1/ω_p, 5.6 ms at 180 rad/s) and the quantization's noise on r_k are the effect.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

    FloatArray = NDArray[np.float64]


def quantize(q: ArrayLike, counts: ArrayLike) -> FloatArray:
    """Positions q [rad] as an encoder with ``counts`` per revolution reports them: the
    nearest whole count, Δ · round(q / Δ) with Δ = 2π / counts (per joint, broadcast)."""
    step = 2.0 * np.pi / np.asarray(counts, dtype=float)
    out: FloatArray = step * np.round(np.asarray(q, dtype=float) / step)
    return out


class JointSensor:
    """Measured joint positions and estimated velocities, one control period at a time.

    The outputs :attr:`q`, :attr:`qd` are fixed buffers, overwritten by every
    :meth:`update` (a fast control loop reads them in place); copy what you keep.

    Args:
        nv: the number of joints.
        dt: the control period T [s].
        counts: counts per joint revolution, (nv,) (None: exact positions).
        omega: the velocity filter's corner ω_p [rad/s] (None: exact velocities).
    """

    def __init__(
        self,
        nv: int,
        dt: float,
        counts: ArrayLike | None = None,
        omega: float | None = None,
    ) -> None:
        self.nv, self.dt = int(nv), float(dt)
        self.q: FloatArray = np.zeros(nv)
        self.qd: FloatArray = np.zeros(nv)
        self._prev_q = np.zeros(nv)
        self._prev_rate = np.zeros(nv)
        self._rate = np.zeros(nv)
        self.configure(counts, omega)

    def configure(self, counts: ArrayLike | None, omega: float | None) -> None:
        """Set the encoder resolution and the velocity filter (None: that part off)."""
        if counts is None:
            self.step: FloatArray | None = None
        else:
            c = np.broadcast_to(np.asarray(counts, dtype=float), (self.nv,))
            if not np.all(np.isfinite(c) & (c > 0)):
                raise ValueError(f"encoder counts per revolution must be > 0, got {c.tolist()}")
            self.step = 2.0 * np.pi / c
        self.omega = None if omega is None else float(omega)
        self.a = self.b = 0.0
        if self.omega is not None:
            if not (math.isfinite(self.omega) and self.omega > 0):
                raise ValueError(f"the velocity filter's corner must be > 0, got {omega}")
            wt = self.omega * self.dt
            self.a, self.b = (2.0 - wt) / (2.0 + wt), wt / (2.0 + wt)
        from prioctl._kernels import sense_joints

        use_step = self.step is not None
        self._args = (
            sense_joints,
            self.step if self.step is not None else self._rate,
            use_step,
            self.omega is not None,
            self.a,
            self.b,
            self.dt,
            self._prev_q,
            self._prev_rate,
            self.q,
            self.qd,
        )

    @property
    def active(self) -> bool:
        """Whether the sensor changes anything (else q̂ = q and v̂ = q̇)."""
        return self.step is not None or self.omega is not None

    def _measure(self, q: FloatArray, out: FloatArray) -> None:
        step = self.step
        if step is None:
            out[:] = q
        else:
            np.divide(q, step, out=out)
            np.round(out, out=out)
            out *= step  # round(q / Δ) Δ

    def reset(self, q: ArrayLike, qd: ArrayLike | None = None) -> None:
        """Start at rest (or at ``qd``) at q: the filter's state is the steady state."""
        q = np.asarray(q, dtype=float)
        self._measure(q, self.q)
        self._prev_q[:] = self.q
        v = np.zeros(self.nv) if qd is None else np.asarray(qd, dtype=float)
        self.qd[:] = v
        self._prev_rate[:] = v

    def update(self, q: FloatArray, qd: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Read the joints at the true state (q, q̇): returns (q̂, v̂), the buffers
        :attr:`q`, :attr:`qd` (one compiled call, :func:`prioctl._kernels.sense_joints`:
        the arithmetic of :meth:`update_reference`, to the bit)."""
        kernel, step, use_step, use_filter, a, b, dt, prev_q, prev_rate, out_q, out_qd = self._args
        kernel(q, qd, step, use_step, use_filter, a, b, dt, prev_q, prev_rate, out_q, out_qd)
        return out_q, out_qd

    def update_reference(self, q: FloatArray, qd: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`update` in plain NumPy (the reference the tests hold it to)."""
        out_q, out_qd = self.q, self.qd
        self._measure(q, out_q)
        if self.omega is None:
            out_qd[:] = qd
        else:
            rate, prev = self._rate, self._prev_rate
            np.subtract(out_q, self._prev_q, out=rate)
            rate /= self.dt
            # v̂_k = a v̂_{k-1} + b (r_{k-1} + r_k)
            out_qd *= self.a
            prev += rate
            prev *= self.b
            out_qd += prev
            prev[:] = rate
        self._prev_q[:] = out_q
        return out_q, out_qd
