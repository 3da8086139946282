"""prioctl: learning prioritized control laws over motor primitives.

After Kober & Peters, "Learning Prioritized Control of Motor Primitives", IROS 2012.
``import prioctl`` needs numpy only; MuJoCo and Pinocchio are imported by the modules
that use them (``prioctl.robot``, ``prioctl.sim``), when they are used.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from prioctl.errors import (
    InvalidParameterError,
    ModelError,
    PresetError,
    PrioctlError,
    ShapeMismatchError,
    UnknownNameError,
)
from prioctl.preset import Preset, load_preset

try:
    __version__ = version("prioctl")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0+unknown"

__all__ = [
    "InvalidParameterError",
    "ModelError",
    "Preset",
    "PresetError",
    "PrioctlError",
    "ShapeMismatchError",
    "UnknownNameError",
    "__version__",
    "load_preset",
]
