"""The CLI's robot check prints the model summary and the agreement figures."""

from __future__ import annotations

import re

from click.testing import CliRunner

import prioctl
from prioctl_cli.main import cli


def test_version_is_the_package_version() -> None:
    res = CliRunner().invoke(cli, ["--version"])
    assert res.exit_code == 0
    assert prioctl.__version__ in res.output


def test_help_lists_the_robot_command() -> None:
    res = CliRunner().invoke(cli, ["--help"])
    assert res.exit_code == 0 and "robot" in res.output


def test_robot_check_reports_agreement_below_1e_8() -> None:
    res = CliRunner().invoke(cli, ["robot", "check", "--samples", "10"])
    assert res.exit_code == 0, res.output
    figures = [float(x) for x in re.findall(r"max \|d\|(?:/max\|M\|)? ([0-9.e+-]+)", res.output)]
    assert len(figures) == 4
    assert all(0 < f < 1e-8 for f in figures)
    assert "racket_centre" in res.output and "j7" in res.output
