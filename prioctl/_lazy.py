"""Names of a package imported from their modules on first use (PEP 562), so that importing
the package stays light."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any


def attribute(package: str, namespace: dict[str, Any], names: Mapping[str, str], name: str) -> Any:
    """The module ``__getattr__`` of ``package`` (whose globals are ``namespace``): ``name``
    from its module in ``names`` (name: the module defining it), kept in ``namespace``."""
    if name in names:
        value = getattr(importlib.import_module(names[name]), name)
        namespace[name] = value
        return value
    raise AttributeError(f"module {package!r} has no attribute {name!r}")
