"""Which BLAS kernel this process runs and what the compiled kernels' load-time checks must find on
it (issue 27: the kernel tests pass on any CPU / BLAS and say which path ran).

numpy's wheel bundles OpenBLAS, which picks its kernels at run time from the CPU, or from
``OPENBLAS_CORETYPE``. dpcosim/kernels.py checks at load whether the lanes replay of
``_kernels_jit.horizon_lanes`` reproduces that kernel's dgemv (``ROUTINES[5]``) and whether the
trimmed product of ``horizon_product`` does (``ROUTINES[6]``); either may fail on another kernel, and
the exact mode then falls back to a path that still gives numpy's bits (docs/performance.md).
What each check must find is a measured fact per kernel, typed here (OpenBLAS of numpy's wheel on
this machine's AMD EPYC, AVX-512; ``OPENBLAS_CORETYPE=Zen`` selects the Haswell kernel,
``Prescott`` the Katmai one, unset the SkylakeX one):

=========== ============= ================
core        lanes replay  trimmed product
=========== ============= ================
Haswell     reproduced    reproduced
SkylakeX    reproduced    reproduced
Sandybridge not (no FMA)  reproduced
Katmai      not           reproduced
=========== ============= ================

On a kernel outside the table the tests assert what holds on any: every path numpy's bits where
the check kept it, rounding where a path is forced that the check dropped.
"""

import ctypes
import glob
import os

import numpy as np

LANES_REPLAYED = {"Haswell": True, "SkylakeX": True, "Sandybridge": False, "Katmai": False}
TRIMMED_REPRODUCED = {"Haswell": True, "SkylakeX": True, "Sandybridge": True, "Katmai": True}


def openblas_core():
    """Name of the kernel the wheel's OpenBLAS runs in this process (e.g. 'Haswell'), or None."""
    libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas64_*"))
    if not libs:
        return None
    try:
        f = ctypes.CDLL(libs[0]).scipy_openblas_get_corename64_
    except (OSError, AttributeError):
        return None
    f.restype = ctypes.c_char_p
    return f().decode()


def describe(kernels):
    """One line: the BLAS kernel, the switch and the kernels' status (what runs)."""
    return (f"OpenBLAS core {openblas_core()} (OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '')!r}), "
            f"DPCOSIM_NUMBA={os.environ.get('DPCOSIM_NUMBA', '')!r}: {kernels.status()}")


def expected_paths():
    """(lanes replay kept, trimmed product kept) this kernel must give, None where not measured."""
    core = openblas_core()
    return LANES_REPLAYED.get(core), TRIMMED_REPRODUCED.get(core)
