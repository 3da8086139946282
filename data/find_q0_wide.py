"""Find the default posture q0 of the bouncing_wide preset (prints a TOML line to paste).

Unlike ``find_q0.py`` (which leaves the site's distance from the base free), the site is held
at a given point, so that a disc of throws around it stays reachable face-up:

    minimize 1000 |p - (x, 0, z)|^2 + 1000 |n - e_z|^2 - sigma_min(J) - min(margin, 0.6)

by L-BFGS-B within the joint limits from ``--restarts`` uniform random starts, then checks
the disc: for 12 directions at each radius, a face-up posture with the site that far from
q0's, found from q0 (its position error, sigma_min and joint-limit margin are printed).

python data/find_q0_wide.py [--seed 0] [--x 0.52] [--z 0.25] [--restarts 48]
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.optimize

from prioctl.posture import posture_report
from prioctl.preset import load_preset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--x", type=float, default=0.52)
    ap.add_argument("--z", type=float, default=0.25)
    ap.add_argument("--restarts", type=int, default=48)
    a = ap.parse_args()
    robot = load_preset("bouncing").robot()
    tasks = [p.task for p in load_preset("bouncing").primitives.values()]
    bounds = list(zip(robot.lower, robot.upper, strict=True))
    up = np.array([0.0, 0.0, 1.0])

    def home_cost(q: np.ndarray) -> float:
        p, r = robot.site_pose(q)
        rep = posture_report(robot, q, tasks)
        return float(
            1000 * np.sum((p - [a.x, 0.0, a.z]) ** 2)
            + 1000 * np.sum((r[:, 2] - up) ** 2)
            - rep.sigma_min
            - min(rep.limit_margin, 0.6)
        )

    rng = np.random.default_rng(a.seed)
    best = None
    for _ in range(a.restarts):
        res = scipy.optimize.minimize(
            home_cost, rng.uniform(robot.lower, robot.upper), method="L-BFGS-B", bounds=bounds
        )
        if best is None or res.fun < best.fun:
            best = res
    assert best is not None
    q0 = np.round(best.x, 3)
    rep = posture_report(robot, q0, tasks)
    print(f"q0 = [{', '.join(f'{v:.3f}' for v in q0)}]")
    print(
        f"# site {np.round(rep.position, 3).tolist()} m, tilt {np.degrees(rep.tilt):.2f} deg, "
        f"sigma_min {rep.sigma_min:.3f}, joint-limit margin {rep.limit_margin:.2f} rad"
    )
    p0 = rep.position
    for radius in (0.20, 0.25):
        worst = [np.inf, np.inf, 0.0, 0.0]  # sigma_min, margin, position error, |q - q0|
        for angle in np.linspace(0.0, 2 * np.pi, 12, endpoint=False):
            goal = p0 + radius * np.array([np.cos(angle), np.sin(angle), 0.0])

            def reach_cost(q: np.ndarray, goal: np.ndarray = goal) -> float:
                p, r = robot.site_pose(q)
                n = r[:, 2]
                margin = min(float(np.min(robot.limit_margin(q))), 0.5)
                return float(
                    1000 * np.sum((p - goal) ** 2)
                    + 1000 * np.sum((n - up) ** 2)
                    + 1e-3 * np.sum((q - q0) ** 2)
                    - 0.1 * margin
                )

            q = scipy.optimize.minimize(reach_cost, q0, method="L-BFGS-B", bounds=bounds).x
            r = posture_report(robot, q, tasks)
            worst = [
                min(worst[0], r.sigma_min),
                min(worst[1], r.limit_margin),
                max(worst[2], float(np.linalg.norm(r.position - goal))),
                max(worst[3], float(np.max(np.abs(q - q0)))),
            ]
        print(
            f"# throws {radius:.2f} m away: sigma_min >= {worst[0]:.3f}, joint-limit margin >= "
            f"{worst[1]:.2f} rad, position error <= {worst[2] * 1e3:.1f} mm, "
            f"joints up to {worst[3]:.2f} rad from q0"
        )


if __name__ == "__main__":
    main()
