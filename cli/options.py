"""The options several commands take, each declared once, with one help text.

A command takes one by its decorator (``@options.seed(EPISODE_SEED)``).  Where an option
really means something else in another command (what a seed seeds, a default that the
command sets), the decorator takes that part as a parameter; the rest of the text is the
same in every ``prioctl COMMAND --help`` and in the CLI reference page (``docs/cli.md`` is
generated from these texts).

Defaults and types are those each command had.  ``range_checked=False`` keeps a plain
number where the library checks the value (its one-line error, exit status 1) instead of
click (a usage error, exit status 2).

The fit options are :func:`.fit.fit_options`; the Dask executor behind ``--scheduler`` is
:func:`.scheduler.dask_executor`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol, TypedDict, TypeVar, cast

import click

from prioctl.preset import DEFAULT_PRESET, shipped_presets

FC = TypeVar("FC", bound=Callable[..., Any])


class Decorator(Protocol):
    """What ``click.option`` returns: a command's function, with one more option."""

    def __call__(self, f: FC, /) -> FC: ...


DEFAULT_TIMEOUT = 10.0  # [s], as prioctl.distributed.DEFAULT_TIMEOUT (not imported: light)
BOUNCING_LEVELS = ("calm", "mild", "rough", "harsh", "extreme", "mismatch", "real")
"""The levels of difficulty of the bouncing preset, its default first (``--level``'s help
names them, and ``--cap``'s its cap, 100; a test holds both to the preset)."""
METRICS = ("identity", "inertia", "inverse-inertia")
"""The metrics N of the teacher (``record --metric``) and of the weights (``fit --metric``)."""

EPISODE_SEED = (
    "the episodes (the throws, the camera noise, a level's disturbances): episode k is the "
    "same for every controller"
)
"""What ``--seed`` seeds in the commands that play episodes of given controllers."""


def together(*decorators: Callable[[Any], Any]) -> Decorator:
    """One decorator of several options, listed in ``--help`` in the order given."""

    def apply(f: FC) -> FC:
        for decorate in reversed(decorators):
            f = decorate(f)
        return f

    return apply


def _said(help: str, default_text: str | None) -> str:
    """``help`` with a default that click cannot show (one the library or a saved result
    sets), in click's own form."""
    return help if default_text is None else f"{help}  [default: {default_text}]"


def option(
    name: str, help: str, *, type: Any, default: Any = None, default_text: str | None = None
) -> Decorator:
    """An option with a value: its ``default`` shown by click, or none (the library's, the
    preset's, a saved result's or a study's), said by ``default_text``."""
    shown: dict[str, Any] = {"show_default": True} if default is not None else {}
    return click.option(name, type=type, default=default, help=_said(help, default_text), **shown)


def count(
    name: str,
    help: str,
    *,
    default: int | None = None,
    default_text: str | None = None,
    minimum: int = 1,
    range_checked: bool = True,
) -> Decorator:
    """An integer option of at least ``minimum`` (checked by click unless not
    ``range_checked``), as :func:`option`."""
    kind = click.IntRange(min=minimum) if range_checked else int
    return option(name, help, type=kind, default=default, default_text=default_text)


def choice(name: str, choices: Sequence[str], help: str) -> Decorator:
    """One of ``choices``, the first the default."""
    return click.option(
        name, type=click.Choice(choices), default=choices[0], show_default=True, help=help
    )


demos_argument = click.argument("demos", type=click.Path(path_type=Path))
"""``DEMOS``: a demonstrations file to read (``fit``, ``search``)."""


def preset(*, from_law: bool = False, detail: str = "") -> Decorator:
    """``--preset NAME|TOML`` (parameter ``preset_name``): the shipped default, or with
    ``from_law`` none (a law's embedded preset).  ``detail``: what of it the command uses."""
    help = f"Shipped preset name ({', '.join(shipped_presets())}) or path to a preset TOML{detail}."
    if from_law:
        return click.option(
            "--preset",
            "preset_name",
            default=None,
            help=_said(help, "a law's embedded preset, else bouncing"),
        )
    return click.option(
        "--preset", "preset_name", default=DEFAULT_PRESET, show_default=True, help=help
    )


def level(default_text: str = "the preset's (bouncing: calm)") -> Decorator:
    """``--level NAME``: a level of difficulty the preset declares."""
    return click.option(
        "--level",
        default=None,
        metavar="NAME",
        help=_said(
            f"Level of difficulty, one the preset declares (bouncing: "
            f"{', '.join(BOUNCING_LEVELS)}; `prioctl eval --list-levels` shows what each adds).",
            default_text,
        ),
    )


def seed(what: str, *, default_text: str | None = None, range_checked: bool = True) -> Decorator:
    """``--seed N``: the seed of ``what``, 0 unless ``default_text`` says otherwise."""
    return count(
        "--seed",
        f"Seed of {what}.",
        default=0 if default_text is None else None,
        default_text=default_text,
        minimum=0,
        range_checked=range_checked,
    )


def episodes(
    per: str = "controller",
    *,
    default: int | None = 20,
    default_text: str | None = None,
    range_checked: bool = True,
    help: str | None = None,
) -> Decorator:
    """``--episodes N``: episodes per ``per`` (or as ``help`` says, where they are counted
    otherwise)."""
    return count(
        "--episodes",
        help or f"Episodes per {per}.",
        default=default,
        default_text=default_text,
        range_checked=range_checked,
    )


def cap(
    default_text: str = "the preset's (bouncing: 100)", *, range_checked: bool = True
) -> Decorator:
    """``--cap N``: hits per episode at most."""
    return count(
        "--cap", "Hits per episode at most.", default_text=default_text, range_checked=range_checked
    )


def jobs_and_scheduler(default: int = 1, *, range_checked: bool = True) -> Decorator:
    """``--jobs N``, ``--scheduler ADDRESS`` (or ``DASK_SCHEDULER_ADDRESS``) and
    ``--scheduler-timeout SECONDS``: where the episodes are played
    (:func:`.scheduler.dask_executor` reads them)."""
    return together(
        count(
            "--jobs",
            "Worker processes (ignored with --scheduler).",
            default=default,
            range_checked=range_checked,
        ),
        click.option(
            "--scheduler",
            envvar="DASK_SCHEDULER_ADDRESS",
            default=None,
            metavar="ADDRESS",
            help="Play the episodes on the Dask cluster of this scheduler (tcp://HOST:8786; "
            "default: $DASK_SCHEDULER_ADDRESS; '' plays them here).  --jobs is then ignored.  "
            'Needs the dask extra: pip install -e ".[dask]".  Same seed, same results as '
            "--jobs 1, bit for bit.",
        ),
        click.option(
            "--scheduler-timeout",
            type=click.FloatRange(min=0, min_open=True),
            default=DEFAULT_TIMEOUT,
            show_default=True,
            metavar="SECONDS",
            help="How long to try to reach the --scheduler before giving up in one line.",
        ),
    )


def law_or_oracle(verb: str) -> Decorator:
    """The optional ``LAW`` argument and ``--oracle``: ``verb`` one or the other
    (:func:`one_controller` checks that exactly one is given)."""
    return together(
        click.argument("law", required=False, type=click.Path(path_type=Path)),
        oracle(f"{verb} the analytic teacher instead of a law."),
    )


def one_controller(law: Path | None, oracle: bool) -> None:
    """A usage error unless exactly one of ``LAW`` and ``--oracle`` is given."""
    if (law is None) == (not oracle):
        raise click.UsageError("give a LAW file or --oracle (not both)")


def oracle(help: str) -> Decorator:
    """``--oracle``: the analytic teacher as a controller."""
    return click.option("--oracle", is_flag=True, help=help)


allow_robot_mismatch = click.option(
    "--allow-robot-mismatch",
    is_flag=True,
    help="Play a law fitted on another robot than the preset's.",
)

as_json = click.option(
    "--json", "as_json", is_flag=True, help="Print the result as one JSON object."
)

NO_PROGRESS = "No progress bar."
"""``--quiet`` of the commands that print their result anyway."""
SILENT = "Print nothing on success."
"""``--quiet`` of the commands whose only output on success says what they wrote."""


def quiet(help: str = NO_PROGRESS, *, short: bool = False) -> Decorator:
    """``--quiet`` (and ``-q`` with ``short``)."""
    return click.option("--quiet", *(["-q"] if short else []), is_flag=True, help=help)


def force(help: str = "Replace an existing output file.") -> Decorator:
    """``--force``: replace what the output would overwrite (or as ``help`` says)."""
    return click.option("--force", is_flag=True, help=help)


def output(
    help: str, *, default: Path | None = None, optional: bool = False, folder: bool = False
) -> Decorator:
    """``-o, --output PATH``: required unless ``default`` or ``optional``; ``folder``: a
    path click refuses when it names a file."""
    path = click.Path(file_okay=False, path_type=Path) if folder else click.Path(path_type=Path)
    given: dict[str, Any] = {"default": default, "show_default": True}
    if default is None:  # as click's own: no default (required), or None (optional)
        given = {"default": None} if optional else {"required": True}
    return click.option("-o", "--output", type=path, help=help, **given)


class DemosWrite(TypedDict):
    """How to write a demonstrations file: ``--append``, ``--overwrite`` and ``--force``, as
    the keyword arguments of :func:`prioctl.record` and :func:`prioctl.import_log`."""

    append: bool
    overwrite: bool
    force: bool


_demos_options = together(
    output("Demonstrations file to write (HDF5, demos/1)."),
    click.option(
        "--append",
        is_flag=True,
        help="Add to an existing file of the same robot (its other primitives are kept).",
    ),
    click.option(
        "--overwrite",
        is_flag=True,
        help="With --append: replace primitives the file already holds.",
    ),
    force(),
)


def demos_output(f: FC) -> FC:
    """``-o``, ``--append``, ``--overwrite`` and ``--force`` of a demonstrations file; the
    command takes ``output`` and, for the three flags, ``write`` (a :class:`DemosWrite`)."""

    @functools.wraps(f)
    def command(*args: Any, append: bool, overwrite: bool, force: bool, **kwargs: Any) -> Any:
        return f(*args, write=DemosWrite(append=append, overwrite=overwrite, force=force), **kwargs)

    return cast(FC, _demos_options(command))


def primitives(verb: str, source: str) -> Decorator:
    """``--primitive NAME`` (repeatable; parameter ``primitives``): every primitive of the
    ``source`` unless given."""
    return click.option(
        "--primitive",
        "primitives",
        multiple=True,
        metavar="NAME",
        help=_said(f"Primitive to {verb} (repeatable).", f"every primitive of the {source}"),
    )


def recording_seconds(default_text: str, *, range_checked: bool = True) -> Decorator:
    """``--seconds S``: simulated seconds of recording per primitive."""
    kind = click.FloatRange(min=0, min_open=True) if range_checked else float
    return option(
        "--seconds",
        "Simulated seconds of recording per primitive.",
        type=kind,
        default_text=default_text,
    )
