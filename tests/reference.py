"""The reference run: ``prioctl reproduce --quick``'s per-episode hits under the lock.

``tests/data/reference/quick.json`` holds, for every row of the smoke study and every level
and λ-sweep point it played, the hits of each episode, with the episodes per level, each
row's chosen λ and the environment it was made with (``prioctl.environment``).
``tests/test_reproduce.py`` runs a fresh ``--quick`` and compares it with this file
exactly: a change of code, data or lock that moves an episode fails there, naming the rows
and episodes that moved.  A change that moves them on purpose regenerates the reference in
the same commit, with the one command::

    .venv/bin/python tests/reference.py

(about a minute; it runs the same command the test runs and rewrites the file).
"""

from __future__ import annotations

import json
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

REFERENCE = Path(__file__).resolve().parent / "data" / "reference" / "quick.json"
QUICK_ARGS = ("reproduce", "--quick", "--quiet")
"""The command of the reference run (``prioctl`` + these + ``-o FOLDER``)."""
REGENERATE = ".venv/bin/python tests/reference.py"
"""The one command that rewrites :data:`REFERENCE` (said in the test's failure)."""
PINNED = ("mujoco", "numpy", "scipy", "pinocchio", "numba", "scikit-learn", "h5py")
"""The environment's packages whose versions the episodes depend on."""


def row_key(row: dict[str, Any]) -> str:
    return f"{row['row']} ({row['model']})"


def reference_of(report: dict[str, Any]) -> dict[str, Any]:
    """What the reference keeps of a ``reproduce`` report (its ``table.json``)."""
    rows: dict[str, Any] = {}
    for r in report["rows"]:
        rows[row_key(r)] = {
            "lam": r["hyperparameters"].get("lam"),
            "levels": {lv: list(c["hits"]) for lv, c in r["levels"].items()},
            "sweep": {lam: list(c["hits"]) for lam, c in r["sweep"].items()},
        }
    return {
        "command": "prioctl " + " ".join(QUICK_ARGS),
        "regenerate": REGENERATE,
        "environment": report.get("environment", {}),
        "episodes_per_level": report["episodes_per_level"],
        "saturated": report["saturated"],
        "rows": rows,
    }


def moved(ref: dict[str, Any], fresh: dict[str, Any]) -> list[str]:
    """One line per difference between two references: a row or level that is new or
    gone, a chosen λ, or an episode whose hits moved (``row at level, episode k: a → b``)."""
    out: list[str] = []
    for key in ("episodes_per_level", "saturated"):
        if ref.get(key) != fresh.get(key):
            out.append(f"{key.replace('_', ' ')}: {ref.get(key)} → {fresh.get(key)}")
    for key in sorted(set(ref["rows"]) | set(fresh["rows"])):
        a, b = ref["rows"].get(key), fresh["rows"].get(key)
        if a is None or b is None:
            out.append(f"{key}: {'new' if a is None else 'gone'}")
            continue
        if a["lam"] != b["lam"]:
            out.append(f"{key}: λ {a['lam']:g} → {b['lam']:g}")
        for part, what in (("levels", "at"), ("sweep", "at λ")):
            for point in sorted(set(a[part]) | set(b[part])):
                ha, hb = a[part].get(point), b[part].get(point)
                if ha is None or hb is None:
                    out.append(f"{key} {what} {point}: {'new' if ha is None else 'gone'}")
                    continue
                if len(ha) != len(hb):
                    out.append(f"{key} {what} {point}: {len(ha)} → {len(hb)} episodes")
                out += [
                    f"{key} {what} {point}, episode {k}: {x} → {y} hits"
                    for k, (x, y) in enumerate(zip(ha, hb, strict=False))
                    if x != y
                ]
    return out


def environment_differences(ref: dict[str, Any], env: dict[str, str]) -> list[str]:
    """The :data:`PINNED` packages whose versions differ from the reference's."""
    have = ref.get("environment", {})
    return [f"{k} {have.get(k)} → {env.get(k)}" for k in PINNED if have.get(k) != env.get(k)]


def run_quick(folder: Path) -> dict[str, Any]:
    """Run the reference command into ``folder`` and return its report."""
    from click.testing import CliRunner

    from cli.main import cli

    r = CliRunner().invoke(cli, [*QUICK_ARGS, "-o", str(folder)])
    if r.exit_code != 0:
        raise RuntimeError(f"prioctl {' '.join(QUICK_ARGS)} failed: {r.output}")
    report: dict[str, Any] = json.loads((folder / "table.json").read_text(encoding="utf-8"))
    return report


def dumps(ref: dict[str, Any]) -> str:
    """JSON with each hit list on one line (a moved episode is a one-line diff)."""
    text = json.dumps(ref, indent=1, ensure_ascii=False)
    text = re.sub(r"\[\s+([-0-9.,\s]*?)\s+\]", lambda m: f"[{' '.join(m[1].split())}]", text)
    return text + "\n"


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        ref = reference_of(run_quick(Path(tmp) / "results"))
    old = json.loads(REFERENCE.read_text(encoding="utf-8")) if REFERENCE.exists() else None
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    REFERENCE.write_text(dumps(ref), encoding="utf-8")
    changes = moved(old, ref) if old is not None else ["(new reference)"]
    print(f"wrote {REFERENCE}: {len(changes)} change(s)")
    for line in changes[:40]:
        print("  " + line)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
