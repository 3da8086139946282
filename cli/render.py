"""``prioctl render``: film one evaluation episode (GIF or mp4)."""

from __future__ import annotations

from pathlib import Path

import click

from . import options


@click.command("render")
@options.law_or_oracle("Film")
@options.preset(from_law=True)
@options.level()
@options.seed(options.EPISODE_SEED, range_checked=False)
@click.option(
    "--episode",
    type=int,
    default=0,
    show_default=True,
    help="Episode index k: the k-th episode of prioctl eval with the same seed.",
)
@options.cap(range_checked=False)
@click.option(
    "--seconds",
    type=float,
    default=5.0,
    show_default=True,
    help="Simulated seconds to film (the episode itself runs to its end, as in eval).",
)
@click.option("--size", default="480x360", show_default=True, help="Frame size WIDTHxHEIGHT.")
@click.option("--fps", type=int, default=25, show_default=True, help="Frames per second.")
@options.output("File to write: .gif or .mp4 (replaced only once the new one is complete).")
@options.allow_robot_mismatch
@options.quiet()
def render_cmd(
    law: Path | None,
    oracle: bool,
    preset_name: str | None,
    level: str | None,
    seed: int,
    episode: int,
    cap: int | None,
    seconds: float,
    size: str,
    fps: int,
    output: Path,
    allow_robot_mismatch: bool,
    quiet: bool,
) -> None:
    """Film a law (or the oracle) bouncing the ball: one episode of `prioctl eval`.

    The episode is the one eval plays for the same law, preset, level, seed and cap
    (episode k of --episodes); it runs to its end and its first --seconds are filmed by
    MuJoCo's offscreen renderer, the hits so far drawn on each frame.  Without a display
    MUJOCO_GL=osmesa is used (Debian: apt-get install libosmesa6).  Needs the render
    extra: pip install -e ".[render]".
    """
    import prioctl.rendering as r

    options.one_controller(law, oracle)
    res = r.render(
        law,
        output,
        oracle=oracle,
        preset=preset_name,
        level=level,
        seed=seed,
        episode=episode,
        cap=cap,
        seconds=seconds,
        size=size,
        fps=fps,
        allow_robot_mismatch=allow_robot_mismatch,
        progress=False if quiet else None,
    )
    click.echo(res.line())
