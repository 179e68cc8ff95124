"""DP pieces follow the system's [dp] table, not a component's name (issue 15, items 3 and 4).

A catalogue system rewritten with its vessel called ``ship`` (and the [dp] table pointing at
ship.*) must give the same numbers as the original under the new names: results, metrics,
desired pose and figures. A DP system whose thrust connection has no delay field still records
what the hull received (``vessel.tau_y``).
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from orchestration import system as system_mod
from orchestration.build import DEFAULT_OUT, ensure_fmus
from orchestration.errors import SystemFileError
from orchestration.master import Master
from orchestration.run import run_system

STOP = 20.0


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def dump(data):
    """A merged system (system._read) as TOML: enough for system files (tables of scalars/lists)."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for key, table in data.items():
        if not isinstance(table, dict):
            continue
        if key in ("components", "connections"):
            for name, sub in table.items():
                lines.append(f"[{key}.{name}]")
                lines += [f"{json.dumps(k)} = {_value(v)}" for k, v in sub.items()]
        else:
            lines.append(f"[{key}]")
            lines += [f"{json.dumps(k)} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def renamed(data, old, new):
    """``data`` with component ``old`` called ``new`` everywhere (references and table keys)."""
    def ref(s):
        return new + s[len(old):] if isinstance(s, str) and s.startswith(old + ".") else s

    def walk(v):
        if isinstance(v, dict):
            return {ref(k): walk(x) for k, x in v.items()}
        if isinstance(v, list):
            return [walk(x) for x in v]
        return ref(v)
    out = walk(data)
    out["components"] = {(new if k == old else k): v for k, v in out["components"].items()}
    return out


@pytest.fixture(scope="module")
def fmus():
    return ensure_fmus(DEFAULT_OUT, quiet=True)


@pytest.fixture(scope="module")
def ship_and_vessel(fmus, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ship")
    data = system_mod._read(system_mod.resolve_path("bcfaa_svd_nodelay").resolve())
    ship = renamed(data, "vessel", "ship")
    text = dump(ship)
    assert "vessel." not in text and "[components.ship]" in text and 'fmu" = "vessel"' in text
    path = tmp / "ship.toml"
    path.write_text(text)
    a = run_system("bcfaa_svd_nodelay", out=tmp / "vessel", stop_time=STOP, plot=False)
    b = run_system(path, out=tmp / "ship_out", stop_time=STOP, plot=True)
    return a, b


def test_renamed_vessel_gives_the_same_results_under_its_new_name(ship_and_vessel):
    a, b = ship_and_vessel
    assert b.ok
    names_a = a.results.dtype.names
    names_b = b.results.dtype.names
    assert names_b == tuple(n.replace("vessel.", "ship.") for n in names_a)
    for na, nb in zip(names_a, names_b):
        assert a.results[na].tobytes() == b.results[nb].tobytes(), na


def test_renamed_vessel_gets_the_same_metrics_desired_pose_and_figures(ship_and_vessel):
    a, b = ship_and_vessel
    assert b.metrics == a.metrics and set(b.metrics) >= {"x", "y", "psi", "tau_x", "tau_y", "tau_n"}
    assert tuple(b.metadata["dp"]["pose"]) == ("ship.x", "ship.y", "ship.psi")
    assert b.metadata["dp"]["eta_d"] == a.metadata["dp"]["eta_d"]
    # the paper's set-point (section 4: eta_d = 0) is what both resolve from the controller
    assert a.metadata["dp"]["eta_d"] == [0.0, 0.0, 0.0]
    assert {p.name for p in b.out_dir.glob("*.png")} == {"track.png", "motion.png", "errors.png", "forces.png"}


def test_a_system_with_a_renamed_vessel_but_no_dp_table_is_a_generic_system(fmus, tmp_path):
    data = renamed(system_mod._read(system_mod.resolve_path("pid_svd_nodelay").resolve()), "vessel", "ship")
    data.pop("dp")
    path = tmp_path / "generic.toml"
    path.write_text(dump(data))
    r = run_system(path, out=tmp_path / "out", stop_time=2.0)
    assert r.ok and r.metrics == {} and r.metadata["dp"] is None
    assert json.loads((tmp_path / "out" / "metrics.json").read_text()) == {}
    assert {p.name for p in (tmp_path / "out").glob("*.png")} == {"outputs.png"}


def test_a_set_point_given_as_numbers(fmus, tmp_path):
    data = system_mod._read(system_mod.resolve_path("pid_svd_nodelay").resolve())
    data["dp"]["setpoint"] = [1.0, -2.0, 0.1]
    path = tmp_path / "sp.toml"
    path.write_text(dump(data))
    r = run_system(path, out=tmp_path / "out", stop_time=2.0, plot=False)
    res = r.results
    assert r.metadata["dp"]["eta_d"] == [1.0, -2.0, 0.1]
    # IAE of the first DOF against the declared set-point, by hand (trapezoidal rule)
    e = np.abs(res["vessel.x"] - 1.0)
    assert r.metrics["x"]["IAE"] == pytest.approx(float(np.sum(0.5 * (e[1:] + e[:-1]) * 0.1)), rel=1e-12)


@pytest.mark.parametrize("field, value, fragment", [
    ("pose", ["vessel.x", "vessel.y", "vessel.q"], "dp.pose: 'vessel.q' is not a recorded output or input"),
    ("pose", ["vessel.x", "vessel.y"], "dp.pose: expected a list of three"),
    ("thrust_delivered", ["hull.tau_x", "vessel.tau_y", "vessel.tau_n"], "dp.thrust_delivered: expected 'component.variable'"),
])
def test_a_wrong_dp_table_is_refused_naming_file_and_field(fmus, tmp_path, field, value, fragment):
    data = system_mod._read(system_mod.resolve_path("pid_svd_nodelay").resolve())
    data["dp"][field] = value
    path = tmp_path / "bad.toml"
    path.write_text(dump(data))
    with pytest.raises(SystemFileError) as info:
        run_system(path, out=tmp_path / "out", stop_time=1.0, plot=False)
    assert str(path) in str(info.value) and fragment in str(info.value), str(info.value)


def test_every_catalogue_system_declares_the_dp_variables():
    for name in system_mod.catalogue_names():
        dp = system_mod.load(name).dp
        assert dp["pose"] == ("vessel.x", "vessel.y", "vessel.psi"), name
        assert dp["thrust_delivered"] == ("vessel.tau_x", "vessel.tau_y", "vessel.tau_n"), name


def test_thrust_fed_without_a_delay_field_is_recorded(fmus, tmp_path):
    """The issue's case: vessel.tau_y fed without delay used to have no column (empty panel)."""
    data = system_mod._read(system_mod.resolve_path("pid_svd_nodelay").resolve())
    del data["connections"]["thrust"]["delay"]
    path = tmp_path / "nodelayfield.toml"
    path.write_text(dump(data))
    r = run_system(path, out=tmp_path / "out", stop_time=5.0, plot=False)
    res = r.results
    for ch in ("tau_x", "tau_y", "tau_n"):
        assert np.array_equal(res[f"vessel.{ch}"], res[f"controller.{ch}"])   # same row: no delay
        assert np.any(res[f"vessel.{ch}"] != 0.0)
    # every other input too: what the environment and the controller received is the state
    for v in ("x", "y", "psi", "u", "v", "r"):
        assert np.array_equal(res[f"environment.{v}"], res[f"vessel.{v}"])
        assert np.array_equal(res[f"controller.{v}"], res[f"vessel.{v}"])
    # PID has no feedforward connection: its unconnected load inputs hold their start value 0
    assert np.all(res["controller.tau_env_x"] == 0.0)


def test_catalogue_columns_keep_the_old_ones_first(fmus):
    """The columns before issue 15 (outputs, then the delayed-connection inputs) come first and
    in the same order, with the environment's outputs of issue 22 (the parts of tau_env, WF motion,
    elevation, true wind) right after its load; every other input follows."""
    from dpcosim.variables import ENV_OUTPUTS
    m = Master(system_mod.load("bcfaa_svd"), {k: str(v) for k, v in fmus.items()})
    old = ["time", "vessel.x", "vessel.y", "vessel.psi", "vessel.u", "vessel.v", "vessel.r",
           "environment.tau_env_x", "environment.tau_env_y", "environment.tau_env_n",
           "controller.tau_x", "controller.tau_y", "controller.tau_n", "vessel.tau_x", "vessel.tau_y", "vessel.tau_n"]
    assert ENV_OUTPUTS[:3] == ("tau_env_x", "tau_env_y", "tau_env_n")
    old = old[:10] + [f"environment.{v}" for v in ENV_OUTPUTS[3:]] + old[10:]
    assert m.columns[:len(old)] == old
    inputs = {f"{n}.{v.name}" for n, s in m.slaves.items() for v in s.md.modelVariables if v.causality == "input"}
    assert set(m.columns[len(old):]) | {"vessel.tau_x", "vessel.tau_y", "vessel.tau_n"} == inputs
    assert set(m.column_types) == {"Real"}
