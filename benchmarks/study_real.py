"""The ablation of the real-robot level: each robot-side effect alone, and all together.

The level ``real`` of the shipped preset (``data/bouncing.toml``) is ``harsh``'s ball and
camera plus what a real WAM adds to its model (model error, encoder quantization, a
velocity filter, actuation delay, torque noise; damping and friction declared but off).
This script plays the oracle and two priority orders (hit ⪰ move ⪰ orient, the paper's
best, and orient ⪰ move ⪰ hit, its worst) at ``harsh``, at ``real``, and at ``real`` with
one effect switched on at a time (:meth:`~prioctl.preset.DisturbanceLevel.with_effects`),
on the same seeded episodes, and compares every variant with ``harsh`` **paired**: the
mean per-episode difference, its 95 % bootstrap interval and the sign-flip test
(:func:`prioctl.stats.paired`, Holm-corrected over the variants of each controller).

The laws are fitted with the defaults on ``prioctl record``'s default recording (seed 0).

Run: ``python benchmarks/study_real.py`` (3 min 47 s on 2 cores, record and fits included,
for 40 episodes at cap 30; ``--episodes``, ``--cap``, ``--seed``, ``--jobs``; ``--out`` keeps
the demos, laws and ``ablation.json``).  ``docs/real_robot.md`` holds the last report.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

MODEL_ERROR = ("mass_error", "inertia_error")  # one effect here: the model's error
ORDERS = {"h⪰m⪰o": ("hit", "move", "orient"), "o⪰m⪰h": ("orient", "move", "hit")}
_EPISODE: Any = None


def variants(preset: Any) -> dict[str, Any]:
    """``harsh``, ``real``, and ``real`` with each of its declared effects alone."""
    levels = preset.evaluation.levels
    real = levels["real"]
    from prioctl.preset import EFFECTS

    out = {"harsh": levels["harsh"], "real (all on)": real}
    groups = [
        MODEL_ERROR,
        ("encoder",),
        ("velocity_filter",),
        ("encoder", "velocity_filter"),  # the two parts of the joint estimate
        ("delay",),
        ("torque_noise",),
        *(
            (e,)
            for e in EFFECTS
            if e not in (*MODEL_ERROR, "encoder", "velocity_filter", "delay", "torque_noise")
        ),
    ]
    for group in groups:
        if all(real.declared(e) for e in group):
            tag = "" if all(real.on(e) for e in group) else " (off in real)"
            out[f"+ {' + '.join(group)}{tag}"] = real.with_effects(set(group))
    return out


def _play(task: tuple[str, str | None, str, int, int, int]) -> list[int]:
    global _EPISODE
    from prioctl.io.laws import load_law
    from prioctl.preset import load_preset
    from prioctl.sim.bouncing import BouncingEpisode, LawController, OracleController

    _, law_path, variant, episodes, cap, seed = task
    preset = load_preset()
    if _EPISODE is None:
        _EPISODE = BouncingEpisode(preset)
    ep = _EPISODE
    level = variants(preset)[variant]
    ctrl: Any = (
        OracleController(preset, ep.stack)
        if law_path is None
        else LawController(load_law(law_path), ep.stack)
    )
    return [ep.run(ctrl, seed=seed, episode=k, cap=cap, level=level).hits for k in range(episodes)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--cap", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("study_real"))
    ap.add_argument("--report", action="store_true", help="only print --out's ablation.json")
    args = ap.parse_args()
    import mujoco

    from prioctl.laws.fit import fit_law
    from prioctl.preset import load_preset
    from prioctl.recorder import record
    from prioctl.stats import correct, paired

    args.out.mkdir(parents=True, exist_ok=True)
    demos = args.out / "demos.h5"
    if not demos.exists():
        record(demos, seed=0, progress=False)
    laws: dict[str, str | None] = {"oracle": None}
    for label, order in ORDERS.items():
        path = args.out / f"{'_'.join(order)}.h5"
        if not path.exists():
            fit_law(demos, order=order).save(path)
        laws[label] = str(path)
    names = list(variants(load_preset()))
    saved = args.out / "ablation.json"
    if args.report:
        hits = {tuple(k.split("|")): v for k, v in json.loads(saved.read_text()).items()}
        print(f"{saved}: MuJoCo {mujoco.__version__}\n")
    else:
        tasks = [
            (w, p, v, args.episodes, args.cap, args.seed) for w, p in laws.items() for v in names
        ]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(args.jobs) as ex:
            results = list(ex.map(_play, tasks))
        hits = {(t[0], t[2]): r for t, r in zip(tasks, results, strict=True)}
        saved.write_text(json.dumps({f"{w}|{v}": h for (w, v), h in hits.items()}, indent=1))
        print(
            f"{args.episodes} episodes (seed {args.seed}, cap {args.cap}), MuJoCo "
            f"{mujoco.__version__}, {time.perf_counter() - t0:.0f} s on {args.jobs} workers\n"
        )
    print("| level | " + " | ".join(f"{w}: hits · − harsh [95 %] (p)" for w in laws) + " |")
    print("| --- |" + " --- |" * len(laws))
    cells: dict[tuple[str, str], str] = {}
    for w in laws:
        base = hits[(w, "harsh")]
        cells[(w, "harsh")] = f"{np.mean(base):.2f}"
        # real − harsh is one test per controller; the ablation's variants one family
        ablation = [v for v in names if v not in ("harsh", "real (all on)") and (w, v) in hits]
        fam = correct([paired(hits[(w, v)], base, (v, "harsh")) for v in ablation])
        tests = [paired(hits[(w, "real (all on)")], base, ("real", "harsh")), *fam]
        for v, c in zip(["real (all on)", *ablation], tests, strict=True):
            lo, hi = c.ci95
            p = f"p {c.p_value:.2g}" if v == "real (all on)" else f"Holm p {c.p_holm:.2g}"
            cells[(w, v)] = f"{c.mean_a:.2f} · {c.diff:+.2f} [{lo:+.1f}, {hi:+.1f}] ({p})"
    for v in names:
        print(f"| {v} | " + " | ".join(cells.get((w, v), "–") for w in laws) + " |")


if __name__ == "__main__":
    main()
