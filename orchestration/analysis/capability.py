"""DP capability analysis: DNV-ST-0111 Level 3 style (time domain, on Dask) against a Level 1 style
quasi-static reference. Command line: ``python orchestration/capability.py`` (docs/capability.md).

For each heading of the environment relative to the ship (wind, waves and current collinear, coming
from ``theta`` degrees off the bow, positive to starboard) and each system (a catalogue system with
thrusters), the analysis finds the strongest environment of DNV-ST-0111 Table 2-1 in which the
ship keeps station:

* **Time domain** (Level 3 style). One co-simulation per trial environment, one Dask task each
  (orchestration/sweep.py's runner pieces: FMUs built once and broadcast, LocalCluster or
  ``--scheduler``). A run starts at the set-point (pose 0, at rest), with the environment on from
  t = 0, for ``stop_time`` (default 300 s); it **holds** when after ``transient_s`` (default 100 s)
  the horizontal distance from the set-point stays within ``position_m`` (5 m) and the heading
  error within ``heading_deg`` (3 deg) (:class:`Criterion`). Per heading the search is: the
  Beaufort number by a bracketing search: first calm water (one run per system, shared by every
  heading: a system that does not hold in calm water holds nowhere, and costs one run), then the
  quasi-static limit without factors as the first guess, one Beaufort number up (if it held) or
  down (if it failed), then bisection over BF 0-11 until two neighbours are bracketed, then
  ``bisect`` bisection steps on the wind speed between the highest Beaufort number that held and the
  next, with Hs, Tp and current interpolated along the table (:func:`dpcosim.environment.sea_state_at_wind`).
  When BF 1 fails the bisection runs between calm and BF 1. The search assumes that holding is
  monotone in the wind speed along the table.
* **Quasi-static** (Level 1 style, no simulation): the mean environmental load at the set-point
  (dpcosim.environment.svd_load at pose 0, at rest) against the allocation's capability
  (dpcosim.thrusters.Allocator: the thrust discs of the layout): the environment holds when
  ``-(load_factor * load + extra_load)`` is feasible for the allocator with every thruster's
  capacity times ``thrust_factor``. Level 1 of DNV-ST-0111: load factor 1.25 (dynamic allowance),
  miscellaneous thrust-loss factor 0.9; also computed bare (1, 1), the physical limit of a static
  hold. ``extra_load``: the plant's constant unmodelled load (the mismatched vessel's ``bias_*``),
  counted unfactored, since the time-domain plant has it too.

Resumable: every run has a deterministic id (hash over system, experiment, fixed start values,
criterion and the run's parameters); ``runs.csv`` gets a row as each run completes, and ``--resume``
replays each heading's search, taking every decided run from runs.csv and running only the rest.
A run is decided when it completed or diverged, or when it failed (an FMU error) after the criterion
was already violated in the judged window; any other failure is recorded (status, error) and ends
that heading's search, and --resume runs it again.

Outputs in ``--out``: ``runs.csv`` (every run), ``capability.csv`` (one row per heading),
``capability.png`` (polar plot), ``capability.txt`` (the short table), ``capability.json`` (the
definition, checked by --resume; wall time and run counts).
"""

from dataclasses import asdict, dataclass, field
import csv
from datetime import datetime, timezone
import hashlib
import json
import math
import os
import socket
import sys
import time
import uuid
from pathlib import Path

RUNS_CSV, HEADINGS_CSV, FIGURE, TABLE, SPEC = ("runs.csv", "capability.csv", "capability.png",
                                               "capability.txt", "capability.json")
#: environment start values of the capability analysis (beside the sea state of each run): the
#: dimensional eq. 36 (docs/notes.md) and the energy-equivalent regular wave
ENV_DEFAULTS = {"environment.disturbance": "svd", "environment.wave_drift_g": 1.0,
                "environment.wave_amplitude_rule": "energy", "environment.collinear": 1.0}
#: every run starts at the set-point, at rest
AT_SET_POINT = {"vessel.x0": 0.0, "vessel.y0": 0.0, "vessel.psi0": 0.0,
                "vessel.u0": 0.0, "vessel.v0": 0.0, "vessel.r0": 0.0}
DECIDED = ("ok", "DivergenceError")     # run outcomes the search uses (and --resume keeps)
RUN_COLUMNS = ["run_id", "system", "heading_deg", "stage", "wind_speed", "hs", "tp", "current_speed",
               "status", "decided", "holds", "max_pos_after_m", "max_heading_after_deg", "t_end", "error",
               "wall_time_s", "worker", "finished_at"]


# ---- the acceptance criterion ----------------------------------------------------------------------
@dataclass(frozen=True)
class Criterion:
    """Station keeping holds when, for t >= ``transient_s``, sqrt(e_x^2 + e_y^2) <= ``position_m``
    [m] and |e_psi| <= ``heading_deg`` [deg], over the whole rest of the run."""

    position_m: float = 5.0
    heading_deg: float = 3.0
    transient_s: float = 100.0

    def __post_init__(self):
        for name in ("position_m", "heading_deg", "transient_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"criterion {name} must be finite and >= 0, got {v!r}")

    def evaluate(self, results, eta_d=(0.0, 0.0, 0.0)):
        """``{'max_pos_after_m', 'max_heading_after_deg', 'holds'}`` for a results array (time,
        vessel.x, vessel.y, vessel.psi); NaN maxima and ``holds = False`` when the run ends before
        the transient is over."""
        import numpy as np

        t = results["time"]
        late = t >= self.transient_s - 1e-9
        if not late.any():
            return {"max_pos_after_m": math.nan, "max_heading_after_deg": math.nan, "holds": False}
        ex = results["vessel.x"][late] - eta_d[0]
        ey = results["vessel.y"][late] - eta_d[1]
        ep = np.mod(results["vessel.psi"][late] - eta_d[2] + math.pi, 2 * math.pi) - math.pi
        pos, head = float(np.max(np.hypot(ex, ey))), float(np.degrees(np.max(np.abs(ep))))
        return {"max_pos_after_m": pos, "max_heading_after_deg": head,
                "holds": bool(pos <= self.position_m and head <= self.heading_deg)}


# ---- quasi-static (Level 1 style) ------------------------------------------------------------------
LEVEL1 = (1.25, 0.9)      # DNV-ST-0111 Level 1: load factor, miscellaneous thrust-loss factor
BARE = (1.0, 1.0)


def environment_params(system=None, start=None):
    """dpcosim EnvironmentParams of the capability analysis: the system's environment start values
    (ship data) and ENV_DEFAULTS' eq. 36 form; ``start`` overrides (``environment.*`` keys)."""
    import dataclasses

    from dpcosim import environment

    values = {}
    if system is not None:
        comp = system.components.get("environment")
        values.update(comp.start if comp is not None else {})
    values.update({k.split(".", 1)[1]: v for k, v in {**ENV_DEFAULTS, **(start or {})}.items()
                   if k.startswith("environment.")})
    names = {f.name for f in dataclasses.fields(environment.EnvironmentParams)}
    return environment.EnvironmentParams(**{k: float(v) for k, v in values.items() if k in names})


def mean_load(heading_deg, wind_speed, params, rule="energy"):
    """Mean environmental load [N, N, N m], body frame, on the ship at the set-point (pose 0, at rest)
    in the sea state of ``wind_speed`` along the table, all coming from ``heading_deg`` off the bow."""
    import numpy as np

    from dpcosim import environment

    p = environment.with_sea_state(params, environment.sea_state_at_wind(wind_speed), heading_deg, rule)
    return environment.load("svd", 0.0, np.zeros(3), np.zeros(3), p)      # the FMU's own dispatch


def holds_statically(load, allocator, load_factor=1.25, extra_load=None):
    """True when the allocator can deliver the thrust that balances ``load_factor * load +
    extra_load`` (the allocator carries the thrust-loss factor in its capacity scale)."""
    import numpy as np

    need = -(load_factor * np.asarray(load, dtype=float) + (0.0 if extra_load is None else np.asarray(extra_load)))
    return allocator.allocate(need).feasible


def quasi_static_limit(heading_deg, params, layout, capacity_scale=1.0, factors=LEVEL1, extra_load=None,
                       rule="energy", step=0.1, tol=1e-3):
    """Limiting wind speed [m/s] and Beaufort number of the static balance at ``heading_deg``.

    The load need not grow monotonically along the table (the drift coefficients of eq. 37 are
    cubics in lambda / L), so the wind range is scanned in ``step`` m/s steps up to BF 11 and the
    first failure refined by bisection to ``tol`` m/s: the limit is the highest wind speed below
    which every environment holds. Returns ``(wind, beaufort)``: ``wind`` = 32.6 (the table's top)
    and ``beaufort`` = 11 when BF 11 holds; ``beaufort`` = 0 when BF 1 does not.
    """
    import numpy as np

    from dpcosim import environment
    from dpcosim.thrusters import Allocator

    load_factor, thrust_factor = factors
    alloc = Allocator(layout, capacity_scale=capacity_scale * thrust_factor)

    def ok(v):
        return holds_statically(mean_load(heading_deg, v, params, rule), alloc, load_factor, extra_load)

    top = environment.BEAUFORT[environment.BEAUFORT_NUMBERS[-1]].wind_speed
    grid = np.append(np.arange(0.0, top, step), top)
    lo = None
    for v in grid:
        if not ok(v):
            hi = v
            break
        lo = v
    else:
        return top, environment.BEAUFORT_NUMBERS[-1]
    if lo is None:
        return 0.0, 0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return float(lo), beaufort_below(lo)


def beaufort_below(wind_speed):
    """Highest Beaufort number whose table wind speed is <= ``wind_speed`` (0 below BF 1)."""
    from dpcosim import environment

    n = 0
    for b in environment.BEAUFORT_NUMBERS:
        if environment.BEAUFORT[b].wind_speed <= wind_speed + 1e-9:
            n = b
    return n


# ---- the time-domain search of one heading ---------------------------------------------------------
def table_wind(level):
    """Wind speed of Beaufort ``level`` (0 = calm)."""
    from dpcosim import environment

    return 0.0 if level == 0 else environment.BEAUFORT[level].wind_speed


@dataclass
class Search:
    """The time-domain search at one heading for one system (module docstring).

    ``next_wind()`` is the wind speed to run next (None when done); ``record(wind, holds)`` takes its
    outcome. Levels are Beaufort numbers, level 0 = calm water (tried first).
    """

    guess: int                      # first Beaufort number to try (1-11)
    bisect: int = 2                 # bisection steps on the wind speed
    lo: int = -1                    # highest level known to hold (-1: none yet)
    hi: int = 12                    # lowest level known to fail (12: none)
    tried: dict = field(default_factory=dict)     # wind speed -> holds
    v_lo: float | None = None       # bisection bracket [m/s]
    v_hi: float | None = None
    steps: int = 0
    stage: str = "beaufort"
    failed: str | None = None       # a run error ended the search

    def __post_init__(self):
        self.guess = min(max(int(self.guess), 1), 11)

    def _level_next(self):
        if 0.0 not in self.tried:
            return 0                      # calm water first: one run shared by every heading
        if self.lo == -1:
            return None                   # not even calm water holds: nowhere
        if len(self.tried) == 1:
            return self.guess
        if self.hi - self.lo <= 1:
            return None
        if self.hi == 12:                 # held at the guess (the bare static limit): one up
            return self.lo + 1
        if self.lo == 0 and self.hi == self.guess:
            return self.guess - 1         # failed at the guess: one down (the limit is often near it)
        return (self.lo + self.hi) // 2

    def next_wind(self):
        if self.failed:
            return None
        if self.stage == "beaufort":
            level = self._level_next()
            if level is not None:
                return table_wind(level)
            self.stage = "wind"
            if self.lo == -1 or self.lo == 11:
                self.stage = "done"                   # holds nowhere (not even calm) / all the table
                return None
            self.v_lo, self.v_hi = table_wind(self.lo), table_wind(self.hi)
        if self.stage == "wind":
            if self.steps >= self.bisect:
                self.stage = "done"
                return None
            return round(0.5 * (self.v_lo + self.v_hi), 6)
        return None

    def record(self, wind, holds):
        self.tried[wind] = bool(holds)
        if self.stage == "beaufort":
            level = 0 if wind == 0.0 else beaufort_below(wind)
            if holds:
                self.lo = max(self.lo, level)
            else:
                self.hi = min(self.hi, level)
        else:
            self.steps += 1
            if holds:
                self.v_lo = wind
            else:
                self.v_hi = wind

    @property
    def result(self):
        """``{'beaufort', 'wind_limit', 'wind_fail'}``: highest Beaufort number that held (0: none,
        -1: not even calm water), highest wind speed that held [m/s] (NaN: none), lowest that
        failed (NaN: none)."""
        held = [v for v, h in self.tried.items() if h]
        fails = [v for v, h in self.tried.items() if not h]
        return {"beaufort": self.lo if self.lo >= 0 else -1,
                "wind_limit": max(held) if held else math.nan,
                "wind_fail": min(fails) if fails else math.nan}


# ---- one run (a Dask task) ------------------------------------------------------------------------
def run_params(heading_deg, wind_speed, rule="energy"):
    """Environment start values of one run: the sea state at ``wind_speed`` along the table, from
    ``heading_deg`` (the ship at heading 0, so earth-fixed = relative). Calm water is direction-free
    (heading 0), so that every heading shares its run."""
    from dpcosim import environment

    state = environment.sea_state_at_wind(wind_speed)
    if wind_speed == 0.0:
        heading_deg = 0.0
    p = {"environment.direction_deg": float(heading_deg), "environment.wind_speed": float(state.wind_speed),
         "environment.current_speed": float(state.current_speed)}
    if state.hs > 0:
        p.update({"environment.hs": float(state.hs), "environment.tp": float(state.tp)})
    else:
        p["environment.wave_amplitude"] = 0.0
    return p


def run_id(system, experiment, fixed, criterion, params):
    key = json.dumps({"system": system, "experiment": experiment, "set": fixed, "criterion": asdict(criterion),
                      "params": params}, sort_keys=True)
    return hashlib.sha1(key.encode()).hexdigest()[:12]


def capability_run(rid, system, params, out_dir, experiment, fmus, fixed, criterion):
    """One co-simulation of the analysis; its runs.csv row (never raises for a run's error)."""
    from orchestration import sweep

    row = {"run_id": rid, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    experiment = {"stop_time": experiment["stop_time"], "step_size": experiment["step_size"]}
    result, error = sweep.execute(system, Path(out_dir) / "runs" / rid, {**fixed, **params}, experiment,
                                  fmus, False, row)
    if result is not None and result.results is not None and len(result.results):
        row["t_end"] = float(result.results["time"][-1])
        ev = criterion.evaluate(result.results, sweep._eta_d(result))
        row.update(ev)
        if error is not None:
            row["holds"] = False      # a diverged or failed run does not keep station
    else:
        row["holds"] = False
    # the outcome is known when the run completed or diverged, and also when it failed (e.g. an
    # FMU error) after the criterion was already violated in the judged window: holding is "over
    # the whole run", so what comes after cannot make it hold
    row["decided"] = is_decided(row, criterion)
    return row


def is_decided(row, criterion):
    """A runs.csv row whose outcome the search can use (and --resume keeps): the run completed or
    diverged, or it failed after the criterion was already violated in the judged window."""
    if row.get("status") in DECIDED:
        return True
    return (_float(row.get("max_pos_after_m")) > criterion.position_m
            or _float(row.get("max_heading_after_deg")) > criterion.heading_deg)


# ---- the analysis --------------------------------------------------------------------------------
@dataclass
class Analysis:
    out_dir: Path
    systems: list
    headings: list
    rows: list                       # capability.csv rows
    runs: list                       # runs.csv rows (every run of the analysis)
    executed: int                    # runs run by this call
    wall_time_s: float
    setup_time_s: float
    figure: Path | None = None
    table: str = ""


def heading_grid(step_deg):
    """0, step, ..., < 360 [deg] (``step_deg`` <= 10: the standard's resolution)."""
    if not (0 < step_deg <= 10):
        raise ValueError(f"heading step must be in (0, 10] deg (DNV-ST-0111), got {step_deg!r}")
    n = int(round(360.0 / step_deg))
    if abs(n * step_deg - 360.0) > 1e-9:
        raise ValueError(f"heading step must divide 360 deg, got {step_deg!r}")
    return [round(i * step_deg, 6) for i in range(n)]


def _float(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def quasi_static_rows(headings, sysdef, env_start=None, factors=LEVEL1, extra=True, rule="energy"):
    """Per heading: (wind, Beaufort) limits of the static balance with ``factors`` and bare."""
    import numpy as np

    from dpcosim.thrusters import LAYOUTS

    params = environment_params(sysdef, env_start)
    ctrl = sysdef.components["thrusters"].start
    layout = LAYOUTS[str(ctrl.get("layout", "drillship"))]
    scale = float(ctrl.get("capacity_scale", 1.0))
    vstart = sysdef.components["vessel"].start
    bias = np.array([float(vstart.get(f"bias_{d}", 0.0)) for d in "xyn"]) if extra else None
    out = []
    for h in headings:
        w1, b1 = quasi_static_limit(h, params, layout, scale, factors, bias, rule)
        w0, b0 = quasi_static_limit(h, params, layout, scale, BARE, bias, rule)
        out.append({"heading_deg": h, "qs_level1_wind": w1, "qs_level1_bf": b1, "qs_bare_wind": w0,
                    "qs_bare_bf": b0})
    return out


def run_analysis(systems, out, heading_step=10.0, headings=None, criterion=None, stop_time=300.0,
                 step_size=None, bisect=2, workers=None, scheduler=None, client=None, resume=False,
                 overwrite=False, fmu_dir=None, rule="energy", progress=True, max_runs=None):
    """The capability analysis (module docstring); returns an :class:`Analysis`.

    ``max_runs``: stop submitting after that many new runs (an interrupted analysis, for tests
    of --resume); the searches left unfinished are completed by a later ``resume``.
    """
    from distributed import as_completed

    from orchestration import sweep
    from orchestration import system as system_mod
    from orchestration.build import DEFAULT_OUT, ensure_fmus
    from orchestration.errors import SystemFileError

    criterion = criterion or Criterion()
    headings = list(headings) if headings is not None else heading_grid(heading_step)
    out = Path(out).resolve()
    sysdefs = {}
    for s in systems:
        d = system_mod.load(s)
        if "thrusters" not in d.components:
            raise SystemFileError(f"system {d.name}: the capability analysis needs a system with "
                                  f"thrusters (a *_thrusters system), got components {sorted(d.components)}")
        sysdefs[str(s)] = system_mod.with_overrides(d, stop_time, step_size)
    first = next(iter(sysdefs.values()))
    experiment = {"stop_time": float(first.experiment["stop_time"]),
                  "step_size": float(first.experiment["step_size"])}
    if criterion.transient_s >= experiment["stop_time"]:
        raise SystemFileError(f"criterion transient {criterion.transient_s:g} s >= stop time "
                              f"{experiment['stop_time']:g} s: nothing left to judge")
    fixed = {**AT_SET_POINT, **ENV_DEFAULTS, "environment.wave_amplitude_rule": rule}
    # what the run ids depend on (checked by --resume); the number of bisection steps is not: a
    # resume with another --bisect reuses every run and refines (or stops) the searches
    spec = {"systems": list(sysdefs), "headings": headings, "criterion": asdict(criterion),
            "experiment": experiment, "set": fixed}

    spec_path, runs_path = out / SPEC, out / RUNS_CSV
    old_runs = {}
    if runs_path.exists() and not overwrite:
        if not resume:
            raise SystemFileError(f"{runs_path} exists: --resume to complete that analysis, --overwrite to "
                                  f"start it again, or choose another --out")
        old = json.loads(spec_path.read_text()) if spec_path.exists() else {}
        if {k: old.get(k) for k in spec} != spec:
            raise SystemFileError(f"--resume: {spec_path} records another analysis than this command line")
        old_runs = {r["run_id"]: r for r in sweep.read_csv(runs_path) if is_decided(r, criterion)}
    out.mkdir(parents=True, exist_ok=True)
    record = json.loads(spec_path.read_text()) if (resume and spec_path.exists()) else {}
    record.update(spec)
    record["bisect"] = bisect
    record.setdefault("history", [])

    # quasi-static curves (no simulation) and the first guesses of the searches
    qs = quasi_static_rows(headings, first, rule=rule)
    searches = {(s, h): Search(guess=max(q["qs_bare_bf"], 1), bisect=bisect) for s in sysdefs
                for h, q in zip(headings, qs)}
    runs = dict(old_runs)                 # run_id -> row (decided ones from before, plus new)
    used = {}                             # (system, heading) -> run ids used by its search

    writer = sweep.CSVWriter(runs_path, RUN_COLUMNS, list(old_runs.values()))
    t_setup = time.perf_counter()
    t0 = None
    own = None
    executed = 0
    pending = {}                          # run_id -> [(system, heading, wind)] waiting on it
    futures = {}
    pack = None
    try:
        def advance(key):
            """Feed the search of ``key`` from decided runs until it needs a new one: its
            (run_id, params, wind) or None when done."""
            s, h = key
            search = searches[key]
            while True:
                wind = search.next_wind()
                if wind is None:
                    return None
                params = run_params(h, wind, rule)
                rid = run_id(s, experiment, fixed, criterion, params)
                used.setdefault(key, []).append(rid)
                row = runs.get(rid)
                if row is not None and is_decided(row, criterion):
                    search.record(wind, str(row.get("holds")) in ("True", "true", "1"))
                    continue
                if row is not None:               # a run error (not a decided outcome) ends this search
                    search.failed = row.get("status")
                    return None
                return rid, params, wind

        todo = []
        for key in searches:
            nxt = advance(key)
            if nxt is not None:
                todo.append((key, nxt))
        if todo:
            names = sorted({c.fmu for d in sysdefs.values() for c in d.components.values()
                            if not c.fmu.endswith(".fmu")})
            pack = sweep.FMUPack.of({n: p for n, p in ensure_fmus(fmu_dir or DEFAULT_OUT, quiet=True).items()
                                     if n in names})
            if resume and record.get("fmus_sha256") not in (None, pack.sha256):
                print(f"warning: the FMUs changed since this analysis began (see {spec_path}): the runs "
                      f"done now use the new ones; --overwrite runs it all again", file=sys.stderr)
            record["fmus_sha256"] = pack.sha256
            if client is None:
                client, cluster = sweep._client(workers, scheduler)
                own = (client, cluster)
            pack_f = sweep.distribute(client, pack)   # a plugin, not scattered data: survives a dead worker
            token = uuid.uuid4().hex[:8]
            record["history"].append({"started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                      "resume": bool(resume and old_runs), "n_workers":
                                      len(client.scheduler_info().get("workers", {}))})
            spec_path.write_text(json.dumps(record, indent=1))
            ac = as_completed()
            t0 = time.perf_counter()

            def submit(key, nxt):
                nonlocal executed
                rid, params, wind = nxt
                pending.setdefault(rid, []).append((key, wind))
                if rid in futures:                 # the same run wanted by another search (calm water)
                    return
                if max_runs is not None and executed >= max_runs:
                    return
                executed += 1
                fut = client.submit(capability_run, rid, key[0], params, str(out), experiment, pack_f, fixed,
                                    criterion, key=f"capability-{rid}-{token}", pure=False)
                futures[rid] = (fut, key, params)
                ac.add(fut)

            for key, nxt in todo:
                submit(key, nxt)
            # counted in searches (heading x system) with the runs of runs.csv so far: the summary's count
            bar = sweep.Bar(len(searches), label="capability", unit="searches") if progress else None
            if bar:
                bar.note(f"{len(runs)} runs")
            done_keys = {k for k in searches if k not in {kk for kk, _ in todo}}
            if bar:
                for _ in done_keys:
                    bar.update(True)
            for fut in ac:
                rid = next(r for r, (f, _, _) in futures.items() if f is fut)
                _, key0, params = futures[rid]
                if fut.status == "finished":
                    row = fut.result()
                else:
                    status, error = sweep.failure_row(fut)
                    row = {"run_id": rid, "status": status, "error": error, "holds": False}
                fut.release()
                row.update({"system": key0[0], "heading_deg": params["environment.direction_deg"],
                            "wind_speed": params["environment.wind_speed"],
                            "hs": params.get("environment.hs", 0.0), "tp": params.get("environment.tp", 0.0),
                            "current_speed": params["environment.current_speed"],
                            "stage": searches[key0].stage})
                runs[rid] = row
                writer.append(row)
                if bar:
                    bar.note(f"{len(runs)} runs")
                for key, wind in pending.pop(rid, []):
                    if is_decided(row, criterion):
                        searches[key].record(wind, bool(row.get("holds")))
                        nxt = advance(key)
                    else:
                        searches[key].failed = row["status"]
                        nxt = None
                    if nxt is not None:
                        submit(key, nxt)
                    elif bar:
                        bar.update(searches[key].failed is None)
            if bar:
                bar.close()
    except KeyboardInterrupt:
        # an interrupted call is part of the analysis' history too (runs done, wall time)
        record["history"].append({"interrupted": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                  "runs_executed": sum(1 for r in futures if r in runs),
                                  "wall_time_s": time.perf_counter() - t0 if t0 is not None else 0.0})
        spec_path.write_text(json.dumps(record, indent=1))
        raise
    finally:
        t_end = time.perf_counter()
        wall = t_end - t0 if t0 is not None else 0.0
        writer.close()
        if own:
            sweep.close_quietly(own)

    rows = []
    for h, q in zip(headings, qs):
        row = dict(q)
        for s in sysdefs:
            search = searches[(s, h)]
            res = search.result
            name = sysdefs[s].name
            complete = search.stage == "done" and not search.failed
            row.update({f"{name}.beaufort": res["beaufort"] if complete else math.nan,
                        f"{name}.wind_limit": res["wind_limit"] if complete else math.nan,
                        f"{name}.wind_fail": res["wind_fail"],
                        f"{name}.runs": len(set(used.get((s, h), []))),
                        f"{name}.status": "done" if complete else (search.failed or "incomplete")})
        rows.append(row)
    _write_rows(out / HEADINGS_CSV, rows)
    record.update({"wall_time_s": wall, "runs_total": len(runs), "runs_executed_last": executed})
    record["history"].append({"finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                              "runs_executed": executed, "wall_time_s": wall})
    spec_path.write_text(json.dumps(record, indent=1))
    names = [d.name for d in sysdefs.values()]
    analysis = Analysis(out, names, headings, rows, list(runs.values()), executed, wall,
                        (t0 if t0 is not None else t_end) - t_setup)
    analysis.table = summary_table(rows, names)
    (out / TABLE).write_text(analysis.table + "\n")
    analysis.figure = polar_figure(rows, names, out / FIGURE, title=f"{experiment['stop_time']:g} s runs from the "
                                   f"set-point; criterion {criterion.position_m:g} m / {criterion.heading_deg:g} deg "
                                   f"after {criterion.transient_s:g} s")
    return analysis


def _write_rows(path, rows):
    cols = list(rows[0]) if rows else []
    tmp = Path(path).with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: repr(float(v)) if isinstance(v, float) else v for k, v in r.items()})
    os.replace(tmp, path)


# ---- the short table and the plot ----------------------------------------------------------------
def _rel(h):
    """Heading [deg] as -180..180 off the bow."""
    return (h + 180.0) % 360.0 - 180.0


def capability_numbers(rows, column):
    """(lowest within +-30 deg of the bow, its heading; lowest all round, its heading) of ``column``."""
    def lowest(sel):
        vals = [(_float(r[column]), r["heading_deg"]) for r in sel]
        vals = [v for v in vals if math.isfinite(v[0])]
        return min(vals) if vals else (math.nan, math.nan)

    bow = [r for r in rows if abs(_rel(r["heading_deg"])) <= 30.0 + 1e-9]
    return lowest(bow), lowest(rows)


def summary_table(rows, names):
    """Plain-text table: capability numbers per curve (limiting wind speed, Beaufort number)."""
    curves = [("quasi-static, Level 1 (x1.25 load, x0.9 thrust)", "qs_level1_wind", "qs_level1_bf"),
              ("quasi-static, bare (x1, x1)", "qs_bare_wind", "qs_bare_bf")]
    curves += [(f"time domain, {n}", f"{n}.wind_limit", f"{n}.beaufort") for n in names]
    lines = [f"{'curve':<50} {'lowest within +-30 deg of the bow':>36} {'lowest all round':>28}"]
    for label, wcol, bcol in curves:
        (wb, hb), (wa, ha) = capability_numbers(rows, wcol)
        bf_b = min((_float(r[bcol]) for r in rows if abs(_rel(r["heading_deg"])) <= 30 + 1e-9), default=math.nan)
        bf_a = min((_float(r[bcol]) for r in rows), default=math.nan)
        lines.append(f"{label:<50} {_fmt(wb, bf_b, hb):>36} {_fmt(wa, bf_a, ha):>28}")
    lines.append("wind speed [m/s] (Beaufort number) at the heading [deg off the bow]; the Beaufort number "
                 "is the highest that holds (0: not BF 1; -1: not even calm water); NaN wind: none held")
    return "\n".join(lines)


def _fmt(w, bf, h):
    bf_txt = "-" if not math.isfinite(bf) else f"{int(bf)}"
    w_txt = "nan" if not math.isfinite(w) else f"{w:.1f}"
    h_txt = "-" if not math.isfinite(h) else f"{h:g}"
    return f"{w_txt} m/s (BF {bf_txt}) at {h_txt}"


def polar_figure(rows, names, path, title=""):
    """Polar capability plot: limiting wind speed per heading (0 = from ahead, clockwise = from
    starboard), one curve per system and the two quasi-static curves."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from dpcosim import environment

    fig, ax = plt.subplots(figsize=(8.5, 8.5), subplot_kw={"projection": "polar"})
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    th = [r["heading_deg"] for r in rows]

    def curve(col, style, label, **kw):
        r = [_float(row[col]) for row in rows]
        r = [0.0 if not math.isfinite(v) else v for v in r]
        ax.plot(np.radians(th + th[:1]), r + r[:1], style, label=label, **kw)

    curve("qs_level1_wind", "k--", "quasi-static, DNV Level 1 style (x1.25 load, x0.9 thrust)")
    curve("qs_bare_wind", "k:", "quasi-static, bare balance")
    for i, n in enumerate(names):
        bfs = [_float(row[f"{n}.beaufort"]) for row in rows]
        label = f"time domain: {n}"
        if bfs and all(b == -1 for b in bfs):
            label += " (does not hold even in calm water)"
        elif any(not math.isfinite(b) for b in bfs):
            label += f" ({sum(not math.isfinite(b) for b in bfs)} headings incomplete: 0 drawn)"
        curve(f"{n}.wind_limit", "-o", label, ms=3, color=f"C{i}")
    ticks = [environment.BEAUFORT[b].wind_speed for b in environment.BEAUFORT_NUMBERS]
    ax.set_rticks(ticks[::2])
    ax.set_yticklabels([f"BF{b}\n{environment.BEAUFORT[b].wind_speed:g}" for b in environment.BEAUFORT_NUMBERS[::2]],
                       fontsize=7)
    ax.set_rlim(0, ticks[-1])
    ax.set_title(f"DP capability: limiting wind speed [m/s] per environment direction off the bow\n{title}",
                 fontsize=9, pad=20)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.2), fontsize=8)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


# ---- the generated example (docs/capability_results.md) ---------------------------------------------
def markdown_report(analysis, figure_link=None, command=None):
    """Markdown section of an analysis: the command, wall time and run counts, the short table, the
    figure, and the per-heading table (Beaufort number and wind speed limits)."""
    a = analysis
    spec = json.loads((a.out_dir / SPEC).read_text())
    hist = spec.get("history", [])
    segments = [h for h in hist if "finished" in h or "interrupted" in h]
    wall = sum(h.get("wall_time_s", 0.0) for h in segments)
    n_workers = [h.get("n_workers") for h in hist if "n_workers" in h]
    runs_by_status = {}
    for r in a.runs:
        runs_by_status[r.get("status")] = runs_by_status.get(r.get("status"), 0) + 1
    c = spec["criterion"]
    lines = ["<!-- generated by orchestration/analysis/capability.py markdown_report; do not edit -->",
             f"Systems: {', '.join(a.systems)}; {len(a.headings)} headings; runs of "
             f"{spec['experiment']['stop_time']:g} s (h = {spec['experiment']['step_size']:g} s) from the set-point; "
             f"criterion: within {c['position_m']:g} m and {c['heading_deg']:g} deg after {c['transient_s']:g} s; "
             f"bisection steps on the wind speed: {spec.get('bisect')}.", ""]
    if command:
        lines += ["```sh", command, "```", ""]
    by_status = ", ".join(f"{k}: {v}" for k, v in sorted(runs_by_status.items()))
    per_call = ", ".join(f"{h.get('runs_executed')} runs in {h.get('wall_time_s', 0):.0f} s"
                         + (" (interrupted)" if "interrupted" in h else "") for h in segments)
    workers = ", ".join(str(n) for n in n_workers) or "?"
    lines += [f"Runs: {len(a.runs)} in runs.csv ({by_status}); wall time {wall:.0f} s over {len(segments)} "
              f"call(s) of the analysis (first submission to last result; per call: {per_call}) on a "
              f"LocalCluster of {workers} worker process(es).", ""]
    lines += ["```", a.table, "```", ""]
    if figure_link:
        lines += [f"![capability plot]({figure_link})", ""]
    head = ["heading [deg]", "QS Level 1 [m/s] (BF)", "QS bare [m/s] (BF)"]
    for n in a.systems:
        head += [f"{n} [m/s] (BF)", f"{n}: fails at [m/s]", f"{n} runs"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def f(v, spec=".1f"):
        v = _float(v)
        return "-" if not math.isfinite(v) else format(v, spec)

    for r in a.rows:
        cells = [f"{r['heading_deg']:g}", f"{f(r['qs_level1_wind'])} ({r['qs_level1_bf']})",
                 f"{f(r['qs_bare_wind'])} ({r['qs_bare_bf']})"]
        for n in a.systems:
            bf = _float(r[f"{n}.beaufort"])
            status = r[f"{n}.status"]
            cells += [f"{f(r[f'{n}.wind_limit'])} ({'-' if not math.isfinite(bf) else int(bf)})"
                      + ("" if status == "done" else f" {status}"),
                      f(r[f"{n}.wind_fail"]), str(r[f"{n}.runs"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "BF -1: the system does not hold even in calm water; the wind speed of a curve is the highest "
              "that held (the table's top, 32.6 m/s, when BF 11 held); 'fails at': the lowest tried that did not."]
    return "\n".join(lines) + "\n"
