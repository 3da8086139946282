"""Shared fixtures: the default preset and its robot are loaded once per test session."""

from __future__ import annotations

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


def random_states(robot: Robot, n: int, seed: int, *, margin: float = 0.0):
    """n random (q, q̇) within the joint limits (shrunk by ``margin`` [rad])."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(robot.lower + margin, robot.upper - margin)
        qd = rng.normal(scale=1.0, size=robot.nv)
        yield q, qd
