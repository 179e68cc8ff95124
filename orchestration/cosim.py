"""Run a co-simulation system: ``python orchestration/cosim.py --system bcfaa_svd``.

Builds the FMUs when missing or stale, runs the FMPy master with a progress display, prints a
summary (the DP metrics table for a system with a ``[dp]`` table, the final outputs otherwise) and
writes results.csv, metadata.json, metrics.json and figures to ``--out`` (default
``results/<system>/``). Exit status: 0 ok, 1 bad input or FMU error, 3 divergence.
"""

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):   # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestration import system as system_mod  # noqa: E402
from orchestration.errors import CosimError, DivergenceError  # noqa: E402
from orchestration.metrics import table  # noqa: E402


class SetValue(float):
    """A number given on the command line, keeping its text (a String variable takes the text)."""

    def __new__(cls, text):
        self = super().__new__(cls, text)
        self.text = text
        return self


def parse_set(items):
    """``comp.var=value`` strings -> dict (numbers as float, keeping their text; anything else a string)."""
    out = {}
    for item in items or []:
        ref, sep, value = item.partition("=")
        if not sep or "." not in ref:
            raise system_mod.SystemFileError(f"--set {item!r}: expected component.variable=value")
        try:
            out[ref] = SetValue(value)
        except ValueError:
            out[ref] = value
    return out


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


class Progress:
    """A one-line progress display on stderr (a bar on a terminal, every 10 % otherwise)."""

    def __init__(self, label, stream=sys.stderr):
        self.label, self.stream = label, stream
        self.tty = stream.isatty()
        self._last = -1

    def __call__(self, k, n):
        pct = (100 * k) // n
        if self.tty and pct != self._last:
            bar = "#" * (pct // 4)
            self.stream.write(f"\r{self.label} [{bar:<25}] {pct:3d} % ")
        elif not self.tty and pct // 10 != self._last // 10:
            self.stream.write(f"{self.label}: {pct} %\n")
        self._last = pct
        if k == n and self.tty:
            self.stream.write("\n")
        self.stream.flush()


def list_systems():
    for name in system_mod.catalogue_names():
        try:
            s = system_mod.load(name)
            info = str(s.notes.get("information", "")).split(":", 1)[0]   # what the controller reads
            print(f"{name:<28} {s.description}" + (f" [{info}]" if info else ""))
        except CosimError as exc:
            print(f"{name:<28} (invalid: {exc})")


def main(argv=None):
    p = argparse.ArgumentParser(description="Run a co-simulation system of the catalogue (systems/) or a system file.")
    p.add_argument("--system", help="catalogue name or path to a system .toml")
    p.add_argument("--out", help="output folder (default results/<system>)")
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
        list_systems()
        return 0
    if not args.system:
        p.error("--system is required (or --list)")
    from orchestration.run import run_system
    try:
        start = {**parse_set(args.set), **plant_start(args.delay_factor, args.latency, args.vessel)}
        result = run_system(args.system, out=args.out, stop_time=args.stop_time, step_size=args.step_size,
                            algorithm=args.algorithm, start=start, plot=not args.no_plot,
                            progress=Progress(args.system))
    except CosimError as exc:
        if args.debug:
            raise
        partial = getattr(exc, "result", None)
        kept = ""
        if partial is not None:
            rows = partial.metadata.get("rows", 0)
            kept = (f" (results up to the failure kept in {partial.out_dir}: {rows} rows)" if rows
                    else f" (no results: the run failed before its first communication point; "
                         f"metadata.json in {partial.out_dir})")
        print(f"error: {exc}{kept}", file=sys.stderr)
        return 3 if isinstance(exc, DivergenceError) else 1
    md = result.metadata
    plant = result.system.notes.get("plant")
    if plant:
        print(f"plant: delays used {plant['delays']}" + (f", vessel {plant['vessel']}" if plant["vessel"] else "")
              + "".join(f"\n  rounded to the step: {r}" for r in plant["rounded"]))
    print(f"{result.system.name}: {md['rows']} points, wall {md['wall_time_s']:.1f} s, "
          f"real-time factor {md['real_time_factor']:.0f}")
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
