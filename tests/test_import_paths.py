"""Names that moved to another module stay importable where users import them."""

from __future__ import annotations

import importlib

import pytest

MOVED = [
    # (where users import it, the name, where it lives)
    *(
        ("prioctl.io.logs", name, module)
        for module, names in {
            "prioctl.io.logs.joint_log": ["JOINT_FIELDS", "JointLog", "LogError", "check_log"],
            "prioctl.io.logs.columns": ["from_columns", "read_csv", "read_npz", "write_csv"],
            "prioctl.io.logs.formats": ["FORMATS", "log_format", "read_log", "write_log"],
        }.items()
        for name in names
    ),
    *(
        ("prioctl.io.ros", name, "prioctl.io.logs.ros")
        for name in (
            "DEFAULT_TOPIC",
            "ROS2_MSGDEFS",
            "read_mcap",
            "read_rosbag",
            "write_mcap",
            "write_rosbag",
        )
    ),
    ("prioctl.io.integrity", "memory_budget", "prioctl.io.contained"),
    ("prioctl.io.integrity", "MEMORY_BUDGET", "prioctl.io.contained"),
    ("prioctl.io.integrity", "BUDGET_ENV", "prioctl.io.contained"),
    ("prioctl", "read_log", "prioctl.io.logs.formats"),
    ("prioctl", "JointLog", "prioctl.io.logs.joint_log"),
]


@pytest.mark.parametrize(("old", "name", "home"), MOVED)
def test_a_moved_name_is_the_same_object_at_its_old_import_path(
    old: str, name: str, home: str
) -> None:
    assert getattr(importlib.import_module(old), name) is getattr(
        importlib.import_module(home), name
    )


def test_the_old_ros_module_exports_every_public_name_of_the_new_one() -> None:
    from prioctl.io import ros as old
    from prioctl.io.logs import ros

    assert sorted(old.__all__) == sorted(ros.__all__)
    assert all(getattr(old, name) is getattr(ros, name) for name in ros.__all__)
