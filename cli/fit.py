"""``prioctl fit``: a prioritized control law (Algorithm 1) from demonstrations."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click


def _number_or_auto(value: str, name: str) -> float | str:
    if value == "auto":
        return "auto"
    try:
        return float(value)
    except ValueError:
        raise click.BadParameter(
            f"expected a number or 'auto', got {value!r}", param_hint=name
        ) from None


@click.command("fit")
@click.argument("demos", type=click.Path(path_type=Path))
@click.option(
    "--order",
    default=None,
    metavar="A,B,C",
    help="Primitives, highest priority first (hit,move,orient = hit ⪰ move ⪰ orient). "
    "Default: the preset's order.",
)
@click.option("--single", is_flag=True, help="Fit the single model of Table I (no hierarchy).")
@click.option(
    "--model", type=click.Choice(["linear", "kernel"]), default="linear", show_default=True
)
@click.option(
    "--kernel",
    type=click.Choice(["rbf", "linear", "linear+rbf"]),
    default="rbf",
    show_default=True,
    help="Kernel of --model kernel.",
)
@click.option(
    "--regularizer",
    type=click.Choice(["rwr", "crkr"]),
    default="rwr",
    show_default=True,
    help="rwr: (K + lam W^-1)^-1; crkr: the paper's cost form (K + lam diag(u'Nu))^-1.",
)
@click.option(
    "--lam",
    default="1e-6",
    show_default=True,
    help="Ridge lambda >= 0 on standardized features, or 'auto' (k-fold over variants).",
)
@click.option(
    "--alpha",
    default="1",
    show_default=True,
    help="Weight scale alpha > 0 of exp(-alpha u'Nu), or 'auto'.",
)
@click.option(
    "--alpha-mode",
    type=click.Choice(["relative", "absolute"]),
    default="relative",
    show_default=True,
    help="relative: alpha / mean(u'Nu) per level.",
)
@click.option(
    "--metric",
    type=click.Choice(["identity", "inertia", "inverse-inertia"]),
    default="identity",
    show_default=True,
    help="The metric N.",
)
@click.option(
    "--bandwidth",
    type=float,
    default=None,
    help="RBF bandwidth (standardized units). Default: median heuristic.",
)
@click.option(
    "--max-support",
    type=click.IntRange(min=1),
    default=None,
    help="Kernel levels train on at most this many samples (seeded subsample).",
)
@click.option(
    "--folds",
    type=click.IntRange(min=2),
    default=5,
    show_default=True,
    help="k of the k-fold used by 'auto'.",
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    required=True,
    help="Law file to write (HDF5).",
)
@click.option("--force", is_flag=True, help="Replace an existing output file.")
def fit(
    demos: Path,
    order: str | None,
    single: bool,
    model: str,
    kernel: str,
    regularizer: str,
    lam: str,
    alpha: str,
    alpha_mode: str,
    metric: str,
    bandwidth: float | None,
    max_support: int | None,
    folds: int,
    seed: int,
    output: Path,
    force: bool,
) -> None:
    """Fit a prioritized control law to DEMOS (the paper's Algorithm 1).

    Levels are learned lowest priority first; each learns the offset of its primitive's
    commands from the levels below, weighted by exp(-alpha u'Nu).  --lam auto and --alpha
    auto choose by one rule applied alike to every law: the composed law's error on
    held-out variants of all primitives.
    """
    from prioctl.io.atomic import check_writable
    from prioctl.laws.fit import fit_law

    lam_v: Any = _number_or_auto(lam, "--lam")
    alpha_v: Any = _number_or_auto(alpha, "--alpha")
    check_writable(output)
    if output.exists() and not force:
        raise click.ClickException(f"{output} exists; use --force to replace it")
    opts: dict[str, Any] = {
        "model": model,
        "regularizer": regularizer,
        "alpha_mode": alpha_mode,
        "metric": metric,
    }
    law = fit_law(
        demos,
        order,
        kernel=kernel,
        lam=lam_v,
        alpha=alpha_v,
        single=single,
        bandwidth=bandwidth,
        max_support=max_support,
        folds=folds,
        seed=seed,
        **opts,
    )
    law.save(output)
    m = law.meta
    kind = "single model" if single else "order " + " ⪰ ".join(law.order)
    click.echo(
        f"fitted {m['model']} law ({kind}): lam {m['lam']:g}, alpha {m['alpha']:g} "
        f"({m['alpha_mode']}), metric {m['metric']}; training error {m['train_error']:.3f}"
    )
    sel = m.get("selection")
    if sel:
        click.echo(f"selection: {sel['rule']}")
        for a, row in zip(sel["alpha_grid"], sel["cv_error"], strict=True):
            cells = "  ".join(f"{lv:g}:{e:.3f}" for lv, e in zip(sel["lam_grid"], row, strict=True))
            click.echo(f"  alpha {a:g}  lam:error  {cells}")
    click.echo(f"wrote {output}")
