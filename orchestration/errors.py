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
