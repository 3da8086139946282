"""``prioctl reproduce`` (issue 9): the smoke run end to end, its files, the findings
decided from numbers, the comparison rule, the same table for any number of jobs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.study import (
    PAPER_ROWS,
    Cell,
    StudyConfig,
    comparison_level,
    findings,
    reproduce,
)
from tests import reference

OUTPUTS = [
    "table.md", "table.json", "table.csv", "table.png",
    "sweep.png", "sweep.csv", "levels.png", "levels.csv", "demos.h5",
]  # fmt: skip


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    from cli.main import cli

    out = tmp_path_factory.mktemp("repro") / "results"
    r = CliRunner().invoke(cli, [*reference.QUICK_ARGS, "-o", str(out)])
    assert r.exit_code == 0, r.output
    return out, r.output


def test_quick_writes_every_output(quick: tuple[Path, str]) -> None:
    out, text = quick
    for name in OUTPUTS:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert "SMOKE RUN" in text and "SMOKE RUN" in (out / "table.md").read_text()
    assert len(list((out / "laws").glob("*.h5"))) == 14  # 7 linear + 7 kernel rows


def test_pngs_open_and_are_not_one_colour(quick: tuple[Path, str]) -> None:
    import matplotlib.image as mpimg

    out, _ = quick
    for name in ("table.png", "sweep.png", "levels.png"):
        img = mpimg.imread(out / name)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        flat = img.reshape(-1, img.shape[2])
        assert len(np.unique(flat, axis=0)) > 10, f"{name} is (nearly) one colour"


def test_table_json_rows(quick: tuple[Path, str]) -> None:
    out, _ = quick
    rep = json.loads((out / "table.json").read_text())
    linear = [r for r in rep["rows"] if r["model"] == "linear"]
    assert [r["row"] for r in linear] == list(PAPER_ROWS)
    assert [r["row"] for r in rep["rows"] if r["model"] == "oracle"] == ["oracle"]
    cfg = rep["config"]
    for r in rep["rows"]:
        assert len(r["hits"]) == cfg["episodes"]
        assert r["mean"] == pytest.approx(np.mean(r["hits"]))
        assert r["std"] == pytest.approx(np.std(r["hits"]))
        lo, hi = r["ci95"]
        assert min(r["hits"]) <= lo <= r["mean"] <= hi <= max(r["hits"])
        assert r["hyperparameters"]
        if r["model"] != "oracle":
            assert r["hyperparameters"]["rule"] == "joint"
            assert "lam" in r["hyperparameters"]
    assert rep["comparison_level"] in rep["levels"]
    from prioctl.environment import environment, environment_line

    assert rep["environment"] == environment()  # what the table was made with
    assert environment_line(environment()) in (out / "table.md").read_text()
    # the rule: the oracle's own numbers decide the level
    oracle = next(r for r in rep["rows"] if r["row"] == "oracle")
    means = {lv: oracle["levels"][lv]["mean"] for lv in rep["levels"]}
    ladder = [lv for lv in rep["levels"] if lv != "mismatch"]
    assert rep["comparison_level"] == comparison_level(means, ladder, cfg["cap"])
    with open(out / "table.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(rep["rows"])
    with open(out / "sweep.csv", newline="") as fh:
        sweep = list(csv.DictReader(fh))
    assert {r["row"] for r in sweep} == set(PAPER_ROWS)


def test_same_table_for_jobs(tmp_path: Path) -> None:
    from dataclasses import replace

    cfg = StudyConfig.smoke(seconds=2.0, episodes=2)
    a = reproduce(tmp_path / "a", replace(cfg, jobs=1), log=print)
    b = reproduce(tmp_path / "b", replace(cfg, jobs=2), log=print)
    hits = [h for r in a["rows"] for h in r["hits"]]
    assert len(set(hits)) > 1, "every episode alike: the comparison could not fail"
    strip = ("wall_time", "config")
    assert {k: v for k, v in a.items() if k not in strip} == {
        k: v for k, v in b.items() if k not in strip
    }


# -- the reference run -----------------------------------------------------------------------
def _check_environment(ref: dict) -> None:
    """Skip (outside CI, or with PRIOCTL_UNLOCKED=1) where the installed packages the
    episodes depend on are not the reference's: the lock's test says why."""
    import os

    from prioctl.environment import environment

    diff = reference.environment_differences(ref, environment())
    if diff and (os.environ.get("PRIOCTL_UNLOCKED") == "1" or not os.environ.get("CI")):
        pytest.skip("not the reference's environment: " + ", ".join(diff))


def test_quick_equals_the_reference(quick: tuple[Path, str]) -> None:
    """A fresh ``reproduce --quick`` gives exactly the committed per-episode hits."""
    out, _ = quick
    ref = json.loads(reference.REFERENCE.read_text(encoding="utf-8"))
    _check_environment(ref)
    fresh = reference.reference_of(json.loads((out / "table.json").read_text()))
    moved = reference.moved(ref, fresh)
    assert not moved, (
        f"reproduce --quick moved from {reference.REFERENCE.name} in {len(moved)} place(s): "
        + "; ".join(moved[:20])
        + f". If the change is meant, regenerate the reference with `{reference.REGENERATE}` "
        "and commit it with the change."
    )


def test_reference_names_a_moved_episode(quick: tuple[Path, str]) -> None:
    """One episode replayed with another seed: the comparison fails, naming that row,
    level and episode (and nothing else)."""
    from dataclasses import replace

    from prioctl.evaluation import LawBytes, episode_tasks, run_episode_task
    from prioctl.io.laws import load_law

    out, _ = quick
    rep = json.loads((out / "table.json").read_text())
    ref = reference.reference_of(rep)
    row = next(r for r in rep["rows"] if r["row"] == "hit-move-orient" and r["model"] == "linear")
    key = reference.row_key(row)
    path = out / "laws" / "hit-move-orient__linear.h5"
    law = load_law(path)
    level = "extreme"  # a hard rung: few episodes there keep the cap
    _, _, _, tasks = episode_tasks(
        "hit-move-orient",
        law,
        range(len(row["levels"][level]["hits"])),
        preset=None,
        seed=rep["config"]["seed"],
        cap=rep["config"]["cap"],
        level=level,
        allow_robot_mismatch=False,
        keep_trajectory=False,
        law_bytes=LawBytes.of(path.read_bytes()),
    )
    k = 1
    assert run_episode_task(tasks[k]).hits == ref["rows"][key]["levels"][level][k]
    for other in range(1000, 1040):  # another seed for episode k alone
        hits = run_episode_task(replace(tasks[k], seed=other)).hits
        if hits != ref["rows"][key]["levels"][level][k]:
            break
    else:
        pytest.fail("40 other seeds gave the same hits: the test could not move an episode")
    fresh = json.loads(json.dumps(ref))
    fresh["rows"][key]["levels"][level][k] = hits
    moved = reference.moved(ref, fresh)
    was = ref["rows"][key]["levels"][level][k]
    assert moved == [f"{key} at {level}, episode {k}: {was} → {hits} hits"]


# -- the findings, decided from numbers ----------------------------------------------------
def _rows(means: dict[str, list[int]], level: str = "L") -> dict[str, dict[str, Cell]]:
    return {r: {level: Cell(level, means[r])} for r in PAPER_ROWS}


def test_findings_paper_like_numbers() -> None:
    hits = {
        "single": [5, 6, 5, 6],
        "hit-move-orient": [20, 21, 20, 21],
        "hit-orient-move": [15, 16, 15, 16],
        "move-hit-orient": [12, 13, 12, 13],
        "move-orient-hit": [9, 9, 10, 10],
        "orient-hit-move": [8, 8, 7, 7],
        "orient-move-hit": [1, 2, 1, 2],
    }
    f = {x["id"]: x for x in findings(_rows(hits), "L")}
    assert f["best_order"]["holds"] is True and f["best_order"]["ours"] == "hit⪰move⪰orient"
    assert f["hit_on_top"]["holds"] is True
    sw = f["swap_best"]
    assert sw["holds"] is True and sw["separated"] is True
    inv = f["inversions"]
    assert inv["holds"] is True
    beat = f["beat_single"]
    assert beat["ours"] == 5 and beat["worse"] == 1 and beat["holds"] is True
    assert beat["paper"] == 4  # "all but two" (Sect. IV)


def test_findings_ties_are_undecided_not_the_papers_order() -> None:
    hits = {r: [10, 10, 10] for r in PAPER_ROWS}
    hits["move-orient-hit"] = [10, 11, 10]  # best by a hair, tied with the rest
    f = {x["id"]: x for x in findings(_rows(hits), "L")}
    assert f["best_order"]["ours"] == "move⪰orient⪰hit"
    assert f["best_order"]["holds"] is None
    assert f["hit_on_top"]["holds"] is None
    assert f["beat_single"]["ours"] == 0
    assert f["beat_single"]["holds"] is None  # nothing separated: undecided, not False
    sw = f["swap_best"]
    assert sw["holds"] is None  # lower means, but not separated


def test_findings_single_model_beats_enough_orders_to_refute() -> None:
    hits = {r: [20, 21, 20] for r in PAPER_ROWS}
    hits["single"] = [10, 11, 10]
    for r in ("hit-orient-move", "move-hit-orient", "move-orient-hit"):
        hits[r] = [2, 3, 2]  # three orders below the single model, separated
    f = {x["id"]: x for x in findings(_rows(hits), "L")}
    beat = f["beat_single"]
    assert beat["ours"] == 3 and beat["worse"] == 3
    assert beat["holds"] is False  # at most 3 of 6 can beat it: "all but two" fails
    hits["move-orient-hit"] = [10, 11, 10]  # now tied with the single model
    f = {x["id"]: x for x in findings(_rows(hits), "L")}
    assert f["beat_single"]["ours"] == 3 and f["beat_single"]["holds"] is None


def test_findings_swap_that_does_not_lower() -> None:
    hits = {r: [2, 3, 2] for r in PAPER_ROWS}
    hits["hit-move-orient"] = [20, 21, 20]
    hits["move-hit-orient"] = [20, 21, 20]  # a swap of the best that scores the same
    f = {x["id"]: x for x in findings(_rows(hits), "L")}
    assert f["swap_best"]["holds"] is False
    inv = f["inversions"]
    assert inv["holds"] is not True


def test_findings_other_best_order() -> None:
    hits = {r: [3, 3, 4] for r in PAPER_ROWS}
    hits["orient-move-hit"] = [30, 31, 30]
    f = {x["id"]: x for x in findings(_rows(hits), "L")}
    assert f["best_order"]["holds"] is False
    assert f["hit_on_top"]["holds"] is False
    assert "orient" in f["hit_on_top"]["text"]


def test_comparison_rule() -> None:
    ladder = ["a", "b", "c", "d"]
    assert comparison_level({"a": 30, "b": 28, "c": 26, "d": 10}, ladder, 30) == "b"
    assert comparison_level({"a": 30, "b": 20, "c": 28, "d": 10}, ladder, 30) == "c"
    assert comparison_level({"a": 10, "b": 5, "c": 1, "d": 0}, ladder, 30) == "a"


# -- bad input -----------------------------------------------------------------------------
def test_output_that_is_a_file(tmp_path: Path) -> None:
    from cli.main import cli

    f = tmp_path / "results"
    f.write_text("keep")
    r = CliRunner().invoke(cli, ["reproduce", "--quick", "-o", str(f)])
    assert r.exit_code == 1 and "is a file" in r.output and "Traceback" not in r.output
    assert f.read_text() == "keep"


def test_output_that_is_not_writable(tmp_path: Path) -> None:
    import os

    from cli.main import cli

    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:  # as root, permissions do not stop us: /proc takes no new files either
        target = Path("/proc/prioctl-test/out") if os.access(locked, os.W_OK) else locked / "out"
        r = CliRunner().invoke(cli, ["reproduce", "--quick", "-o", str(target)])
        assert r.exit_code == 1 and "not writable" in r.output and "Traceback" not in r.output
        assert len(r.output.strip().splitlines()) == 1
        assert list(locked.iterdir()) == [] and not target.exists()
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("held", ["table.json", "demos.h5"])
def test_previous_study_needs_force(tmp_path: Path, held: str) -> None:
    from cli.main import cli

    (tmp_path / held).write_text("{}")
    r = CliRunner().invoke(cli, ["reproduce", "--quick", "-o", str(tmp_path)])
    assert r.exit_code == 1 and "--force" in r.output and held in r.output
    assert (tmp_path / held).read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == [held]


def test_failed_study_leaves_the_folder_as_it_was(tmp_path: Path, monkeypatch) -> None:
    import prioctl.study as study

    def boom(*a, **k):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(study, "_write", boom)
    out = tmp_path / "res"
    with pytest.raises(RuntimeError):
        reproduce(out, StudyConfig.smoke(kernel=False, seconds=1.0, episodes=1), log=print)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary folder left either
