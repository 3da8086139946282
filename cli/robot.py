"""``prioctl robot ...``: inspect and check a preset's robot model."""

from __future__ import annotations

import click
import numpy as np

from prioctl.preset import load_preset

from . import options

AGREEMENT_TOL = 1e-8


@click.group()
def robot() -> None:
    """Inspect a preset's robot model."""


@robot.command("check")
@options.preset()
@click.option(
    "--samples",
    default=100,
    show_default=True,
    type=click.IntRange(min=1),
    help="Random configurations for the MuJoCo/Pinocchio comparison.",
)
@options.seed("the random configurations", range_checked=False)
def check(preset_name: str, samples: int, seed: int) -> None:
    """Print the robot model summary and check MuJoCo against Pinocchio.

    Loads the preset's MJCF in both, compares the task site's position, orientation and
    Jacobian and the joint-space mass matrix on random configurations within the joint
    limits, and reports the default posture q0 (racket tilt, conditioning of the stacked
    task Jacobian, joint-limit margin).  Exits 1 when any disagreement exceeds 1e-8.
    """
    from prioctl.posture import posture_report
    from prioctl.sim import Simulation
    from prioctl.sim.agreement import compare_models

    preset = load_preset(preset_name)
    rob = preset.robot()
    sim = Simulation(preset, rob)
    echo = click.echo
    echo(f"preset      {preset.name}  ({preset.path})")
    echo(f"robot       {preset.mjcf_path.name}  sha256 {rob.sha256[:16]}…  site {rob.site!r}")
    echo(
        f"scene       {preset.scene_path.name}  physics dt {preset.physics_timestep * 1e3:g} ms,"
        f" control {preset.control_rate:g} Hz ({sim.substeps} substeps)"
    )
    echo("joints      name    lower [rad]  upper [rad]  torque limit [N m]")
    for name, lo, hi, tl in zip(
        rob.joint_names, rob.lower, rob.upper, sim.torque_limit, strict=True
    ):
        echo(f"            {name:<6} {lo:>11.3f}  {hi:>11.3f}  {tl:>18.1f}")
    tasks = [p.task for p in preset.primitives.values()]
    for spec in preset.primitives.values():
        echo(
            f"primitive   {spec.name:<7} {', '.join(spec.task.components)}"
            f"  (kp {spec.kp:g}, kd {spec.kd:g})"
        )
    rep = posture_report(rob, preset.q0, tasks)
    echo(f"q0          {np.array2string(preset.q0, precision=3, separator=', ')} rad")
    echo(
        f"            site {np.array2string(rep.position, precision=3, separator=', ')} m,"
        f" tilt {np.degrees(rep.tilt):.2f} deg, sigma_min(J) {rep.sigma_min:.3f},"
        f" joint-limit margin {rep.limit_margin:.2f} rad"
    )
    agr = compare_models(rob, n=samples, seed=seed)
    echo(f"agreement   MuJoCo vs Pinocchio, {agr.n} random configurations (seed {seed}):")
    echo(f"            site position  max |d| {agr.position:.1e} m")
    echo(f"            site rotation  max |d| {agr.rotation:.1e}")
    echo(f"            site Jacobian  max |d| {agr.jacobian:.1e}")
    echo(f"            mass matrix    max |d|/max|M| {agr.mass_matrix:.1e}")
    if agr.worst() > AGREEMENT_TOL:
        raise click.ClickException(
            f"MuJoCo and Pinocchio disagree by {agr.worst():.1e} > {AGREEMENT_TOL:g} on "
            f"{preset.mjcf_path}; check for joint-less bodies (DESIGN.md §3)"
        )
    echo(f"status      OK (all below {AGREEMENT_TOL:g})")
