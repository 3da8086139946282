"""Every command of ``prioctl`` takes the options it took: the same names, spelled the same.

``tests/data/cli_options.json`` holds, for ``prioctl`` and each of its commands and
subcommands, the options of its ``--help``: one entry per option with all its spellings
(``-o, --output``; a flag pair as ``--x / --no-x``).  A change that adds, removes or renames
an option on purpose rewrites the list in the same commit, with the one command::

    .venv/bin/python tests/test_cli_options.py
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path

import click
from click.testing import CliRunner

LIST = Path(__file__).resolve().parent / "data" / "cli_options.json"
REGENERATE = ".venv/bin/python tests/test_cli_options.py"


def _contexts(
    cmd: click.Command, path: tuple[str, ...], parent: click.Context | None = None
) -> Iterator[tuple[str, click.Context]]:
    """``("prioctl robot check", its context)`` for the group and every command below it;
    each context a child of its group's, as in a run (``-h`` comes from the group's
    settings)."""
    ctx = click.Context(cmd, info_name=path[-1], parent=parent, **cmd.context_settings)
    yield " ".join(path), ctx
    if isinstance(cmd, click.Group):
        for name in sorted(cmd.commands):
            yield from _contexts(cmd.commands[name], (*path, name), ctx)


def _spellings(opt: click.Option) -> str:
    """``-o, --output``, or ``--x / --no-x`` for a flag pair."""

    def spell(names: list[str]) -> str:
        return ", ".join(sorted(names, key=lambda n: (n.startswith("--"), n)))

    return (
        f"{spell(opt.opts)} / {spell(opt.secondary_opts)}"
        if opt.secondary_opts
        else spell(opt.opts)
    )


def _help_option(ctx: click.Context) -> list[str]:
    """The help option's spellings in a run of the command (``-h, --help``).  Not
    ``get_params``' own: click keeps the first help option it made for a command, and a
    test that invoked the command alone (``test_validate``) left one without ``-h``."""
    cmd = ctx.command
    names = cmd.get_help_option_names(ctx) if cmd.add_help_option else []
    return [_spellings(click.Option(sorted(names), is_flag=True))] if names else []


def option_names() -> dict[str, list[str]]:
    """Every command's options as in its ``--help`` (the help option included)."""
    from prioctl_cli.main import cli

    out: dict[str, list[str]] = {}
    for path, ctx in _contexts(cli, ("prioctl",)):
        opts = [p for p in ctx.command.params if isinstance(p, click.Option) and not p.hidden]
        out[path] = sorted([*(_spellings(o) for o in opts), *_help_option(ctx)])
    return out


def differences(want: dict[str, list[str]], have: dict[str, list[str]]) -> list[str]:
    """One line per command whose options differ (or that is new or gone)."""
    out = [f"{path}: the command is gone" for path in sorted(set(want) - set(have))]
    out += [f"{path}: a new command, not in the list" for path in sorted(set(have) - set(want))]
    for path in sorted(set(want) & set(have)):
        gone, new = set(want[path]) - set(have[path]), set(have[path]) - set(want[path])
        if gone:
            out.append(f"{path}: options gone: {'; '.join(sorted(gone))}")
        if new:
            out.append(f"{path}: new options: {'; '.join(sorted(new))}")
    return out


def test_every_command_lists_the_options_of_the_checked_in_list() -> None:
    problems = differences(json.loads(LIST.read_text()), option_names())
    assert not problems, (
        "\n".join(problems) + f"\n(on purpose? rewrite {LIST.name} with: {REGENERATE})"
    )


def test_a_renamed_option_or_a_lost_short_spelling_is_a_difference() -> None:
    @click.command()
    @click.option("-o", "--output")
    @click.option("--color/--no-color")
    def cmd() -> None: ...

    ctx = click.Context(cmd, info_name="cmd")
    opts = [p for p in cmd.params if isinstance(p, click.Option)]
    have = {"cmd": sorted([*(_spellings(p) for p in opts), *_help_option(ctx)])}
    assert have == {"cmd": ["--color / --no-color", "--help", "-o, --output"]}
    assert differences(have, have) == []
    lost_short = {"cmd": ["--color / --no-color", "--help", "--output"]}
    assert differences(lost_short, have) == [
        "cmd: options gone: --output",
        "cmd: new options: -o, --output",
    ]
    assert differences({**have, "gone": []}, have) == ["gone: the command is gone"]


def test_the_help_option_is_the_one_of_a_run_whatever_ran_before() -> None:
    """A command invoked alone first (no ``-h`` from the group) does not change the list."""
    from prioctl_cli.files import validate

    CliRunner().invoke(validate, ["--help"])
    assert "-h, --help" in option_names()["prioctl validate"]


def test_the_list_covers_every_command_and_the_options_shared_by_many() -> None:
    """The list is not empty or stale in shape: the group, a subcommand, the common options."""
    want = json.loads(LIST.read_text())
    assert {"prioctl", "prioctl robot", "prioctl robot check", "prioctl eval"} <= set(want)
    assert all("-h, --help" in opts for opts in want.values())
    assert "--version" in want["prioctl"]
    assert "-o, --output" in want["prioctl fit"] and "-q, --quiet" in want["prioctl validate"]


def test_the_level_and_cap_help_name_the_bouncing_presets_levels_and_cap() -> None:
    """``--level`` and ``--cap`` say bouncing's levels and cap in words: they are its own."""
    from prioctl.preset import load_preset
    from prioctl_cli.main import cli

    ev = load_preset("bouncing").evaluation
    for name in ("eval", "render", "search", "compare"):
        helps = {p.name: p.help or "" for p in cli.commands[name].params}
        assert f"(bouncing: {', '.join(ev.levels)};" in helps["level"], name
        assert f"(bouncing: {ev.cap})" in helps["cap"] or name == "compare", name
        assert f"(bouncing: {ev.default_level})" in helps["level"] or name == "compare", name


if __name__ == "__main__":
    LIST.write_text(json.dumps(option_names(), indent=2, ensure_ascii=False) + "\n")
    print(f"wrote {LIST}", file=sys.stderr)
