"""Discrete dynamical-systems motor primitive (DMP) with a goal velocity.

The form is the one printed in Sect. II of Kober & Peters (IROS 2012), i.e. the
goal-velocity modification of Kober et al. (2010), for ``n_dims`` degrees of freedom
driven by one shared phase ``z``:

* Canonical system, Eq. (canonical-impl_d): ``z' = -tau alpha_z z``, ``z(0) = 1``,
  ``tau = 1/T``, so ``z(t) = exp(-alpha_z t / T)``.
* Forcing term, Eq. (trafo:func_d-1): ``f(z) = sum_i psi_i(z) w_i z`` with normalized
  Gaussians ``psi_i(z) = exp(-h_i (z - c_i)^2) / sum_j exp(-h_j (z - c_j)^2)``.
* Transformation system, Eq. (implementation1_d) with the goal-velocity modification:
  ``y2' = (1 - z) tau alpha_g (beta_g (g_m - y1) + (gd - y1')/tau) + tau A f(z)``,
  ``y1' = tau y2``; position ``x = y1``, velocity ``xd = tau y2``, acceleration
  ``xdd = tau y2'``.  In ``(x, xd)``:
  ``xdd = (1 - z) (tau^2 alpha_g beta_g (g_m - x) + tau alpha_g (gd - xd)) + tau^2 A f(z)``.

Moving goal, made consistent (DESIGN.md §3): the paper writes
``g_m = g_m^0 - gd ln(z) / (tau alpha_h)``.  With ``z = exp(-tau alpha_z t)`` we get
``-ln(z) / (tau alpha_h) = (alpha_z / alpha_h) t``; we take ``alpha_h = alpha_z``, so
``g_m(t) = g_m^0 + gd t``, and ``g_m(T) = g`` requires ``g_m^0 = g - gd T = g - gd/tau``.
(The printed ``g_m^0 = g - tau gd`` equals this only for ``T = 1 s``.)  Written with the
phase time ``s = -ln(z)/alpha_z`` (``s = t/T`` while tau is constant) this is
``g_m = g + gd (s - 1)/tau``, which the runner uses, so re-timing mid-flight keeps
``g_m = g`` when the phase reaches its end value ``exp(-alpha_z)``.

Basis: centres evenly spaced in time, ``c_i = exp(-alpha_z i/(n-1))``; widths
``h_i = basis_width / (c_{i+1} - c_i)^2`` with the last width copied from its neighbour
(for ``n = 1``: ``c_0 = exp(-alpha_z/2)``, ``h_0 = basis_width / (1 - exp(-alpha_z))^2``).

Amplitude rule: weights are learned in the demonstration's units (``A = 1`` for the demo).
At execution ``A_k = (g_k - y0_k) / (g_demo_k - y0_demo_k)`` for a dimension whose demonstrated
net displacement exceeds ``amplitude_tol`` times its demonstrated range
``max(x_k) - min(x_k)``; otherwise ``A_k = 1`` (no scaling; e.g. a hit that starts and ends
at one height).  Hence starting from the demonstrated ``y0, g, gd, yd0, T`` gives ``A = 1``
exactly, and for scaled dimensions ``x - y0`` scales by ``A_k`` when ``gd`` and ``yd0`` are
scaled by ``A_k`` as well (the equations are linear in ``x - y0, g - y0, gd, yd0, A``).

Integration: classic RK4 on ``(x, xd)`` with the phase evaluated analytically, ``substeps``
RK4 steps per call.  After ``t > T`` the system keeps running: ``z`` decays towards 0 and
the moving goal keeps moving at ``gd``; the caller decides when a primitive ends.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prioctl.errors import InvalidParameterError, ShapeMismatchError

FloatArray = NDArray[np.float64]


def _positive(name: str, owner: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise InvalidParameterError(name, owner, "a finite number > 0", value)
    return v


_RK4: Any = None  # prioctl._kernels.dmp_rk4_steps, imported on first use (numba)


def _load_rk4() -> Any:
    """``prioctl._kernels.dmp_rk4_steps``, imported once (at the first step)."""
    global _RK4
    from prioctl._kernels import dmp_rk4_steps

    _RK4 = dmp_rk4_steps
    return _RK4


def _vector(name: str, owner: str, value: ArrayLike, n: int) -> FloatArray:
    """A finite (n,) vector; scalars are broadcast."""
    if type(value) is np.ndarray and value.shape == (n,) and value.dtype == np.float64:
        arr = value.copy()  # the control loop's case
        if np.isfinite(arr).all():
            return arr
        raise InvalidParameterError(name, owner, "finite", value)
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidParameterError(name, owner, f"a real array of shape ({n},)", value) from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    elif arr.shape != (n,):
        raise ShapeMismatchError(f"{name!r} of {owner}", (n,), arr.shape)
    if not np.isfinite(arr).all():
        raise InvalidParameterError(name, owner, "finite", value)
    return arr


def _samples(name: str, owner: str, value: ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    """A finite sample array of exactly ``shape`` (a 1-D array is taken as one dimension)."""
    arr = np.array(value, dtype=np.float64)
    if arr.ndim == 1 and len(shape) == 2 and shape[1] == 1:
        arr = arr[:, None]
    if arr.shape != shape:
        raise ShapeMismatchError(f"{name!r} of {owner}", shape, arr.shape)
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        where = f"{arr[tuple(bad[0])]} at sample {int(bad[0][0])}"
        raise InvalidParameterError(name, owner, "finite everywhere", where)
    return arr


@dataclass(frozen=True, init=False)
class DMPParameters:
    """Constants of a DMP.

    Attributes:
        n_dims: Number of degrees of freedom sharing the phase (>= 1).
        n_basis: Number of Gaussian basis functions per dimension (>= 1).
        alpha_z: Canonical-system decay [1]; ``z(T) = exp(-alpha_z)``.
        alpha_g: Transformation-system gain [1].
        beta_g: Stiffness ratio [1]; ``None`` gives ``alpha_g / 4`` (critical damping).
        basis_width: Width factor of the Gaussians (see the module docstring) [1].
    """

    n_dims: int
    n_basis: int
    alpha_z: float
    alpha_g: float
    beta_g: float
    basis_width: float

    def __init__(
        self,
        n_dims: int,
        n_basis: int = 20,
        alpha_z: float = 3.0,
        alpha_g: float = 25.0,
        beta_g: float | None = None,
        basis_width: float = 1.0,
    ) -> None:
        o = "DMPParameters"
        for name, val in (("n_dims", n_dims), ("n_basis", n_basis)):
            if isinstance(val, bool) or int(val) != val or val < 1:
                raise InvalidParameterError(name, o, "an integer >= 1", val)
        object.__setattr__(self, "n_dims", int(n_dims))
        object.__setattr__(self, "n_basis", int(n_basis))
        object.__setattr__(self, "alpha_z", _positive("alpha_z", o, alpha_z))
        object.__setattr__(self, "alpha_g", _positive("alpha_g", o, alpha_g))
        bg = self.alpha_g / 4.0 if beta_g is None else _positive("beta_g", o, beta_g)
        object.__setattr__(self, "beta_g", bg)
        object.__setattr__(self, "basis_width", _positive("basis_width", o, basis_width))


def basis_centres_widths(params: DMPParameters) -> tuple[FloatArray, FloatArray]:
    """Centres ``c`` and widths ``h`` of the Gaussians, both ``(n_basis,)`` (module docstring)."""
    n, az = params.n_basis, params.alpha_z
    if n == 1:
        return (
            np.array([math.exp(-az / 2)]),
            np.array([params.basis_width / (1.0 - math.exp(-az)) ** 2]),
        )
    c = np.exp(-az * np.arange(n) / (n - 1))
    h = np.empty(n)
    h[:-1] = params.basis_width / np.diff(c) ** 2
    h[-1] = h[-2]
    return c, h


@dataclass(frozen=True, eq=False)
class DMP:
    """A learned DMP: parameters, weights and the demonstration's reference values.

    Attributes:
        params: The constants.
        weights: ``(n_basis, n_dims)`` forcing weights, demonstration units.
        amplitude_ref: ``(n_dims,)`` demonstrated ``g - y0`` [m]; 0 where not scaled.
        y0_demo, g_demo, gd_demo, yd0_demo: ``(n_dims,)`` demonstrated start [m], goal [m],
            goal velocity [m/s] and start velocity [m/s].
        duration_demo: Demonstrated duration T [s].
    """

    params: DMPParameters
    weights: FloatArray  # (n_basis, n_dims)
    amplitude_ref: FloatArray  # (n_dims,) [m]
    y0_demo: FloatArray  # (n_dims,) [m]
    g_demo: FloatArray  # (n_dims,) [m]
    gd_demo: FloatArray  # (n_dims,) [m/s]
    yd0_demo: FloatArray  # (n_dims,) [m/s]
    duration_demo: float  # [s]
    centres: FloatArray = field(init=False, repr=False)  # (n_basis,)
    widths: FloatArray = field(init=False, repr=False)  # (n_basis,)
    neg_widths: FloatArray = field(init=False, repr=False)  # (n_basis,) -widths
    needs_shift: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        p, o = self.params, "DMP"
        w = _samples("weights", o, self.weights, (p.n_basis, p.n_dims))
        object.__setattr__(self, "weights", w)
        for name in ("amplitude_ref", "y0_demo", "g_demo", "gd_demo", "yd0_demo"):
            object.__setattr__(self, name, _vector(name, o, getattr(self, name), p.n_dims))
        dur = _positive("duration_demo", o, self.duration_demo)
        object.__setattr__(self, "duration_demo", dur)
        c, h = basis_centres_widths(p)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "widths", h)
        object.__setattr__(self, "neg_widths", -h)
        # Could all Gaussians underflow for some z in [0, 1]?  Checked on a dense grid with a
        # wide margin (exp underflows below -745); if so, evaluation shifts by the row max.
        zg = np.concatenate([np.linspace(0.0, 1.0, 20 * p.n_basis + 1), c])
        worst = float(np.min(np.max(-h * (zg[:, None] - c) ** 2, axis=1)))
        object.__setattr__(self, "needs_shift", worst < -300.0)
        for a in (
            self.weights,
            self.amplitude_ref,
            self.y0_demo,
            self.g_demo,
            self.gd_demo,
            self.yd0_demo,
            c,
            h,
            self.neg_widths,
        ):
            a.flags.writeable = False

    # ------------------------------------------------------------------ construction
    @classmethod
    def zero(
        cls,
        n_dims: int,
        *,
        n_basis: int = 20,
        alpha_z: float = 3.0,
        alpha_g: float = 25.0,
        beta_g: float | None = None,
        basis_width: float = 1.0,
    ) -> DMP:
        """A DMP with ``f = 0`` (pure goal / goal-velocity attractor); no amplitude scaling."""
        p = DMPParameters(n_dims, n_basis, alpha_z, alpha_g, beta_g, basis_width)
        z = np.zeros(n_dims)
        return cls(p, np.zeros((p.n_basis, n_dims)), z, z, z, z, z, 1.0)

    @classmethod
    def imitate(
        cls,
        t: ArrayLike,
        x: ArrayLike,
        xd: ArrayLike | None = None,
        xdd: ArrayLike | None = None,
        *,
        n_basis: int = 20,
        alpha_z: float = 3.0,
        alpha_g: float = 25.0,
        beta_g: float | None = None,
        basis_width: float = 1.0,
        method: Literal["lwr", "ridge"] = "ridge",
        ridge: float = 1e-9,
        amplitude_tol: float = 0.1,
    ) -> DMP:
        """Learn a DMP from one demonstration (Ijspeert 2002, Schaal 2007).

        ``y0 = x[0]``, ``yd0 = xd[0]``, ``g = x[-1]``, ``gd = xd[-1]``, ``T = t[-1] - t[0]``.
        The target ``f_t = xdd/tau^2 - (1-z)(alpha_g beta_g (g_m - x) + alpha_g (gd - xd)/tau)``
        (``A = 1``) is fitted, by default (``method="ridge"``), by one least-squares fit of
        ``f_t = Phi_t w`` with ``Phi_t,i = psi_i(z_t) z_t`` (the forcing term's own features)
        and ridge ``ridge * trace(Phi^T Phi)/n_basis``; ``method="lwr"`` is the locally
        weighted regression of Schaal 2007, ``w_i = sum_t z_t psit_i f_t / sum_t z_t^2 psit_i``
        (``psit`` unnormalized Gaussians).  With 20 basis functions LWR reproduced the tests'
        demonstrations to 0.3-9 % RMSE (its local fits ignore the normalized blending), the
        least-squares fit to < 0.05 %.

        Args:
            t: ``(N,)`` strictly increasing sample times [s], N >= 2.
            x: ``(N, n_dims)`` or ``(N,)`` positions [m].
            xd: Velocities [m/s] like ``x``; default ``np.gradient`` of ``x``.
            xdd: Accelerations [m/s^2] like ``x``; default ``np.gradient`` of ``xd``.
            n_basis: Number of basis functions.
            alpha_z: Canonical-system constant (see ``DMPParameters``).
            alpha_g: Goal attractor gain (see ``DMPParameters``).
            beta_g: Stiffness ratio; None gives alpha_g / 4 (critical damping).
            basis_width: Width factor of the basis functions (see ``DMPParameters``).
            method: ``"lwr"`` or ``"ridge"``.
            ridge: Relative ridge for ``method="ridge"``.
            amplitude_tol: Relative net-displacement threshold of the amplitude rule.

        Returns:
            The learned DMP.
        """
        o = "DMP.imitate"
        tt = np.array(t, dtype=np.float64)
        if tt.ndim != 1 or tt.size < 2:
            raise InvalidParameterError("t", o, "a 1-D array of at least 2 samples", tt.shape)
        tt = _samples("t", o, tt, tt.shape)
        if np.any(np.diff(tt) <= 0):
            k = int(np.argmax(np.diff(tt) <= 0)) + 1
            raise InvalidParameterError("t", o, "strictly increasing", f"t[{k}] = {tt[k]}")
        xa = np.array(x, dtype=np.float64)
        nd = 1 if xa.ndim == 1 else (xa.shape[1] if xa.ndim == 2 else -1)
        if nd < 1 or xa.shape[0] != tt.size:
            raise ShapeMismatchError("'x' of DMP.imitate", (tt.size, "n_dims"), xa.shape)
        shape = (tt.size, nd)
        xa = _samples("x", o, xa, shape)
        if method not in ("lwr", "ridge"):
            raise InvalidParameterError("method", o, "'lwr' or 'ridge'", method)
        edge: Literal[1, 2] = 2 if tt.size >= 3 else 1
        v = (
            np.gradient(xa, tt, axis=0, edge_order=edge)
            if xd is None
            else _samples("xd", o, xd, shape)
        )
        a = (
            np.gradient(v, tt, axis=0, edge_order=edge)
            if xdd is None
            else _samples("xdd", o, xdd, shape)
        )
        p = DMPParameters(nd, n_basis, alpha_z, alpha_g, beta_g, basis_width)
        big_t = float(tt[-1] - tt[0])
        tau = 1.0 / big_t
        s = (tt - tt[0]) / big_t  # phase time [1]
        z = np.exp(-p.alpha_z * s)  # (N,)
        y0, g, gd = xa[0], xa[-1], v[-1]
        gm = g + np.outer(s - 1.0, gd) / tau  # (N, n_dims) moving goal
        om = (1.0 - z)[:, None]
        f = a / tau**2 - om * (p.alpha_g * p.beta_g * (gm - xa) + p.alpha_g * (gd - v) / tau)
        c, h = basis_centres_widths(p)
        if method == "lwr":
            psit = np.exp(-h * (z[:, None] - c) ** 2)  # (N, n_basis)
            num = psit.T @ (z[:, None] * f)  # (n_basis, n_dims)
            den = psit.T @ (z * z)  # (n_basis,)
            ok = den > 1e-300
            w = np.zeros((p.n_basis, nd))
            w[ok] = num[ok] / den[ok, None]
        else:
            phi = _normalized_basis(z, c, h) * z[:, None]  # (N, n_basis)
            gram = phi.T @ phi
            lam = _positive("ridge", o, ridge) * np.trace(gram) / p.n_basis
            w = np.linalg.solve(gram + lam * np.eye(p.n_basis), phi.T @ f)
        amp = g - y0
        span = xa.max(axis=0) - xa.min(axis=0)
        tol = _positive("amplitude_tol", o, amplitude_tol)
        ref = np.where(np.abs(amp) > tol * span, amp, 0.0)
        return cls(p, w, ref, y0, g, gd, v[0], big_t)

    _VECTORS = ("amplitude_ref", "y0_demo", "g_demo", "gd_demo", "yd0_demo")
    _SCALARS = ("alpha_z", "alpha_g", "beta_g", "basis_width")

    def to_arrays(self) -> dict[str, FloatArray]:
        """Plain arrays (scalars as 0-d arrays) for storage, e.g. as HDF5 datasets."""
        d = {k: np.array(getattr(self, k)) for k in ("weights", *self._VECTORS)}
        d["duration_demo"] = np.array(self.duration_demo)
        d.update({k: np.array(getattr(self.params, k)) for k in self._SCALARS})
        return d

    @classmethod
    def from_arrays(cls, d: dict[str, ArrayLike]) -> DMP:
        """Inverse of ``to_arrays``; n_dims and n_basis come from ``weights``' shape."""
        keys = ("weights", "duration_demo", *cls._VECTORS, *cls._SCALARS)
        missing = [k for k in keys if k not in d]
        if missing:
            raise InvalidParameterError(
                "d", "DMP.from_arrays", f"a mapping with keys {keys}", f"missing {missing}"
            )
        w = np.array(d["weights"], dtype=np.float64)
        if w.ndim != 2:
            raise ShapeMismatchError("'weights' of DMP.from_arrays", ("n_basis", "n_dims"), w.shape)
        p = DMPParameters(w.shape[1], w.shape[0], *(float(np.asarray(d[k])) for k in cls._SCALARS))
        v = [np.asarray(d[k]) for k in cls._VECTORS]
        return cls(p, w, v[0], v[1], v[2], v[3], v[4], float(np.asarray(d["duration_demo"])))

    @classmethod
    def concatenate(cls, dmps: Sequence[DMP]) -> DMP:
        """One DMP whose dimensions are those of ``dmps`` side by side, on one shared phase
        (the paper's shared canonical system): stepping it equals stepping each of them with
        the same duration, goal timing and phase."""
        if not dmps:
            raise InvalidParameterError("dmps", "DMP.concatenate", "at least one DMP", dmps)
        first = dmps[0]
        for d in dmps[1:]:
            p, q = d.params, first.params
            same = (p.n_basis, p.alpha_z, p.alpha_g, p.beta_g, p.basis_width) == (
                q.n_basis,
                q.alpha_z,
                q.alpha_g,
                q.beta_g,
                q.basis_width,
            )
            if not same or d.duration_demo != first.duration_demo:
                raise InvalidParameterError(
                    "dmps",
                    "DMP.concatenate",
                    "DMPs with equal constants and demo duration",
                    d.params,
                )
        arrays: dict[str, ArrayLike] = {
            k: np.concatenate([np.atleast_1d(d.to_arrays()[k]) for d in dmps], axis=-1)
            for k in cls._VECTORS
        }
        arrays["weights"] = np.concatenate([d.weights for d in dmps], axis=1)
        base = first.to_arrays()
        arrays.update({k: base[k] for k in ("duration_demo", *cls._SCALARS)})
        return cls.from_arrays(arrays)

    # ------------------------------------------------------------------ evaluation
    def forcing(self, z: ArrayLike) -> FloatArray:
        """``f(z)`` of Eq. (trafo:func_d-1) without amplitude, ``(m, n_dims)`` for ``(m,)`` z."""
        zz = np.atleast_1d(np.asarray(z, dtype=np.float64))
        return (_normalized_basis(zz, self.centres, self.widths) @ self.weights) * zz[:, None]

    def amplitude(self, y0: ArrayLike, g: ArrayLike) -> FloatArray:
        """Diagonal of ``A`` for start ``y0`` and goal ``g`` (module docstring), ``(n_dims,)``."""
        n = self.params.n_dims
        d = _vector("g", "DMP.amplitude", g, n) - _vector("y0", "DMP.amplitude", y0, n)
        ref = self.amplitude_ref
        return np.where(ref != 0.0, d / np.where(ref != 0.0, ref, 1.0), 1.0)

    def start(
        self,
        y0: ArrayLike,
        g: ArrayLike,
        gd: ArrayLike = 0.0,
        *,
        duration: float,
        yd0: ArrayLike = 0.0,
        substeps: int = 1,
    ) -> DMPRunner:
        """A runner at ``t = 0``, ``z = 1``, ``x = y0``, ``xd = yd0`` (``y2(0) = yd0/tau``)."""
        return DMPRunner(self, y0, g, gd, duration=duration, yd0=yd0, substeps=substeps)

    def rollout(
        self,
        *,
        y0: ArrayLike,
        g: ArrayLike,
        gd: ArrayLike = 0.0,
        duration: float,
        yd0: ArrayLike = 0.0,
        dt: float = 0.002,
        t_end: float | None = None,
        substeps: int = 1,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Integrate from 0 to ``t_end`` (default ``duration``) with the runner's integrator.

        The grid has ``n = ceil(t_end/dt - 1e-9)`` equal steps ``t_end/n <= dt``.

        Returns:
            ``t`` ``(n+1,)`` [s]; ``x`` [m], ``xd`` [m/s], ``xdd`` [m/s^2], ``(n+1, n_dims)``.
        """
        r = self.start(y0, g, gd, duration=duration, yd0=yd0, substeps=substeps)
        te = r.duration if t_end is None else _positive("t_end", "DMP.rollout", t_end)
        n = max(1, math.ceil(te / _positive("dt", "DMP.rollout", dt) - 1e-9))
        h = te / n
        out: FloatArray = np.empty((3, n + 1, self.params.n_dims))
        out[0, 0], out[1, 0], out[2, 0] = r.x, r.xd, r.xdd
        for k in range(1, n + 1):
            r.step(h)
            out[0, k], out[1, k], out[2, k] = r.x, r.xd, r.xdd
        t: FloatArray = np.arange(n + 1, dtype=np.float64) * h
        return t, out[0], out[1], out[2]

    def desired_acceleration(
        self, state: DMPRunner, x: ArrayLike, xd: ArrayLike, kp: ArrayLike, kd: ArrayLike
    ) -> FloatArray:
        """The primitive's output ``pi(x, xd, z)``; see ``DMPRunner.desired_acceleration``."""
        return state.desired_acceleration(x, xd, kp, kd)


def _normalized_basis(z: FloatArray, c: FloatArray, h: FloatArray) -> FloatArray:
    """``psi_i(z)`` for ``(m,)`` z, ``(m, n_basis)``; log-sum-exp so it never divides 0/0."""
    lp = -h * (z[:, None] - c) ** 2
    e = np.exp(lp - lp.max(axis=1, keepdims=True))
    out: FloatArray = e / e.sum(axis=1, keepdims=True)
    return out


class DMPRunner:
    """Mutable stepping state of one DMP execution, for a control loop (e.g. 500 Hz).

    ``x``, ``xd``, ``xdd`` are read-only ``(n_dims,)`` views of fresh arrays after each step,
    so references kept by the caller are never overwritten.  ``xdd`` is the right-hand side
    at the current state.  Each ``step`` is ``substeps`` RK4 steps with the phase exact.

    Attributes:
        t: Time since start [s].  s: Phase time ``-ln(z)/alpha_z`` [1] (1 at the end).
        tau: ``1/T`` [1/s].  g, gd: Goal [m] and goal velocity [m/s], ``(n_dims,)``.
        amplitude: Diagonal of ``A``, ``(n_dims,)``.
    """

    __slots__ = (
        "_c1",
        "_c2",
        "_d",
        "_dd",
        "_k",
        "_kgrid",
        "_kk",
        "_mine",
        "_nsub",
        "_weff",
        "_y",
        "_y0",
        "amplitude",
        "dmp",
        "g",
        "gd",
        "s",
        "t",
        "tau",
    )
    _y: FloatArray  # (2, n_dims) [x; xd]
    _k: FloatArray  # (2, n_dims) [xd; xdd], the right-hand side at the current state

    def __init__(
        self,
        dmp: DMP,
        y0: ArrayLike,
        g: ArrayLike,
        gd: ArrayLike = 0.0,
        *,
        duration: float,
        yd0: ArrayLike = 0.0,
        substeps: int = 1,
    ) -> None:
        self.dmp = dmp
        if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
            raise InvalidParameterError("substeps", "DMP.start", "an integer >= 1", substeps)
        self._nsub = int(substeps)
        self._kgrid = 0.5 * np.arange(2 * self._nsub + 1)
        self.reset(y0, g, gd, duration=duration, yd0=yd0)

    def reset(
        self,
        y0: ArrayLike,
        g: ArrayLike,
        gd: ArrayLike = 0.0,
        *,
        duration: float,
        yd0: ArrayLike = 0.0,
    ) -> None:
        """Restart at ``t = 0`` from ``x = y0`` [m], ``xd = yd0`` [m/s] towards ``g``, ``gd``."""
        n, o = self.dmp.params.n_dims, "DMP.start"
        self.tau = 1.0 / _positive("duration", o, duration)
        self._y0 = _vector("y0", o, y0, n)
        self._y = np.stack([self._y0, _vector("yd0", o, yd0, n)])  # (2, n_dims) [x; xd]
        self.t = 0.0  # [s]
        self.s = 0.0  # phase time -ln(z)/alpha_z [1]; 1 at the end of the movement
        # the coefficients of Y' = M Y + B, private, rewritten in place by set_goal
        self._weff = np.empty((self.dmp.params.n_basis, n + 1))  # [τ² A w, 1]
        self._c1, self._c2 = np.empty(n), np.empty(n)
        self.set_goal(g, gd)

    def set_goal(
        self, g: ArrayLike, gd: ArrayLike | None = None, *, time_to_go: float | None = None
    ) -> None:
        """Change goal ``g`` [m] (A recomputed from the start y0), goal velocity ``gd`` [m/s]
        (kept if None) and, optionally, the remaining time [s]: ``tau = (1 - s)/time_to_go``
        so the phase reaches ``exp(-alpha_z)`` (and ``g_m`` reaches ``g``) after it."""
        p, o = self.dmp.params, "DMPRunner.set_goal"
        n = p.n_dims
        self.g = _vector("g", o, g, n)
        if gd is not None:
            self.gd = _vector("gd", o, gd, n)
        if time_to_go is not None:
            ttg = _positive("time_to_go", o, time_to_go)
            if self.s >= 1.0:
                raise InvalidParameterError(
                    "time_to_go", o, "given only before the phase end (s < 1)", time_to_go
                )
            self.tau = (1.0 - self.s) / ttg
        from prioctl._kernels import dmp_set_goal

        dmp = self.dmp
        self.amplitude = np.empty(n)  # (n_dims,)
        k = np.empty((2, n))  # (2, n_dims) [xd; xdd] at the current state
        kk, dd = dmp_set_goal(
            dmp.weights,
            dmp.amplitude_ref,
            self._y0,
            self.g,
            self.gd,
            self.tau,
            p.alpha_g,
            p.beta_g,
            self._y,
            self.s,
            p.alpha_z,
            dmp.neg_widths,
            dmp.centres,
            dmp.needs_shift,
            self._weff,
            self._c1,
            self._c2,
            self.amplitude,
            k,
        )
        self._kk, self._dd = float(kk), float(dd)
        self._d = p.alpha_z
        k.flags.writeable = False
        self._k = k
        self._mine = False

    def _system(self, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``Y' = M Y + B`` at phase times ``s`` (m,): M (m, 2, 2), B (m, 2, n_dims)."""
        dmp = self.dmp
        z = np.exp(-self._d * s)
        lp = dmp.neg_widths * (z[:, None] - dmp.centres) ** 2  # (m, n_basis)
        if dmp.needs_shift:  # only for extreme basis parameters (see DMP.needs_shift)
            lp -= lp.max(axis=1, keepdims=True)
        num = np.exp(lp) @ self._weff  # (m, n_dims + 1); last column: sum of Gaussians
        om = 1.0 - z
        b = np.zeros((s.size, 2, self._y.shape[1]))
        b[:, 1] = (
            om[:, None] * (self._c1 + (s - 1.0)[:, None] * self._c2)
            + num[:, :-1] * (z / num[:, -1])[:, None]
        )  # + tau^2 A f(z)
        kk, dd = self._kk, self._dd
        m = np.array([[0.0, 1.0], [-kk, -dd]]) + z[:, None, None] * np.array([[0.0, 0.0], [kk, dd]])
        return m, b

    def step(self, dt: float) -> None:
        """Advance by ``dt`` [s] (``substeps`` RK4 steps).

        Runs in the compiled kernel ``prioctl._kernels.dmp_rk4_steps``; :meth:`step_numpy`
        is the same arithmetic in NumPy, kept as its reference.
        """
        if not 0.0 < dt < math.inf:
            raise InvalidParameterError("dt", "DMPRunner.step", "a finite number > 0", dt)
        n = self._y.shape[1]
        y, k = np.empty((2, n)), np.empty((2, n))
        self.s = self._rk4_into(dt, y, k)
        y.flags.writeable = False
        k.flags.writeable = False
        self._y, self._k = y, k
        self._mine = False
        self.t += dt

    def step_in_place(self, dt: float) -> None:
        """:meth:`step` (the same compiled arithmetic, the same numbers) writing into the
        runner's own arrays, so views of ``x``, ``xd``, ``xdd`` taken before change: for a
        control loop that keeps none (the fast episode path of
        :class:`~prioctl.sim.bouncing.BouncingEpisode`), which saves two allocations a tick.
        """
        if not self._mine:  # arrays handed out by step() or set_goal(): take own copies
            self._y, self._k = self._y.copy(), self._k.copy()
            self._mine = True
        self.s = self._rk4_into(dt, self._y, self._k)
        self.t += dt

    def _rk4_into(self, dt: float, y: FloatArray, k: FloatArray) -> float:
        """The ``substeps`` RK4 steps of ``dt`` from the current state into ``y``, ``k``
        (which may be the runner's own arrays); returns the phase time reached."""
        dmp = self.dmp
        s: float = (_RK4 or _load_rk4())(
            self._y,
            self._k,
            self.s,
            self.tau,
            dt / self._nsub,
            self._nsub,
            self._d,
            dmp.neg_widths,
            dmp.centres,
            self._weff,
            self._c1,
            self._c2,
            self._kk,
            self._dd,
            dmp.needs_shift,
            y,
            k,
        )
        return s

    def step_numpy(self, dt: float) -> None:
        """:meth:`step` in plain NumPy (the reference the compiled kernel is tested against)."""
        if not 0.0 < dt < math.inf:
            raise InvalidParameterError("dt", "DMPRunner.step", "a finite number > 0", dt)
        h = dt / self._nsub
        s = self.s + (self.tau * h) * self._kgrid
        m, b = self._system(s)
        y, k1 = self._y, self._k
        for j in range(0, 2 * self._nsub, 2):
            k2 = m[j + 1] @ (y + (0.5 * h) * k1) + b[j + 1]
            k3 = m[j + 1] @ (y + (0.5 * h) * k2) + b[j + 1]
            k4 = m[j + 2] @ (y + h * k3) + b[j + 2]
            y = y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
            k1 = m[j + 2] @ y + b[j + 2]
        y.flags.writeable = False
        k1.flags.writeable = False
        self._y, self._k = y, k1
        self._mine = False
        self.s = float(s[-1])
        self.t += dt

    @property
    def x(self) -> FloatArray:
        """Position [m], ``(n_dims,)``."""
        return cast(FloatArray, self._y[0])

    @property
    def xd(self) -> FloatArray:
        """Velocity [m/s], ``(n_dims,)``."""
        return cast(FloatArray, self._y[1])

    @property
    def xdd(self) -> FloatArray:
        """Acceleration [m/s^2] at the current state, ``(n_dims,)``."""
        return cast(FloatArray, self._k[1])

    @property
    def z(self) -> float:
        """Phase ``exp(-alpha_z s)`` [1]."""
        return math.exp(-self._d * self.s)

    @property
    def duration(self) -> float:
        """``T = 1/tau`` [s]."""
        return 1.0 / self.tau

    @property
    def goal_m(self) -> FloatArray:
        """Moving goal ``g + gd (s - 1)/tau`` [m], ``(n_dims,)``."""
        out: FloatArray = self.g + self.gd * ((self.s - 1.0) / self.tau)
        return out

    def desired_acceleration(
        self, x: ArrayLike, xd: ArrayLike, kp: ArrayLike, kd: ArrayLike
    ) -> FloatArray:
        """``xdd_dmp + kp (x_dmp - x) + kd (xd_dmp - xd)`` [m/s^2], ``(n_dims,)``.

        Args:
            x: Measured position [m], ``(n_dims,)``.
            xd: Measured velocity [m/s], ``(n_dims,)``.
            kp: Position gain [1/s^2], scalar or ``(n_dims,)``.
            kd: Velocity gain [1/s], scalar or ``(n_dims,)``.
        """
        n = self._y.shape[1]
        xa, va = np.asarray(x, dtype=np.float64), np.asarray(xd, dtype=np.float64)
        if xa.shape != (n,) or va.shape != (n,):
            name, arr = ("x", xa) if xa.shape != (n,) else ("xd", va)
            raise ShapeMismatchError(f"{name!r} of desired_acceleration", (n,), arr.shape)
        fast = (type(kp) is float or (type(kp) is np.ndarray and kp.shape == (n,))) and (
            type(kd) is float or (type(kd) is np.ndarray and kd.shape == (n,))
        )
        if not fast:
            for name, gain in (("kp", kp), ("kd", kd)):
                if np.shape(gain) not in ((), (n,)):
                    raise ShapeMismatchError(
                        f"{name!r} of desired_acceleration", f"() or ({n},)", np.shape(gain)
                    )
        out: FloatArray = self._k[1] + kp * (self._y[0] - xa) + kd * (self._y[1] - va)
        return out
