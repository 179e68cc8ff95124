"""Unit tests of orchestration.master.DelayLine: exact per-element integer delays in a ring buffer.

Contract (master.py): ``push(k, v)`` records the values of step k; ``read(k)`` returns, per element
i, the value pushed at step ``k - n_i``, or the initial value while ``k - n_i < 0``. The buffer holds
``max(n) + 1`` rows whatever the number of steps (O(1) memory and work per step).
"""

import numpy as np
import pytest

from orchestration.master import DelayLine


def reference(history, steps, k, initial):
    """The value element i should read at step k, from the full history (list of pushed rows)."""
    return np.array([history[k - n][i] if k - n >= 0 else initial for i, n in enumerate(steps)])


def test_per_element_lags_including_zero():
    steps = [0, 1, 3]
    line = DelayLine(steps)
    for k in range(8):
        line.push(k, [100.0 + k, 200.0 + k, 300.0 + k])
        got = line.read(k)
        expected = [100.0 + k,
                    200.0 + (k - 1) if k >= 1 else 0.0,
                    300.0 + (k - 3) if k >= 3 else 0.0]
        assert got.tolist() == expected, k


def test_zero_lag_reads_the_value_pushed_at_the_same_step():
    line = DelayLine([0, 0])
    assert line.length == 1
    for k in range(5):
        line.push(k, [k * 1.5, -k])
        assert line.read(k).tolist() == [k * 1.5, -k]


def test_initial_value_before_the_lag():
    line = DelayLine([2, 5], initial=-7.25)
    for k in range(5):
        line.push(k, [1.0 + k, 2.0 + k])
        got = line.read(k)
        assert got[1] == -7.25                      # k - 5 < 0 for k < 5
        assert got[0] == (-7.25 if k < 2 else 1.0 + k - 2)
    line.push(5, [6.0, 7.0])
    assert line.read(5)[1] == 2.0                   # the value pushed at k = 0


def test_default_initial_value_is_exactly_zero():
    line = DelayLine([150, 100, 120])
    line.push(0, [1e6, 2e6, 3e6])
    out = line.read(0)
    assert out.tolist() == [0.0, 0.0, 0.0]
    assert out.dtype == float


def test_wrap_around_of_the_ring_over_many_steps():
    """The paper's delays (150, 100, 120 steps at h = 0.1 s) over 40 ring revolutions."""
    rng = np.random.default_rng(3)
    steps = [150, 100, 120, 0, 1]
    line = DelayLine(steps, initial=0.5)
    history = []
    for k in range(151 * 40):
        v = rng.normal(size=len(steps))
        history.append(v)
        if k % 7:                                    # delayed elements do not need today's push
            before = line.read(k)
            np.testing.assert_array_equal(before[:3], reference(history, steps, k, 0.5)[:3])
        line.push(k, v)
        np.testing.assert_array_equal(line.read(k), reference(history, steps, k, 0.5))


def test_memory_is_max_lag_plus_one_rows_whatever_the_run_length():
    steps = [150, 100, 120]
    line = DelayLine(steps)
    assert line.length == 151
    assert line.buffer.shape == (151, 3)
    buffer_id = id(line.buffer)
    for k in range(5000):
        line.push(k, [k, k, k])
    assert line.buffer.shape == (151, 3)            # never grows
    assert id(line.buffer) == buffer_id
    assert line.read(4999).tolist() == [4849.0, 4899.0, 4879.0]


def test_push_copies_and_read_returns_a_copy():
    line = DelayLine([0, 2])
    v = np.array([1.0, 2.0])
    line.push(0, v)
    v[:] = 99.0                                     # the caller reuses its array
    line.push(1, [3.0, 4.0])
    line.push(2, [5.0, 6.0])
    out = line.read(2)
    assert out.tolist() == [5.0, 2.0]
    out[:] = -1.0                                   # mutating the result leaves the history alone
    assert line.read(2).tolist() == [5.0, 2.0]


def test_values_pass_bit_exactly():
    vals = [np.nextafter(1.0, 2.0), 5e-324, -1.7976931348623157e308]
    line = DelayLine([1, 1, 1])
    line.push(0, vals)
    line.push(1, [0.0, 0.0, 0.0])
    assert line.read(1).tolist() == vals


def test_negative_lag_is_refused():
    with pytest.raises(ValueError, match=">= 0"):
        DelayLine([1, -1])


# ---- the delay_line FMU's slave (fmus/delay_line/dp_delay_line.py), from the source tree ------------
# Driven in Python as pythonfmu's wrapper drives it (tests/fmu_source.py), so these tests hold the
# module itself (and fmus/common/fmu_base.py under it), not the copy bundled in build/fmus. The
# FMU itself is held to the same contract by tests/test_export.py.
import json  # noqa: E402

from fmu_source import Driver, slave_module  # noqa: E402

DL = slave_module("delay_line", "dp_delay_line")
H = 0.1


def dl(resources=None, t0=0.0, **start):
    return Driver(DL.DPDelayLine, resources).init(t0, step_size=H, **start)


def messages(d):
    return [m.msg for m in d.s.log_queue]


def drive(d, inputs, t0=0.0):
    """Set in_i = inputs[k][i] at t_k, read out_1..out_n, step: the outputs row by row."""
    names = [f"in_{i}" for i in range(1, len(inputs[0]) + 1)]
    outs = [f"out_{i}" for i in range(1, len(inputs[0]) + 1)]
    rows = []
    for k, row in enumerate(inputs):
        d.set(**dict(zip(names, row)))
        rows.append(d.get(*outs))
        assert d.step(t0 + k * H, H)
    return rows


def test_slave_delays_each_channel_by_its_steps_and_gives_zero_before():
    d = dl(steps_1=1, steps_2=3, steps_3=2)
    inputs = [[10.0 + k, 20.0 + k, 30.0 + k] for k in range(8)]
    rows = drive(d, inputs)
    for k, row in enumerate(rows):
        assert row == [10.0 + k - 1 if k >= 1 else 0.0,
                       20.0 + k - 3 if k >= 3 else 0.0,
                       30.0 + k - 2 if k >= 2 else 0.0], k


def test_slave_defaults_are_one_step_six_unit_free_channels():
    d = dl()
    assert [d.s._units[f"in_{i}"] for i in range(1, 7)] == ["1"] * 6
    assert f"out_{DL.CHANNELS}" in d.vr and f"in_{DL.CHANNELS + 1}" not in d.vr and DL.CHANNELS == 6
    assert d.s.step_size == H
    rows = drive(d, [[float(k)] * 6 for k in range(3)])
    assert rows == [[0.0] * 6, [0.0] * 6, [1.0] * 6]


def test_slave_skip_takes_the_first_inputs_as_zero():
    d = dl(steps_1=1, skip_1=2, steps_2=1)
    rows = drive(d, [[5.0 + k, 5.0 + k] for k in range(5)])
    assert [r[0] for r in rows] == [0.0, 0.0, 0.0, 7.0, 8.0]      # in(t_0), in(t_1) taken as 0
    assert [r[1] for r in rows] == [0.0, 5.0, 6.0, 7.0, 8.0]


def test_slave_channels_and_units_come_from_the_resources(tmp_path):
    (tmp_path / "delay_line.json").write_text(json.dumps({"units": ["N", "N", "N.m"]}))
    d = dl(tmp_path, steps_1=2)
    assert [d.s._units[f"out_{i}"] for i in (1, 2, 3)] == ["N", "N", "N.m"]
    assert "in_4" not in d.vr and "steps_4" not in d.vr
    assert d.s.vars[d.vr["in_3"]].description == "Channel 3 input [N.m]"
    assert d.s.vars[d.vr["out_1"]].description == ("Channel 1 output [N]: in_1 delayed by steps_1 * step_size, "
                                                  "0 before")
    for bad in ("{", json.dumps({"unit": ["N"]})):
        (tmp_path / "delay_line.json").write_text(bad)
        assert Driver(DL.DPDelayLine, tmp_path).s._channels == 6                   # generic build


def test_slave_grid_starts_at_the_start_time():
    d = dl(t0=2.5, steps_1=2)
    rows = drive(d, [[1.0 + k] for k in range(4)], t0=2.5)
    assert [r[0] for r in rows] == [0.0, 0.0, 1.0, 2.0]


def test_slave_a_step_of_m_h_moves_m_points_with_the_input_held():
    d = dl(steps_1=3)
    d.set(in_1=4.0)
    assert d.step(0.0, 2 * H)                        # t_0 and t_1 both see in = 4
    d.set(in_1=9.0)
    assert d.get("out_1") == [0.0]
    assert d.step(2 * H, H)
    assert d.get("out_1") == [4.0]                   # t_3: in(t_0)
    assert d.step(3 * H, H) and d.get("out_1") == [4.0]   # t_4: in(t_1), held
    assert d.step(4 * H, H) and d.get("out_1") == [9.0]   # t_5: in(t_2)


def test_slave_a_step_that_ends_on_its_own_point_changes_nothing():
    d = dl(steps_1=1)
    d.set(in_1=3.0)
    assert d.step(0.0, H) and d.get("out_1") == [3.0]
    d.set(in_1=8.0)
    assert d.step(H, 1e-12)                          # ends within GRID_TOL of t_1: no new point
    assert d.get("out_1") == [3.0] and d.s._k == 1


def test_slave_refuses_a_step_off_its_grid_and_says_why():
    d = dl(steps_1=1)
    assert not d.step(0.0, 0.15)
    assert messages(d)[-1] == ("s: doStep failed at t = 0.0: step size 0.15 s from t = 0.0 s ends 1.5 steps of "
                               "step_size 0.1 s on, not on the delay line's grid (a step must be a whole "
                               "multiple of step_size, to 1e-06 of a step)")
    assert d.s._k == 0
    assert DL.GRID_TOL == 1e-6 and DL.MAX_STEPS == 1_000_000
    assert d.step(0.0, H + 0.5e-7)                   # within GRID_TOL * h = 1e-7 s: on the grid


@pytest.mark.parametrize("steps", [0, -1, 1_000_001])
def test_slave_refuses_steps_out_of_range(steps):
    d = Driver(DL.DPDelayLine)
    d.set(steps_2=steps)
    d.s.setup_experiment(0.0, None, None)
    with pytest.raises(Exception) as info:
        d.s.exit_initialization_mode()
    assert str(info.value) == f"initialisation failed: steps_2 = {steps} is outside its range [1, 1000000]"


def test_slave_accepts_the_largest_delay():
    d = dl(steps_1=1_000_000)
    assert d.s._buffer.shape == (1_000_000, 6)


@pytest.mark.parametrize("h", [0.0, -0.1])
def test_slave_refuses_a_non_positive_step_size(h):
    d = Driver(DL.DPDelayLine)
    d.set(step_size=h)
    d.s.setup_experiment(0.0, None, None)
    with pytest.raises(Exception) as info:
        d.s.exit_initialization_mode()
    assert str(info.value) == f"initialisation failed: step_size = {h!r} is outside its range [1e-06, 1000.0]"


def test_slave_state_restores_buffer_counter_and_origin():
    a = dl(t0=1.0, steps_1=3, steps_2=1)
    drive(a, [[1.0 + k, -1.0 - k] for k in range(4)], t0=1.0)
    state = a.s._get_fmu_state()
    after = drive(a, [[50.0 + k, 60.0 + k] for k in range(4)], t0=1.4)
    b = Driver(DL.DPDelayLine).init(0.0, step_size=H, steps_1=3, steps_2=1)
    b.s._set_fmu_state(state)
    assert drive(b, [[50.0 + k, 60.0 + k] for k in range(4)], t0=1.4) == after
    assert after[0] == [2.0, -4.0] and after[3] == [50.0, 62.0]
    # a state whose buffer does not fit its own steps (corrupt) is refused, naming both shapes
    c = Driver(DL.DPDelayLine).init(0.0, step_size=H)
    with pytest.raises(Exception) as info:
        c.s._set_fmu_state({**state, "steps_1": 5})
    assert str(info.value) == ("cannot restore the FMU state: restored buffer has shape (3, 6), steps need "
                               "(5, 6)")


def test_slave_declares_no_feedthrough_and_no_initial_dependencies():
    d = dl()
    assert DL.DPDelayLine.initial_dependencies == ()
    assert d.s.feedthrough == () or not d.s.feedthrough
    assert "hold_outputs" not in d.vr                 # only feedthrough slaves have it
    assert DL.DPDelayLine.internal_state == ("_buffer", "_k", "_t0")


def test_slave_variables_as_declared():
    """Causalities, starts and descriptions of the model description (what a host reads)."""
    d = Driver(DL.DPDelayLine)                       # nothing set: the FMU's own defaults
    var = {v.name: v for v in d.s.vars.values()}
    assert d.s.step_size == 0.1 and d.s._units["step_size"] == "s"
    for i in range(1, 7):
        assert var[f"in_{i}"].causality.name == "input" and getattr(d.s, f"in_{i}") == 0.0
        assert var[f"out_{i}"].causality.name == "output"
        assert getattr(d.s, f"steps_{i}") == 1 and getattr(d.s, f"skip_{i}") == 0
        assert var[f"steps_{i}"].description == (f"Delay of channel {i} in steps of step_size (>= 1; delay "
                                                f"T_{i} = steps_{i} * step_size)")
        assert var[f"skip_{i}"].description == (f"Channel {i} takes its input as 0 at the first skip_{i} grid "
                                               f"points (0: none; the export sets 1 where the engine's t0 "
                                               f"value would arrive one step early)")
    assert not {"in_0", "out_0", "steps_0", "skip_0", "steps_7", "skip_7", "in_7"} & set(var)
    assert var["step_size"].description == ("Communication step size h the delay is counted in; a doStep must "
                                            "end on the grid t0 + k h (to rounding)")
    assert DL.DPDelayLine.description == ("Exact transport delay of signals at a fixed step: out_i(t_k) = "
                                          "in_i(t_(k - steps_i)), 0 before; steps_i >= 1, no direct feedthrough")


def test_slave_state_before_initialisation_is_the_empty_line():
    from fmus.common.fmu_base import _decode
    state = Driver(DL.DPDelayLine).s._get_fmu_state()
    buffer = _decode(state["_buffer"])
    assert buffer.shape == (1, 6) and not buffer.any()
    assert state["_k"] == 0 and _decode(state["_t0"]) == 0.0 and type(_decode(state["_t0"])) is float


def test_slave_unset_inputs_are_delayed_as_zero():
    d = dl(steps_1=1)
    assert d.step(0.0, H) and d.get("out_1") == [0.0]


def test_slave_grid_tolerance_is_inclusive():
    """A step ending exactly GRID_TOL (1e-6) of a step past the point the FMU is at is on it."""
    d = Driver(DL.DPDelayLine).init(0.0, step_size=1.0, steps_1=1)
    d.set(in_1=5.0)
    assert d.step(0.0, 1e-6) and d.s._k == 0         # (0 + 1e-6) / 1.0 - 0 == 1e-6 exactly
    assert not d.step(1e-6, 1.5e-6)                   # ends 2.5e-6 past it: off the grid
    assert "not on the delay line's grid" in messages(d)[-1]


def test_slave_off_grid_message_counts_from_the_current_point():
    d = dl(steps_1=1)
    drive(d, [[1.0], [2.0]])
    assert not d.step(2 * H, 0.15)
    assert "ends 1.5 steps of step_size 0.1 s on" in messages(d)[-1]
