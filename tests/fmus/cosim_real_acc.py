"""Test FMU (issue 17): Real variables only, so the master reads and sets it with getReal / setReal.

``y = k u`` (direct feedthrough) and an accumulator ``s``: ``s(t0) = s0``, ``s(t + h) = s(t) + h u(t)``
over each doStep (explicit Euler of ds/dt = u, exact for an input held over the step). ``u`` starts
at 0.0, ``k`` at 1.0, ``s0`` at 0.0. Two variables with a dot in their names (FMI 2.0 allows it):
input ``in.u`` and output ``out.y = 3 in.u``; output ``stop`` is the stop time the host gave to
fmi2SetupExperiment (-1 if none). Nothing is checked: a non-finite ``u`` or ``k`` passes through,
which is what the master's finite-value check is tested with. The module name is unique to this FMU.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class CosimRealAcc(Fmi2Slave):
    author = "dpcosim tests"
    description = "y = k u; s accumulates h u per step from s0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.k, self.s0, self.s = 0.0, 1.0, 0.0, 0.0
        self.u2, self.stop = 0.0, -1.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output, getter=lambda: self.k * self.u))
        self.register_variable(Real("s", causality=Fmi2Causality.output))
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("s0", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("in.u", causality=Fmi2Causality.input, getter=lambda: self.u2,
                                    setter=lambda v: setattr(self, "u2", v)), nested=False)
        self.register_variable(Real("out.y", causality=Fmi2Causality.output, getter=lambda: 3.0 * self.u2),
                               nested=False)
        self.register_variable(Real("stop", causality=Fmi2Causality.output, getter=lambda: self.stop))

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.stop = -1.0 if stop_time is None else float(stop_time)

    def exit_initialization_mode(self):
        self.s = self.s0

    def do_step(self, current_time, step_size):
        self.s = self.s + step_size * self.u
        return True
