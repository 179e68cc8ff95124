"""Delay-line FMU: an exact per-element transport delay at a fixed communication step.

This is the connection delay of our master (orchestration/master.py, SPEC section 6) as a component,
for FMI hosts that have no connection delays (libcosim, ecos): ``orchestration/export.py`` inserts one
between the source and the destination of every delayed connection.

Channel i (``in_i`` -> ``out_i``, i = 1..n) delays its input by ``steps_i`` >= 1 communication
steps of ``step_size`` seconds, i.e. by ``T_i = steps_i * step_size``. On the grid ``t_k = t0 + k h``::

    out_i(t_k) = in_i(t_{k - steps_i})    if k >= steps_i + skip_i
               = 0                         otherwise (the connection's initial value)

where ``in_i(t_j)`` is the value the host set before the doStep from t_j (held over [t_j, t_j + h)).
Because ``steps_i >= 1``, the outputs at t_k depend only on inputs of earlier points: the FMU has no
direct feedthrough (ModelStructure declares no dependencies), so a host may read its outputs before it
sets its inputs, and it breaks no algebraic loop. A zero delay is not a delay line: the export connects
zero-delay elements directly. Channels a connection does not use stay at their defaults (0 in, 1 step).

**Channels and units.** The channel count and each channel's unit are fixed when the FMU is built:
``resources/delay_line.json`` (``{"units": ["N", "N", "N.m"]}``, written by orchestration/build.py)
gives one channel per unit, so that ``in_i`` and ``out_i`` carry the unit of the signal they delay
(strict hosts check units on connections). Without that file (the catalogue's ``delay_line.fmu``)
there are CHANNELS channels of unit "1".

**Steps.** A doStep must end on the delay line's grid t0 + k h, to rounding: the end point t + dt is
taken as grid point k when it is within GRID_TOL * h of it. A step of one h moves one grid point; a
step of m h (a whole multiple) moves m points with the input held, exactly as m steps of h; a step
that ends on the point the FMU is already at (the ~1e-15 s remainder a host that accumulates time by
``t += h`` makes at the end of a run) changes nothing. Any other step is refused (fmi2Discard with
a message), instead of silently re-timing the signal.

The ring buffer (one column per channel, channel i using its first steps_i rows), the grid origin
and the step counter are internal state saved by getFMUstate.
"""

import json
from pathlib import Path

import numpy as np
from pythonfmu import Fmi2Causality

from dp_delay_line_lib.fmu_base import DPSlave

CHANNELS = 6          # channels of the generic build (no delay_line.json)
MAX_STEPS = 1_000_000  # a sanity bound on the buffer (10^6 rows x 6 channels = 48 MB)
STEP_RANGE = (1e-6, 1e3)  # step_size [s]
GRID_TOL = 1e-6        # a step's end within GRID_TOL * step_size of a grid point is on it
CONFIG = "delay_line.json"


def _channel_units(resources):
    """The units of the channels this build has: from ``resources/delay_line.json`` or generic."""
    try:
        units = json.loads((Path(resources) / CONFIG).read_text())["units"]
    except (TypeError, OSError, ValueError, KeyError):
        return ["1"] * CHANNELS
    return [str(u) for u in units]


class DPDelayLine(DPSlave):
    description = ("Exact transport delay of signals at a fixed step: out_i(t_k) = in_i(t_(k - steps_i)), "
                   "0 before; steps_i >= 1, no direct feedthrough")
    internal_state = ("_buffer", "_k", "_t0")
    initial_dependencies = ()   # the outputs start at 0, whatever the inputs and parameters

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._units_of = _channel_units(self.resources)
        self._channels = len(self._units_of)
        for i, unit in enumerate(self._units_of, start=1):
            self.real(f"in_{i}", Fmi2Causality.input, start=0.0, unit=unit,
                      description=f"Channel {i} input [{unit}]")
        for i, unit in enumerate(self._units_of, start=1):
            self.real(f"out_{i}", Fmi2Causality.output, unit=unit,
                      description=f"Channel {i} output [{unit}]: in_{i} delayed by steps_{i} * step_size, 0 before")
        self.parameter("step_size", 0.1, "s", "Communication step size h the delay is counted in; a doStep "
                                              "must end on the grid t0 + k h (to rounding)",
                       min=STEP_RANGE[0], max=STEP_RANGE[1])
        for i in range(1, self._channels + 1):
            self.integer_parameter(f"steps_{i}", 1, f"Delay of channel {i} in steps of step_size "
                                                    f"(>= 1; delay T_{i} = steps_{i} * step_size)",
                                   min=1, max=MAX_STEPS)
        for i in range(1, self._channels + 1):
            self.integer_parameter(f"skip_{i}", 0, f"Channel {i} takes its input as 0 at the first skip_{i} "
                                                   f"grid points (0: none; the export sets 1 where the "
                                                   f"engine's t0 value would arrive one step early)",
                                   min=0, max=MAX_STEPS)
        self._buffer = np.zeros((1, self._channels))
        self._k = 0
        self._t0 = 0.0

    def _steps(self):
        self._skip = np.array([int(getattr(self, f"skip_{i}")) for i in range(1, self._channels + 1)])
        # steps_i in [1, MAX_STEPS] and step_size > 0: their declared bounds (fmu_base.check_bounds,
        # before initialize; a zero delay is a direct connection, not a delay line)
        steps = [getattr(self, f"steps_{i}") for i in range(1, self._channels + 1)]
        return np.array(steps, dtype=int)

    def initialize(self):
        self._n = self._steps()
        rows = int(self._n.max())
        if not self._initialized:
            self._buffer = np.zeros((rows, self._channels))
            self._k = 0
            self._t0 = float(self._time)   # the grid starts at the experiment's start time
        elif self._buffer.shape != (rows, self._channels):  # a restored state of another configuration
            raise ValueError(f"restored buffer has shape {self._buffer.shape}, steps need "
                             f"{(rows, self._channels)}")
        self._k = int(self._k)
        self._cols = np.arange(self._channels)

    def compute_outputs(self):
        values = self._buffer[self._k % self._n, self._cols]
        return {f"out_{i}": float(v) for i, v in enumerate(values, start=1)}

    def advance(self, t, h):
        end = (t + h - self._t0) / self.step_size      # the step's end in grid steps
        k_end = round(end)
        if abs(end - k_end) > GRID_TOL or k_end < self._k:
            raise ValueError(f"step size {h!r} s from t = {t!r} s ends {end - self._k:.9g} steps of "
                             f"step_size {self.step_size!r} s on, not on the delay line's grid (a step "
                             f"must be a whole multiple of step_size, to {GRID_TOL:g} of a step)")
        inputs = np.array([getattr(self, f"in_{i}") for i in range(1, self._channels + 1)], dtype=float)
        for _ in range(k_end - self._k):   # the input is held over the step: m grid steps of it
            self._buffer[self._k % self._n, self._cols] = np.where(self._k < self._skip, 0.0, inputs)
            self._k += 1
