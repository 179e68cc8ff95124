"""``python orchestration/cosim.py`` as a user runs it: exit codes, one-line errors, output files.

Exit status: 0 ok, 1 bad input (usage errors included) or FMU error, 3 divergence, 130 interrupted
(tests/test_first_hour.py). Errors are one ``error:`` line on
stderr, without a traceback unless ``--debug``. Every run is a subprocess from the repository root.
"""

import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestration.build import DEFAULT_OUT, ensure_fmus
from orchestration.results import read_csv
from orchestration.system import CATALOGUE

ROOT = Path(__file__).resolve().parent.parent
CATALOGUE_NAMES = ("bcfaa_svd", "bcfaa_sf", "pid_svd", "pid_sf",
                   "bcfaa_svd_nodelay", "bcfaa_sf_nodelay", "pid_svd_nodelay", "pid_sf_nodelay")
THRUST = ("tau_x", "tau_y", "tau_n")


@pytest.fixture(scope="module", autouse=True)
def built_fmus():
    """Build once up front, so that no CLI run below pays for (or races on) a build."""
    if os.environ.get("DPCOSIM_FMU_DIR"):
        pytest.skip("cosim.py always uses build/fmus")
    return ensure_fmus(DEFAULT_OUT, quiet=True)


def cosim(*args, timeout=120):
    proc = subprocess.run([sys.executable, "orchestration/cosim.py", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)
    return proc


def error_lines(proc):
    return [line for line in proc.stderr.splitlines() if line.startswith("error:")]


def assert_one_line_error(proc, code, *fragments):
    assert proc.returncode == code, (proc.returncode, proc.stderr[-2000:])
    lines = error_lines(proc)
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


# ---- listing and options ---------------------------------------------------------------------------
def test_list_prints_one_line_per_catalogue_system():
    proc = cosim("--list")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    names = [line.split()[0] for line in lines]
    assert len(lines) == len(list(CATALOGUE.glob("*.toml"))) >= 8
    assert set(CATALOGUE_NAMES) <= set(names)
    assert len(set(names)) == len(names)
    for line in lines:
        assert "(invalid" not in line
        assert len(line.split(None, 1)) == 2                   # a name and a description
    assert "15, 10, 12" in lines[names.index("bcfaa_svd")]


def test_kebab_case_options_exist():
    proc = cosim("--help")
    assert proc.returncode == 0
    for option in ("--system", "--out", "--stop-time", "--step-size", "--algorithm", "--set",
                   "--no-plot", "--list", "--debug"):
        assert option in proc.stdout, option
    assert "jacobi" in proc.stdout and "gauss-seidel" in proc.stdout
    proc = cosim("--system", "pid_svd_nodelay", "--stop_time", "1")
    assert proc.returncode != 0 and "Traceback" not in proc.stderr


def test_without_system_or_list_is_a_usage_error():
    proc = cosim()
    assert proc.returncode != 0 and "--system" in proc.stderr and "Traceback" not in proc.stderr


def test_bad_algorithm_is_refused():
    proc = cosim("--system", "pid_svd_nodelay", "--algorithm", "newton", "--no-plot")
    assert proc.returncode != 0 and "newton" in proc.stderr and "Traceback" not in proc.stderr


# ---- failures -----------------------------------------------------------------------------------------
def test_unknown_system(tmp_path):
    proc = cosim("--system", "no_such_system", "--out", tmp_path)
    assert_one_line_error(proc, 1, "no_such_system")


def test_unknown_system_with_debug_shows_the_traceback(tmp_path):
    proc = cosim("--system", "no_such_system", "--out", tmp_path, "--debug")
    assert proc.returncode != 0
    assert "Traceback" in proc.stderr and "SystemFileError" in proc.stderr


def test_malformed_system_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('description = "x"\n[experiment\n')
    assert_one_line_error(cosim("--system", path, "--out", tmp_path / "out"), 1, str(path), "TOML")


def test_set_unknown_variable(tmp_path):
    line = assert_one_line_error(
        cosim("--system", "pid_svd_nodelay", "--stop-time", "1", "--no-plot", "--out", tmp_path,
              "--set", "vessel.no_such_var=1"), 1, "no_such_var", "vessel")
    assert line.startswith("error: --set vessel.no_such_var=1: ")   # the option, as typed (issue 26)


def test_set_unknown_component(tmp_path):
    assert_one_line_error(cosim("--system", "pid_svd_nodelay", "--stop-time", "1", "--no-plot",
                                "--out", tmp_path, "--set", "hull.x0=1"), 1, "hull")


def test_set_without_value(tmp_path):
    assert_one_line_error(cosim("--system", "pid_svd_nodelay", "--stop-time", "1", "--no-plot",
                                "--out", tmp_path, "--set", "vessel.x0"), 1, "vessel.x0")


def test_bad_stop_time(tmp_path):
    assert_one_line_error(cosim("--system", "pid_svd_nodelay", "--stop-time", "-1", "--no-plot",
                                "--out", tmp_path), 1, "stop_time")


def test_step_size_that_does_not_divide_the_delay(tmp_path):
    assert_one_line_error(cosim("--system", "pid_svd", "--stop-time", "20", "--step-size", "0.4",
                                "--no-plot", "--out", tmp_path), 1, "not a multiple", "connections.thrust")


def test_fmu_error_names_the_fmu_and_exits_1(tmp_path):
    """The environment FMU refuses an unknown disturbance when it leaves initialisation (fmi2Fatal).
    Exit 1, not a crash: a fatal instance must not be terminated or freed (that segfaulted)."""
    proc = cosim("--system", "pid_svd_nodelay", "--stop-time", "2", "--no-plot", "--out", tmp_path,
                 "--set", "environment.disturbance=bogus")
    line = assert_one_line_error(proc, 1, "FMU environment", "environment.fmu")
    assert "Initialization" in line
    # issue 15: no claim of results that were not written (the CSV holds only its header)
    assert "kept" not in line and "no results: the run failed before its first communication point" in line
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 1
    md = json.loads((tmp_path / "metadata.json").read_text())
    assert md["status"] == "FMUError" and md["rows"] == 0


def test_fmu_error_in_process_leaves_a_sane_interpreter(tmp_path):
    """Regression: after an FMU returned fmi2Fatal, closing the other FMUs and collecting garbage
    must not crash the host process."""
    code = f"""
import gc, sys
sys.path.insert(0, {str(ROOT)!r})
from orchestration.errors import FMUError
from orchestration.run import run_system
r = run_system("bcfaa_svd_nodelay", out={str(tmp_path)!r}, stop_time=1.0, plot=False,
               start={{"environment.disturbance": "bogus"}}, raise_errors=False)
assert isinstance(r.error, FMUError), r.error
gc.collect()
r = run_system("pid_svd_nodelay", out={str(tmp_path)!r}, stop_time=1.0, plot=False)
assert r.ok and len(r.results) == 11
gc.collect()
print("alive")
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    assert "alive" in proc.stdout


def test_divergence_exits_3_and_keeps_the_results(tmp_path):
    """bcfaa_svd_uncompensated (the paper's design under T = [15, 10, 12] s) runs away."""
    proc = cosim("--system", "bcfaa_svd_uncompensated", "--no-plot", "--out", tmp_path)
    line = assert_one_line_error(proc, 3, "diverged", str(tmp_path))
    n_rows = int(re.search(r"results up to the failure kept in .*: (\d+) rows", line).group(1))
    t_fail = float(re.search(r"diverged at t = ([0-9.eE+-]+) s", line).group(1))
    assert 15.0 < t_fail < 600.0
    res = read_csv(tmp_path / "results.csv")
    assert res["time"][-1] == t_fail                          # rows up to the failure, no further
    assert np.array_equal(res["time"], np.arange(len(res)) * 0.1)
    assert max(abs(res["vessel.x"][-1]), abs(res["vessel.y"][-1])) > 1000.0
    assert np.all(np.abs(res["vessel.y"][:-1]) <= 1000.0) and np.all(np.abs(res["vessel.x"][:-1]) <= 1000.0)
    md = json.loads((tmp_path / "metadata.json").read_text())
    assert md["status"] == "DivergenceError" and "diverged" in md["error"]
    assert md["rows"] == len(res) == n_rows
    assert (tmp_path / "metrics.json").exists()
    # the "must show": the delayed thrust in results.csv is the command shifted exactly
    for ch, n in zip(THRUST, (150, 100, 120)):
        assert np.all(res[f"vessel.{ch}"][:n] == 0.0)
        assert np.array_equal(res[f"vessel.{ch}"][n:], res[f"controller.{ch}"][:-n])


# ---- successful runs -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("short")
    proc = cosim("--system", "pid_svd_nodelay", "--stop-time", "20", "--no-plot", "--out", out)
    return proc, out


def test_short_run_succeeds_and_prints_a_summary(short_run):
    proc, out = short_run
    assert proc.returncode == 0, proc.stderr
    assert not error_lines(proc) and "Traceback" not in proc.stderr
    assert "201 points" in proc.stdout
    assert "IAE" in proc.stdout and "ITAE" in proc.stdout and "wear" in proc.stdout
    assert str(out) in proc.stdout
    assert not list(out.glob("*.png"))                         # --no-plot


def test_results_csv_follows_the_cross_check_conventions(short_run):
    _, out = short_run
    text = (out / "results.csv").read_text().splitlines()
    header = text[0].split(",")
    assert header[0] == '"time"'
    assert all(h.startswith('"') and h.endswith('"') and h.count('"') == 2 for h in header)
    names = [h.strip('"') for h in header]
    for comp, var in [("vessel", v) for v in ("x", "y", "psi", "u", "v", "r")] + \
                     [("environment", v) for v in ("tau_env_x", "tau_env_y", "tau_env_n")] + \
                     [("controller", v) for v in THRUST] + [("vessel", v) for v in THRUST]:
        assert f"{comp}.{var}" in names
    assert len(text) == 1 + 201
    res = read_csv(out / "results.csv")
    assert res.dtype.names[0] == "time"
    assert np.array_equal(res["time"], np.arange(201) * 0.1) and res["time"][-1] == 20.0
    assert np.all(np.isfinite(np.column_stack([res[n] for n in res.dtype.names])))


def test_metadata_has_checksums_versions_and_wall_time(short_run):
    _, out = short_run
    md = json.loads((out / "metadata.json").read_text())
    assert md["system"] == "pid_svd_nodelay" and md["status"] == "ok" and md["error"] == ""
    assert md["rows"] == 201
    assert md["experiment"] == {"start_time": 0.0, "stop_time": 20.0, "step_size": 0.1, "algorithm": "jacobi"}
    assert set(md["components"]) == {"vessel", "environment", "controller"}
    for name, comp in md["components"].items():
        digest = comp["sha256"]
        assert re.fullmatch(r"[0-9a-f]{64}", digest), name
        assert digest == hashlib.sha256(Path(comp["fmu"]).read_bytes()).hexdigest(), name
    assert Path(md["components"]["controller"]["fmu"]).name == "controller_pid.fmu"
    assert md["components"]["environment"]["start"] == {"disturbance": "svd"}
    for package in ("python", "numpy", "fmpy", "pythonfmu", "dpcosim"):
        assert md["versions"][package], package
    assert md["wall_time_s"] > 0 and md["real_time_factor"] > 0
    delays = {(c["from"], c["to"]): c["delay"] for c in md["connections"]}
    assert delays[("controller.tau_x", "vessel.tau_x")] == 0.0


def test_metrics_json(short_run):
    _, out = short_run
    m = json.loads((out / "metrics.json").read_text())
    for dof in ("x", "y", "psi"):
        for key in ("IAE", "ISE", "ITAE", "max_excursion", "final", "settling_time", "overshoot_percent"):
            assert key in m[dof], (dof, key)
        assert m[dof]["IAE"] > 0
    assert m["x"]["max_excursion"] == 10.0 and m["y"]["max_excursion"] == 5.0
    for ch in THRUST:
        assert m[ch]["energy"] > 0 and m[ch]["wear"] > 0


def test_run_with_plots_writes_the_figures(tmp_path):
    proc = cosim("--system", "pid_sf_nodelay", "--stop-time", "10", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in ("motion.png", "errors.png", "forces.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name


def test_gauss_seidel_is_accepted(tmp_path):
    proc = cosim("--system", "pid_svd_nodelay", "--stop-time", "5", "--no-plot", "--out", tmp_path,
                 "--algorithm", "gauss-seidel")
    assert proc.returncode == 0, proc.stderr
    md = json.loads((tmp_path / "metadata.json").read_text())
    assert md["experiment"]["algorithm"] == "gauss-seidel"


def test_step_size_override(tmp_path):
    # the compensated controller's predictor is discretised at its own pred_step: set it alike
    refused = cosim("--system", "pid_svd", "--stop-time", "20", "--step-size", "0.05", "--no-plot",
                    "--out", tmp_path / "refused")
    assert_one_line_error(refused, 1, "pred_step")
    proc = cosim("--system", "pid_svd", "--stop-time", "20", "--step-size", "0.05", "--no-plot",
                 "--out", tmp_path, "--set", "controller.pred_step=0.05")
    assert proc.returncode == 0, proc.stderr
    res = read_csv(tmp_path / "results.csv")
    assert len(res) == 401
    assert np.array_equal(res["time"], np.arange(401) * 0.05) and res["time"][-1] == 20.0
    for ch, n in zip(THRUST, (300, 200, 240)):                   # 15, 10, 12 s at 0.05 s
        assert np.all(res[f"vessel.{ch}"][:n] == 0.0)
        assert np.array_equal(res[f"vessel.{ch}"][n:], res[f"controller.{ch}"][:-n])


def test_set_start_values_reach_the_fmus(tmp_path):
    proc = cosim("--system", "pid_svd_nodelay", "--stop-time", "1", "--no-plot", "--out", tmp_path,
                 "--set", "vessel.x0=3.5", "--set", "environment.disturbance=none")
    assert proc.returncode == 0, proc.stderr
    res = read_csv(tmp_path / "results.csv")
    assert res["vessel.x"][0] == 3.5
    assert np.all(res["environment.tau_env_x"] == 0.0)
    md = json.loads((tmp_path / "metadata.json").read_text())
    assert md["components"]["vessel"]["start"] == {"x0": 3.5}


def test_system_given_as_a_path(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(f"extends = {json.dumps(str(CATALOGUE / 'pid_svd_nodelay.toml'))}\n"
                    'description = "my variant"\n[experiment]\nstop_time = 2.0\n')
    proc = cosim("--system", path, "--no-plot", "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    md = json.loads((tmp_path / "out" / "metadata.json").read_text())
    assert md["system"] == "mine" and md["description"] == "my variant" and md["rows"] == 21
    assert Path(md["system_file"]) == path


def test_set_numbers_keep_their_text_for_string_variables():
    """``--set comp.s=42`` gives 42.0 to a Real and the text "42" to a String (issue 15)."""
    from types import SimpleNamespace

    from orchestration.cosim import parse_set
    from orchestration.fmu import convert_start
    value = parse_set(["environment.disturbance=42"])["environment.disturbance"]
    var = dict(variability="fixed", min=None, max=None)
    assert convert_start(SimpleNamespace(type="String", **var), value) == "42"
    assert convert_start(SimpleNamespace(type="Real", **var), value) == 42.0
    assert convert_start(SimpleNamespace(type="Integer", **var), value) == 42


def test_start_value_of_the_wrong_type_names_file_field_and_value(tmp_path):
    proc = cosim("--system", "pid_svd_nodelay", "--stop-time", "1", "--no-plot", "--out", tmp_path,
                 "--set", "controller.predictor=0.5")
    # a --set value is named by the option as typed (issue 26), not by the system file's field
    line = assert_one_line_error(proc, 1, "--set controller.predictor=0.5:", "is Integer", "0.5", "not an integer")
    assert "kept" not in line
    assert not (tmp_path / "results.csv").exists()      # refused before anything ran


# ---- start values outside the declared bounds (issue 27) ------------------------------------------
def test_a_start_value_beyond_its_max_is_refused_in_seconds(tmp_path):
    """The reported bug: T_x = 1e9 grew a run to 23.8 GB. Now the master refuses it against the
    model description's max before any FMU is instantiated: exit 1 in seconds, one line naming the
    field, the value and the range."""
    import time

    t = time.monotonic()
    proc = cosim("--system", "bcfaa_svd", "--set", "controller.T_x=1e9", "--stop-time", "1",
                 "--out", tmp_path / "out", "--no-plot", timeout=60)
    elapsed = time.monotonic() - t
    assert_one_line_error(proc, 1, "--set controller.T_x=1e9", "controller.T_x = 1e9",
                          "above its max 120.0 (its range [0.0, 120.0])")
    assert elapsed < 20, elapsed
    assert not (tmp_path / "out" / "results.csv").exists()


def test_a_nan_start_value_of_a_bounded_parameter_is_refused(tmp_path):
    proc = cosim("--system", "pid_svd", "--set", "vessel.mass_scale=nan", "--out", tmp_path / "out", "--no-plot")
    assert_one_line_error(proc, 1, "--set vessel.mass_scale=nan", "vessel.mass_scale = nan is not a number, "
                                   "outside its range [0.01, 100.0]")


def test_a_negative_wind_speed_is_refused(tmp_path):
    proc = cosim("--system", "bcfaa_svd", "--set", "environment.wind_speed=-5", "--stop-time", "1",
                 "--out", tmp_path / "out", "--no-plot", timeout=60)
    assert_one_line_error(proc, 1, "--set environment.wind_speed=-5", "environment.wind_speed = -5",
                          "below its min 0.0 (its range [0.0, 100.0])")


def test_a_delay_beyond_a_million_steps_is_refused(tmp_path):
    """--delay-factor scales the plant's delays: 1e6 x 15 s is 1.5e8 steps of 0.1 s, which the
    master's delay line would hold in memory (3.6 GB); refused at load, naming the connection."""
    proc = cosim("--system", "bcfaa_svd", "--delay-factor", "thrust=1e6", "--out", tmp_path / "out", "--no-plot")
    assert_one_line_error(proc, 1, "connections.thrust (controller.tau_x -> vessel.tau_x)",
                          "delay 15000000.0 s is 150000000 steps of 0.1 s, more than the 1000000 a delay line holds")
    ok = cosim("--system", "bcfaa_svd", "--delay-factor", "thrust=2", "--stop-time", "0.5", "--out",
               tmp_path / "ok", "--no-plot")
    assert ok.returncode in (0, 3), ok.stderr[-2000:]


def test_irregular_sea_run_records_its_seed_and_the_sea(tmp_path):
    """issue 22: a run with the irregular sea records the environment's seed in metadata.json, and
    results.csv holds the new environment outputs (elevation, WF motion, the parts of tau_env); a
    regular run records the (unused) default seed too."""
    proc = cosim("--system", "pid_svd_nodelay", "--stop-time", "20", "--no-plot", "--out", tmp_path,
                 "--set", "environment.sea=irregular", "--set", "environment.seed=5",
                 "--set", "environment.beaufort=6")
    assert proc.returncode == 0, proc.stderr[-2000:]
    md = json.loads((tmp_path / "metadata.json").read_text())
    assert md["seeds"] == {"environment.seed": 5}
    from orchestration.results import read_csv
    res = read_csv(tmp_path / "results.csv")
    z = np.asarray(res["environment.wave_elevation"])
    assert np.isfinite(z).all() and 0.1 < z.std() < 3.0            # BF 6: Hs 3.1 m, std ~0.78 m
    total = sum(np.asarray(res[f"environment.tau_{part}_y"]) for part in ("wind", "drift", "current"))
    np.testing.assert_allclose(np.asarray(res["environment.tau_env_y"]), total, rtol=1e-9, atol=1e-6)
    proc = cosim("--system", "pid_svd_nodelay", "--stop-time", "1", "--no-plot", "--out", tmp_path / "r")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((tmp_path / "r" / "metadata.json").read_text())["seeds"] == {"environment.seed": 0}
