# numpy's own BLAS and LAPACK (the OpenBLAS its wheel bundles), callable from the numba kernels.
"""The routines behind ``numpy.linalg.cholesky``, ``numpy.linalg.solve`` and
float64 ``@``, exposed to nopython code, for kernels that must round as the
numpy reference does (:func:`kernels.phase_one_centre`).

numba's own ``np.dot`` and ``np.linalg`` call scipy's BLAS and LAPACK, a
different OpenBLAS build than numpy's: the same routines, but they round
differently in a few cases in a hundred (measured here: Cholesky factors of
6x6 to 60x60 matrices differ in the last bit in 53 of 300, ``Z' g`` in 7 of
400), and a Newton iteration carries that into its stopping decisions. So
the symbols are taken from numpy's library (ILP64: 64-bit integers) and
registered with LLVM under names of ours; a kernel calls them through
:class:`numba.types.ExternalFunction`, which links by name, so numba's disk
cache keeps working (a ctypes pointer would disable it). :func:`available`
is False when numpy's library or a symbol is not found (a numpy built
against another BLAS); the callers then keep the numpy reference.

Calls are spelled as numpy makes them (``numpy/_core/src/umath/matmul.c.src``,
``numpy/linalg/umath_linalg.cpp``): row-major cblas with the transposition
flags numpy picks from the operands' layout, and column-major LAPACK
buffers, so that OpenBLAS runs the same kernels in the same order.
"""

from __future__ import annotations

import ctypes
import glob
import os

import llvmlite.binding as llvm
import numpy as np
from numba.core import types

#: cblas enums.
ROW_MAJOR, COLUMN_MAJOR = 101, 102
NO_TRANSPOSE, TRANSPOSE = 111, 112

_INT = types.int64
_POINTER = types.voidptr
#: Our name -> (numpy's symbol without prefix and suffix, signature).
_ROUTINES = {
    "grasp_numpy_dgemm": ("cblas_dgemm", types.void(types.intc, types.intc, types.intc, _INT, _INT, _INT,
                                                    types.float64, _POINTER, _INT, _POINTER, _INT, types.float64,
                                                    _POINTER, _INT)),
    "grasp_numpy_dgemv": ("cblas_dgemv", types.void(types.intc, types.intc, _INT, _INT, types.float64, _POINTER,
                                                    _INT, _POINTER, _INT, types.float64, _POINTER, _INT)),
    "grasp_numpy_ddot": ("cblas_ddot", types.float64(_INT, _POINTER, _INT, _POINTER, _INT)),
    # Fortran LAPACK: every argument by reference
    "grasp_numpy_dpotrf": ("dpotrf", types.void(_POINTER, _POINTER, _POINTER, _POINTER, _POINTER)),
    "grasp_numpy_dgesv": ("dgesv", types.void(_POINTER, _POINTER, _POINTER, _POINTER, _POINTER, _POINTER, _POINTER,
                                              _POINTER)),
}
#: numpy's wheels prefix scipy-openblas symbols and suffix the ILP64 ones (only ILP64 is accepted).
_SPELLINGS = {"cblas": ("scipy_{}64_", "{}64_"), "lapack": ("scipy_{}_64_", "{}_64_")}


def _numpy_library() -> ctypes.CDLL | None:
    """numpy's bundled OpenBLAS (already loaded by numpy.linalg), or None."""
    import numpy.linalg  # noqa: F401  (loads it)

    folder = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    for path in sorted(glob.glob(os.path.join(folder, "*openblas*"))):
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    return None


def _register() -> bool:
    """Register every routine of _ROUTINES with LLVM; False when one is missing."""
    library = _numpy_library()
    if library is None:
        return False
    addresses = {}
    for name, (routine, _) in _ROUTINES.items():
        spellings = _SPELLINGS["cblas" if routine.startswith("cblas") else "lapack"]
        functions = [getattr(library, spelling.format(routine), None) for spelling in spellings]
        found = [function for function in functions if function is not None]
        if not found:
            return False
        addresses[name] = ctypes.cast(found[0], ctypes.c_void_p).value
    for name, address in addresses.items():
        llvm.add_symbol(name, address)
    return True


_available = _register()


def available() -> bool:
    """True when numpy's BLAS and LAPACK were found and registered."""
    return _available


dgemm = types.ExternalFunction("grasp_numpy_dgemm", _ROUTINES["grasp_numpy_dgemm"][1])
dgemv = types.ExternalFunction("grasp_numpy_dgemv", _ROUTINES["grasp_numpy_dgemv"][1])
ddot = types.ExternalFunction("grasp_numpy_ddot", _ROUTINES["grasp_numpy_ddot"][1])
dpotrf = types.ExternalFunction("grasp_numpy_dpotrf", _ROUTINES["grasp_numpy_dpotrf"][1])
dgesv = types.ExternalFunction("grasp_numpy_dgesv", _ROUTINES["grasp_numpy_dgesv"][1])
