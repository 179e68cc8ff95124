"""DP capability analysis (DNV-ST-0111 Level 3 style on Dask, Level 1 style quasi-static reference).

::

    python orchestration/capability.py --system pid_svd_thrusters --system bcfaa_svd_thrusters \\
        [--heading-step 10] [--stop-time 300] [--transient 100] [--position 5] [--heading 3] \\
        [--bisect 2] [--workers N | --scheduler tcp://HOST:8786] --out DIR [--resume | --overwrite]
    python orchestration/capability.py --level 3 --system bcfaa_sea --system pid_sea \\
        [--seeds 1,2,3 | --n-seeds 3] [--ramp 900] [--window 10800] [--failures all|worst|intact] \\
        [--step-size H] [--set comp.var=value] --out DIR
    python orchestration/capability.py --level 1 --system bcfaa_sea --failures all --out DIR

Per heading of the collinear environment off the bow: the highest Beaufort number of DNV-ST-0111
Table 2-1 (and, by bisection, the limiting wind speed with the sea state scaled along the table) at
which each system keeps station in the time domain, and the quasi-static limits. Three protocols of
one loop: today's (``--protocol regular``, the default: one deterministic regular-sea run per
condition), Level 3 (``--level 3``: per seed a build-up ramp and a judged window in the irregular
sea) and Level 1 (``--level 1``: the quasi-static balance only, no simulation); ``--failures`` adds
each redundancy group's single failure and the worst-case envelope. Code and method:
orchestration/analysis/capability.py; docs/capability.md. Exit status: 0 every search complete,
2 some runs failed or searches are incomplete, 1 bad input.
"""

import json
import sys
from pathlib import Path

if __package__ in (None, ""):   # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestration.build import DEFAULT_OUT  # noqa: E402
from orchestration.errors import CosimError, SystemFileError  # noqa: E402


def _value(text):
    """A --set value: int, float, or the string."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def main(argv=None):
    from orchestration.analysis import capability as cap

    from orchestration import cli
    p = cli.ArgumentParser(description="DP capability per heading: time domain on Dask against the "
                                "quasi-static balance (docs/capability.md).")
    p.add_argument("--system", action="append", help="catalogue system with thrusters (repeatable)")
    p.add_argument("--heading-step", type=float, default=10.0, help="heading grid step [deg] (<= 10)")
    p.add_argument("--headings", help="explicit headings [deg off the bow], comma-separated (instead of the grid)")
    p.add_argument("--protocol", choices=("regular", "level3", "level1"), help="regular (default: one 300 s "
                   "regular-sea run per condition) | level3 (seeds x (ramp + window) in the irregular sea) | level1 "
                   "(quasi-static only)")
    p.add_argument("--level", type=int, choices=(1, 3), help="--level 3 = --protocol level3, --level 1 = level1")
    p.add_argument("--seeds", help="Level 3: seeds of the irregular sea and sensors, comma-separated (default 1,2,3)")
    p.add_argument("--n-seeds", type=int, help="Level 3: seeds 1..N (instead of --seeds)")
    p.add_argument("--ramp", type=float, default=900.0, help="Level 3: build-up ramp, not judged [s] (default 900)")
    p.add_argument("--window", type=float, default=10800.0, help="Level 3: assessed window [s] (default 10800)")
    p.add_argument("--failures", choices=("intact", "all", "worst"), help="intact | all (intact and each "
                   "redundancy group's failure; the default of level 3 and 1 when the layout has groups) | worst "
                   "(intact and, per heading, the group of the lowest static limit)")
    p.add_argument("--guess", help="first Beaufort number of every search, or per heading HEADING:BF,... "
                   "(e.g. 0:9,90:5; default: the bare static limit of its failure case)")
    p.add_argument("--guess-offset", type=int, default=0, help="first Beaufort number = the bare static "
                   "limit + N (e.g. -3 for an honest system in Level 3; --resume keeps the recorded one)")
    p.add_argument("--set", action="append", default=[], metavar="COMP.VAR=VALUE",
                   help="extra start value of every run (repeatable)")
    p.add_argument("--keep-results", action="store_true", help="Level 3: keep every run's results.csv "
                   "(default: only runs/<id>/window.npz, the window's samples and a 1-s series)")
    p.add_argument("--stop-time", type=float, default=300.0, help="length of each run [s] (default 300)")
    p.add_argument("--step-size", type=float, help="override the communication step [s]")
    p.add_argument("--transient", type=float, default=cap.Criterion.transient_s,
                   help="initial transient not judged [s] (default 100)")
    p.add_argument("--position", type=float, default=cap.Criterion.position_m,
                   help="allowed distance from the set-point after the transient [m] (default 5)")
    p.add_argument("--heading", type=float, default=cap.Criterion.heading_deg,
                   help="allowed heading error after the transient [deg] (default 3)")
    p.add_argument("--bisect", type=int, help="bisection steps on the wind speed (default 2; with --resume: "
                   "the recorded one; another value reuses every run and refines or stops the searches)")
    p.add_argument("--wave-amplitude-rule", choices=("energy", "height"), default="energy",
                   help="regular wave of (Hs, Tp): energy a = Hs/(2 sqrt 2) (default) | height a = Hs/2")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="use the Dask cluster at this scheduler address")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="complete the analysis in DIR, rerunning nothing done")
    p.add_argument("--overwrite", action="store_true", help="start again even if DIR/runs.csv exists")
    p.add_argument("--fmu-dir", default=str(DEFAULT_OUT), help="where the client builds the FMUs")
    p.add_argument("--max-runs", type=int, help="stop submitting after N new runs (an interrupted analysis)")
    p.add_argument("--report", metavar="FILE.md", help="also write the generated markdown section here")
    p.add_argument("--figure-copy", metavar="FILE.png", help="copy the polar plot here (linked from --report)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    args = p.parse_args(argv)
    import signal

    def _terminate(signum, frame):        # SIGTERM (kill) ends the analysis like Ctrl-C: runs.csv kept
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    try:
        protocol = args.protocol or {None: None, 1: "level1", 3: "level3"}[args.level]
        if args.protocol and args.level and protocol != {1: "level1", 3: "level3"}[args.level]:
            p.error(f"--protocol {args.protocol} and --level {args.level} disagree")
        if args.guess is not None:
            args.guess = cap.parse_guess(args.guess)
        seeds = None
        if args.seeds:
            try:
                seeds = [int(x) for x in args.seeds.split(",")]
            except ValueError:
                raise SystemFileError(f"--seeds {args.seeds!r}: expected integers, comma-separated") from None
        elif args.n_seeds is not None:
            if args.n_seeds < 1:
                p.error("--n-seeds must be >= 1")
            seeds = list(range(1, args.n_seeds + 1))
        if args.resume and not args.system:
            spec_path = Path(args.out) / cap.SPEC
            if not spec_path.exists():
                raise SystemFileError(f"--resume without --system needs {spec_path}")
            spec = json.loads(spec_path.read_text())
            args.system = spec["systems"]
            protocol = spec.get("protocol", "regular")
            c = spec["criterion"]
            args.transient, args.position, args.heading = c["transient_s"], c["position_m"], c["heading_deg"]
            args.stop_time, args.step_size = spec["experiment"]["stop_time"], spec["experiment"]["step_size"]
            if protocol == "level3":
                args.ramp, args.window = c["transient_s"], spec["experiment"]["stop_time"] - c["transient_s"]
                seeds = seeds or spec.get("seeds")
            if args.bisect is None:
                args.bisect = spec.get("bisect", 2)
            args.failures = args.failures or spec.get("failures")
            # the same first guesses as before (another guess would ask for other conditions)
            if args.guess is None and not args.guess_offset:
                args.guess, args.guess_offset = spec.get("guess"), spec.get("guess_offset") or 0
            headings = spec["headings"]
            args.wave_amplitude_rule = spec["set"].get("environment.wave_amplitude_rule", args.wave_amplitude_rule)
            base = cap.AT_SET_POINT.keys() | cap.ENV_DEFAULTS.keys() | cap.LEVEL3_ENV.keys() | {
                "environment.wave_amplitude_rule"}
            start = {k: v for k, v in spec["set"].items() if k not in base}
        else:
            headings = None
            start = {}
            for item in args.set:
                key, eq, value = item.partition("=")
                if not eq or "." not in key:
                    raise SystemFileError(f"--set {item!r}: expected COMP.VAR=VALUE")
                start[key.strip()] = _value(value.strip())
        protocol = protocol or "regular"
        if not args.system:
            p.error("--system is required (repeatable)")
        if args.bisect is None:
            args.bisect = 2
        if args.bisect < 0:
            p.error("--bisect must be >= 0")
        if args.failures is None:
            args.failures = "intact"
            if protocol in ("level3", "level1"):
                from orchestration import system as system_mod

                layout, _ = cap._layout_of(system_mod.load(args.system[0]))
                if cap.redundancy_groups(layout):
                    args.failures = "all"
                else:
                    print("note: the thruster layout defines no redundancy groups: intact only", file=sys.stderr)
        criterion = cap.Criterion(position_m=args.position, heading_deg=args.heading, transient_s=args.transient)
        if headings is None and args.headings:
            try:
                headings = [float(h) for h in args.headings.split(",")]
            except ValueError:
                raise SystemFileError(f"--headings {args.headings!r}: expected numbers [deg], comma-separated") from None
        if headings is None:
            headings = cap.heading_grid(args.heading_step)
        a = cap.run_analysis(args.system, args.out, headings=headings, criterion=criterion,
                             stop_time=args.stop_time, step_size=args.step_size, bisect=args.bisect,
                             workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                             overwrite=args.overwrite, fmu_dir=args.fmu_dir, rule=args.wave_amplitude_rule,
                             max_runs=args.max_runs, protocol=protocol, seeds=seeds or (1, 2, 3),
                             ramp=args.ramp, window=args.window, failures=args.failures, start=start or None,
                             keep_results=args.keep_results, guess=args.guess, guess_offset=args.guess_offset)
    except (CosimError, ValueError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished runs are kept in {Path(args.out) / cap.RUNS_CSV}; "
              f"--resume --out {args.out} completes the analysis", file=sys.stderr)
        return 130
    print(a.table)
    extra = []
    if args.figure_copy:
        import shutil

        Path(args.figure_copy).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(a.figure, args.figure_copy)
        for fig in a.figures:        # the per-system polar pairs beside it: FILE_<figure name>.png
            dest = Path(args.figure_copy).with_name(f"{Path(args.figure_copy).stem}_{Path(fig).stem}.png")
            shutil.copyfile(fig, dest)
            extra.append(dest)
    if args.report:
        import os

        rel = lambda f: os.path.relpath(f, Path(args.report).parent)  # noqa: E731
        link = rel(args.figure_copy) if args.figure_copy else None
        cmd = "python orchestration/capability.py " + " ".join(sys.argv[1:] if argv is None else argv)
        Path(args.report).write_text(cap.markdown_report(a, figure_link=link, command=cmd,
                                                         extra_links=[rel(f) for f in extra]))
    incomplete = [r for r in a.rows for k, v in r.items() if k.endswith(".status") and v != "done"]
    print(f"{len(a.headings)} headings x {len(a.systems)} systems; {len(a.runs)} runs in {a.out_dir / cap.RUNS_CSV} "
          f"({a.executed} run now); wall time {a.wall_time_s:.1f} s (+ {a.setup_time_s:.1f} s cluster start, FMU "
          f"broadcast and quasi-static curves); {len(incomplete)} searches incomplete")
    print(f"results: {a.out_dir / cap.HEADINGS_CSV}, figure {a.figure}"
          + "".join(f", {f}" for f in a.figures)
          + (f"; per condition: {a.out_dir / cap.CONDITIONS_CSV}" if a.conditions else ""))
    return 2 if incomplete else 0


if __name__ == "__main__":
    # the module's own copy, so that Dask pickles the task functions by reference
    from orchestration.capability import main as _main
    sys.exit(_main())
