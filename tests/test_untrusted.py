"""Untrusted files: an embedded scene or robot MJCF that names a file outside
the embedded set (an absolute path, ``..``, a mesh that was not embedded) is refused in
one line before MuJoCo or Pinocchio opens anything; the test proves the target was not
opened by making it a FIFO, which would block whoever opened it."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from prioctl.mjcf import UnsafeMJCFError, check_embedded
from prioctl.preset import load_preset, load_preset_text

ROBOT = "<mujoco><worldbody><body><joint name='j1'/><geom size='0.1'/></body></worldbody></mujoco>"


def _scene(inner: str) -> str:
    return f"<mujoco><include file='wam7.xml'/>{inner}<worldbody/></mujoco>"


BAD_SCENES = {
    "absolute include": ("<include file='{target}'/>", "absolute path"),
    "parent include": ("<include file='../{name}'/>", r"leaves its folder"),
    "mesh not embedded": ("<asset><mesh name='m' file='link.stl'/></asset>", "not embedded"),
    "absolute mesh": ("<asset><mesh name='m' file='{target}'/></asset>", "absolute path"),
    "texture side": (
        "<asset><texture name='t' type='cube' fileleft='{target}'/></asset>",
        "absolute path",
    ),
    "hfield": ("<asset><hfield name='h' file='../../h.png'/></asset>", "leaves its folder"),
    "meshdir": ("<compiler meshdir='/usr/share'/>", "folder on disk"),
    "entity": ("", "DOCTYPE"),
}


@pytest.mark.parametrize("case", list(BAD_SCENES))
def test_embedded_scene_naming_outside_files_is_refused(case: str, tmp_path: Path) -> None:
    inner, pattern = BAD_SCENES[case]
    target = tmp_path / "fifo"
    text = _scene(inner.format(target=target, name=target.name))
    if case == "entity":
        text = f'<!DOCTYPE m [<!ENTITY x SYSTEM "file://{target}">]>' + text
    pre = load_preset("bouncing")
    with pytest.raises(UnsafeMJCFError, match=pattern) as info:
        load_preset_text(
            pre.text, source="law.h5:/robot/preset", mjcf_text=pre.mjcf_text, scene_text=text
        )
    msg = str(info.value)
    assert "\n" not in msg and "law.h5" in msg


def test_the_shipped_files_pass(tmp_path: Path) -> None:
    for name in ("bouncing", "planar4", "bouncing5"):
        pre = load_preset(name)
        load_preset_text(
            pre.text, source=f"{name}.h5:/robot/preset", mjcf_text=pre.mjcf_text,
            scene_text=pre.scene_text,
        )  # fmt: skip


def test_robot_mjcf_may_name_no_file() -> None:
    robot = ROBOT.replace(
        "<worldbody>", "<asset><mesh name='m' file='arm.stl'/></asset><worldbody>"
    )
    with pytest.raises(UnsafeMJCFError, match=r"arm\.stl"):
        check_embedded(robot, {}, where="x.h5 (embedded robot MJCF)")
    check_embedded(ROBOT, {}, where="x.h5")
    # an include inside the included robot file is checked as well
    nested = "<mujoco><include file='/etc/hostname'/></mujoco>"
    with pytest.raises(UnsafeMJCFError, match=r"wam7.xml.*absolute"):
        check_embedded(_scene(""), {"wam7.xml": nested}, where="x.h5")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs a FIFO")
def test_a_law_file_including_a_fifo_is_refused_without_opening_it(tmp_path: Path) -> None:
    """End to end: a law file whose scene includes a FIFO.  MuJoCo opening it would block
    forever; ``prioctl eval`` must answer in one line within seconds instead."""
    fifo = tmp_path / "evil.xml"
    os.mkfifo(fifo)
    script = textwrap.dedent(
        f"""
        import h5py, numpy as np, warnings
        warnings.simplefilter("ignore")
        import prioctl
        from prioctl.io.integrity import add_checksums
        d = prioctl.record({str(tmp_path / "d.h5")!r}, seconds=0.2, primitives=["hit"],
                           progress=False)
        law = prioctl.fit_law(d, "hit", lam=1.0, folds=2, progress=False)
        p = law.save({str(tmp_path / "law.h5")!r})
        with h5py.File(p, "r+") as f:
            scene = f["robot/scene"][()].decode()
            del f["robot/scene"]
            evil = '<include file="wam7.xml"/><include file="' + {str(fifo)!r} + '"/>'
            f["robot"].create_dataset(
                "scene", data=scene.replace('<include file="wam7.xml"/>', evil),
                dtype=h5py.string_dtype())
        add_checksums(p)
        """
    )
    subprocess.run([sys.executable, "-c", script], check=True, timeout=300)
    exe = Path(sys.executable).parent / "prioctl"
    r = subprocess.run(
        [str(exe), "eval", str(tmp_path / "law.h5"), "--episodes", "1", "--jobs", "1"],
        capture_output=True,
        text=True,
        timeout=120,  # opening the FIFO would hang here
    )
    assert r.returncode == 1, r.stderr
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "absolute path" in err and "evil.xml" in err
