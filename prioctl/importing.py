"""``import`` and ``export``: demonstrations from a real robot's logs, and back.

:func:`import_log` turns a joint-space log (CSV, NPZ, ROS bag or MCAP; see
:mod:`prioctl.io.logs`) of one primitive into a primitive group of a ``demos/1`` file, the
same layout ``record`` writes, so ``fit``, ``search`` and ``inspect`` work on it unchanged.
What a simulated teacher knows and a log does not is derived, by stated rules:

* **Joints** are matched by name to the preset's robot (``joints=`` gives the log's names
  for the robot's joints, in the robot's order).  Positions are radians: a joint whose
  values leave the model's joint range (by more than 0.1 rad) is refused, as degrees only
  when radians cannot be (a value beyond a turn, 2π) and the whole log fits the ranges
  in degrees, else as a log of another robot (the first sample outside, by how much).
  Logged velocities are refused when their ratio to the positions' derivative says they
  are not rad/s (:func:`_check_velocity_units`), the time column when its rate is not a
  robot log's in seconds (:func:`_check_time_units`).
* **Velocities** q̇: the log's, else the Savitzky–Golay first derivative of q
  (``scipy.signal.savgol_filter``, window ``sg_window`` samples, polynomial order
  ``sg_order``, on each run of evenly spaced samples).
* **Accelerations** u = q̈: the commanded accelerations when logged; else from logged
  torques through the robot's dynamics, q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − g(q)) (Pinocchio's
  ABA); else the Savitzky–Golay derivative (of q̇ when logged, else the second derivative
  of q).
* **Torques** τ: the log's, else the inverse dynamics of u (RNEA).  A sample whose logged
  torque sits at a joint's limit is marked ``clipped``.
* **Task traces** x, ẋ of every primitive of the preset come from q and q̇ with the robot
  model.  A real log has no DMP: the desired ẍ of every primitive (the demonstrated one
  and the held ones) is its measured task acceleration J(q) q̈ + J̇(q, q̇) q̇, unless the
  log carries the controller's desired task accelerations (``xdd_<primitive>.<comp>``
  columns, or the ``/task_targets`` topic), which are then used as they are.
* **u₀** = −K_D q̇ − K_P (q − q₀) from the preset's null-space gains.
* **Variants**: one per segment of a segments file (``start,stop`` in seconds per line,
  half-open [start, stop); samples outside every segment are dropped); without one, the
  log is cut at pauses of the demonstrated primitive's task motion (:data:`PAUSE_RULE`).
* **Provenance** (attributes ``import_*`` of the primitive's group): the source file's name
  and SHA-256, format, topic, where velocities, accelerations and task targets came from,
  the differentiator and its settings, the variants' rule, prioctl's version.

:func:`export_demos` writes one log per primitive in exactly this form (commanded
accelerations and desired task accelerations included) plus its segments file, so a
recording can be looked at in other tools and imported again to the same law.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import InvalidParameterError, PrioctlError, UnknownNameError
from prioctl.io.logs import FORMATS, JointLog, LogError, log_format, read_log, write_log

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.io.demos import Recording
    from prioctl.preset import Preset
    from prioctl.robot import Robot

    FloatArray = NDArray[np.float64]

SG_ORDER = 3
SG_WINDOW_SECONDS = 0.03  # default window: the odd sample count nearest 30 ms
GAP_FACTOR = 5.0  # a time step above this × the median step splits the log into runs
TORQUE_CONSISTENCY = 0.5  # warn above this RMS disagreement of torque and velocity
RATE_TOL = 0.02  # appending: a log within 2 % of the file's control rate has the same rate
EVEN_TOL = 0.01  # a run whose steps stay within 1 % of their median is evenly sampled
PAUSE_SPEED = 0.05  # pause: task speed below this fraction of its 95th percentile ...
PAUSE_SECONDS = 0.1  # ... for at least this long
PAUSE_RULE = (
    f"cut at the middle of every pause: a stretch of at least {PAUSE_SECONDS:g} s in which "
    f"the demonstrated primitive's task speed |ẋ| stays below {PAUSE_SPEED:g} × its 95th "
    f"percentile, and at every gap in time of more than {GAP_FACTOR:g} median time steps"
)
TORQUE_LIMIT_TOL = 1e-9  # [N m] a logged torque this close to its limit counts as clipped
MIN_RATE, MAX_RATE = 1.0, 1e5  # [Hz] sample rates a robot log may have
_LIMIT_SLACK = 0.1  # [rad] positions may leave the model's joint range by this much
_TURN = 2 * np.pi + _LIMIT_SLACK  # [rad] beyond this no revolute joint's radians go
# t in these units, read as seconds, is this many times too large (the rate too small)
_TIME_UNITS = (("milliseconds", 1e3), ("microseconds", 1e6), ("nanoseconds", 1e9))
VELOCITY_FIT = 0.9  # logged q̇ and dq/dt this correlated: their ratio is read as units
DEG_GAIN_TOL = 0.1  # q̇ within 10 % of 180/π × dq/dt: degrees per second
VELOCITY_GAIN = 2.0  # q̇ beyond this × (or below 1/this ×) dq/dt: not rad/s of q


class LogImportError(PrioctlError):
    """A log that cannot become demonstrations (joints, units, too few samples, ...)."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def default_sg_window(rate: float, order: int = SG_ORDER) -> int:
    """The default Savitzky–Golay window [samples]: the odd count nearest
    :data:`SG_WINDOW_SECONDS` at ``rate`` Hz, at least ``order + 2`` (15 at 500 Hz)."""
    n = round(SG_WINDOW_SECONDS * rate)
    n = n + 1 if n % 2 == 0 else n
    least = order + 2 if order % 2 == 1 else order + 1
    return int(max(n, least))


def _match_joints(
    log: JointLog, robot_joints: tuple[str, ...], joints: Sequence[str] | None
) -> JointLog:
    """The log with its joint columns in the robot's order (renamed to the robot's names)."""
    where = f"{log.path}" + (f" ({log.topic})" if log.topic else "")
    if joints is not None:
        names = tuple(joints)
        if len(names) != len(robot_joints):
            raise LogImportError(
                f"--joints names {len(names)} joint(s); the robot has {len(robot_joints)} "
                f"({', '.join(robot_joints)}): give the log's name of each, in that order"
            )
        for n in names:
            if n not in log.joints:
                raise UnknownNameError("joint", n, log.joints, where=f"{where} (--joints)")
    else:
        extra = [j for j in log.joints if j not in robot_joints]
        if extra:
            raise LogImportError(
                f"{where}: joint {extra[0]!r} is not a joint of the robot (its joints: "
                f"{', '.join(robot_joints)}); use --joints to name the log's joints in the "
                "robot's order"
            )
        missing = [j for j in robot_joints if j not in log.joints]
        if missing:
            raise LogImportError(
                f"{where}: no joint {missing[0]!r} of the robot (the log has "
                f"{', '.join(log.joints)}); use --joints to name the log's joints in the "
                "robot's order"
            )
        names = robot_joints
    idx = [log.joints.index(n) for n in names]

    def cols(a: FloatArray | None) -> FloatArray | None:
        return None if a is None else np.ascontiguousarray(a[:, idx])

    return JointLog(
        path=log.path,
        format=log.format,
        t=log.t,
        joints=robot_joints,
        q=np.ascontiguousarray(log.q[:, idx]),
        qd=cols(log.qd),
        qdd=cols(log.qdd),
        tau=cols(log.tau),
        targets=log.targets,
        xdd=log.xdd,
        topic=log.topic,
        where=log.where,
    )


def _log_names(log: JointLog, joints: Sequence[str] | None) -> tuple[str, ...]:
    """The log's own names of the robot's joints (what its columns are called)."""
    return tuple(joints) if joints is not None else log.joints


def _column(prefix: str, log_name: str, robot_name: str) -> str:
    """``q_j4``, or ``q_panda_joint4 (the robot's j4)`` when the log names it otherwise."""
    col = f"{prefix}_{log_name}"
    return col if log_name == robot_name else f"{col} (the robot's {robot_name})"


def _at(log: JointLog, i: int) -> str:
    """`` at sample 17 (t = 0.034 s)``: the sample's index and time, for a message that
    already names where it is in the file (a line, a message) when that is not the index."""
    t0, ti = float(log.t[0]), float(log.t[i])
    when = f"t = {ti - t0:.4g} s after the first sample" if abs(t0) >= 1e4 else f"t = {ti:.4g} s"
    return f" ({when})" if log.where(i) == f"sample {i}" else f" at sample {i} ({when})"


def _outside(v: float, lo: float, hi: float) -> str:
    """``1.38 rad below`` / ``0.2 rad above`` the range [lo, hi]."""
    return f"{lo - v:.3g} rad below" if v < lo else f"{v - hi:.3g} rad above"


def _hz(rate: float) -> str:
    if rate >= 1e6:
        return f"{rate / 1e6:.4g} MHz"
    return f"{rate / 1e3:.4g} kHz" if rate >= 1e3 else f"{rate:.4g} Hz"


def _check_time_units(log: JointLog) -> float:
    """The log's control rate [Hz] (1 / median time step), refusing a time column whose
    rate is not a robot log's (:data:`MIN_RATE` to :data:`MAX_RATE`).  It is called
    milliseconds, microseconds or nanoseconds only when t read in that unit gives such a
    rate (every unit that does is named)."""
    step = float(np.median(np.diff(log.t)))
    rate = 1.0 / step
    if MIN_RATE <= rate <= MAX_RATE:
        return rate
    head = (
        f"{log.path}: column t: the samples are a median {step:.6g} apart, {_hz(rate)} if t "
        f"is in seconds, outside the {_hz(MIN_RATE)} to {_hz(MAX_RATE)} a robot log is "
        "sampled at"
    )
    fits = [(u, rate * scale) for u, scale in _TIME_UNITS if MIN_RATE <= rate * scale <= MAX_RATE]
    if fits:
        units = " or ".join(u for u, _ in fits)
        rates = ", ".join(f"{_hz(r)} in {u}" for u, r in fits)
        raise LogImportError(
            f"{head}; it looks like {units} ({rates}): t must be in seconds, convert it"
        )
    raise LogImportError(
        f"{head}, in seconds or in {', '.join(u for u, _ in _TIME_UNITS)}: is t the time of "
        "each sample? (t must be in seconds)"
    )


def _check_units(log: JointLog, preset: Preset, robot: Robot, joints: Sequence[str] | None) -> None:
    """Refuse positions outside the robot's joint ranges (by more than
    :data:`_LIMIT_SLACK`), telling degrees from another robot's radians.

    Degrees are diagnosed only where radians cannot be: some value of the log beyond
    :data:`_TURN` (more than a turn from zero: arms' joint ranges reach ±2π at most, UR's)
    *and* every value of the log read as degrees inside the robot's ranges (a log is in
    one unit).  A span beyond 2π is not taken as evidence: with every |q| ≤ 2π it only
    adds spans of 2π to 4π, which joints of range ±2π have in radians.  So a log in
    degrees of a robot whose joints stay within ±2π° (about ±6°) is not told from
    radians: it gets the range message, which is true of it too; and a multi-turn joint
    logged unwrapped is taken for degrees only when the whole log also fits as degrees.
    The message names the first sample outside a range (over all joints), how far
    outside it is, and the preset robot's joints.
    """
    lo, hi = robot.lower, robot.upper
    q = log.q  # (T, n) [rad]
    names = _log_names(log, joints)
    robot_names = ", ".join(preset.joints)
    another = (
        f"outside this robot's range; is this a log of another robot (or other joint "
        f"zeros)? (preset {preset.name!r} is {preset.mjcf_path.name}, joints {robot_names})"
    )

    def first_out(a: FloatArray) -> tuple[int, int] | None:
        bad = (a < lo - _LIMIT_SLACK) | (a > hi + _LIMIT_SLACK)
        rows = np.flatnonzero(bad.any(axis=1))
        if not rows.size:
            return None
        i = int(rows[0])
        return i, int(np.flatnonzero(bad[i])[0])

    def sample(i: int, k: int) -> str:  # "<file>: <where>: q_<joint> is"
        return f"{log.path}: {log.where(i)}: {_column('q', names[k], log.joints[k])} is"

    def outside(v: float, k: int) -> str:  # how v [rad] stands to joint k's range
        return f"{_outside(v, lo[k], hi[k])} the joint's range [{lo[k]:g}, {hi[k]:g}] rad"

    out = first_out(q)
    if out is None:
        return
    turns = np.flatnonzero((np.abs(q) > _TURN).any(axis=1))
    if not turns.size:  # plausible radians: another robot's (or another zero's)
        i, k = out
        v = float(q[i, k])
        raise LogImportError(f"{sample(i, k)} {v:.4g} rad{_at(log, i)}, {outside(v, k)}: {another}")
    deg = np.deg2rad(q)
    out_deg = first_out(deg)
    i = int(turns[0])
    k = int(np.flatnonzero(np.abs(q[i]) > _TURN)[0])
    v = float(q[i, k])
    if out_deg is None:
        raise LogImportError(
            f"{sample(i, k)} {v:g}{_at(log, i)}: as radians more than a turn (2π) from zero, "
            "beyond any revolute joint's range, and every position of the log read as degrees "
            "fits the robot's "
            "ranges: it looks like degrees; prioctl reads radians (convert with numpy.deg2rad)"
        )
    j, m = out_deg
    w = float(q[j, m])
    raise LogImportError(
        f"{sample(j, m)} {w:g}{_at(log, j)}; values beyond a turn (2π) in radians (q_{names[k]} "
        f"is {v:g} at {log.where(i)}) look like degrees, but {w:g}° = {float(deg[j, m]):.4g} "
        f"rad is {outside(float(deg[j, m]), m)} too: {another}"
    )


def _check_velocity_units(
    log: JointLog, runs: list[tuple[int, int]], joints: Sequence[str] | None
) -> None:
    """Refuse logged velocities that are not rad/s of the logged positions.

    For each joint that moves, the least-squares gain of q̇ on dq/dt (``numpy.gradient``
    on each run) is read only when the two agree in shape (correlation at least
    :data:`VELOCITY_FIT`): degrees per second when the gain is within
    :data:`DEG_GAIN_TOL` of 180/π, positions in degrees and velocities in rad/s near
    π/180, anything else outside [1/:data:`VELOCITY_GAIN`, :data:`VELOCITY_GAIN`] (a sign
    flip, motor-side velocities through a gear) as velocities that are not the positions'
    derivative.  The size of the velocities alone is no evidence: another robot's rad/s
    can be any size this robot's limits are not.
    """
    assert log.qd is not None
    names = _log_names(log, joints)
    dq = np.empty_like(log.q)
    for a, b in runs:
        if b - a < 2:
            dq[a:b] = 0.0
            continue
        dq[a:b] = np.gradient(log.q[a:b], log.t[a:b], axis=0)
    deg = float(np.rad2deg(1.0))
    for k, name in enumerate(log.joints):
        d, v = dq[:, k], log.qd[:, k]
        dd, vv = float(np.dot(d, d)), float(np.dot(v, v))
        if np.sqrt(dd / len(d)) < 1e-6 or vv == 0.0:
            continue  # a joint that does not move tells nothing
        fit = float(np.dot(v, d)) / np.sqrt(dd * vv)  # cosine of q̇ and dq/dt over the log
        if abs(fit) < VELOCITY_FIT:
            continue  # no clear linear relation: the gain would be noise
        gain = float(np.dot(v, d)) / dd  # least-squares qd ≈ gain · dq/dt
        col = _column("qd", names[k], name)
        head = f"{log.path}: column {col}: it is {gain:.4g} × the derivative of q_{names[k]}"
        if abs(gain / deg - 1.0) < DEG_GAIN_TOL:
            raise LogImportError(
                f"{head}, as degrees per second would be (180/π = {deg:.4g}): it looks like "
                "degrees per second; prioctl reads rad/s: convert with numpy.deg2rad"
            )
        if abs(gain * deg - 1.0) < DEG_GAIN_TOL:
            raise LogImportError(
                f"{head}, as rad/s of positions in degrees would be (π/180 = {1 / deg:.4g}): "
                "it looks like q in degrees; prioctl reads radians: convert q with "
                "numpy.deg2rad"
            )
        if not 1.0 / VELOCITY_GAIN <= gain <= VELOCITY_GAIN:
            raise LogImportError(
                f"{head}, not about 1 × as rad/s of those positions would be (within "
                f"{1 / VELOCITY_GAIN:g} to {VELOCITY_GAIN:g} ×): is it another joint's, the "
                "motor side, or in other units?"
            )


def _check_torque_consistency(
    log: JointLog,
    u: FloatArray,
    qd: FloatArray,
    runs: list[tuple[int, int]],
    window: int,
    order: int,
) -> None:
    """Warn when the accelerations from the logged torques disagree with the derivative of
    the velocities: an effort that is not the joint torque of the model (gravity
    compensated, motor side, other units) gives wrong demonstrations without an error."""
    if any(b - a < window for a, b in runs):
        return
    ref, _ = _savgol(qd, log.t, runs, window, order, 1)
    scale = float(np.sqrt(np.mean(ref * ref)))
    if scale <= 0:
        return
    rel = float(np.sqrt(np.mean((u - ref) ** 2))) / scale
    if rel > TORQUE_CONSISTENCY:
        warnings.warn(
            f"{log.path}: the accelerations from the logged torques through the robot's "
            f"dynamics differ from the derivative of the velocities by {rel:.0%} (RMS); is "
            "tau the joint torque of this model in N m (not gravity-compensated, not "
            "motor-side)?",
            RuntimeWarning,
            stacklevel=4,
        )


def _runs(t: FloatArray) -> list[tuple[int, int]]:
    """Half-open index ranges of evenly sampled stretches (split at gaps in time)."""
    if len(t) < 2:
        return [(0, len(t))]
    dt = np.diff(t)
    med = float(np.median(dt))
    cuts = np.flatnonzero(dt > GAP_FACTOR * med) + 1
    bounds = [0, *cuts.tolist(), len(t)]
    return list(itertools.pairwise(bounds))


def _savgol(
    y: FloatArray, t: FloatArray, runs: list[tuple[int, int]], window: int, order: int, deriv: int
) -> tuple[FloatArray, int]:
    """The ``deriv``-th Savitzky–Golay derivative of ``y`` on each run of samples.

    A run whose time steps differ from their median by more than :data:`EVEN_TOL` (a
    dropped message, jitter) is resampled onto an even grid at its median step by a cubic
    spline, filtered there, and the derivative is read back at the samples' own times by
    a cubic spline; an evenly sampled run is filtered as it is.  Returns the derivative
    and the number of runs resampled.
    """
    from scipy.interpolate import CubicSpline
    from scipy.signal import savgol_filter

    out = np.empty_like(y)
    resampled = 0
    for a, b in runs:
        ts, seg = t[a:b], y[a:b]
        dt = np.diff(ts)
        delta = float(np.median(dt))
        if np.all(np.abs(dt - delta) <= EVEN_TOL * delta):
            out[a:b] = savgol_filter(
                seg, window, order, deriv=deriv, delta=delta, axis=0, mode="interp"
            )
            continue
        resampled += 1
        n = max(round((ts[-1] - ts[0]) / delta) + 1, window)
        grid = ts[0] + (ts[-1] - ts[0]) * np.arange(n) / (n - 1)
        even = CubicSpline(ts, seg, axis=0)(grid)
        d = savgol_filter(
            even, window, order, deriv=deriv, delta=float(grid[1] - grid[0]), axis=0, mode="interp"
        )
        out[a:b] = CubicSpline(grid, d, axis=0)(ts)
    return out, resampled


def _read_segments(path: Path) -> FloatArray:
    """A segments file: lines ``start,stop`` [s] (a header ``start,stop`` and ``#``
    comments allowed)."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LogImportError(f"cannot read segments file {path}: {exc}") from None
    rows: list[tuple[float, float]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        if parts == ["start", "stop"]:
            continue
        try:
            if len(parts) != 2:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
        except ValueError:
            raise LogImportError(
                f"{path}: line {lineno}: expected 'start,stop' (two times in seconds), "
                f"got {s[:60]!r}"
            ) from None
        if not (np.isfinite(a) and np.isfinite(b) and b > a):
            raise LogImportError(
                f"{path}: line {lineno}: a segment needs finite start < stop, got {a:g}, {b:g}"
            )
        if rows and a < rows[-1][1]:
            raise LogImportError(
                f"{path}: line {lineno}: segment [{a:g}, {b:g}) starts before the one before "
                f"it ends ({rows[-1][1]:g}); segments must be in time order and not overlap"
            )
        rows.append((a, b))
    if not rows:
        raise LogImportError(f"{path}: no segments (expected lines 'start,stop' in seconds)")
    return np.array(rows, dtype=np.float64)


def _assign_segments(t: FloatArray, seg: FloatArray, path: Path) -> NDArray[np.int64]:
    """Variant index of every sample (−1: in no segment)."""
    step = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    eps = 1e-3 * step  # [s] a time written with a few digits less still falls in its segment
    variant = np.full(len(t), -1, dtype=np.int64)
    for v, (a, b) in enumerate(seg):
        inside = (t >= a - eps) & (t < b - eps)
        if not inside.any():
            raise LogImportError(
                f"{path}: segment {v + 1} [{a!r}, {b!r}) s holds no sample of the log "
                f"(which spans {float(t[0])!r} to {float(t[-1])!r} s)"
            )
        variant[inside] = v
    return variant


def _pause_variants(
    speed: FloatArray, t: FloatArray, runs: list[tuple[int, int]]
) -> NDArray[np.int64]:
    """Variant index of every sample by :data:`PAUSE_RULE`."""
    n = len(t)
    scale = float(np.percentile(speed, 95)) if n else 0.0
    slow = speed < PAUSE_SPEED * scale if scale > 0 else np.zeros(n, dtype=bool)
    cuts: set[int] = {a for a, _ in runs[1:]}
    k = 0
    while k < n:
        if not slow[k]:
            k += 1
            continue
        j = k
        while j < n and slow[j]:
            j += 1
        if k > 0 and j < n and t[j - 1] - t[k] >= PAUSE_SECONDS:
            cuts.add((k + j) // 2)
        k = j
    variant = np.zeros(n, dtype=np.int64)
    for c in sorted(cuts):
        variant[c:] += 1
    return variant


def _torque_limits(preset: Preset, robot: Robot) -> FloatArray:
    from prioctl.sim.stepper import Simulation

    return np.asarray(Simulation(preset, robot).torque_limit, dtype=np.float64)


def _needed_samples(preset: Preset, nv: int) -> int:
    """Samples the largest model (the single model, all primitives' ẍ) needs: one per
    feature."""
    return sum(preset.primitive(n).task.dim for n in preset.primitive_names) + 2 * nv + 1


def build_recording(
    log: JointLog,
    *,
    primitive: str,
    preset: Preset,
    joints: Sequence[str] | None = None,
    segments: str | os.PathLike[str] | None = None,
    sg_window: int | None = None,
    sg_order: int = SG_ORDER,
) -> tuple[Recording, float]:
    """The demonstrations of ``primitive`` from a checked log (module docstring).

    Returns:
        the recording and the log's control rate [Hz] (1 / median time step).
    """
    import prioctl
    from prioctl.io.demos import Recording, TaskTrace
    from prioctl.laws.settings import FitSettings
    from prioctl.tasks import TaskStack
    from prioctl.teacher import nullspace_control

    if primitive not in preset.primitives:
        raise UnknownNameError(
            "primitive", primitive, preset.primitive_names, where=f"preset {preset.name!r}"
        )
    robot = preset.robot()
    log = _match_joints(log, tuple(preset.joints), joints)
    nv = robot.nv
    n = log.n_samples
    need = _needed_samples(preset, nv)
    if n < need:
        raise LogImportError(
            f"{log.path}: {n} samples, fewer than the {need} a fit needs (one per feature of "
            f"the single model: {need - 2 * nv - 1} task accelerations, q̇, q and 1); log longer"
        )
    rate = _check_time_units(log)  # first: the units messages give times in seconds
    _check_units(log, preset, robot, joints)
    runs = _runs(log.t)
    differentiate = log.qd is None or (log.qdd is None and log.tau is None)
    if isinstance(sg_order, bool) or not isinstance(sg_order, (int, np.integer)) or sg_order < 2:
        raise InvalidParameterError("sg_order", "import", "an integer ≥ 2", sg_order)
    window = default_sg_window(rate, sg_order) if sg_window is None else sg_window
    if (differentiate or sg_window is not None) and (
        isinstance(window, bool)
        or not isinstance(window, (int, np.integer))
        or window <= sg_order
        or window % 2 == 0
    ):
        raise InvalidParameterError(
            "sg_window", "import", f"an odd number of samples > the order {sg_order}", window
        )
    if differentiate:
        short = [(a, b) for a, b in runs if b - a < window]
        if short:
            a, b = short[0]
            raise LogImportError(
                f"{log.path}: {log.where(a)}: a stretch of {b - a} evenly spaced samples "
                f"(between gaps in time) is shorter than the Savitzky–Golay window of "
                f"{window}; use a smaller --sg-window or log without gaps"
            )
    q = log.q
    resampled = 0
    if log.qd is not None:
        _check_velocity_units(log, runs, joints)
        qd, vel_source = log.qd, "logged"
    else:
        (qd, resampled), vel_source = _savgol(q, log.t, runs, window, sg_order, 1), "savgol"
    limits = _torque_limits(preset, robot)
    if log.qdd is not None:
        u, acc_source = log.qdd, "commanded"
    elif log.tau is not None:
        u = np.empty_like(q)
        for i in range(n):
            u[i] = robot.forward_dynamics(q[i], qd[i], log.tau[i])
        acc_source = "torque"
        _check_torque_consistency(log, u, qd, runs, window, sg_order)
    elif log.qd is not None:
        (u, resampled), acc_source = _savgol(log.qd, log.t, runs, window, sg_order, 1), "savgol"
    else:
        (u, resampled), acc_source = _savgol(q, log.t, runs, window, sg_order, 2), "savgol"
    if log.tau is not None:
        tau = log.tau
        clipped = np.any(np.abs(tau) >= limits - TORQUE_LIMIT_TOL, axis=1)
    else:
        tau = np.empty_like(q)
        for i in range(n):
            tau[i] = robot.inverse_dynamics(q[i], qd[i], u[i])
        clipped = np.any(np.abs(tau) > limits, axis=1)
        tau = np.clip(tau, -limits, limits)
    u0 = nullspace_control(q, qd, preset.q0, preset.kp_null, preset.kd_null)

    # task traces of every primitive of the preset
    names = preset.primitive_names
    specs = [preset.primitive(p) for p in names]
    stack = TaskStack([s.task for s in specs])
    m = stack.dim
    X, XD, XDD = np.empty((n, m)), np.empty((n, m)), np.empty((n, m))
    for i in range(n):
        st = stack.evaluate_kinematics(robot.site_kinematics(q[i], qd[i]))
        X[i], XD[i] = st.x, st.xd
        XDD[i] = st.jacobian @ u[i] + st.drift
    target_source = "measured"
    if log.xdd is not None:
        known = {
            f"{p}.{c}": (sl.start + k)
            for p, s, sl in zip(names, specs, stack.slices, strict=True)
            for k, c in enumerate(s.task.components)
        }
        for tn in log.targets:
            if tn not in known:
                raise LogImportError(
                    f"{log.path}: task target {tn!r} is not a component of the preset's "
                    f"primitives (valid: {', '.join(known)})"
                )
        got = set(log.targets)
        for p, s in zip(names, specs, strict=True):
            comps = [f"{p}.{c}" for c in s.task.components]
            have = [c in got for c in comps]
            if any(have) and not all(have):
                lacking = comps[have.index(False)]
                raise LogImportError(
                    f"{log.path}: task targets of {p!r} lack {lacking!r}; give every "
                    "component of a primitive or none"
                )
        for k, tn in enumerate(log.targets):
            XDD[:, known[tn]] = log.xdd[:, k]
        target_source = "logged: " + ", ".join(log.targets)

    # variants
    if segments is not None:
        seg_path = Path(segments)
        variant = _assign_segments(log.t, _read_segments(seg_path), seg_path)
        keep = variant >= 0
        if not keep.all():
            warnings.warn(
                f"{int(np.count_nonzero(~keep))} of {n} samples of {log.path} lie in no "
                f"segment of {seg_path} and are left out",
                RuntimeWarning,
                stacklevel=3,
            )
        seg_rule = f"segments file {seg_path.name} (sha256 {_sha256(seg_path)[:16]}…)"
    else:
        active = stack.slices[names.index(primitive)]
        speed = np.linalg.norm(XD[:, active], axis=1)
        variant = _pause_variants(speed, log.t, runs)
        keep = np.ones(n, dtype=bool)
        seg_rule = "pauses: " + PAUSE_RULE
    idx = np.flatnonzero(keep)
    if len(idx) < need:
        raise LogImportError(
            f"{log.path}: {len(idx)} samples in the segments, fewer than the {need} a fit needs"
        )
    # renumber variants 0..V-1 over the kept samples
    _, variant_k = np.unique(variant[idx], return_inverse=True)
    variant_k = variant_k.astype(np.int64)
    t = log.t[idx]
    dt_med = 1.0 / rate
    starts = np.flatnonzero(np.r_[True, variant_k[1:] != variant_k[:-1]])
    stops = np.r_[starts[1:], len(idx)]
    sl_a = stack.slices[names.index(primitive)]
    Xk, XDk = X[idx], XD[idx]
    durations = np.array([t[i1 - 1] - t[i0] + dt_med for i0, i1 in zip(starts, stops, strict=True)])
    z = np.empty(len(idx))  # the phase a DMP of each variant's duration would have
    for i0, i1, d in zip(starts, stops, durations, strict=True):
        z[i0:i1] = np.exp(-preset.dmp.alpha_z * (t[i0:i1] - t[i0]) / d)
    tasks = {
        p: TaskTrace(
            components=s.task.components,
            x=np.ascontiguousarray(Xk[:, sl]),
            xd=np.ascontiguousarray(XDk[:, sl]),
            xdd=np.ascontiguousarray(XDD[idx][:, sl]),
            z=z.copy(),
        )
        for p, s, sl in zip(names, specs, stack.slices, strict=True)
    }
    V = len(starts)
    folds = FitSettings().folds
    if len(starts) < folds:
        how = "segments" if segments is not None else "pauses (the pause rule)"
        warnings.warn(
            f"{log.path}: {V} variant(s) from {how}; a fit's default {folds}-fold "
            "cross-validation over variants needs at least "
            f"{folds}: give --segments, or fit with fewer --folds (or a fixed --lam)",
            RuntimeWarning,
            stacklevel=3,
        )
    variants = {
        "start": starts.astype(np.int64),
        "stop": stops.astype(np.int64),
        "duration": durations,
        "y0": Xk[starts][:, sl_a],
        "g": Xk[stops - 1][:, sl_a],
        "gd": XDk[stops - 1][:, sl_a],
        "yd0": XDk[starts][:, sl_a],
        "seed": np.zeros((V, 4), dtype=np.int64),
    }
    provenance: dict[str, Any] = {
        "import_source": log.path.name,
        "import_format": log.format,
        "import_topic": log.topic or "",
        "import_joints": ",".join(joints) if joints is not None else ",".join(preset.joints),
        "import_velocities": vel_source,
        "import_accelerations": acc_source,
        "import_task_targets": target_source,
        "import_differentiator": (
            "scipy.signal.savgol_filter" if "savgol" in (vel_source, acc_source) else "none"
        ),
        "import_sg_window": np.int64(window),
        "import_sg_order": np.int64(sg_order),
        "import_variants": seg_rule,
        "import_rate": float(rate),
        "import_resampled_runs": np.int64(resampled),
        "import_samples_left_out": np.int64(n - len(idx)),
        "import_prioctl_version": prioctl.__version__,
    }
    if log.path.exists():  # an in-memory log built in Python may have no file
        provenance["import_sha256"] = _sha256(log.path)
    rec = Recording(
        name=primitive,
        seconds=float(t[-1] - t[0] + dt_med),
        seed=0,
        noise_sigma=0.0,
        noise_band=(0.0, 0.0),
        priority=(primitive, *(p for p in names if p != primitive)),
        t=np.ascontiguousarray(t),
        q=np.ascontiguousarray(q[idx]),
        qd=np.ascontiguousarray(qd[idx]),
        u=np.ascontiguousarray(u[idx]),
        u0=np.ascontiguousarray(u0[idx]),
        tau=np.ascontiguousarray(tau[idx]),
        clipped=np.ascontiguousarray(clipped[idx]),
        variant=variant_k,
        tasks=tasks,
        variants=variants,
        provenance=provenance,
    )
    return rec, rate


def import_log(
    log: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    primitive: str,
    preset: str | os.PathLike[str] | Preset = "bouncing",
    fmt: str | None = None,
    topic: str | None = None,
    command_topic: str | None = None,
    target_topic: str | None = None,
    joints: Sequence[str] | None = None,
    segments: str | os.PathLike[str] | None = None,
    sg_window: int | None = None,
    sg_order: int = SG_ORDER,
    append: bool = False,
    overwrite: bool = False,
    force: bool = False,
) -> Path:
    """Import a robot's log of one primitive into a ``demos/1`` file (module docstring).

    Args:
        log: the log file (CSV, NPZ, ROS 1 bag, ROS 2 bag folder or MCAP).
        output: the demonstrations file to write.
        primitive: which of the preset's primitives the log demonstrates.
        preset: the preset (its robot, tasks and null-space gains).
        fmt: ``csv``, ``npz``, ``rosbag`` or ``mcap`` (default: from the file name).
        topic: bags: the ``sensor_msgs/JointState`` topic (default ``/joint_states``).
        command_topic: bags: the commanded accelerations (default ``/joint_commands``,
            ``trajectory_msgs/JointTrajectory``).
        target_topic: bags: the desired task accelerations (default ``/task_targets``,
            ``trajectory_msgs/JointTrajectory``).
        joints: the log's names of the robot's joints, in the robot's order (default: the
            log uses the robot's names).
        segments: a file of ``start,stop`` times [s], one variant each (default: cut at
            pauses, :data:`PAUSE_RULE`).
        sg_window: the Savitzky–Golay window [samples, odd] used where velocities or
            accelerations are differentiated (default: :func:`default_sg_window`).
        sg_order: the Savitzky–Golay polynomial order.
        append: add the primitive to an existing demonstrations file of the same robot.
        overwrite: with ``append``, replace a primitive the file already holds.
        force: replace an existing output file.

    Returns:
        the path written.

    Raises:
        PrioctlError: a log that cannot be read or used (one line naming the file and the
            row, message or column); nothing is written then.
    """
    from prioctl.io.atomic import check_writable
    from prioctl.io.demos import TeacherSettings, check_append_target, write_demos
    from prioctl.preset import Preset, load_preset
    from prioctl.recorder import TEACHER_RCOND, OutputExistsError

    pre = preset if isinstance(preset, Preset) else load_preset(preset)
    if primitive not in pre.primitives:
        raise UnknownNameError(
            "primitive", primitive, pre.primitive_names, where=f"preset {pre.name!r}"
        )
    if append and force:
        raise InvalidParameterError(
            "force",
            "import",
            "not combined with append (append adds to a file, force replaces it)",
            True,
        )
    out = Path(output)
    check_writable(out)
    if out.exists() and not (append or force):
        raise OutputExistsError(
            f"{out} exists; use --append to add the primitive to it or --force to replace it"
        )
    jl = read_log(
        log,
        fmt,
        topic=topic,
        command_topic=command_topic,
        target_topic=target_topic,
        joints=joints,
    )
    rec, rate = build_recording(
        jl,
        primitive=primitive,
        preset=pre,
        joints=joints,
        segments=segments,
        sg_window=sg_window,
        sg_order=sg_order,
    )
    if jl.format in ("rosbag", "mcap"):
        from prioctl.io.logs.ros import DEFAULT_COMMAND_TOPIC, DEFAULT_TARGET_TOPIC

        if jl.qdd is not None:
            rec.provenance["import_command_topic"] = command_topic or DEFAULT_COMMAND_TOPIC
        if jl.xdd is not None:
            rec.provenance["import_target_topic"] = target_topic or DEFAULT_TARGET_TOPIC
    teacher = TeacherSettings(
        metric=pre.record.metric,
        rcond=TEACHER_RCOND,
        control_rate=float(rate),
        physics_timestep=pre.physics_timestep,
        q0=pre.q0,
        kp_null=pre.kp_null,
        kd_null=pre.kd_null,
    )
    if out.exists() and append:
        from prioctl.io.demos import load_demos
        from prioctl.recorder import _check_tasks_compatible

        with load_demos(out) as d:
            have = float(d.teacher["control_rate"])
        if abs(have - rate) <= RATE_TOL * have:  # a log's median step jitters: the file's rate
            teacher = dataclasses.replace(teacher, control_rate=have)
        check_append_target(out, pre, (primitive,), overwrite, teacher)
        _check_tasks_compatible(out, pre, (primitive,))
    else:
        append = False
    return write_demos(out, {primitive: rec}, preset=pre, teacher=teacher, append=append)


# -- export -----------------------------------------------------------------------------------

EXPORT_SUFFIX = {"csv": ".csv", "npz": ".npz", "rosbag": ".bag", "mcap": ".mcap"}
EXPORT_FIELDS = ("qd", "qdd", "tau", "xdd")


def recording_log(demos: Any, name: str, fields: Sequence[str] = EXPORT_FIELDS) -> JointLog:
    """One primitive of an open demonstrations file as a log (what export writes)."""
    p = demos[name]
    joints = tuple(demos.preset.joints)
    traced = p.traced
    targets: list[str] = []
    cols: list[FloatArray] = []
    grp = demos._f[f"primitives/{name}/tasks"]
    for j in traced:
        comps = [str(c) for c in grp[j].attrs["components"]]
        targets += [f"{j}.{c}" for c in comps]
        cols.append(np.asarray(p.xdd[j], dtype=np.float64))
    return JointLog(
        path=Path(demos.path),
        format="",
        t=np.asarray(p.t, dtype=np.float64),
        joints=joints,
        q=np.asarray(p.q, dtype=np.float64),
        qd=np.asarray(p.qd, dtype=np.float64) if "qd" in fields else None,
        qdd=np.asarray(p.u, dtype=np.float64) if "qdd" in fields else None,
        tau=np.asarray(p.tau, dtype=np.float64) if "tau" in fields else None,
        targets=tuple(targets) if "xdd" in fields else (),
        xdd=np.concatenate(cols, axis=1) if "xdd" in fields else None,
    )


def segments_text(t: FloatArray, start: NDArray[np.int64], stop: NDArray[np.int64]) -> str:
    """A segments file for variants [start, stop) of samples at times t."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    lines = ["start,stop"]
    for a, b in zip(start, stop, strict=True):
        t_stop = float(t[b]) if b < len(t) else float(t[-1]) + dt
        lines.append(f"{float(t[a])!r},{t_stop!r}")
    return "\n".join(lines) + "\n"


def export_demos(
    demos: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    fmt: str = "csv",
    primitives: Sequence[str] | None = None,
    fields: Sequence[str] = EXPORT_FIELDS,
    force: bool = False,
) -> list[Path]:
    """Write each primitive of a demonstrations file as a log that :func:`import_log`
    reads: ``<primitive><suffix>`` and ``<primitive>.segments.csv`` (its variants) in the
    folder ``output``.

    Args:
        demos: the demonstrations file.
        output: the folder to write into (created if missing).
        fmt: ``csv``, ``npz``, ``rosbag`` (a ROS 1 ``.bag``) or ``mcap`` (ROS 2 messages).
        primitives: which primitives (default: all of the file's).
        fields: which optional columns to write besides t and q: any of ``qd``, ``qdd``
            (the commanded accelerations u), ``tau`` (the applied torques) and ``xdd`` (every
            primitive's desired task accelerations).  Default: all, so that an import
            gives back the same demonstrations.
        force: replace files of the same names in ``output``.

    Returns:
        the log files written (each with its ``<primitive>.segments.csv`` beside it).
    """
    from prioctl.io.atomic import check_output_dir, staged_folder
    from prioctl.io.demos import load_demos

    if fmt not in FORMATS:
        raise UnknownNameError("format", fmt, FORMATS)
    bad = [f for f in fields if f not in EXPORT_FIELDS]
    if bad:
        raise UnknownNameError("column set", bad[0], EXPORT_FIELDS, where="export fields")
    out = Path(output)
    check_output_dir(out)
    written: list[Path] = []
    with load_demos(demos) as d:
        names = tuple(primitives) if primitives else d.primitives
        for n in names:
            if n not in d.primitives:
                raise UnknownNameError("primitive", n, d.primitives, where=str(d.path))
        targets = [f"{n}{EXPORT_SUFFIX[fmt]}" for n in names] + [f"{n}.segments.csv" for n in names]
        if not force:
            clash = [t for t in targets if (out / t).exists()]
            if clash:
                raise PrioctlError(f"{out / clash[0]} exists; use --force to replace it")
        with staged_folder(out) as work:
            for n in names:
                jl = recording_log(d, n, fields)
                described = {
                    "qd": "qd_ [rad/s]",
                    "qdd": "qdd_ commanded [rad/s^2]",
                    "tau": "tau_ applied [N m]",
                    "xdd": "xdd_<primitive>.<component> desired task acceleration",
                }
                comment = (
                    f"prioctl export of primitive {n} from {Path(d.path).name}; columns: "
                    + ", ".join(["t [s]", "q_ [rad]"] + [described[f] for f in fields])
                )
                write_log(jl, work / f"{n}{EXPORT_SUFFIX[fmt]}", fmt, comment=comment)
                v = d[n].variants
                (work / f"{n}.segments.csv").write_text(
                    segments_text(jl.t, np.asarray(v["start"]), np.asarray(v["stop"])),
                    encoding="utf-8",
                )
                written.append(out / f"{n}{EXPORT_SUFFIX[fmt]}")
    return written


__all__ = [
    "PAUSE_RULE",
    "LogError",
    "LogImportError",
    "build_recording",
    "default_sg_window",
    "export_demos",
    "import_log",
    "log_format",
]
