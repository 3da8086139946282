"""Kernels on feature rows for the kernelized prioritized law (Sect. III, Eq. (kernel)).

A kernel maps feature rows ``X`` (n, d) and ``Y`` (m, d) to the matrix ``K`` (n, m) with
``K[i, j] = k(X[i], Y[j])``:

- ``linear``: ``k(x, y) = xᵀy``, the kernel for which the Woodbury dual of Eq. (kernel)
  equals the linear law of Eq. (RWR) exactly;
- ``rbf``: ``k(x, y) = exp(−‖x − y‖² / (2 b²))`` with bandwidth ``b`` (in feature units);
- ``linear+rbf``: the sum of the two (DESIGN.md §3: the linear part extrapolates, the
  RBF part adds local detail).

The matrix is computed memory-frugally: ``X Yᵀ`` once with BLAS (``np.matmul``) into the
output, in blocks of rows, and the squared distances derived from it in place with the
precomputed squared norms, ``‖x − y‖² = ‖x‖² + ‖y‖² − 2 xᵀy``.  Only the output
(n, m) and one block of rows per thread (for ``linear+rbf``) are allocated.  Large
matrices are computed by a pool of threads, one block of rows per task, each on
single-threaded BLAS (numpy releases the GIL in ``matmul`` and ``exp``): 0.27 s for the
RBF triangle at n = 15 000 on 2 cores, against 0.8–7 s for the full matrix in one Python
thread on OpenBLAS's threads, with a core busy elsewhere.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from prioctl.errors import InvalidParameterError, ShapeMismatchError, UnknownNameError
from prioctl.laws.cholesky import blas_single_thread, default_workers

KERNEL_NAMES: tuple[str, ...] = ("linear", "rbf", "linear+rbf")
"""The kernels a law may name, in the order the docs list them."""

BLOCK_BYTES = 8 * 2**20
"""Size of one block of rows of the output [bytes] computed at a time (measured at
n = 15 000: 1, 2, 8 MiB blocks took 0.41, 0.32, 0.27 s for the RBF triangle)."""

PARALLEL_MIN_ENTRIES = 2**20
"""Entries n·m from which the matrix is computed by several threads."""

DEFAULT_MAX_SAMPLES = 2000
"""Rows subsampled by :func:`median_bandwidth` (2000 rows: about 2·10⁶ distances)."""

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Kernel:
    """A kernel on feature rows.

    Attributes:
        name: one of :data:`KERNEL_NAMES`.
        bandwidth: RBF bandwidth ``b`` > 0 [feature units]; unused by ``linear``.
    """

    name: str
    bandwidth: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in KERNEL_NAMES:
            raise UnknownNameError("kernel", self.name, KERNEL_NAMES)
        b = self.bandwidth
        if isinstance(b, bool) or not isinstance(b, int | float | np.floating | np.integer):
            raise InvalidParameterError("bandwidth", "Kernel", "a float > 0", b)
        if not (math.isfinite(b) and b > 0):
            raise InvalidParameterError("bandwidth", "Kernel", "a float > 0", b)
        object.__setattr__(self, "bandwidth", float(b))

    @property
    def has_rbf(self) -> bool:
        """Whether the kernel has an RBF part (and so uses its bandwidth)."""
        return self.name != "linear"

    def __call__(
        self,
        X: FloatArray,
        Y: FloatArray | None = None,
        *,
        out: FloatArray | None = None,
        upper: bool = False,
        workers: int | None = None,
    ) -> FloatArray:
        """The kernel matrix ``K[i, j] = k(X[i], Y[j])``.

        Args:
            X: feature rows, (n, d).
            Y: feature rows, (m, d); ``X`` when omitted.
            out: optional C-contiguous float64 (n, m) array to write into (it may be the
                only n × m array the caller holds: nothing else that large is allocated).
            upper: for ``Y`` omitted only: fill the upper triangle ``j ≥ i`` (and some
                entries below it); the rest of ``out`` is not written.  That triangle is
                what a lower Cholesky of the Fortran view ``out.T`` reads; it halves the
                work, and the pages of the untouched half are never allocated.
            workers: threads for a large matrix; None: the CPUs this process may use.

        Returns:
            ``K`` (n, m), ``out`` when given.
        """
        X = _rows(X, "X")
        if upper and Y is not None:
            raise InvalidParameterError("upper", "Kernel", "False when Y is given", upper)
        Y = X if Y is None else _rows(Y, "Y")
        n, d = X.shape
        m = Y.shape[0]
        if Y.shape[1] != d:
            raise ShapeMismatchError("Y", f"(m, {d}) (the features of X)", Y.shape)
        if out is None:
            out = np.empty((n, m))
        elif out.shape != (n, m) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ShapeMismatchError("out (C-contiguous float64)", (n, m), out.shape)
        s = 1.0 / (2.0 * self.bandwidth**2)  # exponent scale 1/(2b²)
        sx = sy = np.zeros(0)
        if self.has_rbf:
            # pre-scaled squared norms: −‖x‖²/(2b²) (n,), −‖y‖²/(2b²) (m,)
            sx = np.einsum("ij,ij->i", X, X) * -s
            sy = sx if Y is X else np.einsum("ij,ij->i", Y, Y) * -s
        rows = max(1, BLOCK_BYTES // (8 * max(m, 1)))
        name = self.name
        local = threading.local()  # per-thread buffer of the linear part (linear+rbf)

        def block(i: int) -> None:
            j = i if upper else 0  # first column computed
            blk = out[i : i + rows, j:]  # (r, m − j), rows of out
            np.matmul(X[i : i + rows], Y[j:].T, out=blk)  # xᵀy
            if name == "linear":
                return
            if name == "linear+rbf":
                buf = getattr(local, "buf", None)
                if buf is None:
                    buf = local.buf = np.empty((rows, m))
                lin = buf[: blk.shape[0], : blk.shape[1]]
                np.copyto(lin, blk)
            blk *= 2.0 * s
            blk += sx[i : i + rows, None]
            blk += sy[None, j:]  # = −‖x − y‖²/(2b²), up to round-off
            np.minimum(blk, 0.0, out=blk)  # distances are ≥ 0
            np.exp(blk, out=blk)
            if name == "linear+rbf":
                blk += lin

        starts = range(0, n, rows)
        n_workers = default_workers() if workers is None else int(workers)
        if n * m < PARALLEL_MIN_ENTRIES:
            for i in starts:
                block(i)
            return out
        # many small matmuls: OpenBLAS's own threads were 7x slower with a core busy
        with blas_single_thread():
            if n_workers > 1 and len(starts) > 1:
                with ThreadPoolExecutor(max_workers=n_workers) as pool:
                    for _ in pool.map(block, starts):
                        pass
            else:
                for i in starts:
                    block(i)
        return out

    def diag(self, X: FloatArray) -> FloatArray:
        """The diagonal ``k(X[i], X[i])`` (n,) without forming the matrix."""
        X = _rows(X, "X")
        lin: FloatArray = np.einsum("ij,ij->i", X, X)  # (n,) xᵀx
        if self.name == "linear":
            return lin
        if self.name == "rbf":
            return np.ones(X.shape[0])
        return lin + 1.0


def median_bandwidth(
    X: FloatArray,
    rng: np.random.Generator | int | None = 0,
    max_samples: int = DEFAULT_MAX_SAMPLES,
) -> float:
    """The median heuristic: the median pairwise distance between rows of ``X``.

    Args:
        X: feature rows, (n, d).
        rng: a generator or seed; used to subsample ``max_samples`` rows without
            replacement when n is larger (the same seed gives the same bandwidth).
        max_samples: at most this many rows enter the ``s (s − 1) / 2`` distances.

    Returns:
        The bandwidth ``b`` [feature units]; 1.0 when all rows coincide (every distance 0),
        so that the result is always a valid bandwidth.
    """
    X = _rows(X, "X")
    if isinstance(max_samples, bool) or not isinstance(max_samples, int | np.integer):
        raise InvalidParameterError("max_samples", "median_bandwidth", "an int ≥ 2", max_samples)
    if max_samples < 2:
        raise InvalidParameterError("max_samples", "median_bandwidth", "an int ≥ 2", max_samples)
    n = X.shape[0]
    if n > max_samples:
        idx = np.sort(np.random.default_rng(rng).choice(n, size=int(max_samples), replace=False))
        X = X[idx]
        n = X.shape[0]
    if n < 2:
        return 1.0
    sq = np.einsum("ij,ij->i", X, X)  # (s,)
    iu = np.triu_indices(n, k=1)
    d2 = (X @ X.T)[iu]  # (s(s−1)/2,) xᵀy over pairs i < j
    d2 *= -2.0
    d2 += sq[iu[0]]
    d2 += sq[iu[1]]
    np.maximum(d2, 0.0, out=d2)
    med = math.sqrt(float(np.median(d2)))  # median of distances = √ median of squares
    if med > 0.0:
        return med
    positive = d2[d2 > 0.0]
    return math.sqrt(float(np.median(positive))) if positive.size else 1.0


def _rows(X: FloatArray, what: str) -> FloatArray:
    A = np.asarray(X, dtype=np.float64)
    if A.ndim != 2:
        raise ShapeMismatchError(what, "(n, d)", A.shape)
    return A
