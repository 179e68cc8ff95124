"""Draw several runs on one figure set: ``python orchestration/compare.py A B ... [--out DIR]``.

Each argument is a results folder (containing results.csv and metadata.json) or a catalogue
system name whose results are in ``results/<name>/``. Writes motion.png, errors.png and
forces.png to ``--out`` (default ``results/compare_<A>_<B>...``) and prints the IAE per DOF.
"""

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestration.metrics import compute  # noqa: E402
from orchestration.plots import plot_runs  # noqa: E402
from orchestration.results import read_csv  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def load_run(ref):
    """(label, results, eta_d) of a results folder or catalogue name."""
    folder = Path(ref)
    if not (folder / "results.csv").exists():
        folder = ROOT / "results" / ref
    csv = folder / "results.csv"
    if not csv.exists():
        raise FileNotFoundError(f"{ref}: no results.csv in {folder} (run "
                                f"`python orchestration/cosim.py --system {ref}` first)")
    label = ref
    eta_d = (0.0, 0.0, 0.0)
    meta = folder / "metadata.json"
    if meta.exists():
        md = json.loads(meta.read_text())
        label = md.get("system", label)
        start = md.get("components", {}).get("controller", {}).get("start", {})
        eta_d = tuple(float(start.get(v, 0.0)) for v in ("x_d", "y_d", "psi_d"))
    return label, read_csv(csv), eta_d


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="results folders or catalogue system names")
    p.add_argument("--out", help="output folder for the figures")
    p.add_argument("--title", default="", help="figure title suffix")
    args = p.parse_args(argv)
    try:
        runs = [load_run(r) for r in args.runs]
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out) if args.out else ROOT / "results" / ("compare_" + "_".join(Path(r).name for r in args.runs))
    files = plot_runs(runs, out, title=args.title)
    print(f"{'run':<28}{'IAE x [m s]':>14}{'IAE y [m s]':>14}{'IAE psi [rad s]':>17}")
    for label, res, eta_d in runs:
        m = compute(res, eta_d)
        print(f"{label:<28}{m['x']['IAE']:>14.4g}{m['y']['IAE']:>14.4g}{m['psi']['IAE']:>17.4g}")
    for f in files:
        print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
