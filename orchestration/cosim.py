"""Run a co-simulation system: ``python orchestration/cosim.py --system bcfaa_svd``.

Builds the FMUs when missing or stale (and says so), runs the FMPy master with a progress line,
prints a summary (the DP metrics table for a system with a ``[dp]`` table, the final outputs
otherwise) and writes results.csv, metadata.json, metrics.json and figures to ``--out`` (default
``results/<system>/``; a run with ``--set``, ``--delay-factor``, ``--latency``, ``--vessel``,
``--step-size`` or ``--algorithm`` writes to ``results/<system>__<what changed>/`` instead, see
:func:`default_out`).

Exit status: 0 ok (also when an FMU asked to end the simulation early: the run ends there), 1 bad
input (usage errors included) or FMU error, 3 divergence, 130 interrupted (SIGINT, Ctrl-C: the rows
recorded so far are kept).
"""

import hashlib
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

if __package__ in (None, ""):   # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestration import system as system_mod  # noqa: E402
from orchestration.errors import CosimError, DivergenceError, Interrupted  # noqa: E402
from orchestration.metrics import table  # noqa: E402
from orchestration.cli import (ArgumentParser, EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED,  # noqa: E402
                               EXIT_OK)


class SetValue(float):
    """A number given on the command line, keeping its text (a String variable takes the text)
    and the option as the user typed it (``option``: the error messages echo it)."""

    def __new__(cls, text, option=None):
        self = super().__new__(cls, text)
        self.text = text
        self.option = option
        return self

    def __repr__(self):
        return self.text


class SetText(str):
    """A non-numeric ``--set`` value, with the option as the user typed it."""

    def __new__(cls, text, option=None):
        self = super().__new__(cls, text)
        self.option = option
        return self


def parse_set(items):
    """``comp.var=value`` strings -> dict (numbers as float, keeping their text; anything else a string)."""
    out = {}
    for item in items or []:
        ref, sep, value = item.partition("=")
        if not sep or "." not in ref:
            raise system_mod.SystemFileError(f"--set {item}: expected component.variable=value")
        try:
            out[ref] = SetValue(value, option=item)
        except ValueError:
            out[ref] = SetText(value, option=item)
    return out


def _safe(text):
    """A file-name-safe form of an option's text (letters, digits, . = + - kept; others as _)."""
    return re.sub(r"[^A-Za-z0-9.=+\-]+", "_", text).strip("_")


def default_out(system, args):
    """``results/<system>`` for a run as the system file says; ``results/<system>__<changes>`` for
    one with ``--set``, ``--delay-factor``, ``--latency``, ``--vessel``, ``--step-size`` or
    ``--algorithm``, the changes in command-line order, e.g.
    ``results/bcfaa_svd__vessel.x0=-20__environment.wind_speed=15``. Names longer than 100
    characters are cut and end in a hash of the full text (still one folder per set of changes).
    """
    parts = [f"{item}" for item in args.set or []]
    parts += [f"delay_factor.{item}" for item in args.delay_factor or []]
    parts += [f"latency.{item}" for item in args.latency or []]
    if args.vessel:
        parts.append(f"vessel={args.vessel}")
    if args.step_size is not None:
        parts.append(f"step_size={args.step_size:g}")
    if args.algorithm:
        parts.append(f"algorithm={args.algorithm}")
    name = Path(system).stem if system.endswith(".toml") else system
    if not parts:
        return ROOT / "results" / name
    tail = "__".join(_safe(p) for p in parts)
    if len(tail) > 100:
        tail = tail[:88] + "__" + hashlib.sha256("\0".join(parts).encode()).hexdigest()[:10]
    return ROOT / "results" / f"{name}__{tail}"


def plant_start(delay_factors=(), latencies=(), vessel=None):
    """``--delay-factor CONN=C``, ``--latency CONN=L``, ``--vessel NAME`` -> ``plant.*`` start keys
    (orchestration.system.with_plant: only the connections and the vessel change, never the
    controller)."""
    out = {}
    for option, key, items in (("--delay-factor", "delay_factor", delay_factors), ("--latency", "latency", latencies)):
        for item in items or []:
            conn, sep, value = item.partition("=")
            try:
                out[f"plant.{key}.{conn.strip()}"] = float(value)
            except ValueError:
                sep = ""
            if not sep or not conn.strip():
                raise system_mod.SystemFileError(f"{option} {item!r}: expected CONNECTION=NUMBER "
                                                 f"(e.g. {'thrust=1.1' if key == 'delay_factor' else 'measurement=0.5'})")
    if vessel is not None:
        out["plant.vessel"] = vessel
    return out


def report_failure(exc, out):
    """Print the one line a failed or interrupted run ends with; return its exit status.

    ``exc``: an :class:`Interrupted` (SIGINT during the run: the rows so far are kept), a
    ``KeyboardInterrupt`` (before the run: loading the system, building the FMUs) or another
    :class:`CosimError` (bad input, an FMU error, divergence; the partial result, if any, kept)."""
    partial = getattr(exc, "result", None)
    if isinstance(exc, Interrupted):
        rows = partial.metadata.get("rows", 0) if partial is not None else 0
        where = partial.out_dir / "results.csv" if partial is not None else out / "results.csv"
        print(f"{exc}; {rows} rows kept in {where}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if isinstance(exc, KeyboardInterrupt):
        csv = out / "results.csv"
        print("interrupted" + (f"; results so far in {csv}" if csv.exists() else " before the run started; nothing written"),
              file=sys.stderr)
        return EXIT_INTERRUPTED
    kept = ""
    if partial is not None:
        rows = partial.metadata.get("rows", 0)
        kept = (f" (results up to the failure kept in {partial.out_dir}: {rows} rows)" if rows
                else f" (no results: the run failed before its first communication point; "
                     f"metadata.json in {partial.out_dir})")
    print(f"error: {exc}{kept}", file=sys.stderr)
    return EXIT_DIVERGED if isinstance(exc, DivergenceError) else EXIT_BAD_INPUT


def list_systems():
    for name in system_mod.catalogue_names():
        try:
            s = system_mod.load(name)
            info = str(s.notes.get("information", "")).split(":", 1)[0]   # what the controller reads
            print(f"{name:<28} {s.description}" + (f" [{info}]" if info else ""))
        except CosimError as exc:
            print(f"{name:<28} (invalid: {exc})")


def main(argv=None):
    p = ArgumentParser(description="Run a co-simulation system of the catalogue (systems/) or a system file.")
    p.add_argument("--system", help="catalogue name or path to a system .toml")
    p.add_argument("--out", help="output folder (default results/<system>, or results/<system>__<changes> "
                   "with --set, --delay-factor, --latency, --vessel, --step-size, --algorithm)")
    p.add_argument("--stop-time", type=float, help="override the stop time [s]")
    p.add_argument("--step-size", type=float, help="override the communication step [s]")
    p.add_argument("--algorithm", choices=system_mod.ALGORITHMS, help="master ordering")
    p.add_argument("--set", action="append", metavar="COMP.VAR=VALUE", help="start value (repeatable)")
    p.add_argument("--delay-factor", action="append", metavar="CONN=C",
                   help="the plant's true delays of connection CONN are C x those of the system file, "
                   "rounded to the step (the controller's T_x/T_y/T_n are unchanged; repeatable)")
    p.add_argument("--latency", action="append", metavar="CONN=L",
                   help="add L seconds of delay to every element of connection CONN, e.g. measurement=0.5 "
                   "(rounded to the step; repeatable)")
    p.add_argument("--vessel", metavar="NAME", help="vessel variant: " + ", ".join(system_mod.vessel_variants())
                   + " (systems/base/vessel/)")
    p.add_argument("--no-plot", action="store_true", help="do not draw figures")
    p.add_argument("--list", action="store_true", help="list the catalogue, one line per system")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    args = p.parse_args(argv)
    if args.list:
        try:
            list_systems()
            sys.stdout.flush()
        except BrokenPipeError:          # `cosim.py --list | head`: the reader has what it wants
            import os
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    if not args.system:
        p.error("--system is required (or --list)")
    from orchestration.progress import RunProgress
    from orchestration.run import run_system
    out = Path(args.out) if args.out else default_out(args.system, args)
    progress = None
    try:
        start = {**parse_set(args.set), **plant_start(args.delay_factor, args.latency, args.vessel)}
        h = args.step_size or system_mod.load(args.system).experiment["step_size"]
        progress = RunProgress(Path(args.system).stem, h)
        result = run_system(args.system, out=out, stop_time=args.stop_time, step_size=args.step_size,
                            algorithm=args.algorithm, start=start, plot=not args.no_plot,
                            progress=progress, verbose=True)
    except (CosimError, KeyboardInterrupt) as exc:
        if progress is not None:
            progress.close()
        if args.debug:
            raise
        return report_failure(exc, out)
    md = result.metadata
    plant = result.system.notes.get("plant")
    if plant:
        print(f"plant: delays used {plant['delays']}" + (f", vessel {plant['vessel']}" if plant["vessel"] else "")
              + "".join(f"\n  rounded to the step: {r}" for r in plant["rounded"]))
    if md.get("stopped"):
        st = md["stopped"]
        print(f"stopped at t = {st['t']:g} s: {st['reason']}; the run ends there (as FMPy's simulate_fmu)")
    rtf = md["real_time_factor"]
    print(f"{result.system.name}: {md['rows']} points, wall {md['wall_time_s']:.1f} s"
          + (f", real-time factor {rtf:.0f}" if rtf else ""))
    if result.metrics:
        print(table(result.metrics))
    else:
        print("no [dp] table in the system: no DP metrics. Final values:")
        last = result.results[-1] if result.results is not None and len(result.results) else None
        if last is not None:
            for name in result.results.dtype.names[1:]:
                value = last[name].item() if hasattr(last[name], "item") else last[name]
                print(f"  {name} = {value:.6g}" if type(value) is float else f"  {name} = {value!r}")
    print(f"results in {result.out_dir}")
    return EXIT_OK


def _main_piped():
    """``main()`` for the command line: output into a pipe that closes early (``cosim.py ... | head``)
    ends quietly (Python's advice for SIGPIPE), the run's files being written already."""
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = EXIT_OK
    return code


if __name__ == "__main__":
    sys.exit(_main_piped())
