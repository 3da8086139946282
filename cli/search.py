"""``prioctl search``: which priority order of the primitives scores the most hits."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from . import options
from .fit import order_fit_options, settings_from
from .scheduler import dask_executor


@click.command("search")
@options.demos_argument
@click.option(
    "--strategy",
    type=click.Choice(["exhaustive", "greedy", "screened", "race", "greedy-race", "soft"]),
    default="exhaustive",
    show_default=True,
    help="exhaustive: all n! orders (refused above 8 primitives without --force). greedy: "
    "build the order from the top, each position taking the primitive whose completed order "
    "(the rest in the order of --primitives) scores the most hits, then swap neighbours while "
    "a swap scores more; at most n(n+1)/2 - (n-1) + n(n-1) evaluations. screened: fit every order "
    "(fits only), rank by held-out task-space error, evaluate the --top best (ours, not "
    "the paper's); above 6 primitives the ranking runs over the orders greedy visits "
    "with the held-out error as its score. race: every order plays the same blocks of "
    "--block episodes; after each block the Friedman test and paired tests against the "
    "best (Holm-corrected) drop the orders significantly worse, until one is left, each "
    "survivor played --episodes, or --budget is spent (F-Race). greedy-race: greedy with "
    "each choice raced, at most --episodes per candidate. soft: the race, then a law "
    "blending the --soft-orders best orders with convex weights tuned in closed loop "
    "(optuna, --trials, --sampler) on other episodes, compared with the race's pick on "
    "fresh episodes at --level and its neighbours (ours, not the paper's).",
)
@click.option(
    "--primitives",
    default=None,
    metavar="A,B,C",
    help="Primitives to order (default: every recorded primitive of the preset).",
)
@order_fit_options
@options.level()
@options.episodes("order", range_checked=False)
@options.count(
    "--episode-seed",
    "Seed of the episodes; every order sees the same episodes.",
    default_text="--seed",
    minimum=0,
)
@options.cap()
@options.count(
    "--top",
    "screened: evaluate this many of the best-ranked orders.",
    default_text="3",
    range_checked=False,
)
@options.count(
    "--budget",
    "race, soft: most episodes the race plays, summed over the orders; at least the first "
    "test's max(5, --block) episodes of every order.",
    default_text="15 % of exhaustive's n! x --episodes, at least the first test and a block "
    "more of every order",
    range_checked=False,
)
@options.count(
    "--block",
    "race, greedy-race, soft: episodes every surviving order plays between two tests.",
    default_text="5",
)
@options.count(
    "--soft-orders",
    "soft: how many of the best orders the soft law blends.",
    default_text="3",
    minimum=2,
)
@options.count(
    "--trials",
    "soft: optuna trials of the weights, the best order alone and the uniform blend first.",
    default_text="30",
)
@click.option(
    "--sampler",
    type=click.Choice(["cmaes", "tpe"]),
    default=None,
    help="soft: optuna's sampler of the weights, seeded by --seed. [default: cmaes]",
)
@options.count(
    "--soft-episodes",
    "soft: episodes of each trial, the same for every trial.",
    default_text="--episodes",
)
@options.force("Allow exhaustive search and race above 8 primitives.")
@click.option("--overwrite", is_flag=True, help="Replace a previous search in the -o folder.")
@options.jobs_and_scheduler(range_checked=False)
@options.as_json
@options.quiet()
@options.output(
    "Folder for search.json, search.md and the evaluated orders' laws (laws/*.h5).",
    optional=True,
)
def search_cmd(
    demos: Path,
    strategy: str,
    primitives: str | None,
    level: str | None,
    episodes: int,
    episode_seed: int | None,
    cap: int | None,
    top: int | None,
    budget: int | None,
    block: int | None,
    soft_orders: int | None,
    trials: int | None,
    sampler: str | None,
    soft_episodes: int | None,
    force: bool,
    overwrite: bool,
    jobs: int,
    scheduler: str | None,
    scheduler_timeout: float,
    as_json: bool,
    quiet: bool,
    output: Path | None,
    **opts: Any,
) -> None:
    """Search the priority orders of the primitives in DEMOS for the one with most hits.

    Every order is fitted with the same fit options (those of `prioctl fit`) and
    evaluated on the same episodes (common random numbers).  Fitted levels are shared
    between orders with the same primitives below them (Algorithm 1 is bottom-up); the
    count of level fits is reported.  --seed seeds every random choice, the fits' and the
    episodes' (--episode-seed sets the episodes' apart).  --scheduler plays the episodes
    on a Dask cluster (each order's law travels once per worker).
    """
    from prioctl.ordering import DEFAULT_BLOCK, RACED, check_previous_search, save_search, search

    settings = settings_from(opts)
    if top is not None and top < 1:
        raise click.BadParameter(f"expected an integer >= 1, got {top}", param_hint="--top")
    if top is not None and strategy != "screened":
        click.echo(
            f"warning: --top applies to --strategy screened only; ignored for {strategy}", err=True
        )
        top = None
    if block is not None and strategy not in RACED:
        click.echo(
            f"warning: --block applies to --strategy {', '.join(RACED)} only; ignored for "
            f"{strategy}",
            err=True,
        )
        block = None
    soft_given = {
        "--soft-orders": soft_orders,
        "--trials": trials,
        "--sampler": sampler,
        "--soft-episodes": soft_episodes,
    }
    if strategy != "soft" and any(v is not None for v in soft_given.values()):
        name = next(k for k, v in soft_given.items() if v is not None)
        raise click.BadParameter(f"{name} is for --strategy soft, not {strategy}", param_hint=name)
    if output is not None:
        from prioctl.io.atomic import check_output_dir

        check_output_dir(output)
        check_previous_search(output, overwrite)
    with dask_executor(scheduler, scheduler_timeout, quiet=quiet) as executor:
        res = search(
            demos,
            strategy,
            settings,
            primitives=primitives,
            level=level,
            episodes=episodes,
            episode_seed=episode_seed,
            cap=cap,
            jobs=jobs,
            top=top,
            force=force,
            budget=budget,
            block=DEFAULT_BLOCK if block is None else block,
            soft_orders=soft_orders,
            trials=trials,
            sampler=sampler or "cmaes",
            soft_episodes=soft_episodes,
            executor=executor,
            progress=False if quiet else None,
        )
    if output is not None:
        save_search(res, output, overwrite=overwrite)
    if as_json:
        click.echo(json.dumps(res.to_dict(), ensure_ascii=False))
    else:
        for line in res.lines():
            click.echo(line)
        if output is not None:
            click.echo(f"wrote {output / 'search.json'}, {output / 'search.md'}, {output / 'laws'}")
