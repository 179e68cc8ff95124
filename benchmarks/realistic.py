"""The realistic DP loop (issue 25): the honest BCFAA system in an irregular sea, timed next to the
headline loop, with the share of each FMU and of the master per step.

``benchmarks/run.py`` calls :func:`report` (its section "realistic loop"); on its own:
``python benchmarks/realistic.py [--stop S] [--reps N]``.

The realistic loop is ``bcfaa_sea`` (systems/bcfaa_sea.toml: vessel, environment with the irregular
BF 6 sea and gusts, sensors, observer, BCFAA with the predictor, the delay 15/10/12 s, thrusters).
It runs at each step asked for (default 0.1, 0.2 and 1 s); a step of an honest system brings the
start values that depend on it (orchestration/system.py ``step_settings``: the sensors' sample
grid, the observer's RK4 substeps at 0.05 s, the predictor's step). The honest systems keep
h = 0.1 s: no coarser step holds BCFAA's maximum excursion within 5 % (docs/performance.md, "The
communication step, measured"); the coarser steps are measured here for what they would buy.
"""

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import orchestration  # noqa: E402,F401  (first: single-threaded BLAS)

from orchestration import system as system_mod  # noqa: E402
from orchestration.master import Master  # noqa: E402
from benchmarks.instrument import per_fmu_seconds, time_fmi_calls  # noqa: E402

#: the honest systems' start values that follow the communication step h are set by
#: orchestration/system.py ``step_settings`` whenever a step is given (cosim.py --step-size, sweeps,
#: capability.py --step-size): the sensors' sample grid, the observer's substeps at 0.05 s, the
#: predictor's step; the DGNSS latency stays 0.2 s (delivered at the first point after its release).

HEADLINE = "bcfaa_svd"
REALISTIC = "bcfaa_sea"


def honest_at(name, h, stop, start=None):
    """System ``name`` (an honest one) at step ``h`` (``system.step_settings`` applied) and ``start``."""
    return system_mod.with_overrides(system_mod.load(name), stop_time=stop, step_size=h, start=start or None)


def cases(stop, steps=(0.1, 1.0)):
    """(label, system) of the headline loop at 0.1 s and the realistic loop at each of ``steps``."""
    out = [(f"{HEADLINE} h = 0.1 s (headline)", system_mod.with_overrides(system_mod.load(HEADLINE),
                                                                          stop_time=stop, step_size=0.1))]
    for h in steps:
        out.append((f"{REALISTIC} h = {h:g} s", honest_at(REALISTIC, h, stop)))
    return out


def run(system, fmus, instrument=False):
    """One co-simulation; returns (Master.timing with ``cpu_loop_s``, the process's CPU time from the
    first communication point to the end, per-FMU FMI time [s] or None)."""
    master = Master(system, {k: str(v) for k, v in fmus.items()})
    cpu = []

    def sink(row, _cpu=cpu):
        if not _cpu:
            _cpu.append(time.process_time())
    calls = time_fmi_calls(master) if instrument else None
    master.run(sink, logging_on=False)
    timing = dict(master.timing, cpu_loop_s=time.process_time() - cpu[0])
    return timing, (per_fmu_seconds(calls) if calls is not None else None)


def measure(fmus, stop, reps=3, steps=(0.1, 1.0)):
    """Warm loops (a short run of each case first), ``reps`` interleaved timed runs per case and one
    instrumented run each. Returns a list of dicts (label, h, loop times, RTF, breakdown)."""
    cs = cases(stop, steps)
    for _, system in cs:                       # warm: modules, numba's cache, the sea's tables
        run(system_mod.with_overrides(system, stop_time=10.0), fmus)
    loops = {label: [] for label, _ in cs}
    cpus = {label: [] for label, _ in cs}
    load = [os.getloadavg()[0]]
    for _ in range(reps):
        for label, system in cs:
            timing = run(system, fmus)[0]
            loops[label].append(timing["loop_s"])
            cpus[label].append(timing["cpu_loop_s"])
    load.append(os.getloadavg()[0])
    out = []
    for label, system in cs:
        timing, per = run(system, fmus, instrument=True)
        n = timing["steps"]
        fmi = sum(per.values())
        loop = statistics.median(loops[label])
        out.append({"label": label, "system": system.name, "h": system.experiment["step_size"], "steps": n,
                    "stop_s": stop, "loop_s": loops[label], "rtf": stop / loop, "us_per_step": loop / n * 1e6,
                    "cpu_s": cpus[label], "rtf_cpu": stop / statistics.median(cpus[label]),
                    "instrumented_loop_s": timing["loop_s"],
                    "per_fmu_us": {k: v / n * 1e6 for k, v in sorted(per.items(), key=lambda kv: -kv[1])},
                    "master_us": (timing["loop_s"] - fmi) / n * 1e6})
    load.append(os.getloadavg()[0])
    for r in out:
        r["load"] = load
    return out


def report(fmus, stop, reps=3, steps=(0.1, 1.0), emit=print):
    res = measure(fmus, stop, reps, steps)
    load = res[0]["load"]
    copies = {n.split(".")[0]: bool(m.ENABLED) for n, m in list(sys.modules.items())
              if n.endswith(".dpcosim.kernels") and hasattr(m, "ENABLED")}
    emit("compiled kernels in the FMUs' copies of dpcosim: "
         + ", ".join(f"{n[3:-4] if n.startswith('dp_') else n} {'on' if v else 'OFF'}" for n, v in sorted(copies.items())))
    emit(f"realistic loop vs headline loop: {stop:g} s simulated each, warm, median of {reps} interleaved "
         f"runs; load average {load[0]:.1f} -> {load[1]:.1f} -> {load[2]:.1f}; real-time factor = simulated / wall "
         f"time of the loop, 'per CPU second' = simulated / the process's CPU time (what a worker with a core "
         f"of its own would give)")
    base = res[0]
    for r in res:
        emit(f"  {r['label']:34s} loop {statistics.median(r['loop_s']):7.3f} s  ({r['steps']} steps, "
             f"{r['us_per_step']:7.1f} us/step)  real-time factor per worker {r['rtf']:6.0f}  "
             f"(ratio to the headline {r['rtf'] / base['rtf']:.2f}); per CPU second {r['rtf_cpu']:6.0f} "
             f"(ratio {r['rtf_cpu'] / base['rtf_cpu']:.2f})")
    for r in res:
        tot = r["instrumented_loop_s"] / r["steps"] * 1e6
        emit(f"  per-step share, {r['label']} (one instrumented run, {tot:.0f} us/step):")
        for name, us in r["per_fmu_us"].items():
            emit(f"    {name:14s} {us:8.1f} us  {100 * us / tot:5.1f} %")
        emit(f"    {'master':14s} {r['master_us']:8.1f} us  {100 * r['master_us'] / tot:5.1f} %")
    return res


def main(argv=None):
    from orchestration.build import ensure_fmus
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop", type=float, default=600.0)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--steps", default="0.1,0.2,1", help="steps of the realistic loop [s], comma-separated")
    args = ap.parse_args(argv)
    report(ensure_fmus(quiet=True), args.stop, args.reps, tuple(float(s) for s in args.steps.split(",")))


if __name__ == "__main__":
    main()


# ---- Dask: a capability slice on 1 and 2 workers ------------------------------------------------------
def _warm(client, system, n, out):
    """One short run (10 s) of ``system`` per worker before the timing: each worker process pays its
    first run's costs (imports, FMU extraction, numba's cache) outside the figure, as it would
    once in a long analysis."""
    from orchestration import sweep

    sweep.run_sweep(system, [f"environment.direction_deg={','.join(str(10 * k) for k in range(n))}"], out,
                    stop_time=10.0, client=client, overwrite=True, progress=False, figure=False)


def capability_slice(workers, out, systems=("bcfaa_svd_thrusters",), headings=(0.0, 45.0, 90.0, 135.0),
                     stop=300.0, bisect=1):
    """A slice of the Level 3 capability analysis (orchestration/analysis/capability.py: per heading the
    bracketing search and ``bisect`` bisection steps, one Dask task per run) on a LocalCluster of
    ``workers`` processes, 1 thread each, warmed by one short run each. Returns the runs, the simulated time of the runs (each
    run's t_end) and the wall time of the analysis (the cluster's start-up excluded)."""
    from orchestration import sweep
    from orchestration.analysis import capability

    client, cluster = sweep._client(workers)
    try:
        _warm(client, systems[0], workers, Path(out) / "warm")
        t = time.perf_counter()
        capability.run_analysis(list(systems), out, headings=list(headings), stop_time=stop, bisect=bisect,
                                client=client, overwrite=True, progress=False)
        wall = time.perf_counter() - t
    finally:
        client.close()
        cluster.close()
    rows = sweep.read_csv(Path(out) / capability.RUNS_CSV)
    sim = sum(float(r["t_end"]) for r in rows if r.get("t_end") not in (None, ""))
    run_wall = [float(r["wall_time_s"]) for r in rows if r.get("wall_time_s") not in (None, "")]
    return {"workers": workers, "runs": len(rows), "simulated_s": sim, "wall_s": wall,
            "sim_h_per_wall_h": sim / wall, "run_wall_s": run_wall}


def dask_report(out, workers=(1, 2), emit=print, **kw):
    """:func:`capability_slice` on each number of workers, one after the other, and the scaling."""
    res = []
    for n in workers:
        load0 = os.getloadavg()[0]
        r = capability_slice(n, Path(out) / f"w{n}", **kw)
        r["load"] = (load0, os.getloadavg()[0])
        res.append(r)
        emit(f"  capability slice on {n} worker(s): {r['runs']} runs, {r['simulated_s'] / 3600:.2f} simulated h in "
             f"{r['wall_s']:.1f} s wall: {r['sim_h_per_wall_h']:.0f} simulated hours per wall hour "
             f"(load {r['load'][0]:.1f} -> {r['load'][1]:.1f}; median run {statistics.median(r['run_wall_s']):.2f} s)")
    _scaling(res, emit, " (target >= 1.8x)")
    return res


def sea_slice(workers, out, system=REALISTIC, directions=(0.0, 45.0, 90.0, 135.0, 180.0, 225.0), stop=600.0,
              h=None):
    """Runs of the realistic loop (``system`` at its own step, or at ``h`` (``system.step_settings``),
    the sea from each of ``directions``) as a sweep (orchestration/sweep.py: one Dask task per run) on a
    LocalCluster of ``workers`` processes; simulated hours per wall hour (the cluster's start-up
    excluded)."""
    from orchestration import sweep

    client, cluster = sweep._client(workers)
    try:
        _warm(client, system, workers, Path(out) / "warm")
        res = sweep.run_sweep(system, [f"environment.direction_deg={','.join(f'{d:g}' for d in directions)}"],
                              out, stop_time=stop, step_size=h, client=client, overwrite=True,
                              progress=False, figure=False)
    finally:
        client.close()
        cluster.close()
    ok = sum(1 for r in res.rows if r.get("status") == "ok")
    sim = len(res.rows) * stop
    return {"workers": workers, "runs": len(res.rows), "ok": ok, "simulated_s": sim, "wall_s": res.wall_time_s,
            "sim_h_per_wall_h": sim / res.wall_time_s}


def sea_dask_report(out, workers=(1, 2), emit=print, **kw):
    res = []
    for n in workers:
        load0 = os.getloadavg()[0]
        r = sea_slice(n, Path(out) / f"w{n}", **kw)
        r["load"] = (load0, os.getloadavg()[0])
        res.append(r)
        emit(f"  {REALISTIC} runs (h = {kw.get('h') or 'the system file step'}) on {n} worker(s): {r['ok']}/{r['runs']} ok, {r['simulated_s'] / 3600:.2f} simulated h "
             f"in {r['wall_s']:.1f} s wall: {r['sim_h_per_wall_h']:.0f} simulated hours per wall hour "
             f"(load {r['load'][0]:.1f} -> {r['load'][1]:.1f})")
    _scaling(res, emit)
    return res


def _scaling(res, emit, target=""):
    """The throughput of the most workers over that of the fewest (medians over repetitions: an
    order such as 1, 2, 2, 1 puts each count under the same drift of the machine's load)."""
    by = {}
    for r in res:
        by.setdefault(r["workers"], []).append(r["sim_h_per_wall_h"])
    if len(by) > 1:
        lo, hi = min(by), max(by)
        emit(f"  scaling {hi} / {lo} workers: {statistics.median(by[hi]) / statistics.median(by[lo]):.2f}x "
             f"(medians of {len(by[hi])} and {len(by[lo])} runs){target}")
