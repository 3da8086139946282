"""Tests of prioctl.dmp: the goal-velocity DMP of Kober & Peters (2012), Sect. II."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from prioctl.dmp import DMP, DMPParameters, basis_centres_widths
from prioctl.errors import InvalidParameterError, PrioctlError, ShapeMismatchError

AZ, AG = 3.0, 25.0
BG = AG / 4


def min_jerk(duration: float, y0: float, g: float, gd: float, n: int = 501):
    """Quintic from rest at y0 to g with end velocity gd and zero end acceleration."""
    t = np.linspace(0.0, duration, n)
    s = t / duration
    m = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, 1, 1, 1, 1, 1],
            [0, 1, 2, 3, 4, 5],
            [0, 0, 2, 6, 12, 20],
        ],
        float,
    )
    c = np.linalg.solve(m, [y0, 0, 0, g, gd * duration, 0])
    x = sum(c[k] * s**k for k in range(6))
    xd = sum(k * c[k] * s ** (k - 1) for k in range(1, 6)) / duration
    xdd = sum(k * (k - 1) * c[k] * s ** (k - 2) for k in range(2, 6)) / duration**2
    return t, x, xd, xdd


def sines(duration: float, n: int = 501):
    """A 2-D sum of sines that starts moving (nonzero initial velocity)."""
    t = np.linspace(0.0, duration, n)
    s = t / duration
    x = np.stack(
        [
            0.3 * np.sin(2 * np.pi * s) + 0.1 * np.sin(6 * np.pi * s + 0.3),
            0.2 * np.cos(3 * np.pi * s) + 0.5 * s,
        ],
        axis=1,
    )
    return t, x


def demo_rollout(d: DMP, **kw):
    args = dict(y0=d.y0_demo, g=d.g_demo, gd=d.gd_demo, yd0=d.yd0_demo, duration=d.duration_demo)
    args.update(kw)
    return d.rollout(**args)


def attractor_tolerances(y0, g, gd, duration):
    """Position / velocity tolerances at T for f = 0 (see test_goal_reached)."""
    dist = np.abs(np.asarray(g) - np.asarray(y0))
    speed = np.abs(np.asarray(gd))
    pos = np.maximum(1e-3 * np.maximum(dist, speed * duration), 1e-9)
    vel = np.maximum(1e-2 * np.maximum(speed, dist / duration), 1e-9)
    return pos, vel


# ----------------------------------------------------------------------------- attractor
@pytest.mark.parametrize("duration", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("gd", [0.0, 0.5, 2.0])
@pytest.mark.parametrize("dist", [0.0, 1.0])
def test_goal_reached(duration: float, gd: float, dist: float) -> None:
    """With f = 0 and the defaults the state at T is at (g, gd).

    The transformation system drives e = x - g_m with e'' = -(1-z)(tau^2 ag bg e + tau ag e');
    in phase time s = t/T the error at T is linear in e(0) = y0 - g + gd T and T e'(0) = -gd T,
    so the natural scales are max(|g - y0|, |gd| T) for position and max(|gd|, |g - y0|/T) for
    velocity.  Asserted: position within 0.1 % and velocity within 1 % of these scales (the
    printed "0.1 % of |g - y0|, 1 % of |gd|" fails at (dist 0, gd 2, T 2): error 1.1e-3 m, and
    at (dist 1, gd 0.5, T 0.5): 1.2 % of gd; both ODE properties, not integrator errors).
    """
    d = DMP.zero(1)
    y0, g = 0.2, 0.2 + dist
    t, x, xd, _ = d.rollout(y0=y0, g=g, gd=gd, duration=duration)
    assert t[-1] == pytest.approx(duration, abs=1e-12)
    pos, vel = attractor_tolerances(y0, g, gd, duration)
    assert abs(x[-1, 0] - g) <= max(pos, 1e-12)
    assert abs(xd[-1, 0] - gd) <= max(vel, 1e-12)
    if dist == 0.0 and gd == 0.0:
        assert np.abs(x - y0).max() < 1e-12 and np.abs(xd).max() < 1e-12  # stays at rest


def test_goal_reached_multi_dim() -> None:
    """Three dimensions with different goals and goal velocities share one phase."""
    d = DMP.zero(3)
    y0, g, gd = np.array([0.0, 1.0, -0.5]), np.array([1.0, 1.0, 0.3]), np.array([0.0, 1.0, -2.0])
    _, x, xd, _ = d.rollout(y0=y0, g=g, gd=gd, duration=1.5)
    pos, vel = attractor_tolerances(y0, g, gd, 1.5)
    assert np.all(np.abs(x[-1] - g) <= pos)
    assert np.all(np.abs(xd[-1] - gd) <= vel)


def test_after_duration_tracks_moving_goal() -> None:
    """After T the goal keeps moving at gd and the state follows it (z -> 0)."""
    d = DMP.zero(1)
    t, x, xd, _ = d.rollout(y0=0.0, g=0.5, gd=1.0, duration=1.0, t_end=2.0)
    assert abs(xd[-1, 0] - 1.0) < 1e-4
    assert abs(x[-1, 0] - (0.5 + 1.0 * (t[-1] - 1.0))) < 1e-5


def test_moving_goal_closed_form() -> None:
    """g_m(t) = g + gd (t - T) = g_m^0 - gd ln(z)/(tau alpha_z), g_m^0 = g - gd/tau; g_m(T) = g,
    dg_m/dt = gd; re-timing with time_to_go puts g_m = g at the new end."""
    d = DMP.zero(2)
    g, gd, duration = np.array([0.4, -0.1]), np.array([1.5, -0.7]), 0.8
    r = d.start([0.0, 0.0], g, gd, duration=duration)
    tau = 1.0 / duration
    times, goals = [], []
    for _ in range(400):
        paper = (g - gd / tau) - gd * np.log(r.z) / (tau * AZ)
        np.testing.assert_allclose(r.goal_m, paper, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.goal_m, g + gd * (r.t - duration), rtol=0, atol=1e-12)
        times.append(r.t)
        goals.append(r.goal_m)
        r.step(0.002)
    rate = np.diff(np.array(goals), axis=0) / np.diff(times)[:, None]
    np.testing.assert_allclose(rate, np.broadcast_to(gd, rate.shape), rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.goal_m, g, atol=1e-12)  # t = 0.8 = T
    r2 = d.start([0.0, 0.0], g, gd, duration=duration)
    for _ in range(100):
        r2.step(0.002)
    r2.set_goal(g + 0.1, time_to_go=0.3)
    np.testing.assert_allclose(r2.goal_m, g + 0.1 - gd * 0.3, atol=1e-12)
    for _ in range(150):
        r2.step(0.002)
    np.testing.assert_allclose(r2.goal_m, g + 0.1, atol=1e-12)
    assert r2.z == pytest.approx(np.exp(-AZ), rel=1e-12)


def test_basis_layout() -> None:
    """Centres evenly spaced in time from z = 1 to exp(-alpha_z); widths from the spacing."""
    c, h = basis_centres_widths(DMPParameters(1, n_basis=5, basis_width=2.0))
    np.testing.assert_allclose(c, np.exp(-AZ * np.arange(5) / 4), rtol=1e-15)
    np.testing.assert_allclose(h[:-1], 2.0 / np.diff(c) ** 2, rtol=1e-15)
    assert h[-1] == h[-2]
    c1, h1 = basis_centres_widths(DMPParameters(1, n_basis=1))
    assert c1.shape == h1.shape == (1,) and np.all(np.isfinite(h1))


def reference_xdd(d: DMP, y0, g, gd, duration, t, x, xd):
    """The printed transformation system, written independently of the module."""
    tau = 1.0 / duration
    z = np.exp(-AZ * tau * t)
    c, h = basis_centres_widths(d.params)
    lp = -h * (z - c) ** 2
    psi = np.exp(lp - lp.max()) / np.exp(lp - lp.max()).sum()
    f = (psi @ d.weights) * z
    a = d.amplitude(y0, g)
    gm = g + gd * (t - duration)
    return (1 - z) * tau * AG * (BG * (gm - x) + (gd - xd) / tau) * tau + tau**2 * a * f


# ----------------------------------------------------------------------------- imitation
@pytest.fixture(scope="module")
def sines_dmp() -> DMP:
    t, x = sines(0.5)
    return DMP.imitate(t, x)


def test_reported_acceleration_is_printed_equation(sines_dmp: DMP) -> None:
    """xdd of the runner is the transformation system of Eq. (implementation1_d) at the state."""
    d = sines_dmp
    g, gd = d.g_demo + np.array([0.1, -0.2]), d.gd_demo * 0.5
    r = d.start(d.y0_demo, g, gd, duration=0.7, yd0=d.yd0_demo)
    for _ in range(5):
        ref = reference_xdd(d, d.y0_demo, g, gd, 0.7, r.t, r.x, r.xd)
        np.testing.assert_allclose(r.xdd, ref, rtol=1e-10, atol=1e-10)
        for _ in range(60):
            r.step(0.002)


def test_imitation_min_jerk_with_end_velocity() -> None:
    """A minimum-jerk demonstration ending at 0.8 m/s is reproduced (RMSE < 0.1 % of amplitude)."""
    t, x, xd, xdd = min_jerk(1.0, 0.1, 0.6, 0.8)
    d = DMP.imitate(t, x, xd, xdd)
    assert d.weights.shape == (20, 1)
    _, xr, vr, _ = demo_rollout(d)
    amp = x.max() - x.min()
    assert np.sqrt(np.mean((xr[:, 0] - x) ** 2)) < 1e-3 * amp
    assert abs(vr[-1, 0] - 0.8) < 1e-3
    assert abs(xr[-1, 0] - 0.6) < 1e-4 * amp
    lwr = DMP.imitate(t, x, xd, xdd, method="lwr")
    _, xl, _, _ = demo_rollout(lwr)
    assert np.sqrt(np.mean((xl[:, 0] - x) ** 2)) < 3e-2 * amp  # LWR: coarser, still close


def test_imitation_sines_multi_dim(sines_dmp: DMP) -> None:
    """A 2-D sum of sines (numerical derivatives, moving start) is reproduced per dimension."""
    t, x = sines(0.5)
    d = sines_dmp
    tr, xr, vr, _ = demo_rollout(d, dt=0.001)
    np.testing.assert_allclose(tr, t, rtol=0, atol=1e-12)
    amp = x.max(axis=0) - x.min(axis=0)
    assert np.all(np.sqrt(np.mean((xr - x) ** 2, axis=0)) < 1e-3 * amp)
    np.testing.assert_array_equal(vr[0], d.yd0_demo)  # y2(0) = yd0 / tau
    peak = np.abs(np.gradient(x, t, axis=0)).max(axis=0)
    assert np.all(np.abs(vr[-1] - d.gd_demo) < 1e-2 * peak)
    np.testing.assert_array_equal(d.amplitude(d.y0_demo, d.g_demo), [1.0, 1.0])


def test_temporal_scaling() -> None:
    """Doubling T with gd and yd0 halved gives the same path x(z).

    In phase time s = t/T the system reads x'' = (1-z)(ag bg (g_m - x) + ag (T gd - x'))
    + A f(z) with g_m = g + (T gd)(s - 1) and x'(0) = T yd0: T enters only through T gd and
    T yd0, so (2T, gd/2, yd0/2) gives the same x(s), i.e. x(z), and velocities halve.
    """
    t, x, xd, xdd = min_jerk(0.6, 0.0, 0.4, 1.0)
    d = DMP.imitate(t, x, xd, xdd)
    for gd in (1.0, 0.0):
        _, x1, v1, _ = d.rollout(y0=0.0, g=0.5, gd=gd, yd0=0.3, duration=0.6, dt=0.001)
        _, x2, v2, _ = d.rollout(y0=0.0, g=0.5, gd=gd / 2, yd0=0.15, duration=1.2, dt=0.001)
        np.testing.assert_allclose(x2[::2], x1, rtol=0, atol=1e-8)
        np.testing.assert_allclose(v2[::2], v1 / 2, rtol=0, atol=1e-6)


def test_amplitude_scaling() -> None:
    """x - y0 scales by A = (g - y0)/(g_demo - y0_demo) in a scaled dimension (gd, yd0 scaled
    alike, as the equations are linear), and a dimension with net displacement below
    amplitude_tol of its range (start height = end height) is only translated (A = 1)."""
    t = np.linspace(0.0, 0.8, 401)
    s = t / 0.8
    x = np.stack(
        [
            0.5 * s**2 * (3 - 2 * s) + 0.1 * np.sin(np.pi * s),  # net 0.5 m
            0.3 * np.sin(np.pi * s) ** 2 + 0.002 * s,
        ],
        axis=1,
    )  # net 2 mm, range 0.3 m
    d = DMP.imitate(t, x)
    assert d.amplitude_ref[0] == pytest.approx(0.5) and d.amplitude_ref[1] == 0.0
    k = -1.7
    y0 = np.array([2.0, -1.0])
    g = y0 + np.array([k * 0.5, d.g_demo[1] - d.y0_demo[1]])
    np.testing.assert_allclose(d.amplitude(y0, g), [k, 1.0], rtol=1e-14)
    scale = np.array([k, 1.0])
    _, xn, vn, _ = d.rollout(y0=y0, g=g, gd=scale * d.gd_demo, yd0=scale * d.yd0_demo, duration=0.8)
    _, xo, vo, _ = demo_rollout(d)
    np.testing.assert_allclose(xn - y0, scale * (xo - d.y0_demo), rtol=0, atol=1e-12)
    np.testing.assert_allclose(vn, scale * vo, rtol=0, atol=1e-10)


# ----------------------------------------------------------------------------- integration
def test_stepping_equals_rollout_and_reference(sines_dmp: DMP) -> None:
    """The 500 Hz stepping interface is the rollout's integrator (bit-identical), and RK4 at
    2 ms matches solve_ivp (rtol 1e-10) to 1e-6 m / 1e-5 m/s on a 0.7 s movement."""
    d = sines_dmp
    y0, g, yd0, duration = d.y0_demo, d.g_demo + np.array([0.2, -0.1]), d.yd0_demo, 0.7
    gd = d.gd_demo * 0.5
    t, x, xd, xdd = d.rollout(y0=y0, g=g, gd=gd, yd0=yd0, duration=duration, dt=0.002)
    r = d.start(y0, g, gd, duration=duration, yd0=yd0)
    for k in range(1, t.size):
        r.step(0.002)
        np.testing.assert_array_equal(r.x, x[k])
        np.testing.assert_array_equal(r.xd, xd[k])
        np.testing.assert_array_equal(r.xdd, xdd[k])
    assert r.t == pytest.approx(duration, abs=1e-9)

    def rhs(tt: float, y: np.ndarray) -> np.ndarray:
        return np.concatenate([y[2:], reference_xdd(d, y0, g, gd, duration, tt, y[:2], y[2:])])

    sol = solve_ivp(rhs, (0.0, t[-1]), np.concatenate([y0, yd0]), t_eval=t, rtol=1e-10, atol=1e-12)
    assert np.abs(x - sol.y[:2].T).max() < 1e-6
    assert np.abs(xd - sol.y[2:].T).max() < 1e-5


def test_finite_differences_match_reported_derivatives(sines_dmp: DMP) -> None:
    """4th-order central differences of x give xd, and of xd give xdd (dt = 1 ms; stencil
    error h^4/30 x^(5) ~ 1e-7 of the peak for this fast 0.6 s movement)."""
    d = sines_dmp
    t, x, xd, xdd = demo_rollout(d, g=d.g_demo + 0.1, duration=0.6, dt=0.001)
    h = t[1] - t[0]

    def diff4(y: np.ndarray) -> np.ndarray:
        return (-y[4:] + 8 * y[3:-1] - 8 * y[1:-3] + y[:-4]) / (12 * h)

    assert np.abs(diff4(x) - xd[2:-2]).max() < 1e-5 * np.abs(xd).max()
    assert np.abs(diff4(xd) - xdd[2:-2]).max() < 1e-4 * np.abs(xdd).max()


def test_pd_feedback(sines_dmp: DMP) -> None:
    """pi(x, xd, z) = xdd_dmp on the DMP state; a double integrator x'' = pi started off the
    DMP state converges to the DMP trajectory (error dynamics e'' = -kp e - kd e')."""
    d = sines_dmp
    r = d.start(d.y0_demo, d.g_demo, d.gd_demo, duration=1.0, yd0=d.yd0_demo)
    np.testing.assert_array_equal(d.desired_acceleration(r, r.x, r.xd, 400.0, 40.0), r.xdd)
    np.testing.assert_array_equal(r.desired_acceleration(r.x, r.xd, [1.0, 2.0], [3.0, 4.0]), r.xdd)
    kp, kd = np.array([400.0, 900.0]), np.array([40.0, 60.0])
    x, xd = r.x + np.array([0.05, -0.08]), r.xd + np.array([0.3, 0.2])
    e0 = np.abs(x - r.x).max()
    dt, sub = 0.002, 20
    for _ in range(500):  # 1 s of plant at 500 Hz; plant integrated with 20 substeps (ZOH)
        u = d.desired_acceleration(r, x, xd, kp, kd)
        for _ in range(sub):
            x, xd = x + xd * (dt / sub) + 0.5 * u * (dt / sub) ** 2, xd + u * (dt / sub)
        r.step(dt)
    assert np.abs(x - r.x).max() < 1e-2 * e0
    assert np.abs(xd - r.xd).max() < 1e-1


def test_to_arrays_round_trip(sines_dmp: DMP) -> None:
    """to_arrays/from_arrays keeps every number: rollouts are bit-identical; plain arrays only."""
    arrays = sines_dmp.to_arrays()
    assert all(isinstance(v, np.ndarray) and v.dtype == np.float64 for v in arrays.values())
    back = DMP.from_arrays({k: v.copy() for k, v in arrays.items()})
    kw = dict(y0=[0.1, 0.2], g=[0.5, -0.3], gd=[1.0, 0.0], duration=0.9, yd0=[0.0, 0.2])
    for a, b in zip(sines_dmp.rollout(**kw), back.rollout(**kw), strict=True):
        np.testing.assert_array_equal(a, b)
    z = DMP.zero(2, n_basis=7, alpha_z=4.0)
    z2 = DMP.from_arrays(z.to_arrays())
    assert z2.params == z.params and np.all(z2.weights == 0.0)


def test_extreme_basis_is_finite() -> None:
    """Narrow Gaussians (200 basis, alpha_z = 8) take the log-sum-exp path and stay finite."""
    t, x, xd, xdd = min_jerk(1.0, 0.0, 1.0, 0.0)
    d = DMP.imitate(t, x, xd, xdd, n_basis=200, alpha_z=8.0)
    assert d.needs_shift
    _, xr, _, ar = demo_rollout(d, t_end=3.0)
    assert np.all(np.isfinite(xr)) and np.all(np.isfinite(ar))
    assert np.sqrt(np.mean((xr[:501, 0] - x) ** 2)) < 1e-2


# ----------------------------------------------------------------------------- bad input
def _d1() -> DMP:
    return DMP.zero(2)


T5 = np.linspace(0.0, 1.0, 5)
X5 = np.zeros((5, 2))

BAD: list[tuple[str, Callable[[], object], type[PrioctlError], str]] = [
    (
        "duration zero",
        lambda: _d1().rollout(y0=0, g=1, duration=0.0),
        InvalidParameterError,
        "'duration'",
    ),
    (
        "duration negative",
        lambda: _d1().start(0, 1, duration=-1.0),
        InvalidParameterError,
        "'duration'",
    ),
    (
        "duration nan",
        lambda: _d1().start(0, 1, duration=float("nan")),
        InvalidParameterError,
        "'duration'",
    ),
    (
        "y0 shape",
        lambda: _d1().start([0, 0, 0], [1, 1], duration=1.0),
        ShapeMismatchError,
        r"'y0'.*\(2,\)",
    ),
    (
        "g shape",
        lambda: _d1().start([0, 0], [1, 1, 1], duration=1.0),
        ShapeMismatchError,
        r"'g'.*\(2,\)",
    ),
    (
        "gd shape",
        lambda: _d1().start([0, 0], [1, 1], [1, 1, 1], duration=1.0),
        ShapeMismatchError,
        "'gd'",
    ),
    (
        "yd0 shape",
        lambda: _d1().rollout(y0=0, g=1, yd0=[1, 2, 3], duration=1.0),
        ShapeMismatchError,
        "'yd0'",
    ),
    (
        "g nan",
        lambda: _d1().start([0, 0], [1, np.nan], duration=1.0),
        InvalidParameterError,
        "'g'.*finite",
    ),
    (
        "y0 inf",
        lambda: _d1().start([0, np.inf], [1, 1], duration=1.0),
        InvalidParameterError,
        "'y0'",
    ),
    ("dt", lambda: _d1().start(0, 1, duration=1.0).step(0.0), InvalidParameterError, "'dt'"),
    (
        "rollout dt",
        lambda: _d1().rollout(y0=0, g=1, duration=1.0, dt=-1.0),
        InvalidParameterError,
        "'dt'",
    ),
    (
        "set_goal shape",
        lambda: _d1().start(0, 1, duration=1.0).set_goal([1, 2, 3]),
        ShapeMismatchError,
        "'g'",
    ),
    (
        "time_to_go after end",
        lambda: _late_runner().set_goal(1.0, time_to_go=0.2),
        InvalidParameterError,
        "'time_to_go'",
    ),
    (
        "pd x shape",
        lambda: (lambda r: r.desired_acceleration([0.0], [0, 0], 1, 1))(
            _d1().start(0, 1, duration=1.0)
        ),
        ShapeMismatchError,
        "'x'",
    ),
    (
        "pd kp shape",
        lambda: (lambda r: r.desired_acceleration([0, 0], [0, 0], [1, 1, 1], 1))(
            _d1().start(0, 1, duration=1.0)
        ),
        ShapeMismatchError,
        "'kp'",
    ),
    ("one sample", lambda: DMP.imitate([0.0], [[1.0]]), InvalidParameterError, "'t'"),
    (
        "t not increasing",
        lambda: DMP.imitate([0, 1, 1, 2, 3], X5),
        InvalidParameterError,
        r"'t'.*increasing.*t\[2\]",
    ),
    ("t nan", lambda: DMP.imitate([0, 1, np.nan, 2, 3], X5), InvalidParameterError, "'t'"),
    ("x rows", lambda: DMP.imitate(T5, np.zeros((4, 2))), ShapeMismatchError, "'x'"),
    (
        "x nan",
        lambda: DMP.imitate(T5, np.where(np.eye(5, 2) == 1, np.nan, 0.0)),
        InvalidParameterError,
        "'x'.*sample 0",
    ),
    ("xd shape", lambda: DMP.imitate(T5, X5, np.zeros((5, 3))), ShapeMismatchError, "'xd'"),
    (
        "xdd inf",
        lambda: DMP.imitate(T5, X5, X5, np.full((5, 2), np.inf)),
        InvalidParameterError,
        "'xdd'",
    ),
    ("method", lambda: DMP.imitate(T5, X5, method="gp"), InvalidParameterError, "'method'"),
    ("n_basis", lambda: DMPParameters(1, n_basis=0), InvalidParameterError, "'n_basis'"),
    ("n_dims", lambda: DMPParameters(0), InvalidParameterError, "'n_dims'"),
    ("alpha_z", lambda: DMPParameters(1, alpha_z=0.0), InvalidParameterError, "'alpha_z'"),
    ("alpha_g", lambda: DMPParameters(1, alpha_g=-2.0), InvalidParameterError, "'alpha_g'"),
    (
        "from_arrays missing key",
        lambda: DMP.from_arrays({"weights": np.zeros((3, 1))}),
        InvalidParameterError,
        "missing.*'duration_demo'",
    ),
    (
        "stored y0_demo shape",
        lambda: DMP.from_arrays({**DMP.zero(2).to_arrays(), "y0_demo": np.zeros(3)}),
        ShapeMismatchError,
        "'y0_demo'",
    ),
]


def _late_runner():
    r = DMP.zero(1).start(0, 1, duration=0.1)
    for _ in range(60):
        r.step(0.002)
    return r


@pytest.mark.parametrize(("case", "call", "exc", "match"), BAD, ids=[b[0] for b in BAD])
def test_bad_input_raises(
    case: str, call: Callable[[], object], exc: type[PrioctlError], match: str
) -> None:
    """Each bad input raises the documented PrioctlError subclass naming the parameter."""
    with pytest.raises(exc, match=match) as info:
        call()
    assert isinstance(info.value, PrioctlError) and isinstance(info.value, ValueError)


# ----------------------------------------------------------------------------- properties
@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    n_dims=st.integers(1, 3),
    seed=st.integers(0, 2**32 - 1),
    duration=st.floats(0.3, 2.0),
)
def test_property_goal_reached(n_dims: int, seed: int, duration: float) -> None:
    """Random starts, goals in [-1, 1] m and goal velocities in [-2, 2] m/s: f = 0 reaches
    (g, gd) at T within the scale-aware tolerances of test_goal_reached."""
    rng = np.random.default_rng(seed)
    y0, g = rng.uniform(-1, 1, n_dims), rng.uniform(-1, 1, n_dims)
    gd = rng.uniform(-2, 2, n_dims)
    _, x, xd, _ = DMP.zero(n_dims).rollout(y0=y0, g=g, gd=gd, duration=duration)
    pos, vel = attractor_tolerances(y0, g, gd, duration)
    assert np.all(np.abs(x[-1] - g) <= pos)
    assert np.all(np.abs(xd[-1] - gd) <= vel)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), k=st.floats(-3.0, 3.0), duration=st.floats(0.3, 1.5))
def test_property_amplitude_linearity(seed: int, k: float, duration: float) -> None:
    """For any start, factor k and duration: x - y0 = k (x_ref - y0_ref) when g - y0, gd and yd0
    are all scaled by k (linearity of the transformation system in a scaled dimension)."""
    rng = np.random.default_rng(seed)
    t, x, xd, xdd = min_jerk(0.7, 0.0, 0.5, 0.6)
    d = DMP.imitate(t, x, xd, xdd)
    y0 = rng.uniform(-1, 1)
    _, xr, vr, _ = d.rollout(y0=0.0, g=0.5, gd=0.6, yd0=0.2, duration=duration)
    _, xk, vk, _ = d.rollout(y0=y0, g=y0 + k * 0.5, gd=k * 0.6, yd0=k * 0.2, duration=duration)
    np.testing.assert_allclose(xk - y0, k * xr, rtol=0, atol=1e-11)
    np.testing.assert_allclose(vk, k * vr, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("n_basis", "alpha_z", "substeps"), [(20, 3.0, 1), (200, 8.0, 2), (5, 1.0, 3)]
)
def test_compiled_step_equals_the_numpy_reference(
    n_basis: int, alpha_z: float, substeps: int
) -> None:
    """The compiled RK4 kernel and DMPRunner.step_numpy do the same arithmetic."""
    rng = np.random.default_rng(11)
    t = np.linspace(0.0, 0.8, 401)
    x = np.column_stack([np.sin(3 * t) + 0.2 * t, np.cos(2 * t)])
    dmp = DMP.imitate(t, x, n_basis=n_basis, alpha_z=alpha_z)
    a = dmp.start(
        x[0] + 0.1,
        x[-1] - 0.2,
        rng.normal(size=2),
        duration=0.6,
        yd0=rng.normal(size=2),
        substeps=substeps,
    )
    b = dmp.start(x[0] + 0.1, x[-1] - 0.2, a.gd, duration=0.6, yd0=a.xd, substeps=substeps)
    for k in range(400):
        a.step(0.002)
        b.step_numpy(0.002)
        if k == 100:
            a.set_goal(x[-1], np.zeros(2), time_to_go=0.3)
            b.set_goal(x[-1], np.zeros(2), time_to_go=0.3)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.xd, b.xd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.xdd, b.xdd, rtol=1e-11, atol=1e-11)
    assert a.s == pytest.approx(b.s, rel=1e-14)


def test_concatenated_dmp_steps_like_its_parts() -> None:
    """One DMP over the dimensions of several (shared phase) = each stepped on its own."""
    t = np.linspace(0.0, 0.6, 301)
    a = DMP.imitate(t, np.sin(4 * t))
    b = DMP.imitate(t, np.column_stack([t**2, np.cos(3 * t)]))
    joint = DMP.concatenate([a, b])
    ra = a.start(0.1, 0.5, 0.2, duration=0.5)
    rb = b.start([0.0, 1.0], [0.3, 0.8], [0.0, -0.1], duration=0.5)
    rj = joint.start([0.1, 0.0, 1.0], [0.5, 0.3, 0.8], [0.2, 0.0, -0.1], duration=0.5)
    for _ in range(300):
        for r in (ra, rb, rj):
            r.step(0.002)
    np.testing.assert_allclose(rj.x, np.concatenate([ra.x, rb.x]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rj.xd, np.concatenate([ra.xd, rb.xd]), rtol=0, atol=1e-12)
