"""The plant differs from the controller's assumption (issue 11): plant overrides and the robustness map.

Plant overrides (orchestration/system.py ``with_plant``, ``cosim.py --delay-factor/--latency/--vessel``,
``[plant]`` in a system file, ``plant.*`` sweep parameters) change the connections and the vessel
only. The checks read results.csv: a delay factor c delivers the commanded thrust exactly
round(c T / h) steps late, a latency L shifts the controller's measured input by exactly L / h
steps, and the controller's own T_x/T_y/T_n never change.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestration import system as system_mod
from orchestration.errors import SystemFileError
from orchestration.results import read_csv
from orchestration.run import run_system

ROOT = Path(__file__).resolve().parent.parent
H = 0.1
T_PAPER = (15.0, 10.0, 12.0)            # the paper's thrust delays [s], section 4
THRUST = ("tau_x", "tau_y", "tau_n")
STATE = ("x", "y", "psi", "u", "v", "r")
MISMATCH_KEYS = {"mass_scale", "damping_scale", "d_quad_x", "d_quad_y", "d_quad_n", "bias_x", "bias_y", "bias_n"}


def delays(system, name):
    return [c.delay for c in system.connections if c.name == name]


# ---- the override itself (no FMU) ----------------------------------------------------------------
def test_delay_factor_scales_the_thrust_connection_only():
    base = system_mod.load("bcfaa_svd")
    s = system_mod.with_overrides(base, start={"plant.delay_factor.thrust": 1.1})
    assert delays(s, "thrust") == pytest.approx([16.5, 11.0, 13.2], abs=1e-12)
    assert all(d is None for d in delays(s, "measurement"))
    # the controller is told nothing: its predictor still assumes 15 / 10 / 12 s
    assert s.components["controller"].start == base.components["controller"].start
    assert [s.components["controller"].start[k] for k in ("T_x", "T_y", "T_n")] == list(T_PAPER)
    rec = s.notes["plant"]
    assert rec["nominal_delays"]["thrust"] == list(T_PAPER) and rec["delays"]["thrust"] == delays(s, "thrust")
    assert rec["rounded"] == []


def test_rounding_to_the_step_is_recorded():
    s = system_mod.with_overrides(system_mod.load("bcfaa_svd"),
                                  start={"plant.delay_factor.thrust": 0.97, "plant.latency.measurement": 0.25})
    # 0.97 x (15, 10, 12) = (14.55, 9.7, 11.64) s -> nearest multiples of 0.1 s, halves up
    assert delays(s, "thrust") == [14.6, 9.7, 11.6]
    assert delays(s, "measurement") == [0.3] * 6
    rounded = s.notes["plant"]["rounded"]
    assert len(rounded) == 3 and any("14.55 s -> 14.6 s" in r for r in rounded)
    assert any("latency 0.25 s -> 0.3 s" in r for r in rounded)
    # at h = 0.05 s the same request needs no rounding of the latency; the factor is taken from
    # the system file's delays again (never compounded)
    s2 = system_mod.with_overrides(s, step_size=0.05)
    assert delays(s2, "thrust") == [14.55, 9.7, 11.65] and delays(s2, "measurement") == [0.25] * 6


def test_a_later_override_replaces_an_earlier_one(tmp_path):
    f = tmp_path / "late.toml"
    f.write_text(f"extends = {json.dumps(str(system_mod.CATALOGUE / 'bcfaa_svd.toml'))}\n"
                 'description = "bcfaa_svd, thrust 10 % late, 0.5 s latency"\n'
                 "[plant]\ndelay_factor = { thrust = 1.1 }\nlatency = { measurement = 0.5 }\n"
                 'vessel = "strong_heavy"\n')
    s = system_mod.load(f)
    assert delays(s, "thrust") == pytest.approx([16.5, 11.0, 13.2], abs=1e-12)
    assert delays(s, "measurement") == [0.5] * 6
    assert s.components["vessel"].start["mass_scale"] == 1.2
    same = system_mod.with_overrides(system_mod.load("bcfaa_svd"), start={
        "plant.delay_factor.thrust": 1.1, "plant.latency.measurement": 0.5, "plant.vessel": "strong_heavy"})
    assert s.connections == same.connections and s.components == same.components
    # the command line wins over the file, from the file's own delays: 1.2 x 15 = 18 s, not 1.1 x 1.2 x 15
    s2 = system_mod.with_overrides(s, start={"plant.delay_factor.thrust": 1.2, "plant.vessel": "nominal"})
    assert delays(s2, "thrust") == [18.0, 12.0, 14.4] and delays(s2, "measurement") == [0.5] * 6
    assert s2.components["vessel"].start["mass_scale"] == 1.0


def test_vessel_variants():
    from fmpy import read_model_description

    from orchestration.build import DEFAULT_OUT, ensure_fmus

    names = system_mod.vessel_variants()
    assert {"nominal", "mismatch", "strong_heavy", "strong_light"} <= set(names)
    starts = {n: system_mod.vessel_variant(n)[0] for n in names}
    assert all(set(v) == MISMATCH_KEYS for v in starts.values())
    # nominal = the vessel FMU's own defaults (the paper's model, Delta = 0)
    md = read_model_description(str(ensure_fmus(DEFAULT_OUT, quiet=True)["vessel"]))
    defaults = {v.name: float(v.start) for v in md.modelVariables if v.name in MISMATCH_KEYS}
    assert starts["nominal"] == defaults
    # mismatch = systems/base/mismatch.toml, the headline vessel
    assert starts["mismatch"] == system_mod.load("bcfaa_svd").components["vessel"].start
    # the strong corners: mass +-20 %, damping -+30 %, the other terms as in mismatch.toml
    for name, m, d in (("strong_heavy", 1.2, 0.7), ("strong_light", 0.8, 1.3)):
        assert (starts[name]["mass_scale"], starts[name]["damping_scale"]) == (m, d)
        assert {k: v for k, v in starts[name].items() if "scale" not in k} == \
               {k: v for k, v in starts["mismatch"].items() if "scale" not in k}
    # a nominal-vessel system switched to the mismatch is the headline's vessel, and says so
    s = system_mod.with_overrides(system_mod.load("bcfaa_svd_nodelay"), start={"plant.vessel": "mismatch"})
    assert s.components["vessel"].start == starts["mismatch"]
    assert s.notes["delta"] == system_mod.load("bcfaa_svd").notes["delta"]
    s = system_mod.with_overrides(system_mod.load("bcfaa_svd"), start={"plant.vessel": "nominal"})
    assert s.notes["delta"] == system_mod.load("bcfaa_svd_nodelay").notes["delta"]


@pytest.mark.parametrize("start, fragments", [
    ({"plant.delay_factor.thrus": 1.1}, ["plant.delay_factor.thrus", "no connection 'thrus'", "thrust"]),
    ({"plant.delay_factor.thrust": -1.0}, ["plant.delay_factor.thrust", ">= 0", "-1.0"]),
    ({"plant.latency.measurement": "soon"}, ["plant.latency.measurement", "'soon'"]),
    ({"plant.vessel": "huge"}, ["plant.vessel", "'huge'", "strong_heavy"]),
    ({"plant.speed": 1.0}, ["plant.speed", "plant.delay_factor.<connection>"]),
    ({"plant.vessel": "nominal", "vessel.mass_scale": 2.0}, ["vessel.mass_scale", "choose one"]),
])
def test_bad_overrides_are_refused(start, fragments):
    with pytest.raises(SystemFileError) as err:
        system_mod.with_overrides(system_mod.load("bcfaa_svd"), start=start)
    for f in fragments:
        assert f in str(err.value), (f, str(err.value))


def test_bad_plant_table_names_file_and_field(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(f"extends = {json.dumps(str(system_mod.CATALOGUE / 'pid_svd.toml'))}\n"
                 'description = "x"\n[plant]\ndelay_factors = { thrust = 1.1 }\n')
    with pytest.raises(SystemFileError, match=r"bad\.toml: plant: unknown field 'delay_factors'"):
        system_mod.load(f)
    f.write_text(f"extends = {json.dumps(str(system_mod.CATALOGUE / 'pid_svd.toml'))}\n"
                 'description = "x"\n[plant]\nlatency = { sensors = 0.5 }\n')
    with pytest.raises(SystemFileError, match=r"bad\.toml: plant\.latency\.sensors: system bad has no connection"):
        system_mod.load(f)


# ---- co-simulations: the delays are exact on results.csv ----------------------------------------
@pytest.fixture(scope="module")
def late_run(fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("late")
    r = run_system("bcfaa_svd", out=out, stop_time=40.0, plot=False,
                   start={"plant.delay_factor.thrust": 1.1, "plant.latency.measurement": 0.5})
    return r, read_csv(out / "results.csv"), json.loads((out / "metadata.json").read_text())


def test_delay_factor_delivers_thrust_round_c_T_over_h_steps_late(late_run):
    _, a, _ = late_run
    for ch, T in zip(THRUST, T_PAPER):
        n = round(1.1 * T / H)                      # 165, 110, 132 steps
        commanded, delivered = a[f"controller.{ch}"], a[f"vessel.{ch}"]
        assert np.all(delivered[:n] == 0.0)
        assert np.array_equal(delivered[n:], commanded[:-n])
        assert not np.array_equal(delivered[n - 1:], commanded[:-(n - 1)])   # not one step less
        assert np.ptp(commanded) > 0                                          # a signal that moves


def test_latency_shifts_the_controllers_input_by_L_over_h_steps(late_run):
    _, a, _ = late_run
    n = round(0.5 / H)
    for var in STATE:
        measured, true = a[f"controller.{var}"], a[f"vessel.{var}"]
        assert np.array_equal(measured[n:], true[:-n])
        assert np.all(measured[:n] == 0.0)          # the delay line's initial value before L
    assert not np.array_equal(a["controller.x"][n - 1:], a["vessel.x"][:-(n - 1)])


def test_metadata_records_the_plant_used(late_run):
    _, _, md = late_run
    plant = md["notes"]["plant"]
    assert plant["delay_factor"] == {"thrust": 1.1} and plant["latency"] == {"measurement": 0.5}
    assert plant["delays"]["thrust"] == pytest.approx([16.5, 11.0, 13.2], abs=1e-12)
    thrust = [c["delay"] for c in md["connections"] if c["to"].startswith("vessel.tau_") and
              c["from"].startswith("controller.")]
    assert thrust == plant["delays"]["thrust"]
    assert {k: md["components"]["controller"]["start"][k] for k in ("T_x", "T_y", "T_n")} == \
           dict(zip(("T_x", "T_y", "T_n"), T_PAPER))


def test_cosim_command_line(fmus, tmp_path):
    def cosim(*args):
        return subprocess.run([sys.executable, "orchestration/cosim.py", "--system", "pid_svd", "--no-plot",
                               "--stop-time", "25", "--out", str(tmp_path), *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)

    proc = cosim("--delay-factor", "thrust=0.97", "--latency", "measurement=0.2", "--vessel", "strong_light")
    assert proc.returncode == 0, proc.stderr
    assert "14.55 s -> 14.6 s" in proc.stdout
    a = read_csv(tmp_path / "results.csv")
    assert np.array_equal(a["vessel.tau_x"][146:], a["controller.tau_x"][:-146])
    assert np.array_equal(a["controller.y"][2:], a["vessel.y"][:-2])
    md = json.loads((tmp_path / "metadata.json").read_text())
    assert md["components"]["vessel"]["start"]["mass_scale"] == 0.8
    for args, fragment in ((("--delay-factor", "thrust"), "--delay-factor 'thrust'"),
                           (("--latency", "measurements=0.5"), "no connection 'measurements'"),
                           (("--vessel", "big"), "unknown vessel variant 'big'")):
        proc = cosim(*args)
        assert proc.returncode == 1 and fragment in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
