"""Test FMU (issue 15): one input and one output of every FMI 2.0 type, direct feedthrough.

``r_out = 2 r_in``, ``i_out = i_in + 1``, ``b_out = not b_in``, ``s_out = s_in + "!"``,
``e_out = e_in`` (Integer; declared an Enumeration by the test fixture), computed from the inputs
held at the moment of the get, so the master's ordering decides what they show. Inputs start at
r 0.0, i 0, b False, s "", e 1. The module name is unique to this FMU.
"""

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String


class CosimTypesFeedthrough(Fmi2Slave):
    author = "dpcosim tests"
    description = "Feedthrough of Real, Integer, Boolean, String and Enumeration"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.r_in, self.i_in, self.b_in, self.s_in, self.e_in = 0.0, 0, False, "", 1
        inp, out = Fmi2Causality.input, Fmi2Causality.output
        disc = Fmi2Variability.discrete   # FMI 2.0: no continuous Integer/Boolean/String
        self.register_variable(Real("r_in", causality=inp))
        self.register_variable(Integer("i_in", causality=inp, variability=disc))
        self.register_variable(Boolean("b_in", causality=inp, variability=disc))
        self.register_variable(String("s_in", causality=inp, variability=disc))
        self.register_variable(Integer("e_in", causality=inp, variability=disc))
        self.register_variable(Real("r_out", causality=out, getter=lambda: 2.0 * self.r_in))
        self.register_variable(Integer("i_out", causality=out, variability=disc, getter=lambda: int(self.i_in) + 1))
        self.register_variable(Boolean("b_out", causality=out, variability=disc, getter=lambda: not self.b_in))
        self.register_variable(String("s_out", causality=out, variability=disc, getter=lambda: str(self.s_in) + "!"))
        self.register_variable(Integer("e_out", causality=out, variability=disc, getter=lambda: int(self.e_in)))

    def do_step(self, current_time, step_size):
        return True
