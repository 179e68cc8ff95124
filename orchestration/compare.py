"""Draw several runs on one figure set: ``python orchestration/compare.py A B ... [--out DIR] [--run]``.

Each argument is a results folder (containing results.csv and metadata.json) or a catalogue
system name whose results are in ``results/<name>/``. ``--run`` first runs, as ``cosim.py
--system NAME --no-plot`` does, each catalogue system whose results are missing (without it a
missing run is an error that says how to make it). Writes track.png, motion.png, errors.png and
forces.png to ``--out`` (default ``results/compare_<A>_<B>...``) and prints the IAE per DOF.
The DP columns and the desired pose come from each run's metadata.json (its system's ``[dp]``
table); runs of systems without one are refused (they have no DP figures).
"""

import json
import math
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestration.metrics import compute  # noqa: E402
from orchestration.plots import plot_runs  # noqa: E402
from orchestration.results import read_csv  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def load_run(ref, with_dp=False):
    """(label, results, eta_d) of a results folder or catalogue name (``with_dp``: and its [dp] table)."""
    folder = Path(ref)
    if not (folder / "results.csv").exists():
        folder = ROOT / "results" / ref
    csv = folder / "results.csv"
    if not csv.exists():
        raise FileNotFoundError(f"{ref}: no results.csv in {folder} (run "
                                f"`python orchestration/cosim.py --system {ref}` first, or add --run)")
    label = ref
    eta_d = (0.0, 0.0, 0.0)
    dp, types = None, None
    meta = folder / "metadata.json"
    if meta.exists():
        md = json.loads(meta.read_text())
        label = md.get("system", label)
        types = md.get("column_types")
        if "dp" in md:                      # issue 15 on: the declared DP variables
            dp = md["dp"]
            if dp is None:
                raise ValueError(f"{ref}: system {label} declares no DP variables ([dp] table): "
                                 f"nothing to compare on the DP figures")
            eta_d = tuple(float(v) for v in dp["eta_d"])
        else:                               # older results: the catalogue's names
            start = md.get("components", {}).get("controller", {}).get("start", {})
            eta_d = tuple(float(start.get(v, 0.0)) for v in ("x_d", "y_d", "psi_d"))
    run = (label, read_csv(csv, types), eta_d)
    return (run, dp) if with_dp else run


def run_missing(refs):
    """Run, one after another, each ref that is a catalogue system without results.csv in
    results/<name>/ (a folder that exists is left as it is). Returns 0, or cosim.py's exit status
    of the first run that fails."""
    from orchestration import cosim
    from orchestration.system import catalogue_names

    names = set(catalogue_names())
    for ref in refs:
        if (Path(ref) / "results.csv").exists() or (ROOT / "results" / ref / "results.csv").exists():
            continue
        if ref not in names:
            continue                  # load_run reports it
        print(f"compare.py: {ref} has no results yet: running it", file=sys.stderr)
        code = cosim.main(["--system", ref, "--no-plot"])
        if code:
            return code
    return 0


def main(argv=None):
    from orchestration import cli
    p = cli.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="results folders or catalogue system names")
    p.add_argument("--out", help="output folder for the figures")
    p.add_argument("--title", default="", help="figure title suffix")
    p.add_argument("--run", action="store_true",
                   help="run each catalogue system whose results/<name>/ is missing first (as cosim.py --no-plot)")
    args = p.parse_args(argv)
    if args.run:
        code = run_missing(args.runs)
        if code:
            return code
    try:
        loaded = [load_run(r, with_dp=True) for r in args.runs]
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    runs = [run for run, _ in loaded]
    dps = [dp for _, dp in loaded]
    # one figure set draws one set of columns: those of the first run (all runs must have them)
    dp = dps[0]
    for (label, res, _), ref in zip(runs, args.runs):
        wanted = (dp or {}).get("pose", ("vessel.x", "vessel.y", "vessel.psi"))
        missing = [c for c in wanted if c not in res.dtype.names]
        if missing:
            print(f"error: {ref}: results.csv has no column {missing[0]} (the DP pose of {runs[0][0]})",
                  file=sys.stderr)
            return 1
    out = Path(args.out) if args.out else ROOT / "results" / ("compare_" + "_".join(Path(r).name for r in args.runs))
    files = plot_runs(runs, out, title=args.title, dp=dp)
    print(f"{'run':<28}{'IAE x [m s]':>14}{'IAE y [m s]':>14}{'IAE psi [deg s]':>17}")
    for (label, res, eta_d), run_dp in zip(runs, dps):
        m = compute(res, eta_d, dp=run_dp)
        print(f"{label:<28}{m['x']['IAE']:>14.4g}{m['y']['IAE']:>14.4g}{math.degrees(m['psi']['IAE']):>17.4g}")
    for f in files:
        print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
