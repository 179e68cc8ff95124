"""The 1000x question with figures from one run (issue 25): ``python benchmarks/ceiling.py``.

In one process, so that every figure sees the same load:

1. **the floor of one FMI call** into a pythonfmu FMU (``benchmarks/fmi_floor.py``'s minimal slave:
   6 Real inputs, 1 Real output, a doStep that returns at once; raw ctypes on FMPy's function
   pointers with the arrays allocated once, as ``orchestration.fmu.Slave`` calls them): getReal,
   setReal, doStep [us per call], minimum of ``--repeat`` x ``--number`` calls;
2. **the realistic loop** (``bcfaa_sea``, the honest BCFAA system in the BF 6 irregular sea, at
   each step of ``--steps``, warm): its real-time factor (median of ``--reps`` runs, uninstrumented),
   and one instrumented run with every FMI call of the master counted and timed per FMU and per
   kind (getReal / setReal / doStep / the typed Integer-Boolean calls), the master being the loop
   minus all FMI calls;
3. **the arithmetic**: each FMU's calls per step times the floor of its kind is what that FMU
   costs with zero physics; their sum, plus the master's measured routing, is the cheapest step a
   loop of these pythonfmu FMUs can make, so h / that is the highest real-time factor reachable
   at step h with pythonfmu FMUs, even with zero physics (an upper bound: the floor slave's calls
   carry 1 and 6 variables, the real FMUs' more, and the floor is a tight loop's, with the call
   path in the caches).
"""

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import orchestration  # noqa: E402,F401  (first: single-threaded BLAS)

import fmi_floor  # noqa: E402
import realistic  # noqa: E402
from orchestration.master import Master  # noqa: E402
from benchmarks.instrument import time_fmi_calls  # noqa: E402
from orchestration import system as system_mod  # noqa: E402

KINDS = {"get_real": "getReal", "set_real": "setReal", "do_step": "doStep", "get_typed": "getInteger/Boolean",
         "set_typed": "setInteger/Boolean"}


def counted_run(system, fmus):
    """One co-simulation with every FMI call of the master counted and timed: (timing, {fmu: {kind:
    [calls, seconds]}})."""
    master = Master(system, {k: str(v) for k, v in fmus.items()})
    calls = time_fmi_calls(master, tuple(KINDS))
    master.run(lambda row: None, logging_on=False)
    per = {}
    for (name, meth), (seconds, n) in calls.items():
        per.setdefault(name, {})[meth] = [n, seconds]
    return master.timing, per


def floor_figures(number, repeat):
    """getReal / setReal / doStep of the minimal pythonfmu slave, raw ctypes [us per call]."""
    with tempfile.TemporaryDirectory(prefix="ceiling_") as tmp:
        fig = fmi_floor.measure(fmi_floor.build_floor(tmp), number, repeat)
    return {"get_real": fig["getReal 1, raw ctypes, arrays once"], "set_real": fig["setReal 6, raw ctypes, arrays once"],
            "do_step": fig["doStep, raw ctypes"], "ctypes": fig["ctypes call, no FMU work (fmi2GetTypesPlatform)"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=300.0, help="simulated time of each loop run [s]")
    ap.add_argument("--reps", type=int, default=3, help="uninstrumented runs per step (median)")
    ap.add_argument("--steps", default="0.1,0.5", help="communication steps of the realistic loop [s]")
    ap.add_argument("--number", type=int, default=20000, help="floor: calls per run")
    ap.add_argument("--repeat", type=int, default=5, help="floor: runs (the minimum is reported)")
    args = ap.parse_args(argv)
    from orchestration.build import ensure_fmus

    fmus = ensure_fmus(quiet=True)
    load = [os.getloadavg()[0]]
    floor = floor_figures(args.number, args.repeat)
    # typed calls: a getReal's floor (the same bridge; pythonfmu's getters differ only by type)
    floor["get_typed"], floor["set_typed"] = floor["get_real"], floor["set_real"]
    print(f"FMI floor (minimal pythonfmu slave, raw ctypes, min of {args.repeat} x {args.number} calls; load "
          f"{load[0]:.1f}): getReal {floor['get_real']:.2f} us, setReal {floor['set_real']:.2f} us, doStep "
          f"{floor['do_step']:.2f} us (a bare ctypes call {floor['ctypes']:.2f} us)")
    head = system_mod.with_overrides(system_mod.load(realistic.HEADLINE), stop_time=args.stop, step_size=0.1)
    realistic.run(system_mod.with_overrides(head, stop_time=10.0), fmus)                  # warm
    head_loops = [realistic.run(head, fmus)[0]["loop_s"] for _ in range(args.reps)]
    head_rtf = args.stop / statistics.median(head_loops)
    print(f"headline loop {realistic.HEADLINE} at h = 0.1 s, {args.stop:g} s simulated, warm: real-time factor "
          f"{head_rtf:.0f} (median of {args.reps}: {', '.join(f'{args.stop / x:.0f}' for x in head_loops)})")
    for h in (float(s) for s in args.steps.split(",")):
        system = realistic.honest_at(realistic.REALISTIC, h, args.stop)
        realistic.run(system_mod.with_overrides(system, stop_time=10.0), fmus)          # warm
        loops = [realistic.run(system, fmus)[0]["loop_s"] for _ in range(args.reps)]
        timing, per = counted_run(system, fmus)
        n = timing["steps"]
        fmi_total = sum(v[1] for kinds in per.values() for v in kinds.values())
        master_us = (timing["loop_s"] - fmi_total) / n * 1e6
        loop = statistics.median(loops)
        print(f"\n{realistic.REALISTIC} at h = {h:g} s, {args.stop:g} s simulated, warm: real-time factor per worker "
              f"{args.stop / loop:.0f} (median of {args.reps}: {', '.join(f'{args.stop / x:.0f}' for x in loops)}; "
              f"{args.stop / loop / head_rtf:.2f} x the headline loop's; "
              f"{loop / n * 1e6:.0f} us per step); instrumented run {timing['loop_s'] / n * 1e6:.0f} us per step:")
        print(f"  {'FMU':12s} {'calls/step (get, set, step, typed)':36s} {'measured us/step':>16s} {'floor us/step':>14s}")
        floor_sum = 0.0
        for name, kinds in sorted(per.items(), key=lambda kv: -sum(v[1] for v in kv[1].values())):
            calls = {k: v[0] / n for k, v in kinds.items()}
            us = sum(v[1] for v in kinds.values()) / n * 1e6
            fl = sum(calls[k] * floor[k] for k in calls)
            floor_sum += fl
            typed = calls.get("get_typed", 0.0) + calls.get("set_typed", 0.0)
            print(f"  {name:12s} {calls.get('get_real', 0):4.2f}, {calls.get('set_real', 0):4.2f}, "
                  f"{calls.get('do_step', 0):4.2f}, {typed:4.2f}{'':14s} {us:16.1f} {fl:14.1f}")
        print(f"  {'master':12s} {'(the loop minus every FMI call)':36s} {master_us:16.1f}")
        print(f"  {'all':12s} {'':36s} {timing['loop_s'] / n * 1e6:16.1f} {floor_sum:14.1f}")
        print(f"  ceiling with zero physics at h = {h:g} s: h / (FMI floor {floor_sum:.1f} us) = "
              f"{h / (floor_sum * 1e-6):.0f}x real time; with the master's measured routing "
              f"(+{master_us:.1f} us) {h / ((floor_sum + master_us) * 1e-6):.0f}x; 1000x at h = {h:g} s needs "
              f"<= {h / 1000 * 1e6:.0f} us per step for everything")
    load.append(os.getloadavg()[0])
    print(f"\nload average {load[0]:.1f} -> {load[1]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
