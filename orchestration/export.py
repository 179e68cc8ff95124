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
master). Elements with zero delay, and connections without one, connect directly. The delay line has
no direct feedthrough, so it adds exactly T in any fixed-step host (see docs/other-tools.md for the
timing of each engine against our master). ``DIR/export.json`` (``resources/export.json`` in the
.ssp) records the mapping.

What cannot be exported is refused with an error naming the system file and the field: a start value
of an unknown variable, of a variable that takes none, or of the wrong type; a connection whose ends
are not an output and an input of type Real; a component name that the formats cannot carry.
The master's divergence limits and its ordering (``jacobi`` / ``gauss-seidel``) have no equivalent:
the engines use their own fixed-step algorithm. They are reported on stderr, not exported.
"""

import argparse
from dataclasses import dataclass, field
import hashlib
import json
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

from orchestration import system as system_mod  # noqa: E402
from orchestration.build import DEFAULT_OUT, ensure_fmus  # noqa: E402
from orchestration.errors import CosimError, SystemFileError  # noqa: E402
from orchestration.master import Master  # noqa: E402

FORMATS = ("ssp", "osp")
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


def plan(system, fmu_dir=DEFAULT_OUT):
    """Work out the exported components and connections of a loaded :class:`System`."""
    where = str(system.path)
    h = float(system.experiment["step_size"])
    need_catalogue = any(not c.fmu.endswith(".fmu") for c in system.components.values())
    need_delay = any(system.delay_steps(c) > 0 for c in system.connections)
    catalogue = ensure_fmus(fmu_dir, quiet=True) if (need_catalogue or need_delay) else {}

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

    delay_md = None
    for cname, elements in by_conn.items():
        if delay_md is None:
            delay_path = Path(catalogue[DELAY_FMU])
            delay_md = _read_md(DELAY_FMU, delay_path, f"{where}: delay line")
        chunks = [elements[i:i + DELAY_CHANNELS] for i in range(0, len(elements), DELAY_CHANNELS)]
        for j, chunk in enumerate(chunks, start=1):
            dname = f"{cname}_delay" if len(chunks) == 1 else f"{cname}_delay_{j}"
            if not NAME_RE.match(dname):
                raise SystemFileError(f"{where}: connections.{cname}: the delay line's name {dname!r} "
                                      f"cannot be exported (rename the connection)")
            if dname in components:
                raise SystemFileError(f"{where}: connections.{cname}: the delay line's name {dname!r} is "
                                      f"already a component of the system")
            start = {"step_size": h}
            for i, (c, src, svar, dst, dvar, n) in enumerate(chunk, start=1):
                start[f"steps_{i}"] = n
                connections.append((src, svar, dname, f"in_{i}"))
                connections.append((dname, f"out_{i}", dst, dvar))
                delays.append({"connection": cname, "from": c.source, "to": c.destination,
                               "delay_s": c.delay, "steps": n, "component": dname, "channel": i})
            components[dname] = ExportComponent(
                dname, delay_path, file_name_for(delay_path), delay_md,
                _start_values(dname, delay_md, start, f"{where}: delay line {dname}"), delay_of=cname)

    notes = []
    if system.divergence:
        notes.append(f"divergence limits ({', '.join(system.divergence)}): the master's stop criterion, "
                     f"no equivalent in SSP/OSP")
    notes.append(f"algorithm {system.experiment['algorithm']!r}: the engines use their own fixed-step "
                 f"algorithm (timing: docs/other-tools.md)")
    return ExportPlan(system, components, connections, delays, notes)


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


def export_system(name_or_path, fmt, out, stop_time=None, start=None, fmu_dir=DEFAULT_OUT):
    """Load a system (catalogue name or .toml), apply overrides, export it; returns (path, plan)."""
    if fmt not in FORMATS:
        raise SystemFileError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    system = system_mod.load(name_or_path)
    system = system_mod.with_overrides(system, stop_time=stop_time, start=start)
    p = plan(system, fmu_dir)
    return write(p, fmt, out), p


def main(argv=None):
    from orchestration.cosim import parse_set

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", required=True, help="catalogue name or path to a system .toml")
    ap.add_argument("--format", required=True, choices=FORMATS, help="ssp: NAME.ssp in --out; "
                    "osp: --out becomes the folder with OspSystemStructure.xml and the FMUs")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--stop-time", type=float, help="override the stop time of the default experiment [s]")
    ap.add_argument("--set", action="append", metavar="COMP.VAR=VALUE", help="start value (repeatable)")
    ap.add_argument("--fmu-dir", default=str(DEFAULT_OUT), help="where the FMUs are built (default build/fmus)")
    ap.add_argument("--debug", action="store_true", help="show tracebacks")
    args = ap.parse_args(argv)
    try:
        path, p = export_system(args.system, args.format, args.out, stop_time=args.stop_time,
                                start=parse_set(args.set), fmu_dir=args.fmu_dir)
    except CosimError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for d in p.delays:
        print(f"{d['from']} -> {d['to']}: delay {d['delay_s']:g} s = {d['steps']} steps, "
              f"via {d['component']}.in_{d['channel']} / out_{d['channel']}")
    for note in p.notes:
        print(f"note: not exported: {note}", file=sys.stderr)
    print(f"{p.system.name}: {len(p.components)} components, {len(p.connections)} connections -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
