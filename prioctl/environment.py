"""The software and machine a result was made with.

MuJoCo's results change between its minor versions, BLAS kernels between CPUs, and every
library between releases, so every result prioctl writes says what it was made with:
``table.json``/``table.md`` of ``reproduce``, ``eval --json``, ``search --json`` and the
``/law`` attributes of a fitted law (``env_<name>``).  :func:`environment` gives the same
keys everywhere.

The versions are read from the installed distributions' metadata
(:func:`importlib.metadata.version`), so nothing heavy is imported: a law fitted without
MuJoCo loaded still names the MuJoCo it was fitted beside.  The BLAS is the one NumPy
loaded, as threadpoolctl reports it (library, version and the kernel it chose for this
CPU).
"""

from __future__ import annotations

import contextlib
import functools
import platform
import sys
from importlib import metadata

DISTRIBUTIONS: dict[str, str] = {
    "prioctl": "prioctl",
    "mujoco": "mujoco",
    "pinocchio": "pin",
    "numpy": "numpy",
    "scipy": "scipy",
    "scikit-learn": "scikit-learn",
    "numba": "numba",
    "h5py": "h5py",
}
"""Environment key → the distribution whose version it is."""
KEYS: tuple[str, ...] = (*DISTRIBUTIONS, "blas", "python", "cpu")
"""The keys of :func:`environment`, in the order they are shown."""


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def blas() -> str:
    """The BLAS libraries NumPy and SciPy load, each as ``"numpy: openblas 0.3.31
    (SkylakeX, pthreads)"``, joined by ``"; "`` (threadpoolctl's report).

    Both are loaded first, so the answer does not depend on what the caller had imported.
    """
    import numpy  # noqa: F401  (loads the BLAS that threadpoolctl reports)

    with contextlib.suppress(ImportError):
        import scipy.linalg  # noqa: F401
    try:
        from threadpoolctl import threadpool_info
    except ImportError:  # pragma: no cover - a dependency of prioctl
        return "unknown (threadpoolctl not installed)"
    found = []
    for info in threadpool_info():
        if info.get("user_api") != "blas":
            continue
        parts = [str(info.get(k)) for k in ("architecture", "threading_layer") if info.get(k)]
        name = f"{info.get('internal_api', '?')} {info.get('version') or '?'}"
        name += f" ({', '.join(parts)})" if parts else ""
        path = str(info.get("filepath", ""))
        owner = next((pkg for pkg in ("numpy", "scipy") if f"{pkg}.libs" in path), "")
        found.append(f"{owner}: {name}" if owner else name)
    return "; ".join(sorted(set(found))) or "unknown"


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else :func:`platform.processor`)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, val = line.partition(":")
                if key.strip() in ("model name", "Processor", "cpu model"):
                    return " ".join(val.split())
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


@functools.cache
def _environment() -> tuple[tuple[str, str], ...]:
    out = {key: _version(dist) for key, dist in DISTRIBUTIONS.items()}
    out["blas"] = blas()
    out["python"] = f"{platform.python_version()} ({sys.implementation.name})"
    out["cpu"] = cpu_model()
    return tuple(out.items())


def environment() -> dict[str, str]:
    """The versions of prioctl, MuJoCo, Pinocchio, NumPy, SciPy, scikit-learn, numba and
    h5py, the BLAS, Python and the CPU model, keyed as :data:`KEYS` (all strings).

    Read once per process (it does not change its libraries while it runs); each call
    returns a fresh dict.
    """
    return dict(_environment())


def environment_line(env: dict[str, str]) -> str:
    """One line: ``prioctl 0.1.0, MuJoCo 4.2.0, … on <cpu>``."""
    names = {"mujoco": "MuJoCo", "pinocchio": "Pinocchio", "numpy": "NumPy", "scipy": "SciPy"}
    parts = [f"{names.get(k, k)} {env[k]}" for k in KEYS if k in env and k not in ("cpu",)]
    return ", ".join(parts) + (f"; CPU {env['cpu']}" if "cpu" in env else "")
