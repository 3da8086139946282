"""Worked example 2: a fitted law in your own 500 Hz control loop, numpy + h5py only.

A robot's controller process should not need a simulator or a dynamics library to run a
learned law.  ``prioctl.load_law`` reads a ``law/2`` file with numpy and h5py alone, and
``law.control_vector(q, qd, xdd)`` is one matrix product (plus one kernel evaluation per
kernel level).  This script plays the part of that controller: it replays the joint states
and desired task accelerations stored in a demonstrations file (standing in for the
robot's sensors and the DMPs) through a loop paced at 500 Hz, and measures how long each
``control_vector`` call takes.

    python docs/examples/control_loop.py LAW DEMOS [--ticks 2500] [--no-pace]
    python docs/examples/control_loop.py --quick     # makes a small law first (needs MuJoCo)

What the page claims, asserted at the end:

- the loop ran with numpy and h5py only: neither MuJoCo, Pinocchio, SciPy nor
  scikit-learn was imported by ``prioctl.load_law`` and ``control_vector``;
- the commands equal the law's batch evaluation of the same samples (1e-12 relative);
- the median ``control_vector`` call in the paced loop takes less than 5 % of the 2 ms
  control period (the 99th percentile is printed; a shared machine's scheduler decides
  it).  Back-to-back calls, printed first, are faster: between ticks the loop sleeps, and
  the law's matrix leaves the CPU caches.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HEAVY = ("mujoco", "pinocchio", "scipy", "sklearn")
RATE = 500.0  # [Hz]


def run_loop(law_path: Path, demos_path: Path, ticks: int, pace: bool) -> dict[str, float]:
    """The controller: load the law, replay states at 500 Hz, time every command."""
    import h5py
    import numpy as np

    import prioctl

    law = prioctl.load_law(law_path)
    names = list(law.primitives)  # the order control_vector stacks ẍ in
    with h5py.File(demos_path, "r") as f:
        g = f["primitives"][names[0]]  # states recorded while the first primitive moved
        n = min(ticks, g["t"].shape[0])
        Q, QD = g["q"][:n], g["qd"][:n]
        XDD = np.concatenate([g["tasks"][p]["xdd"][:n] for p in names], axis=1)

    # back to back first: the law's own cost with warm caches
    warm = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        law.control_vector(Q[k], QD[k], XDD[k])
        warm[k] = time.perf_counter() - t0

    period = 1.0 / RATE
    U = np.empty_like(Q)
    latency = np.empty(n)
    late = 0
    start = time.perf_counter()
    for k in range(n):  # the 500 Hz loop
        t0 = time.perf_counter()
        U[k] = law.control_vector(Q[k], QD[k], XDD[k])  # ← the learned law
        t1 = time.perf_counter()
        latency[k] = t1 - t0
        if pace:  # wait for the next tick, as a real-time loop would
            deadline = start + (k + 1) * period
            if t1 > deadline:
                late += 1
            rest = deadline - time.perf_counter()
            if rest > 3e-4:
                time.sleep(rest - 2e-4)  # sleep most of the wait, spin the last 0.2 ms
            while time.perf_counter() < deadline:
                pass

    heavy = [m for m in HEAVY if m in sys.modules]
    ref = law.control_batch(Q, QD, {p: XDD[:, s] for p, s in _slices(law).items()})
    rel = float(np.max(np.abs(U - ref)) / max(float(np.max(np.abs(ref))), 1e-300))
    us = latency * 1e6
    return {
        "ticks": float(n),
        "warm_median_us": float(np.median(warm) * 1e6),
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(np.max(us)),
        "late_ticks": float(late),
        "batch_rel_diff": rel,
        "heavy_modules": float(len(heavy)),
        "heavy": ",".join(heavy) or "none",  # type: ignore[dict-item]
    }


def _slices(law) -> dict[str, slice]:  # type: ignore[no-untyped-def]
    out, i = {}, 0
    for p, d in law.primitives.items():
        out[p] = slice(i, i + d)
        i += d
    return out


def _make_law(tmp: Path) -> tuple[Path, Path]:
    """A small law for --quick (this part needs MuJoCo and Pinocchio; the loop does not)."""
    import prioctl

    demos = prioctl.record(tmp / "demos.h5", seconds=5.0, seed=0, progress=False)
    law = prioctl.fit_law(demos, "hit,move,orient", lam=1.0)
    return law.save(tmp / "law.h5"), demos


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("law", type=Path, nargs="?")
    ap.add_argument("demos", type=Path, nargs="?")
    ap.add_argument("--ticks", type=int, default=2500, help="loop length (500 = 1 s)")
    ap.add_argument("--no-pace", action="store_true", help="do not wait for the next tick")
    ap.add_argument("--quick", action="store_true", help="make a small law, 500 ticks")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        if a.law is None or a.demos is None:
            if not a.quick:
                ap.error("give LAW and DEMOS, or --quick to make a small law first")
            a.law, a.demos = _make_law(Path(tmp))
        ticks = 500 if a.quick else a.ticks
        # The controller runs in a fresh process, as on a robot, so that what it imports
        # is what the loop needs (this process may have imported MuJoCo to make the law).
        code = (
            "import json, sys; sys.path.insert(0, sys.argv[1]); import control_loop as c; "
            "print(json.dumps(c.run_loop(*map(__import__('pathlib').Path, sys.argv[2:4]), "
            "int(sys.argv[4]), sys.argv[5] == '1')))"
        )
        here = str(Path(__file__).resolve().parent)
        args = [str(a.law), str(a.demos), str(ticks), "0" if a.no_pace else "1"]
        out = subprocess.run(
            [sys.executable, "-c", code, here, *args], capture_output=True, text=True
        )
        if out.returncode != 0:
            sys.exit(f"the controller process failed:\n{out.stderr}")
    import json

    r = json.loads(out.stdout)
    period_us = 1e6 / RATE
    print(f"law {a.law.name}: {int(r['ticks'])} ticks at {RATE:g} Hz")
    print(f"control_vector back to back: median {r['warm_median_us']:.1f} µs")
    print(
        f"control_vector in the paced loop: median {r['median_us']:.1f} µs, p99 "
        f"{r['p99_us']:.1f} µs, max {r['max_us']:.1f} µs (the period is {period_us:.0f} µs); "
        f"{int(r['late_ticks'])} ticks late"
    )
    print(f"modules a robot controller would not want: {r['heavy']}")
    print(f"loop against control_batch: max relative difference {r['batch_rel_diff']:.1e}")

    assert r["heavy_modules"] == 0, r["heavy"]
    assert r["batch_rel_diff"] < 1e-12, r["batch_rel_diff"]
    assert r["median_us"] < 0.05 * period_us, r["median_us"]
    return r


if __name__ == "__main__":
    main()
