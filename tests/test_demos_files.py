"""Loading demonstrations: lazy, and any damaged file gives a PrioctlError, nothing else."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import prioctl.io.isolation as isolation_mod
from prioctl.errors import PrioctlError
from prioctl.io.demos import DemosFileError, load_demos
from prioctl.recorder import record


class _Bytes(bytes):
    """A valid file's bytes, with a short repr for hypothesis' failure reports."""

    def __repr__(self) -> str:
        return f"<valid demos/1 file, {len(self)} bytes>"


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    out = tmp_path_factory.mktemp("small") / "small.h5"
    record(out, seconds=0.06, progress=False)
    return _Bytes(out.read_bytes())


def _touch_everything(path: Path) -> None:
    with load_demos(path) as d:
        _ = d.preset.primitive_names
        for name in d.primitives:
            p = d[name]
            for arr in (p.t, p.q, p.qd, p.u, p.u0, p.tau, p.clipped, p.variant):
                np.asarray(arr).sum()
            for j in p.traced:
                np.asarray(p.x[j]).sum()
                np.asarray(p.xdd[j]).sum()
            _ = p.variants


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_mutated_files_load_or_raise_a_prioctl_error(
    small: bytes, tmp_path: Path, data: st.DataObject, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a read stuck in the HDF5 library on corrupt bytes (the crash test's child) is an
    # error after the stall timeout; the default's 30 s is for real reads of slow disks
    monkeypatch.setattr(isolation_mod, "_STALL_SECONDS", 2.0)
    buf = bytearray(small)
    kind = data.draw(st.sampled_from(["bytes", "truncate", "zero-block"]))
    if kind == "bytes":
        for _ in range(data.draw(st.integers(1, 20))):
            i = data.draw(st.integers(0, len(buf) - 1))
            buf[i] = data.draw(st.integers(0, 255))
    elif kind == "truncate":
        buf = buf[: data.draw(st.integers(0, len(buf) - 1))]
    else:
        a = data.draw(st.integers(0, len(buf) - 1))
        n = data.draw(st.integers(1, 4096))
        buf[a : a + n] = bytes(len(buf[a : a + n]))
    path = tmp_path / "mutant.h5"
    path.write_bytes(bytes(buf))
    t0 = time.perf_counter()
    with contextlib.suppress(PrioctlError):
        _touch_everything(path)
    assert time.perf_counter() - t0 < 10.0


def test_truncated_and_foreign_files_name_the_problem(small: bytes, tmp_path: Path) -> None:
    cut = tmp_path / "cut.h5"
    cut.write_bytes(small[: len(small) // 3])
    with pytest.raises(DemosFileError, match=r"cut\.h5"):
        load_demos(cut)
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(DemosFileError, match="not an HDF5 file"):
        load_demos(text)
    with pytest.raises(DemosFileError, match="does not exist"):
        load_demos(tmp_path / "none.h5")


def test_future_format_version_is_refused_with_a_clear_message(
    small: bytes, tmp_path: Path
) -> None:
    path = tmp_path / "future.h5"
    path.write_bytes(small)
    with h5py.File(path, "r+") as f:
        f.attrs["prioctl_format"] = "demos/2"
    with pytest.raises(DemosFileError, match=r"'demos/2' is newer.*'demos/1'"):
        load_demos(path)


def test_loading_is_lazy(tmp_path: Path) -> None:
    """Opening reads no sample array: a file with a 200 MB dataset opens in well under 1 s."""
    path = tmp_path / "big.h5"
    record(path, seconds=0.02, primitives=["hit"], progress=False)
    with h5py.File(path, "r+") as f:
        g = f["primitives/hit"]
        del g["q"]
        g.create_dataset("q", shape=(4_000_000, 7), dtype="<f8", chunks=(65536, 7), fillvalue=0.0)
        g["q"][-1] = 1.0  # materialize the last chunk so the file really is large-ish
        g["q"].attrs["unit"] = "rad"  # as before: only q's data differ from its checksum
    t0 = time.perf_counter()
    with load_demos(path) as d:
        p = d["hit"]
        _ = d.primitives, d.robot_mjcf, p.n_samples
    assert time.perf_counter() - t0 < 0.5
    # ... and reading it is refused at once: 224 MB declared, the file holds about 4 MB
    with load_demos(path) as d, pytest.raises(DemosFileError, match=r"/primitives/hit/q: decl"):
        _ = d["hit"].q


def test_a_file_hdf5_gets_stuck_on_is_an_error_also_with_other_threads(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``tests/data/demos_stuck_manifest.h5`` is a fuzz mutant (of a 0.06 s recording) on
    which the HDF5 library loops for ever reading ``/integrity/path``'s attribute in
    process: the hang of a CI run, whose test worker had a thread left by a Dask test, so
    that the crash test could not fork and read it in-process.  With another thread alive
    the check now runs in a new Python process: one error after the stall timeout."""
    import threading

    monkeypatch.setattr(isolation_mod, "_STALL_SECONDS", 2.0)
    path = Path(__file__).parent / "data" / "demos_stuck_manifest.h5"
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert not isolation_mod._can_fork()
        t0 = time.perf_counter()
        with pytest.raises(DemosFileError, match=r"/integrity/\w+: reading it made no progress"):
            load_demos(path)
        assert time.perf_counter() - t0 < 10.0
    finally:
        stop.set()
        other.join()
