"""The benchmark scripts run, and what they claim about the computation holds (short runs).

``benchmarks/run.py`` compares the co-simulation with the in-process loop of the same pure
functions: they must agree exactly (the script prints the largest difference), otherwise its
overhead ratio compares different work. ``benchmarks/fmi_floor.py`` must report every call kind.

The runs last 20 s: longer than the longest input delay of bcfaa_svd (15 s, paper section 4), so
that the delayed thrust reaches the hull on every channel (from t = 15, 10, 12 s) and the
comparison covers it. A shorter run (5 s) compared only the connection's initial value (0) on the
hull and would pass with a master that mis-timed every delayed element (issue 17).
"""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
STOP = 20.0          # s: > 15 s, the longest delay
H = 0.1


def _run(script, *args):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True,
                          text=True, timeout=600, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_benchmark_loops_report_identical_computation_past_the_delays():
    out = _run("run.py", "--stop", f"{STOP:g}", "--reps", "1", "--no-24h", "--no-libcosim", "--no-startup",
               "--no-catalogue", "--no-sweep", "--no-realistic")
    assert f"{STOP:g} s simulated (200 steps)" in out
    assert "BLAS threads: OPENBLAS_NUM_THREADS=" in out
    assert float(re.search(r"loop real-time factor: ([0-9.]+)", out).group(1)) > 0
    assert float(re.search(r"overhead ratio cosim/in-process: ([0-9.]+)", out).group(1)) > 0
    same = re.findall(r"max \|vessel state cosim - in-process\| = (\S+), max relative command difference = (\S+)", out)
    assert same                                   # one line per mode (compiled, numpy fallback)
    for dx, dcmd in same:
        assert float(dx) == 0.0 and float(dcmd) == 0.0
    assert "controller.get_real" in out and "sum of components" in out


def test_benchmark_other_sections_run():
    """Start-up, catalogue and sweep sections (their figures are measurements, not checked here)."""
    out = _run("run.py", "--stop", "1", "--reps", "1", "--no-loops", "--no-24h", "--systems", "bcfaa_svd",
               "--sweep-stop", "0.5")
    assert "sweep: 16 runs of bcfaa_svd" in out and "16/16 ok" in out


def test_realistic_loop_reports_every_fmu_and_the_master():
    """benchmarks/realistic.py (issue 25): the headline loop and bcfaa_sea at h = 1 s, a real-time
    factor each, and per loop the share of every one of its FMUs and of the master, which add up
    to the instrumented loop (100 %, to the rounding of the printed shares)."""
    out = _run("realistic.py", "--stop", "10", "--reps", "1", "--steps", "1")
    assert re.search(r"bcfaa_sea h = 1 s .* real-time factor per worker +[0-9]+ +\(ratio to the headline [0-9.]+\)", out)
    blocks = out.split("per-step share, ")[1:]
    assert len(blocks) == 2
    sea = blocks[1]
    shares = dict(re.findall(r"^ {4}(\S+) +[0-9.]+ us +([0-9.]+) %$", sea, flags=re.M))
    assert set(shares) == {"vessel", "environment", "sensors", "observer", "controller", "thrusters", "master"}
    assert sum(map(float, shares.values())) == pytest.approx(100.0, abs=0.5)


def test_fmi_floor_reports_every_call():
    out = _run("fmi_floor.py", "--number", "200", "--repeat", "1")
    figures = dict(re.findall(r"^\s+(\S.*?\S)\s+([0-9]+\.[0-9]+)$", out, flags=re.M))
    for call in ("getReal 1, raw ctypes, arrays once", "setReal 6, raw ctypes, arrays once",
                 "doStep, raw ctypes", "ctypes call, no FMU work (fmi2GetTypesPlatform)"):
        assert call in figures and float(figures[call]) > 0, (call, out)


# ---- the benchmark's two loops, in this process: the delayed thrust itself -----------------------
@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_run", ROOT / "benchmarks" / "run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def both_loops(bench, fmus):
    _, rows, columns, _ = bench.cosim(fmus, STOP)
    _, run, _ = bench.in_process(STOP)
    return {c: rows[:, i] for i, c in enumerate(columns)}, run


def test_benchmark_loops_deliver_the_same_delayed_thrust(both_loops, paper):
    """The thrust on the hull in the co-simulation (``vessel.tau_*``, as the master delivered it) is
    the in-process loop's, bit for bit, and both are the command of ``T_i / h`` rows earlier
    (T = 15, 10, 12 s typed from the paper: 150, 100, 120 rows), 0 before."""
    cos, run = both_loops
    assert len(cos["time"]) == 201
    for i, (axis, T) in enumerate(zip("xyn", paper.T)):
        n = int(round(T / H))
        delivered, command = cos[f"vessel.tau_{axis}"], cos[f"controller.tau_{axis}"]
        assert np.array_equal(delivered, run["tau_delivered"][:, i]), axis
        assert np.all(delivered[:n] == 0.0), axis
        assert np.array_equal(delivered[n:], command[:len(command) - n]), axis
        assert np.all(delivered[n:] != 0.0), axis          # the comparison covers non-zero thrust
    state = np.column_stack([cos[f"vessel.{s}"] for s in ("x", "y", "psi", "u", "v", "r")])
    np.testing.assert_array_equal(state, run["x"])
