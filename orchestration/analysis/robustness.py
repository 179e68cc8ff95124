"""Robustness map of a system by co-simulation (issue 11): true delay x measurement latency x vessel.

Every cell of the grid is one co-simulation of the system in which only the *plant* differs from
what the controller assumes (orchestration.system.with_plant): the delays of the thrust connection
are ``c`` times those of the system file (rounded to the step), the measurement connection is
``L`` seconds late, and the vessel is one of the variants of ``systems/base/vessel/``. The
controller's start values (its T_x, T_y, T_n, its model) are those of the system file in every
cell. The cells run as one Dask sweep (orchestration.sweep.run_sweep: LocalCluster by default or
``--scheduler``, resumable, failures recorded), the references as a second one.

Definitions (docs/sweeps.md, "Robustness maps"):

* **settles**: the run reaches its stop time (600 s in the catalogue) and the final errors are
  ``|e_x| < 0.5 m``, ``|e_y| < 0.5 m``, ``|e_psi| < 1 deg`` (metrics.py ``final``);
  **unsettled**: it reaches the stop time outside those bands; **diverged**: the master's
  divergence exit (DivergenceError, the system's ``[divergence]`` envelope), with the time reached;
  **failed**: any other error.
* **reference run** of a vessel: the same system file and start values with the thrust delay set
  to 0 (``plant.delay_factor.<thrust> = 0``), no latency, the same vessel variant, and the
  controller's predictor off (``controller.predictor = 0``, nothing to predict; ``--reference-set``
  to change): the same law and gains on a plant without delay.
* **ideal bound** per DOF i (x, y, psi) and cell: ``IAE_ideal_i = IAE_nodelay_i + |e0_i| T_i``,
  with ``IAE_nodelay`` the reference run's IAE for the cell's vessel, ``|e0_i|`` the initial error
  and ``T_i`` the cell's true loop delay of the channel acting on DOF i: the thrust delay used
  (surge -> x, sway -> y, yaw -> psi) plus the measurement latency used. A causal controller cannot
  act on the ship before ``T_i``; the best it can do is the no-delay response shifted by ``T_i``.
* **IAE ratio** ``IAE_i / IAE_ideal_i`` per DOF, and ``ratio_max`` over the three DOFs; NaN for a
  cell that did not reach its stop time (its IAE is that of a shorter run).

Outputs in the map folder: ``grid/`` and ``reference/`` (the two sweeps: sweep.csv, sweep.json,
runs/), ``robustness.csv`` (one row per cell, :data:`COLUMNS`), ``robustness.png`` (the figure).
"""

from dataclasses import dataclass, field
import csv
import json
import math
import os
import sys
import time
from pathlib import Path

from orchestration.build import DEFAULT_OUT
from orchestration.errors import SystemFileError

DELAY_FACTORS = (0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3)
LATENCIES = (0.0, 0.1, 0.2, 0.5, 1.0)                    # s
VESSELS = ("nominal", "mismatch", "strong_heavy", "strong_light")
THRUST, MEASUREMENT = "thrust", "measurement"            # the catalogue's connection names
REFERENCE_SET = {"controller.predictor": 0}
DOFS = ("x", "y", "psi")
# thrust channel -> the DOF it acts on: the vessel's force inputs, or (systems with real thrusters,
# systems/base/thrusters.toml) the thrusters' commanded force, allocated and delivered to the same DOF
CHANNEL_DOF = {"tau_x": "x", "tau_y": "y", "tau_n": "psi", "tau_c_x": "x", "tau_c_y": "y", "tau_c_n": "psi"}
BANDS = {"x": 0.5, "y": 0.5, "psi": math.radians(1.0)}      # settles: final |e| below these
CSV_NAME, FIGURE_NAME, SPEC_NAME = "robustness.csv", "robustness.png", "robustness.json"
CLASSES = ("settles", "unsettled", "diverged", "failed")
#: criteria of the first class: "settle" (a calm-water step response: final |e| inside BANDS) or
#: "station" (station keeping in a sea, the honest systems: max |e_xy| <= HOLD["xy"] and max |e_psi| <=
#: HOLD["psi"] over t >= assess_from, from the run's results.csv; the class is then still called
#: "settles" in robustness.csv, the spec's "criterion" says which)
CRITERIA = ("settle", "station")
HOLD = {"xy": 5.0, "psi": math.radians(3.0)}                 # m, rad: issue 23's station-keeping box

COLUMNS = (["system", "vessel", "delay_factor", "latency", "status", "class", "t_end"]
           + [f"T_used.{d}" for d in DOFS] + ["latency_used"]
           + [f"{d}.{m}" for m in ("final", "IAE", "IAE_nodelay", "e0", "bound", "ratio") for d in DOFS]
           + ["ratio_max", "hold.xy_max", "hold.psi_max_deg", "run_id", "reference_run_id", "reference_status",
              "error"])


def _p(kind, conn):
    return f"plant.{kind}.{conn}"


@dataclass
class MapResult:
    system: str
    out_dir: Path
    cells: list                         # dicts with COLUMNS
    csv_path: Path
    figure: Path | None
    wall_time_s: float = math.nan       # both sweeps, first submission to last row
    executed: int = 0                   # runs made by this call
    spec: dict = field(default_factory=dict)

    def count(self, cls="settles", vessel=None):
        return sum(1 for c in self.cells if c["class"] == cls and (vessel is None or c["vessel"] == vessel))


def cell_priority(params, thrust=THRUST, measurement=MEASUREMENT):
    """Order in which the cells start (higher first), so that an interrupted map already answers
    issue 11's questions: c = 1, L = 0 on every vessel (3), the corners of the box c = 0.8 ... 1.2,
    L = 0 ... 0.5 s (2), the rest of the box (1), the rest of the grid (0)."""
    c, L = float(params[_p("delay_factor", thrust)]), float(params[_p("latency", measurement)])
    if abs(c - 1.0) < 1e-9 and L == 0.0:
        return 3
    in_box = 0.8 - 1e-9 <= c <= 1.2 + 1e-9 and L <= 0.5 + 1e-9
    corner = min(abs(c - 0.8), abs(c - 1.2)) < 1e-9 and (L == 0.0 or abs(L - 0.5) < 1e-9)
    return 2 if corner else 1 if in_box else 0


def classify(row, bands=BANDS, hold=None):
    """A sweep row -> one of :data:`CLASSES` (see the module docstring). With ``hold`` (a dict
    ``{'xy': max |e_xy| [m], 'psi': max |e_psi| [rad]}`` measured over the assessed window), the
    first class is station keeping inside :data:`HOLD` instead of the final errors inside ``bands``."""
    status = row.get("status")
    if status == "DivergenceError":
        return "diverged"
    if status != "ok":
        return "failed"
    if hold is not None:
        ok = all(math.isfinite(hold[k]) and hold[k] <= HOLD[k] for k in ("xy", "psi"))
        return "settles" if ok else "unsettled"
    finals = [_num(row.get(f"{d}.final")) for d in DOFS]
    if all(math.isfinite(f) and f < bands[d] for f, d in zip(finals, DOFS)):
        return "settles"
    return "unsettled"


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _dof_delays(system, connection):
    """DOF -> index of the element of ``connection`` that acts on it (by destination name)."""
    elems = [c for c in system.connections if c.name == connection]
    if not elems:
        raise SystemFileError(f"system {system.name} has no connection {connection!r} to perturb")
    out = {}
    for i, c in enumerate(elems):
        var = c.destination.split(".", 1)[1]
        if var in CHANNEL_DOF:
            out[CHANNEL_DOF[var]] = i
    if set(out) != set(DOFS):
        raise SystemFileError(f"connection {connection!r} of {system.name} does not feed "
                              f"{', '.join('*.' + v for v in CHANNEL_DOF)}: no per-DOF ideal bound")
    return out


def station_hold(results_csv, assess_from):
    """``{'xy': max |e_xy| [m], 'psi': max |e_psi| [rad]}`` of a run over t >= ``assess_from`` [s],
    errors from the set-point (metrics.errors, the system's [dp] pose and set-point); NaN without rows."""
    import numpy as np

    from orchestration import metrics as metrics_mod
    from orchestration import results as results_mod

    nan = {"xy": math.nan, "psi": math.nan}
    try:
        res = results_mod.read_csv(results_csv)
        md = json.loads((Path(results_csv).parent / "metadata.json").read_text())
    except (OSError, ValueError):
        return nan
    late = res["time"] >= assess_from - 1e-9
    if not late.any():
        return nan
    dp = md.get("dp") or {}
    e = metrics_mod.errors(res[late], dp.get("eta_d") or (0.0, 0.0, 0.0), dp if dp.get("pose") else None)
    return {"xy": float(np.max(np.hypot(e["x"], e["y"]))), "psi": float(np.max(np.abs(e["psi"])))}


def cell(row, ref, index, system_name, thrust=THRUST, measurement=MEASUREMENT, runs_dir=None,
         criterion="settle", assess_from=None):
    """One map cell from its grid sweep row and the reference row of its vessel (None if missing).
    With ``criterion='station'`` the class is station keeping over t >= ``assess_from`` (read from
    ``runs_dir/<run_id>/results.csv``)."""
    hold = None
    if criterion == "station":
        hold = station_hold(Path(runs_dir) / str(row.get("run_id")) / "results.csv", assess_from) \
            if row.get("status") == "ok" else {"xy": math.nan, "psi": math.nan}
    delays = json.loads(row["plant.delays"]) if row.get("plant.delays") else {}
    thrust_used = delays.get(thrust)
    lat = delays.get(measurement)
    lat_used = float(lat[0]) if lat and lat[0] is not None else 0.0
    out = {"system": system_name, "vessel": row["plant.vessel"],
           "delay_factor": _num(row[_p("delay_factor", thrust)]), "latency": _num(row[_p("latency", measurement)]),
           "status": row.get("status"), "class": classify(row, hold=hold), "t_end": _num(row.get("t_end")),
           "hold.xy_max": hold["xy"] if hold else math.nan,
           "hold.psi_max_deg": math.degrees(hold["psi"]) if hold else math.nan,
           "latency_used": lat_used, "run_id": row.get("run_id"), "error": row.get("error", ""),
           "reference_run_id": ref.get("run_id") if ref else "", "reference_status": ref.get("status") if ref else "missing"}
    complete = out["status"] == "ok"
    ratios = []
    for d in DOFS:
        T = float(thrust_used[index[d]]) if thrust_used and thrust_used[index[d]] is not None else 0.0
        out[f"T_used.{d}"] = T
        out[f"{d}.final"] = _num(row.get(f"{d}.final"))
        out[f"{d}.IAE"] = _num(row.get(f"{d}.IAE"))
        e0 = _num(row.get(f"{d}.initial"))
        out[f"{d}.e0"] = e0
        nodelay = _num(ref.get(f"{d}.IAE")) if ref and ref.get("status") == "ok" else math.nan
        out[f"{d}.IAE_nodelay"] = nodelay
        bound = nodelay + e0 * (T + lat_used)
        out[f"{d}.bound"] = bound
        r = out[f"{d}.IAE"] / bound if complete and bound > 0 else math.nan
        out[f"{d}.ratio"] = r
        ratios.append(r)
    out["ratio_max"] = max(ratios) if all(math.isfinite(r) for r in ratios) else math.nan
    return out


def _floats(values, option):
    out = []
    for v in values:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise SystemFileError(f"{option}: {v!r} is not a number") from None
        if not (math.isfinite(x) and x >= 0):
            raise SystemFileError(f"{option}: {v!r} must be a number >= 0")
        out.append(x)
    if not out or len(set(out)) != len(out):
        raise SystemFileError(f"{option}: give distinct values, got {list(values)}")
    return tuple(out)


def run_map(system, out, delay_factors=DELAY_FACTORS, latencies=LATENCIES, vessels=VESSELS,
            stop_time=None, step_size=None, start=None, reference_set=None, thrust=THRUST,
            measurement=MEASUREMENT, workers=None, scheduler=None, client=None, resume=False,
            overwrite=False, fmu_dir=DEFAULT_OUT, progress=True, figure=True, criterion="settle",
            assess_from=None):
    """Run (or complete, with ``resume``) the robustness map of ``system`` into ``out``.

    Parameters
    ----------
    system : str or Path
        Catalogue name or system file.
    out : str or Path
        The map folder (``grid/``, ``reference/``, robustness.csv, robustness.png, robustness.json).
    delay_factors, latencies, vessels : sequences
        The grid: factors c of the thrust connection's delays [-], measurement latencies L [s],
        vessel variant names (systems/base/vessel/).
    stop_time, step_size : float, optional
        Experiment overrides [s] (default: the system's; "settles" is judged at the stop time).
    start : dict, optional
        Start values common to every run, references included (``--set``).
    reference_set : dict, optional
        Start values that make the reference run (default ``{'controller.predictor': 0}``); its
        thrust delay is always 0 and it has no latency.
    thrust, measurement : str
        Names of the delayed (actuator) connection and of the measurement connection.
    workers, scheduler, client, resume, overwrite, fmu_dir, progress
        As in :func:`orchestration.sweep.run_sweep` (one client is shared by both sweeps).
    criterion : {"settle", "station"}
        What the first class means (:data:`CRITERIA`): the calm-water final errors, or station
        keeping inside :data:`HOLD` over t >= ``assess_from`` [s] (default: half the stop time).

    Returns
    -------
    MapResult
    """
    from orchestration import sweep as sweep_mod
    from orchestration import system as system_mod

    out = Path(out).resolve()
    delay_factors = _floats(delay_factors, "--delay-factors")
    latencies = _floats(latencies, "--latencies")
    vessels = tuple(vessels)
    for v in vessels:
        system_mod.vessel_variant(v, "--vessels")
    if not vessels or len(set(vessels)) != len(vessels):
        raise SystemFileError(f"--vessels: give distinct variant names, got {list(vessels)}")
    start = dict(start or {})
    reference_set = dict(REFERENCE_SET if reference_set is None else reference_set)
    sysdef = system_mod.with_overrides(system_mod.load(system), stop_time, step_size, start=start)
    index = _dof_delays(sysdef, thrust)
    criterion, assess_from = _criterion(criterion, assess_from, sysdef)
    if not any(c.name == measurement for c in sysdef.connections):
        raise SystemFileError(f"system {sysdef.name} has no connection {measurement!r} for the latency")
    grid = [sweep_mod.Vary("plant.vessel", values=vessels),
            sweep_mod.Vary(_p("delay_factor", thrust), values=delay_factors),
            sweep_mod.Vary(_p("latency", measurement), values=latencies)]
    ref_start = {**start, **reference_set, _p("delay_factor", thrust): 0.0}
    spec = {"system": str(system), "delay_factors": delay_factors, "latencies": latencies, "vessels": vessels,
            "stop_time": sysdef.experiment["stop_time"], "step_size": sysdef.experiment["step_size"],
            "set": start, "reference_set": reference_set, "thrust": thrust, "measurement": measurement,
            "criterion": criterion, "assess_from": assess_from}
    out.mkdir(parents=True, exist_ok=True)
    own = None
    if client is None:
        client, cluster = sweep_mod._client(workers, scheduler)
        own = (client, cluster)
    try:
        common = dict(stop_time=stop_time, step_size=step_size, client=client, resume=resume,
                      overwrite=overwrite, fmu_dir=fmu_dir, figure=False, progress=progress)
        ref = sweep_mod.run_sweep(system, [sweep_mod.Vary("plant.vessel", values=vessels)], out / "reference",
                                  start=ref_start, label=f"{sysdef.name} references", **common)
        res = sweep_mod.run_sweep(system, grid, out / "grid", start=start, label=f"{sysdef.name} map",
                                  priority=lambda p: cell_priority(p, thrust, measurement), **common)
    finally:
        if own:
            own[0].close()
            if own[1] is not None:
                own[1].close()
    refs = {r["plant.vessel"]: r for r in ref.rows}
    cells = [cell(r, refs.get(r["plant.vessel"]), index, sysdef.name, thrust, measurement, out / "grid" / "runs",
                  criterion, assess_from) for r in res.rows]
    csv_path = write_csv(cells, out / CSV_NAME)
    grid_spec = json.loads((out / "grid" / sweep_mod.SPEC_NAME).read_text())
    (out / SPEC_NAME).write_text(json.dumps({**spec, "delay_factors": list(delay_factors),
                                             "latencies": list(latencies), "vessels": list(vessels),
                                             "commit": _commit(), "fmus_sha256": grid_spec.get("fmus_sha256"),
                                             "fmus_guid": _guids_of_runs(out / "grid") or fmu_guids(fmu_dir, sysdef),
                                             "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
                                            indent=1))
    fig = map_figure(cells, out / FIGURE_NAME, title=f"{sysdef.name}, {sysdef.experiment['stop_time']:g} s",
                     criterion=criterion, assess_from=assess_from) if figure else None
    return MapResult(sysdef.name, out, cells, csv_path, fig, ref.wall_time_s + res.wall_time_s,
                     len(ref.executed) + len(res.executed), spec)


def _criterion(criterion, assess_from, sysdef):
    if criterion not in CRITERIA:
        raise SystemFileError(f"--criterion: {criterion!r} is not one of {', '.join(CRITERIA)}")
    if criterion == "settle":
        return criterion, None
    exp = sysdef.experiment
    if assess_from is None:
        assess_from = 0.5 * (exp["start_time"] + exp["stop_time"])
    if not (math.isfinite(assess_from) and exp["start_time"] <= assess_from < exp["stop_time"]):
        raise SystemFileError(f"--assess-from: {assess_from!r} s is not inside the run "
                              f"({exp['start_time']:g} - {exp['stop_time']:g} s)")
    return criterion, float(assess_from)


def collect_map(out, figure=True, criterion=None, assess_from=None):
    """Assemble robustness.csv and the figure from the rows the two sweeps of ``out`` have finished,
    without running anything (an interrupted or still running map: the cells not run yet are missing
    from the CSV and blank in the figure). The grid is read from ``out/grid/sweep.json``."""
    from orchestration import sweep as sweep_mod
    from orchestration import system as system_mod

    out = Path(out).resolve()
    gspec = json.loads((out / "grid" / sweep_mod.SPEC_NAME).read_text())
    values = {v["ref"]: v["values"] for v in gspec["vary"]}
    thrust = next(r for r in values if r.startswith("plant.delay_factor.")).split(".", 2)[2]
    measurement = next(r for r in values if r.startswith("plant.latency.")).split(".", 2)[2]
    exp = gspec["experiment"]
    sysdef = system_mod.with_overrides(system_mod.load(gspec["system"]), exp["stop_time"], exp["step_size"],
                                       start={k: v for k, v in gspec.get("set", {}).items()})
    index = _dof_delays(sysdef, thrust)
    old = json.loads((out / SPEC_NAME).read_text()) if (out / SPEC_NAME).exists() else {}
    # the criterion: as given (a map still running has no robustness.json yet), else the finished map's
    criterion, assess_from = _criterion(criterion or old.get("criterion", "settle"),
                                        assess_from if assess_from is not None else old.get("assess_from"), sysdef)

    def rows(folder):
        out_rows = []
        for r in sweep_mod.read_csv(folder / sweep_mod.CSV_NAME):
            p = sweep_mod._parsed(r)
            p["plant.vessel"] = r["plant.vessel"]
            out_rows.append(p)
        return out_rows

    refs = {r["plant.vessel"]: r for r in rows(out / "reference")}
    grid = rows(out / "grid")
    cells = [cell(r, refs.get(r["plant.vessel"]), index, sysdef.name, thrust, measurement, out / "grid" / "runs",
                  criterion, assess_from) for r in grid]
    order = values["plant.vessel"]                     # grid order (a running sweep's rows are not)
    cells.sort(key=lambda c: (order.index(c["vessel"]) if c["vessel"] in order else len(order),
                              c["delay_factor"], c["latency"]))
    planned = math.prod(len(v) for v in values.values())
    spec = {**old, "system": gspec["system"], "delay_factors": values[_p("delay_factor", thrust)],
            "latencies": values[_p("latency", measurement)], "vessels": values["plant.vessel"],
            "stop_time": exp["stop_time"], "step_size": exp["step_size"], "set": gspec.get("set", {}),
            "thrust": thrust, "measurement": measurement, "fmus_sha256": gspec.get("fmus_sha256"),
            "fmus_guid": _guids_of_runs(out / "grid") or old.get("fmus_guid"),
            "cells_planned": planned, "cells_done": len(cells), "criterion": criterion, "assess_from": assess_from,
            "collected": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    spec.setdefault("finished", spec["collected"] if len(cells) == planned else "incomplete")
    csv_path = write_csv(cells, out / CSV_NAME)
    (out / SPEC_NAME).write_text(json.dumps(spec, indent=1))
    fig = map_figure(cells, out / FIGURE_NAME, title=f"{sysdef.name}, {exp['stop_time']:g} s"
                     + ("" if len(cells) == planned else f" ({len(cells)} of {planned} cells run)"),
                     criterion=criterion, assess_from=assess_from) if figure else None
    return MapResult(sysdef.name, out, cells, csv_path, fig, math.nan, 0, spec)


def _guids_of_runs(folder):
    """GUIDs of the FMUs a sweep's runs used (from the first run's metadata.json), {} if unknown."""
    from fmpy import read_model_description

    for md_path in sorted(Path(folder).glob("runs/*/metadata.json")):
        try:
            md = json.loads(md_path.read_text())
            return {Path(c["fmu"]).stem: read_model_description(c["fmu"]).guid
                    for c in md["components"].values()}
        except (OSError, ValueError, KeyError, Exception):
            return {}
    return {}


def fmu_guids(fmu_dir, system):
    """GUIDs of the catalogue FMUs a system uses, as built in ``fmu_dir`` (build.py derives the GUID
    from the SHA-256 of the FMU's sources: equal GUIDs = the same controller and model code)."""
    from fmpy import read_model_description

    from orchestration.build import ensure_fmus

    names = sorted({c.fmu for c in system.components.values() if not c.fmu.endswith(".fmu")})
    paths = ensure_fmus(fmu_dir, quiet=True)
    return {n: read_model_description(str(paths[n])).guid for n in names if n in paths}


def _commit():
    """``git describe --always --dirty`` of the repository the code runs from ('' if unknown)."""
    import subprocess

    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parent,
                              capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


# ---- robustness.csv ------------------------------------------------------------------------------
def write_csv(cells, path):
    path = Path(path)
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS, extrasaction="ignore")
        w.writeheader()
        for c in cells:
            w.writerow({k: repr(v) if isinstance(v, float) else ("" if v is None else v) for k, v in c.items()})
    os.replace(tmp, path)
    return path


def read_csv(path):
    """The cells of a robustness.csv (numbers parsed; NaN for empty)."""
    text = ("system", "vessel", "status", "class", "run_id", "reference_run_id", "reference_status", "error")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: (v if k in text else _num(v) if v != "" else math.nan) for k, v in r.items()} for r in rows]


# ---- summaries -----------------------------------------------------------------------------------
def stable_ranges(cells):
    """Per (vessel, latency): the range of delay factors around 1.0 in which every cell settles.

    Returns a list of dicts ``{vessel, latency, low, high, settled, total, worst_ratio}``: ``low``,
    ``high`` the smallest and largest factor of the contiguous run of settled cells (in grid order)
    that contains c = 1.0 (NaN when c = 1.0 does not settle or is not in the grid); ``settled`` the
    number of settled cells of the row out of ``total``; ``worst_ratio`` the largest ``ratio_max``
    inside the range.
    """
    out = []
    vessels = list(dict.fromkeys(c["vessel"] for c in cells))
    keys = sorted({(c["vessel"], c["latency"]) for c in cells}, key=lambda k: (vessels.index(k[0]), k[1]))
    for vessel, lat in keys:
        row = sorted((c for c in cells if c["vessel"] == vessel and c["latency"] == lat),
                     key=lambda c: c["delay_factor"])
        ok = [c["class"] == "settles" for c in row]
        centre = [i for i, c in enumerate(row) if abs(c["delay_factor"] - 1.0) < 1e-9]
        low = high = math.nan
        worst = math.nan
        if centre and ok[centre[0]]:
            i = j = centre[0]
            while i > 0 and ok[i - 1]:
                i -= 1
            while j < len(row) - 1 and ok[j + 1]:
                j += 1
            low, high = row[i]["delay_factor"], row[j]["delay_factor"]
            worst = max(c["ratio_max"] for c in row[i:j + 1])
        out.append({"vessel": vessel, "latency": lat, "low": low, "high": high, "settled": sum(ok),
                    "total": len(row), "worst_ratio": worst})
    return out


def summary(cells):
    """Plain text: cells per class per vessel, the stable ranges and the IAE ratios."""
    lines = []
    vessels = list(dict.fromkeys(c["vessel"] for c in cells))
    n = len(cells)
    counts = {k: sum(c["class"] == k for c in cells) for k in CLASSES}
    lines.append(f"{n} cells: " + ", ".join(f"{counts[k]} {k}" for k in CLASSES))
    for v in vessels:
        vc = [c for c in cells if c["vessel"] == v]
        rs = [c["ratio_max"] for c in vc if c["class"] == "settles" and math.isfinite(c["ratio_max"])]
        med = sorted(rs)[len(rs) // 2] if rs else math.nan
        lines.append(f"  {v:<13} settles {sum(c['class'] == 'settles' for c in vc):3d}/{len(vc)}"
                     + (f", IAE/bound (max over DOFs) of settled cells: min {min(rs):.3g}, median {med:.3g}, "
                        f"max {max(rs):.3g}" if rs else ""))
    nominal = [c for c in cells if abs(c["delay_factor"] - 1.0) < 1e-9 and c["latency"] == 0.0]
    for c in nominal:
        lines.append(f"  c = 1, L = 0, {c['vessel']:<13}: {c['class']}, IAE/bound x, y, psi = "
                     + ", ".join(f"{c[f'{d}.ratio']:.3f}" for d in DOFS))
    lines.append("stable ranges of the delay factor c (contiguous around c = 1, every cell settles):")
    lines.append(f"  {'vessel':<13} {'L [s]':>6}  {'c range':<12} {'settled':>8}  worst IAE/bound")
    for r in stable_ranges(cells):
        rng = f"{r['low']:g} - {r['high']:g}" if math.isfinite(r["low"]) else "none"
        lines.append(f"  {r['vessel']:<13} {r['latency']:>6g}  {rng:<12} {r['settled']:>3d}/{r['total']:<4}  "
                     + (f"{r['worst_ratio']:.3g}" if math.isfinite(r["worst_ratio"]) else "-"))
    return "\n".join(lines)


# ---- the figure ----------------------------------------------------------------------------------
def map_figure(cells, path, title="", criterion="settle", assess_from=None):
    """One panel per vessel: delay factor (columns) x latency (rows); colour = IAE / ideal bound
    (max over x, y, psi, log scale) of settled cells, hatched grey = bounded but not settled,
    red = diverged (time reached written in), black = failed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Patch, Rectangle
    import numpy as np

    vessels = list(dict.fromkeys(c["vessel"] for c in cells))
    factors = sorted({c["delay_factor"] for c in cells})
    lats = sorted({c["latency"] for c in cells})
    ncol = min(2, len(vessels))
    nrow = math.ceil(len(vessels) / ncol)
    # wide enough for the two-line title and the legend however small the grid (issue 26)
    width = max(7.5, 2.0 + 0.8 * len(factors) * ncol)
    legend_cols = 4 if width >= 10 else 2
    fig, axes = plt.subplots(nrow, ncol, figsize=(width, 2.2 + (0.55 * len(lats) + 1.1) * nrow
                                                  + (0.3 if legend_cols == 2 else 0.0)),
                             squeeze=False, layout="constrained")
    ratios = [c["ratio_max"] for c in cells if c["class"] == "settles" and math.isfinite(c["ratio_max"])]
    vmax = max([2.0] + ratios)
    norm = LogNorm(vmin=1.0, vmax=vmax)
    cmap = plt.get_cmap("viridis")
    for ax, v in zip(axes.flat, vessels):
        for c in (c for c in cells if c["vessel"] == v):
            i, j = factors.index(c["delay_factor"]), lats.index(c["latency"])
            cls = c["class"]
            if cls == "settles":
                r = c["ratio_max"]
                color = cmap(norm(min(max(r, 1.0), vmax))) if math.isfinite(r) else "lightgrey"
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, color=color))
                lum = np.dot(matplotlib.colors.to_rgb(color), [0.299, 0.587, 0.114])
                ax.text(i, j, f"{r:.2f}" if math.isfinite(r) else "?", ha="center", va="center", fontsize=8,
                        color="black" if lum > 0.5 else "white")
            elif cls == "unsettled":
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, facecolor="lightgrey", hatch="//",
                                       edgecolor="grey"))
                r = c["ratio_max"]
                ax.text(i, j, f"{r:.2f}" if math.isfinite(r) else "", ha="center", va="center", fontsize=7)
            elif cls == "diverged":
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, color="#d62728"))
                ax.text(i, j, f"{c['t_end']:.0f} s" if math.isfinite(c["t_end"]) else "div", ha="center",
                        va="center", fontsize=7, color="white")
            else:
                ax.add_patch(Rectangle((i - 0.5, j - 0.5), 1, 1, color="black"))
                ax.text(i, j, "fail", ha="center", va="center", fontsize=7, color="white")
        ax.set_xlim(-0.5, len(factors) - 0.5)
        ax.set_ylim(-0.5, len(lats) - 0.5)
        ax.set_xticks(range(len(factors)), [f"{f:g}" for f in factors])
        ax.set_yticks(range(len(lats)), [f"{x:g}" for x in lats])
        ax.set_xlabel("true / assumed thrust delay (all channels)")
        ax.set_ylabel("measurement latency [s]")
        n_ok = sum(1 for c in cells if c["vessel"] == v and c["class"] == "settles")
        n_v = sum(1 for c in cells if c["vessel"] == v)
        ax.set_title(f"vessel: {v} (settles {n_ok}/{n_v})")
        ax.axvline(factors.index(1.0), color="white", lw=0.8, ls=":") if 1.0 in factors else None
    for ax in list(axes.flat)[len(vessels):]:
        ax.set_visible(False)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    bar = fig.colorbar(sm, ax=axes.ravel().tolist(), shrink=0.9, label="IAE / ideal bound (max over x, y, psi)")
    ticks = [t for t in (1.0, 1.15, 1.5, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0, 100.0, 1000.0) if t <= vmax]
    bar.set_ticks(ticks, labels=[f"{t:g}" for t in ticks])
    bar.minorticks_off()
    fig.legend(handles=[Patch(facecolor="lightgrey", hatch="//", edgecolor="grey", label="bounded, not settled"),
                        Patch(color="#d62728", label="diverged (time reached)"),
                        Patch(color="black", label="failed"),
                        Patch(facecolor="white", edgecolor="grey", label="not run")],
               loc="outside lower center", ncol=legend_cols, frameon=False, fontsize=8)
    what = ("settles = final |e| < 0.5 m, < 1 deg" if criterion == "settle" else
            f"settles = keeps station: max |e_xy| <= {HOLD['xy']:g} m, |e_psi| <= {math.degrees(HOLD['psi']):g} deg "
            f"for t >= {assess_from:g} s")
    # the station criterion's line is long: the colour's meaning gets a line of its own, so the
    # title fits a two-panel figure (issue 23's maps were cut at both edges)
    sep = "; " if criterion == "settle" else "\n"
    fig.suptitle(f"Robustness map{': ' + title if title else ''}\n{what}{sep}"
                 f"colour = IAE / (IAE_nodelay + |e0| T)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


# ---- command line --------------------------------------------------------------------------------
def _list(text, option):
    return [t.strip() for t in text.split(",") if t.strip()] if text else []


def main(argv=None):
    
    from orchestration import cli
    p = cli.ArgumentParser(description="Robustness map of a system by co-simulation: true thrust delay "
                                "factor x measurement latency x vessel, on the Dask sweep. Writes "
                                "OUT/<system>/robustness.csv and robustness.png.")
    p.add_argument("--system", action="append", required=True,
                   help="catalogue name or system .toml (repeatable: one map each, one cluster)")
    p.add_argument("--out", required=True, help="folder of the maps: each system's map in OUT/<system>/")
    p.add_argument("--delay-factors", default=",".join(f"{x:g}" for x in DELAY_FACTORS),
                   help="true delay / the system file's delay of the thrust connection, comma separated "
                   "(default %(default)s)")
    p.add_argument("--latencies", default=",".join(f"{x:g}" for x in LATENCIES),
                   help="measurement latencies [s], comma separated (default %(default)s)")
    p.add_argument("--vessels", default=",".join(VESSELS), help="vessel variants (default %(default)s)")
    p.add_argument("--stop-time", type=float, help="override the stop time [s] (settles is judged there)")
    p.add_argument("--step-size", type=float, help="override the communication step [s]")
    p.add_argument("--set", action="append", metavar="COMP.VAR=VALUE",
                   help="start value common to every run, references included (repeatable)")
    p.add_argument("--reference-set", action="append", metavar="COMP.VAR=VALUE",
                   help="start values of the no-delay reference runs (default controller.predictor=0)")
    p.add_argument("--criterion", choices=CRITERIA, default=None,
                   help="first class: 'settle' (final |e| < 0.5 m, 1 deg; calm water) or 'station' (max |e_xy| "
                   "<= 5 m, |e_psi| <= 3 deg over t >= --assess-from; a sea, the honest systems)")
    p.add_argument("--assess-from", type=float, help="start of the station-keeping window [s] (default: "
                   "half the stop time)")
    p.add_argument("--thrust", default=THRUST, help="the delayed connection (default %(default)s)")
    p.add_argument("--measurement", default=MEASUREMENT, help="the measured connection (default %(default)s)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="use the Dask cluster at this scheduler address")
    p.add_argument("--resume", action="store_true", help="run only the cells missing or failed")
    p.add_argument("--overwrite", action="store_true", help="start the maps again")
    p.add_argument("--figure-only", action="store_true", help="redraw robustness.png from robustness.csv")
    p.add_argument("--collect", action="store_true",
                   help="no run: assemble robustness.csv and the figure from the cells the sweeps in "
                   "OUT/<system>/ have finished (an interrupted or running map)")
    p.add_argument("--fmu-dir", default=str(DEFAULT_OUT), help="where the client builds the FMUs")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    args = p.parse_args(argv)
    from orchestration.cosim import parse_set
    from orchestration.errors import CosimError

    code = 0
    try:
        if args.collect:
            for name in args.system:
                res = collect_map(Path(args.out) / Path(name).stem, criterion=args.criterion,
                                  assess_from=args.assess_from)
                print(f"== {res.system}: {len(res.cells)} of {res.spec['cells_planned']} cells collected")
                print(summary(res.cells))
                print(f"map {res.csv_path}, figure {res.figure}")
            return 0
        if args.figure_only:
            for name in args.system:
                folder = Path(args.out) / Path(name).stem
                cells = read_csv(folder / CSV_NAME)
                spec = json.loads((folder / SPEC_NAME).read_text()) if (folder / SPEC_NAME).exists() else {}
                fig = map_figure(cells, folder / FIGURE_NAME, title=f"{Path(name).stem}, "
                                 f"{spec.get('stop_time', math.nan):g} s", criterion=spec.get("criterion", "settle"),
                                 assess_from=spec.get("assess_from"))
                print(summary(cells))
                print(f"figure {fig}")
            return 0
        from orchestration import sweep as sweep_mod
        from orchestration import system as system_mod

        # bad input is refused before a cluster starts
        _floats(_list(args.delay_factors, ""), "--delay-factors")
        _floats(_list(args.latencies, ""), "--latencies")
        for v in _list(args.vessels, ""):
            system_mod.vessel_variant(v, "--vessels")
        for name in args.system:
            system_mod.load(name)
        client, cluster = sweep_mod._client(args.workers, args.scheduler)
        own = (client, cluster)
        try:
            for name in args.system:
                t0 = time.perf_counter()
                ref_set = parse_set(args.reference_set) if args.reference_set else None
                res = run_map(name, Path(args.out) / Path(name).stem, _list(args.delay_factors, "--delay-factors"),
                              _list(args.latencies, "--latencies"), _list(args.vessels, "--vessels"),
                              stop_time=args.stop_time, step_size=args.step_size, start=parse_set(args.set),
                              reference_set=ref_set, thrust=args.thrust, measurement=args.measurement,
                              client=client, resume=args.resume, overwrite=args.overwrite, fmu_dir=args.fmu_dir,
                              criterion=args.criterion or "settle", assess_from=args.assess_from)
                print(f"== {res.system}: {len(res.cells)} cells ({res.executed} runs now), wall "
                      f"{time.perf_counter() - t0:.1f} s")
                print(summary(res.cells))
                print(f"map {res.csv_path}, figure {res.figure}")
                if any(c["class"] == "failed" or c["reference_status"] != "ok" for c in res.cells):
                    code = 2
        finally:
            import logging

            for n in ("distributed", "tornado"):
                logging.getLogger(n).setLevel(logging.CRITICAL)
            own[0].close()
            if own[1] is not None:
                own[1].close()
    except CosimError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except (OSError, KeyError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished cells are kept; rerun with --resume --out {args.out}", file=sys.stderr)
        return 130
    return code
