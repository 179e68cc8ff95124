"""Delay-line FMU: an exact per-element transport delay at a fixed communication step.

This is the connection delay of our master (orchestration/master.py, SPEC section 6) as a component,
for FMI hosts that have no connection delays (libcosim, ecos): ``orchestration/export.py`` inserts one
between the source and the destination of every delayed connection.

Channel i (``in_i`` -> ``out_i``, i = 1..CHANNELS) delays its input by ``steps_i`` >= 1 communication
steps of ``step_size`` seconds, i.e. by ``T_i = steps_i * step_size``. On the grid ``t_k = t0 + k h``::

    out_i(t_k) = in_i(t_{k - steps_i})    if k >= steps_i
               = 0                         otherwise (the connection's initial value)

where ``in_i(t_j)`` is the value the host set before the doStep from t_j (held over [t_j, t_j + h)).
Because ``steps_i >= 1``, the outputs at t_k depend only on inputs of earlier points: the FMU has no
direct feedthrough (ModelStructure declares no dependencies), so a host may read its outputs before it
sets its inputs, and it breaks no algebraic loop. A zero delay is not a delay line: the export connects
zero-delay elements directly. Channels a connection does not use stay at their defaults (0 in, 1 step).

The ring buffer (one column per channel, channel i using its first steps_i rows) and the step counter
are internal state saved by getFMUstate. The FMU refuses a doStep whose step size is not ``step_size``
(the delay is exact only at its own step) instead of silently re-timing the signal.
"""

import numpy as np
from pythonfmu import Fmi2Causality

from dp_delay_line_lib.fmu_base import DPSlave

CHANNELS = 6          # enough for a 6-element state vector; a thrust uses 3
MAX_STEPS = 1_000_000  # a sanity bound on the buffer (10^6 rows x 6 channels = 48 MB)


class DPDelayLine(DPSlave):
    description = (f"Exact transport delay of {CHANNELS} signals at a fixed step: out_i(t_k) = "
                   f"in_i(t_(k - steps_i)), 0 before; steps_i >= 1, no direct feedthrough")
    internal_state = ("_buffer", "_k")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for i in range(1, CHANNELS + 1):
            self.real(f"in_{i}", Fmi2Causality.input, start=0.0, unit="1",
                      description=f"Channel {i} input (any unit; the output carries the same unit)")
        for i in range(1, CHANNELS + 1):
            self.real(f"out_{i}", Fmi2Causality.output, unit="1",
                      description=f"Channel {i} output: in_{i} delayed by steps_{i} * step_size, 0 before")
        self.parameter("step_size", 0.1, "s", "Communication step size h the delay is counted in; "
                                              "doStep with another step size is refused")
        for i in range(1, CHANNELS + 1):
            self.integer_parameter(f"steps_{i}", 1, f"Delay of channel {i} in steps of step_size "
                                                    f"(>= 1; delay T_{i} = steps_{i} * step_size)")
        self._buffer = np.zeros((1, CHANNELS))
        self._k = 0

    def _steps(self):
        steps = [getattr(self, f"steps_{i}") for i in range(1, CHANNELS + 1)]
        for i, n in enumerate(steps, start=1):
            if not (isinstance(n, int) and 1 <= n <= MAX_STEPS):
                raise ValueError(f"steps_{i} = {n!r}: a delay line needs 1 <= steps <= {MAX_STEPS} "
                                 f"(a zero delay is a direct connection)")
        if not self.step_size > 0:
            raise ValueError(f"step_size = {self.step_size!r} s: must be > 0")
        return np.array(steps, dtype=int)

    def initialize(self):
        self._n = self._steps()
        rows = int(self._n.max())
        if not self._initialized:
            self._buffer = np.zeros((rows, CHANNELS))
            self._k = 0
        elif self._buffer.shape != (rows, CHANNELS):  # a restored state of another configuration
            raise ValueError(f"restored buffer has shape {self._buffer.shape}, steps need "
                             f"{(rows, CHANNELS)}")
        self._k = int(self._k)
        self._cols = np.arange(CHANNELS)

    def compute_outputs(self):
        values = self._buffer[self._k % self._n, self._cols]
        return {f"out_{i}": float(v) for i, v in enumerate(values, start=1)}

    def advance(self, t, h):
        if abs(h - self.step_size) > 1e-9 * self.step_size:
            raise ValueError(f"step size {h!r} s is not the delay line's step_size {self.step_size!r} s "
                             f"(the delay is exact only at its own step)")
        inputs = np.array([getattr(self, f"in_{i}") for i in range(1, CHANNELS + 1)], dtype=float)
        self._buffer[self._k % self._n, self._cols] = inputs
        self._k += 1
