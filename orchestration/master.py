"""Fixed-step co-simulation master on FMPy, with exact per-element connection delays.

Timing contract (SPEC section 6), on the grid ``t_k = t0 + k h`` (computed from the integer k):

1. *Communication point t_k*: outputs of components without direct feedthrough (the vessel) are
   read; then, in dependency order, each feedthrough component (environment, controller) gets its
   inputs and gives its outputs at t_k. Every output read at t_k is pushed into the delay line of
   each connection it feeds; a destination receives the value pushed ``n = T / h`` points earlier
   (the connection's initial value 0 before that), so with T = 0 the vessel receives the command
   computed from the measurement at t_k. (Routes whose connections all have n = 0 keep no line:
   they pass the values of t_k straight on, which is what a line of n = 0 returns.)
2. *Step* [t_k, t_k + h): ``jacobi`` steps all components with the inputs of t_k.
   ``gauss-seidel`` steps them one after another (no-feedthrough components first, then the
   dependency order) and, before each step, refreshes the inputs of undelayed connections from
   components already at t_k + h. Delayed inputs are the same in both (their values are history).

Values of every FMI 2.0 type move (Real, Integer, Boolean, String; an Enumeration as an Integer):
a component whose connected variables are all Real is read and set with one raw getReal / setReal
(``fmu.RealPort``), any other with one raw typed call per type present (``fmu.TypedPort``); an
FMI 3.0 component with one FMPy call per FMI 3.0 type present (``fmu.FMI3Port``). A
delay line holds any type; before its first value it gives the destination's start value (the
system file's, else the model description's, else the type's zero: 0.0, 0, false, "").

Recorded columns (``Master.columns``, types in ``Master.column_types``): ``time``, every output of
every component, then every input of every component, component by component: first those fed by
a connection that declares a delay (the thrust as delivered, ``vessel.tau_x``: with the outputs,
the columns of the catalogue before issue 15, in the same order), then its other connected inputs,
then its unconnected ones (their start value, constant). An ``[output]`` selection of the system
file records only its columns.

One getReal and one setReal per FMU per step, in both orderings (Gauss-Seidel reuses the outputs it
read after a step and the inputs it set before it, where they are still those of t_k); value
references and the ctypes arrays of those calls resolved once (``fmu.RealPort``). Per step the master moves plain Python
floats between plans built at wiring: a few small numpy operations per route cost more than the
copying itself (docs/performance.md).
"""

from array import array
from dataclasses import dataclass
import math
import signal
import threading
import time

import numpy as np

from .errors import DivergenceError, FMUTerminated, Interrupted, SystemFileError
from .fmu import COLUMN, EXCHANGE, ZERO, RealPort, Slave, model_start


def _bits(values):
    """The exact bit pattern of a list of floats (== would take -0.0 for 0.0)."""
    return array("d", values).tobytes()


def _typed_key(values):
    """An exact identity of a list of mixed values (repr keeps -0.0 apart from 0.0, types apart)."""
    return repr([(type(v), v) for v in values])


class DelayLine:
    """Ring buffer delaying each element of a signal by its own integer number of steps.

    ``push(k, values)`` records the values at step k; ``read(k)`` returns, per element i, the value
    pushed at step ``k - n_i``, or ``initial`` (its element i, if a sequence) if ``k - n_i < 0``.
    O(1) per step. Floats are held in a float64 buffer; ``typed=True`` holds any Python value
    (Integer, Boolean, String elements) in an object buffer.
    """

    def __init__(self, steps, initial=0.0, typed=False):
        self.steps = np.asarray(steps, dtype=int)
        if np.any(self.steps < 0):
            raise ValueError(f"delay steps must be >= 0, got {self.steps}")
        self.length = int(self.steps.max(initial=0)) + 1
        n = len(self.steps)
        if typed:
            init = list(initial) if isinstance(initial, (list, tuple)) else [initial] * n
            self.initial = np.empty(n, dtype=object)
            self.initial[:] = init
            self.buffer = np.empty((self.length, n), dtype=object)
            self.buffer[:] = self.initial
            self.push = self._push_typed   # the float line's push stays as it was (no test per call)
        elif isinstance(initial, (list, tuple, np.ndarray)):
            self.initial = np.asarray(initial, dtype=float)
            self.buffer = np.tile(self.initial, (self.length, 1))
        else:
            self.initial = float(initial)
            self.buffer = np.full((self.length, n), self.initial)
        self._cols = np.arange(n)

    def push(self, k, values):
        self.buffer[k % self.length] = values

    def _push_typed(self, k, values):
        row = self.buffer[k % self.length]
        for i, v in enumerate(values):     # element by element: no numpy conversion of strings
            row[i] = v

    def read(self, k):
        lag = k - self.steps
        out = self.buffer[lag % self.length, self._cols]
        if k >= self.length - 1:   # every lag reached: no initial value to put in (the usual case)
            return out
        return np.where(lag >= 0, out, self.initial)


@dataclass
class _Route:
    """Connections from one source component to one destination component."""
    src: str
    dst: str
    src_index: np.ndarray    # positions in the source's output vector
    dst_index: np.ndarray    # positions in the destination's input vector
    line: DelayLine
    direct: bool             # True if any element has zero delay (a dependency at t_k)

    def __post_init__(self):
        # The per-step plan, as Python ints (indexing a list with numpy ints is slower).
        self.src_pos = tuple(int(i) for i in self.src_index)
        self.dst_pos = tuple(int(j) for j in self.dst_index)
        self.pairs = tuple(zip(self.src_pos, self.dst_pos))
        # A route without delay reads, at t_k, exactly what its source gave at t_k (DelayLine with
        # n = 0): it copies the source's outputs and keeps no history.
        self.undelayed = not self.line.steps.any()
        self.zero = tuple(bool(n == 0) for n in self.line.steps)


class Master:
    """Run a :class:`~orchestration.system.System` (already loaded and overridden).

    Parameters
    ----------
    system : System
    fmus : dict
        FMU name -> path, for components whose ``fmu`` is a catalogue name.
    """

    def __init__(self, system, fmus):
        self.system = system
        self.h = float(system.experiment["step_size"])
        self.t0 = float(system.experiment["start_time"])
        self.n_steps = int(round((system.experiment["stop_time"] - self.t0) / self.h))
        if abs(self.t0 + self.n_steps * self.h - system.experiment["stop_time"]) > 1e-9 * max(1, self.n_steps):
            raise SystemFileError(f"{system.path}: stop_time - start_time is not a multiple of step_size")
        self.algorithm = system.experiment["algorithm"]
        self.slaves = {}
        for name, comp in system.components.items():
            path = fmus.get(comp.fmu, comp.fmu)
            self.slaves[name] = Slave(name, path)
        self._wire()

    # ---- static checks and wiring --------------------------------------------------------------
    def _wire(self):
        where = f"{self.system.path}"
        inputs = {n: [] for n in self.slaves}        # connected inputs per component, in order
        outputs = {n: list(s.outputs) for n, s in self.slaves.items()}
        seen_dst = {}
        for c in self.system.connections:
            src, svar = c.source.split(".", 1)
            dst, dvar = c.destination.split(".", 1)
            tag = f"{where}: connections.{c.name} ({c.source} -> {c.destination})"
            sv = self.slaves[src].variable(svar, tag)
            dv = self.slaves[dst].variable(dvar, tag)
            if sv.causality != "output":
                raise SystemFileError(f"{tag}: {c.source} has causality '{sv.causality}', not an output")
            if dv.causality != "input":
                raise SystemFileError(f"{tag}: {c.destination} has causality '{dv.causality}', not an input")
            if EXCHANGE.get(sv.type) is None or EXCHANGE.get(dv.type) is None \
                    or EXCHANGE[sv.type] != EXCHANGE[dv.type]:
                raise SystemFileError(f"{tag}: a connection joins variables of one type "
                                      f"({c.source} is {sv.type}, {c.destination} is {dv.type}; "
                                      f"an Enumeration connects to an Integer or an Enumeration)")
            if c.destination in seen_dst:
                raise SystemFileError(f"{tag}: {c.destination} is already driven by {seen_dst[c.destination]}")
            seen_dst[c.destination] = c.source
            inputs[dst].append(dvar)
        # Each component's input vector (one setReal) puts the inputs fed by a connection that
        # declares a delay first: the vector is then also its block of recorded columns, in the
        # catalogue's order of before issue 15 (vessel.tau_x, tau_y, tau_n right after the outputs).
        self.recorded_inputs = {n: [] for n in self.slaves}
        for c in self.system.connections:
            if c.delay is not None:
                dst, dvar = c.destination.split(".", 1)
                self.recorded_inputs[dst].append(dvar)
        for n in self.slaves:
            inputs[n] = self.recorded_inputs[n] + [v for v in inputs[n] if v not in self.recorded_inputs[n]]
        self.inputs = inputs
        self.outputs = outputs
        # start values checked once, here, against the model descriptions (constants, min/max, type)
        self.start = {n: self.slaves[n].check_start(self.system.components[n].start,
                                                    f"{where}: components.{n}.start")
                      for n in self.slaves}
        # all-Real components: RealPort (raw getReal / setReal); any other: TypedPort
        self._out_vrs = {n: self.slaves[n].port(outputs[n]) for n in self.slaves}
        self._in_vrs = {n: self.slaves[n].port(inputs[n]) for n in self.slaves}
        self._typed_out = {n for n, p in self._out_vrs.items() if type(p) is not RealPort}
        self._typed_in = {n for n, p in self._in_vrs.items() if type(p) is not RealPort}
        # the Real outputs of a typed component (the finite-value check looks at those only)
        self._real_out = {n: self._out_vrs[n].real_pos for n in self._typed_out}

        grouped = {}
        for c in self.system.connections:
            src, svar = c.source.split(".", 1)
            dst, dvar = c.destination.split(".", 1)
            g = grouped.setdefault((src, dst), ([], [], []))
            g[0].append(outputs[src].index(svar))
            g[1].append(inputs[dst].index(dvar))
            g[2].append(self.system.delay_steps(c, self.h))
        self.routes = [_Route(s, d, np.array(si), np.array(di), self._line(d, di, n), bool(min(n) == 0))
                       for (s, d), (si, di, n) in grouped.items()]
        self._routes_from = {n: [r for r in self.routes if r.src == n] for n in self.slaves}
        self._routes_to = {n: [r for r in self.routes if r.dst == n] for n in self.slaves}
        # only delayed routes keep a history (undelayed ones copy the source's current outputs)
        self._lines_from = {n: [r for r in self._routes_from[n] if not r.undelayed] for n in self.slaves}

        # Dependency order at a communication point: feedthrough components after the sources of
        # their undelayed inputs; components without feedthrough break every loop.
        ft = [n for n in self.slaves if self.slaves[n].feedthrough]
        order, placed = [], set(n for n in self.slaves if n not in ft)
        remaining = list(ft)
        while remaining:
            ready = [n for n in remaining
                     if all(r.src in placed for r in self._routes_to[n] if r.direct)]
            if not ready:
                raise SystemFileError(f"{where}: algebraic loop through undelayed connections between "
                                      f"{', '.join(remaining)}")
            order.extend(ready)
            placed.update(ready)
            remaining = [n for n in remaining if n not in ready]
        self.no_feedthrough = [n for n in self.slaves if n not in ft]
        self.feedthrough_order = order
        # Gauss-Seidel steps in this order; after its step a component's outputs are read only if
        # a later one takes them undelayed (the earlier ones have stepped already), or if it has no
        # feedthrough (then they are its outputs at the next communication point as well).
        self._gs_order = self.no_feedthrough + self.feedthrough_order
        later = {n: set(self._gs_order[i + 1:]) for i, n in enumerate(self._gs_order)}
        self._gs_read_after = {n: (n not in ft) or any(r.direct and r.dst in later[n] for r in self._routes_from[n])
                               for n in self._gs_order}

        # Recorded columns: every output of every component, then every input of every component:
        # per component its input vector as set (the inputs of delayed connections first, see
        # above), then its unconnected inputs (constant: their start value).
        self.free_inputs = {n: [v.name for v in s.md.modelVariables if v.causality == "input" and v.name not in inputs[n]]
                            for n, s in self.slaves.items()}
        columns, types = ["time"], ["Real"]
        for n in self.slaves:
            columns += [f"{n}.{v}" for v in outputs[n]]
            types += [self._column_type(n, v) for v in outputs[n]]
        self._rec_plan = []      # (component, its unconnected inputs' values) per component with inputs
        for n in self.slaves:
            self.slaves[n].check_exchangeable(self.free_inputs[n], f"{where}: recorded inputs")
            names = inputs[n] + self.free_inputs[n]
            columns += [f"{n}.{v}" for v in names]
            types += [self._column_type(n, v) for v in names]
            if names:
                self._rec_plan.append((n, [self._initial(n, v) for v in self.free_inputs[n]]))
        # an [output] selection of the system file keeps only its columns, in its order
        self._select = None
        selection = getattr(self.system, "output", None)
        if selection:
            index = {c: i for i, c in enumerate(columns)}
            for ref in selection:
                if ref not in index:
                    raise SystemFileError(f"{where}: output.variables: {ref!r} is not an output or an input "
                                          f"of a component of the system")
            self._select = tuple([0] + [index[ref] for ref in selection])
            columns = ["time"] + list(selection)
            types = ["Real"] + [types[index[ref]] for ref in selection]
        self.columns = columns
        self.column_types = types

        # the all-Real DP systems keep the per-step path they had: no type test per call
        if not self._typed_out:
            self._read = self._read_real
        if not self._typed_in:
            self._set = self._set_real

        self._div = []
        for ref, limit in self.system.divergence.items():
            comp, _, var = ref.partition(".")
            if comp not in self.slaves or var not in outputs[comp]:
                raise SystemFileError(f"{where}: divergence.{ref}: not an output of the system")
            if EXCHANGE.get(self.slaves[comp].variables[var].type) != "Real":
                raise SystemFileError(f"{where}: divergence.{ref}: is {self.slaves[comp].variables[var].type}, "
                                      f"a limit applies to a Real output")
            self._div.append((comp, outputs[comp].index(var), float(limit), ref))

    def _column_type(self, comp, var):
        """The results type of ``comp.var`` (results.DTYPES): FMI 2.0's type names, 64-bit for the
        FMI 3.0 integers that need it (an FMI 3.0 Enumeration is an Int64)."""
        t = self.slaves[comp].variables[var].type
        return "Int64" if t == "Enumeration" and self.slaves[comp].fmi3 else COLUMN[t]

    def _initial(self, comp, var):
        """What input ``comp.var`` holds before anything is set: the system's start value, else
        the model description's, else the zero of its type."""
        if var in self.start[comp]:
            return self.start[comp][var]
        v = self.slaves[comp].variables[var]
        value = model_start(v)
        return ZERO[EXCHANGE[v.type]] if value is None else value

    def _line(self, dst, dst_index, steps):
        """The delay line of a route into ``dst``: per element, the destination's initial value."""
        names = [self.inputs[dst][j] for j in dst_index]
        initial = [self._initial(dst, v) for v in names]
        typed = any(EXCHANGE[self.slaves[dst].variables[v].type] != "Real" for v in names)
        if not typed and all(x == 0.0 and math.copysign(1.0, x) > 0 for x in initial):
            return DelayLine(steps)          # the usual case: a float line starting at +0.0
        return DelayLine(steps, initial, typed=typed)

    # ---- one communication point ---------------------------------------------------------------
    def _gather(self, name, k, current):
        """Input list of component ``name`` at step k; ``current`` maps name -> outputs at k.

        Every connected input is driven by exactly one route (``_wire``), so every element is set.
        The sources of undelayed elements are already in ``current`` (dependency order), and a
        delayed route's line has their values of t_k pushed, so the line reads them too.
        """
        u = [0.0] * len(self.inputs[name])
        for r in self._routes_to[name]:
            if r.undelayed:
                y = current[r.src]
                for i, j in r.pairs:
                    u[j] = y[i]
            else:
                for j, v in zip(r.dst_pos, r.line.read(k).tolist()):
                    u[j] = v
        return u

    def _read(self, name, k, current):
        if name in self._typed_out:
            return self._take(name, k, current, self.slaves[name].get_typed(self._out_vrs[name]))
        return self._take(name, k, current, self.slaves[name].get_real(self._out_vrs[name]))

    def _read_real(self, name, k, current):
        """:meth:`_read` of a system whose components are all-Real (bound at wiring: no type test)."""
        return self._take(name, k, current, self.slaves[name].get_real(self._out_vrs[name]))

    def _take(self, name, k, current, y):
        """Record ``y`` as the outputs of ``name`` at t_k and push them into its delay lines."""
        current[name] = y
        for r in self._lines_from[name]:
            r.line.push(k, [y[i] for i in r.src_pos])
        return y

    def _set(self, name, u):
        if len(u):
            if name in self._typed_in:
                self.slaves[name].set_typed(self._in_vrs[name], u)
            else:
                self.slaves[name].set_real(self._in_vrs[name], u)

    def _set_real(self, name, u):
        """:meth:`_set` of a system whose inputs are all Real (bound at wiring: no type test)."""
        if len(u):
            self.slaves[name].set_real(self._in_vrs[name], u)

    def _communicate(self, k):
        if self.algorithm != "jacobi":
            return self._communicate_gs(k)
        current, given = {}, {}
        for n in self.no_feedthrough:
            self._read(n, k, current)
        for n in self.feedthrough_order:
            given[n] = u = self._gather(n, k, current)
            self._set(n, u)
            self._read(n, k, current)
        for n in self.no_feedthrough:
            given[n] = u = self._gather(n, k, current)
            self._set(n, u)
        return current, given

    def _communicate_gs(self, k):
        """:meth:`_communicate` for Gauss-Seidel, reusing what the previous step already exchanged:
        an input list equal to the one the FMU holds is not set again, and outputs read after the
        step (:meth:`_step`) are not read again when they are still the FMU's outputs at t_k (no
        feedthrough, or the same inputs). The same values, so one setReal and one getReal per FMU
        per step."""
        current, given, post = {}, {}, self._post
        for n in self.no_feedthrough:
            y = post.pop(n, None)
            self._take(n, k, current, y) if y is not None else self._read(n, k, current)
        for n in self.feedthrough_order:
            given[n] = u = self._gather(n, k, current)
            y = post.pop(n, None)
            if self._hold(n, u):
                y = None        # new inputs: the outputs read after the step are not the ones of t_k
            self._take(n, k, current, y) if y is not None else self._read(n, k, current)
        for n in self.no_feedthrough:
            given[n] = u = self._gather(n, k, current)
            self._hold(n, u)
        return current, given

    def _hold(self, name, u):
        """Set ``u`` on ``name`` unless it holds exactly these values already; True if it set them."""
        bits = _typed_key(u) if name in self._typed_in else _bits(u)
        if self._held.get(name) == bits:
            return False
        self._set(name, u)
        self._held[name] = bits
        return True

    def _step(self, k, t, current):
        if self.algorithm == "jacobi":
            for n in self.slaves:
                self.slaves[n].do_step(t, self.h)
            return
        # Gauss-Seidel: components already at t + h feed the undelayed inputs of the next ones.
        fresh = {}
        for n in self._gs_order:
            if any(r.direct and r.src in fresh for r in self._routes_to[n]):
                u = [0.0] * len(self.inputs[n])
                for r in self._routes_to[n]:
                    src_now = fresh.get(r.src, current[r.src])
                    if r.undelayed:
                        for i, j in r.pairs:
                            u[j] = src_now[i]
                    else:
                        value = r.line.read(k).tolist()   # history (delayed elements) at step k
                        for e, (i, j) in enumerate(r.pairs):
                            u[j] = src_now[i] if r.zero[e] else value[e]
                self._hold(n, u)
            self.slaves[n].do_step(t, self.h)
            if self._gs_read_after[n]:
                slave, port = self.slaves[n], self._out_vrs[n]
                fresh[n] = self._post[n] = (slave.get_typed(port) if n in self._typed_out
                                            else slave.get_real(port))

    def _row(self, t, current, given):
        row = [t]
        for n in self.slaves:
            row += current[n]
        for n, free in self._rec_plan:
            row += given[n]            # every component is given its inputs at every point
            if free:
                row += free
        if self._select is not None:
            return [row[i] for i in self._select]
        return row

    def _check(self, t, current):
        for n, y in current.items():
            if n in self._typed_out:
                pos = self._real_out[n]
                if not all(math.isfinite(y[i]) for i in pos):
                    bad = [self.outputs[n][i] for i in pos if not math.isfinite(y[i])]
                    raise DivergenceError(f"diverged at t = {t:g} s: {n}.{bad[0]} is not finite")
            elif not all(map(math.isfinite, y)):
                bad = [self.outputs[n][i] for i, v in enumerate(y) if not math.isfinite(v)]
                raise DivergenceError(f"diverged at t = {t:g} s: {n}.{bad[0]} is not finite")
        for comp, i, limit, ref in self._div:
            value = current[comp][i]
            if abs(value) > limit:
                raise DivergenceError(f"diverged at t = {t:g} s: |{ref}| = {abs(value):.4g} exceeds "
                                      f"the system's divergence limit {limit:g}")

    # ---- the run ---------------------------------------------------------------------------------
    def run(self, sink, progress=None, logging_on=True):
        """Run the experiment, handing each communication-point row to ``sink(row)``.

        Terminates and frees every FMU on every path. Rows up to a failure have been handed to
        the sink when the exception propagates. ``self.timing`` holds the wall time of the setup
        (instantiate, start values, initialisation), of the first step (numba compiles the kernels
        there on a first run) and of the stepping loop [s] (benchmarks).

        An FMU that asks to end the simulation (:class:`FMUTerminated`) ends the run cleanly at the
        communication point before the step it refused (its row is recorded), as FMPy's
        simulate_fmu does: ``self.stopped`` is then that exception, else None.

        SIGINT (Ctrl-C), when the run is in the main thread: the signal only sets a flag, checked
        between communication points, so that no KeyboardInterrupt is ever raised inside an FMU's
        Python code (pythonfmu would report it as fmi2Fatal); the run then ends with
        :class:`Interrupted` after the FMUs are terminated and freed (also when the signal came
        during the last step or the close: the user asked to stop). The previous handler is
        restored on return.
        """
        t_stop = self.system.experiment["stop_time"]
        clock = time.perf_counter
        self.timing = {"setup_s": None, "first_step_s": None, "loop_s": None, "steps": 0}
        self.stopped = None
        interrupted = []
        installed, previous = False, None
        if threading.current_thread() is threading.main_thread():
            try:
                previous = signal.signal(signal.SIGINT, lambda signum, frame: interrupted.append(signum))
                installed = True
            except (ValueError, OSError, TypeError):
                pass
        last_t = None
        t_setup = clock()
        try:
            for name, slave in self.slaves.items():
                slave.instantiate(logging_on=logging_on)
                slave.set_start(self.start[name], f"{self.system.path}: components.{name}.start")
                if interrupted:
                    raise Interrupted("interrupted before the first communication point", None)
            for slave in self.slaves.values():
                slave.initialize(self.t0, t_stop)
            t_loop = clock()
            self.timing["setup_s"] = t_loop - t_setup
            self._post, self._held = {}, {}   # Gauss-Seidel: outputs read after a step, inputs held
            for k in range(self.n_steps + 1):
                t = self.t0 + k * self.h
                current, given = self._communicate(k)
                sink(self._row(t, current, given))
                last_t = t
                self._check(t, current)
                if k == self.n_steps:
                    break
                if interrupted:
                    raise Interrupted(f"interrupted at t = {t:g} s", t)
                try:
                    self._step(k, t, current)
                except FMUTerminated as exc:
                    self.stopped = exc
                    break
                if k == 0:
                    self.timing["first_step_s"] = clock() - t_loop
                self.timing["steps"] = k + 1
                if progress is not None:
                    progress(k + 1, self.n_steps)
            self.timing["loop_s"] = clock() - t_loop
        except KeyboardInterrupt:      # a SIGINT the flag did not catch (another handler, a thread)
            raise Interrupted("interrupted" + ("" if last_t is None else f" at t = {last_t:g} s"), last_t) from None
        finally:
            for slave in self.slaves.values():
                slave.close()
            if installed:
                signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)
        if interrupted:    # during the last step or the close: every row is there, but the user asked to stop
            raise Interrupted(f"interrupted at t = {last_t:g} s", last_t)
