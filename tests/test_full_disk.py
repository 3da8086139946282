"""A full disk is one line, and read-only inputs too.

Every writer on a small tmpfs (mounted here; root only): exit 1 with one line naming "no
space left", no ``*.partial`` and no hidden folder left, nothing at the final path, and a
previous file there bit-identical.  The commands run as processes: h5py's finalizers and
the HDF5 library's exit handlers (which printed tracebacks and crashed) run there too.
SIGTERM or SIGINT while ``add_checksums`` writes, from Python: no temporary left.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MOUNT_KB = 400


@pytest.fixture
def full(tmp_path: Path):
    """A 400 kB tmpfs, unmounted afterwards."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "full"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={MOUNT_KB}k", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def _fill(mnt: Path, leave: int = 16_384) -> None:
    """Fill ``mnt`` with a ballast file until ``leave`` bytes are free."""
    free = shutil.disk_usage(mnt).free
    with open(mnt / "ballast", "wb") as fh:
        fh.write(b"\0" * max(free - leave, 0))
    assert shutil.disk_usage(mnt).free <= leave


def _previous(src: Path, dest: Path) -> bytes:
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dest)
    return dest.read_bytes()


_RUN = """
import sys
if sys.argv[1] == "no-precheck":  # meet the full disk while writing, not before
    import prioctl.io.atomic as atomic
    atomic.check_free_space = lambda *args: None
from cli.main import main
sys.argv = ["prioctl", *sys.argv[2:]]
main()
"""


def _prioctl(args: list[str], cwd: Path, *, precheck: bool = True) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    flag = "precheck" if precheck else "no-precheck"
    return subprocess.run(
        [sys.executable, "-c", _RUN, flag, *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _one_line_full(r: subprocess.CompletedProcess, path: Path) -> None:
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr[-2000:]
    assert f"{path}: no space left on device (needed about " in lines[0], lines[0]


def _no_leftovers(mnt: Path, keep: set[str]) -> None:
    names = {p.name for p in mnt.iterdir()} - {"ballast"}
    assert names == keep, names
    assert not list(mnt.rglob("*.partial")) and not list(mnt.rglob(".*"))


def test_record_refused_before_it_starts(full: Path, default_single: Path) -> None:
    out = full / "d.h5"
    before = _previous(default_single, out)
    r = _prioctl(["record", "-o", out, "--force"], full)
    _one_line_full(r, out)
    assert "MB free; nothing was done" in r.stderr and "(needed about 20 MB," in r.stderr
    assert out.read_bytes() == before
    _no_leftovers(full, {"d.h5"})


def test_record_meets_the_full_disk_while_writing(full: Path, default_single: Path) -> None:
    out = full / "d.h5"
    before = _previous(default_single, out)
    _fill(full)
    args = ["record", "-o", out, "--force", "--seconds", "0.2", "--primitive", "hit"]
    r = _prioctl(args, full, precheck=False)
    _one_line_full(r, out)
    assert out.read_bytes() == before
    _no_leftovers(full, {"d.h5"})


def test_record_new_file_on_a_full_disk(full: Path) -> None:
    out = full / "d.h5"
    _fill(full)
    args = ["record", "-o", out, "--seconds", "0.2", "--primitive", "hit"]
    r = _prioctl(args, full, precheck=False)
    _one_line_full(r, out)
    _no_leftovers(full, set())


def test_fit(full: Path, default_demos: Path, default_single: Path) -> None:
    out = full / "l.h5"
    before = _previous(default_single, out)
    _fill(full)
    r = _prioctl(["fit", default_demos, "--single", "-o", out, "--force"], full)
    _one_line_full(r, out)
    assert out.read_bytes() == before
    _no_leftovers(full, {"l.h5"})


@pytest.fixture(scope="module")
def hit_log(default_demos: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from prioctl.importing import export_demos

    out = tmp_path_factory.mktemp("log")
    export_demos(default_demos, out, primitives=["hit"], fields=("qd",))
    return out


def test_import(full: Path, hit_log: Path, default_single: Path) -> None:
    out = full / "d.h5"
    before = _previous(default_single, out)
    _fill(full)
    log, seg = hit_log / "hit.csv", hit_log / "hit.segments.csv"
    args = ["import", log, "--primitive", "hit", "--segments", seg, "-o", out, "--force"]
    r = _prioctl(args, full)
    _one_line_full(r, out)
    assert out.read_bytes() == before
    _no_leftovers(full, {"d.h5"})


def test_export(full: Path, default_demos: Path) -> None:
    out = full / "logs"
    out.mkdir()
    (out / "hit.csv").write_text("t,q_j1\n0,0\n")
    before = (out / "hit.csv").read_bytes()
    _fill(full)
    r = _prioctl(["export", default_demos, "--primitive", "hit", "-o", out, "--force"], full)
    _one_line_full(r, out)
    assert (out / "hit.csv").read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == ["hit.csv"]
    _no_leftovers(full, {"logs"})


def test_reproduce_refused_before_it_starts(full: Path) -> None:
    out = full / "results"
    out.mkdir()
    (out / "table.md").write_text("a previous study\n")
    r = _prioctl(["reproduce", "--quick", "--quiet", "-o", out, "--force"], full)
    _one_line_full(r, out)
    assert "(needed about 5.2 MB," in r.stderr and "nothing was done" in r.stderr
    assert (out / "table.md").read_text() == "a previous study\n"
    assert [p.name for p in out.iterdir()] == ["table.md"]
    _no_leftovers(full, {"results"})


def test_staged_folder_full_while_writing(full: Path, default_single: Path) -> None:
    """What reproduce, search and export write through: the folder named, its outputs
    kept, the hidden folder removed."""
    from prioctl.io.atomic import DiskFullError, staged_folder
    from prioctl.io.laws import load_law

    out = full / "results"
    before = _previous(default_single, out / "law.h5")
    law = load_law(default_single)
    _fill(full, leave=len(before) // 2)
    with pytest.raises(DiskFullError) as info, staged_folder(out) as work:
        (work / "table.md").write_text("small\n")
        law.save(work / "law.h5")  # does not fit
    assert str(info.value).startswith(f"{out}: no space left on device (needed about 0.")
    assert "\n" not in str(info.value) and info.value.needed >= len(before)
    assert (out / "law.h5").read_bytes() == before
    assert [p.name for p in out.iterdir()] == ["law.h5"]
    _no_leftovers(full, {"results"})


def test_add_checksums(full: Path, default_single: Path, capfd: pytest.CaptureFixture) -> None:
    import gc

    from prioctl.io.atomic import DiskFullError
    from prioctl.io.integrity import add_checksums

    path = full / "X.h5"
    before = _previous(default_single, path)
    _fill(full)
    capfd.readouterr()
    with pytest.raises(DiskFullError, match=r"X\.h5: no space left on device \(needed about"):
        add_checksums(path)
    gc.collect()  # h5py's finalizers of anything left open would print now
    assert capfd.readouterr().err == ""
    assert path.read_bytes() == before
    _no_leftovers(full, {"X.h5"})


# -- signals during add_checksums, from Python -------------------------------------------------

_SLOW_WRITE = """
import sys, time
import prioctl.io.atomic as atomic
real = atomic._write_all
def slow(tmp, data):
    real(tmp, data[: len(data) // 2])  # the temporary holds half the file
    print("writing", flush=True)
    time.sleep(60)
atomic._write_all = slow
from prioctl.io.integrity import add_checksums
add_checksums(sys.argv[1])
"""


def _default_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # even under a job without job control
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_during_add_checksums_leaves_no_temporary(
    tmp_path: Path, default_single: Path, signum: int
) -> None:
    path = tmp_path / "X.h5"
    before = _previous(default_single, path)
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.Popen(
        [sys.executable, "-c", _SLOW_WRITE, str(path)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_signals,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline() == "writing\n", proc.communicate()
        assert len(list(tmp_path.glob(".X.h5.*.partial"))) == 1  # there, before the signal
        if signum == signal.SIGINT:
            signal.signal(signal.SIGINT, signal.SIG_DFL)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    # the process still ends by the signal (SIGINT: Python's KeyboardInterrupt, re-raised)
    assert proc.returncode == -signum, (proc.returncode, err[-2000:])
    assert list(tmp_path.glob(".X.h5.*")) == []
    assert path.read_bytes() == before


def test_add_checksums_restores_the_sigterm_handler(tmp_path: Path, default_single: Path) -> None:
    from prioctl.io.integrity import add_checksums

    path = tmp_path / "X.h5"
    shutil.copyfile(default_single, path)
    old = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        assert add_checksums(path) > 0
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL

        def mine(signum: int, frame: object) -> None:
            raise AssertionError("not delivered")

        signal.signal(signal.SIGTERM, mine)
        add_checksums(path)
        assert signal.getsignal(signal.SIGTERM) is mine  # someone else's: left alone
    finally:
        signal.signal(signal.SIGTERM, old)


# -- read-only inputs ----------------------------------------------------------------------------


@pytest.fixture
def read_only(tmp_path: Path, default_single: Path, default_demos: Path):
    """A read-only bind mount of a folder holding a law and a demos file."""
    if os.geteuid() != 0:
        pytest.skip("a read-only bind mount needs root")
    src, ro = tmp_path / "src", tmp_path / "ro"
    src.mkdir()
    ro.mkdir()
    shutil.copyfile(default_single, src / "law.h5")
    shutil.copyfile(default_demos, src / "demos.h5")
    r = subprocess.run(["mount", "--bind", str(src), str(ro)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot bind-mount here: {r.stderr.strip()}")
    try:
        r = subprocess.run(["mount", "-o", "remount,bind,ro", str(ro)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot remount read-only: {r.stderr!r}")
        yield ro
    finally:
        subprocess.run(["umount", str(ro)], check=True)


def test_read_only_inputs(read_only: Path, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from cli.main import cli
    from prioctl.errors import PrioctlError
    from prioctl.io.demos import load_demos
    from prioctl.io.integrity import add_checksums
    from prioctl.io.laws import load_law

    law, demos = read_only / "law.h5", read_only / "demos.h5"
    with pytest.raises(OSError):
        (read_only / "probe").write_text("x")  # the mount is read-only indeed
    assert load_law(law).order  # reading needs no writing
    with load_demos(demos) as d:
        assert d.primitives
    for f in (law, demos):
        r = CliRunner().invoke(cli, ["validate", str(f)])
        assert r.exit_code == 0, r.output
    # writing beside them: one line
    r = CliRunner().invoke(cli, ["record", "-o", str(demos), "--append", "--seconds", "0.1"])
    assert r.exit_code == 1 and len(r.output.strip().splitlines()) == 1, r.output
    assert "Traceback" not in r.output and str(demos) in r.output
    with pytest.raises(PrioctlError) as info:
        add_checksums(law)
    assert "\n" not in str(info.value) and str(law) in str(info.value)


def test_unreadable_inputs(tmp_path: Path, default_single: Path) -> None:
    """No read permission (as root permissions do not stop reads: in a forked child that
    has given up root)."""
    if os.geteuid() != 0:
        pytest.skip("giving up root needs root")
    import difflib  # noqa: F401  (imported before giving up root: the child cannot)
    import resource  # noqa: F401

    from click.testing import CliRunner

    from cli.main import cli
    from prioctl.errors import PrioctlError
    from prioctl.io.demos import load_demos
    from prioctl.io.laws import load_law

    folder = Path(os.environ.get("TMPDIR", "/tmp")) / f"prioctl-unreadable-{os.getpid()}"
    folder.mkdir(mode=0o755)
    try:
        law = folder / "law.h5"
        shutil.copyfile(default_single, law)
        load_law(law)  # every import of the reads, before giving up root
        law.chmod(0)
        calls = {
            "load_law": lambda: load_law(law),
            "load_demos": lambda: load_demos(law),
            "validate": lambda: CliRunner().invoke(cli, ["validate", str(law)]),
            "fit": lambda: CliRunner().invoke(cli, ["fit", str(law), "-o", str(folder / "l.h5")]),
        }
        for name, call in calls.items():
            read_fd, write_fd = os.pipe()
            pid = os.fork()
            if pid == 0:  # the child: report one line, never return
                code = 3
                try:
                    os.close(read_fd)
                    os.setgid(65534)
                    os.setuid(65534)
                    try:
                        r = call()
                        text = f"exit {r.exit_code}: {r.output}"  # type: ignore[union-attr]
                    except PrioctlError as exc:
                        text = f"error: {exc}"
                    os.write(write_fd, text.encode())
                    code = 0
                finally:
                    os._exit(code)
            os.close(write_fd)
            with os.fdopen(read_fd, "rb") as fh:
                text = fh.read().decode()
            _, status = os.waitpid(pid, 0)
            assert os.waitstatus_to_exitcode(status) == 0, (name, text)
            assert text.strip() and len(text.strip().splitlines()) == 1, (name, text)
            assert "Traceback" not in text and "law.h5" in text, (name, text)
            assert "ermission denied" in text or "not readable" in text, (name, text)
            if text.startswith("exit"):
                assert text.startswith("exit 2:"), (name, text)  # click's usage error
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def test_an_mp4_without_its_index_is_not_complete(tmp_path: Path) -> None:
    """ffmpeg exits 0 on a full disk with the ``moov`` box unwritten: render checks."""
    from prioctl.rendering import _mp4_complete

    def box(kind: bytes, body: bytes) -> bytes:
        return (8 + len(body)).to_bytes(4, "big") + kind + body

    whole = box(b"ftyp", b"isom" * 3) + box(b"mdat", b"\1" * 500) + box(b"moov", b"\2" * 40)
    f = tmp_path / "a.mp4"
    for data, complete in [
        (whole, True),
        (whole[:-10], False),  # the index cut short
        (whole[: -(8 + 40)], False),  # no index
        (box(b"ftyp", b"isom") + b"\0\0\0\0mdat" + b"\1" * 30, False),  # no index
    ]:
        f.write_bytes(data)
        assert _mp4_complete(f) is complete
