"""The capability analysis' parts, each alone (orchestration/analysis/capability.py, issue 24):
condition -> runs (the protocols' run lists and ids), runs -> verdict and the per-condition record
(synthetic run records, percentiles computed by hand), the search over conditions (the one loop
with a stand-in executor: no simulation), failure cases and the Level 1 capacity after a failure
(by hand), the notation from hand-made numbers, and one tiny Level 3 analysis on an honest system
(real co-simulations on Dask, with --resume)."""

import csv
import math

import numpy as np
import pytest

from orchestration import system as system_mod
from orchestration.analysis import capability as cap

TABLE_BF6 = (13.8, 3.1, 8.5, 0.75)       # DNV-ST-0111 Table 2-1, BF 6: wind, Hs, Tp, current


def level3(seeds=(1, 2, 3), system="pid_sea"):
    sysdefs = {system: system_mod.load(system)}
    c = cap.Criterion(5.0, 3.0, 900.0)
    exp = {"stop_time": 900.0 + 10800.0, "step_size": 0.1}
    fixed = {**cap.AT_SET_POINT, **cap.LEVEL3_ENV}
    return cap.Level3Protocol(c, exp, fixed, seeds, sysdefs)


# ---- condition -> runs ---------------------------------------------------------------------------
def test_level3_condition_gives_one_run_per_seed_with_the_table_sea_state():
    proto = level3()
    port = cap.Failure("port", (1, 3))
    cond = cap.Condition("pid_sea", 40.0, 13.8, port, (1, 2, 3))
    specs = proto.runs(cond)
    assert [s.meta["seed"] for s in specs] == [1, 2, 3]
    assert len({s.run_id for s in specs}) == 3
    wind, hs, tp, vc = TABLE_BF6
    for seed, s in zip((1, 2, 3), specs):
        p = s.params
        assert p["environment.seed"] == seed and p["sensors.seed"] == seed
        assert p["environment.beaufort"] == 0          # the table's row by wind speed, not the system's BF 6
        assert (p["environment.wind_speed"], p["environment.hs"], p["environment.tp"],
                p["environment.current_speed"]) == pytest.approx((wind, hs, tp, vc))
        assert p["environment.direction_deg"] == 40.0
        assert p["observer.tp"] == pytest.approx(tp)   # the wave filter tuned to the sea's Tp
        assert p["thrusters.failed_mask"] == p["controller.thrust_failed_mask"] == 0b1010   # thrusters 2, 4: bits 1, 3
        assert s.run_id == cap.run_id("pid_sea", proto.experiment, proto.fixed, proto.criterion, p)
    intact = proto.runs(cap.Condition("pid_sea", 40.0, 13.8, cap.INTACT, (1, 2, 3)))
    assert "thrusters.failed_mask" not in intact[0].params
    assert {s.run_id for s in intact}.isdisjoint({s.run_id for s in specs})
    # calm water is direction-free: every heading shares its runs
    calm = [proto.runs(cap.Condition("pid_sea", h, 0.0, cap.INTACT, (1, 2, 3))) for h in (0.0, 90.0, 230.0)]
    assert [s.run_id for s in calm[0]] == [s.run_id for s in calm[1]] == [s.run_id for s in calm[2]]


def test_regular_protocol_runs_are_todays():
    """Today's protocol: one run per condition, the start values and the id of before (run_params,
    run_id: so that an analysis started before the split resumes without rerunning)."""
    c = cap.Criterion(transient_s=100.0)
    exp = {"stop_time": 300.0, "step_size": 0.1}
    fixed = {**cap.AT_SET_POINT, **cap.ENV_DEFAULTS}
    proto = cap.RegularProtocol(c, exp, fixed)
    specs = proto.runs(cap.Condition("pid_svd_thrusters", 90.0, 20.7))
    assert len(specs) == 1
    assert specs[0].params == cap.run_params(90.0, 20.7)
    assert specs[0].run_id == cap.run_id("pid_svd_thrusters", exp, fixed, c, cap.run_params(90.0, 20.7))


# ---- runs -> verdict, the per-condition record -----------------------------------------------------
def row(holds, pos, head, **kw):
    return {"status": "ok", "holds": holds, "max_pos_after_m": pos, "max_heading_after_deg": head, **kw}


def test_level3_verdict_every_seed_must_hold():
    proto = level3()
    cond = cap.Condition("pid_sea", 0.0, 13.8, cap.INTACT, (1, 2, 3))
    ok, bad = row(True, 3.0, 1.0), row(False, 6.0, 1.0)
    assert proto.verdict(cond, [ok, None, None]) is None          # undecided: seeds missing
    assert proto.verdict(cond, [ok, ok, ok]) is True
    assert proto.verdict(cond, [ok, bad, None]) is False          # one failing seed decides
    assert proto.verdict(cond, [bad, None, None]) is False
    assert proto.verdict(cond, [ok, ok, {"status": "ok", "holds": "False"}]) is False   # runs.csv strings


def test_level3_summary_percentiles_over_seeds_and_time_by_hand():
    cond = cap.Condition("pid_sea", 0.0, 13.8, cap.INTACT, (1, 2))
    rows = [row(True, 4.0, 0.4, thrust_util_mean_1=0.2, thrust_util_max_1=0.5, power_util_mean_1=0.1,
                power_util_max_1=0.3),
            row(True, 9.0, 0.9, thrust_util_mean_1=0.4, thrust_util_max_1=0.7, power_util_mean_1=0.3,
                power_util_max_1=0.6)]
    samples = [(np.arange(0.0, 5.0), np.arange(0.0, 5.0) / 10), (np.arange(5.0, 10.0), np.arange(5.0, 10.0) / 10)]
    s = cap.level3_summary(cond, rows, True, samples)
    # pooled 0, 1, ..., 9 (n = 10): linear percentile at rank p (n - 1): P50 4.5, P90 8.1, P95 8.55
    assert (s["pos_p50"], s["pos_p90"], s["pos_p95"]) == pytest.approx((4.5, 8.1, 8.55))
    assert (s["heading_p50"], s["heading_p90"], s["heading_p95"]) == pytest.approx((0.45, 0.81, 0.855))
    assert s["max_pos"] == 9.0 and s["max_heading"] == 0.9
    assert s["max_pos_by_seed"] == "1:4;2:9" and s["seeds_run"] == 2 and s["holds"] is True
    assert s["thrust_util_mean_1"] == pytest.approx(0.3) and s["thrust_util_max_1"] == 0.7
    assert s["power_util_mean_1"] == pytest.approx(0.2) and s["power_util_max_1"] == 0.6
    # a failing condition stopped at its first seed: the record is that seed's
    s = cap.level3_summary(cond, [rows[1], None], False, samples[1:])
    assert s["seeds_run"] == 1 and s["max_pos"] == 9.0 and s["pos_p50"] == pytest.approx(7.0)


def results_array(t, x, y, psi, thrust=None, power=None):
    cols = [("time", float), ("vessel.x", float), ("vessel.y", float), ("vessel.psi", float)]
    cols += [(f"thrusters.thrust_{i}", float) for i in (1, 2)] + [(f"thrusters.power_{i}", float) for i in (1, 2)]
    a = np.zeros(len(t), dtype=cols)
    a["time"], a["vessel.x"], a["vessel.y"], a["vessel.psi"] = t, x, y, psi
    if thrust is not None:
        a["thrusters.thrust_1"], a["thrusters.thrust_2"] = thrust
        a["thrusters.power_1"], a["thrusters.power_2"] = power
    return a


def test_window_metrics_by_hand():
    """Ramp 2 s not judged (20 m off); window t = 2..6: distances 0, 1, 2, 3, 4 m (a 3-4-5 pattern),
    heading errors 0, -1, 2, -3, 1 deg; thrusts of thruster 1 -100, 50, 0, 100, 50 N (T_max 200 N),
    power 10..50 W (P_max 100 W)."""
    t = np.arange(0.0, 7.0)
    d = np.array([20.0, 20.0, 0.0, 1.0, 2.0, 3.0, 4.0])
    x, y = 0.6 * d, -0.8 * d
    psi = np.radians([10.0, 10.0, 0.0, -1.0, 2.0, -3.0, 1.0])
    thrust = (np.array([0, 0, -100, 50, 0, 100, 50.0]), np.full(7, 20.0))
    power = (np.array([0, 0, 10, 20, 30, 40, 50.0]), np.full(7, 5.0))
    a = results_array(t, x, y, psi, thrust, power)
    m, (pos, head) = cap.window_metrics(a, cap.Criterion(5.0, 3.0, 2.0), limits=([200.0, 200.0], [100.0, 100.0]))
    assert m["holds"] and m["max_pos_after_m"] == pytest.approx(4.0) and m["max_heading_after_deg"] == pytest.approx(3.0)
    assert pos == pytest.approx([0, 1, 2, 3, 4]) and head == pytest.approx([0, 1, 2, 3, 1])
    # sorted 0 1 2 3 4: P50 = 2, P90 = rank 3.6 -> 3.6, P95 = rank 3.8 -> 3.8
    assert (m["pos_p50"], m["pos_p90"], m["pos_p95"]) == pytest.approx((2.0, 3.6, 3.8))
    # heading sorted 0 1 1 2 3: P50 = 1, P90 = 2 + 0.6 = 2.6, P95 = 2.8
    assert (m["heading_p50"], m["heading_p90"], m["heading_p95"]) == pytest.approx((1.0, 2.6, 2.8))
    assert m["thrust_util_mean_1"] == pytest.approx(300.0 / 5 / 200) and m["thrust_util_max_1"] == pytest.approx(0.5)
    assert m["thrust_util_mean_2"] == pytest.approx(0.1)
    assert m["power_util_mean_1"] == pytest.approx(0.3) and m["power_util_max_1"] == pytest.approx(0.5)
    assert not cap.window_metrics(a, cap.Criterion(3.9, 3.0, 2.0))[0]["holds"]


# ---- the search (the loop with a stand-in executor) ------------------------------------------------
def stand_in(limits, counter):
    """An executor: seed s holds when the wind speed <= limits[s]."""
    def execute(spec):
        counter.append(spec.run_id)
        p = spec.params
        return {"status": "ok", "holds": p["environment.wind_speed"] <= limits[p["environment.seed"]]}
    return execute


def test_level3_search_finds_the_lowest_seed_limit_and_shares_calm_water():
    proto = level3()
    limits = {1: 25.0, 2: 22.0, 3: 24.0}           # the condition holds when every seed does: 22 m/s
    keys = [("pid_sea", h, "intact") for h in (0.0, 90.0)]
    loop = cap.Loop(proto, {k: proto.search(9, 1) for k in keys})
    ran = []
    cap.solve_locally(loop, stand_in(limits, ran))
    tried = []
    s = cap.Search(guess=9, bisect=1)
    while (w := s.next_wind()) is not None:
        tried.append(w)
        s.record(w, w <= 22.0)
    for k in keys:
        assert loop.searches[k].result == s.result
    assert tried == [0.0, 24.4, 20.7, 22.55] and s.result["beaufort"] == 8 and s.result["wind_limit"] == 20.7
    assert len(ran) == len(set(ran))                # no run twice
    # calm water: 3 seeds shared by both headings; per heading 24.4 m/s: seed 1 holds, seed 2 fails
    # (seed 3 not run); 20.7: 3 seeds hold; 22.55: seed 1 holds, seed 2 fails: 7
    assert len(ran) == 3 + 2 * 7
    assert len(loop.conditions) == 2 * len(tried)


def test_loop_replays_decided_runs_and_stops_on_a_run_error():
    proto = level3(seeds=(1,))
    key = ("pid_sea", 30.0, "intact")
    first = cap.Loop(proto, {key: proto.search(6, 2)})
    ran = []
    cap.solve_locally(first, stand_in({1: 15.0}, ran))
    again = cap.Loop(proto, {key: proto.search(6, 2)}, runs=first.runs)   # what --resume does
    rerun = []
    cap.solve_locally(again, stand_in({1: 15.0}, rerun))
    assert rerun == [] and again.searches[key].result == first.searches[key].result
    # a run that ended in an error (not a decided outcome) ends the search: failed, no result
    broken = cap.Loop(proto, {key: proto.search(6, 2)}, decided=lambda r: r.get("status") in cap.DECIDED)
    cap.solve_locally(broken, lambda spec: {"status": "FMUError", "holds": False})
    assert broken.searches[key].failed == "FMUError"


def test_scan_search_is_the_quasi_static_scan():
    """ScanSearch: 0, 0.1, ... until the first failure, then bisection to tol."""
    for limit, expect in ((12.34, 12.34), (0.05, 0.05), (40.0, 32.6)):
        s = cap.ScanSearch(32.6, 0.1, 1e-3)
        n = 0
        while (w := s.next_wind()) is not None:
            s.record(w, w <= limit)
            n += 1
        assert s.result["wind_limit"] == pytest.approx(expect, abs=1e-3) and s.result["wind_limit"] <= limit
    s = cap.ScanSearch(32.6)
    s.record(s.next_wind(), False)
    assert s.next_wind() is None and s.result == {"beaufort": 0, "wind_limit": 0.0, "wind_fail": 0.0}


# ---- failure cases --------------------------------------------------------------------------------
def test_failure_cases_masks_and_worst_group():
    groups = {"port": (1, 3), "starboard": (2, 4), "centre": (0, 5)}
    cases = cap.failure_cases(groups, "all")
    assert [f.name for f in cases] == ["intact", "port", "starboard", "centre"]
    assert [f.mask for f in cases] == [0, 0b01010, 0b10100, 0b100001]
    assert cap.failure_cases(groups, "intact") == [cap.INTACT]
    with pytest.raises(ValueError, match="redundancy groups"):
        cap.failure_cases({}, "all")
    with pytest.raises(ValueError, match="failures"):
        cap.failure_cases(groups, "some")
    qs = [{"heading_deg": 0.0, "qs_bare_wind@port": 20.0, "qs_bare_wind@starboard": 18.0, "qs_bare_wind@centre": 25.0},
          {"heading_deg": 90.0, "qs_bare_wind@port": 15.0, "qs_bare_wind@starboard": 15.0, "qs_bare_wind@centre": 9.0}]
    assert cap.worst_groups(qs, cases) == {0.0: "starboard", 90.0: "centre"}


@pytest.mark.parametrize("heading", [0.0, 180.0])
def test_level1_after_a_failure_by_hand(heading):
    """The Level 1 curve after a group's failure at two headings: the drillship's 'centre' group
    (bow centre and stern centre, y = 0) failed leaves four thrusters symmetric about the centre line, so in head and
    following seas the capacity is 0.9 x 4 x T_max (x 0.3, as tests/test_capability.py's hand
    computation, whose surge load this reuses), where intact it is 0.9 x 6 x T_max."""
    from scipy.optimize import brentq

    from dpcosim.thrusters import DRILLSHIP
    from tests.test_capability import hand_surge_load

    t_max = 1200.0 * (4.0 * 4500.0 * 0.93) ** (2.0 / 3.0)
    params = cap.environment_params(start={})
    centre = cap.Failure("centre", (0, 5))
    lay = DRILLSHIP.after(centre.name)        # the one post-failure layout (dpcosim.thrusters)
    assert lay.failed == (0, 5) and dict(DRILLSHIP.redundancy_groups)["centre"] == (0, 5)   # the layout's own group
    limits = {}
    for n, layout in ((6, DRILLSHIP), (4, lay)):
        capacity = 0.9 * 0.3 * n * t_max
        f = lambda v: 1.25 * abs(hand_surge_load(v, heading)) - capacity  # noqa: E731
        vs = np.linspace(0.0, 32.6, 3261)
        first = int(np.argmax([f(v) > 0 for v in vs]))
        v_hand = brentq(f, vs[first - 1], vs[first], xtol=1e-9)
        v, _ = cap.quasi_static_limit(heading, params, layout, 0.3, cap.LEVEL1)
        limits[n] = (v, v_hand)
        assert v == pytest.approx(v_hand, abs=2e-3)
    print(f"\nheading {heading:g}: Level 1 limit intact {limits[6][0]:.3f} m/s (hand {limits[6][1]:.3f}), "
          f"centre pair failed {limits[4][0]:.3f} m/s (hand {limits[4][1]:.3f})")
    assert limits[4][0] < limits[6][0]


def test_quasi_static_rows_with_failures_and_the_envelope(monkeypatch):
    from dataclasses import replace

    from dpcosim import thrusters as th

    # a made-up group 'bow' (the three forward thrusters) beside the drillship's own: the
    # post-failure layout is the layout's (Layout.after), so the group must be the layout's
    monkeypatch.setitem(th.LAYOUTS, "drillship",
                        replace(th.DRILLSHIP, groups=th.DRILLSHIP.groups + (("bow", (0, 1, 2)),)))
    sysdef = system_mod.load("pid_svd_thrusters")
    fails = [cap.INTACT, cap.Failure("centre", (0, 5)), cap.Failure("bow", (0, 1, 2))]
    rows = cap.quasi_static_rows([0.0, 90.0], sysdef, failures=fails)
    for r in rows:
        for kind in ("level1", "bare"):
            w = {g: r[f"qs_{kind}_wind@{g}"] for g in ("centre", "bow")}
            assert all(v <= r[f"qs_{kind}_wind"] + 1e-9 for v in w.values())
            assert r[f"qs_{kind}_wind@worst"] == min(w.values())
            assert r[f"qs_{kind}_group@worst"] == min(w, key=w.get)
    assert rows[1]["qs_level1_group@worst"] == "bow"       # beam seas: losing the bow's three is worst


# ---- the notation -----------------------------------------------------------------------------------
def test_notation_from_hand_made_numbers():
    """A = lowest within +-30 deg of the bow (330..30 inclusive), intact; B = lowest all round,
    intact; C, D the same after the worst-case failure."""
    bf = {0: 9, 20: 8, 30: 7, 40: 4, 90: 6, 180: 5, 270: 6, 330: 8, 340: 9}
    worst = {0: 7, 20: 6, 30: 6, 40: 2, 90: 3, 180: 4, 270: 3, 330: 5, 340: 7}
    rows = [{"heading_deg": float(h), "a.beaufort": bf[h], "a@worst.beaufort": worst[h]} for h in bf]
    assert cap.notation(rows, "a.beaufort", "a@worst.beaufort", "L3") == "DP capability-L3(7, 4, 5, 2)"
    assert cap.notation(rows, "a.beaufort", None, "L1") == "DP capability-L1(7, 4, -, -)"
    rows[1]["a@worst.beaufort"] = math.nan          # an incomplete heading: no number
    assert cap.notation(rows, "a.beaufort", "a@worst.beaufort") == "DP capability-L3(7, 4, -, -)"


# ---- one tiny Level 3 analysis on an honest system ----------------------------------------------
def test_level3_end_to_end_on_an_honest_system_and_resume(tmp_path):
    """pid_sea, one heading (30 deg), one seed, 20 s ramp + 40 s window, no bisection on the wind:
    interrupted after 2 runs, resumed (nothing done is rerun), resumed again (nothing run)."""
    out = tmp_path / "l3"
    kw = dict(headings=[30.0], protocol="level3", seeds=(1,), ramp=20.0, window=40.0, bisect=0, workers=1,
              progress=False)
    a = cap.run_analysis(["pid_sea"], out, max_runs=2, **kw)
    assert a.executed == 2 and a.rows[0]["pid_sea.status"] == "incomplete"
    first = {r["run_id"]: r["finished_at"] for r in csv.DictReader(open(out / cap.RUNS_CSV))}
    b = cap.run_analysis(["pid_sea"], out, resume=True, **kw)
    rows = list(csv.DictReader(open(out / cap.RUNS_CSV)))
    assert len(rows) == 2 + b.executed == len({r["run_id"] for r in rows})
    assert {r["run_id"]: r["finished_at"] for r in rows if r["run_id"] in first} == first
    assert b.rows[0]["pid_sea.status"] == "done"
    c = cap.run_analysis(["pid_sea"], out, resume=True, **kw)
    assert c.executed == 0 and c.rows[0] == b.rows[0]
    for r in rows:
        assert r["seed"] == "1" and r["status"] == "ok"
        # the window is judged: t_end = ramp + window, percentiles below the maximum
        assert float(r["t_end"]) == pytest.approx(60.0)
        assert float(r["pos_p50"]) <= float(r["pos_p95"]) <= float(r["max_pos_after_m"])
        assert (out / "runs" / r["run_id"] / cap.WINDOW_FILE).exists()
        assert not (out / "runs" / r["run_id"] / "results.csv").exists()
    conds = list(csv.DictReader(open(out / cap.CONDITIONS_CSV)))
    assert len(conds) == len(rows) and all(c["seeds_run"] == "1" for c in conds)
    held = [c for c in conds if c["holds"] == "True"]
    bf = b.rows[0]["pid_sea.beaufort"]
    assert max(float(c["wind_speed"]) for c in held) == b.rows[0]["pid_sea.wind_limit"]
    assert "DP capability-L3(" in b.table and f"DP capability-L3({bf}, {bf}, -, -)" in b.table
    print(f"\nLevel 3 tiny: {len(rows)} runs, BF {bf}; " + "; ".join(
        f"{c['wind_speed']} m/s: max {float(c['max_pos']):.2f} m, P95 {float(c['pos_p95']):.2f} m" for c in conds))


def test_more_seeds_reuse_the_runs_of_fewer():
    """Seed sensitivity by --resume --seeds: a search with seed 1, then with seeds 1-3 and 1-5 on
    the same runs: only the new seeds' runs are run, and the limit can only fall."""
    limits = {1: 25.0, 2: 22.0, 3: 24.0, 4: 21.0, 5: 26.0}
    key = ("pid_sea", 90.0, "intact")
    runs, found = {}, {}
    for seeds in ((1,), (1, 2, 3), (1, 2, 3, 4, 5)):
        proto = level3(seeds=seeds)
        loop = cap.Loop(proto, {key: proto.search(9, 2)}, runs=runs)
        ran = []
        cap.solve_locally(loop, stand_in(limits, ran))
        assert not set(ran) & set(runs)                 # nothing run twice
        runs = loop.runs
        found[len(seeds)] = loop.searches[key].result["wind_limit"]
    assert found[1] >= found[3] >= found[5]
    assert found[5] <= 21.0 < found[3] <= 22.0 < found[1] <= 25.0
