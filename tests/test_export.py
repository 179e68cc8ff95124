"""orchestration/export.py and the delay_line FMU it inserts.

* The delay_line FMU (driven with FMPy): out_i(t_k) = in_i(t_(k - steps_i)), 0 before, for each channel
  independently; no direct feedthrough declared; doStep at another step size and steps < 1 refused;
  the ring buffer survives getFMUstate / setFMUstate and serialisation into another instance.
* SSP and OSP exports of catalogue systems: FMUs packaged, delayed elements routed through a delay line
  with the exact number of steps, zero-delay elements and undelayed connections connected directly,
  start values carried over with their FMI types; what cannot be exported is refused naming the
  system file and the field. Loading in libcosim / ecos is tests/test_other_tools.py.
"""

import json
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from orchestration import export
from orchestration import system as system_mod
from orchestration.errors import SystemFileError

ROOT = Path(__file__).resolve().parent.parent
BASE = ROOT / "systems" / "base"
SSD = {"ssd": export.NS["ssd"], "ssc": export.NS["ssc"], "ssv": export.NS["ssv"], "osp": export.NS["osp"]}
OSP = {"o": export.OSP_NS}
H = 0.1


# ---- the delay_line FMU ----------------------------------------------------------------------------
def drive(s, inputs, n, h=H, t0=0.0):
    """Set inputs(k) before each step from t_k; return the outputs out_1..out_3 at t_0..t_n."""
    rows = []
    for k in range(n + 1):
        s.set(**inputs(k))
        rows.append(s.get("out_1", "out_2", "out_3"))
        if k < n:
            s.step(t0 + k * h, h)
    return np.array(rows)


def signal(k):
    return {"in_1": 10.0 + k, "in_2": 20.0 + k, "in_3": 30.0 + k}


def test_delay_line_is_exact_per_channel(slave):
    steps = (1, 4, 150)
    s = slave("delay_line", {"step_size": H, "steps_1": steps[0], "steps_2": steps[1], "steps_3": steps[2]})
    got = drive(s, signal, 200)
    for i, n in enumerate(steps):
        base = 10.0 * (i + 1)
        want = [base + (k - n) if k >= n else 0.0 for k in range(201)]
        assert got[:, i].tolist() == want, (i, n)


def test_delay_line_outputs_do_not_depend_on_the_current_input(slave):
    """No direct feedthrough: setting an input at t_k does not change the outputs at t_k."""
    s = slave("delay_line", {"steps_1": 1})
    before = s.get("out_1", "out_2")
    s.set(in_1=123.0, in_2=-7.0)
    assert s.get("out_1", "out_2").tolist() == before.tolist() == [0.0, 0.0]
    s.step(0.0, H)
    assert s.get("out_1", "out_2").tolist() == [123.0, -7.0]


def test_delay_line_declares_no_feedthrough(fmu_dirs):
    md, _ = fmu_dirs["delay_line"]
    outs = [u for u in md.outputs]
    assert len(outs) == export.DELAY_CHANNELS
    assert all(u.dependencies == [] for u in outs)
    names = {v.name: v for v in md.modelVariables}
    assert all(names[f"steps_{i}"].type == "Integer" for i in range(1, export.DELAY_CHANNELS + 1))
    assert names["step_size"].unit == "s"


def test_delay_line_passes_fmpy_validate(fmus):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmus["delay_line"])) == []


def test_delay_line_steps_to_rounding_and_in_whole_multiples(slave):
    """A host that accumulates t += h: its steps differ from step_size by rounding and its last step
    is a ~1e-15 s remainder; both are taken (the remainder moves nothing). A step of 3 h is 3 steps
    with the input held. The outputs are those of the exact grid."""
    s = slave("delay_line", {"step_size": H, "steps_1": 2, "steps_2": 5})
    t, k, rows = 0.0, 0, []
    while t < 5.0:
        h = min(H, 5.0 - t)
        s.set(in_1=float(k), in_2=-float(k))
        rows.append((t, h, *s.get("out_1", "out_2")))
        s.step(t, h)
        t += h
        k += 1
    remainder = [r for r in rows if r[1] < 1e-9]
    assert len(remainder) == 1 and 0 < remainder[0][1] < 1e-14, remainder    # 1.8e-15 s here
    assert s.get("out_1", "out_2").tolist() == [48.0, -45.0]    # t = 5 (grid point 50): in(t_48), in(t_45)
    on_grid = [r for r in rows if r[1] >= 1e-9]
    assert [r[2] for r in on_grid] == [max(0.0, j - 2.0) if j >= 2 else 0.0 for j in range(50)]
    b = slave("delay_line", {"step_size": H, "steps_1": 4})
    b.set(in_1=7.0)
    b.step(0.0, 3 * H)                       # 3 grid steps with in_1 = 7 held
    b.set(in_1=9.0)
    assert b.get("out_1").tolist() == [0.0]
    b.step(3 * H, H)
    assert b.get("out_1").tolist() == [7.0]  # t_4: in(t_0) = 7


def test_delay_line_refuses_a_step_off_its_grid(slave):
    from fmpy.fmi1 import FMICallException

    s = slave("delay_line", {"step_size": H, "steps_1": 2})
    with pytest.raises(FMICallException):
        s.step(0.0, 0.05)
    s.step(0.0, H + 1e-12)                  # rounding: taken


def test_delay_line_skip_zeroes_the_first_samples(slave):
    s = slave("delay_line", {"step_size": H, "steps_1": 2, "skip_1": 1, "steps_2": 2})
    got = drive(s, signal, 6)
    assert got[:, 0].tolist() == [0.0, 0.0, 0.0, 11.0, 12.0, 13.0, 14.0]   # in(t_0) = 10 skipped
    assert got[:, 1].tolist() == [0.0, 0.0, 20.0, 21.0, 22.0, 23.0, 24.0]


@pytest.mark.parametrize("steps", [0, -3])
def test_delay_line_refuses_steps_below_one(slave, steps):
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException):
        slave("delay_line", {"steps_2": steps})


def test_delay_line_state_round_trip(slave):
    params = {"step_size": H, "steps_1": 3, "steps_2": 7, "steps_3": 1}
    a = slave("delay_line", params)
    drive(a, signal, 5)
    a.step(5 * H, H)   # now at t_6, outputs from inputs of t_3, t_-1 (0), t_5
    state = a.fmu.getFMUstate()
    blob = a.fmu.serializeFMUstate(state)
    cont = drive(a, lambda k: signal(k + 6), 10, t0=6 * H)
    a.fmu.setFMUstate(state)
    again = drive(a, lambda k: signal(k + 6), 10, t0=6 * H)
    assert np.array_equal(cont, again)
    b = slave("delay_line", params)       # another instance, restored from the bytes
    b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(blob))
    assert np.array_equal(drive(b, lambda k: signal(k + 6), 10, t0=6 * H), cont)
    a.fmu.freeFMUstate(state)


# ---- exports --------------------------------------------------------------------------------------
def ssd_of(ssp):
    with zipfile.ZipFile(ssp) as z:
        return ET.fromstring(z.read("SystemStructure.ssd")), z.namelist(), json.loads(z.read("resources/export.json"))


def ssd_components(root):
    return {c.get("name"): c for c in root.iterfind("ssd:System/ssd:Elements/ssd:Component", SSD)}


def ssd_connections(root):
    return {(c.get("startElement") + "." + c.get("startConnector"), c.get("endElement") + "." + c.get("endConnector"))
            for c in root.iterfind("ssd:System/ssd:Connections/ssd:Connection", SSD)}


def ssd_parameters(component):
    out = {}
    for p in component.iterfind(".//ssv:ParameterSet/ssv:Parameters/ssv:Parameter", SSD):
        (typed,) = list(p)
        out[p.get("name")] = (typed.tag.split("}")[1], typed.get("value"))
    sets = {s.get("name") for s in component.iterfind(".//ssv:ParameterSet", SSD)}
    assert sets <= {export.PARAMETER_SET}
    return out


def osp_of(folder):
    root = ET.parse(folder / "OspSystemStructure.xml").getroot()
    sims = {s.get("name"): s for s in root.iterfind("o:Simulators/o:Simulator", OSP)}
    conns = set()
    for vc in root.iterfind("o:Connections/o:VariableConnection", OSP):
        a, b = vc.findall("o:Variable", OSP)
        conns.add((f"{a.get('simulator')}.{a.get('name')}", f"{b.get('simulator')}.{b.get('name')}"))
    return root, sims, conns


def osp_initial(sim):
    out = {}
    for iv in sim.iterfind("o:InitialValues/o:InitialValue", OSP):
        (typed,) = list(iv)
        out[iv.get("variable")] = (typed.tag.split("}")[1], typed.get("value"))
    return out


THRUST = [("controller.tau_x", "vessel.tau_x"), ("controller.tau_y", "vessel.tau_y"),
          ("controller.tau_n", "vessel.tau_n")]


THRUST_LINE = "delay_line_N_N_N.m.fmu"   # the delay line built for a thrust's units


def test_ssp_of_bcfaa_svd(fmus, tmp_path):
    ssp, p = export.export_system("bcfaa_svd", "ssp", tmp_path, stop_time=40.0, target="strict")
    assert ssp == tmp_path / "bcfaa_svd.ssp"
    root, names, manifest = ssd_of(ssp)
    assert root.tag == f"{{{export.NS['ssd']}}}SystemStructureDescription" and root.get("version") == "1.0"
    assert sorted(n for n in names if n.endswith(".fmu")) == sorted(
        f"resources/{f}" for f in ("vessel.fmu", "environment.fmu", "controller_bcfaa.fmu", THRUST_LINE))
    comps = ssd_components(root)
    assert set(comps) == {"vessel", "environment", "controller", "thrust_delay"}
    assert comps["thrust_delay"].get("source") == f"resources/{THRUST_LINE}"
    # the delay: 15, 10, 12 s at h = 0.1 s, as integer steps, through channels 1..3
    assert ssd_parameters(comps["thrust_delay"]) == {
        "step_size": ("Real", "0.1"), "steps_1": ("Integer", "150"), "steps_2": ("Integer", "100"),
        "steps_3": ("Integer", "120")}
    assert ssd_parameters(comps["environment"]) == {"disturbance": ("String", "svd")}
    conns = ssd_connections(root)
    for i, (src, dst) in enumerate(THRUST, start=1):
        assert (src, f"thrust_delay.in_{i}") in conns and (f"thrust_delay.out_{i}", dst) in conns
        assert (src, dst) not in conns
    direct = {(c.source, c.destination) for c in system_mod.load("bcfaa_svd").connections
              if c.name != "thrust"}
    assert direct <= conns and len(conns) == len(direct) + 6
    # every connection end is a declared connector of the right kind
    kinds = {(n, c.get("name")): c.get("kind") for n, comp in comps.items()
             for c in comp.iterfind("ssd:Connectors/ssd:Connector", SSD)}
    for a, b in conns:
        assert kinds[tuple(a.split("."))] == "output" and kinds[tuple(b.split("."))] == "input"
    exp = root.find("ssd:DefaultExperiment", SSD)
    assert (exp.get("startTime"), exp.get("stopTime")) == ("0.0", "40.0")
    step = exp.find("ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", SSD)
    assert step.get("baseStepSize") == "0.1"
    assert manifest["delays"][0] == {"connection": "thrust", "from": "controller.tau_x", "to": "vessel.tau_x",
                                     "delay_s": 15.0, "steps": 150, "component": "thrust_delay", "channel": 1,
                                     "unit": "N"}
    assert [d["unit"] for d in manifest["delays"]] == ["N", "N", "N.m"]
    assert manifest["target"] == "strict" and manifest["timing"] == [] and manifest["uncompensated_lags"] == []


def test_engine_targets_compensate_the_feedthrough_lag(fmus, tmp_path):
    """libcosim / ecos (the default): the thrust, a delayed output with direct feedthrough, one step
    shorter, its first sample skipped, the controller holding its outputs over the step; the
    environment's undelayed feedthrough lag listed as not compensated; all in export.json."""
    for target in ("libcosim", "ecos"):
        ssp, p = export.export_system("bcfaa_svd", "ssp", tmp_path / target, stop_time=40.0, target=target)
        root, _, manifest = ssd_of(ssp)
        comps = ssd_components(root)
        assert ssd_parameters(comps["thrust_delay"]) == {
            "step_size": ("Real", "0.1"), "steps_1": ("Integer", "149"), "steps_2": ("Integer", "99"),
            "steps_3": ("Integer", "119"), "skip_1": ("Integer", "1"), "skip_2": ("Integer", "1"),
            "skip_3": ("Integer", "1")}
        assert ssd_parameters(comps["controller"]) == {"hold_outputs": ("Integer", "1"),
                                                       **{k: v for k, v in ssd_parameters(comps["controller"]).items()
                                                          if k != "hold_outputs"}}
        assert "hold_outputs" not in ssd_parameters(comps["environment"])
        assert manifest["target"] == target
        shortened = [t for t in manifest["timing"] if "steps_exported" in t]
        assert [(t["from"], t["steps_system"], t["steps_exported"]) for t in shortened] == [
            ("controller.tau_x", 150, 149), ("controller.tau_y", 100, 99), ("controller.tau_n", 120, 119)]
        assert {"component": "controller", "set": "hold_outputs = 1"}.items() <= [
            t for t in manifest["timing"] if "set" in t][0].items()
        assert sorted(manifest["uncompensated_lags"]) == sorted(
            f"environment.tau_env_{a} -> {d}.tau_env_{a}" for a in "xyn" for d in ("vessel", "controller"))
    with pytest.raises(SystemFileError, match="--target 'omsimulator'"):
        export.export_system("bcfaa_svd", "ssp", tmp_path, target="omsimulator")


def test_one_step_delay_becomes_direct_for_the_engines(fmus, tmp_path):
    path = write_system(tmp_path, "[connections.thrust]\ndelay = [0.1, 0.0, 1.2]\n")
    out, p = export.export_system(path, "osp", tmp_path / "osp")
    _, sims, conns = osp_of(out)
    assert ("controller.tau_x", "vessel.tau_x") in conns and ("controller.tau_y", "vessel.tau_y") in conns
    assert ("controller.tau_n", "thrust_delay.in_1") in conns
    assert osp_initial(sims["thrust_delay"])["steps_1"] == ("Integer", "11")


def test_osp_of_bcfaa_svd(fmus, tmp_path):
    out, p = export.export_system("bcfaa_svd", "osp", tmp_path / "osp", target="strict")
    root, sims, conns = osp_of(out)
    assert root.get("version") == "0.1"
    assert [e.tag.split("}")[1] for e in root] == ["StartTime", "EndTime", "BaseStepSize", "Algorithm",
                                                   "Simulators", "Connections"]   # the XSD's order
    assert root.find("o:BaseStepSize", OSP).text == "0.1" and root.find("o:EndTime", OSP).text == "600.0"
    assert {n: s.get("source") for n, s in sims.items()} == {
        "vessel": "vessel.fmu", "environment": "environment.fmu", "controller": "controller_bcfaa.fmu",
        "thrust_delay": THRUST_LINE}
    for s in sims.values():
        assert (out / s.get("source")).is_file() and s.get("stepSize") == "0.1"
    assert osp_initial(sims["thrust_delay"])["steps_1"] == ("Integer", "150")
    for i, (src, dst) in enumerate(THRUST, start=1):
        assert (src, f"thrust_delay.in_{i}") in conns and (f"thrust_delay.out_{i}", dst) in conns
    assert (out / "export.json").is_file()


def test_undelayed_systems_get_no_delay_line(fmus, tmp_path):
    ssp, p = export.export_system("bcfaa_svd_nodelay", "ssp", tmp_path)
    root, names, _ = ssd_of(ssp)
    assert set(ssd_components(root)) == {"vessel", "environment", "controller"}
    assert set(THRUST) <= ssd_connections(root)
    assert "resources/delay_line.fmu" not in names and p.delays == []


def write_system(tmp_path, text, name="custom"):
    path = tmp_path / f"{name}.toml"
    path.write_text(f'extends = "{BASE / "pid.toml"}"\ndescription = "test"\n' + text)
    return path


def test_zero_delay_elements_connect_directly(fmus, tmp_path):
    path = write_system(tmp_path, "[connections.thrust]\ndelay = [15.0, 0.0, 1.2]\n")
    out, p = export.export_system(path, "osp", tmp_path / "osp", target="strict")
    _, sims, conns = osp_of(out)
    assert ("controller.tau_y", "vessel.tau_y") in conns
    assert ("controller.tau_x", "thrust_delay.in_1") in conns and ("thrust_delay.out_1", "vessel.tau_x") in conns
    assert ("controller.tau_n", "thrust_delay.in_2") in conns and ("thrust_delay.out_2", "vessel.tau_n") in conns
    assert osp_initial(sims["thrust_delay"]) == {"step_size": ("Real", "0.1"), "steps_1": ("Integer", "150"),
                                                 "steps_2": ("Integer", "12")}
    assert osp_initial(sims["controller"]) == {}


def test_start_values_carry_over_with_their_types(fmus, tmp_path):
    path = write_system(tmp_path, '[components.vessel.start]\nx0 = -12\ny0 = 3.25\n'
                                  '[components.environment.start]\ndisturbance = "sf"\n'
                                  '[components.controller.start]\nKP_x = 5e5\n')
    ssp, _ = export.export_system(path, "ssp", tmp_path, start={"vessel.psi0": 0.1}, target="strict")
    comps = ssd_components(ssd_of(ssp)[0])
    assert ssd_parameters(comps["vessel"]) == {"x0": ("Real", "-12.0"), "y0": ("Real", "3.25"),
                                               "psi0": ("Real", "0.1")}
    assert ssd_parameters(comps["environment"]) == {"disturbance": ("String", "sf")}
    assert ssd_parameters(comps["controller"]) == {"KP_x": ("Real", "500000.0")}
    out, _ = export.export_system(path, "osp", tmp_path / "osp", target="strict")
    _, sims, _ = osp_of(out)
    assert osp_initial(sims["vessel"]) == {"x0": ("Real", "-12.0"), "y0": ("Real", "3.25")}


def test_values_survive_xml_exactly(fmus, tmp_path):
    value = -0.17453292519943295
    ssp, _ = export.export_system("bcfaa_svd", "ssp", tmp_path, start={"vessel.psi0": value})
    params = ssd_parameters(ssd_components(ssd_of(ssp)[0])["vessel"])
    assert float(params["psi0"][1]) == value


def test_long_delayed_connections_use_several_delay_lines(fmus, tmp_path, monkeypatch):
    monkeypatch.setattr(export, "DELAY_CHANNELS", 2)
    _, p = export.export_system("bcfaa_svd", "osp", tmp_path)
    assert {n: c.delay_of for n, c in p.components.items() if c.delay_of} == {
        "thrust_delay_1": "thrust", "thrust_delay_2": "thrust"}
    assert ("thrust_delay_2.out_1", "vessel.tau_n") in {(f"{a}.{b}", f"{c}.{d}") for a, b, c, d in p.connections}


@pytest.mark.parametrize("text, field", [
    ('[components.vessel.start]\nbogus = 1.0\n', "components.vessel.start.bogus"),
    ('[components.vessel.start]\nx = 1.0\n', "components.vessel.start.x"),            # an output
    ('[components.environment.start]\ndisturbance = 3\n', "components.environment.start.disturbance"),
    ('[components.vessel.start]\nx0 = "far"\n', "components.vessel.start.x0"),
])
def test_what_cannot_be_exported_is_refused(fmus, tmp_path, text, field):
    path = write_system(tmp_path, text)
    with pytest.raises(SystemFileError) as err:
        export.export_system(path, "ssp", tmp_path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_bad_names_and_connections_are_refused(fmus, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('description = "bad"\n[components.my-vessel]\nfmu = "vessel"\n')
    with pytest.raises(SystemFileError, match=r"components\.my-vessel.*cannot be exported"):
        export.export_system(path, "osp", tmp_path / "o")
    path.write_text('description = "bad"\n[components.vessel]\nfmu = "vessel"\n'
                    '[components.controller]\nfmu = "controller_pid"\n'
                    '[connections.wrong]\nfrom = "vessel.x"\nto = "controller.tau_x"\n')
    with pytest.raises(SystemFileError, match=r"connections\.wrong.*controller\.tau_x is an output"):
        export.export_system(path, "osp", tmp_path / "o")
    with pytest.raises(SystemFileError, match="--format"):
        export.export_system("bcfaa_svd", "fmu", tmp_path)


def test_exported_topology_is_the_system_for_our_master(fmus, tmp_path):
    """The plan as a System: delay lines as components, no connection delays left."""
    _, p = export.export_system("bcfaa_svd", "osp", tmp_path, target="strict")
    s = export.exported_system(p)
    assert all(c.delay is None for c in s.connections)
    assert s.components["thrust_delay"].start == {"step_size": 0.1, "steps_1": 150, "steps_2": 100,
                                                  "steps_3": 120}


def test_cli(fmus, tmp_path):
    script = ROOT / "orchestration" / "export.py"
    run = subprocess.run([sys.executable, str(script), "--system", "bcfaa_svd", "--format", "ssp",
                          "--out", str(tmp_path), "--stop-time", "40"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "target libcosim: 3 delayed element(s) one step shorter" in run.stdout
    assert "timing: controller.tau_x -> vessel.tau_x: 150 -> 149 steps" in run.stdout
    assert "timing: controller: hold_outputs = 1" in run.stdout
    assert "controller.tau_x -> vessel.tau_x: delay 15 s, exported 149 steps [N]" in run.stdout
    assert (tmp_path / "bcfaa_svd.ssp").is_file()
    strict = subprocess.run([sys.executable, str(script), "--system", "bcfaa_svd", "--format", "ssp", "--target",
                             "strict", "--out", str(tmp_path / "s")], capture_output=True, text=True)
    assert strict.returncode == 0, strict.stderr
    assert "controller.tau_x -> vessel.tau_x: delay 15 s, exported 150 steps [N]" in strict.stdout
    bad = subprocess.run([sys.executable, str(script), "--system", "nope", "--format", "osp",
                          "--out", str(tmp_path)], capture_output=True, text=True)
    assert bad.returncode == 1 and bad.stderr.startswith("error: unknown system 'nope'")
