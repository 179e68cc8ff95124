"""Co-simulation master, system catalogue and tooling around the DP FMUs (FMI only, via FMPy)."""
