"""Learned control laws: the per-level regressions of the prioritized law (Sect. III).

``prioctl.laws.regression`` (scikit-learn estimators for Eqs. (RWR) and (kernel)),
``prioctl.laws.kernels`` (kernels on feature rows) and ``prioctl.laws.cholesky`` (a
crash-safe in-place Cholesky for large kernel systems).  The names below are imported
lazily, so ``import prioctl.laws`` stays light (no scipy or scikit-learn until used).
"""

from __future__ import annotations

from typing import Any

from prioctl import _lazy

_LAZY = {
    # name: module that defines it
    "KERNEL_NAMES": "prioctl.laws.kernels",
    "Kernel": "prioctl.laws.kernels",
    "median_bandwidth": "prioctl.laws.kernels",
    "CholeskyFactor": "prioctl.laws.cholesky",
    "MemoryBudgetError": "prioctl.laws.cholesky",
    "NotPositiveDefiniteError": "prioctl.laws.cholesky",
    "NumericalWarning": "prioctl.laws.cholesky",
    "available_memory_bytes": "prioctl.laws.cholesky",
    "check_memory": "prioctl.laws.cholesky",
    "cho_factor_inplace": "prioctl.laws.cholesky",
    "cho_solve_inplace": "prioctl.laws.cholesky",
    "estimate_bytes": "prioctl.laws.cholesky",
    "NonFiniteInputError": "prioctl.laws.regression",
    "SampleWeightError": "prioctl.laws.regression",
    "WeightedKernelRidge": "prioctl.laws.regression",
    "WeightedRidge": "prioctl.laws.regression",
    "Blend": "prioctl.laws.law",
    "BlendWeightsError": "prioctl.laws.law",
    "blend_laws": "prioctl.laws.law",
}


def __getattr__(name: str) -> Any:
    return _lazy.attribute(__name__, globals(), _LAZY, name)


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])


__all__ = sorted(_LAZY)
