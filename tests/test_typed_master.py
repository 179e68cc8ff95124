"""The master on FMUs of every FMI 2.0 type (issue 15), against FMPy on the same FMUs.

Two small pythonfmu FMUs of our own (tests/fmus/): ``types_counter`` (no inputs; after k steps
count = k + offset, even, label = "n<count>", ramp = gain * count, mode = 1 + count mod 3, an
Enumeration) and ``types_feedthrough`` (r_out = 2 r_in, i_out = i_in + 1, b_out = not b_in,
s_out = s_in + "!", e_out = e_in, direct feedthrough). The counter feeds the feedthrough with one
connection per type; Integer and String go through delays.

Truth: fmpy.simulate_fmu on each FMU alone (the counter free-running; the feedthrough with the
counter's FMPy result as its input signal, shifted by the connection's delay). FMPy records an
FMU's outputs at t_k right after the step that ends there, *before* it applies the inputs of t_k,
so its row k + 1 shows the feedthrough's outputs for the inputs of t_k, which our master reads at
t_k (inputs set first, SPEC section 6): our row k is FMPy's row k + 1. simulate_fmu records no
String variable (FMPy 0.3: Real, Integer, Enumeration and Boolean only), so Strings are checked
against fmpy.fmi2.FMU2Slave driven step by step (getString) and the closed form.
"""

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi2 import FMU2Slave

from orchestration import system as system_mod
from orchestration.errors import SystemFileError
from orchestration.master import DelayLine, Master
from orchestration.results import read_csv
from orchestration.run import run_system

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "fmus"))
import build as test_fmu_build  # noqa: E402  (tests/fmus/build.py)

H = 0.1
STOP = 2.0
N = round(STOP / H)
GAIN, OFFSET, I_START, S_START = 2.5, 1, -7, "start"
I_DELAY, S_DELAY = 3, 2      # steps


def system_text(fmus, i_delay=I_DELAY * H, s_delay=S_DELAY * H, extra="", echo_start=None):
    echo_start = echo_start if echo_start is not None else f'{{ i_in = {I_START}, s_in = "{S_START}" }}'
    return f"""
description = "counter -> feedthrough, one connection per FMI type"
[experiment]
stop_time = {STOP}
step_size = {H}
[components.counter]
fmu = "{fmus['types_counter']}"
start = {{ gain = {GAIN}, offset = {OFFSET} }}
[components.echo]
fmu = "{fmus['types_feedthrough']}"
start = {echo_start}
[connections.real]
from = "counter.ramp"
to = "echo.r_in"
[connections.integer]
from = "counter.count"
to = "echo.i_in"
delay = {i_delay}
[connections.boolean]
from = "counter.even"
to = "echo.b_in"
[connections.string]
from = "counter.label"
to = "echo.s_in"
delay = {s_delay}
[connections.enumeration]
from = "counter.mode"
to = "echo.e_in"
{extra}"""


@pytest.fixture(scope="module")
def fmus():
    return {k: str(v) for k, v in test_fmu_build.ensure().items()}


@pytest.fixture(scope="module")
def cli_run(fmus, tmp_path_factory):
    """The typed system through cosim.py (a subprocess, as a user runs it)."""
    tmp = tmp_path_factory.mktemp("typed")
    path = tmp / "types.toml"
    path.write_text(system_text(fmus))
    out = tmp / "out"
    proc = subprocess.run([sys.executable, "orchestration/cosim.py", "--system", str(path), "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    md = json.loads((out / "metadata.json").read_text()) if (out / "metadata.json").exists() else None
    res = read_csv(out / "results.csv", md["column_types"]) if md else None
    return proc, out, md, res


@pytest.fixture(scope="module")
def fmpy_counter(fmus):
    return fmpy.simulate_fmu(fmus["types_counter"], stop_time=STOP, step_size=H, output_interval=H,
                             start_values={"gain": GAIN, "offset": OFFSET},
                             output=["ramp", "count", "even", "mode"])


def shifted(values, steps, initial):
    """``values`` delayed by ``steps`` rows, ``initial`` before (what a delay line gives)."""
    values = list(values)
    return [initial] * steps + values[:len(values) - steps]


@pytest.fixture(scope="module")
def fmpy_echo(fmus, fmpy_counter):
    c = fmpy_counter
    signal = np.zeros(len(c), dtype=[("time", float), ("r_in", float), ("i_in", np.int32),
                                     ("b_in", np.bool_), ("e_in", np.int32)])
    signal["time"] = c["time"]
    signal["r_in"] = c["ramp"]
    signal["i_in"] = shifted(c["count"], I_DELAY, I_START)
    signal["b_in"] = c["even"]
    signal["e_in"] = c["mode"]
    # one extra point past the end, so that FMPy's row N + 1 exists (see the module docstring)
    res = fmpy.simulate_fmu(fmus["types_feedthrough"], stop_time=STOP + H, step_size=H, output_interval=H,
                            input=signal, output=["r_out", "i_out", "b_out", "e_out"])
    return res, signal


def test_cli_runs_a_non_dp_system_of_every_type_with_exit_0(cli_run):
    proc, out, md, res = cli_run
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "no [dp] table" in proc.stdout
    assert sorted(p.name for p in out.iterdir()) == ["metadata.json", "metrics.json", "outputs.png", "results.csv"]
    assert json.loads((out / "metrics.json").read_text()) == {}
    assert md["status"] == "ok" and md["rows"] == N + 1 and md["dp"] is None
    types = md["column_types"]
    assert types["counter.count"] == "Integer" and types["counter.even"] == "Boolean"
    assert types["counter.label"] == "String" and types["counter.mode"] == "Enumeration"
    assert res.dtype["counter.count"] == np.int32 and res.dtype["counter.even"] == np.bool_
    assert res.dtype["counter.label"] == object and res.dtype["counter.ramp"] == np.float64


def test_every_input_is_recorded(cli_run):
    _, _, _, res = cli_run
    for v in ("r_in", "i_in", "b_in", "s_in", "e_in"):
        assert f"echo.{v}" in res.dtype.names


def test_counter_columns_equal_fmpy_simulate_fmu(cli_run, fmpy_counter):
    _, _, _, res = cli_run
    assert np.array_equal(res["time"], fmpy_counter["time"])
    for v in ("ramp", "count", "even", "mode"):
        assert np.array_equal(res[f"counter.{v}"], fmpy_counter[v]), v
    # the hand count as well: FMPy and we could share a mistake about the FMU
    k = np.arange(N + 1)
    assert np.array_equal(res["counter.count"], k + OFFSET)
    assert np.array_equal(res["counter.ramp"], GAIN * (k + OFFSET))


def test_feedthrough_columns_equal_fmpy_simulate_fmu(cli_run, fmpy_echo):
    _, _, _, res = cli_run
    ref, signal = fmpy_echo
    for v in ("r", "i", "b", "e"):
        assert np.array_equal(res[f"echo.{v}_in"], signal[f"{v}_in"]), v     # what the FMU received
        assert np.array_equal(res[f"echo.{v}_out"], ref[f"{v}_out"][1:]), v  # FMPy's row k + 1


def test_integer_delay_is_exact_and_starts_at_the_destination_start_value(cli_run):
    _, _, _, res = cli_run
    count = res["counter.count"].tolist()
    assert res["echo.i_in"].tolist() == [I_START] * I_DELAY + count[:-I_DELAY]
    assert res["echo.i_out"].tolist() == [v + 1 for v in res["echo.i_in"].tolist()]


def test_string_columns_through_a_delay_against_fmpy_fmu2slave(cli_run, fmus):
    _, _, _, res = cli_run
    # the counter's labels, driven step by step with FMPy's own FMU2Slave and getString
    md = fmpy.read_model_description(fmus["types_counter"])
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = fmpy.extract(fmus["types_counter"])
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="fmpy_counter")
    slave.instantiate()
    slave.setReal([vr["gain"]], [GAIN])
    slave.setInteger([vr["offset"]], [OFFSET])
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    labels = []
    for k in range(N + 1):
        labels.append(slave.getString([vr["label"]])[0].decode())
        if k < N:
            slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
    slave.terminate()
    slave.freeInstance()
    assert res["counter.label"].tolist() == labels == [f"n{k + OFFSET}" for k in range(N + 1)]
    assert res["echo.s_in"].tolist() == [S_START] * S_DELAY + labels[:-S_DELAY]
    assert res["echo.s_out"].tolist() == [s + "!" for s in res["echo.s_in"].tolist()]


def test_boolean_and_enumeration_undelayed_are_the_same_row(cli_run):
    _, _, _, res = cli_run
    assert res["echo.b_in"].tolist() == res["counter.even"].tolist()
    assert res["echo.b_out"].tolist() == [not b for b in res["counter.even"].tolist()]
    assert res["echo.e_out"].tolist() == res["counter.mode"].tolist()
    assert set(res["counter.mode"].tolist()) == {1, 2, 3}


def test_csv_cells_keep_the_type(cli_run):
    _, out, _, _ = cli_run
    lines = (out / "results.csv").read_text().splitlines()
    header = [h.strip('"') for h in lines[0].split(",")]
    first = dict(zip(header, lines[1].split(",")))
    assert first["counter.count"] == str(OFFSET)
    assert first["counter.even"] == "0"            # count = 1 is odd
    assert first["counter.label"] == f'"n{OFFSET}"'
    assert first["echo.s_in"] == f'"{S_START}"'


def _run(fmus, tmp_path, text, **kw):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return run_system(path, out=tmp_path / "out", plot=False, fmus={}, **kw)


def test_delay_lines_start_at_the_type_zero_without_a_start_value(fmus, tmp_path):
    # no start values on echo: the FMU's own starts (pythonfmu writes them from the attributes:
    # i 0, s ""), and a Boolean delay (b starts False)
    text = system_text(fmus, echo_start="{}").replace(
        '[connections.boolean]\nfrom = "counter.even"\nto = "echo.b_in"',
        '[connections.boolean]\nfrom = "counter.even"\nto = "echo.b_in"\ndelay = 0.1')
    res = _run(fmus, tmp_path, text).results
    assert res["echo.i_in"].tolist()[:I_DELAY] == [0] * I_DELAY
    assert res["echo.s_in"].tolist()[:S_DELAY] == [""] * S_DELAY
    assert res["echo.b_in"].tolist() == [False] + res["counter.even"].tolist()[:-1]


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_both_orderings_move_every_type(fmus, tmp_path, algorithm, cli_run):
    res = _run(fmus, tmp_path, system_text(fmus), algorithm=algorithm).results
    _, _, _, ref = cli_run
    for name in ref.dtype.names:       # no state in the feedthrough: both orderings agree exactly
        assert res[name].tolist() == ref[name].tolist(), name


def test_output_selection_records_only_its_columns(fmus, tmp_path):
    extra = '[output]\nvariables = ["echo.s_out", "counter.count", "echo.i_in"]\n'
    res = _run(fmus, tmp_path, system_text(fmus, extra=extra)).results
    assert res.dtype.names == ("time", "echo.s_out", "counter.count", "echo.i_in")
    assert res["echo.i_in"].tolist()[:I_DELAY] == [I_START] * I_DELAY


def test_output_selection_of_an_unknown_column_is_refused(fmus, tmp_path):
    extra = '[output]\nvariables = ["echo.gain"]\n'
    path = tmp_path / "s.toml"
    path.write_text(system_text(fmus, extra=extra))
    with pytest.raises(SystemFileError, match=r"s\.toml: output\.variables: 'echo\.gain'"):
        Master(system_mod.load(path), {})


# ---- the system check: start values and connection types -------------------------------------------
@pytest.mark.parametrize("comp, start, fragments", [
    ("counter", "{ revision = 4.0 }", ["components.counter.start.revision", "constant", "4.0"]),
    ("counter", "{ gain = 11.0 }", ["components.counter.start.gain", "11.0", "above its max 10"]),
    ("counter", "{ gain = -0.5 }", ["components.counter.start.gain", "-0.5", "below its min 0"]),
    ("counter", "{ offset = 6 }", ["components.counter.start.offset", "6", "above its max 5"]),
    ("counter", "{ offset = 2.5 }", ["components.counter.start.offset", "is Integer", "2.5", "not an integer"]),
    ("counter", '{ gain = "fast" }', ["components.counter.start.gain", "is Real", "'fast'", "not a number"]),
    ("counter", "{ gain = true }", ["components.counter.start.gain", "is Real", "True"]),
    ("echo", '{ b_in = "maybe" }', ["components.echo.start.b_in", "is Boolean", "'maybe'"]),
    ("echo", "{ s_in = 3 }", ["components.echo.start.s_in", "is String", "3", "not a string"]),
    ("echo", "{ e_in = 1.5 }", ["components.echo.start.e_in", "is Enumeration", "1.5"]),
    ("counter", "{ count = 3 }", ["components.counter.start.count", "causality 'output'", "3"]),
])
def test_start_values_are_checked_before_any_fmu_runs(fmus, tmp_path, comp, start, fragments):
    text = system_text(fmus)
    if comp == "counter":
        text = text.replace(f"start = {{ gain = {GAIN}, offset = {OFFSET} }}", f"start = {start}")
    else:
        text = text.replace(f'start = {{ i_in = {I_START}, s_in = "{S_START}" }}', f"start = {start}")
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(SystemFileError) as info:
        Master(system_mod.load(path), {})
    msg = str(info.value)
    assert str(path) in msg
    for f in fragments:
        assert f in msg, (f, msg)


def test_integral_float_for_an_integer_and_bounds_are_accepted(fmus, tmp_path):
    text = system_text(fmus).replace(f"start = {{ gain = {GAIN}, offset = {OFFSET} }}",
                                     "start = { gain = 10.0, offset = -5.0 }")
    res = _run(fmus, tmp_path, text).results
    assert res["counter.count"].tolist()[:2] == [-5, -4]
    assert res["counter.ramp"].tolist()[:2] == [-50.0, -40.0]


def test_a_connection_between_types_is_refused(fmus, tmp_path):
    text = system_text(fmus).replace('from = "counter.ramp"\nto = "echo.r_in"', 'from = "counter.count"\nto = "echo.r_in"')
    text = text.replace('from = "counter.count"\nto = "echo.i_in"', 'from = "counter.ramp"\nto = "echo.i_in"')
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(SystemFileError, match=r"connections\.real \(counter\.count -> echo\.r_in\).*"
                                              r"counter\.count is Integer, echo\.r_in is Real"):
        Master(system_mod.load(path), {})


def test_an_enumeration_connects_to_an_integer(fmus, tmp_path):
    text = system_text(fmus).replace('from = "counter.count"\nto = "echo.i_in"', 'from = "counter.mode"\nto = "echo.i_in"')
    res = _run(fmus, tmp_path, text).results
    assert res["echo.i_in"].tolist() == [I_START] * I_DELAY + res["counter.mode"].tolist()[:-I_DELAY]


# ---- FMI versions ------------------------------------------------------------------------------------
def fake_fmu(path, version):
    """A zip holding only a modelDescription.xml of the given fmiVersion (FMI 1.0 / 3.0 style)."""
    if version.startswith("3"):
        xml = (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="{version}" '
               'modelName="m" instantiationToken="{x}">\n<CoSimulation modelIdentifier="m"/>\n'
               '<ModelVariables><Float64 name="y" valueReference="1" causality="output"/></ModelVariables>\n'
               '<ModelStructure><Output valueReference="1"/></ModelStructure>\n</fmiModelDescription>\n')
    else:
        xml = (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="{version}" '
               'modelName="m" modelIdentifier="m" guid="{x}" numberOfContinuousStates="0" '
               'numberOfEventIndicators="0">\n<ModelVariables><ScalarVariable name="y" valueReference="1" '
               'causality="output"><Real/></ScalarVariable></ModelVariables>\n'
               '<Implementation><CoSimulation_StandAlone><Capabilities/></CoSimulation_StandAlone>'
               '</Implementation>\n</fmiModelDescription>\n')
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", xml)
    return path


def _cli(path, out):
    return subprocess.run([sys.executable, "orchestration/cosim.py", "--system", str(path), "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


def _one_error_line(proc):
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, proc.stderr
    assert "kept" not in lines[0]
    return lines[0]


def test_fmi_1_fmus_are_refused_by_name_and_version(tmp_path):
    fmu = fake_fmu(tmp_path / "v1.fmu", "1.0")
    path = tmp_path / "s.toml"
    path.write_text(f'description = "x"\n[components.other]\nfmu = "{fmu}"\n')
    line = _one_error_line(_cli(path, tmp_path / "out"))
    for fragment in ("component other", str(fmu), "FMI 1.0", 'fmiVersion="1.0"', "FMI 2.0 and FMI 3.0 co-simulation"):
        assert fragment in line, (fragment, line)


def test_an_fmi_3_fmu_without_a_binary_for_this_platform_is_refused_clearly(tmp_path):
    """The issue's case: "Cannot find shared library" used to end in a traceback."""
    fmu = fake_fmu(tmp_path / "v3.fmu", "3.0")
    path = tmp_path / "s.toml"
    path.write_text(f'description = "x"\n[components.other]\nfmu = "{fmu}"\n')
    line = _one_error_line(_cli(path, tmp_path / "out"))
    for fragment in ("component other", str(fmu), 'fmiVersion="3.0"', "no binary for this platform",
                     "binaries/x86_64-linux/m.so"):
        assert fragment in line, (fragment, line)


# ---- FMI 3.0 through FMPy's FMU3Slave -----------------------------------------------------------------
K3 = 2.0
I3_DELAY = 2


def mixed_text(fmus):
    return f"""
description = "FMI 2.0 counter -> FMI 3.0 gain -> FMI 2.0 feedthrough"
[experiment]
stop_time = {STOP}
step_size = {H}
[components.counter]
fmu = "{fmus['types_counter']}"
[components.gain]
fmu = "{fmus['fmi3_gain']}"
start = {{ k = {K3} }}
[components.echo]
fmu = "{fmus['types_feedthrough']}"
[connections.u]
from = "counter.ramp"
to = "gain.u"
[connections.y]
from = "gain.y"
to = "echo.r_in"
[connections.n]
from = "gain.n"
to = "echo.i_in"
delay = {I3_DELAY * H}
"""


@pytest.fixture(scope="module")
def fmi3(fmus, tmp_path_factory):
    if "fmi3_gain" not in fmus:
        pytest.skip("pythonfmu3 is not installed (test extra): no FMI 3.0 test FMU")
    tmp = tmp_path_factory.mktemp("fmi3")
    path = tmp / "mixed.toml"
    path.write_text(mixed_text(fmus))
    proc = _cli(path, tmp / "out")
    md = json.loads((tmp / "out" / "metadata.json").read_text())
    return proc, read_csv(tmp / "out" / "results.csv", md["column_types"]), md


def test_fmi3_fmu_runs_with_fmi2_fmus_through_cosim_with_exit_0(fmi3):
    proc, res, md = fmi3
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert md["column_types"]["gain.y"] == "Real" and md["column_types"]["gain.n"] == "Integer"
    assert res.dtype["gain.n"] == np.int32 and len(res) == N + 1


def test_fmi3_columns_equal_fmpy_simulate_fmu(fmi3, fmus):
    _, res, _ = fmi3
    signal = np.zeros(N + 1, dtype=[("time", float), ("u", float)])
    signal["time"] = res["time"]
    signal["u"] = res["counter.ramp"]
    ref = fmpy.simulate_fmu(fmus["fmi3_gain"], stop_time=STOP + H, step_size=H, output_interval=H,
                            input=signal, start_values={"k": K3}, output=["y", "n"])
    assert np.array_equal(res["gain.u"], signal["u"])
    assert np.array_equal(res["gain.y"], ref["y"][1:])        # feedthrough: FMPy's row k + 1
    assert np.array_equal(res["gain.n"], ref["n"][:-1])       # no input dependence: the same row
    assert np.array_equal(res["gain.y"], K3 * res["counter.ramp"])
    # FMI 3.0 Int32 -> FMI 2.0 Integer through a delay, 0 before (echo.i_in starts at 0)
    assert res["echo.i_in"].tolist() == [0] * I3_DELAY + res["gain.n"].tolist()[:-I3_DELAY]
    assert np.array_equal(res["echo.r_out"], 2.0 * res["gain.y"])


def test_fmi3_start_values_are_checked_too(fmi3, fmus, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(mixed_text(fmus).replace(f"start = {{ k = {K3} }}", 'start = { k = "two" }'))
    with pytest.raises(SystemFileError, match=r"components\.gain\.start\.k: gain\.k is Float64, got 'two'"):
        Master(system_mod.load(path), {})


# ---- the delay line on its own -----------------------------------------------------------------------
def test_typed_delay_line_holds_any_type_with_per_element_initial_values():
    line = DelayLine([0, 2, 1], initial=[0.0, "x", False], typed=True)
    got = []
    for k, values in enumerate([(1.5, "a", True), (2.5, "b", False), (3.5, "c", True)]):
        line.push(k, values)
        got.append(line.read(k).tolist())
    assert got == [[1.5, "x", False], [2.5, "x", True], [3.5, "a", False]]
