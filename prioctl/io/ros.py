"""ROS bags and MCAP as joint-space logs: the module is :mod:`prioctl.io.logs.ros`; this
name stays for code that imports it from here (every public name of that module)."""

from prioctl.io.logs.ros import *  # noqa: F403
from prioctl.io.logs.ros import __all__ as __all__
