"""Find the default posture q0 of the bouncing preset (prints a TOML line to paste).

python data/find_q0.py [--seed 0] [--height 0.45]
"""

from __future__ import annotations

import argparse

import numpy as np

from prioctl.posture import find_posture, posture_report
from prioctl.preset import load_preset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="bouncing")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--height", type=float, default=0.45)
    ap.add_argument("--restarts", type=int, default=32)
    args = ap.parse_args()
    preset = load_preset(args.preset)
    robot = preset.robot()
    tasks = [p.task for p in preset.primitives.values()]
    q = find_posture(
        robot, tasks, np.random.default_rng(args.seed), height=args.height, restarts=args.restarts
    )
    q = np.round(q, 3)
    rep = posture_report(robot, q, tasks)
    print(f"q0 = [{', '.join(f'{v:.3f}' for v in q)}]")
    print(
        f"# site {np.round(rep.position, 3).tolist()} m, tilt {np.degrees(rep.tilt):.2f} deg, "
        f"sigma_min {rep.sigma_min:.3f}, joint-limit margin {rep.limit_margin:.2f} rad"
    )


if __name__ == "__main__":
    main()
