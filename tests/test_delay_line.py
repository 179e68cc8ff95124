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
