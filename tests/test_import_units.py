"""``prioctl import``'s unit and robot diagnoses: a message says "degrees", "degrees per
second" or "milliseconds" only when the other reading is implausible and that one fits;
another robot's radians are called another robot's, with the first sample outside the
preset's range and by how much.

Every log is written to a file and imported through :func:`import_log` (one through the CLI),
so the readers, the joint mapping and the checks are the ones a user meets."""

from __future__ import annotations

import dataclasses
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.importing import LogImportError, import_log
from prioctl.io.logs import JointLog, read_log, write_csv, write_npz
from prioctl.preset import load_preset

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "data" / "example_log.csv"  # 0.4 s of the WAM at 500 Hz: t, q, qd, tau
PANDA = tuple(f"panda_joint{k}" for k in range(1, 8))
RATE = 500.0  # [Hz]


@pytest.fixture(scope="module")
def limits() -> tuple[np.ndarray, np.ndarray]:
    robot = load_preset("bouncing").robot()
    return np.asarray(robot.lower), np.asarray(robot.upper)


@pytest.fixture(scope="module")
def wam() -> JointLog:
    return read_log(EXAMPLE)


def _write(log: JointLog, path: Path) -> Path:
    (write_csv if path.suffix == ".csv" else write_npz)(log, path)
    return path


def _log(q: np.ndarray, *, t: np.ndarray | None = None, joints=PANDA, **cols) -> JointLog:  # type: ignore[no-untyped-def]
    t = np.arange(len(q)) / RATE if t is None else t
    return JointLog(path=Path("x"), format="", t=t, joints=joints, q=q, **cols)


def _refusal(path: Path, **kw) -> str:  # type: ignore[no-untyped-def]
    """The one-line message of an import that must be refused (nothing written), the file's
    path (with which it starts) replaced by ``<log>`` so the test's name cannot match."""
    out = path.with_name("out.h5")
    with pytest.raises(LogImportError) as info:
        import_log(path, out, primitive="hit", **kw)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    assert not out.exists()
    return msg.replace(str(path), "<log>")


def _panda(n: int = 300) -> np.ndarray:
    """A Franka Panda reaching motion [rad] about its ready pose: every |q| < π, inside the
    Panda's ranges, but the elbow (joint 4, Panda range [-3.07, -0.07]) below the WAM's
    j4 range [-0.9, 3.1] from sample 17 on (at -0.95 before, within the 0.1 rad slack),
    and joint 1 beyond the WAM's 2.6 from sample 60 on."""
    s = np.arange(n) / RATE
    ready = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    q = ready + 0.3 * np.sin(2 * np.pi * s)[:, None] * np.array([1, 0.5, 1, 0, 1, 0.1, 1])
    q[:17, 3] = -0.95
    q[17:, 3] = -2.277 - 0.2 * np.sin(2 * np.pi * s[17:])
    q[60:, 0] = 2.8
    return q


def _below(msg: str) -> float:
    m = re.search(r"([0-9.]+) rad below", msg)
    assert m, msg
    return float(m.group(1))


# -- positions -------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_another_robot_s_radians_are_not_called_degrees(
    tmp_path: Path, suffix: str, limits: tuple[np.ndarray, np.ndarray]
) -> None:
    """A Panda log mapped onto the WAM with --joints: every value is an ordinary radian, so
    the message names another robot, the first sample outside (over all joints, not the
    first joint in order), how far below the range it is, and the preset's joint names."""
    q = _panda()
    assert np.abs(q).max() < np.pi  # the premise: plausible radians everywhere
    path = _write(_log(q), tmp_path / f"panda{suffix}")
    msg = _refusal(path, joints=PANDA)
    assert "degree" not in msg.lower(), msg
    assert "another robot" in msg, msg
    assert "q_panda_joint4 (the robot's j4)" in msg and "panda_joint1" not in msg, msg
    assert re.search(r"\bsample 17\b", msg) and "t = 0.034 s" in msg, msg
    where = "line 19" if suffix == ".csv" else "sample 17"  # CSV: header line 1, sample 0 line 2
    assert msg.startswith(f"<log>: {where}: q_panda_joint4"), msg
    assert _below(msg) == pytest.approx(limits[0][3] - q[17, 3], abs=0.006)
    assert "joints j1, j2, j3, j4, j5, j6, j7" in msg, msg


def test_the_first_offending_sample_is_named(
    tmp_path: Path, wam: JointLog, limits: tuple[np.ndarray, np.ndarray]
) -> None:
    """In the WAM's own log: a value inside the slack (sample 50) is not reported, a later
    sample of an earlier joint (150, j2) is not either; sample 123's j6 is, 0.3 rad above."""
    q = wam.q.copy()
    lo, hi = limits
    q[50, 5] = hi[5] + 0.05
    q[123, 5] = hi[5] + 0.3
    q[150, 1] = lo[1] - 0.5
    path = _write(dataclasses.replace(wam, q=q), tmp_path / "wam.csv")
    msg = _refusal(path)
    head = f"<log>: line {123 + 2}: q_j6 is {q[123, 5]:.4g} rad at sample 123 (t = 0.246 s), "
    assert msg.startswith(head), msg
    assert "0.3 rad above the joint's range" in msg and "another robot" in msg, msg


def test_degrees_that_fit_the_robot_are_called_degrees(
    tmp_path: Path, limits: tuple[np.ndarray, np.ndarray]
) -> None:
    """A WAM motion logged in degrees, the elbow up to 170°: beyond a turn as radians, inside
    every range as degrees, so "degrees" (and no other robot)."""
    lo, hi = limits
    pre = load_preset("bouncing")
    s = np.arange(300) / RATE
    rad = pre.q0 + 0.4 * np.sin(2 * np.pi * s)[:, None] * np.ones(7)
    rad[:, 3] = 1.97 + 1.0 * np.sin(2 * np.pi * s)
    assert np.all((rad >= lo) & (rad <= hi)) and np.rad2deg(rad).max() >= 170.0
    path = _write(_log(np.rad2deg(rad), joints=pre.joints), tmp_path / "deg.csv")
    msg = _refusal(path)
    assert "it looks like degrees" in msg and "deg2rad" in msg, msg
    assert "another robot" not in msg, msg


def test_degrees_of_a_robot_that_barely_moves_get_the_range_message(tmp_path: Path) -> None:
    """Degrees within ±6° cannot be told from radians: the message is the range one, which
    is true of them too, and does not say degrees."""
    pre = load_preset("bouncing")
    deg = np.tile([0.5, -1.0, 2.0, 3.0, -2.0, 3.0, 1.0], (300, 1))  # j6: 3 > 1.6 as rad
    deg += 0.2 * np.sin(np.arange(300) / 30)[:, None]
    path = _write(_log(deg, joints=pre.joints), tmp_path / "small.csv")
    msg = _refusal(path)
    assert "degree" not in msg.lower() and "another robot" in msg, msg
    assert msg.startswith("<log>: line 2: q_j6 is 3 rad at sample 0 "), msg


def test_another_robot_s_degrees_say_both(tmp_path: Path) -> None:
    """The Panda log in degrees: beyond a turn (so degrees), but outside the WAM's ranges
    even as degrees, so also another robot; the sample named is where the degrees leave it."""
    q = _panda()
    path = _write(_log(np.rad2deg(q)), tmp_path / "panda_deg.csv")
    msg = _refusal(path, joints=PANDA)
    assert "look like degrees" in msg and "another robot" in msg, msg
    assert msg.startswith("<log>: line 19: q_panda_joint4 (the robot's j4) is "), msg
    assert f"= {q[17, 3]:.4g} rad" in msg, msg


def test_cli_refuses_another_robot_s_log_in_one_line(tmp_path: Path) -> None:
    from prioctl_cli.main import cli

    path = _write(_log(_panda()), tmp_path / "panda.csv")
    out = tmp_path / "out.h5"
    r = CliRunner().invoke(
        cli,
        ["import", str(path), "--primitive", "hit", "-o", str(out), "--joints", ",".join(PANDA)],
    )
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert "another robot" in r.output and "sample 17 " in r.output, r.output
    assert not out.exists()


# -- velocities ------------------------------------------------------------------------------


def test_velocities_in_degrees_per_second_are_called_so(tmp_path: Path, wam: JointLog) -> None:
    assert wam.qd is not None
    path = _write(dataclasses.replace(wam, qd=np.rad2deg(wam.qd)), tmp_path / "vdeg.npz")
    msg = _refusal(path)
    assert "degrees per second" in msg and re.search(r"column qd_j\d", msg), msg


@pytest.mark.parametrize("gain", [50.0, -1.0])
def test_velocities_not_the_positions_derivative_are_not_called_degrees(
    tmp_path: Path, wam: JointLog, gain: float
) -> None:
    """Motor-side velocities through a 50:1 gear (within 20 % of 180/π, which the old check
    called degrees per second) and a flipped sign: refused as not rad/s of q, with the ratio."""
    assert wam.qd is not None
    path = _write(dataclasses.replace(wam, qd=gain * wam.qd), tmp_path / "v.csv")
    msg = _refusal(path)
    assert "degree" not in msg.lower(), msg
    m = re.search(r"it is (-?[0-9.]+) × the derivative of q_j\d", msg)
    assert m and float(m.group(1)) == pytest.approx(gain, rel=0.01), msg


def test_fast_rad_per_s_of_another_robot_are_accepted(tmp_path: Path, wam: JointLog) -> None:
    """The WAM's log played 8 × faster (4 kHz, |q̇| up to 11 rad/s, beyond any WAM joint):
    consistent rad/s, so no unit refusal whatever the size.  (The one full import here.)"""
    assert wam.qd is not None
    fast = dataclasses.replace(wam, t=wam.t / 8, qd=8 * wam.qd, tau=None)
    assert np.abs(fast.qd).max() > 10.0
    path = _write(fast, tmp_path / "fast.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # one variant: too few for 5 folds
        out = import_log(path, tmp_path / "fast.h5", primitive="hit")
    assert out.exists()


# -- time ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("scale", "offset", "unit"),
    [(1e3, 0.0, "milliseconds"), (1e6, 0.0, "microseconds"), (1e9, 1.7e18, "nanoseconds")],
)
def test_time_in_another_unit_is_named_with_the_rate_it_gives(
    tmp_path: Path, wam: JointLog, scale: float, offset: float, unit: str
) -> None:
    path = _write(dataclasses.replace(wam, t=wam.t * scale + offset), tmp_path / "t.npz")
    msg = _refusal(path)
    assert f"it looks like {unit} (500 Hz in {unit})" in msg, msg
    others = {"milliseconds", "microseconds", "nanoseconds"} - {unit}
    assert not any(o in msg for o in others), msg


def test_time_no_unit_explains_is_not_given_one(tmp_path: Path, wam: JointLog) -> None:
    """Steps of 0.2 µs read as seconds (5 MHz): slower units only make it faster, so no
    unit is suggested."""
    path = _write(dataclasses.replace(wam, t=wam.t * 1e-4), tmp_path / "t.csv")
    msg = _refusal(path)
    assert "5 MHz" in msg and "looks like" not in msg, msg


def test_time_that_two_units_explain_names_both(tmp_path: Path, wam: JointLog) -> None:
    path = _write(dataclasses.replace(wam, t=wam.t * 1e4), tmp_path / "t.csv")  # 0.05 Hz
    msg = _refusal(path)
    assert "milliseconds or microseconds (50 Hz in milliseconds, 50 kHz in microseconds)" in msg


def test_time_is_checked_before_positions(tmp_path: Path, wam: JointLog) -> None:
    """t in milliseconds and q in degrees: the time message comes first, so a position
    message never quotes a time that is not seconds."""
    log = dataclasses.replace(wam, t=wam.t * 1e3, q=np.rad2deg(wam.q))
    msg = _refusal(_write(log, tmp_path / "both.csv"))
    assert "milliseconds" in msg and "degree" not in msg, msg
