"""Markdown tables of prioctl's file layouts, generated from ``schemas/*.schema.json``.

The docs' file-format page is built from these tables (``docs/hooks.py`` fills its
``<!-- layout: demos/1 -->`` markers at ``mkdocs build``), so the page shows exactly the
layouts that :func:`prioctl.io.layout.validate_file` checks.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping
from typing import Any

from prioctl.io.layout import load_layout

_PLACEHOLDERS = {
    r"^[A-Za-z_][A-Za-z0-9_]*$": "<name>",
    r"^[0-9]+_[A-Za-z_][A-Za-z0-9_]*$": "<k>_<name>",
}


def _placeholder(pattern: str) -> str:
    return _PLACEHOLDERS.get(pattern, f"<{pattern}>")


def _shape(spec: Mapping[str, Any]) -> str:
    shape = spec.get("shape")
    if not shape:
        return "scalar"
    return "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"


def _rules(spec: Mapping[str, Any]) -> str:
    out = []
    if "const" in spec:
        out.append(f"= `{spec['const']}`")
    if "enum" in spec:
        out.append("one of " + ", ".join(f"`{v}`" if v != "" else "(empty)" for v in spec["enum"]))
    if "pattern" in spec:
        out.append(f"matches `{spec['pattern']}`")
    for key, sym in (("minimum", "≥"), ("exclusive_minimum", ">"), ("maximum", "≤")):
        if key in spec:
            out.append(f"{sym} {spec[key]}")
    if spec.get("finite"):
        out.append("finite")
    if spec.get("increasing"):
        out.append("strictly increasing")
    return "; ".join(out)


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def layout_rows(fmt: str) -> Iterator[dict[str, str]]:
    """Every group, dataset and attribute of the layout of ``fmt`` (e.g. ``"demos/1"``),
    depth first, as a row: path, kind, dtype, shape, unit, required, rules, description.
    Child groups matched by a pattern appear once, with a placeholder such as ``<name>``."""
    layout = load_layout(fmt)

    def group(path: str, spec: Mapping[str, Any], optional: bool) -> Iterator[dict[str, str]]:
        extra = []
        if "min_groups" in spec:
            extra.append(f"at least {spec['min_groups']} child group(s)")
        for key, text in (
            ("same_keys_as", "child groups as in"),
            ("includes_keys_of", "child groups include those of"),
        ):
            if key in spec:
                extra.append(f"{text} `{spec[key]}`")
        for pattern in spec.get("pattern_groups", {}):
            extra.append(f"child groups named like `{pattern}`")
        yield {
            "path": path or "/",
            "kind": "group",
            "dtype": "",
            "shape": "",
            "unit": "",
            "required": "no" if optional else "yes",
            "rules": "; ".join(extra),
            "description": spec.get("description", ""),
        }
        base = path if path else ""
        for kind in ("attributes", "datasets"):
            for name, m in spec.get(kind, {}).items():
                yield {
                    "path": f"{base or ''}/{name}"
                    if kind == "datasets"
                    else f"{path or '/'}@{name}",
                    "kind": "attribute" if kind == "attributes" else "dataset",
                    "dtype": m.get("dtype", ""),
                    "shape": _shape(m),
                    "unit": m.get("unit", ""),
                    "required": "no" if m.get("optional") else "yes",
                    "rules": _rules(m),
                    "description": m.get("description", ""),
                }
        for name, g in spec.get("groups", {}).items():
            yield from group(f"{base}/{name}", g, optional or bool(g.get("optional")))
        for pattern, g in spec.get("pattern_groups", {}).items():
            yield from group(
                f"{base}/{_placeholder(pattern)}", g, optional or bool(g.get("optional"))
            )

    yield from group("", layout["root"], False)


def layout_markdown(fmt: str) -> str:
    """The layout of ``fmt`` as a Markdown table (one row per member, see
    :func:`layout_rows`), preceded by the layout's description."""
    layout = load_layout(fmt)
    head = ["path", "kind", "dtype", "shape", "unit", "required", "rules", "description"]
    lines = [
        f"*{_cell(layout.get('description', ''))}*",
        "",
        "| " + " | ".join(head) + " |",
        "| " + " | ".join("---" for _ in head) + " |",
    ]
    for row in layout_rows(fmt):
        cells = [f"`{_cell(row['path'])}`"] + [_cell(row[k]) for k in head[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def path_pattern(path: str) -> re.Pattern[str]:
    """A regular expression that matches the real HDF5 paths a row's ``path`` stands for
    (placeholders such as ``<name>`` match one path component)."""
    parts = re.split(r"(<[^>]+>)", path)
    rx = "".join("[^/@]+" if p.startswith("<") and p.endswith(">") else re.escape(p) for p in parts)
    return re.compile(rx + r"\Z")
