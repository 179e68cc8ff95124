"""Thruster failures (issue 24 item 2): failed thrusters in the layout and the allocation, the
redundancy groups, the thrusters FMU's failure parameters and input, a failure at time t through
the master.

Truth: the nominal-thrust formula by hand (DNV-ST-0111 [3.9.2]), the symmetry of the thrusters
left (closed-form capacities), scipy's SLSQP on the problem with the failed thrusters removed, the
bit convention of the agreed interface (bit i = thruster i + 1), the time of the failure.
"""

import math

import numpy as np
import pytest

from dpcosim import thrusters as th

RNG = np.random.default_rng(24)
T1 = 1200.0 * (4.0 * 4500.0 * 0.93) ** (2.0 / 3.0)     # one thruster's maximum thrust by hand [N]


# ---- layout ------------------------------------------------------------------------------------------
def test_redundancy_groups_and_failure_cases():
    L = th.DRILLSHIP
    # three-way split: each switchboard one forward and one aft thruster (docs/thrusters.md, Failures)
    assert L.redundancy_groups == {"port": (1, 3), "centre": (0, 5), "starboard": (2, 4)}
    assert L.failure_cases == ("intact", "port", "centre", "starboard", "worst")
    for name, members in L.redundancy_groups.items():
        xs = [L.thrusters[i].x for i in members]
        assert min(xs) < 0 < max(xs), name                  # one forward, one aft
    # every thruster in exactly one group
    assert sorted(i for m in L.redundancy_groups.values() for i in m) == list(range(6))
    two = th.LAYOUTS["drillship_2split"]
    assert two.redundancy_groups == {"port": (0, 1, 3), "starboard": (2, 4, 5)}
    assert two.thrusters == L.thrusters


def test_without_and_after():
    L = th.DRILLSHIP
    assert L.failed == () and L.available.all() and L.failed_mask == 0
    f = L.without([5, 0])
    assert f.failed == (0, 5) and f.failed_mask == 33
    assert list(f.available) == [False, True, True, True, True, False]
    assert f.thrusters == L.thrusters and f.moment_arm == L.moment_arm and f.eps == L.eps
    assert f.without([0, 2]).failed == (0, 2, 5)           # cumulative
    assert L.after("intact") is L
    assert L.after("centre") == f
    with pytest.raises(ValueError, match="'worst' is the envelope"):
        L.after("worst")
    with pytest.raises(ValueError, match="failure case 'aft'"):
        L.after("aft")
    with pytest.raises(ValueError, match=r"thruster indices \[6\] not in 0..5"):
        L.without([6])
    with pytest.raises(ValueError, match="redundancy group 'x'"):
        th.Layout(L.thrusters, groups=(("x", (0, 9)),))
    with pytest.raises(ValueError, match="failure-case word"):
        th.Layout(L.thrusters, groups=(("worst", (0,)),))


def test_mask_convention():
    assert th.indices_to_mask([0, 5]) == 0b100001 == 33
    assert th.mask_to_indices(33, 6) == (0, 5)
    assert th.mask_to_indices(0, 6) == ()
    assert th.mask_to_indices(63, 6) == tuple(range(6))
    for bad in (-1, 64):
        with pytest.raises(ValueError, match=f"failed mask {bad} not in 0..63"):
            th.mask_to_indices(bad, 6)


# ---- allocation --------------------------------------------------------------------------------------
def test_intact_allocation_is_unchanged_bit_for_bit():
    a, b = th.Allocator(th.DRILLSHIP), th.Allocator(th.DRILLSHIP.without([]))
    for tau in RNG.normal(size=(30, 3)) * np.array([3e6, 3e6, 2e8]):
        ra, rb = a.allocate(tau), b.allocate(tau)
        assert ra.f.tobytes() == rb.f.tobytes() and ra.tau.tobytes() == rb.tau.tobytes()


@pytest.mark.parametrize("case", ["port", "centre", "starboard"])
def test_failed_thrusters_give_nothing_and_the_rest_meet_a_feasible_command(case):
    L = th.DRILLSHIP.after(case)
    al = th.Allocator(L)
    for tau in RNG.uniform(-1, 1, size=(20, 3)) * np.array([1e6, 1e6, 5e7]):
        r = al.allocate(tau)
        F = np.hypot(r.f[0::2], r.f[1::2])
        assert np.all(F[list(L.failed)] == 0.0)
        assert np.all(F <= al.t_max * (1 + 1e-9))
        assert r.feasible and r.tau == pytest.approx(tau, rel=1e-6, abs=1e-2)
    assert np.all(al.t_max[list(L.failed)] == 0.0)


def test_centre_group_failure_capacity_by_symmetry():
    """The four thrusters left after the centre group fails sit at (62, +-9), (-68, +-11): all
    pointing ahead they give 4 T_max of pure surge (their moments cancel): the surge capacity is
    4 T_max, by hand 3.141 MN (against 4.712 MN intact)."""
    cap = th.axis_capacity(th.Allocator(th.DRILLSHIP.after("centre")))
    assert cap[0] == pytest.approx(4 * T1, rel=1e-5)
    assert 4 * T1 == pytest.approx(3.1411e6, rel=1e-4)


def _scipy_reduced(tau, layout):
    """Least W-weighted force error over the thrusters left (SLSQP, the failed ones removed)."""
    from scipy.optimize import minimize

    act = [i for i in range(layout.n) if layout.available[i]]
    T = layout.t_max[act]
    B = th.configuration_matrix(layout)[:, [c for i in act for c in (2 * i, 2 * i + 1)]]
    t_ref = float(np.mean(layout.t_max))
    S = np.array([1 / t_ref, 1 / t_ref, 1 / (t_ref * layout.moment_arm)])
    D = np.repeat(T, 2)
    obj = lambda g: float(np.sum((S * (B @ (D * g) - tau)) ** 2))
    cons = [{"type": "ineq", "fun": lambda g, k=k: 1.0 - g[2 * k] ** 2 - g[2 * k + 1] ** 2} for k in range(len(act))]
    best = None
    rng = np.random.default_rng(2401)       # own starts: the reference must not depend on test order
    for start in range(4):
        g0 = rng.uniform(-0.5, 0.5, 2 * len(act))
        res = minimize(obj, g0, constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        if best is None or res.fun < best.fun:
            best = res
    return best.fun


@pytest.mark.parametrize("mask", [0b100001, 0b010100, 0b001010, 0b000111, 0b111110])
def test_infeasible_commands_get_the_least_error_over_the_rest(mask):
    L = th.DRILLSHIP.without(th.mask_to_indices(mask, 6))
    al = th.Allocator(L)
    S = al._S
    for tau in (np.array([4e6, 2e6, 1e8]), np.array([-1e6, 4e6, -2e8])):
        r = al.allocate(tau)
        ours = float(np.sum((S * (r.tau - tau)) ** 2))
        assert not r.feasible
        # relative: the two optima agree to ~1e-10 of a squared error of ~30 (SLSQP's and the
        # allocator's own convergence), which an absolute 1e-9 does not always cover
        assert ours <= _scipy_reduced(tau, L) * (1.0 + 1e-9) + 1e-12
        assert np.all(np.hypot(r.f[0::2], r.f[1::2])[list(L.failed)] == 0.0)


def test_every_thruster_failed_or_one_left():
    none = th.Allocator(th.DRILLSHIP.without(range(6)))
    r = none.allocate([1e5, 0.0, 0.0])
    assert not r.feasible and np.all(r.f == 0) and np.all(r.tau == 0)
    assert none.allocate([0.0, 0.0, 0.0]).feasible
    assert none.saturated(r)
    one = th.Allocator(th.DRILLSHIP.without([1, 2, 3, 4, 5]))     # bow centre alone at (72, 0)
    # a pure sway force F there comes with a moment 72 F: (0, 5e5, 3.6e7) is met by it alone
    r = one.allocate([0.0, 5e5, 72.0 * 5e5])
    assert r.feasible and r.tau == pytest.approx([0.0, 5e5, 3.6e7], rel=1e-6, abs=1.0)
    assert r.f[0:2] == pytest.approx([0.0, 5e5], abs=1.0)
    assert not one.allocate([0.0, 5e5, 0.0]).feasible
    unlimited = th.Allocator(th.DRILLSHIP.without([1, 2, 3, 4, 5]), math.inf)
    assert unlimited.allocate([0.0, 5e5, 3.6e7]).feasible


def test_saturated_counts_only_the_thrusters_left():
    al = th.Allocator(th.DRILLSHIP.after("centre"))
    assert not al.saturated(al.allocate([1e6, 0.0, 0.0]))
    assert al.saturated(al.allocate([3.2e6, 0.0, 0.0]))


# ---- the FMU -----------------------------------------------------------------------------------------
OUT = ("tau_x", "tau_y", "tau_n", *[f"thrust_{i}" for i in range(1, 7)], "failed_mask_out", "tau_max_x")


def _run(slave, start, steps=30, h=0.1, tau=(1.5e6, 5e5, 2e7), mask_in=None):
    s = slave("thrusters", start)
    rows = []
    for k in range(steps):
        s.set(tau_c_x=tau[0], tau_c_y=tau[1], tau_c_n=tau[2])
        if mask_in is not None:
            s.set(failed_mask_in=float(mask_in(k * h)))
        rows.append(s.get(*OUT))
        s.step(k * h, h)
    return np.array(rows)


def test_fmu_failed_mask_parameter(slave):
    """failed_mask = 33 (thrusters 1 and 6, the centre group): they give no thrust from t0, the
    others deliver the command once their lag and rate limits let them, as the pure model."""
    rows = _run(slave, {"failed_mask": 33}, steps=200)
    assert np.all(rows[:, 3] == 0.0) and np.all(rows[:, 8] == 0.0)
    assert np.all(rows[:, 9] == 33.0)
    assert rows[-1, :3] == pytest.approx([1.5e6, 5e5, 2e7], rel=1e-6)
    assert rows[0, 10] == pytest.approx(4 * T1, rel=1e-5)         # the capacity after the failure


def test_fmu_failure_at_a_time(slave):
    """failure_time = 1.05 s, failure_mask = 16 (thruster 5): at the communication points before
    it thruster 5 pushes, from the first one after it (1.1 s) it gives nothing."""
    rows = _run(slave, {"failure_time": 1.05, "failure_mask": 16, "t_lag": 0.0, "thrust_rate": 0.0,
                        "azimuth_rate": 0.0})
    k = 11                                                       # t = 1.1 s
    assert np.all(rows[:k, 7] != 0.0) and np.all(rows[k:, 7] == 0.0)
    assert np.all(rows[:k, 9] == 0.0) and np.all(rows[k:, 9] == 16.0)
    # instantaneous dynamics: the command is delivered before and after (redistributed)
    assert rows[k - 1, :3] == pytest.approx([1.5e6, 5e5, 2e7], rel=1e-9)
    assert rows[k, :3] == pytest.approx([1.5e6, 5e5, 2e7], rel=1e-9)


def test_fmu_failure_inside_a_step_is_a_time_event(slave):
    """The step containing failure_time is split there: steps of 0.1 s and of 0.05 s give the same
    thrusts at the common points (rate-limited thrusters that keep ramping across it)."""
    start = {"failure_time": 0.52, "failure_mask": 33}
    a = _run(slave, start, steps=20, h=0.1, tau=(3e6, 0.0, 0.0))
    b = _run(slave, start, steps=40, h=0.05, tau=(3e6, 0.0, 0.0))
    assert a == pytest.approx(b[::2], rel=1e-12, abs=1e-6)


def test_fmu_failed_mask_input_is_or_ed(slave):
    rows = _run(slave, {"failed_mask": 1}, mask_in=lambda t: 0 if t < 1.0 else 2, steps=20)
    assert np.all(rows[:10, 9] == 1.0) and np.all(rows[10:, 9] == 3.0)
    assert np.all(rows[:, 3] == 0.0) and np.all(rows[10:, 4] == 0.0) and np.any(rows[:10, 4] != 0.0)
    # recovery: the bit cleared, the thruster ramps up again from 0
    rows = _run(slave, {}, mask_in=lambda t: 4 if t < 1.0 else 0, steps=20)
    assert np.all(rows[:10, 5] == 0.0) and rows[10, 5] == 0.0 and rows[15, 5] != 0.0


def test_fmu_refuses_a_mask_that_is_no_mask(slave):
    from fmpy.fmi1 import FMICallException

    s = slave("thrusters", {})
    s.set(failed_mask_in=2.5)
    with pytest.raises(FMICallException):
        s.get("tau_x")


def test_fmu_failed_mask_bounds_are_refused_through_the_master(tmp_path):
    from orchestration.errors import CosimError
    from orchestration.run import run_system

    with pytest.raises(CosimError, match="failed_mask"):
        run_system("pid_svd_nodelay_thrusters", out=tmp_path, stop_time=0.2, plot=False,
                   start={"thrusters.failed_mask": 64})


# ---- through the master --------------------------------------------------------------------------------
def test_failure_at_a_time_through_cosim(tmp_path):
    """orchestration/cosim.py on a system with thrusters: the centre group fails at 20 s (FMU and
    controller told alike); the recorded thrusts 1 and 6 are 0 from 20 s, before they were not,
    and the mask column shows 33 from then on."""
    from orchestration import cosim, results

    out = tmp_path / "run"
    rc = cosim.main(["--system", "pid_svd_thrusters", "--stop-time", "30", "--no-plot", "--out", str(out),
                     "--set", "thrusters.failure_time=20", "--set", "thrusters.failure_mask=33",
                     "--set", "controller.thrust_failure_time=20", "--set", "controller.thrust_failure_mask=33"])
    assert rc in (0, None)
    r = results.read_csv(out / "results.csv") if hasattr(results, "read_csv") else np.genfromtxt(
        out / "results.csv", delimiter=",", names=True)
    t = r["time"]
    before, after = t < 20.0 - 1e-9, t >= 20.0 - 1e-9
    for i in (1, 6):
        assert np.all(r[f"thrusters.thrust_{i}"][after] == 0.0)
        assert np.any(r[f"thrusters.thrust_{i}"][before] != 0.0)
    assert np.all(r["thrusters.failed_mask_out"][after] == 33.0)
    assert np.all(r["thrusters.failed_mask_out"][before] == 0.0)


# ---- Level 1 after a group's failure, checked by hand ----------------------------------------------------
def _load_by_hand(heading_deg, v, p):
    """The mean load [N, N, N m] at the set-point of the environment model, written out: eq. 33-35
    (wind, Isherwood's coefficients at the relative angle), eq. 36-37 dimensional (drift of the
    energy-equivalent regular wave), eq. 40 (current), the sea state interpolated along DNV-ST-0111
    Table 2-1 between the rows of BF 9 (24.4 m/s, Hs 7.4 m, Tp 10.5 s) and BF 10 (28.4 m/s, 9.5 m,
    11.5 s), current 0.75 m/s."""
    from dpcosim import environment

    assert 24.4 <= v <= 28.4
    s = (v - 24.4) / 4.0
    hs, tp, vc = 7.4 + 2.1 * s, 10.5 + 1.0 * s, 0.75
    g = math.radians(heading_deg)
    # wind from the bow at g, ship at rest: q = rho_air V^2 / 2, X = q CX A_T, Y = q CY A_L, N = q CN A_L L
    cx, cy, cn = environment.isherwood_coefficients(g, p)
    q = 0.5 * 1.226 * v * v
    wind = np.array([q * cx * 1480.0, q * cy * 320.0, q * cn * 320.0 * 185.0])
    # drift: a = Hs / (2 sqrt 2), lambda = g Tp^2 / (2 pi), k = lambda / L, chi = g + pi (waves travel to)
    a, lam = hs / (2.0 * math.sqrt(2.0)), 9.81 * tp * tp / (2.0 * math.pi)
    k = lam / 185.0
    Cx = 0.05 - 0.2 * k + 0.75 * k**2 - 0.51 * k**3
    Cy = 0.46 + 6.83 * k - 15.65 * k**2 + 8.44 * k**3
    Cn = -0.11 + 0.68 * k - 0.79 * k**2 + 0.21 * k**3
    qd = 0.5 * 1024.0 * 9.81 * 185.0 * a * a
    chi = g + math.pi
    drift = np.array([qd * Cx * math.cos(chi), qd * Cy * math.sin(chi), qd * 185.0 * Cn * math.sin(chi)])
    # current: q = rho V_c^2 / 2 on A_T = B T, A_S = L T (T = 11 m draft)
    qc = 0.5 * 1024.0 * vc * vc
    current = np.array([-qc * 39.2 * 11.0 * 0.6 * math.cos(g), -qc * 185.0 * 11.0 * 0.8 * math.sin(g),
                        -qc * 39.2 * 11.0 * 185.0 * 0.05 * math.sin(2 * g)])
    return wind + drift + current


def _lp_capacity(need, layout, thrust_factor, sides, inscribed):
    """max lambda such that lambda * need is delivered by the thrusters left, each force inside a
    regular polygon of ``sides`` sides inscribed in (or circumscribed about) its disc of radius
    thrust_factor T_max: an LP (scipy HiGHS), independent of the allocator. Inscribed <= true <=
    circumscribed."""
    from scipy.optimize import linprog

    act = [i for i in range(layout.n) if layout.available[i]]
    B = th.configuration_matrix(layout)[:, [c for i in act for c in (2 * i, 2 * i + 1)]]
    n = 2 * len(act)
    ang = 2 * math.pi * (np.arange(sides) + 0.5) / sides
    A_ub, b_ub = [], []
    for j, i in enumerate(act):
        R = thrust_factor * layout.t_max[i] * (math.cos(math.pi / sides) if inscribed else 1.0)
        for c, s in zip(np.cos(ang), np.sin(ang)):
            row = np.zeros(n + 1)
            row[2 * j], row[2 * j + 1] = c, s
            A_ub.append(row)
            b_ub.append(R)
    A_eq = np.hstack([B, -np.asarray(need)[:, None]])
    cost = np.zeros(n + 1)
    cost[-1] = -1.0
    res = linprog(cost, A_ub=np.array(A_ub), b_ub=np.array(b_ub), A_eq=A_eq, b_eq=np.zeros(3),
                  bounds=[(None, None)] * n + [(0, None)], method="highs")
    assert res.status == 0
    return res.x[-1]


HAND_CASES = [(90.0, "port", 27.00), (30.0, "starboard", 27.95)]


@pytest.mark.parametrize("heading, group, quoted", HAND_CASES)
def test_level1_after_a_group_failure_by_hand(heading, group, quoted):
    """The Level 1 limit of bcfaa_sea after the failure of the group that is worst at the heading:
    at the limiting wind v* the mean load by hand (_load_by_hand), times 1.25, plus the plant's
    constant bias (2e5 N, 2e5 N, 1e7 N m, counted unfactored), is just what the four thrusters left
    at 0.9 T_max can balance: an LP over polygons inside / around their discs brackets the largest
    multiple lambda of that need they deliver, lambda(v*) >= 1 > lambda(v* + 1e-3 m/s).
    Quoted (docs/thrusters.md): v* = 27.00 m/s at 90 deg (port), 27.95 m/s at 30 deg (starboard)."""
    from orchestration import system as system_mod
    from orchestration.analysis import capability as cap, failure

    sysdef = system_mod.load("bcfaa_sea")
    params = cap.environment_params(sysdef)
    layout, scale, bias = failure.system_layout(sysdef)
    assert failure.worst_group(heading, params, layout, scale, cap.LEVEL1, bias) == group
    v, bf = cap.quasi_static_limit(heading, params, layout.after(group), scale, cap.LEVEL1, bias)
    assert v == pytest.approx(quoted, abs=0.01) and bf == 9
    load = _load_by_hand(heading, v, params)
    assert load == pytest.approx(cap.mean_load(heading, v, params), rel=1e-9, abs=1e-3)
    bias = np.array([2e5, 2e5, 1e7])
    need = -(1.25 * load + bias)
    lam_in = _lp_capacity(need, layout.after(group), 0.9, 720, inscribed=True)
    lam_out = _lp_capacity(need, layout.after(group), 0.9, 720, inscribed=False)
    assert lam_in <= lam_out
    assert lam_out >= 1.0 - 1e-6                                  # v* holds
    assert lam_in == pytest.approx(1.0, abs=2e-3)                 # ... and just
    hi = -(1.25 * _load_by_hand(heading, v + 1e-3, params) + bias)
    assert _lp_capacity(hi, layout.after(group), 0.9, 720, inscribed=True) < 1.0 + 1e-6
    # the intact ship holds there with a margin (the failure is what limits)
    assert _lp_capacity(need, layout, 0.9, 720, inscribed=True) > 1.05


def test_level1_limits_per_case():
    from orchestration import system as system_mod
    from orchestration.analysis import failure

    rows = failure.level1_rows([90.0], system_mod.load("bcfaa_sea"))
    r = rows[0]
    assert set(k for k in r if k.endswith("_wind")) == {f"l1_{c}_wind" for c in th.DRILLSHIP.failure_cases}
    groups = [r[f"l1_{g}_wind"] for g in th.DRILLSHIP.redundancy_groups]
    assert r["l1_worst_wind"] == min(groups) < r["l1_intact_wind"]
    assert r["worst_group"] in th.DRILLSHIP.redundancy_groups


# ---- the failure transient ------------------------------------------------------------------------------
def test_excursion_figures_of_a_made_up_record():
    """excursions() on a record whose answer is known: the ship 1 m off until 10 s, then a 3 m
    peak at 14 s and 2 m at 25 s; heading 2 deg, then -4 deg (and 359 deg = -1 deg wraps)."""
    from orchestration.analysis import failure

    t = np.round(np.arange(0.0, 30.01, 0.5), 9)
    x = np.where(t < 10, 1.0, 1.5)
    x[t == 14.0], x[t == 25.0] = 3.0, 2.0
    y = np.zeros_like(t)
    psi = np.radians(np.where(t < 10, 2.0, 359.0))
    psi[t == 20.0] = np.radians(-4.0)
    sat = (t >= 12) & (t < 14.5)
    rec = np.rec.fromarrays([t, x, y, psi, sat.astype(float)],
                            names="time,vessel.x,vessel.y,vessel.psi,thrusters.saturated")
    e = failure.excursions(rec, t_settle=2.0, t_fail=10.0, window_s=10.0)
    assert e["max_pos_before_m"] == 1.0 and e["pos_at_fail_m"] == 1.5
    assert e["max_pos_after_m"] == 3.0 and e["t_max_pos_after_s"] == 4.0
    assert e["max_pos_window_m"] == 3.0
    assert e["max_heading_before_deg"] == pytest.approx(2.0) and e["max_heading_after_deg"] == pytest.approx(4.0)
    assert e["saturated_after_s"] == pytest.approx(2.5)
    assert failure.excursions(rec, 2.0, 15.0, 5.0)["max_pos_window_m"] == 1.5     # 14 s is before


def test_failure_start_values_and_groups():
    from orchestration.analysis import failure

    assert failure.failure_start(th.DRILLSHIP, "centre", 42.0) == {
        "thrusters.failure_time": 42.0, "thrusters.failure_mask": 33,
        "controller.thrust_failure_time": 42.0, "controller.thrust_failure_mask": 33}
    with pytest.raises(ValueError, match="group 'aft'"):
        failure.transient("pid_sea", 30.0, group="aft")
    assert failure.post_failure_start(th.DRILLSHIP, "intact") == {}
    assert failure.post_failure_start(th.DRILLSHIP, "port") == {"thrusters.failed_mask": 10,
                                                                "controller.thrust_failed_mask": 10}
    with pytest.raises(ValueError, match="'worst' is the envelope"):
        failure.post_failure_start(th.DRILLSHIP, "worst")


def test_transient_on_a_short_run(tmp_path):
    """pid_sea for 24 s, the centre group failing at 16 s: the thrusters 1 and 6 give nothing
    from then on; the figures are those of the recorded run."""
    from orchestration import results
    from orchestration.analysis import failure

    r = failure.transient("pid_sea", 30.0, beaufort=6, t_fail=16.0, group="centre", after_s=8.0,
                          t_settle=4.0, out=tmp_path)
    res = results.read_csv(tmp_path / "results.csv")
    after = res["time"] >= 16.0 - 1e-9
    assert np.all(res["thrusters.thrust_1"][after] == 0) and np.all(res["thrusters.thrust_6"][after] == 0)
    assert np.any(res["thrusters.thrust_1"][~after] != 0)
    assert r.failed_mask == 33 and r.group == "centre" and res["time"][-1] == pytest.approx(24.0)
    d = np.hypot(res["vessel.x"], res["vessel.y"])
    assert r.max_pos_after_m == pytest.approx(d[after].max())


def test_excess_over_the_intact_run():
    from orchestration.analysis import failure

    t = np.arange(0.0, 10.01, 1.0)
    base = np.rec.fromarrays([t, np.ones_like(t), np.zeros_like(t)], names="time,vessel.x,vessel.y")
    x = np.ones_like(t)
    x[3], x[7] = 4.0, 2.5                       # 3 m extra at 3 s is before the failure at 5 s
    res = np.rec.fromarrays([t, x, np.zeros_like(t)], names="time,vessel.x,vessel.y")
    assert failure.excess_over_baseline(res, base, 5.0) == (1.5, 2.0)


def test_post_failure_run_through_the_master(tmp_path):
    """bcfaa_svd_nodelay_thrusters (BCFAA asks for ~1e8 N, far beyond any capability) in the
    post-failure state of the port group from t0: thrusters 2 and 4 give nothing the whole run, and
    the controller, told the same mask, saturates its command to the capability of the four left
    (its surge command within their 3.13 MN, beyond which the intact six would go, up to 4.71 MN)."""
    from orchestration.analysis import failure
    from orchestration.run import run_system

    start = failure.post_failure_start(th.DRILLSHIP, "port")
    r = run_system("bcfaa_svd_nodelay_thrusters", out=tmp_path, stop_time=20.0, plot=False, start=start)
    res = r.results
    assert np.all(res["thrusters.thrust_2"] == 0.0) and np.all(res["thrusters.thrust_4"] == 0.0)
    assert np.all(res["thrusters.failed_mask_out"] == 10.0)
    reduced = th.axis_capacity(th.Allocator(th.DRILLSHIP.after("port")))
    intact = th.axis_capacity(th.Allocator())
    assert reduced[0] == pytest.approx(3.133e6, rel=1e-3) and intact[0] == pytest.approx(4.712e6, rel=1e-3)
    assert np.abs(res["controller.tau_x"]).max() <= reduced[0] * 1.0001
    assert np.abs(res["controller.tau_x"]).max() > 0.5 * reduced[0]      # it does push against them
    assert np.all(res["thrusters.tau_max_x"] == pytest.approx(reduced[0]))


def test_the_lowest_group_wins_and_a_tie_goes_to_the_first_in_order():
    """Hand-made limits: the lowest value wins; on a tie the first group in the mapping's order (a
    layout's order) is the worst case, not the last; the words 'intact' and 'worst' are no groups."""
    assert th.lowest_group({"intact": 1.0, "port": 5.0, "centre": 5.0, "starboard": 6.0, "worst": 0.0}) == "port"
    assert th.lowest_group({"starboard": 5.0, "port": 5.0}) == "starboard"
    assert th.lowest_group({"port": 7.0, "centre": 6.5, "starboard": 6.5}) == "centre"
    assert th.lowest_group({"intact": 3.0}) is None


def test_after_names_what_is_wrong_with_a_failure_case():
    """Layout.after refuses what is no single failure, saying which: an unknown name lists the
    cases; 'worst' adds that it is the envelope over the groups (and only 'worst' says so); a group
    that takes every thruster leaves no post-failure capability."""
    from dataclasses import replace

    cases = list(th.DRILLSHIP.failure_cases)
    with pytest.raises(ValueError) as err:
        th.DRILLSHIP.after("bow")
    assert str(err.value) == f"failure case 'bow': not one of {cases!r}"
    with pytest.raises(ValueError) as err:
        th.DRILLSHIP.after("worst")
    assert str(err.value) == (f"failure case 'worst': not one of {cases!r}"
                              " ('worst' is the envelope over the groups: take each group)")
    everything = replace(th.DRILLSHIP, groups=(("all", (0, 1, 2, 3, 4, 5)),))
    with pytest.raises(ValueError) as err:
        everything.after("all")
    assert str(err.value) == "failure case 'all' takes every thruster: no post-failure capability"
