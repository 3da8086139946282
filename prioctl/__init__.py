"""prioctl: learning prioritized control laws over motor primitives.

After Kober & Peters, "Learning Prioritized Control of Motor Primitives", IROS 2012.
``import prioctl`` needs numpy only; MuJoCo and Pinocchio are imported by the modules
that use them (``prioctl.robot``, ``prioctl.sim``), when they are used.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import Any

from prioctl.errors import (
    InvalidParameterError,
    ModelError,
    PresetError,
    PrioctlError,
    ShapeMismatchError,
    UnknownNameError,
)
from prioctl.preset import Preset, load_preset

_LAZY = {
    # name: (module, attribute): imported on first use, so `import prioctl` stays light
    "record": ("prioctl.recorder", "record"),
    "import_log": ("prioctl.importing", "import_log"),
    "export_demos": ("prioctl.importing", "export_demos"),
    "read_log": ("prioctl.io.logs", "read_log"),
    "JointLog": ("prioctl.io.logs", "JointLog"),
    "load_demos": ("prioctl.io.demos", "load_demos"),
    "Demos": ("prioctl.io.demos", "Demos"),
    "validate_file": ("prioctl.io.layout", "validate_file"),
    "fit_law": ("prioctl.laws.fit", "fit_law"),
    "load_law": ("prioctl.io.laws", "load_law"),
    "PrioritizedLaw": ("prioctl.laws.law", "PrioritizedLaw"),
    "evaluate": ("prioctl.evaluation", "evaluate"),
    "compare": ("prioctl.comparing", "compare"),
    "DaskExecutor": ("prioctl.distributed", "DaskExecutor"),  # Dask itself: when used
    "search": ("prioctl.ordering", "search"),
    "SearchResult": ("prioctl.ordering", "SearchResult"),
    "FitSettings": ("prioctl.laws.settings", "FitSettings"),
    "render": ("prioctl.rendering", "render"),
    "track": ("prioctl.tracking", "track"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'prioctl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])


try:
    __version__ = version("prioctl")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0+unknown"

__all__ = [
    "DaskExecutor",
    "Demos",
    "FitSettings",
    "InvalidParameterError",
    "JointLog",
    "ModelError",
    "Preset",
    "PresetError",
    "PrioctlError",
    "PrioritizedLaw",
    "SearchResult",
    "ShapeMismatchError",
    "UnknownNameError",
    "__version__",
    "compare",
    "evaluate",
    "export_demos",
    "fit_law",
    "import_log",
    "load_demos",
    "load_law",
    "load_preset",
    "read_log",
    "record",
    "render",
    "search",
    "track",
    "validate_file",
]
