"""Figures of the Table I study (matplotlib, the ``[plots]`` extra; Agg backend, no display).

Every function writes one PNG to a path or file object (format given explicitly, so a
temporary name without the ``.png`` suffix works).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from prioctl.sim.bouncing import EpisodeResult


class Cell(Protocol):
    """What the figures read of one row at one level (a :class:`prioctl.study.Cell`)."""

    @property
    def hits(self) -> Sequence[int]: ...
    @property
    def mean(self) -> float: ...
    @property
    def ci95(self) -> tuple[float, float]: ...


class Row(Protocol):
    """What the figures read of a row of the study (a :class:`prioctl.study.Row`): the
    study draws through this module, which therefore does not import it."""

    @property
    def name(self) -> str: ...
    @property
    def model(self) -> str: ...
    @property
    def cells(self) -> Mapping[str, Cell]: ...
    @property
    def sweep(self) -> Mapping[float, Cell]: ...


def require_matplotlib() -> None:
    """Fail at once, with what to install, when matplotlib is missing."""
    _plt()


def _plt() -> Any:
    try:
        import matplotlib
    except ImportError:  # pragma: no cover - the extra is installed by the README
        from prioctl.errors import PrioctlError

        raise PrioctlError(
            "plots need matplotlib: pip install -e '.[plots]' (or pip install matplotlib)"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _err(c: dict[str, Any] | Any) -> tuple[float, float, float]:
    """mean and the distances to the ends of its 95 % interval."""
    if isinstance(c, dict):
        m, (lo, hi) = c["mean"], c["ci95"]
    else:
        m, (lo, hi) = c.mean, c.ci95
    return m, max(m - lo, 0.0), max(hi - m, 0.0)


def plot_table(rep: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Bars of Table I: ours (95 % interval) beside the paper's (± std): ours pooled over
    the ladder against the paper's simulation, ours at the real-robot level against its real
    robot; ours on the left axis, the paper's on the right (other ranges)."""
    plt = _plt()
    primary = rep.get("primary_model", "linear")
    rows = [r for r in rep["rows"] if r["model"] == primary]
    labels = [r["label"] for r in rows]
    x = np.arange(len(rows))
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.6), constrained_layout=True)
    pooled = rep["pooled"]["rows"]
    mism = rep.get("real_level", rep.get("mismatch_level", "real"))  # older reports: mismatch
    cols = (
        (
            [pooled[r["row"]] for r in rows],
            pooled.get("oracle"),
            "paper_simulation",
            f"ours, pooled over {', '.join(rep['pooled']['levels'])}",
            "paper: simulation",
        ),
        (
            [r["levels"][mism] for r in rows],
            next(r for r in rep["rows"] if r["model"] == "oracle")["levels"][mism],
            "paper_real_robot",
            f"ours @ {mism}",
            "paper: real robot",
        ),
    )
    w = 0.38
    for ax, (ours, orc, paper, lab_o, lab_p) in zip(axes, cols, strict=True):
        m = np.array([_err(c) for c in ours])
        ax.bar(
            x - w / 2, m[:, 0], w, yerr=m[:, 1:].T, capsize=3, color="#1f77b4",
            label=f"{lab_o} ({primary})",
        )  # fmt: skip
        if orc is not None:
            ax.axhline(orc["mean"], color="k", ls="--", lw=1, label="oracle")
        ax.set_ylabel("hits (ours; bars: 95 % interval)")
        ax.set_xticks(x, labels, rotation=30, ha="right")
        ax2 = ax.twinx()
        pm = np.array([r[paper] for r in rows])
        ax2.bar(x + w / 2, pm[:, 0], w, yerr=pm[:, 1], capsize=3, color="#ff7f0e", label=lab_p)
        ax2.set_ylabel("hits (paper; bars: ± std)")
        ax2.set_ylim(0, max(1.0, float((pm[:, 0] + pm[:, 1]).max()) * 1.15))
        ax.set_ylim(0, rep["config"]["cap"] * 1.1)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(
            h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.28), ncol=2, fontsize=8
        )
    smoke = " — SMOKE RUN, not a result" if rep["smoke_run"] else ""
    fig.suptitle(f"Table I: prioritized laws against the single model{smoke}")
    _save(plt, fig, path)


def plot_survival(rep: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Kaplan–Meier curves P(at least t hits) of the oracle and the main rows at the level
    where they differ most (the report's ``separating_level``); censored at the cap."""
    from prioctl.stats import survival

    plt = _plt()
    level = rep["separating_level"]
    cap = rep["config"]["cap"]
    primary = rep.get("primary_model", "linear")
    fig, ax = plt.subplots(figsize=(7.5, 4.8), constrained_layout=True)
    for r in rep["rows"]:
        if r["model"] not in (primary, "oracle") or level not in r["levels"]:
            continue
        hits = r["levels"][level]["hits"]
        t, sf = survival(hits, cap)
        style: dict[str, Any] = {"color": "k", "ls": "--"} if r["model"] == "oracle" else {}
        ax.step(t, sf, where="post", label=f"{r['label']} ({len(hits)} ep.)", **style)
    ax.set_xlabel("hits t")
    ax.set_ylabel("P(at least t hits), Kaplan–Meier")
    ax.set_xlim(0, cap)
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"Survival of the episodes at {level} (censored at the cap {cap})")
    ax.legend(fontsize=7, loc="lower left")
    _save(plt, fig, path)


def plot_ranks(rep: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """The critical-difference diagram (Demšar 2006): the rows' mean ranks over the
    ladder's (level, episode) blocks on one axis, rows that Nemenyi's critical difference
    does not separate joined by a bar."""
    plt = _plt()
    pooled = rep["pooled"]
    ranks = sorted(pooled["friedman"]["mean_ranks"].items(), key=lambda kv: kv[1])
    cd = pooled["critical_difference"]
    k = len(ranks)
    fig, ax = plt.subplots(figsize=(9, 1.6 + 0.32 * k), constrained_layout=True)
    ax.set_xlim(0.8, k + 0.2)
    ax.set_ylim(-(k + 1.5), 2.2)
    ax.axhline(0, color="k", lw=1)
    for i in range(1, k + 1):
        ax.plot([i, i], [0, 0.15], color="k", lw=1)
        ax.text(i, 0.3, str(i), ha="center", va="bottom", fontsize=8)
    for j, (name, rk) in enumerate(ranks):
        y = -(j + 1) * 0.9
        ax.plot([rk, rk], [0, y], color="0.4", lw=0.8)
        ax.plot(rk, 0, "o", color="C0", ms=4)
        ax.text(rk + 0.05, y, f"{name}  {rk:.2f}", va="center", fontsize=8)
    if math.isfinite(cd):
        ax.plot([1, 1 + cd], [1.5, 1.5], color="C3", lw=2)
        ax.text(1 + cd / 2, 1.6, f"CD {cd:.2f}", ha="center", va="bottom", fontsize=8)
        # bars over the groups that the critical difference does not separate
        level = -0.25
        last = -1
        for i in range(k):
            j = max(j for j in range(i, k) if ranks[j][1] - ranks[i][1] < cd)
            if j > i and j > last:
                ax.plot([ranks[i][1], ranks[j][1]], [level, level], color="C3", lw=3)
                level -= 0.18
                last = j
    ax.set_axis_off()
    smoke = " (SMOKE RUN)" if rep["smoke_run"] else ""
    ax.set_title(
        f"Mean ranks over {pooled['blocks']} (level, episode) blocks, 1 = most hits; "
        f"Friedman p {pooled['friedman']['p_value']:.2g}{smoke}",
        fontsize=9,
    )
    _save(plt, fig, path)


def _save(plt: Any, fig: Any, path: str | os.PathLike[str]) -> None:
    fig.savefig(path, format="png", dpi=100)
    plt.close(fig)


def _title(ax: Any, title: str) -> None:
    """A panel's title, and its legend when it has labelled lines."""
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)


def _panels(plt: Any, rows: Sequence[Row]) -> tuple[Any, Any, list[str]]:
    """One panel per model of the rows (linear, kernel), sharing the hits axis."""
    models = list(dict.fromkeys(r.model for r in rows if r.model != "oracle")) or ["linear"]
    fig, axes = plt.subplots(
        1, len(models), figsize=(6 * len(models), 4.5), sharey=True, constrained_layout=True,
        squeeze=False,
    )  # fmt: skip
    return fig, axes[0], models


def plot_sweep(rows: Sequence[Row], level: str, path: str | os.PathLike[str]) -> None:
    """Hits over λ for every row (95 % intervals), at the level of the sweep (in the
    study: the level where the rows differ most)."""
    plt = _plt()
    fig, axes, models = _panels(plt, rows)
    for ax, model in zip(axes, models, strict=True):
        for r in rows:
            if r.model != model or not r.sweep:
                continue
            lams = sorted(r.sweep)
            e = np.array([_err(r.sweep[k]) for k in lams])
            ax.errorbar(
                lams,
                e[:, 0],
                yerr=e[:, 1:].T,
                marker="o",
                capsize=2,
                label=r.name.replace("-", "⪰"),
            )
        ax.set_xscale("log")
        ax.set_xlabel("λ")
        _title(ax, f"{model} rows at {level}")
    axes[0].set_ylabel("hits")
    _save(plt, fig, path)


def plot_levels(rows: Sequence[Row], levels: Sequence[str], path: str | os.PathLike[str]) -> None:
    """Hits over the levels of difficulty for every row (95 % intervals): the ladder as
    lines, the levels off the ladder (the real-robot level) as separate points."""
    from prioctl.preset import load_preset

    plt = _plt()
    ladder = [lv for lv in load_preset("bouncing").evaluation.ladder if lv in levels]
    extra = [lv for lv in levels if lv not in ladder]
    fig, axes, models = _panels(plt, rows)
    xl = np.arange(len(ladder))
    xe = len(ladder) + 0.5 + np.arange(len(extra))
    for ax, model in zip(axes, models, strict=True):
        for r in rows:
            if r.model not in (model, "oracle"):
                continue
            style: dict[str, Any] = {"color": "k", "ls": "--"} if r.model == "oracle" else {}
            e = np.array([_err(r.cells[lv]) for lv in ladder])
            line = ax.errorbar(
                xl, e[:, 0], yerr=e[:, 1:].T, marker="o", capsize=2,
                label=r.name.replace("-", "⪰"), **style,
            )  # fmt: skip
            if extra:
                f = np.array([_err(r.cells[lv]) for lv in extra])
                ax.errorbar(
                    xe, f[:, 0], yerr=f[:, 1:].T, marker="s", capsize=2, ls="none",
                    color=line.lines[0].get_color(),
                )  # fmt: skip
        law_rows = [r for r in rows if r.model == model]
        ax.set_xticks(
            [*xl, *xe],
            [
                f"{lv}\n{len(law_rows[0].cells[lv].hits)} ep." if law_rows else lv
                for lv in [*ladder, *extra]
            ],
        )
        if extra:
            ax.axvline(len(ladder) - 0.25, color="0.7", lw=1)
        _title(ax, f"{model} rows and the oracle")
    axes[0].set_ylabel("hits")
    _save(plt, fig, path)


def plot_episode(
    result: EpisodeResult, path: str | os.PathLike[str], *, title: str | None = None
) -> dict[str, list[float]]:
    """One episode against time: ball and racket heights, the planned hit times and the
    hits (above), the hits so far (below).

    A planned hit time is the hit time of a plan that came due: the plan in force at the
    tick its hit time fell in (the strategy replans a bounce while the filter's estimate
    improves, up to 60 ms before its hit).  The PNG is written atomically and
    carries what was drawn in its text chunks ``hit_times`` and ``planned_hit_times``
    (JSON lists [s]).

    Args:
        result: an episode played with its trajectory kept
            (``evaluate(..., keep_trajectories=True)`` or
            :func:`prioctl.rendering.play_episode`).
        path: the PNG file to write.
        title: the figure's title (default: hits and end reason).

    Returns:
        The times drawn, read back from the plot: ``hit_times`` and
        ``planned_hit_times`` [s].

    Raises:
        PrioctlError: the result has no trajectory, or matplotlib is missing.
    """
    import json

    from prioctl.errors import PrioctlError
    from prioctl.io.atomic import atomic_path

    traj = result.trajectory
    if traj is None or not {"t", "ball", "racket", "t_hit"} <= set(traj):
        raise PrioctlError(
            "plot_episode needs the episode's trajectory with ball, racket and t_hit: play it "
            "with evaluate(..., keep_trajectories=True) or prioctl.rendering.play_episode"
        )
    plt = _plt()
    t = np.asarray(traj["t"])  # (K,) [s]
    ball, racket = np.asarray(traj["ball"]), np.asarray(traj["racket"])  # (K, 3) [m]
    t_hit = np.asarray(traj["t_hit"])  # (K,) [s], NaN without a plan
    due = (t[:-1] < t_hit[:-1]) & (t_hit[:-1] <= t[1:])  # NaN (no plan) compares False
    planned = [float(x) for x in t_hit[:-1][due]]
    hits = np.asarray(result.hit_times, dtype=np.float64)
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(9, 5.5), sharex=True, height_ratios=(3, 1), constrained_layout=True
    )
    ax.plot(t, ball[:, 2], color="#ff8c00", lw=1.2, label="ball height")
    ax.plot(t, racket[:, 2], color="#1f77b4", lw=1.2, label="racket height")
    lines = ax.vlines(
        planned, 0, 1, transform=ax.get_xaxis_transform(), colors="0.55", linestyles=":",
        lw=1, label="planned hit time",
    )  # fmt: skip
    (dots,) = ax.plot(hits, np.interp(hits, t, ball[:, 2]), "o", color="#d62728", ms=4, label="hit")
    ax.set_ylabel("height [m]")
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.18 * (hi - lo))  # room for the legend above the apexes
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax2.step(
        [0.0, *hits, float(t[-1]) if t.size else 0.0],
        [0, *range(1, hits.size + 1), hits.size],
        where="post",
        color="#d62728",
    )
    ax2.vlines(planned, 0, 1, transform=ax2.get_xaxis_transform(), colors="0.55", ls=":", lw=1)
    ax2.set_ylabel("hits")
    ax2.yaxis.get_major_locator().set_params(integer=True)
    ax2.set_xlabel("time [s]")
    ax.set_title(
        title or f"{result.hits} hits, ended by {result.end_reason} at {result.duration:.2f} s "
        f"(level {result.level})"
    )  # fmt: skip
    drawn = {
        "hit_times": [float(x) for x in dots.get_xdata()],
        "planned_hit_times": [float(seg[0][0]) for seg in lines.get_segments()],
    }
    meta = {key: json.dumps(val) for key, val in drawn.items()}
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100, metadata=meta)
    plt.close(fig)
    return drawn
