"""Compiled kernels of the control-loop hot path (numba).

The 500 Hz loop runs in Python; each of these replaces a dozen small NumPy calls whose
per-call overhead, not their arithmetic, dominated the tick.  Each has a plain-NumPy
reference that the tests hold it equal to:

- :func:`site_task_rows`  ↔ ``SiteQuantities.from_kinematics`` + ``TaskStack.evaluate``
- :func:`min_norm_solve`  ↔ ``PrioritizedTeacher._recursive`` (when no task is in conflict)
- :func:`site_rows_from_joint` ↔ Pinocchio's frame functions (``Robot.site_kinematics``)
  + :func:`site_task_rows`, to the bit
- :func:`teacher_tick` ↔ ``nullspace_control`` + ``PrioritizedTeacher.solve_stacked``
  (identity metric), to the bit
- :func:`clip_to_ctrl`, :func:`loop_clip` ↔ :func:`clip_in_place` + writing the controls
- ``loop_*``: the same on one ``TeacherLoop``'s packed buffer

Only the modules on the control path import this one (numba is not needed by
``import prioctl``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

_JIT: Any = njit(cache=True, nogil=True, fastmath=False)


@_JIT
def site_task_rows(pose, vel, jac, acc, rows, x, xd, jout, drift):
    """Rows ``rows`` of the site's [p; n] value, rate, Jacobian and drift (in place).

    n = R e_z, ṅ = ω × n, J_n = −[n]× J_ω, n̈|_{q̈=0} = α₀ × n + ω × ṅ (see ``tasks.py``).
    """
    n0, n1, n2 = pose[0, 2], pose[1, 2], pose[2, 2]
    w0, w1, w2 = vel[3], vel[4], vel[5]
    a0, a1, a2 = acc[3], acc[4], acc[5]
    d0 = w1 * n2 - w2 * n1
    d1 = w2 * n0 - w0 * n2
    d2 = w0 * n1 - w1 * n0
    nv = jac.shape[1]
    for k in range(rows.shape[0]):
        r = rows[k]
        if r < 3:
            x[k] = pose[r, 3]
            xd[k] = vel[r]
            drift[k] = acc[r]
            for c in range(nv):
                jout[k, c] = jac[r, c]
        elif r == 3:
            x[k] = n0
            xd[k] = d0
            drift[k] = a1 * n2 - a2 * n1 + w1 * d2 - w2 * d1
            for c in range(nv):
                jout[k, c] = jac[4, c] * n2 - jac[5, c] * n1
        elif r == 4:
            x[k] = n1
            xd[k] = d1
            drift[k] = a2 * n0 - a0 * n2 + w2 * d0 - w0 * d2
            for c in range(nv):
                jout[k, c] = jac[5, c] * n0 - jac[3, c] * n2
        else:
            x[k] = n2
            xd[k] = d2
            drift[k] = a0 * n1 - a1 * n0 + w0 * d1 - w1 * d0
            for c in range(nv):
                jout[k, c] = jac[3, c] * n1 - jac[4, c] * n0


@_JIT
def _cholesky_lower(g, out):
    """In-place lower Cholesky factor of a small SPD matrix; False when not SPD."""
    m = g.shape[0]
    for i in range(m):
        for j in range(i + 1):
            s = g[i, j]
            for k in range(j):
                s -= out[i, k] * out[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                out[i, i] = np.sqrt(s)
            else:
                out[i, j] = s / out[j, j]
        for j in range(i + 1, m):
            out[i, j] = 0.0
    return True


@_JIT
def _chol_solve(c, b, out):
    """Solve (C Cᵀ) y = b for lower-triangular C."""
    m = c.shape[0]
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= c[i, k] * out[k]
        out[i] = s / c[i, i]
    for i in range(m - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, m):
            s -= c[k, i] * out[k]
        out[i] = s / c[i, i]


@_JIT
def min_norm_solve(a, b, xi, use_xi, thresh, out):
    """v = Aᵀ(AAᵀ)⁻¹b (+ (I − Aᵀ(AAᵀ)⁻¹A) ξ) into ``out``; False when a pivot is too small.

    A (m, n) with m ≤ n.  The Cholesky factor of A Aᵀ is taken with rows in priority order,
    so its pivot k² is the squared distance of row k from the span of the rows above it;
    every pivot must exceed ``thresh`` × its row's squared norm, else the caller falls back
    to the task-priority recursion.  One step of iterative refinement follows.
    """
    m, n = a.shape
    g = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for k in range(n):
                s += a[i, k] * a[j, k]
            g[i, j] = s
            g[j, i] = s
    c = np.empty((m, m))
    if not _cholesky_lower(g, c):
        return False
    for i in range(m):
        if c[i, i] * c[i, i] <= thresh * g[i, i]:
            return False
    y = np.empty(m)
    _chol_solve(c, b, y)
    for k in range(n):
        s = 0.0
        for i in range(m):
            s += a[i, k] * y[i]
        out[k] = s
    # refinement: r = b − A v
    r = np.empty(m)
    for i in range(m):
        s = b[i]
        for k in range(n):
            s -= a[i, k] * out[k]
        r[i] = s
    _chol_solve(c, r, y)
    for k in range(n):
        s = 0.0
        for i in range(m):
            s += a[i, k] * y[i]
        out[k] += s
    if use_xi:
        for i in range(m):
            s = 0.0
            for k in range(n):
                s += a[i, k] * xi[k]
            r[i] = s
        _chol_solve(c, r, y)
        for k in range(n):
            s = xi[k]
            for i in range(m):
                s -= a[i, k] * y[i]
            out[k] += s
    return True


@_JIT
def clip_in_place(tau, limit):
    """Clip τ to ±limit in place; True when any entry was outside."""
    clipped = False
    for i in range(tau.shape[0]):
        if tau[i] > limit[i]:
            tau[i] = limit[i]
            clipped = True
        elif tau[i] < -limit[i]:
            tau[i] = -limit[i]
            clipped = True
    return clipped


@_JIT
def _dmp_forcing(s, alpha_z, negw, cen, weff, shift, lp, out):
    """The forcing term τ² A f(z) (its ``num z / den``) at phase time s, into out (n,);
    lp (n_basis,) is scratch.  It depends on the phase only, not on the state."""
    z = np.exp(-alpha_z * s)
    nb = cen.shape[0]
    n = out.shape[0]
    top = -np.inf
    for i in range(nb):
        dz = z - cen[i]
        lp[i] = negw[i] * dz * dz
        if lp[i] > top:
            top = lp[i]
    if not shift:
        top = 0.0
    den = 0.0
    for i in range(nb):
        lp[i] = np.exp(lp[i] - top)
        den += lp[i] * weff[i, n]
    for d in range(n):
        num = 0.0
        for i in range(nb):
            num += lp[i] * weff[i, d]
        out[d] = num * z / den


@_JIT
def _dmp_accel(s, x, xd, alpha_z, c1, c2, kk, dd, forcing, out_acc):
    """ẍ of the goal-velocity DMP at phase time s given its forcing term there."""
    om = 1.0 - np.exp(-alpha_z * s)
    for d in range(x.shape[0]):
        out_acc[d] = om * (c1[d] + (s - 1.0) * c2[d]) - om * (kk * x[d] + dd * xd[d]) + forcing[d]


@_JIT
def _dmp_rhs(s, x, xd, alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, out_acc):
    """ẍ of the goal-velocity DMP at phase time s (see ``prioctl.dmp``), into out_acc."""
    f = np.empty(x.shape[0])
    _dmp_forcing(s, alpha_z, negw, cen, weff, shift, np.empty(cen.shape[0]), f)
    _dmp_accel(s, x, xd, alpha_z, c1, c2, kk, dd, f, out_acc)


@_JIT
def dmp_rk4_steps(
    y, k1, s0, tau, h, nsub, alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, y_out, k_out
):
    """``nsub`` classic RK4 steps of size h of Y' = [ẋ; ẍ(s, x, ẋ)], phase time advancing
    at ds/dt = τ; y, k1 are (2, n) [x; ẋ] and its derivative at the start.  Returns the end s.
    The same arithmetic as ``DMPRunner`` with NumPy (tests hold them equal).  The forcing
    term depends on the phase only: it is evaluated once at each substep's midpoint (for
    k₂ and k₃) and once at its end (for k₄ and the next k₁).  y_out, k_out may be y, k1.
    """
    n = y.shape[1]
    nb = cen.shape[0]
    w = np.empty(14 * n + nb)  # one scratch allocation
    x, v, kx1, kv1 = w[0:n], w[n : 2 * n], w[2 * n : 3 * n], w[3 * n : 4 * n]
    xt, vt, kv2, kv3 = w[4 * n : 5 * n], w[5 * n : 6 * n], w[6 * n : 7 * n], w[7 * n : 8 * n]
    kv4, fm, fe, kx2 = w[8 * n : 9 * n], w[9 * n : 10 * n], w[10 * n : 11 * n], w[11 * n : 12 * n]
    kx3, kx4, lp = w[12 * n : 13 * n], w[13 * n : 14 * n], w[14 * n :]
    for d in range(n):
        x[d] = y[0, d]
        v[d] = y[1, d]
        kx1[d] = k1[0, d]
        kv1[d] = k1[1, d]
    s = s0
    for _ in range(nsub):
        sm = s + 0.5 * tau * h
        se = s + tau * h
        _dmp_forcing(sm, alpha_z, negw, cen, weff, shift, lp, fm)
        _dmp_forcing(se, alpha_z, negw, cen, weff, shift, lp, fe)
        for d in range(n):
            xt[d] = x[d] + 0.5 * h * kx1[d]
            vt[d] = v[d] + 0.5 * h * kv1[d]
            kx2[d] = vt[d]
        _dmp_accel(sm, xt, vt, alpha_z, c1, c2, kk, dd, fm, kv2)
        for d in range(n):
            xt[d] = x[d] + 0.5 * h * kx2[d]
            vt[d] = v[d] + 0.5 * h * kv2[d]
            kx3[d] = vt[d]
        _dmp_accel(sm, xt, vt, alpha_z, c1, c2, kk, dd, fm, kv3)
        for d in range(n):
            xt[d] = x[d] + h * kx3[d]
            vt[d] = v[d] + h * kv3[d]
            kx4[d] = vt[d]
        _dmp_accel(se, xt, vt, alpha_z, c1, c2, kk, dd, fe, kv4)
        for d in range(n):
            x[d] = x[d] + (h / 6.0) * (kx1[d] + 2.0 * (kx2[d] + kx3[d]) + kx4[d])
            v[d] = v[d] + (h / 6.0) * (kv1[d] + 2.0 * (kv2[d] + kv3[d]) + kv4[d])
        s = se
        for d in range(n):
            kx1[d] = v[d]
        _dmp_accel(s, x, v, alpha_z, c1, c2, kk, dd, fe, kv1)
    for d in range(n):
        y_out[0, d] = x[d]
        y_out[1, d] = v[d]
        k_out[0, d] = kx1[d]
        k_out[1, d] = kv1[d]
    return s


@_JIT
def _rot(r, x0, x1, x2, i):
    """Row i of R x for a 3×3 R, summed in the order Eigen evaluates Pinocchio's products
    (rows 0 and 1 as one SSE2 packet, left to right; row 2 alone, right pair first), so that
    the result is Pinocchio's to the bit."""
    if i < 2:
        return (r[i, 0] * x0 + r[i, 1] * x1) + r[i, 2] * x2
    return r[i, 0] * x0 + (r[i, 1] * x1 + r[i, 2] * x2)


@_JIT
def site_rows_from_joint(rot, trans, vel, acc, jac_world, consts, rows, out):
    """Task rows of a site straight from Pinocchio's joint data (in place into ``out``).

    Inputs are views of the Pinocchio data after ``forwardKinematics(q, q̇, 0)`` and
    ``computeJointJacobians``: the parent joint's placement ``rot`` (3, 3), ``trans`` (3,),
    its velocity ``vel`` and acceleration ``acc`` (6,) [linear; angular] in the joint frame,
    and the world joint Jacobians ``jac_world`` (6, nv).  ``consts`` is the site's placement
    in the joint (rotation row-major (9,), translation (3,)) followed by the (nv,) support
    mask (1.0 where the column moves the site).  ``out`` (3M + M nv,) receives
    [x; ẋ; J̇q̇; J row-major] of the ``rows`` (see :func:`site_task_rows`).

    The frame quantities are Pinocchio's ``updateFramePlacement``, ``getFrameVelocity``,
    ``getFrameJacobian`` and ``getFrameClassicalAcceleration`` (LOCAL_WORLD_ALIGNED), the
    same formulas in the same order (``pinocchio/src/algorithm/frames.hxx``,
    ``jacobian.hxx``); the tests hold them to Pinocchio's own calls.
    """
    nv = jac_world.shape[1]
    m = rows.shape[0]
    tp0, tp1, tp2 = consts[9], consts[10], consts[11]
    pose = np.empty((4, 4))
    for j in range(3):  # oMf = oMi * placement: R Rp, t + R tp
        for i in range(3):
            pose[i, j] = _rot(rot, consts[j], consts[3 + j], consts[6 + j], i)
    for i in range(3):
        pose[i, 3] = trans[i] + _rot(rot, tp0, tp1, tp2, i)
    # LOCAL_WORLD_ALIGNED velocity: R (v + ω × tp), R ω
    w0, w1, w2 = vel[3], vel[4], vel[5]
    l0 = vel[0] + (w1 * tp2 - w2 * tp1)
    l1 = vel[1] + (w2 * tp0 - w0 * tp2)
    l2 = vel[2] + (w0 * tp1 - w1 * tp0)
    b0, b1, b2 = acc[3], acc[4], acc[5]
    m0 = acc[0] + (b1 * tp2 - b2 * tp1)
    m1 = acc[1] + (b2 * tp0 - b0 * tp2)
    m2 = acc[2] + (b0 * tp1 - b1 * tp0)
    v_f = np.empty(6)
    a_f = np.empty(6)
    for i in range(3):
        v_f[i] = _rot(rot, l0, l1, l2, i)
        v_f[3 + i] = _rot(rot, w0, w1, w2, i)
        a_f[i] = _rot(rot, m0, m1, m2, i)
        a_f[3 + i] = _rot(rot, b0, b1, b2, i)
    # classical acceleration: linear += ω × v
    a_f[0] += v_f[4] * v_f[2] - v_f[5] * v_f[1]
    a_f[1] += v_f[5] * v_f[0] - v_f[3] * v_f[2]
    a_f[2] += v_f[3] * v_f[1] - v_f[4] * v_f[0]
    # LOCAL_WORLD_ALIGNED Jacobian: J_lin − p × J_ω on the supporting columns, 0 elsewhere
    p0, p1, p2 = pose[0, 3], pose[1, 3], pose[2, 3]
    j_f = np.empty((6, nv))
    for c in range(nv):
        if consts[12 + c] != 0.0:
            o0, o1, o2 = jac_world[3, c], jac_world[4, c], jac_world[5, c]
            j_f[0, c] = jac_world[0, c] - (p1 * o2 - p2 * o1)
            j_f[1, c] = jac_world[1, c] - (p2 * o0 - p0 * o2)
            j_f[2, c] = jac_world[2, c] - (p0 * o1 - p1 * o0)
            j_f[3, c] = o0
            j_f[4, c] = o1
            j_f[5, c] = o2
        else:
            for r in range(6):
                j_f[r, c] = 0.0
    site_task_rows(
        pose,
        v_f,
        j_f,
        a_f,
        rows,
        out[:m],
        out[m : 2 * m],
        out[3 * m : 3 * m + m * nv].reshape((m, nv)),
        out[2 * m : 3 * m],
    )


@_JIT
def teacher_tick(jac, drift, gains, thresh, out, q, qd, xdd, xi, use_xi):
    """u₀ and the teacher's u for one tick, when the stacked fast path is exact.

    ``jac`` (M, nv) and ``drift`` (M,) are the stacked task rows, ``xdd`` the desired task
    accelerations (M,), ``gains`` [q₀; K_P; K_D] (3 nv,).  Writes ``out`` = [u₀; u]
    (2 nv,): u₀ = −K_D q̇ − K_P (q − q₀) and u = u₀ + v, v from :func:`min_norm_solve` on
    b = (ẍ − J̇q̇) − J u₀ — the arithmetic of ``nullspace_control`` and of
    ``PrioritizedTeacher.solve_stacked`` (identity metric), J u₀ by the same BLAS call as
    NumPy's ``@``.  Returns False when the fast path does not apply (u₀ is written anyway;
    the caller falls back to the recursion).
    """
    nv = q.shape[0]
    m = xdd.shape[0]
    for i in range(nv):
        out[i] = -gains[2 * nv + i] * qd[i] - gains[nv + i] * (q[i] - gains[i])
    if m == 0 or m > nv:
        return False
    u0 = np.empty(nv)
    for i in range(nv):
        u0[i] = out[i]
    ju = np.dot(np.ascontiguousarray(jac), u0)
    b = np.empty(m)
    for i in range(m):
        b[i] = (xdd[i] - drift[i]) - ju[i]
    v = np.empty(nv)
    if not min_norm_solve(jac, b, xi, use_xi, thresh, v):
        return False
    for i in range(nv):
        out[nv + i] = u0[i] + v[i]
    return True


@_JIT
def clip_to_ctrl(tau, limit, ctrl, index, out):
    """``out`` = τ clipped to ±limit, also written to ``ctrl[index]``; True when clipped."""
    clipped = False
    for i in range(tau.shape[0]):
        t = tau[i]
        if t > limit[i]:
            t = limit[i]
            clipped = True
        elif t < -limit[i]:
            t = -limit[i]
            clipped = True
        out[i] = t
        ctrl[index[i]] = t
    return clipped


# -- one control loop's buffers in one array (fewer arguments per call: each array argument
# costs the dispatcher ~0.1 µs, a tenth of a kernel's own work here) --------------------------
#
# buf = [m, nv, thresh | site consts (12 + nv) | rows (m) | gains (3 nv) | torque limit (nv)
#        | actuator index (nv) | task rows [x; ẋ; J̇q̇; J] (m (3 + nv)) | [u₀; u] (2 nv)]
# (the integers are stored as floats, exactly).


@_JIT
def loop_offsets(buf):
    """Start of each block of a loop buffer (see the layout above)."""
    m = int(buf[0])
    nv = int(buf[1])
    consts = 3
    rows = consts + 12 + nv
    gains = rows + m
    limit = gains + 3 * nv
    index = limit + nv
    ws = index + nv
    out = ws + m * (3 + nv)
    return m, nv, consts, rows, gains, limit, index, ws, out


@_JIT
def loop_rows(rot, trans, vel, acc, jac_world, buf):
    """:func:`site_rows_from_joint` with the constants and the output in the loop buffer."""
    m, nv, c, r, _, _, _, w, _ = loop_offsets(buf)
    rows = np.empty(m, dtype=np.int64)
    for k in range(m):
        rows[k] = int(buf[r + k])
    site_rows_from_joint(
        rot, trans, vel, acc, jac_world, buf[c : c + 12 + nv], rows, buf[w : w + m * (3 + nv)]
    )


@_JIT
def loop_solve(buf, q, qd, xdd, xi, use_xi):
    """:func:`teacher_tick` on the loop buffer's task rows, into its [u₀; u]."""
    m, nv, _, _, g, _, _, w, o = loop_offsets(buf)
    return teacher_tick(
        buf[w + 3 * m : w + 3 * m + m * nv].reshape((m, nv)),
        buf[w + 2 * m : w + 3 * m],
        buf[g : g + 3 * nv],
        buf[2],
        buf[o : o + 2 * nv],
        q,
        qd,
        xdd,
        xi,
        use_xi,
    )


@_JIT
def loop_clip(tau, buf, ctrl):
    """Clip τ in place to the loop buffer's limits and write it to ``ctrl`` at its actuator
    indices (:func:`clip_to_ctrl`); True when clipped."""
    _, nv, _, _, _, lim, idx, _, _ = loop_offsets(buf)
    clipped = False
    for i in range(nv):
        t = tau[i]
        limit = buf[lim + i]
        if t > limit:
            t = limit
            clipped = True
        elif t < -limit:
            t = -limit
            clipped = True
        tau[i] = t
        ctrl[int(buf[idx + i])] = t
    return clipped


# -- the ball's Kalman filter (prioctl.kalman) --------------------------------------------------


@_JIT
def kalman_update(x, p2, z, dt, r2, qa, g, gate2):
    """One predict + update of the ballistic filter with P = P₂ ⊗ I₃, in place.

    x (6,) [p; v], p2 (2, 2), z (3,) the observed position, dt the time since the last
    update [s], r2 = σ², qa the white-acceleration density squared, g gravity, gate2 the
    squared Mahalanobis gate.  Returns True when the innovation is outside the gate (then
    x and p2 hold the prediction only and the caller restarts the filter).
    """
    # predict: x ← F x − g (½ dt², dt) e_z,  P₂ ← F₂ P₂ F₂ᵀ + Q₂
    for i in range(3):
        x[i] = x[i] + dt * x[3 + i]
    x[2] -= 0.5 * g * dt * dt
    x[5] -= g * dt
    a00 = p2[0, 0] + dt * p2[1, 0]
    a01 = p2[0, 1] + dt * p2[1, 1]
    a10 = p2[1, 0]
    a11 = p2[1, 1]
    p2[0, 0] = a00 + dt * a01 + qa * (dt * dt * dt / 3.0)
    p2[0, 1] = a01 + qa * (dt * dt / 2.0)
    p2[1, 0] = a10 + dt * a11 + qa * (dt * dt / 2.0)
    p2[1, 1] = a11 + qa * dt
    # update: S = s I₃, K = (P₂[:, 0] / s) ⊗ I₃
    s = p2[0, 0] + r2
    e0 = z[0] - x[0]
    e1 = z[1] - x[1]
    e2 = z[2] - x[2]
    if (e0 * e0 + e1 * e1 + e2 * e2) / s > gate2:
        return True
    k0 = p2[0, 0] / s
    k1 = p2[1, 0] / s
    x[0] += k0 * e0
    x[1] += k0 * e1
    x[2] += k0 * e2
    x[3] += k1 * e0
    x[4] += k1 * e1
    x[5] += k1 * e2
    b00, b01 = p2[0, 0], p2[0, 1]
    p2[0, 0] = b00 - k0 * b00
    p2[0, 1] = b01 - k0 * b01
    p2[1, 0] = p2[1, 0] - k1 * b00
    p2[1, 1] = p2[1, 1] - k1 * b01
    return False


# -- the DMP's goal change (prioctl.dmp.DMPRunner.set_goal) --------------------------------------


@_JIT
def dmp_set_goal(
    weights, amp_ref, y0, g, gd, tau, alpha_g, beta_g, y, s, alpha_z, negw, cen, shift,
    weff, c1, c2, amp, k,
):  # fmt: skip
    """The coefficients of Y' = M Y + B after a goal change, and Y' at the current state.

    Writes the amplitude A = (g − y₀)/a_ref (1 where a_ref = 0), weff = [τ² A w, 1]
    (n_basis, n + 1), c1 = k g + d ġ, c2 = (k/τ) ġ and k = [ẋ; ẍ(s, x, ẋ)] (2, n), with
    k = τ² α_g β_g and d = τ α_g, which it returns — the arithmetic of ``DMPRunner.set_goal``.
    """
    n = g.shape[0]
    nb = weights.shape[0]
    t2 = tau * tau
    kk = t2 * alpha_g * beta_g
    dd = tau * alpha_g
    for d in range(n):
        if amp_ref[d] != 0.0:
            amp[d] = (g[d] - y0[d]) / amp_ref[d]
        else:
            amp[d] = 1.0
        c1[d] = kk * g[d] + dd * gd[d]
        c2[d] = (kk / tau) * gd[d]
    for i in range(nb):
        for d in range(n):
            weff[i, d] = weights[i, d] * (t2 * amp[d])
        weff[i, n] = 1.0
    for d in range(n):
        k[0, d] = y[1, d]
    _dmp_rhs(s, y[0], y[1], alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, k[1])
    return kk, dd


# -- one ball-bouncing episode's tick (prioctl.sim.bouncing, the fast path) --------------------


@_JIT
def tick_desired(buf, y, kdmp, kp, kd, xdd, index, v, q, qd):
    """ẍ = ẍ_dmp + K_P (x_dmp − x) + K_D (ẋ_dmp − ẋ) at the task rows of a loop buffer
    (``DMPRunner.desired_acceleration``'s arithmetic), into ``xdd`` (M,); and a law's
    stacked input v = [ẍ[index]; q̇; q; 1] (``PrioritizedLaw.control_vector``'s, ẍ in the
    law's order of the primitives)."""
    m, nv, _, _, _, _, _, w, _ = loop_offsets(buf)
    for i in range(m):
        xdd[i] = kdmp[1, i] + kp[i] * (y[0, i] - buf[w + i]) + kd[i] * (y[1, i] - buf[w + m + i])
    n = index.shape[0]
    if n == 0:
        return
    for i in range(n):
        v[i] = xdd[index[i]]
    for j in range(nv):
        v[n + j] = qd[j]
        v[n + nv + j] = q[j]
    v[n + 2 * nv] = 1.0


@_JIT
def tick_check(buf, u, xdd, lo, hi, sq):
    """The command guard and the closed-loop task error of one tick.

    Returns False when u is not within [lo, hi] on every joint (NaN included: the test of
    ``PrioritizedLaw.in_range``; lo, hi of length 0: no test), and then adds nothing; else
    adds (J u + J̇q̇ − ẍ)² to
    ``sq[0]`` and ẍ² to ``sq[1]`` per task component (M,).
    """
    m, nv, _, _, _, _, _, w, _ = loop_offsets(buf)
    for j in range(lo.shape[0]):  # empty bounds: no guard (the teacher has none)
        if not (u[j] >= lo[j] and u[j] <= hi[j]):
            return False
    jac = w + 3 * m
    for i in range(m):
        s = 0.0
        for j in range(nv):
            s += buf[jac + i * nv + j] * u[j]
        e = s + buf[w + 2 * m + i] - xdd[i]
        sq[0, i] += e * e
        sq[1, i] += xdd[i] * xdd[i]
    return True


@_JIT
def tick_send(buf, u, xdd, lo, hi, sq, tau, ctrl):
    """:func:`tick_check`, then the computed torque τ clipped in place and written to
    ``ctrl`` (:func:`loop_clip`).  Returns -1 when the guard refused u (nothing written),
    1 when τ was clipped, 0 when not."""
    if not tick_check(buf, u, xdd, lo, hi, sq):
        return -1
    return 1 if loop_clip(tau, buf, ctrl) else 0


@_JIT
def sense_joints(q, qd, step, use_step, use_filter, a, b, dt, prev_q, prev_rate, out_q, out_qd):
    """One control period of :class:`~prioctl.sim.sensing.JointSensor` (in place): the
    encoder's q̂ = Δ·round(q/Δ) (``use_step``), the backward difference r and the bilinear
    low-pass v̂ = a v̂ + b (r + r_prev) (``use_filter``; else v̂ = q̇).  The arithmetic of
    ``JointSensor.update_reference``, in its order."""
    for i in range(q.shape[0]):
        if use_step:
            s = step[i]
            m = np.round(q[i] / s) * s
        else:
            m = q[i]
        out_q[i] = m
        if use_filter:
            r = (m - prev_q[i]) / dt
            out_qd[i] = out_qd[i] * a + (prev_rate[i] + r) * b
            prev_rate[i] = r
        else:
            out_qd[i] = qd[i]
        prev_q[i] = m
