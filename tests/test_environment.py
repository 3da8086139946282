"""Every result records its environment (``prioctl.environment``): the versions of what
decides its bits, the BLAS, Python and the CPU, in laws, ``eval --json``, ``search --json``
and the study's table."""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.environment import DISTRIBUTIONS, KEYS, environment, environment_line


def test_versions_are_the_installed_distributions() -> None:
    env = environment()
    assert list(env) == list(KEYS)
    for key, dist in DISTRIBUTIONS.items():
        assert env[key] == metadata.version(dist), key
    assert env["numpy"] == np.__version__
    assert env["h5py"] == h5py.__version__
    import platform

    assert env["python"].startswith(platform.python_version())
    assert env["blas"] != "unknown" and "numpy:" in env["blas"]
    assert env["cpu"]
    env["numpy"] = "changed"  # a copy: the cached environment is not changed
    assert environment()["numpy"] == np.__version__


def test_environment_line_names_every_version() -> None:
    env = environment()
    line = environment_line(env)
    for key in KEYS:
        assert env[key] in line, key


@pytest.fixture(scope="module")
def law_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import prioctl

    tmp = tmp_path_factory.mktemp("env")
    demos = prioctl.record(tmp / "d.h5", seconds=2.0, progress=False)
    return prioctl.fit_law(demos, "hit,move,orient", lam=1.0, folds=3).save(tmp / "law.h5")


def test_law_file_carries_its_environment(law_path: Path) -> None:
    from prioctl.io.laws import load_law

    with h5py.File(law_path, "r") as f:
        attrs = {k[4:]: str(v) for k, v in f["law"].attrs.items() if k.startswith("env_")}
    assert attrs == environment()
    law = load_law(law_path)
    assert law.meta["environment"] == environment()
    assert list(law.order) == ["hit", "move", "orient"]  # env_* attributes are not the order


def test_a_loaded_law_keeps_the_environment_it_was_fitted_in(law_path: Path, tmp_path) -> None:
    from prioctl.io.laws import load_law

    law = load_law(law_path)
    law.meta["environment"] = {**law.meta["environment"], "mujoco": "3.0.0", "cpu": "other"}
    again = load_law(law.save(tmp_path / "again.h5"))
    assert again.meta["environment"]["mujoco"] == "3.0.0"
    assert again.meta["environment"]["cpu"] == "other"
    from prioctl.io.layout import validate_file

    assert validate_file(tmp_path / "again.h5") == []


def test_a_law_from_before_keeps_no_environment(law_path: Path, tmp_path) -> None:
    """Re-saving a law whose file had no environment does not stamp this one on it."""
    from prioctl.io.laws import load_law

    law = load_law(law_path)
    law.meta["environment"] = None  # as loaded from a file without env_* attributes
    again = law.save(tmp_path / "old.h5")
    with h5py.File(again, "r") as f:
        assert not [k for k in f["law"].attrs if k.startswith("env_")]
    assert load_law(again).meta["environment"] is None


def test_eval_json_carries_the_environment(law_path: Path) -> None:
    from cli.main import cli

    r = CliRunner().invoke(
        cli, ["eval", str(law_path), "--episodes", "1", "--cap", "1", "--json", "--quiet"]
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.output.strip().splitlines()[-1])
    assert out["environment"] == environment()
