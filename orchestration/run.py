"""Run a named system end to end: build FMUs if stale, co-simulate, write results, metrics, figures.

``run_system`` is the library entry point (used by ``cosim.py``, tests, sweeps and the report).
Output folder (default ``results/<system>/``):

* ``results.csv``  -- one row per communication point (see results.py)
* ``metadata.json`` -- system, experiment, start values, FMU SHA-256, versions, wall time, status
* ``metrics.json`` -- metrics.py, also on a failed run (over the rows it has); only for a system
  with a ``[dp]`` table (the DP variables), ``{}`` otherwise
* ``motion.png``, ``errors.png``, ``forces.png`` -- a DP system, unless ``plot=False``
* ``outputs.png`` -- any other system (every output against time), unless ``plot=False``
"""

from dataclasses import dataclass
import json
import platform
import sys
import time
from pathlib import Path

from . import metrics as metrics_mod
from . import system as system_mod
from .build import DEFAULT_OUT, ensure_fmus, stale
from .errors import CosimError, Interrupted, SystemFileError
from .fmu import EXCHANGE, convert_start, sha256
from .master import Master
from .results import CSVSink

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class RunResult:
    system: object
    out_dir: Path
    results: object        # structured numpy array
    metrics: dict
    metadata: dict
    error: Exception | None = None

    @property
    def ok(self):
        return self.error is None


def _versions():
    import fmpy
    import numpy
    import pythonfmu

    import dpcosim
    return {"python": sys.version.split()[0], "numpy": numpy.__version__, "fmpy": fmpy.__version__,
            "pythonfmu": pythonfmu.__version__, "dpcosim": dpcosim.__version__,
            "platform": platform.platform()}


def dp_of(master):
    """The system's [dp] table checked against the wired system, or None (not a DP system).

    Pose and thrust must be recorded Real columns; the set-point elements are numbers or
    ``component.variable`` whose value is the system's start value or the FMU's default.
    """
    dp = master.system.dp
    if dp is None:
        return None
    where = f"{master.system.path}: dp"
    types = dict(zip(master.columns, master.column_types))
    for key in ("pose", "thrust_commanded", "thrust_delivered"):
        for ref in dp.get(key, ()):
            if ref not in types:
                raise SystemFileError(f"{where}.{key}: {ref!r} is not a recorded output or input of the system")
            if types[ref] != "Real":
                raise SystemFileError(f"{where}.{key}: {ref!r} is {types[ref]}, not Real")
    for ref in dp.get("setpoint", ()):
        if isinstance(ref, str):
            comp, var = ref.split(".", 1)
            slave = master.slaves[comp]
            v = slave.variable(var, f"{where}.setpoint")
            if EXCHANGE.get(v.type) != "Real":
                raise SystemFileError(f"{where}.setpoint: {ref!r} is {v.type}, not Real")
    return dp


def eta_d_of(master):
    """Desired pose [m, m, rad]: the [dp] set-point (numbers, or the start values / FMU defaults
    of the variables it names); (0, 0, 0) for a system without one."""
    dp = master.system.dp
    if dp is None or "setpoint" not in dp:
        return (0.0, 0.0, 0.0)
    out = []
    for ref in dp["setpoint"]:
        if not isinstance(ref, str):
            out.append(float(ref))
            continue
        comp, var = ref.split(".", 1)
        start = master.system.components[comp].start
        v = master.slaves[comp].variables[var]
        if var in start:
            out.append(convert_start(v, start[var]))
        elif v.start is not None:
            out.append(float(v.start))
        else:
            out.append(0.0)
    return tuple(out)


def kernels_to_compile():
    """The folder numba will cache the kernels in when they are not compiled yet for this source
    (a first run with numba installed and not switched off), else None.

    Looks, without importing numba, for numba's index file (``*.nbi``) of the vessel's RK4
    (``vessel.rk4``, every DP system runs it) in the content-addressed copy of its compiled twin
    that dpcosim/kernels.py makes (its docstring: "Start-up and numba's on-disk cache"; ``register``
    / ``compiled``): a copy whose text holds this tree's ``rk4`` source.
    """
    import importlib.util
    import inspect
    import os

    if os.environ.get("DPCOSIM_NUMBA", "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    try:
        if importlib.util.find_spec("numba") is None:
            return None
    except ImportError:     # an install whose numba cannot be imported is one without it
        return None
    source = ROOT / "dpcosim" / "vessel.py"
    if not (source.is_file() and (ROOT / "dpcosim" / "_kernels_jit.py").is_file()):
        return None
    lines = source.read_text().splitlines(keepends=True)
    first = next((i for i, line in enumerate(lines) if line.startswith("def rk4(")), None)
    if first is None:
        return None
    block = "".join(inspect.getblock(lines[first:]))        # what inspect.getsource(vessel.rk4) reads
    numba_dir = [Path(os.environ["NUMBA_CACHE_DIR"])] if os.environ.get("NUMBA_CACHE_DIR") else []
    folders = [d / "dpcosim-kernels" for d in numba_dir]
    folders.append(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dpcosim-kernels")
    for folder in folders:
        for twin in folder.glob("*/dpcosim_kernels_*.py"):
            try:
                if block not in twin.read_text():
                    continue
            except OSError:
                continue
            for root in numba_dir + [twin.parent]:       # numba's index: in NUMBA_CACHE_DIR, else next to the copy
                if root.is_dir() and any(root.rglob(f"{twin.stem}.rk4-*.nbi")):
                    return None
    return folders[0]


def _say(text):
    print(text, file=sys.stderr, flush=True)


def _seeds(master, system):
    """{"component.seed": value} of every Integer parameter named ``seed`` or ``*_seed`` (the seeded
    random sources: the irregular sea and gusts of the environment, issue 22; sensor noise): the start
    value of the run, else the FMU's default. Recorded even when unused (a regular sea), so that a run
    with randomness can always be repeated."""
    out = {}
    for n, s in master.slaves.items():
        for v in s.md.modelVariables:
            if v.causality == "parameter" and v.type == "Integer" and (v.name == "seed" or v.name.endswith("_seed")):
                out[f"{n}.{v.name}"] = int(system.components[n].start.get(v.name, v.start))
    return out


def run_system(name_or_path, out=None, stop_time=None, step_size=None, algorithm=None, start=None,
               plot=True, progress=None, fmu_dir=DEFAULT_OUT, raise_errors=True, fmus=None, keep=True,
               verbose=False):
    """Co-simulate a system and write its results; returns a :class:`RunResult`.

    Parameters
    ----------
    name_or_path : str or Path
        Catalogue name (``bcfaa_svd``) or path to a system TOML file.
    out : str or Path, optional
        Output folder (default ``results/<name>``).
    stop_time, step_size : float, optional
        Override the system's experiment [s].
    algorithm : {"jacobi", "gauss-seidel"}, optional
    start : dict, optional
        Extra start values ``{"component.variable": value}``.
    raise_errors : bool
        Re-raise a CosimError after writing what the run produced (default); otherwise return it
        in ``RunResult.error``.
    fmus : dict, optional
        FMU name -> .fmu path to use as they are (nothing is built); by default the FMUs in
        ``fmu_dir`` are built when missing or stale.
    keep : bool
        Keep the rows in memory (default). ``keep=False`` streams them to results.csv only, so
        memory stays flat however long the run (24 h simulated is 864,000 rows); the result then
        has ``results = None``, no metrics and no figures (read the CSV back with
        ``results.read_csv`` for those).
    verbose : bool
        Say on stderr what a first run does before its first step: building the FMUs (which, how
        long) and compiling the numba kernels (``cosim.py`` sets it).

    An FMU that asks to end the simulation ends the run there: not an error, the result has the
    rows up to that point and ``metadata["stopped"]`` says who and when. SIGINT (Ctrl-C) during
    the run or its figures raises :class:`~orchestration.errors.Interrupted` (after writing what
    the run produced, figures skipped), whatever ``raise_errors`` says.
    """
    system = system_mod.load(name_or_path)
    system = system_mod.with_overrides(system, stop_time, step_size, algorithm, start)
    if fmus is None:
        if any(not c.fmu.endswith(".fmu") for c in system.components.values()):
            todo = stale(fmu_dir) if verbose else []
            if todo:
                _say(f"building {len(todo)} FMU{'s' if len(todo) > 1 else ''} ({', '.join(todo)}) into "
                     f"{fmu_dir}: the first run, or their sources changed ...")
            t_build = time.perf_counter()
            fmus = ensure_fmus(fmu_dir, quiet=True)
            if todo:
                _say(f"built in {time.perf_counter() - t_build:.1f} s (later runs reuse them)")
        else:
            fmus = {}
    compiling = kernels_to_compile() if verbose else None
    if compiling is not None:
        _say(f"compiling the numba kernels on the first step (once; cached in {compiling}) ...")
    out_dir = Path(out) if out else ROOT / "results" / system.name
    out_dir.mkdir(parents=True, exist_ok=True)

    master = Master(system, {k: str(v) for k, v in fmus.items()})
    dp = dp_of(master)
    eta_d = eta_d_of(master)
    sink = CSVSink(out_dir / "results.csv", master.columns, keep=keep, types=master.column_types)
    metadata = {
        "system": system.name, "system_file": str(system.path), "description": system.description,
        "notes": system.notes, "experiment": system.experiment,
        "components": {n: {"fmu": s.path, "sha256": sha256(s.path), "start": system.components[n].start}
                       for n, s in master.slaves.items()},
        "seeds": _seeds(master, system),
        "connections": [{"from": c.source, "to": c.destination, "delay": c.delay} for c in system.connections],
        "dp": None if dp is None else {**dp, "eta_d": list(eta_d)},
        "column_types": dict(zip(master.columns, master.column_types)),
        "versions": _versions(),
    }
    error = None
    t_wall = time.perf_counter()
    try:
        master.run(sink, progress=progress)
    except CosimError as exc:
        error = exc
    finally:
        sink.close()
        if hasattr(progress, "close"):
            progress.close()
    if compiling is not None and master.timing.get("first_step_s") is not None:
        _say(f"kernels compiled in {master.timing['first_step_s']:.1f} s (the first step)")
    wall = time.perf_counter() - t_wall
    results = sink.array() if keep else None
    simulated = (sink.count - 1) * master.h
    stopped = getattr(master, "stopped", None)
    if stopped is not None:
        metadata["stopped"] = {"component": stopped.component, "t": stopped.t, "reason": str(stopped)}
    metadata.update({"status": "ok" if error is None else type(error).__name__, "error": str(error or ""),
                     "rows": sink.count, "wall_time_s": wall, "timing": getattr(master, "timing", None),
                     "real_time_factor": simulated / wall if sink.count > 1 and wall > 0 else None})
    metrics = metrics_mod.compute(results, eta_d, dp=dp) if dp is not None and keep and sink.count > 1 else {}
    (out_dir / "metadata.json").write_text(json.dumps(metadata, indent=1, default=str))
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    result = RunResult(system, out_dir, results, metrics, metadata, error)
    if plot and keep and sink.count > 1 and not isinstance(error, Interrupted):
        try:
            from .plots import plot_outputs, plot_runs     # matplotlib's import is part of the drawing
            if dp is not None:
                plot_runs([(system.name, results, eta_d)], out_dir, title=f"({system.name})", dp=dp)
            else:
                outputs = [f"{n}.{v}" for n in master.slaves for v in master.outputs[n]]
                plot_outputs(results, out_dir, outputs, title=f"({system.name})")
        except KeyboardInterrupt:
            t_end = float(results["time"][-1])
            error = Interrupted(f"interrupted while drawing the figures (the run had reached t = {t_end:g} s)", t_end)
            result.error = error
            error.result = result
            raise error from None
    if error is not None and (raise_errors or isinstance(error, Interrupted)):
        error.result = result
        raise error
    return result
