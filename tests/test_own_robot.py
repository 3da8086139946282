"""Worked example 3: a robot and task spaces of one's own through a preset.

The planar 4-link arm of ``data/planar4.xml`` agrees between MuJoCo and Pinocchio and has
the numbers ``data/README.md`` derives; the ``planar4`` preset is shipped, records and
fits through the CLI; ``prioctl.track`` measures tracking error deterministically, finds
the analytic teacher nearly exact and a law that ignores the tasks far off; and the
example script runs with ``--quick`` and holds its claims.
"""

from __future__ import annotations

import fnmatch
import importlib.util
import sys
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from click.testing import CliRunner

import prioctl
from prioctl.errors import PrioctlError
from prioctl.preset import Preset, data_dir, load_preset, shipped_presets
from prioctl.robot import Robot

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-8


@pytest.fixture(scope="module")
def planar() -> Preset:
    return load_preset("planar4")


@pytest.fixture(scope="module")
def arm(planar: Preset) -> Robot:
    return planar.robot()


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("planar4") / "demos.h5"
    return prioctl.record(out, preset="planar4", seconds=4.0, seed=2, progress=False)


# -- the robot model ---------------------------------------------------------------------------
def test_planar4_mujoco_and_pinocchio_agree(arm: Robot) -> None:
    """Site position, rotation, Jacobian, mass matrix and inverse dynamics at random q."""
    model = mujoco.MjModel.from_xml_string(arm.mjcf_text)
    data = mujoco.MjData(model)
    sid = model.site(arm.site).id
    # armature is in both models (so the comparison covers it), damping in neither
    assert np.all(model.dof_armature > 0)
    np.testing.assert_array_equal(np.asarray(arm.model.armature), model.dof_armature)
    assert np.all(model.dof_damping == 0) and np.all(model.dof_frictionloss == 0)
    rng = np.random.default_rng(2024)
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    full = np.zeros((model.nv, model.nv))
    for _ in range(100):
        q = rng.uniform(arm.lower, arm.upper)
        qd, qdd = rng.normal(size=arm.nv), rng.normal(size=arm.nv)
        data.qpos[:], data.qvel[:] = q, 0.0
        data.qfrc_applied[:] = 0.0
        mujoco.mj_forward(model, data)
        mujoco.mj_jacSite(model, data, jp, jr, sid)
        mujoco.mj_fullM(model, data, full)
        kin = arm.site_kinematics(q, np.zeros(arm.nv))
        np.testing.assert_allclose(kin.position, data.site_xpos[sid], rtol=0, atol=TOL)
        np.testing.assert_allclose(kin.rotation, data.site_xmat[sid].reshape(3, 3), atol=TOL)
        np.testing.assert_allclose(kin.jacobian, np.vstack([jp, jr]), rtol=0, atol=TOL)
        m_pin = arm.mass_matrix(q)
        assert np.abs(m_pin - full).max() <= TOL * np.abs(full).max()
        data.qvel[:] = qd
        data.qfrc_applied[:] = arm.inverse_dynamics(q, qd, qdd)
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.qacc, qdd, rtol=1e-8, atol=1e-8)


def test_planar4_is_planar_with_hinges_about_one_axis(arm: Robot) -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.uniform(arm.lower, arm.upper)
        kin = arm.site_kinematics(q, np.zeros(arm.nv))
        assert abs(kin.position[1]) < 1e-12  # the tip stays in the x-z plane
        np.testing.assert_allclose(kin.jacobian[[1, 3, 5]], 0.0, atol=1e-12)
        np.testing.assert_allclose(kin.jacobian[4], 1.0)  # every joint turns about world y


def _links(text: str) -> list[tuple[float, float, float, ET.Element]]:
    """(mass, radius, length, inertial element) of each link body of the MJCF."""
    out = []
    for body in ET.fromstring(text).iter("body"):
        inertial, geom = body.find("inertial"), body.find("geom")
        assert inertial is not None and geom is not None
        ends = np.array(geom.attrib["fromto"].split(), dtype=float)
        length = float(np.linalg.norm(ends[3:] - ends[:3]))
        out.append((float(inertial.attrib["mass"]), float(geom.attrib["size"]), length, inertial))
    return out


def test_planar4_numbers_follow_the_rules_stated_in_data_readme(planar: Preset, arm: Robot) -> None:
    links = _links(planar.mjcf_text)
    assert len(links) == arm.nq == 4
    for mass, r, length, inertial in links:
        # solid cylinder of the capsule's radius and the link's length, centre at L/2
        ixx, iyy, izz = (float(x) for x in inertial.attrib["diaginertia"].split())
        transverse = mass * (3 * r * r + length * length) / 12
        np.testing.assert_allclose([ixx, iyy, izz], [transverse, transverse, mass * r * r / 2])
        com = np.array(inertial.attrib["pos"].split(), dtype=float)
        np.testing.assert_allclose(com, [0.0, 0.0, length / 2])
    # torque limits: 3x the largest static gravity torque (the arm horizontal), rounded up
    model = mujoco.MjModel.from_xml_string(planar.mjcf_text)
    horizontal = np.array([np.pi / 2, 0.0, 0.0, 0.0])
    gravity = np.abs(arm.inverse_dynamics(horizontal, np.zeros(4), np.zeros(4)))
    np.testing.assert_array_equal(model.actuator_ctrlrange[:, 1], np.ceil(3 * gravity))
    rng = np.random.default_rng(0)
    for _ in range(200):  # no posture needs more gravity torque than the horizontal arm
        q = rng.uniform(arm.lower, arm.upper)
        g = np.abs(arm.inverse_dynamics(q, np.zeros(4), np.zeros(4)))
        assert np.all(g <= gravity + 1e-12)


def test_planar4_q0_is_well_conditioned_and_far_from_the_limits(planar: Preset, arm: Robot) -> None:
    from prioctl.posture import posture_report

    rep = posture_report(arm, planar.q0, [p.task for p in planar.primitives.values()])
    assert rep.sigma_min > 0.3
    assert rep.limit_margin > 1.0
    assert rep.position[0] > 0.3 and rep.position[2] > 0.1  # in front of and above the base


def test_planar4_is_shipped_without_a_scene(planar: Preset) -> None:
    assert "planar4" in shipped_presets()
    assert planar.scene_path == planar.mjcf_path  # no scene: MuJoCo runs the robot file
    assert planar.scene_text == planar.mjcf_text
    assert [p.task.components for p in planar.primitives.values()] == [("pos_z",), ("pos_x",)]
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["prioctl_data"]
    for name in ("planar4.xml", "planar4.toml"):
        assert (data_dir() / name).is_file()
        assert any(fnmatch.fnmatch(name, p) for p in patterns), (name, patterns)


# -- record, fit, track --------------------------------------------------------------------------
def test_record_and_fit_planar4_through_the_cli(tmp_path: Path) -> None:
    from prioctl.io.demos import load_demos
    from prioctl_cli.main import cli

    demos, law = tmp_path / "demos.h5", tmp_path / "law.h5"
    args = ["record", "--preset", "planar4", "--seconds", "3", "-o", str(demos), "--quiet"]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    with load_demos(demos) as d:
        assert set(d.primitives) == {"height", "reach"}
        assert d.preset.name == "planar4"
    res = CliRunner().invoke(cli, ["fit", str(demos), "--order", "reach,height", "-o", str(law)])
    assert res.exit_code == 0, res.output
    fitted = prioctl.load_law(law)
    assert fitted.order == ("reach", "height") and fitted.nv == 4
    out = prioctl.track(law, episodes=1, seconds=1.0)  # the law's embedded preset
    assert out.preset == "planar4" and set(out.tasks) == {"height", "reach"}


def test_teacher_tracks_planar4_nearly_exactly() -> None:
    res = prioctl.track(oracle=True, preset="planar4", episodes=3, seconds=3.0, seed=11)
    assert all(n > 2 for n in res.segments)  # the goals moved several times
    assert sum(res.clipped) == 0
    for t in res.tasks.values():
        # the commands meet every desired task acceleration; the tip lags the DMP only by
        # the zero-order hold of the 2 ms control period
        assert max(t.acceleration) < 1e-9
        assert 0.0 < max(t.position) < 1e-4  # [m]: exactly 0 would mean x compared to itself
        lo, hi = t.interval("position")
        assert lo <= t.mean("position") <= hi


def test_a_law_that_ignores_the_tasks_tracks_badly(demos: Path) -> None:
    """λ so large that Δu ≈ 0 leaves u ≈ u₀: the tracking error must show it."""
    ref = prioctl.track(oracle=True, preset="planar4", episodes=2, seconds=3.0, seed=4)
    idle = prioctl.fit_law(demos, "height,reach", lam=1e12)
    res = prioctl.track(idle, episodes=2, seconds=3.0, seed=4)
    for name, t in res.tasks.items():
        assert t.mean("position") > 5e-3  # [m]
        assert t.mean("position") > 50 * ref.tasks[name].mean("position")
        assert t.mean("relative") > 0.9  # J u₀ + J̇q̇ is nowhere near ẍ


def test_track_is_deterministic_for_a_seed(demos: Path) -> None:
    law = prioctl.fit_law(demos, "reach,height", lam=10.0)
    a = prioctl.track(law, episodes=2, seconds=2.0, seed=7).to_dict()
    b = prioctl.track(law, episodes=2, seconds=2.0, seed=7).to_dict()
    assert a == b  # the same bits
    c = prioctl.track(law, episodes=2, seconds=2.0, seed=8).to_dict()
    assert c["tasks"] != a["tasks"]
    # episode k is the same whatever the number of episodes (common random numbers)
    one = prioctl.track(law, episodes=1, seconds=2.0, seed=7).to_dict()
    for name, t in one["tasks"].items():
        assert t["position"]["episodes"][0] == a["tasks"][name]["position"]["episodes"][0]


def test_track_refuses_bad_arguments(demos: Path) -> None:
    law = prioctl.fit_law(demos, "reach,height", lam=10.0)
    with pytest.raises(PrioctlError, match="episodes"):
        prioctl.track(law, episodes=0)
    with pytest.raises(PrioctlError, match="oracle"):
        prioctl.track(law, oracle=True)
    with pytest.raises(PrioctlError, match="order"):
        prioctl.track(law, order="height,reach")
    with pytest.raises(PrioctlError, match="primitive"):
        prioctl.track(oracle=True, preset="planar4", order="height,hit")
    with pytest.raises(PrioctlError, match="seconds"):
        prioctl.track(oracle=True, preset="planar4", seconds=0.0)


# -- the worked example -----------------------------------------------------------------------
@pytest.mark.slow
def test_own_robot_example_runs_quick_and_holds_its_claims() -> None:
    path = ROOT / "docs" / "examples" / "own_robot.py"
    spec = importlib.util.spec_from_file_location("example_own_robot", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    out = mod.main(["--quick", "--seed", "1"])  # its assertions are the page's claims
    assert out["reach,height:reach"] < out["height,reach:reach"]
    positions = {k: v for k, v in out.items() if not k.endswith(":relative")}
    assert len(positions) == 6 and all(0.0 < v < 3e-3 for v in positions.values())
