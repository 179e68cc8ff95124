"""Systems as data: load and check a system file (TOML) of the catalogue in ``systems/``.

A system names its components (FMU + start values), its connections (``component.variable``,
scalar or element-wise lists, each element with its own delay in seconds) and its experiment::

    description = "one line shown by --list"
    [experiment]
    stop_time = 600.0
    step_size = 0.1
    [components.vessel]
    fmu = "vessel"                     # a built FMU of build/fmus, or a path to an .fmu
    start = { x0 = -10.0 }
    [connections.thrust]               # connections are named
    from = ["controller.tau_x", "controller.tau_y", "controller.tau_n"]
    to = ["vessel.tau_x", "vessel.tau_y", "vessel.tau_n"]
    delay = [15.0, 10.0, 12.0]         # s, per element; optional (absent = direct)

A DP system declares its DP variables (``systems/base/dp.toml``); the DP metrics, figures and
desired pose apply only to a system that has this table, whatever its components are called::

    [dp]
    pose = ["vessel.x", "vessel.y", "vessel.psi"]                   # eta [m, m, rad], recorded columns
    setpoint = ["controller.x_d", "controller.y_d", "controller.psi_d"]  # eta_d: start values, or numbers
    thrust_commanded = ["controller.tau_x", "controller.tau_y", "controller.tau_n"]   # optional
    thrust_delivered = ["vessel.tau_x", "vessel.tau_y", "vessel.tau_n"]               # optional

Any other system gets results.csv, metadata.json and a generic figure of its outputs.

``[output] variables = ["comp.var", ...]`` (optional, as FMPy's ``output=``) records only these
outputs or inputs (and ``time``); without it every output and every input of every component is
recorded.

``extends = "base/bcfaa.toml"`` (relative to the file; or a list, merged in order) reads base
systems first and merges this file over them table by table, so a variant states only what
differs (e.g. one connection's delay).
Files in ``systems/`` (not its subfolders) form the catalogue.

Everything is checked here, once, with the FMUs' model descriptions: errors name the file, the
field and the value. A delay that is not an integer multiple of the step size is refused (the
delay line is exact, never interpolated).
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
import tomllib

from .errors import SystemFileError

ROOT = Path(__file__).resolve().parent.parent
CATALOGUE = ROOT / "systems"
ALGORITHMS = ("jacobi", "gauss-seidel")
EXPERIMENT_DEFAULTS = {"start_time": 0.0, "stop_time": 600.0, "step_size": 0.1, "algorithm": "jacobi"}


@dataclass(frozen=True)
class Component:
    name: str
    fmu: str                      # catalogue FMU name or absolute path
    start: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """One element of a connection: ``source -> destination`` with a delay of ``delay`` [s]."""
    source: str                   # "component.variable"
    destination: str
    delay: float | None = None    # None: no delay element (not recorded separately)
    name: str = ""                # the connection's name in the system file


@dataclass(frozen=True)
class System:
    name: str
    path: Path
    description: str
    components: dict
    connections: tuple
    experiment: dict
    divergence: dict = field(default_factory=dict)    # "component.variable" -> |limit|
    notes: dict = field(default_factory=dict)         # free-form documentation fields
    dp: dict | None = None        # the [dp] table (DP variables), None for a system without it
    output: tuple | None = None   # the [output] selection of recorded columns, None: record all

    def delay_steps(self, connection, step_size=None):
        """Integer number of steps of a connection's delay at ``step_size`` (default: the system's)."""
        h = step_size or self.experiment["step_size"]
        return delay_steps(connection.delay or 0.0, h, f"{self.path}: connections.{connection.name} "
                           f"({connection.source} -> {connection.destination})")


def delay_steps(delay, step_size, where):
    """``delay / step_size`` as an integer, or SystemFileError if it is not a multiple."""
    if not (delay >= 0 and math.isfinite(delay)):
        raise SystemFileError(f"{where}: delay must be >= 0 s, got {delay!r}")
    n = round(delay / step_size)
    if abs(n * step_size - delay) > 1e-9 * max(1.0, delay):
        raise SystemFileError(f"{where}: delay {delay} s is not a multiple of the step size "
                              f"{step_size} s (delays are exact, not interpolated)")
    return int(n)


def resolve_path(name_or_path):
    """A catalogue name (``bcfaa_svd``) or a path to a ``.toml`` file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise SystemFileError(f"{p}: no such system file")
        return p
    candidate = CATALOGUE / f"{name_or_path}.toml"
    if not candidate.exists():
        known = ", ".join(catalogue_names()) or "none"
        raise SystemFileError(f"unknown system {name_or_path!r} (catalogue: {known})")
    return candidate


def catalogue_names():
    return sorted(p.stem for p in CATALOGUE.glob("*.toml"))


def _as_list(value, where):
    if isinstance(value, str):
        return [value]
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return value
    raise SystemFileError(f"{where}: expected a 'component.variable' string or a list of them, got {value!r}")


def _merge(base, over):
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _read(path, chain=()):
    if path in chain:
        raise SystemFileError(f"{path}: 'extends' loops back to itself")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SystemFileError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise SystemFileError(f"{path}: cannot read: {exc.strerror}") from None
    bases = data.pop("extends", [])
    if isinstance(bases, str):
        bases = [bases]
    if not isinstance(bases, list) or not all(isinstance(b, str) for b in bases):
        raise SystemFileError(f"{path}: field 'extends' must be a path or a list of paths, got {bases!r}")
    merged = {}
    for base in bases:                       # later bases override earlier ones, this file all
        base_path = (path.parent / base).resolve()
        if not base_path.exists():
            raise SystemFileError(f"{path}: extends {base!r}: no such file {base_path}")
        merged = _merge(merged, _read(base_path, chain + (path,)))
    return _merge(merged, data)


def load(name_or_path):
    """Read and check a system file into a :class:`System`."""
    path = resolve_path(name_or_path)
    data = _read(path.resolve())
    known = {"description", "experiment", "components", "connections", "divergence", "notes", "dp", "output"}
    for key in data:
        if key not in known:
            raise SystemFileError(f"{path}: unknown field {key!r} (known: {', '.join(sorted(known))})")
    if not isinstance(data.get("description"), str):
        raise SystemFileError(f"{path}: field 'description' (a one-line string) is missing")

    experiment = dict(EXPERIMENT_DEFAULTS)
    for key, value in data.get("experiment", {}).items():
        if key not in EXPERIMENT_DEFAULTS:
            raise SystemFileError(f"{path}: unknown field experiment.{key}")
        experiment[key] = value
    check_experiment(experiment, str(path))

    comps = data.get("components")
    if not isinstance(comps, dict) or not comps:
        raise SystemFileError(f"{path}: field 'components' is missing or empty")
    components = {}
    for name, spec in comps.items():
        where = f"{path}: components.{name}"
        if not isinstance(spec, dict) or not isinstance(spec.get("fmu"), str):
            raise SystemFileError(f"{where}.fmu (FMU name or path) is missing")
        extra = set(spec) - {"fmu", "start"}
        if extra:
            raise SystemFileError(f"{where}: unknown field(s) {sorted(extra)}")
        fmu = spec["fmu"]
        if fmu.endswith(".fmu") and not Path(fmu).is_absolute():
            fmu = str((path.parent / fmu).resolve())
        components[name] = Component(name, fmu, dict(spec.get("start", {})))

    connections = []
    conns = data.get("connections", {})
    if not isinstance(conns, dict):
        raise SystemFileError(f"{path}: 'connections' must be a table of named connections "
                              f"([connections.NAME] with from, to, delay)")
    for cname, spec in conns.items():
        where = f"{path}: connections.{cname}"
        if not isinstance(spec, dict) or "from" not in spec or "to" not in spec:
            raise SystemFileError(f"{where}: needs 'from' and 'to'")
        extra = set(spec) - {"from", "to", "delay"}
        if extra:
            raise SystemFileError(f"{where}: unknown field(s) {sorted(extra)}")
        src = _as_list(spec["from"], f"{where}.from")
        dst = _as_list(spec["to"], f"{where}.to")
        if len(src) != len(dst):
            raise SystemFileError(f"{where}: 'from' has {len(src)} elements, 'to' has {len(dst)}")
        delay = spec.get("delay")
        if delay is None:
            delays = [None] * len(src)
        elif isinstance(delay, (int, float)) and not isinstance(delay, bool):
            delays = [float(delay)] * len(src)
        elif isinstance(delay, list) and len(delay) == len(src) and all(
                isinstance(d, (int, float)) and not isinstance(d, bool) for d in delay):
            delays = [float(d) for d in delay]
        else:
            raise SystemFileError(f"{where}.delay: expected a number or a list of {len(src)} numbers [s], "
                                  f"got {delay!r}")
        for s, d, T in zip(src, dst, delays):
            for ref in (s, d):
                if ref.count(".") < 1 or ref.split(".", 1)[0] not in components:
                    raise SystemFileError(f"{where}: {ref!r} does not name a component of this system "
                                          f"({', '.join(components)}) as 'component.variable'")
            connections.append(Connection(s, d, T, cname))

    divergence = data.get("divergence", {})
    for ref, limit in divergence.items():
        if not isinstance(limit, (int, float)) or not limit > 0:
            raise SystemFileError(f"{path}: divergence.{ref}: limit must be a positive number, got {limit!r}")
    dp = _check_dp(data.get("dp"), path, components)
    output = _check_output(data.get("output"), path, components)
    system = System(path.stem, path, data["description"], components, tuple(connections), experiment,
                    dict(divergence), dict(data.get("notes", {})), dp, output)
    for c in system.connections:
        system.delay_steps(c)
    return system


DP_FIELDS = {"pose": True, "setpoint": False, "thrust_commanded": False, "thrust_delivered": False}


def _ref(value, where, components):
    if not isinstance(value, str) or "." not in value or value.split(".", 1)[0] not in components:
        raise SystemFileError(f"{where}: expected 'component.variable' of a component of this system "
                              f"({', '.join(components)}), got {value!r}")
    return value


def _check_dp(dp, path, components):
    """The [dp] table checked for form (the variables are checked against the FMUs by run.py)."""
    if dp is None:
        return None
    if not isinstance(dp, dict):
        raise SystemFileError(f"{path}: 'dp' must be a table ([dp] with pose, setpoint, thrust_*), got {dp!r}")
    extra = set(dp) - set(DP_FIELDS)
    if extra:
        raise SystemFileError(f"{path}: dp: unknown field(s) {sorted(extra)} (known: {', '.join(DP_FIELDS)})")
    out = {}
    for key, required in DP_FIELDS.items():
        where = f"{path}: dp.{key}"
        if key not in dp:
            if required:
                raise SystemFileError(f"{where} is missing (three 'component.variable': x, y, psi)")
            continue
        value = dp[key]
        if not isinstance(value, list) or len(value) != 3:
            raise SystemFileError(f"{where}: expected a list of three (x, y, psi / X, Y, N), got {value!r}")
        if key == "setpoint":
            out[key] = tuple(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool)
                             else _ref(v, where, components) for v in value)
        else:
            out[key] = tuple(_ref(v, where, components) for v in value)
    return out


def _check_output(output, path, components):
    if output is None:
        return None
    where = f"{path}: output"
    if not isinstance(output, dict) or set(output) != {"variables"}:
        raise SystemFileError(f"{where}: expected a table [output] with one field 'variables', got {output!r}")
    refs = output["variables"]
    if not isinstance(refs, list) or not refs:
        raise SystemFileError(f"{where}.variables: expected a non-empty list of 'component.variable', got {refs!r}")
    return tuple(_ref(r, f"{where}.variables", components) for r in refs)


def check_experiment(experiment, where):
    for key in ("start_time", "stop_time", "step_size"):
        value = experiment[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SystemFileError(f"{where}: experiment.{key} must be a number, got {value!r}")
    if not experiment["step_size"] > 0:
        raise SystemFileError(f"{where}: experiment.step_size must be > 0, got {experiment['step_size']!r}")
    if not experiment["stop_time"] > experiment["start_time"]:
        raise SystemFileError(f"{where}: experiment.stop_time ({experiment['stop_time']}) must be after "
                              f"start_time ({experiment['start_time']})")
    if experiment["algorithm"] not in ALGORITHMS:
        raise SystemFileError(f"{where}: experiment.algorithm must be one of {ALGORITHMS}, "
                              f"got {experiment['algorithm']!r}")


def with_overrides(system, stop_time=None, step_size=None, algorithm=None, start=None):
    """A copy of ``system`` with experiment fields and start values (``{'comp.var': value}``) replaced."""
    experiment = dict(system.experiment)
    for key, value in (("stop_time", stop_time), ("step_size", step_size), ("algorithm", algorithm)):
        if value is not None:
            experiment[key] = value
    check_experiment(experiment, "command line")
    components = dict(system.components)
    for ref, value in (start or {}).items():
        comp, _, var = ref.partition(".")
        if comp not in components or not var:
            raise SystemFileError(f"--set {ref}={value}: {comp!r} is not a component of system "
                                  f"{system.name} ({', '.join(components)})")
        c = components[comp]
        components[comp] = Component(c.name, c.fmu, {**c.start, var: value})
    new = System(system.name, system.path, system.description, components, system.connections,
                 experiment, system.divergence, system.notes, system.dp, system.output)
    for c in new.connections:
        new.delay_steps(c)
    return new
