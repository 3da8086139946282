"""The documentation: the file-format tables generated from the schemas agree
with real files, the worked examples run and assert what their pages claim, and every page
of the site is in its navigation."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path
from types import ModuleType

import h5py
import pytest

from prioctl.io.layout import load_layout
from prioctl.io.layout_doc import layout_markdown, layout_rows, path_pattern

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SCHEMAS = sorted((ROOT / "schemas").glob("*.schema.json"))


def _formats() -> list[str]:
    out = []
    for p in SCHEMAS:
        m = re.fullmatch(r"(.+)-([0-9]+)\.schema\.json", p.name)
        assert m, p.name
        out.append(f"{m.group(1)}/{m.group(2)}")
    return out


def _members(path: Path) -> set[str]:
    """Every group, dataset and attribute of a real file, in the tables' notation."""
    out = {"/"}
    with h5py.File(path, "r") as f:
        out.update(f"/@{a}" for a in f.attrs)

        def visit(name: str, obj: object) -> None:
            p = "/" + name
            out.add(p)
            out.update(f"{p}@{a}" for a in obj.attrs)  # type: ignore[attr-defined]

        f.visititems(visit)
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from prioctl.laws.fit import fit_law
    from prioctl.recorder import record

    tmp = tmp_path_factory.mktemp("formats")
    demos = record(tmp / "demos.h5", seconds=1.5, seed=3, progress=False)
    lin = fit_law(demos, "hit,move,orient", lam="auto", folds=2, lam_grid=(1.0, 10.0))
    ker = fit_law(demos, "move,hit,orient", model="kernel", lam=1.0, max_support=100, folds=2)
    from prioctl.laws.law import blend_laws

    tuned = {
        "level": "harsh", "episodes": 4, "episode_seed": 1, "cap": 5, "trials": 2,
        "sampler": "cmaes", "seed": 0, "objective": "mean hits", "best_trial": 1,
        "trial_weights": [[1.0, 0.0], [0.5, 0.5]], "trial_mean_hits": [3.0, 3.5],
    }  # fmt: skip
    soft = blend_laws([lin, ker], [0.5, 0.5], tuned=tuned)
    return {
        "demos/1": demos,
        "law/2": lin.save(tmp / "linear.h5"),
        "law/2 kernel": ker.save(tmp / "kernel.h5"),
        "law/3": soft.save(tmp / "soft.h5"),
        "law/1": ROOT / "tests" / "data" / "law1_linear.h5",  # written by prioctl 0.1
    }


def test_every_format_has_its_generated_table_on_the_page() -> None:
    page = (DOCS / "formats.md").read_text()
    for fmt in _formats():
        assert f"<!-- layout: {fmt} -->" in page, fmt
        table = layout_markdown(fmt)
        layout = load_layout(fmt)
        # every attribute and dataset the schema names appears in the table
        text = repr(layout)
        for name in re.findall(r"'([A-Za-z_][A-Za-z0-9_]*)': \{'dtype'", text):
            assert f"@{name}`" in table or f"/{name}`" in table, (fmt, name)


@pytest.mark.parametrize("kind", ["demos/1", "law/2", "law/2 kernel", "law/3", "law/1"])
def test_generated_tables_agree_with_real_files(files: dict[str, Path], kind: str) -> None:
    from prioctl.io.layout import validate_file

    fmt = kind.split()[0]
    assert validate_file(files[kind]) == []  # the validator's layout holds for the file ...
    real = _members(files[kind])
    rows = list(layout_rows(fmt))
    patterns = [(r, path_pattern(r["path"])) for r in rows]
    # every member of a real file is a row of the table (no undocumented member) ...
    with_unit = [p for r, p in patterns if r["kind"] == "dataset" and r["unit"]]

    def documented(m: str) -> bool:
        if m.endswith("@unit") and any(p.match(m[: -len("@unit")]) for p in with_unit):
            return True  # the unit column: the dataset's `unit` attribute
        return any(p.match(m) for _, p in patterns)

    undocumented = sorted(m for m in real if not documented(m))
    assert undocumented == []
    # ... and every required row is in the real file, also below an optional group
    # whenever the file has that group
    optional_groups = [
        (r["path"], p) for r, p in patterns if r["kind"] == "group" and r["required"] == "no"
    ]
    for r, p in patterns:
        if r["required"] != "yes":
            continue
        above = [
            gp for g, gp in optional_groups
            if r["path"].startswith(g + "/") or r["path"].startswith(g + "@")
        ]  # fmt: skip
        if all(any(gp.match(m) for m in real) for gp in above):
            assert any(p.match(m) for m in real), r["path"]


def test_tables_state_dtype_shape_and_unit() -> None:
    rows = {r["path"]: r for r in layout_rows("demos/1")}
    t = rows["/primitives/<name>/t"]
    assert (t["kind"], t["dtype"], t["shape"], t["unit"]) == ("dataset", "float64", "(T)", "s")
    q0 = rows["/teacher@q0"]
    assert (q0["kind"], q0["shape"], q0["unit"]) == ("attribute", "(nq)", "rad")


# -- worked examples -----------------------------------------------------------------------
def _example(name: str) -> ModuleType:
    path = DOCS / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"example_{name}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


EXAMPLES = sorted(p.stem for p in (DOCS / "examples").glob("*.py"))


def _nav_pages() -> set[str]:
    """The Markdown files the nav of mkdocs.yml names (``- Title: page.md`` or ``- page.md``)."""
    text = (ROOT / "mkdocs.yml").read_text()
    nav = text[text.index("\nnav:") :]
    return set(re.findall(r"^\s*-\s+(?:[^:\n]+:\s+)?([\w/.-]+\.md)\s*$", nav, re.MULTILINE))


def test_every_example_has_a_page_in_the_nav() -> None:
    nav = _nav_pages()
    for name in EXAMPLES:
        assert (DOCS / "examples" / f"{name}.md").exists(), name
        assert f"examples/{name}.md" in nav, name


def test_every_page_is_in_the_nav_and_every_nav_entry_exists() -> None:
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    assert pages == _nav_pages()


def _snippets_config() -> dict[str, object]:
    """mkdocs.yml's ``pymdownx.snippets`` options, with its base path resolved."""
    text = (ROOT / "mkdocs.yml").read_text()
    m = re.search(r"^  - pymdownx\.snippets:\n((?:      .*\n)+)", text, re.MULTILINE)
    assert m, "mkdocs.yml does not enable pymdownx.snippets (docs/changelog.md needs it)"
    opts = dict(re.findall(r"^\s+(\w+): (.+)$", m.group(1), re.MULTILINE))
    assert opts == {"base_path": "[!relative $config_dir]", "check_paths": "true"}, opts
    return {"base_path": [str(ROOT)], "check_paths": True}


def test_the_changelog_page_is_changelog_md_whole() -> None:
    """docs/changelog.md includes CHANGELOG.md and nothing else, so the two cannot drift;
    with ``check_paths`` a missing file fails ``mkdocs build``."""
    import markdown

    config = {"pymdownx.snippets": _snippets_config()}

    def html(text: str) -> str:
        md = markdown.Markdown(extensions=["pymdownx.snippets"], extension_configs=config)
        return md.convert(text)

    page = (DOCS / "changelog.md").read_text(encoding="utf-8")
    body = re.sub(r"<!--.*?-->", "", page, flags=re.DOTALL).strip()
    assert body == '--8<-- "CHANGELOG.md"', body
    changelog = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    assert html(body) == html(changelog)  # the page as mkdocs renders it, comment aside


def test_the_changelog_is_in_keep_a_changelog_form() -> None:
    """``## [Unreleased]`` first, then one section a day, newest first, each of the kinds
    Keep a Changelog 1.1.0 names and none empty."""
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    assert text.startswith("# Changelog\n")
    sections = re.split(r"^## ", text, flags=re.MULTILINE)[1:]
    heads = [s.split("\n", 1)[0] for s in sections]
    assert heads[0] == "[Unreleased]", heads
    dates = heads[1:]
    assert dates and all(re.fullmatch(r"\d{4}-\d{2}-\d{2}", d) for d in dates), dates
    assert dates == sorted(set(dates), reverse=True), dates
    kinds = {"Added", "Changed", "Deprecated", "Removed", "Fixed", "Security"}
    for head, section in zip(heads, sections, strict=True):
        parts = re.split(r"^### (.+)$", section, flags=re.MULTILINE)
        assert len(parts) > 1, f"{head}: no ### Added/Changed/... subsection"
        for kind, body in zip(parts[1::2], parts[2::2], strict=True):
            assert kind in kinds, f"{head}: ### {kind}"
            assert re.search(r"^- ", body, re.MULTILINE), f"{head}: ### {kind} is empty"


USER_FACING = [
    "README.md",
    "CHANGELOG.md",
    "mkdocs.yml",
    "docs/**/*.md",
    "docs/**/*.py",
    "data/*",
    "benchmarks/*.py",
    "prioctl/**/*.py",
    "cli/*.py",
    "schemas/*.json",
]


def test_user_facing_text_cites_no_internal_issue_numbers() -> None:
    """A reader of the docs, the help texts or the code has no tracker to look an issue
    number up in: a text says what changed and when, and gives the figure."""
    cited = re.compile(r"\bissues?\s+#?[0-9]+|\bissue-[0-9]+|\(#[0-9]+\)", re.IGNORECASE)
    found = []
    for pattern in USER_FACING:
        for path in sorted(ROOT.glob(pattern)):
            if not path.is_file() or path.suffix in {".h5", ".png", ".gif"}:
                continue
            text = path.read_text(encoding="utf-8", errors="replace")
            for n, line in enumerate(text.splitlines(), 1):
                if cited.search(line):
                    found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not found, "\n".join(found)


@pytest.mark.slow
@pytest.mark.parametrize("name", EXAMPLES)
def test_example_runs_and_holds_its_claims(name: str) -> None:
    """Each script asserts what its page claims; --quick keeps it short."""
    result = _example(name).main(["--quick"])
    assert isinstance(result, dict) and result
