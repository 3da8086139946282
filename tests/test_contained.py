"""Files that cannot reach outside themselves (prioctl.io.contained).

Each attack is built as an attacker would: a valid law or demonstrations file whose one
dataset is replaced by HDF5 external storage, a virtual dataset or an external link, the
checksum manifest then recomputed over it so that it agrees.  The outside object is a
FIFO nobody writes to wherever HDF5 would open it: a reader that opened it would block
for ever.  A watcher process (not a thread: a thread would turn the crash test's fork
off) keeps trying to open the FIFO's other end without blocking; it succeeds only while
somebody holds the FIFO open for reading, which it records, and it then unblocks them.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.errors import PrioctlError
from prioctl.io import integrity
from prioctl.io.contained import ALLOWED_FILTERS, reach_problems
from prioctl.io.demos import DemosFileError, load_demos
from prioctl.io.laws import LawFileError, load_law, read_law_bytes
from prioctl.io.layout import validate_file

LAW_MEMBER = "/levels/0_single/theta"
DEMOS_MEMBER = "/primitives/hit/q"
KINDS = ("external-file", "external-fifo", "virtual-fifo", "link-fifo")
KEYWORD = {
    "external-file": "external storage",
    "external-fifo": "external storage",
    "virtual-fifo": "virtual dataset",
    "link-fifo": "external link",
}

_WATCH = textwrap.dedent(
    """
    import errno, os, sys, time
    fifo, marker = sys.argv[1], sys.argv[2]
    while True:
        try:
            fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        except OSError as exc:
            if exc.errno != errno.ENXIO:
                raise
        else:
            open(marker, "a").write("opened\\n")
            os.close(fd)
        time.sleep(0.02)
    """
)


class _Fifo:
    """A FIFO nobody writes to, watched: :attr:`opened` says whether anybody opened it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.marker = path.with_suffix(".opened")
        self.proc: subprocess.Popen[bytes] | None = None

    def make(self) -> None:
        if self.path.exists():
            self.path.unlink()
        os.mkfifo(self.path)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _WATCH, str(self.path), str(self.marker)]
        )

    @property
    def opened(self) -> bool:
        return self.marker.exists()

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="module")
def sources(default_single: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from prioctl.recorder import record

    demos = record(tmp_path_factory.mktemp("src") / "d.h5", seconds=0.06, progress=False)
    return {"law": default_single, "demos": demos}


def _replace(
    src: Path, path: Path, member: str, make: Callable[[h5py.File, np.ndarray], Any]
) -> np.ndarray:
    """A copy of ``src`` at ``path`` whose ``member`` is what ``make(file, value)`` puts in
    its place (a dataset gets the member's attributes back), the manifest then recomputed
    as add_checksums would: it agrees.  Returns the member's value."""
    shutil.copyfile(src, path)
    with h5py.File(path, "r+") as f:
        value = np.ascontiguousarray(f[member][()])
        attrs = dict(f[member].attrs)
        del f[member]
        ds = make(f, value)
        if ds is not None:
            for k, v in attrs.items():
                ds.attrs[k] = v
        integrity.write_manifest(f)
    return value


def _stored(**options: Any) -> Callable[[h5py.File, np.ndarray], Any]:
    """For :func:`_replace`: the law's coefficients again, stored with h5py's dataset
    ``options``."""
    return lambda f, value: f.create_dataset(LAW_MEMBER, data=value, **options)


def _attack(src: Path, member: str, kind: str, folder: Path) -> tuple[Path, _Fifo | None]:
    """A copy of ``src`` whose ``member`` reaches outside the file in the way ``kind``
    says, its manifest recomputed (it agrees); the FIFO, for the kinds that have one."""
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{kind}.h5"
    outside = folder / f"{kind}.outside"

    def make(f: h5py.File, value: np.ndarray) -> Any:
        if kind.startswith("external-"):
            outside.write_bytes(value.tobytes())
            return f.create_dataset(
                member,
                shape=value.shape,
                dtype=value.dtype,
                external=[(str(outside), 0, value.nbytes)],
            )
        if kind == "virtual-fifo":
            with h5py.File(outside, "w") as g:
                g["x"] = value
            layout = h5py.VirtualLayout(shape=value.shape, dtype=value.dtype)
            layout[...] = h5py.VirtualSource(str(outside), "x", shape=value.shape)
            return f.create_virtual_dataset(member, layout)
        f[member] = h5py.ExternalLink(str(outside), "/x")
        return None  # a link has no attributes

    _replace(src, out, member, make)
    fifo = None
    if kind.endswith("-fifo"):
        fifo = _Fifo(outside)
        fifo.make()
    return out, fifo


@pytest.fixture
def attack(sources: dict[str, Path], tmp_path: Path) -> Iterator[Any]:
    made: list[_Fifo] = []

    def build(which: str, kind: str) -> Path:
        member = LAW_MEMBER if which == "law" else DEMOS_MEMBER
        path, fifo = _attack(sources[which], member, kind, tmp_path / which)
        if fifo is not None:
            made.append(fifo)
        return path

    yield build
    time.sleep(0.1)  # a last poll of the watchers
    opened = [f.path.name for f in made if f.opened]
    for f in made:
        f.stop()
    assert not opened, f"a reader opened the outside FIFO: {opened}"


def _one_line(text: str) -> str:
    lines = [x for x in text.strip().splitlines() if x.strip()]
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("which", ["law", "demos"])
def test_a_file_reaching_outside_itself_is_refused_by_every_reader(
    which: str, kind: str, attack: Any
) -> None:
    from prioctl_cli.main import cli

    path = attack(which, kind)
    member = LAW_MEMBER if which == "law" else DEMOS_MEMBER
    loader, error = (load_law, LawFileError) if which == "law" else (load_demos, DemosFileError)

    t0 = time.perf_counter()
    with pytest.raises(error) as info:
        loader(path)
    assert time.perf_counter() - t0 < 2.0
    message = _one_line(str(info.value))
    assert member in message and KEYWORD[kind] in message and str(path) in message

    t0 = time.perf_counter()
    issues = validate_file(path)
    assert time.perf_counter() - t0 < 2.0
    assert any(i.path == member and KEYWORD[kind] in i.message for i in issues), issues

    runner = CliRunner()
    for args in (
        ["validate", str(path)],
        ["inspect", str(path)],
        ["eval", str(path), "--episodes", "1"]
        if which == "law"
        else ["fit", str(path), "-o", str(path.with_name("out.h5"))],
    ):
        t0 = time.perf_counter()
        res = runner.invoke(cli, args)
        assert time.perf_counter() - t0 < 2.0, args
        assert res.exit_code != 0, (args, res.output)
        assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
        assert member in res.output and KEYWORD[kind] in res.output, (args, res.output)
        if args[0] != "validate":  # validate lists every problem, then a summary
            _one_line(res.output)
    assert not path.with_name("out.h5").exists()

    if which == "law":  # as bytes too (what a Dask worker receives)
        with pytest.raises(LawFileError) as info:
            load_law(path.read_bytes(), source=str(path))
        assert member in _one_line(str(info.value)) and KEYWORD[kind] in str(info.value)

    with pytest.raises(PrioctlError) as info:  # add_checksums never reads it either
        integrity.add_checksums(path)
    assert member in str(info.value)
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".partial")]


def test_the_reach_check_agrees_with_hdf5s_own_properties(tmp_path: Path) -> None:
    """Each kind is named from the HDF5 library's own view of the object (the creation
    property list, the link type), and a plain file has no problem at all."""
    path = tmp_path / "all.h5"
    with h5py.File(path, "w") as f:
        f["plain"] = np.arange(4.0)
        f.create_dataset("gz", data=np.arange(100.0), compression="gzip", shuffle=True)
        f.create_dataset("ext", shape=(2,), dtype="f8", external=[(str(tmp_path / "x"), 0, 16)])
        f.create_dataset("so", data=np.arange(100.0), scaleoffset=2)
        f["soft"] = h5py.SoftLink("/plain")
        f["link"] = h5py.ExternalLink("other.h5", "/y")
        g = f.create_group("deep/er")
        lay = h5py.VirtualLayout(shape=(3,), dtype="f8")
        lay[...] = h5py.VirtualSource("src.h5", "z", shape=(3,))
        g.create_virtual_dataset("v", lay)
    with h5py.File(path, "r") as f:
        got = {p.path: p.message for p in reach_problems(f)}
        assert f["ext"].id.get_create_plist().get_external_count() == 1
        assert f["deep/er/v"].is_virtual
    assert set(got) == {"/ext", "/so", "/link", "/deep/er/v"}
    assert "external storage" in got["/ext"] and "'x'" not in got["/ext"]
    assert "scaleoffset" in got["/so"] and "(id 6)" in got["/so"]
    assert "'other.h5':/y" in got["/link"]
    assert "'src.h5':z" in got["/deep/er/v"]
    assert set(ALLOWED_FILTERS.values()) >= {"gzip", "shuffle", "fletcher32"}


def test_a_filter_outside_the_allow_list_is_refused_in_one_line(
    sources: dict[str, Path], tmp_path: Path
) -> None:
    path = tmp_path / "so.h5"
    _replace(sources["law"], path, LAW_MEMBER, _stored(scaleoffset=10))
    with pytest.raises(LawFileError) as info:
        load_law(path)
    message = _one_line(str(info.value))
    assert LAW_MEMBER in message and "scaleoffset" in message
    assert any(i.path == LAW_MEMBER for i in validate_file(path))


def test_gzip_is_allowed_and_validate_agrees_with_the_loader(
    sources: dict[str, Path], tmp_path: Path
) -> None:
    """A file compressed with an allowed filter loads, and validate calls it valid; a file
    whose chunks exceed the memory budget is refused by both."""
    path = tmp_path / "gz.h5"
    _replace(sources["law"], path, LAW_MEMBER, _stored(compression="gzip", shuffle=True))
    load_law(path)
    assert validate_file(path) == []


def test_chunks_beyond_the_memory_budget_are_refused_from_metadata(
    sources: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "chunks.h5"

    def one_chunk(f: h5py.File, value: np.ndarray) -> Any:
        return f.create_dataset(LAW_MEMBER, data=value, chunks=value.shape)

    value = _replace(sources["law"], path, LAW_MEMBER, one_chunk)
    load_law(path)  # within the default budget: loads
    budget = value.nbytes // 2
    monkeypatch.setenv(integrity.BUDGET_ENV, str(budget))
    with pytest.raises(LawFileError) as info:
        load_law(path)
    assert LAW_MEMBER in str(info.value) and "memory budget" in str(info.value)
    assert any(i.path == LAW_MEMBER for i in validate_file(path))


def test_a_fifo_given_as_the_file_is_refused_without_opening_it(tmp_path: Path) -> None:
    from prioctl_cli.main import cli

    fifo = _Fifo(tmp_path / "in.h5")
    fifo.make()
    try:
        for loader in (load_law, load_demos):
            with pytest.raises(PrioctlError, match="FIFO"):
                loader(fifo.path)
        issues = validate_file(fifo.path)
        assert len(issues) == 1 and "FIFO" in issues[0].message
        with pytest.raises(PrioctlError, match="FIFO"):
            integrity.add_checksums(fifo.path)
        with pytest.raises(PrioctlError, match="FIFO"):
            read_law_bytes(fifo.path)  # what eval reads first
        res = CliRunner().invoke(cli, ["eval", str(fifo.path), "--episodes", "1"])
        assert res.exit_code == 1 and "FIFO" in _one_line(res.output)
        time.sleep(0.1)
        assert not fifo.opened
    finally:
        fifo.stop()


_BLOCKED_LOADER = textwrap.dedent(
    """
    import sys
    from prioctl.io import integrity, laws

    def blocked_read(open_file, data):  # the crash test's read, stuck on a test FIFO
        return lambda: open(sys.argv[2], "rb").read()

    integrity._whole_read = blocked_read
    print("loading", flush=True)
    laws.load_law(sys.argv[1])
    """
)


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            text = (task / "children").read_text().split()
        except (FileNotFoundError, ProcessLookupError):
            continue  # a thread that just ended
        out += [int(x) for x in text]
    return out


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except (FileNotFoundError, ProcessLookupError):
        return b""


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_forked_reader_dies_with_its_parent_even_on_sigkill(
    sources: dict[str, Path], tmp_path: Path
) -> None:
    fifo = tmp_path / "stuck.fifo"
    os.mkfifo(fifo)  # nobody ever writes to it: the reader blocks opening it
    proc = subprocess.Popen(
        [sys.executable, "-c", _BLOCKED_LOADER, str(sources["law"]), str(fifo)],
        stdout=subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline() == b"loading\n"
        # the forked reader: a child with the loader's own command line (an import may
        # start short-lived helpers of its own, ldconfig say: those are not it)
        me = _cmdline(proc.pid)
        reader = None
        deadline = time.monotonic() + 20
        while reader is None and time.monotonic() < deadline:
            reader = next((c for c in _children(proc.pid) if _cmdline(c) == me), None)
            time.sleep(0.05)
        assert reader is not None, "the loader forked no reader"
        time.sleep(0.3)
        assert _alive(reader), "the reader should be blocked opening the FIFO"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 2.0
        while _alive(reader) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not _alive(reader), "the forked reader outlived its parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_objects_past_the_walks_limits_are_refused_not_skipped(
    sources: dict[str, Path], tmp_path: Path
) -> None:
    """A dataset stored outside the file, 66 groups deep and reached through a soft link
    from where the law's θ was: the check cannot vouch for what is past its depth limit,
    so it refuses there, and validate reads nothing past it either."""
    path = tmp_path / "deep.h5"
    shutil.copyfile(sources["law"], path)
    fifo = _Fifo(tmp_path / "deep.outside")
    with h5py.File(path, "r+") as f:
        value = f[LAW_MEMBER][()]
        g = f.create_group("/".join(f"g{k}" for k in range(66)))
        fifo.path.write_bytes(np.ascontiguousarray(value).tobytes())
        g.create_dataset(
            "theta", shape=value.shape, dtype=value.dtype,
            external=[(str(fifo.path), 0, value.nbytes)],
        )  # fmt: skip
        del f[LAW_MEMBER]
        f[LAW_MEMBER] = h5py.SoftLink(g.name + "/theta")
        del f[integrity.GROUP]  # no manifest can list it (too deep): as a file before checksums
    fifo.make()
    try:
        t0 = time.perf_counter()
        issues = validate_file(path)
        assert time.perf_counter() - t0 < 2.0
        assert any("nested deeper than 64" in i.message for i in issues), issues
        with pytest.raises(LawFileError, match="nested deeper than 64"), warnings.catch_warnings():
            warnings.simplefilter("ignore", integrity.UnverifiedFileWarning)
            load_law(path)
        time.sleep(0.1)
        assert not fifo.opened
    finally:
        fifo.stop()


_THREADED_LOAD = textwrap.dedent(
    """
    import sys, threading
    stop = threading.Event()
    threading.Thread(target=stop.wait, daemon=True).start()  # forking is unsafe now
    from prioctl.io import isolation
    from prioctl.io.laws import load_law
    assert not isolation._can_fork()
    calls = []
    real = isolation._spawn
    isolation._spawn = lambda *a: calls.append(1) or real(*a)
    if sys.argv[2] == "no-python":
        sys.executable = "/nonexistent/python"
    data = open(sys.argv[1], "rb").read() if sys.argv[2] == "bytes" else sys.argv[1]
    law = load_law(data)
    print(len(calls), len(law.order), flush=True)
    """
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the spawned check is Linux's")
@pytest.mark.parametrize("how", ["path", "bytes", "no-python"])
def test_with_other_threads_the_check_runs_in_a_new_python_process(
    how: str, sources: dict[str, Path], tmp_path: Path
) -> None:
    """A process with threads cannot fork safely: the crash test's child is then a new
    Python process, which never imports code from the working directory (a ``numpy.py``
    beside downloaded files), gets a file given as bytes without a pipe the parent could
    block on, and when no Python can be started the file is read in this process."""
    cwd = tmp_path / "downloads"
    cwd.mkdir()
    marker = tmp_path / "imported"
    for name in ("numpy.py", "h5py.py", "json.py"):
        (cwd / name).write_text(f"open({str(marker)!r}, 'a').write('x')\nraise SystemExit(3)\n")
    script = tmp_path / "load.py"
    script.write_text(_THREADED_LOAD)
    res = subprocess.run(
        [sys.executable, str(script), str(sources["law"]), how],
        cwd=cwd, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    spawned, levels = (int(x) for x in res.stdout.split())
    assert spawned == 1 and levels >= 1
    assert not marker.exists(), "the spawned check imported code from the working directory"


def test_the_same_bytes_are_spawned_once_per_process(
    sources: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """With threads (an evaluation's worker pool), a law loaded for every block of
    episodes is read in a new Python process once, not at every load (0.3 s each)."""
    import threading

    from prioctl.io import isolation

    calls: list[int] = []
    real = isolation._run_child
    monkeypatch.setattr(isolation, "_run_child", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(integrity, "_SPAWN_CLEARED", set())
    data = sources["law"].read_bytes()
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert not isolation._can_fork()
        for _ in range(3):
            load_law(data, source="a law")
        assert len(calls) == 1
        load_law(sources["law"])  # a path is another key
        load_law(sources["law"])
        assert len(calls) == 2
    finally:
        stop.set()
        other.join()
