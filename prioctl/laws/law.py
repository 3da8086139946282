"""A fitted prioritized control law, executable with NumPy alone.

Execution (the paper's Sect. III-B): u = u₀ + Σ_n Δu_n with the null-space control
u₀ = −K_D q̇ − K_P (q − q₀) and each level's offset Δu_n = φ_n(s)ᵀθ_n (linear) or
k_n(s)ᵀ α_n (kernel, the Woodbury dual), φ_n = [ẍ_n, q̇, q, 1] scaled with the level's
stored scaler (standardized, and for kernel levels of a whitened law also whitened).
This module imports numpy only: other code loads a law file and runs it in its own
controller without MuJoCo, Pinocchio, scikit-learn or numba.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import PrioctlError, ShapeMismatchError, UnknownNameError

if TYPE_CHECKING:
    import os
    from pathlib import Path

    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

KERNELS = ("linear", "rbf", "linear+rbf")


class RobotMismatchError(PrioctlError):
    """A law used with another robot than the one its demonstrations were recorded on."""


@dataclass(frozen=True)
class NystroemMap:
    """How a Nyström kernel level was solved (``approx="nystroem"``), kept with the law.

    The level's ``support`` are the M landmarks L and its ``dual_coef`` is β = P w, so it is
    executed like any kernel level, Δu = k(z, L) β: one M-point kernel evaluation.  These
    are the parts of β: the Nyström features of z are f(z) = k(z, L) P, and Δu = f(z) w.

    Attributes:
        projection: P = V_r Λ_r^(−½) of K_LL = V Λ Vᵀ, (M, r).
        weights: w, the weighted ridge's coefficients on the features, (r, nv).
        landmark_index: the landmarks' rows in the level's training samples, (M,).
    """

    projection: FloatArray
    weights: FloatArray
    landmark_index: NDArray[np.int64]


@dataclass(frozen=True)
class Level:
    """One level of a prioritized law (one primitive, or all of them for the single model).

    Attributes:
        name: the level's primitive (``"single"`` for the single model).
        inputs: primitives whose desired accelerations enter φ, in order.
        input_dims: their task dimensions.
        mean, scale: the feature scaler, φ_std = (φ − mean) / scale, shape (d,).
        theta: linear parameters (d, nv), for standardized features φ_std; or None.
        support: kernel support features (scaled: z = φ_std @ whitening) (n, d); or None.
        dual_coef: kernel dual coefficients (n, nv); or None.
        kernel: ``"linear"``, ``"rbf"`` or ``"linear+rbf"`` (kernel levels).
        bandwidth: RBF bandwidth in standardized units.
        info: fitting diagnostics kept in the file (α used, λ, samples, ...).
        whitening: kernel levels of a law with ``scaling="whitened"``: the (d, d) matrix R
            of z = φ_std R (C^(-1/2) of the demonstrations' correlation); None: z = φ_std.
            (Linear levels fold R into θ.)
        nystroem: a Nyström kernel level's projection and feature weights (support are then
            its landmarks and dual_coef = projection @ weights); None for an exact level.
    """

    name: str
    inputs: tuple[str, ...]
    input_dims: tuple[int, ...]
    mean: FloatArray
    scale: FloatArray
    theta: FloatArray | None = None
    support: FloatArray | None = None
    dual_coef: FloatArray | None = None
    kernel: str = "linear"
    bandwidth: float = 1.0
    info: dict[str, Any] = field(default_factory=dict)
    whitening: FloatArray | None = None
    nystroem: NystroemMap | None = None

    @property
    def is_kernel(self) -> bool:
        return self.dual_coef is not None

    @property
    def n_features(self) -> int:
        return int(self.mean.shape[0])

    def features(self, xdd: Sequence[FloatArray], qd: FloatArray, q: FloatArray) -> FloatArray:
        """Raw φ = [ẍ_inputs..., q̇, q, 1] for a batch: (T, d)."""
        T = q.shape[0]
        return np.concatenate([*xdd, qd, q, np.ones((T, 1))], axis=1)

    def offset_batch(self, phi_raw: FloatArray) -> FloatArray:
        """Δu for raw features (T, d) → (T, nv)."""
        z = (phi_raw - self.mean) / self.scale
        if self.theta is not None:
            out: FloatArray = z @ self.theta
            return out
        assert self.support is not None and self.dual_coef is not None
        if self.whitening is not None:
            z = z @ self.whitening
        return kernel_matrix(self.kernel, self.bandwidth, z, self.support) @ self.dual_coef


def kernel_matrix(name: str, bandwidth: float, x: FloatArray, y: FloatArray) -> FloatArray:
    """k(x_i, y_j) for rows of x (T, d) and y (n, d): linear x·y, rbf exp(−‖x−y‖²/2b²)."""
    dot: FloatArray = x @ y.T
    if name == "linear":
        return dot
    d2 = np.einsum("ij,ij->i", x, x)[:, None] + np.einsum("ij,ij->i", y, y)[None, :] - 2.0 * dot
    np.maximum(d2, 0.0, out=d2)
    k: FloatArray = np.exp(d2 * (-0.5 / bandwidth**2))
    if name == "rbf":
        return k
    if name == "linear+rbf":
        return k + dot
    raise UnknownNameError("kernel", name, KERNELS)


class _KernelPlan:
    """The RBF parts of every kernel level, fused for one-state evaluation (``control``).

    For level l, z_l = ((v[idx_l] − μ_l)/σ_l) R_l is affine in the stacked input v:
    z_l = v G_l + h_l.  With s_i a support point (or landmark) of level l and b_l its
    bandwidth, the RBF value is exp(e_i − ‖z_l‖²/2b_l²) with

        e_i = z_l·s_i / b_l² − ‖s_i‖²/2b_l² = (v − v̄)·a_i + c_i,
        a_i = G_l s_i / b_l²,  c_i = (v̄ G_l + h_l)·s_i / b_l² − ‖s_i‖²/2b_l²,

    v̄ a typical input (the scalers' means), so that v − v̄ is small and the products keep
    their precision in ``kernel_dtype``.  One matrix-vector product over the support points
    of every level gives all e_i; ‖z_l‖² comes from one small product v [G_1 … G_L]; then one
    exp and one product with the stacked dual coefficients give Σ_l Δu_l.  The exponent
    e_i − ‖z_l‖²/2b_l² = −‖z_l − s_i‖²/2b_l² ≤ 0 is formed before the exp, so nothing
    overflows far outside the data.  The linear part of ``linear+rbf`` (z Sᵀα, linear in
    v) is folded into the law's Θ instead.  float32 by default halves the memory read per
    call (about 2× faster for 15 000 support points, ``benchmarks/bench_control_latency.py``)
    at a rounding error that grows with the dual coefficients (~1e-6 relative for
    well-regularized laws, more for a nearly interpolating one at tiny λ: use float64
    there); ``control_batch`` always computes in float64.
    """

    def __init__(
        self,
        levels: Sequence[tuple[Level, NDArray[np.intp]]],
        dim: int,
        dtype: np.dtype[Any],
    ) -> None:
        gs, hs, rows, consts, duals, half, counts = [], [], [], [], [], [], []
        vbar = np.zeros(dim)
        seen = np.zeros(dim, dtype=bool)
        maps = []
        for lev, idx in levels:
            d = lev.n_features
            G = np.zeros((dim, d))  # z = v G + h
            R = lev.whitening if lev.whitening is not None else np.eye(d)
            np.add.at(G, idx, R / lev.scale[:, None])
            h = -(lev.mean / lev.scale) @ R
            maps.append((G, h))
            fresh = ~seen[idx]
            vbar[idx[fresh]] = lev.mean[fresh]
            seen[idx] = True
        vbar[-1] = 1.0  # the constant input
        for (lev, _), (G, h) in zip(levels, maps, strict=True):
            assert lev.support is not None and lev.dual_coef is not None
            S = lev.support
            inv_b2 = 1.0 / lev.bandwidth**2
            zbar = vbar @ G + h
            rows.append((S @ G.T) * inv_b2)  # a_i, (n_l, dim)
            consts.append((S @ zbar - 0.5 * np.einsum("ij,ij->i", S, S)) * inv_b2)
            duals.append(lev.dual_coef)
            gs.append(G)
            hs.append(h)
            half.append(0.5 * inv_b2)
            counts.append(S.shape[0])
        vbar[-1] = 0.0  # so that (v − v̄)[-1] = 1 carries the constants c_i
        self.vbar = vbar
        # one (dim + L, Σn) matrix, C order (a row vector times it streams it: 2.3x faster
        # than the transposed layout): rows a_i over v − v̄, the constants c_i on the row of
        # the constant input, and −1 on row dim + l for level l's columns, so that
        # [v − v̄, ‖z_1‖²/2b_1², …] @ aug = e_i − ‖z_l‖²/2b_l² in one product
        n_levels = len(counts)
        a = np.concatenate(rows).T  # (dim, Σn)
        a[-1] = np.concatenate(consts)  # the true v − v̄ is 0 there: its a_i drop out
        ind = np.zeros((n_levels, a.shape[1]))
        ind[np.repeat(np.arange(n_levels), counts), np.arange(a.shape[1])] = -1.0
        self.aug = np.ascontiguousarray(np.concatenate([a, ind]), dtype=dtype)
        self.duals_t = np.ascontiguousarray(np.concatenate(duals).T, dtype=dtype)  # (nv, Σn)
        self.G = np.concatenate(gs, axis=1)  # (dim, ΣD)
        self.h = np.concatenate(hs)  # (ΣD,)
        dims = [g.shape[1] for g in gs]
        self.z_starts = np.cumsum([0, *dims[:-1]]).astype(np.intp)
        self.half_inv_b2 = np.asarray(half)
        self._dim = dim
        self._x = np.empty(dim + n_levels, dtype=dtype)

    def offset(self, v: FloatArray) -> FloatArray:
        """Σ_l Δu_l of the RBF parts for one stacked input v."""
        z = v @ self.G
        z += self.h
        z *= z
        zz = np.add.reduceat(z, self.z_starts)  # ‖z_l‖² per level
        x = self._x
        np.subtract(v, self.vbar, out=x[: self._dim], casting="same_kind")
        np.multiply(zz, self.half_inv_b2, out=x[self._dim :], casting="same_kind")
        e = x @ self.aug  # −‖z_l − s_i‖²/2b_l² ≤ 0 for every support point i
        np.exp(e, out=e)
        out: FloatArray = self.duals_t @ e
        return out


WEIGHT_SUM_TOL = 1e-9
"""How far from one the weights of a :class:`Blend` may sum (rounding of a file's values)."""


class BlendWeightsError(PrioctlError, ValueError):
    """Soft-priority weights that are not convex (finite, ≥ 0, summing to one)."""


def check_weights(weights: Any, where: str) -> FloatArray:
    """``weights`` as a float64 vector if they are convex weights (finite, ≥ 0, summing to
    one within :data:`WEIGHT_SUM_TOL`), else :class:`BlendWeightsError` naming ``where``."""
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.shape[0] < 1:
        raise BlendWeightsError(f"{where}: expected a vector of weights, got shape {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        k = int(np.flatnonzero(~(np.isfinite(w) & (w >= 0)))[0])
        raise BlendWeightsError(
            f"{where}: weight {k} is {w[k]!r}; soft-priority weights are finite and ≥ 0"
        )
    total = float(w.sum())
    if abs(total - 1.0) > WEIGHT_SUM_TOL:
        raise BlendWeightsError(
            f"{where}: the weights sum to {total!r}, not 1 (within {WEIGHT_SUM_TOL:g}); "
            "soft-priority weights are convex: divide them by their sum or retune the law"
        )
    return w


@dataclass(frozen=True)
class Blend:
    """Soft priorities: the law's command is a convex blend of K strict orders' laws,

        u = Σ_k w_k u_k = u₀ + Σ_k w_k Σ_n Δu_{k,n},   w_k ≥ 0,  Σ_k w_k = 1,

    with u_k = u₀ + Σ_n Δu_{k,n} the prioritized law of order k (the paper's Sect. III-B)
    fitted on the same demonstrations, so that all share u₀.  Dehio & Steil (ICRA 2019)
    blend candidate hierarchies in the same way (a weighted sum of every candidate
    hierarchy's command); here the candidates are the learned laws of strict orders.
    Each Δu is linear in its coefficients (θ, or the dual coefficients α), so the blend is
    one law whose levels are every component's levels with their coefficients times w_k:
    it runs on the same fast path as a strict law.

    Attributes:
        orders: the K strict orders blended, highest priority first in each.
        weights: their convex weights w (K,).
        component: for each level of the law, which order it belongs to (index into
            ``orders``).
        tuned: what the weights were tuned on (level, episodes, seed, sampler, …).
    """

    orders: tuple[tuple[str, ...], ...]
    weights: FloatArray
    component: tuple[int, ...]
    tuned: dict[str, Any] = field(default_factory=dict)


COMMAND_MARGIN = 1000.0
"""Default margin of :meth:`PrioritizedLaw.check_output`: the fitted command range widened
by this many times its width on each side.  Measured on 2026-12-18 (linear and kernel laws,
two orders, 6 episodes each at the calm and harsh levels, cap 30): the commands of working
laws left their fitted range by at most 2.6 widths when calm and 252 widths when harsh
(with the torque clipped, in episodes that scored 1 hit), while a law whose coefficients
were corrupted commanded about 10⁴ widths.  A deployment on a real robot should set a
tighter margin (:meth:`PrioritizedLaw.set_command_margin`)."""
COMMAND_FLOOR = 1.0
"""[rad/s²] the least width a joint's range counts with (a joint that barely moved in the
demonstrations still may be commanded this much beyond them)."""


class LawOutOfRangeError(PrioctlError):
    """A law commands far outside the range of commands it was fitted on."""


class PrioritizedLaw:
    """A prioritized control law u = u₀ + Σ_n Δu_n over motor primitives.

    Build one with :func:`prioctl.fit_law` or load one with :func:`prioctl.load_law`.

    Attributes:
        order: primitives, highest priority first (``hit,move,orient`` = hit ⪰ move ⪰ orient).
        primitives: every primitive whose ẍ the law reads, with its task dimension.
        levels: the levels, highest priority first.
        q0, kp, kd: the null-space control's posture [rad] and gains.
        robot_sha256: hash of the robot MJCF the demonstrations were recorded on.
        meta: everything else stored with the law (hyperparameters, provenance).
        kernel_dtype: precision of the RBF part of ``control()`` (constructor argument):
            None gives float32 for exact kernel levels and float64 for Nyström levels
            (see :func:`prioctl.load_law`).
    """

    def __init__(
        self,
        *,
        order: Sequence[str],
        primitives: Mapping[str, int],
        levels: Sequence[Level],
        q0: FloatArray,
        kp: FloatArray,
        kd: FloatArray,
        robot_sha256: str,
        meta: Mapping[str, Any] | None = None,
        kernel_dtype: Any = None,
        command_range: Any = None,
        blend: Blend | None = None,
    ) -> None:
        self.order = tuple(order)
        self.primitives = dict(primitives)
        self.levels = tuple(levels)
        self.q0 = np.asarray(q0, dtype=np.float64)
        self.kp = np.asarray(kp, dtype=np.float64)
        self.kd = np.asarray(kd, dtype=np.float64)
        self.nv = int(self.q0.shape[0])
        self.robot_sha256 = robot_sha256
        self.meta: dict[str, Any] = dict(meta or {})
        self.command_range: FloatArray | None = None
        if command_range is not None:
            cr = np.asarray(command_range, dtype=np.float64)
            if cr.shape != (2, self.nv) or not np.all(np.isfinite(cr)) or np.any(cr[0] > cr[1]):
                raise ShapeMismatchError(
                    "command_range (finite min ≤ max per joint)", (2, self.nv), cr.shape
                )
            self.command_range = cr
        self.blend: Blend | None = None
        if blend is not None:
            w = check_weights(blend.weights, "the blend of the law")
            comp = tuple(int(c) for c in blend.component)
            if len(comp) != len(self.levels) or not all(0 <= c < w.shape[0] for c in comp):
                raise ShapeMismatchError(
                    f"the blend's component of each level (one of 0…{w.shape[0] - 1})",
                    len(self.levels),
                    comp,
                )
            if len(blend.orders) != w.shape[0]:
                raise ShapeMismatchError(
                    "the blend's orders (one per weight)", w.shape[0], len(blend.orders)
                )
            orders = tuple(tuple(o) for o in blend.orders)
            _check_blend(orders, w, comp, self.levels, self.order)
            self.blend = Blend(orders, w, comp, dict(blend.tuned))
        self.set_command_margin(COMMAND_MARGIN)
        self._names = tuple(self.primitives)
        self._dims = tuple(self.primitives[n] for n in self._names)
        self._offsets = dict(
            zip(self._names, np.cumsum((0, *self._dims))[:-1].tolist(), strict=True)
        )
        self._m = int(sum(self._dims))
        self._dtype_given = kernel_dtype is not None
        self.kernel_dtype = np.dtype(np.float32 if kernel_dtype is None else kernel_dtype)
        self._compile()

    # -- fast evaluation --------------------------------------------------------------------
    def _compile(self) -> None:
        """Fold scalers, linear levels and u₀ into one matrix Θ over v = [ẍ_all, q̇, q, 1].

        For a linear level, Δu = ((φ − μ)/σ) θ = φ (θ/σ) − (μ/σ) θ, and φ is a selection of v;
        u₀ = −K_D q̇ − K_P q + K_P q₀ is linear in v as well, and so is the linear part
        z Sᵀα of a ``linear`` or ``linear+rbf`` kernel level (θ = R Sᵀα on φ_std).  The RBF
        parts of kernel levels are fused into one :class:`_KernelPlan`.  ``control_batch``
        (the float64 reference) uses Θ without the kernel levels and evaluates them whole.
        """
        m, nv = self._m, self.nv
        dim = m + 2 * nv + 1
        theta = np.zeros((dim, nv))
        theta[m : m + nv] = -np.diag(self.kd)
        theta[m + nv : m + 2 * nv] = -np.diag(self.kp)
        theta[-1] = self.kp * self.q0
        theta_batch = theta.copy()
        rbf_levels, kernel_levels = [], []

        def fold(into: FloatArray, lev: Level, idx: NDArray[np.intp], lin: FloatArray) -> None:
            np.add.at(into, idx, lin / lev.scale[:, None])
            into[-1] += -(lev.mean / lev.scale) @ lin

        for lev in self.weighted_levels():
            idx = self._feature_index(lev)
            if lev.theta is not None:
                fold(theta, lev, idx, lev.theta)
                fold(theta_batch, lev, idx, lev.theta)
                continue
            assert lev.support is not None and lev.dual_coef is not None
            kernel_levels.append((lev, idx))
            if lev.kernel in ("linear", "linear+rbf"):
                # Σ_i (s_i·z) α_i = z (Sᵀα) with z = φ_std R: θ = R Sᵀα on φ_std
                lin = lev.support.T @ lev.dual_coef
                if lev.whitening is not None:
                    lin = lev.whitening @ lin
                fold(theta, lev, idx, lin)
            if lev.kernel in ("rbf", "linear+rbf"):
                rbf_levels.append((lev, idx))
        self._theta = theta
        # exact levels in kernel_dtype; Nyström levels in float64 unless float32 was asked
        # for explicitly: their β = P w are large and cancel (max |β| 3e5 against 47 for the
        # exact law on the same data), so float32 kernel values gave errors of 4e-2 to 2e-1
        # of the offsets, against 4e-10 in float64
        groups: dict[Any, list[tuple[Level, NDArray[np.intp]]]] = {}
        for lev, idx in rbf_levels:
            dt = self.kernel_dtype
            if lev.nystroem is not None and not self._dtype_given:
                dt = np.dtype(np.float64)
            groups.setdefault(dt, []).append((lev, idx))
        self._plans = [_KernelPlan(group, dim, dt) for dt, group in groups.items()]
        self._theta_batch = theta_batch
        self._kernel_batch = kernel_levels
        self._v = np.empty(dim)
        self._v[-1] = 1.0
        self._one = np.ones(1)
        self._shape_m, self._shape_nv = (self._m,), (self.nv,)

    def weighted_levels(self) -> list[Level]:
        """The levels as they act in the command: for a :class:`Blend`, each level's
        coefficients (θ, or the dual coefficients α) times its order's weight, the levels
        of orders with weight 0 left out; else the levels themselves."""
        if self.blend is None:
            return list(self.levels)
        import dataclasses

        out = []
        for lev, c in zip(self.levels, self.blend.component, strict=True):
            w = float(self.blend.weights[c])
            if w == 0.0:
                continue
            if w == 1.0:
                out.append(lev)
            elif lev.theta is not None:
                out.append(dataclasses.replace(lev, theta=lev.theta * w))
            else:
                assert lev.dual_coef is not None
                out.append(dataclasses.replace(lev, dual_coef=lev.dual_coef * w))
        return out

    def _feature_index(self, lev: Level) -> NDArray[np.intp]:
        m, nv = self._m, self.nv
        parts = []
        for name, d in zip(lev.inputs, lev.input_dims, strict=True):
            off = self._offsets[name]
            parts.append(np.arange(off, off + d))
        parts.append(np.arange(m, m + 2 * nv + 1))
        idx = np.concatenate(parts)
        if idx.shape[0] != lev.n_features:
            raise ShapeMismatchError(
                f"features of level {lev.name!r}", lev.n_features, idx.shape[0]
            )
        return idx

    def _stack_input(self, xdd: Mapping[str, Any], qd: Any, q: Any) -> FloatArray:
        v = self._v.copy()
        for name, off, d in zip(self._names, self._offsets.values(), self._dims, strict=True):
            try:
                a = xdd[name]
            except KeyError:
                raise UnknownNameError(
                    "primitive", name, self._names, where="the xdd given to control()"
                ) from None
            a = np.asarray(a, dtype=np.float64).reshape(-1)
            if a.shape[0] != d:
                raise ShapeMismatchError(f"xdd[{name!r}]", (d,), a.shape)
            v[off : off + d] = a
        m, nv = self._m, self.nv
        qd = np.asarray(qd, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (nv,) or qd.shape != (nv,):
            raise ShapeMismatchError("q and qd", (nv,), (q.shape, qd.shape))
        v[m : m + nv] = qd
        v[m + nv : m + 2 * nv] = q
        return v

    def control(self, q: Any, qd: Any, xdd: Mapping[str, Any]) -> FloatArray:
        """The command u = q̈ [rad/s²] at one state.

        Args:
            q: joint positions (nv,) [rad].
            qd: joint velocities (nv,) [rad/s].
            xdd: desired task acceleration of every primitive, name → (m,).
        """
        v = self._stack_input(xdd, qd, q)
        u: FloatArray = v @ self._theta
        for plan in self._plans:
            u += plan.offset(v)
        return u

    def control_vector(self, q: FloatArray, qd: FloatArray, xdd: FloatArray) -> FloatArray:
        """:meth:`control` with every primitive's ẍ stacked in ``self.primitives`` order
        (the fast path for a control loop that already holds them stacked)."""
        try:  # arrays of the right shapes: the control loop's case, checked cheaply
            ok = xdd.shape == self._shape_m and q.shape == self._shape_nv == qd.shape
        except AttributeError:
            ok = False
        if not ok:
            xdd, q, qd = np.asarray(xdd, float), np.asarray(q, float), np.asarray(qd, float)
            if xdd.shape != self._shape_m or q.shape != self._shape_nv or qd.shape != q.shape:
                raise ShapeMismatchError(
                    "xdd, q, qd",
                    (self._shape_m, self._shape_nv, self._shape_nv),
                    (xdd.shape, q.shape, qd.shape),
                )
        v = np.concatenate((xdd, qd, q, self._one))  # [ẍ; q̇; q; 1]
        u: FloatArray = v @ self._theta
        for plan in self._plans:
            u += plan.offset(v)
        return u

    def control_batch(self, Q: Any, QD: Any, XDD: Mapping[str, Any]) -> FloatArray:
        """Commands for T states: Q, QD (T, nv), XDD name → (T, m) → U (T, nv)."""
        Q = np.asarray(Q, dtype=np.float64)
        QD = np.asarray(QD, dtype=np.float64)
        if Q.ndim != 2 or Q.shape[1] != self.nv or QD.shape != Q.shape:
            raise ShapeMismatchError("Q and QD", f"(T, {self.nv})", (Q.shape, QD.shape))
        T = Q.shape[0]
        cols = []
        for name, d in zip(self._names, self._dims, strict=True):
            if name not in XDD:
                raise UnknownNameError("primitive", name, self._names, where="XDD")
            a = np.asarray(XDD[name], dtype=np.float64)
            if a.ndim == 1 and d == 1:
                a = a[:, None]
            if a.shape != (T, d):
                raise ShapeMismatchError(f"XDD[{name!r}]", (T, d), a.shape)
            cols.append(a)
        V = np.concatenate([*cols, QD, Q, np.ones((T, 1))], axis=1)
        U: FloatArray = V @ self._theta_batch
        for lev, idx in self._kernel_batch:
            U += lev.offset_batch(V[:, idx])
        return U

    def nullspace(self, Q: FloatArray, QD: FloatArray) -> FloatArray:
        """u₀ for a batch (T, nv)."""
        out: FloatArray = -self.kd * QD - self.kp * (Q - self.q0)
        return out

    def level_offsets(self, Q: Any, QD: Any, XDD: Mapping[str, Any]) -> dict[str, FloatArray]:
        """Each level's Δu_n for a batch (diagnostics), name → (T, nv)."""
        Q = np.asarray(Q, dtype=np.float64)
        QD = np.asarray(QD, dtype=np.float64)
        T = Q.shape[0]
        cols = {}
        for name, d in self.primitives.items():
            if name not in XDD:
                raise UnknownNameError("primitive", name, self._names, where="XDD")
            a = np.asarray(XDD[name], dtype=np.float64)
            a = a[:, None] if a.ndim == 1 and d == 1 else a
            if a.shape != (T, d):
                raise ShapeMismatchError(f"XDD[{name!r}]", (T, d), a.shape)
            cols[name] = a
        out = {}
        for k, lev in enumerate(self.levels):
            phi = lev.features([cols[n] for n in lev.inputs], QD, Q)
            key = lev.name
            if self.blend is not None:  # w_k Δu_{k,n}, keyed by the order and the level
                c = self.blend.component[k]
                key = f"{c}:{','.join(self.blend.orders[c])}/{lev.name}"
                out[key] = self.blend.weights[c] * lev.offset_batch(phi)
            else:
                out[key] = lev.offset_batch(phi)
        return out

    # -- what it may command ------------------------------------------------------------------
    def set_command_margin(self, margin: float) -> None:
        """Widen the fitted command range by ``margin`` × its width on each side (per
        joint) to get the limits :meth:`check_output` enforces (default
        :data:`COMMAND_MARGIN`)."""
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a finite number ≥ 0, got {margin!r}")
        self.command_margin = float(margin)
        if self.command_range is None:
            self._lo = np.full(self.nv, -np.inf)
            self._hi = np.full(self.nv, np.inf)
            return
        lo, hi = self.command_range
        width = np.maximum(hi - lo, COMMAND_FLOOR)
        self._lo = lo - margin * width
        self._hi = hi + margin * width

    @property
    def command_limits(self) -> tuple[FloatArray, FloatArray]:
        """Per joint, the lowest and highest command [rad/s²] :meth:`check_output` accepts:
        the range of the commands the law was fitted on, widened by
        ``command_margin`` × its width on each side (±inf for a law file without a range)."""
        return self._lo.copy(), self._hi.copy()

    def in_range(self, u: FloatArray) -> bool:
        """Whether the command ``u`` (nv,) is finite and within :attr:`command_limits` (the
        cheap test a control loop runs every tick; :meth:`check_output` says why not)."""
        return bool(np.all(u >= self._lo) and np.all(u <= self._hi))

    def check_output(self, u: Any) -> None:
        """Raise :class:`LawOutOfRangeError` unless ``u`` is a command this law can be
        trusted with: finite and within :attr:`command_limits` on every joint.

        :meth:`control` stays a pure function and never checks; a caller that drives a
        robot calls this on every command (``prioctl eval`` and ``render`` end an episode
        with reason ``law_out_of_range`` when it fails).  A corrupted or extrapolating law
        commands far outside what it was fitted on, where nothing it learned holds.
        """
        u = np.asarray(u, dtype=np.float64).reshape(-1)
        if u.shape != (self.nv,):
            raise ShapeMismatchError("u", (self.nv,), u.shape)
        if self.in_range(u):
            return
        bad = ~((u >= self._lo) & (u <= self._hi))
        j = int(np.flatnonzero(bad)[0])
        assert self.command_range is not None or not np.isfinite(u[j])
        raise LawOutOfRangeError(
            f"the law commands u[{j}] = {u[j]:.4g} rad/s², outside the range it can be trusted "
            f"with [{self._lo[j]:.4g}, {self._hi[j]:.4g}] rad/s² (its fitted commands "
            + (
                f"[{self.command_range[0, j]:.4g}, {self.command_range[1, j]:.4g}] "
                if self.command_range is not None
                else "unknown "
            )
            + f"widened by {self.command_margin:g}× their width); the law extrapolates or is "
            "corrupted: do not send this command"
        )

    # -- identity ---------------------------------------------------------------------------
    def check_robot(self, robot_sha256: str, *, allow_mismatch: bool = False) -> None:
        """Raise unless the law was fitted for the robot with this MJCF hash."""
        if robot_sha256 != self.robot_sha256 and not allow_mismatch:
            raise RobotMismatchError(
                f"This law was fitted on robot {self.robot_sha256[:12]}…,"
                f" not on {robot_sha256[:12]}…; "
                "refit it on demonstrations of this robot, or pass allow_robot_mismatch=True "
                "(--allow-robot-mismatch) to use it anyway"
            )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the law to a ``law/2`` HDF5 file (atomically): ``prioctl.io.laws.save_law``.

        This module stays below the file layer: ``prioctl.io`` imports it (never the
        reverse) and registers its writer here when it is imported, as it is by
        ``fit_law`` and ``load_law``.
        """
        if _WRITERS:
            return _WRITERS[-1](self, path)
        raise PrioctlError(
            "No law file writer is loaded: import prioctl.io (or call "
            "prioctl.io.laws.save_law(law, path))"
        )

    def __repr__(self) -> str:
        kind = "kernel" if any(lv.is_kernel for lv in self.levels) else "linear"
        if self.blend is not None:
            w = ", ".join(
                f"{','.join(o)}: {x:.3g}"
                for o, x in zip(self.blend.orders, self.blend.weights, strict=True)
            )
            return f"PrioritizedLaw(soft {{{w}}}, {kind}, levels={len(self.levels)})"
        return f"PrioritizedLaw(order={','.join(self.order)!r}, {kind}, levels={len(self.levels)})"


def _check_blend(
    orders: tuple[tuple[str, ...], ...],
    weights: FloatArray,
    component: tuple[int, ...],
    levels: Sequence[Level],
    order: tuple[str, ...],
) -> None:
    """The blend agrees with the levels: each order's levels one after the other, named
    as its primitives highest first, and the law's ``order`` the one of the largest
    weight; else a :class:`BlendWeightsError` saying what disagrees."""
    if list(component) != sorted(component):
        raise BlendWeightsError(
            "the blend's levels are not grouped by order (their components must not decrease)"
        )
    for k, o in enumerate(orders):
        names = [lev.name for lev, c in zip(levels, component, strict=True) if c == k]
        if names != list(o):
            raise BlendWeightsError(
                f"order {k} of the blend is {','.join(o)} but its levels are "
                f"{','.join(names) or 'none'}"
            )
    top = orders[int(np.argmax(weights))]
    if tuple(order) != top:
        raise BlendWeightsError(
            f"the law's order {','.join(order)} is not the blend's order of the largest "
            f"weight, {','.join(top)}"
        )


def blend_laws(
    laws: Sequence[PrioritizedLaw],
    weights: Any,
    *,
    tuned: Mapping[str, Any] | None = None,
) -> PrioritizedLaw:
    """The soft-priority law Σ_k w_k u_k of strict laws fitted on the same demonstrations
    (:class:`Blend`): every law's levels, each tagged with its law's weight.  Its ``order``
    is the order of the largest weight (the first of equal ones); its ``meta`` the first
    law's, with ``soft`` set.

    Raises:
        BlendWeightsError: weights that are not convex, or not one per law.
        ValueError: laws that do not share the primitives, the robot and the null-space
            control u₀ (q₀, K_P, K_D), or a law that is itself a blend.
    """
    laws = list(laws)
    w = check_weights(weights, "blend_laws(weights=...)")
    if w.shape[0] != len(laws):
        raise BlendWeightsError(
            f"blend_laws: {w.shape[0]} weights for {len(laws)} laws; give one weight per law"
        )
    first = laws[0]
    for k, law in enumerate(laws):
        if law.blend is not None:
            raise ValueError(f"blend_laws: law {k} is already a blend; blend strict laws")
        same = (
            law.primitives == first.primitives
            and law.robot_sha256 == first.robot_sha256
            and np.array_equal(law.q0, first.q0)
            and np.array_equal(law.kp, first.kp)
            and np.array_equal(law.kd, first.kd)
        )
        if not same:
            raise ValueError(
                f"blend_laws: law {k} ({','.join(law.order)}) does not share the primitives, "
                "the robot or the null-space control of law 0: blend laws fitted on the same "
                "demonstrations"
            )
    levels = [lev for law in laws for lev in law.levels]
    component = [k for k, law in enumerate(laws) for _ in law.levels]
    ranges = [law.command_range for law in laws]
    command_range = None
    if all(r is not None for r in ranges):  # a convex blend stays inside the envelope
        stacked = np.stack([r for r in ranges if r is not None])
        command_range = np.stack([stacked[:, 0].min(axis=0), stacked[:, 1].max(axis=0)])
    top = int(np.argmax(w))
    meta = dict(first.meta)
    meta["soft"] = True
    for key in ("diagnostics", "selection"):  # law 0's own, not the blend's
        meta.pop(key, None)
    return PrioritizedLaw(
        order=laws[top].order,
        primitives=first.primitives,
        levels=levels,
        q0=first.q0,
        kp=first.kp,
        kd=first.kd,
        robot_sha256=first.robot_sha256,
        meta=meta,
        kernel_dtype=first.kernel_dtype if first._dtype_given else None,
        command_range=command_range,
        blend=Blend(tuple(law.order for law in laws), w, tuple(component), dict(tuned or {})),
    )


_WRITERS: list[Callable[[PrioritizedLaw, str | os.PathLike[str]], Path]] = []


def register_writer(write: Callable[[PrioritizedLaw, str | os.PathLike[str]], Path]) -> None:
    """Make ``write`` what :meth:`PrioritizedLaw.save` calls (the file layer's
    ``prioctl.io.laws.save_law``, registered when ``prioctl.io`` is imported)."""
    if write not in _WRITERS:
        _WRITERS.append(write)
