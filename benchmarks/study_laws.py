"""The study behind the defaults: which feature scaling, which selection rule, which level
of difficulty to compare laws at, and how the seven laws of Table I do there.

Closed loop throughout: hits over seeded episodes (common random numbers: episode k of a
level is the same for every row), with 95 % bootstrap intervals; the held-out task-space
error of each law (the number ``fit`` stores) is printed beside, as a diagnostic.

Parts (each a table in the report):

0. the oracle at every level; the comparison level is chosen by a rule that does not look at
   the learned laws: the hardest level of the preset's ladder at which the oracle keeps at
   least 90 % of the cap.
1. a λ grid at ``calm`` (linear laws, and ``linear+rbf`` kernel laws), the default scaling.
2. the selection rules: λ chosen by each rule (``task``, ``task-priority``, ``joint``) from
   one held-out sweep per law, evaluated at the comparison level.
3. the feature scalings (``whitened``, ``shared``, ``per-level``, ``none``), λ by the default
   rule, at the comparison level.
4. the default laws (linear and kernel) at every level.

Run: ``python benchmarks/study_laws.py`` (about 1.5 h on 2 cores; ``--quick`` for a smoke run
of a few minutes).  Results are cached in ``--out`` (``study.json``), so a rerun only plays
what is missing; ``--report`` writes the Markdown tables (``docs/study.md`` holds the last).
"""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing as mp
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

PRIMS = ("hit", "move", "orient")
ORDERS = [",".join(p) for p in itertools.permutations(PRIMS)]
ROWS = ["single", *ORDERS]
LAM_GRID = (1e-4, 1e-2, 1.0, 1e2, 1e3, 1e4)
RULES = ("task", "task-priority", "joint")
SCALINGS = ("whitened", "shared", "per-level", "none")
KERNEL = {"model": "kernel", "kernel": "linear+rbf", "max_support": 2000}


class Pool:
    """One process pool for the whole study (workers keep their episode machinery)."""

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self.pool = (
            ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) if jobs > 1 else None
        )

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        if self.pool is None:
            return [fn(x) for x in items]
        return list(self.pool.map(fn, items))


def commands_stamp(path: str) -> str:
    """A hash of what decides a law's commands (its arrays), not of its metadata: the law
    chosen by 'auto' and the same law refitted at the chosen λ play once.  (Episodes are
    played on the shipped preset, so the preset a law embeds does not enter.)"""
    import hashlib

    import h5py

    h = hashlib.sha256()
    with h5py.File(path, "r") as f:
        levels = sorted(f["levels"], key=lambda k: int(f["levels"][k].attrs["priority"]))
        for key in levels:
            g = f["levels"][key]
            for name in ("scaler_mean", "scaler_scale", "theta", "support", "dual_coef"):
                if name in g:
                    h.update(np.ascontiguousarray(g[name][()]).tobytes())
            if "scaler_whitening" in g:
                h.update(np.ascontiguousarray(g["scaler_whitening"][()]).tobytes())
    return h.hexdigest()[:16]


def level_stamp(name: str) -> str:
    """A hash of what a level of the shipped preset does (its description aside), so that a
    changed level is played again."""
    import dataclasses
    import hashlib

    from prioctl.preset import load_preset

    lvl = load_preset("bouncing").evaluation.level(name)
    fields = {k: v for k, v in dataclasses.asdict(lvl).items() if k not in ("name", "description")}
    return hashlib.sha256(repr(sorted(fields.items())).encode()).hexdigest()[:10]


def short(row: str) -> str:
    if row == "single":
        return "single"
    return "⪰".join(x[0] for x in row.split(","))


class Study:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.out = Path(args.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.cache_path = self.out / "study.json"
        self.cache: dict[str, Any] = (
            json.loads(self.cache_path.read_text()) if self.cache_path.exists() else {}
        )
        self.pool = Pool(args.jobs)
        self.t0 = time.time()

    def log(self, msg: str) -> None:
        print(f"[{time.time() - self.t0:7.0f} s] {msg}", file=sys.stderr, flush=True)

    def save(self) -> None:
        tmp = self.cache_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.cache, indent=1))
        tmp.replace(self.cache_path)

    # -- data, laws, episodes ---------------------------------------------------------------
    def demos(self) -> Path:
        import prioctl

        if self.args.demos:
            return Path(self.args.demos)
        path = self.out / "demos.h5"
        if not path.exists():
            self.log(f"recording {self.args.seconds:g} s per primitive (seed 0) → {path}")
            prioctl.record(path, seconds=self.args.seconds, seed=0, progress=False)
        return path

    def law(self, row: str, **settings: Any) -> tuple[Path, dict[str, Any]]:
        """The law file of a row with some fit settings (fitted once, kept in --out)."""
        from prioctl.io.laws import load_law
        from prioctl.laws.fit import fit_law
        from prioctl.laws.settings import FitSettings

        default = FitSettings()
        settings = {"scaling": default.scaling, **settings}
        if "lam" not in settings:  # the rule matters only when λ is chosen
            settings = {"rule": default.rule, **settings}
        # files fitted before the default became "shared" carry no scaling in their names
        named = {k: v for k, v in settings.items() if not (k == "scaling" and v == "whitened")}
        tag = "_".join(f"{k}-{v}" for k, v in sorted(named.items()))
        name = f"{row.replace(',', '-')}__{tag or 'default'}.h5".replace("+", "p")
        path = self.out / "laws" / name
        key = f"law:{name}"
        if path.exists() and key in self.cache:
            return path, self.cache[key]
        path.parent.mkdir(exist_ok=True)
        t = time.time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            law = fit_law(
                self.demos(),
                "hit,move,orient" if row == "single" else row,
                single=row == "single",
                progress=False,
                **settings,
            )
        law.save(path)
        d = load_law(path).meta
        diag = d["diagnostics"]
        info = {
            "lam": float(d["lam"]),
            "task_error": diag.mean,
            "task_priority_error": diag.priority_weighted,
            "joint_error": diag.joint_mean,
            "fit_seconds": time.time() - t,
        }
        sel = d.get("selection") or {}
        for k in ("lam_grid", "task_error", "task_priority_error", "joint_error"):
            if k in sel:
                info[f"grid_{k}"] = np.asarray(sel[k]).tolist()
        self.cache[key] = info
        self.save()
        self.log(f"fitted {short(row)} {tag}: lam {info['lam']:g} task {diag.mean:.3f}")
        return path, info

    def hits(self, controller: str, level: str) -> dict[str, Any]:
        """Evaluate a law file (or 'oracle') at a level: cached by file content and level."""
        from prioctl.evaluation import evaluate

        a = self.args
        stamp = controller if controller == "oracle" else commands_stamp(controller)
        key = f"eval:{stamp}:{level}:{level_stamp(level)}:{a.episodes}:{a.seed}:{a.cap}"
        if key in self.cache:
            return dict(self.cache[key])
        t = time.time()
        res = evaluate(
            None if controller == "oracle" else controller,
            oracle=controller == "oracle",
            preset="bouncing",  # the shipped levels, whatever the law's recording embedded
            episodes=a.episodes,
            seed=a.seed,
            cap=a.cap,
            level=level,
            executor=self.pool,
            progress=False,
        )
        lo, hi = res.interval()
        out = {
            "hits": res.hits,
            "mean": res.mean,
            "std": res.std,
            "ci95": [lo, hi],
            "reasons": res.to_dict()["end_reason_counts"],
            "closed_loop_task_error": res.task_error().get("mean", float("nan")),
        }
        self.cache[key] = out
        self.save()
        name = "oracle" if controller == "oracle" else Path(controller).stem
        self.log(f"{name} @ {level}: {res.mean:.1f} [{lo:.1f}, {hi:.1f}] ({time.time() - t:.0f} s)")
        return out

    # -- the parts --------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        from prioctl.preset import load_preset

        a = self.args
        ev = load_preset("bouncing").evaluation
        levels = [*ev.ladder, *(n for n in ev.levels if n not in ev.ladder)]
        from prioctl.laws.settings import FitSettings

        report: dict[str, Any] = {
            "episodes": a.episodes,
            "cap": a.cap,
            "seed": a.seed,
            "scaling": FitSettings().scaling,
            "rule": FitSettings().rule,
        }
        oracle = {lv: self.hits("oracle", lv) for lv in levels}
        report["oracle"] = oracle
        keep = [lv for lv in ev.ladder if oracle[lv]["mean"] >= 0.9 * a.cap]
        comp = keep[-1] if keep else ev.ladder[0]
        report["comparison_level"] = comp
        report["levels"] = levels
        self.log(f"comparison level: {comp}")

        # 1. λ grid at calm
        grid: dict[str, Any] = {}
        for model, extra in (("linear", {}), ("kernel", KERNEL)):
            for lam in LAM_GRID if not a.quick else (1e-2, 1e3):
                for row in ROWS:
                    path, info = self.law(row, lam=lam, **extra)
                    grid[f"{model}:{row}:{lam:g}"] = {**info, **self.hits(str(path), "calm")}
        report["lam_grid"] = grid

        # 2. the selection rules (λ from the grid of one held-out sweep per law; the sweep
        # holds every rule's held-out error, so one auto fit per law serves all rules)
        rules: dict[str, Any] = {}
        for model, extra in (("linear", {}), ("kernel", KERNEL)):
            for row in ROWS:
                _, info = self.law(row, **extra)
                lams = info["grid_lam_grid"]
                for rule in RULES:
                    key = {"task": "task_error", "task-priority": "task_priority_error"}.get(
                        rule, "joint_error"
                    )
                    scores = np.asarray(info[f"grid_{key}"])[0]
                    lam = float(lams[int(np.argmin(scores))])
                    path, li = self.law(row, lam=lam, **extra)
                    rules[f"{model}:{rule}:{row}"] = {
                        **li,
                        "rule": rule,
                        **self.hits(str(path), comp),
                    }
        report["rules"] = rules
        _, ks = self.law("single", **KERNEL)
        report["kernel_single_grid"] = {
            "lam": ks["grid_lam_grid"],
            "task": ks["grid_task_error"][0],
            "joint": ks["grid_joint_error"][0],
        }

        # 3. scalings (λ by the default rule), at the comparison level and the next rung
        harder = ev.ladder[min(ev.ladder.index(comp) + 1, len(ev.ladder) - 1)]
        report["harder_level"] = harder
        scal: dict[str, Any] = {}
        for scaling in SCALINGS:
            for row in ROWS:
                path, info = self.law(row, scaling=scaling)
                for lv in (comp, harder):
                    scal[f"{scaling}:{row}:{lv}"] = {**info, **self.hits(str(path), lv)}
        report["scalings"] = scal

        # 4. the default laws at every level
        lv_table: dict[str, Any] = {}
        for model, extra in (("linear", {}), ("kernel", KERNEL)):
            for row in ROWS:
                path, info = self.law(row, **extra)
                for lv in levels:
                    lv_table[f"{model}:{row}:{lv}"] = {**info, **self.hits(str(path), lv)}
        report["by_level"] = lv_table
        return report


# -- the report ---------------------------------------------------------------------------------
def cell(r: dict[str, Any]) -> str:
    lo, hi = r["ci95"]
    return f"{r['mean']:.1f} [{lo:.0f}, {hi:.0f}]"


def cell_cl(r: dict[str, Any]) -> str:
    """Hits with the closed-loop task-space error."""
    return f"{cell(r)} · {r.get('closed_loop_task_error', float('nan')):.2f}"


def table(head: Sequence[str], rows: Iterable[Sequence[str]], first: str = "law") -> list[str]:
    """A Markdown table: the header ``first`` and ``head``, its rule, then a line a row (each
    row its name, then its cells)."""
    lines = ["| " + " | ".join([first, *head]) + " |"]
    lines.append("| " + " | ".join("---" for _ in range(len(head) + 1)) + " |")
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def law_rows(cells: Callable[[str], Sequence[str]]) -> list[list[str]]:
    """One row a law of Table I: its short name, then ``cells(row)``."""
    return [[short(row), *cells(row)] for row in ROWS]


def markdown(rep: dict[str, Any]) -> str:
    eps, cap, comp = rep["episodes"], rep["cap"], rep["comparison_level"]
    levels = rep["levels"]
    oracle = [cell(rep["oracle"][lv]) for lv in levels]
    lines = [
        "<!-- written by benchmarks/study_laws.py --report; do not edit by hand -->",
        f"Hits: mean over {eps} episodes (cap {cap}, seed {rep['seed']}) with a 95 % "
        "bootstrap interval; task: the law's held-out task-space error (diagnostic).",
        "",
        "### The oracle at every level",
        "",
        *table(levels, [["oracle", *oracle]], first="level"),
        "",
        f"Comparison level (the hardest of the ladder where the oracle keeps ≥ 90 % of the cap): "
        f"**{comp}**.",
        "",
    ]
    for model in ("linear", "kernel"):
        lams = sorted({float(k.split(":")[2]) for k in rep["lam_grid"] if k.startswith(model)})

        def grid(row: str, model: str = model, lams: list[float] = lams) -> list[str]:
            rs = [rep["lam_grid"][f"{model}:{row}:{x:g}"] for x in lams]
            return [f"{r['mean']:.1f} (task {r['task_error']:.2f})" for r in rs]

        lines += [
            f"### λ grid at calm, {model} laws (scaling {rep['scaling']})",
            "",
            *table([f"λ={x:g}" for x in lams], law_rows(grid)),
            "",
        ]
    for model in ("linear", "kernel"):

        def rules(row: str, model: str = model) -> list[str]:
            rs = [rep["rules"][f"{model}:{rule}:{row}"] for rule in RULES]
            return [f"{r['lam']:g}, {cell(r)}" for r in rs]

        got = {
            rule: [rep["rules"][f"{model}:{rule}:{row}"]["mean"] for row in ROWS] for rule in RULES
        }
        mean_row = [f"{np.mean(got[r]):.1f} ({min(got[r]):.1f})" for r in RULES]
        lines += [
            f"### Selection rules at {comp} ({model} laws, scaling {rep['scaling']}): "
            "λ each rule chooses",
            "",
            *table(
                [f"{r}: λ, hits" for r in RULES],
                [*law_rows(rules), ["mean (min) over the 7 laws", *mean_row]],
            ),
            "",
        ]
    ks = rep.get("kernel_single_grid")
    if ks:
        lines += [
            "### Held-out errors of the kernel single model over the λ grid",
            "",
            *table(
                [f"{x:g}" for x in ks["lam"]],
                [[name, *(f"{x:.3f}" for x in ks[name])] for name in ("task", "joint")],
                first="λ",
            ),
            "",
        ]
    for lv in (comp, rep["harder_level"]):

        def scalings(row: str, lv: str = lv) -> list[str]:
            rs = [rep["scalings"][f"{sc}:{row}:{lv}"] for sc in SCALINGS]
            return [f"{cell_cl(r)} ({r['task_error']:.2f}, λ {r['lam']:g})" for r in rs]

        sm = {
            sc: np.mean([rep["scalings"][f"{sc}:{row}:{lv}"]["mean"] for row in ROWS])
            for sc in SCALINGS
        }
        mean_row = [f"{sm[s_]:.1f}" for s_ in SCALINGS]
        lines += [
            "",
            f"### Feature scalings at {lv} (linear, λ by the default rule)",
            "",
            "Cells: hits [95 % interval] · closed-loop task-space error (held-out task-space "
            "error, λ).",
            "",
            *table(SCALINGS, [*law_rows(scalings), ["mean over the 7 laws", *mean_row]]),
        ]
    for model in ("linear", "kernel"):

        def by_level(row: str, model: str = model) -> list[str]:
            r0 = rep["by_level"][f"{model}:{row}:{levels[0]}"]
            cells = [cell_cl(rep["by_level"][f"{model}:{row}:{lv}"]) for lv in levels]
            return [f"{r0['task_error']:.3f}", *cells]

        lines += [
            "",
            f"### The default {model} laws at every level",
            "",
            "Cells: hits [95 % interval] · closed-loop task-space error of the commands.",
            "",
            *table(["held-out task", *levels], [["oracle", "0", *oracle], *law_rows(by_level)]),
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demos", help="demonstrations to fit (default: record 30 s, seed 0)")
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--cap", type=int, default=100)
    p.add_argument("--seed", type=int, default=1000, help="seed of the episodes")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default="results/study", help="folder of laws, cache, report")
    p.add_argument("--report", default=None, help="also write the Markdown tables here")
    p.add_argument("--quick", action="store_true", help="a smoke run: 3 episodes, cap 20")
    args = p.parse_args()
    if args.quick:
        args.episodes, args.cap = 3, 20
        args.out = args.out + "-quick"
    study = Study(args)
    rep = study.run()
    text = markdown(rep)
    (Path(args.out) / "study.md").write_text(text)
    if args.report:
        Path(args.report).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
