"""The analytic teacher: a prioritized operational-space controller on the robot model.

Given task accelerations in priority order (highest first), the teacher returns the
joint acceleration q̈ = u that

1. meets the highest-priority task exactly (J₁ q̈ + J̇₁ q̇ = ẍ₁) where it is reachable,
2. meets each lower task as well as it can without disturbing the ones above it,
3. and otherwise stays as close as possible to the null-space control
   u₀ = −K_D q̇ − K_P (q − q₀) in the metric N (the paper's Eq. (program),
   after Peters et al. 2008),

plus an optional exploration term ξ projected into the null space left by all tasks.

Metric.  With S any square root of N⁻¹ (S Sᵀ = N⁻¹) and u = u₀ + S v, the N-norm of
u − u₀ is the Euclidean norm of v, so the hierarchy is solved with ordinary
(Euclidean) pseudo-inverses of A_k = J_k S.  N = I gives S = I; N = M(q) gives
S = L⁻ᵀ with M = L Lᵀ; N = M(q)⁻¹ gives S = L.

Hierarchy (Siciliano & Slotine 1991 recursion, in v):
    v ← 0, P ← I
    for each task k:  Â = A_k P;  v ← v + Â⁺ (b_k − A_k v);  P ← P − Â⁺ Â
with b_k = ẍ_k − J̇_k q̇ − J_k u₀.  Since P is an orthogonal projector onto the common
null space of the tasks above k, A_j Â⁺ = 0 for j < k: a lower task never changes the
acceleration of a higher one.  Exploration: u += S P S⁻¹ ξ.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from scipy.linalg import lapack as _lapack

from prioctl._kernels import min_norm_solve
from prioctl.errors import InvalidParameterError, ShapeMismatchError
from prioctl.sim.stepper import StepResult

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

    from prioctl.sim import Simulation
    from prioctl.tasks import TaskStack, TaskState

    FloatArray = NDArray[np.float64]

Metric = Literal["identity", "inertia", "inverse-inertia"]
METRICS: tuple[str, ...] = ("identity", "inertia", "inverse-inertia")


@dataclass(frozen=True)
class TaskTarget:
    """One task's row block for the teacher at the current state.

    Attributes:
        jacobian: J(q), shape (m, nv).
        drift: J̇ q̇, shape (m,).
        xdd: desired task acceleration ẍ, shape (m,).
    """

    jacobian: FloatArray
    drift: FloatArray
    xdd: FloatArray


def nullspace_control(
    q: FloatArray, qd: FloatArray, q0: FloatArray, kp: FloatArray, kd: FloatArray
) -> FloatArray:
    """The null-space control u₀ = −K_D q̇ − K_P (q − q₀) [rad/s²] (paper Sect. III)."""
    return -kd * qd - kp * (q - q0)


def _truncated_pinv(a: FloatArray, tol: float) -> FloatArray:
    """Pseudo-inverse of a wide matrix a (m, n), dropping singular values ≤ tol."""
    g = a @ a.T  # (m, m)
    w, v = np.linalg.eigh(g)
    keep = w > tol * tol
    if not keep.all():
        v, w = v[:, keep], w[keep]
    out: FloatArray = a.T @ ((v / w) @ v.T)
    return out


_FAST_MARGIN = 100.0
"""The stacked fast path is taken only when every Cholesky pivot clears the truncation
threshold by this factor, so that the recursion would have truncated nothing."""


class PrioritizedTeacher:
    """Prioritized operational-space control on an inertia model.

    Args:
        metric: N in ‖u − u₀‖_N: ``"identity"``, ``"inertia"`` (M(q)) or
            ``"inverse-inertia"`` (M(q)⁻¹).
        rcond: singular values of a projected task Jacobian J_k S P below
            ``rcond × ‖J_k S‖_F`` are treated as zero (that direction of task k is in
            conflict with higher tasks and is given up), which keeps commands bounded near
            singularities and conflicts.

    When all tasks together are well conditioned (every pivot of the Cholesky factor of
    A Aᵀ, rows in priority order, is far above the threshold) the hierarchy meets every
    task exactly, and its result is the minimum-norm solution of the stacked system
    (each recursion increment lies in the row space of the stacked A).  That case is
    solved with one Cholesky factorization; any conflict falls back to the recursion.
    """

    def __init__(self, metric: Metric = "identity", *, rcond: float = 1e-6) -> None:
        if metric not in METRICS:
            raise InvalidParameterError("metric", "PrioritizedTeacher", f"one of {METRICS}", metric)
        if not (0.0 <= rcond < 1.0):
            raise InvalidParameterError("rcond", "PrioritizedTeacher", "in [0, 1)", rcond)
        self.metric: Metric = metric
        self.rcond = float(rcond)
        self.needs_mass = metric != "identity"
        self._fast_thresh = (_FAST_MARGIN * self.rcond) ** 2

    def solve(
        self,
        tasks: Sequence[TaskTarget],
        u0: FloatArray,
        *,
        mass: FloatArray | None = None,
        exploration: FloatArray | None = None,
        method: Literal["auto", "recursive"] = "auto",
    ) -> FloatArray:
        """Joint accelerations u for tasks in priority order (highest first).

        Args:
            tasks: the task blocks, highest priority first.
            u0: null-space control, shape (nv,).
            mass: M(q), shape (nv, nv); needed for the inertia metrics.
            exploration: ξ, shape (nv,), added in the null space of all tasks.
            method: ``"auto"`` (stacked fast path when it is exact) or ``"recursive"``.

        Returns:
            u = q̈, shape (nv,) [rad/s²].
        """
        nv = u0.shape[0]
        for k, task in enumerate(tasks):
            m = task.xdd.shape[0] if task.xdd.ndim == 1 else -1
            if task.jacobian.shape != (m, nv) or task.drift.shape != (m,):
                raise ShapeMismatchError(
                    f"task {k} (jacobian, drift, xdd)",
                    f"((m, {nv}), (m,), (m,))",
                    (task.jacobian.shape, task.drift.shape, task.xdd.shape),
                )
        if not tasks:
            jac = np.zeros((0, nv))
            rhs = np.zeros(0)
        else:
            jac = np.vstack([t.jacobian for t in tasks])
            rhs = np.concatenate([t.xdd - t.drift for t in tasks])
        sizes = tuple(t.xdd.shape[0] for t in tasks)
        return self.solve_stacked(
            jac, rhs, sizes, u0, mass=mass, exploration=exploration, method=method
        )

    def solve_stacked(
        self,
        jacobian: FloatArray,
        rhs: FloatArray,
        sizes: tuple[int, ...],
        u0: FloatArray,
        *,
        mass: FloatArray | None = None,
        exploration: FloatArray | None = None,
        method: Literal["auto", "recursive"] = "auto",
    ) -> FloatArray:
        """:meth:`solve` on stacked arrays (the control-loop path).

        Args:
            jacobian: task Jacobians stacked in priority order, shape (M, nv).
            rhs: ẍ − J̇q̇ stacked the same way, shape (M,).
            sizes: rows of each task, summing to M.
            u0: null-space control, shape (nv,).
            mass, exploration, method: as in :meth:`solve`.
        """
        nv = u0.shape[0]
        s_factor: FloatArray | None = None
        if self.needs_mass:
            if mass is None:
                raise InvalidParameterError(
                    "mass", "PrioritizedTeacher.solve", f"given for metric {self.metric!r}", None
                )
            s_factor, info = _lapack.dpotrf(mass, lower=1, clean=1)
            if info != 0:
                raise InvalidParameterError(
                    "mass", "PrioritizedTeacher.solve", "symmetric positive definite", "M(q)"
                )
        if jacobian.shape != (rhs.shape[0], nv) or sum(sizes) != rhs.shape[0]:
            raise ShapeMismatchError(
                "stacked tasks (jacobian, rhs, sum(sizes))",
                f"((M, {nv}), (M,), M)",
                (jacobian.shape, rhs.shape, sum(sizes)),
            )
        if jacobian.shape[0] == 0:
            xi0 = self._xi_to_v(exploration, None, nv)
            return u0 if xi0 is None else u0 + xi0
        a = self._to_v(jacobian, s_factor)  # (M, nv) = J S
        b = rhs - jacobian @ u0
        if method == "auto" and a.shape[0] <= nv:
            xi_v = self._xi_to_v(exploration, s_factor, nv)
            v = np.empty(nv)
            use_xi = xi_v is not None
            if min_norm_solve(a, b, xi_v if use_xi else v, use_xi, self._fast_thresh, v):
                # v already holds P S⁻¹ξ; S maps it back
                return u0 + self._from_v(v, s_factor)
        v, p = self._recursive(a, b, sizes, nv)
        xi_v = self._xi_to_v(exploration, s_factor, nv)
        if xi_v is not None:
            v = v + (xi_v if p is None else p @ xi_v)
        return u0 + self._from_v(v, s_factor)

    # -- pieces -----------------------------------------------------------------------------
    def _to_v(self, jac: FloatArray, lower: FloatArray | None) -> FloatArray:
        """A = J S."""
        if lower is None:
            return jac
        if self.metric == "inverse-inertia":  # S = L
            return jac @ lower
        # S = L⁻ᵀ: A = J L⁻ᵀ = (L⁻¹ Jᵀ)ᵀ
        x, _ = _lapack.dtrtrs(lower, jac.T, lower=1)
        return np.asarray(x.T)

    def _from_v(self, v: FloatArray, lower: FloatArray | None) -> FloatArray:
        """S v."""
        if lower is None:
            return v
        if self.metric == "inverse-inertia":
            return lower @ v
        x, _ = _lapack.dtrtrs(lower, v, lower=1, trans=1)
        return np.asarray(x)

    def _xi_to_v(
        self, xi: FloatArray | None, lower: FloatArray | None, nv: int
    ) -> FloatArray | None:
        """S⁻¹ ξ, the exploration in the metric's coordinates."""
        if xi is None:
            return None
        if xi.shape != (nv,):
            raise ShapeMismatchError("exploration", (nv,), xi.shape)
        if lower is None:
            return xi
        if self.metric == "inverse-inertia":  # S⁻¹ ξ = L⁻¹ ξ
            s_inv, _ = _lapack.dtrtrs(lower, xi, lower=1)
            return np.asarray(s_inv)
        out: FloatArray = lower.T @ xi  # S⁻¹ ξ = Lᵀ ξ
        return out

    def _recursive(
        self, a: FloatArray, b: FloatArray, sizes: tuple[int, ...], nv: int
    ) -> tuple[FloatArray, FloatArray | None]:
        """The task-priority recursion; returns v and the final null-space projector."""
        if sum(sizes) != a.shape[0]:
            raise ShapeMismatchError("sizes", f"summing to {a.shape[0]}", sizes)
        v = np.zeros(nv)
        p: FloatArray | None = None  # None means identity
        start = 0
        for m in sizes:
            a_k = a[start : start + m]
            b_k = b[start : start + m] - a_k @ v
            start += m
            a_hat = a_k if p is None else a_k @ p
            tol = self.rcond * float(np.sqrt(np.sum(a_k * a_k)))  # ‖A_k‖_F ≥ σ_max(A_k)
            a_pinv = _truncated_pinv(a_hat, tol)  # (nv, m)
            v = v + a_pinv @ b_k
            p = (np.eye(nv) if p is None else p) - a_pinv @ a_hat
        return v, p


class TeacherLoop:
    """The teacher driving a simulation, one control tick at a time (the control-loop path
    of ``record`` and of ``benchmarks/bench_control_loop.py``).

    Each tick: :meth:`observe` evaluates the task rows at the simulation's state (one
    Pinocchio forward pass and one compiled kernel, as :meth:`TaskStack.evaluate_state`);
    the caller turns them into desired task accelerations ẍ; :meth:`command` gives u (for
    the identity metric u₀, the right-hand side and the stacked solve in one compiled
    kernel, ``_kernels.teacher_tick``; otherwise, and whenever the stacked fast path does
    not apply, :meth:`PrioritizedTeacher.solve_stacked`); :meth:`apply` steps the simulation
    by computed torque, RNEA on the Pinocchio model, clipped (:meth:`Simulation.step`).
    The numbers are those of ``evaluate_kinematics(site_kinematics(q, q̇))``,
    ``nullspace_control``, ``solve_stacked`` and ``Simulation.step`` (the tests hold them
    equal, to the bit).

    Nothing is allocated per tick: the task state returned by :meth:`observe`, :attr:`q`,
    :attr:`qd` (views of the simulation's state, or the ``state`` arrays), u and
    :attr:`u0` are views of buffers that the next tick overwrites (:attr:`q`, :attr:`qd`
    already in :meth:`apply`); copy what you keep.

    Args:
        sim: the simulation (its robot is the model).
        stack: the task spaces in priority order.
        teacher: the prioritized teacher.
        q0, kp_null, kd_null: the null-space control's posture and gains, (nv,) or scalars.
        state: (q, q̇) arrays to read the robot's state from instead of the simulation's
            (e.g. a :class:`~prioctl.sim.sensing.JointSensor`'s outputs, which the caller
            updates before each :meth:`observe`); None: the simulation's own state.
    """

    def __init__(
        self,
        sim: Simulation,
        stack: TaskStack,
        teacher: PrioritizedTeacher,
        q0: ArrayLike,
        kp_null: ArrayLike,
        kd_null: ArrayLike,
        *,
        state: tuple[FloatArray, FloatArray] | None = None,
    ) -> None:
        import mujoco

        from prioctl import _kernels as kern
        from prioctl.tasks import TaskState

        robot = sim.robot
        self.sim, self.robot, self.stack, self.teacher = sim, robot, stack, teacher
        m, nv = stack.dim, robot.nv
        self._null = (np.asarray(q0, float), np.asarray(kp_null, float), np.asarray(kd_null, float))
        self._xdd_shape, self._xi_shape = (m,), (nv,)
        self._fast = teacher.metric == "identity"
        views = robot.site_joint_views
        consts = views[5] if views is not None else np.zeros(12 + nv)
        # one buffer for everything the kernels read and write (layout: _kernels.loop_offsets)
        self._buf = buf = np.concatenate(
            (
                (m, nv, teacher._fast_thresh),
                consts,
                stack.rows,
                *(np.broadcast_to(g, (nv,)) for g in self._null),
                sim.torque_limit,
                sim.actuator_index,
                np.zeros(m * (3 + nv) + 2 * nv),
            )
        ).astype(np.float64)
        *_, w, o = kern.loop_offsets(buf)
        ws = buf[w : w + m * (3 + nv)]
        self._buffers = TaskState(
            x=ws[:m], xd=ws[m : 2 * m], jacobian=ws[3 * m :].reshape(m, nv), drift=ws[2 * m : 3 * m]
        )
        self._state: TaskState | None = None
        self._u = buf[o + nv : o + 2 * nv]
        self.u0: FloatArray = buf[o : o + nv]
        self._given = state is not None  # read the caller's arrays, not the simulation
        self._live = state if state is not None else sim.state_views()
        self.q: FloatArray = np.zeros(nv)
        self.qd: FloatArray = np.zeros(nv)
        if self._live is not None:
            self.q, self.qd = self._live
        # the hot path's callables with their fixed arguments, bound once
        pin = robot._pin
        self._observe_fast = None
        if views is not None and self._live is not None:
            self._observe_fast = (
                pin.forwardKinematics,  # with q̈ = 0: Robot.joint_kinematics
                pin.computeJointJacobians,
                robot.model,
                robot.data,
                *self._live,
                np.zeros(nv),
                kern.loop_rows,
                (*views[:5], buf),
            )
        self._solve = kern.loop_solve
        self._apply = (pin.rnea, robot.model, robot.data, kern.loop_clip, buf, sim.data.ctrl)
        self._mj = (mujoco.mj_step, sim.model, sim.data)

    def observe(self) -> TaskState:
        """The task rows at the simulation's current state (or at the ``state`` arrays the
        loop was given), which is kept as :attr:`q`, :attr:`qd`."""
        fast = self._observe_fast
        if fast is None:
            q, qd = self._live if self._given else (self.sim.q, self.sim.qd)  # type: ignore[misc]
            self.q, self.qd = q, qd
            st = self.stack.evaluate_state(self.robot, q, qd)
        else:
            fk, jacobians, model, data, q, qd, zero, rows, args = fast
            fk(model, data, q, qd, zero)
            jacobians(model, data)
            rows(*args)
            st = self._buffers
        self._state = st
        return st

    def command(self, xdd: FloatArray, exploration: FloatArray | None = None) -> FloatArray:
        """u = q̈ [rad/s²] for desired task accelerations ``xdd`` (M,) at the last observed
        state, with exploration ξ (nv,) in the null space of all tasks; u₀ is kept as
        :attr:`u0`."""
        st = self._state
        if st is None:
            raise InvalidParameterError("observe()", "TeacherLoop.command", "called first", None)
        if xdd.shape != self._xdd_shape:
            raise ShapeMismatchError("xdd", self._xdd_shape, xdd.shape)
        if exploration is not None and exploration.shape != self._xi_shape:
            raise ShapeMismatchError("exploration", self._xi_shape, exploration.shape)
        q, qd = self.q, self.qd
        if self._fast and st is self._buffers:
            if exploration is None:
                ok = self._solve(self._buf, q, qd, xdd, self._u, False)
            else:
                ok = self._solve(self._buf, q, qd, xdd, exploration, True)
            if ok:
                return self._u
            u0 = self.u0  # written by the kernel
            mass = None
        else:
            self.u0 = u0 = nullspace_control(q, qd, *self._null)
            mass = self.robot.mass_matrix(q) if self.teacher.needs_mass else None
        return self.teacher.solve_stacked(
            st.jacobian, xdd - st.drift, self.stack.sizes, u0, mass=mass, exploration=exploration
        )

    def apply(self, u: FloatArray) -> StepResult:
        """One control period of computed torque for u at the last observed state: what
        :meth:`Simulation.step` does (and calls it with an actuation delay), with the RNEA
        output clipped and written to the controls in one compiled call."""
        sim = self.sim
        if sim.actuation_effects or self._live is None or not sim.rnea_fresh:
            return sim.step(u, self.q, self.qd)
        rnea, model, data, clip, buf, ctrl = self._apply
        tau = rnea(model, data, self.q, self.qd, u)  # = Robot.inverse_dynamics, a new array
        clipped = clip(tau, buf, ctrl)
        step, mj_model, mj_data = self._mj
        step(mj_model, mj_data, sim.substeps)
        return StepResult(tau, clipped)


class SmoothNoise:
    """Smooth exploration noise: a sum of random sinusoids per dimension.

    Each dimension is Σ_j a_j sin(2π f_j t + φ_j) with frequencies uniform in
    [f_min, f_max] and random phases, scaled to an RMS of ``sigma``.  Deterministic in
    t for a given generator state, so a recording is reproducible from its seed.

    Args:
        dim: number of dimensions.
        sigma: RMS amplitude per dimension [rad/s²].
        rng: the random generator (all random choices come from it).
        f_min, f_max: frequency band [Hz].
        n_waves: sinusoids per dimension.
    """

    def __init__(
        self,
        dim: int,
        sigma: float,
        rng: np.random.Generator,
        *,
        f_min: float = 0.2,
        f_max: float = 2.0,
        n_waves: int = 5,
    ) -> None:
        if dim < 1:
            raise InvalidParameterError("dim", "SmoothNoise", "≥ 1", dim)
        if sigma < 0:
            raise InvalidParameterError("sigma", "SmoothNoise", "≥ 0", sigma)
        if not (0 < f_min <= f_max):
            raise InvalidParameterError("f_min", "SmoothNoise", f"in (0, f_max={f_max}]", f_min)
        if n_waves < 1:
            raise InvalidParameterError("n_waves", "SmoothNoise", "≥ 1", n_waves)
        self.freq = 2.0 * np.pi * rng.uniform(f_min, f_max, size=(n_waves, dim))  # [rad/s]
        self.phase = rng.uniform(0.0, 2.0 * np.pi, size=(n_waves, dim))
        # RMS of a sum of n unit sinusoids is sqrt(n / 2)
        self.amp = sigma / np.sqrt(n_waves / 2.0)

    def __call__(self, t: float | FloatArray) -> FloatArray:
        """The noise at time t [s]: shape (dim,) for a scalar t, (len(t), dim) for an array
        (sampling a whole recording at once is much cheaper than tick by tick)."""
        if np.ndim(t) == 0:
            return np.asarray(self.amp * np.sin(self.freq * t + self.phase).sum(axis=0))
        tt = np.asarray(t, dtype=float)[:, None, None]  # (T, 1, 1)
        return np.asarray(self.amp * np.sin(self.freq * tt + self.phase).sum(axis=1))
