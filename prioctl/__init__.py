"""prioctl: learning prioritized control laws over motor primitives.

After Kober & Peters, "Learning Prioritized Control of Motor Primitives", IROS 2012.
``import prioctl`` needs numpy only; MuJoCo and Pinocchio are imported by the modules
that use them (``prioctl.robot``, ``prioctl.sim``), when they are used.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import Any

from prioctl import _lazy
from prioctl.errors import (
    InvalidParameterError,
    ModelError,
    PresetError,
    PrioctlError,
    ShapeMismatchError,
    UnknownNameError,
)
from prioctl.preset import Preset, load_preset

_LAZY_FROM = {
    # module: the names it gives, imported on first use, so `import prioctl` stays light
    "prioctl.recorder": ("record",),
    "prioctl.importing": ("import_log", "export_demos"),
    "prioctl.io.logs": ("read_log", "JointLog"),
    "prioctl.io.demos": ("load_demos", "Demos"),
    "prioctl.io.layout": ("validate_file",),
    "prioctl.laws.fit": ("fit_law",),
    "prioctl.io.laws": ("load_law",),
    "prioctl.laws.law": ("PrioritizedLaw",),
    "prioctl.evaluation": ("evaluate",),
    "prioctl.comparing": ("compare",),
    "prioctl.distributed": ("DaskExecutor",),  # Dask itself: when used
    "prioctl.ordering": ("search", "SearchResult"),
    "prioctl.laws.settings": ("FitSettings",),
    "prioctl.rendering": ("render",),
    "prioctl.tracking": ("track",),
}
_LAZY = {name: module for module, names in _LAZY_FROM.items() for name in names}


def __getattr__(name: str) -> Any:
    return _lazy.attribute(__name__, globals(), _LAZY, name)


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
