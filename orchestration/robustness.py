"""Robustness map by co-simulation: ``python orchestration/robustness.py --system bcfaa_svd --out DIR``.

::

    python orchestration/robustness.py --system bcfaa_svd --system pid_svd --out maps \\
        [--delay-factors 0.7,0.8,0.9,1,1.1,1.2,1.3] [--latencies 0,0.1,0.2,0.5,1] \\
        [--vessels nominal,mismatch,strong_heavy,strong_light] [--stop-time S] \\
        [--workers N | --scheduler tcp://HOST:8786] [--resume | --overwrite] [--figure-only]

Runs each system over the grid true thrust-delay factor x measurement latency x vessel variant on
the Dask sweep (orchestration/sweep.py), plus one no-delay reference run per vessel, and writes
``DIR/<system>/robustness.csv`` (one row per cell) and ``robustness.png``. Definitions (settles,
reference run, ideal bound): orchestration/analysis/robustness.py and docs/sweeps.md.
Exit status: 0 done, 2 some cells or references failed (not diverged: that is a result), 1 bad input.
"""

import sys
from pathlib import Path

if __package__ in (None, ""):   # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

if __name__ == "__main__":
    # the package's copy, so that Dask pickles the sweep's run_one by reference
    from orchestration.analysis.robustness import main
    sys.exit(main())
