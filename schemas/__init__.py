"""JSON layouts of prioctl's HDF5 files (``demos-1.schema.json``, ...)."""
