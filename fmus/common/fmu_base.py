"""Shared pythonfmu base class of the four DP FMUs: the FMI bookkeeping, none of the physics.

It owns, once for every FMU (scipy.integrate-style: subclasses implement only their physics):

* variable registration with a unit and a description from one vocabulary (``dpcosim.variables``);
* the modelDescription that pythonfmu 0.7.0 leaves incomplete: UnitDefinitions, ``unit`` on every
  Real, ModelStructure Outputs with their direct-feedthrough dependencies, InitialUnknowns with
  theirs (every ``dependencies`` attribute explicit, empty where there are none);
* validation at the FMI boundary: non-finite Real inputs, non-positive steps and a current time
  that is not the FMU's own are refused with an error status and a log message;
* direct feedthrough: outputs are recomputed lazily from the inputs set at the communication point;
* lean getReal / setReal: the variables of a value-reference list are resolved once (a plan per
  list, cached) and read or written as attributes, with every check of pythonfmu's path kept; lists
  the plan does not cover (unknown references, other types, custom accessors) take pythonfmu's path;
* FMU state: getFMUstate / setFMUstate / serialisation save *all* internal state (integrators,
  theta, histories), not only the registered variables; restoring rebuilds what ``initialize()``
  derives from the parameters, so a state deserialised into another instance runs on exactly;
* pythonfmu 0.7.0 traps (SPEC section 8, docs/fmu-conformance.md):
  - an exception out of a callback is the only way to fail a setter, exitInitializationMode or a
    getter (the host sees fmi2Fatal), but pythonfmu then Py_DECREFs the slave instance, its class
    and its log queue once too often: the objects are freed while still in use and the process
    segfaults later (at garbage collection). Every FMI entry point is therefore guarded
    (``_entry_point``): an exception leaving it gives those three references back first, and
    doStep never raises (it refuses with False, fmi2Discard);
  - every message an exception carries to the host is '%'-escaped (pythonfmu hands it to the
    host's printf as the format);
  - messages logged while the instance is being constructed are held back until the first FMI
    call, because fmi2FreeInstance segfaults when messages are still queued;
  - fixed parameters refuse to be set after initialisation (pythonfmu would accept them silently).

Subclasses implement ``initialize()`` (after start values), ``compute_outputs()`` (from inputs and
state, at the communication point) and ``advance(t, h)`` (internal state over [t, t + h)).
``initialize()`` must be idempotent once initialised: it is called again after setFMUstate and must
then keep the (restored) internal state, rebuilding only what derives from the parameters.

This file is copied into each FMU under a package name of its own (see orchestration/build.py).
"""

import base64
import ctypes
import functools
import json
import math
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.enums import Fmi2Status
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial
from pythonfmu.variables import Integer, Real, String

from .dpcosim.variables import SIGNALS, UNITS


def _escape(msg):
    # pythonfmu passes log messages to the host as printf formats: a bare '%' is undefined behaviour.
    return str(msg).replace("%", "%%")


class FMUError(Exception):
    """An error raised to the host. pythonfmu 0.7.0 turns it into fmi2Fatal and logs its repr as a
    printf format, so the repr is '%'-escaped (a '%s' in, say, a String parameter would crash)."""

    def __repr__(self):
        return _escape(f"{type(self).__name__}({str(self)!r})")


# ---- surviving an exception through pythonfmu 0.7.0 -----------------------------------------------
try:
    _Py_IncRef = ctypes.pythonapi.Py_IncRef
    _Py_IncRef.argtypes = [ctypes.py_object]
    _Py_IncRef.restype = None
except (AttributeError, OSError):  # not CPython: nothing to compensate
    _Py_IncRef = None

#: methods pythonfmu 0.7.0 calls on the slave instance; an exception out of any of them makes its
#: handle_py_exception release pInstance_, pClass_ and pMessages_ (without forgetting them)
ENTRY_POINTS = ("setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
                "terminate", "get_real", "get_integer", "get_boolean", "get_string", "set_real",
                "set_integer", "set_boolean", "set_string", "_get_fmu_state", "_set_fmu_state")


def _entry_point(func):
    """Guard an FMI entry point: only the outermost call of a chain (a subclass's override calling
    super()) deals with an exception leaving to pythonfmu."""
    name = func.__name__

    @functools.wraps(func)
    def guarded(self, *args):
        depth = self.__dict__.get("_fmi_depth", 0)
        self.__dict__["_fmi_depth"] = depth + 1
        try:
            return func(self, *args)
        except Exception as exc:
            if depth:
                raise
            if name == "do_step":  # a doStep can refuse without raising
                self.log(f"{self.instance_name}: doStep failed: {exc}", Fmi2Status.error)
                return False
            if not isinstance(exc, FMUError):
                self.log(f"{self.instance_name}: {name} failed: {type(exc).__name__}: {exc}",
                         Fmi2Status.error)
            if _Py_IncRef is not None:  # give back what pythonfmu is about to release once too often
                for obj in (self, type(self), self.log_queue):
                    _Py_IncRef(obj)
            raise FMUError(str(exc)) from None
        finally:
            self.__dict__["_fmi_depth"] = depth

    guarded._fmi_entry_point = True
    return guarded


def _guard_entry_points(cls):
    for name in ENTRY_POINTS:
        func = cls.__dict__.get(name)
        if func is not None and not getattr(func, "_fmi_entry_point", False):
            setattr(cls, name, _entry_point(func))


def _encode(value):
    if isinstance(value, np.ndarray):
        return {"__ndarray__": base64.b64encode(np.ascontiguousarray(value).tobytes()).decode("ascii"),
                "dtype": value.dtype.str, "shape": list(value.shape)}
    if isinstance(value, float):
        return {"__float__": value.hex()}  # bit-exact, and legal for inf / nan
    return value


def _decode(value):
    if isinstance(value, dict) and "__ndarray__" in value:
        raw = base64.b64decode(value["__ndarray__"])
        return np.frombuffer(raw, dtype=np.dtype(value["dtype"])).reshape(value["shape"]).copy()
    if isinstance(value, dict) and "__float__" in value:
        return float.fromhex(value["__float__"])
    return value


class DPSlave(Fmi2Slave):
    """Base class of the DP FMUs. See the module docstring."""

    author = "DP co-simulation project"
    license = "MIT"
    #: names of attributes that are internal state, saved by getFMUstate (besides registered vars)
    internal_state = ()

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        _guard_entry_points(cls)  # a slave's own overrides are entry points too
        init = cls.__dict__.get("__init__")
        if init is not None:
            # Variables the base adds after the slave's own (their value references come last):
            # registered once, when the most-derived __init__ has run.
            @functools.wraps(init)
            def wrapped(self, *args, **kw):
                init(self, *args, **kw)
                if getattr(type(self).__init__, "_dp_class", None) is cls:
                    self._register_base_variables()
            wrapped._dp_class = cls
            cls.__init__ = wrapped

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        info = self._build_info()
        self.version = info.get("version", "dev")
        self.guid = info.get("guid", self.guid)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=600.0, step_size=0.1)
        self._units = {}
        self._bounds = {}   # name -> (min, max) declared in modelDescription.xml (None: unbounded)
        self._time = 0.0
        self._initialized = False
        self._outputs_valid = False
        self._output_values = {}
        self._held_logs = []  # logged during construction: released by the first FMI call
        self._get_plans = {}  # tuple of value references -> plan of get_real (see _plan_get)
        self._set_plans = {}  # tuple of value references -> plan of set_real (see _plan_set)

    def _register_base_variables(self):
        if self.feedthrough:
            self.integer_parameter(
                "hold_outputs", 0, "1: after doStep the outputs keep the values of the last communication "
                "point until an input is set (a sampled-data output: what a host that reads outputs right "
                "after doStep, as libcosim and ecos do, then receives is the value computed from the "
                "inputs of that point); 0: recomputed from the new state (FMI's default semantics)")

    def _build_info(self):
        try:
            return json.loads((Path(self.resources) / "build_info.json").read_text())
        except (TypeError, OSError, ValueError):
            return {}

    # ---- registration ---------------------------------------------------------------------
    def register_variable(self, var, nested=True):
        super().register_variable(var, nested)
        if hasattr(self, "_get_plans"):  # a plan made before this registration may be wrong now
            self._get_plans.clear()
            self._set_plans.clear()

    def real(self, name, causality, start=None, unit=None, description=None, variability=None,
             initial=None, min=None, max=None):
        """Register a Real with its unit; signals take unit and description from the vocabulary.

        ``min`` / ``max`` (inclusive, None = unbounded) go into modelDescription.xml and are checked
        by the FMU itself when it leaves initialisation (a foreign host need not check them)."""
        if name in SIGNALS:
            unit = unit or SIGNALS[name][0]
            description = description or SIGNALS[name][1]
        if unit is None or description is None:
            raise ValueError(f"variable {name!r} needs a unit and a description")
        if unit not in UNITS:
            raise ValueError(f"variable {name!r}: unit {unit!r} is not in dpcosim.variables.UNITS")
        if causality == Fmi2Causality.output:
            getter = lambda: self._output(name)
            getter._dp_output = True  # what _plan_get recognises (a name test breaks under wrappers)
            var = Real(name, causality=causality, description=description, getter=getter,
                       variability=Fmi2Variability.continuous)
        else:
            if start is not None:
                setattr(self, name, float(start))
            if causality == Fmi2Causality.parameter:
                variability = variability or Fmi2Variability.fixed
            else:
                variability = variability or Fmi2Variability.continuous
            var = Real(name, causality=causality, description=description, variability=variability,
                       initial=initial)
        self.register_variable(var)
        self._units[name] = unit
        self._declare_bounds(name, min, max)
        return var

    def _declare_bounds(self, name, lo, hi):
        if lo is not None and hi is not None and not lo <= hi:
            raise ValueError(f"variable {name!r}: min {lo!r} > max {hi!r}")
        if lo is not None or hi is not None:
            self._bounds[name] = (lo, hi)

    def _checked_initialize(self):
        """initialize() after check_bounds(): no parameter outside its declared range reaches the
        model (a value that sizes a buffer is bounded before anything is allocated)."""
        self.check_bounds()
        self.initialize()

    def check_bounds(self):
        """Raise ValueError naming the first variable whose value is outside its declared
        [min, max] (or not finite, for a bounded Real), with the value and the range."""
        for name, (lo, hi) in self._bounds.items():
            value = self
            for part in name.split("."):        # a structured name ("sub.k") is nested attributes
                value = getattr(value, part)
            bad = (isinstance(value, float) and not math.isfinite(value)) \
                or (lo is not None and value < lo) or (hi is not None and value > hi)
            if bad:
                lo_text = "-inf" if lo is None else repr(lo)
                hi_text = "inf" if hi is None else repr(hi)
                raise ValueError(f"{name} = {value!r} is outside its range [{lo_text}, {hi_text}]")

    def inputs(self, *names):
        for name in names:
            self.real(name, Fmi2Causality.input, start=0.0)

    def outputs(self, *names):
        for name in names:
            self.real(name, Fmi2Causality.output)

    def parameter(self, name, start, unit, description, min=None, max=None):
        return self.real(name, Fmi2Causality.parameter, start=start, unit=unit, description=description,
                         min=min, max=max)

    def string_parameter(self, name, start, description):
        setattr(self, name, start)
        self.register_variable(String(name, causality=Fmi2Causality.parameter, description=description,
                                      variability=Fmi2Variability.fixed))

    def integer_parameter(self, name, start, description, min=None, max=None):
        setattr(self, name, int(start))
        self.register_variable(Integer(name, causality=Fmi2Causality.parameter, description=description,
                                       variability=Fmi2Variability.fixed))
        self._declare_bounds(name, min, max)

    # ---- what subclasses implement ----------------------------------------------------------
    #: names of inputs each output depends on directly (direct feedthrough); default: none
    feedthrough = ()
    #: names of the inputs and parameters the outputs depend on at initialisation (InitialUnknowns);
    #: None: the feedthrough inputs and every parameter
    initial_dependencies = None

    def initialize(self):
        """Build parameters and initial state from the start values (called once, after them)."""

    def compute_outputs(self):
        """Return a dict {output name: value} at the current communication point."""
        raise NotImplementedError

    def advance(self, t, h):
        """Advance internal state from t to t + h with the inputs held (zero-order hold)."""
        raise NotImplementedError

    # ---- FMI life cycle ----------------------------------------------------------------------
    def _fail(self, what):
        """Log ``what`` with error status and raise it to the host (fmi2Fatal in pythonfmu 0.7.0)."""
        self._release_held_logs()
        self.log(f"{self.instance_name}: {what}", Fmi2Status.error)
        raise FMUError(what)

    def _release_held_logs(self):
        if self._held_logs is not None:
            self.log_queue.extend(self._held_logs)
            self._held_logs = None

    def setup_experiment(self, start_time, stop_time, tolerance):
        self._release_held_logs()
        self._time = float(start_time)

    def enter_initialization_mode(self):
        self._release_held_logs()

    def exit_initialization_mode(self):
        self._release_held_logs()
        try:
            self._checked_initialize()
        except Exception as exc:  # a bad start value: tell the host which, then fail the call
            self._fail(f"initialisation failed: {exc}")
        self._initialized = True
        self._outputs_valid = False

    def _output(self, name):
        if not self._outputs_valid:
            try:
                if not self._initialized:
                    # Before initialisation, outputs are those of the start values (InitialUnknowns).
                    self._checked_initialize()
                self._output_values = self.compute_outputs()
            except Exception as exc:
                self._fail(f"cannot compute {name}: {exc}")
            self._outputs_valid = True
        return self._output_values[name]

    def _check_settable(self, vrs):
        self._release_held_logs()
        if self._initialized:
            for vr in vrs:
                var = self.vars[vr]
                if var.causality == Fmi2Causality.parameter and var.variability == Fmi2Variability.fixed:
                    self._fail(f"refused to set fixed parameter {var.name} after initialisation")

    # getReal / setReal plans. pythonfmu's path costs, per value, a dict lookup, an isinstance and
    # a lambda that calls getattr / setattr, plus our checks looking each variable up again. A plan
    # is made once per list of value references (the host sends the same lists at every step) and
    # only for variables accessed exactly as that path would: Reals with pythonfmu's own attribute
    # accessors on a plain name, or our outputs (getter _output). Anything else gets no plan
    # (False) and takes pythonfmu's path, with its errors. Our output getters carry a mark: their
    # __qualname__ changes when real() is wrapped (mutmut's trampolines do), pythonfmu's does not.
    _DEFAULT_ACCESSOR = "Fmi2Slave.register_variable.<locals>.<lambda>"

    def _plain(self, vr):
        var = self.vars.get(vr)
        if not isinstance(var, Real) or "." in var.name:
            return None
        return var

    def _plan_get(self, vrs):
        """(first output name or None, names, output flags or None if all are outputs), or False."""
        names, flags = [], []
        for vr in vrs:
            var = self._plain(vr)
            if var is None or var.getter is None:
                return False
            output = getattr(var.getter, "_dp_output", False) is True
            if not output and var.getter.__qualname__ != self._DEFAULT_ACCESSOR:
                return False
            names.append(var.name)
            flags.append(output)
        first = next((n for n, out in zip(names, flags) if out), None)
        return first, tuple(names), None if all(flags) else tuple(flags)

    def _plan_set(self, vrs):
        """(names, first fixed parameter name or None: then :meth:`_check_settable` applies) for
        set_real, or False."""
        names, fixed = [], None
        for vr in vrs:
            var = self._plain(vr)
            if var is None or var.setter is None or var.setter.__qualname__ != self._DEFAULT_ACCESSOR:
                return False
            if (fixed is None and var.causality == Fmi2Causality.parameter
                    and var.variability == Fmi2Variability.fixed):
                fixed = var.name
            names.append(var.name)
        return tuple(names), fixed

    def set_real(self, vrs, values):
        key = tuple(vrs)
        plan = self._set_plans.get(key)
        if plan is None:
            plan = self._set_plans[key] = self._plan_set(key)
        if plan is False:
            self._check_settable(vrs)
            for vr, value in zip(vrs, values):
                if not math.isfinite(value):
                    self._fail(f"refused non-finite value {value!r} for {self.vars[vr].name}")
            super().set_real(vrs, values)
            self._outputs_valid = False
            return
        # The same checks in the same order as the path above, nothing set unless all pass.
        names, fixed = plan
        if fixed is not None:           # a list with a fixed parameter (never a master's inputs)
            self._check_settable(vrs)
        elif self._held_logs is not None:
            self._release_held_logs()
        if not all(map(math.isfinite, values)):
            for name, value in zip(names, values):
                if not math.isfinite(value):
                    self._fail(f"refused non-finite value {value!r} for {name}")
        for name, value in zip(names, values):
            setattr(self, name, value)
        self._outputs_valid = False

    def set_boolean(self, vrs, values):
        self._check_settable(vrs)
        super().set_boolean(vrs, values)
        self._outputs_valid = False

    def get_real(self, vrs):
        key = tuple(vrs)
        plan = self._get_plans.get(key)
        if plan is None:
            plan = self._get_plans[key] = self._plan_get(key)
        if plan is False:
            return super().get_real(vrs)
        first_output, names, flags = plan
        if first_output is not None and not self._outputs_valid:
            self._output(first_output)  # recompute (or fail naming the first output asked for)
        values = self._output_values
        if flags is None:               # outputs only: what a master asks for at every step
            return [float(values[name]) for name in names]
        return [float(values[name]) if out else float(getattr(self, name)) for name, out in zip(names, flags)]

    def get_integer(self, vrs):
        return super().get_integer(vrs)

    def get_boolean(self, vrs):
        return super().get_boolean(vrs)

    def get_string(self, vrs):
        return super().get_string(vrs)

    def terminate(self):
        self._release_held_logs()

    def set_string(self, vrs, values):
        self._check_settable(vrs)
        super().set_string(vrs, values)
        self._outputs_valid = False

    def set_integer(self, vrs, values):
        self._check_settable(vrs)
        super().set_integer(vrs, values)
        self._outputs_valid = False

    def do_step(self, current_time, step_size):
        self._release_held_logs()
        if not self._initialized:
            self.log(f"{self.instance_name}: refused doStep before initialisation", Fmi2Status.error)
            return False
        if not math.isfinite(current_time):
            self.log(f"{self.instance_name}: refused doStep at t = {current_time!r}", Fmi2Status.error)
            return False
        if not (step_size > 0 and math.isfinite(step_size)):
            self.log(f"{self.instance_name}: refused step size {step_size!r} (must be > 0)",
                     Fmi2Status.error)
            return False
        if abs(current_time - self._time) > 1e-9 * max(1.0, abs(self._time)):
            self.log(f"{self.instance_name}: refused doStep at t = {current_time!r}: the FMU is at "
                     f"t = {self._time!r}", Fmi2Status.error)
            return False
        hold = bool(getattr(self, "hold_outputs", 0))
        try:
            if hold:   # what is held: the outputs of this point (valid ones may be held from the last)
                self._output_values = self.compute_outputs()
            self.advance(self._time, step_size)
        except Exception as exc:
            self.log(f"{self.instance_name}: doStep failed at t = {current_time!r}: {exc}",
                     Fmi2Status.error)
            return False
        self._time = current_time + step_size
        self._outputs_valid = hold    # held outputs stay valid until an input is set
        return True

    def log(self, msg, status=Fmi2Status.ok, category=None, debug=None):
        super().log(_escape(msg), status, category)
        if getattr(self, "_held_logs", None) is not None:  # still constructing: hold it back
            self._held_logs.append(self.log_queue.pop())

    # ---- FMU state ---------------------------------------------------------------------------
    def _get_fmu_state(self):
        state = {name: _encode(np.array(getattr(self, name)) if isinstance(getattr(self, name), np.ndarray)
                               else getattr(self, name))
                 for name in ("_time", "_initialized") + tuple(self.internal_state)}
        if getattr(self, "hold_outputs", 0) and self._outputs_valid:   # held outputs are state too
            state["__held__"] = {k: float(v).hex() for k, v in self._output_values.items()}
        for var in self.vars.values():
            if var.causality != Fmi2Causality.output:
                state[var.name] = _encode(var.getter())
        return state

    def _set_fmu_state(self, state):
        by_name = {v.name: v for v in self.vars.values()}
        if not isinstance(state, dict) or "__invalid__" in state:
            self._fail(f"refused FMU state: {state.get('__invalid__') if isinstance(state, dict) else state!r}")
        held = state.get("__held__")
        try:
            for name, value in state.items():
                if name == "__held__":
                    continue
                value = _decode(value)
                if name in by_name:
                    by_name[name].setter(value)
                else:
                    setattr(self, name, value.copy() if isinstance(value, np.ndarray) else value)
            if self._initialized:
                # Rebuild what initialize() derives from the restored parameters (self._params):
                # the state may come from another instance with other start values.
                self._checked_initialize()
        except Exception as exc:
            self._fail(f"cannot restore the FMU state: {exc}")
        self._outputs_valid = False
        if held is not None:
            self._output_values = {k: float.fromhex(v) for k, v in held.items()}
            self._outputs_valid = True

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state):
        # Called on the class, where an exception cannot be survived (see _entry_point): bytes that
        # are not a state of ours become a state that _set_fmu_state refuses.
        try:
            decoded = json.loads(state.decode("utf-8"))
            if isinstance(decoded, dict):
                return decoded
        except Exception:
            pass
        return {"__invalid__": "the bytes are not a serialised state of this FMU"}

    # ---- modelDescription ---------------------------------------------------------------------
    def to_xml(self, model_options=dict()):
        root = super().to_xml(model_options)
        # UnitDefinitions go right after CoSimulation (FMI 2.0 schema order).
        children = list(root)
        cs_index = [c.tag for c in children].index("CoSimulation")
        unit_defs = Element("UnitDefinitions")
        for unit in sorted(set(self._units.values())):
            u = SubElement(unit_defs, "Unit", name=unit)
            exps = dict(UNITS[unit])
            factor = exps.pop("factor", None)
            attrs = {k: str(v) for k, v in exps.items()}
            if factor is not None:
                attrs["factor"] = repr(factor)
            SubElement(u, "BaseUnit", attrs)
            if unit == "rad":
                SubElement(u, "DisplayUnit", name="deg", factor=repr(180.0 / math.pi))
        root.insert(cs_index + 1, unit_defs)

        index = {}
        for i, sv in enumerate(root.find("ModelVariables"), start=1):
            name = sv.get("name")
            index[name] = i
            real = sv.find("Real")
            if real is not None and name in self._units:
                real.set("unit", self._units[name])
            typed = real if real is not None else sv.find("Integer")
            if typed is not None and name in self._bounds:
                for attr, bound in zip(("min", "max"), self._bounds[name]):
                    if bound is not None:
                        typed.set(attr, repr(float(bound)) if real is not None else str(int(bound)))

        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        out_names = [v.name for v in self.vars.values() if v.causality == Fmi2Causality.output]
        # FMI 2.0 reads an Unknown without ``dependencies`` as "depends on every known", which a
        # strict host (OMSimulator) turns into an algebraic loop: every Unknown gets the attribute,
        # an empty list where it depends on nothing. Indices ordered by size (FMI 2.0, 2.2.8).
        ft = sorted(index[n] for n in self.feedthrough)
        if out_names:
            outs = SubElement(structure, "Outputs")
            for n in out_names:
                attrs = {"index": str(index[n]), "dependencies": " ".join(map(str, ft))}
                if ft:
                    attrs["dependenciesKind"] = " ".join("dependent" for _ in ft)
                SubElement(outs, "Unknown", attrs)
            # At initialisation the knowns are the inputs and the variables with initial="exact"
            # (parameters): an output depends on its feedthrough inputs and, unless the slave says
            # otherwise (``initial_dependencies``), on every parameter. No dependenciesKind: FMI
            # 2.0 allows only "dependent" there, which is what its absence means.
            if self.initial_dependencies is None:
                params = [v.name for v in self.vars.values() if v.causality == Fmi2Causality.parameter]
                init = sorted(set(ft) | {index[n] for n in params})
            else:
                init = sorted(index[n] for n in self.initial_dependencies)
            inits = SubElement(structure, "InitialUnknowns")
            for n in out_names:
                SubElement(inits, "Unknown", index=str(index[n]), dependencies=" ".join(map(str, init)))
        return root


_guard_entry_points(DPSlave)
