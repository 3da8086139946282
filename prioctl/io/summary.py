"""Human-readable summaries of prioctl files (what ``prioctl inspect`` prints)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from prioctl.io.demos import load_demos


def _rng(a: np.ndarray) -> str:
    lo, hi = np.min(a, axis=0), np.max(a, axis=0)
    return ", ".join(
        f"[{x:+.3f}, {y:+.3f}]" for x, y in zip(np.atleast_1d(lo), np.atleast_1d(hi), strict=True)
    )


def summarize_demos(path: str | os.PathLike[str]) -> list[str]:
    """Lines describing a demonstrations file: primitives, samples, duration, ranges."""
    p = Path(path)
    out: list[str] = []
    with load_demos(p) as d:
        f = d._f
        out.append(
            f"{p}: prioctl demonstrations ({f.attrs['prioctl_format']}), "
            f"written by prioctl {f.attrs.get('prioctl_version', '?')} "
            f"at {f.attrs.get('created_utc', '?')}"
        )
        out.append(
            f"robot       {d.mjcf_name}  sha256 {d.robot_sha256[:16]}…  "
            f"preset {f.attrs.get('preset_name', '?')!r}"
        )
        t = d.teacher
        out.append(
            f"teacher     metric {t['metric']}, control {float(t['control_rate']):g} Hz, "
            f"physics dt {float(t['physics_timestep']) * 1e3:g} ms, "
            f"null-space kp {np.unique(t['kp_null'])} kd {np.unique(t['kd_null'])}"
        )
        total = 0
        for name in d.primitives:
            pd = d[name]
            a = pd.attrs
            n = pd.n_samples
            total += n
            nvar = len(pd.variants["start"])
            clipped = int(np.count_nonzero(pd.clipped))
            dur = float(pd.t[-1] - pd.t[0]) + (float(pd.t[1] - pd.t[0]) if n > 1 else 0.0)
            out.append(
                f"primitive   {name}: {n} samples, {dur:.2f} s, {nvar} variants, "
                f"{clipped} clipped, seed {int(a['seed'])}, noise {float(a['noise_sigma']):g} "
                f"rad/s^2, priority {' > '.join(str(x) for x in a['priority'])}"
            )
            out.append(f"  q [rad]   {_rng(pd.q)}")
            for task in pd.traced:
                comps = ", ".join(
                    str(c) for c in d._f[f"primitives/{name}/tasks/{task}"].attrs["components"]
                )
                out.append(f"  {task:<9} x {_rng(pd.x[task])}  ({comps})")
        out.append(f"total       {total} samples in {len(d.primitives)} primitive(s)")
    return out
