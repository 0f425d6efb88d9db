"""Keep numpy's OpenBLAS on one thread for the controller's small matrices.

The MPC and WBC multiply 100x100-sized matrices hundreds of times per simulated second; with OpenBLAS
threads on a loaded 2-core machine those products spin-wait and got 3-6x slower (measured: condensed
MPC build 39 ms -> 6.7 ms median). Setting OPENBLAS_NUM_THREADS=1 before numpy loads does the same;
this works after import too. Process-wide, so it is a controller config switch.
"""
from __future__ import annotations

import ctypes
import glob
import os

import numpy as np

_SYMBOLS = ("scipy_openblas_set_num_threads64_", "openblas_set_num_threads64_", "openblas_set_num_threads")


def limit_blas_threads(n: int = 1) -> bool:
    """Set numpy's OpenBLAS thread count; False if no OpenBLAS was found (nothing changed)."""
    libs_dir = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    for path in glob.glob(os.path.join(libs_dir, "*openblas*.so*")):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SYMBOLS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                return True
    return False
