"""What a strict FMI host (OMSimulator is one) checks, with what can be run here.

* Static: every Unknown of ModelStructure (Outputs and InitialUnknowns) carries an explicit
  ``dependencies`` attribute, read from the raw XML (FMI 2.0 reads a missing one as "depends on every
  known", which a strict host turns into an algebraic loop at initialisation); Outputs depend on inputs
  only, InitialUnknowns on inputs and initial="exact" variables only; the delay line's depend on
  nothing. The delay line built for a thrust carries N, N, N.m, and in the exported bcfaa_svd every
  connection joins variables of the same unit (a strict host refuses "Unit mismatch in connection").
* A host that accumulates time by ``t += h``: over 5 s it ends with a remainder step of ~1e-15 s; every
  FMU takes it, and the outputs at 5 s are those of a host on the exact grid.
* ``hold_outputs``: after doStep the outputs are those of the point just left until an input is set.
"""

import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from orchestration import build, export

ALL = ("vessel", "environment", "controller_bcfaa", "controller_pid", "delay_line")
THRUST_UNITS = ["N", "N", "N.m"]


@pytest.fixture(scope="module")
def thrust_line(built):
    return build.ensure_delay_line(THRUST_UNITS, built["vessel"].parent, quiet=True)


def _raw(path):
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    variables = list(root.find("ModelVariables"))
    return root, variables


@pytest.mark.parametrize("which", ALL + ("thrust_line",))
def test_every_unknown_declares_its_dependencies(built, thrust_line, which):
    path = thrust_line if which == "thrust_line" else built[which]
    root, variables = _raw(path)
    structure = root.find("ModelStructure")
    outputs = [i for i, v in enumerate(variables, start=1) if v.get("causality") == "output"]
    for part, allowed in (("Outputs", {"input"}), ("InitialUnknowns", {"input", "exact"})):
        unknowns = structure.find(part)
        assert unknowns is not None, f"{path.name}: no {part}"
        assert sorted(int(u.get("index")) for u in unknowns) == outputs
        for u in unknowns:
            deps = u.get("dependencies")
            assert deps is not None, f"{path.name}: {part} index {u.get('index')} has no dependencies attribute"
            ids = [int(d) for d in deps.split()]
            assert ids == sorted(ids)
            for d in ids:
                v = variables[d - 1]
                kind = "input" if v.get("causality") == "input" else (
                    "exact" if v.get("causality") == "parameter" and v.get("initial", "exact") == "exact" else
                    v.get("causality"))
                assert kind in allowed, f"{path.name}: {part} {u.get('index')} depends on {v.get('name')}"
            if "delay_line" in path.name or which == "delay_line":
                assert ids == [], f"{path.name}: the delay line's outputs depend on nothing"


def test_feedthrough_is_declared_where_it_is(built):
    """The controllers' and the environment's outputs depend on their inputs (direct feedthrough);
    the vessel's do not (its state)."""
    for name, feedthrough in (("vessel", False), ("environment", True), ("controller_bcfaa", True),
                              ("controller_pid", True)):
        root, _ = _raw(built[name])
        deps = [u.get("dependencies") for u in root.find("ModelStructure/Outputs")]
        assert all(bool(d) == feedthrough for d in deps), (name, deps)


def test_thrust_delay_line_carries_the_units(thrust_line):
    from fmpy import read_model_description

    md = read_model_description(str(thrust_line))
    units = {v.name: v.unit for v in md.modelVariables}
    assert [units[f"in_{i}"] for i in (1, 2, 3)] == THRUST_UNITS == [units[f"out_{i}"] for i in (1, 2, 3)]
    assert "in_4" not in units


@pytest.mark.parametrize("target", ["libcosim", "strict"])
def test_exported_connections_join_equal_units(built, tmp_path, target):
    from fmpy import read_model_description

    _, p = export.export_system("bcfaa_svd", "osp", tmp_path / target, target=target)
    units = {n: {v.name: v.unit for v in read_model_description(str(c.fmu)).modelVariables}
             for n, c in p.components.items()}
    for a, b, c, d in p.connections:
        assert units[a][b] == units[c][d], f"unit mismatch in connection {a}.{b} -> {c}.{d}"
        assert units[a][b] not in (None, "1")


# ---- a host that accumulates time ------------------------------------------------------------------
CASES = {   # start values and a constant input per FMU
    "vessel": {"tau_x": 1.0e6, "tau_n": 2.0e7},
    "environment": {"x": 1.0, "psi": 0.3, "u": 0.5},
    "controller_bcfaa": {"x": -10.0, "y": -5.0, "psi": -0.17},
    "controller_pid": {"x": -10.0, "y": -5.0, "psi": -0.17},
    "delay_line": {"in_1": 1.5, "steps_1": 3},
}


@pytest.fixture(scope="module")
def all_unzipped(built, tmp_path_factory):
    from .fmiharness import Unzipped

    return {n: Unzipped(built[n], tmp_path_factory.mktemp(f"strict_{n}")) for n in CASES}


@pytest.mark.parametrize("fmu_name", list(CASES))
def test_host_accumulating_time_ends_with_a_remainder_step(fmu_name, all_unzipped, instance):
    """t += 0.1 fifty times is 4.999999999999998: the host's last step is 1.8e-15 s. Every FMU takes
    it; at t = 5 the outputs equal those of a run on the exact grid t_k = k h (to 1e-12)."""
    u = all_unzipped[fmu_name]
    outs = [v.name for v in u.md.modelVariables if v.causality == "output"]

    def run(accumulate):
        inst = instance(u, name=f"acc_{fmu_name}_{accumulate}")
        inst.start(CASES[fmu_name])
        steps, t, k = [], 0.0, 0
        while (t < 5.0) if accumulate else (k < 50):
            h = min(0.1, 5.0 - t) if accumulate else 0.1
            t0 = t if accumulate else k * 0.1
            inst.step(t0, h)   # raises if refused
            steps.append(h)
            t += h
            k += 1
        return np.array(inst.get(outs)), steps

    acc, steps = run(True)
    grid, _ = run(False)
    assert len(steps) == 51 and 0 < steps[-1] < 1e-14
    scale = np.maximum(1.0, np.abs(grid))
    assert np.all(np.abs(acc - grid) / scale <= 1e-12), (acc, grid)


def test_hold_outputs_keeps_the_outputs_of_the_point_just_left(all_unzipped, instance):
    """PID (its integral moves in doStep): with hold_outputs = 1 the outputs after doStep are those
    read before it, until an input is set; then they are recomputed, equal to hold_outputs = 0's."""
    u = all_unzipped["controller_pid"]
    outs = ["tau_x", "tau_y", "tau_n"]
    start = CASES["controller_pid"]
    held, free = instance(u, name="held").start({**start, "hold_outputs": 1}), instance(u, name="free").start(start)
    before = held.get(outs)
    assert before == free.get(outs)
    for inst in (held, free):
        inst.step(0.0, 0.1)
    assert held.get(outs) == before != free.get(outs)
    held.set({"x": -10.0})           # the same input value, set again: recomputed
    assert held.get(outs) == free.get(outs)
    state = held.fmu.getFMUstate()   # the held values are part of the state
    held.step(0.1, 0.1)
    after = held.get(outs)
    held.fmu.setFMUstate(state)
    held.step(0.1, 0.1)
    assert held.get(outs) == after
    held.fmu.freeFMUstate(state)
