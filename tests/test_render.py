"""``prioctl render``: the file shows the episode (frames of more than one colour that
change), the episode is eval's, bad input is one line and writes nothing, no GL backend
and a missing library are one line each, the output is replaced only when complete.

The tests that render skip, naming the reason, only where no OpenGL backend exists."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.evaluation import evaluate
from prioctl.laws.fit import fit_law
from prioctl.recorder import record
from prioctl_cli.main import cli

SEED, EPISODE, CAP = 3, 1, 6
SIZE, FPS, SECONDS = (160, 120), 20, 1.5


@pytest.fixture(scope="module")
def law_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A law learned from 3 s of demonstrations per primitive (it keeps the ball up)."""
    folder = tmp_path_factory.mktemp("render")
    demos = record(folder / "demos.h5", seconds=3, seed=0, progress=False)
    law = fit_law(demos, "hit,move,orient")
    return Path(law.save(folder / "law.h5"))


def _no_backend(reason: str) -> None:
    """Skip: this machine has no GL backend; unless CI installed one
    (``PRIOCTL_REQUIRE_GL=1``, set by ``.ci/run``), where rendering must work."""
    if os.environ.get("PRIOCTL_REQUIRE_GL") == "1":
        pytest.fail(f"PRIOCTL_REQUIRE_GL=1 but rendering failed: {reason}")
    pytest.skip(f"no OpenGL backend for offscreen rendering here: {reason}")


def _render(**kwargs: Any) -> Any:
    """prioctl.render(...), or skip the test when this machine has no GL backend."""
    import prioctl
    from prioctl.rendering import RenderBackendError

    try:
        return prioctl.render(**kwargs)
    except RenderBackendError as exc:
        _no_backend(str(exc))


@pytest.fixture(scope="module")
def gif(law_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("gif") / "bounce.gif"
    return _render(
        law=law_file, output=out, seed=SEED, episode=EPISODE, cap=CAP, seconds=SECONDS,
        size=SIZE, fps=FPS, progress=False,
    )  # fmt: skip


def _scene(frames: np.ndarray) -> np.ndarray:
    """The frames below the text drawn on their top edge (hits, time): the scene only."""
    return frames[:, frames.shape[1] // 6 :].astype(np.int16)


def _assert_shows_motion(frames: np.ndarray, expected: int, size: tuple[int, int]) -> None:
    assert frames.shape == (expected, size[1], size[0], 3), frames.shape
    for f in frames[:: max(1, expected // 5)]:  # no frame is one colour
        assert len(np.unique(f.reshape(-1, 3), axis=0)) > 20
        assert f.reshape(-1, 3).std(axis=0).max() > 10
    scene = _scene(frames)
    changed = [np.abs(b - a).max() > 40 for a, b in itertools.pairwise(scene)]
    assert np.mean(changed) > 0.8, changed  # the ball moves between (nearly) every frame
    assert np.abs(scene[-1] - scene[0]).mean() > 0.05


def test_render_writes_a_gif_whose_frames_are_not_one_colour_and_change(gif: Any) -> None:
    import imageio.v3 as iio

    frames = iio.imread(gif.path, index=None)
    assert gif.frames == round(SECONDS * FPS)
    _assert_shows_motion(frames, gif.frames, SIZE)
    assert gif.size == SIZE and gif.fps == FPS
    assert SECONDS - 1.0 / FPS <= gif.seconds <= SECONDS
    assert not [p for p in gif.path.parent.iterdir() if p.name != "bounce.gif"]  # no leftovers


def test_the_rendered_episode_is_the_episode_eval_plays(gif: Any, law_file: Path) -> None:
    """Episode k of eval with the same law, seed and cap: the same hits at the same times,
    bit-identical task-space sums (the frame hook does not touch the simulation)."""
    ev = evaluate(law_file, episodes=EPISODE + 1, seed=SEED, cap=CAP, progress=False)
    theirs = ev.episodes[EPISODE]
    assert gif.episode.hits == ev.hits[EPISODE] and gif.episode.hits > 0
    assert gif.episode.hit_times == theirs.hit_times
    assert gif.episode.task_sq == theirs.task_sq
    assert gif.episode.end_reason == theirs.end_reason
    # the count drawn on the last frame: the hits before it (one control tick of lag)
    times = np.asarray(theirs.hit_times)
    assert np.sum(times < gif.seconds - 0.0025) <= gif.hits_shown <= np.sum(times <= gif.seconds)


def test_render_writes_an_mp4_that_reads_back_and_shows_motion(tmp_path: Path) -> None:
    import imageio.v3 as iio

    out = tmp_path / "bounce.mp4"
    res = _render(
        oracle=True, output=out, seconds=1.0, size=(128, 96), fps=FPS, cap=3, progress=False
    )
    frames = iio.imread(out, index=None, plugin="FFMPEG")
    _assert_shows_motion(frames, res.frames, (128, 96))
    assert res.episode.hits == evaluate(oracle=True, episodes=1, cap=3, progress=False).hits[0]


def test_the_cli_renders_and_reports_in_one_line(law_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "b.gif"
    r = CliRunner().invoke(
        cli,
        [
            "render", str(law_file), "--seconds", "0.5", "--size", "96x64", "--fps", "10",
            "--cap", "2", "--quiet", "-o", str(out),
        ],
    )  # fmt: skip
    if r.exit_code == 1 and "No OpenGL backend" in r.output:
        _no_backend(r.output.strip())
    assert r.exit_code == 0, r.output
    assert len(r.output.strip().splitlines()) == 1 and "5 frames 96x64" in r.output
    assert out.stat().st_size > 0


BAD = {
    "size zero": (["--size", "0x10"], "size"),
    "size not WxH": (["--size", "large"], "size"),
    "size one number": (["--size", "640"], "size"),
    "size over the limit": (["--size", "100000x100"], "size"),
    "odd size for mp4": (["--size", "161x120", "-o", "OUT.mp4"], "even"),
    "zero seconds": (["--seconds", "0"], "seconds"),
    "negative seconds": (["--seconds", "-1"], "seconds"),
    "nan seconds": (["--seconds", "nan"], "seconds"),
    "huge seconds (gif)": (["--seconds", "1e308"], "at most 3600"),
    "huge seconds (mp4)": (["--seconds", "1e308", "-o", "OUT.mp4"], "at most 3600"),
    "zero fps": (["--fps", "0"], "fps"),
    "a GIF too long to hold": (["--seconds", "3000"], ".mp4 streams"),
    "png suffix": (["-o", "OUT.png"], ".gif or .mp4"),
    "no suffix": (["-o", "OUT"], ".gif or .mp4"),
    "unknown level": (["--level", "stormy"], "stormy"),
    "negative episode": (["--episode", "-1"], "episode"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_input_is_one_line_and_writes_nothing(case: str, tmp_path: Path) -> None:
    args, needle = BAD[case]
    args = [a.replace("OUT", str(tmp_path / "out")) for a in args]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "out.gif")]
    r = CliRunner().invoke(cli, ["render", "--oracle", "--seconds", "0.2", *args])
    assert r.exit_code != 0
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.output
    assert "Traceback" not in r.output
    assert list(tmp_path.iterdir()) == []


def test_law_and_oracle_together_or_neither_is_refused(law_file: Path, tmp_path: Path) -> None:
    for args in (["--oracle", str(law_file)], []):
        r = CliRunner().invoke(cli, ["render", *args, "-o", str(tmp_path / "o.gif")])
        assert r.exit_code != 0 and len(r.output.strip().splitlines()) == 1, r.output
    assert list(tmp_path.iterdir()) == []


def test_a_failed_render_leaves_the_existing_file_as_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Refused input, and a failure after frames were written: the old file stays, whole,
    and no temporary file is left beside it."""
    import prioctl.rendering as render_mod

    out = tmp_path / "bounce.gif"
    out.write_bytes(b"the previous picture")
    r = CliRunner().invoke(cli, ["render", "--oracle", "--level", "stormy", "-o", str(out)])
    assert r.exit_code == 1

    calls = {"n": 0}
    draw = render_mod._Overlay.__call__

    def failing(self: Any, frame: np.ndarray, t: float, hits: int) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] > 3:
            raise RuntimeError("disk full, say")
        return draw(self, frame, t, hits)

    monkeypatch.setattr(render_mod._Overlay, "__call__", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        _render(oracle=True, output=out, seconds=0.5, size=(64, 48), cap=2, progress=False)
    assert calls["n"] == 4
    assert out.read_bytes() == b"the previous picture"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bounce.gif"]


@pytest.mark.parametrize(
    ("module", "suffix"), [("imageio", ".gif"), ("PIL", ".gif"), ("imageio_ffmpeg", ".mp4")]
)
def test_a_missing_library_is_one_line_naming_the_render_extra(
    module: str, suffix: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # import raises ImportError
    out = tmp_path / f"b{suffix}"
    r = CliRunner().invoke(cli, ["render", "--oracle", "-o", str(out)])
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and 'pip install -e ".[render]"' in lines[0], r.output
    assert list(tmp_path.iterdir()) == []


def _headless_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("MUJOCO_GL", None)
    env.update(extra)
    return env


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="GLFW fails so on Linux")
def test_no_gl_backend_is_one_line_naming_the_variable_and_the_package(tmp_path: Path) -> None:
    """GLFW without a display has no context: the message says what to set and install."""
    out = tmp_path / "b.gif"
    prioctl = Path(sys.executable).parent / "prioctl"
    cmd = [str(prioctl), "render", "--oracle", "--seconds", "0.1", "-o", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=_headless_env(MUJOCO_GL="glfw"))
    assert p.returncode == 1, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "MUJOCO_GL=osmesa" in lines[0] and "libosmesa6" in lines[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the default is for Linux")
def test_osmesa_is_the_default_without_a_display_and_a_choice_is_kept() -> None:
    code = "import os, prioctl.rendering; print(os.environ.get('MUJOCO_GL', 'unset'))"
    run = [sys.executable, "-c", code]

    def gl(env: dict[str, str]) -> str:
        return subprocess.run(run, capture_output=True, text=True, env=env, check=True).stdout

    assert gl(_headless_env()).strip() == "osmesa"
    assert gl(_headless_env(MUJOCO_GL="egl")).strip() == "egl"
    assert gl(_headless_env(DISPLAY=":0")).strip() == "unset"


@pytest.mark.parametrize(
    "first", ["import prioctl", "import prioctl.rendering, prioctl.evaluation"]
)
def test_prioctl_render_and_evaluate_are_the_functions_whatever_was_imported(first: str) -> None:
    """Importing a submodule binds it on the package; the functions' modules are named
    apart (rendering, evaluation) so that prioctl.render and prioctl.evaluate stay functions."""
    code = (
        f"{first}; import prioctl, inspect; "
        "from prioctl.rendering import render; from prioctl.evaluation import evaluate; "
        "print(prioctl.render is render, prioctl.evaluate is evaluate, "
        "inspect.isfunction(prioctl.render), inspect.isfunction(prioctl.evaluate))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "True", "True", "True"]
