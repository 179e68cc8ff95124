"""Co-simulation master, system catalogue and tooling around the DP FMUs (FMI only, via FMPy).

Importing the package makes BLAS single-threaded for this process and its children (unless the
user has set the variables): the FMUs run in this interpreter, and their linear algebra is small
(3 x 3 algebra, 15,625-element dot products, a 600 x 450 matrix-vector product per step) but
above OpenBLAS's threading thresholds. Threaded, each such call wakes a second thread; on a
2-core machine with other work that wait costs up to milliseconds per step (measured 10x slower
closed loops, docs/performance.md), and the rounding of a threaded dot product depends on the
thread count. The variables take effect only if numpy is imported after this package.
"""

import os as _os

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
for _name in BLAS_THREAD_VARIABLES:
    _os.environ.setdefault(_name, "1")
