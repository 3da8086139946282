"""Worked example 6: a real robot's logs → demonstrations → a law.

A robot's joint log has positions, velocities and torques, and nothing a simulated
teacher knows: no commanded accelerations, no DMP, no desired task accelerations, no
variant boundaries.  This script makes such logs from a simulated recording and imports
them, so that what the import derives can be checked against the recording's truth:

1. record teacher demonstrations of the three primitives of the default preset (the
   stand-in for the robot);
2. export each primitive as a CSV log with t, q, q̇ and τ only (``fields=("qd", "tau")``,
   what ``prioctl export --columns qd,tau`` writes), and once with t and q only;
3. import each log (``import_log``): first by the pause rule, to count what it finds;
   then with the exported segments files, since the pause rule finds far fewer variants
   than were recorded for ``hit`` and ``move`` (their variants end moving), fewer than
   a fit's 5 folds in the ``--quick`` logs;
4. fit hit ⪰ move ⪰ orient from the recording, from the imported q, q̇, τ logs and from
   the imported position-only logs; compare the laws' commands on the recording's states;
5. evaluate the three laws on the same seeded episodes.

    python docs/examples/import_log.py [--quick] [--seed 0] [--level calm] [--out DIR]

What the page claims, asserted at the end (held at seeds 0-5 --quick and 0-2 full):

- torques → accelerations through the robot's dynamics give back the recorded commands
  u to 1e-6 rad/s² on every unclipped sample (measured ≤ 4e-13);
- a real log has no DMP, so the import takes every primitive's desired ẍ to be its
  measured J q̈ + J̇q̇; the teacher meets all three tasks exactly, so that equals the
  recording's desired ẍ to 1e-9 relative (measured ≤ 2e-12);
- hence the law from the imported q, q̇, τ logs is the recording's law: their commands on
  the recording's states agree to 1e-9 relative (measured ≤ 5e-15), and its mean hits
  lie in the 95 % interval of the recording's law's (at calm all three laws hit the cap
  in every episode);
- from positions alone (Savitzky–Golay q̇ and q̈) the accelerations u are off by
  2-6 % relative (asserted: below 10 %), yet the fitted law's commands agree with the
  recording's law's to within 5 % relative (measured 0.96-1.21 %); its hits are
  printed, not asserted.
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

import numpy as np

import prioctl
from prioctl.evaluation import ProcessExecutor
from prioctl.importing import export_demos, import_log
from prioctl.io.summary import summarize

ORDER = "hit,move,orient"
PRIMITIVES = ("hit", "move", "orient")


def import_all(logs: list[Path], output: Path, segments: bool) -> list[str]:
    """Import every primitive's log into one file; return the warnings it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k, log in enumerate(logs):
            import_log(
                log,
                output,
                primitive=log.stem,
                segments=log.with_suffix(".segments.csv") if segments else None,
                append=k > 0,
                force=k == 0,
            )
    return [str(w.message) for w in caught]


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """|a - b| / |b| (Frobenius norms)."""
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a shorter recording, fewer episodes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the recording and the fits")
    ap.add_argument("--level", default=None, help="level of difficulty (default: calm)")
    ap.add_argument("--out", type=Path, default=None, help="keep the files here")
    a = ap.parse_args(argv)
    seconds, episodes, cap = (6.0, 4, 20) if a.quick else (30.0, 20, 100)

    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)

        # 1. the stand-in robot: teacher demonstrations in MuJoCo
        demos = prioctl.record(out / "demos.h5", seconds=seconds, seed=a.seed, force=True)
        print(f"recorded {demos.name}: {seconds:g} s per primitive, seed {a.seed}")

        # 2. its logs as a robot would write them: t, q, qd, tau (and t, q alone)
        logs = export_demos(demos, out / "logs", fields=("qd", "tau"), force=True)
        logs_q = export_demos(demos, out / "logs_q", fields=(), force=True)
        names = ",".join(p.stem for p in logs)
        print(f"exported logs/{{{names}}}.csv (t, q_, qd_, tau_), with their .segments.csv")

        # 3. import: by the pause rule first, to see what it finds ...
        paused = out / "imported_pauses.h5"
        said = import_all(logs, paused, segments=False)
        with prioctl.load_demos(demos) as d, prioctl.load_demos(paused) as p:
            found = {
                n: (len(d[n].variants["start"]), len(p[n].variants["start"])) for n in PRIMITIVES
            }
        print("\nvariants   recorded  by the pause rule")
        for n, (v_rec, v_pause) in found.items():
            print(f"{n:<10} {v_rec:>8}  {v_pause:>17}")
        for msg in said:
            print("  warning: " + msg.split(": ", 1)[-1])
        # ... then with the segments files (a real robot's: when each demonstration began
        # and ended, from the operator's notes or the controller's own log)
        imported = out / "imported.h5"
        import_all(logs, imported, segments=True)
        imported_q = out / "imported_q.h5"
        import_all(logs_q, imported_q, segments=True)
        print("\nprioctl inspect imported.h5:")
        for line in summarize(imported):
            print("  " + line.replace(f"{out}/", ""))

        # what the import derived, against the recording's truth
        du, dx, du_q = {}, {}, {}
        with (
            prioctl.load_demos(demos) as d,
            prioctl.load_demos(imported) as e,
            prioctl.load_demos(imported_q) as g,
        ):
            for n in d.primitives:
                r, i = d[n], e[n]
                ok = ~np.asarray(r.clipped)
                du[n] = float(np.max(np.abs(i.u[ok] - r.u[ok]))) if ok.any() else 0.0
                dx[n] = max(rel(i.xdd[j], r.xdd[j]) for j in r.traced)
                du_q[n] = rel(g[n].u, r.u)
                clipped = int(np.count_nonzero(~ok))
                print(
                    f"{n:<7} {clipped} clipped; tau -> u: max |du| {du[n]:.1e} rad/s^2 "
                    f"(unclipped); measured vs desired xdd: {dx[n]:.1e} relative; "
                    f"u from positions alone: {du_q[n]:.3f} relative"
                )
            Q = np.concatenate([d[n].q for n in d.primitives])
            QD = np.concatenate([d[n].qd for n in d.primitives])
            XDD = {j: np.concatenate([d[n].xdd[j] for n in d.primitives]) for j in PRIMITIVES}

        # 4. fit the same order from the recording and from each import
        laws, paths = {}, {}
        for name, src in (("recording", demos), ("imported", imported), ("positions", imported_q)):
            laws[name] = prioctl.fit_law(src, ORDER, seed=a.seed)
            paths[name] = laws[name].save(out / f"law_{name}.h5")
        U = {k: law.control_batch(Q, QD, XDD) for k, law in laws.items()}
        agree = {k: rel(U[k], U["recording"]) for k in ("imported", "positions")}
        print("\nlaw hit⪰move⪰orient from   lam    |u - u_recording| / |u_recording|")
        for k, law in laws.items():
            print(f"{k:<26} {law.meta['lam']:<6g} {agree.get(k, 0.0):.2e}")

        # 5. the same episodes for the three laws (one pool of 2 workers for all three)
        with ProcessExecutor(2) as pool:
            res = {
                k: prioctl.evaluate(
                    p, episodes=episodes, cap=cap, seed=1000, executor=pool, level=a.level
                )
                for k, p in paths.items()
            }

    print(f"\n{episodes} episodes at level {res['recording'].level} (seed 1000)")
    print(f"{'law from':<12} {'hits (of ' + str(cap) + ')':>12} {'95 % interval':>16}")
    for k, r in res.items():
        lo, hi = r.interval()
        print(f"{k:<12} {r.mean:>12.1f} {f'[{lo:.1f}, {hi:.1f}]':>16}")

    lo, hi = res["recording"].interval()
    for n in PRIMITIVES:
        assert du[n] < 1e-6, (n, du[n])
        assert dx[n] < 1e-9, (n, dx[n])
        assert du_q[n] < 0.1, (n, du_q[n])
    assert agree["imported"] < 1e-9, agree
    assert lo <= res["imported"].mean <= hi, (res["imported"].mean, lo, hi)
    assert agree["positions"] < 0.05, agree
    return (
        {f"hits_{k}": r.mean for k, r in res.items()}
        | {f"agreement_{k}": v for k, v in agree.items()}
        | {f"du_{n}": v for n, v in du.items()}
        | {f"dxdd_{n}": v for n, v in dx.items()}
        | {f"du_positions_{n}": v for n, v in du_q.items()}
    )


if __name__ == "__main__":
    main()
