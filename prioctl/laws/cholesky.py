"""A Cholesky solver for large SPD systems that does not crash the process.

The kernel law (Eq. (kernel)) solves ``(K + λ W⁻¹) A = U`` with ``K`` of order n = the
number of samples (15 000 per level by default).  Measured on this project's 2-core
machines with the numpy 2.4 / scipy 1.17 wheels (scipy's OpenBLAS 0.3.30), each case in a
subprocess, with guard pages around the matrix where stated:

- ``scipy.linalg.cho_factor`` (threaded ``dpotrf``) segfaulted at n = 16 000, inside
  ``dpotrf_L_parallel`` → ``dsyrk_thread_LN`` → ``dgemm_otcopy``; with guard pages the
  threaded ``dpotrf`` faulted at n = 16 000, reading about 1 MB before the matrix;
- a threaded ``dsyrk`` alone (k = 256) segfaulted at n = 18 500 and 20 000 (guard pages);
  so a blocked Cholesky built on threaded OpenBLAS BLAS-3 is not safe either;
- single-threaded ``dpotrf`` and single-threaded BLAS-3 did not fault (n ≤ 30 000).

Hence two paths, neither using OpenBLAS's own threads on a large matrix:

- n < :data:`BLOCKED_THRESHOLD`: LAPACK ``dpotrf`` directly (scipy's wrapper, in place,
  no copy) on one thread: with one core busy with other work (the usual case here) the
  threaded one took 0.49 s instead of 0.07 s at n = 2048, 2.6 s instead of 0.42 s at 4096;
- n ≥ :data:`BLOCKED_THRESHOLD`: a blocked right-looking Cholesky with all BLAS on one
  thread; the parallelism is ours: each step factors the diagonal block (``dpotrf``),
  solves the panel below it (``dtrsm``, in row chunks) and updates the trailing matrix
  (``dsyrk`` on each diagonal block, ``dgemm`` below it, one column panel per task), the
  tasks handed out dynamically to a pool of Python threads.  A core busy with other work
  then slows the step by its share only, where OpenBLAS's static split waits for it.  The
  routines are called through the function pointers of ``scipy.linalg.cython_blas`` /
  ``cython_lapack`` (the same OpenBLAS) with a leading dimension, so sub-blocks are
  updated in place; ctypes releases the GIL during each call.

A matrix that is not numerically positive definite is not an error at first: the
factorization is retried with a jitter ``ε · mean(diag)`` added to the diagonal, ε from
:data:`JITTER_START` growing ×10, with a :class:`NumericalWarning`; only when that fails
:data:`MAX_JITTER_TRIES` times is :class:`NotPositiveDefiniteError` raised.  The retry
needs the matrix again: either the caller's ``refill`` rewrites it, or (by default) it is
restored from the strict upper triangle, which the factorization never writes.
"""

from __future__ import annotations

import ctypes
import math
import os
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from prioctl.errors import InvalidParameterError, PrioctlError, ShapeMismatchError

FloatArray = NDArray[np.float64]

BLOCKED_THRESHOLD = 4096
"""Order n at and above which the blocked factorization is used (threaded ``dpotrf``
crashed at n = 16 000; below 4096 it is safe)."""

BLOCK_SIZE = 256
"""Order of the diagonal blocks of the blocked factorization."""

TASK_COLUMNS = 512
"""Width of the trailing-update column panel of one task [columns]."""

SOLVE_ROWS = 2048
"""Rows of the panel solve (``dtrsm``) of one task."""

MAX_WORKERS = 8
"""Most threads of the blocked factorization (default: the CPUs this process may use)."""

JITTER_START = 1e-10
"""First jitter, relative to the mean of the diagonal."""

MAX_JITTER_TRIES = 6
"""Jitters tried (1e-10 … 1e-5 of the mean diagonal) before giving up."""

MEMORY_FRACTION = 0.8
"""Share of the available memory a kernel fit may plan to use."""

_GIB = 2.0**30


class NumericalWarning(RuntimeWarning):
    """A system was singular or badly conditioned; a stabler fallback was used."""


class NotPositiveDefiniteError(PrioctlError, np.linalg.LinAlgError):
    """A matrix stayed not positive definite after the jitter fallback."""

    def __init__(self, n: int, minor: int, jitter: float) -> None:
        self.n = n
        self.minor = minor
        self.jitter = jitter
        super().__init__(
            f"The {n}×{n} matrix is not positive definite (leading minor {minor} failed) even "
            f"with a diagonal jitter of {jitter:.3g}; check the kernel and the regularization."
        )


class MemoryBudgetError(PrioctlError, MemoryError):
    """A kernel matrix would not fit in the available memory."""

    def __init__(self, what: str, n: int, estimate: int, available: int, fraction: float) -> None:
        self.n = n
        self.estimate = estimate
        self.available = available
        super().__init__(
            f"{what} on n={n} samples needs about {estimate / _GIB:.3g} GiB (the {n}×{n} "
            f"float64 matrix) but {available / _GIB:.3g} GiB of memory is available (at most "
            f"{fraction:.0%} of it may be used); fit on fewer samples (subsample the data) or "
            "use the linear model."
        )


@dataclass(frozen=True)
class CholeskyFactor:
    """The factor ``L`` of ``A + jitter·I = L Lᵀ``.

    Attributes:
        c: Fortran-ordered (n, n) array; its lower triangle holds ``L``.  It shares memory
            with the factored matrix (for a C-ordered input it is that array's transpose).
        jitter: the absolute jitter added to the diagonal (0.0 when none was needed).
        path: ``"lapack"`` or ``"blocked"``, the factorization that was used.
    """

    c: FloatArray
    jitter: float
    path: str

    @property
    def n(self) -> int:
        """The order of the matrix."""
        return int(self.c.shape[0])


def available_memory_bytes() -> int:
    """The memory available to a new allocation [bytes].

    ``MemAvailable`` of ``/proc/meminfo`` (Linux), else free physical pages from
    ``os.sysconf``.
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return 2**62  # unknown: do not refuse


def estimate_bytes(n_samples: int, n_features: int = 1, n_outputs: int = 1) -> int:
    """The peak memory of a kernel fit on ``n_samples`` samples [bytes].

    The n × n float64 kernel matrix (factored in place) dominates; the rest is the data
    (n × d features, n × k targets and duals, weights) and a block of kernel rows per
    thread.  Conservative: the fit fills and factors one triangle only, so about half of
    the matrix's pages are ever touched.

    Args:
        n_samples: the order n of the kernel matrix.
        n_features: d, the number of features per sample.
        n_outputs: k, the number of targets per sample.
    """
    n, d, k = int(n_samples), int(n_features), int(n_outputs)
    matrix = 8 * n * n
    vectors = 8 * n * (3 * d + 4 * k + 4)
    block = MAX_WORKERS * 8 * 2**20  # row blocks (prioctl.laws.kernels.BLOCK_BYTES each)
    return matrix + vectors + block


def check_memory(
    n_samples: int,
    n_features: int = 1,
    n_outputs: int = 1,
    *,
    what: str = "A kernel fit",
    available: int | None = None,
    fraction: float = MEMORY_FRACTION,
) -> int:
    """Refuse, before allocating, a kernel matrix that would not fit in memory.

    Args:
        n_samples, n_features, n_outputs: as for :func:`estimate_bytes`.
        what: the operation, for the message.
        available: the available memory [bytes]; :func:`available_memory_bytes` if None.
        fraction: the share of ``available`` the fit may use.

    Returns:
        The estimate [bytes].

    Raises:
        MemoryBudgetError: the estimate exceeds ``fraction · available``.
    """
    estimate = estimate_bytes(n_samples, n_features, n_outputs)
    avail = available_memory_bytes() if available is None else int(available)
    if estimate > fraction * avail:
        raise MemoryBudgetError(what, int(n_samples), estimate, avail, fraction)
    return estimate


def cho_factor_inplace(
    a: FloatArray,
    *,
    refill: Callable[[], None] | None = None,
    threshold: int = BLOCKED_THRESHOLD,
    block_size: int = BLOCK_SIZE,
    workers: int | None = None,
    max_jitter_tries: int = MAX_JITTER_TRIES,
) -> CholeskyFactor:
    """Factor a symmetric positive definite matrix in place: ``a + jitter·I = L Lᵀ``.

    Only the lower triangle of the Fortran view of ``a`` (the returned ``c``; for a
    C-ordered ``a`` that is its upper triangle) is read and written.

    Args:
        a: the symmetric matrix, (n, n) float64, C- or Fortran-contiguous; overwritten by
            ``L``.  Without ``refill`` it must hold the full matrix: a jitter retry restores
            the factored triangle from the other one.
        refill: rewrites the matrix into ``a`` (at least the triangle that is read) for a
            jitter retry; then the other triangle is never read.
        threshold: order at and above which the blocked factorization is used.
        block_size: order of its diagonal blocks.
        workers: threads of the blocked factorization; None: the CPUs this process may use
            (at most :data:`MAX_WORKERS`).
        max_jitter_tries: jitters tried when ``a`` is not numerically positive definite.

    Returns:
        The factor (``c`` shares memory with ``a``).

    Raises:
        NotPositiveDefiniteError: still failing with the largest jitter (or non-finite).
    """
    c = _fortran_view(a)
    n = c.shape[0]
    for name, value, low in (
        ("threshold", threshold, 0),
        ("block_size", block_size, 1),
        ("max_jitter_tries", max_jitter_tries, 0),
        ("workers", default_workers() if workers is None else workers, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
            raise InvalidParameterError(name, "cho_factor_inplace", f"an int ≥ {low}", value)
    n_workers = default_workers() if workers is None else int(workers)
    path = "blocked" if n >= threshold else "lapack"
    if n == 0:
        return CholeskyFactor(c, 0.0, path)
    diag = c.diagonal().copy()  # (n,) the factor overwrites it
    scale = float(np.mean(np.abs(diag)))
    if not math.isfinite(scale):
        raise NotPositiveDefiniteError(n, 1, 0.0)
    scale = scale if scale > 0.0 else 1.0
    jitter = 0.0
    for attempt in range(max_jitter_tries + 1):
        if attempt > 0:
            jitter = scale * JITTER_START * 10.0 ** (attempt - 1)
            if refill is None:
                _restore_lower(c, diag + jitter)
            else:
                refill()
                c[np.diag_indices(n)] += jitter
        blocked = path == "blocked"
        info = _potrf_blocked(c, block_size, n_workers) if blocked else _potrf_lapack(c)
        if info == 0 and np.isfinite(c.diagonal()).all():
            return CholeskyFactor(c, jitter, path)
        if info == 0:  # non-finite entries: jitter cannot help
            raise NotPositiveDefiniteError(n, 1, jitter)
        if attempt == 0 and max_jitter_tries > 0:
            warnings.warn(
                f"The {n}×{n} matrix is not numerically positive definite (leading minor "
                f"{info}); retrying with a diagonal jitter of up to "
                f"{scale * JITTER_START * 10.0 ** (max_jitter_tries - 1):.3g}.",
                NumericalWarning,
                stacklevel=2,
            )
    raise NotPositiveDefiniteError(n, info, jitter)


def cho_solve_inplace(factor: CholeskyFactor, b: FloatArray) -> FloatArray:
    """Solve ``(A + jitter·I) x = b`` with the factor of :func:`cho_factor_inplace`.

    Args:
        factor: the factor.
        b: right-hand sides, (n,) or (n, k) float64; overwritten with the solution when it
            is Fortran-contiguous (a 1-D or (n, 1) array always is).

    Returns:
        ``x``, shaped like ``b`` (``b`` itself when it could be overwritten).
    """
    from scipy.linalg import lapack

    bb = np.asarray(b, dtype=np.float64)
    if bb.ndim not in (1, 2) or bb.shape[0] != factor.n:
        raise ShapeMismatchError("b", f"({factor.n},) or ({factor.n}, k)", bb.shape)
    if factor.n == 0 or bb.size == 0:
        return bb
    b2 = bb.reshape(factor.n, -1, order="F")  # (n, k), a view when Fortran-contiguous
    if not b2.flags.f_contiguous:
        b2 = np.asfortranarray(b2)
    with blas_single_thread():  # memory-bound; OpenBLAS threads only add risk
        x, info = lapack.dpotrs(factor.c, b2, lower=1, overwrite_b=1)
    if info != 0:  # pragma: no cover - only on an illegal argument
        raise ValueError(f"dpotrs failed with info={info}")
    if np.shares_memory(x, bb):
        return bb
    return np.asarray(x).reshape(bb.shape)


# --- factorizations ---------------------------------------------------------------------


def _potrf_lapack(c: FloatArray) -> int:
    """LAPACK ``dpotrf`` on one thread, in place on the lower triangle of ``c`` (Fortran)."""
    from scipy.linalg import lapack

    with blas_single_thread():  # threaded dpotrf: 7-100x slower with a core busy
        out, info = lapack.dpotrf(c, lower=1, overwrite_a=1, clean=0)
    if not np.shares_memory(out, c):  # pragma: no cover - f2py copies non-Fortran input only
        c[...] = out
    return int(info)


def _potrf_blocked(c: FloatArray, nb: int, workers: int) -> int:
    """Blocked right-looking Cholesky, BLAS on one thread, panels spread over ``workers``.

    Each step factors the diagonal block, then solves the panel below it in row chunks and
    updates the trailing matrix one column panel per task, handed out dynamically to a
    pool of Python threads (ctypes releases the GIL), so a core taken by another process
    slows the step by its share only.  Returns LAPACK's ``info``.
    """
    from concurrent.futures import ThreadPoolExecutor

    blas = _blas()
    n = c.shape[0]
    base = c.ctypes.data
    lda = ctypes.byref(ctypes.c_int(n))
    one = ctypes.byref(ctypes.c_double(1.0))
    minus_one = ctypes.byref(ctypes.c_double(-1.0))
    info = ctypes.c_int(0)

    def at(i: int, j: int) -> int:  # address of c[i, j]
        return int(base + 8 * (i + j * n))

    def i32(v: int) -> Any:
        return ctypes.byref(ctypes.c_int(v))

    def solve(k: int, kb: int, i: int, h: int) -> None:  # rows i:i+h of L21 = A21 L11⁻ᵀ
        blas.dtrsm(b"R", b"L", b"T", b"N", i32(h), i32(kb), one, at(k, k), lda, at(i, k), lda)

    def update(k: int, kb: int, j: int, w: int) -> None:  # columns j:j+w of A22 -= L21 L21ᵀ
        blas.dsyrk(b"L", b"N", i32(w), i32(kb), minus_one, at(j, k), lda, one, at(j, j), lda)
        below = n - j - w
        if below > 0:
            blas.dgemm(
                b"N", b"T", i32(below), i32(w), i32(kb), minus_one,
                at(j + w, k), lda, at(j, k), lda, one, at(j + w, j), lda,
            )  # fmt: skip

    with blas_single_thread(), ThreadPoolExecutor(max_workers=workers) as pool:
        for k in range(0, n, nb):
            kb = min(nb, n - k)
            blas.dpotrf(b"L", i32(kb), at(k, k), lda, ctypes.byref(info))
            if info.value != 0:
                return k + info.value
            r = k + kb
            if r == n:
                break
            rows = range(r, n, SOLVE_ROWS)
            for job in [pool.submit(solve, k, kb, i, min(SOLVE_ROWS, n - i)) for i in rows]:
                job.result()
            cols = range(r, n, TASK_COLUMNS)
            for job in [pool.submit(update, k, kb, j, min(TASK_COLUMNS, n - j)) for j in cols]:
                job.result()
    return 0


def _restore_lower(c: FloatArray, diag: FloatArray) -> None:
    """Rebuild the lower triangle of ``c`` from its strict upper one, diagonal ``diag``."""
    n = c.shape[0]
    step = BLOCK_SIZE
    for j0 in range(0, n, step):
        j1 = min(j0 + step, n)
        blk = c[j0:j1, j0:j1]
        il = np.tril_indices(j1 - j0, -1)
        blk[il] = blk.T[il]
        c[j1:, j0:j1] = c[j0:j1, j1:].T
    np.fill_diagonal(c, diag)


def _fortran_view(a: FloatArray) -> FloatArray:
    if not isinstance(a, np.ndarray) or a.ndim != 2 or a.shape[0] != a.shape[1]:
        shape = getattr(a, "shape", None)
        raise ShapeMismatchError("the matrix to factor", "(n, n)", shape)
    if a.dtype != np.float64 or not a.flags.writeable:
        raise InvalidParameterError(
            "a", "cho_factor_inplace", "a writeable float64 array", f"{a.dtype} array"
        )
    if a.flags.f_contiguous:
        return a
    if a.flags.c_contiguous:
        return a.T  # the same symmetric matrix, Fortran-ordered
    raise InvalidParameterError(
        "a", "cho_factor_inplace", "a C- or Fortran-contiguous array", "a strided view"
    )


# --- BLAS plumbing ----------------------------------------------------------------------


@dataclass(frozen=True)
class _Blas:
    dpotrf: Callable[..., None]
    dtrsm: Callable[..., None]
    dsyrk: Callable[..., None]
    dgemm: Callable[..., None]


@cache
def _blas() -> _Blas:
    """Function pointers of scipy's BLAS/LAPACK (``cython_blas``), callable with ctypes.

    They take a leading dimension, so sub-blocks of a matrix are passed without copies.
    ctypes releases the GIL during each call.
    """
    import scipy.linalg.cython_blas as cblas
    import scipy.linalg.cython_lapack as clapack

    get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
    get_pointer.restype = ctypes.c_void_p
    get_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype = ctypes.c_char_p
    get_name.argtypes = [ctypes.py_object]
    ch, i, d, p = ctypes.c_char_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p

    def fn(module: Any, name: str, *argtypes: Any) -> Callable[..., None]:
        capsule = module.__pyx_capi__[name]
        address = get_pointer(capsule, get_name(capsule))
        proto = ctypes.CFUNCTYPE(None, *argtypes)
        return proto(address)

    return _Blas(
        dpotrf=fn(clapack, "dpotrf", ch, i, p, i, i),
        dtrsm=fn(cblas, "dtrsm", ch, ch, ch, ch, i, i, d, p, i, p, i),
        dsyrk=fn(cblas, "dsyrk", ch, ch, i, i, d, p, i, d, p, i),
        dgemm=fn(cblas, "dgemm", ch, ch, i, i, i, d, p, i, p, i, d, p, i),
    )


def default_workers() -> int:
    """Threads for the parallel loops: the CPUs this process may use, at most 8."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cpus = os.cpu_count() or 1
    return max(1, min(MAX_WORKERS, cpus))


@cache
def _controller() -> Any:
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextmanager
def blas_single_thread() -> Iterator[None]:
    """Limit the BLAS libraries (numpy's and scipy's OpenBLAS) to one thread inside the block.

    The limit is process-wide; the parallel loops of this package run their own threads,
    each calling single-threaded BLAS.
    """
    with _controller().limit(limits=1, user_api="blas"):
        yield


# --- the linear law's ridge, Eq. (RWR) ---------------------------------------------------

RCOND_MIN = 1e-10
"""Reciprocal condition number of the normal matrix below which the SVD solves instead."""


def normal_equations(Xw: FloatArray, Yw: FloatArray) -> tuple[FloatArray, FloatArray]:
    """ΦᵀWΦ (d, d) and ΦᵀWU (d, k) of Eq. (RWR) from ``Xw`` = W^½Φ (n, d), ``Yw`` = W^½U.

    The parts of θ = (ΦᵀWΦ + λI)⁻¹ΦᵀWU that do not depend on λ: a sweep over λ on the same
    weighted data assembles them once and calls :func:`ridge_from_normal` per λ.
    """
    A: FloatArray = Xw.T @ Xw  # one symmetric rank-n update (BLAS syrk)
    B: FloatArray = Xw.T @ Yw
    return A, B


def ridge_from_normal(
    gram: FloatArray,
    rhs: FloatArray,
    lam: float,
    weighted: Callable[[], tuple[FloatArray, FloatArray]],
    *,
    stacklevel: int = 2,
) -> FloatArray:
    """θ (d, k) = (ΦᵀWΦ + λI)⁻¹ΦᵀWU, Eq. (RWR), from ``gram`` = ΦᵀWΦ and ``rhs`` = ΦᵀWU.

    ``gram + λI`` (``gram`` itself is not modified) is factored by Cholesky; when it is not
    finite, not positive definite, or its reciprocal condition number (LAPACK ``dpocon``, 1-norm)
    is below :data:`RCOND_MIN`, or the solution is not finite, the ridge is solved instead
    from the SVD of W^½Φ (:func:`svd_ridge`; the minimum-norm least squares for λ = 0) with
    a :class:`NumericalWarning`.  ``weighted()`` gives (W^½Φ, W^½U) for that fallback only,
    so a caller that shares ``gram`` over λ need not keep them.
    """
    d = gram.shape[0]
    A = gram.copy()
    A.flat[:: d + 1] += lam
    theta, reason = cho_solve_checked(A, rhs)
    if theta is not None:
        return theta
    warnings.warn(
        f"The {d}×{d} normal matrix ΦᵀWΦ + λI is {reason} (λ = {lam:g}); solving by SVD"
        + (" (minimum-norm least squares)." if lam == 0 else "."),
        NumericalWarning,
        stacklevel=stacklevel + 1,
    )
    Xw, Yw = weighted()
    return svd_ridge(Xw, Yw, lam)


def cho_solve_checked(A: FloatArray, B: FloatArray) -> tuple[FloatArray | None, str]:
    """X with A X = B for a symmetric A by Cholesky (LAPACK ``dpotrf``/``dpotrs``), when A
    is finite and positive definite, its reciprocal condition number (``dpocon``, 1-norm) is
    at least :data:`RCOND_MIN` and X is finite: (X, ""); else (None, why not: ``overflow``,
    ``singular`` or the condition number), for the caller's fallback."""
    from scipy.linalg import lapack

    if not np.isfinite(A).all():
        return None, "overflow"
    c, info = lapack.dpotrf(A, lower=1, clean=0)
    if info != 0:
        return None, "singular"
    anorm = float(np.abs(A).sum(axis=0).max())  # 1-norm
    rcond, _ = lapack.dpocon(c, anorm, uplo="L")
    if rcond >= RCOND_MIN:
        X, _ = lapack.dpotrs(c, B, lower=1)
        if np.isfinite(X).all():
            return np.asarray(X), ""
    return None, f"reciprocal condition number {rcond:.2g}"


def svd_ridge(Xw: FloatArray, Yw: FloatArray, lam: float) -> FloatArray:
    """The ridge (λ > 0) or minimum-norm (λ = 0) solution from the SVD of ``Xw``."""
    from scipy import linalg

    try:
        Us, s, Vt = linalg.svd(Xw, full_matrices=False, lapack_driver="gesdd")
    except linalg.LinAlgError:  # pragma: no cover - gesdd did not converge
        Us, s, Vt = linalg.svd(Xw, full_matrices=False, lapack_driver="gesvd")
    if lam > 0:
        f = s / (s * s + lam)  # (r,)
    else:
        cutoff = max(Xw.shape) * np.finfo(np.float64).eps * (s[0] if s.size else 0.0)
        f = np.zeros_like(s)
        big = s > cutoff
        f[big] = 1.0 / s[big]
    theta: FloatArray = Vt.T @ (f[:, None] * (Us.T @ Yw))  # (d, k)
    return theta
