"""`[record].hold`: where the primitives that are not being demonstrated regulate.

``"home"`` (the default) must record exactly what the recorder always recorded;
``"drawn"`` holds each of them, per variant, at a goal drawn from its own record ranges,
from a stream of its own (the demonstrated primitive's draws are unchanged)."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from prioctl.errors import PrioctlError
from prioctl.io.demos import load_demos
from prioctl.preset import HOLD_MODES, data_dir, load_preset
from prioctl.recorder import held_target, record
from prioctl.tasks import TaskStack

SHORT = 2.5  # [s] per primitive: at least three variants each
SEED = 5


def _preset_with(tmp_path: Path, hold: str | None, name: str = "p") -> Path:
    """bouncing.toml in tmp_path, with ``hold = ...`` added to its [record] table."""
    for f in ("wam7.xml", "bouncing_scene.xml"):
        (tmp_path / f).write_text((data_dir() / f).read_text(encoding="utf-8"), encoding="utf-8")
    text = (data_dir() / "bouncing.toml").read_text(encoding="utf-8")
    if hold is not None:
        text, n = re.subn(r"(?m)^\[record\]$", f'[record]\nhold = "{hold}"', text)
        assert n == 1
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _arrays(path: Path) -> dict[str, object]:
    out: dict[str, object] = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, obj: object) -> None:
            # the manifest holds created_utc; /robot/preset is the preset's own text
            keep = not name.startswith("integrity") and name != "robot/preset"
            if isinstance(obj, h5py.Dataset) and keep:
                out[name] = obj[()]

        f.visititems(visit)
    return out


def _same(a: dict[str, object], b: dict[str, object]) -> bool:
    if a.keys() != b.keys():
        return False
    for k, va in a.items():
        vb = b[k]
        if isinstance(va, np.ndarray):
            assert isinstance(vb, np.ndarray)
            if va.dtype != vb.dtype or va.tobytes() != vb.tobytes():
                return False
        elif va != vb:
            return False
    return True


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("hold")
    out = {}
    for label, hold in (("default", None), ("home", "home"), ("drawn", "drawn")):
        out[label] = tmp / f"{label}.h5"
        record(out[label], preset=_preset_with(tmp, hold, label), seconds=SHORT, seed=SEED,
               progress=False)  # fmt: skip
    return out


def test_default_is_home_and_bit_identical_to_an_explicit_home(files: dict[str, Path]) -> None:
    assert load_preset("bouncing").record.hold == "home"
    assert _same(_arrays(files["default"]), _arrays(files["home"]))
    with load_demos(files["home"]) as d:
        assert d.preset.record.hold == "home"


def test_drawn_holds_the_others_at_goals_within_their_ranges(files: dict[str, Path]) -> None:
    with load_demos(files["drawn"]) as d, load_demos(files["home"]) as h:
        pre = d.preset
        assert pre.record.hold == "drawn"  # the embedded preset text says how it was recorded
        stack = TaskStack([pre.primitive(n).task for n in pre.primitive_names])
        robot = pre.robot()
        home_x = stack.evaluate_state(robot, pre.q0, np.zeros(robot.nv)).x
        for name in d.primitives:
            pd, ph = d[name], h[name]
            v = pd.variants
            assert len(v["start"]) >= 3
            # the demonstrated primitive's own draws are those of hold = "home"
            for key in ("duration", "g", "gd", "seed"):
                np.testing.assert_array_equal(v[key], ph.variants[key])
            for k_held, held in enumerate(pre.primitive_names):
                if held == name:
                    continue
                sl = stack.slices[k_held]
                off = pre.primitive(held).variants.goal_offset
                drawn = [
                    held_target(pre, held, home_x[sl], SEED, i, v["duration"][i])
                    for i in range(len(v["start"]))
                ]
                goals = np.array([g for g, _ in drawn])
                t_held = np.array([t for _, t in drawn])
                lo, hi = pre.primitive(held).variants.duration
                assert np.all((t_held >= lo) & (t_held <= hi))
                # differ per variant, inside the held primitive's own ranges
                assert np.all(np.ptp(goals, axis=0) > 0.2 * (off[:, 1] - off[:, 0]))
                assert np.all(goals >= home_x[sl] + off[:, 0])
                assert np.all(goals <= home_x[sl] + off[:, 1])
                # the recorded held task reaches them: at the end of each variant the
                # held position is near its drawn goal, and inside its range widened a bit
                # (the last variant may be cut short by the end of the recording)
                ends = pd.x[held][v["stop"][:-1] - 1]
                goals = goals[:-1]
                # where the held DMP had its whole duration before the next variant
                done = t_held[:-1] <= v["duration"][:-1]
                width = off[:, 1] - off[:, 0]
                assert np.all(ends >= home_x[sl] + off[:, 0] - 0.25 * width)
                assert np.all(ends <= home_x[sl] + off[:, 1] + 0.25 * width)
                if done.any():
                    err = np.abs(ends - goals)[done]
                    assert np.median(err) < 0.1 * width.max(), (name, held, err)
                # ... and far more spread than when held at home
                ends_home = ph.x[held][ph.variants["stop"][:-1] - 1]
                assert np.all(np.ptp(ends, axis=0) > 3 * np.ptp(ends_home, axis=0))


def test_drawn_is_reproducible_and_differs_from_home(
    files: dict[str, Path], tmp_path: Path
) -> None:
    again = tmp_path / "again.h5"
    record(again, preset=_preset_with(tmp_path, "drawn"), seconds=SHORT, seed=SEED, progress=False)
    assert _same(_arrays(files["drawn"]), _arrays(again))
    assert not _same(_arrays(files["drawn"]), _arrays(files["home"]))


def test_a_bad_hold_is_refused_in_one_line_naming_the_key(tmp_path: Path) -> None:
    path = _preset_with(tmp_path, "sometimes")
    with pytest.raises(PrioctlError) as e:
        load_preset(path)
    msg = str(e.value)
    assert "\n" not in msg
    assert "[record].hold" in msg
    for mode in HOLD_MODES:
        assert mode in msg


def test_appending_with_another_hold_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "home_hit.h5"
    record(out, preset=_preset_with(tmp_path, None, "home"), seconds=0.1, primitives=["hit"],
           progress=False)  # fmt: skip
    before = out.read_bytes()
    with pytest.raises(PrioctlError, match=r"\[record\]\.hold = 'home'.*'drawn'"):
        record(out, preset=_preset_with(tmp_path, "drawn", "drawn"), seconds=0.1,
               primitives=["move"], append=True, progress=False)  # fmt: skip
    assert out.read_bytes() == before
