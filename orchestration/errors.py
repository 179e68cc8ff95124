"""Exceptions of the co-simulation tooling: each a subclass of the builtin it refines."""


class CosimError(Exception):
    """Base of every error the master reports in one line (no traceback without --debug)."""


class SystemFileError(CosimError, ValueError):
    """A system file is unknown, malformed, or names a component, variable or value that is wrong."""


class FMUError(CosimError, RuntimeError):
    """An FMI call returned an error status (the message names the FMU, the call and its log)."""


class BuildError(CosimError, RuntimeError):
    """An FMU cannot be built as specified (the message names the file and what was found)."""


class DivergenceError(CosimError, ArithmeticError):
    """The co-simulation left its physical envelope (non-finite value or runaway position)."""


class Interrupted(CosimError):
    """The run was interrupted (SIGINT, Ctrl-C); ``t`` is the last communication point recorded
    (None: before the first). ``cosim.py`` exits 130 on it."""

    def __init__(self, message, t=None):
        super().__init__(message)
        self.t = t


class FMUTerminated(CosimError):
    """An FMU asked to end the simulation (fmi2DoStep returned fmi2Discard and
    fmi2GetBooleanStatus(fmi2Terminated) is true; FMI 3.0: terminateSimulation). Not a failure:
    the master ends the run at the communication point before that step, as FMPy's simulate_fmu
    does. ``t`` is that point, ``component`` the FMU's instance name."""

    def __init__(self, message, component, t):
        super().__init__(message)
        self.component, self.t = component, t
