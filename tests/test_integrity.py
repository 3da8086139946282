"""Integrity of prioctl's files: the checksum manifest of every law and
demonstrations file, declared-size bombs, the crash test in a forked child, and the law
module below the file layer.

Corruption is made as it happens: bytes flipped in place where a dataset's values are
stored (its contiguous storage, its first chunk, or, for strings, the text in HDF5's global
heap), then the file is loaded as a user would.
"""

from __future__ import annotations

import ast
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

import prioctl.io.isolation as isolation_mod
import prioctl.io.layout as layout_mod
from prioctl.errors import PrioctlError
from prioctl.io.demos import DemosFileError, load_demos
from prioctl.io.integrity import UnverifiedFileWarning, add_checksums, verify_file
from prioctl.io.laws import LawFileError, load_law
from prioctl.io.layout import validate_file
from prioctl.laws.fit import fit_law
from prioctl.recorder import record
from tests.mutations import mutate as _mutate
from tests.mutations import mutations

ROOT = Path(__file__).resolve().parents[1]
LAW1 = ROOT / "tests" / "data" / "law1_linear.h5"  # written by prioctl 0.1: no checksums
PRIMS = ("hit", "move", "orient")  # the preset's primitives, highest first
LEVELS = ("0_hit", "1_move", "2_orient")

# every dataset of the files the fixtures write (test_the_lists_name_every_dataset holds
# them to the real files, so that the parametrization below misses none)
_COMMON = [
    "/robot/mjcf",
    "/robot/scene",
    "/robot/preset",
    "/integrity/path",
    "/integrity/sha256",
    *(f"/diagnostics/{k}" for k in ("task_error", "task_error_absolute", "xdd_rms")),
    "/diagnostics/joint_error",
    "/diagnostics/samples",
]
_SCALER = ("scaler_mean", "scaler_scale")
_NYSTROEM = ("nystroem/projection", "nystroem/weights", "nystroem/landmark_index")
LAW_DATASETS = {
    "linear": _COMMON + [f"/levels/{lv}/{k}" for lv in LEVELS for k in (*_SCALER, "theta")],
    "kernel": _COMMON
    + [f"/levels/{lv}/{k}" for lv in LEVELS for k in (*_SCALER, "support", "dual_coef")],
    "nystroem": _COMMON
    + [
        f"/levels/{lv}/{k}" for lv in LEVELS for k in (*_SCALER, "support", "dual_coef", *_NYSTROEM)
    ],
}
_PRIM_DATASETS = (
    *("t", "q", "qd", "u", "u0", "tau", "clipped", "variant"),
    *(f"tasks/{j}/{k}" for j in PRIMS for k in ("x", "xd", "xdd", "z")),
    *(f"variants/{k}" for k in ("start", "stop", "seed", "duration", "y0", "g", "gd", "yd0")),
)
DEMOS_DATASETS = [
    "/robot/mjcf",
    "/robot/scene",
    "/robot/preset",
    "/integrity/path",
    "/integrity/sha256",
    *(f"/primitives/{p}/{k}" for p in PRIMS for k in _PRIM_DATASETS),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A short recording and a linear, a kernel and a Nyström law fitted on it."""
    tmp = tmp_path_factory.mktemp("integrity")
    demos = record(tmp / "demos.h5", seconds=1.5, progress=False)
    out = {"demos": demos}
    for kind, kw in (
        ("linear", {}),
        ("kernel", {"model": "kernel", "max_support": 60}),
        (
            "nystroem",
            {"model": "kernel", "approx": "nystroem", "components": 30, "max_support": 60},
        ),
    ):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # few variants for the folds
            law = fit_law(demos, folds=2, lam=1.0, progress=False, **kw)
        out[kind] = law.save(tmp / f"{kind}.h5")
    return out


def _datasets(path: Path) -> list[str]:
    with h5py.File(path, "r") as f:
        out: list[str] = []
        f.visititems(lambda n, o: out.append("/" + n) if isinstance(o, h5py.Dataset) else None)
    return out


def _stored(path: Path, name: str) -> tuple[int, int]:
    """(offset, size) of bytes holding the values of dataset ``name`` in the file."""
    raw = path.read_bytes()
    with h5py.File(path, "r") as f:
        ds = f[name]
        if h5py.check_string_dtype(ds.dtype) is not None:  # the text, in the global heap
            value = ds[()]
            items = [value] if isinstance(value, bytes) else list(np.asarray(value).reshape(-1))
            for item in sorted(items, key=len, reverse=True):
                if raw.count(item) == 1:
                    return raw.index(item), len(item)
            raise AssertionError(f"no element of {name} is stored once")
        if ds.chunks is not None:
            info = ds.id.get_chunk_info(0)
            return int(info.byte_offset), int(info.size)
        return int(ds.id.get_offset()), int(ds.id.get_storage_size())


def _flip(path: Path, offset: int, size: int, out: Path, n: int = 8) -> Path:
    """A copy of ``path`` with up to ``n`` bytes in the middle of [offset, offset+size)
    inverted."""
    buf = bytearray(path.read_bytes())
    start = offset + max(0, (size - n) // 2)
    for i in range(start, min(start + n, offset + size)):
        buf[i] ^= 0xFF
    out.write_bytes(bytes(buf))
    return out


def _read(d: Any, name: str) -> Any:
    """Dataset ``name`` of open demonstrations, through the public accessors."""
    _, _, prim, *rel = name.split("/")
    p = d[prim]
    if rel[0] == "tasks":
        return getattr(p, rel[2])[rel[1]]
    if rel[0] == "variants":
        return p.variants[rel[1]]
    return getattr(p, rel[0])


def _names(message: str, member: str) -> bool:
    """Whether a one-line message blames ``member``."""
    pattern = rf"{re.escape(member)}: (checksum mismatch|cannot read|declares)"
    return "\n" not in message and re.search(pattern, message) is not None


def test_the_lists_name_every_dataset(files: dict[str, Path]) -> None:
    for kind, names in LAW_DATASETS.items():
        assert sorted(_datasets(files[kind])) == sorted(names), kind
    assert sorted(_datasets(files["demos"])) == sorted(DEMOS_DATASETS)


def test_files_as_written_are_whole(files: dict[str, Path]) -> None:
    for path in files.values():
        assert validate_file(path) == []
        assert verify_file(path, isolate=False) is True
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnverifiedFileWarning)
        load_law(files["kernel"])
        with load_demos(files["demos"]) as d:
            assert d["hit"].q.shape[1] == 7


# --------------------------------------------------------------------------- every dataset


@pytest.mark.parametrize(
    ("kind", "name"), [(k, n) for k, names in LAW_DATASETS.items() for n in names]
)
def test_a_corrupted_law_dataset_is_refused_naming_it(
    files: dict[str, Path], tmp_path: Path, kind: str, name: str
) -> None:
    bad = _flip(files[kind], *_stored(files[kind], name), tmp_path / "law.h5")
    with pytest.raises(LawFileError) as err:
        load_law(bad, isolate=False)
    assert _names(str(err.value), name), str(err.value)
    assert str(err.value).startswith(f"{bad}:") or f"; and {name}: " in str(err.value)


@pytest.mark.parametrize("name", DEMOS_DATASETS)
def test_a_corrupted_demos_dataset_is_refused_naming_it(
    files: dict[str, Path], tmp_path: Path, name: str
) -> None:
    bad = _flip(files["demos"], *_stored(files["demos"], name), tmp_path / "demos.h5")
    with pytest.raises(DemosFileError) as err, load_demos(bad, isolate=False) as d:
        _read(d, name)  # what a user of the array does (the embedded texts: at open)
    assert _names(str(err.value), name), str(err.value)
    assert str(err.value).startswith(f"{bad}:{name}: ")


def test_a_law_with_64_bytes_of_coefficients_flipped_is_refused(
    files: dict[str, Path], tmp_path: Path
) -> None:
    """Flipping 64 bytes in the middle of a law's coefficients used to load silently and
    command ~850 000 rad/s²."""
    for kind, name in (("linear", "/levels/1_move/theta"), ("kernel", "/levels/1_move/dual_coef")):
        bad = _flip(files[kind], *_stored(files[kind], name), tmp_path / "law.h5", n=64)
        with pytest.raises(LawFileError) as err:
            load_law(bad)  # as a user would: the crash test first
        assert str(err.value) == (
            f"{bad}:{name}: checksum mismatch (the file is corrupted); refit or restore it"
        )


def test_a_damaged_string_reference_is_refused_without_crashing(
    files: dict[str, Path], tmp_path: Path
) -> None:
    """The 16-byte heap reference of /robot/mjcf (length, heap address, index), damaged."""
    with h5py.File(files["demos"], "r") as f:
        offset = int(f["robot/mjcf"].id.get_offset())
    for at in (0, 4, 12):  # the length, the collection address, the object index
        bad = _flip(files["demos"], offset + at, 4, tmp_path / f"ref{at}.h5", n=4)
        with pytest.raises(DemosFileError, match="/robot/mjcf"):
            load_demos(bad)


# --------------------------------------------------------------------------- attributes


def _load(kind: str, path: Path) -> None:
    if kind == "demos":
        with load_demos(path, isolate=False) as d:
            d.recording("hit")
    else:
        load_law(path, isolate=False)


def _member(obj: str, attr: str) -> str:
    return f"/@{attr}" if obj == "/" else f"{obj}@{attr}"


@pytest.mark.parametrize(
    ("kind", "obj", "attr"),
    [
        ("kernel", "/nullspace", "kp"),
        ("kernel", "/levels/0_hit", "bandwidth"),
        ("kernel", "/law", "command_max"),
        ("linear", "/law", "feature_layout"),
        ("linear", "/", "robot_sha256"),
        ("demos", "/teacher", "q0"),
    ],
)
def test_a_corrupted_attribute_is_refused(
    files: dict[str, Path], tmp_path: Path, kind: str, obj: str, attr: str
) -> None:
    """Its bytes flipped where they are stored: HDF5's own checksum of the object header
    refuses numbers there, prioctl's the strings in the global heap."""
    src = files[kind]
    with h5py.File(src, "r") as f:
        value = f[obj].attrs[attr]
    needle = value.encode() if isinstance(value, str) else np.asarray(value).tobytes()
    raw = src.read_bytes()
    assert raw.count(needle) == 1
    bad = _flip(src, raw.index(needle), len(needle), tmp_path / "flip.h5", n=4)
    with pytest.raises(DemosFileError if kind == "demos" else LawFileError) as err:
        _load(kind, bad)
    message = str(err.value)
    assert _names(message, _member(obj, attr)) or _names(message, obj), message


@pytest.mark.parametrize(
    ("kind", "obj", "attr"),
    [
        ("kernel", "/nullspace", "kp"),
        ("kernel", "/levels/0_hit", "bandwidth"),
        ("kernel", "/law", "command_max"),
        ("linear", "/law", "order"),
        ("linear", "/", "robot_sha256"),
        ("demos", "/teacher", "q0"),
        ("demos", "/primitives/move", "noise_sigma"),
        ("demos", "/primitives/hit/q", "unit"),
    ],
)
def test_an_edited_attribute_is_refused_naming_it(
    files: dict[str, Path], tmp_path: Path, kind: str, obj: str, attr: str
) -> None:
    """Changed through HDF5 (its metadata consistent again): prioctl's checksum names it."""
    edited = tmp_path / "edited.h5"
    edited.write_bytes(files[kind].read_bytes())
    with h5py.File(edited, "r+") as f:
        attrs = f[obj].attrs
        old = attrs[attr]
        if isinstance(old, str):
            attrs[attr] = old + "x"
        elif np.asarray(old).dtype.kind == "O":
            attrs.create(attr, data=[f"{x}x" for x in old], dtype=h5py.string_dtype())
        else:
            attrs[attr] = np.asarray(old) + 1
    with pytest.raises(DemosFileError if kind == "demos" else LawFileError) as err:
        _load(kind, edited)
    message, member = str(err.value), _member(obj, attr)
    # alone, or after what an earlier check (the layout: robot_sha256's pattern) found
    assert "\n" not in message and message.startswith(f"{edited}:"), message
    assert f"{member}: checksum mismatch (the file is corrupted)" in message, message


def test_members_added_or_removed_after_writing_are_refused(
    files: dict[str, Path], tmp_path: Path
) -> None:
    added = tmp_path / "added.h5"
    added.write_bytes(files["linear"].read_bytes())
    with h5py.File(added, "r+") as f:
        f["levels/0_hit"].attrs["gain"] = 2.0
    with pytest.raises(LawFileError, match=r"/levels/0_hit@gain: not in the file's checksum"):
        load_law(added, isolate=False)
    assert [i.path for i in validate_file(added)] == ["/levels/0_hit@gain"]
    add_checksums(added)  # the user trusts the file as it is now
    assert validate_file(added) == [] and load_law(added).levels[0].name == "hit"
    removed = tmp_path / "removed.h5"
    removed.write_bytes(files["demos"].read_bytes())
    with h5py.File(removed, "r+") as f:
        del f["primitives/orient/variants/gd"]
    with pytest.raises(DemosFileError, match=r"/orient/variants/gd: missing, but the file's"):
        load_demos(removed, isolate=False)


def test_validate_reports_a_checksum_mismatch_with_its_path(
    files: dict[str, Path], tmp_path: Path
) -> None:
    name = "/primitives/orient/tau"
    bad = _flip(files["demos"], *_stored(files["demos"], name), tmp_path / "d.h5")
    assert validate_file(bad) == [
        layout_mod.Issue(name, "checksum mismatch (the file is corrupted)")
    ]


# --------------------------------------------------------------------------- old files


def test_files_without_checksums_load_with_a_warning(
    files: dict[str, Path], tmp_path: Path
) -> None:
    with pytest.warns(UnverifiedFileWarning, match=r"law1_linear\.h5: this law file carries no"):
        law = load_law(LAW1)
    assert law.meta["format"] == "law/1" and validate_file(LAW1) == []
    old = tmp_path / "old.h5"
    old.write_bytes(files["demos"].read_bytes())
    with h5py.File(old, "r+") as f:
        del f["integrity"]  # as the writer before this change left it
    with pytest.warns(UnverifiedFileWarning, match="demonstrations file carries no checksums"):
        load_demos(old).close()
    assert validate_file(old) == [] and verify_file(old) is False


def test_appending_to_a_file_without_checksums_leaves_it_with_all_of_them(
    tmp_path: Path,
) -> None:
    path = record(tmp_path / "grow.h5", seconds=0.1, primitives=["hit"], progress=False)
    with h5py.File(path, "r+") as f:
        del f["integrity"]
    with pytest.warns(UnverifiedFileWarning):
        record(path, seconds=0.1, primitives=["move"], append=True, progress=False)
    assert validate_file(path) == [] and verify_file(path) is True
    # ... and a file whose checksums fail is not appended to: its data would be kept
    name = "/primitives/hit/qd"
    bad = _flip(path, *_stored(path, name), tmp_path / "bad.h5")
    before = bad.read_bytes()
    with pytest.raises(PrioctlError, match=rf"bad\.h5:{name}: checksum mismatch"):
        record(bad, seconds=0.1, primitives=["orient"], append=True, progress=False)
    assert bad.read_bytes() == before


# --------------------------------------------------------------------------- sizes

_RSS_PROBE = """
import json, sys, time
from prioctl.errors import PrioctlError
from prioctl.io.laws import load_law
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
load_law(sys.argv[2], isolate=False)  # imports and a valid law first
before = hwm()
t0 = time.perf_counter()
try:
    load_law(sys.argv[1], isolate=False)
    message = "loaded"
except PrioctlError as exc:
    message = str(exc)
print(json.dumps({"seconds": time.perf_counter() - t0, "growth": hwm() - before,
                  "message": message}))
"""


def test_a_declared_size_bomb_is_refused_at_once_without_allocating(
    files: dict[str, Path], tmp_path: Path
) -> None:
    bomb = tmp_path / "bomb.h5"
    bomb.write_bytes(files["kernel"].read_bytes())
    with h5py.File(bomb, "r+") as f:
        del f["levels/0_hit/support"]
        f.create_dataset(
            "levels/0_hit/support", shape=(10**9, 10**9), dtype="<f8", chunks=(1024, 1024)
        )
    size = f"{bomb.stat().st_size / 1e3:.3g} kB"
    res = subprocess.run(
        [sys.executable, "-c", _RSS_PROBE, str(bomb), str(files["kernel"])],
        capture_output=True,
        text=True,
        check=True,
    )
    out = json.loads(res.stdout)
    assert out["message"] == (
        f"{bomb}:/levels/0_hit/support: declares 1000000000 × 1000000000 float64 (8 EB), "
        f"more than the file's {size} can hold (the file is corrupted); refit or restore it"
    )
    assert out["seconds"] < 0.5 and out["growth"] < 100e6, out
    t0 = time.perf_counter()
    with pytest.raises(LawFileError, match="declares 1000000000 × 1000000000"):
        load_law(bomb)  # the default: the crash test, then in this process
    assert time.perf_counter() - t0 < 2.0
    assert "declares 1000000000 × 1000000000 float64" in validate_file(bomb)[-1].message


def test_the_memory_budget_refuses_what_the_file_could_hold(
    files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PRIOCTL_MEMORY_BUDGET", "20k")  # above every chunk, below q
    with (
        load_demos(files["demos"], isolate=False) as d,
        pytest.raises(
            DemosFileError,
            match=r"/primitives/hit/q: declares 750 × 7 float64 \(42 kB\), more "
            r"than the memory budget of 20\.5 kB \(PRIOCTL_MEMORY_BUDGET\)",
        ),
    ):
        _ = d["hit"].q
    monkeypatch.setenv("PRIOCTL_MEMORY_BUDGET", "4k")  # below a chunk: refused at the open
    with pytest.raises(
        DemosFileError, match=r"/primitives/\w+/\w+: declares chunks of .*memory budget"
    ):
        load_demos(files["demos"], isolate=False)
    monkeypatch.setenv("PRIOCTL_MEMORY_BUDGET", "lots")
    with pytest.raises(PrioctlError, match=r"PRIOCTL_MEMORY_BUDGET='lots' is not a size"):
        load_law(files["linear"], isolate=False)


# --------------------------------------------------------------------------- crash test


def _dataset_reads(monkeypatch: pytest.MonkeyPatch, name: str, action: Any) -> None:
    """Make reading dataset ``name`` run ``action`` (as corrupt bytes can make HDF5)."""
    original = h5py.Dataset.__getitem__

    def getitem(self: Any, key: Any) -> Any:
        if self.name == name:
            action()
        return original(self, key)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", getitem)


@pytest.fixture
def _fork_now() -> None:
    if not isolation_mod._can_isolate():
        pytest.skip("the crash test needs fork (Linux, one Python thread)")


@pytest.mark.usefixtures("_fork_now")
def test_a_crash_of_the_hdf5_library_is_an_error_not_the_end_of_this_process(
    files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    _dataset_reads(
        monkeypatch, "/levels/2_orient/theta", lambda: os.kill(os.getpid(), signal.SIGSEGV)
    )
    with pytest.raises(LawFileError) as err:
        load_law(files["linear"])
    assert str(err.value) == (
        f"{files['linear']}:/levels/2_orient/theta: reading it crashed the HDF5 library "
        "(SIGSEGV): the file is corrupted; refit or restore it"
    )
    name = "/primitives/move/tasks/hit/xd"
    _dataset_reads(monkeypatch, name, lambda: os.kill(os.getpid(), signal.SIGBUS))
    with pytest.raises(DemosFileError) as err:
        load_demos(files["demos"])
    assert str(err.value) == (
        f"{files['demos']}:{name}: reading it crashed the HDF5 library (SIGBUS): the file is "
        "corrupted; record it again or restore it"
    )


@pytest.mark.usefixtures("_fork_now")
def test_a_stuck_read_is_an_error_after_the_stall_timeout(
    files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(isolation_mod, "_STALL_SECONDS", 0.5)
    _dataset_reads(monkeypatch, "/primitives/orient/u0", lambda: time.sleep(60))
    t0 = time.perf_counter()
    with pytest.raises(DemosFileError, match=r"/primitives/orient/u0: reading it made no progress"):
        load_demos(files["demos"])
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.usefixtures("_fork_now")
def test_a_starved_read_is_waited_for_and_a_blocked_one_is_not(
    files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A child silent for a stall period while runnable and given almost no CPU (a loaded
    machine) is not stuck: it is waited for, up to _STARVED_LIMIT periods.  A sleeping one
    (the state of a blocked read) is stuck after one period, as before."""
    monkeypatch.setattr(isolation_mod, "_STALL_SECONDS", 0.4)
    _dataset_reads(monkeypatch, "/primitives/orient/u0", lambda: time.sleep(1.5))
    real = isolation_mod._cpu_seconds
    monkeypatch.setattr(isolation_mod, "_cpu_seconds", lambda pid: ("R", 0.0))  # starved
    load_demos(files["demos"])  # 1.5 s of silence, under 10 periods of 0.4 s: waited for
    monkeypatch.setattr(isolation_mod, "_cpu_seconds", real)  # the child sleeps: state S
    with pytest.raises(DemosFileError, match=r"/primitives/orient/u0: reading it made no progress"):
        load_demos(files["demos"])
    assert real(os.getpid()) is not None and real(os.getpid())[0] == "R"  # reads itself


@pytest.mark.usefixtures("_fork_now")
def test_a_looping_read_is_stopped_after_one_stall_period(
    files: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A child that runs on a CPU without a message (an HDF5 call in a loop) is stuck,
    starved or not: it is stopped after one period, not waited for."""
    monkeypatch.setattr(isolation_mod, "_STALL_SECONDS", 0.5)

    def spin() -> None:
        while True:
            pass

    _dataset_reads(monkeypatch, "/primitives/orient/u0", spin)
    t0 = time.perf_counter()
    with pytest.raises(DemosFileError, match=r"/primitives/orient/u0: reading it made no progress"):
        load_demos(files["demos"])
    assert time.perf_counter() - t0 < 0.5 * isolation_mod._STARVED_LIMIT


def test_without_fork_the_checks_run_in_this_process(
    files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[int] = []
    real = isolation_mod._run_child
    monkeypatch.setattr(isolation_mod, "_run_child", lambda *a: calls.append(1) or real(*a))
    if isolation_mod._can_isolate():
        load_law(files["linear"])
        assert calls == [1]  # the default: one child
        load_law(files["linear"], isolate=False)
        assert calls == [1]
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:  # another thread: forking is unsafe, the child is a new Python process
        name = "/levels/0_hit/scaler_scale"
        bad = _flip(files["linear"], *_stored(files["linear"], name), tmp_path / "t.h5")
        assert not isolation_mod._can_fork()
        with pytest.raises(LawFileError, match=rf"{name}: checksum mismatch"):
            load_law(bad)
        assert len(calls) == (2 if sys.platform.startswith("linux") else 0)
    finally:
        stop.set()
        other.join()


# --------------------------------------------------------------------------- fuzz


class _Bytes(bytes):
    def __repr__(self) -> str:
        return f"<valid law/2 file, {len(self)} bytes>"


_mutation = mutations(flip64=True)


@pytest.fixture(scope="module")
def reference(files: dict[str, Path]) -> tuple[bytes, Any]:
    return _Bytes(files["linear"].read_bytes()), load_law(files["linear"])


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(mutation=_mutation)
def test_fuzz_load_law_gives_the_law_or_one_line_prioctl_error(
    reference: tuple[bytes, Any],
    tmp_path: Path,
    mutation: tuple[str, Any],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Mutated valid files: the exact law (the damage missed every member) or one line of
    prioctl's; no other exception, no hang, this process never crashes (the crash test)."""
    monkeypatch.setattr(isolation_mod, "_STALL_SECONDS", 2.0)
    data, law = reference
    path = tmp_path / "mutant.h5"
    path.write_bytes(_mutate(data, mutation))
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnverifiedFileWarning)  # the manifest cut away
            got = load_law(path)
    except PrioctlError as exc:
        assert "\n" not in str(exc) and str(exc)
    else:  # whatever loads is the law that was saved, bit for bit
        for a, b in zip(got.levels, law.levels, strict=True):
            for key in ("mean", "scale", "theta", "support", "dual_coef"):
                np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        np.testing.assert_array_equal(got.kp, law.kp)
    assert time.perf_counter() - t0 < 10.0


# --------------------------------------------------------------------------- layering


def test_the_law_module_never_imports_the_file_layer() -> None:
    tree = ast.parse((ROOT / "prioctl" / "laws" / "law.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            assert not (node.module or "").startswith("prioctl.io"), node.module
        elif isinstance(node, ast.Import):
            assert not any(a.name.startswith("prioctl.io") for a in node.names)
    code = "import sys, prioctl.laws.law; print('prioctl.io' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "False"


def test_law_save_writes_through_the_file_layer(files: dict[str, Path], tmp_path: Path) -> None:
    from prioctl.io.laws import save_law

    law = load_law(files["nystroem"])
    one, two = law.save(tmp_path / "one.h5"), save_law(law, tmp_path / "two.h5")
    assert one.read_bytes() == two.read_bytes() and validate_file(one) == []
    back = load_law(one)
    for a, b in zip(back.levels, law.levels, strict=True):
        np.testing.assert_array_equal(a.dual_coef, b.dual_coef)


@pytest.mark.usefixtures("_fork_now")
@pytest.mark.parametrize("kind", ["demos", "law"])
def test_an_unreadable_manifest_is_refused_from_the_childs_read_alone(
    kind: str, files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """When the child's read meets a manifest it cannot use, the caller says so from that
    read, with the message of its own read, and does not read the manifest again (a read of
    corrupt HDF5 data that returned in the child may hang in the caller)."""
    import shutil

    import prioctl.io.integrity as integrity

    path = tmp_path / f"{kind}.h5"
    shutil.copy(files["demos" if kind == "demos" else "linear"], path)
    with h5py.File(path, "a") as f:
        f["integrity"].attrs["algorithm"] = "md5"
    load = load_demos if kind == "demos" else load_law
    error = DemosFileError if kind == "demos" else LawFileError
    with pytest.raises(error) as own:  # the caller's own read, without a child
        if kind == "demos":
            load_demos(path, isolate=False)
        else:
            load_law(path, isolate=False)
    assert "/integrity@algorithm: checksums of kind 'md5'" in str(own.value)
    parent, original = os.getpid(), integrity._read_manifest

    def in_the_child_only(*args: Any, **kwargs: Any) -> Any:
        assert os.getpid() != parent, "the manifest was read again by the caller"
        return original(*args, **kwargs)

    monkeypatch.setattr(integrity, "_read_manifest", in_the_child_only)
    with pytest.raises(error) as err:
        load(path)
    assert str(err.value) == str(own.value)
