"""``prioctl import`` / ``export``: a robot's logs into demonstrations and back.

Round trips through every format give the same law as the recording itself; torques give
back the commanded accelerations through the dynamics; bad logs are refused in one line
naming the file and the row, and nothing is written."""

from __future__ import annotations

import hashlib
import re
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.errors import PrioctlError
from prioctl.importing import (
    PAUSE_SECONDS,
    default_sg_window,
    export_demos,
    import_log,
)
from prioctl.io.demos import load_demos
from prioctl.io.logs import JointLog, LogError, read_csv, read_log, write_csv

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "logs"
PRIMS = ("hit", "move", "orient")
FORMATS = ["csv", "npz", "rosbag", "mcap"]


def _need(fmt: str) -> None:
    if fmt == "rosbag":
        pytest.importorskip("rosbags")
    if fmt == "mcap":
        pytest.importorskip("mcap_ros2")


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from prioctl.recorder import record

    tmp = tmp_path_factory.mktemp("rec")
    return record(tmp / "demos.h5", seconds=2.0, seed=4, progress=False)


@pytest.fixture(scope="module")
def rec_law(rec: Path):  # type: ignore[no-untyped-def]
    from prioctl.laws.fit import fit_law

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # too few variants for 5 folds
        return fit_law(rec, "hit,move,orient", folds=2, progress=False)


def _import_all(folder: Path, out: Path, fmt: str, *, segments: bool = True) -> Path:
    suffix = {"csv": ".csv", "npz": ".npz", "rosbag": ".bag", "mcap": ".mcap"}[fmt]
    for k, name in enumerate(PRIMS):
        import_log(
            folder / f"{name}{suffix}",
            out,
            primitive=name,
            segments=folder / f"{name}.segments.csv" if segments else None,
            append=k > 0,
        )
    return out


def _fit(path: Path):  # type: ignore[no-untyped-def]
    from prioctl.laws.fit import fit_law

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fit_law(path, "hit,move,orient", folds=2, progress=False)


def _commands(law, demos: Path) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The law's commands on every 4th sample of every primitive of a recording."""
    out = []
    with load_demos(demos) as d:
        for n in d.primitives:
            p = d[n]
            q, qd = np.asarray(p.q), np.asarray(p.qd)
            xdd = {j: np.asarray(p.xdd[j]) for j in law.order}
            for i in range(0, len(q), 4):
                out.append(law.control(q[i], qd[i], {j: xdd[j][i] for j in law.order}))
    return np.array(out)


# -- round trips -----------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_with_accelerations_gives_the_same_law(
    rec: Path, rec_law, fmt: str, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    _need(fmt)
    files = export_demos(rec, tmp_path / "logs", fmt=fmt)
    assert sorted(f.stem for f in files) == sorted(PRIMS)
    out = _import_all(tmp_path / "logs", tmp_path / "imported.h5", fmt)
    with load_demos(rec) as a, load_demos(out) as b:
        for n in PRIMS:
            pa, pb = a[n], b[n]
            for key in ("q", "qd", "u", "u0", "tau", "variant", "clipped"):
                np.testing.assert_array_equal(getattr(pb, key), getattr(pa, key), err_msg=key)
            np.testing.assert_allclose(pb.t, pa.t, rtol=0, atol=1e-9)
            for j in PRIMS:
                np.testing.assert_array_equal(pb.xdd[j], pa.xdd[j])
                np.testing.assert_allclose(pb.x[j], pa.x[j], rtol=0, atol=1e-12)
            np.testing.assert_array_equal(pb.variants["start"], pa.variants["start"])
            np.testing.assert_array_equal(pb.variants["stop"], pa.variants["stop"])
    law = _fit(out)
    for la, lb in zip(rec_law.levels, law.levels, strict=True):
        np.testing.assert_allclose(lb.theta, la.theta, rtol=0, atol=1e-8 * np.abs(la.theta).max())
    assert law.meta["lam"] == rec_law.meta["lam"]


@pytest.mark.parametrize(
    ("fields", "tol"),
    [((), 0.05), (("qd",), 0.05)],
    ids=["positions", "positions+velocities"],
)
def test_differentiated_round_trip_within_stated_tolerance(
    rec: Path, rec_law, fields: tuple[str, ...], tol: float, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    """Velocities and accelerations from Savitzky–Golay (window 15, order 3 at 500 Hz): the
    law's commands on the recorded states within 5 % of the recording's law (1.2–2.3 %
    measured from positions only, seeds 1 and 4)."""
    export_demos(rec, tmp_path / "logs", fmt="csv", fields=fields)
    out = _import_all(tmp_path / "logs", tmp_path / "imported.h5", "csv")
    with load_demos(out) as d:
        a = d["hit"].attrs
        assert a["import_accelerations"] == "savgol"
        assert a["import_velocities"] == ("logged" if "qd" in fields else "savgol")
        assert a["import_differentiator"] == "scipy.signal.savgol_filter"
        assert int(a["import_sg_window"]) == default_sg_window(500.0) == 15
        assert int(a["import_sg_order"]) == 3
    ua, ub = _commands(rec_law, rec), _commands(_fit(out), rec)
    rel = np.linalg.norm(ub - ua) / np.linalg.norm(ua)
    assert 0 < rel < tol


def test_savgol_derivatives_of_a_polynomial_are_exact(tmp_path: Path) -> None:
    """A cubic q(t) is reproduced exactly by an order-3 Savitzky–Golay fit: q̇ and q̈ (and
    so u) equal the analytic derivatives, also at the ends and across uneven gaps."""
    from prioctl.importing import build_recording
    from prioctl.preset import load_preset

    pre = load_preset("bouncing")
    t = np.r_[np.arange(200) * 0.002, 1.0 + np.arange(150) * 0.002]  # a gap at 0.4-1.0 s
    c = np.array([0.05, -0.04, 0.03, 0.02, -0.05, 0.04, 0.03])
    q = pre.q0 + np.outer(t - 0.5, c) + np.outer((t - 0.5) ** 3, 0.3 * c)
    log = JointLog(path=tmp_path / "x.csv", format="csv", t=t, joints=pre.joints, q=q)
    r, rate = build_recording(log, primitive="hit", preset=pre)
    assert rate == pytest.approx(500.0)
    np.testing.assert_allclose(r.qd, c + 0.9 * np.outer((t - 0.5) ** 2, c), atol=1e-9)
    np.testing.assert_allclose(r.u, 1.8 * np.outer(t - 0.5, c), atol=1e-7)
    assert r.variant[199] < r.variant[200]  # the gap in time starts a variant


def test_torque_log_gives_the_recorded_accelerations(rec: Path, tmp_path: Path) -> None:
    """u = M(q)⁻¹(τ − h(q, q̇)) equals the commanded u within 1e-6 on unclipped samples; a
    torque at its limit marks the sample clipped."""
    from prioctl.importing import _torque_limits
    from prioctl.preset import load_preset

    export_demos(rec, tmp_path / "logs", fmt="csv", fields=("qd", "tau"), primitives=["hit"])
    log = read_csv(tmp_path / "logs" / "hit.csv")
    assert log.tau is not None and log.qdd is None
    pre = load_preset("bouncing")
    limits = _torque_limits(pre, pre.robot())
    log.tau[10, 1] = limits[1]  # saturate one sample's second joint
    log.tau[20, 3] = -limits[3]
    write_csv(log, tmp_path / "sat.csv")
    out = import_log(
        tmp_path / "sat.csv",
        tmp_path / "imp.h5",
        primitive="hit",
        segments=tmp_path / "logs" / "hit.segments.csv",
    )
    with load_demos(rec) as a, load_demos(out) as b:
        clipped = np.asarray(b["hit"].clipped)
        assert clipped[10] and clipped[20]
        ok = ~clipped & ~np.asarray(a["hit"].clipped)
        assert ok.sum() >= len(ok) - 2
        du = np.abs(np.asarray(b["hit"].u) - np.asarray(a["hit"].u))[ok]
        assert du.max() < 1e-6
        assert b["hit"].attrs["import_accelerations"] == "torque"


# -- what the file says ----------------------------------------------------------------------


def test_provenance_validate_and_inspect(rec: Path, tmp_path: Path) -> None:
    from prioctl.io.layout import validate_file
    from prioctl.io.summary import summarize

    export_demos(rec, tmp_path / "logs", fmt="csv", fields=("qd", "tau"), primitives=["hit"])
    src = tmp_path / "logs" / "hit.csv"
    out = import_log(src, tmp_path / "imp.h5", primitive="hit")
    assert validate_file(out) == []
    with load_demos(out) as d:
        p = d["hit"]
        assert p.imported
        a = p.attrs
        assert a["import_source"] == "hit.csv"
        assert a["import_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
        assert a["import_format"] == "csv"
        assert a["import_task_targets"] == "measured"
        assert str(a["import_variants"]).startswith("pauses")
        import prioctl

        assert a["import_prioctl_version"] == prioctl.__version__
        # measured task accelerations: J u + J̇ q̇ of every primitive, on every sample
        from prioctl.laws.diagnostics import task_kinematics

        pre = d.preset
        jac, drift = task_kinematics(
            pre.robot(), [pre.primitive(n).task for n in PRIMS], np.asarray(p.q), np.asarray(p.qd)
        )
        xdd = np.concatenate([np.asarray(p.xdd[n]) for n in PRIMS], axis=1)
        np.testing.assert_allclose(
            xdd, np.einsum("tmv,tv->tm", jac, np.asarray(p.u)) + drift, atol=1e-9
        )
    with load_demos(rec) as d:
        assert not d["hit"].imported
    text = "\n".join(summarize(out))
    assert "imported" in text and "hit.csv" in text and "accelerations torque" in text


def test_pause_rule_cuts_in_the_middle_of_a_pause(tmp_path: Path) -> None:
    """Move, rest 0.3 s, move again: two variants, cut in the middle of the rest."""
    from prioctl.importing import build_recording
    from prioctl.preset import load_preset

    pre = load_preset("bouncing")
    t = np.arange(700) * 0.002  # 1.4 s
    s = np.clip((t - 0.0) / 0.5, 0, 1) + np.clip((t - 0.8) / 0.5, 0, 1)  # ramps, rest 0.5-0.8
    smooth = np.where(s <= 1, 0.5 - 0.5 * np.cos(np.pi * s), 1.5 - 0.5 * np.cos(np.pi * (s - 1)))
    direction = np.array([0.0, 0.1, 0.0, -0.1, 0.0, 0.05, 0.0])
    q = pre.q0 + np.outer(smooth, direction)
    log = JointLog(path=tmp_path / "x.csv", format="csv", t=t, joints=pre.joints, q=q)
    r, _ = build_recording(log, primitive="hit", preset=pre)
    starts = r.variants["start"]
    assert len(starts) == 2
    cut = float(t[starts[1]])
    assert 0.5 + PAUSE_SECONDS / 4 < cut < 0.8 - PAUSE_SECONDS / 4
    assert r.variants["stop"][-1] == len(t)


def test_joint_names_mapped_with_joints_option(rec: Path, tmp_path: Path) -> None:
    export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit"])
    text = (tmp_path / "logs" / "hit.csv").read_text()
    renamed = tmp_path / "renamed.csv"
    for k in range(7, 0, -1):  # j7 first: j1 is a prefix of nothing else here
        text = text.replace(f"_j{k},", f"_wam_joint_{k},").replace(f"_j{k}\n", f"_wam_joint_{k}\n")
    renamed.write_text(text)
    seg = tmp_path / "logs" / "hit.segments.csv"
    with pytest.raises(PrioctlError, match=r"wam_joint_1.*not a joint of the robot.*--joints"):
        import_log(renamed, tmp_path / "x.h5", primitive="hit", segments=seg)
    assert not (tmp_path / "x.h5").exists()
    names = [f"wam_joint_{k}" for k in range(1, 8)]
    a = import_log(renamed, tmp_path / "a.h5", primitive="hit", segments=seg, joints=names)
    b = import_log(tmp_path / "logs" / "hit.csv", tmp_path / "b.h5", primitive="hit", segments=seg)
    with load_demos(a) as da, load_demos(b) as db:
        np.testing.assert_array_equal(da["hit"].u, db["hit"].u)
        np.testing.assert_array_equal(da["hit"].q, db["hit"].q)
    # a permuted --joints list permutes the columns
    perm = [names[k] for k in (1, 0, 2, 3, 4, 5, 6)]
    c = import_log(renamed, tmp_path / "c.h5", primitive="hit", segments=seg, joints=perm)
    with load_demos(c) as dc, load_demos(b) as db:
        np.testing.assert_array_equal(np.asarray(dc["hit"].q)[:, 0], np.asarray(db["hit"].q)[:, 1])


def test_committed_logs_of_every_format_import_alike() -> None:
    """tests/data/logs/hit.* (made by ``prioctl export``) read to the same numbers."""
    logs = {}
    for fmt, suffix in (("csv", ".csv"), ("npz", ".npz"), ("rosbag", ".bag"), ("mcap", ".mcap")):
        try:
            logs[fmt] = read_log(DATA / f"hit{suffix}")
        except LogError as exc:
            if "pip install" in str(exc):
                continue
            raise
    ref = logs["csv"]
    assert ref.n_samples >= 100 and ref.qdd is not None and ref.xdd is not None
    for fmt, log in logs.items():
        assert log.joints == ref.joints and log.targets == ref.targets, fmt
        np.testing.assert_allclose(log.t, ref.t, rtol=0, atol=1e-9, err_msg=fmt)
        for key in ("q", "qd", "qdd", "tau", "xdd"):
            np.testing.assert_array_equal(getattr(log, key), getattr(ref, key), err_msg=fmt)


# -- bad input -------------------------------------------------------------------------------


def _csv_variant(src: Path, dst: Path, edit) -> Path:  # type: ignore[no-untyped-def]
    lines = src.read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    dst.write_text("\n".join(edit(lines, head)) + "\n")
    return dst


def _drop_column(name: str):  # type: ignore[no-untyped-def]
    def edit(lines: list[str], head: int) -> list[str]:
        cols = lines[head].split(",")
        k = cols.index(name)
        return [
            line
            if line.startswith("#")
            else ",".join(c for i, c in enumerate(line.split(",")) if i != k)
            for line in lines
        ]

    return edit


def _set_cell(row: int, col: str, value: str):  # type: ignore[no-untyped-def]
    def edit(lines: list[str], head: int) -> list[str]:
        k = lines[head].split(",").index(col)
        cells = lines[head + 1 + row].split(",")
        cells[k] = value
        lines[head + 1 + row] = ",".join(cells)
        return lines

    return edit


def _swap_rows(a: int, b: int):  # type: ignore[no-untyped-def]
    def edit(lines: list[str], head: int) -> list[str]:
        lines[head + 1 + a], lines[head + 1 + b] = lines[head + 1 + b], lines[head + 1 + a]
        return lines

    return edit


def _rename(old: str, new: str):  # type: ignore[no-untyped-def]
    def edit(lines: list[str], head: int) -> list[str]:
        lines[head] = ",".join(new if c == old else c for c in lines[head].split(","))
        return lines

    return edit


def _keep_rows(n: int):  # type: ignore[no-untyped-def]
    def edit(lines: list[str], head: int) -> list[str]:
        return lines[: head + 1 + n]

    return edit


def _convert(columns: str, unit: Callable[[float], float]):  # type: ignore[no-untyped-def]
    """Every sample of the columns whose names match the regular expression ``columns``, in
    another unit."""

    def edit(lines: list[str], head: int) -> list[str]:
        cols = lines[head].split(",")
        ks = {i for i, c in enumerate(cols) if re.fullmatch(columns, c)}
        out = lines[: head + 1]
        for line in lines[head + 1 :]:
            cells = line.split(",")
            out.append(
                ",".join(repr(unit(float(c))) if i in ks else c for i, c in enumerate(cells))
            )
        return out

    return edit


def _to_degrees(x: float) -> float:
    return x * 180 / np.pi


def _to_ms(x: float) -> float:
    return x * 1000


BAD = {
    # name: (edit, message pattern, location pattern)
    "missing q column": (_drop_column("q_j3"), r"qd_<joint>|q_j3|lacks", None),
    "missing time": (_drop_column("t"), r"no column 't'", None),
    "time not increasing": (_swap_rows(40, 41), r"does not increase", r"line \d+"),
    "time repeated": (_set_cell(41, "t", "0.08"), r"does not increase", r"line \d+"),
    "NaN in a sample": (_set_cell(17, "q_j5", "nan"), r"q_j5 is nan.*finite", r"line \d+"),
    "Inf in a sample": (_set_cell(33, "qdd_j2", "inf"), r"qdd_j2 is inf.*finite", r"line \d+"),
    "text in a sample": (_set_cell(5, "tau_j1", "1.0e"), r"not a number", r"line \d+"),
    "joint the robot lacks": (_rename("q_j7", "q_wrist"), r"wrist", None),
    "too few samples": (_keep_rows(12), r"12 samples, fewer than the 20 a fit needs", None),
    "degrees": (_convert(r"q_.*", _to_degrees), r"degrees", r"line \d+"),
    "velocities in degrees": (_convert(r"qd_.*", _to_degrees), r"qd_j\d.*degrees per second", None),
    "time in milliseconds": (_convert("t", _to_ms), r"t must be in seconds", None),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_csv_is_refused_in_one_line_and_nothing_is_written(
    rec: Path, tmp_path: Path, case: str
) -> None:
    export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit"])
    edit, pattern, loc = BAD[case]
    bad = _csv_variant(tmp_path / "logs" / "hit.csv", tmp_path / "bad.csv", edit)
    out = tmp_path / "out.h5"
    with pytest.raises(PrioctlError) as info:
        import_log(bad, out, primitive="hit")
    msg = str(info.value)
    assert "\n" not in msg
    assert "bad.csv" in msg
    assert re.search(pattern, msg), msg
    if loc:
        assert re.search(loc, msg), msg
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []
    # the CLI: one line, exit 1, no traceback, and an existing file is left as it was
    from prioctl_cli.main import cli

    out.write_bytes(b"precious")
    r = CliRunner().invoke(
        cli, ["import", str(bad), "--primitive", "hit", "-o", str(out), "--force"]
    )
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1
    assert out.read_bytes() == b"precious"


def test_the_line_number_is_the_file_s(rec: Path, tmp_path: Path) -> None:
    export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit"])
    src = tmp_path / "logs" / "hit.csv"
    lines = src.read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    bad = _csv_variant(src, tmp_path / "bad.csv", _set_cell(17, "q_j5", "nan"))
    with pytest.raises(LogError, match=rf"line {head + 1 + 17 + 1}\b"):
        read_log(bad)


@pytest.mark.parametrize("fmt", ["rosbag", "mcap"])
def test_bad_bags_are_refused_in_one_line(rec: Path, tmp_path: Path, fmt: str) -> None:
    _need(fmt)
    files = export_demos(rec, tmp_path / "logs", fmt=fmt, primitives=["hit"])
    src = files[0]
    out = tmp_path / "out.h5"
    # a topic the bag lacks
    with pytest.raises(PrioctlError, match=r"/no_such_topic") as info:
        import_log(src, out, primitive="hit", topic="/no_such_topic")
    assert "\n" not in str(info.value) and src.name in str(info.value)
    # truncated at several places
    data = src.read_bytes()
    for frac in (0.2, 0.5, 0.8, 0.97):
        cut = tmp_path / f"cut{src.suffix}"
        cut.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(PrioctlError) as info:
            import_log(cut, out, primitive="hit")
        msg = str(info.value)
        assert "\n" not in msg and cut.name in msg, msg
    assert not out.exists()


def test_segments_file_errors(rec: Path, tmp_path: Path) -> None:
    export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit"])
    src = tmp_path / "logs" / "hit.csv"
    cases = {
        "0.5,0.2\n": r"start < stop",
        "0.0,0.5\n0.4,0.9\n": r"overlap",
        "0.0,0.5,1\n": r"start,stop",
        "50,60\n": r"holds no sample",
        "# only a comment\n": r"no segments",
    }
    for text, pattern in cases.items():
        seg = tmp_path / "seg.csv"
        seg.write_text(text)
        with pytest.raises(PrioctlError, match=pattern) as info:
            import_log(src, tmp_path / "o.h5", primitive="hit", segments=seg)
        assert "seg.csv" in str(info.value)
    assert not (tmp_path / "o.h5").exists()
    # samples outside the segments are left out, with a warning
    seg.write_text("start,stop\n0.0,0.5\n0.6,1.0\n")
    with pytest.warns(RuntimeWarning, match="in no segment"):
        out = import_log(src, tmp_path / "o.h5", primitive="hit", segments=seg)
    with load_demos(out) as d:
        t = np.asarray(d["hit"].t)
        assert t.max() < 1.0 and not ((t >= 0.5) & (t < 0.6)).any()
        assert len(d["hit"].variants["start"]) == 2


def test_existing_output_and_append_rules(rec: Path, tmp_path: Path) -> None:
    export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit", "move"])
    out = tmp_path / "d.h5"
    shutil.copy(rec, out)
    before = out.read_bytes()
    with pytest.raises(PrioctlError, match=r"exists.*--append.*--force"):
        import_log(tmp_path / "logs" / "hit.csv", out, primitive="hit")
    with pytest.raises(PrioctlError, match=r"already holds.*--overwrite"):
        import_log(tmp_path / "logs" / "hit.csv", out, primitive="hit", append=True)
    assert out.read_bytes() == before
    import_log(tmp_path / "logs" / "hit.csv", out, primitive="hit", append=True, overwrite=True)
    with load_demos(out) as d:
        assert d["hit"].imported and not d["move"].imported  # the others kept as they were
    with pytest.raises(PrioctlError, match=r"exists.*--force"):
        export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit"])


def test_cli_export_import_round_trip(rec: Path, tmp_path: Path) -> None:
    from prioctl_cli.main import cli

    r = CliRunner().invoke(cli, ["export", str(rec), "-o", str(tmp_path / "logs"), "--quiet"])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "logs").iterdir()) == sorted(
        [f"{n}.csv" for n in PRIMS] + [f"{n}.segments.csv" for n in PRIMS]
    )
    out = tmp_path / "imp.h5"
    for k, n in enumerate(PRIMS):
        args = ["import", str(tmp_path / "logs" / f"{n}.csv"), "--primitive", n, "-o", str(out)]
        args += ["--segments", str(tmp_path / "logs" / f"{n}.segments.csv"), "--quiet"]
        r = CliRunner().invoke(cli, args + (["--append"] if k else []))
        assert r.exit_code == 0, r.output
    with load_demos(rec) as a, load_demos(out) as b:
        for n in PRIMS:
            np.testing.assert_array_equal(b[n].u, a[n].u)
    r = CliRunner().invoke(cli, ["import", "--help"])
    assert "Savitzky-Golay" in r.output and "--sg-window" in r.output and "15 at 500 Hz" in r.output


# -- fuzz ------------------------------------------------------------------------------------


def test_csv_reader_fuzz(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Mutated CSV text: the reader returns a log or raises prioctl's own one-line error."""
    hypothesis = pytest.importorskip("hypothesis")
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    base = "# a log\nt,q_j1,q_j2,qd_j1,qd_j2\n" + "".join(
        f"{k * 0.002!r},{0.1 * k},{-0.2},{1.5},{0.0}\n" for k in range(6)
    )
    folder = tmp_path_factory.mktemp("fuzz")
    counter = iter(range(10**9))

    @settings(
        max_examples=150,
        deadline=2000,
        suppress_health_check=[HealthCheck.function_scoped_fixture],
        database=None,
    )
    @given(
        st.lists(
            st.tuples(
                st.integers(0, len(base)),
                st.integers(0, 8),
                st.text(
                    alphabet=st.sampled_from(list(',\n\r"#e.-+0123456789tnaifq_ \x00\ufeff')),
                    max_size=8,
                ),
            ),
            max_size=5,
        ),
        st.binary(max_size=6),
    )
    def check(edits: list[tuple[int, int, str]], raw: bytes) -> None:
        text = base
        for pos, cut, insert in edits:
            pos = min(pos, len(text))
            text = text[:pos] + insert + text[pos + cut :]
        path = folder / f"f{next(counter)}.csv"
        path.write_bytes(text.encode("utf-8", "surrogatepass") + raw)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                log = read_log(path)
        except PrioctlError as exc:
            assert "\n" not in str(exc)
            return
        assert np.isfinite(log.q).all() and (np.diff(log.t) > 0).all()
        assert log.q.shape == (log.n_samples, len(log.joints))

    assert hypothesis is not None
    check()


# -- what real logs do -------------------------------------------------------------------------


def test_a_dropped_sample_is_bridged_not_differentiated_across(rec: Path, tmp_path: Path) -> None:
    """One message missing in a positions-only log: the run is resampled onto an even grid
    for the filter, so the accelerations next to the hole stay as good as elsewhere."""
    export_demos(rec, tmp_path / "logs", fmt="csv", fields=(), primitives=["hit"])
    full = read_csv(tmp_path / "logs" / "hit.csv")
    keep = np.r_[0:300, 301 : full.n_samples]
    holed = full.subset(keep)
    write_csv(holed, tmp_path / "holed.csv")
    a = import_log(tmp_path / "logs" / "hit.csv", tmp_path / "a.h5", primitive="hit")
    b = import_log(tmp_path / "holed.csv", tmp_path / "b.h5", primitive="hit")
    with load_demos(a) as da, load_demos(b) as db, load_demos(rec) as dr:
        assert int(db["hit"].attrs["import_resampled_runs"]) == 1
        assert int(da["hit"].attrs["import_resampled_runs"]) == 0
        u_true = np.asarray(dr["hit"].u)[keep]
        ua, ub = np.asarray(da["hit"].u)[keep], np.asarray(db["hit"].u)
        near = slice(290, 310)  # around the hole
        err_a = np.sqrt(np.mean((ua[near] - u_true[near]) ** 2))
        err_b = np.sqrt(np.mean((ub[near] - u_true[near]) ** 2))
        scale = np.sqrt(np.mean(u_true**2))
        assert err_b < 2 * err_a + 0.02 * scale


def test_append_a_second_log_with_jittered_time(rec: Path, tmp_path: Path) -> None:
    export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit", "move"])
    out = import_log(tmp_path / "logs" / "hit.csv", tmp_path / "d.h5", primitive="hit")
    log = read_csv(tmp_path / "logs" / "move.csv")
    rng = np.random.default_rng(0)
    log.t = log.t + rng.uniform(-4e-4, 4e-4, log.n_samples)  # 0.4 ms of jitter, still sorted
    write_csv(log, tmp_path / "move_jitter.csv")
    import_log(tmp_path / "move_jitter.csv", out, primitive="move", append=True)
    with load_demos(out) as d:
        assert d.primitives == ("hit", "move")
        assert float(d.teacher["control_rate"]) == pytest.approx(500.0, rel=1e-9)
    # another preset's primitive cannot be appended
    with pytest.raises(PrioctlError, match=r"does not trace|another robot|preset"):
        import_log(
            tmp_path / "logs" / "hit.csv", out, primitive="height", preset="bouncing5", append=True
        )


def test_joints_option_ignores_other_joints(rec: Path, tmp_path: Path) -> None:
    export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit"])
    log = read_csv(tmp_path / "logs" / "hit.csv")
    n = log.n_samples
    extra = np.full((n, 2), np.nan)  # two finger joints with NaN torques

    def widen(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.concatenate([a, np.zeros((n, 2))], axis=1)

    wide = JointLog(
        path=log.path,
        format="csv",
        t=log.t,
        joints=(*log.joints, "finger1", "finger2"),
        q=widen(log.q),  # type: ignore[arg-type]
        qd=widen(log.qd),
        qdd=widen(log.qdd),
        tau=np.concatenate([log.tau, extra], axis=1),  # type: ignore[list-item]
        targets=log.targets,
        xdd=log.xdd,
    )
    write_csv(wide, tmp_path / "wide.csv")
    seg = tmp_path / "logs" / "hit.segments.csv"
    with pytest.raises(PrioctlError, match=r"finger1|tau_finger1"):
        import_log(tmp_path / "wide.csv", tmp_path / "x.h5", primitive="hit", segments=seg)
    names = list(log.joints)
    a = import_log(
        tmp_path / "wide.csv", tmp_path / "a.h5", primitive="hit", segments=seg, joints=names
    )
    with load_demos(a) as da, load_demos(rec) as dr:
        np.testing.assert_array_equal(da["hit"].u, dr["hit"].u)
    with pytest.raises(PrioctlError, match="named twice"):
        import_log(
            tmp_path / "wide.csv",
            tmp_path / "y.h5",
            primitive="hit",
            joints=[names[0], *names[:-1]],
        )
    assert not (tmp_path / "y.h5").exists()


def test_bag_with_more_joints_than_the_robot(rec: Path, tmp_path: Path) -> None:
    """A JointState with the arm and two fingers, commands for all nine joints: --joints
    picks the arm's seven, the fingers are neither read nor required."""
    pytest.importorskip("mcap_ros2")
    from prioctl.io.ros import write_mcap

    export_demos(rec, tmp_path / "logs", fmt="csv", primitives=["hit"])
    log = read_csv(tmp_path / "logs" / "hit.csv")
    n = log.n_samples

    def widen(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.concatenate([a, np.ones((n, 2))], axis=1)

    wide = JointLog(
        path=log.path,
        format="mcap",
        t=log.t,
        joints=(*log.joints, "finger1", "finger2")[::-1],
        q=widen(log.q)[:, ::-1],  # type: ignore[index]
        qd=widen(log.qd)[:, ::-1],  # type: ignore[index]
        qdd=widen(log.qdd)[:, ::-1],  # type: ignore[index]
        tau=widen(log.tau)[:, ::-1],  # type: ignore[index]
        targets=log.targets,
        xdd=log.xdd,
    )
    write_mcap(wide, tmp_path / "wide.mcap")
    got = read_log(tmp_path / "wide.mcap", joints=list(log.joints))
    assert got.joints == log.joints
    for key in ("q", "qd", "qdd", "tau"):
        np.testing.assert_array_equal(getattr(got, key), getattr(log, key), err_msg=key)


def test_torques_that_are_not_the_model_s_are_warned_about(rec: Path, tmp_path: Path) -> None:
    export_demos(rec, tmp_path / "logs", fmt="csv", fields=("qd", "tau"), primitives=["hit"])
    seg = tmp_path / "logs" / "hit.segments.csv"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import_log(tmp_path / "logs" / "hit.csv", tmp_path / "a.h5", primitive="hit", segments=seg)
    assert not [w for w in caught if "logged torques" in str(w.message)]
    log = read_csv(tmp_path / "logs" / "hit.csv")
    assert log.tau is not None
    log.tau = log.tau * 0.5  # e.g. a driver reporting half the joint torque
    write_csv(log, tmp_path / "half.csv")
    with pytest.warns(RuntimeWarning, match=r"logged torques .* differ .* by \d+%"):
        import_log(tmp_path / "half.csv", tmp_path / "b.h5", primitive="hit", segments=seg)
