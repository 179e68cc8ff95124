"""Benchmark of the headline co-simulation (issue 6): ``python benchmarks/run.py``.

All figures come from one run of this script, so that their ratios are measured on the same
(shared, noisy) machine at the same time. System ``bcfaa_svd`` (BCFAA with the 15,625-rule fuzzy
basis and theta adaptation, the delay-compensation predictor, the mismatched vessel with quadratic
damping, SVD environment, input delay T = [15, 10, 12] s), h = 0.1 s, 600 s simulated:

1. the co-simulation: our FMPy master on the four FMUs of build/fmus (``--reps`` repetitions,
   medians), wall time of the stepping loop (instantiation and initialisation are reported apart),
   printed as ``loop real-time factor: N``;
2. the same closed loop in-process without FMI (dpcosim.closed_loop.simulate on the same pure model
   functions the FMUs wrap), and ``overhead ratio cosim/in-process: R``; the largest difference
   between the two runs' vessel states and commands is printed: 0 means the same computation;
3. a per-step cost breakdown: each FMI call of the co-simulation (perf_counter around every
   getReal / setReal / doStep of every FMU, one instrumented run) and each component's own compute
   (perf_counter around the pure functions in one instrumented in-process run);
4. the same system in libcosim (libcosimpy) from the OSP export (orchestration/export.py, the
   thrust delay as a delay_line FMU), same FMUs, same step and stop time, and the ratio;
5. 24 h simulated (864,000 steps) with the rows streamed to disk (run_system(keep=False)) in a
   subprocess, with its peak RSS growth (VmHWM after the run minus VmRSS before it).

Options: ``--reps N`` (default 3), ``--stop S`` (default 600), ``--no-24h``, ``--no-libcosim``,
``--json FILE`` (write the figures).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import orchestration  # noqa: E402,F401  (first: single-threaded BLAS, see orchestration/__init__.py)
import numpy as np  # noqa: E402

from dpcosim import closed_loop as cl  # noqa: E402
from dpcosim.environment import EnvironmentParams  # noqa: E402
from dpcosim.vessel import VesselParams  # noqa: E402
from orchestration import system as system_mod  # noqa: E402
from orchestration.build import ensure_fmus  # noqa: E402
from orchestration.master import Master  # noqa: E402

SYSTEM = "bcfaa_svd"
H = 0.1
STATE = ("x", "y", "psi", "u", "v", "r")


def _system(stop):
    return system_mod.with_overrides(system_mod.load(SYSTEM), stop_time=stop, step_size=H)


# ---- 1. the co-simulation ---------------------------------------------------------------------------
def cosim(fmus, stop, instrument=False):
    """One run of our master; returns (timing dict, rows array, columns, per-call costs or None)."""
    master = Master(_system(stop), {k: str(v) for k, v in fmus.items()})
    rows = []
    calls = None
    if instrument:
        calls = {}
        clock = time.perf_counter
        for name, slave in master.slaves.items():
            for meth in ("get_real", "set_real", "do_step"):
                orig = getattr(slave, meth)
                acc = calls.setdefault((name, meth), [0.0, 0])

                def timed(*args, _orig=orig, _acc=acc):
                    t = clock()
                    out = _orig(*args)
                    _acc[0] += clock() - t
                    _acc[1] += 1
                    return out
                setattr(slave, meth, timed)
    master.run(rows.append, logging_on=False)
    return master.timing, np.array(rows), master.columns, calls


# ---- 2. the in-process closed loop -------------------------------------------------------------------
def _mismatch(system):
    start = system.components["vessel"].start
    return VesselParams(mass_scale=start["mass_scale"], damping_scale=start["damping_scale"],
                        d_quad=np.array([start[f"d_quad_{a}"] for a in "xyn"]),
                        bias=np.array([start[f"bias_{a}"] for a in "xyn"]))


def in_process(stop, instrument=False):
    """The same closed loop without FMI: dpcosim.closed_loop.simulate with bcfaa_svd's settings."""
    system = _system(stop)
    ctrl_start = system.components["controller"].start
    delays = [ctrl_start["T_x"], ctrl_start["T_y"], ctrl_start["T_n"]]
    assert ctrl_start["predictor"] == 1 and system.components["environment"].start["disturbance"] == "svd"
    ctrl = cl.BCFAAController()
    costs = None
    restore = []
    if instrument:
        costs = {}
        clock = time.perf_counter

        def wrap(owner, attr, label):
            orig = getattr(owner, attr)
            acc = costs.setdefault(label, [0.0, 0])

            def timed(*args, **kwargs):
                t = clock()
                out = orig(*args, **kwargs)
                acc[0] += clock() - t
                acc[1] += 1
                return out
            restore.append((owner, attr, orig))
            if isinstance(owner, type) or owner is cl:
                setattr(owner, attr, timed)
            else:                      # a frozen dataclass instance
                object.__setattr__(owner, attr, timed)
        wrap(cl, "step", "vessel (RK4, 10 substeps)")
        wrap(cl, "env_load", "environment (SVD loads)")
        wrap(ctrl, "compensated", "controller: command (predictor + 3 law evaluations)")
        wrap(ctrl, "advance_predicted", "controller: theta update (eq. 30, 3 x 15625)")
        wrap(cl.Predictor, "update", "controller: predictor update (observer, history)")
    t = time.perf_counter()
    try:
        run = cl.simulate(ctrl, "svd", delays, compensate=True, vessel_params=_mismatch(system),
                          stop_time=stop, h=H, feedforward=True, env_params=EnvironmentParams())
    finally:
        for owner, attr, orig in restore:
            if isinstance(owner, type) or owner is cl:
                setattr(owner, attr, orig)
            else:
                object.__delattr__(owner, attr)
    return time.perf_counter() - t, run, costs


# ---- 4. libcosim ----------------------------------------------------------------------------------
def libcosim(stop, out):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    from orchestration import export

    log_output_level(CosimLogLevel.ERROR)
    osp, _ = export.export_system(SYSTEM, "osp", out, stop_time=stop)
    t = time.perf_counter()
    ex = CosimExecution.from_osp_config_file(str(osp))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    setup = time.perf_counter() - t
    n = int(round(stop / H))
    t = time.perf_counter()
    ok = ex.step(n)
    loop = time.perf_counter() - t
    status = ex.status()
    done = status.current_time / 1e9
    del ex
    return {"setup_s": setup, "loop_s": loop, "ok": bool(ok), "simulated_s": done}


# ---- 5. 24 h streamed to disk ------------------------------------------------------------------------
LONG_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from orchestration.run import run_system

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) / 1024.0
rss0 = status("VmRSS:")
hwm0 = status("VmHWM:")
r = run_system("bcfaa_svd", out=sys.argv[2], stop_time=float(sys.argv[3]), plot=False, keep=False)
print(json.dumps({"rss_before_mb": rss0, "hwm_before_mb": hwm0, "hwm_after_mb": status("VmHWM:"),
                  "rss_after_mb": status("VmRSS:"), "rows": r.metadata["rows"],
                  "wall_s": r.metadata["wall_time_s"], "timing": r.metadata["timing"]}))
"""


def long_run(stop, out):
    proc = subprocess.run([sys.executable, "-c", LONG_CHILD, str(ROOT), str(out), str(stop)],
                          capture_output=True, text=True, check=True)
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    csv = Path(out) / "results.csv"
    res["csv_mb"] = csv.stat().st_size / 2**20
    return res


# ---- report -----------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--stop", type=float, default=600.0)
    ap.add_argument("--no-24h", action="store_true")
    ap.add_argument("--no-libcosim", action="store_true")
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args(argv)
    stop, n_steps = args.stop, int(round(args.stop / H))
    fmus = ensure_fmus(quiet=True)
    print(f"system {SYSTEM}: h = {H} s, {stop:g} s simulated ({n_steps} steps), {args.reps} repetitions, "
          f"{os.cpu_count()} CPUs")
    print("BLAS threads: " + ", ".join(f"{v}={os.environ.get(v)}" for v in orchestration.BLAS_THREAD_VARIABLES)
          + "  (orchestration/__init__.py; set them before running to compare)")

    loops, setups, inproc = [], [], []
    rows = run = None
    for _ in range(args.reps):     # interleaved, so that both see the same machine load
        timing, rows, columns, _ = cosim(fmus, stop)
        loops.append(timing["loop_s"])
        setups.append(timing["setup_s"])
        wall, run, _ = in_process(stop)
        inproc.append(wall)
    loop, wall_ip = statistics.median(loops), statistics.median(inproc)

    # the same computation: vessel state and commands of the two runs
    idx = {c: i for i, c in enumerate(columns)}
    x_cosim = rows[:, [idx[f"vessel.{s}"] for s in STATE]]
    cmd_cosim = rows[:, [idx[f"controller.tau_{a}"] for a in "xyn"]]
    dx = np.abs(x_cosim - run["x"]).max()
    dcmd = (np.abs(cmd_cosim - run["tau_cmd"]).max(axis=0) / np.abs(run["tau_cmd"]).max(axis=0)).max()

    figures = {"steps": n_steps, "cosim_loop_s": loops, "cosim_setup_s": setups, "inprocess_s": inproc,
               "loop_rtf": stop / loop, "inprocess_rtf": stop / wall_ip, "overhead_ratio": loop / wall_ip,
               "max_state_difference": float(dx), "max_command_difference_rel": float(dcmd)}
    print()
    print(f"co-simulation loop (median of {args.reps}): {loop:.3f} s  "
          f"(runs {', '.join(f'{v:.3f}' for v in loops)}; setup {statistics.median(setups):.3f} s apart)")
    print(f"loop real-time factor: {stop / loop:.0f}")
    print(f"in-process closed loop, no FMI (median of {args.reps}): {wall_ip:.3f} s  "
          f"(real-time factor {stop / wall_ip:.0f})")
    print(f"overhead ratio cosim/in-process: {loop / wall_ip:.2f}")
    print(f"same computation: max |vessel state cosim - in-process| = {dx:.3g}, "
          f"max relative command difference = {dcmd:.3g}")

    # ---- 3. per-step breakdown
    timing_i, _, _, calls = cosim(fmus, stop, instrument=True)
    _, _, costs = in_process(stop, instrument=True)
    print()
    print(f"per-step cost breakdown [us per communication step] ({n_steps} steps, one instrumented run each)")
    print("  FMI calls of the co-simulation (each includes the FMU's work behind it):")
    fmi_total = 0.0
    for (name, meth), (tot, cnt) in sorted(calls.items(), key=lambda kv: -kv[1][0]):
        if cnt:
            print(f"    {name + '.' + meth:32s} {tot / n_steps * 1e6:9.1f}   ({cnt} calls, {tot / cnt * 1e6:.1f} us each)")
            fmi_total += tot
    master_own = timing_i["loop_s"] - fmi_total
    print(f"    {'all FMI calls':32s} {fmi_total / n_steps * 1e6:9.1f}")
    print(f"    {'master (routing, rows, checks)':32s} {master_own / n_steps * 1e6:9.1f}")
    print(f"    {'loop (instrumented)':32s} {timing_i['loop_s'] / n_steps * 1e6:9.1f}")
    print("  each component's own compute (pure functions, in-process):")
    comp_total = 0.0
    for label, (tot, cnt) in costs.items():
        print(f"    {label:52s} {tot / n_steps * 1e6:9.1f}")
        comp_total += tot
    print(f"    {'sum of components':52s} {comp_total / n_steps * 1e6:9.1f}")
    print(f"  FMI + master overhead per step (cosim loop - in-process loop, medians): "
          f"{(loop - wall_ip) / n_steps * 1e6:.1f} us")
    figures["breakdown_us"] = {f"{n}.{m}": tot / n_steps * 1e6 for (n, m), (tot, _) in calls.items()}
    figures["breakdown_us"]["master"] = master_own / n_steps * 1e6
    figures["components_us"] = {k: v[0] / n_steps * 1e6 for k, v in costs.items()}

    # ---- 4. libcosim
    if not args.no_libcosim:
        with tempfile.TemporaryDirectory(prefix="bench_osp_") as tmp:
            lc = libcosim(stop, Path(tmp) / "osp")
        print()
        print(f"libcosim (libcosimpy, OSP export, same FMUs + delay_line FMU): loop {lc['loop_s']:.3f} s, "
              f"setup {lc['setup_s']:.3f} s, reached t = {lc['simulated_s']:g} s, ok = {lc['ok']}")
        print(f"libcosim real-time factor: {lc['simulated_s'] / lc['loop_s']:.0f}")
        ratio = (lc["loop_s"] / lc["simulated_s"]) / (loop / stop)
        print(f"speed-up over libcosim (wall per simulated second, libcosim/ours): {ratio:.2f}")
        figures["libcosim"] = lc
        figures["speedup_vs_libcosim"] = ratio

    # ---- 5. 24 h
    if not args.no_24h:
        with tempfile.TemporaryDirectory(prefix="bench_24h_") as tmp:
            lr = long_run(86400.0, tmp)
        growth = lr["hwm_after_mb"] - lr["rss_before_mb"]
        print()
        print(f"24 h simulated ({lr['rows'] - 1} steps), rows streamed to disk ({lr['csv_mb']:.0f} MB CSV): "
              f"wall {lr['wall_s']:.1f} s, loop real-time factor {86400.0 / lr['timing']['loop_s']:.0f}")
        print(f"24 h peak RSS growth: {growth:.1f} MB (RSS {lr['rss_before_mb']:.0f} MB before, "
              f"peak {lr['hwm_after_mb']:.0f} MB)")
        figures["long_run"] = lr
        figures["long_run"]["peak_rss_growth_mb"] = growth
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
