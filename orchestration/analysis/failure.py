"""Capability after thruster failures (issue 24 item 2): the Level 1 balance per failure case, and
the failure transient (DynCap style). Command line: ``python orchestration/analysis/failure.py``.

Failure cases (``dpcosim.thrusters.Layout.failure_cases``): ``"intact"``, each redundancy group of
the layout (the thrusters one worst-case single failure takes: docs/thrusters.md, "Failures"), and
``"worst"``, the envelope: per heading the lowest result over the groups (it is no layout).

* **Level 1 per case** (:func:`level1_limits`, :func:`level1_rows`): DNV-ST-0111 Level 1's static
  balance (orchestration/analysis/capability.py ``quasi_static_limit``: load factor 1.25, thrust
  factor 0.9) with the layout after the group's failure, ``Layout.after(case)``: the failed
  thrusters give nothing, the others share the balance (the same allocation the FMU runs).
* **Failure transient** (:func:`transient`): a co-simulation holding station at the set-point in
  the system's sea, where a group fails at ``t_fail`` (the thrusters FMU's ``failure_time`` /
  ``failure_mask``, the controller's known limits told alike: a DP control system knows which
  thrusters it lost from their status feedback); the result is the largest excursion (distance
  from the set-point, heading error) after the failure against the largest before it. ``group =
  "worst"`` runs every group and reports the largest excursion. Level 3 proper runs the vessel in
  its post-failure state from the start (the FMU's ``failed_mask``); the transient is the extra
  that DynCap shows (SPEC section 10).
"""

from dataclasses import dataclass
import argparse
import json
import math
import sys
import time
from pathlib import Path

if __package__ in (None, ""):                       # run as a script: the repository on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from orchestration.analysis.capability import (AT_SET_POINT, BARE, LEVEL1, environment_params,  # noqa: E402
                                               quasi_static_limit)


# ---- Level 1 per failure case ------------------------------------------------------------------------
def level1_limits(heading_deg, params, layout, capacity_scale=1.0, factors=LEVEL1, extra_load=None,
                  rule="energy"):
    """{case: (limiting wind [m/s], Beaufort number)} of the static balance at ``heading_deg`` for
    every failure case of ``layout``: intact, each group failed (``Layout.after``, the one
    post-failure layout), and ``"worst"`` (the lowest wind over the groups, dpcosim.thrusters
    ``lowest_group``: first in the layout's order on a tie; intact when the layout has no groups)."""
    out = {case: quasi_static_limit(heading_deg, params, layout.after(case), capacity_scale, factors,
                                    extra_load, rule)
           for case in layout.failure_cases if case != "worst"}
    out["worst"] = out[_worst_case(out)]
    return out


def _worst_case(limits):
    """The group of the lowest limiting wind in ``{case: (wind, Beaufort)}``, 'intact' without groups."""
    from dpcosim.thrusters import lowest_group

    return lowest_group({c: w for c, (w, _) in limits.items()}) or "intact"


def worst_group(heading_deg, params, layout, capacity_scale=1.0, factors=LEVEL1, extra_load=None, rule="energy"):
    """The group whose failure gives the lowest Level 1 limit at ``heading_deg`` (first on a tie)."""
    if not layout.redundancy_groups:
        raise ValueError("the layout defines no redundancy groups")
    return _worst_case(level1_limits(heading_deg, params, layout, capacity_scale, factors, extra_load, rule))


def system_layout(sysdef):
    """(layout, capacity_scale, bias load or None) of a system's thrusters FMU and vessel."""
    import numpy as np

    from dpcosim.thrusters import LAYOUTS

    start = sysdef.components["thrusters"].start
    layout = LAYOUTS[str(start.get("layout", "drillship"))]
    vstart = sysdef.components["vessel"].start
    bias = np.array([float(vstart.get(f"bias_{d}", 0.0)) for d in "xyn"])
    return layout, float(start.get("capacity_scale", 1.0)), (bias if bias.any() else None)


def level1_rows(headings, sysdef, env_start=None, factors=LEVEL1, rule="energy"):
    """Per heading: ``{'heading_deg', 'l1_<case>_wind', 'l1_<case>_bf', 'worst_group'}`` for every
    failure case of the system's layout (Level 1 factors by default; ``BARE`` for the bare balance)."""
    params = environment_params(sysdef, env_start)
    layout, scale, bias = system_layout(sysdef)
    rows = []
    for h in headings:
        lim = level1_limits(h, params, layout, scale, factors, bias, rule)
        row = {"heading_deg": h}
        for case, (w, b) in lim.items():
            row[f"l1_{case}_wind"], row[f"l1_{case}_bf"] = w, b
        row["worst_group"] = _worst_case(lim)
        rows.append(row)
    return rows


# ---- the failure transient -----------------------------------------------------------------------------
@dataclass
class Transient:
    """Result of :func:`transient` (distances [m], angles [deg], times [s]). ``group`` is
    ``"intact"`` for the run without a failure (the baseline in the same sea: same seeds)."""

    system: str
    heading_deg: float
    beaufort: int
    group: str
    failed_mask: int
    t_fail: float
    max_pos_before_m: float          # over [t_settle, t_fail)
    max_heading_before_deg: float
    max_pos_after_m: float           # over [t_fail, end]
    max_heading_after_deg: float
    t_max_pos_after_s: float         # time of the largest distance after t_fail, from t_fail
    max_pos_window_m: float          # over [t_fail, t_fail + window_s]: the transient proper
    window_s: float
    pos_at_fail_m: float
    saturated_after_s: float         # time the thrusters were saturated after t_fail
    wall_time_s: float
    out: str

    def as_dict(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("others", "baseline")}


def post_failure_start(layout, case):
    """Start values of a run in the post-failure state of ``case`` (``"intact"`` or a group of
    ``layout``) from t0, as Level 3 runs it: the thrusters FMU's failed_mask and the controller's
    known limits alike (``{}`` for intact)."""
    if case == "intact":
        return {}
    mask = layout.after(case).failed_mask
    return {"thrusters.failed_mask": mask, "controller.thrust_failed_mask": mask}


def failure_start(layout, group, t_fail):
    """Start values of a run in which ``group`` of ``layout`` fails at ``t_fail`` [s]: the
    thrusters FMU's failure_time / failure_mask and the controller's known limits alike."""
    from dpcosim.thrusters import indices_to_mask

    mask = indices_to_mask(layout.redundancy_groups[group])
    return {"thrusters.failure_time": float(t_fail), "thrusters.failure_mask": mask,
            "controller.thrust_failure_time": float(t_fail), "controller.thrust_failure_mask": mask}


def excursions(res, t_settle, t_fail, window_s=60.0):
    """Excursion figures of a results array (time, vessel.x / y / psi, thrusters.saturated): the
    :class:`Transient` fields from ``max_pos_before_m`` to ``saturated_after_s``."""
    import numpy as np

    t = res["time"]
    d = np.hypot(res["vessel.x"], res["vessel.y"])
    e = np.degrees(np.abs(np.mod(res["vessel.psi"] + math.pi, 2 * math.pi) - math.pi))
    before = (t >= t_settle - 1e-9) & (t < t_fail - 1e-9)
    after = t >= t_fail - 1e-9
    window = after & (t <= t_fail + window_s + 1e-9)
    k = int(np.argmax(np.where(after, d, -1.0)))
    i_fail = int(np.argmax(after))
    sat = res["thrusters.saturated"] if "thrusters.saturated" in res.dtype.names else np.zeros_like(t)
    h = float(t[1] - t[0]) if len(t) > 1 else 0.0
    return {"max_pos_before_m": float(d[before].max()) if before.any() else math.nan,
            "max_heading_before_deg": float(e[before].max()) if before.any() else math.nan,
            "max_pos_after_m": float(d[after].max()), "max_heading_after_deg": float(e[after].max()),
            "t_max_pos_after_s": float(t[k] - t_fail), "max_pos_window_m": float(d[window].max()),
            "window_s": float(window_s), "pos_at_fail_m": float(d[i_fail]),
            "saturated_after_s": float(np.sum(sat[after] > 0.5) * h)}


def excess_over_baseline(res, base, t_fail):
    """(largest extra distance [m] of ``res`` over the intact run ``base`` after ``t_fail``, its
    time from t_fail [s]): with the same seeds the sea is the same in both, so the difference is
    the failure's own effect (the runs share their time grid)."""
    import numpy as np

    t = res["time"]
    after = t >= t_fail - 1e-9
    d = np.hypot(res["vessel.x"], res["vessel.y"]) - np.hypot(base["vessel.x"], base["vessel.y"])
    k = int(np.argmax(np.where(after, d, -np.inf)))
    return float(d[k]), float(t[k] - t_fail)


def transient(system, heading_deg, beaufort=6, t_fail=300.0, group="worst", after_s=300.0,
              t_settle=100.0, out=None, start=None, step_size=None, window_s=60.0):
    """The failure transient (module docstring): ``system`` (a catalogue name or .toml with
    thrusters) holding station at the set-point, the sea of Beaufort ``beaufort`` (DNV-ST-0111
    Table 2-1; the system's own sea model: irregular for the honest systems) coming from
    ``heading_deg`` off the bow, ``group`` of the layout failing at ``t_fail`` [s]; the run ends
    ``after_s`` later. ``group = "intact"``: the same run without a failure (the baseline: same
    sea, same seeds). ``group = "worst"``: the baseline and every group; the group with the
    largest distance after the failure is returned, with the others in its ``others`` attribute
    and the intact run in ``baseline``. Returns a :class:`Transient`."""
    import tempfile

    from orchestration import system as system_mod
    from orchestration.run import run_system

    sysdef = system_mod.load(system)
    if "thrusters" not in sysdef.components:
        raise ValueError(f"system {sysdef.name}: a failure transient needs thrusters")
    layout, _, _ = system_layout(sysdef)
    sub = (lambda g: None) if out is None else (lambda g: Path(out) / g)
    if group == "worst":
        baseline = transient(system, heading_deg, beaufort, t_fail, "intact", after_s, t_settle, sub("intact"),
                             start, step_size, window_s)
        results = [transient(system, heading_deg, beaufort, t_fail, g, after_s, t_settle, sub(g), start,
                             step_size, window_s) for g in layout.redundancy_groups]
        worst = max(results, key=lambda r: r.max_pos_after_m)
        worst.others, worst.baseline = results, baseline
        return worst
    if group != "intact" and group not in layout.redundancy_groups:
        raise ValueError(f"group {group!r}: not one of {list(layout.redundancy_groups)} (or 'intact', 'worst')")
    env = sysdef.components["environment"].start
    if not (str(env.get("sea", "regular")) == "irregular" or "beaufort" in env):
        raise ValueError(f"system {sysdef.name}: transient() runs the systems with a sea state by "
                         f"Beaufort number (the honest *_sea systems)")
    values = dict(AT_SET_POINT)
    values["environment.direction_deg"] = float(heading_deg)
    values["environment.beaufort"] = int(beaufort)
    if group != "intact":
        values.update(failure_start(layout, group, t_fail))
    values.update(start or {})
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="failure_"))
    t0 = time.perf_counter()
    r = run_system(system, out=out, stop_time=float(t_fail + after_s), step_size=step_size, plot=False,
                   start=values)
    wall = time.perf_counter() - t0
    ex = excursions(r.results, t_settle, t_fail, window_s)
    return Transient(system=str(system), heading_deg=float(heading_deg), beaufort=int(beaufort), group=group,
                     failed_mask=int(values.get("thrusters.failure_mask", 0)), t_fail=float(t_fail),
                     wall_time_s=wall, out=str(out), **ex)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    l1 = sub.add_parser("level1", help="Level 1 limits per failure case at some headings")
    l1.add_argument("--system", default="bcfaa_sea")
    l1.add_argument("--headings", default="0,30,60,90,120,150,180", help="comma-separated [deg]")
    l1.add_argument("--bare", action="store_true", help="factors 1, 1 instead of Level 1's 1.25, 0.9")
    tr = sub.add_parser("transient", help="a failure while holding station")
    tr.add_argument("--system", default="bcfaa_sea")
    tr.add_argument("--heading", type=float, default=30.0)
    tr.add_argument("--beaufort", type=int, default=6)
    tr.add_argument("--t-fail", type=float, default=300.0)
    tr.add_argument("--after", type=float, default=300.0)
    tr.add_argument("--group", default="worst")
    tr.add_argument("--out")
    tr.add_argument("--json", help="write every run's figures to this file")
    args = p.parse_args(argv)
    if args.what == "level1":
        from orchestration import system as system_mod

        rows = level1_rows([float(h) for h in args.headings.split(",")], system_mod.load(args.system),
                           factors=BARE if args.bare else LEVEL1)
        cases = [k[3:-5] for k in rows[0] if k.startswith("l1_") and k.endswith("_wind")]
        print("heading " + " ".join(f"{c:>16}" for c in cases) + "  worst group")
        for r in rows:
            print(f"{r['heading_deg']:7g} " + " ".join(f"{r[f'l1_{c}_wind']:8.2f} m/s BF{r[f'l1_{c}_bf']:<2d}"
                                                     for c in cases) + f"  {r['worst_group']}")
        return 0
    r = transient(args.system, args.heading, args.beaufort, args.t_fail, args.group, args.after, out=args.out)
    runs = ([r.baseline] if hasattr(r, "baseline") else []) + getattr(r, "others", [r])
    print(f"{'group':10s} {'before':>8s} {'at fail':>8s} {'60 s':>8s} {'after':>8s} {'t(max)':>7s} "
          f"{'hdg aft':>8s} {'sat':>6s} {'wall':>6s}")
    for x in runs:
        print(f"{x.group:10s} {x.max_pos_before_m:8.2f} {x.pos_at_fail_m:8.2f} {x.max_pos_window_m:8.2f} "
              f"{x.max_pos_after_m:8.2f} {x.t_max_pos_after_s:7.1f} {x.max_heading_after_deg:8.2f} "
              f"{x.saturated_after_s:6.1f} {x.wall_time_s:6.0f}")
    print("(distances [m] from the set-point: max over [100 s, t_fail), at t_fail, max over 60 s after, max "
          "after; time of that max after t_fail [s]; heading error max after [deg]; saturated after [s]; wall [s])")
    if hasattr(r, "others"):
        from orchestration import results

        base = results.read_csv(Path(r.baseline.out) / "results.csv")
        for x in r.others:
            extra, when = excess_over_baseline(results.read_csv(Path(x.out) / "results.csv"), base, r.t_fail)
            print(f"{x.group}: largest extra distance over the intact run {extra:.2f} m, {when:.1f} s after the failure")
        print(f"worst: {r.group} (largest distance after the failure {r.max_pos_after_m:.2f} m)")
    if args.json:
        Path(args.json).write_text(json.dumps([x.as_dict() for x in runs], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
