"""ROS bags and MCAP as joint-space logs (prioctl.io.logs.ros): round trips, ROS 2 bag folders,
joint order, topic and message errors, zero-order hold, truncated and damaged files."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from prioctl.io.logs import JointLog, LogError

pytest.importorskip("rosbags")
pytest.importorskip("mcap")
pytest.importorskip("mcap_ros2")

from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from prioctl.io.logs import ros

JS, CMD, TGT = "/joint_states", "/joint_commands", "/task_targets"
JOINTS = tuple(f"j{k + 1}" for k in range(7))
TARGETS = ("hit.pos_x", "hit.pos_y", "hit.pos_z", "hold.pos_x", "hold.pos_y")
NS = 1_000_000_000


def make_log(T: int = 300, *, full: bool = True, seed: int = 0) -> JointLog:
    rng = np.random.default_rng(seed)
    n = len(JOINTS)

    def r(m: int) -> Any:
        return rng.standard_normal((T, m)) if full else None

    return JointLog(
        path=Path("synthetic"),
        format="npz",
        t=np.arange(T, dtype=np.float64) * 0.002 + 1.5,
        joints=JOINTS,
        q=rng.standard_normal((T, n)),
        qd=r(n),
        qdd=r(n),
        tau=r(n),
        targets=TARGETS if full else (),
        xdd=r(len(TARGETS)),
    )


def assert_same(a: JointLog, b: JointLog) -> None:
    assert a.joints == b.joints
    assert a.targets == b.targets
    np.testing.assert_allclose(b.t, a.t, rtol=0, atol=1e-12)
    for key in ("q", "qd", "qdd", "tau", "xdd"):
        x, y = getattr(a, key), getattr(b, key)
        if x is None:
            assert y is None, key
        else:
            assert y is not None, key
            assert y.dtype == np.float64 and y.flags.c_contiguous, key
            assert y.shape == x.shape and np.array_equal(x, y), key
    assert b.t.dtype == np.float64 and b.t.flags.c_contiguous


# -- writing bags of arbitrary messages (the fields form of ros._records) ------------------


def js_fields(ns: int, names: Any, pos: Any, vel: Any = (), eff: Any = ()) -> dict[str, Any]:
    return {
        "header": {"stamp": {"sec": ns // NS, "nanosec": ns % NS}, "frame_id": ""},
        "name": list(names),
        "position": [float(x) for x in pos],
        "velocity": [float(x) for x in vel],
        "effort": [float(x) for x in eff],
    }


def traj_fields(ns: int, names: Any, acc: Any) -> dict[str, Any]:
    point = {
        "positions": [],
        "velocities": [],
        "accelerations": [float(x) for x in acc],
        "effort": [],
        "time_from_start": {"sec": 0, "nanosec": 0},
    }
    return {
        "header": {"stamp": {"sec": ns // NS, "nanosec": ns % NS}, "frame_id": ""},
        "joint_names": list(names),
        "points": [point],
    }


Msg = tuple[str, str, int, Any]  # topic, type, log time [ns], fields (or a String's text)


def write_bag(kind: str, path: Path, msgs: list[Msg], *, empty: tuple[str, ...] = ()) -> Path:
    """Write ``msgs`` as ``kind``: bag1, sqlite3 or mcap (ROS 2 folders), or mcapfile."""
    topics: dict[str, str] = {}
    for topic, typ, _, _ in msgs:
        topics.setdefault(topic, typ)
    for topic in empty:
        topics.setdefault(topic, ros.JOINT_STATE)
    if kind == "mcapfile":
        from mcap_ros2.writer import Writer

        defs = {**ros.ROS2_MSGDEFS, "std_msgs/msg/String": "string data\n"}
        with open(path, "wb") as fh:
            w = Writer(fh)
            schemas = {t: w.register_msgdef(typ, defs[typ]) for t, typ in topics.items()}
            for topic in empty:  # a channel without messages (Writer adds them on use)
                w._writer.register_channel(topic, "cdr", schemas[topic].id)
            for topic, typ, ns, fields in msgs:
                data = {"data": fields} if typ == "std_msgs/msg/String" else fields
                w.write_message(topic, schemas[topic], data, log_time=ns, publish_time=ns)
            w.finish()  # type: ignore[no-untyped-call]
        return path
    ros1 = kind == "bag1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    build = ros._ros_builder(store.types, ros1=ros1)

    def obj(typ: str, fields: Any, seq: int) -> Any:
        if typ == "std_msgs/msg/String":
            return store.types[typ](data=fields)
        return build(typ, fields, seq)

    if ros1:
        with Writer1(path) as w1:
            c1 = {t: w1.add_connection(t, typ, typestore=store) for t, typ in topics.items()}
            for seq, (topic, typ, ns, fields) in enumerate(msgs):
                w1.write(c1[topic], ns, store.serialize_ros1(obj(typ, fields, seq), typ))
        return path
    plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
    with Writer2(path, version=9, storage_plugin=plugin) as w2:
        c2 = {t: w2.add_connection(t, typ, typestore=store) for t, typ in topics.items()}
        for seq, (topic, typ, ns, fields) in enumerate(msgs):
            w2.write(c2[topic], ns, store.serialize_cdr(obj(typ, fields, seq), typ))
    return path


def log_msgs(log: JointLog) -> list[Msg]:
    """The messages ros writes for ``log`` (to rewrite them in other containers)."""
    types = {JS: ros.JOINT_STATE, CMD: ros.TRAJECTORY, TGT: ros.TRAJECTORY}
    return [(t, types[t], ns, f) for t, ns, f in ros._records(log, Path("x"), 2**31 - 1)]


KINDS = ("bag1", "sqlite3", "mcap", "mcapfile")


def read(kind: str, path: Path, **kw: Any) -> JointLog:
    return (ros.read_mcap if kind == "mcapfile" else ros.read_rosbag)(path, **kw)


def bag_name(kind: str, tmp_path: Path, stem: str = "log") -> Path:
    return tmp_path / {"bag1": f"{stem}.bag", "mcapfile": f"{stem}.mcap"}.get(kind, stem)


# -- round trips ---------------------------------------------------------------------------


@pytest.mark.parametrize("full", [True, False], ids=["all-fields", "q-only"])
@pytest.mark.parametrize("fmt", ["rosbag", "mcap"])
def test_round_trip(tmp_path: Path, fmt: str, full: bool) -> None:
    log = make_log(full=full)
    path = tmp_path / ("hit.bag" if fmt == "rosbag" else "hit.mcap")
    (ros.write_rosbag if fmt == "rosbag" else ros.write_mcap)(log, path)
    back = (ros.read_rosbag if fmt == "rosbag" else ros.read_mcap)(path)
    assert_same(log, back)
    assert back.format == fmt and back.topic == JS and back.path == path
    assert back.where(11) == "message 11 on /joint_states"


def test_read_log_dispatch(tmp_path: Path) -> None:
    from prioctl.io.logs import read_log, write_log

    log = make_log(T=40)
    for fmt, name in (("rosbag", "a.bag"), ("mcap", "a.mcap")):
        write_log(log, tmp_path / name, fmt)
        assert_same(log, read_log(tmp_path / name))


def test_mcap_schemas_are_rosbags_definitions() -> None:
    store = get_typestore(Stores.ROS2_HUMBLE)
    for typ, text in ros.ROS2_MSGDEFS.items():
        assert store.generate_msgdef(typ, ros_version=2)[0] == text


def test_write_rosbag_refuses_existing(tmp_path: Path) -> None:
    path = tmp_path / "x.bag"
    path.write_bytes(b"keep")
    with pytest.raises(LogError, match="exists"):
        ros.write_rosbag(make_log(T=5), path)
    assert path.read_bytes() == b"keep"


def test_write_refuses_negative_time(tmp_path: Path) -> None:
    log = make_log(T=5)
    log.t = log.t - 10.0
    for w, name in ((ros.write_rosbag, "n.bag"), (ros.write_mcap, "n.mcap")):
        with pytest.raises(LogError, match="ROS time"):
            w(log, tmp_path / name)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_folder(tmp_path: Path, storage: str) -> None:
    log = make_log(T=120)
    folder = write_bag(storage, tmp_path / "bag2", log_msgs(log))
    back = ros.read_rosbag(folder)
    assert_same(log, back)
    if storage == "sqlite3":  # a storage file of the folder reads as its folder
        (db3,) = folder.glob("*.db3")
        assert_same(log, ros.read_rosbag(db3))
    else:  # rosbag2's mcap storage files are standalone ROS 2 MCAP files
        (mc,) = folder.glob("*.mcap")
        assert_same(log, ros.read_mcap(mc))


def test_zero_stamp_uses_log_time(tmp_path: Path) -> None:
    msgs = [
        (JS, ros.JOINT_STATE, 2 * NS + k * 1_000_000, js_fields(0, ["a"], [float(k)]))
        for k in range(5)
    ]
    back = ros.read_mcap(write_bag("mcapfile", tmp_path / "z.mcap", msgs))
    np.testing.assert_allclose(back.t, 2.0 + np.arange(5) * 1e-3, rtol=0, atol=1e-12)


# -- joint order, topics, messages ------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_permuted_joint_order(tmp_path: Path, kind: str) -> None:
    log = make_log(T=30)
    rng = np.random.default_rng(1)
    msgs = []
    for topic, typ, ns, f in log_msgs(log):
        if ns // 1_000_000 % 3 == 1:  # every third sample: names in another order
            key = "name" if topic == JS else "joint_names"
            vals: tuple[str, ...] = ("position", "velocity", "effort") if topic == JS else ()
            perm = rng.permutation(len(f[key]))
            f = dict(f)
            f[key] = [f[key][p] for p in perm]
            for v in vals:
                f[v] = [f[v][p] for p in perm]
            if topic != JS:
                pt = dict(f["points"][0])
                pt["accelerations"] = [pt["accelerations"][p] for p in perm]
                f["points"] = [pt]
        msgs.append((topic, typ, ns, f))
    back = read(kind, write_bag(kind, bag_name(kind, tmp_path), msgs))
    assert_same(log, back)


@pytest.mark.parametrize("kind", ["bag1", "mcapfile"])
def test_missing_topics(tmp_path: Path, kind: str) -> None:
    log = make_log(T=10, full=False)
    path = write_bag(kind, bag_name(kind, tmp_path), log_msgs(log))
    with pytest.raises(LogError) as err:
        read(kind, path, topic="/robot/joint_states")
    msg = str(err.value)
    assert str(path) in msg and "/robot/joint_states" in msg and "/joint_states (" in msg
    assert "JointState" in msg and "\n" not in msg
    # an explicit command topic must be there; the default one may be absent
    with pytest.raises(LogError, match="no topic /cmd"):
        read(kind, path, command_topic="/cmd")
    with pytest.raises(LogError, match="no topic /tgt"):
        read(kind, path, target_topic="/tgt")
    assert read(kind, path).qdd is None


@pytest.mark.parametrize("kind", ["sqlite3", "mcapfile"])
def test_wrong_type_and_empty_topic(tmp_path: Path, kind: str) -> None:
    msgs: list[Msg] = [(JS, "std_msgs/msg/String", NS, "hello")]
    path = write_bag(kind, bag_name(kind, tmp_path, "a"), msgs)
    with pytest.raises(LogError) as err:
        read(kind, path)
    msg = str(err.value)
    assert "/joint_states" in msg and "std_msgs/msg/String" in msg
    assert "sensor_msgs/msg/JointState" in msg and "\n" not in msg
    cmds: list[Msg] = [(CMD, ros.TRAJECTORY, NS, traj_fields(NS, ["a"], [1.0]))]
    path = write_bag(kind, bag_name(kind, tmp_path, "b"), cmds, empty=(JS,))
    with pytest.raises(LogError, match="/joint_states holds no messages"):
        read(kind, path)


def _states(n: int, names: Any = ("a", "b")) -> list[Msg]:
    return [
        (JS, ros.JOINT_STATE, NS + k * NS // 100, js_fields(NS + k * NS // 100, names, [k, -k]))
        for k in range(n)
    ]


@pytest.mark.parametrize("kind", ["sqlite3", "mcapfile"])
def test_message_errors(tmp_path: Path, kind: str) -> None:
    def check(msgs: list[Msg], pattern: str, stem: str) -> None:
        path = write_bag(kind, bag_name(kind, tmp_path, stem), msgs)
        with pytest.raises(LogError, match=pattern) as err:
            read(kind, path)
        assert "\n" not in str(err.value) and str(path) in str(err.value)

    msgs = _states(20)
    topic, typ, ns, _ = msgs[12]
    msgs[12] = (topic, typ, ns, js_fields(ns, ["a", "c"], [0, 0]))
    check(msgs, r"message 12 on /joint_states: .*lacks b; has c", "names")
    msgs = _states(20)
    msgs[7] = (topic, typ, msgs[7][2], js_fields(msgs[7][2], ["a", "b"], [0]))
    check(msgs, r"message 7 on /joint_states: 1 positions for 2 joint names", "npos")
    msgs = [(t, ty, ns, js_fields(ns, ["a", "b"], [1, 2], [3, 4])) for t, ty, ns, _ in _states(9)]
    msgs[4] = (topic, typ, msgs[4][2], js_fields(msgs[4][2], ["a", "b"], [1, 2]))
    check(msgs, r"message 4 on /joint_states has no velocity although message 0 has", "vel")
    msgs = [(t, ty, ns, js_fields(ns, ["a", "b"], [1, 2], [], [3])) for t, ty, ns, _ in _states(3)]
    check(msgs, r"message 0 on /joint_states: 1 effort values for 2 joints", "eff")
    msgs = [
        *_states(10),
        (CMD, ros.TRAJECTORY, NS, traj_fields(NS, ["a", "b"], [1, 2])),
        (CMD, ros.TRAJECTORY, NS + 1, traj_fields(NS + 1, ["a", "x"], [1, 2])),
    ]
    check(msgs, r"message 1 on /joint_commands: its joint names differ .*lacks b; has x", "cmd")


def _zoh_msgs(offset_ns: int) -> tuple[list[Msg], np.ndarray, np.ndarray]:
    """20 joint states every 2 ms; commands every 4 ms from sample 3 (+ offset), value m."""
    t_ns = np.array([3 * NS + k * 2_000_000 for k in range(20)])
    c_ns = np.array([t_ns[3] + offset_ns + m * 4_000_000 for m in range(8)])
    msgs: list[Msg] = [
        (JS, ros.JOINT_STATE, int(ns), js_fields(int(ns), ["a"], [k])) for k, ns in enumerate(t_ns)
    ]
    msgs += [
        (CMD, ros.TRAJECTORY, int(ns), traj_fields(int(ns), ["a"], [float(m)]))
        for m, ns in enumerate(c_ns)
    ]
    msgs += [
        (TGT, ros.TRAJECTORY, int(ns), traj_fields(int(ns), ["p.x", "p.y"], [m, -m]))
        for m, ns in enumerate(c_ns)
    ]
    msgs.sort(key=lambda m: m[2])
    return msgs, t_ns, c_ns


@pytest.mark.parametrize("offset_ns", [0, 1_000_000], ids=["same-stamps", "between"])
@pytest.mark.parametrize("kind", ["bag1", "mcapfile"])
def test_zero_order_hold(tmp_path: Path, kind: str, offset_ns: int) -> None:
    msgs, t_ns, c_ns = _zoh_msgs(offset_ns)
    path = write_bag(kind, bag_name(kind, tmp_path), msgs)
    with pytest.warns(RuntimeWarning, match=r"dropping the first (3|4) message\(s\) on /joint"):
        back = read(kind, path)
    expect_idx = [k for k in range(20) if t_ns[k] >= c_ns[0]]
    latest = [max(m for m in range(8) if c_ns[m] <= t_ns[k]) for k in expect_idx]
    assert len(expect_idx) == (17 if offset_ns == 0 else 16)
    np.testing.assert_array_equal(back.q[:, 0], expect_idx)
    np.testing.assert_array_equal(back.qdd[:, 0], latest)  # type: ignore[index]
    assert back.targets == ("p.x", "p.y")
    np.testing.assert_array_equal(back.xdd, np.column_stack([latest, -np.array(latest)]))
    np.testing.assert_allclose(back.t, t_ns[expect_idx] / 1e9, rtol=0, atol=1e-12)
    assert back.where(0) == f"message {expect_idx[0]} on /joint_states"


def test_zero_order_hold_nothing_left(tmp_path: Path) -> None:
    msgs = [*_states(5), (CMD, ros.TRAJECTORY, 9 * NS, traj_fields(9 * NS, ["a", "b"], [1, 2]))]
    path = write_bag("mcapfile", tmp_path / "late.mcap", msgs)
    with warnings.catch_warnings(), pytest.raises(LogError, match="every message on"):
        warnings.simplefilter("error")
        ros.read_mcap(path)


# -- truncated and damaged files ------------------------------------------------------------


def _damaged_versions(data: bytes) -> list[tuple[str, bytes]]:
    out = [(f"cut {f}", data[: int(len(data) * f)]) for f in (0.3, 0.6, 0.9)]
    out.append(("cut len-1", data[:-1]))
    return out


def _random_middle(data: bytes, seed: int) -> bytes:
    bad = bytearray(data)
    mid = len(data) // 2
    bad[mid : mid + 64] = np.random.default_rng(seed).bytes(64)
    return bytes(bad)


def _expect_damaged(reader: Any, path: Path) -> None:
    with pytest.raises(LogError) as err:
        reader(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg, msg
    assert "truncated or damaged" in msg or "damaged" in msg, msg


@pytest.mark.parametrize("fmt", ["rosbag", "mcap"])
def test_truncated_and_damaged_files(tmp_path: Path, fmt: str) -> None:
    log = make_log(T=60)
    good = tmp_path / ("good.bag" if fmt == "rosbag" else "good.mcap")
    (ros.write_rosbag if fmt == "rosbag" else ros.write_mcap)(log, good)
    reader = ros.read_rosbag if fmt == "rosbag" else ros.read_mcap
    data = good.read_bytes()
    cases = _damaged_versions(data) + [(f"random {s}", _random_middle(data, s)) for s in range(3)]
    for k, (_, blob) in enumerate(cases):
        bad = tmp_path / f"bad{k}{good.suffix}"
        bad.write_bytes(blob)
        _expect_damaged(reader, bad)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_truncated_ros2_bag(tmp_path: Path, storage: str) -> None:
    msgs = log_msgs(make_log(T=60))
    folder = write_bag(storage, tmp_path / "bag2", msgs)
    (store,) = [p for p in folder.iterdir() if p.name != "metadata.yaml"]
    data = store.read_bytes()
    cases = _damaged_versions(data)
    if storage == "mcap":
        cases += [(f"random {s}", _random_middle(data, s)) for s in range(3)]
    for _, blob in cases:
        store.write_bytes(blob)
        _expect_damaged(ros.read_rosbag, folder)


def test_not_a_bag(tmp_path: Path) -> None:
    junk = np.random.default_rng(3).bytes(5000)
    for name, reader in (("j.bag", ros.read_rosbag), ("j.mcap", ros.read_mcap)):
        (tmp_path / name).write_bytes(junk)
        with pytest.raises(LogError) as err:
            reader(tmp_path / name)
        assert "\n" not in str(err.value) and str(tmp_path / name) in str(err.value)
    (tmp_path / "empty.bag").write_bytes(b"")
    with pytest.raises(LogError):
        ros.read_rosbag(tmp_path / "empty.bag")
    (tmp_path / "nometa").mkdir()
    with pytest.raises(LogError, match=r"metadata\.yaml"):
        ros.read_rosbag(tmp_path / "nometa")


def test_epoch_stamps(tmp_path: Path) -> None:
    log = make_log(T=50, full=False)
    log.t = 1.7e9 + np.arange(50, dtype=np.float64) * 0.002
    ros.write_mcap(log, tmp_path / "epoch.mcap")
    back = ros.read_mcap(tmp_path / "epoch.mcap")
    np.testing.assert_allclose(back.t, log.t, rtol=0, atol=2.5e-7)  # float64's resolution
    assert (np.diff(back.t) > 0).all()
