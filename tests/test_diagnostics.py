"""Task-space diagnostics: J_j u + J̇_j q̇ against every task's desired ẍ_j,
computed by hand from the Jacobians and compared with what ``fit`` stores and prints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from prioctl.io.laws import load_law
from prioctl.laws.diagnostics import task_space_errors
from prioctl.laws.fit import fit_law
from prioctl.preset import Preset
from prioctl.robot import Robot
from prioctl.tasks import SiteQuantities
from prioctl_cli.main import cli
from tests.synthetic import teacher_samples, write_synthetic_demos


def _by_hand(law, preset: Preset, robot: Robot, s: dict[str, np.ndarray], name: str):  # type: ignore[no-untyped-def]
    """Σ over samples of ‖J u + J̇q̇ − ẍ‖² for task ``name``, one state at a time through
    ``control()`` and the NumPy site quantities (not the compiled TaskStack path)."""
    task = preset.primitive(name).task
    total = 0.0
    for t in range(s["q"].shape[0]):
        q, qd = s["q"][t], s["qd"][t]
        u = law.control(q, qd, {k: s[f"xdd:{k}"][t] for k in law.primitives})
        st = task.evaluate(SiteQuantities.from_kinematics(robot.site_kinematics(q, qd)))
        r = st.jacobian @ u + st.drift - s[f"xdd:{name}"][t]
        total += float(r @ r)
    return total


@pytest.fixture(scope="module")
def single_task(tmp_path_factory: pytest.TempPathFactory, preset: Preset, robot: Robot):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(7)
    s = teacher_samples(
        preset, robot, "orient", 400, rng, offset=np.zeros(robot.nv), sigma=0.5, spread=0.06
    )
    path = write_synthetic_demos(
        tmp_path_factory.mktemp("diag") / "orient.h5", preset, {"orient": s}, n_variants=4
    )
    return path, s


def test_task_space_error_equals_the_one_computed_by_hand_from_the_jacobians(
    single_task, preset: Preset, robot: Robot
) -> None:
    path, s = single_task
    law = fit_law(path, "orient", lam=0.1, alpha=3.0, folds=2)
    e = task_space_errors(law, path, robot=robot)
    n, m = s["q"].shape[0], 2
    rms = np.sqrt(_by_hand(law, preset, robot, s, "orient") / (n * m))
    ref = np.sqrt(np.mean(s["xdd:orient"] ** 2))
    assert e.absolute.shape == (1, 1)
    np.testing.assert_allclose(e.absolute[0, 0], rms, rtol=1e-9)
    np.testing.assert_allclose(e.xdd_rms[0], ref, rtol=1e-12)
    np.testing.assert_allclose(e.relative[0, 0], rms / ref, rtol=1e-9)
    assert 0 < e.relative[0, 0] < 1.0  # the law does the task (not perfectly)


def test_held_out_diagnostics_are_the_fold_laws_errors_on_their_held_out_variants(
    single_task, tmp_path: Path, preset: Preset, robot: Robot
) -> None:
    """The stored diagnostics: each variant predicted by the law fitted without it (variant
    index mod k), pooled; repeated here with one law fitted per fold on its own file."""
    path, s = single_task
    k = 2
    law = fit_law(path, "orient", lam=0.1, alpha=3.0, folds=k)
    n = s["q"].shape[0]
    variant = np.searchsorted(np.linspace(0, n, 5).astype(int)[1:], np.arange(n), side="right")
    total = 0.0
    for f in range(k):
        keep = variant % k != f
        train = {key: v[keep] for key, v in s.items()}
        test = {key: v[~keep] for key, v in s.items()}
        fold_path = write_synthetic_demos(
            tmp_path / f"fold{f}.h5", preset, {"orient": train}, n_variants=2
        )
        with pytest.warns(RuntimeWarning):  # 2 variants: its own diagnostics have 1 fold
            fold_law = fit_law(fold_path, "orient", lam=0.1, alpha=3.0, folds=3)
        total += _by_hand(fold_law, preset, robot, test, "orient")
    rms = np.sqrt(total / (n * 2))
    diag = law.meta["diagnostics"]
    np.testing.assert_allclose(diag.absolute[0, 0], rms, rtol=1e-8)
    np.testing.assert_allclose(
        diag.relative[0, 0], rms / np.sqrt(np.mean(s["xdd:orient"] ** 2)), rtol=1e-8
    )
    assert diag.samples.tolist() == [n]


def test_diagnostics_are_stored_printed_and_inspected(
    single_task, tmp_path: Path, robot: Robot
) -> None:
    path, _ = single_task
    out = tmp_path / "law.h5"
    res = CliRunner().invoke(
        cli, ["fit", str(path), "--order", "orient", "--folds", "2", "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    law = load_law(out)
    diag = law.meta["diagnostics"]
    assert law.meta["rule"] == "joint" and law.meta["scaling"] == "shared"
    assert f"mean {diag.mean:.3f}" in res.output
    sel = law.meta["selection"]
    # the default rule: λ at the minimum of the held-out joint-space error
    assert law.meta["lam"] == sel["lam_grid"][int(np.argmin(sel["joint_error"][0]))]
    np.testing.assert_allclose(sel["cv_error"], sel["joint_error"])
    res = CliRunner().invoke(cli, ["inspect", str(out)])
    assert res.exit_code == 0 and f"mean {diag.mean:.3f}" in res.output
    assert "data \\ task" in res.output


@pytest.mark.parametrize("rule", ["task", "task-priority", "joint"])
def test_each_rule_picks_the_minimum_of_its_own_held_out_grid(tmp_path: Path, rule: str) -> None:
    from prioctl.recorder import record

    demos = record(tmp_path / "d.h5", seconds=2.0, seed=3, progress=False)
    law = fit_law(demos, "hit,move,orient", rule=rule, lam_grid=[1e-2, 1.0, 1e2, 1e4], folds=2)
    sel = law.meta["selection"]
    grid = {"task": "task_error", "task-priority": "task_priority_error", "joint": "joint_error"}
    chosen = sel["lam_grid"][int(np.argmin(sel[grid[rule]][0]))]
    assert law.meta["lam"] == chosen and law.meta["rule"] == rule
    d = law.meta["diagnostics"]
    # the stored grid at the chosen λ is the stored diagnostics of the law
    i = sel["lam_grid"].index(chosen)
    assert sel["task_error"][0][i] == pytest.approx(d.mean, rel=1e-12)
    assert sel["joint_error"][0][i] == pytest.approx(d.joint_mean, rel=1e-12)
    w = np.array([3.0, 2.0, 1.0])
    assert d.priority_weighted == pytest.approx(float(np.mean(d.relative @ w) / w.sum()))
