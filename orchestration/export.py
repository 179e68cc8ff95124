"""Export a system to other FMI tools: ``python orchestration/export.py --system NAME --format ssp|osp --out DIR``.

* ``--format ssp``: ``DIR/NAME.ssp``, an SSP 1.0 package (zip) with ``SystemStructure.ssd``, the FMUs in
  ``resources/`` and the start values as inline parameter bindings (one parameter set,
  ``start_values``, per component), the step size as the OSP fixed-step annotation of the default
  experiment. libcosim loads it as it is; ecos applies parameter sets only by name
  (``--parameterSet start_values``).
* ``--format osp``: the folder ``DIR`` with ``OspSystemStructure.xml`` (OSP 0.1) and the FMUs, the start
  values as ``InitialValues``, for libcosim / cosim-cli.

Neither libcosim nor ecos has connection delays, so a delayed connection becomes a component: every
connection of the system file with elements of delay T > 0 gets a ``delay_line`` FMU
(``fmus/delay_line/``) named ``<connection>_delay`` between source and destination, channel i carrying
one element with ``steps_i = T / h`` (h: the system's step size; T must be a multiple of h, as for our
master) and the unit of that element's source (one delay-line build per unit set:
``delay_line_N_N_N.m.fmu`` for a thrust). Elements with zero delay, and connections without one,
connect directly. The delay line has no direct feedthrough, so it adds exactly T in any fixed-step
host. ``DIR/export.json`` (``resources/export.json`` in the .ssp) records the mapping.

**Timing: ``--target libcosim|ecos|strict`` (default libcosim).** libcosim and ecos step every FMU and
then transfer the outputs they read right after each doStep, so an output with direct feedthrough
reaches its destination one step later than in our master (``SampledJacobiMaster`` is the exact
model of both engines). For those targets the export compensates where it can: a delayed element
whose source output has direct feedthrough (ModelStructure dependencies not empty) is exported with
one step less (``steps - 1``; a one-step delay becomes a direct connection), so that the measurement
a command was computed from reaches the hull exactly T after it was taken, as in our master. Lags on
undelayed feedthrough connections cannot be compensated (there is no negative delay): they are
listed. ``strict`` is the literal export (``steps = T / h``), for hosts that resolve direct
feedthrough at each communication point as our master does (OMSimulator). What was changed is
printed and written to export.json (``target``, ``timing``).

What cannot be exported is refused with an error naming the system file and the field: a start value
of an unknown variable, of a variable that takes none, or of the wrong type; a connection whose ends
are not an output and an input of type Real; a component name that the formats cannot carry.
The master's divergence limits and its ordering (``jacobi`` / ``gauss-seidel``) have no equivalent:
the engines use their own fixed-step algorithm. They are reported on stderr, not exported.
"""

from dataclasses import dataclass, field
import hashlib
import json
import math
import re
import sys
import tempfile
import zipfile
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, tostring
from xml.dom import minidom

if __package__ in (None, ""):   # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import orchestration  # noqa: E402,F401  (before numpy: single-threaded BLAS, orchestration/__init__.py)
import numpy as np  # noqa: E402

from dpcosim.variables import UNITS as KNOWN_UNITS  # noqa: E402  (the units a delay line can carry)
from orchestration import system as system_mod  # noqa: E402
from orchestration.build import DEFAULT_OUT, ensure_delay_line, ensure_fmus  # noqa: E402
from orchestration.errors import CosimError, SystemFileError  # noqa: E402
from orchestration.master import Master  # noqa: E402

FORMATS = ("ssp", "osp")
TARGETS = ("libcosim", "ecos", "strict")
DEFAULT_TARGET = "libcosim"
#: targets whose fixed-step algorithm samples every output right after the FMU's own doStep
LAGGING_TARGETS = ("libcosim", "ecos")
DELAY_FMU = "delay_line"
DELAY_CHANNELS = 6            # fmus/delay_line/dp_delay_line.py CHANNELS
PARAMETER_SET = "start_values"
NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
OSP_NS = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"


@dataclass
class ExportComponent:
    name: str
    fmu: Path                     # the FMU file to package
    file_name: str                # its name in the package
    md: object                    # fmpy ModelDescription
    start: dict = field(default_factory=dict)    # variable -> (type, typed value)
    delay_of: str | None = None   # connection name, for an inserted delay line


@dataclass
class ExportPlan:
    system: object
    components: dict              # name -> ExportComponent (system order, delay lines last)
    connections: list             # (src comp, src var, dst comp, dst var)
    delays: list                  # dicts describing each delayed element
    notes: list                   # what is not carried over (printed on stderr)
    target: str = DEFAULT_TARGET  # the engine the timing is exported for
    timing: list = field(default_factory=list)     # what the target's timing changed
    lags: list = field(default_factory=list)       # feedthrough lags the target keeps

    @property
    def step_size(self):
        return float(self.system.experiment["step_size"])

    def manifest(self):
        e = self.system.experiment
        return {
            "system": self.system.name, "system_file": str(self.system.path),
            "description": self.system.description,
            "experiment": {"start_time": e["start_time"], "stop_time": e["stop_time"],
                           "step_size": e["step_size"]},
            "components": {n: {"fmu": c.file_name, "sha256": _sha256(c.fmu),
                               "start": {v: val for v, (_, val) in c.start.items()},
                               **({"delay_of": c.delay_of} if c.delay_of else {})}
                           for n, c in self.components.items()},
            "connections": [f"{a}.{b} -> {c}.{d}" for a, b, c, d in self.connections],
            "delays": self.delays,
            "parameter_set": PARAMETER_SET,
            "target": self.target,
            "timing": self.timing,
            "uncompensated_lags": self.lags,
            "not_exported": self.notes,
        }


def _sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _read_md(name, path, where):
    from fmpy import read_model_description

    if not Path(path).is_file():
        raise SystemFileError(f"{where}: FMU {path} does not exist")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:
        raise SystemFileError(f"{where}: cannot read FMU {path}: {exc}") from None
    if md.coSimulation is None:
        raise SystemFileError(f"{where}: {path} is not a co-simulation FMU")
    return md


def _typed(value, var, where):
    """A start value converted to the FMU variable's type, or SystemFileError."""
    kind = var.type
    bad = SystemFileError(f"{where}: {var.name} is {kind}, got {value!r}")
    if kind == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if kind in ("Integer", "Enumeration"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise bad
        return int(value)
    if kind == "Boolean":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        if isinstance(value, (int, float)) and value in (0, 1):
            return bool(value)
        raise bad
    if kind == "String":
        if not isinstance(value, str):
            raise bad
        return value
    raise SystemFileError(f"{where}: {var.name} is of type {kind}, which cannot be exported")


def _start_values(comp_name, md, start, where):
    variables = {v.name: v for v in md.modelVariables}
    out = {}
    for var, value in start.items():
        w = f"{where}.{var}"
        if var not in variables:
            raise SystemFileError(f"{w}: the FMU {md.modelName} has no variable {var!r}")
        v = variables[var]
        if v.causality not in ("parameter", "input"):
            raise SystemFileError(f"{w}: {comp_name}.{var} is a{'n' if v.causality[0] in 'aeiou' else ''} "
                                  f"{v.causality}; SSP and OSP start values go to parameters and inputs")
        if v.variability == "constant":
            raise SystemFileError(f"{w}: {comp_name}.{var} is a constant")
        out[var] = (v.type, _typed(value, v, w))
    return out


def _unit(var):
    unit = var.unit or (var.declaredType.unit if getattr(var, "declaredType", None) is not None else None)
    return unit or "1"


def _feedthrough(md, var):
    """True if output ``var`` of ``md`` has direct feedthrough (no dependencies attribute: FMI 2.0
    reads it as depending on every input)."""
    for u in md.outputs:
        if u.variable is var:
            return u.dependencies is None or len(u.dependencies) > 0
    return True


def plan(system, fmu_dir=DEFAULT_OUT, target=DEFAULT_TARGET):
    """Work out the exported components and connections of a loaded :class:`System` for ``target``."""
    if target not in TARGETS:
        raise SystemFileError(f"--target {target!r}: expected one of {', '.join(TARGETS)}")
    where = str(system.path)
    h = float(system.experiment["step_size"])
    need_catalogue = any(not c.fmu.endswith(".fmu") for c in system.components.values())
    catalogue = ensure_fmus(fmu_dir, quiet=True) if need_catalogue else {}

    components, used_files = {}, {}

    def file_name_for(path):
        path = Path(path).resolve()
        for fname, p in used_files.items():
            if p == path:
                return fname
        stem, fname, i = path.stem, path.name, 1
        while fname in used_files:
            i += 1
            fname = f"{stem}_{i}.fmu"
        used_files[fname] = path
        return fname

    for name, comp in system.components.items():
        w = f"{where}: components.{name}"
        if not NAME_RE.match(name):
            raise SystemFileError(f"{w}: component name {name!r} cannot be exported (SSP/OSP names here "
                                  f"are letters, digits and '_', not starting with a digit)")
        if comp.fmu.endswith(".fmu"):
            path = Path(comp.fmu)
        elif comp.fmu in catalogue:
            path = Path(catalogue[comp.fmu])
        else:
            raise SystemFileError(f"{w}.fmu: {comp.fmu!r} is neither a built FMU "
                                  f"({', '.join(catalogue) or 'none'}) nor a path to an .fmu")
        md = _read_md(name, path, f"{w}.fmu")
        components[name] = ExportComponent(name, path, file_name_for(path), md,
                                           _start_values(name, md, comp.start, f"{w}.start"))

    variables = {n: {v.name: v for v in c.md.modelVariables} for n, c in components.items()}
    connections, delays, by_conn = [], [], {}
    for c in system.connections:
        tag = f"{where}: connections.{c.name} ({c.source} -> {c.destination})"
        src, svar = c.source.split(".", 1)
        dst, dvar = c.destination.split(".", 1)
        for comp, var, want in ((src, svar, "output"), (dst, dvar, "input")):
            v = variables[comp].get(var)
            if v is None:
                raise SystemFileError(f"{tag}: {comp} ({components[comp].fmu.name}) has no variable {var!r}")
            if v.causality != want:
                raise SystemFileError(f"{tag}: {comp}.{var} is a{'n' if v.causality[0] in 'aeiou' else ''} "
                                      f"{v.causality}, not an {want}")
        if variables[src][svar].type != variables[dst][dvar].type:
            raise SystemFileError(f"{tag}: {c.source} is {variables[src][svar].type}, "
                                  f"{c.destination} is {variables[dst][dvar].type}")
        n = system.delay_steps(c)
        if n == 0:
            connections.append((src, svar, dst, dvar))
            continue
        if variables[src][svar].type != "Real":
            raise SystemFileError(f"{tag}: a delay on a {variables[src][svar].type} connection cannot be "
                                  f"exported (the delay line carries Real signals)")
        by_conn.setdefault(c.name, []).append((c, src, svar, dst, dvar, n))

    # The target's timing: one step less where the source of a delayed element has direct feedthrough.
    timing, lags = [], []
    compensate = target in LAGGING_TARGETS
    for cname, elements in list(by_conn.items()):
        kept = []
        for c, src, svar, dst, dvar, n in elements:
            if compensate and _feedthrough(components[src].md, variables[src][svar]) and "hold_outputs" in variables[src]:
                timing.append({"connection": cname, "from": c.source, "to": c.destination, "delay_s": c.delay,
                               "steps_system": n, "steps_exported": n - 1,
                               "why": f"{c.source} has direct feedthrough: {target} delivers it one step late"})
                n -= 1
                if n == 0:
                    connections.append((src, svar, dst, dvar))
                    continue
                kept.append((c, src, svar, dst, dvar, n, 1))
                continue
            kept.append((c, src, svar, dst, dvar, n, 0))
        by_conn[cname] = kept
    if compensate:
        # With one step less, the command must be the one computed from the inputs of the point it
        # was sampled after: our FMUs hold their outputs over the step when hold_outputs = 1.
        for src in dict.fromkeys(t["from"].split(".", 1)[0] for t in timing):
            components[src].start["hold_outputs"] = ("Integer", 1)
            timing.append({"component": src, "set": "hold_outputs = 1",
                           "why": f"{target} reads {src}'s outputs right after its doStep: they must "
                                  f"still be those computed from the inputs of the point just left"})
        for src, svar, dst, dvar in connections:
            if components[src].delay_of is None and _feedthrough(components[src].md, variables[src][svar]):
                lags.append(f"{src}.{svar} -> {dst}.{dvar}")

    notes = []
    for cname, elements in by_conn.items():
        if not elements:
            continue
        chunks = [elements[i:i + DELAY_CHANNELS] for i in range(0, len(elements), DELAY_CHANNELS)]
        for j, chunk in enumerate(chunks, start=1):
            dname = f"{cname}_delay" if len(chunks) == 1 else f"{cname}_delay_{j}"
            if not NAME_RE.match(dname):
                raise SystemFileError(f"{where}: connections.{cname}: the delay line's name {dname!r} "
                                      f"cannot be exported (rename the connection)")
            if dname in components:
                raise SystemFileError(f"{where}: connections.{cname}: the delay line's name {dname!r} is "
                                      f"already a component of the system")
            units = []
            for c, src, svar, dst, dvar, n, skip in chunk:
                unit = _unit(variables[src][svar])
                if unit not in KNOWN_UNITS:
                    notes.append(f"unit {unit!r} of {c.source} is not in dpcosim.variables.UNITS: its "
                                 f"delay-line channel carries unit '1'")
                    unit = "1"
                units.append(unit)
            delay_path = Path(ensure_delay_line(units, fmu_dir, quiet=True))
            delay_md = _read_md(DELAY_FMU, delay_path, f"{where}: delay line")
            start = {"step_size": h}
            for i, (c, src, svar, dst, dvar, n, skip) in enumerate(chunk, start=1):
                start[f"steps_{i}"] = n
                if skip:   # the engines resolve t0: that command would arrive one step early
                    start[f"skip_{i}"] = skip
                connections.append((src, svar, dname, f"in_{i}"))
                connections.append((dname, f"out_{i}", dst, dvar))
                delays.append({"connection": cname, "from": c.source, "to": c.destination,
                               "delay_s": c.delay, "steps": n, "component": dname, "channel": i,
                               "unit": units[i - 1]})
            components[dname] = ExportComponent(
                dname, delay_path, file_name_for(delay_path), delay_md,
                _start_values(dname, delay_md, start, f"{where}: delay line {dname}"), delay_of=cname)

    if system.divergence:
        notes.append(f"divergence limits ({', '.join(system.divergence)}): the master's stop criterion, "
                     f"no equivalent in SSP/OSP")
    notes.append(f"algorithm {system.experiment['algorithm']!r}: the engines use their own fixed-step "
                 f"algorithm (timing: docs/other-tools.md)")
    return ExportPlan(system, components, connections, delays, notes, target, timing, lags)


# ---- writers ---------------------------------------------------------------------------------------
def _num(value):
    return repr(float(value))


def _value_text(kind, value):
    if kind == "Real":
        return _num(value)
    if kind == "Boolean":
        return "true" if value else "false"
    return str(value)


def _pretty(root):
    return minidom.parseString(tostring(root, encoding="unicode")).toprettyxml(
        indent="  ", encoding="UTF-8")


def _ssd_type(kind):
    return "Integer" if kind == "Enumeration" else kind


def ssd_xml(p):
    """The SystemStructure.ssd of an :class:`ExportPlan` (bytes)."""
    e = p.system.experiment
    q = lambda prefix, tag: f"{prefix}:{tag}"   # noqa: E731  (prefixes: libcosim reads them literally)
    root = Element(q("ssd", "SystemStructureDescription"),
                   {**{f"xmlns:{k}": v for k, v in NS.items()}, "version": "1.0", "name": p.system.name,
                    "generationTool": "dpcosim orchestration/export.py"})
    system = SubElement(root, q("ssd", "System"), name=p.system.name, description=p.system.description)
    elements = SubElement(system, q("ssd", "Elements"))
    for c in p.components.values():
        comp = SubElement(elements, q("ssd", "Component"), name=c.name, source=f"resources/{c.file_name}",
                          type="application/x-fmu-sharedlibrary")
        conns = SubElement(comp, q("ssd", "Connectors"))
        for v in c.md.modelVariables:
            if v.causality in ("input", "output", "parameter"):
                kind = SubElement(conns, q("ssd", "Connector"), name=v.name, kind=v.causality)
                SubElement(kind, q("ssc", _ssd_type(v.type)))
        if c.start:
            bindings = SubElement(comp, q("ssd", "ParameterBindings"))
            binding = SubElement(bindings, q("ssd", "ParameterBinding"))
            values = SubElement(binding, q("ssd", "ParameterValues"))
            pset = SubElement(values, q("ssv", "ParameterSet"), version="1.0", name=PARAMETER_SET)
            params = SubElement(pset, q("ssv", "Parameters"))
            for var, (kind, value) in c.start.items():
                par = SubElement(params, q("ssv", "Parameter"), name=var)
                SubElement(par, q("ssv", _ssd_type(kind)), value=_value_text(kind, value))
    connections = SubElement(system, q("ssd", "Connections"))
    for a, b, c, d in p.connections:
        SubElement(connections, q("ssd", "Connection"), startElement=a, startConnector=b,
                   endElement=c, endConnector=d)
    experiment = SubElement(root, q("ssd", "DefaultExperiment"), startTime=_num(e["start_time"]),
                            stopTime=_num(e["stop_time"]))
    annotations = SubElement(experiment, q("ssd", "Annotations"))
    annotation = SubElement(annotations, q("ssc", "Annotation"), type="com.opensimulationplatform")
    algorithm = SubElement(annotation, q("osp", "Algorithm"))
    SubElement(algorithm, q("osp", "FixedStepAlgorithm"), baseStepSize=_num(e["step_size"]))
    return _pretty(root)


def osp_xml(p):
    """The OspSystemStructure.xml of an :class:`ExportPlan` (bytes)."""
    e = p.system.experiment
    root = Element("OspSystemStructure", xmlns=OSP_NS, version="0.1")
    SubElement(root, "StartTime").text = _num(e["start_time"])
    SubElement(root, "EndTime").text = _num(e["stop_time"])
    SubElement(root, "BaseStepSize").text = _num(e["step_size"])
    SubElement(root, "Algorithm").text = "fixedStep"
    sims = SubElement(root, "Simulators")
    for c in p.components.values():
        sim = SubElement(sims, "Simulator", name=c.name, source=c.file_name, stepSize=_num(e["step_size"]))
        if c.start:
            values = SubElement(sim, "InitialValues")
            for var, (kind, value) in c.start.items():
                iv = SubElement(values, "InitialValue", variable=var)
                SubElement(iv, _ssd_type(kind), value=_value_text(kind, value))
    conns = SubElement(root, "Connections")
    for a, b, c, d in p.connections:
        vc = SubElement(conns, "VariableConnection")
        SubElement(vc, "Variable", simulator=a, name=b)
        SubElement(vc, "Variable", simulator=c, name=d)
    return _pretty(root)


def write(p, fmt, out):
    """Write an :class:`ExportPlan` as ``fmt`` under ``out``; returns the .ssp file or the OSP folder."""
    out = Path(out)
    manifest = json.dumps(p.manifest(), indent=1).encode()
    files = {c.file_name: c.fmu for c in p.components.values()}
    if fmt == "ssp":
        out.mkdir(parents=True, exist_ok=True)
        target = out / f"{p.system.name}.ssp"
        with tempfile.NamedTemporaryFile(dir=out, suffix=".ssp.part", delete=False) as tmp:
            with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
                z.writestr("SystemStructure.ssd", ssd_xml(p))
                for fname, path in files.items():
                    z.write(path, f"resources/{fname}")
                z.writestr("resources/export.json", manifest)
        Path(tmp.name).chmod(0o644)
        Path(tmp.name).replace(target)
        return target
    if fmt == "osp":
        out.mkdir(parents=True, exist_ok=True)
        for fname, path in files.items():
            (out / fname).write_bytes(Path(path).read_bytes())
        (out / "OspSystemStructure.xml").write_bytes(osp_xml(p))
        (out / "export.json").write_bytes(manifest)
        return out
    raise SystemFileError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")


class SampledJacobiMaster(Master):
    """Our master with the communication-point timing of libcosim's and ecos's fixed-step algorithms.

    Those engines step every FMU, then read each FMU's outputs right after its doStep (with the
    inputs it was stepped with) and transfer them to the inputs of the next step; neither resolves
    direct feedthrough at a communication point. This is our Jacobi master with that one change: at
    t_k, k >= 1, every component's outputs are sampled *before* any input is set (a feedthrough
    component's output is its state at t_k with its inputs of t_(k-1): one step of lag per
    feedthrough hop). At t_0 the outputs are resolved in dependency order as in the plain master
    (the engines propagate the initial values by iterating in initialisation mode). Delays (the
    master's delay lines here, delay_line FMUs in the export) add exactly T in both.

    ``post_set[k]`` holds each feedthrough component's outputs re-read after its inputs of t_k are
    set (what ecos reports at t_k: it sets the transferred inputs and reads once more after each
    step); the rows handed to ``sink`` hold the sampled outputs (what libcosim reports).
    """

    def run(self, sink, *args, **kwargs):
        self.post_set = []
        return super().run(sink, *args, **kwargs)

    def _communicate(self, k):
        if k == 0:
            current, given = super()._communicate(k)
        else:
            current, given = {}, {}
            for n in self.slaves:
                self._read(n, k, current)
            for n in self.slaves:
                given[n] = self._gather(n, k, current)
                self._set(n, given[n])
        self.post_set.append({n: np.asarray(self.slaves[n].get_real(self._out_vrs[n]), dtype=float)
                              for n in self.feedthrough_order})
        return current, given


def pypi_tbb_library():
    """Path of PyPI's libtbb.so.12 (package ``tbb``), or None when that package is not installed."""
    import importlib.metadata

    try:
        files = importlib.metadata.files("tbb") or []
    except importlib.metadata.PackageNotFoundError:
        return None
    for f in files:
        if f.name == "libtbb.so.12":
            path = Path(f.locate()).resolve()
            if path.is_file():
                return path
    return None


def preload_tbb():
    """Load PyPI's libtbb.so.12 (package ``tbb``) globally, so that ecospy's native library, which
    needs it and has no search path of its own, finds it without Debian's libtbb12. Returns its path,
    or None when a copy the process already finds is used or none is installed."""
    import ctypes

    try:
        ctypes.CDLL("libtbb.so.12")
        return None
    except OSError:
        pass
    path = pypi_tbb_library()
    if path is not None:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    return path


def run_in_engine(ssp, engine, stop_time, step_size, names):
    """Run an exported .ssp in ``engine`` (libcosim or ecos, in-process) to ``stop_time``; return an
    array of ``names`` ('comp.var', Real) at t_0..t_n, one row per communication point, as the engine
    reports them after each step."""
    n = int(round(stop_time / step_size))
    if engine == "libcosim":
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimObserver import CosimObserver

        log_output_level(CosimLogLevel.WARNING)
        ex = CosimExecution.from_ssp_file(str(ssp))
        obs = CosimObserver.create_time_series()
        ex.add_observer(obs)
        idx = {s.name.decode(): s.index for s in ex.slave_infos()}
        refs = []
        for name in names:
            comp, var = name.split(".", 1)
            vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx[comp])}[var]
            refs.append((idx[comp], vr))
            obs.start_time_series(idx[comp], vr, CosimVariableType.REAL)
        if not ex.step(n):
            raise CosimError(f"libcosim: stepping to {stop_time} s failed")
        out = np.empty((n + 1, len(names)))
        for j, (i, vr) in enumerate(refs):
            # libcosimpy 0.0.6 drops as many trailing samples as there are step numbers 0: t_0..t_(n-1)
            # from step 0, then t_n on its own
            _, _, values = obs.time_series_real_samples(i, vr, from_step=0, sample_count=n + 1)
            out[:n, j] = values[:n]
            _, _, values = obs.time_series_real_samples(i, vr, from_step=n, sample_count=1)
            out[n, j] = values[0]
        return out
    if engine == "ecos":
        preload_tbb()
        from ecospy import EcosLib, EcosSimulation

        EcosLib.set_log_level("warn")
        ids = [name.replace(".", "::", 1) for name in names]
        with EcosSimulation(step_size=step_size, ssp_path=str(ssp)) as sim:
            sim.init(parameter_set=PARAMETER_SET)
            rows = [[sim.get_real(i) for i in ids]]
            for _ in range(n):
                sim.step(1)
                rows.append([sim.get_real(i) for i in ids])
            sim.terminate()
        return np.array(rows)
    raise SystemFileError(f"--run {engine!r}: expected libcosim or ecos")


def compare_with_master(name_or_path, engines, out, stop_time=None, target=DEFAULT_TARGET, fmu_dir=DEFAULT_OUT):
    """Export a system, run it in ``engines`` and in our master; print and return the metrics."""
    from orchestration import metrics as metrics_mod
    from orchestration.run import run_system

    ssp, p = export_system(name_or_path, "ssp", out, stop_time=stop_time, fmu_dir=fmu_dir, target=target)
    e = p.system.experiment
    stop, h = float(e["stop_time"]), float(e["step_size"])
    names = ["vessel.x", "vessel.y", "vessel.psi"]
    eta_d = [float(p.components["controller"].start.get(f"{a}_d", (None, 0.0))[1])
             if "controller" in p.components else 0.0 for a in ("x", "y", "psi")]
    results = {}
    ours = run_system(name_or_path, out=Path(out) / "master", stop_time=stop_time, plot=False, fmu_dir=fmu_dir)
    t = ours.results["time"]
    results["master"] = metrics_mod.compute(ours.results, eta_d)
    for engine in engines:
        arr = run_in_engine(ssp, engine, stop, h, names)
        rec = np.zeros(len(arr), dtype=[("time", float)] + [(n, float) for n in names])
        rec["time"] = t[:len(arr)] if len(t) >= len(arr) else h * np.arange(len(arr))
        for j, n in enumerate(names):
            rec[n] = arr[:, j]
        results[engine] = metrics_mod.compute(rec, eta_d)
    print(f"{p.system.name} ({p.target} export, {stop:g} s):")
    print(f"{'run':10s} {'IAE x':>10s} {'IAE y':>10s} {'IAE psi':>10s} {'final|e| x':>11s} {'y':>10s} {'psi[deg]':>10s}")
    base = results["master"]
    for run, m in results.items():
        iae = [m[d]["IAE"] for d in ("x", "y", "psi")]
        ratio = "" if run == "master" else "  IAE/master-1: " + ", ".join(
            f"{a / base[d]['IAE'] - 1:+.4%}" for a, d in zip(iae, ("x", "y", "psi")))
        print(f"{run:10s} {iae[0]:10.4g} {iae[1]:10.4g} {iae[2]:10.4g} {m['x']['final']:11.3g} "
              f"{m['y']['final']:10.3g} {math.degrees(m['psi']['final']):10.3g}{ratio}")
    return results


def run_reference(system, fmus, sampled=True):
    """Run ``system`` (a loaded System) on our master, plain Jacobi or :class:`SampledJacobiMaster`.

    Returns ``(columns, rows, master)`` with rows as a float array, one row per communication point.
    """
    system = system_mod.with_overrides(system, algorithm="jacobi")
    master = (SampledJacobiMaster if sampled else Master)(system, {k: str(v) for k, v in fmus.items()})
    rows = []
    master.run(rows.append)
    return master.columns, np.array(rows), master


def exported_system(p):
    """The exported topology as a :class:`System` our master can run (delay lines as FMUs, no delays)."""
    comps = {n: system_mod.Component(n, str(c.fmu), {v: val for v, (_, val) in c.start.items()})
             for n, c in p.components.items()}
    conns = tuple(system_mod.Connection(f"{a}.{b}", f"{c}.{d}", None, "exported")
                  for a, b, c, d in p.connections)
    s = p.system
    return system_mod.System(s.name, s.path, s.description, comps, conns, dict(s.experiment), {}, s.notes)


def export_system(name_or_path, fmt, out, stop_time=None, start=None, fmu_dir=DEFAULT_OUT,
                  target=DEFAULT_TARGET):
    """Load a system (catalogue name or .toml), apply overrides, export it for ``target``; returns
    (path, plan)."""
    if fmt not in FORMATS:
        raise SystemFileError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    system = system_mod.load(name_or_path)
    system = system_mod.with_overrides(system, stop_time=stop_time, start=start)
    p = plan(system, fmu_dir, target)
    return write(p, fmt, out), p


def main(argv=None):
    from orchestration.cosim import parse_set

    from orchestration import cli
    ap = cli.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", required=True, help="catalogue name or path to a system .toml")
    ap.add_argument("--format", required=True, choices=FORMATS, help="ssp: NAME.ssp in --out; "
                    "osp: --out becomes the folder with OspSystemStructure.xml and the FMUs")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--stop-time", type=float, help="override the stop time of the default experiment [s]")
    ap.add_argument("--set", action="append", metavar="COMP.VAR=VALUE", help="start value (repeatable)")
    ap.add_argument("--target", default=DEFAULT_TARGET, choices=TARGETS,
                    help="the engine whose timing the export is made for (default %(default)s): libcosim and "
                         "ecos get one step less on delayed feedthrough outputs; strict is the literal "
                         "export for hosts that resolve feedthrough at each communication point (OMSimulator)")
    ap.add_argument("--fmu-dir", default=str(DEFAULT_OUT), help="where the FMUs are built (default build/fmus)")
    ap.add_argument("--run", action="append", choices=("libcosim", "ecos"),
                    help="also run the exported .ssp in this engine and our master, and print their "
                         "metrics side by side (repeatable; implies an SSP export)")
    ap.add_argument("--debug", action="store_true", help="show tracebacks")
    args = ap.parse_args(argv)
    if args.run:
        try:
            compare_with_master(args.system, args.run, args.out, stop_time=args.stop_time,
                                target=args.target, fmu_dir=args.fmu_dir)
        except CosimError as exc:
            if args.debug:
                raise
            print(f"error: {exc}", file=sys.stderr)
            return 1
        return 0
    try:
        path, p = export_system(args.system, args.format, args.out, stop_time=args.stop_time,
                                start=parse_set(args.set), fmu_dir=args.fmu_dir, target=args.target)
    except CosimError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    shorter = [t for t in p.timing if "steps_exported" in t]
    print(f"target {p.target}: " + (f"{len(shorter)} delayed element(s) one step shorter"
                                     if p.target in LAGGING_TARGETS else
                                     "literal timing (the host resolves feedthrough at each point)"))
    for t in p.timing:
        if "set" in t:
            print(f"timing: {t['component']}: {t['set']} ({t['why']})")
        else:
            print(f"timing: {t['from']} -> {t['to']}: {t['steps_system']} -> {t['steps_exported']} steps "
                  f"({t['why']})")
    for lag in p.lags:
        print(f"timing: {lag}: one step late in {p.target}, not compensated (no delay to shorten)")
    for d in p.delays:
        print(f"{d['from']} -> {d['to']}: delay {d['delay_s']:g} s, exported {d['steps']} steps [{d['unit']}], "
              f"via {d['component']}.in_{d['channel']} / out_{d['channel']}")
    for note in p.notes:
        print(f"note: not exported: {note}", file=sys.stderr)
    print(f"{p.system.name}: {len(p.components)} components, {len(p.connections)} connections -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
