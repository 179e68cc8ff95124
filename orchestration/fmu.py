"""A thin layer over FMPy's FMU2Slave: one place that checks every FMI status.

Every FMI call goes through :meth:`Slave._call`, which turns FMPy's FMICallException into an
:class:`FMUError` naming the component, the call and the FMU's last log messages.
"""

from collections import deque
from ctypes import byref
import hashlib
import shutil

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy import calloc, free

from .errors import FMUError, SystemFileError

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]

# FMPy's native logger proxy (it formats the printf-style varargs) serves one Python logger per
# process, so every instance shares one callback struct and messages are routed by instance name.
_LOGS = {}
_CALLBACKS = None


def _route_log(component, instance, status, category, message):
    log = _LOGS.get(instance.decode("utf-8", "replace") if instance else "")
    if log is not None:
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        text = " ".join(message.decode("utf-8", "replace").split())   # one line per message
        log.append(f"[{label}] {text}")


def _callbacks():
    global _CALLBACKS
    if _CALLBACKS is None:
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_route_log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        from fmpy.logging import addLoggerProxy
        addLoggerProxy(byref(cb))
        _CALLBACKS = cb
    return _CALLBACKS


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class Slave:
    """One FMU instance of a system, known only through FMI.

    Parameters
    ----------
    name : str
        Instance name in the system (``vessel``, ``environment``, ``controller``).
    path : str or Path
        The .fmu file.
    """

    def __init__(self, name, path):
        self.name = name
        self.path = str(path)
        try:
            self.md = read_model_description(self.path, validate=False)
        except Exception as exc:
            raise SystemFileError(f"component {name}: cannot read FMU {self.path}: {exc}") from None
        if self.md.coSimulation is None:
            raise SystemFileError(f"component {name}: {self.path} is not a co-simulation FMU")
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.log = deque(maxlen=20)
        self._unzipdir = None
        self._fmu = None
        self._instantiated = False
        self._fatal = False

    # ---- model description queries -----------------------------------------------------------
    def variable(self, var, where):
        try:
            return self.variables[var]
        except KeyError:
            raise SystemFileError(f"{where}: {self.name} ({self.path}) has no variable {var!r}") from None

    @property
    def outputs(self):
        return [v.name for v in self.md.modelVariables if v.causality == "output"]

    @property
    def feedthrough(self):
        """True if some output depends directly on an input (ModelStructure, FMI 2.0 3.2.2)."""
        for unknown in self.md.outputs:
            if unknown.dependencies is None or unknown.dependencies:
                return True
        return False

    def vrs(self, names):
        return [self.variables[n].valueReference for n in names]

    # ---- FMI calls ---------------------------------------------------------------------------
    def _call(self, function, *args, **kwargs):
        try:
            return getattr(self._fmu, function)(*args, **kwargs)
        except FMICallException as exc:
            if exc.status >= 4:
                # fmi2Fatal (FMI 2.0, 2.1.3): no further call to this instance, not even
                # fmi2Terminate or fmi2FreeInstance. With pythonfmu 0.7.0 such calls corrupt the
                # shared interpreter (a later segfault in another FMU or in the garbage collector).
                self._fatal = True
            detail = f"; FMU log: {' | '.join(self.log)}" if self.log else ""
            raise FMUError(f"FMU {self.name} ({self.path}): {exc}{detail}") from None

    def instantiate(self, logging_on=False):
        self._unzipdir = extract(self.path)
        _LOGS[self.name] = self.log
        self._fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._unzipdir,
                              modelIdentifier=self.md.coSimulation.modelIdentifier,
                              instanceName=self.name)
        try:
            self._fmu.instantiate(callbacks=_callbacks(), loggingOn=logging_on)
        except Exception as exc:
            raise FMUError(f"FMU {self.name} ({self.path}): instantiate failed: {exc}") from None
        self._instantiated = True

    def set_start(self, start, where):
        """Apply start values by name, each converted to the variable's type."""
        for var, value in start.items():
            v = self.variable(var, where)
            if v.causality not in ("parameter", "input") and v.initial not in ("exact", "approx"):
                raise SystemFileError(f"{where}: {self.name}.{var} has causality '{v.causality}' and takes no start value")
            try:
                if v.type == "Real":
                    self._call("setReal", [v.valueReference], [float(value)])
                elif v.type == "Integer" or v.type == "Enumeration":
                    self._call("setInteger", [v.valueReference], [int(value)])
                elif v.type == "Boolean":
                    self._call("setBoolean", [v.valueReference], [_as_bool(value)])
                elif v.type == "String":
                    self._call("setString", [v.valueReference], [str(value)])
            except (TypeError, ValueError):
                raise SystemFileError(f"{where}: {self.name}.{var} is {v.type}, got {value!r}") from None

    def initialize(self, start_time, stop_time):
        self._call("setupExperiment", startTime=start_time, stopTime=stop_time)
        self._call("enterInitializationMode")
        self._call("exitInitializationMode")

    def get_real(self, vrs):
        return self._call("getReal", vrs)

    def set_real(self, vrs, values):
        self._call("setReal", vrs, values)

    def do_step(self, t, h):
        self._call("doStep", currentCommunicationPoint=t, communicationStepSize=h)

    def close(self):
        """Terminate and free on every path; never raises (called from finally blocks).

        An instance that returned fmi2Fatal is left alone (FMI 2.0 forbids any further call to it).
        """
        if self._fmu is not None and self._instantiated and not self._fatal:
            try:
                self._fmu.terminate()
            except Exception:
                pass
            try:
                self._fmu.freeInstance()
            except Exception:
                pass
        self._instantiated = False
        if self._unzipdir:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            self._unzipdir = None


def _as_bool(value):
    if isinstance(value, bool):
        return value
    if str(value).lower() in ("1", "true", "yes", "on"):
        return True
    if str(value).lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(value)
