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
   subprocess, with its peak RSS growth (VmHWM after the run minus VmRSS before it);
6.-8. start-up, every catalogue system compiled against numpy, sweep throughput (see the sections);
9. the realistic loop (issue 25, benchmarks/realistic.py): ``bcfaa_sea`` (vessel, irregular BF 6
   sea, sensors, observer, BCFAA + predictor, delay, thrusters) at h = 0.1, 0.2 and 1 s, warm, next to
   ``bcfaa_svd`` in the same run: real-time factor per worker, its ratio to the headline loop, the
   share of each FMU and of the master per step (``--no-realistic`` leaves it out).
10. the irregular sea of issue 22 (BF 6, gusts) against the regular one: the environment FMU's cost
   per step (its FMI calls, one instrumented run each) and the loop's wall time.

Options: ``--reps N`` (default 3), ``--stop S`` (default 600), ``--no-24h``, ``--no-sea``, ``--no-libcosim``,
``--json FILE`` (write the figures), ``--quick`` (1 repetition, 120 s, the loops, the breakdown and
the realistic loop only: a minute or two).
"""

import argparse
import json
import os
import resource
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
from dpcosim import kernels  # noqa: E402
from dpcosim.environment import EnvironmentParams  # noqa: E402
from dpcosim.vessel import VesselParams  # noqa: E402
from orchestration import system as system_mod  # noqa: E402
from orchestration.build import ensure_fmus  # noqa: E402
from orchestration.master import Master  # noqa: E402
from benchmarks.instrument import time_fmi_calls  # noqa: E402

SYSTEM = "bcfaa_svd"
H = 0.1
STATE = ("x", "y", "psi", "u", "v", "r")


def _system(stop, start=None):
    return system_mod.with_overrides(system_mod.load(SYSTEM), stop_time=stop, step_size=H, start=start)


#: section 10: the irregular sea of issue 22 (docs/environment.md) in place of the paper's regular one
IRREGULAR = {"environment.sea": "irregular", "environment.beaufort": 6, "environment.gusts": 1,
             "environment.seed": 1}


# ---- 1. the co-simulation ---------------------------------------------------------------------------
def cosim(fmus, stop, instrument=False, start=None):
    """One run of our master; returns (timing dict, rows array, columns, per-call costs or None).
    ``start``: extra start values {"component.variable": value}."""
    master = Master(_system(stop, start), {k: str(v) for k, v in fmus.items()})
    rows = []
    calls = None
    if instrument:
        calls = time_fmi_calls(master, ("get_real", "set_real", "do_step"))
    marks = {}

    def progress(k, n, _cpu=time.process_time):
        # CPU time of this process over steps 1..n (the loop without set-up and the first step), so
        # that the waits of a shared machine can be told from the work; scaled to n steps
        if k == 1:
            marks["first"] = _cpu()
        elif k == n:
            marks["last"] = _cpu()
    master.run(rows.append, logging_on=False, progress=progress)
    n = master.timing["steps"]
    if n > 1 and "last" in marks:
        master.timing["loop_cpu_s"] = (marks["last"] - marks["first"]) * n / (n - 1)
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
    c = time.process_time()
    try:
        run = cl.simulate(ctrl, "svd", delays, compensate=True, vessel_params=_mismatch(system),
                          stop_time=stop, h=H, feedforward=True, env_params=EnvironmentParams())
    finally:
        for owner, attr, orig in restore:
            if isinstance(owner, type) or owner is cl:
                setattr(owner, attr, orig)
            else:
                object.__delattr__(owner, attr)
    wall = time.perf_counter() - t
    run["cpu_s"] = time.process_time() - c
    return wall, run, costs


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


# ---- 6. start-up: fresh processes --------------------------------------------------------------------
STARTUP_CHILD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import orchestration
from dpcosim import kernels
from orchestration import system as system_mod
from orchestration.master import Master
fmus = json.loads(sys.argv[2])
m = Master(system_mod.with_overrides(system_mod.load("bcfaa_svd"), stop_time=0.1, step_size=0.1), fmus)
m.run(lambda row: None, logging_on=False)
print(json.dumps({"enabled": kernels.ENABLED, "timing": m.timing}))
"""


def startup(fmus, cache_dir, compiled):
    """Wall time of a fresh process that imports, instantiates bcfaa_svd's FMUs, initialises and
    makes the first communication step (where numba compiles or loads from its cache), and exits."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir), "DPCOSIM_NUMBA": "1" if compiled else "0"}
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", STARTUP_CHILD, str(ROOT),
                           json.dumps({k: str(v) for k, v in fmus.items()})],
                          capture_output=True, text=True, check=True, env=env)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["enabled"] == compiled, res
    # CPU time (user + system) of the child: what the start-up costs, less the waits of a shared machine
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


# ---- 7. every catalogue system, compiled against numpy ------------------------------------------------------
def _catalogue_run(name, fmus, stop, start=None):
    from orchestration.errors import CosimError

    system = system_mod.with_overrides(system_mod.load(name), stop_time=stop, start=start)
    master = Master(system, {k: str(v) for k, v in fmus.items()})
    rows, err = [], None
    try:
        master.run(rows.append, logging_on=False)
    except CosimError as exc:
        err = type(exc).__name__
    return np.array(rows), master.columns, err


def _worst(got, ref, cols):
    """(largest scale-relative difference over the recorded signals, its signal), over the rows both have."""
    n = min(len(got), len(ref))
    worst, where = 0.0, ""
    for i, c in enumerate(cols[1:], start=1):
        scale = np.max(np.abs(ref[:n, i]))
        d = float(np.max(np.abs(got[:n, i] - ref[:n, i])) / scale) if scale > 0 else float(np.max(np.abs(got[:n, i])))
        if d > worst:
            worst, where = d, c
    return worst, where


def catalogue_equality(fmus, stop, report=print, names=None, exact=True):
    """Each catalogue system co-simulated compiled (fast horizons), compiled in exact mode (with
    ``exact``) and with numpy (the FMUs' kernels switched in this process); per system the largest
    scale-relative difference over all recorded signals of each compiled run from the numpy run, and
    whether the exact run has numpy's bits. For a run that diverges (an unstable loop amplifies any
    rounding difference) the same numpy run is repeated with the initial x nudged by one ulp: the
    sensitivity of the loop itself, for comparison."""
    out = []
    exact0 = kernels.EXACT
    for name in names or system_mod.catalogue_names():
        kernels.set_enabled(True, exact=False)    # compiled first: it loads the FMUs' modules
        got, cols, e1 = _catalogue_run(name, fmus, stop)
        if exact:
            kernels.set_enabled(True, exact=True)
            gx, _, ex = _catalogue_run(name, fmus, stop)
        kernels.set_enabled(False)
        ref, _, e2 = _catalogue_run(name, fmus, stop)
        worst, where = _worst(got, ref, cols)
        r = {"system": name, "rows": [len(got), len(ref)], "status": [e1 or "ok", e2 or "ok"],
             "max_rel_diff": worst, "signal": where}
        if exact:
            r["exact"] = {"rows": len(gx), "status": ex or "ok", "same_bits": bool(gx.shape == ref.shape
                                                                                 and np.array_equal(gx, ref)),
                          "max_rel_diff": _worst(gx, ref, cols)[0]}
        if e2 is not None or worst >= 1e-12:
            x0 = ref[0, cols.index("vessel.x")]
            nudged, _, _ = _catalogue_run(name, fmus, stop, start={"vessel.x0": float(np.nextafter(x0, np.inf))})
            r["numpy_vs_numpy_1ulp_x0"] = _worst(nudged, ref, cols)[0]
        kernels.set_enabled(True, exact=exact0)
        status = r["status"][0] if r["status"][0] == r["status"][1] else "/".join(r["status"])
        extra = (f"; numpy vs numpy with x0 one ulp off: {r['numpy_vs_numpy_1ulp_x0']:.2g}"
                 if "numpy_vs_numpy_1ulp_x0" in r else "")
        xm = ""
        if exact:
            xm = "  exact: " + ("same bits" if r["exact"]["same_bits"] else f"{r['exact']['max_rel_diff']:.2g}")
        report(f"  {name:34s} rows {r['rows'][0]:5d}/{r['rows'][1]:5d}  {status:16s} "
               f"fast: {worst:9.2g}  ({where}){xm}{extra}")
        out.append(r)
    return out


# ---- 8. sweep throughput ----------------------------------------------------------------------------------------
def sweep_throughput(stop, compiled, out):
    """16 runs of bcfaa_svd (wind from 16 directions) on a LocalCluster of the machine's cores;
    co-simulated seconds per wall second. The workers inherit DPCOSIM_NUMBA when spawned."""
    from orchestration.sweep import run_sweep

    from orchestration.sweep import _client

    old = os.environ.get("DPCOSIM_NUMBA")
    os.environ["DPCOSIM_NUMBA"] = "1" if compiled else "0"
    try:
        client, cluster = _client()          # the sweep's own LocalCluster: one worker per core
        try:
            def cpu():
                r = resource.getrusage(resource.RUSAGE_SELF)
                return r.ru_utime + r.ru_stime
            c0 = client.run(cpu)
            dirs = ",".join(f"{22.5 * i:g}" for i in range(16))
            res = run_sweep(SYSTEM, [f"environment.wind_direction_deg={dirs}"], out, stop_time=stop,
                            overwrite=True, progress=False, figure=False, client=client)
            c1 = client.run(cpu)
        finally:
            client.close()
            cluster.close()
    finally:
        if old is None:
            del os.environ["DPCOSIM_NUMBA"]
        else:
            os.environ["DPCOSIM_NUMBA"] = old
    ok = sum(1 for r in res.rows if r.get("status") == "ok")
    # CPU seconds the workers spent (getrusage in each worker, before and after), per worker
    workers_cpu = sum(c1[w] - c0.get(w, 0.0) for w in c1)
    per_worker = workers_cpu / max(1, len(c1))
    return {"runs": len(res.rows), "ok": ok, "wall_s": res.wall_time_s, "workers": len(c1),
            "workers_cpu_s": workers_cpu, "sim_s_per_wall_s": len(res.rows) * stop / res.wall_time_s,
            "sim_s_per_worker_cpu_s": len(res.rows) * stop / per_worker}


# ---- report -----------------------------------------------------------------------------------------
def _max_rel(a, b):
    return float((np.abs(a - b).max(axis=0) / np.maximum(np.abs(b).max(axis=0), 1e-300)).max())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--stop", type=float, default=600.0)
    ap.add_argument("--no-24h", action="store_true")
    ap.add_argument("--no-sea", action="store_true", help="skip section 10 (irregular sea against regular)")
    ap.add_argument("--no-libcosim", action="store_true")
    ap.add_argument("--no-startup", action="store_true")
    ap.add_argument("--no-catalogue", action="store_true")
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--no-breakdown", action="store_true")
    ap.add_argument("--no-loops", action="store_true", help="skip the side-by-side loops (implies --no-breakdown, "
                    "--no-libcosim)")
    ap.add_argument("--systems", nargs="*", help="catalogue systems to compare (default: all)")
    ap.add_argument("--no-exact", action="store_true", help="leave out the compiled exact mode "
                    "(DPCOSIM_NUMBA=exact) in the loops and the catalogue")
    ap.add_argument("--sweep-stop", type=float, help="stop time of each sweep run [s] (default --stop)")
    ap.add_argument("--no-realistic", action="store_true", help="leave out the realistic loop (bcfaa_sea)")
    ap.add_argument("--realistic-steps", default="0.1,0.2,1", help="steps of the realistic loop [s], comma-separated")
    ap.add_argument("--quick", action="store_true", help="1 repetition of 120 s; loops, breakdown and the "
                    "realistic loop only")
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.reps, args.stop, args.no_exact = 1, 120.0, True
        args.no_24h = args.no_libcosim = args.no_startup = args.no_catalogue = args.no_sweep = True
    stop, n_steps = args.stop, int(round(args.stop / H))
    fmus = ensure_fmus(quiet=True)
    print(f"system {SYSTEM}: h = {H} s, {stop:g} s simulated ({n_steps} steps), {args.reps} repetitions, "
          f"{os.cpu_count()} CPUs")
    print("BLAS threads: " + ", ".join(f"{v}={os.environ.get(v)}" for v in orchestration.BLAS_THREAD_VARIABLES)
          + "  (orchestration/__init__.py; set them before running to compare)")
    print(f"kernels: {kernels.status()}")
    have_jit = kernels.ENABLED
    exact0 = kernels.EXACT
    # True: compiled, fast horizons (DPCOSIM_NUMBA=fast), False: numpy, "exact": compiled in exact mode
    # (numpy's bits; the default)
    modes = ((True, False) if args.no_exact else (True, False, "exact")) if have_jit else (False,)
    label = {True: "compiled", False: "numpy fallback", "exact": "compiled, exact mode"}

    def switch(mode):
        kernels.set_enabled(bool(mode), exact=(mode == "exact"))

    if args.no_loops:
        args.no_breakdown = args.no_libcosim = args.no_realistic = True
        args.reps_loops = 0
    else:
        args.reps_loops = args.reps
    # warm-up: loads the FMUs' modules (so that set_enabled reaches them) and numba's cache
    cosim(fmus, 1.0)
    in_process(1.0)
    loops = {m: [] for m in modes}
    setups = {m: [] for m in modes}
    inproc = {m: [] for m in modes}
    loops_cpu = {m: [] for m in modes}
    inproc_cpu = {m: [] for m in modes}
    last = {}
    for _ in range(args.reps_loops):     # interleaved, so that all four see the same machine load
        for mode in modes:
            switch(mode)
            timing, rows, columns, _ = cosim(fmus, stop)
            loops[mode].append(timing["loop_s"])
            setups[mode].append(timing["setup_s"])
            loops_cpu[mode].append(timing.get("loop_cpu_s", float("nan")))
            wall, run, _ = in_process(stop)
            inproc[mode].append(wall)
            inproc_cpu[mode].append(run["cpu_s"])
            last[mode] = (rows, run)
    kernels.set_enabled(have_jit, exact=exact0)
    figures = {"steps": n_steps, "kernels": kernels.status()}
    idx = {c: i for i, c in enumerate(columns)} if not args.no_loops else None
    if not args.no_loops:
        xcols = [idx[f"vessel.{s}"] for s in STATE]
        ccols = [idx[f"controller.tau_{a}"] for a in "xyn"]

        print()
        for mode in modes:
            loop, wall_ip = statistics.median(loops[mode]), statistics.median(inproc[mode])
            rows, run = last[mode]
            dx = np.abs(rows[:, xcols] - run["x"]).max()
            dcmd = (np.abs(rows[:, ccols] - run["tau_cmd"]).max(axis=0) / np.abs(run["tau_cmd"]).max(axis=0)).max()
            tag = "" if mode == modes[0] else f", {label[mode]}"
            print(f"[{label[mode]}]")
            print(f"co-simulation loop (median of {args.reps}): {loop:.3f} s  "
                  f"(runs {', '.join(f'{v:.3f}' for v in loops[mode])}; setup {statistics.median(setups[mode]):.3f} s apart)")
            print(f"loop real-time factor{tag}: {stop / loop:.0f}")
            print(f"in-process closed loop, no FMI (median of {args.reps}): {wall_ip:.3f} s  "
                  f"(runs {', '.join(f'{v:.3f}' for v in inproc[mode])}; real-time factor {stop / wall_ip:.0f})")
            print(f"overhead ratio cosim/in-process{tag}: {loop / wall_ip:.2f}")
            lc, ic = statistics.median(loops_cpu[mode]), statistics.median(inproc_cpu[mode])
            print(f"  CPU time (process_time, medians): co-simulation loop {lc:.3f} s (real-time factor "
                  f"{stop / lc:.0f}), in-process {ic:.3f} s, overhead ratio {lc / ic:.2f}")
            print(f"same computation: max |vessel state cosim - in-process| = {dx:.3g}, "
                  f"max relative command difference = {dcmd:.3g}")
            figures[label[mode]] = {"cosim_loop_s": loops[mode], "cosim_setup_s": setups[mode],
                                    "inprocess_s": inproc[mode], "loop_rtf": stop / loop,
                                    "inprocess_rtf": stop / wall_ip, "overhead_ratio": loop / wall_ip,
                                    "max_state_difference": float(dx), "max_command_difference_rel": float(dcmd),
                                    "cosim_loop_cpu_s": loops_cpu[mode], "inprocess_cpu_s": inproc_cpu[mode]}
        # the issue-6 keys, for the compiled (or the only) mode
        figures.update({k: figures[label[modes[0]]][k] for k in ("loop_rtf", "overhead_ratio")})
        if have_jit:
            sp_loop = statistics.median(loops[False]) / statistics.median(loops[True])
            sp_ip = statistics.median(inproc[False]) / statistics.median(inproc[True])
            pair = statistics.median(f / c for f, c in zip(loops[False], loops[True]))
            (rc, _), (rf, _) = last[True], last[False]
            d_state, d_cmd = _max_rel(rc[:, xcols], rf[:, xcols]), _max_rel(rc[:, ccols], rf[:, ccols])
            d_all = _max_rel(rc[:, 1:], rf[:, 1:])
            print()
            sp_cpu = statistics.median(loops_cpu[False]) / statistics.median(loops_cpu[True])
            sp_ip_cpu = statistics.median(inproc_cpu[False]) / statistics.median(inproc_cpu[True])
            print(f"speed-up compiled / numpy fallback: co-simulation loop {sp_loop:.2f}x (medians; "
                  f"median of the per-repetition ratios {pair:.2f}x), in-process loop {sp_ip:.2f}x")
            print(f"speed-up compiled / numpy fallback in CPU time: co-simulation loop {sp_cpu:.2f}x, "
                  f"in-process loop {sp_ip_cpu:.2f}x")
            figures.update({"speedup_cosim_cpu": sp_cpu, "speedup_inprocess_cpu": sp_ip_cpu})
            print(f"compiled vs numpy fallback over {stop:g} s: max relative difference vessel state {d_state:.2g}, "
                  f"commands {d_cmd:.2g}, all recorded signals {d_all:.2g} (scale: each signal's largest magnitude)")
            figures.update({"speedup_cosim": sp_loop, "speedup_cosim_pairwise": pair, "speedup_inprocess": sp_ip,
                            "compiled_vs_numpy_rel": {"state": d_state, "commands": d_cmd, "all": d_all}})
            if "exact" in modes:
                ex = "exact"
                sp_x = statistics.median(loops[False]) / statistics.median(loops[ex])
                pair_x = statistics.median(f / c for f, c in zip(loops[False], loops[ex]))
                sp_x_ip = statistics.median(inproc[False]) / statistics.median(inproc[ex])
                sp_x_cpu = statistics.median(loops_cpu[False]) / statistics.median(loops_cpu[ex])
                (rx, _) = last[ex]
                same = bool(np.array_equal(rx, rf))
                print(f"speed-up compiled exact mode / numpy fallback: co-simulation loop {sp_x:.2f}x (medians; "
                      f"per-repetition {pair_x:.2f}x), in-process loop {sp_x_ip:.2f}x, CPU time {sp_x_cpu:.2f}x")
                print(f"compiled exact mode vs numpy fallback over {stop:g} s: "
                      + ("the same bits (every recorded value)" if same else
                         f"max relative difference, all recorded signals {_max_rel(rx[:, 1:], rf[:, 1:]):.2g}"))
                figures.update({"speedup_cosim_exact": sp_x, "speedup_cosim_exact_pairwise": pair_x,
                                "speedup_inprocess_exact": sp_x_ip, "speedup_cosim_exact_cpu": sp_x_cpu,
                                "exact_same_bits": same})

    # ---- 3. per-step breakdown
    for mode in modes if not args.no_breakdown else ():
        switch(mode)
        timing_i, _, _, calls = cosim(fmus, stop, instrument=True)
        _, _, costs = in_process(stop, instrument=True)
        print()
        print(f"per-step cost breakdown, {label[mode]} [us per communication step] ({n_steps} steps, "
              f"one instrumented run each)")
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
        for lab, (tot, cnt) in costs.items():
            print(f"    {lab:52s} {tot / n_steps * 1e6:9.1f}")
            comp_total += tot
        print(f"    {'sum of components':52s} {comp_total / n_steps * 1e6:9.1f}")
        print(f"  FMI + master overhead per step (cosim loop - in-process loop, medians): "
              f"{(statistics.median(loops[mode]) - statistics.median(inproc[mode])) / n_steps * 1e6:.1f} us")
        figures[label[mode]]["breakdown_us"] = {f"{n}.{m}": tot / n_steps * 1e6 for (n, m), (tot, _) in calls.items()}
        figures[label[mode]]["breakdown_us"]["master"] = master_own / n_steps * 1e6
        figures[label[mode]]["components_us"] = {k: v[0] / n_steps * 1e6 for k, v in costs.items()}
    kernels.set_enabled(have_jit, exact=exact0)
    loop = statistics.median(loops[modes[0]]) if not args.no_loops else None

    # ---- 9. the realistic loop (issue 25)
    if not args.no_realistic:
        from benchmarks import realistic
        print()
        figures["realistic"] = realistic.report(
            fmus, stop, reps=args.reps, steps=tuple(float(v) for v in args.realistic_steps.split(",")),
            emit=lambda line: print(line, flush=True))

    # ---- 4. libcosim
    if not args.no_libcosim:
        with tempfile.TemporaryDirectory(prefix="bench_osp_") as tmp:
            lc = libcosim(stop, Path(tmp) / "osp")
        print()
        print(f"libcosim (libcosimpy, OSP export, same FMUs + delay_line FMU, {label[modes[0]]}): loop {lc['loop_s']:.3f} s, "
              f"setup {lc['setup_s']:.3f} s, reached t = {lc['simulated_s']:g} s, ok = {lc['ok']}")
        print(f"libcosim real-time factor: {lc['simulated_s'] / lc['loop_s']:.0f}")
        ratio = (lc["loop_s"] / lc["simulated_s"]) / (loop / stop)
        print(f"speed-up over libcosim (wall per simulated second, libcosim/ours): {ratio:.2f}")
        figures["libcosim"] = lc
        figures["speedup_vs_libcosim"] = ratio

    # ---- 6. start-up
    if not args.no_startup and have_jit:
        with tempfile.TemporaryDirectory(prefix="bench_numba_cache_") as cache:
            first = startup(fmus, cache, True)
            fallback, second = [], []
            for _ in range(args.reps):
                fallback.append(startup(fmus, cache, False))
                second.append(startup(fmus, cache, True))
        med = lambda runs, i: statistics.median(r[i] for r in runs)
        print()
        print("start-up (fresh process: imports, FMU instantiation and initialisation, first step, exit), "
              f"wall and CPU time [s], median of {args.reps}:")
        for lab, runs in (("numpy fallback", fallback), ("compiled, first run (empty cache)", [first]),
                          ("compiled, second run (numba's cache)", second)):
            print(f"  {lab:38s} wall {med(runs, 0):6.2f}  cpu {med(runs, 1):6.2f}  "
                  f"(wall of each run: {', '.join(f'{r[0]:.2f}' for r in runs)})")
        print(f"start-up overhead of the compiled path: first run wall {first[0] - med(fallback, 0):.2f} s "
              f"(cpu {first[1] - med(fallback, 1):.2f} s), second run wall {med(second, 0) - med(fallback, 0):.2f} s "
              f"(cpu {med(second, 1) - med(fallback, 1):.2f} s)")
        figures["startup_s"] = {"numpy": fallback, "compiled_first": first, "compiled_second": second,
                                "overhead_first_wall": first[0] - med(fallback, 0),
                                "overhead_second_wall": med(second, 0) - med(fallback, 0),
                                "overhead_second_cpu": med(second, 1) - med(fallback, 1)}

    # ---- 7. catalogue
    if not args.no_catalogue and have_jit:
        print()
        print(f"every catalogue system, {stop:g} s, compiled vs numpy fallback (max over all recorded signals of "
              f"max|compiled - numpy| / max|numpy|):")
        cat = catalogue_equality(fmus, stop, report=lambda line: print(line, flush=True), names=args.systems,
                                 exact=not args.no_exact)
        ok = [r["max_rel_diff"] for r in cat if r["status"] == ["ok", "ok"]]
        print(f"largest catalogue difference, fast horizons: {max(r['max_rel_diff'] for r in cat):.2g}; over the "
              f"runs that do not diverge: {max(ok) if ok else float('nan'):.2g}; within 1e-12: "
              f"{sum(r['max_rel_diff'] < 1e-12 for r in cat)} of {len(cat)}")
        if not args.no_exact:
            print(f"exact mode: the same bits as numpy in {sum(r['exact']['same_bits'] for r in cat)} of {len(cat)} "
                  f"systems; largest difference {max(r['exact']['max_rel_diff'] for r in cat):.2g}")
        figures["catalogue"] = cat

    # ---- 8. sweep
    if not args.no_sweep:
        sstop = args.sweep_stop or stop
        sw = {}
        with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
            for mode in modes:
                sw[label[mode]] = sweep_throughput(sstop, mode, Path(tmp) / label[mode].replace(" ", "_"))
        print()
        print(f"sweep: 16 runs of {SYSTEM} ({sstop:g} s each, wind from 16 directions), LocalCluster of "
              f"{os.cpu_count()} workers:")
        for lab, r in sw.items():
            print(f"  {lab:16s} wall {r['wall_s']:7.1f} s, {r['ok']}/{r['runs']} ok, "
                  f"{r['sim_s_per_wall_s']:.0f} co-simulated s per wall s; workers' CPU {r['workers_cpu_s']:.1f} s: "
                  f"{r['sim_s_per_worker_cpu_s']:.0f} co-simulated s per CPU s of each of the {r['workers']} workers")
        if have_jit:
            print(f"sweep throughput compiled / numpy: wall "
                  f"{sw['compiled']['sim_s_per_wall_s'] / sw['numpy fallback']['sim_s_per_wall_s']:.2f}x, CPU "
                  f"{sw['compiled']['sim_s_per_worker_cpu_s'] / sw['numpy fallback']['sim_s_per_worker_cpu_s']:.2f}x")
        figures["sweep"] = sw

    # ---- 10. the irregular sea (issue 22) against the paper's regular one, one instrumented run each
    if not args.no_sea:
        sea = {}
        for name, start in (("regular", None), ("irregular", IRREGULAR)):
            timing, _, _, calls = cosim(fmus, stop, instrument=True, start=start)
            n = timing["steps"]
            env = sum(v[0] for (comp, _), v in calls.items() if comp == "environment")
            sea[name] = {"loop_s": timing["loop_s"], "environment_us_per_step": 1e6 * env / n}
        r, i = sea["regular"], sea["irregular"]
        print()
        print(f"sea states ({SYSTEM}, {stop:g} s, one run each; irregular: BF 6, gusts, "
              f"seed {IRREGULAR['environment.seed']}, the FMU's default components): environment FMU "
              f"getReal + setReal + doStep {r['environment_us_per_step']:.1f} us/step regular, "
              f"{i['environment_us_per_step']:.1f} us/step irregular (ratio "
              f"{i['environment_us_per_step'] / r['environment_us_per_step']:.2f}); loop {r['loop_s']:.3f} s "
              f"regular, {i['loop_s']:.3f} s irregular (ratio {i['loop_s'] / r['loop_s']:.2f})")
        figures["sea"] = sea

    # ---- 5. 24 h
    if not args.no_24h:
        with tempfile.TemporaryDirectory(prefix="bench_24h_") as tmp:
            lr = long_run(86400.0, tmp)
        growth = lr["hwm_after_mb"] - lr["rss_before_mb"]
        print()
        print(f"24 h simulated ({lr['rows'] - 1} steps, {label[modes[0]]}), rows streamed to disk ({lr['csv_mb']:.0f} MB CSV): "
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
