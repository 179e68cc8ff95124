"""Analysis tools built on the co-simulation and the sweep (robustness maps, ...).

The command-line entry points stay thin scripts in ``orchestration/`` (``orchestration/robustness.py``).
"""
