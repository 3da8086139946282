"""mkdocs hooks: fill the file-format page's tables from the layouts the validator uses."""

from __future__ import annotations

import re
from typing import Any

_MARKER = re.compile(r"<!-- layout: (?P<fmt>[A-Za-z0-9_.-]+/[0-9]+) -->")


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    """Replace every ``<!-- layout: FORMAT -->`` with that layout's table."""
    from prioctl.io.layout_doc import layout_markdown

    return _MARKER.sub(lambda m: layout_markdown(m.group("fmt")), markdown)
