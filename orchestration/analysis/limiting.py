"""What limited each heading of a Level 3 capability analysis, from its output folder (issue 24,
"where Level 3 is lower or higher than Level 1 and why"). Command line::

    python orchestration/analysis/limiting.py --out DIR [--system bcfaa_sea] [--failure intact] \\
        [--headings 0,90,230] [--json FILE] [--markdown FILE]

Per heading of ``system`` (failure case ``failure``), the search's deciding conditions from
DIR/runs.csv: the highest wind speed that held and the lowest that failed (the first failing
condition above the limit), and for the failing condition's deciding run (the seed that failed)
and the held condition's worst seed (largest distance), from DIR/runs/<id>/window.npz and
metadata.json:

* **criterion**: the largest distance from the set-point [m] and heading error [deg] over the
  window, when they occurred [s from the start of the run], and which limit (5 m / 3 deg) was
  broken;
* **thrust**: per thruster the largest utilisation |T_i| / T_max,i and the share of the window at
  capability (|T_i| >= ``AT_CAPABILITY`` T_max,i), and the share with any thruster at capability
  (1-s series of the thrusters FMU's delivered thrust);
* **environment**: the load along the environment's direction (the push, ``-(X cos theta + Y sin
  theta)`` of the body-frame load, theta the direction it comes from off the bow) and the yaw
  moment: mean, standard deviation and peak over the window, of the total and of its gust (wind)
  and slowly varying drift parts; beside them the mean load of DNV-ST-0111 Level 1 at the same
  wind speed (the regular wave of equal energy: ``capability.mean_load``), times 1.25; and whether
  the thrusters could balance the peak total load statically (the allocation of the failure
  case's layout at T_max, plus the plant's constant bias load): if they could, the position was
  lost to dynamics (gust and drift variation through the delay, the observer and the thrusters'
  lag and rate limits), not to the thrust capacity.

The environment's series are those the run kept in window.npz (``capability.WINDOW_ENV_SERIES``)
or, for runs made before they were kept, rebuilt from the seed: the environment FMU's sea
(dpcosim.waves.IrregularSea, with the run's start values from metadata.json) evaluated at the 1-s
pose series, the velocity from its differences (the wind load takes the relative wind; the drift
and current take the pose only). The rebuild's error against the FMU's own outputs is checked by
:func:`rebuild_error` (docs/capability.md quotes it).
"""

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

if __package__ in (None, ""):                       # run as a script: the repository on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from orchestration.analysis import capability as cap  # noqa: E402  (runs.csv's cells: cap._float, cap._true)

#: a thruster is at capability when it delivers at least this share of its maximum thrust
AT_CAPABILITY = 0.98
LOAD_PARTS = ("env", "wind", "drift")


# ---- the deciding conditions ----------------------------------------------------------------------
def deciding_conditions(rows, system, failure="intact", headings=None):
    """{heading: {'held': (wind, [rows]) or None, 'failed': (wind, [rows]) or None}}: per heading of
    ``system`` in failure case ``failure`` (runs.csv rows: decided ones count), the highest wind
    speed whose runs all held and the lowest at which a run failed (calm water included: a
    heading shares it)."""
    by = {}
    calm = []
    for r in rows:
        if r.get("system") != system or (r.get("failure") or "intact") != failure:
            continue
        if not cap._true(r.get("decided")):
            continue
        w = cap._float(r.get("wind_speed"))
        if w == 0.0:
            calm.append(r)
            continue
        by.setdefault(cap._float(r.get("heading_deg")), {}).setdefault(w, []).append(r)
    out = {}
    for h in sorted(by):
        if headings is not None and not any(abs(h - x) < 1e-9 for x in headings):
            continue
        conds = dict(by[h])
        if calm:
            conds.setdefault(0.0, calm)
        held = [w for w, rs in conds.items() if all(cap._true(r.get("holds")) for r in rs)]
        failed = [w for w, rs in conds.items() if any(not cap._true(r.get("holds")) for r in rs)]
        out[h] = {"held": (max(held), conds[max(held)]) if held else None,
                  "failed": (min(failed), conds[min(failed)]) if failed else None}
    return out


# ---- a run's series --------------------------------------------------------------------------------
def load_series(out_dir, run_id):
    """(series {name: array} of the 1-s record (``time_1s``, ``series_*`` of window.npz), the
    run's metadata.json dict or None)."""
    import numpy as np

    d = Path(out_dir) / "runs" / run_id
    with np.load(d / "window.npz") as z:
        series = {k[len("series_"):] if k.startswith("series_") else k: z[k] for k in z.files}
    meta = json.loads((d / "metadata.json").read_text()) if (d / "metadata.json").exists() else None
    return series, meta


def environment_sea(start):
    """The environment FMU's sea of a run from its start values (metadata.json's
    ``components.environment.start``), as the FMU's initialize() builds it: (EnvironmentParams,
    IrregularSea)."""
    from dpcosim import environment, waves

    fields = {f.name for f in dataclasses.fields(environment.EnvironmentParams)}
    p = environment.EnvironmentParams(**{k: float(v) for k, v in start.items() if k in fields})
    beaufort, hs, tp = int(start.get("beaufort", 0)), float(start.get("hs", 0.0)), float(start.get("tp", 0.0))
    p = environment.resolve_sea_state(p, beaufort=beaufort, hs=hs, tp=tp,
                                      rule=str(start.get("wave_amplitude_rule", "energy")),
                                      direction_deg=float(start.get("direction_deg", 0.0))
                                      if int(start.get("collinear", 0)) else None)
    if str(start.get("sea", "regular")) != "irregular":
        raise ValueError(f"sea = {start.get('sea')!r}: the rebuild is for the irregular sea of Level 3")
    if beaufort:
        s = environment.beaufort_sea_state(beaufort)
        hs, tp = s.hs, s.tp
    elif not hs:        # the irregular sea of the regular wave's energy (or height) and period (calm: a = 0)
        factor = 2.0 * math.sqrt(2.0) if str(start.get("wave_amplitude_rule", "energy")) == "energy" else 2.0
        hs, tp = factor * p.wave_amplitude, math.sqrt(2.0 * math.pi * p.wave_length / environment.G)
    sea = waves.IrregularSea(hs, tp, p.wave_direction_deg, p, peak_factor=float(start.get("peak_factor", 0.0)),
                             spreading_s=float(start.get("spreading_s", 0.0)),
                             components=int(start.get("components", 400)), seed=int(start.get("seed", 0)),
                             gusts=bool(int(start.get("gusts", 0))))
    return p, sea


def rebuild_environment(series, start):
    """The environment's outputs at the 1-s record's times (``environment.tau_env_*``,
    ``tau_wind_*``, ``tau_drift_*``, ``wind_speed_true``) rebuilt from the seed: the run's sea
    evaluated at the record's pose, the body velocity from the pose's central differences."""
    import numpy as np

    _, sea = environment_sea(start)
    t = np.asarray(series["time_1s"], dtype=float)
    x, y, psi = (np.asarray(series[f"vessel.{c}"], dtype=float) for c in ("x", "y", "psi"))
    dx, dy, dpsi = (np.gradient(v, t) for v in (x, y, np.unwrap(psi)))
    c, s = np.cos(psi), np.sin(psi)
    u, v = c * dx + s * dy, -s * dx + c * dy
    out = {f"environment.{n}": np.zeros(len(t)) for n in (
        "tau_env_x", "tau_env_y", "tau_env_n", "tau_wind_x", "tau_wind_y", "tau_wind_n",
        "tau_drift_x", "tau_drift_y", "tau_drift_n", "wind_speed_true")}
    for k in range(len(t)):
        e = sea.evaluate(round(float(t[k]) * 1e9) / 1e9, np.array([x[k], y[k], psi[k]]),
                         np.array([u[k], v[k], dpsi[k]]))
        total = e["tau_wind"] + e["tau_drift"] + e["tau_current"]
        for i, a in enumerate("xyn"):
            out[f"environment.tau_env_{a}"][k] = total[i]
            out[f"environment.tau_wind_{a}"][k] = e["tau_wind"][i]
            out[f"environment.tau_drift_{a}"][k] = e["tau_drift"][i]
        out["environment.wind_speed_true"][k] = e["wind_speed"]
    return out


def rebuild_error(series, start):
    """{part: largest |rebuilt - kept| / largest |kept|} of the push and the yaw moment over the
    record, for a run whose window.npz kept the environment's series: the rebuild's accuracy."""
    import numpy as np

    theta = math.radians(float(start.get("direction_deg", 0.0)))
    got = rebuild_environment(series, start)
    out = {}
    for part in LOAD_PARTS:
        pre = f"environment.tau_{part}_"
        for name, f in (("push", lambda d: -(d[pre + "x"] * math.cos(theta) + d[pre + "y"] * math.sin(theta))),
                        ("yaw", lambda d: d[pre + "n"])):
            kept, new = f(series), f(got)
            out[f"{part}_{name}"] = float(np.max(np.abs(new - kept)) / max(np.max(np.abs(kept)), 1e-12))
    return out


# ---- what the window shows ----------------------------------------------------------------------
def excursion(series, ramp_s):
    """Largest distance [m] and heading error [deg] over the window (t >= ``ramp_s``) of the 1-s
    record and when [s from the run's start]; the offset's bearing off the bow [deg] at the largest
    distance (where the ship was pushed to, 0 = ahead, 90 = to starboard)."""
    import numpy as np

    t = np.asarray(series["time_1s"], dtype=float)
    w = t >= ramp_s - 1e-9
    x, y, psi = (np.asarray(series[f"vessel.{c}"], dtype=float)[w] for c in ("x", "y", "psi"))
    d = np.hypot(x, y)
    e = np.degrees(np.abs(np.mod(psi + math.pi, 2 * math.pi) - math.pi))
    k, j = int(np.argmax(d)), int(np.argmax(e))
    c, s = math.cos(psi[k]), math.sin(psi[k])
    bearing = math.degrees(math.atan2(-s * x[k] + c * y[k], c * x[k] + s * y[k])) % 360.0
    return {"max_pos_m": float(d[k]), "t_max_pos_s": float(t[w][k]), "offset_bearing_deg": bearing,
            "max_heading_deg": float(e[j]), "t_max_heading_s": float(t[w][j])}


def thrust_use(series, t_max, ramp_s, at=AT_CAPABILITY):
    """Per thruster (1-based) the largest |T_i| / T_max,i over the window and the share of the
    window's 1-s samples at capability (>= ``at``); 'any': the share with at least one thruster
    at capability; 'total': the mean and largest sum |T_i| / sum T_max,i."""
    import numpy as np

    t = np.asarray(series["time_1s"], dtype=float)
    w = t >= ramp_s - 1e-9
    u = np.array([np.abs(np.asarray(series[f"thrusters.thrust_{i}"], dtype=float)[w]) / t_max[i - 1]
                  for i in range(1, len(t_max) + 1) if f"thrusters.thrust_{i}" in series])
    if u.size == 0:
        return {}
    at_cap = u >= at
    tot = (u * np.asarray(t_max)[:, None]).sum(axis=0) / float(np.sum(t_max))
    return {"max": [float(v) for v in u.max(axis=1)], "share_at_capability": [float(v) for v in at_cap.mean(axis=1)],
            "any_at_capability": float(at_cap.any(axis=0).mean()), "total_mean": float(tot.mean()),
            "total_max": float(tot.max())}


def load_figures(env, t, theta_deg, ramp_s):
    """Mean, standard deviation and peak over the window of the push along the environment's
    direction [N] and of the yaw moment [N m] (its largest magnitude, signed), for the total load and
    its wind (gust) and drift parts; 'peak_load' the total body-frame load at the push's peak."""
    import numpy as np

    th = math.radians(theta_deg)
    w = np.asarray(t, dtype=float) >= ramp_s - 1e-9
    out = {}
    for part in LOAD_PARTS:
        X, Y, N = (np.asarray(env[f"environment.tau_{part}_{a}"], dtype=float)[w] for a in "xyn")
        push = -(X * math.cos(th) + Y * math.sin(th))
        kn = int(np.argmax(np.abs(N)))
        out[part] = {"push_mean": float(push.mean()), "push_std": float(push.std()), "push_peak": float(push.max()),
                     "yaw_mean": float(N.mean()), "yaw_std": float(N.std()), "yaw_peak": float(N[kn])}
        if part == "env":
            k = int(np.argmax(push))
            out["peak_load"] = [float(X[k]), float(Y[k]), float(N[k])]
            out["t_peak_push_s"] = float(np.asarray(t)[w][k])
    if "environment.wind_speed_true" in env:
        U = np.asarray(env["environment.wind_speed_true"], dtype=float)[w]
        out["wind_speed"] = {"mean": float(U.mean()), "std": float(U.std()), "peak": float(U.max())}
    return out


def level1_mean(theta_deg, wind_speed, sysdef):
    """DNV-ST-0111 Level 1's mean load at ``wind_speed`` from ``theta_deg`` (the regular wave of
    equal energy, capability.mean_load): (push [N], yaw moment [N m])."""

    b = cap.mean_load(theta_deg, wind_speed, cap.environment_params(sysdef))
    th = math.radians(theta_deg)
    return float(-(b[0] * math.cos(th) + b[1] * math.sin(th))), float(b[2])


def holds_peak_statically(peak_load, sysdef, failure="intact"):
    """Could the failure case's thrusters (at T_max, no factors) balance ``peak_load`` (body frame)
    plus the plant's constant bias load, statically? The largest multiple of that need they can
    deliver (>= 1: yes), by bisection on the allocation's feasibility."""
    import numpy as np

    from dpcosim.thrusters import Allocator
    from orchestration.analysis import failure as fail

    layout, scale, bias = fail.system_layout(sysdef)
    alloc = Allocator(layout.after(failure), scale)
    need = -(np.asarray(peak_load, dtype=float) + (0.0 if bias is None else bias))
    lo, hi = 0.0, 4.0
    if alloc.allocate(hi * need).feasible:
        return hi
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if alloc.allocate(mid * need).feasible else (lo, mid)
    return lo


def explain_run(out_dir, row, sysdef, ramp_s):
    """The figures of one run (module docstring) from its window.npz and metadata.json."""

    series, meta = load_series(out_dir, row["run_id"])
    start = meta["components"]["environment"]["start"] if meta else {}
    theta = float(start.get("direction_deg", cap._float(row.get("heading_deg"))))
    kept = all(n in series for n in cap.WINDOW_ENV_SERIES)
    env = {n: series[n] for n in cap.WINDOW_ENV_SERIES} if kept else rebuild_environment(series, start)
    t_max, _ = cap._thruster_limits(sysdef)
    loads = load_figures(env, series["time_1s"], theta, ramp_s)
    wind = cap._float(row.get("wind_speed"))
    l1_push, l1_yaw = level1_mean(theta, wind, sysdef)
    failure = row.get("failure") or "intact"
    return {"run_id": row["run_id"], "seed": row.get("seed"), "wind_speed": wind, "holds": cap._true(row.get("holds")),
            "environment_series": "kept" if kept else "rebuilt from the seed",
            **excursion(series, ramp_s), "thrust": thrust_use(series, t_max, ramp_s), "load": loads,
            "level1_push": l1_push, "level1_yaw": l1_yaw,
            "peak_capacity_multiple": holds_peak_statically(loads["peak_load"], sysdef, failure)}


def explain(out_dir, system, failure="intact", headings=None, criterion=None):
    """Per heading (:func:`deciding_conditions`) the figures of the failing condition's deciding
    run and of the held condition's worst seed: a list of dicts (heading, the two wind speeds,
    'failed' and 'held' from :func:`explain_run`, the broken limit)."""
    from orchestration import sweep, system as system_mod

    out_dir = Path(out_dir)
    spec = json.loads((out_dir / cap.SPEC).read_text())
    c = spec["criterion"]
    ramp = float(c["transient_s"])
    sysdef = system_mod.load(system)
    rows = sweep.read_csv(out_dir / cap.RUNS_CSV)
    if failure == "worst":          # every group searched ('worst' mode: one per heading), by heading
        groups = sorted({r.get("failure") for r in rows if r.get("system") == system
                         and r.get("failure") not in (None, "", "intact")})
        cases = [(h, g, d) for g in groups for h, d in deciding_conditions(rows, system, g, headings).items()]
        cases.sort(key=lambda c: c[0])
    else:
        cases = [(h, failure, d) for h, d in deciding_conditions(rows, system, failure, headings).items()]
    res = []
    for h, case, d in cases:
        item = {"heading_deg": h, "system": system, "failure": case,
                "held_wind": d["held"][0] if d["held"] else math.nan,
                "failed_wind": d["failed"][0] if d["failed"] else math.nan}
        if d["failed"]:
            bad = [r for r in d["failed"][1] if not cap._true(r.get("holds"))][0]
            f = explain_run(out_dir, bad, sysdef, ramp)
            f["broken"] = ("position" if f["max_pos_m"] > c["position_m"] else "") + (
                " and heading" if f["max_heading_deg"] > c["heading_deg"] else "")
            f["broken"] = f["broken"].strip() or "-"
            if f["broken"].startswith("and "):
                f["broken"] = f["broken"][4:]
            item["failed"] = f
        if d["held"] and d["held"][0] > 0.0:
            worst = max(d["held"][1], key=lambda r: cap._float(r.get("max_pos_after_m")))
            item["held"] = explain_run(out_dir, worst, sysdef, ramp)
        res.append(item)
    return res


def markdown(items):
    """A table of :func:`explain`'s figures (one line per heading and condition)."""
    head = ("| heading [deg] | condition | wind [m/s] (seed) | max distance [m] at t [s] (pushed to [deg]) | "
            "max heading [deg] | broken | thrust: max util, any at capability [% of window] | push: mean / std / "
            "peak [kN] (gust, drift peak) | Level 1 mean x 1.25 [kN] | peak load / static capacity | env. series |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for it in items:
        for kind in ("held", "failed"):
            f = it.get(kind)
            if f is None:
                continue
            L, th = f["load"], f["thrust"]
            lines.append(
                f"| {it['heading_deg']:g} | {kind}{'' if it['failure'] == 'intact' else ', ' + it['failure'] + ' failed'} "
                f"| {f['wind_speed']:.1f} ({f['seed']}) | {f['max_pos_m']:.2f} at "
                f"{f['t_max_pos_s']:.0f} ({f['offset_bearing_deg']:.0f}) | {f['max_heading_deg']:.2f} | "
                f"{f.get('broken', '-')} | {max(th['max']):.2f}, {100 * th['any_at_capability']:.0f} % | "
                f"{L['env']['push_mean'] / 1e3:.0f} / {L['env']['push_std'] / 1e3:.0f} / {L['env']['push_peak'] / 1e3:.0f} "
                f"({L['wind']['push_peak'] / 1e3:.0f}, {L['drift']['push_peak'] / 1e3:.0f}) | "
                f"{1.25 * f['level1_push'] / 1e3:.0f} | {1.0 / f['peak_capacity_multiple']:.2f} | "
                f"{'kept' if f['environment_series'] == 'kept' else 'rebuilt'} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="a Level 3 capability analysis' output folder (read only)")
    p.add_argument("--system", default="bcfaa_sea")
    p.add_argument("--failure", default="intact", help="intact | a redundancy group | worst (every group "
                   "searched, per heading: the 'worst' mode's)")
    p.add_argument("--headings", help="comma-separated [deg] (default: every heading with runs)")
    p.add_argument("--json", help="write the figures to this file")
    p.add_argument("--markdown", help="write the table to this file")
    args = p.parse_args(argv)
    headings = [float(h) for h in args.headings.split(",")] if args.headings else None
    items = explain(args.out, args.system, args.failure, headings)
    from datetime import datetime, timezone

    n = sum(1 for _ in open(Path(args.out) / "runs.csv")) - 1
    cmd = "python orchestration/analysis/limiting.py " + " ".join(sys.argv[1:] if argv is None else argv)
    table = (f"<!-- generated by orchestration/analysis/limiting.py; do not edit -->\n"
             f"`{args.system}`, failure case {args.failure}: {args.out} ({n} runs in runs.csv at "
             f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC)\n\n```sh\n{cmd}\n```\n\n" + markdown(items)
             + "\nPer heading: the highest condition that held (its seed of the largest distance) and the lowest "
             "that failed (its seed that failed). Distance and heading over the window (1-s record); 'pushed to': "
             "the offset's bearing off the bow at the largest distance; thrust: the largest |T_i|/T_max,i of the six "
             f"and the share of the window with any at >= {AT_CAPABILITY:g} T_max; push: the load along the "
             "environment's direction (total; in brackets the peaks of its wind (gust) and slowly varying drift parts); "
             "Level 1 mean x 1.25: DNV-ST-0111 Level 1's mean load at that wind (regular wave of equal energy) times "
             "its factor; peak load / static capacity: the total load at the push's peak plus the plant's bias "
             "against what the layout can balance at T_max (> 1: beyond the thrusters, statically); env. series: "
             "kept by the run or rebuilt from the seed.\n")
    print(table)
    if args.json:
        Path(args.json).write_text(json.dumps(items, indent=1))
    if args.markdown:
        Path(args.markdown).write_text(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
