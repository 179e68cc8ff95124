"""Parameter sweeps and Monte Carlo runs of a system on Dask: ``python orchestration/sweep.py``.

::

    python orchestration/sweep.py --system bcfaa_svd_nodelay --stop-time 120 \\
        --vary environment.wind_speed=5,15 --vary environment.wind_direction_deg=0,90,180,270 \\
        [--set vessel.x0=0 ...] [--workers N | --scheduler tcp://HOST:8786] --out DIR [--resume]
    python orchestration/sweep.py --system pid_sf --samples 50 --seed 1 \\
        --vary environment.wind_speed=0:20 --vary environment.wind_direction_deg=0:360 --out DIR

Every combination of the ``--vary`` values (cartesian product), or every one of ``--samples`` random
draws, is one independent co-simulation (:func:`orchestration.run.run_system`) and one Dask task, run
on a ``distributed.LocalCluster`` of worker processes (one per core, ``--workers`` to set, one thread
each) or on the existing cluster at ``--scheduler``. The client builds the FMUs once and sends
their bytes to the workers (a worker plugin: workers that join later get them too; no shared
filesystem needed, no worker ever builds). A worker that dies mid-run loses nothing: Dask runs its
tasks again on the others. Outputs in DIR:

* ``runs/<run_id>/`` -- each run's results.csv, metadata.json, metrics.json (``run_id`` =
  ``<index>-<hash>``, the hash over system, experiment, --set and parameter values: deterministic);
* ``sweep.csv`` -- one row per run (parameters, status, error, wall time, flattened metrics),
  appended as runs complete, so an interrupted sweep keeps its finished rows;
* ``sweep.json`` -- the sweep's definition, checked by ``--resume`` (which runs only the runs that
  are missing from sweep.csv or did not end ``ok``);
* ``capability.png`` -- when wind speed and wind direction are both varied: the maximum horizontal
  excursion against wind direction, one curve per wind speed (DP-capability style polar plot).

The capability metrics are ``xy.max_excursion = max_t sqrt(e_x(t)^2 + e_y(t)^2)`` [m], the largest
distance of the ship from its set-point, and ``xy.max_excursion_2nd_half``, the same over the second
half of the run (station keeping after the approach from the initial pose), from each run's rows.
See docs/sweeps.md.

Exit status: 0 all runs ok, 2 some runs failed (recorded in sweep.csv), 1 bad input.
"""

from dataclasses import dataclass, field
import csv
from datetime import datetime, timezone
import hashlib
import io
import itertools
import json
import logging
import math
import os
import socket
import sys
import threading
import time
import uuid
from pathlib import Path

if __package__ in (None, ""):   # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestration.build import DEFAULT_OUT  # noqa: E402
from orchestration.errors import CosimError, SystemFileError  # noqa: E402

CSV_NAME, SPEC_NAME, FIGURE_NAME = "sweep.csv", "sweep.json", "capability.png"
WIND_SPEED, WIND_DIRECTION = "environment.wind_speed", "environment.wind_direction_deg"
XY_EXCURSION = "xy.max_excursion"               # max_t |e_xy(t)| over the whole run
XY_HOLD = "xy.max_excursion_2nd_half"            # ... over its second half (station keeping)
# the columns before the parameters and between parameters and metrics
HEAD = ["run_id"]
STATUS = ["status", "error", "wall_time_s", "sim_wall_time_s", "worker", "finished_at"]
# what a run reached and started from, and the plant it ran (issue 11: plant.* parameters)
T_END, PLANT_DELAYS = "t_end", "plant.delays"
INITIAL = ("x.initial", "y.initial", "psi.initial")      # |e(t_0)| per DOF [m, m, rad]
PLANT = "plant."                                         # orchestration.system.PLANT_PREFIX


# ---- the sweep's definition ----------------------------------------------------------------------

def close_quietly(own):
    """Close a client and cluster this module started (``own = (client, cluster or None)``).

    Workers may still send a heartbeat while the cluster closes; its "Stream is closed" traceback
    says nothing about the runs, so the shutdown is kept quiet."""
    quiet = [logging.getLogger(n) for n in ("distributed", "tornado")]
    levels = [q.level for q in quiet]
    for q in quiet:
        q.setLevel(logging.CRITICAL)
    try:
        own[0].close()
        if own[1] is not None:
            own[1].close()
    finally:
        for q, level in zip(quiet, levels):
            q.setLevel(level)

def _value(text):
    """A parameter value: a float when it reads as one, else the string (like cosim.py --set)."""
    text = text.strip()
    try:
        return float(text)
    except ValueError:
        return text


@dataclass(frozen=True)
class Vary:
    """One ``--vary comp.var=...``: a list of values, or a range ``lo:hi`` for random draws."""
    ref: str
    values: tuple = ()
    low: float | None = None
    high: float | None = None

    @property
    def is_range(self):
        return self.low is not None

    def spec(self):
        return {"ref": self.ref, "range": [self.low, self.high]} if self.is_range else \
            {"ref": self.ref, "values": list(self.values)}


def parse_vary(item):
    """``comp.var=v1,v2,...`` or ``comp.var=lo:hi`` -> :class:`Vary` (SystemFileError if malformed)."""
    ref, sep, rhs = item.partition("=")
    ref = ref.strip()
    if not sep or "." not in ref or not ref.split(".", 1)[0] or not ref.split(".", 1)[1] or not rhs.strip():
        raise SystemFileError(f"--vary {item!r}: expected component.variable=v1,v2,... or "
                              f"component.variable=lo:hi")
    if ":" in rhs and "," not in rhs:
        parts = rhs.split(":")
        try:
            low, high = (float(p) for p in parts)
        except ValueError:
            raise SystemFileError(f"--vary {item!r}: a range is lo:hi with two numbers") from None
        if not (math.isfinite(low) and math.isfinite(high) and high >= low):
            raise SystemFileError(f"--vary {item!r}: a range needs finite lo <= hi")
        return Vary(ref, low=low, high=high)
    values = tuple(_value(v) for v in rhs.split(","))
    if any(v == "" for v in values):
        raise SystemFileError(f"--vary {item!r}: empty value in the list")
    if len(set(values)) != len(values):
        raise SystemFileError(f"--vary {item!r}: a value is repeated")
    return Vary(ref, values=values)


def plan(varies, samples=None, seed=0):
    """The runs' parameter dicts: the cartesian product, or ``samples`` random draws.

    With ``samples``, a range ``lo:hi`` is drawn uniformly in [lo, hi) and a list uniformly among
    its values, from ``numpy.random.default_rng(seed)``, run after run in ``--vary`` order.
    """
    refs = [v.ref for v in varies]
    if len(set(refs)) != len(refs):
        raise SystemFileError(f"--vary names a parameter twice: {refs}")
    if not varies:
        raise SystemFileError("nothing to sweep: give at least one --vary comp.var=...")
    if samples is None:
        ranges = [v.ref for v in varies if v.is_range]
        if ranges:
            raise SystemFileError(f"--vary {ranges[0]}=lo:hi is a range for random draws: "
                                  f"give --samples N (or list the values v1,v2,...)")
        return [dict(zip(refs, combo)) for combo in itertools.product(*(v.values for v in varies))]
    import numpy as np

    if samples < 1:
        raise SystemFileError(f"--samples must be >= 1, got {samples}")
    rng = np.random.default_rng(seed)
    runs = []
    for _ in range(samples):
        run = {}
        for v in varies:
            if v.is_range:
                run[v.ref] = float(rng.uniform(v.low, v.high))
            else:
                run[v.ref] = v.values[int(rng.integers(len(v.values)))]
        runs.append(run)
    return runs


def run_ids(system, experiment, runs, fixed=None):
    """Deterministic ids ``<index>-<sha1[:8]>`` over system, experiment, the fixed start values and
    each run's parameters."""
    width = max(3, len(str(len(runs) - 1)))
    ids = []
    for i, params in enumerate(runs):
        key = {"system": system, "experiment": experiment, "params": params}
        if fixed:
            key["set"] = fixed
        key = json.dumps(key, sort_keys=True)
        ids.append(f"{i:0{width}d}-{hashlib.sha1(key.encode()).hexdigest()[:8]}")
    return ids


# ---- one run (executed on a worker) --------------------------------------------------------------
_ONE_AT_A_TIME = threading.Lock()   # pythonfmu FMUs share the process's interpreter: one co-simulation


def flatten(metrics):
    """``{'x': {'IAE': 1.0}}`` -> ``{'x.IAE': 1.0}``."""
    return {f"{group}.{name}": value for group, values in metrics.items() for name, value in values.items()}


def _eta_d(result):
    """The controller's set-point (start values, else the controller FMU's defaults)."""
    ctrl = result.system.components.get("controller")
    if ctrl is None:
        return (0.0, 0.0, 0.0)
    defaults = {}
    fmu = result.metadata.get("components", {}).get("controller", {}).get("fmu")
    if fmu:
        from fmpy import read_model_description

        defaults = {v.name: v.start for v in read_model_description(fmu).modelVariables}
    return tuple(float(ctrl.start.get(var, defaults.get(var) or 0.0)) for var in ("x_d", "y_d", "psi_d"))


def xy_excursion(result):
    """Horizontal excursion ``|e_xy| = sqrt(e_x^2 + e_y^2)`` [m]: ``{XY_EXCURSION: max over the
    rows the run produced, XY_HOLD: max over t >= (t_start + t_stop) / 2}`` (NaN without rows).

    The second-half maximum measures station keeping once the approach from the initial pose is
    over (the catalogue's runs start 11 m off the set-point, which dominates the whole-run max).
    """
    import numpy as np

    from orchestration import metrics as metrics_mod

    res = result.results
    if res is None or len(res) < 1:
        return {XY_EXCURSION: math.nan, XY_HOLD: math.nan}
    e = metrics_mod.errors(res, _eta_d(result))
    exy = np.hypot(e["x"], e["y"])
    exp = result.system.experiment
    late = res["time"] >= 0.5 * (exp["start_time"] + exp["stop_time"]) - 1e-9
    return {XY_EXCURSION: float(np.max(exy)), XY_HOLD: float(np.max(exy[late])) if late.any() else math.nan}


def run_extras(result):
    """``{T_END: last time reached [s], 'x.initial', 'y.initial', 'psi.initial': |e(t_0)| [m, m, rad],
    PLANT_DELAYS: JSON of the connection delays a plant override produced (empty without one)}``."""
    from orchestration import metrics as metrics_mod

    plant = result.system.notes.get("plant")
    out = {T_END: math.nan, **{k: math.nan for k in INITIAL},
           PLANT_DELAYS: json.dumps(plant["delays"], sort_keys=True) if plant else ""}
    res = result.results
    if res is not None and len(res) >= 1:
        out[T_END] = float(res["time"][-1])
        e = metrics_mod.errors(res[:1], _eta_d(result))
        out.update({k: float(abs(e[k.split(".")[0]][0])) for k in INITIAL})
    return out


@dataclass(frozen=True)
class FMUPack:
    """The sweep's FMUs as bytes, sent to every worker once (:class:`FMUPackPlugin`; no shared
    filesystem needed)."""
    files: dict                 # catalogue name -> FMU bytes
    sha256: dict                # catalogue name -> SHA-256 of those bytes

    @classmethod
    def of(cls, paths):
        files = {n: Path(p).read_bytes() for n, p in paths.items()}
        return cls(files, {n: hashlib.sha256(b).hexdigest() for n, b in files.items()})

    @property
    def digest(self):
        return hashlib.sha256(json.dumps(self.sha256, sort_keys=True).encode()).hexdigest()[:16]

    def materialize(self, root=None):
        """Write the FMUs into ``<tmp>/dpcosim-sweep-fmus/<digest>/`` (once per machine); its path.

        Each file is written to a private temporary name and renamed into place, so worker
        processes of one machine never see a half-written FMU.
        """
        folder = _folder(self.digest, root)
        folder.mkdir(parents=True, exist_ok=True)
        for name, blob in self.files.items():
            dest = folder / f"{name}.fmu"
            if dest.exists() and dest.stat().st_size == len(blob):
                continue
            tmp = folder / f".{name}.{os.getpid()}.{uuid.uuid4().hex[:6]}.tmp"
            tmp.write_bytes(blob)
            os.replace(tmp, dest)
        return folder


def _folder(digest, root=None):
    import tempfile

    return Path(root or tempfile.gettempdir()) / "dpcosim-sweep-fmus" / digest


@dataclass(frozen=True)
class FMUPackRef:
    """What a task gets instead of the FMUs' bytes: the pack's names and digest. The bytes reach
    every worker through :class:`FMUPackPlugin` (workers that join later included), so a task
    depends on no scattered data, which a worker killed mid-run would take with it (Dask cannot
    recover scattered data; the tasks needing it would be lost)."""
    files: tuple                # catalogue names
    digest: str

    def materialize(self, root=None):
        folder = _folder(self.digest, root)
        missing = [n for n in self.files if not (folder / f"{n}.fmu").is_file()]
        if missing:
            raise RuntimeError(f"the sweep's FMUs {missing} are not on this worker ({folder}): its "
                               f"FMUPackPlugin did not run")
        return folder


try:                                    # distributed is the optional Dask part
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:                     # pragma: no cover - without distributed there is no sweep
    _WorkerPlugin = object


class FMUPackPlugin(_WorkerPlugin):
    """Writes an :class:`FMUPack` onto every worker of the cluster, when registered and on every
    worker that joins later (the scheduler keeps worker plugins: a worker its nanny restarts after
    a crash gets the FMUs too)."""

    def __init__(self, pack):
        self.pack = pack
        self.name = f"dpcosim-fmus-{pack.digest}"

    def setup(self, worker):
        self.pack.materialize()


def distribute(client, pack):
    """Register the pack's plugin on ``client``'s cluster; the :class:`FMUPackRef` tasks get."""
    if pack is None:
        return None
    client.register_plugin(FMUPackPlugin(pack), name=f"dpcosim-fmus-{pack.digest}")
    return FMUPackRef(tuple(pack.files), pack.digest)


def failure_row(fut):
    """(status, error) of a task that did not finish: its exception's type and text, or, for a task
    Dask gave up on without one (lost, cancelled), its future's status."""
    try:
        exc = fut.exception()
    except BaseException as cancelled:      # CancelledError
        exc = cancelled
    if exc is None:
        return fut.status, f"the task was {fut.status}"
    return type(exc).__name__, " ".join(str(exc).split())


def execute(system, out, start, experiment=None, fmus=None, plot=False, row=None):
    """Run one co-simulation of a Dask task (a sweep's, a robustness map's, a capability search's):
    one at a time per worker process, on the client's FMUs (an :class:`FMUPack`) when given, never
    raising for the run's own error. Adds ``wall_time_s``, ``status``, ``error`` and
    ``finished_at`` to ``row`` (a dict); returns ``(result or None, error or None)``."""
    from orchestration import run as run_mod

    experiment = experiment or {}
    t0 = time.perf_counter()
    result = None
    with _ONE_AT_A_TIME:
        try:
            kwargs = {}
            if fmus is not None:
                folder = fmus.materialize()
                kwargs["fmus"] = {n: folder / f"{n}.fmu" for n in fmus.files}
            result = run_mod.run_system(system, out=out, stop_time=experiment.get("stop_time"),
                                        step_size=experiment.get("step_size"),
                                        algorithm=experiment.get("algorithm"), start=start, plot=plot,
                                        raise_errors=False, **kwargs)
            error = result.error
        except Exception as exc:   # a run's failure is its row's status, never the caller's
            error = exc
    if row is not None:
        row["wall_time_s"] = time.perf_counter() - t0
        row["status"] = "ok" if error is None else type(error).__name__
        row["error"] = " ".join(str(error or "").split())
        row["finished_at"] = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
    return result, error


def run_one(run_id, system, params, out_dir, experiment=None, fmus=None, plot=False, fixed=None):
    """Run one co-simulation of the sweep and return its sweep.csv row (never raises for a run error).

    ``experiment``: ``{'stop_time', 'step_size', 'algorithm'}`` overrides (None = the system's);
    ``fixed``: start values common to every run of the sweep (``--set``). ``fmus``: an :class:`FMUPack` (the client built the FMUs once before submitting): the run uses
    exactly those files, and a worker never builds FMUs, so that workers never race to write them.
    Without it, run_system's own build-if-stale applies (single process use only).
    """
    row = {"run_id": run_id, **params, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    result, error = execute(system, Path(out_dir) / "runs" / run_id, {**(fixed or {}), **params},
                            experiment, fmus, plot, row)
    if result is not None:
        row["sim_wall_time_s"] = result.metadata.get("wall_time_s")
        row.update(flatten(result.metrics))
        try:
            row.update(xy_excursion(result))
        except Exception:
            row.update({XY_EXCURSION: math.nan, XY_HOLD: math.nan})
        try:
            row.update(run_extras(result))
        except Exception:
            pass
    return row


# ---- sweep.csv -----------------------------------------------------------------------------------
def metric_columns():
    """The flattened metric columns, in metrics.py's order (from a tiny synthetic run)."""
    import numpy as np

    from orchestration import metrics as metrics_mod

    names = ["time", "vessel.x", "vessel.y", "vessel.psi", "vessel.tau_x", "vessel.tau_y", "vessel.tau_n"]
    a = np.zeros(3, dtype=[(n, float) for n in names])
    a["time"] = [0.0, 0.1, 0.2]
    a["vessel.x"] = [1.0, 0.5, 0.0]
    cols = list(flatten(metrics_mod.compute(a)))
    return [XY_EXCURSION, XY_HOLD] + cols + [T_END, *INITIAL, PLANT_DELAYS]


def columns(params):
    return HEAD + list(params) + STATUS + metric_columns()


def read_csv(path):
    """Rows of an existing sweep.csv (or the capability analysis' runs.csv) as dicts of strings
    (empty list if absent).

    A line that is not a row of the file is a SystemFileError naming the file and the line (and
    what is wrong with it): another number of fields than the header (a line cut short or two run
    together), a NUL byte or bytes that are not UTF-8, an unterminated quote, an empty run_id; a
    header without run_id or status. A --resume must not drop or misread a finished run silently:
    repair or delete the line (its run is then run again)."""
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()

    def bad(line, what):
        return SystemFileError(f"{path}, line {line}: {what}; repair or delete that line (its run is then "
                               f"run again), or start again with --overwrite")

    for n, raw in enumerate(data.split(b"\n"), start=1):
        try:
            raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise bad(n, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
        if b"\0" in raw:
            raise bad(n, "contains a NUL byte")
    reader = csv.reader(io.StringIO(data.decode("utf-8"), newline=""), strict=True)
    rows, header, line = [], None, 0
    try:
        for fields in reader:
            start, line = line + 1, reader.line_num
            if header is None:
                header = fields
                missing = [c for c in ("run_id", "status") if c not in header]
                if missing:
                    raise bad(start, f"the header has no {' or '.join(missing)} column: {','.join(header)[:200]!r}")
                continue
            if not fields:                      # a blank line (csv.DictReader skipped them too)
                continue
            if len(fields) != len(header):
                raise bad(start, f"{len(fields)} fields where the header has {len(header)}: "
                                 f"{','.join(fields)[:200]!r}")
            row = dict(zip(header, fields))
            if not row["run_id"]:
                raise bad(start, "an empty run_id")
            rows.append(row)
    except csv.Error as exc:
        raise bad(line + 1, f"not CSV ({exc})") from None
    return rows


def _cell(value):
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)      # exact round trip
    return value


class CSVWriter:
    """sweep.csv written row by row (flushed each time); ``rewrite`` replaces it atomically."""

    def __init__(self, path, fieldnames, keep=()):
        self.path, self.fieldnames = Path(path), list(fieldnames)
        self.rewrite(keep)
        self._f = open(self.path, "a", newline="")
        self._w = csv.DictWriter(self._f, self.fieldnames, extrasaction="ignore")

    def rewrite(self, rows):
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, self.fieldnames, extrasaction="ignore")
            w.writeheader()
            for row in rows:
                w.writerow({k: _cell(row.get(k)) for k in self.fieldnames})
        os.replace(tmp, self.path)

    def append(self, row):
        self._w.writerow({k: _cell(row.get(k)) for k in self.fieldnames})
        self._f.flush()

    def close(self):
        self._f.close()


# ---- progress ------------------------------------------------------------------------------------
class Bar:
    """Runs done / total on stderr as one updating line with the rate and an ETA
    (orchestration.progress: a tqdm bar on a terminal, a few plain lines otherwise).

    ``note(text)`` adds a remark to the line (the capability analysis: the runs so far)."""

    def __init__(self, total, label="sweep", stream=None, unit="runs"):
        from .progress import Progress
        self.total, self.label = total, label
        self.done = self.failed = 0
        self._p = Progress(total, label, unit=unit, stream=stream)

    def update(self, ok):
        self.done += 1
        self.failed += 0 if ok else 1
        self._p.update_to(self.done, failed=self.failed)

    def note(self, text):
        self._p.note(text)

    def close(self):
        self._p.close()


# ---- the sweep -----------------------------------------------------------------------------------
@dataclass
class SweepResult:
    out_dir: Path
    params: list                      # varied parameter names, in --vary order
    rows: list                        # every run's row (sweep.csv order), values parsed
    executed: list                    # run_ids run by this call
    wall_time_s: float                # first submission to last result (cluster start not included)
    setup_time_s: float               # cluster start (if made here) and FMU broadcast
    figure: Path | None = None
    spec: dict = field(default_factory=dict)

    @property
    def failed(self):
        return [r for r in self.rows if r.get("status") != "ok"]


def _parsed(row):
    out = {}
    for k, v in row.items():
        if isinstance(v, str) and k not in ("run_id", "status", "error", "worker", "finished_at", PLANT_DELAYS):
            try:
                v = float(v) if v != "" else math.nan
            except ValueError:
                pass
        out[k] = v
    return out


def _client(workers=None, scheduler=None):
    """(client, cluster or None): the cluster at ``scheduler``, else a LocalCluster of processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    n = workers or os.cpu_count() or 1
    # silence_logs: worker warnings at shutdown (heartbeats to a closing scheduler) are noise; errors show
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_sweep(system, varies, out, samples=None, seed=0, stop_time=None, step_size=None, algorithm=None,
              start=None, workers=None, scheduler=None, client=None, resume=False, overwrite=False,
              fmu_dir=DEFAULT_OUT, plot_runs=False, figure=True, progress=True, label=None, priority=None):
    """Run a sweep (see the module docstring) and return a :class:`SweepResult`.

    ``varies``: :class:`Vary` objects or ``--vary`` strings; ``start``: start values
    ``{'comp.var': value}`` common to every run (``--set``). ``client``: an existing
    ``distributed.Client`` (else one is made from ``scheduler`` or a LocalCluster of ``workers``).
    ``resume``: run only the runs missing from ``out/sweep.csv`` or not ``ok`` there; the sweep's
    definition must be the one recorded in ``out/sweep.json``. Without ``resume`` an existing
    sweep.csv is an error unless ``overwrite``. ``label``: the progress bar's label. ``priority``: a
    function of a run's parameters -> int; Dask starts runs of higher priority first (the ids and
    sweep.csv's order stay those of the plan).
    """
    from distributed import as_completed

    from orchestration import system as system_mod
    from orchestration.build import ensure_fmus

    varies = [parse_vary(v) if isinstance(v, str) else v for v in varies]
    out = Path(out).resolve()
    sysdef = system_mod.with_overrides(system_mod.load(system), stop_time, step_size, algorithm)
    for v in varies:
        if v.ref.startswith(PLANT):            # a plant override: check every value (or both ends)
            for value in ((v.low, v.high) if v.is_range else v.values):
                system_mod.with_overrides(sysdef, start={v.ref: value})
            continue
        if v.ref.split(".", 1)[0] not in sysdef.components:
            raise SystemFileError(f"--vary {v.ref}: {v.ref.split('.', 1)[0]!r} is not a component of system "
                                  f"{sysdef.name} ({', '.join(sysdef.components)})")
    start = dict(start or {})
    both = sorted(set(start) & {v.ref for v in varies})
    if both:
        raise SystemFileError(f"{both[0]} is both --set and --vary")
    system_mod.with_overrides(sysdef, start=start)       # checks the --set component names
    experiment = {k: sysdef.experiment[k] for k in ("start_time", "stop_time", "step_size", "algorithm")}
    runs = plan(varies, samples, seed)
    ids = run_ids(str(system), experiment, runs, start)
    params = [v.ref for v in varies]
    spec = {"system": str(system), "experiment": experiment, "set": start, "vary": [v.spec() for v in varies],
            "samples": samples, "seed": seed if samples is not None else None, "runs": len(runs)}

    csv_path, spec_path = out / CSV_NAME, out / SPEC_NAME
    keep = []
    if csv_path.exists() and not overwrite:
        if not resume:
            raise SystemFileError(f"{csv_path} exists: --resume to complete that sweep, --overwrite to "
                                  f"start it again, or choose another --out")
        old = json.loads(spec_path.read_text()) if spec_path.exists() else {}
        old_spec = {k: old.get(k) for k in spec}
        if old_spec != spec:
            raise SystemFileError(f"--resume: {spec_path} records another sweep "
                                  f"({json.dumps(old_spec)}) than this command line ({json.dumps(spec)})")
        wanted = set(ids)
        keep = [r for r in read_csv(csv_path) if r.get("run_id") in wanted and r.get("status") == "ok"]
    else:
        old = {}
    done = {r["run_id"] for r in keep}
    todo = [(i, rid, p) for i, (rid, p) in enumerate(zip(ids, runs)) if rid not in done]

    # build the FMUs once, here, before any worker needs them; the workers get these very files
    names = sorted({c.fmu for c in sysdef.components.values() if not c.fmu.endswith(".fmu")})
    pack = FMUPack.of({n: p for n, p in ensure_fmus(fmu_dir, quiet=True).items() if n in names}) \
        if names and todo else None
    out.mkdir(parents=True, exist_ok=True)
    record = {**spec, "fmus_sha256": old.get("fmus_sha256"), "history": old.get("history", [])}
    if pack is not None:
        if resume and old.get("fmus_sha256") not in (None, pack.sha256):
            print(f"warning: the FMUs changed since this sweep began (see {spec_path}): the runs done "
                  f"now use the new ones; --overwrite runs the whole sweep again", file=sys.stderr)
        record["fmus_sha256"] = pack.sha256
    record["history"].append({"started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                              "runs": len(todo), "resume": bool(resume and old)})
    spec_path.write_text(json.dumps(record, indent=1))

    writer = CSVWriter(csv_path, columns(params), keep)
    finished = {r["run_id"]: r for r in keep}
    own = None
    t_setup = time.perf_counter()
    t0 = None
    try:
        if todo:
            if client is None:
                client, cluster = _client(workers, scheduler)
                own = (client, cluster)
            bar = Bar(len(todo), label=label or f"{sysdef.name} sweep") if progress else None
            token = uuid.uuid4().hex[:8]     # unique keys: several sweeps may share a cluster
            exp_over = {"stop_time": stop_time, "step_size": step_size, "algorithm": algorithm}
            pack_f = distribute(client, pack)     # a plugin, not scattered data: survives a dead worker
            t0 = time.perf_counter()
            futures = {client.submit(run_one, rid, str(system), p, str(out), exp_over, pack_f, plot_runs,
                                     start, key=f"run_one-{rid}-{token}", pure=False,
                                     priority=priority(p) if priority else 0): (rid, p)
                       for _, rid, p in todo}
            for fut in as_completed(futures):
                rid, p = futures[fut]
                if fut.status == "finished":
                    row = fut.result()
                else:                 # the task itself failed (e.g. its worker died: KilledWorker)
                    status, error = failure_row(fut)
                    row = {"run_id": rid, **p, "status": status, "error": error,
                           "finished_at": datetime.now(timezone.utc).isoformat(timespec="milliseconds")}
                fut.release()
                writer.append(row)
                finished[rid] = row
                if bar:
                    bar.update(row["status"] == "ok")
    finally:
        t_end = time.perf_counter()
        wall = t_end - t0 if t0 is not None else 0.0
        setup = (t0 if t0 is not None else t_end) - t_setup
        # sweep order, atomically; anything not finished stays missing (a later --resume runs it)
        writer.close()
        writer.rewrite([finished[r] for r in ids if r in finished])
        if own:
            close_quietly(own)
    planned = dict(zip(ids, runs))
    rows = [_parsed(finished[r]) for r in ids if r in finished]
    for r in rows:
        r.update(planned[r["run_id"]])     # parameters as planned (a string value stays a string)
    result = SweepResult(out, params, rows, [rid for _, rid, _ in todo], wall, setup, spec=spec)
    if figure and WIND_SPEED in params and WIND_DIRECTION in params:
        result.figure = capability_figure(rows, out / FIGURE_NAME, title=f"{sysdef.name}, "
                                          f"{experiment['stop_time']:g} s")
    return result


# ---- capability figure ---------------------------------------------------------------------------
def capability_figure(rows, path, title=""):
    """DP-capability-style polar figure: excursion against wind direction, a curve per wind speed.

    Two panels: ``xy.max_excursion`` (whole run) and ``xy.max_excursion_2nd_half`` (station
    keeping). North up, clockwise; the angle is the direction the wind comes from. Runs sharing a
    wind speed and direction (other parameters varied too) are reduced to their maximum (the worst
    case). A failed run is a red cross at the excursion it reached before failing (when it produced
    rows). Random draws (no grid of speeds) are a scatter coloured by wind speed.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(14, 7), subplot_kw={"projection": "polar"})
    for ax, (metric, label) in zip(axes, ((XY_EXCURSION, "whole run"), (XY_HOLD, "second half of the run"))):
        _capability_axes(ax, rows, metric, plt)
        ax.set_title(f"max |e_xy| [m], {label}", pad=24)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="center right", title="wind speed")
    fig.suptitle(f"DP capability{': ' + title if title else ''} -- horizontal excursion against the "
                 f"direction the wind comes from (north up, clockwise)")
    fig.subplots_adjust(left=0.04, right=0.86, wspace=0.3)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def _capability_axes(ax, rows, metric, plt):
    import numpy as np

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return math.nan

    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    pts = [(num(r[WIND_SPEED]), num(r[WIND_DIRECTION]) % 360.0, num(r.get(metric)), r.get("status") == "ok")
           for r in rows]
    pts = [p for p in pts if math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2])]
    speeds = sorted({p[0] for p in pts})
    if len(speeds) <= 12 and len(pts) >= 2 * len(speeds):
        cmap = plt.get_cmap("tab10" if len(speeds) <= 10 else "viridis")
        for i, s in enumerate(speeds):
            cell = {}
            for sp, d, m, ok in pts:
                if sp == s:
                    prev = cell.get(d, (-math.inf, True))
                    cell[d] = (max(prev[0], m), prev[1] and ok)
            dirs = sorted(cell)
            th, r = list(dirs), [cell[d][0] for d in dirs]
            gaps = np.diff(dirs + [dirs[0] + 360.0]) if len(dirs) > 2 else None
            if gaps is not None and gaps.max() <= 1.5 * gaps.min():    # directions all round: close it
                th, r = th + [th[0]], r + [r[0]]
            color = cmap(i) if len(speeds) <= 10 else cmap(i / max(len(speeds) - 1, 1))
            ax.plot(np.radians(th), r, "-o", color=color, label=f"{s:g} m/s")
            bad = [d for d in dirs if not cell[d][1]]
            if bad:
                ax.plot(np.radians(bad), [cell[d][0] for d in bad], "x", color="red", ms=12, mew=2)
    elif pts:
        sc = ax.scatter(np.radians([p[1] for p in pts]), [p[2] for p in pts], c=[p[0] for p in pts],
                        cmap="viridis", s=18)
        plt.colorbar(sc, ax=ax, pad=0.12, shrink=0.7, label="wind speed [m/s]")
        bad = [p for p in pts if not p[3]]
        if bad:
            ax.plot(np.radians([p[1] for p in bad]), [p[2] for p in bad], "x", color="red", ms=10)
    if any(not p[3] for p in pts):
        ax.plot([], [], "x", color="red", ms=10, mew=2, label="run failed\n(excursion until then)")
    ax.set_rlim(0, None)


# ---- the table -----------------------------------------------------------------------------------
TABLE_METRICS = ((XY_EXCURSION, "max|e_xy|", ".3g"), (XY_HOLD, "2nd-half", ".3g"), ("x.max_excursion", "max|x|", ".3g"),
                 ("y.max_excursion", "max|y|", ".3g"), ("psi.max_excursion_deg", "max|psi|deg", ".3g"),
                 ("x.IAE", "IAE x", ".4g"), ("y.IAE", "IAE y", ".4g"), ("psi.IAE", "IAE psi", ".4g"))


def table(result, max_error=110):
    """Plain-text table: one line per run (parameters, status, main metrics, wall time)."""
    def fmt(v, spec):
        if isinstance(v, float):
            return "-" if math.isnan(v) else format(v, spec)
        return str(v)

    short = {p: p.split(".", 1)[1] for p in result.params}
    head = ["run_id"] + [short[p] for p in result.params] + ["status"] + [t[1] for t in TABLE_METRICS] + ["wall[s]"]
    lines = []
    for r in result.rows:
        cells = [r["run_id"]] + [fmt(r.get(p), "g") for p in result.params] + [r.get("status", "")]
        cells += [fmt(r.get(k, math.nan), spec) for k, _, spec in TABLE_METRICS]
        cells.append(fmt(r.get("wall_time_s", math.nan), ".2f"))
        lines.append(cells)
    widths = [max(len(h), *(len(c[i]) for c in lines)) if lines else len(h) for i, h in enumerate(head)]
    buf = io.StringIO()
    buf.write("  ".join(h.rjust(w) for h, w in zip(head, widths)) + "\n")
    for c in lines:
        buf.write("  ".join(x.rjust(w) for x, w in zip(c, widths)) + "\n")
    errors = [(r["run_id"], r.get("error", "")) for r in result.rows if r.get("status") != "ok"]
    for rid, err in errors:
        buf.write(f"{rid}: {err[:max_error] + ('...' if len(err) > max_error else '')}\n")
    buf.write("max|e_xy| = max_t sqrt(e_x^2 + e_y^2) [m] (2nd-half: over the second half of the run); "
              "max|x|, max|y| [m]; IAE [m s, rad s]")
    return buf.getvalue()


# ---- command line --------------------------------------------------------------------------------
def main(argv=None):
    from orchestration import cli
    p = cli.ArgumentParser(description="Sweep a system's parameters on Dask: one co-simulation per "
                                "combination (or random sample), results in DIR/sweep.csv.")
    p.add_argument("--system", help="catalogue name or path to a system .toml (default with --resume: "
                   "the one in DIR/sweep.json)")
    p.add_argument("--vary", action="append", metavar="COMP.VAR=V1,V2,...|LO:HI",
                   help="parameter values (repeatable; product of all); LO:HI = uniform draws with --samples")
    p.add_argument("--samples", type=int, help="N random draws instead of the cartesian product")
    p.add_argument("--seed", type=int, default=0, help="random seed of --samples (default 0)")
    p.add_argument("--set", action="append", metavar="COMP.VAR=VALUE",
                   help="start value common to every run (repeatable), as in cosim.py")
    p.add_argument("--stop-time", type=float, help="override the stop time [s]")
    p.add_argument("--step-size", type=float, help="override the communication step [s]")
    p.add_argument("--algorithm", choices=("jacobi", "gauss-seidel"), help="master ordering")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="use the Dask cluster at this scheduler address")
    p.add_argument("--out", required=True, help="sweep folder (sweep.csv, sweep.json, runs/, capability.png)")
    p.add_argument("--resume", action="store_true", help="run only the runs missing or failed in DIR/sweep.csv")
    p.add_argument("--overwrite", action="store_true", help="start again even if DIR/sweep.csv exists")
    p.add_argument("--fmu-dir", default=str(DEFAULT_OUT),
                   help="where the client builds the FMUs (default build/fmus); the workers are sent "
                   "copies of them")
    p.add_argument("--plot-runs", action="store_true", help="draw each run's figures too")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    args = p.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        p.error("--workers must be >= 1")
    try:
        if args.resume and (args.system is None or not args.vary):
            spec_path = Path(args.out) / SPEC_NAME
            if not spec_path.exists():
                raise SystemFileError(f"--resume without --system/--vary needs {spec_path}")
            spec = json.loads(spec_path.read_text())
            args.system = args.system or spec["system"]
            args.vary = args.vary or [f"{v['ref']}=" + (f"{v['range'][0]!r}:{v['range'][1]!r}" if "range" in v
                                      else ",".join(str(x) for x in v["values"])) for v in spec["vary"]]
            if args.samples is None and spec["samples"] is not None:
                args.samples, args.seed = spec["samples"], spec["seed"]
            if not args.set and spec.get("set"):
                args.set = [f"{k}={v}" for k, v in spec["set"].items()]
            for key in ("stop_time", "step_size", "algorithm"):
                if getattr(args, key) is None:
                    setattr(args, key, spec["experiment"][key])
        if not args.system or not args.vary:
            p.error("--system and at least one --vary are required")
        from orchestration.cosim import parse_set

        result = run_sweep(args.system, args.vary, args.out, samples=args.samples, seed=args.seed,
                           start=parse_set(args.set),
                           stop_time=args.stop_time, step_size=args.step_size, algorithm=args.algorithm,
                           workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                           overwrite=args.overwrite, fmu_dir=args.fmu_dir, plot_runs=args.plot_runs)
    except CosimError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\ninterrupted: the finished runs are kept in {Path(args.out) / CSV_NAME}; "
              f"--resume --out {args.out} runs the rest", file=sys.stderr)
        return 130
    print(table(result))
    n_fail = len(result.failed)
    print(f"{len(result.rows)} runs ({len(result.executed)} run now, {len(result.rows) - len(result.executed)} "
          f"kept), {len(result.rows) - n_fail} ok, {n_fail} failed; wall time {result.wall_time_s:.2f} s "
          f"(+ {result.setup_time_s:.2f} s cluster start and FMU broadcast)")
    print(f"results in {result.out_dir / CSV_NAME}" +
          (f", capability figure {result.figure}" if result.figure else ""))
    return 2 if n_fail else 0


if __name__ == "__main__":
    # run the module's own copy, so that Dask pickles run_one by reference (orchestration.sweep),
    # not by value from __main__
    from orchestration.sweep import main as _main
    sys.exit(_main())
