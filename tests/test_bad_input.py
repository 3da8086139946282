"""Bad presets and models raise a PrioctlError subclass naming the value and the valid ones;
the CLI prints one line and exits non-zero, without a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from prioctl.errors import ModelError, PresetError, PrioctlError, UnknownNameError
from prioctl.preset import data_dir, load_preset
from prioctl_cli.main import cli


def _write_preset(tmp_path: Path, **replace: str) -> Path:
    """The shipped preset with absolute robot paths and some lines replaced."""
    text = (data_dir() / "bouncing.toml").read_text(encoding="utf-8")
    text = text.replace('mjcf = "wam7.xml"', f'mjcf = "{data_dir() / "wam7.xml"}"')
    text = text.replace(
        'scene = "bouncing_scene.xml"', f'scene = "{data_dir() / "bouncing_scene.xml"}"'
    )
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "user.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_user_preset_loads_like_the_shipped_one(tmp_path: Path) -> None:
    p = load_preset(_write_preset(tmp_path))
    assert p.primitive_names == ("hit", "move", "orient")
    assert p.robot().nq == 7


def test_missing_site_names_it_and_lists_the_sites(tmp_path: Path) -> None:
    p = load_preset(_write_preset(tmp_path, **{'site = "racket_centre"': 'site = "paddle"'}))
    with pytest.raises(UnknownNameError, match=r"site 'paddle'.*Valid: 'racket_centre'"):
        p.robot()


def test_missing_joint_names_it_and_lists_the_joints(tmp_path: Path) -> None:
    p = load_preset(_write_preset(tmp_path, **{'"j7"]': '"j8"]'}))
    with pytest.raises(UnknownNameError, match=r"joint 'j8'.*'j1'.*'j7'"):
        p.robot()


def test_unknown_component_in_a_preset(tmp_path: Path) -> None:
    path = _write_preset(tmp_path, **{'components = ["pos_z"]': 'components = ["height"]'})
    with pytest.raises(UnknownNameError, match=r"'height'.*'pos_z'"):
        load_preset(path)


def test_mjcf_that_does_not_parse(tmp_path: Path) -> None:
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><body name='a'>", encoding="utf-8")
    p = load_preset(
        _write_preset(tmp_path, **{f'mjcf = "{data_dir() / "wam7.xml"}"': f'mjcf = "{bad}"'})
    )
    with pytest.raises(ModelError, match=r"Cannot load MJCF.*broken\.xml"):
        p.robot()


def test_scene_that_does_not_parse_in_mujoco(preset) -> None:  # type: ignore[no-untyped-def]
    from prioctl.sim import Simulation

    with pytest.raises(ModelError, match="MuJoCo"):
        Simulation(
            preset, scene_text="<mujoco><worldbody><geom type='nosuch'/></worldbody></mujoco>"
        )


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("rate = 500.0", "rate = 300.0", "does not divide the physics rate"),
        ("rate = 500.0", "rate = -5.0", r"rate: must be a finite number > 0"),
        ("n_basis = 20", "n_basis = 0", "n_basis"),
        ('site = "racket_centre"', "", "missing key 'site'"),
        ("kp = 25.0", "kp = [1.0, 2.0]", r"\[nullspace\]\.kp.*7"),
        ("alpha_z = 3.0", 'alpha_z = "three"', "alpha_z: expected"),
        ("[control]", "[control", "not valid TOML"),
    ],
)
def test_bad_preset_values(tmp_path: Path, old: str, new: str, match: str) -> None:
    with pytest.raises(PresetError, match=match):
        load_preset(_write_preset(tmp_path, **{old: new}))


def test_unknown_preset_name_lists_the_shipped_ones() -> None:
    with pytest.raises(UnknownNameError, match=r"preset 'bounce'.*'bouncing'"):
        load_preset("bounce")


def test_every_error_is_a_prioctl_error() -> None:
    for cls in (ModelError, PresetError, UnknownNameError):
        assert issubclass(cls, PrioctlError)


def test_cli_reports_a_bad_preset_in_one_line(tmp_path: Path) -> None:
    path = _write_preset(tmp_path, **{'site = "racket_centre"': 'site = "paddle"'})
    res = CliRunner().invoke(cli, ["robot", "check", "--preset", str(path)])
    assert res.exit_code == 1
    assert "Traceback" not in res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: Unknown site 'paddle'"), res.output


def test_cli_process_exits_non_zero_without_traceback(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "prioctl_cli",
            "robot",
            "check",
            "--preset",
            str(tmp_path / "none.toml"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 1
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "does not exist" in proc.stderr, proc.stderr
