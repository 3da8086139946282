"""``prioctl compare`` / ``prioctl.compare``: controllers played on the same episodes and
compared paired; the hits it reports are those ``eval`` gives each alone; results of other
episodes are refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from tests.test_law_guard import _corrupted

LEVEL, EPISODES, CAP = "harsh", 6, 12


@pytest.fixture(scope="module")
def laws(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A fitted law, and the same law with its top level's θ scaled ×1.5."""
    import prioctl

    tmp = tmp_path_factory.mktemp("compare")
    demos = prioctl.record(tmp / "d.h5", seconds=4.0, progress=False)
    law = prioctl.fit_law(demos, "hit,move,orient", lam=10.0, folds=3)
    a = law.save(tmp / "a.h5")
    scaled = _corrupted(law, 1.5)  # the top level's θ scaled
    return a, scaled.save(tmp / "b.h5")


def test_a_law_against_itself(laws: tuple[Path, Path]) -> None:
    from prioctl.comparing import compare

    a, _ = laws
    res = compare([a, a], level=LEVEL, episodes=EPISODES, cap=CAP)
    (pair,) = res.pairs
    assert pair.diff == 0.0 and pair.ci95 == (0.0, 0.0) and pair.p_value == 1.0
    assert pair.verdict == "no difference detected"
    assert res.results[0].name != res.results[1].name  # told apart in the report
    assert any("no difference detected" in line for line in res.lines())


def test_reported_hits_are_evals_alone(laws: tuple[Path, Path]) -> None:
    """Each controller's hits in the comparison are, bit for bit, those ``evaluate`` gives
    it alone with the same options; the pair's difference is theirs."""
    import numpy as np

    from prioctl.comparing import compare
    from prioctl.evaluation import evaluate

    a, b = laws
    res = compare([a, b], oracle=True, level=LEVEL, episodes=EPISODES, cap=CAP, jobs=2)
    alone = {
        "a.h5": evaluate(a, level=LEVEL, episodes=EPISODES, cap=CAP).hits,
        "b.h5": evaluate(b, level=LEVEL, episodes=EPISODES, cap=CAP).hits,
        "oracle": evaluate(oracle=True, level=LEVEL, episodes=EPISODES, cap=CAP).hits,
    }
    assert {r.name: r.hits for r in res.results} == alone
    assert alone["a.h5"] != alone["b.h5"], "the scaled law played alike: nothing compared"
    ab = next(p for p in res.pairs if (p.a, p.b) == ("a.h5", "b.h5"))
    assert ab.diff == pytest.approx(np.mean(np.subtract(alone["a.h5"], alone["b.h5"])))
    assert res.friedman is not None and set(res.friedman.mean_ranks) == set(alone)
    assert len(res.pairs) == 3 and all(p.p_holm >= p.p_value for p in res.pairs)


def _eval_json(tmp: Path, law: Path, name: str, *extra: str) -> Path:
    from cli.main import cli

    args = ["eval", str(law), "--level", LEVEL, "--episodes", "3", "--cap", "5", "--json"]
    r = CliRunner().invoke(cli, [*args, "--quiet", *extra])
    assert r.exit_code == 0, r.output
    out = tmp / name
    out.write_text(r.output.strip().splitlines()[-1])
    return out


def test_saved_results_compare_without_replaying(laws: tuple[Path, Path], tmp_path) -> None:
    """Two eval --json results are compared as they are; a law given beside them is played
    on their episodes."""
    from cli.main import cli

    a, b = laws
    ja = _eval_json(tmp_path, a, "a.json")
    jb = _eval_json(tmp_path, b, "b.json")
    r = CliRunner().invoke(cli, ["compare", str(ja), str(jb), str(a), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    hits = [c["hits"] for c in d["controllers"]]
    assert hits[0] == json.loads(ja.read_text())["hits"] == hits[2]  # a played again: same
    assert d["level"] == LEVEL and d["cap"] == 5 and len(d["pairs"]) == 3


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (("--seed", "1"), "seed 0 vs 1"),
        (("--cap", "6"), "cap 5 vs 6"),
        (("--level", "rough"), "level harsh vs rough"),
        (("preset_sha256", "0" * 64), "preset"),
    ],
)
def test_results_of_other_episodes_are_refused(
    laws: tuple[Path, Path], tmp_path: Path, extra: tuple[str, str], named: str
) -> None:
    from cli.main import cli

    a, _ = laws
    ja = _eval_json(tmp_path, a, "a.json")
    if extra[0] == "preset_sha256":  # a result of another preset (its digest)
        d = json.loads(ja.read_text())
        d["preset_sha256"] = extra[1]
        jb = tmp_path / "b.json"
        jb.write_text(json.dumps(d))
    else:
        jb = _eval_json(tmp_path, a, "b.json", *extra)
    r = CliRunner().invoke(cli, ["compare", str(ja), str(jb)])
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.output
    assert named in lines[0] and "not played on the same episodes" in lines[0]


def test_bad_input_is_one_line(tmp_path: Path, laws: tuple[Path, Path]) -> None:
    from cli.main import cli

    a, _ = laws
    r = CliRunner().invoke(cli, ["compare", str(a)])
    assert r.exit_code != 0 and "two controllers" in r.output and "Traceback" not in r.output
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    r = CliRunner().invoke(cli, ["compare", str(bad), str(a)])
    assert r.exit_code == 1 and "bad.json" in r.output and len(r.output.strip().splitlines()) == 1


def _saved(tmp: Path, name: str, **changes: object) -> Path:
    """A hand-written eval --json result (no simulation)."""
    d = {"controller": name, "seed": 0, "level": "harsh", "cap": 30,
         "preset_sha256": "ab" * 32, "hits": [30, 12, 30, 5, 22, 30, 8, 30, 17, 1]}  # fmt: skip
    d.update(changes)
    p = tmp / f"{name}.json"
    p.write_text(json.dumps(d))
    return p


def test_two_saved_results_compare_without_simulation(tmp_path: Path) -> None:
    from cli.main import cli

    a = _saved(tmp_path, "a")
    b = _saved(tmp_path, "b", hits=[30, 10, 25, 5, 12, 30, 3, 28, 17, 2])
    r = CliRunner().invoke(cli, ["compare", str(a), str(b), "--json"])
    assert r.exit_code == 0, r.output
    (pair,) = json.loads(r.output)["pairs"]
    assert pair["a"] == "a" and pair["difference"] == pytest.approx((185 - 162) / 10)  # sums
    r = CliRunner().invoke(cli, ["compare", str(a), str(a)])  # the same file twice: two rows
    assert r.exit_code == 0 and "a vs a (2): +0.00 hits" in r.output


@pytest.mark.parametrize(
    ("option", "named"),
    [(("--level", "rough"), "--level rough"), (("--seed", "3"), "--seed 3"),
     (("--episodes", "4"), "--episodes 4"), (("--cap", "20"), "--cap 20")],
)  # fmt: skip
def test_options_that_contradict_saved_results_are_refused(
    tmp_path: Path, option: tuple[str, str], named: str
) -> None:
    from cli.main import cli

    a, b = _saved(tmp_path, "a"), _saved(tmp_path, "b")
    r = CliRunner().invoke(cli, ["compare", str(a), str(b), *option])
    assert r.exit_code == 1 and named in r.output and len(r.output.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("change", "named"),
    [({"hits": [31, 2]}, "episode 0 has 31 hits"), ({"hits": [-1]}, "episode 0 has -1"),
     ({"hits": []}, "non-empty"), ({"hits": [True, 3]}, "whole numbers"),
     ({"seed": "x"}, "not a whole number"), ({"preset_sha256": ""}, "preset_sha256")],
)  # fmt: skip
def test_bad_saved_results_are_one_line(tmp_path: Path, change: dict, named: str) -> None:
    from cli.main import cli

    bad = _saved(tmp_path, "bad", **change)
    r = CliRunner().invoke(cli, ["compare", str(bad), str(_saved(tmp_path, "good"))])
    assert r.exit_code == 1 and named in r.output and "bad.json" in r.output
    assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
