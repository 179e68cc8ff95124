"""A thin layer over FMPy's FMU2Slave: one place that checks every FMI status.

Every FMI status goes through :meth:`Slave._check`, which turns a failed call into an
:class:`FMUError` naming the component, the call and the FMU's last log messages. The set-up calls
go through FMPy's methods (:meth:`Slave._call`, FMPy raises, ``_check`` reports); the three calls of
every step (getReal, setReal, doStep) are raw ctypes calls on value-reference and value arrays built
once per connection set (:class:`RealPort`): FMPy's methods build both arrays and a result list on
every call, which is most of their cost beyond the FMU's own (benchmarks/fmi_floor.py).
"""

from collections import deque
from ctypes import byref, c_double, c_int, c_size_t, c_void_p
import hashlib
import shutil

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Real, fmi2ValueReference)
from fmpy import calloc, free

from .errors import FMUError, SystemFileError

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
#: the worst status a call may return and still have done its job (FMPy raises above it too)
_WARNING = 1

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


class RealPort:
    """The value references of one getReal or setReal, with the ctypes arrays the call works on.

    Built once per connection set (``Slave.real_port``, at wiring); every step passes the same
    port, so no array is allocated per call. Iterates and measures like the list of references.

    Parameters
    ----------
    refs : sequence of int
        Value references, in the order of the values.
    """

    __slots__ = ("refs", "array", "size", "values")

    def __init__(self, refs):
        self.refs = tuple(int(r) for r in refs)
        n = len(self.refs)
        self.array = (fmi2ValueReference * n)(*self.refs)
        self.size = c_size_t(n)
        self.values = (fmi2Real * n)()   # getReal writes here, setReal reads from here

    def __len__(self):
        return len(self.refs)

    def __iter__(self):
        return iter(self.refs)

    def __repr__(self):
        return f"RealPort({list(self.refs)})"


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
        self._component = None
        self._raw = None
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

    def real_port(self, names):
        """A :class:`RealPort` on the Real variables ``names`` (for get_real / set_real)."""
        return RealPort(self.vrs(names))

    # ---- FMI calls ---------------------------------------------------------------------------
    def _check(self, function, status):
        """Raise the FMUError of an FMI call that returned ``status`` worse than fmi2Warning."""
        if status > _WARNING:
            if status >= 4:
                # fmi2Fatal (FMI 2.0, 2.1.3): no further call to this instance, not even
                # fmi2Terminate or fmi2FreeInstance. With pythonfmu 0.7.0 such calls corrupt the
                # shared interpreter (a later segfault in another FMU or in the garbage collector).
                self._fatal = True
            exc = FMICallException(function=function, status=status)  # FMPy's wording of the failure
            detail = f"; FMU log: {' | '.join(self.log)}" if self.log else ""
            raise FMUError(f"FMU {self.name} ({self.path}): {exc}{detail}") from None

    def _call(self, function, *args, **kwargs):
        try:
            return getattr(self._fmu, function)(*args, **kwargs)
        except FMICallException as exc:
            self._check(exc.function, exc.status)
            raise  # FMPy raises only above fmi2Warning, which _check has raised already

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
        # Our own function pointers for the per-step calls (dll[name] gives a fresh one: FMPy's,
        # with its argtypes, stay as they are). getReal / setReal get only ready ctypes objects of
        # the exact C types (pointer, arrays, size_t), so they need no argtypes conversion; doStep
        # takes Python floats, converted by its argtypes.
        dll = self._fmu.dll
        get_real, set_real, do_step = dll["fmi2GetReal"], dll["fmi2SetReal"], dll["fmi2DoStep"]
        for f in (get_real, set_real, do_step):
            f.restype = c_int
        do_step.argtypes = [c_void_p, c_double, c_double, c_int]
        self._component = c_void_p(self._fmu.component)
        self._raw = (get_real, set_real, do_step)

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
        """Values of the Real variables ``vrs`` (a :class:`RealPort`, or value references) as a new list."""
        port = vrs if type(vrs) is RealPort else RealPort(vrs)
        self._check("fmi2GetReal", self._raw[0](self._component, port.array, port.size, port.values))
        return port.values[:]

    def set_real(self, vrs, values):
        """Set the Real variables ``vrs`` (a :class:`RealPort`, or value references) to ``values``."""
        port = vrs if type(vrs) is RealPort else RealPort(vrs)
        port.values[:] = values
        self._check("fmi2SetReal", self._raw[1](self._component, port.array, port.size, port.values))

    def do_step(self, t, h):
        # noSetFMUStatePriorToCurrentPoint = fmi2True, as FMPy's doStep
        self._check("fmi2DoStep", self._raw[2](self._component, t, h, 1))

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
        self._component = self._raw = None   # the instance is gone: no raw call may reach it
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
