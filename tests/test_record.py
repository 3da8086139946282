"""`record`: reproducible, faithful to the teacher, crash-safe, appendable, and strict about
bad input before any work is done."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.errors import PrioctlError
from prioctl.io.demos import load_demos, write_demos
from prioctl.preset import Preset, data_dir, load_preset
from prioctl.recorder import record
from prioctl.tasks import SiteQuantities, TaskStack
from prioctl_cli.main import cli

SHORT = 0.6  # [s] per primitive: a few variants each


@pytest.fixture(scope="module")
def demos_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "demos.h5"
    record(out, seconds=SHORT, seed=3, progress=False)
    return out


def _arrays(path: Path) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, obj: object) -> None:
            # /integrity holds the checksums of every member, created_utc's among them:
            # a file written at another second has another manifest, the same data
            if isinstance(obj, h5py.Dataset) and not name.startswith("integrity"):
                out[name] = obj[()]

        f.visititems(visit)
    return out


def test_same_seed_gives_bit_identical_arrays(demos_path: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.h5"
    record(again, seconds=SHORT, seed=3, progress=False)
    a, b = _arrays(demos_path), _arrays(again)
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k
        else:
            assert a[k] == b[k], k


def test_different_seeds_give_different_variants(demos_path: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.h5"
    record(other, seconds=SHORT, seed=4, primitives=["hit"], progress=False)
    with load_demos(demos_path) as a, load_demos(other) as b:
        assert not np.array_equal(a["hit"].variants["g"], b["hit"].variants["g"])
        assert not np.array_equal(a["hit"].q, b["hit"].q)


def test_a_primitive_recorded_alone_equals_the_same_primitive_recorded_with_others(
    demos_path: Path, tmp_path: Path
) -> None:
    alone = tmp_path / "alone.h5"
    record(alone, seconds=SHORT, seed=3, primitives=["orient"], progress=False)
    with load_demos(demos_path) as a, load_demos(alone) as b:
        np.testing.assert_array_equal(a["orient"].q, b["orient"].q)


def test_recorded_command_meets_the_active_task_where_not_clipped(demos_path: Path) -> None:
    """J(q) u + J̇(q, q̇) q̇ = recorded desired ẍ of the active primitive (teacher's top task)."""
    with load_demos(demos_path) as d:
        pre = d.preset
        robot = pre.robot()
        for name in d.primitives:
            pd = d[name]
            stack = TaskStack([pre.primitive(name).task])
            ok = ~pd.clipped
            assert ok.any()
            xdd = pd.xdd[name]
            worst = 0.0
            for i in np.flatnonzero(ok):
                site = SiteQuantities.from_kinematics(robot.site_kinematics(pd.q[i], pd.qd[i]))
                st = stack.evaluate(site)
                worst = max(worst, float(np.abs(st.jacobian @ pd.u[i] + st.drift - xdd[i]).max()))
            assert worst < 1e-6, (name, worst)
            # and the stored task state is the robot's
            i = len(pd.t) // 2
            site = SiteQuantities.from_kinematics(robot.site_kinematics(pd.q[i], pd.qd[i]))
            assert pd.traced == pre.primitive_names
            for j in pd.traced:
                st = pre.primitive(j).task.evaluate(site)
                np.testing.assert_allclose(pd.x[j][i], st.x, atol=1e-12)
                np.testing.assert_allclose(pd.xd[j][i], st.xd, atol=1e-12)


def test_clipped_samples_are_flagged(tmp_path: Path) -> None:
    """With violent exploration some torques clip: exactly those samples are flagged and
    their stored torque is the clipped computed torque."""
    out = tmp_path / "wild.h5"
    record(out, seconds=0.4, noise=400.0, primitives=["orient"], progress=False)
    with load_demos(out) as d:
        from prioctl.sim import Simulation

        pre = d.preset
        robot = pre.robot()
        lim = Simulation(pre, robot).torque_limit
        pd = d["orient"]
        assert pd.clipped.any() and not pd.clipped.all()
        for i in range(len(pd.t)):
            wanted = robot.inverse_dynamics(pd.q[i], pd.qd[i], pd.u[i])
            over = bool(np.any(np.abs(wanted) > lim))
            assert over == bool(pd.clipped[i]), i
            np.testing.assert_allclose(pd.tau[i], np.clip(wanted, -lim, lim), rtol=1e-12, atol=1e-9)


def test_samples_and_variants_are_consistent(demos_path: Path) -> None:
    with load_demos(demos_path) as d:
        for name in d.primitives:
            pd = d[name]
            v = pd.variants
            n = len(pd.t)
            assert n == round(SHORT * 500)
            np.testing.assert_allclose(np.diff(pd.t), 1 / 500)
            assert v["start"][0] == 0 and v["stop"][-1] == n
            np.testing.assert_array_equal(v["start"][1:], v["stop"][:-1])
            for k, (a, b) in enumerate(zip(v["start"], v["stop"], strict=True)):
                assert np.all(pd.variant[a:b] == k)
            np.testing.assert_allclose(v["y0"], pd.x[name][v["start"]], atol=1e-12)
            # each variant can be re-drawn from its stored seed
            ranges = d.preset.primitive(name).variants
            for k, entropy in enumerate(v["seed"]):
                rng = np.random.default_rng(entropy.tolist())
                assert rng.uniform(*ranges.duration) == v["duration"][k]
            z = pd.z[name]
            assert np.all((z > 0) & (z <= 1))
            assert z[0] == 1.0


def test_round_trip_write_load_write_is_identical(demos_path: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy.h5"
    with load_demos(demos_path) as d:
        recs = {n: d.recording(n) for n in d.primitives}
        write_demos(copy, recs, preset=d.preset, teacher=d.teacher_settings())
    a, b = _arrays(demos_path), _arrays(copy)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    with h5py.File(demos_path) as fa, h5py.File(copy) as fb:
        for key in ("prioctl_format", "robot_sha256", "preset_name", "prioctl_version"):
            assert fa.attrs[key] == fb.attrs[key]

        def attrs(f: h5py.File) -> dict[str, dict[str, object]]:
            out: dict[str, dict[str, object]] = {}
            f.visititems(lambda n, o: out.__setitem__(n, {k: o.attrs[k] for k in o.attrs}))
            return {k: v for k, v in out.items() if not k.startswith("integrity")}

        ta, tb = attrs(fa), attrs(fb)
        assert ta.keys() == tb.keys()
        for k in ta:
            for key, val in ta[k].items():
                np.testing.assert_array_equal(val, tb[k][key], err_msg=f"{k}@{key}")


def _chunks(ds: h5py.Dataset) -> list[tuple[int, int]]:
    if ds.chunks is None:
        return [(ds.id.get_offset() or 0, ds.id.get_storage_size())]
    return [
        (info.byte_offset, info.size)
        for info in (ds.id.get_chunk_info(i) for i in range(ds.id.get_num_chunks()))
    ]


def test_appending_adds_a_group_and_leaves_the_others_byte_identical(tmp_path: Path) -> None:
    out = tmp_path / "grow.h5"
    record(out, seconds=0.3, primitives=["hit"], progress=False)
    before = out.read_bytes()
    record(out, seconds=0.3, primitives=["move"], append=True, progress=False)
    with h5py.File(out) as f:
        assert set(f["primitives"]) == {"hit", "move"}
        raw = out.read_bytes()
        checked = 0

        def same(name: str, obj: object) -> None:
            nonlocal checked
            if isinstance(obj, h5py.Dataset):
                for off, size in _chunks(obj):
                    assert raw[off : off + size] == before[off : off + size], name
                    checked += 1

        f["primitives/hit"].visititems(same)
        assert checked > 10
    with pytest.raises(PrioctlError, match="already holds primitive"):
        record(out, seconds=0.3, primitives=["hit"], append=True, progress=False)
    record(
        out, seconds=0.3, primitives=["hit"], append=True, overwrite=True, seed=9, progress=False
    )
    with load_demos(out) as d:
        assert d["hit"].attrs["seed"] == 9 and set(d.primitives) == {"hit", "move"}


def test_validate_passes_on_every_file_the_recorder_writes(tmp_path: Path) -> None:
    from prioctl.io.layout import validate_file
    from prioctl.preset import shipped_presets

    for name in shipped_presets():
        out = tmp_path / f"{name}.h5"
        record(out, preset=name, seconds=0.2, progress=False)
        assert validate_file(out) == []


def test_sigkill_part_way_leaves_the_previous_file_or_nothing(tmp_path: Path) -> None:
    out = tmp_path / "kill.h5"
    code = (
        "import sys; from prioctl.recorder import record; "
        "print('started', flush=True); "
        f"record({str(out)!r}, seconds=60, force=True, progress=False)"
    )
    for existing in (False, True):
        if existing:
            record(out, seconds=0.2, progress=False)
            before = out.read_bytes()
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None and proc.stdout.readline().strip() == "started"
        time.sleep(2.5)  # well inside the recording (~180 s simulated)
        assert proc.poll() is None
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        if existing:
            assert out.read_bytes() == before
            from prioctl.io.layout import validate_file

            assert validate_file(out) == []
        else:
            assert not out.exists()
        assert [p.name for p in tmp_path.iterdir() if p.name != out.name] == []


# -- bad input: one line, non-zero exit, nothing written ------------------------------------


def _cli(args: list[str]) -> tuple[int, str]:
    res = CliRunner().invoke(cli, ["record", "--quiet", *args])
    return res.exit_code, res.output


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--primitive", "jump"], "Unknown primitive 'jump'.*'hit', 'move', 'orient'"),
        (["--primitive", "hit", "--primitive", "hit"], "distinct"),
        (["--seconds", "0"], "'seconds'.*> 0"),
        (["--seconds", "-1"], "'seconds'"),
        (["--rate", "300"], "divisor of the physics rate 2000 Hz"),
        (["--noise", "-1"], "'noise'"),
    ],
)
def test_bad_arguments_fail_in_one_line_and_write_nothing(
    tmp_path: Path, args: list[str], match: str
) -> None:
    out = tmp_path / "d.h5"
    code, text = _cli([*args, "-o", str(out)])
    assert code != 0
    lines = text.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in text, text
    import re

    assert re.search(match, lines[0]), lines[0]
    assert list(tmp_path.iterdir()) == []


def test_bad_outputs_fail_in_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    cases = [
        (tmp_path, "is a directory"),
        (blocker / "d.h5", "is not a folder"),
        (tmp_path / "missing" / "d.h5", "does not exist"),
        (Path("/proc/prioctl-test.h5"), "not writable"),
    ]
    for out, match in cases:
        code, text = _cli(["--seconds", "0.1", "-o", str(out)])
        assert code != 0 and match in text and len(text.strip().splitlines()) == 1, text


def test_existing_file_needs_force_or_append(tmp_path: Path) -> None:
    out = tmp_path / "d.h5"
    out.write_bytes(b"precious")
    code, text = _cli(["--seconds", "0.1", "-o", str(out)])
    assert code != 0 and "--force" in text
    assert out.read_bytes() == b"precious"
    code, text = _cli(["--seconds", "0.1", "--append", "-o", str(out)])
    assert code != 0 and "not an HDF5 file" in text
    assert out.read_bytes() == b"precious"
    code, _ = _cli(["--seconds", "0.1", "--force", "-o", str(out)])
    assert code == 0 and out.read_bytes() != b"precious"


def test_appending_to_a_truncated_file_fails_and_keeps_it(tmp_path: Path, demos_path: Path) -> None:
    out = tmp_path / "cut.h5"
    out.write_bytes(demos_path.read_bytes()[: demos_path.stat().st_size // 2])
    before = out.read_bytes()
    code, text = _cli(["--seconds", "0.1", "--append", "--primitive", "hit", "-o", str(out)])
    assert code != 0 and len(text.strip().splitlines()) == 1, text
    assert out.read_bytes() == before


def test_appending_with_another_robot_fails(tmp_path: Path) -> None:
    robot = (
        (data_dir() / "wam7.xml").read_text(encoding="utf-8").replace('mass="10.77"', 'mass="11"')
    )
    (tmp_path / "wam7.xml").write_text(robot, encoding="utf-8")
    (tmp_path / "bouncing_scene.xml").write_text(
        (data_dir() / "bouncing_scene.xml").read_text(encoding="utf-8"), encoding="utf-8"
    )
    (tmp_path / "heavy.toml").write_text(
        (data_dir() / "bouncing.toml").read_text(encoding="utf-8"), encoding="utf-8"
    )
    out = tmp_path / "d.h5"
    record(out, preset=tmp_path / "heavy.toml", seconds=0.1, primitives=["hit"], progress=False)
    before = out.read_bytes()
    code, text = _cli(["--seconds", "0.1", "--append", "--primitive", "move", "-o", str(out)])
    assert code != 0 and "another robot" in text, text
    assert out.read_bytes() == before


def test_preset_object_and_name_record_the_same(tmp_path: Path, preset: Preset) -> None:
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    record(a, preset=preset, seconds=0.1, primitives=["hit"], progress=False)
    record(b, preset="bouncing", seconds=0.1, primitives=["hit"], progress=False)
    with load_demos(a) as da, load_demos(b) as db:
        np.testing.assert_array_equal(da["hit"].u, db["hit"].u)
        assert da.preset.text == load_preset("bouncing").text


def test_appending_needs_the_same_teacher_settings_and_never_with_force(tmp_path: Path) -> None:
    out = tmp_path / "d.h5"
    record(out, seconds=0.1, primitives=["hit"], progress=False)
    before = out.read_bytes()
    for kw, what in (({"rate": 250.0}, "control_rate"), ({"metric": "inertia"}, "metric")):
        with pytest.raises(PrioctlError, match=what):
            record(out, seconds=0.1, primitives=["move"], append=True, progress=False, **kw)  # type: ignore[arg-type]
    with pytest.raises(PrioctlError, match="'force'"):
        record(out, seconds=0.1, primitives=["move"], append=True, force=True, progress=False)
    assert out.read_bytes() == before


def test_exploration_and_variant_draws_are_distinct_streams(demos_path: Path) -> None:
    with load_demos(demos_path) as d:
        seeds = d["hit"].variants["seed"]
        assert seeds.shape[1] == 4 and np.all(seeds[:, 2] == 1)
        k = d.preset.primitive_names.index("hit")
        noise = np.random.default_rng([3, k, 0]).random(4)
        first = np.random.default_rng(seeds[0].tolist()).random(4)
        assert not np.allclose(noise, first)


def test_recorded_states_stay_in_the_well_conditioned_region(demos_path: Path) -> None:
    """The same checks as for q₀ (posture_report), on every recorded sample."""
    from prioctl.posture import posture_report

    with load_demos(demos_path) as d:
        robot = d.preset.robot()
        tasks = [p.task for p in d.preset.primitives.values()]
        for name in d.primitives:
            for q in d[name].q:
                rep = posture_report(robot, q, tasks)
                assert rep.sigma_min > 0.15, (name, rep)
                assert rep.limit_margin >= 0.4, (name, rep)
