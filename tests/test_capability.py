"""orchestration/analysis/capability.py: the quasi-static reference by hand, the acceptance
criterion, the search, and --resume after an interrupted analysis (real co-simulations on Dask).

Hand computation (head and following seas, where the load is pure surge and the capability of the
layout is the sum of the six thrusters' maximum thrust):

* sea state along DNV-ST-0111 Table 2-1 (typed in below), linear in wind speed between rows;
* wind, eq. 33-35: X = 1/2 rho_air V^2 C_X A_T with C_X(0) = -A_0, C_X(180) = -A_180, the Isherwood
  sums of tests/test_environment.py (Table 1 ratios written out there);
* waves, eq. 36-37 in the dimensional form: X = 1/2 rho g L a^2 C_X(lambda / L) cos chi, a = Hs / (2 sqrt 2),
  lambda = g Tp^2 / (2 pi), chi = 180 deg for waves from ahead, 0 from astern;
* current, eq. 40: X = -1/2 rho Vc^2 (B draft) 0.6 cos gamma_c;
* thrust: T_max = 1200 (4.0 m * 4500 kW * 0.93)^(2/3) N per azimuth (DNV-ST-0111 [3.9.2]), six of them
  all along x give 6 T_max (the y positions are symmetric: no moment). Level 1: 1.25 |X| <= 0.9 * 6 T_max.
  The real layout holds head seas of the whole table (BF 11 needs 1.25 * 1.95 MN < 4.24 MN), so the
  test scales every thruster by 0.3 to put the limit inside the table.
"""

import csv
import math

import numpy as np
import pytest

from orchestration.analysis import capability as cap

TABLE = [(0.0, 0.0, 3.5, 0.0), (1.5, 0.1, 3.5, 0.25), (3.4, 0.4, 4.5, 0.50), (5.4, 0.8, 5.5, 0.75),
         (7.9, 1.3, 6.5, 0.75), (10.7, 2.1, 7.5, 0.75), (13.8, 3.1, 8.5, 0.75), (17.1, 4.2, 9.0, 0.75),
         (20.7, 5.7, 10.0, 0.75), (24.4, 7.4, 10.5, 0.75), (28.4, 9.5, 11.5, 0.75), (32.6, 12.1, 12.0, 0.75)]
A_0, A_180 = 1.7526077179, -1.3938340900          # tests/test_environment.py (Isherwood, Table 1)


def hand_surge_load(v, heading):
    """|X| [N] at wind speed v, environment from ahead (heading 0) or astern (180)."""
    w = [r[0] for r in TABLE]
    hs = np.interp(v, w, [r[1] for r in TABLE])
    tp = 3.5 if v < 1.5 else np.interp(v, w, [r[2] for r in TABLE])
    vc = np.interp(v, w, [r[3] for r in TABLE])
    x_wind = 0.5 * 1.226 * v * v * (-(A_0 if heading == 0 else A_180)) * 1480.0
    a, lam = hs / (2 * math.sqrt(2)), 9.81 * tp * tp / (2 * math.pi)
    k = lam / 185.0
    cx = 0.05 - 0.2 * k + 0.75 * k**2 - 0.51 * k**3
    x_wave = 0.5 * 1024 * 9.81 * 185.0 * a * a * cx * (-1.0 if heading == 0 else 1.0)
    x_cur = -0.5 * 1024 * vc * vc * 39.2 * 11.0 * 0.6 * (1.0 if heading == 0 else -1.0)
    return x_wind + x_wave + x_cur


@pytest.mark.parametrize("heading", [0.0, 180.0])
def test_quasi_static_limit_equals_hand_computation(heading):
    from scipy.optimize import brentq

    from dpcosim.thrusters import DRILLSHIP

    t_max = 1200.0 * (4.0 * 4500.0 * 0.93) ** (2.0 / 3.0)
    assert t_max == pytest.approx(785.5e3, rel=1e-3)
    scale = 0.3
    capacity = 0.9 * scale * 6 * t_max
    # the limit is the first crossing of the capacity (the load is not monotone near BF 11: the
    # drift coefficient falls as lambda / L grows): bracket it on a fine grid, then solve
    f = lambda v: 1.25 * abs(hand_surge_load(v, heading)) - capacity  # noqa: E731
    vs = np.linspace(0.0, 32.6, 3261)
    first = int(np.argmax([f(v) > 0 for v in vs]))
    assert first > 0
    v_hand = brentq(f, vs[first - 1], vs[first], xtol=1e-9)
    # signs: from ahead the load pushes astern, from astern ahead
    assert math.copysign(1.0, hand_surge_load(20.0, heading)) == (-1.0 if heading == 0 else 1.0)
    params = cap.environment_params(start={})
    v, bf = cap.quasi_static_limit(heading, params, DRILLSHIP, capacity_scale=scale, factors=cap.LEVEL1)
    print(f"\nheading {heading:g} deg, thrust x{scale}: quasi-static Level 1 limit {v:.3f} m/s (BF {bf}), "
          f"hand {v_hand:.3f} m/s; capacity 0.9 x 6 x {scale} x {t_max / 1e3:.1f} kN = {capacity / 1e6:.4f} MN")
    assert v == pytest.approx(v_hand, abs=2e-3)
    assert bf == max(n for n, r in enumerate(TABLE) if r[0] <= v_hand)
    # the load the module computes is the hand one
    load = cap.mean_load(heading, 17.0, params)
    assert load[0] == pytest.approx(hand_surge_load(17.0, heading), rel=1e-10)
    assert abs(load[1]) < 1e-6 * abs(load[0]) and abs(load[2]) < 1e-6 * abs(load[0]) * 185


def test_level1_factors_lower_the_static_limit_everywhere():
    from dpcosim.thrusters import DRILLSHIP

    params = cap.environment_params(start={})
    for h in (0.0, 45.0, 90.0, 135.0, 250.0):
        v1, _ = cap.quasi_static_limit(h, params, DRILLSHIP, 0.5, cap.LEVEL1)
        v0, _ = cap.quasi_static_limit(h, params, DRILLSHIP, 0.5, cap.BARE)
        assert v1 <= v0


def test_criterion_by_hand():
    t = np.arange(0.0, 300.01, 1.0)
    a = np.zeros(len(t), dtype=[("time", float), ("vessel.x", float), ("vessel.y", float), ("vessel.psi", float)])
    a["time"] = t
    a["vessel.x"] = np.where(t < 100, 20.0, 3.0)       # far off during the transient, 3 m after
    a["vessel.y"] = np.where(t < 100, 0.0, 4.0)        # |e_xy| = 5 m exactly after 100 s
    a["vessel.psi"] = np.radians(np.where(t < 100, 10.0, 2.9))
    ev = cap.Criterion().evaluate(a)
    assert ev == {"max_pos_after_m": pytest.approx(5.0), "max_heading_after_deg": pytest.approx(2.9), "holds": True}
    a["vessel.psi"][-1] = np.radians(-3.1)             # one sample beyond 3 deg (either side) fails
    assert not cap.Criterion().evaluate(a)["holds"]
    assert cap.Criterion(heading_deg=3.2).evaluate(a)["holds"]
    assert not cap.Criterion(position_m=4.9, heading_deg=10).evaluate(a)["holds"]
    assert not cap.Criterion(transient_s=400).evaluate(a)["holds"]     # nothing judged: no
    with pytest.raises(ValueError, match="position_m"):
        cap.Criterion(position_m=-1.0)


def run_search(limit, guess, bisect=1):
    s = cap.Search(guess=guess, bisect=bisect)
    tried = []
    while (w := s.next_wind()) is not None:
        tried.append(w)
        s.record(w, w <= limit)
    return s.result, tried


@pytest.mark.parametrize("limit, guess, bf, lo, hi", [
    (25.0, 9, 9, 24.4, 26.4),        # guess right: calm, BF 9, BF 10, then 26.4 (fails)
    (22.0, 9, 8, 20.7, 22.55),       # one below the guess
    (12.0, 11, 5, 10.7, 12.25),
    (0.5, 9, 0, 0.0, 0.75),          # holds in calm water only
    (40.0, 11, 11, 32.6, math.nan),  # the whole table
])
def test_search_brackets_a_threshold(limit, guess, bf, lo, hi):
    res, tried = run_search(limit, guess)
    assert res["beaufort"] == bf and res["wind_limit"] == lo
    assert (math.isnan(hi) and math.isnan(res["wind_fail"])) or res["wind_fail"] == hi
    assert tried[0] == 0.0 and len(set(tried)) == len(tried)


def test_search_of_a_system_that_holds_nowhere_costs_one_run():
    res, tried = run_search(-1.0, 9)
    assert tried == [0.0] and res["beaufort"] == -1 and math.isnan(res["wind_limit"])


def test_heading_grid():
    assert cap.heading_grid(10) == [10.0 * i for i in range(36)]
    for bad in (0, 15, 7):
        with pytest.raises(ValueError):
            cap.heading_grid(bad)


def test_resume_after_interruption_reruns_nothing_done(tmp_path):
    """An analysis stopped after 2 runs (max_runs: what an interrupt leaves), resumed: the resumed
    call runs only the runs not in runs.csv, and a third call runs nothing."""
    out = tmp_path / "cap"
    kw = dict(headings=[90.0], criterion=cap.Criterion(transient_s=10.0), stop_time=20.0, bisect=1,
              workers=1, progress=False)
    a = cap.run_analysis(["pid_svd_thrusters"], out, max_runs=2, **kw)
    assert a.executed == 2 and a.rows[0]["pid_svd_thrusters.status"] == "incomplete"
    first = {r["run_id"]: r["finished_at"] for r in csv.DictReader(open(out / cap.RUNS_CSV))}
    assert len(first) == 2
    with pytest.raises(Exception, match="--resume"):
        cap.run_analysis(["pid_svd_thrusters"], out, **kw)
    b = cap.run_analysis(["pid_svd_thrusters"], out, resume=True, **kw)
    rows = list(csv.DictReader(open(out / cap.RUNS_CSV)))
    ids = [r["run_id"] for r in rows]
    assert len(ids) == len(set(ids)) == 2 + b.executed
    assert {r["run_id"]: r["finished_at"] for r in rows if r["run_id"] in first} == first
    assert b.rows[0]["pid_svd_thrusters.status"] == "done"
    c = cap.run_analysis(["pid_svd_thrusters"], out, resume=True, **kw)
    assert c.executed == 0 and c.rows[0] == b.rows[0]
    print(f"\nresume: {a.executed} runs, then {b.executed} more, then {c.executed}; "
          f"limit {b.rows[0]['pid_svd_thrusters.wind_limit']} m/s (BF {b.rows[0]['pid_svd_thrusters.beaufort']})")
    with pytest.raises(Exception, match="another analysis"):
        cap.run_analysis(["pid_svd_thrusters"], out, resume=True, **{**kw, "criterion": cap.Criterion(transient_s=5.0)})


def test_capability_numbers_bow_sector_wraps_round_north():
    rows = [{"heading_deg": h, "x": v} for h, v in ((0.0, 30.0), (20.0, 25.0), (40.0, 10.0), (90.0, 12.0),
                                                   (180.0, 8.0), (330.0, 22.0), (340.0, 26.0))]
    (bow, h_bow), (allround, h_all) = cap.capability_numbers(rows, "x")
    assert (bow, h_bow) == (22.0, 330.0)        # 330 deg is 30 deg off the bow (to port); 40 deg is not
    assert (allround, h_all) == (8.0, 180.0)


def test_is_decided():
    c = cap.Criterion()
    assert cap.is_decided({"status": "ok"}, c) and cap.is_decided({"status": "DivergenceError"}, c)
    # an FMU error after the ship was already 10.75 m off in the judged window: it cannot hold
    assert cap.is_decided({"status": "FMUError", "max_pos_after_m": "10.75", "max_heading_after_deg": "1"}, c)
    assert cap.is_decided({"status": "FMUError", "max_pos_after_m": "1", "max_heading_after_deg": "3.5"}, c)
    assert not cap.is_decided({"status": "FMUError", "max_pos_after_m": "4.9", "max_heading_after_deg": "1"}, c)
    assert not cap.is_decided({"status": "KilledWorker", "max_pos_after_m": "", "max_heading_after_deg": ""}, c)
