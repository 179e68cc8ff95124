"""Test FMU (issue 26): an FMU that asks to end the simulation, like the Modelica Reference FMU Stair.

``counter`` starts at 1 and goes up by 1 per step of length 1 s; ``time_s`` is the FMU's own time.
A step that would end past ``stop_at`` (9 s by default) is refused without an error message:
``do_step`` returns False, which pythonfmu 0.7.0 reports as fmi2Discard with
fmi2GetBooleanStatus(fmi2Terminated) = true and fmi2GetRealStatus(fmi2LastSuccessfulTime) = the
step's start, the FMI 2.0 way of asking the master to stop (section 4.2.3). The module name is
unique to this FMU.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class CosimStairStop(Fmi2Slave):
    author = "dpcosim tests"
    description = "counter + 1 per step; asks to terminate at stop_at (Stair of the Reference FMUs)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.counter, self.stop_at, self.time_s = 1, 9.0, 0.0
        self.register_variable(Integer("counter", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete))
        self.register_variable(Real("time_s", causality=Fmi2Causality.output))
        self.register_variable(Real("stop_at", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))

    def do_step(self, current_time, step_size):
        if current_time + step_size > self.stop_at + 1e-9 * max(1.0, self.stop_at):
            return False                       # terminate: no error message, the state unchanged
        self.counter += 1
        self.time_s = current_time + step_size
        return True
