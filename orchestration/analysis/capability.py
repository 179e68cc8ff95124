"""DP capability analysis: DNV-ST-0111 Level 3 style (time domain, on Dask) against a Level 1 style
quasi-static reference. Command line: ``python orchestration/capability.py`` (docs/capability.md).

For each heading of the environment relative to the ship (wind, waves and current collinear, coming
from ``theta`` degrees off the bow, positive to starboard), each system (a catalogue system with
thrusters) and each failure case (intact, a redundancy group's single failure), the analysis finds
the strongest environment of DNV-ST-0111 Table 2-1 in which the ship keeps station.

**The protocol is data** (issue 24). The parts, each readable and testable alone:

* a :class:`Condition` (system, heading, wind speed along the table, :class:`Failure` case, seeds)
  gives its runs (:meth:`Protocol.runs`: :class:`RunSpec` with deterministic ids and start values);
* the runs' rows give the verdict (:meth:`Protocol.verdict`: holds when every run keeps the
  :class:`Criterion` over its judged window; undecided while runs are missing) and the
  per-condition record (:meth:`Protocol.summary`, conditions.csv);
* a search picks the next condition at one heading (:class:`Search`: bracketing then bisection;
  :class:`ScanSearch`: the quasi-static scan);
* :class:`Loop` ties them, with no executor of its own: :func:`solve_locally` runs it in-process
  (the quasi-static curves), ``_drive`` on Dask (the time domain).

Three protocols of that loop:

* **regular** (:class:`RegularProtocol`, the default; the analysis of before, same run ids and
  results): one deterministic co-simulation per condition, the paper's regular-wave mean drift. A
  run starts at the set-point (pose 0, at rest), with the environment on from t = 0, for
  ``stop_time`` (default 300 s); it **holds** when after ``transient_s`` (default 100 s) the
  horizontal distance from the set-point stays within ``position_m`` (5 m) and the heading error
  within ``heading_deg`` (3 deg).
* **level3** (:class:`Level3Protocol`): per condition one run per seed (default 1, 2, 3) in the
  irregular sea of the environment FMU (JONSWAP waves, Newman slowly varying drift, wave-frequency
  motion, NPD gusts; the sensors seeded alike; the observer's wave filter tuned to the sea's Tp),
  each a build-up ramp (default 900 s, not judged: the environment FMU has no load ramp of its own,
  so the ramp is the unjudged start of the run, environment on from t = 0) then the assessed window
  (default 10800 s); the condition holds when every seed keeps the criterion over its window (the
  first failing seed decides: the remaining seeds of a failing condition are not run). Per run:
  maxima, P50/P90/P95 of distance and heading error, mean and largest thrust and power utilisation
  per thruster (:func:`window_metrics`); per condition the same over seeds and time.
* **level1** (:class:`QuasiStaticProtocol`): the static balance only (below), no simulation.

The time-domain search per heading: the Beaufort number by a bracketing search: first calm water
(one run per system and failure case, shared by every heading), then the quasi-static bare limit
(``guess_offset`` added, or ``guess``) as the first guess, one Beaufort number up (if it held) or
down (if it failed), then bisection over BF 0-11 until two neighbours are bracketed, then
``bisect`` bisection steps on the wind speed between the highest Beaufort number that held and the
next, with Hs, Tp and current interpolated along the table
(:func:`dpcosim.environment.sea_state_at_wind`). When BF 1 fails the bisection runs between calm
and BF 1. The search assumes that holding is monotone in the wind speed along the table.

**Failure cases** (``failures``): 'intact'; 'all': intact and each redundancy group of the layout
(dpcosim.thrusters ``Layout.redundancy_groups``; the thrusters FMU's ``failed_mask``), with the
worst-case envelope (the lowest over the groups per heading); 'worst': intact and, per heading,
only the group whose bare static limit is lowest (a cheaper envelope: it assumes the time domain's
worst group is the static one).

**Quasi-static** (Level 1 style, no simulation): the mean environmental load at the set-point
(dpcosim.environment.svd_load at pose 0, at rest) against the allocation's capability
(dpcosim.thrusters.Allocator: the thrust discs of the layout, a failure case's thrusters held at
zero): the environment holds when ``-(load_factor * load + extra_load)`` is feasible for the
allocator with every thruster's capacity times ``thrust_factor``. Level 1 of DNV-ST-0111: load
factor 1.25 (dynamic allowance), miscellaneous thrust-loss factor 0.9; also computed bare (1, 1),
the physical limit of a static hold. ``extra_load``: the plant's constant unmodelled load (the
mismatched vessel's ``bias_*``), counted unfactored, since the time-domain plant has it too.

**Notation** (:func:`notation`): ``DP capability-LX(A, B, C, D)``, A the lowest capability number
(Beaufort number) within +-30 deg of the bow intact, B the lowest all round intact, C and D the same
for the worst-case failure envelope (SPEC section 10's statement of DNV-ST-0111).

Resumable: every run has a deterministic id (hash over system, experiment, fixed start values,
criterion and the run's parameters); ``runs.csv`` gets a row as each run completes, and ``--resume``
replays each heading's search, taking every decided run from runs.csv and running only the rest.
A run is decided when it completed or diverged, or when it failed (an FMU error) after the criterion
was already violated in the judged window; any other failure is recorded (status, error) and ends
that heading's search, and --resume runs it again.

Outputs in ``--out``: ``runs.csv`` (every run: Level 3 per condition and seed), ``conditions.csv``
(one row per decided condition), ``capability.csv`` (one row per heading), ``capability.png``
(polar plot), ``capability_<system>.png`` (with failures or Level 3: the polar pair of capability
number and limiting wind speed, intact, per group, worst case, Level 1 beside), ``capability.txt``
(the short table and the notations), ``capability.json`` (the definition, checked by --resume; wall
time and run counts), ``runs/<id>/`` (each run's files; Level 3: window.npz).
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
CONDITIONS_CSV = "conditions.csv"       # one row per decided condition (Level 3: over its seeds)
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
    first failure refined by bisection to ``tol`` m/s (:class:`ScanSearch`): the limit is the
    highest wind speed below which every environment holds. Returns ``(wind, beaufort)``: ``wind``
    = 32.6 (the table's top) and ``beaufort`` = 11 when BF 11 holds; ``beaufort`` = 0 when BF 1 does
    not. This is the Level 1 protocol (:class:`QuasiStaticProtocol`) of the one loop
    (:class:`Loop`), run in-process.
    """
    from dpcosim import environment

    top = environment.BEAUFORT[environment.BEAUFORT_NUMBERS[-1]].wind_speed
    proto = QuasiStaticProtocol(params, layout, capacity_scale, factors, extra_load, rule)
    key = ("", float(heading_deg), INTACT.name)
    loop = Loop(proto, {key: ScanSearch(top, step, tol)}, failures={INTACT.name: INTACT})
    solve_locally(loop, proto.execute)
    res = loop.searches[key].result
    return res["wind_limit"], res["beaufort"]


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

@dataclass
class ScanSearch:
    """The Level 1 search at one heading: the wind speeds 0, ``step``, ... up to ``top`` [m/s] in
    order until the first that fails, then bisection between the last that held and it until the
    bracket is at most ``tol`` wide. Same interface as :class:`Search` (``next_wind``, ``record``,
    ``result``, ``stage``, ``failed``)."""

    top: float
    step: float = 0.1
    tol: float = 1e-3
    stage: str = "scan"
    failed: str | None = None

    def __post_init__(self):
        import numpy as np

        self.grid = [float(v) for v in np.append(np.arange(0.0, self.top, self.step), self.top)]
        self.i = 0
        self.lo = self.hi = None
        self.tried = {}

    def next_wind(self):
        if self.failed:
            return None
        if self.stage == "scan":
            if self.i < len(self.grid):
                return self.grid[self.i]
            self.stage = "done"
        if self.stage == "bisect":
            if self.hi - self.lo > self.tol:
                return 0.5 * (self.lo + self.hi)
            self.stage = "done"
        return None

    def record(self, wind, holds):
        self.tried[wind] = bool(holds)
        if self.stage == "scan":
            self.i += 1
            if holds:
                self.lo = wind
            else:
                self.hi = wind
                self.stage = "bisect" if self.lo is not None else "done"
        elif holds:
            self.lo = wind
        else:
            self.hi = wind

    @property
    def result(self):
        """``{'beaufort', 'wind_limit', 'wind_fail'}`` as :attr:`Search.result` (``wind_limit`` 0.0
        and ``beaufort`` 0 when calm water already fails: the static balance has no BF -1)."""
        if self.hi is None:
            return {"beaufort": beaufort_below(self.top), "wind_limit": float(self.top), "wind_fail": math.nan}
        if self.lo is None:
            return {"beaufort": 0, "wind_limit": 0.0, "wind_fail": float(self.hi)}
        return {"beaufort": beaufort_below(self.lo), "wind_limit": float(self.lo), "wind_fail": float(self.hi)}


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

# ---- failure cases (the protocol's failure dimension) ----------------------------------------------
@dataclass(frozen=True)
class Failure:
    """A failure case: ``name`` ('intact' or a redundancy group's name) and the 0-based indices of
    the thrusters it takes. The thrusters FMU gets them as ``failed_mask`` (bit i = thruster i + 1
    failed; dpcosim.thrusters, issue 24 item 2)."""

    name: str = "intact"
    thrusters: tuple = ()

    @property
    def mask(self):
        return sum(1 << int(i) for i in set(self.thrusters))

    @property
    def intact(self):
        return not self.thrusters


INTACT = Failure()
FAILURE_MODES = ("intact", "all", "worst")
WORST = "worst"                         # the column suffix of the worst-case envelope


def redundancy_groups(layout):
    """``{group name: (0-based thruster indices)}`` of a layout (``Layout.redundancy_groups`` of
    dpcosim.thrusters; empty when the layout defines none)."""
    groups = getattr(layout, "redundancy_groups", None) or {}
    return {str(k): tuple(int(i) for i in v) for k, v in dict(groups).items()}


def failure_cases(groups, mode="intact"):
    """The failure cases of an analysis: [INTACT] for ``mode = 'intact'``, else INTACT and one
    :class:`Failure` per redundancy group of ``groups`` (``{name: indices}``); 'worst' runs, per
    heading, only the group whose Level 1 limit is lowest (:func:`worst_groups`), 'all' every one."""
    if mode not in FAILURE_MODES:
        raise ValueError(f"failures must be one of {FAILURE_MODES}, got {mode!r}")
    if mode == "intact":
        return [INTACT]
    if not groups:
        raise ValueError(f"failures = {mode!r}: the thruster layout defines no redundancy groups")
    return [INTACT] + [Failure(n, tuple(sorted(g))) for n, g in groups.items()]


def worst_groups(qs_rows, failures, column="qs_bare_wind"):
    """Per heading the failure group whose quasi-static limit (``column``) is lowest (ties: the
    first in ``failures``; dpcosim.thrusters.lowest_group, the one rule of the worst case): the
    worst-case single failure the 'worst' mode runs in the time domain."""
    from dpcosim.thrusters import lowest_group

    groups = [f for f in failures if not f.intact]
    return {q["heading_deg"]: lowest_group({f.name: _float(q[f"{column}@{f.name}"]) for f in groups})
            for q in qs_rows}


# ---- conditions, runs, verdicts: the protocols -----------------------------------------------------
@dataclass(frozen=True)
class Condition:
    """One point of the search: a system, the environment (the sea state at ``wind_speed`` along
    DNV-ST-0111 Table 2-1, collinear from ``heading_deg`` off the bow), a failure case and the
    seeds of the irregular sea (empty for a deterministic protocol)."""

    system: str
    heading_deg: float
    wind_speed: float
    failure: Failure = INTACT
    seeds: tuple = ()


@dataclass
class RunSpec:
    """One run a condition needs: its deterministic id, its start values and what runs.csv notes."""

    run_id: str
    params: dict
    meta: dict = field(default_factory=dict)


class Protocol:
    """A capability protocol: what a condition runs (:meth:`runs`), the verdict its runs give
    (:meth:`verdict`: True, False, or None while runs are missing), the per-condition record
    (:meth:`summary`), and the search over conditions at one heading (:meth:`search`). The loop
    (:class:`Loop`) is the same for every protocol."""

    name = "protocol"
    columns = RUN_COLUMNS
    sequential = True        # submit a condition's runs one at a time (a failed seed ends it)

    def runs(self, cond):
        raise NotImplementedError

    def verdict(self, cond, rows):
        """rows: one entry per :meth:`runs` item, the decided runs.csv row or None (not run yet)."""
        missing = any(r is None for r in rows)
        if any(r is not None and not _true(r.get("holds")) for r in rows):
            return False        # holding is "every run keeps the criterion": one failure decides
        return None if missing else True

    def summary(self, cond, rows):
        return {"system": cond.system, "heading_deg": cond.heading_deg, "failure": cond.failure.name,
                "wind_speed": cond.wind_speed, "runs": sum(r is not None for r in rows),
                "holds": self.verdict(cond, rows)}

    def search(self, guess, bisect):
        return Search(guess=guess, bisect=bisect)


def _true(v):
    return v is True or str(v) in ("True", "true", "1")


class QuasiStaticProtocol(Protocol):
    """Level 1 style: a condition is one static balance (no simulation; run in-process by
    :meth:`execute`); the search is the scan of :class:`ScanSearch`."""

    name = "level1"

    def __init__(self, params, layout, capacity_scale=1.0, factors=LEVEL1, extra_load=None, rule="energy"):
        from dpcosim.thrusters import Allocator

        self.params, self.rule, self.extra_load = params, rule, extra_load
        self.load_factor, thrust_factor = factors
        self.allocator = Allocator(layout, capacity_scale=capacity_scale * thrust_factor)

    def runs(self, cond):
        return [RunSpec(f"qs-{cond.heading_deg!r}-{cond.wind_speed!r}", {"heading_deg": cond.heading_deg,
                                                                          "wind_speed": cond.wind_speed})]

    def execute(self, spec):
        load = mean_load(spec.params["heading_deg"], spec.params["wind_speed"], self.params, self.rule)
        return {"status": "ok", "holds": holds_statically(load, self.allocator, self.load_factor, self.extra_load)}


class RegularProtocol(Protocol):
    """Today's time-domain protocol: one deterministic run per condition (the paper's regular-wave
    mean drift, environment on from t = 0, ``stop_time`` s from the set-point), judged by the
    criterion after its transient; the search is :class:`Search`."""

    name = "regular"

    def __init__(self, criterion, experiment, fixed, rule="energy", sysdefs=None):
        self.criterion, self.experiment, self.fixed, self.rule = criterion, experiment, fixed, rule
        self.sysdefs = sysdefs or {}

    def params(self, cond, seed=None):
        p = run_params(cond.heading_deg, cond.wind_speed, self.rule)
        p.update(self.failure_start(cond))
        return p

    def failure_start(self, cond):
        """The post-failure state from t = 0 (orchestration/analysis/failure.py post_failure_start):
        the thrusters FMU's failed_mask and, where the system has a controller, its known limits
        (``controller.thrust_failed_mask``) alike; nothing for the intact vessel."""
        if cond.failure.intact:
            return {}
        d = self.sysdefs.get(cond.system)
        p = {"thrusters.failed_mask": cond.failure.mask}
        if d is None or "controller" in d.components:
            p["controller.thrust_failed_mask"] = cond.failure.mask
        return p

    def runs(self, cond):
        p = self.params(cond)
        return [RunSpec(run_id(cond.system, self.experiment, self.fixed, self.criterion, p), p,
                        _meta(cond, p))]

    def task(self, spec, system, out_dir, fmus):
        return capability_run, (spec.run_id, system, spec.params, str(out_dir), self.experiment, fmus,
                                self.fixed, self.criterion)

    def spec(self):
        return {}


class Level1Protocol(RegularProtocol):
    """The Level 1 analysis: no time-domain search; the curves are :func:`quasi_static_rows`'
    (the :class:`QuasiStaticProtocol` run in-process per heading and failure case)."""

    name = "level1"

    def spec(self):
        return {"protocol": self.name}


class Level3Protocol(RegularProtocol):
    """DNV-ST-0111 Level 3 style: a condition is one run per seed of the irregular sea (JONSWAP
    waves, Newman slowly varying drift, wave-frequency motion, NPD gusts; the system's sensors
    seeded alike), each a build-up ``ramp`` (not judged) then the assessed ``window``; it holds
    when every seed keeps the criterion over its window (:meth:`verdict`: the first seed that fails
    decides, so the remaining seeds of a failing condition are not run)."""

    name = "level3"
    columns = RUN_COLUMNS + ["failure", "seed"] + [
        f"{m}_{q}" for m in ("pos", "heading") for q in ("p50", "p90", "p95")] + [
        f"{m}_{s}_{i}" for m in ("thrust_util", "power_util") for s in ("mean", "max") for i in range(1, 7)]

    def __init__(self, criterion, experiment, fixed, seeds=(1, 2, 3), sysdefs=None, keep_results=False,
                 tune_observer=True):
        super().__init__(criterion, experiment, fixed, "energy", sysdefs)
        self.seeds = tuple(int(s) for s in seeds)
        if not self.seeds:
            raise ValueError("level 3 needs at least one seed")
        self.keep_results, self.tune_observer = keep_results, tune_observer

    def params(self, cond, seed=None):
        p = level3_params(cond.heading_deg, cond.wind_speed, seed, self.sysdefs.get(cond.system),
                          self.tune_observer)
        p.update(self.failure_start(cond))
        return p

    def runs(self, cond):
        out = []
        for s in cond.seeds or self.seeds:
            p = self.params(cond, s)
            out.append(RunSpec(run_id(cond.system, self.experiment, self.fixed, self.criterion, p), p,
                               {**_meta(cond, p), "seed": s}))
        return out

    def task(self, spec, system, out_dir, fmus):
        return level3_run, (spec.run_id, system, spec.params, str(out_dir), self.experiment, fmus,
                            self.fixed, self.criterion, _thruster_limits(self.sysdefs.get(system)),
                            self.keep_results)

    def summary(self, cond, rows, samples=None):
        return level3_summary(cond, rows, self.verdict(cond, rows), samples)

    def spec(self):
        return {"protocol": self.name}


def _meta(cond, p):
    return {"system": cond.system, "heading_deg": p["environment.direction_deg"],
            "wind_speed": p["environment.wind_speed"], "hs": p.get("environment.hs", 0.0),
            "tp": p.get("environment.tp", 0.0), "current_speed": p["environment.current_speed"],
            "failure": cond.failure.name}


def level3_params(heading_deg, wind_speed, seed, sysdef=None, tune_observer=True):
    """Start values of one Level 3 run: :func:`run_params`' sea state (Beaufort parameter off, so
    that Hs, Tp, wind and current are those of ``wind_speed`` along the table), the ``seed`` of the
    irregular sea and gusts and of the sensors, and the observer's wave filter tuned to the sea's Tp
    (a DP system's wave filter follows the sea state; calm water keeps the system's)."""
    p = run_params(heading_deg, wind_speed)
    p["environment.beaufort"] = 0
    p["environment.seed"] = int(seed)
    comps = sysdef.components if sysdef is not None else {}
    if "sensors" in comps:
        p["sensors.seed"] = int(seed)
    if tune_observer and "observer" in comps and p.get("environment.tp", 0.0) > 0:
        p["observer.tp"] = p["environment.tp"]
    return p


#: the fixed start values of a Level 3 run (beside AT_SET_POINT): the irregular sea with gusts,
#: everything collinear from direction_deg
LEVEL3_ENV = {"environment.disturbance": "svd", "environment.sea": "irregular", "environment.gusts": 1,
              "environment.collinear": 1}


def _thruster_limits(sysdef):
    """(T_max [N], P_max [W]) per thruster of a system's layout, T_max times its capacity scale."""
    import numpy as np

    from dpcosim.thrusters import LAYOUTS

    if sysdef is None or "thrusters" not in sysdef.components:
        return None
    start = sysdef.components["thrusters"].start
    layout = LAYOUTS[str(start.get("layout", "drillship"))]
    return (np.asarray(layout.t_max) * float(start.get("capacity_scale", 1.0))).tolist(), list(layout.p_max)


# ---- one Level 3 run: what its window gives ------------------------------------------------------
def window_metrics(results, criterion, eta_d=(0.0, 0.0, 0.0), limits=None):
    """Metrics of the assessed window (t >= ``criterion.transient_s``) of a results array: the
    criterion's maxima and verdict, the P50/P90/P95 of the distance from the set-point [m] and of
    the absolute heading error [deg] over the window's samples, and per thruster i the mean and
    maximum thrust utilisation |T_i| / T_max,i and power utilisation P_i / P_max,i (``limits`` =
    (T_max, P_max) per thruster; columns ``thrusters.thrust_i``, ``thrusters.power_i``). Returns
    ``(metrics, (distance, heading error))``, the window's samples."""
    import numpy as np

    ev = criterion.evaluate(results, eta_d)
    t = results["time"]
    late = t >= criterion.transient_s - 1e-9
    names = results.dtype.names
    if not late.any():
        return ev, (np.zeros(0), np.zeros(0))
    pos = np.hypot(results["vessel.x"][late] - eta_d[0], results["vessel.y"][late] - eta_d[1])
    head = np.degrees(np.abs(np.mod(results["vessel.psi"][late] - eta_d[2] + math.pi, 2 * math.pi) - math.pi))
    out = dict(ev)
    for m, x in (("pos", pos), ("heading", head)):
        for q, v in zip(("p50", "p90", "p95"), np.percentile(x, [50, 90, 95])):
            out[f"{m}_{q}"] = float(v)
    if limits is not None:
        t_max, p_max = limits
        for i in range(1, len(t_max) + 1):
            if f"thrusters.thrust_{i}" in names:
                u = np.abs(results[f"thrusters.thrust_{i}"][late]) / t_max[i - 1]
                out[f"thrust_util_mean_{i}"], out[f"thrust_util_max_{i}"] = float(u.mean()), float(u.max())
            if f"thrusters.power_{i}" in names:
                u = results[f"thrusters.power_{i}"][late] / p_max[i - 1]
                out[f"power_util_mean_{i}"], out[f"power_util_max_{i}"] = float(u.mean()), float(u.max())
    return out, (pos, head)


WINDOW_FILE = "window.npz"       # per run: the assessed window's distance and heading error samples
#: the environment's outputs kept in window.npz's 1-s series beside pose and thrust (the load's
#: total, gust and slowly varying drift parts, the gusting wind speed: what limited a condition,
#: orchestration/analysis/limiting.py; runs made before they were kept have none, and limiting.py
#: rebuilds them from the seed)
WINDOW_ENV_SERIES = tuple(f"environment.{n}" for n in (
    "tau_env_x", "tau_env_y", "tau_env_n", "tau_wind_x", "tau_wind_y", "tau_wind_n",
    "tau_drift_x", "tau_drift_y", "tau_drift_n", "wind_speed_true"))


def level3_run(rid, system, params, out_dir, experiment, fmus, fixed, criterion, limits=None, keep_results=False):
    """One Level 3 co-simulation (a Dask task): its runs.csv row with :func:`window_metrics`; the
    window's samples go to ``runs/<id>/window.npz`` (with a 1-s series of pose, thrust and the
    environment's load, :data:`WINDOW_ENV_SERIES`: the raw run), and results.csv (every signal at
    every step: ~150 MB per 3 h) is removed unless ``keep_results``."""
    import numpy as np

    from orchestration import sweep

    row = {"run_id": rid, "worker": f"{socket.gethostname()}:{os.getpid()}",
           "seed": params.get("environment.seed")}
    run_dir = Path(out_dir) / "runs" / rid
    experiment = {"stop_time": experiment["stop_time"], "step_size": experiment["step_size"]}
    result, error = sweep.execute(system, run_dir, {**fixed, **params}, experiment, fmus, False, row)
    if result is not None and result.results is not None and len(result.results):
        res = result.results
        row["t_end"] = float(res["time"][-1])
        metrics, (pos, head) = window_metrics(res, criterion, sweep._eta_d(result), limits)
        row.update(metrics)
        if error is not None:
            row["holds"] = False
        t = res["time"]
        every = max(1, int(round(1.0 / max(float(experiment["step_size"]), 1e-9))))
        cols = [c for c in ("vessel.x", "vessel.y", "vessel.psi", "thrusters.power")
                + tuple(f"thrusters.thrust_{i}" for i in range(1, 7)) + WINDOW_ENV_SERIES if c in res.dtype.names]
        np.savez_compressed(run_dir / WINDOW_FILE, pos=pos, heading=head, time_1s=t[::every],
                            **{f"series_{c}": res[c][::every] for c in cols})
        if not keep_results and (run_dir / "results.csv").exists():
            (run_dir / "results.csv").unlink()
    else:
        row["holds"] = False
    row["decided"] = is_decided(row, criterion)
    return row


def load_window(out_dir, rid):
    """(distance, heading error) samples of a run's window (None if its window.npz is missing)."""
    import numpy as np

    path = Path(out_dir) / "runs" / rid / WINDOW_FILE
    if not path.exists():
        return None
    with np.load(path) as z:
        return z["pos"], z["heading"]


def level3_summary(cond, rows, holds, samples=None):
    """The per-condition record of a Level 3 condition from its runs' rows (one per seed, None for
    a seed not run: a failing condition stops at its first failing seed) and, optionally, their
    window samples ``[(distance, heading error) or None per row]``: the verdict, per seed the
    maximum distance and heading error, their maxima, the P50/P90/P95 over seeds and time (every
    window sample of every seed run pooled; NaN without samples), and per thruster the mean
    utilisation over the seeds and the largest."""
    import numpy as np

    done = [(s, r) for s, r in zip(cond.seeds, rows) if r is not None]
    out = {"system": cond.system, "heading_deg": cond.heading_deg, "failure": cond.failure.name,
           "wind_speed": cond.wind_speed, "seeds": ";".join(str(s) for s in cond.seeds),
           "seeds_run": len(done), "holds": holds}
    for m, col in (("pos", "max_pos_after_m"), ("heading", "max_heading_after_deg")):
        vals = [_float(r.get(col)) for _, r in done]
        out[f"max_{m}_by_seed"] = ";".join(f"{s}:{v:.4g}" for (s, _), v in zip(done, vals))
        out[f"max_{m}"] = max(vals) if vals else math.nan
    pooled = [x for x in (samples or []) if x is not None]
    for k, name in ((0, "pos"), (1, "heading")):
        if pooled and len(pooled) == len(done):
            q = np.percentile(np.concatenate([p[k] for p in pooled]), [50, 90, 95])
        else:
            q = [math.nan] * 3
        for label, v in zip(("p50", "p90", "p95"), q):
            out[f"{name}_{label}"] = float(v)
    for i in range(1, 7):
        for m in ("thrust_util", "power_util"):
            means = [_float(r.get(f"{m}_mean_{i}")) for _, r in done]
            maxes = [_float(r.get(f"{m}_max_{i}")) for _, r in done]
            out[f"{m}_mean_{i}"] = float(np.mean(means)) if means else math.nan
            out[f"{m}_max_{i}"] = float(np.max(maxes)) if maxes else math.nan
    return out


# ---- the loop: condition -> runs -> verdict -> next condition ------------------------------------
class Loop:
    """The one loop of every protocol, without any executor: ``searches`` (key (system, heading,
    failure name) -> a search) ask for conditions, the protocol turns each into runs, the runs'
    rows (``runs``: run id -> runs.csv row, decided ones from before and those done since) give
    the verdict, and the verdict goes back to the search.

    :meth:`step` advances one search from the runs known so far and returns the runs it needs
    next (empty when it is done, or when a run it needs ended in a run error: ``failed``); the
    executor (in-process :func:`solve_locally`, or the Dask driver of :func:`run_analysis`) runs
    them and hands each row to :meth:`take`, which returns the searches that can move on.
    """

    def __init__(self, protocol, searches, runs=None, failures=None, decided=None):
        self.protocol, self.searches = protocol, searches
        self.runs = dict(runs or {})
        self.failures = failures or {INTACT.name: INTACT}
        self.decided = decided or (lambda row: row.get("status") in DECIDED)
        self.used = {}           # key -> run ids its search used
        self.current = {}        # key -> (condition, [RunSpec]) being decided
        self.waiting = {}        # run id -> [keys] waiting on it
        self.conditions = {}     # (key, wind) -> (condition, [row or None]) once decided

    def condition(self, key, wind):
        system, heading, failure = key
        return Condition(system, heading, wind, self.failures[failure], getattr(self.protocol, "seeds", ()))

    def step(self, key):
        search = self.searches[key]
        while True:
            if key not in self.current:
                wind = search.next_wind()
                if wind is None:
                    return []
                cond = self.condition(key, wind)
                specs = self.protocol.runs(cond)
                self.current[key] = (cond, specs)
                self.used.setdefault(key, []).extend(s.run_id for s in specs)
            cond, specs = self.current[key]
            rows = []
            for s in specs:
                row = self.runs.get(s.run_id)
                if row is not None and not self.decided(row):     # a run error ends this search
                    search.failed = row.get("status") or "error"
                    del self.current[key]
                    return []
                rows.append(row)
            verdict = self.protocol.verdict(cond, rows)
            if verdict is None:
                need = [s for s, r in zip(specs, rows) if r is None]
                need = need[:1] if self.protocol.sequential else need
                for s in need:
                    self.waiting.setdefault(s.run_id, [])
                    if key not in self.waiting[s.run_id]:
                        self.waiting[s.run_id].append(key)
                return need
            search.record(cond.wind_speed, verdict)
            self.conditions[(key, cond.wind_speed)] = (cond, rows)
            del self.current[key]

    def take(self, run_id, row):
        """Record a run's row; returns the keys of the searches that waited on it."""
        self.runs[run_id] = row
        return self.waiting.pop(run_id, [])


def solve_locally(loop, execute):
    """Run every search of ``loop`` to its end in this process (``execute(spec) -> row``)."""
    for key in loop.searches:
        while True:
            need = loop.step(key)
            if not need:
                break
            for spec in need:
                loop.take(spec.run_id, execute(spec))
    return loop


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
    conditions: list = field(default_factory=list)    # conditions.csv rows
    protocol: str = "regular"
    groups: list = field(default_factory=list)        # redundancy groups analysed
    notations: list = field(default_factory=list)     # "DP capability-LX(A, B, C, D)" lines
    figures: list = field(default_factory=list)       # the per-system polar pairs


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
def _layout_of(sysdef):
    from dpcosim.thrusters import LAYOUTS

    start = sysdef.components["thrusters"].start
    return LAYOUTS[str(start.get("layout", "drillship"))], float(start.get("capacity_scale", 1.0))


def quasi_static_rows(headings, sysdef, env_start=None, factors=LEVEL1, extra=True, rule="energy", failures=None):
    """Per heading: (wind, Beaufort) limits of the static balance with ``factors`` and bare, for the
    intact layout (``qs_level1_wind``, ``qs_level1_bf``, ``qs_bare_wind``, ``qs_bare_bf``) and, for
    each failure case of ``failures`` beside INTACT, the layout without its thrusters (the same
    columns suffixed ``@<group>``) and the worst-case envelope (suffix ``@worst``: the lowest over
    the groups, and ``qs_level1_group@worst`` the group that gives it)."""
    import numpy as np

    from dpcosim.thrusters import lowest_group

    params = environment_params(sysdef, env_start)
    layout, scale = _layout_of(sysdef)
    vstart = sysdef.components["vessel"].start
    bias = np.array([float(vstart.get(f"bias_{d}", 0.0)) for d in "xyn"]) if extra else None
    failures = failures or [INTACT]
    groups = [f for f in failures if not f.intact]
    out = []
    for h in headings:
        row = {"heading_deg": h}
        for f in [INTACT] + groups:
            lay = layout.after(f.name)          # the one post-failure layout (dpcosim.thrusters)
            w1, b1 = quasi_static_limit(h, params, lay, scale, factors, bias, rule)
            w0, b0 = quasi_static_limit(h, params, lay, scale, BARE, bias, rule)
            sfx = "" if f.intact else f"@{f.name}"
            row.update({f"qs_level1_wind{sfx}": w1, f"qs_level1_bf{sfx}": b1, f"qs_bare_wind{sfx}": w0,
                        f"qs_bare_bf{sfx}": b0})
        if groups:
            for kind in ("level1", "bare"):
                g = lowest_group({f.name: row[f"qs_{kind}_wind@{f.name}"] for f in groups})
                row.update({f"qs_{kind}_wind@{WORST}": row[f"qs_{kind}_wind@{g}"],
                            f"qs_{kind}_bf@{WORST}": row[f"qs_{kind}_bf@{g}"],
                            f"qs_{kind}_group@{WORST}": g})
        out.append(row)
    return out


PROTOCOLS = ("regular", "level3", "level1")


@dataclass
class Plan:
    """What an analysis is: its systems, protocol (with criterion, experiment, fixed start values),
    failure cases, and the definition that --resume checks (:meth:`spec`)."""

    sysdefs: dict
    protocol: Protocol
    criterion: Criterion
    experiment: dict
    fixed: dict
    headings: list
    failures: list

    def spec(self):
        return {"systems": list(self.sysdefs), "headings": self.headings, "criterion": asdict(self.criterion),
                "experiment": self.experiment, "set": self.fixed, **self.protocol.spec()}


def make_plan(systems, headings, criterion, protocol="regular", stop_time=300.0, step_size=None, rule="energy",
              seeds=(1, 2, 3), ramp=900.0, window=10800.0, failures="intact", start=None, keep_results=False):
    """The :class:`Plan` of an analysis (nothing run). ``protocol``: 'regular' (today's: one
    ``stop_time`` s regular-sea run per condition, criterion after ``criterion.transient_s``),
    'level3' (per seed a ``ramp`` + ``window`` s irregular-sea run, criterion over the window),
    'level1' (quasi-static only). ``start``: extra fixed start values (``{'comp.var': value}``)."""
    from orchestration import system as system_mod
    from orchestration.errors import SystemFileError

    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if protocol == "level3":
        if not (math.isfinite(ramp) and ramp >= 0 and math.isfinite(window) and window > 0):
            raise ValueError(f"level 3 needs ramp >= 0 s and window > 0 s, got ramp {ramp!r}, window {window!r}")
        criterion = Criterion(criterion.position_m, criterion.heading_deg, float(ramp))
        stop_time = float(ramp) + float(window)
    sysdefs = {}
    for s in systems:
        d = system_mod.load(s)
        if "thrusters" not in d.components:
            raise SystemFileError(f"system {d.name}: the capability analysis needs a system with "
                                  f"thrusters (a *_thrusters system), got components {sorted(d.components)}")
        sysdefs[str(s)] = system_mod.with_overrides(d, stop_time, step_size, start=start or None)
    first = next(iter(sysdefs.values()))
    experiment = {"stop_time": float(first.experiment["stop_time"]),
                  "step_size": float(first.experiment["step_size"])}
    if protocol != "level1" and criterion.transient_s >= experiment["stop_time"]:
        raise SystemFileError(f"criterion transient {criterion.transient_s:g} s >= stop time "
                              f"{experiment['stop_time']:g} s: nothing left to judge")
    if protocol == "level3":
        fixed = {**AT_SET_POINT, **LEVEL3_ENV, **(start or {})}
        proto = Level3Protocol(criterion, experiment, fixed, seeds, sysdefs, keep_results)
    else:
        # a system that sets a Beaufort number (the honest ones) has it switched off, so that the
        # sea state of the run's wind speed applies (the catalogue's *_thrusters systems set none:
        # their run ids are those of before)
        off = {"environment.beaufort": 0} if any(
            d.components.get("environment") is not None and d.components["environment"].start.get("beaufort")
            for d in sysdefs.values()) else {}
        fixed = {**AT_SET_POINT, **ENV_DEFAULTS, "environment.wave_amplitude_rule": rule, **off, **(start or {})}
        proto = (Level1Protocol if protocol == "level1" else RegularProtocol)(criterion, experiment, fixed, rule, sysdefs)
    layout, _ = _layout_of(first)
    fails = failure_cases(redundancy_groups(layout), failures)
    if protocol == "regular" and len(fails) > 1:
        proto.columns = RUN_COLUMNS + ["failure"]
    return Plan(sysdefs, proto, criterion, experiment, fixed, list(headings), fails)


def parse_guess(text):
    """A --guess value: one Beaufort number for every search (``'9'`` -> 9), or one per heading
    (``'0:9,90:5'`` -> {0.0: 9, 90.0: 5}; headings not named fall back to the bare static limit plus
    the offset). Raises ValueError naming the value."""
    text = str(text).strip()
    try:
        if ":" not in text:
            return int(text)
        out = {}
        for item in text.split(","):
            h, _, bf = item.partition(":")
            out[float(h)] = int(bf)
        return out
    except ValueError:
        raise ValueError(f"--guess {text!r}: expected a Beaufort number or HEADING:BF pairs, "
                         f"comma-separated (e.g. 0:9,90:5)") from None


def guess_at(guess, heading_deg):
    """The first Beaufort number that ``guess`` (None, an int, or {heading: BF}, its keys numbers
    or, as read back from capability.json, strings) gives at ``heading_deg``; None: not given."""
    if guess is None:
        return None
    if isinstance(guess, dict):
        for h, bf in guess.items():
            if abs(float(h) - float(heading_deg)) < 1e-9:
                return int(bf)
        return None
    return int(guess)


def make_searches(plan, qs, mode="intact", bisect=2, guess=None, guess_offset=0):
    """The searches of an analysis: key (system, heading, failure name) -> the protocol's search,
    first guess the bare static limit of that failure case plus ``guess_offset`` Beaufort numbers
    (or ``guess``: for every search, or {heading: BF} per heading, :func:`guess_at`); 'worst'
    keeps, per heading, only the group with the lowest bare static limit beside the intact case. The guess changes which conditions are tried first,
    not the run ids: a --resume with another guess reuses every run."""
    if plan.protocol.name == "level1":
        return {}
    worst = worst_groups(qs, plan.failures) if mode == "worst" else {}
    out = {}
    for s in plan.sysdefs:
        for q in qs:
            h = q["heading_deg"]
            for f in plan.failures:
                if mode == "worst" and not f.intact and f.name != worst[h]:
                    continue
                sfx = "" if f.intact else f"@{f.name}"
                g = guess_at(guess, h)
                first = g if g is not None else int(q[f"qs_bare_bf{sfx}"]) + int(guess_offset)
                out[(s, h, f.name)] = plan.protocol.search(max(first, 1), bisect)
    return out


def _open_analysis(out, spec, resume, overwrite, criterion):
    """(decided runs of a previous call, the capability.json record) after the --resume checks."""
    from orchestration import sweep
    from orchestration.errors import SystemFileError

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
    record.setdefault("history", [])
    return old_runs, record


def run_analysis(systems, out, heading_step=10.0, headings=None, criterion=None, stop_time=300.0,
                 step_size=None, bisect=2, workers=None, scheduler=None, client=None, resume=False,
                 overwrite=False, fmu_dir=None, rule="energy", progress=True, max_runs=None,
                 protocol="regular", seeds=(1, 2, 3), ramp=900.0, window=10800.0, failures="intact",
                 start=None, keep_results=False, guess=None, guess_offset=0):
    """The capability analysis (module docstring); returns an :class:`Analysis`.

    The parts: :func:`make_plan` (protocol, criterion, experiment), :func:`quasi_static_rows` (the
    Level 1 curves and the searches' first guesses), :func:`make_searches`, a :class:`Loop` over
    them driven on Dask (:func:`_drive`), then the rows, tables and figures (:func:`heading_rows`,
    :func:`write_outputs`). ``max_runs``: stop submitting after that many new runs (an
    interrupted analysis, for tests of --resume); a later ``resume`` completes the searches.
    """
    from orchestration import sweep

    criterion = criterion or Criterion()
    headings = list(headings) if headings is not None else heading_grid(heading_step)
    out = Path(out).resolve()
    plan = make_plan(systems, headings, criterion, protocol, stop_time, step_size, rule, seeds, ramp, window,
                     failures, start, keep_results)
    criterion = plan.criterion
    old_runs, record = _open_analysis(out, plan.spec(), resume, overwrite, criterion)
    record.update({"bisect": bisect, "failures": failures, "guess": guess, "guess_offset": guess_offset})
    if protocol == "level3":
        record["seeds"] = list(plan.protocol.seeds)
    qs = quasi_static_rows(headings, next(iter(plan.sysdefs.values())), rule=rule, failures=plan.failures)
    loop = Loop(plan.protocol, make_searches(plan, qs, failures, bisect, guess, guess_offset), old_runs,
                {f.name: f for f in plan.failures}, decided=lambda r: is_decided(r, criterion))
    writer = sweep.CSVWriter(out / RUNS_CSV, plan.protocol.columns, list(old_runs.values()))
    state = {"t_setup": time.perf_counter(), "t0": None, "executed": 0}
    try:
        _drive(loop, plan, out, writer, record, state, client=client, workers=workers, scheduler=scheduler,
               fmu_dir=fmu_dir, resume=resume and bool(old_runs), max_runs=max_runs, progress=progress)
    except KeyboardInterrupt:
        # an interrupted call is part of the analysis' history too (runs done, wall time)
        record["history"].append({"interrupted": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                  "runs_executed": state.get("finished", 0),
                                  "wall_time_s": time.perf_counter() - state["t0"] if state["t0"] else 0.0})
        (out / SPEC).write_text(json.dumps(record, indent=1))
        raise
    finally:
        state["t_end"] = time.perf_counter()
        writer.close()
    return write_outputs(plan, loop, qs, out, record, state, failures)


def _drive(loop, plan, out, writer, record, state, client=None, workers=None, scheduler=None, fmu_dir=None,
           resume=False, max_runs=None, progress=True):
    """The Dask executor of a :class:`Loop`: submits what the searches need, as each run completes
    records its row (runs.csv) and advances the searches waiting on it. FMUs are built once by the
    client and broadcast; nothing happens when every search is already decided (a --resume of a
    complete analysis)."""
    from distributed import as_completed

    from orchestration import sweep
    from orchestration.build import DEFAULT_OUT, ensure_fmus

    todo = {}
    for key in loop.searches:
        need = loop.step(key)
        if need:
            todo[key] = need
    if not todo:
        return
    names = sorted({c.fmu for d in plan.sysdefs.values() for c in d.components.values() if not c.fmu.endswith(".fmu")})
    pack = sweep.FMUPack.of({n: p for n, p in ensure_fmus(fmu_dir or DEFAULT_OUT, quiet=True).items() if n in names})
    if resume and record.get("fmus_sha256") not in (None, pack.sha256):
        print(f"warning: the FMUs changed since this analysis began (see {out / SPEC}): the runs "
              f"done now use the new ones; --overwrite runs it all again", file=sys.stderr)
    record["fmus_sha256"] = pack.sha256
    own = None
    if client is None:
        client, cluster = sweep._client(workers, scheduler)
        own = (client, cluster)
    try:
        pack_f = sweep.distribute(client, pack)   # a plugin, not scattered data: survives a dead worker
        token = uuid.uuid4().hex[:8]
        record["history"].append({"started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                  "resume": bool(resume), "n_workers": len(client.scheduler_info().get("workers", {}))})
        (out / SPEC).write_text(json.dumps(record, indent=1))
        ac = as_completed()
        state["t0"] = time.perf_counter()
        futures = {}                    # run id -> (future, key, spec)
        by_key = {}                     # future key -> run id

        def submit(key, spec):
            if spec.run_id in futures or (max_runs is not None and state["executed"] >= max_runs):
                return
            state["executed"] += 1
            fn, args = plan.protocol.task(spec, key[0], out, pack_f)
            # the intact vessel's searches first: an analysis stopped early has its intact polar
            prio = 1 if key[2] == INTACT.name else 0
            fut = client.submit(fn, *args, key=f"capability-{spec.run_id}-{token}", pure=False, priority=prio)
            futures[spec.run_id] = (fut, key, spec)
            by_key[fut.key] = spec.run_id
            ac.add(fut)

        for key, need in todo.items():
            for spec in need:
                submit(key, spec)
        # counted in searches with the runs of runs.csv so far: the summary's count
        bar = sweep.Bar(len(loop.searches), label="capability", unit="searches") if progress else None
        if bar:
            bar.note(f"{len(loop.runs)} runs")
            for _ in range(len(loop.searches) - len(todo)):
                bar.update(True)
        state["finished"] = 0
        for fut in ac:
            rid = by_key[fut.key]
            _, key0, spec = futures[rid]
            if fut.status == "finished":
                row = fut.result()
            else:
                status, error = sweep.failure_row(fut)
                row = {"run_id": rid, "status": status, "error": error, "holds": False}
            fut.release()
            row.update({**spec.meta, "stage": loop.searches[key0].stage})
            state["finished"] += 1
            writer.append(row)
            for key in loop.take(rid, row):
                need = loop.step(key)
                for s in need:
                    submit(key, s)
                if not need and bar:
                    bar.update(loop.searches[key].failed is None)
            if bar:
                bar.note(f"{len(loop.runs)} runs")
        if bar:
            bar.close()
    finally:
        if own:
            sweep.close_quietly(own)

def _runs_done(loop, key):
    """The number of runs the search ``key`` used that were run (a failing Level 3 condition lists
    every seed's run, but the seeds after the first that failed are never run)."""
    return len({r for r in loop.used.get(key, []) if r in loop.runs})


def seed_subset_results(plan_for, runs, guesses, seed_sets, bisect=0):
    """Seed sensitivity from one set of runs, running nothing: for each seed set of ``seed_sets``
    (e.g. (1,), (1, 2, 3), (1, ..., 5)) the searches ``guesses`` ({(system, heading, failure
    name): first Beaufort number}) replayed with the protocol of ``plan_for(seeds)`` (a
    :class:`Plan`, as :func:`make_plan` gives) over ``runs`` (run id -> decided runs.csv row; the
    run ids do not depend on the seed set, so the runs of the largest set serve every subset).
    Returns {seeds: {key: {'beaufort', 'wind_limit', 'wind_fail', 'complete', 'missing' (run ids
    the replay needs that ``runs`` lacks), 'run_ids' (the runs used), 'conditions' ([(wind speed,
    holds, [rows])] in the order tried)}}}."""
    out = {}
    for seeds in seed_sets:
        plan = plan_for(tuple(seeds))
        proto = plan.protocol
        searches = {k: proto.search(int(g), bisect) for k, g in guesses.items()}
        loop = Loop(proto, searches, runs=runs, failures={f.name: f for f in plan.failures})
        res = {}
        for key in searches:
            need = loop.step(key)
            search = searches[key]
            conds = [(w, h, loop.conditions[(key, w)][1]) for w, h in search.tried.items()
                     if (key, w) in loop.conditions]
            res[key] = {**search.result, "complete": search.stage == "done" and not search.failed and not need,
                        "missing": [s.run_id for s in need],
                        "run_ids": [r for r in dict.fromkeys(loop.used.get(key, [])) if r in runs],
                        "conditions": conds}
        out[tuple(seeds)] = res
    return out


def heading_rows(plan, loop, qs, mode="intact"):
    """capability.csv rows: per heading the quasi-static columns and, per system and failure case
    searched, the search's result (``<name>.beaufort``, ``.wind_limit``, ``.wind_fail``, ``.runs``,
    ``.status``; a failure case's columns as ``<name>@<group>.*``), and with failures the
    worst-case envelope ``<name>@worst.*`` (the lowest over the groups searched at that heading,
    ``.group`` the one that gives it; incomplete when any of them is)."""
    rows = []
    for q in qs:
        h = q["heading_deg"]
        row = dict(q)
        for s, d in plan.sysdefs.items():
            if plan.protocol.name == "level1":
                continue
            name = d.name
            env = []
            for f in plan.failures:
                key = (s, h, f.name)
                if key not in loop.searches:
                    continue
                search = loop.searches[key]
                res = search.result
                complete = search.stage == "done" and not search.failed
                prefix = name if f.intact else f"{name}@{f.name}"
                cells = {"beaufort": res["beaufort"] if complete else math.nan,
                         "wind_limit": res["wind_limit"] if complete else math.nan,
                         "wind_fail": res["wind_fail"], "runs": _runs_done(loop, key),
                         "status": "done" if complete else (search.failed or "incomplete")}
                row.update({f"{prefix}.{k}": v for k, v in cells.items()})
                if not f.intact:
                    env.append((f.name, cells))
            if env:
                if all(c["status"] == "done" for _, c in env):
                    g, c = min(env, key=lambda gc: (gc[1]["beaufort"], _float(gc[1]["wind_limit"])
                                                    if math.isfinite(_float(gc[1]["wind_limit"])) else -1.0))
                    row.update({f"{name}@{WORST}.beaufort": c["beaufort"], f"{name}@{WORST}.wind_limit": c["wind_limit"],
                                f"{name}@{WORST}.group": g, f"{name}@{WORST}.status": "done"})
                else:
                    row.update({f"{name}@{WORST}.beaufort": math.nan, f"{name}@{WORST}.wind_limit": math.nan,
                                f"{name}@{WORST}.group": "", f"{name}@{WORST}.status": "incomplete"})
        rows.append(row)
    return rows


def condition_rows(plan, loop, out):
    """conditions.csv rows: one per decided condition (the protocol's :meth:`Protocol.summary`;
    Level 3 with the window samples of its runs, read from ``runs/<id>/window.npz``)."""
    rows = []
    for (key, wind), (cond, runs) in sorted(loop.conditions.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        specs = plan.protocol.runs(cond)
        if isinstance(plan.protocol, Level3Protocol):
            samples = [load_window(out, s.run_id) if r is not None else None for s, r in zip(specs, runs)]
            samples = [x for x, r in zip(samples, runs) if r is not None]
            row = plan.protocol.summary(cond, runs, samples)
        else:
            row = plan.protocol.summary(cond, runs)
        row["system"] = plan.sysdefs[cond.system].name
        row["run_ids"] = ";".join(s.run_id for s, r in zip(specs, runs) if r is not None)
        rows.append(row)
    return rows


def notation(rows, intact_col, worst_col=None, level="L3"):
    """``DP capability-<level>(A, B, C, D)`` (DNV-ST-0111, as SPEC section 10 states it): A the
    lowest DP capability number (Beaufort number) within +-30 deg of the bow, intact; B the lowest
    over 360 deg, intact; C and D the same after the worst-case single failure (``worst_col``;
    '-' without failure cases or where a number is missing)."""
    def pair(col):
        if col is None or not rows or col not in rows[0]:
            return "-", "-"
        bow = [_float(r[col]) for r in rows if abs(_rel(r["heading_deg"])) <= 30.0 + 1e-9]
        allround = [_float(r[col]) for r in rows]
        cell = lambda v: "-" if not v or not all(math.isfinite(x) for x in v) else f"{int(min(v))}"  # noqa: E731
        return cell(bow), cell(allround)

    a, b = pair(intact_col)
    c, d = pair(worst_col)
    return f"DP capability-{level}({a}, {b}, {c}, {d})"


def notations(rows, names, failures=True, protocol="regular"):
    """The notation lines of an analysis: Level 1 (the quasi-static curve with DNV's factors) and,
    per system, the time domain's (``L3`` for the Level 3 protocol, ``TD`` for today's
    regular-sea protocol, which is not Level 3)."""
    w = f"@{WORST}" if failures else None
    lines = [f"{notation(rows, 'qs_level1_bf', 'qs_level1_bf' + w if w else None, 'L1')}  quasi-static, "
             f"x1.25 load, x0.9 thrust"]
    level = "L3" if protocol == "level3" else "TD"
    for n in names:
        lines.append(f"{notation(rows, f'{n}.beaufort', f'{n}{w}.beaufort' if w else None, level)}  {n}")
    return lines


def write_outputs(plan, loop, qs, out, record, state, mode="intact"):
    """capability.csv, conditions.csv, capability.txt (table and notations), the figures and
    capability.json's closing record; returns the :class:`Analysis`."""
    t0 = state["t0"] if state["t0"] is not None else state["t_end"]
    wall = state["t_end"] - state["t0"] if state["t0"] is not None else 0.0
    rows = heading_rows(plan, loop, qs, mode)
    _write_rows(out / HEADINGS_CSV, rows)
    conds = condition_rows(plan, loop, out)
    if conds:
        _write_rows(out / CONDITIONS_CSV, conds)
    executed = state["executed"]
    record.update({"wall_time_s": wall, "runs_total": len(loop.runs), "runs_executed_last": executed})
    record["history"].append({"finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                              "runs_executed": executed, "wall_time_s": wall})
    names = [d.name for d in plan.sysdefs.values()] if plan.protocol.name != "level1" else []
    groups = [f.name for f in plan.failures if not f.intact]
    analysis = Analysis(out, names, plan.headings, rows, list(loop.runs.values()), executed, wall,
                        t0 - state["t_setup"], conditions=conds, protocol=plan.protocol.name, groups=groups)
    analysis.notations = notations(rows, names, bool(groups), plan.protocol.name)
    record["notations"] = analysis.notations
    (out / SPEC).write_text(json.dumps(record, indent=1))
    analysis.table = summary_table(rows, names, groups) + "\n" + "\n".join(analysis.notations)
    (out / TABLE).write_text(analysis.table + "\n")
    c = plan.criterion
    if plan.protocol.name == "level3":
        title = (f"Level 3: {len(plan.protocol.seeds)} seed(s), {c.transient_s:g} s ramp + "
                 f"{plan.experiment['stop_time'] - c.transient_s:g} s window; {c.position_m:g} m / {c.heading_deg:g} deg")
    elif plan.protocol.name == "level1":
        title = "Level 1 (quasi-static)"
    else:
        title = (f"{plan.experiment['stop_time']:g} s runs from the set-point; criterion {c.position_m:g} m / "
                 f"{c.heading_deg:g} deg after {c.transient_s:g} s")
    analysis.figure = polar_figure(rows, names, out / FIGURE, title=title)
    if groups or plan.protocol.name != "regular":
        analysis.figures = [capability_polars(rows, n, groups, out / f"capability_{n or 'level1'}.png", title,
                                              level="L3" if plan.protocol.name == "level3" else "TD")
                            for n in (names or [None])]
    return analysis


def _write_rows(path, rows):
    cols = list(dict.fromkeys(k for r in rows for k in r))     # the union (a 'worst' group is per heading)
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


def summary_table(rows, names, groups=()):
    """Plain-text table: capability numbers per curve (limiting wind speed, Beaufort number); with
    failure ``groups``, the curves after each group's failure and the worst-case envelope too."""
    curves = [("quasi-static, Level 1 (x1.25 load, x0.9 thrust)", "qs_level1_wind", "qs_level1_bf"),
              ("quasi-static, bare (x1, x1)", "qs_bare_wind", "qs_bare_bf")]
    for g in list(groups) + ([WORST] if groups else []):
        what = "worst-case failure" if g == WORST else f"{g} failed"
        curves.append((f"quasi-static, Level 1, {what}", f"qs_level1_wind@{g}", f"qs_level1_bf@{g}"))
    curves += [(f"time domain, {n}", f"{n}.wind_limit", f"{n}.beaufort") for n in names]
    for n in names:
        for g in list(groups) + ([WORST] if groups else []):
            what = "worst-case failure" if g == WORST else f"{g} failed"
            curves.append((f"time domain, {n}, {what}", f"{n}@{g}.wind_limit", f"{n}@{g}.beaufort"))
    width = max([50] + [len(c[0]) for c in curves])
    lines = [f"{'curve':<{width}} {'lowest within +-30 deg of the bow':>36} {'lowest all round':>28}"]
    for label, wcol, bcol in curves:
        if not rows or not all(wcol in r for r in rows):      # ('worst' mode: a group at some headings only)
            continue
        (wb, hb), (wa, ha) = capability_numbers(rows, wcol)
        bf_b = min((_float(r[bcol]) for r in rows if abs(_rel(r["heading_deg"])) <= 30 + 1e-9), default=math.nan)
        bf_a = min((_float(r[bcol]) for r in rows), default=math.nan)
        lines.append(f"{label:<{width}} {_fmt(wb, bf_b, hb):>36} {_fmt(wa, bf_a, ha):>28}")
    lines.append("wind speed [m/s] (Beaufort number) at the heading [deg off the bow]; the Beaufort number "
                 "is the highest that holds (0: not BF 1; -1: not even calm water); NaN wind: none held")
    return "\n".join(lines)


def _fmt(w, bf, h):
    bf_txt = "-" if not math.isfinite(bf) else f"{int(bf)}"
    w_txt = "nan" if not math.isfinite(w) else f"{w:.1f}"
    h_txt = "-" if not math.isfinite(h) else f"{h:g}"
    return f"{w_txt} m/s (BF {bf_txt}) at {h_txt}"


#: the polar plots' orientation: theta zero at the top ("N") = environment from ahead, theta
#: increasing clockwise (direction -1), so 90 deg (from starboard) is on the right, as on a ship
#: seen from above with the bow up
POLAR_ORIENTATION = "0 deg = from ahead (top), clockwise towards starboard (90 deg, right)"


def has_data(values):
    """True when a curve has a value to draw at some heading (not every entry NaN or missing): a
    curve without one is neither drawn nor listed in a polar plot's legend (:func:`polar_curves`)."""
    return any(math.isfinite(_float(v)) for v in values)


def polar_figure(rows, names, path, title=""):
    """Polar capability plot: limiting wind speed per heading (:data:`POLAR_ORIENTATION`), one
    curve per system and the two quasi-static curves. A curve with no value at any heading (e.g.
    no search complete) is not drawn and is named under the legend instead."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from dpcosim import environment

    fig, ax = plt.subplots(figsize=(8.5, 8.5), subplot_kw={"projection": "polar"})
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    th = [r["heading_deg"] for r in rows]
    omitted = []

    def curve(col, style, label, **kw):
        r = [_float(row.get(col)) for row in rows]
        if not has_data(r):
            omitted.append(label)
            return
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
    ax.set_title(f"DP capability: limiting wind speed [m/s] per environment direction off the bow\n"
                 f"({POLAR_ORIENTATION})\n{title}", fontsize=9, pad=20)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.2), fontsize=8)
    if omitted:
        fig.text(0.5, 0.0, "not drawn (no heading with a result): " + "; ".join(omitted), ha="center",
                 va="top", fontsize=7)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)

def polar_curves(rows, name, groups, kind, level="L3"):
    """The curves of one of :func:`capability_polars`' two polars: ``kind`` 'bf' (the DP capability
    number) or 'wind' (the limiting wind speed [m/s]). Returns (curves, omitted): curves a list of
    ``{'label', 'values', 'style', 'color', 'lw'}`` (values per row, NaN = a gap: an incomplete
    search; BF -1, not even calm water, drawn as 0), Level 1 (dashed) and time domain (solid) for
    the intact vessel, each group's failure and the worst-case envelope where the rows have those
    columns at every heading; omitted the labels of the curves that have columns but no value at
    any heading (:func:`has_data`): they are not drawn and not in the legend."""
    def vals(col):
        v = [_float(r.get(col)) for r in rows]
        return [math.nan if not math.isfinite(x) else max(x, 0.0) for x in v]

    cases = [("", "intact", 0, 2.0)] + [(f"@{g}", f"after {g} failure", 2 + i, 0.9) for i, g in enumerate(groups)]
    if groups:
        cases.append((f"@{WORST}", "worst-case failure (envelope)", 1, 2.6))
    curves, omitted = [], []
    for sfx, label, color, lw in cases:
        cols = [(f"qs_level1_{'bf' if kind == 'bf' else 'wind'}{sfx}", "--", lw * 0.7, f"Level 1, {label}")]
        if name is not None:
            cols.append((f"{name}{sfx}.{'beaufort' if kind == 'bf' else 'wind_limit'}", "-o", lw,
                         f"{level} {name}, {label}"))
        for col, style, width, text in cols:
            if not (rows and all(col in r for r in rows)):     # e.g. a group not searched ('worst' mode)
                continue
            v = vals(col)
            if not has_data(v):
                omitted.append(text)
                continue
            curves.append({"label": text, "values": v, "style": style, "color": f"C{color}", "lw": width})
    return curves, omitted


def capability_polars(rows, name, groups, path, title="", level="L3"):
    """Two polar plots side by side for one system: the DP capability number (the highest
    Beaufort number that holds) and the limiting wind speed [m/s] per environment direction off
    the bow (:data:`POLAR_ORIENTATION`), each with the intact vessel, every redundancy group's
    failure and the worst-case envelope, in the time domain (solid; ``name`` None: none) and
    Level 1 (dashed); :func:`polar_curves` chooses the curves (one without any value is left out
    and named under the legend)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from dpcosim import environment

    fig, axes = plt.subplots(1, 2, figsize=(15, 8), subplot_kw={"projection": "polar"})
    th = [r["heading_deg"] for r in rows]
    tt = np.radians(th + th[:1])
    omitted = []
    for ax, (kind, unit) in zip(axes, (("bf", "DP capability number (Beaufort)"), ("wind", "limiting wind speed [m/s]"))):
        ax.set_theta_zero_location("N")
        ax.set_theta_direction(-1)
        curves, left = polar_curves(rows, name, groups, kind, level)
        omitted = omitted or left
        for c in curves:
            v = c["values"]
            ax.plot(tt, v + v[:1], c["style"], color=c["color"], lw=c["lw"],
                    **({"ms": 2.5} if "o" in c["style"] else {}), label=c["label"])
        if kind == "bf":
            ax.set_rticks(range(0, 12, 2))
            ax.set_rlim(0, 11)
        else:
            ticks = [environment.BEAUFORT[b].wind_speed for b in environment.BEAUFORT_NUMBERS]
            ax.set_rticks(ticks[::2])
            ax.set_yticklabels([f"{t:g}" for t in ticks[::2]], fontsize=7)
            ax.set_rlim(0, ticks[-1])
        ax.set_title(unit, fontsize=10, pad=18)
    axes[0].legend(loc="upper left", bbox_to_anchor=(-0.25, -0.05), fontsize=7, ncol=2)
    if omitted:
        axes[1].text(0.5, -0.08, "not drawn (no heading with a result):\n" + "\n".join(omitted),
                     transform=axes[1].transAxes, ha="center", va="top", fontsize=7)
    fig.suptitle(f"DP capability{': ' + name if name else ''} (environment direction off the bow: "
                 f"{POLAR_ORIENTATION})\n{title}", fontsize=10)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


# ---- the generated example (docs/capability_results.md) ---------------------------------------------
def markdown_report(analysis, figure_link=None, command=None, extra_links=()):
    """Markdown section of an analysis: the command, wall time and run counts, the short table (with
    the notations), the figures (``figure_link``, ``extra_links``: the per-system polar pairs), and
    the per-heading table (Beaufort number and wind speed limits; with failures the worst case)."""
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
    if spec.get("protocol") == "level3":
        lines[1] = (f"Systems: {', '.join(a.systems)}; {len(a.headings)} headings; **Level 3 protocol**: per condition "
                    f"{len(spec.get('seeds', []))} seed(s) ({', '.join(str(x) for x in spec.get('seeds', []))}), each a "
                    f"{c['transient_s']:g} s build-up ramp (not judged) + "
                    f"{spec['experiment']['stop_time'] - c['transient_s']:g} s assessed window, h = "
                    f"{spec['experiment']['step_size']:g} s, irregular sea with gusts from the set-point; criterion: "
                    f"within {c['position_m']:g} m and {c['heading_deg']:g} deg over the window, every seed; failure "
                    f"cases: {spec.get('failures')}; bisection steps on the wind speed: {spec.get('bisect')}.")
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
    for link in extra_links:
        lines += [f"![capability polars]({link})", ""]
    worst = bool(a.groups) and a.rows and f"qs_level1_bf@{WORST}" in a.rows[0]
    head = ["heading [deg]", "QS Level 1 [m/s] (BF)", "QS bare [m/s] (BF)"]
    if worst:
        head += ["QS Level 1 worst case [m/s] (BF, group)"]
    for n in a.systems:
        head += [f"{n} [m/s] (BF)", f"{n}: fails at [m/s]", f"{n} runs"]
        if worst:
            head += [f"{n} worst case [m/s] (BF, group)"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def f(v, spec=".1f"):
        v = _float(v)
        return "-" if not math.isfinite(v) else format(v, spec)

    for r in a.rows:
        cells = [f"{r['heading_deg']:g}", f"{f(r['qs_level1_wind'])} ({r['qs_level1_bf']})",
                 f"{f(r['qs_bare_wind'])} ({r['qs_bare_bf']})"]
        if worst:
            cells += [f"{f(r[f'qs_level1_wind@{WORST}'])} ({r[f'qs_level1_bf@{WORST}']}, {r[f'qs_level1_group@{WORST}']})"]
        for n in a.systems:
            bf = _float(r[f"{n}.beaufort"])
            status = r[f"{n}.status"]
            cells += [f"{f(r[f'{n}.wind_limit'])} ({'-' if not math.isfinite(bf) else int(bf)})"
                      + ("" if status == "done" else f" {status}"),
                      f(r[f"{n}.wind_fail"]), str(r[f"{n}.runs"])]
            if worst:
                wb = _float(r.get(f"{n}@{WORST}.beaufort"))
                cells += [f"{f(r.get(f'{n}@{WORST}.wind_limit'))} ({'-' if not math.isfinite(wb) else int(wb)}, "
                          f"{r.get(f'{n}@{WORST}.group') or '-'})"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "BF -1: the system does not hold even in calm water; the wind speed of a curve is the highest "
              "that held (the table's top, 32.6 m/s, when BF 11 held); 'fails at': the lowest tried that did not."]
    return "\n".join(lines) + "\n"
