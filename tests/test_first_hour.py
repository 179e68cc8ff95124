"""A user's first hour (issue 26): Ctrl-C, an FMU that asks to stop, exit statuses, output folders.

Every run is ``python orchestration/cosim.py`` in a subprocess from the repository root, as a user
runs it. Truth: the rows on disk (results.csv) against the message the run printed; for the FMU
that asks to stop, FMPy's ``simulate_fmu`` on the same FMU (it ends a run when fmi2DoStep returns
fmi2Discard and fmi2GetBooleanStatus(fmi2Terminated) is true) and the FMU's closed form.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import fmpy
import numpy as np
import pytest

from orchestration.build import DEFAULT_OUT, ensure_fmus
from orchestration.results import read_csv

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "fmus"))
import build as test_fmu_build  # noqa: E402  (tests/fmus/build.py)


@pytest.fixture(scope="module")
def built_fmus():
    if os.environ.get("DPCOSIM_FMU_DIR"):
        pytest.skip("cosim.py always uses build/fmus")
    return ensure_fmus(DEFAULT_OUT, quiet=True)


def cosim(*args, timeout=120, env=None):
    return subprocess.run([sys.executable, "orchestration/cosim.py", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, env=env)


# ---- Ctrl-C ------------------------------------------------------------------------------------------
def test_sigint_ends_the_run_with_130_and_keeps_the_rows(built_fmus, tmp_path):
    """SIGINT while the master steps bcfaa_svd: exit 130, one line "interrupted at t = T s; N rows
    kept in .../results.csv", no traceback and no FMU fatal message; results.csv has exactly N rows,
    the last at T, and metadata.json says Interrupted."""
    out = tmp_path / "run"
    csv = out / "results.csv"
    proc = subprocess.Popen([sys.executable, "orchestration/cosim.py", "--system", "bcfaa_svd",
                             "--stop-time", "20000", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        # the sink flushes every 500 rows: more than one flush on disk means the loop is stepping
        while time.monotonic() < deadline and proc.poll() is None:
            if csv.exists() and csv.stat().st_size > 0 and sum(1 for _ in csv.open()) > 1000:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr and "fatal" not in stderr.lower(), stderr[-2000:]
    m = re.search(r"^interrupted at t = ([0-9.]+) s; (\d+) rows kept in (.+results\.csv)$", stderr, re.M)
    assert m, stderr[-2000:]
    t_end, rows = float(m.group(1)), int(m.group(2))
    assert Path(m.group(3)) == csv
    md = json.loads((out / "metadata.json").read_text())
    res = read_csv(csv, md["column_types"])
    assert len(res) == rows > 1000
    assert res["time"][-1] == pytest.approx(t_end)
    assert np.allclose(np.diff(res["time"]), 0.1)
    assert md["status"] == "Interrupted" and md["rows"] == rows
    assert not (out / "motion.png").exists()          # no figures after an interruption


def _default_sigint():
    """The child starts with SIGINT's default action, as a program started from a terminal. A child
    inherits an ignored SIGINT, and Python then installs no KeyboardInterrupt handler: in two
    full-suite runs (never alone) this test's run ended 0, as if the signal was ignored after the
    master restored the handler it found; which earlier test leaves SIGINT ignored is not known."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_sigint_while_drawing_the_figures_keeps_the_whole_run(built_fmus, tmp_path):
    """SIGINT as soon as the run's last step is done (the figures are being drawn): exit 130, no
    traceback, the message says the run was complete, and results.csv has every row."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "orchestration/cosim.py", "--system", "bcfaa_svd_thrusters",
                             "--stop-time", "60", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "DPCOSIM_PROGRESS": "lines"}, preexec_fn=_default_sigint)
    try:
        for line in proc.stderr:
            if "100 %" in line:
                # into the figures: they take 1.5-2.7 s here after the last step (measured), and
                # with 1.0 s the test failed once in a full-suite run on a fresh clone (output lost)
                time.sleep(0.3)
                proc.send_signal(signal.SIGINT)
                break
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr and "fatal" not in stderr.lower(), stderr[-2000:]
    # (on a loaded machine the signal may still find the master closing the FMUs: interrupted at t = 60 s)
    assert re.search(r"^interrupted (while drawing the figures \(the run had reached t = 60 s\)|at t = 60 s); "
                     r"601 rows kept in .+results\.csv$", stderr, re.M), stderr[-2000:]
    assert sum(1 for _ in (out / "results.csv").open()) == 1 + 601


# ---- an FMU that asks to stop ------------------------------------------------------------------------------
STAIR_SYSTEM = """
description = "one FMU that asks to end the simulation at t = 9 s (the Reference FMUs' Stair)"
[experiment]
stop_time = 20.0
step_size = 1.0
[components.stair]
fmu = "{fmu}"
"""


@pytest.fixture(scope="module")
def stair():
    return str(test_fmu_build.ensure()["stair_stop"])


def test_an_fmu_that_asks_to_stop_ends_the_run_cleanly(stair, tmp_path):
    """The run ends at t = 9 s (exit 0, the reason printed), with the rows 0 ... 9 s: those of FMPy's
    simulate_fmu, and the closed form counter = 1 + t."""
    path = tmp_path / "stair.toml"
    path.write_text(STAIR_SYSTEM.format(fmu=stair))
    out = tmp_path / "out"
    proc = cosim("--system", path, "--out", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "stopped at t = 9 s: stair asked to end the simulation at t = 9 s" in proc.stdout, proc.stdout
    assert "error" not in proc.stderr.lower(), proc.stderr
    md = json.loads((out / "metadata.json").read_text())
    assert md["status"] == "ok" and md["stopped"]["component"] == "stair" and md["stopped"]["t"] == 9.0
    res = read_csv(out / "results.csv", md["column_types"])
    assert res["time"].tolist() == [float(k) for k in range(10)]
    assert res["stair.counter"].tolist() == list(range(1, 11))
    ref = fmpy.simulate_fmu(stair, stop_time=20.0, step_size=1.0, output_interval=1.0)
    # FMPy ends at the same point (it records that last point twice: once more after its loop)
    assert ref["time"][-1] == ref["time"][-2] == 9.0
    assert ref["time"][:-1].tolist() == res["time"].tolist()
    assert ref["counter"][:-1].tolist() == res["stair.counter"].tolist()


def test_a_failed_step_is_still_an_error(built_fmus, tmp_path):
    """pythonfmu says fmi2Terminated after any discarded step: one that logged an error (here the
    predictor refusing another step) stays an FMU error, exit 1, naming the parameter to set."""
    proc = cosim("--system", "bcfaa_svd", "--stop-time", "1", "--step-size", "0.5", "--no-plot",
                 "--out", tmp_path / "o")
    assert proc.returncode == 1, proc.stderr
    assert "--set controller.pred_step=0.5" in proc.stderr, proc.stderr
    assert "stopped" not in proc.stdout


# ---- errors and exit statuses --------------------------------------------------------------------------------
@pytest.mark.parametrize("args, fragment", [
    (["--system", "bcfaa_svd", "--bogus"], "unrecognized arguments: --bogus"),
    ([], "--system is required"),
    (["--system", "bcfaa_svd", "--algorithm", "euler"], "invalid choice: 'euler'"),
])
def test_usage_errors_share_the_exit_status_of_bad_input(args, fragment):
    proc = cosim(*args)
    assert proc.returncode == 1, proc.stderr
    assert fragment in proc.stderr


@pytest.mark.parametrize("item, fragment", [
    ("vessel.x0=abc", "--set vessel.x0=abc: vessel.x0 is Real, got 'abc' (not a number)"),
    ("vessel.x0=1e999", "--set vessel.x0=1e999: vessel.x0 is Real, got 1e999 (not finite)"),
    ("vessel.nosuch=1.50", "--set vessel.nosuch=1.50: vessel ("),
    ("ship.x0=1", "--set ship.x0=1: 'ship' is not a component of system bcfaa_svd"),
])
def test_set_errors_name_set_and_echo_the_text(built_fmus, tmp_path, item, fragment):
    proc = cosim("--system", "bcfaa_svd", "--stop-time", "1", "--no-plot", "--out", tmp_path / "o", "--set", item)
    assert proc.returncode == 1, proc.stderr
    line = [x for x in proc.stderr.splitlines() if x.startswith("error:")]
    assert len(line) == 1 and line[0].startswith(f"error: {fragment}"), proc.stderr


def test_a_step_the_delays_do_not_allow_names_what_to_set(built_fmus):
    proc = cosim("--system", "bcfaa_svd", "--stop-time", "1", "--no-plot", "--step-size", "0.3")
    assert proc.returncode == 1
    assert "not a multiple of the step size 0.3 s" in proc.stderr
    assert "0.2, 0.25, 0.5, 1 s" in proc.stderr and "controller.pred_step" in proc.stderr


# ---- output folders ---------------------------------------------------------------------------------------------
def test_a_changed_run_gets_its_own_folder():
    from orchestration.cosim import ROOT as CR, default_out
    from types import SimpleNamespace as NS
    base = dict(set=None, delay_factor=None, latency=None, vessel=None, step_size=None, algorithm=None)
    assert default_out("bcfaa_svd", NS(**base)) == CR / "results" / "bcfaa_svd"
    changed = NS(**{**base, "set": ["vessel.x0=-20", "environment.wind_speed=15"], "vessel": "strong_heavy"})
    assert default_out("bcfaa_svd", changed) == (
        CR / "results" / "bcfaa_svd__vessel.x0=-20__environment.wind_speed=15__vessel=strong_heavy")
    odd = NS(**{**base, "set": ["env.label=a b/c"], "delay_factor": ["thrust=1.1"]})
    assert default_out("x.toml", odd).name == "x__env.label=a_b_c__delay_factor.thrust=1.1"
    long = NS(**{**base, "set": [f"c.v{i}={i}" for i in range(40)]})
    other = NS(**{**base, "set": [f"c.v{i}={i + 1}" for i in range(40)]})
    assert len(default_out("s", long).name) <= 104
    assert default_out("s", long) != default_out("s", other)


# ---- progress -------------------------------------------------------------------------------------------------------
def test_progress_off_a_terminal_is_five_plain_lines_with_rate_and_eta(monkeypatch):
    import io
    from orchestration.progress import Progress
    monkeypatch.delenv("DPCOSIM_PROGRESS", raising=False)
    stream = io.StringIO()
    p = Progress(200, "sweep", unit="runs", stream=stream)
    for k in range(1, 201):
        p.update_to(k, failed=k // 100)
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert [line.split(":")[1].split("%")[0].strip() for line in lines] == ["0", "25", "50", "75", "100"]
    assert "50/200 runs" in lines[1] and "runs/s, about " in lines[1] and "left" in lines[1]
    assert lines[-1].startswith("sweep: 100 % (200/200 runs") and lines[-1].endswith("2 failed)")


def test_progress_on_a_terminal_is_one_tqdm_line(monkeypatch):
    import io
    from orchestration.progress import RunProgress

    class TTY(io.StringIO):
        def isatty(self):
            return True
    monkeypatch.delenv("DPCOSIM_PROGRESS", raising=False)
    stream = TTY()
    p = RunProgress("bcfaa_svd", 0.1, stream=stream)
    for k in range(1, 6001):
        p(k, 6000)
    text = stream.getvalue()
    assert text.count("\n") == 1                  # redrawn in place ("\r"), one line left at the end
    last = text.rstrip("\n").split("\r")[-1]
    assert last.startswith("bcfaa_svd: 100%|") and "600/600 s simulated" in last and "s/s]" in last


# ---- figures ------------------------------------------------------------------------------------------------------
def test_force_axis_is_not_set_by_a_t0_spike():
    """bcfaa_svd's t = 0 command (1.49e8 N, a thousand times its steady thrust) is left off the
    axis: the limits span the rest (+-12 % margin); without a spike the whole range is kept."""
    from orchestration.plots import robust_limits
    y = np.r_[1.49e5, 2.0 * np.sin(np.linspace(0, 20, 5999))]    # kN
    lo, hi = robust_limits([y])
    assert lo == pytest.approx(-2.0 - 0.12 * 4.0, rel=1e-3) and hi == pytest.approx(2.0 + 0.12 * 4.0, rel=1e-3)
    lo, hi = robust_limits([np.r_[0.0, 10.0, -30.0]])
    assert (lo, hi) == pytest.approx((-30.0 - 4.8, 10.0 + 4.8))


def test_errors_figure_is_in_the_ships_frame():
    """e_b = R(psi)^T (p - p_d): heading east (psi = 90 deg), a ship 3 m north and 4 m east of the
    set-point is 4 m ahead and 3 m to port (sway -3 m)."""
    from orchestration.plots import body_errors
    res = np.zeros(2, dtype=[("time", float), ("vessel.x", float), ("vessel.y", float), ("vessel.psi", float)])
    res["vessel.x"], res["vessel.y"], res["vessel.psi"] = 3.0, 4.0, np.pi / 2
    surge, sway, psi = body_errors(res, (0.0, 0.0, 0.0))
    assert surge == pytest.approx([4.0, 4.0]) and sway == pytest.approx([-3.0, -3.0])
    assert psi == pytest.approx([np.pi / 2] * 2)


def test_metrics_table_units_and_not_settled():
    from orchestration.metrics import compute, table
    t = np.arange(0, 10.01, 0.1)
    res = np.zeros(len(t), dtype=[(n, float) for n in ("time", "vessel.x", "vessel.y", "vessel.psi")])
    res["time"], res["vessel.x"], res["vessel.psi"] = t, 1.0, np.radians(2.0)     # never settles in x, psi
    text = table(compute(res))
    psi = next(line for line in text.splitlines() if line.startswith("psi"))
    assert psi.split()[1] == "deg" and float(psi.split()[5]) == pytest.approx(2.0)    # max|e| in deg
    assert "not settled" in psi and "nan" not in text


def test_an_unfinished_count_ends_with_its_note(monkeypatch):
    """The capability analysis counts heading searches and notes the runs of runs.csv: stopped
    short (--max-runs), its last line still gives the runs, the number its summary prints."""
    import io
    from orchestration.progress import Progress
    monkeypatch.delenv("DPCOSIM_PROGRESS", raising=False)
    stream = io.StringIO()
    p = Progress(2, "capability", unit="searches", stream=stream)
    p.note("6 runs")
    p.close()
    p.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and lines[-1].startswith("capability:   0 % (0/2 searches") and lines[-1].endswith("6 runs)")


# ---- one exit status for bad input, usage errors included, in every command line ----------------
@pytest.mark.parametrize("script", ["orchestration/cosim.py", "orchestration/compare.py", "orchestration/build.py",
                                    "orchestration/sweep.py", "orchestration/capability.py",
                                    "orchestration/robustness.py", "orchestration/margins.py",
                                    "orchestration/report.py", "orchestration/export.py",
                                    "orchestration/crosscheck.py"])
def test_a_usage_error_exits_1_in_every_command_line(script):
    """argparse alone exits 2 on a usage error; the tools exit 1, the status of bad input
    (orchestration/cli.py), with argparse's usage and its one-line error."""
    proc = subprocess.run([sys.executable, str(ROOT / script), "--no-such-option"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-1000:])
    assert proc.stderr.startswith("usage: ") and ": error: " in proc.stderr
    assert "Traceback" not in proc.stderr
