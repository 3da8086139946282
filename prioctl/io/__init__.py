"""Reading and writing prioctl's HDF5 files (arrays and attributes only, never pickle).

The file layer sits above the law (``prioctl.laws.law``), which never imports it: importing
this package registers the law writer, so that ``PrioritizedLaw.save`` writes through
:func:`prioctl.io.laws.save_law`.
"""

from prioctl.io import laws as _laws  # noqa: F401  (registers PrioritizedLaw.save's writer)
