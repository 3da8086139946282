"""``prioctl fit``: a prioritized control law (Algorithm 1) from demonstrations.

The fit options are shared with ``search`` and ``reproduce`` (:func:`fit_options`): one set of
click options that builds one :class:`~prioctl.laws.settings.FitSettings`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from . import options

F = TypeVar("F", bound=Callable[..., Any])


def _number_or_auto(value: str, name: str) -> float | str:
    if value == "auto":
        return "auto"
    try:
        return float(value)
    except ValueError:
        raise click.BadParameter(
            f"expected a number or 'auto', got {value!r}", param_hint=name
        ) from None


def _grid(value: str | None, name: str) -> tuple[float, ...] | None:
    if value is None:
        return None
    try:
        return tuple(float(x) for x in value.split(",") if x.strip())
    except ValueError:
        raise click.BadParameter(
            f"expected numbers separated by commas, got {value!r}", param_hint=name
        ) from None


_OPTIONS: list[Callable[[Any], Any]] = [
    click.option("--single", is_flag=True, help="Fit the single model of Table I (no hierarchy)."),
    options.choice(
        "--model",
        ["linear", "kernel"],
        "linear: du = phi'theta per level (Eq. RWR); kernel: the Woodbury dual (Eq. kernel).",
    ),
    options.choice(
        "--kernel",
        ["linear+rbf", "rbf", "linear"],
        "Kernel of --model kernel (linear+rbf: the linear part extrapolates, the RBF part "
        "adds local detail).",
    ),
    options.choice(
        "--regularizer",
        ["rwr", "crkr"],
        "rwr: (K + lam W^-1)^-1; crkr: the paper's cost form (K + lam diag(u'Nu))^-1.",
    ),
    click.option(
        "--lam",
        default="auto",
        show_default=True,
        help="Ridge lambda >= 0 on the scaled features, or 'auto': the grid point with the "
        "smallest held-out error by --rule.",
    ),
    click.option(
        "--alpha",
        default="1",
        show_default=True,
        help="Weight scale alpha > 0 of exp(-alpha u'Nu), or 'auto' (chosen with lam).",
    ),
    options.choice(
        "--alpha-mode",
        ["relative", "absolute"],
        "relative: alpha / mean(u'Nu) per level.",
    ),
    options.choice(
        "--metric",
        options.METRICS,
        "The metric N of the weights.",
    ),
    options.choice(
        "--scaling",
        ["shared", "whitened", "per-level", "none"],
        "Feature scaling before lam acts. shared: every level's features standardized "
        "over the union of ALL primitives' demonstrations, so a joint one primitive's data "
        "barely move is restrained, not extrapolated on the others' states; whitened: the "
        "union, also decorrelated (lowest held-out error, fewer hits in closed loop); "
        "per-level: each level's own data (prioctl 0.1); none: raw.",
    ),
    options.choice(
        "--rule",
        ["joint", "task", "task-priority"],
        "Selection rule of 'auto', on held-out variants (k-fold over recorded variants). "
        "joint: the composed law's |sum du - (u - u0)| / |u - u0|, which also sees the null "
        "space; task: its task-space error RMS(J_j u + dJ_j qd - xdd_j) / RMS(xdd_j), mean "
        "over every primitive's data and every task; task-priority: tasks weighted by rank. "
        "joint chose as well as task for every linear law in closed loop and better for "
        "kernel laws (docs/study.md).",
    ),
    click.option(
        "--bandwidth",
        type=float,
        default=None,
        help="RBF bandwidth (scaled units). Default: median heuristic.",
    ),
    click.option(
        "--max-support",
        type=click.IntRange(min=1),
        default=None,
        help="Kernel levels train on at most this many samples (seeded subsample).",
    ),
    options.choice(
        "--approx",
        ["exact", "nystroem"],
        "How --model kernel solves a level. exact: the n x n dual system (O(n^3), "
        "n = the level's samples; about 30 000 fit on 24 GiB); nystroem: a weighted ridge on "
        "M Nystroem features of the same kernel and bandwidth (O(n M^2); control() evaluates "
        "the kernel at M landmarks). The landmarks are drawn uniformly without replacement "
        "from each level's samples with --seed; with M equal to a level's samples every "
        "sample is one (the exact law).",
    ),
    click.option(
        "--components",
        type=click.IntRange(min=1),
        default=None,
        metavar="M",
        help="Nystroem landmarks per level (--approx nystroem only; at most a level's "
        "samples). Default: 2000, or a level's samples if fewer.",
    ),
    click.option(
        "--folds",
        type=click.IntRange(min=2),
        default=5,
        show_default=True,
        help="k of the k-fold over recorded variants (selection and diagnostics).",
    ),
    click.option("--lam-grid", default=None, metavar="L1,L2,...", help="Candidates of --lam auto."),
    click.option(
        "--alpha-grid", default=None, metavar="A1,A2,...", help="Candidates of --alpha auto."
    ),
    options.seed(
        "every random choice (support subsample, Nystroem landmarks, bandwidth heuristic)"
    ),
]


def fit_options(fn: F) -> F:
    """Decorate a command with every fit option (``settings_from`` reads them back)."""
    return options.together(*_OPTIONS)(fn)


def order_fit_options(fn: F) -> F:
    """Every fit option but ``--single`` (search and reproduce fit orders; the study fits
    the single model anyway)."""
    return options.together(*_OPTIONS[1:])(fn)


_AS_GIVEN = (
    "model",
    "kernel",
    "regularizer",
    "alpha_mode",
    "metric",
    "scaling",
    "rule",
    "bandwidth",
    "max_support",
    "approx",
    "components",
    "folds",
    "seed",
)
"""The fit options that are :class:`~prioctl.laws.settings.FitSettings` fields as they are."""


def settings_from(opts: dict[str, Any]) -> Any:
    """A :class:`~prioctl.laws.settings.FitSettings` from the values of :func:`fit_options`
    (they are removed from ``opts``)."""
    from prioctl.laws.settings import FitSettings

    as_given = {name: opts.pop(name) for name in _AS_GIVEN}
    return FitSettings(
        lam=_number_or_auto(opts.pop("lam"), "--lam"),
        alpha=_number_or_auto(opts.pop("alpha"), "--alpha"),
        single=opts.pop("single", False),
        lam_grid=_grid(opts.pop("lam_grid"), "--lam-grid"),
        alpha_grid=_grid(opts.pop("alpha_grid"), "--alpha-grid"),
        **as_given,
    )


def report(law: Any) -> list[str]:
    """What ``fit`` prints about a fitted law: hyperparameters, the sweep, the diagnostics."""
    m = law.meta
    kind = "single model" if m["single"] else "order " + " ⪰ ".join(law.order)
    model = m["model"] + (f" ({m['kernel']})" if m["model"] == "kernel" else "")
    approx = {lv.info.get("approx") for lv in law.levels} - {None}
    if approx:
        comps = ", ".join(str(lv.info.get("components", "?")) for lv in law.levels)
        model += f", Nystroem M = {comps}"
    out = [
        f"fitted {model} law ({kind}): lam {m['lam']:g}, alpha {m['alpha']:g} "
        f"({m['alpha_mode']}), metric {m['metric']}, scaling {m['scaling']}"
    ]
    sel = m.get("selection")
    if sel:
        out.append(f"selection (rule {m['rule']}): {sel['rule']}")
        for a, row in zip(sel["alpha_grid"], sel["cv_error"], strict=True):
            cells = "  ".join(f"{lv:g}:{e:.3f}" for lv, e in zip(sel["lam_grid"], row, strict=True))
            out.append(f"  alpha {a:g}  lam:error  {cells}")
    diag = m.get("diagnostics")
    if diag is not None:
        out.append(
            f"held-out task-space error ({m['folds']}-fold over variants): mean {diag.mean:.3f}"
            f" (priority-weighted {diag.priority_weighted:.3f}); joint-space {diag.joint_mean:.3f}"
        )
        out.extend("  " + line for line in diag.lines())
    return out


@click.command("fit")
@options.demos_argument
@click.option(
    "--order",
    default=None,
    metavar="A,B,C",
    help="Primitives, highest priority first (hit,move,orient = hit ⪰ move ⪰ orient). "
    "Default: the preset's order.",
)
@fit_options
@options.output("Law file to write (HDF5).")
@options.force()
def fit(demos: Path, order: str | None, output: Path, force: bool, **opts: Any) -> None:
    """Fit a prioritized control law to DEMOS (the paper's Algorithm 1).

    Levels are learned lowest priority first; each learns the offset of its primitive's
    commands from the levels below, weighted by exp(-alpha u'Nu).  With the defaults,
    lambda is chosen by one rule applied alike to every law (--rule joint: the composed
    law's held-out error over every primitive's data).  Every fit also measures the
    composed law's held-out task-space error per primitive and task; the law file keeps
    it and the sweep, and this command prints them (`prioctl inspect LAW` shows them
    again).
    """
    from prioctl.io.atomic import check_writable
    from prioctl.laws.fit import fit_law

    settings = settings_from(opts)
    check_writable(output)
    if output.exists() and not force:
        raise click.ClickException(f"{output} exists; use --force to replace it")
    law = fit_law(demos, order, settings)
    law.save(output)
    for line in report(law):
        click.echo(line)
    click.echo(f"wrote {output}")
