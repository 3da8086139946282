"""Reading and writing prioctl's HDF5 files (arrays and attributes only, never pickle)."""
