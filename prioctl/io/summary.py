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


def _provenance(a: dict[str, object]) -> list[str]:
    """Where an imported primitive's quantities came from (its ``import_*`` attributes)."""

    def get(key: str) -> str:
        v = a.get(f"import_{key}", "?")
        return v.decode() if isinstance(v, bytes) else str(v)

    topic = get("topic")
    sg = (
        f"; Savitzky-Golay window {get('sg_window')} samples, order {get('sg_order')}"
        if get("differentiator") != "none"
        else ""
    )
    lines = [
        f"from {get('source')} ({get('format')}{', topic ' + topic if topic else ''}, "
        f"sha256 {get('sha256')[:16]}…, {float(get('rate')):g} Hz) by prioctl "
        f"{get('prioctl_version')}",
        f"velocities {get('velocities')}, accelerations {get('accelerations')}, "
        f"task accelerations {get('task_targets')}{sg}",
        f"variants  {get('variants')}",
    ]
    for key, label in (
        ("command_topic", "commands  from topic"),
        ("target_topic", "targets   from topic"),
        ("resampled_runs", "resampled runs (uneven time steps):"),
        ("samples_left_out", "samples left out (outside the segments):"),
    ):
        value = get(key)
        if value not in ("?", "0", ""):
            lines.append(f"{label} {value}")
    return lines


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
            head = (
                f"primitive   {name}: {n} samples, {dur:.2f} s, {nvar} variant"
                f"{'s' * (nvar != 1)}, "
                f"{clipped} clipped, "
            )
            if pd.imported:
                out.append(head + "imported (no teacher, no DMP)")
                out.extend("  " + line for line in _provenance(a))
            else:
                out.append(
                    head + f"seed {int(a['seed'])}, noise {float(a['noise_sigma']):g} "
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


def summarize_law(path: str | os.PathLike[str]) -> list[str]:
    """Lines describing a law file: order, model, hyperparameters, levels."""
    from prioctl.io.laws import load_law

    p = Path(path)
    law = load_law(p)
    m = law.meta
    out = [
        f"{p}: prioctl control law ({m.get('format', 'law/2')}), fitted on demonstrations "
        f"{str(m['demos_sha256'])[:12]}… (recorded {m['created_utc']})",
        f"robot       {m['mjcf_name']}  sha256 {law.robot_sha256[:16]}…"
        f"  preset {m['preset_name']!r}",
        f"law         {'single model' if m['single'] else 'order ' + ' ⪰ '.join(law.order)}; "
        f"model {m['model']}{' (' + str(m['kernel']) + ')' if m['model'] == 'kernel' else ''}, "
        f"regularizer {m['regularizer']}, metric {m['metric']}",
        f"            lam {float(m['lam']):g} ({m['lam_rule']}), alpha {float(m['alpha']):g} "
        f"({m['alpha_mode']}), scaling {m.get('scaling', 'per-level')}",
        f"nullspace   q0 {np.array2string(law.q0, precision=3, separator=', ')}  "
        f"kp {np.unique(law.kp)} kd {np.unique(law.kd)}",
    ]
    env = m.get("environment")
    if env:
        from prioctl.environment import environment_line

        out.append(f"fitted with {environment_line(env)}")
    else:
        out.append("fitted with (not recorded: a file from before prioctl stored it)")
    if law.blend is not None:
        b = law.blend
        w = ", ".join(f"{' ⪰ '.join(o)} {x:.3f}" for o, x in zip(b.orders, b.weights, strict=True))
        out.append(f"soft        u = Σ_k w_k u_k over {len(b.orders)} orders: {w}")
        t = b.tuned
        if t:
            out.append(
                f"            tuned at {t.get('level', '?')} ({t.get('sampler', '?')}, "
                f"{t.get('trials', '?')} trials of {t.get('episodes', '?')} episodes, "
                f"episode seed {t.get('episode_seed', '?')}, cap {t.get('cap', '?')}; "
                f"trial {t.get('best_trial', '?')})"
            )
    for k, lev in enumerate(law.levels):
        if lev.theta is not None:
            what = f"theta {lev.theta.shape}"
        else:
            n_sup = 0 if lev.dual_coef is None else len(lev.dual_coef)
            what = f"kernel {lev.kernel} (bandwidth {lev.bandwidth:.3g}), {n_sup} support points"
        info = ", ".join(
            f"{key} {val:.4g}" if isinstance(val, float) else f"{key} {val}"
            for key, val in lev.info.items()
        )
        part = "" if law.blend is None else f"[order {law.blend.component[k]}] "
        out.append(
            f"level {k}     {part}{lev.name}: inputs {', '.join(lev.inputs)}; {what}; {info}"
        )
    diag = m.get("diagnostics")
    if diag is None:
        out.append("diagnostics none stored (a law/1 file, or too few variants for the folds)")
    else:
        out.append(
            f"diagnostics held-out task-space error ({m.get('folds', '?')}-fold over variants): "
            f"mean {diag.mean:.3f}, priority-weighted {diag.priority_weighted:.3f}; "
            f"joint-space {diag.joint_mean:.3f}"
        )
        out.extend("            " + line for line in diag.lines())
    return out


def summarize(path: str | os.PathLike[str]) -> list[str]:
    """Summary of any prioctl file, by its ``prioctl_format``."""
    from prioctl.io.demos import DemosFileError
    from prioctl.io.h5open import open_readonly

    p = Path(path)
    with open_readonly(p, DemosFileError) as f:
        fmt = f.attrs.get("prioctl_format", "")
    if str(fmt).startswith("law/"):
        return summarize_law(p)
    return summarize_demos(p)
