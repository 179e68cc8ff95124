"""The capability analysis' helpers of issue 24's last wave, each alone and without simulation:
the one worst-case rule and the one post-failure layout (used by both capability.py and
failure.py), per-heading first guesses, the seed-subset replay of docs/capability_seeds.py, and
the polar plots' legend rule (a curve without data is neither drawn nor listed)."""

import math
from dataclasses import replace

import pytest

from dpcosim import thrusters as th
from orchestration import system as system_mod
from orchestration.analysis import capability as cap


# ---- one worst-case rule, one post-failure layout -------------------------------------------------------
def test_lowest_group_takes_the_lowest_and_the_first_on_a_tie():
    assert th.lowest_group({"intact": 1.0, "port": 27.0, "centre": 26.5, "starboard": 26.9, "worst": 0.0}) == "centre"
    # a tie goes to the first group in the mapping's order (not the alphabet: 'centre' < 'port')
    assert th.lowest_group({"port": 32.6, "centre": 32.6, "starboard": 32.6}) == "port"
    assert th.lowest_group({"starboard": 20.0, "port": 20.0}) == "starboard"
    assert th.lowest_group({"intact": 5.0, "worst": 1.0}) is None            # no group
    assert th.lowest_group({}) is None
    # tuples compare as given: (Beaufort number, wind speed)
    assert th.lowest_group({"port": (6, 13.8), "centre": (6, 12.0), "starboard": (7, 17.1)}) == "centre"


def test_after_is_the_one_post_failure_layout_and_refuses_a_group_taking_every_thruster():
    lay = th.DRILLSHIP.after("port")
    assert lay.failed == (1, 3) and list(lay.available) == [True, False, True, False, True, True]
    everything = replace(th.DRILLSHIP, groups=(("all", (0, 1, 2, 3, 4, 5)),))
    with pytest.raises(ValueError, match="'all' takes every thruster"):
        everything.after("all")


def test_failure_and_capability_name_the_same_worst_group():
    """failure.level1_rows (the Level 1 curves per failure case) and capability.quasi_static_rows
    (the analysis' Level 1 envelope) pick the worst group by one rule: the same group at every
    heading, ties included (0 deg: every group holds the table's top, 32.6 m/s, so the first
    group of the layout, 'port'; before, capability.py took the alphabetical first, 'centre')."""
    from orchestration.analysis import failure

    sysdef = system_mod.load("bcfaa_sea")
    headings = [0.0, 90.0]
    fails = cap.failure_cases(cap.redundancy_groups(th.DRILLSHIP), "all")
    qs = cap.quasi_static_rows(headings, sysdef, failures=fails)
    l1 = failure.level1_rows(headings, sysdef)
    for q, r in zip(qs, l1):
        assert q["qs_level1_group@worst"] == r["worst_group"]
        assert q["qs_level1_wind@worst"] == r["l1_worst_wind"]
    assert qs[0]["qs_level1_group@worst"] == "port" and qs[0]["qs_level1_wind@worst"] == 32.6
    assert qs[1]["qs_level1_group@worst"] == "port"          # the hand check's group at 90 deg
    # the 'worst' mode's time-domain group comes from the same rule (on the bare curve)
    assert cap.worst_groups(qs, fails) == {0.0: "port", 90.0: qs[1]["qs_bare_group@worst"]}


# ---- per-heading first guesses ---------------------------------------------------------------------------
def test_parse_guess_and_guess_at():
    assert cap.parse_guess("9") == 9
    assert cap.parse_guess("0:9, 90:5,230:5") == {0.0: 9, 90.0: 5, 230.0: 5}
    with pytest.raises(ValueError, match="--guess '0:x'"):
        cap.parse_guess("0:x")
    g = {0.0: 9, 90.0: 5}
    assert cap.guess_at(g, 0) == 9 and cap.guess_at(g, 90.0) == 5 and cap.guess_at(g, 230.0) is None
    assert cap.guess_at({"0.0": 9, "90.0": 5}, 90.0) == 5               # as read back from capability.json
    assert cap.guess_at(7, 123.0) == 7 and cap.guess_at(None, 0.0) is None


def test_make_searches_takes_a_guess_per_heading_and_the_static_one_elsewhere():
    plan = cap.make_plan(["bcfaa_sea"], [0.0, 90.0, 230.0], cap.Criterion(), "level3", seeds=(1,), ramp=600.0,
                         window=300.0)
    qs = [{"heading_deg": h, "qs_bare_bf": 11 if h == 0.0 else 9} for h in (0.0, 90.0, 230.0)]
    s = cap.make_searches(plan, qs, "intact", 0, {0.0: 9, 90.0: 5}, guess_offset=-3)
    assert s[("bcfaa_sea", 0.0, "intact")].guess == 9
    assert s[("bcfaa_sea", 90.0, "intact")].guess == 5
    assert s[("bcfaa_sea", 230.0, "intact")].guess == 6             # not given: bare 9 + offset -3


# ---- the seed-subset replay (docs/capability_seeds.py) ---------------------------------------------------
def stand_in(limits, ran):
    """A made-up executor: seed s holds up to limits[s] m/s."""
    def execute(spec):
        ran.append(spec.run_id)
        seed = spec.params["environment.seed"]
        return {"run_id": spec.run_id, "status": "ok", "decided": True,
                "holds": spec.params["environment.wind_speed"] <= limits[seed],
                "seed": seed, "wind_speed": spec.params["environment.wind_speed"]}
    return execute


def test_seed_subsets_replay_from_the_runs_of_the_largest():
    """The 5-seed search's runs hold everything the 1- and 3-seed searches need: replaying those
    from them (cap.seed_subset_results, nothing run) gives the same limits and run counts as
    searching with each seed set alone, and a subset's replay asks for no run."""
    limits = {1: 25.0, 2: 22.0, 3: 24.0, 4: 21.0, 5: 26.0}
    plan_for = lambda seeds: cap.make_plan(["pid_sea"], [90.0], cap.Criterion(), "level3", seeds=seeds,  # noqa: E731
                                           ramp=600.0, window=300.0)
    key = ("pid_sea", 90.0, "intact")
    alone, runs = {}, {}
    for seeds in ((1,), (1, 2, 3), (1, 2, 3, 4, 5)):
        proto = plan_for(seeds).protocol
        loop = cap.Loop(proto, {key: proto.search(9, 0)}, runs=runs)
        cap.solve_locally(loop, stand_in(limits, []))
        runs = loop.runs
        alone[seeds] = (loop.searches[key].result["beaufort"], len({r for r in loop.used[key] if r in runs}))
    got = cap.seed_subset_results(plan_for, runs, {key: 9}, [(1,), (1, 2, 3), (1, 2, 3, 4, 5)], bisect=0)
    for seeds, res in got.items():
        r = res[key]
        assert r["complete"] and not r["missing"]
        assert (r["beaufort"], len(r["run_ids"])) == alone[seeds]
    # BF 9 (24.4 m/s) holds for seeds 1, 3 and 5, not 2 and 4; BF 8 (20.7 m/s) for every seed
    assert [got[s][key]["beaufort"] for s in got] == [9, 8, 8]
    # a replay from too few runs reports the missing ones instead of running them
    few = {k: v for k, v in runs.items() if v["seed"] == 1}
    part = cap.seed_subset_results(plan_for, few, {key: 9}, [(1, 2, 3)], bisect=0)[(1, 2, 3)][key]
    assert not part["complete"] and part["missing"]


# ---- the polar plots' legend rule ------------------------------------------------------------------------
def test_polar_curves_leave_out_curves_without_data():
    nan = math.nan
    rows = [{"heading_deg": h, "qs_level1_bf": 10, "qs_level1_bf@port": 9, "qs_level1_bf@worst": 9,
             "s.beaufort": b, "s@port.beaufort": nan, "s@worst.beaufort": nan}
            for h, b in ((0.0, 9), (90.0, nan), (180.0, -1))]
    curves, omitted = cap.polar_curves(rows, "s", ["port"], "bf")
    labels = [c["label"] for c in curves]
    assert labels == ["Level 1, intact", "L3 s, intact", "Level 1, after port failure",
                      "Level 1, worst-case failure (envelope)"]
    assert omitted == ["L3 s, after port failure", "L3 s, worst-case failure (envelope)"]
    intact = curves[1]["values"]
    assert intact[0] == 9 and math.isnan(intact[1]) and intact[2] == 0.0   # a gap; BF -1 drawn as 0
    assert not cap.has_data([nan, "", None]) and cap.has_data([nan, 0.0])
    # the orientation the title states is the plot's: zero at the top, clockwise (to starboard)
    assert "clockwise towards starboard" in cap.POLAR_ORIENTATION


# ---- what limited a condition (orchestration/analysis/limiting.py) -------------------------------------
def test_deciding_conditions_per_heading():
    from orchestration.analysis import limiting

    def row(h, w, holds, seed=1, failure="intact"):
        return {"system": "s", "heading_deg": str(h), "wind_speed": str(w), "holds": str(holds), "decided": "True",
                "seed": str(seed), "failure": failure, "run_id": f"{h}-{w}-{seed}"}
    rows = [row(0.0, 0.0, True), row(0.0, 24.4, True), row(0.0, 28.4, False), row(90.0, 10.7, True),
            row(90.0, 10.7, True, 2), row(90.0, 13.8, True), row(90.0, 13.8, False, 2), row(90.0, 17.1, False),
            row(90.0, 5.4, False, failure="port"), {**row(90.0, 7.9, False), "decided": "False"}]
    d = limiting.deciding_conditions(rows, "s")
    assert d[0.0]["held"][0] == 24.4 and d[0.0]["failed"][0] == 28.4
    assert d[90.0]["held"][1][0]["run_id"] == "90.0-10.7-1" and 0.0 not in [w for w, _ in [d[90.0]["held"]]]
    assert d[90.0]["held"][0] == 10.7 and len(d[90.0]["held"][1]) == 2
    assert d[90.0]["failed"][0] == 13.8                  # seed 2 failed there; the undecided 7.9 is no result
    assert limiting.deciding_conditions(rows, "s", "port")[90.0]["failed"][0] == 5.4
    assert limiting.deciding_conditions(rows, "s", "port")[90.0]["held"] is None   # a failure case's calm run is its own
    assert list(limiting.deciding_conditions(rows, "s", headings=[90.0])) == [90.0]


def test_window_figures_of_a_made_up_record():
    """excursion, thrust_use and load_figures on a record whose answers are known by hand: a 20 s
    record, window from 10 s; the ship 3 m to port at 12 s (offset bearing 270 deg off the bow
    with psi = 0), heading error 4 deg at 15 s; thruster 1 at capability for 3 of the window's 10
    samples; an environment from 90 deg (starboard) pushing -Y."""
    import numpy as np

    from orchestration.analysis import limiting

    t = np.arange(20.0)
    x, y, psi = np.zeros(20), np.zeros(20), np.zeros(20)
    y[12] = -3.0
    psi[15] = math.radians(-4.0)
    y[5] = -9.0                                             # in the ramp: not judged
    s = {"time_1s": t, "vessel.x": x, "vessel.y": y, "vessel.psi": psi,
         "thrusters.thrust_1": np.where((t >= 12) & (t < 15), 100.0, 50.0), "thrusters.thrust_2": np.full(20, -40.0)}
    e = limiting.excursion(s, 10.0)
    assert e["max_pos_m"] == 3.0 and e["t_max_pos_s"] == 12.0 and e["offset_bearing_deg"] == pytest.approx(270.0)
    assert e["max_heading_deg"] == pytest.approx(4.0) and e["t_max_heading_s"] == 15.0
    u = limiting.thrust_use(s, [100.0, 200.0], 10.0)
    assert u["max"] == [1.0, 0.2] and u["share_at_capability"] == [0.3, 0.0] and u["any_at_capability"] == 0.3
    assert u["total_max"] == pytest.approx(140.0 / 300.0) and u["total_mean"] == pytest.approx((0.3 * 140 + 0.7 * 90) / 300)
    env = {f"environment.tau_{p}_{a}": np.zeros(20) for p in limiting.LOAD_PARTS for a in "xyn"}
    env["environment.tau_wind_y"] = -np.where(t == 17, 30.0, 10.0)          # a gust at 17 s
    env["environment.tau_drift_y"] = -np.full(20, 5.0)
    env["environment.tau_env_y"] = env["environment.tau_wind_y"] + env["environment.tau_drift_y"]
    env["environment.tau_env_n"] = np.where(t == 13, -7.0, 1.0)
    L = limiting.load_figures(env, t, 90.0, 10.0)
    assert L["env"]["push_mean"] == pytest.approx(17.0) and L["env"]["push_peak"] == pytest.approx(35.0)
    assert L["wind"]["push_peak"] == pytest.approx(30.0) and L["drift"]["push_std"] == pytest.approx(0.0)
    assert L["t_peak_push_s"] == 17.0 and L["peak_load"] == [0.0, -35.0, 1.0]
    assert L["env"]["yaw_peak"] == -7.0 and L["env"]["yaw_mean"] == pytest.approx(0.2)


def test_peak_capacity_multiple_by_the_axis_capacity():
    """holds_peak_statically: a pure surge load of the intact drillship against dpcosim.thrusters'
    axis capacity (the largest pure surge force, an independent computation): the multiple is the
    capacity over the need (the plant's bias load added: bcfaa_sea's 2e5 N surge, 2e5 N sway,
    1e7 N m - so the need is not pure surge: compare against the allocation directly)."""
    import numpy as np

    from orchestration.analysis import limiting

    sysdef = system_mod.load("bcfaa_sea")
    load = np.array([-2.0e6, 0.0, 0.0])
    m = limiting.holds_peak_statically(load, sysdef)
    alloc = th.Allocator(th.DRILLSHIP)
    need = -(load + np.array([2e5, 2e5, 1e7]))
    assert alloc.allocate(m * need * 0.999).feasible and not alloc.allocate(m * need * 1.001).feasible
    assert m > 1.0                                          # 2 MN is well inside six 785 kN thrusters
    assert limiting.holds_peak_statically(load, sysdef, "centre") < m     # two fewer thrusters


def test_explain_on_a_made_up_folder_per_group_and_the_broken_limit(tmp_path):
    """explain() on a folder written here (runs.csv, capability.json, per run window.npz with the
    environment's series kept, metadata.json): 'worst' reads every group searched; the failed
    condition's deciding run is its failing seed, the held one's the seed of the largest distance;
    'broken' names the limit exceeded (6 m > 5 m; 2 deg < 3 deg)."""
    import json

    import numpy as np

    from orchestration.analysis import limiting

    t = np.arange(0.0, 31.0)
    rows = []
    def run(rid, group, wind, seed, holds, peak):
        d = tmp_path / "runs" / rid
        d.mkdir(parents=True)
        y = np.where(t == 25, -peak, 0.0)
        env = {n: np.zeros(len(t)) for n in cap.WINDOW_ENV_SERIES}
        env["environment.tau_env_y"] = env["environment.tau_drift_y"] = -np.full(len(t), 1e5)
        np.savez(d / "window.npz", pos=np.abs(y[t >= 20]), heading=np.zeros(11), time_1s=t,
                 **{"series_vessel.x": np.zeros(len(t)), "series_vessel.y": y,
                    "series_vessel.psi": np.radians(np.where(t == 22, 2.0, 0.0))},
                 **{f"series_thrusters.thrust_{i}": np.full(len(t), 1e5) for i in range(1, 7)},
                 **{f"series_{k}": v for k, v in env.items()})
        (d / "metadata.json").write_text(json.dumps({"components": {"environment": {"start": {
            "direction_deg": 90.0, "sea": "irregular"}}}}))
        rows.append({"run_id": rid, "system": "bcfaa_sea", "heading_deg": 90.0, "wind_speed": wind, "seed": seed,
                     "failure": group, "status": "ok", "decided": True, "holds": holds, "max_pos_after_m": peak})
    run("a1", "port", 5.4, 1, True, 2.0)
    run("a2", "port", 5.4, 2, True, 3.0)            # the held condition's largest distance
    run("b1", "port", 7.9, 1, True, 4.0)
    run("b2", "port", 7.9, 2, False, 6.0)           # the failing seed
    run("c1", "centre", 10.7, 1, False, 6.5)
    with open(tmp_path / cap.RUNS_CSV, "w", newline="") as f:
        import csv
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (tmp_path / cap.SPEC).write_text(json.dumps({"criterion": {"position_m": 5.0, "heading_deg": 3.0,
                                                               "transient_s": 20.0}}))
    items = limiting.explain(tmp_path, "bcfaa_sea", "worst")
    by = {it["failure"]: it for it in items}
    assert set(by) == {"port", "centre"}
    port = by["port"]
    assert (port["held_wind"], port["failed_wind"]) == (5.4, 7.9)
    assert port["held"]["run_id"] == "a2" and port["held"]["max_pos_m"] == 3.0
    assert port["failed"]["run_id"] == "b2" and port["failed"]["broken"] == "position"
    assert port["failed"]["max_heading_deg"] == pytest.approx(2.0) and port["failed"]["t_max_pos_s"] == 25.0
    assert port["failed"]["environment_series"] == "kept"
    assert port["failed"]["load"]["env"]["push_mean"] == pytest.approx(1e5)       # from 90 deg, -Y pushes
    assert "held" not in by["centre"] and by["centre"]["failed"]["run_id"] == "c1"
    table = limiting.markdown(items)
    assert "held, port failed" in table and "failed, centre failed" in table
