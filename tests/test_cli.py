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


def test_inspect_summarizes_demos_and_laws(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from prioctl.laws.fit import fit_law
    from prioctl.recorder import record

    demos = tmp_path / "d.h5"
    record(demos, seconds=0.2, seed=4, progress=False)
    res = CliRunner().invoke(cli, ["inspect", str(demos)])
    assert res.exit_code == 0, res.output
    assert "100 samples" in res.output and "seed 4" in res.output
    assert "priority hit > move > orient" in res.output
    law = fit_law(demos, "orient,hit,move", lam=1.0).save(tmp_path / "law.h5")
    res = CliRunner().invoke(cli, ["inspect", str(law)])
    assert res.exit_code == 0, res.output
    assert "orient ⪰ hit ⪰ move" in res.output and "lam 1" in res.output
    res = CliRunner().invoke(cli, ["inspect", str(tmp_path / "none.h5")])
    assert res.exit_code == 1 and "does not exist" in res.output
