"""Three LAPACK/BLAS calls that let other threads run: a triangular solve, a matrix
product with accumulation, and a symmetric matrix's eigenvalues.

scipy's wrappers of BLAS and LAPACK (``scipy.linalg.solve_triangular``,
``scipy.linalg.blas.dgemm``) and ``numpy.linalg.eigvalsh`` hold the interpreter's lock
while the library computes, so threads that spend their time in them take turns: on two
cores, two threads of triangular solves or eigenvalues run no faster than one
(``benchmarks/bench_spectral.py``, section "threads"). The planners' threads
(:mod:`fieldsense.planning.planners.hedge`) spend much of their time there.

These functions call the same routines of the same library, scipy's (through the function
pointers ``scipy.linalg.cython_lapack`` and ``cython_blas`` export), with the same
arguments in the same memory order as the wrappers pass them, through :mod:`ctypes`, which
releases the lock for the call. They return the same numbers to the last bit
(``tests/test_nogil.py`` compares them with scipy's and numpy's functions).
"""

from __future__ import annotations

import ctypes
import re
from collections.abc import Callable
from functools import cache
from typing import Any

import numpy as np
from numpy.linalg import LinAlgError
from numpy.typing import NDArray

from fieldsense._typing import Array

_int = ctypes.c_int
_char = ctypes.c_char_p
_ptr = ctypes.c_void_p
_PI = ctypes.POINTER(_int)


@cache
def _routine(module: str, name: str, *argtypes: Any) -> Callable[..., None]:
    """The routine ``name`` of scipy's ``cython_<module>`` as a :mod:`ctypes` function of
    ``argtypes``, after checking that the signature scipy declares for it is that one
    (characters, 32-bit integers and doubles, by pointer)."""
    from scipy.linalg import cython_blas, cython_lapack

    capsules = (cython_lapack if module == "lapack" else cython_blas).__pyx_capi__
    capsule = capsules[name]
    api = ctypes.pythonapi
    api.PyCapsule_GetName.restype = ctypes.c_char_p
    api.PyCapsule_GetName.argtypes = [ctypes.py_object]
    api.PyCapsule_GetPointer.restype = ctypes.c_void_p
    api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
    signature = api.PyCapsule_GetName(capsule)
    spoken = {_char: "char *", _PI: "int *", _ptr: "d *"}
    wanted = "void (" + ", ".join(spoken[a] for a in argtypes) + ")"
    declared = re.sub(r"__pyx_t_\w+_d \*", "d *", signature.decode())
    if declared != wanted or ctypes.sizeof(_int) != 4:  # pragma: no cover - scipy's build
        raise RuntimeError(f"scipy declares {name} as {declared!r}, expected {wanted!r}")
    address = api.PyCapsule_GetPointer(capsule, signature)
    function: Callable[..., None] = ctypes.CFUNCTYPE(None, *argtypes)(address)
    return function


def _i(value: int) -> Any:
    return ctypes.byref(_int(value))


def _p(a: NDArray[Any]) -> int:
    return int(a.ctypes.data)


def solve_triangular(a: NDArray[Any], b: NDArray[Any], lower: bool, trans: bool = False) -> Array:
    """``a^-1 b`` (``a'^-1 b`` with ``trans``) for a triangular ``a`` ``(n, n)`` (its
    ``lower`` or upper triangle read) and ``b`` ``(n,)`` or ``(n, k)``: what
    ``scipy.linalg.solve_triangular(a, b, lower=lower, trans=trans, check_finite=False)``
    returns, to the bit. Raises ``LinAlgError`` on a zero diagonal entry."""
    n = a.shape[0]
    if a.ndim != 2 or a.shape[1] != n or b.shape[0] != n or b.ndim > 2:
        raise ValueError(f"shapes of a {a.shape} and b {b.shape} are incompatible")
    a = np.asarray(a, dtype=np.float64)
    if a.flags.f_contiguous:
        uplo, op = (b"L" if lower else b"U"), (b"T" if trans else b"N")
    else:  # as scipy: the transposed system of the Fortran-ordered transpose
        a = np.ascontiguousarray(a).T
        uplo, op = (b"U" if lower else b"L"), (b"N" if trans else b"T")
    x = np.array(b, dtype=np.float64, order="F", copy=True)
    if x.size == 0:
        return x
    nrhs = 1 if x.ndim == 1 else x.shape[1]
    info = _int(0)
    trtrs = _routine("lapack", "dtrtrs", _char, _char, _char, _PI, _PI, _ptr, _PI, _ptr, _PI, _PI)
    trtrs(uplo, op, b"N", _i(n), _i(nrhs), _p(a), _i(n), _p(x), _i(n), ctypes.byref(info))
    if info.value > 0:
        raise LinAlgError(f"singular matrix: resolution failed at diagonal {info.value - 1}")
    if info.value < 0:  # pragma: no cover - the arguments are built here
        raise ValueError(f"illegal value in argument {-info.value} of trtrs")
    return x


def minus_gram(c: NDArray[Any], sigma: NDArray[Any]) -> Array:
    """``sigma - c' c`` for ``c`` ``(k, m)`` and ``sigma`` ``(m, m)``, as
    ``scipy.linalg.blas.dgemm(-1.0, c, c, beta=1.0, c=sigma, trans_a=1)`` computes it (one
    product accumulated into a copy of ``sigma``), to the bit; in ``sigma``'s memory order
    when it is C- or Fortran-ordered (column-major otherwise)."""
    k, m = c.shape
    if sigma.shape != (m, m):
        raise ValueError(f"shapes of c {c.shape} and sigma {sigma.shape} are incompatible")
    row_major = sigma.flags.c_contiguous and not sigma.flags.f_contiguous
    out = np.array(sigma.T if row_major else sigma, dtype=np.float64, order="F", copy=True)
    if k == 0 or m == 0:
        return out.T if row_major else out
    cf = np.asfortranarray(c, dtype=np.float64)
    gemm = _routine(
        "blas", "dgemm", _char, _char, _PI, _PI, _PI, _ptr, _ptr, _PI, _ptr, _PI, _ptr, _ptr, _PI
    )
    minus, one = ctypes.c_double(-1.0), ctypes.c_double(1.0)
    gemm(
        b"T", b"N", _i(m), _i(m), _i(k), ctypes.byref(minus), _p(cf), _i(k), _p(cf), _i(k),
        ctypes.byref(one), _p(out), _i(m),
    )  # fmt: skip
    return out.T if row_major else out


def eigvalsh(a: NDArray[Any]) -> Array:
    """Eigenvalues, ascending, of the symmetric ``a`` ``(n, n)`` from its lower triangle
    (LAPACK ``dsyevd``, as ``numpy.linalg.eigvalsh`` calls it). Raises ``LinAlgError`` if
    they do not converge."""
    n = a.shape[0]
    if a.ndim != 2 or a.shape[1] != n:
        raise ValueError(f"expected a square matrix, got shape {a.shape}")
    w = np.empty(n)
    if n == 0:
        return w
    f = np.array(a, dtype=np.float64, order="F", copy=True)
    syevd = _routine(
        "lapack", "dsyevd", _char, _char, _PI, _ptr, _PI, _ptr, _ptr, _PI, _PI, _PI, _PI
    )
    info = _int(0)

    def call(work: Array, lwork: int, iwork: NDArray[np.intc], liwork: int) -> None:
        ints = iwork.ctypes.data_as(_PI)
        syevd(b"N", b"L", _i(n), _p(f), _i(n), _p(w), _p(work), _i(lwork), ints, _i(liwork),
              ctypes.byref(info))  # fmt: skip
        if info.value < 0:  # pragma: no cover - the arguments are built here
            raise ValueError(f"illegal value in argument {-info.value} of syevd")

    query, iquery = np.empty(1), np.empty(1, dtype=np.intc)
    call(query, -1, iquery, -1)  # the workspace's size, as numpy asks it
    lwork, liwork = int(query[0]), int(iquery[0])
    call(np.empty(max(lwork, 1)), lwork, np.empty(max(liwork, 1), dtype=np.intc), liwork)
    if info.value > 0:
        raise LinAlgError("eigenvalues did not converge")
    return w
