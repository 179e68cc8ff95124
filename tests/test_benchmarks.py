"""The benchmark scripts run, and what they claim about the computation holds (short runs).

``benchmarks/run.py`` compares the co-simulation with the in-process loop of the same pure
functions: they must agree exactly (the script prints the largest difference), otherwise its
overhead ratio compares different work. ``benchmarks/fmi_floor.py`` must report every call kind.
"""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _run(script, *args):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True,
                          text=True, timeout=600, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_benchmark_short_run_reports_identical_computation():
    out = _run("run.py", "--stop", "5", "--reps", "1", "--no-24h", "--no-libcosim")
    assert "BLAS threads: OPENBLAS_NUM_THREADS=" in out
    assert float(re.search(r"loop real-time factor: ([0-9.]+)", out).group(1)) > 0
    assert float(re.search(r"overhead ratio cosim/in-process: ([0-9.]+)", out).group(1)) > 0
    same = re.search(r"max \|vessel state cosim - in-process\| = (\S+), max relative command difference = (\S+)", out)
    assert same and float(same.group(1)) == 0.0 and float(same.group(2)) == 0.0
    assert "controller.get_real" in out and "sum of components" in out


def test_fmi_floor_reports_every_call():
    out = _run("fmi_floor.py", "--number", "200", "--repeat", "1")
    figures = dict(re.findall(r"^\s+(\S.*?\S)\s+([0-9]+\.[0-9]+)$", out, flags=re.M))
    for call in ("getReal 1, raw ctypes, arrays once", "setReal 6, raw ctypes, arrays once",
                 "doStep, raw ctypes", "ctypes call, no FMU work (fmi2GetTypesPlatform)"):
        assert call in figures and float(figures[call]) > 0, (call, out)
