"""Compiled kernels of the control-loop hot path (numba).

The 500 Hz loop runs in Python; each of these replaces a dozen small NumPy calls whose
per-call overhead, not their arithmetic, dominated the tick.  Each has a plain-NumPy
reference that the tests hold it equal to:

- :func:`site_task_rows`  ↔ ``SiteQuantities.from_kinematics`` + ``TaskStack.evaluate``
- :func:`min_norm_solve`  ↔ ``PrioritizedTeacher._recursive`` (when no task is in conflict)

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
def _dmp_rhs(s, x, xd, alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, out_acc):
    """ẍ of the goal-velocity DMP at phase time s (see ``prioctl.dmp``), into out_acc."""
    z = np.exp(-alpha_z * s)
    nb = cen.shape[0]
    n = x.shape[0]
    lp = np.empty(nb)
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
    om = 1.0 - z
    for d in range(n):
        num = 0.0
        for i in range(nb):
            num += lp[i] * weff[i, d]
        out_acc[d] = (
            om * (c1[d] + (s - 1.0) * c2[d]) - om * (kk * x[d] + dd * xd[d]) + num * z / den
        )


@_JIT
def dmp_rk4_steps(
    y, k1, s0, tau, h, nsub, alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, y_out, k_out
):
    """``nsub`` classic RK4 steps of size h of Y' = [ẋ; ẍ(s, x, ẋ)], phase time advancing
    at ds/dt = τ; y, k1 are (2, n) [x; ẋ] and its derivative at the start.  Returns the end s.
    The same arithmetic as ``DMPRunner`` with NumPy (tests hold them equal)."""
    n = y.shape[1]
    x = y[0].copy()
    v = y[1].copy()
    kx1 = k1[0].copy()
    kv1 = k1[1].copy()
    xt = np.empty(n)
    vt = np.empty(n)
    kv2 = np.empty(n)
    kv3 = np.empty(n)
    kv4 = np.empty(n)
    s = s0
    for _ in range(nsub):
        sm = s + 0.5 * tau * h
        se = s + tau * h
        for d in range(n):
            xt[d] = x[d] + 0.5 * h * kx1[d]
            vt[d] = v[d] + 0.5 * h * kv1[d]
        kx2 = vt.copy()
        _dmp_rhs(sm, xt, vt, alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, kv2)
        for d in range(n):
            xt[d] = x[d] + 0.5 * h * kx2[d]
            vt[d] = v[d] + 0.5 * h * kv2[d]
        kx3 = vt.copy()
        _dmp_rhs(sm, xt, vt, alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, kv3)
        for d in range(n):
            xt[d] = x[d] + h * kx3[d]
            vt[d] = v[d] + h * kv3[d]
        kx4 = vt.copy()
        _dmp_rhs(se, xt, vt, alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, kv4)
        for d in range(n):
            x[d] = x[d] + (h / 6.0) * (kx1[d] + 2.0 * (kx2[d] + kx3[d]) + kx4[d])
            v[d] = v[d] + (h / 6.0) * (kv1[d] + 2.0 * (kv2[d] + kv3[d]) + kv4[d])
        s = se
        for d in range(n):
            kx1[d] = v[d]
        _dmp_rhs(s, x, v, alpha_z, negw, cen, weff, c1, c2, kk, dd, shift, kv1)
    for d in range(n):
        y_out[0, d] = x[d]
        y_out[1, d] = v[d]
        k_out[0, d] = kx1[d]
        k_out[1, d] = kv1[d]
    return s
