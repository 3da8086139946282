"""``validate_file`` reports every deviation of an HDF5 file from its layout and never raises.

A small valid demos/1 file is built by hand; each test breaks one thing and checks the
issue's HDF5 path and a distinctive part of its message.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings

import prioctl.io.isolation as isolation_mod
import prioctl.io.layout as layout_mod
from prioctl.errors import PrioctlError, UnknownNameError
from prioctl.io.layout import (
    SUPPORTED_FORMATS,
    InvalidFileError,
    Issue,
    file_format,
    latest_format,
    layout_problems,
    load_layout,
    require_valid,
    validate,
    validate_file,
)
from prioctl_cli.files import validate as validate_cmd
from tests.mutations import mutate as _mutate
from tests.mutations import mutations

NQ = 7
STR = h5py.string_dtype()
MJCF = "<mujoco model='wam7'><worldbody/></mujoco>"
PRIMITIVES = {"hit": (50, ("z",)), "move": (40, ("x", "y"))}  # name: (T, task components)
V = 3


def _strings(values: list[str]) -> np.ndarray[Any, Any]:
    return np.array(values, dtype=STR)


def write_demos(path: Path) -> Path:
    """A small valid demos/1 file: 2 primitives, nq = 7, every attribute of the layout."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        f.attrs["prioctl_format"] = "demos/1"
        f.attrs["prioctl_version"] = "0.1.0"
        f.attrs["created_utc"] = "2024-05-01T12:00:00Z"
        f.attrs["robot_sha256"] = hashlib.sha256(MJCF.encode()).hexdigest()
        f.attrs["preset_name"] = "bouncing"
        robot = f.create_group("robot")
        robot.create_dataset("mjcf", data=MJCF, dtype=STR)
        robot.create_dataset("scene", data="<mujoco><include file='wam7.xml'/></mujoco>", dtype=STR)
        robot.create_dataset("preset", data="name = 'bouncing'\n", dtype=STR)
        robot.attrs["mjcf_name"] = "wam7.xml"
        robot.attrs["joint_names"] = _strings([f"j{i + 1}" for i in range(NQ)])
        teacher = f.create_group("teacher")
        teacher.attrs["metric"] = "inertia"
        teacher.attrs["rcond"] = 1e-6
        teacher.attrs["control_rate"] = 500.0
        teacher.attrs["physics_timestep"] = 0.002
        teacher.attrs["q0"] = np.zeros(NQ)
        teacher.attrs["kp_null"] = np.full(NQ, 10.0)
        teacher.attrs["kd_null"] = np.full(NQ, 2.0)
        prims = f.create_group("primitives")
        for active, (T, comps) in PRIMITIVES.items():
            g = prims.create_group(active)
            g.attrs["seconds"] = T / 500.0
            g.attrs["seed"] = np.int64(3)
            g.attrs["noise_sigma"] = 0.1
            g.attrs["noise_band"] = np.array([0.5, 5.0])
            g.attrs["priority"] = _strings([active, *(p for p in PRIMITIVES if p != active)])
            units = {"q": "rad", "qd": "rad/s", "u": "rad/s^2", "u0": "rad/s^2", "tau": "N m"}
            g.create_dataset("t", data=np.arange(T) / 500.0).attrs["unit"] = "s"
            for name, unit in units.items():
                g.create_dataset(name, data=rng.normal(size=(T, NQ))).attrs["unit"] = unit
            g.create_dataset("clipped", data=rng.random(T) < 0.1)
            g.create_dataset("variant", data=np.repeat(np.arange(V), -(-T // V))[:T])
            tasks = g.create_group("tasks")
            for other, (_, other_comps) in PRIMITIVES.items():
                m = len(other_comps)
                tg = tasks.create_group(other)
                tg.attrs["components"] = _strings(list(other_comps))
                for name in ("x", "xd", "xdd"):
                    tg.create_dataset(name, data=rng.normal(size=(T, m)))
                tg.create_dataset("z", data=np.linspace(1.0, 0.0, T))
            var = g.create_group("variants")
            starts = np.array([0, T // 3, 2 * T // 3], dtype=np.int64)
            var.create_dataset("start", data=starts)
            var.create_dataset("stop", data=np.append(starts[1:], T))
            var.create_dataset("duration", data=np.full(V, 0.03)).attrs["unit"] = "s"
            for name in ("y0", "g", "gd", "yd0"):
                var.create_dataset(name, data=rng.normal(size=(V, len(comps))))
            var.create_dataset("seed", data=np.zeros((V, 4), dtype=np.int64))
    return path


@pytest.fixture
def demos(tmp_path: Path) -> Path:
    return write_demos(tmp_path / "demos.h5")


def edit(path: Path, change: Callable[[h5py.File], object]) -> Path:
    with h5py.File(path, "r+") as f:
        change(f)
    return path


def replace(f: h5py.File, name: str, data: Any, **kwargs: Any) -> h5py.Dataset:
    """Replace a dataset, keeping its attributes."""
    attrs = dict(f[name].attrs)
    del f[name]
    ds = f.create_dataset(name, data=data, **kwargs)
    ds.attrs.update(attrs)
    return ds


def only(issues: list[Issue], path: str) -> Issue:
    found = [i for i in issues if i.path == path]
    assert len(found) == 1, issues
    return found[0]


# --------------------------------------------------------------------------- layouts


def test_shipped_layouts_are_well_formed_and_name_their_own_format() -> None:
    assert "demos/1" in SUPPORTED_FORMATS
    for fmt in SUPPORTED_FORMATS:
        lay = load_layout(fmt)
        assert lay["format"] == fmt
        assert layout_problems(lay) == []


def test_layout_problems_finds_a_misspelt_key_and_an_undeclared_dim() -> None:
    lay = load_layout("demos/1")
    lay["root"]["groups"]["teacher"]["attributes"]["rcond"]["mininum"] = 0
    lay["root"]["groups"]["robot"]["datasets"]["mjcf"]["shape"] = ["nope"]
    problems = layout_problems(lay)
    assert any("unknown key 'mininum'" in p for p in problems)
    assert any("'nope' is declared by no enclosing dims" in p for p in problems)


def test_load_layout_of_an_unknown_format_lists_the_supported_ones() -> None:
    with pytest.raises(UnknownNameError, match=r"Unknown file format 'demos/9'\. Valid: 'demos/1'"):
        load_layout("demos/9")
    assert latest_format("demos") == "demos/1"


# --------------------------------------------------------------------------- valid file


def test_hand_built_demos_file_is_valid(demos: Path) -> None:
    assert validate_file(demos) == []
    assert validate_file(demos, expect="demos") == []
    assert file_format(demos) == "demos/1"
    with h5py.File(demos, "r") as f:
        require_valid(f, load_layout("demos/1"), where=str(demos))


def test_issue_prints_as_path_colon_message() -> None:
    assert str(Issue("/primitives/hit/q", "bad")) == "/primitives/hit/q: bad"


# --------------------------------------------------------------------------- bad files


def test_truncated_file_is_one_file_level_issue(demos: Path, tmp_path: Path) -> None:
    data = demos.read_bytes()
    half = tmp_path / "half.h5"
    half.write_bytes(data[: len(data) // 2])
    [issue] = validate_file(half)
    assert issue.path == "/"
    assert "truncated HDF5 file" in issue.message and str(len(data)) in issue.message


def test_non_hdf5_file_is_one_file_level_issue(tmp_path: Path) -> None:
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5 at all\n")
    assert validate_file(text) == [Issue("/", "not an HDF5 file (no HDF5 signature)")]


def test_missing_file_and_directory_are_issues(tmp_path: Path) -> None:
    [missing] = validate_file(tmp_path / "nope.h5")
    assert missing.path == "/" and "no such file" in missing.message
    [folder] = validate_file(tmp_path)
    assert folder.path == "/" and "is a directory" in folder.message


def test_dataset_of_wrong_shape_names_where_its_symbol_was_bound(demos: Path) -> None:
    edit(demos, lambda f: replace(f, "primitives/hit/q", np.zeros((50, 6))))
    issue = only(validate_file(demos), "/primitives/hit/q")
    assert issue.message == (
        "shape (50, 6) does not match (T, nq) = (50, 7); nq was bound by /robot@joint_names"
    )


def test_each_pattern_group_instance_binds_its_own_dims(demos: Path) -> None:
    # hit has T = 50 and move T = 40: both valid; a 40-row q in hit is not
    assert validate_file(demos) == []
    edit(demos, lambda f: replace(f, "primitives/hit/qd", np.zeros((40, NQ))))
    issue = only(validate_file(demos), "/primitives/hit/qd")
    assert "T was bound by /primitives/hit/t" in issue.message


@pytest.mark.parametrize(
    ("name", "data", "message"),
    [
        ("primitives/move/tau", np.zeros((40, NQ), np.float32), "float32 (<f4), expected float64"),
        ("primitives/move/clipped", np.zeros(40, np.int8), "int8 (|i1), expected bool"),
        ("primitives/move/variant", np.zeros(40, np.int32), "int32 (<i4), expected int64 (<i8)"),
        ("robot/mjcf", np.bytes_(b"<mujoco/>"), "fixed-length ascii string of 9 bytes"),
    ],
)
def test_wrong_dtype_is_named(demos: Path, name: str, data: Any, message: str) -> None:
    edit(demos, lambda f: replace(f, name, data))
    issue = only(validate_file(demos), "/" + name)
    assert issue.message.startswith("dtype ") and message in issue.message


def test_string_attributes_written_as_str_lists_are_valid(demos: Path) -> None:
    def change(f: h5py.File) -> None:
        f["robot"].attrs["joint_names"] = [f"j{i}" for i in range(NQ)]  # h5py: vlen str
        f["primitives/hit"].attrs["priority"] = ["hit"]  # shape [null]: any length

    edit(demos, change)
    assert validate_file(demos) == []


def test_null_dimension_still_needs_the_rank(demos: Path) -> None:
    edit(demos, lambda f: f["primitives/hit"].attrs.__setitem__("priority", "hit"))
    issue = only(validate_file(demos), "/primitives/hit@priority")
    assert issue.message == "shape () does not match (*,)"


def test_big_endian_float64_is_not_f8(demos: Path) -> None:
    edit(demos, lambda f: replace(f, "primitives/move/t", np.arange(40, dtype=">f8")))
    assert "big-endian" in only(validate_file(demos), "/primitives/move/t").message


def test_fixed_length_string_attribute_is_not_variable_length(demos: Path) -> None:
    edit(demos, lambda f: f["robot"].attrs.__setitem__("mjcf_name", np.bytes_(b"wam7.xml")))
    issue = only(validate_file(demos), "/robot@mjcf_name")
    assert "fixed-length ascii string" in issue.message


def test_nan_in_q_names_its_index(demos: Path) -> None:
    def nan(f: h5py.File) -> None:
        f["primitives/hit/q"][12, 2] = np.nan
        f["primitives/hit/q"][30, 0] = np.inf

    edit(demos, nan)
    issue = only(validate_file(demos), "/primitives/hit/q")
    assert issue.message == "not finite: NaN at index (12, 2) (and 1 more)"


def test_finite_index_is_global_when_read_in_blocks(
    demos: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(layout_mod, "_BLOCK_ELEMENTS", 10)  # one row of 7 per block
    edit(demos, lambda f: f["primitives/move/u"].__setitem__((33, 5), -np.inf))
    issue = only(validate_file(demos), "/primitives/move/u")
    assert issue.message == "not finite: -inf at index (33, 5)"


def test_missing_attribute(demos: Path) -> None:
    edit(demos, lambda f: f["teacher"].attrs.__delitem__("kd_null"))
    issue = only(validate_file(demos), "/teacher@kd_null")
    assert issue.message == "missing required attribute (float64, shape (nq,))"


def test_missing_dataset(demos: Path) -> None:
    edit(demos, lambda f: f.__delitem__("primitives/move/variants/gd"))
    issue = only(validate_file(demos), "/primitives/move/variants/gd")
    assert issue.message.startswith("missing required dataset")


def test_future_version_says_it_is_newer_than_this_prioctl(demos: Path) -> None:
    edit(demos, lambda f: f.attrs.__setitem__("prioctl_format", "demos/2"))
    [issue] = validate_file(demos)
    assert issue.path == "/@prioctl_format"
    assert "demos/2 is newer than this prioctl" in issue.message
    assert "which reads demos/1" in issue.message
    with h5py.File(demos, "r") as f:  # the same message from a loader's validate
        assert (
            "newer than this prioctl"
            in only(validate(f, load_layout("demos/1")), "/@prioctl_format").message
        )


def test_unknown_format_name(demos: Path) -> None:
    edit(demos, lambda f: f.attrs.__setitem__("prioctl_format", "laws/1"))
    [issue] = validate_file(demos)
    reads = ", ".join(SUPPORTED_FORMATS)
    assert issue == Issue(
        "/@prioctl_format", f"unknown format 'laws/1' (this prioctl reads {reads})"
    )


def test_wrong_kind_of_file_when_a_kind_is_expected(demos: Path) -> None:
    edit(demos, lambda f: f.attrs.__setitem__("prioctl_format", "law/1"))
    [issue] = validate_file(demos, expect="demos")
    assert issue.message == "this is a law/1 file, expected a demos file"
    with h5py.File(demos, "r") as f:
        issue = only(validate(f, load_layout("demos/1")), "/@prioctl_format")
    assert issue.message == "this is a law/1 file, expected a demos/1 file"


@pytest.mark.parametrize(
    ("value", "part"),
    [
        (None, "missing: not a prioctl file"),
        (np.int64(1), "must be a string"),
        ("demos", "not a prioctl format name"),
    ],
)
def test_missing_or_odd_format_attribute(demos: Path, value: object, part: str) -> None:
    def change(f: h5py.File) -> None:
        del f.attrs["prioctl_format"]
        if value is not None:
            f.attrs["prioctl_format"] = value

    edit(demos, change)
    [issue] = validate_file(demos)
    assert issue.path == "/@prioctl_format" and part in issue.message


def test_missing_format_with_an_expected_kind_still_checks_the_rest(demos: Path) -> None:
    def change(f: h5py.File) -> None:
        del f.attrs["prioctl_format"]
        del f["robot/scene"]

    edit(demos, change)
    issues = validate_file(demos, expect="demos")
    assert [i.path for i in issues] == ["/@prioctl_format", "/robot/scene"]


def test_robot_sha256_must_be_64_hex_digits(demos: Path) -> None:
    edit(demos, lambda f: f.attrs.__setitem__("robot_sha256", "XYZ" + "0" * 61))
    issue = only(validate_file(demos), "/@robot_sha256")
    assert "does not match the pattern ^[0-9a-f]{64}$" in issue.message


def test_enum_lists_the_valid_values(demos: Path) -> None:
    edit(demos, lambda f: f["teacher"].attrs.__setitem__("metric", "euclid"))
    issue = only(validate_file(demos), "/teacher@metric")
    assert issue.message == "'euclid' is not one of 'identity', 'inertia', 'inverse-inertia'"


def test_task_group_missing_for_one_primitive(demos: Path) -> None:
    edit(demos, lambda f: f.__delitem__("primitives/move/tasks/hit"))
    issue = only(validate_file(demos), "/primitives/move/tasks/hit")
    assert issue.message == (
        "missing group: /primitives/move/tasks must hold every group of /primitives, "
        "which has 'hit'"
    )


def test_tasks_may_hold_primitives_not_recorded_yet(demos: Path) -> None:
    # includes_keys_of: a held primitive's task group without its own recording is fine
    edit(demos, lambda f: f["primitives/hit/tasks"].copy("move", "orient"))
    assert validate_file(demos) == []


def test_same_keys_as_reports_missing_and_extra_groups(demos: Path) -> None:
    lay = load_layout("demos/1")
    tasks = lay["root"]["groups"]["primitives"]["pattern_groups"]["^[A-Za-z_][A-Za-z0-9_]*$"][
        "groups"
    ]["tasks"]
    tasks["same_keys_as"] = tasks.pop("includes_keys_of")

    def change(f: h5py.File) -> None:
        del f["primitives/hit/tasks/move"]
        f["primitives/move/tasks"].copy("move", "orient")

    edit(demos, change)
    with h5py.File(demos, "r") as f:
        issues = validate(f, lay)
    assert [str(i) for i in issues] == [
        "/primitives/hit/tasks/move: missing group: /primitives/hit/tasks must hold the same "
        "groups as /primitives, which has 'move'",
        "/primitives/move/tasks/orient: unexpected group: /primitives/move/tasks must hold the "
        "same groups as /primitives, which has no 'orient'",
    ]


def test_unexpected_child_group(demos: Path) -> None:
    edit(demos, lambda f: f["robot"].create_group("extras"))
    issue = only(validate_file(demos), "/robot/extras")
    assert issue.message == "unexpected group: /robot holds no groups"


def test_child_group_name_must_match_the_pattern(demos: Path) -> None:
    edit(demos, lambda f: f["primitives"].copy("hit", "bad-name"))
    issues = validate_file(demos)
    issue = only(issues, "/primitives/bad-name")
    assert "matches none of the pattern ^[A-Za-z_][A-Za-z0-9_]*$" in issue.message
    # every tasks group now misses a 'bad-name' member (same_keys_as /primitives)
    assert any(i.path == "/primitives/hit/tasks/bad-name" for i in issues)


def test_extra_members_that_are_not_groups_are_allowed(demos: Path) -> None:
    def change(f: h5py.File) -> None:
        f["robot"].create_dataset("notes", data="hello", dtype=STR)
        f.attrs["comment"] = "extra attributes are ignored"

    edit(demos, change)
    assert validate_file(demos) == []


def test_t_must_be_strictly_increasing(demos: Path) -> None:
    edit(demos, lambda f: f["primitives/hit/t"].__setitem__(20, f["primitives/hit/t"][19]))
    issue = only(validate_file(demos), "/primitives/hit/t")
    assert issue.message == "not strictly increasing: 0.038 at index 20 follows 0.038"


def test_increasing_is_checked_across_block_boundaries(
    demos: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(layout_mod, "_BLOCK_ELEMENTS", 10)
    edit(demos, lambda f: f["primitives/move/t"].__setitem__(10, 0.0))  # first of block 2
    issue = only(validate_file(demos), "/primitives/move/t")
    assert issue.message == "not strictly increasing: 0.0 at index 10 follows 0.018"


def test_missing_unit_attribute(demos: Path) -> None:
    edit(demos, lambda f: f["primitives/hit/qd"].attrs.__delitem__("unit"))
    issue = only(validate_file(demos), "/primitives/hit/qd@unit")
    assert issue.message == "missing unit attribute, expected 'rad/s'"


def test_wrong_unit_value(demos: Path) -> None:
    edit(demos, lambda f: f["primitives/hit/q"].attrs.__setitem__("unit", "deg"))
    assert only(validate_file(demos), "/primitives/hit/q@unit").message == (
        "unit is 'deg', expected 'rad'"
    )


def test_phase_z_outside_0_1(demos: Path) -> None:
    def change(f: h5py.File) -> None:
        f["primitives/hit/tasks/move/z"][3] = 1.5
        f["primitives/hit/tasks/move/z"][7] = -0.25

    edit(demos, change)
    issues = [i for i in validate_file(demos) if i.path == "/primitives/hit/tasks/move/z"]
    assert [i.message for i in issues] == [
        "below the minimum 0: -0.25 at index 7",
        "above the maximum 1: 1.5 at index 3",
    ]


def test_exclusive_minimum_and_minimum_on_attributes(demos: Path) -> None:
    def change(f: h5py.File) -> None:
        f["teacher"].attrs["control_rate"] = 0.0
        f["primitives/hit"].attrs["seed"] = np.int64(-1)

    edit(demos, change)
    issues = validate_file(demos)
    assert only(issues, "/teacher@control_rate").message == (
        "not above the exclusive minimum 0: 0.0"
    )
    assert only(issues, "/primitives/hit@seed").message == "below the minimum 0: -1"


def test_min_groups(demos: Path) -> None:
    edit(demos, lambda f: (f.__delitem__("primitives/hit"), f.__delitem__("primitives/move")))
    issue = only(validate_file(demos), "/primitives")
    assert issue.message == "has 0 child groups, expected at least 1"


def test_several_deviations_are_all_reported(demos: Path) -> None:
    def change(f: h5py.File) -> None:
        del f.attrs["preset_name"]
        del f["robot/preset"]
        f["primitives/move/q"][0, 0] = np.nan
        f["primitives/move/variant"][5] = -3
        f["teacher"].attrs["q0"] = np.zeros(6)
        f.create_group("unexpected")

    edit(demos, change)
    paths = [i.path for i in validate_file(demos)]
    assert paths == [
        "/@preset_name",
        "/robot/preset",
        "/teacher@q0",
        "/primitives/move/q",
        "/primitives/move/variant",
        "/unexpected",
    ]


def test_require_valid_raises_one_line_with_the_count(demos: Path) -> None:
    edit(demos, lambda f: (f.__delitem__("robot/mjcf"), f.__delitem__("robot/scene")))
    with h5py.File(demos, "r") as f, pytest.raises(InvalidFileError) as err:
        require_valid(f, load_layout("demos/1"), where="d.h5")
    assert str(err.value) == (
        "d.h5: /robot/mjcf: missing required dataset (string) "
        "(and 1 more; run 'prioctl validate d.h5')"
    )
    assert isinstance(err.value, PrioctlError) and len(err.value.issues) == 2


def test_dataset_claiming_more_data_than_stored_is_not_read(demos: Path) -> None:
    def change(f: h5py.File) -> None:
        del f["primitives/hit/u"]
        ds = f.create_dataset(
            "primitives/hit/u", shape=(3_000_000, NQ), chunks=(1000, NQ), dtype="f8"
        )
        ds.attrs["unit"] = "rad/s^2"

    edit(demos, change)
    messages = [i.message for i in validate_file(demos) if i.path == "/primitives/hit/u"]
    assert messages[0].startswith("shape (3000000, 7) does not match (T, nq) = (50, 7)")
    assert "claims 168000000 bytes of data but 0 bytes are stored" in messages[1]


# --------------------------------------------------------------------------- isolation


@pytest.fixture
def _fork_now() -> None:
    """Skip unless the validator can fork at the moment the test runs (not only when the
    module was collected): a test that crashes on purpose must never run in-process, which
    is what the validator does when other Python threads exist (a Dask client's, say)."""
    if not isolation_mod._can_isolate():
        pytest.skip("isolation needs fork (Linux, one Python thread)")


needs_fork = pytest.mark.usefixtures("_fork_now")


def _attribute_reads(
    monkeypatch: pytest.MonkeyPatch, name: str, action: Callable[[], object]
) -> None:
    """Make reading the attribute ``name`` run ``action`` (as a corrupt file could)."""
    manager = h5py.AttributeManager
    original = manager.__getitem__

    def getitem(self: Any, key: str) -> Any:
        if key == name:
            action()
        return original(self, key)

    monkeypatch.setattr(manager, "__getitem__", getitem)


@needs_fork
def test_crash_of_the_hdf5_library_is_an_issue_and_the_rest_is_checked(
    demos: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _attribute_reads(monkeypatch, "metric", lambda: os.kill(os.getpid(), signal.SIGSEGV))
    edit(demos, lambda f: (f.__delitem__("robot/scene"), f.__delitem__("primitives/move/tau")))
    issues = validate_file(demos)
    assert [i.path for i in issues] == ["/robot/scene", "/teacher@metric", "/primitives/move/tau"]
    assert issues[1].message.startswith("reading it crashed the HDF5 library (SIGSEGV)")
    with h5py.File(demos, "r") as f:  # validate on an open file is isolated too
        assert [i.path for i in validate(f, load_layout("demos/1"))] == [i.path for i in issues]


@needs_fork
def test_stuck_read_is_an_issue_after_the_stall_timeout(
    demos: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import time

    monkeypatch.setattr(isolation_mod, "_STALL_SECONDS", 0.5)
    _attribute_reads(monkeypatch, "rcond", lambda: time.sleep(60))
    issue = only(validate_file(demos), "/teacher@rcond")
    assert issue.message.startswith("reading it made no progress for 0.5 s")


@needs_fork
def test_gives_up_after_too_many_crashes(demos: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(layout_mod, "_MAX_RERUNS", 2)
    manager = h5py.AttributeManager
    monkeypatch.setattr(manager, "__getitem__", lambda self, key: os.abort())
    issues = validate_file(demos, expect="demos")  # checks the rest without a format
    assert [i.path for i in issues] == ["/@prioctl_format"] * 2 + ["/@prioctl_version", "/"]
    assert all("(SIGABRT)" in i.message for i in issues[:3])
    assert issues[-1].message == "gave up after 3 crashes of the HDF5 library"


def test_in_process_check_gives_the_same_issues(demos: Path) -> None:
    edit(demos, lambda f: f["teacher"].attrs.__setitem__("metric", "euclid"))
    assert validate_file(demos, isolate=False) == validate_file(demos)
    assert file_format(demos, isolate=False) == file_format(demos) == "demos/1"


# --------------------------------------------------------------------------- CLI


def test_cli_valid_file_exits_0_with_a_summary(demos: Path) -> None:
    res = CliRunner().invoke(validate_cmd, [str(demos)])
    assert res.exit_code == 0
    assert res.output == f"{demos}: valid demos/1 file\n"
    quiet = CliRunner().invoke(validate_cmd, ["--quiet", str(demos)])
    assert quiet.exit_code == 0 and quiet.output == ""


def test_cli_prints_one_line_per_issue_and_exits_1(demos: Path) -> None:
    def change(f: h5py.File) -> None:
        del f["robot/mjcf"]
        f["teacher"].attrs["metric"] = "euclid"

    edit(demos, change)
    res = CliRunner().invoke(validate_cmd, ["--quiet", str(demos)])
    assert res.exit_code == 1
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert res.output.splitlines() == [
        "/robot/mjcf: missing required dataset (string)",
        "/teacher@metric: 'euclid' is not one of 'identity', 'inertia', 'inverse-inertia'",
        f"{demos}: 2 problems",
    ]


@pytest.mark.parametrize("kind", ["missing", "text", "directory"])
def test_cli_bad_files_exit_1_without_a_traceback(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "x.h5" if kind != "directory" else tmp_path
    if kind == "text":
        path.write_text("hello")
    res = CliRunner().invoke(validate_cmd, [str(path)])
    assert res.exit_code == 1
    assert "Traceback" not in res.output
    lines = res.output.splitlines()
    assert len(lines) == 2 and lines[0].startswith("/: ") and lines[1] == f"{path}: 1 problem"


# --------------------------------------------------------------------------- fuzz


class _Bytes(bytes):
    """The valid file's bytes, with a short repr for hypothesis' failure reports."""

    def __repr__(self) -> str:
        return f"<valid demos/1 file, {len(self)} bytes>"


@pytest.fixture(scope="module")
def valid_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return _Bytes(write_demos(tmp_path_factory.mktemp("fuzz") / "valid.h5").read_bytes())


_mutation = mutations()


@settings(
    max_examples=50,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(mutation=_mutation)
def test_damaged_files_give_issues_never_exceptions(
    valid_bytes: bytes, mutation: tuple[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    # a read stuck in the HDF5 library on corrupt bytes is an issue after the stall timeout
    monkeypatch.setattr(isolation_mod, "_STALL_SECONDS", 1.0)
    fd, name = tempfile.mkstemp(suffix=".h5")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(_mutate(valid_bytes, mutation))
        issues = validate_file(name)
        assert isinstance(issues, list) and all(isinstance(i, Issue) for i in issues)
        assert not any("internal error" in i.message for i in issues), issues
        try:
            h5 = h5py.File(name, "r")
        except OSError:
            return
        try:
            require_valid(h5, load_layout("demos/1"), where=name)
        except PrioctlError as exc:
            assert "\n" not in str(exc)
        finally:
            with contextlib.suppress(OSError, RuntimeError, ValueError):
                h5.close()
    finally:
        os.unlink(name)
