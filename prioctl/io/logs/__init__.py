"""A real robot's joint-space logs: what ``prioctl import`` reads and ``prioctl export``
writes, in four formats (CSV, NPZ, ROS bags, MCAP).

The project's own HDF5 files (demonstrations, laws) and their checks are the rest of
:mod:`prioctl.io`; this package reads and writes robot logs only:

- :mod:`~prioctl.io.logs.joint_log`: :class:`JointLog`, what every reader returns, and
  :func:`check_log`, the checks of its numbers;
- :mod:`~prioctl.io.logs.columns`: CSV and NPZ, a log as named columns (``t``,
  ``q_<joint>``, ...);
- :mod:`~prioctl.io.logs.ros`: ROS 1 and ROS 2 bags and MCAP files (the ``[ros]`` extra);
- :mod:`~prioctl.io.logs.formats`: any of them by name, :func:`read_log` and
  :func:`write_log`.

Every public name of these modules but the ROS ones is re-exported here, where it has
always been imported from (``from prioctl.io.logs import read_log``); the ROS ones also
stay importable as :mod:`prioctl.io.ros`.
"""

from prioctl.io.logs.columns import from_columns, read_csv, read_npz, write_csv, write_npz
from prioctl.io.logs.formats import FORMATS, log_format, read_log, write_log
from prioctl.io.logs.joint_log import JOINT_FIELDS, JointLog, LogError, check_log, select_joints

__all__ = [
    "FORMATS",
    "JOINT_FIELDS",
    "JointLog",
    "LogError",
    "check_log",
    "from_columns",
    "log_format",
    "read_csv",
    "read_log",
    "read_npz",
    "select_joints",
    "write_csv",
    "write_log",
    "write_npz",
]
