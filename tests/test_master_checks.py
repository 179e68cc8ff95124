"""The master's checks and bookkeeping on small systems of the test FMUs (tests/fmus), by hand.

The truth is the test FMUs' closed forms (``types_counter``: after k steps ``ramp = gain (k +
offset)``; ``types_feedthrough``: ``r_out = 2 r_in``; ``real_acc``, all Real: ``y = k u``,
``s_(k+1) = s_k + h u_k``; the delay_line FMU: ``out_i[k] = in_i[k - steps_i]``), hand-computed
recursions, and each error message checked whole: the project's errors name the file, the field
and the value. Model descriptions the test FMUs lack (an FMI 3.0 Enumeration or Binary, inputs
without a start) are copies of ``fmi3_gain`` / ``types_feedthrough`` with the XML edited here.
"""

import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestration import system as system_mod
from orchestration.errors import DivergenceError, SystemFileError
from orchestration.master import DelayLine, Master

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "fmus"))
import build as test_fmu_build  # noqa: E402  (tests/fmus/build.py)

H = 0.1
GAIN, OFFSET = 2.5, 1


@pytest.fixture(scope="module")
def tf():
    return {k: str(v) for k, v in test_fmu_build.ensure().items()}


def counter_echo(tf, stop=1.0, connections=None, extra="", echo_start="{}", experiment=""):
    connections = connections if connections is not None else \
        '[connections.real]\nfrom = "counter.ramp"\nto = "echo.r_in"\n'
    return f"""
description = "counter -> echo"
[experiment]
stop_time = {stop}
step_size = {H}
{experiment}
[components.counter]
fmu = "{tf['types_counter']}"
start = {{ gain = {GAIN}, offset = {OFFSET} }}
[components.echo]
fmu = "{tf['types_feedthrough']}"
start = {echo_start}
{connections}
{extra}"""


def load(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path, system_mod.load(path)


def refused(tmp_path, text, pattern):
    path, system = load(tmp_path, text)
    with pytest.raises(SystemFileError) as info:
        Master(system, {})
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert re.fullmatch(pattern, msg[len(str(path)) + 2:]), msg
    return msg


def run(system):
    m = Master(system, {})
    rows = []
    m.run(rows.append)
    return m, {c: [r[i] for r in rows] for i, c in enumerate(m.columns)}


# ---- the experiment grid -----------------------------------------------------------------------------
@pytest.mark.parametrize("h, stop, ok", [
    (0.1, 0.1 + 1.5e-9, False),           # one step: the tolerance is 1e-9 s
    (1.0, 5000.0 + 1e-11, True),           # 5000 steps: 1e-9 s per step, 5e-6 s in all
    (0.1, 1.0 + 1e-12, True),
])
def test_stop_time_tolerance_grows_with_the_steps(tf, tmp_path, h, stop, ok):
    text = counter_echo(tf, stop=repr(stop)).replace(f"step_size = {H}", f"step_size = {h}")
    path, system = load(tmp_path, text)
    if ok:
        assert Master(system, {}).n_steps == round(stop / h)
    else:
        with pytest.raises(SystemFileError, match="is not a multiple of step_size"):
            Master(system, {})


def test_rows_from_a_start_time_other_than_zero(tf, tmp_path):
    _, system = load(tmp_path, counter_echo(tf, experiment="start_time = 1.0", stop=2.0))
    m, res = run(system)
    assert m.n_steps == 10 and res["time"] == [1.0 + k * H for k in range(11)]


def test_stop_time_off_the_grid_is_refused(tmp_path):
    path, system = load(tmp_path, counter_echo({"types_counter": "x", "types_feedthrough": "y"}, stop=1.05))
    with pytest.raises(SystemFileError) as info:
        Master(system, {})
    assert str(info.value) == f"{path}: stop_time - start_time is not a multiple of step_size"


@pytest.mark.parametrize("stop, rows", [(0.3, 4), (2.0, 21), (1e-1 * 7, 8)])
def test_rows_are_one_per_grid_point_from_start_to_stop(tf, tmp_path, stop, rows):
    """0.3 / 0.1 = 2.9999999999999996 rounds to 3 steps; 0.7 is 7 steps (rounding, not truncation)."""
    _, system = load(tmp_path, counter_echo(tf, stop=stop))
    m, res = run(system)
    assert m.n_steps == rows - 1 and len(res["time"]) == rows
    assert res["time"] == [k * H for k in range(rows)]
    assert res["counter.ramp"] == [GAIN * (k + OFFSET) for k in range(rows)]
    assert m.timing["steps"] == rows - 1


def test_progress_timing_and_the_last_row(tf, tmp_path):
    _, system = load(tmp_path, counter_echo(tf, stop=0.5))
    m = Master(system, {})
    calls, rows = [], []
    m.run(rows.append, progress=lambda k, n: calls.append((k, n)))
    assert calls == [(k, 5) for k in range(1, 6)]
    assert len(rows) == 6 and rows[-1][0] == 0.5
    assert m.timing["steps"] == 5
    assert m.timing["setup_s"] > 0.0 and m.timing["loop_s"] > 0.0
    assert set(m.timing) == {"setup_s", "first_step_s", "loop_s", "steps"}
    assert 0.0 < m.timing["first_step_s"] <= m.timing["loop_s"]


# ---- wiring errors, whole messages -------------------------------------------------------------------
def test_a_connection_from_an_input_is_refused(tf, tmp_path):
    text = counter_echo(tf, connections='[connections.c]\nfrom = "echo.r_in"\nto = "echo.i_in"\n')
    refused(tmp_path, text, re.escape("connections.c (echo.r_in -> echo.i_in): echo.r_in has causality "
                                      "'input', not an output"))


def test_a_connection_to_an_output_is_refused(tf, tmp_path):
    text = counter_echo(tf, connections='[connections.c]\nfrom = "counter.ramp"\nto = "echo.r_out"\n')
    refused(tmp_path, text, re.escape("connections.c (counter.ramp -> echo.r_out): echo.r_out has causality "
                                      "'output', not an input"))


def test_a_connection_between_types_is_refused_with_the_whole_reason(tf, tmp_path):
    text = counter_echo(tf, connections='[connections.c]\nfrom = "counter.label"\nto = "echo.r_in"\n')
    refused(tmp_path, text, re.escape("connections.c (counter.label -> echo.r_in): a connection joins variables "
                                      "of one type (counter.label is String, echo.r_in is Real; an Enumeration "
                                      "connects to an Integer or an Enumeration)"))


def test_an_input_driven_twice_is_refused(tf, tmp_path):
    text = counter_echo(tf, connections='[connections.a]\nfrom = "counter.ramp"\nto = "echo.r_in"\n'
                                        '[connections.b]\nfrom = "echo.r_out"\nto = "echo.r_in"\ndelay = 0.1\n')
    refused(tmp_path, text, re.escape("connections.b (echo.r_out -> echo.r_in): echo.r_in is already driven "
                                      "by counter.ramp"))


def loop_text(tf, delay):
    return f"""
description = "two feedthrough components in a loop"
[experiment]
stop_time = 0.5
step_size = {H}
[components.a]
fmu = "{tf['types_feedthrough']}"
[components.b]
fmu = "{tf['types_feedthrough']}"
[connections.ab]
from = "a.r_out"
to = "b.r_in"
[connections.ba]
from = "b.r_out"
to = "a.r_in"
{f"delay = {delay}" if delay else ""}
[connections.ia]
from = "a.i_out"
to = "b.i_in"
"""


def test_an_algebraic_loop_is_refused_and_a_delay_breaks_it(tf, tmp_path):
    refused(tmp_path, loop_text(tf, 0.0), re.escape("algebraic loop through undelayed connections between a, b"))
    _, system = load(tmp_path, loop_text(tf, 0.2), name="broken.toml")
    m, res = run(system)
    assert m.feedthrough_order == ["a", "b"] and m.no_feedthrough == []
    # a.r_in(k) = b.r_out(k - 2) = 2 a.r_out(k - 2) = 4 a.r_in(k - 2), starting from 0: all zero;
    # the integer path: b.i_in(k) = a.i_out(k) = a.i_in + 1 = 1, b.i_out = 2
    assert res["a.r_in"] == [0.0] * 6 and res["b.i_in"] == [1] * 6 and res["b.i_out"] == [2] * 6


def test_divergence_refs_are_checked(tf, tmp_path):
    refused(tmp_path, counter_echo(tf, extra='[divergence]\n"counter.gain" = 1.0\n'),
            re.escape("divergence.counter.gain: not an output of the system"))
    refused(tmp_path, counter_echo(tf, extra='[divergence]\n"nobody.ramp" = 1.0\n'),
            re.escape("divergence.nobody.ramp: not an output of the system"))
    refused(tmp_path, counter_echo(tf, extra='[divergence]\n"counter.count" = 1.0\n'),
            re.escape("divergence.counter.count: is Integer, a limit applies to a Real output"))


def test_output_selection_of_an_unknown_column_is_refused_whole(tf, tmp_path):
    refused(tmp_path, counter_echo(tf, extra='[output]\nvariables = ["counter.gain"]\n'),
            re.escape("output.variables: 'counter.gain' is not an output or an input of a component of the "
                      "system"))


# ---- the divergence checks at run time ----------------------------------------------------------------
def test_divergence_limit_is_exceeded_strictly(tf, tmp_path):
    """ramp = 2.5, 5.0, 7.5, ...: a limit of 5.0 is reached at row 1 but exceeded at row 2 only."""
    _, system = load(tmp_path, counter_echo(tf, extra='[divergence]\n"counter.ramp" = 5.0\n'))
    m, rows = Master(system, {}), []
    with pytest.raises(DivergenceError) as info:
        m.run(rows.append)
    assert str(info.value) == ("diverged at t = 0.2 s: |counter.ramp| = 7.5 exceeds the system's divergence "
                               "limit 5")
    assert len(rows) == 3                      # the rows up to the failure reached the sink
    assert all(not s._instantiated for s in m.slaves.values())


def test_a_non_finite_typed_output_stops_the_run(tf, tmp_path):
    """echo is typed (every FMI type): its Real outputs are checked; r_in = inf unconnected."""
    text = counter_echo(tf, connections='[connections.i]\nfrom = "counter.count"\nto = "echo.i_in"\n',
                        echo_start="{ r_in = inf }")
    _, system = load(tmp_path, text)
    m, rows = Master(system, {}), []
    with pytest.raises(DivergenceError) as info:
        m.run(rows.append)
    assert str(info.value) == "diverged at t = 0 s: echo.r_out is not finite"
    assert len(rows) == 1 and rows[0][m.columns.index("echo.r_out")] == math.inf


# ---- start values of delayed inputs -------------------------------------------------------------------
@pytest.mark.parametrize("start", [-0.0, 1.0, 1.5])
def test_a_delayed_real_input_starts_at_its_start_value_bit_for_bit(tf, tmp_path, start):
    """Before the delay is filled, the input holds its start value: -0.0 stays -0.0 (sign bit)."""
    text = counter_echo(tf, connections='[connections.real]\nfrom = "counter.ramp"\nto = "echo.r_in"\n'
                                        'delay = 0.2\n', echo_start=f"{{ r_in = {start!r} }}")
    _, system = load(tmp_path, text)
    _, res = run(system)
    got = res["echo.r_in"]
    assert [math.copysign(1.0, v) for v in got[:2]] == [math.copysign(1.0, start)] * 2
    assert got == [start, start] + [GAIN * (k + OFFSET) for k in range(9)]
    assert res["echo.r_out"][:2] == [2.0 * start] * 2


# ---- the delay line class ------------------------------------------------------------------------------
def test_a_typed_line_with_one_initial_value_for_every_element():
    line = DelayLine([1, 2], initial="none", typed=True)
    line.push(0, ["a", "b"])
    assert line.read(0).tolist() == ["none", "none"]
    line.push(1, ["c", "d"])
    assert line.read(1).tolist() == ["a", "none"]


def test_a_divergence_limit_on_a_dotted_name(tf, tmp_path):
    _, system = load(tmp_path, dotted_text(tf, '[divergence]\n"acc.out.y" = 10.0\n'))
    m, rows = Master(system, {}), []
    with pytest.raises(DivergenceError) as info:
        m.run(rows.append)
    # acc.in.u = ramp one step late: 0, 2.5, 5.0 -> out.y = 0, 7.5, 15 > 10 at t = 0.2 s
    assert str(info.value) == "diverged at t = 0.2 s: |acc.out.y| = 15 exceeds the system's divergence limit 10"


def test_negative_lag_message_names_the_steps():
    with pytest.raises(ValueError) as info:
        DelayLine([1, -1])
    assert str(info.value) == "delay steps must be >= 0, got [ 1 -1]"


def test_a_line_with_initial_values_per_element():
    line = DelayLine([1, 2], initial=[7.0, -0.0])
    line.push(0, [1.0, 2.0])
    out = line.read(0)
    assert out.tolist() == [7.0, -0.0] and math.copysign(1.0, out[1]) == -1.0
    line.push(1, [3.0, 4.0])
    assert line.read(1).tolist() == [1.0, -0.0]
    line.push(2, [5.0, 6.0])
    assert line.read(2).tolist() == [3.0, 2.0]
    assert line.length == 3 and line.buffer.shape == (3, 2)
    assert np.array_equal(line.read(2), np.array([3.0, 2.0]))


# ---- an all-Real FMU: non-finite outputs, and a closed loop through a delay -----------------------------
def acc_text(tf, start, connections="", stop=0.5, algorithm="jacobi"):
    return f"""
description = "the Real accumulator"
[experiment]
stop_time = {stop}
step_size = {H}
algorithm = "{algorithm}"
[components.acc]
fmu = "{tf['real_acc']}"
start = {start}
{connections}
"""


def test_a_non_finite_real_output_stops_the_run(tf, tmp_path):
    """y = k u with u = 1e308 and k = 10 overflows to inf at once; s = s0 + h u stays finite (1e307)."""
    _, system = load(tmp_path, acc_text(tf, "{ u = 1e308, k = 10.0 }"))
    m, rows = Master(system, {}), []
    assert "acc" not in m._typed_out
    with pytest.raises(DivergenceError) as info:
        m.run(rows.append)
    assert str(info.value) == "diverged at t = 0 s: acc.y is not finite"
    assert len(rows) == 1


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("n", [1, 3])
def test_a_closed_loop_through_a_delay_follows_the_hand_recursion(tf, tmp_path, algorithm, n):
    """acc.s -> acc.u with a delay of n steps: u_k = s_(k-n) (0 before), s_(k+1) = s_k + h u_k,
    s_0 = 1 (the accumulator's exact Euler step). The recursion is computed here; one step more or
    less of delay gives another sequence (checked)."""
    conn = f'[connections.loop]\nfrom = "acc.s"\nto = "acc.u"\ndelay = {n * H}\n'
    _, system = load(tmp_path, acc_text(tf, "{ s0 = 1.0, k = -2.0 }", conn, stop=3.0, algorithm=algorithm))
    m, res = run(system)

    def recursion(lag):
        s, u = [1.0], []
        for k in range(31):
            u.append(s[k - lag] if k >= lag else 0.0)
            s.append(s[k] + H * u[k])
        return s[:31], u
    s, u = recursion(n)
    assert res["acc.s"] == s and res["acc.u"] == u
    assert res["acc.y"] == [-2.0 * v for v in u]
    assert s[-1] > 1.5                                           # the loop does grow s
    assert recursion(n + 1)[0][-1] != s[-1] and recursion(n - 1)[0][-1] != s[-1]


# ---- names with a dot, the stop time, the recorded columns and their types --------------------------
def dotted_text(tf, extra=""):
    return f"""
description = "dotted variable names"
[experiment]
stop_time = 0.5
step_size = {H}
[components.counter]
fmu = "{tf['types_counter']}"
start = {{ gain = {GAIN}, offset = {OFFSET} }}
[components.acc]
fmu = "{tf['real_acc']}"
[components.echo]
fmu = "{tf['types_feedthrough']}"
start = {{ s_in = "x" }}
[connections.into]
from = "counter.ramp"
to = "acc.in.u"
delay = 0.1
[connections.outof]
from = "acc.out.y"
to = "echo.r_in"
[connections.label]
from = "counter.label"
to = "echo.s_in"
delay = 0.2
{extra}"""


def test_variable_names_with_a_dot_connect_at_the_first_dot(tf, tmp_path):
    """acc.in.u is variable ``in.u`` of component ``acc`` (FMI 2.0 names may hold dots)."""
    _, system = load(tmp_path, dotted_text(tf))
    m, res = run(system)
    ramp = [GAIN * (k + OFFSET) for k in range(6)]
    assert res["acc.in.u"] == [0.0] + ramp[:-1]
    assert res["acc.out.y"] == [3.0 * v for v in res["acc.in.u"]]
    assert res["echo.r_in"] == res["acc.out.y"]
    assert res["acc.stop"] == [0.5] * 6                    # the stop time reached fmi2SetupExperiment


def test_recorded_columns_and_their_types(tf, tmp_path):
    """time, the outputs per component, then per component the inputs of delayed connections, the
    other connected ones, the unconnected ones (start values, constant)."""
    _, system = load(tmp_path, dotted_text(tf))
    m, res = run(system)
    assert m.columns == [
        "time", "counter.ramp", "counter.count", "counter.even", "counter.label", "counter.mode",
        "acc.y", "acc.s", "acc.out.y", "acc.stop",
        "echo.r_out", "echo.i_out", "echo.b_out", "echo.s_out", "echo.e_out",
        "acc.in.u", "acc.u",
        "echo.s_in", "echo.r_in", "echo.i_in", "echo.b_in", "echo.e_in"]
    assert m.column_types == ["Real", "Real", "Integer", "Boolean", "String", "Enumeration",
                              "Real", "Real", "Real", "Real",
                              "Real", "Integer", "Boolean", "String", "Enumeration",
                              "Real", "Real",
                              "String", "Real", "Integer", "Boolean", "Enumeration"]
    assert res["echo.s_in"] == ["x", "x", "n1", "n2", "n3", "n4"]
    assert res["echo.i_in"] == [0] * 6 and res["echo.b_in"] == [False] * 6 and res["echo.e_in"] == [1] * 6
    assert res["acc.u"] == [0.0] * 6


def test_an_unknown_variable_in_a_connection_is_named(tf, tmp_path):
    text = counter_echo(tf, connections='[connections.c]\nfrom = "counter.rampe"\nto = "echo.r_in"\n')
    refused(tmp_path, text, re.escape(f"connections.c (counter.rampe -> echo.r_in): counter "
                                      f"({tf['types_counter']}) has no variable 'rampe'"))
    text = counter_echo(tf, connections='[connections.c]\nfrom = "counter.ramp"\nto = "echo.r_inn"\n')
    refused(tmp_path, text, re.escape(f"connections.c (counter.ramp -> echo.r_inn): echo "
                                      f"({tf['types_feedthrough']}) has no variable 'r_inn'"))


def test_output_selection_keeps_its_columns_in_its_order(tf, tmp_path):
    _, system = load(tmp_path, dotted_text(tf, '[output]\nvariables = ["echo.s_in", "acc.out.y", "counter.count"]\n'))
    m, res = run(system)
    assert m.columns == ["time", "echo.s_in", "acc.out.y", "counter.count"]
    assert m.column_types == ["Real", "String", "Real", "Integer"]
    assert res["time"] == [k * H for k in range(6)]
    assert res["counter.count"] == [k + OFFSET for k in range(6)]
    assert res["echo.s_in"] == ["x", "x", "n1", "n2", "n3", "n4"]


def test_timing_parts_add_up_to_at_most_the_wall_time(tf, tmp_path):
    import time
    _, system = load(tmp_path, counter_echo(tf, stop=2.0))
    m = Master(system, {})
    t = time.perf_counter()
    m.run(lambda row: None)
    wall = time.perf_counter() - t
    assert 0.0 < m.timing["setup_s"] < wall and 0.0 < m.timing["loop_s"] < wall
    assert m.timing["setup_s"] + m.timing["loop_s"] <= wall


# ---- Gauss-Seidel's reuse of what a step exchanged, and the call budget --------------------------------
def mixed_text(tf, algorithm):
    """acc takes counter.ramp undelayed (u) and delayed by one step (in.u); echo takes acc.out.y
    undelayed, so Gauss-Seidel refreshes acc's inputs before its step and reads its outputs after."""
    return f"""
description = "a feedthrough FMU with an undelayed and a delayed input"
[experiment]
stop_time = 1.0
step_size = {H}
algorithm = "{algorithm}"
[components.counter]
fmu = "{tf['types_counter']}"
start = {{ gain = {GAIN}, offset = {OFFSET} }}
[components.acc]
fmu = "{tf['real_acc']}"
start = {{ k = 2.0 }}
[components.echo]
fmu = "{tf['types_feedthrough']}"
[connections.now]
from = "counter.ramp"
to = "acc.u"
[connections.late]
from = "counter.ramp"
to = "acc.in.u"
delay = 0.1
[connections.on]
from = "acc.out.y"
to = "echo.r_in"
"""


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_outputs_are_those_of_the_inputs_of_the_same_point(tf, tmp_path, algorithm):
    """Every row: acc.y = 2 u, acc.out.y = 3 in.u, with u = ramp_k and in.u = ramp_(k-1) (0 at k = 0):
    in Gauss-Seidel the outputs read after acc's step (for echo) belong to the refreshed inputs, and
    are read again at the next point because the delayed input has moved on."""
    _, system = load(tmp_path, mixed_text(tf, algorithm))
    m, res = run(system)
    ramp = [GAIN * (k + OFFSET) for k in range(11)]
    assert res["acc.u"] == ramp and res["acc.in.u"] == [0.0] + ramp[:-1]
    assert res["acc.y"] == [2.0 * v for v in ramp]
    assert res["acc.out.y"] == [3.0 * v for v in [0.0] + ramp[:-1]]
    assert res["echo.r_in"] == res["acc.out.y"]
    # s integrates u over each step: Jacobi holds u_k, Gauss-Seidel the refreshed u_(k+1)
    s, lag = [0.0], 0 if algorithm == "jacobi" else 1
    for k in range(10):
        s.append(s[-1] + H * ramp[k + lag])
    np.testing.assert_allclose(res["acc.s"], s, rtol=1e-15, atol=0)


def test_jacobi_sets_every_input_list_at_every_point_even_unchanged(tf, tmp_path):
    """One setReal per FMU per communication point in Jacobi, also when the values repeat (acc.u =
    acc.stop, a constant, delayed by one step): only Gauss-Seidel skips a list the FMU holds."""
    text = acc_text(tf, "{ k = 1.0 }", '[connections.c]\nfrom = "acc.stop"\nto = "acc.u"\ndelay = 0.1\n', stop=1.0)
    for algorithm, sets in (("jacobi", 11), ("gauss-seidel", 2)):
        _, system = load(tmp_path, text.replace('algorithm = "jacobi"', f'algorithm = "{algorithm}"'))
        m = Master(system, {})
        calls = []
        slave = m.slaves["acc"]
        orig = slave.set_real
        slave.set_real = lambda port, u, _o=orig: (calls.append(list(u)), _o(port, u))[1]
        rows = []
        m.run(rows.append)
        assert len(calls) == sets, algorithm
        assert [r[m.columns.index("acc.u")] for r in rows] == [0.0] + [1.0] * 10


# ---- a typed and an all-Real component in one system: the master's per-component dispatch ------------
STOP_TYPED, N_TYPED = 2.0, 20
DL_STEPS, N1 = 2, 3        # the delay_line FMU's own delay (steps_1), the connection delay into it


def typed_and_real_text(tf, dl_fmu, n2, algorithm):
    return f"""
description = "typed counter -> all-Real delay_line FMU -> typed feedthrough"
[experiment]
stop_time = {STOP_TYPED}
step_size = {H}
algorithm = "{algorithm}"
[components.counter]
fmu = "{tf['types_counter']}"
start = {{ gain = {GAIN}, offset = {OFFSET} }}
[components.dl]
fmu = "{dl_fmu}"
start = {{ steps_1 = {DL_STEPS}, step_size = {H} }}
[components.echo]
fmu = "{tf['types_feedthrough']}"
[connections.ramp]
from = "counter.ramp"
to = "dl.in_1"
delay = {N1 * H}
[connections.back]
from = "dl.out_1"
to = "echo.r_in"
{f"delay = {n2 * H}" if n2 else ""}
[connections.count]
from = "counter.count"
to = "echo.i_in"
"""


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("n2", [0, 1])
def test_an_all_real_component_among_typed_ones_gets_the_hand_schedule(tf, tmp_path, algorithm, n2):
    """counter (typed) -> [N1 steps] -> delay_line FMU (all Real: getReal/setReal, no feedthrough,
    DL_STEPS steps of its own) -> [n2 steps] -> echo (typed). The schedule, built here from the
    counter's closed form ramp_k = GAIN (k + OFFSET): dl.in_1[k] = ramp_(k-N1), dl.out_1[k] =
    dl.in_1[k-DL_STEPS], echo.r_in[k] = dl.out_1[k-n2], each 0 before (the inputs' start 0.0)."""
    dl_fmu = ensure_delay_line()
    path = tmp_path / "s.toml"
    path.write_text(typed_and_real_text(tf, dl_fmu, n2, algorithm))
    m = Master(system_mod.load(path), {})
    assert "dl" not in m._typed_in and "dl" not in m._typed_out and "echo" in m._typed_in
    rows = []
    m.run(rows.append)
    res = {c: [r[i] for r in rows] for i, c in enumerate(m.columns)}
    assert len(rows) == N_TYPED + 1

    def shift(values, n):
        return [0.0] * n + values[:len(values) - n]
    ramp = [GAIN * (k + OFFSET) for k in range(N_TYPED + 1)]
    assert res["counter.ramp"] == ramp
    assert res["dl.in_1"] == shift(ramp, N1)
    assert res["dl.out_1"] == shift(shift(ramp, N1), DL_STEPS)
    assert res["echo.r_in"] == shift(shift(shift(ramp, N1), DL_STEPS), n2)
    assert res["echo.r_out"] == [2.0 * v for v in res["echo.r_in"]]
    # the last row by hand: the ramp of N1 + DL_STEPS + n2 steps earlier
    assert res["echo.r_in"][N_TYPED] == GAIN * (N_TYPED - N1 - DL_STEPS - n2 + OFFSET)
    assert res["echo.i_in"] == [k + OFFSET for k in range(N_TYPED + 1)]
    assert res["dl.out_2"] == [0.0] * (N_TYPED + 1)                    # an unused channel


def ensure_delay_line():
    from orchestration.build import DEFAULT_OUT, ensure_fmus
    return ensure_fmus(DEFAULT_OUT, quiet=True)["delay_line"]


# ---- the last survivors of the mutation run (docs/testing.md, "master and delay line") ---------------
def test_stop_time_off_the_grid_by_exactly_the_tolerance_is_accepted(tf, tmp_path):
    """3 steps of 2e-8 s end at 6e-8 s; a stop time 3e-9 s later (the tolerance, 1e-9 s per step, to
    the bit in floating point: checked here) is on the grid, the next float above it is not."""
    h, n = 2e-8, 3
    stop = 6.300000000000001e-08
    assert abs(n * h - stop) == 1e-9 * n                    # exactly at the tolerance
    for value, ok in ((stop, True), (math.nextafter(stop, 1.0), False)):
        text = counter_echo(tf, stop=repr(value)).replace(f"step_size = {H}", f"step_size = {h!r}")
        path, system = load(tmp_path, text)
        if ok:
            assert Master(system, {}).n_steps == n
        else:
            with pytest.raises(SystemFileError) as info:
                Master(system, {})
            assert str(info.value) == f"{path}: stop_time - start_time is not a multiple of step_size"


def test_an_empty_delay_line_has_one_row_and_reads_nothing():
    """A line of no elements (DelayLine([])): one row (max lag 0 + 1), and every read is empty."""
    line = DelayLine([])
    assert line.length == 1 and line.buffer.shape == (1, 0)
    line.push(0, [])
    assert line.read(0).tolist() == [] and line.read(5).tolist() == []


def test_a_real_line_given_integer_initial_values_holds_floats():
    """initial=[1, 2] (Python ints) on a float line: the line is float64, so 0.5 and 1.5 pushed later
    come out as 0.5 and 1.5, not truncated to integers."""
    line = DelayLine([1, 1], initial=[1, 2])
    line.push(0, [0.5, 1.5])
    assert line.read(0).tolist() == [1.0, 2.0]
    line.push(1, [2.5, 3.5])
    out = line.read(1)
    assert out.tolist() == [0.5, 1.5] and out.dtype == np.float64


def test_a_delayed_integer_input_keeps_integers(tf, tmp_path):
    """counter.count -> echo.i_in, delayed 2 steps, echo.i_in starting at 0 (its model start): the
    line is typed, so the input holds Python ints (0, 0, then count_(k-2) = k - 2 + OFFSET) and
    echo.i_out = i_in + 1."""
    text = counter_echo(tf, stop=0.5, connections='[connections.i]\nfrom = "counter.count"\nto = "echo.i_in"\n'
                                                  'delay = 0.2\n')
    _, system = load(tmp_path, text)
    _, res = run(system)
    want = [0, 0] + [k - 2 + OFFSET for k in range(2, 6)]
    assert res["echo.i_in"] == want and [type(v) for v in res["echo.i_in"]] == [int] * 6
    assert res["echo.i_out"] == [v + 1 for v in want]


def test_by_default_the_run_passes_the_fmus_log_into_its_error(tmp_path):
    """The delay_line FMU with step_size 0.2 s refuses the master's 0.1 s step (its grid): the error of
    run() carries the FMU's own reason, logged with logging on (the default) and with logging off
    too: an error is not debug logging (FMI 2.0, 2.1.5), and the FMUs' loader relays every message
    of status warning or worse whatever loggingOn (fmus/common/loader/fmi2_loader.c, issue 27)."""
    from orchestration.errors import FMUError
    path = tmp_path / "dl.toml"
    path.write_text(f'description = "x"\n[experiment]\nstop_time = 0.3\nstep_size = {H}\n'
                    f'[components.dl]\nfmu = "{ensure_delay_line()}"\nstart = {{ step_size = 0.2 }}\n')
    for kwargs, logged in (({}, True), ({"logging_on": False}, True)):
        m = Master(system_mod.load(path), {})
        with pytest.raises(FMUError) as info:
            m.run(lambda row: None, **kwargs)
        msg = str(info.value)
        assert msg.startswith("FMU dl (") and "fmi2DoStep failed" in msg, msg
        assert ("; FMU log: [ERROR] dl: doStep failed at t = 0.0: step size 0.1 s" in msg) == logged, msg


def counted(slave, name, calls, tag=None):
    """Count the calls of ``slave.<name>`` (get_real, get_typed, ...): each appends ``tag`` (default
    ``name``) to ``calls``, then the call goes on."""
    orig = getattr(slave, name)
    setattr(slave, name, lambda *a, _o=orig: (calls.append(tag or name), _o(*a))[1])


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_a_feedthrough_fmu_with_delayed_inputs_only_is_read_once_per_point(tf, tmp_path, algorithm):
    """counter.ramp -> acc.u and acc.y -> echo.r_in, each delayed 1 step. Gauss-Seidel reads acc's
    outputs after its step only if a later FMU takes them undelayed, and none does: its inputs move
    on at every point (the delayed ramp), so outputs read after the step would be stale. One getReal
    per communication point (11 in 10 steps), as in Jacobi; the values by hand (acc: k = 2)."""
    text = mixed_text(tf, algorithm).split("[connections.now]")[0] + \
        '[connections.now]\nfrom = "counter.ramp"\nto = "acc.u"\ndelay = 0.1\n' \
        '[connections.on]\nfrom = "acc.y"\nto = "echo.r_in"\ndelay = 0.1\n'
    _, system = load(tmp_path, text)
    m = Master(system, {})
    calls = []
    counted(m.slaves["acc"], "get_real", calls)
    rows = []
    m.run(rows.append)
    res = {c: [r[i] for r in rows] for i, c in enumerate(m.columns)}
    ramp = [GAIN * (k + OFFSET) for k in range(11)]
    assert res["acc.u"] == [0.0] + ramp[:-1]
    assert res["acc.y"] == [2.0 * v for v in res["acc.u"]]
    assert res["echo.r_in"] == [0.0] + res["acc.y"][:-1]
    assert len(calls) == 11


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_a_no_feedthrough_fmu_after_another_in_gauss_seidel(tf, tmp_path, algorithm):
    """Two delay_line FMUs (no feedthrough, steps_1 = steps_2 = 1): counter.ramp -> d1.in_1,
    d1.out_1 -> d2.in_1 and acc.y -> d2.in_2 (acc: y = u = ramp, feedthrough), all undelayed.
    Gauss-Seidel steps d1, d2, then counter and acc: d2's step gets d1's new out_1 (of t_(k+1)) but
    acc's y of t_k (acc steps after d2). So d1.out_1[k] = ramp_(k-1) and d2.out_2[k] = ramp_(k-1) in
    both orderings, d2.out_1[k] = ramp_(k-1) in Gauss-Seidel, ramp_(k-2) in Jacobi; 0.0 before."""
    text = f"""
description = "two no-feedthrough FMUs in a row and a feedthrough one into the second"
[experiment]
stop_time = 1.0
step_size = {H}
algorithm = "{algorithm}"
[components.counter]
fmu = "{tf['types_counter']}"
start = {{ gain = {GAIN}, offset = {OFFSET} }}
[components.d1]
fmu = "{ensure_delay_line()}"
start = {{ steps_1 = 1, step_size = {H} }}
[components.d2]
fmu = "{ensure_delay_line()}"
start = {{ steps_1 = 1, steps_2 = 1, step_size = {H} }}
[components.acc]
fmu = "{tf['real_acc']}"
[connections.a]
from = "counter.ramp"
to = "d1.in_1"
[connections.b]
from = "d1.out_1"
to = "d2.in_1"
[connections.c]
from = "acc.y"
to = "d2.in_2"
[connections.d]
from = "counter.ramp"
to = "acc.u"
"""
    _, system = load(tmp_path, text)
    m = Master(system, {})
    calls = []
    for n in ("d1", "d2", "acc"):
        counted(m.slaves[n], "get_real", calls, n)
    counted(m.slaves["counter"], "get_typed", calls, "counter")
    rows = []
    m.run(rows.append)
    res = {c: [r[i] for r in rows] for i, c in enumerate(m.columns)}
    assert m.no_feedthrough == ["d1", "d2"] and m.feedthrough_order == ["counter", "acc"]
    # one read per FMU per communication point (11 in 10 steps), in both orderings: Gauss-Seidel
    # reads d1, d2 (no feedthrough) and counter (acc takes it undelayed) after their steps, and
    # those outputs are still theirs at t_(k+1) (no inputs changed since), so it reads them once
    assert {n: calls.count(n) for n in ("d1", "d2", "counter", "acc")} == dict.fromkeys(("d1", "d2", "counter", "acc"), 11)

    def late(values, n=1):
        return [0.0] * n + values[:len(values) - n]
    ramp = [GAIN * (k + OFFSET) for k in range(11)]
    assert res["d1.in_1"] == ramp and res["acc.y"] == ramp and res["d2.in_2"] == ramp
    assert res["d1.out_1"] == late(ramp) and res["d2.in_1"] == late(ramp)
    assert res["d2.out_1"] == (late(ramp, 2) if algorithm == "jacobi" else late(ramp))
    assert res["d2.out_2"] == late(ramp)


# ---- model descriptions the test FMUs do not have: an FMI 3.0 Enumeration and Binary, a missing start --
def edited_fmu(src, dst, edits):
    """A copy of the FMU ``src`` at ``dst`` with its modelDescription.xml edited by ``edits`` (pairs of
    text replaced, each present once): the same binary, a model description it lacks."""
    import zipfile
    with zipfile.ZipFile(src) as z:
        entries = [(i, z.read(i.filename)) for i in z.infolist()]
    with zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in entries:
            if info.filename == "modelDescription.xml":
                xml = data.decode()
                for old, new in edits:
                    assert xml.count(old) == 1, old
                    xml = xml.replace(old, new)
                data = xml.encode()
            z.writestr(info, data)
    return str(dst)


def fmi3_with(tf, tmp_path, variable, output=None):
    """fmi3_gain with one more variable declared (and an Output entry for it), not run: the master's
    wiring is checked on it."""
    if "fmi3_gain" not in tf:
        pytest.skip("pythonfmu3 is not installed (test extra): no FMI 3.0 test FMU")
    edits = [('\t\t<Int32 name="n"', f'\t\t{variable}\n\t\t<Int32 name="n"'),
             ("\t<LogCategories>", '\t<TypeDefinitions><EnumerationType name="Mode"><Item name="a" value="1"/>'
                                   '<Item name="b" value="2"/></EnumerationType></TypeDefinitions>\n\t<LogCategories>')]
    if output is not None:
        edits.append(('<Output valueReference="4"/>', f'<Output valueReference="4"/><Output valueReference="{output}"/>'))
    return edited_fmu(tf["fmi3_gain"], tmp_path / "fmi3_edited.fmu", edits)


def test_an_fmi3_enumeration_is_recorded_as_int64(tf, tmp_path):
    """FMI 3.0 exchanges an Enumeration as an Int64 (fmi3GetInt64), so its results column is Int64
    (an FMI 2.0 Enumeration column stays Enumeration: echo.e_out); Float64 is Real, Int32 Integer."""
    fmu = fmi3_with(tf, tmp_path, '<Enumeration name="e" valueReference="6" causality="output" '
                                  'variability="discrete" declaredType="Mode"/>', output=6)
    text = counter_echo(tf).replace("[components.echo]", f'[components.gain]\nfmu = "{fmu}"\n[components.echo]')
    _, system = load(tmp_path, text)
    m = Master(system, {})
    types = dict(zip(m.columns, m.column_types))
    assert [types[c] for c in ("gain.y", "gain.e", "gain.n", "gain.u")] == ["Real", "Int64", "Integer", "Real"]
    assert types["echo.e_out"] == "Enumeration" and types["counter.mode"] == "Enumeration"


BINARY = '<Binary name="b" valueReference="5" causality="input"/>'


@pytest.mark.parametrize("reverse", [False, True])
def test_a_connection_to_or_from_an_fmi3_binary_is_refused_whole(tf, tmp_path, reverse):
    """A Binary (FMI 3.0) is no type the master moves: connected to a Real it is refused by the type
    check, with the whole reason (whichever side it is on)."""
    if reverse:
        fmu = fmi3_with(tf, tmp_path, BINARY.replace("input", "output"), output=5)
        conn, names = ('[connections.c]\nfrom = "gain.b"\nto = "echo.r_in"\n', "gain.b is Binary, echo.r_in is Real")
    else:
        fmu = fmi3_with(tf, tmp_path, BINARY)
        conn, names = ('[connections.c]\nfrom = "counter.ramp"\nto = "gain.b"\n', "counter.ramp is Real, gain.b is Binary")
    text = counter_echo(tf, connections=conn).replace("[components.echo]",
                                                      f'[components.gain]\nfmu = "{fmu}"\n[components.echo]')
    src, dst = ("gain.b", "echo.r_in") if reverse else ("counter.ramp", "gain.b")
    refused(tmp_path, text, re.escape(f"connections.c ({src} -> {dst}): a connection joins variables of one "
                                      f"type ({names}; an Enumeration connects to an Integer or an Enumeration)"))


def test_an_unconnected_fmi3_binary_input_is_refused_whole(tf, tmp_path):
    """An unconnected input is recorded (its start value): a Binary one cannot be, so it is refused,
    the message naming the file, the recorded inputs, the variable, the FMU and its type."""
    fmu = fmi3_with(tf, tmp_path, BINARY)
    text = counter_echo(tf).replace("[components.echo]", f'[components.gain]\nfmu = "{fmu}"\n[components.echo]')
    refused(tmp_path, text, re.escape(f"recorded inputs: gain.b ({fmu}) has type Binary, which the master cannot "
                                      f"exchange (scalar Real, Integer, Boolean, String, Enumeration and their "
                                      f"FMI 3.0 kinds only)"))


def test_inputs_without_a_start_value_hold_the_zero_of_their_type(tf, tmp_path):
    """echo with no start declared for i_in, b_in, s_in (FMI 2.0 wants one; the master does not rely
    on it): unconnected, they are recorded as 0, false, "" -- what the FMU holds, as its outputs show
    (i_out = i_in + 1 = 1, b_out = not b_in = true) -- and a delayed r_in gives 0.0 before the delay."""
    edits = [('<Integer start="0"/>', "<Integer/>"), ('<Boolean start="false"/>', "<Boolean/>"),
             ('<String start=""/>', "<String/>"), ('<Real start="0"/>', "<Real/>")]
    fmu = edited_fmu(tf["types_feedthrough"], tmp_path / "echo_nostart.fmu", edits)
    text = counter_echo({**tf, "types_feedthrough": fmu}, stop=0.3,
                        connections='[connections.r]\nfrom = "counter.ramp"\nto = "echo.r_in"\ndelay = 0.1\n')
    _, system = load(tmp_path, text)
    _, res = run(system)
    assert res["echo.i_in"] == [0] * 4 and res["echo.b_in"] == [False] * 4 and res["echo.s_in"] == [""] * 4
    assert res["echo.i_out"] == [1] * 4 and res["echo.b_out"] == [True] * 4
    assert res["echo.r_in"] == [0.0] + [GAIN * (k + OFFSET) for k in range(3)]


def test_components_named_by_catalogue_fmu_names(tf, tmp_path):
    """``fmu = "acc"`` is a catalogue name: Master(system, fmus) takes its path from ``fmus``."""
    text = acc_text({"real_acc": "acc"}, "{ u = 2.0, k = 1.5 }", stop=0.2)
    _, system = load(tmp_path, text)
    assert system.components["acc"].fmu == "acc"
    m = Master(system, {"acc": tf["real_acc"], "other": "nowhere.fmu"})
    assert m.slaves["acc"].path == tf["real_acc"]
    rows = []
    m.run(rows.append)
    assert [r[m.columns.index("acc.y")] for r in rows] == [3.0] * 3
    assert [r[m.columns.index("acc.s")] for r in rows] == [0.0, H * 2.0, H * 2.0 + H * 2.0]


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_a_route_of_mixed_delays_refreshes_only_its_undelayed_elements(tf, tmp_path, algorithm):
    """counter -> a1 is one route of two elements: u undelayed, in.u delayed 1 step. Gauss-Seidel
    refreshes u before a1's step (ramp_(k+1)) but keeps in.u's history (ramp_(k-1)), so a1.out.y =
    3 in.u after the step is 3 ramp_(k-1), which a2 (a second accumulator, u = a1.out.y undelayed)
    integrates: a2.s_(k+1) = a2.s_k + h 3 ramp_(k-1), in both orderings."""
    text = mixed_text(tf, algorithm).split("[components.echo]")[0] + f"""
[components.acc2]
fmu = "{tf['real_acc']}"
[connections.now]
from = "counter.ramp"
to = "acc.u"
[connections.late]
from = "counter.ramp"
to = "acc.in.u"
delay = 0.1
[connections.on]
from = "acc.out.y"
to = "acc2.u"
"""
    _, system = load(tmp_path, text)
    m, res = run(system)
    assert len(m.routes) == 2 and m.routes[0].zero == (True, False)
    ramp = [GAIN * (k + OFFSET) for k in range(11)]
    late = [0.0] + ramp[:-1]
    assert res["acc2.u"] == [3.0 * v for v in late]
    s = [0.0]
    for k in range(10):
        s.append(s[-1] + H * 3.0 * late[k])
    np.testing.assert_allclose(res["acc2.s"], s, rtol=1e-15, atol=0)


def test_gauss_seidel_holds_typed_input_lists_with_strings(tf, tmp_path):
    """Gauss-Seidel compares an input list with the one the FMU holds before setting it: for a
    typed list (here String and Real: counter.label, counter.ramp -> echo) by value and type. The
    outputs of every point are those of its inputs: s_out = label + "!", r_out = 2 ramp."""
    text = counter_echo(tf, stop=0.5, connections='[connections.r]\nfrom = "counter.ramp"\nto = "echo.r_in"\n'
                                                  '[connections.s]\nfrom = "counter.label"\nto = "echo.s_in"\n',
                        experiment='algorithm = "gauss-seidel"')
    _, system = load(tmp_path, text)
    m, res = run(system)
    assert "echo" in m._typed_in
    assert res["echo.s_in"] == [f"n{k + OFFSET}" for k in range(6)]
    assert res["echo.s_out"] == [f"n{k + OFFSET}!" for k in range(6)]
    assert res["echo.r_out"] == [2.0 * GAIN * (k + OFFSET) for k in range(6)]


def test_a_bad_start_value_is_refused_naming_the_file_and_field(tf, tmp_path):
    """A start value of the wrong type: the message names the file, components.<name>.start.<var>,
    the variable, its type and the value."""
    refused(tmp_path, counter_echo(tf, echo_start='{ r_in = "fast" }'),
            re.escape("components.echo.start.r_in: echo.r_in is Real, got 'fast' (not a number)"))
    refused(tmp_path, counter_echo(tf, echo_start="{ i_in = 2.5 }"),
            re.escape("components.echo.start.i_in: echo.i_in is Integer, got 2.5 (not an integer)"))
