"""Shared fixtures, made once per test session: the default preset and its robot, the default
recording and the single model fitted on it (read-only: a test that changes a file copies it
first)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prioctl.preset import Preset, load_preset
from prioctl.robot import Robot


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Run the Dask tests last: a Dask client leaves Python threads behind (its IO loop, its
    offload pool), and with other threads alive the validator cannot isolate its reads in a
    forked child, so the tests of that isolation (tests/test_validate.py) would skip."""
    items.sort(key=lambda item: item.path.name == "test_dask.py")


@pytest.fixture(scope="session")
def preset() -> Preset:
    return load_preset("bouncing")


@pytest.fixture(scope="session")
def robot(preset: Preset) -> Robot:
    return preset.robot()


@pytest.fixture(scope="session")
def default_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``prioctl record``'s default recording (seed 0), the one ``reproduce`` starts from."""
    from prioctl.recorder import record

    return record(tmp_path_factory.mktemp("default") / "demos.h5", seed=0, progress=False)


@pytest.fixture(scope="session")
def default_single(default_demos: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The single model (Table I's last row) fitted on :func:`default_demos` with the
    defaults, saved."""
    from prioctl.laws.fit import fit_law

    return fit_law(default_demos, single=True).save(
        tmp_path_factory.mktemp("default_single") / "single.h5"
    )


def random_states(robot: Robot, n: int, seed: int, *, margin: float = 0.0):
    """n random (q, q̇) within the joint limits (shrunk by ``margin`` [rad])."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(robot.lower + margin, robot.upper - margin)
        qd = rng.normal(scale=1.0, size=robot.nv)
        yield q, qd
