"""A thin layer over FMPy's FMU2Slave: one place that checks every FMI status.

Every FMI status goes through :meth:`Slave._check`, which turns a failed call into an
:class:`FMUError` naming the component, the call and the FMU's last log messages. The set-up calls
go through FMPy's methods (:meth:`Slave._call`, FMPy raises, ``_check`` reports); the three calls of
every step (getReal, setReal, doStep) are raw ctypes calls on value-reference and value arrays built
once per connection set (:class:`RealPort`): FMPy's methods build both arrays and a result list on
every call, which is most of their cost beyond the FMU's own (benchmarks/fmi_floor.py).

Components whose connected or recorded variables are not all Real get a :class:`TypedPort`
instead: one raw typed call per FMI type present (fmi2Get/SetReal, Integer, Boolean, String; an
Enumeration is exchanged as an Integer, FMI 2.0 section 2.2.7), on arrays built once as well. An
all-Real component keeps the RealPort path unchanged.

FMI 3.0 co-simulation FMUs run through FMPy's FMI 3 API (``fmpy.fmi3.FMU3Slave``): their values
go through FMPy's typed methods (getFloat64, getInt32, ..., one call per type present,
:class:`FMI3Port`), their scalar variables of the types Float32/64, Int8-64, UInt8-64, Boolean,
String and Enumeration. FMI 3.0 arrays, Binary and Clock variables, and FMI 1.0 FMUs, are refused
when the component is loaded or wired, naming the FMU, the variable and what it is
(:func:`fmi_version`).
"""

from collections import deque
from ctypes import byref, c_char_p, c_double, c_int, c_size_t, c_void_p
import hashlib
import math
import re
import shutil
import zipfile

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2Boolean, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Integer, fmi2Real, fmi2String,
                       fmi2ValueReference)
from fmpy import calloc, free

from .errors import FMUError, FMUTerminated, SystemFileError

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
#: the worst status a call may return and still have done its job (FMPy raises above it too)
_WARNING = 1
_DISCARD = 2
_FMI2_TERMINATED = 3     # fmi2StatusKind fmi2Terminated (fmi2Boolean)

# FMPy's native logger proxy (it formats the printf-style varargs) serves one Python logger per
# process, so every instance shares one callback struct and messages are routed by instance name.
_LOGS = {}
_CALLBACKS = None


class _Log(deque):
    """An FMU's last log messages, counting those of status fmi2Error or worse (``errors``)."""

    errors = 0

    def append(self, entry):
        if entry.startswith(("[ERROR]", "[FATAL]")):
            self.errors += 1
        super().append(entry)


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


#: FMI type of a variable -> the type its values are exchanged as (an Enumeration is an Integer);
#: FMI 3.0's floats are Real, its integers Integer, so FMI 2.0 and 3.0 variables connect
EXCHANGE = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean",
            "String": "String",
            "Float64": "Real", "Float32": "Real", "Int8": "Integer", "UInt8": "Integer", "Int16": "Integer",
            "UInt16": "Integer", "Int32": "Integer", "UInt32": "Integer", "Int64": "Integer",
            "UInt64": "Integer"}
#: FMI type -> the type of its results column (results.DTYPES): FMI 2.0's names, with 64-bit
#: columns for the FMI 3.0 integers that do not fit an int32
COLUMN = {"Real": "Real", "Integer": "Integer", "Enumeration": "Enumeration", "Boolean": "Boolean",
          "String": "String", "Float64": "Real", "Float32": "Real", "Int8": "Integer", "UInt8": "Integer",
          "Int16": "Integer", "UInt16": "Integer", "Int32": "Integer", "UInt32": "Int64", "Int64": "Int64",
          "UInt64": "UInt64"}
#: integer ranges of the FMI integer types (a start value outside is refused)
_INT_RANGE = {"Integer": (-2**31, 2**31 - 1), "Enumeration": (-2**63, 2**63 - 1),
              "Int8": (-2**7, 2**7 - 1), "UInt8": (0, 2**8 - 1), "Int16": (-2**15, 2**15 - 1),
              "UInt16": (0, 2**16 - 1), "Int32": (-2**31, 2**31 - 1), "UInt32": (0, 2**32 - 1),
              "Int64": (-2**63, 2**63 - 1), "UInt64": (0, 2**64 - 1)}
#: the value of each exchanged type when nothing else is known (a delay line before its first value)
ZERO = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}
_CTYPE = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean, "String": fmi2String}


class TypedPort:
    """Value references of variables of several FMI types, in one order, with their ctypes arrays.

    One group per exchanged type (Real, Integer, Boolean, String), each with the positions of its
    values in the port's value list and the arrays of one raw get/set call, built once.
    ``Slave.get_typed`` returns the values as Python float, int, bool and str.

    Parameters
    ----------
    refs : sequence of int
        Value references, in the order of the values.
    kinds : sequence of str
        The exchanged type of each (``EXCHANGE`` of the variable's FMI type).
    """

    __slots__ = ("refs", "kinds", "groups", "real_pos")

    def __init__(self, refs, kinds):
        self.refs = tuple(int(r) for r in refs)
        self.kinds = tuple(kinds)
        self.groups = []
        for kind in ("Real", "Integer", "Boolean", "String"):
            pos = tuple(i for i, k in enumerate(self.kinds) if k == kind)
            if pos:
                n = len(pos)
                self.groups.append((kind, pos, (fmi2ValueReference * n)(*(self.refs[i] for i in pos)),
                                    c_size_t(n), (_CTYPE[kind] * n)()))
        self.real_pos = tuple(i for i, k in enumerate(self.kinds) if k == "Real")

    def __len__(self):
        return len(self.refs)

    def __iter__(self):
        return iter(self.refs)

    def __repr__(self):
        return f"TypedPort({list(zip(self.refs, self.kinds))})"


class FMI3Port:
    """Value references of variables of an FMI 3.0 FMU, grouped by their FMI 3.0 type.

    Each group is one FMPy call (``get<Type>`` / ``set<Type>``, an Enumeration through Int64) with
    the positions of its values in the port's value list.
    """

    __slots__ = ("refs", "kinds", "groups", "real_pos")

    def __init__(self, refs, types):
        self.refs = tuple(int(r) for r in refs)
        calls = ["Int64" if t == "Enumeration" else t for t in types]
        self.kinds = tuple(EXCHANGE[t] for t in types)
        self.groups = []
        for call in dict.fromkeys(calls):
            pos = tuple(i for i, c in enumerate(calls) if c == call)
            self.groups.append((call, pos, [self.refs[i] for i in pos]))
        self.real_pos = tuple(i for i, k in enumerate(self.kinds) if k == "Real")

    def __len__(self):
        return len(self.refs)

    def __iter__(self):
        return iter(self.refs)


def fmi_version(path):
    """The ``fmiVersion`` attribute of an FMU's modelDescription.xml (read without FMPy), or None."""
    try:
        with zipfile.ZipFile(path) as z:
            head = z.read("modelDescription.xml")[:4096].decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile):
        return None
    m = re.search(r"<fmiModelDescription\b[^>]*?\bfmiVersion\s*=\s*[\"']([^\"']*)[\"']", head)
    return m.group(1) if m else None


def convert_start(variable, value):
    """A start value as the Python value of the variable's FMI type, or ValueError saying why.

    Real: a number (not a bool); Integer and Enumeration: an integer (a float with an integral
    value, as ``--set`` gives, is taken); Boolean: a bool, 0 / 1 or true / false; String: a string
    (``--set`` numbers keep their text, ``SetValue``). Then the FMI rules of the model description:
    no start value on a constant, none outside [min, max].
    """
    kind = variable.type
    if variable.variability == "constant":
        raise ValueError("is a constant (variability 'constant') and takes no start value")
    if kind in ("Float64", "Float32"):
        kind = "Real"
    if kind == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"is {variable.type}, got {value!r} (not a number)")
        out = float(value)
    elif kind in _INT_RANGE:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                isinstance(value, float) and not (math.isfinite(value) and value == int(value))):
            raise ValueError(f"is {kind}, got {value!r} (not an integer)")
        out = int(value)
        lo, hi = _INT_RANGE[kind]
        if not lo <= out <= hi:
            raise ValueError(f"is {kind}, got {value!r} (outside its range [{lo}, {hi}])")
    elif kind == "Boolean":
        try:
            out = _as_bool(value)
        except ValueError:
            raise ValueError(f"is Boolean, got {value!r} (not true / false / 1 / 0)") from None
    elif kind == "String":
        text = getattr(value, "text", value)
        if not isinstance(text, str):
            raise ValueError(f"is String, got {value!r} (not a string)")
        out = text
    else:
        raise ValueError(f"has type {kind}, which the master cannot set")
    if kind == "Real" or kind in _INT_RANGE:
        lo = _number(variable.min)
        hi = _number(variable.max)
        span = f"range [{'-inf' if lo is None else variable.min}, {'inf' if hi is None else variable.max}]"
        if (lo is not None or hi is not None) and out != out:     # NaN: outside any range
            raise ValueError(f"= {value!r} is not a number, outside its {span}")
        if lo is not None and out < lo:
            raise ValueError(f"= {value!r} is below its min {variable.min} (its {span})")
        if hi is not None and out > hi:
            raise ValueError(f"= {value!r} is above its max {variable.max} (its {span})")
    return out


def _number(text):
    try:
        return None if text is None else float(text)
    except ValueError:
        return None


def model_start(variable):
    """The model description's start value of a variable as a Python value of its type, or None."""
    start = variable.start
    if start is None:
        return None
    kind = EXCHANGE.get(variable.type)
    try:
        if kind == "Real":
            return float(start)
        if kind == "Integer":
            return int(start)
        if kind == "Boolean":
            return _as_bool(start)
        if kind == "String":
            return str(start)
    except ValueError:
        return None
    return None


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
        version = fmi_version(self.path)
        if version is not None and not (version.startswith("2.") or version.startswith("3.")):
            what = "FMI 1.0" if version.startswith("1.") else f"FMI {version}"
            raise SystemFileError(f"component {name}: {self.path} is an {what} FMU (fmiVersion=\"{version}\"); "
                                  f"this master runs FMI 2.0 and FMI 3.0 co-simulation FMUs only")
        self.fmi3 = version is not None and version.startswith("3.")
        try:
            self.md = read_model_description(self.path, validate=False)
        except Exception as exc:
            raise SystemFileError(f"component {name}: cannot read FMU {self.path}: {exc}") from None
        if self.md.coSimulation is None:
            raise SystemFileError(f"component {name}: {self.path} is not a co-simulation FMU"
                                  + (" (FMI 3.0: no <CoSimulation> element)" if self.fmi3 else ""))
        self._check_binary(version)
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.log = _Log(maxlen=20)
        self._unzipdir = None
        self._fmu = None
        self._component = None
        self._raw = None
        self._typed = None
        self._instantiated = False
        self._fatal = False
        self._logging = False

    def _check_binary(self, version):
        """SystemFileError unless the FMU holds a binary for this platform (FMPy would fail later,
        at instantiation, with a bare "Cannot find shared library")."""
        from fmpy import platform, platform_tuple, sharedLibraryExtension
        folder = platform_tuple if self.fmi3 else platform
        name = f"binaries/{folder}/{self.md.coSimulation.modelIdentifier}{sharedLibraryExtension}"
        try:
            with zipfile.ZipFile(self.path) as z:
                present = name in z.namelist()
        except (OSError, zipfile.BadZipFile) as exc:
            raise SystemFileError(f"component {self.name}: cannot read FMU {self.path}: {exc}") from None
        if not present:
            raise SystemFileError(f"component {self.name}: {self.path} (FMI {version or '?'}, fmiVersion="
                                  f"\"{version}\") has no binary for this platform ({name} is missing)")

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

    def kinds(self, names):
        """The exchanged type (Real, Integer, Boolean, String) of each variable of ``names``."""
        return [EXCHANGE[self.variables[n].type] for n in names]

    def check_exchangeable(self, names, where):
        """SystemFileError unless every variable of ``names`` is a scalar of a type the master moves."""
        for n in names:
            v = self.variables[n]
            if v.type not in EXCHANGE:
                raise SystemFileError(f"{where}: {self.name}.{n} ({self.path}) has type {v.type}, which the "
                                      f"master cannot exchange (scalar Real, Integer, Boolean, String, "
                                      f"Enumeration and their FMI 3.0 kinds only)")
            if getattr(v, "dimensions", None):
                raise SystemFileError(f"{where}: {self.name}.{n} ({self.path}) is an FMI 3.0 array; the "
                                      f"master exchanges scalar variables only")

    def port(self, names):
        """A :class:`RealPort` if every variable of ``names`` is an FMI 2.0 Real, else a
        :class:`TypedPort` (FMI 2.0) or an :class:`FMI3Port` (FMI 3.0)."""
        self.check_exchangeable(names, f"component {self.name}")
        if self.fmi3:
            return FMI3Port(self.vrs(names), [self.variables[n].type for n in names])
        kinds = self.kinds(names)
        if all(k == "Real" for k in kinds):
            return RealPort(self.vrs(names))
        return TypedPort(self.vrs(names), kinds)

    def check_start(self, start, where):
        """``start`` ({variable: value}) converted to the variables' types, or SystemFileError.

        Refuses unknown variables, variables that take no start value (causality and initial, FMI
        2.0 section 2.2.7), constants, values out of [min, max] and values of the wrong type,
        naming ``where`` (file and field), the variable and the value.

        A value given on the command line (it has an ``option`` attribute: ``cosim.py --set``)
        is named by the option and the user's text instead (``--set vessel.x0=abc: ...``), and a
        non-finite number is refused there (the FMUs would refuse it with fmi2Fatal).
        """
        out = {}
        for var, value in start.items():
            option = getattr(value, "option", None)
            here = f"--set {option}" if option else f"{where}.{var}"
            v = self.variable(var, f"--set {option}" if option else where)
            if v.variability == "constant":
                raise SystemFileError(f"{here}: {self.name}.{var} is a constant (variability "
                                      f"'constant') and takes no start value (got {value!r})")
            if v.causality not in ("parameter", "input") and v.initial not in ("exact", "approx"):
                raise SystemFileError(f"{here}: {self.name}.{var} has causality '{v.causality}' "
                                      f"and takes no start value (got {value!r})")
            try:
                out[var] = convert_start(v, value)
            except ValueError as exc:
                raise SystemFileError(f"{here}: {self.name}.{var} {exc}") from None
            if option and isinstance(out[var], float) and not math.isfinite(out[var]):
                raise SystemFileError(f"{here}: {self.name}.{var} is {v.type}, got {value!r} (not finite)")
        return out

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

    def _log3(self, env, status, category, message):
        """FMI 3.0 logger callback (fmi3LogMessageCallback): the message into this slave's log."""
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        self.log.append(f"[{label}] {' '.join(text.split())}")

    def _instantiate3(self, logging_on):
        from fmpy.fmi3 import FMU3Slave
        try:
            self._fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self._unzipdir,
                                  modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
            self._fmu.instantiate(loggingOn=logging_on, logMessage=self._log3)
        except Exception as exc:
            raise FMUError(f"FMU {self.name} ({self.path}): instantiate (FMI 3.0) failed: {exc}") from None
        self._instantiated = True

    def instantiate(self, logging_on=False):
        self._logging = bool(logging_on)
        self._unzipdir = extract(self.path)
        if self.fmi3:
            return self._instantiate3(logging_on)
        _LOGS[self.name] = self.log
        try:
            self._fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._unzipdir,
                                  modelIdentifier=self.md.coSimulation.modelIdentifier,
                                  instanceName=self.name)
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
        typed = {}
        for kind in ("Real", "Integer", "Boolean", "String"):
            get, put = dll[f"fmi2Get{kind}"], dll[f"fmi2Set{kind}"]
            get.restype = put.restype = c_int
            typed[kind] = (get, put)
        self._typed = typed

    def set_start(self, start, where):
        """Apply start values by name, each checked and converted to the variable's type (:meth:`check_start`)."""
        for var, value in self.check_start(start, where).items():
            v = self.variables[var]
            if self.fmi3:
                call = "setInt64" if v.type == "Enumeration" else f"set{v.type}"
            else:
                kind = EXCHANGE[v.type]
                call = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString"}[kind]
            self._call(call, [v.valueReference], [value])

    def initialize(self, start_time, stop_time):
        if self.fmi3:
            self._call("enterInitializationMode", startTime=start_time, stopTime=stop_time)
            self._call("exitInitializationMode")
            return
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

    def get_typed(self, port):
        """Values of the variables of a :class:`TypedPort` (or :class:`FMI3Port`) as a new list
        (float, int, bool, str)."""
        out = [None] * len(port.refs)
        if type(port) is FMI3Port:
            for call, pos, refs in port.groups:
                got = self._call(f"get{call}", refs)
                if call == "Boolean":
                    got = [bool(v) for v in got]
                for i, v in zip(pos, got):
                    out[i] = v
            return out
        comp = self._component
        for kind, pos, refs, size, values in port.groups:
            self._check(f"fmi2Get{kind}", self._typed[kind][0](comp, refs, size, values))
            if kind == "Boolean":
                got = [v != 0 for v in values]
            elif kind == "String":
                # the FMU owns the strings only until its next call: copy them now
                got = [b.decode("utf-8") if b is not None else "" for b in values]
            else:
                got = values[:]
            for i, v in zip(pos, got):
                out[i] = v
        return out

    def set_typed(self, port, values):
        """Set the variables of a :class:`TypedPort` (or :class:`FMI3Port`) to ``values`` (in the port's order)."""
        if type(port) is FMI3Port:
            for call, pos, refs in port.groups:
                self._call(f"set{call}", refs, [values[i] for i in pos])
            return
        comp = self._component
        for kind, pos, refs, size, array in port.groups:
            if kind == "Real":
                array[:] = [float(values[i]) for i in pos]
            elif kind == "Integer":
                array[:] = [int(values[i]) for i in pos]
            elif kind == "Boolean":
                array[:] = [1 if values[i] else 0 for i in pos]
            else:
                # a fresh array of the encoded texts, alive until the call returns (FMI copies them)
                array = (c_char_p * len(pos))(*(str(values[i]).encode("utf-8") for i in pos))
            self._check(f"fmi2Set{kind}", self._typed[kind][1](comp, refs, size, array))

    def do_step(self, t, h):
        if self.fmi3:
            _, terminate, early, last = self._call("doStep", t, h)
            if terminate:
                raise FMUTerminated(f"{self.name} asked to end the simulation at t = {t:g} s "
                                    f"(fmi3DoStep: terminateSimulation = true)", self.name, t)
            if early:
                raise FMUError(f"FMU {self.name} ({self.path}): fmi3DoStep at t = {t:g} s returned early at "
                               f"{last:g} s (the master does not allow early return)")
            return
        # noSetFMUStatePriorToCurrentPoint = fmi2True, as FMPy's doStep
        errors = self.log.errors
        status = self._raw[2](self._component, t, h, 1)
        # pythonfmu 0.7.0 reports fmi2Terminated = true after every discarded step, also one that
        # failed: a step that logged an fmi2Error message failed (the message says why), only a
        # quiet discard with fmi2Terminated is a request to end the simulation
        # (with logging off no message can tell them apart: every discard is then a failure)
        if status == _DISCARD and self._logging and self.log.errors == errors and self._terminated():
            raise FMUTerminated(f"{self.name} asked to end the simulation at t = {t:g} s (fmi2DoStep "
                                f"returned fmi2Discard, fmi2Terminated is true)", self.name, t)
        self._check("fmi2DoStep", status)

    def _terminated(self):
        """fmi2GetBooleanStatus(fmi2Terminated) after a discarded doStep (FMI 2.0, 4.2.3): the FMU
        wants the simulation to end. False when the FMU cannot say (the call fails)."""
        value = c_int(0)
        try:
            status = self._fmu.dll.fmi2GetBooleanStatus(self._component, _FMI2_TERMINATED, byref(value))
        except Exception:
            return False
        return status <= _WARNING and value.value != 0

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
        self._component = self._raw = self._typed = None   # the instance is gone: no raw call may reach it
        if self._unzipdir:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            self._unzipdir = None


def _as_bool(value):
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)) and value in (0, 1):
        return bool(value)
    if str(value).lower() in ("1", "true", "yes", "on"):
        return True
    if str(value).lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(value)
