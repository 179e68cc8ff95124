"""System files (orchestration/system.py) and the checks made when a Master is built from them.

Every refusal is a SystemFileError whose message names the file and the offending field,
connection or variable. Files are written into tmp_path; FMUs are only read (model descriptions),
except for the start-value check, which needs an instantiated FMU.
"""

import json
import os
from pathlib import Path

import pytest

from orchestration import system as system_mod
from orchestration.build import DEFAULT_OUT, ensure_fmus
from orchestration.errors import CosimError, SystemFileError
from orchestration.master import Master
from orchestration.run import run_system

FMU_DIR = Path(os.environ.get("DPCOSIM_FMU_DIR", DEFAULT_OUT))
CATALOGUE = ("bcfaa_svd", "bcfaa_sf", "pid_svd", "pid_sf",
             "bcfaa_svd_nodelay", "bcfaa_sf_nodelay", "pid_svd_nodelay", "pid_sf_nodelay")
STATE = ("x", "y", "psi", "u", "v", "r")
THRUST = ("tau_x", "tau_y", "tau_n")

# A complete, valid PID system written out in full (no extends).
VALID = """
description = "test system"

[experiment]
stop_time = 2.0
step_size = 0.1

[components.vessel]
fmu = "vessel"

[components.environment]
fmu = "environment"
start = { disturbance = "none" }

[components.controller]
fmu = "controller_pid"

[connections.state]
from = ["vessel.x", "vessel.y", "vessel.psi", "vessel.u", "vessel.v", "vessel.r"]
to = ["environment.x", "environment.y", "environment.psi", "environment.u", "environment.v", "environment.r"]

[connections.measurement]
from = ["vessel.x", "vessel.y", "vessel.psi", "vessel.u", "vessel.v", "vessel.r"]
to = ["controller.x", "controller.y", "controller.psi", "controller.u", "controller.v", "controller.r"]

[connections.loads]
from = ["environment.tau_env_x", "environment.tau_env_y", "environment.tau_env_n"]
to = ["vessel.tau_env_x", "vessel.tau_env_y", "vessel.tau_env_n"]

[connections.thrust]
from = ["controller.tau_x", "controller.tau_y", "controller.tau_n"]
to = ["vessel.tau_x", "vessel.tau_y", "vessel.tau_n"]
delay = [0.5, 0.3, 0.0]
"""


@pytest.fixture(scope="module")
def fmu_paths():
    return {k: str(v) for k, v in ensure_fmus(FMU_DIR, quiet=True).items()}


@pytest.fixture
def write(tmp_path):
    def w(text, name="system.toml"):
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path
    return w


def refused(source, *fragments, fmus=None):
    """Load (and, with ``fmus``, build a Master from) ``source``; return the SystemFileError text,
    checking that it contains every fragment."""
    with pytest.raises(SystemFileError) as info:
        system = system_mod.load(source)
        if fmus is not None:
            Master(system, fmus)
    msg = str(info.value)
    for fragment in fragments:
        assert str(fragment) in msg, f"{fragment!r} not in {msg!r}"
    assert "\n" not in msg
    return msg


def replace(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


# ---- the catalogue ---------------------------------------------------------------------------
def test_catalogue_holds_the_papers_eight_runs():
    names = system_mod.catalogue_names()
    assert set(CATALOGUE) <= set(names)
    assert "dp" not in names and "bcfaa" not in names      # base/ files are not systems


@pytest.mark.parametrize("name", CATALOGUE)
def test_catalogue_systems_load_with_the_papers_delay(name):
    s = system_mod.load(name)
    assert s.name == name and s.description and "\n" not in s.description
    assert set(s.components) == {"vessel", "environment", "controller"}
    assert s.components["controller"].fmu == ("controller_bcfaa" if name.startswith("bcfaa") else "controller_pid")
    assert s.components["environment"].start["disturbance"] == ("sf" if "_sf" in name else "svd")
    assert s.experiment == {"start_time": 0.0, "stop_time": 600.0, "step_size": 0.1, "algorithm": "jacobi"}
    thrust = [c for c in s.connections if c.name == "thrust"]
    assert [(c.source, c.destination) for c in thrust] == [(f"controller.{t}", f"vessel.{t}") for t in THRUST]
    expected = [0.0, 0.0, 0.0] if name.endswith("_nodelay") else [15.0, 10.0, 12.0]
    assert [c.delay for c in thrust] == expected
    assert [s.delay_steps(c) for c in thrust] == [round(d / 0.1) for d in expected]
    # no other connection is delayed
    assert all(c.delay is None for c in s.connections if c.name != "thrust")


DELAYED_PID = sorted(p.stem for p in system_mod.CATALOGUE.glob("pid_*.toml") if "nodelay" not in p.stem)


@pytest.mark.parametrize("name", DELAYED_PID)
def test_delayed_pid_systems_use_the_eq43_gains(name, paper):
    """All nine gains of every delayed PID system against eq. 43 as typed from the paper
    (tests/conftest.py); pid_svd_nodelay sets none (the FMU's defaults, eq. 42)."""
    s = system_mod.load(name)
    assert [c.delay for c in s.connections if c.name == "thrust"] == [15.0, 10.0, 12.0]
    start = s.components["controller"].start
    typed = {"KP": paper.KP_delay, "KI": paper.KI_delay, "KD": paper.KD_delay}
    got = {f"{g}_{a}": start.get(f"{g}_{a}") for g in typed for a in ("x", "y", "psi")}
    assert got == {f"{g}_{a}": float(v) for g in typed for a, v in zip(("x", "y", "psi"), typed[g])}
    assert "KP_y" not in system_mod.load("pid_svd_nodelay").components["controller"].start


def test_catalogue_name_or_path(write):
    by_name = system_mod.load("pid_svd")
    by_path = system_mod.load(str(system_mod.CATALOGUE / "pid_svd.toml"))
    assert by_name.connections == by_path.connections and by_name.components == by_path.components
    path = write(VALID)
    assert system_mod.load(path).description == "test system"


def test_valid_file_loads_every_element_of_a_connection(write):
    s = system_mod.load(write(VALID))
    assert s.experiment["stop_time"] == 2.0 and s.experiment["start_time"] == 0.0
    assert len(s.connections) == 6 + 6 + 3 + 3
    thrust = [c for c in s.connections if c.name == "thrust"]
    assert [s.delay_steps(c) for c in thrust] == [5, 3, 0]
    assert all(c.delay is None for c in s.connections if c.name == "state")


# ---- extends ---------------------------------------------------------------------------------
def test_extends_merges_table_by_table(write):
    base = json.dumps(str(system_mod.CATALOGUE / "pid_svd.toml"))
    s = system_mod.load(write(f'extends = {base}\ndescription = "variant"\n'
                              '[connections.thrust]\ndelay = [1.0, 2.0, 3.0]\n'
                              '[components.controller.start]\nKP_x = 1.0\n'))
    assert s.description == "variant"
    thrust = [c for c in s.connections if c.name == "thrust"]
    assert [c.delay for c in thrust] == [1.0, 2.0, 3.0]                 # only the delay replaced
    assert [c.source for c in thrust] == [f"controller.{t}" for t in THRUST]
    start = s.components["controller"].start
    assert start["KP_x"] == 1.0 and start["KP_y"] == 14.2e5            # merged, not replaced
    assert s.components["controller"].fmu == "controller_pid"           # from base/pid.toml


def test_extends_is_relative_to_the_file(write):
    write(VALID, "base/b.toml")
    s = system_mod.load(write('extends = "base/b.toml"\ndescription = "child"\n'
                              "[experiment]\nstop_time = 3.0\n", "child.toml"))
    assert s.description == "child" and s.experiment["stop_time"] == 3.0
    assert s.experiment["step_size"] == 0.1


def test_extends_a_missing_file(write):
    path = write('extends = "nowhere/base.toml"\ndescription = "x"\n')
    refused(path, path, "extends", "nowhere/base.toml")


def test_extends_loop(write):
    a = write('extends = "b.toml"\ndescription = "a"\n', "a.toml")
    write('extends = "a.toml"\ndescription = "b"\n', "b.toml")
    refused(a, "extends", "loops")


def test_extends_must_be_a_string(write):
    path = write('extends = 3\ndescription = "x"\n')
    refused(path, path, "extends")


# ---- file-level checks --------------------------------------------------------------------------
def test_unknown_catalogue_name():
    msg = refused("no_such_system", "no_such_system", "catalogue")
    assert "pid_svd" in msg                                             # lists what is known


def test_missing_toml_path(tmp_path):
    path = tmp_path / "absent.toml"
    refused(str(path), path, "no such system file")


def test_malformed_toml(write):
    path = write('description = "x"\n[experiment\nstop_time = 1\n')
    refused(path, path, "not valid TOML")


def test_missing_description(write):
    path = write(replace(VALID, 'description = "test system"', ""))
    refused(path, path, "description")


def test_description_must_be_a_string(write):
    path = write(replace(VALID, 'description = "test system"', "description = 3"))
    refused(path, path, "description")


def test_unknown_top_level_field(write):
    path = write("colour = 'blue'\n" + VALID)
    refused(path, path, "colour")


def test_unknown_experiment_field(write):
    path = write(replace(VALID, "step_size = 0.1", "step_size = 0.1\ntolerance = 1e-6"))
    refused(path, path, "experiment.tolerance")


@pytest.mark.parametrize("experiment, fragment", [
    ("stop_time = 0.0", "experiment.stop_time"),
    ("stop_time = -5.0", "experiment.stop_time"),
    ("start_time = 2.0\nstop_time = 2.0", "experiment.stop_time"),
    ("stop_time = 'long'", "experiment.stop_time"),
    ("stop_time = true", "experiment.stop_time"),
    ("stop_time = nan", "experiment.stop_time"),
    ("step_size = 0.0", "experiment.step_size"),
    ("step_size = -0.1", "experiment.step_size"),
    ("algorithm = 'runge-kutta'", "experiment.algorithm"),
])
def test_bad_experiment_values(write, experiment, fragment):
    text = VALID
    if "step_size" in experiment:
        text = replace(text, "step_size = 0.1", experiment)
    else:
        text = replace(text, "stop_time = 2.0", experiment)
    path = write(text)
    refused(path, path, fragment)


def test_missing_components(write):
    path = write('description = "x"\n')
    refused(path, path, "components")


def test_component_without_fmu(write):
    path = write(replace(VALID, 'fmu = "vessel"', 'start = { x0 = 1.0 }'))
    refused(path, path, "components.vessel.fmu")


def test_component_unknown_field(write):
    path = write(replace(VALID, 'fmu = "vessel"', 'fmu = "vessel"\nversion = 2'))
    refused(path, path, "components.vessel", "version")


def test_relative_fmu_path_is_relative_to_the_file(write, tmp_path):
    s = system_mod.load(write(replace(VALID, 'fmu = "vessel"', 'fmu = "fmus/my_vessel.fmu"')))
    assert s.components["vessel"].fmu == str((tmp_path / "fmus" / "my_vessel.fmu").resolve())


# ---- connection checks at load time -----------------------------------------------------------------
def test_connection_to_an_unknown_component(write):
    path = write(replace(VALID, '"vessel.tau_x", "vessel.tau_y"', '"hull.tau_x", "vessel.tau_y"'))
    refused(path, path, "connections.thrust", "hull.tau_x")


def test_connection_reference_without_a_variable(write):
    path = write(replace(VALID, 'to = ["vessel.tau_x",', 'to = ["vessel",'))
    refused(path, path, "connections.thrust", "'vessel'")


def test_connection_length_mismatch(write):
    path = write(replace(VALID, '"vessel.tau_x", "vessel.tau_y", "vessel.tau_n"]',
                         '"vessel.tau_x", "vessel.tau_y"]'))
    refused(path, path, "connections.thrust", "3", "2")


def test_connection_without_to(write):
    path = write(VALID + '\n[connections.extra]\nfrom = "vessel.x"\n')
    refused(path, path, "connections.extra", "to")


def test_connection_unknown_field(write):
    path = write(VALID + '\n[connections.extra]\nfrom = "vessel.x"\nto = "controller.x"\ngain = 2\n')
    refused(path, path, "connections.extra", "gain")


def test_connections_must_be_named_tables(write):
    path = write('connections = ["vessel.x -> controller.x"]\n' + VALID.split("[connections.state]")[0])
    refused(path, path, "connections")


@pytest.mark.parametrize("delay", ['"15"', "true", "[1.0, 2.0]", "[0.5, 0.3, 'x']", "[0.5, 0.3, false]",
                                   "{ x = 1 }"])
def test_bad_delay_type(write, delay):
    path = write(replace(VALID, "delay = [0.5, 0.3, 0.0]", f"delay = {delay}"))
    refused(path, path, "connections.thrust.delay")


def test_negative_delay(write):
    path = write(replace(VALID, "delay = [0.5, 0.3, 0.0]", "delay = [0.5, -0.3, 0.0]"))
    refused(path, path, "connections.thrust", "vessel.tau_y", ">= 0")


@pytest.mark.parametrize("delay", ["0.15", "15.05", "0.01"])
def test_delay_not_a_multiple_of_the_step_is_refused(write, delay):
    path = write(replace(VALID, "delay = [0.5, 0.3, 0.0]", f"delay = [0.5, {delay}, 0.0]"))
    refused(path, path, "connections.thrust", "controller.tau_y", "vessel.tau_y", delay, "not a multiple")


def test_scalar_delay_applies_to_every_element_and_float_multiples_are_accepted(write):
    path = write(replace(VALID, "delay = [0.5, 0.3, 0.0]", "delay = 0.7"))
    s = system_mod.load(path)
    assert [s.delay_steps(c) for c in s.connections if c.name == "thrust"] == [7, 7, 7]


def test_step_size_override_rechecks_the_delays():
    s = system_mod.load("pid_svd")
    fine = system_mod.with_overrides(s, step_size=0.05)
    assert [fine.delay_steps(c) for c in fine.connections if c.name == "thrust"] == [300, 200, 240]
    with pytest.raises(SystemFileError, match="not a multiple") as info:
        system_mod.with_overrides(s, step_size=0.4)                     # 10 / 0.4 = 25 but 15 / 0.4 = 37.5
    assert "connections.thrust" in str(info.value) and "controller.tau_x" in str(info.value)


def test_overrides_are_checked():
    s = system_mod.load("pid_svd_nodelay")
    with pytest.raises(SystemFileError, match="stop_time"):
        system_mod.with_overrides(s, stop_time=-1.0)
    with pytest.raises(SystemFileError, match="algorithm"):
        system_mod.with_overrides(s, algorithm="newton")
    with pytest.raises(SystemFileError, match="'hull'"):
        system_mod.with_overrides(s, start={"hull.x0": 1.0})
    t = system_mod.with_overrides(s, stop_time=5.0, start={"vessel.x0": 1.0})
    assert t.experiment["stop_time"] == 5.0 and t.components["vessel"].start == {"x0": 1.0}
    assert s.experiment["stop_time"] == 600.0 and s.components["vessel"].start == {}   # original intact


def test_bad_divergence_limit(write):
    path = write(VALID + '\n[divergence]\n"vessel.x" = -5\n')
    refused(path, path, "divergence.vessel.x")


def test_system_file_error_is_a_value_error_and_a_cosim_error():
    assert issubclass(SystemFileError, ValueError) and issubclass(SystemFileError, CosimError)


# ---- checks made with the FMUs' model descriptions (Master construction) ------------------------------
def test_valid_file_builds_a_master(write, fmu_paths):
    m = Master(system_mod.load(write(VALID)), fmu_paths)
    assert m.n_steps == 20
    assert [r.line.steps.tolist() for r in m.routes if r.dst == "vessel" and r.src == "controller"] == [[5, 3, 0]]


def test_unknown_variable(write, fmu_paths):
    path = write(replace(VALID, '"vessel.tau_x", "vessel.tau_y"', '"vessel.tau_q", "vessel.tau_y"'))
    refused(path, path, "controller.tau_x -> vessel.tau_q", "'tau_q'", "vessel", fmus=fmu_paths)


def test_unknown_source_variable(write, fmu_paths):
    path = write(replace(VALID, 'from = ["vessel.x", "vessel.y", "vessel.psi", "vessel.u", "vessel.v", "vessel.r"]\n'
                                'to = ["environment.x"',
                         'from = ["vessel.xx", "vessel.y", "vessel.psi", "vessel.u", "vessel.v", "vessel.r"]\n'
                         'to = ["environment.x"'))
    refused(path, path, "vessel.xx -> environment.x", "'xx'", fmus=fmu_paths)


def test_output_to_output_causality(write, fmu_paths):
    path = write(VALID + '\n[connections.bad]\nfrom = "controller.tau_x"\nto = "environment.tau_env_x"\n')
    refused(path, path, "controller.tau_x -> environment.tau_env_x", "environment.tau_env_x",
            "not an input", fmus=fmu_paths)


def test_input_as_source(write, fmu_paths):
    path = write(VALID + '\n[connections.bad]\nfrom = "environment.x"\nto = "controller.tau_env_x"\n')
    refused(path, path, "environment.x -> controller.tau_env_x", "not an output", fmus=fmu_paths)


def test_parameter_as_destination(write, fmu_paths):
    path = write(VALID + '\n[connections.bad]\nfrom = "environment.tau_env_x"\nto = "controller.KP_x"\n')
    refused(path, path, "controller.KP_x", "parameter", "not an input", fmus=fmu_paths)


def test_input_driven_twice(write, fmu_paths):
    path = write(VALID + '\n[connections.bad]\nfrom = "environment.tau_env_x"\nto = "vessel.tau_x"\n')
    refused(path, path, "vessel.tau_x", "already driven", "controller.tau_x", fmus=fmu_paths)


def test_missing_fmu_file(write, fmu_paths, tmp_path):
    path = write(replace(VALID, 'fmu = "vessel"', 'fmu = "missing.fmu"'))
    refused(path, "vessel", "missing.fmu", fmus=fmu_paths)


def test_divergence_reference_must_be_an_output(write, fmu_paths):
    path = write(VALID + '\n[divergence]\n"vessel.tau_x" = 1e9\n')
    refused(path, path, "divergence.vessel.tau_x", fmus=fmu_paths)


def _loop_system(delay_line=""):
    return f"""
description = "two feedthrough controllers driving each other"
[experiment]
stop_time = 1.0
[components.a]
fmu = "controller_pid"
[components.b]
fmu = "controller_pid"
[connections.a_to_b]
from = "a.tau_x"
to = "b.x"
[connections.b_to_a]
from = "b.tau_x"
to = "a.x"
{delay_line}
"""


def test_algebraic_loop_is_refused(write, fmu_paths):
    path = write(_loop_system())
    msg = refused(path, path, "algebraic loop", fmus=fmu_paths)
    assert "a" in msg.split("algebraic loop")[1] and "b" in msg.split("algebraic loop")[1]


def test_a_delay_breaks_the_loop(write, fmu_paths):
    m = Master(system_mod.load(write(_loop_system("delay = 0.1"))), fmu_paths)
    assert m.feedthrough_order == ["a", "b"]                 # b first needs a's undelayed output


def test_unknown_start_variable_is_refused_when_applied(fmu_paths, tmp_path):
    with pytest.raises(SystemFileError) as info:
        run_system("pid_svd_nodelay", out=tmp_path, stop_time=1.0, plot=False, fmu_dir=FMU_DIR,
                   start={"vessel.no_such_parameter": 1.0})
    msg = str(info.value)
    assert "pid_svd_nodelay.toml" in msg and "components.vessel.start" in msg
    assert "'no_such_parameter'" in msg


def test_start_value_of_the_wrong_type(fmu_paths, tmp_path):
    with pytest.raises(SystemFileError) as info:
        run_system("pid_svd_nodelay", out=tmp_path, stop_time=1.0, plot=False, fmu_dir=FMU_DIR,
                   start={"vessel.x0": "far"})
    assert "vessel.x0" in str(info.value) and "'far'" in str(info.value)


@pytest.mark.parametrize("start, fragments", [
    ('{ disturbance = 3 }', ["components.environment.start.disturbance", "is String", "3", "not a string"]),
    ('{ disturbance = "none", wind_speed = "fast" }', ["components.environment.start.wind_speed", "is Real", "'fast'"]),
    ('{ disturbance = "none", tau_env_x = 1.0 }', ["components.environment.start.tau_env_x", "causality 'output'"]),
])
def test_start_values_are_checked_against_the_model_description(write, fmu_paths, start, fragments):
    """Issue 15: wrong-typed start values are refused by the system check, before any FMU runs,
    naming the file, the field and the value (min/max and constants: tests/test_typed_master.py)."""
    path = write(replace(VALID, 'start = { disturbance = "none" }', f"start = {start}"))
    refused(path, str(path), *fragments, fmus=fmu_paths)
