"""Test FMU (issue 15): a counter with one output of every FMI 2.0 type and no inputs.

After k steps: ``count = k + offset`` (Integer), ``even`` = count is even (Boolean),
``label = "n<count>"`` (String), ``ramp = gain * count`` (Real), ``mode = 1 + count mod 3``
(Integer here; the test fixture declares it an Enumeration in the model description).
``gain`` (Real, min 0, max 10 after the fixture's edit) and ``offset`` (Integer, min -5, max 5)
are fixed parameters, ``revision`` a constant. The module name is unique to this FMU (pythonfmu
runs every FMU of a process in one interpreter).
"""

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String


class CosimTypesCounter(Fmi2Slave):
    author = "dpcosim tests"
    description = "Counter with Real, Integer, Boolean, String and Enumeration outputs"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.steps = 0
        self.gain = 1.0
        self.offset = 0
        self.revision = 3.0
        out = Fmi2Causality.output
        disc = Fmi2Variability.discrete   # FMI 2.0: no continuous Integer/Boolean/String
        self.register_variable(Real("ramp", causality=out, getter=lambda: self.gain * self._count()))
        self.register_variable(Integer("count", causality=out, variability=disc, getter=self._count))
        self.register_variable(Boolean("even", causality=out, variability=disc, getter=lambda: self._count() % 2 == 0))
        self.register_variable(String("label", causality=out, variability=disc, getter=lambda: f"n{self._count()}"))
        self.register_variable(Integer("mode", causality=out, variability=disc, getter=lambda: 1 + self._count() % 3))
        self.register_variable(Real("gain", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Integer("offset", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Real("revision", causality=Fmi2Causality.local,
                                    variability=Fmi2Variability.constant))

    def _count(self):
        return self.steps + int(self.offset)

    def do_step(self, current_time, step_size):
        self.steps += 1
        return True
