"""``prioctl reproduce``: the smoke run end to end, its files, the findings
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
    StudyConfig,
    findings,
    reproduce,
)
from tests import reference

OUTPUTS = [
    "table.md", "table.json", "table.csv", "table.png", "survival.png", "ranks.png",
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
    for name in ("table.png", "sweep.png", "levels.png", "survival.png", "ranks.png"):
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
    levels = rep["levels"]
    assert set(rep["ladder"]) < set(levels) and "real" in levels and "mismatch" not in levels
    for r in rep["rows"]:
        assert r["hyperparameters"]
        for lv in levels:  # every row at every level: the per-episode hits are kept
            c = r["levels"][lv]
            assert len(c["hits"]) == c["episodes"] >= 1
            assert all(0 <= h <= cfg["cap"] for h in c["hits"])
            assert c["mean"] == pytest.approx(np.mean(c["hits"]))
            assert c["std"] == pytest.approx(np.std(c["hits"]))
            lo, hi = c["ci95"]
            assert min(c["hits"]) <= lo <= c["mean"] <= hi <= max(c["hits"])
            assert c["at_cap"] == sum(h >= cfg["cap"] for h in c["hits"])
            if r["model"] != "kernel":  # the main rows and the oracle play every block
                assert c["episodes"] == rep["episodes_per_level"][lv]
        if r["model"] != "oracle":
            assert r["hyperparameters"]["rule"] == "joint"
            assert "lam" in r["hyperparameters"]
    # saturated: every main row kept the cap in every episode of the level's first block
    for lv in levels:
        first = [
            r["levels"][lv]["hits"][: cfg["block"]] for r in rep["rows"] if r["model"] != "kernel"
        ]
        full = all(h >= cfg["cap"] for hits in first for h in hits)  # kernel rows: extra
        assert (lv in rep["saturated"]) == full, lv
        if lv not in rep["saturated"]:
            assert rep["episodes_per_level"][lv] >= cfg["episodes"]
    # per level and pooled verdicts, decided by the paired tests
    ids = {"best_order", "hit_on_top", "swap_best", "inversions", "beat_single"}
    for lv in levels:
        assert {f["id"] for f in rep["per_level"][lv]["findings"]} == ids
    assert {f["id"] for f in rep["pooled"]["findings"]} == ids
    assert set(rep["ladder_verdicts"]) == ids
    pooled = rep["pooled"]
    assert pooled["blocks"] == sum(rep["episodes_per_level"][lv] for lv in rep["ladder"])
    md = (out / "table.md").read_text()
    assert md.index("How this table decides") < md.index("| row |")  # the rule first
    for lv in levels:
        assert f"### At {lv}" in md
    assert "Pooled over the ladder" in md and "Mean ranks" in md
    with open(out / "table.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == sum(len(r["levels"]) for r in rep["rows"])
    with open(out / "sweep.csv", newline="") as fh:
        sweep = list(csv.DictReader(fh))
    assert {r["row"] for r in sweep} == set(PAPER_ROWS)
    assert {r["level"] for r in sweep} == {rep["separating_level"]}


def test_same_table_for_jobs(quick: tuple[Path, str], tmp_path: Path) -> None:
    """The smoke run with one worker gives the table of the module's run with two."""
    from cli.main import cli

    r = CliRunner().invoke(cli, [*reference.QUICK_ARGS, "--jobs", "1", "-o", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    a = json.loads((quick[0] / "table.json").read_text(encoding="utf-8"))
    b = json.loads((tmp_path / "b" / "table.json").read_text(encoding="utf-8"))
    assert a["config"]["jobs"] == 2 and b["config"]["jobs"] == 1
    hits = [h for r in a["rows"] for c in r["levels"].values() for h in c["hits"]]
    assert len(set(hits)) > 1, "every episode alike: the comparison could not fail"
    strip = ("wall_time", "config", "phases")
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


# -- the findings, decided by paired tests -------------------------------------------------
def _noisy(base: int, n: int = 12, seed: int = 0) -> list[int]:
    """n episodes around ``base`` hits (the same noise for every row: paired)."""
    rng = np.random.default_rng(seed)
    return [int(base + d) for d in rng.integers(-1, 2, size=n)]


def test_findings_paper_like_numbers() -> None:
    noise = _noisy(0)
    hits = {
        "single": [5 + d for d in noise],
        "hit-move-orient": [20 + d for d in noise],
        "hit-orient-move": [15 + d for d in noise],
        "move-hit-orient": [12 + d for d in noise],
        "move-orient-hit": [9 + d for d in noise],
        "orient-hit-move": [8 + d for d in noise],
        "orient-move-hit": [1 + d for d in noise],
    }
    f = {x["id"]: x for x in findings(hits)}
    assert f["best_order"]["holds"] is True and f["best_order"]["ours"] == "hit⪰move⪰orient"
    assert f["hit_on_top"]["holds"] is True
    sw = f["swap_best"]
    assert sw["holds"] is True and sw["separated"] is True
    assert f["inversions"]["holds"] is True
    beat = f["beat_single"]
    assert beat["ours"] == 5 and beat["worse"] == 1 and beat["holds"] is True
    assert beat["paper"] == 4  # "all but two" (Sect. IV)


def test_findings_overlapping_intervals_can_still_be_separated_paired() -> None:
    """Every row one hit above the single model in every episode, with a spread across
    episodes much larger than that: the marginal intervals overlap, the paired tests
    separate."""
    from prioctl.stats import mean_interval

    base = [2, 30, 7, 18, 11, 25, 4, 14, 29, 9, 21, 16]
    hits = {r: [b + 1 for b in base] for r in PAPER_ROWS}
    hits["single"] = base
    _, hi = mean_interval(base)
    lo1, _ = mean_interval(hits["hit-move-orient"])
    assert lo1 < hi  # overlapping marginal intervals
    f = {x["id"]: x for x in findings(hits)}
    assert f["beat_single"]["ours"] == 6 and f["beat_single"]["holds"] is True


def test_findings_ties_are_undecided_not_the_papers_order() -> None:
    hits = {r: [10] * 12 for r in PAPER_ROWS}
    hits["move-orient-hit"] = [10, 11, *[10] * 10]  # best by a hair, not separated
    f = {x["id"]: x for x in findings(hits)}
    assert f["best_order"]["ours"] == "move⪰orient⪰hit"
    assert f["best_order"]["holds"] is None
    assert "smallest difference" in f["best_order"]["text"]
    assert f["hit_on_top"]["holds"] is None
    assert f["beat_single"]["ours"] == 0
    assert f["beat_single"]["holds"] is None  # nothing separated: undecided, not False
    assert f["swap_best"]["holds"] is None  # lower means, but not separated
    few = {r: h[:4] for r, h in hits.items()}  # 4 episodes: nothing can be separated
    f = {x["id"]: x for x in findings(few)}
    assert "With 4 episodes no difference can be separated" in f["best_order"]["text"]
    assert "at least 10" in f["best_order"]["text"]  # 15 pairs of orders: 2/2^n < 5 %/15


def test_findings_single_model_beats_enough_orders_to_refute() -> None:
    noise = _noisy(0)
    hits = {r: [20 + d for d in noise] for r in PAPER_ROWS}
    hits["single"] = [10 + d for d in noise]
    for r in ("hit-orient-move", "move-hit-orient", "move-orient-hit"):
        hits[r] = [2 + d for d in noise]  # three orders below the single model, separated
    f = {x["id"]: x for x in findings(hits)}
    beat = f["beat_single"]
    assert beat["ours"] == 3 and beat["worse"] == 3
    assert beat["holds"] is False  # at most 3 of 6 can beat it: "all but two" fails
    hits["move-orient-hit"] = list(hits["single"])  # now the same as the single model
    f = {x["id"]: x for x in findings(hits)}
    assert f["beat_single"]["ours"] == 3 and f["beat_single"]["holds"] is None


def test_findings_other_best_order() -> None:
    noise = _noisy(0)
    hits = {r: [3 + d for d in noise] for r in PAPER_ROWS}
    hits["orient-move-hit"] = [30 + d for d in noise]
    f = {x["id"]: x for x in findings(hits)}
    assert f["best_order"]["holds"] is False
    assert f["hit_on_top"]["holds"] is False
    assert "orient" in f["hit_on_top"]["text"]


def test_ladder_verdicts_from_some_rung_on() -> None:
    from prioctl.study import ladder_verdicts

    def fs(holds):
        return [{"id": "x", "holds": holds}]

    per = {"a": fs(None), "b": fs(None), "c": fs(True), "d": fs(True)}
    v = ladder_verdicts(per, ["a", "b", "c", "d"], saturated=["a"])
    assert v["x"].startswith("holds from c on") and "b undecided" in v["x"]
    assert "a saturated" in v["x"]
    v = ladder_verdicts({"a": fs(True), "b": fs(True)}, ["a", "b"], saturated=[])
    assert v["x"] == "holds at every rung that is not saturated"
    v = ladder_verdicts({"a": fs(None), "b": fs(None)}, ["a", "b"], saturated=["a", "b"])
    assert v["x"].startswith("every rung is saturated")


def test_allocation_spends_saved_episodes_where_rows_differ() -> None:
    """Saturated levels stop after their first block; the others get the floor, then
    blocks round robin within the budget, up to the maximum."""
    from prioctl.study import allocate

    cfg = StudyConfig(block=5, episodes=20, max_episodes=30, budget=70)
    calls = []

    def play(lv: str, first: int, n: int) -> bool:
        calls.append((lv, first, n))
        return lv in ("easy", "mid")  # these two keep the cap in their first block

    a = allocate(["easy", "mid", "hard", "harder"], cfg, play)
    assert a.saturated == ["easy", "mid"]
    assert a.played["easy"] == a.played["mid"] == 5
    assert a.played["hard"] >= 20 and a.played["harder"] >= 20
    assert sum(a.played.values()) <= max(cfg.budget, 5 * 4 + 15 * 2)
    assert max(a.played.values()) <= cfg.max_episodes
    # blocks of a level are contiguous: episode k of a level is played once
    for lv in a.played:
        starts = [f for (lv2, f, n) in calls if lv2 == lv]
        sizes = [n for (lv2, f, n) in calls if lv2 == lv]
        assert starts == list(np.cumsum([0, *sizes[:-1]]))
    # the budget goes to the open levels once the floor is met: 70 - 20 - 30 = 20 more
    assert a.played["hard"] + a.played["harder"] == 60
    a = allocate(["x"], StudyConfig(block=5, episodes=5, max_episodes=60, budget=1000), play)
    assert a.played["x"] == 60  # up to the maximum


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
