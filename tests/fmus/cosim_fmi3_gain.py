"""Test FMU (issue 15), FMI 3.0 (built with pythonfmu3): ``y = k u`` (Float64, direct feedthrough)
and ``n`` (Int32) = the number of steps taken; ``k`` a fixed Float64 parameter (start 3). The
module name is unique to this FMU (pythonfmu runs every FMU of a process in one interpreter).
"""

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32


class CosimFmi3Gain(Fmi3Slave):
    author = "dpcosim tests"
    description = "FMI 3.0 gain y = k u and step counter n"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.u = 0.0
        self.k = 3.0
        self.n = 0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input))
        self.register_variable(Float64("k", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed))
        self.register_variable(Float64("y", causality=Fmi3Causality.output, getter=lambda: self.k * self.u))
        self.register_variable(Int32("n", causality=Fmi3Causality.output, variability=Fmi3Variability.discrete))

    def do_step(self, current_time, step_size):
        self.n += 1
        return True
