"""Thrusters (issue 12): layout, constrained allocation against scipy, dynamics, anti-windup, FMU.

Independent truths: the DNV-ST-0111 formula and the IMCA rule of thumb computed by hand; scipy's
SLSQP on the same allocation problem; closed forms of a first-order lag and of a rate limiter; the
vessel run with and without a pass-through thrusters FMU.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from dpcosim import bcfaa, pid, thrusters as th

RNG = np.random.default_rng(12)


@pytest.fixture(scope="module")
def alloc():
    return th.Allocator()


# ---- layout ------------------------------------------------------------------------------------------
def test_nominal_thrust_by_hand_and_imca():
    # 1200 * (4.0 m * 4500 kW * 0.93)^(2/3) = 1200 * 16740^(2/3)
    assert th.nominal_thrust(4.0, 4500.0) == pytest.approx(1200.0 * 16740.0 ** (2.0 / 3.0), rel=1e-15)
    assert th.DRILLSHIP.t_max == pytest.approx(np.full(6, 785268.57), rel=1e-8)
    # IMCA rule of thumb for azimuths, 0.174 kN/kW ahead: 783 kN, within 0.5 %
    assert th.DRILLSHIP.t_max[0] == pytest.approx(0.174e3 * 4500.0, rel=5e-3)


def test_configuration_matrix_moments():
    B = th.configuration_matrix(th.DRILLSHIP)
    # a 1 N sway force at the bow centre thruster (x = 72 m) turns the bow to starboard: N = +72 N m
    assert B[:, 1] == pytest.approx([0.0, 1.0, 72.0])
    # a 1 N surge force at the stern starboard thruster (y = +11 m): N = -11 N m
    assert B[:, 8] == pytest.approx([1.0, 0.0, -11.0])


def test_axis_capacity(alloc):
    cap = th.axis_capacity(alloc)
    # surge: all six thrusters ahead, the layout is symmetric about the centreline (no moment)
    assert cap[0] == pytest.approx(6 * th.DRILLSHIP.t_max[0], rel=1e-5)
    # sway and yaw: below the sum of the thrusters (the moment / force must be balanced)
    assert 0.9 * cap[0] < cap[1] < cap[0]
    assert cap[2] < 6 * th.DRILLSHIP.t_max[0] * 78.0


# ---- allocation ---------------------------------------------------------------------------------------
def _matrix(al):
    """The allocation problem's A = W B diag(T_max) (normalised thrusts g_i = F_i / T_max,i), built
    from the module docstring: W = diag(1, 1, 1 / l_N) / T_ref, T_ref the mean maximum thrust of the
    layout; B by hand from the thruster positions (X = Fx, Y = Fy, N = x Fy - y Fx)."""
    pos = al.layout.positions
    t_ref = np.mean(al.layout.t_max)
    B = np.zeros((3, 2 * len(pos)))
    for i, (x, y) in enumerate(pos):
        B[:, 2 * i], B[:, 2 * i + 1] = (1.0, 0.0, -y), (0.0, 1.0, x)
    W = np.diag([1.0, 1.0, 1.0 / al.layout.moment_arm]) / t_ref
    return W @ B @ np.diag(np.repeat(al.t_max, 2))


def _scipy_least_error(alloc, tau):
    """min |W (B f - tau)|^2 subject to |F_i| <= T_max,i with scipy's SLSQP (normalised)."""
    from scipy.optimize import minimize

    A, t = _matrix(alloc), alloc._S * np.asarray(tau, dtype=float)
    cons = [{"type": "ineq", "fun": lambda g: 1.0 - np.sum(g.reshape(-1, 2) ** 2, axis=1),
             "jac": lambda g: -2.0 * np.kron(np.eye(6), np.ones((1, 2))) * g[None, :]}]
    best = None
    for g0 in (np.zeros(12), alloc._Apinv @ t / max(1.0, np.abs(alloc._Apinv @ t).max())):
        res = minimize(lambda g: np.sum((A @ g - t) ** 2), g0, jac=lambda g: 2 * A.T @ (A @ g - t),
                       constraints=cons, method="SLSQP", options={"ftol": 1e-16, "maxiter": 2000})
        g = res.x / max(1.0, np.hypot(*res.x.reshape(-1, 2).T).max())     # into the discs
        err = np.linalg.norm(A @ g - t)
        if best is None or err < best[0]:
            best = (err, g)
    return best


def test_allocation_matches_scipy_on_random_commands(alloc):
    """Force error within 1e-6 (in units of T_ref, N m / l_N for the moment) of scipy's optimum,
    every thruster within its disc, on 60 random commands from well inside to far outside the
    capability."""
    worst = 0.0
    for k in range(60):
        tau = RNG.normal(size=3) * np.array([2e6, 2e6, 1.5e8]) * (0.5 + 3.0 * k / 60)
        a = alloc.allocate(tau)
        err = np.linalg.norm(alloc._S * (a.tau - tau))
        ref, _ = _scipy_least_error(alloc, tau)
        worst = max(worst, err - ref)
        assert err <= ref + 1e-6, (tau, err, ref)
        T = np.hypot(a.f[0::2], a.f[1::2])
        assert np.all(T <= alloc.t_max * (1 + 1e-12))
        assert a.tau == pytest.approx(alloc.B @ a.f, rel=1e-12, abs=1e-6)
    print(f"largest force error above scipy's optimum: {worst:.2e}")


def test_feasible_command_is_met_exactly_with_least_thrust(alloc):
    from scipy.optimize import minimize

    tau = np.array([1.5e6, -1.0e6, 4.0e7])
    a = alloc.allocate(tau)
    assert a.feasible and a.iterations == 0
    assert a.tau == pytest.approx(tau, rel=1e-12)
    assert alloc.B @ a.f == pytest.approx(tau, rel=1e-9)
    # least sum of squared normalised thrusts among the exact solutions (scipy, equality constraint)
    D = alloc._D
    res = minimize(lambda f: np.sum((f / D) ** 2), np.zeros(12), method="SLSQP",
                   constraints=[{"type": "eq", "fun": lambda f: (alloc.B @ f - tau) / 1e6}],
                   options={"ftol": 1e-14, "maxiter": 500})
    assert np.sum((a.f / D) ** 2) <= np.sum((res.x / D) ** 2) + 1e-9


def test_feasible_command_beyond_the_least_norm_solution(alloc):
    """A command inside the capability whose least-norm allocation exceeds a thruster's limit is
    still met (the Newton path), within the mu-induced error."""
    cap = th.axis_capacity(alloc)
    tau = np.array([0.0, 0.995 * cap[1], 0.0])
    g = alloc._Apinv @ (alloc._S * tau)
    assert np.hypot(*g.reshape(-1, 2).T).max() > 1.0         # the fast path does not apply
    a = alloc.allocate(tau)
    assert a.feasible and a.iterations > 0
    assert np.linalg.norm(alloc._S * (a.tau - tau)) < 1e-6


def test_infeasible_command_gets_the_least_error_force(alloc):
    """Far outside the capability: all six at full thrust, the force error is scipy's optimum, and
    the result is not a per-axis clip."""
    tau = np.array([1.5e8, 1.2e8, -3e9])                      # the unlimited BCFAA's first command
    a = alloc.allocate(tau)
    assert not a.feasible
    T = np.hypot(a.f[0::2], a.f[1::2])
    assert T == pytest.approx(alloc.t_max, rel=1e-9)
    err = np.linalg.norm(alloc._S * (a.tau - tau))
    ref, _ = _scipy_least_error(alloc, tau)
    assert err == pytest.approx(ref, abs=1e-6)
    clipped = np.clip(tau, -th.axis_capacity(alloc), th.axis_capacity(alloc))
    assert not np.allclose(a.tau, clipped, rtol=1e-3)
    # the delivered force cannot be improved in any direction: saturate() is a projection
    assert alloc.saturate(a.tau) == pytest.approx(a.tau, rel=1e-6)


#: infeasible commands on which Newton at mu = 1e-8 cycles (it raised before the continuation): the
#: one that crashed a co-simulation run, and two of the constructed ones below (seed 1, 6000 drawn)
CYCLING = [np.array([160161.20619808, 3971887.48524048, -75150127.06684792]),
           np.array([-5.80404686e+02, -3.41721391e+06, -9.64303549e+07]),
           np.array([-2.90764270e+03, 3.71885985e+06, -1.29957855e+08])]


def _check_against_scipy(alloc, tau, a):
    err = np.linalg.norm(alloc._S * (a.tau - tau))
    ref, _ = _scipy_least_error(alloc, tau)
    assert err <= ref + 1e-6, (tau, err, ref)
    assert np.all(np.hypot(a.f[0::2], a.f[1::2]) <= alloc.t_max * (1 + 1e-12))
    assert a.tau == pytest.approx(alloc.B @ a.f, rel=1e-12, abs=1e-6)
    return err - ref


@pytest.mark.parametrize("tau", CYCLING, ids=["crash", "built1", "built2"])
def test_commands_where_newton_cycles_are_allocated(alloc, tau):
    """Newton at mu fails on these (so the test goes through the continuation); the allocation is
    scipy's optimum to 1e-6, inside the discs, in a bounded number of iterations."""
    t = alloc._S * tau
    assert not alloc._newton(t, alloc._mu)[2]               # the direct Newton does not converge
    a = alloc.allocate(tau)
    assert a.converged and not a.feasible
    assert a.iterations <= 100 + 150                          # 100 failed + the continuation's
    _check_against_scipy(alloc, tau, a)


def _constructed(alloc, rng, log_r=(-5.0, 1.5)):
    """A command with a known allocation, of the kind on which Newton cycles: pick thruster j below
    its limit (g_j in the disc) and a dual w = s n + A_j (A_j^T A_j)^-1 g_j, n spanning the null
    space of A_j^T, |w| = r / mu (r: the force error, 10^log_r T_ref); the others get
    g_i = v_i / |v_i| (at full thrust, v_i = A_i^T w) and t = A g + mu w. These are the optimality
    conditions of the allocation problem (class docstring of Allocator), so g is its solution."""
    A, mu = _matrix(alloc), alloc._mu
    j = rng.integers(6)
    Aj = A[:, 2 * j:2 * j + 2]
    n = np.linalg.svd(Aj.T)[2][-1]
    gj = rng.normal(size=2)
    gj *= rng.uniform(0.0, 0.999) / np.linalg.norm(gj)
    w = n * 10 ** rng.uniform(*log_r) / mu * rng.choice([-1, 1]) + Aj @ np.linalg.solve(Aj.T @ Aj, gj)
    v = (A.T @ w).reshape(-1, 2)
    g = (v / np.maximum(1.0, np.hypot(*v.T))[:, None]).ravel()
    return (A @ g + mu * w) / alloc._S, g


def test_constructed_worst_cases_give_the_known_allocation(alloc):
    """1000 commands whose nearest feasible force leaves one thruster below its limit (the
    structure of the cycling commands): the force error equals the known optimum's to 1e-6 and
    every allocation converged; iterations bounded."""
    rng = np.random.default_rng(3)
    worst, iters = 0.0, []
    for _ in range(1000):
        tau, g = _constructed(alloc, rng)
        a = alloc.allocate(tau)
        assert a.converged
        exact = np.linalg.norm(_matrix(alloc) @ g - alloc._S * tau)
        err = np.linalg.norm(alloc._S * (a.tau - tau))
        assert abs(err - exact) <= 1e-6, (tau, err, exact)
        assert np.all(np.hypot(a.f[0::2], a.f[1::2]) <= alloc.t_max * (1 + 1e-12))
        worst = max(worst, abs(err - exact))
        iters.append(a.iterations)
    print(f"constructed: largest |error - known optimum| {worst:.1e}, iterations max {max(iters)}")
    assert max(iters) <= 250


def test_adversarial_commands_match_scipy(alloc):
    """300 commands against scipy (SLSQP, same problem): infeasible ones dominated by one axis (a
    large yaw moment with small surge and sway, and so on), commands just outside the capability
    in random directions (most thrusters saturate) and constructed worst cases with a force error of
    1e-3 to 30 T_ref. (Closer to the boundary the problem solved, with its mu term, trades up to
    ~mu / error of force error for thrust by design: 1.06e-5 against scipy's 7.3e-6 at 7e-6 T_ref
    outside; those are held to the known optimum of that problem in the test above.)"""
    rng = np.random.default_rng(4)
    cap = th.axis_capacity(alloc)
    worst = 0.0
    for k in range(300):
        kind = k % 3
        if kind == 0:
            tau = rng.normal(size=3) * cap * rng.uniform(0.001, 0.1)
            axis = k // 3 % 3
            tau[axis] = cap[axis] * rng.uniform(1.0, 30.0) * rng.choice([-1, 1])
        elif kind == 1:
            d = rng.normal(size=3)
            tau = d / np.linalg.norm(d / cap) * rng.uniform(1.0, 1.3)
        else:
            tau, _ = _constructed(alloc, rng, (-3.0, 1.5))
        a = alloc.allocate(tau)
        assert a.converged and a.iterations <= 250
        worst = max(worst, _check_against_scipy(alloc, tau, a))
    print(f"adversarial: largest force error above scipy's optimum: {worst:.2e}")


def test_continuation_agrees_with_newton_where_newton_converges(alloc):
    """The fallback alone (continuation from mu = 1e-2) gives the direct Newton's force error, to
    1e-6, where that converges: the random commands beyond the fast path among 600 drawn."""
    rng = np.random.default_rng(5)
    n, worst = 0, 0.0
    for _ in range(600):
        t = alloc._S * rng.normal(size=3) * np.array([5e6, 5e6, 3e8])
        if np.hypot(*(alloc._Apinv @ t).reshape(-1, 2).T).max() <= 1.0:
            continue
        g, _, ok, _ = alloc._newton(t, alloc._mu)
        gc, _, okc = alloc._continuation(t, 0)
        assert ok and okc
        # the force errors agree to the test bar; the share of a thruster below its limit, far
        # outside (|w| ~ error / mu ~ 1e8), is fixed by either path only to the dual tolerance:
        # 7.8e-4 apart at [2.5e6, 4.0e6, -6.0e8], 6 T_ref outside, errors 7e-8 apart
        err, errc = (np.linalg.norm(_matrix(alloc) @ x.ravel() - t) for x in (g, gc))
        assert abs(errc - err) < 1e-6
        assert np.abs(gc - g).max() < 1e-2
        worst = max(worst, abs(errc - err))
        n += 1
    print(f"continuation against Newton on {n} commands: force errors at most {worst:.1e} apart")
    assert n > 200


def test_allocation_never_raises_when_newton_runs_out(alloc, monkeypatch):
    """With every Newton run cut to 2 iterations (the continuation cannot finish either) the
    allocation still returns, flagged not converged, every thruster inside its disc."""
    al = th.Allocator()
    newton = al._newton
    monkeypatch.setattr(al, "_newton", lambda t, mu, w=None: newton(t, mu, w, max_iter=2))
    a = al.allocate(CYCLING[0])
    assert not a.converged
    assert np.all(np.hypot(a.f[0::2], a.f[1::2]) <= al.t_max * (1 + 1e-12))


def test_delivered_never_exceeds_capability_per_axis(alloc):
    cap = th.axis_capacity(alloc)
    t_sum = alloc.t_max.sum()
    for _ in range(200):
        tau = RNG.normal(size=3) * np.array([1e7, 1e7, 1e9])
        a = alloc.allocate(tau)
        assert abs(a.tau[0]) <= t_sum * (1 + 1e-12) and abs(a.tau[1]) <= t_sum * (1 + 1e-12)
        assert abs(a.tau[2]) <= np.sum(alloc.t_max * np.hypot(*th.DRILLSHIP.positions.T)) * (1 + 1e-12)
        # in the feasible set: allocating the achieved force again meets it (a point on the
        # boundary only to O(sqrt(mu)): the power term keeps the thrusts a hair inside their discs)
        again = alloc.allocate(a.tau)
        assert np.linalg.norm(alloc._S * (again.tau - a.tau)) < 1e-4
    for axis in range(3):  # the pure-axis capacity is met, 0.1 % more is not (other components 0)
        e = np.zeros(3)
        e[axis] = cap[axis]
        assert alloc.allocate(e).feasible
        e[axis] = 1.001 * cap[axis]
        assert not alloc.allocate(e).feasible


def test_unlimited_allocator_is_the_least_norm_solution():
    al = th.Allocator(capacity_scale=math.inf)
    tau = np.array([1.5e8, 1.2e8, -3e9])
    a = al.allocate(tau)
    assert a.feasible and np.array_equal(a.tau, tau)
    assert al.B @ a.f == pytest.approx(tau, rel=1e-12)


def test_bad_capacity_scale_is_refused():
    with pytest.raises(ValueError, match="capacity_scale"):
        th.Allocator(capacity_scale=0.0)


# ---- dynamics ------------------------------------------------------------------------------------------
def test_set_points_turn_at_most_90_degrees():
    f = np.array([-1.0, 0.0] + [0.0, 1.0] * 5)
    T, a = th.set_points(f, np.zeros(6))
    assert T[0] == -1.0 and a[0] == 0.0                       # astern instead of a 180 deg turn
    assert np.all(np.abs(a[1:] - math.pi / 2) < 1e-15) and np.all(T[1:] == 1.0)
    T, a = th.set_points(np.zeros(12), np.full(6, 0.3))
    assert np.all(T == 0.0) and np.all(a == 0.3)              # no force: keep the azimuth


def test_first_order_lag_closed_form():
    dyn = th.Dynamics(t_lag=2.0, thrust_rate=math.inf, azimuth_rate=math.inf)
    tmax = np.full(6, 1e6)
    T, a = np.zeros(6), np.zeros(6)
    ref = np.full(6, 5e5)
    for _ in range(10):
        T, a = th.advance(T, a, ref, a, tmax, dyn, 0.1)
    assert T == pytest.approx(5e5 * (1 - math.exp(-1.0 / 2.0)), rel=1e-12)


def test_rate_limits_closed_form():
    dyn = th.Dynamics(t_lag=0.0, thrust_rate=0.1, azimuth_rate=0.2)
    tmax = np.full(6, 1e6)
    T, a = th.advance(np.zeros(6), np.zeros(6), np.full(6, 1e6), np.full(6, 1.0), tmax, dyn, 3.0)
    assert T == pytest.approx(np.full(6, 3e5), rel=1e-12)      # 0.1 T_max/s for 3 s
    assert a == pytest.approx(np.full(6, 0.6), rel=1e-12)      # 0.2 rad/s for 3 s
    T, a = th.advance(T, a, np.full(6, 1e6), np.full(6, 1.0), tmax, dyn, 30.0)
    assert np.all(T == 1e6) and np.all(a == 1.0)               # reached, no overshoot


def test_lag_with_rate_limit_ramps_then_decays():
    dyn = th.Dynamics(t_lag=1.0, thrust_rate=0.1, azimuth_rate=math.inf)
    tmax = np.full(6, 1e6)
    # |e| = 1e6 > R t_lag = 1e5: ramp at 1e5 N/s for 9 s, then exponential from |e| = 1e5 for 1 s
    T, _ = th.advance(np.zeros(6), np.zeros(6), np.full(6, 1e6), np.zeros(6), tmax, dyn, 10.0)
    assert T == pytest.approx(1e6 - 1e5 * math.exp(-1.0), rel=1e-12)
    # the same with many small steps (the step-size independence of the exact solution)
    T2, a2 = np.zeros(6), np.zeros(6)
    for _ in range(100):
        T2, a2 = th.advance(T2, a2, np.full(6, 1e6), np.zeros(6), tmax, dyn, 0.1)
    assert T2 == pytest.approx(T, rel=1e-12)


def test_delivered_force_of_thruster_states():
    T = np.array([1.0, 0, 0, 0, 0, 0])
    assert th.delivered(T, np.full(6, math.pi / 2), th.DRILLSHIP) == pytest.approx([0.0, 1.0, 72.0], abs=1e-12)


def test_saturated_flag(alloc):
    tau = np.array([1.5e8, 1.2e8, -3e9])
    assert alloc.saturated(alloc.allocate(tau))                       # infeasible
    on_boundary = alloc.allocate(alloc.saturate(tau))                 # what a limited controller sends
    assert alloc.saturated(on_boundary)
    assert not alloc.saturated(alloc.allocate(np.array([1e6, 1e6, 1e7])))


def test_power_is_installed_power_at_full_thrust(alloc):
    P = alloc.power(np.concatenate((th.DRILLSHIP.t_max[:3], -th.DRILLSHIP.t_max[3:] / 4)))
    assert P[:3] == pytest.approx(4.5e6, rel=1e-12)
    assert P[3:] == pytest.approx(4.5e6 / 8, rel=1e-12)       # (1/4)^1.5


# ---- anti-windup ---------------------------------------------------------------------------------------
def test_bcfaa_antiwindup_freezes_only_the_winding_channels():
    # surge saturated high, z2 < 0 (eq. 30 would raise the surge command further): frozen;
    # sway saturated high with z2 > 0 (adaptation lowers it): adapts; yaw unsaturated: adapts
    z2 = (-1.0, 0.5, -0.2)
    out = bcfaa.antiwindup_z2(z2, [5e7, 5e7, 1e6], [4e6, 4e6, 1e6])
    assert out == (0.0, 0.5, -0.2)
    assert bcfaa.antiwindup_z2(z2, [1, 2, 3], [1, 2, 3]) == z2


def test_theta_does_not_drift_while_saturated():
    """The uncompensated BCFAA law held at the paper's initial offset with the command saturated:
    without anti-windup theta grows every step, with it theta stays at 0."""
    p = bcfaa.BCFAAParams()
    al = th.Allocator()
    eta, nu = np.array([-10.0, -5.0, math.radians(-10)]), np.zeros(3)
    theta_free, theta_aw = bcfaa.initial_theta(p), bcfaa.initial_theta(p)
    xi = p.basis.xi(np.concatenate((eta, nu)))
    for _ in range(50):
        raw = bcfaa.control(eta, nu, theta_aw, np.zeros(3), p, xi=xi)
        sat = al.saturate(raw)
        assert not np.allclose(raw, sat)
        z2 = bcfaa.z2_of(eta, nu, p)
        bcfaa.theta_step_inplace(theta_free, xi, p, z2, 0.1)
        bcfaa.theta_step_inplace(theta_aw, xi, p, bcfaa.antiwindup_z2(z2, raw, sat), 0.1)
    assert np.abs(theta_free).max() > 1e3
    assert np.abs(theta_aw[:, :2]).max() == 0.0               # surge and sway (saturated) frozen


def test_pid_antiwindup_conditional_integration():
    p = pid.PIDParams()
    old = np.zeros(3)
    eta = np.array([-10.0, -5.0, 0.0])
    new = pid.integral_step(old, eta, p, 0.1)                  # e < 0: the integral goes negative
    raw = pid.control(eta, np.zeros(3), new, np.zeros(3), p)   # tau = -KP e ... > 0 in x and y
    sat = raw * np.array([0.1, 0.1, 1.0])                      # saturated in X and Y only
    out = pid.antiwindup(new, old, 0.0, raw, sat, p)
    assert out[0] == 0.0 and out[1] == 0.0                     # no integration further into the limit
    assert out[2] == new[2]
    # unwinding (the increment lowers the excess) is allowed
    assert np.array_equal(pid.antiwindup(-new, old, 0.0, raw, sat, p), -new)
    # no saturation: the plain integral
    assert np.array_equal(pid.antiwindup(new, old, 0.0, raw, raw, p), new)


# ---- the FMU through FMI -------------------------------------------------------------------------------
def _run_thrusters(slave, commands, start=None, h=0.1):
    s = slave("thrusters", start or {})
    rows = []
    for k, tau in enumerate(commands):
        s.set(tau_c_x=tau[0], tau_c_y=tau[1], tau_c_n=tau[2])
        rows.append(s.get("tau_x", "tau_y", "tau_n", *[f"thrust_{i}" for i in range(1, 7)],
                          *[f"azimuth_{i}" for i in range(1, 7)], "power", "saturated"))
        s.step(k * h, h)
    return np.array(rows)


def test_fmu_passthrough_is_bit_exact(slave):
    cmds = RNG.normal(size=(20, 3)) * np.array([1e8, 1e8, 1e10])
    rows = _run_thrusters(slave, cmds, {"limits": 0})
    assert np.array_equal(rows[:, :3], cmds)


def test_fmu_follows_the_pure_model(slave):
    """Through FMI the FMU gives what dpcosim.thrusters gives, step by step (allocation, set-points,
    lag and rate limits), and never more than its capability per thruster."""
    cmds = np.vstack([np.tile([8e6, 3e6, 2e8], (30, 1)), np.tile([-1e6, 2e6, -5e7], (30, 1))])
    rows = _run_thrusters(slave, cmds)
    al, dyn = th.Allocator(), th.Dynamics()
    T, a = np.zeros(6), np.zeros(6)
    for k, tau in enumerate(cmds):
        alloc = al.allocate(tau)
        T_ref, a_ref = th.set_points(alloc.f, a)
        assert rows[k, :3] == pytest.approx(th.delivered(T, a, th.DRILLSHIP), rel=1e-12, abs=1e-6)
        assert rows[k, 3:9] == pytest.approx(T, rel=1e-12, abs=1e-9)
        assert rows[k, -1] == (1.0 if al.saturated(alloc) else 0.0)
        T, a = th.advance(T, a, T_ref, a_ref, al.t_max, dyn, 0.1)
    assert np.all(np.abs(rows[:, 3:9]) <= th.DRILLSHIP.t_max * (1 + 1e-12))
    assert rows[0, -1] == 1.0 and rows[-1, -1] == 0.0


def test_fmu_refuses_bad_parameters(tmp_path):
    """Through the master: the error names the parameter and the value."""
    from orchestration.errors import CosimError
    from orchestration.run import run_system

    with pytest.raises(CosimError, match="layout = 'tanker'"):
        run_system("pid_svd_nodelay_thrusters", out=tmp_path, stop_time=0.2, plot=False,
                   start={"thrusters.layout": "tanker"})


# ---- systems -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["bcfaa_svd", "pid_sf_nodelay"])
def test_unlimited_thrusters_reproduce_the_system_bit_for_bit(tmp_path, name):
    """<name>_thrusters with limits off (pass-through, controller unlimited) gives <name>'s
    results.csv bit for bit on every common column (60 s here; the 600 s comparison of bcfaa_svd
    is in docs/thrusters.md)."""
    from orchestration.run import run_system

    a = run_system(name, out=tmp_path / "a", stop_time=60.0, plot=False).results
    b = run_system(f"{name}_thrusters", out=tmp_path / "b", stop_time=60.0, plot=False,
                   start={"thrusters.limits": 0, "controller.thrust_limits": 0}).results
    common = [c for c in a.dtype.names if c in b.dtype.names]
    assert len(common) == len(a.dtype.names)                 # vessel.tau_* are recorded in both
    for c in common:
        assert np.array_equal(a[c].view(np.int64), b[c].view(np.int64)), c


def test_limited_run_respects_capability(tmp_path):
    """bcfaa_svd_nodelay_thrusters (BCFAA asks for ~1e8 N): every thruster within its maximum
    thrust at every point, the delivered force within the layout's sums, time saturated > 0."""
    from orchestration.run import run_system

    r = run_system("bcfaa_svd_nodelay_thrusters", out=tmp_path, stop_time=60.0, plot=False)
    res, t_max = r.results, th.DRILLSHIP.t_max
    for i in range(1, 7):
        assert np.abs(res[f"thrusters.thrust_{i}"]).max() <= t_max[i - 1] * (1 + 1e-12)
    assert np.abs(res["controller.tau_x"]).max() <= th.axis_capacity(th.Allocator())[0] * 1.0001
    assert np.abs(res["vessel.tau_x"]).max() <= t_max.sum() * (1 + 1e-12)
    assert r.metrics["thrusters"]["time_saturated_s"] > 0
    assert r.metrics["thrusters"]["energy_J"] > 0


def _variant(tmp_path, name, base, delay, start):
    """A system file extending ``base`` with the thrust delay ``delay`` [s] and start values."""
    lines = [f'extends = ["{(Path(__file__).resolve().parent.parent / "systems" / base).as_posix()}"]',
             f'description = "test variant {name}"', "[connections.thrust]", f"delay = [{delay}, {delay}, {delay}]"]
    for comp, values in start.items():
        lines.append(f"[components.{comp}.start]")
        lines += [f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"' for k, v in values.items()]
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_compensation_is_exact_under_saturation_with_known_limits(tmp_path):
    """Independent truth: with equal delays T on all channels, the nominal vessel in calm water and
    thrusters without dynamics, the compensated PID whose command history holds the saturated
    command (known limits) is the undelayed loop shifted by T. The capacity is halved so that the
    thrusters saturate for tens of seconds. Without known limits (the history holds the raw
    command) the same comparison is off by metres."""
    from orchestration.run import run_system

    T, stop = 10.0, 150.0
    common = {"environment": {"disturbance": "none"},
              "vessel": {"mass_scale": 1.0, "damping_scale": 1.0, "d_quad_x": 0.0, "d_quad_y": 0.0,
                         "d_quad_n": 0.0, "bias_x": 0.0, "bias_y": 0.0, "bias_n": 0.0},
              "thrusters": {"t_lag": 0.0, "thrust_rate": 0.0, "azimuth_rate": 0.0, "capacity_scale": 0.5}}
    ctl = {"T_x": T, "T_y": T, "T_n": T, "thrust_capacity_scale": 0.5}
    runs = {}
    for label, delay, extra in (("nodelay", 0.0, {"predictor": 0, "thrust_capacity_scale": 0.5}),
                                ("known", T, ctl), ("unknown", T, {**ctl, "thrust_limits": 0})):
        path = _variant(tmp_path, label, "pid_svd_thrusters.toml", delay, {**common, "controller": extra})
        r = run_system(path, out=tmp_path / label, stop_time=stop, plot=False)
        runs[label] = r.results
    n = int(round(T / 0.1))
    ref = runs["nodelay"]
    assert ref["thrusters.saturated"].sum() * 0.1 > 10.0        # saturated for more than 10 s
    errs = {}
    for label in ("known", "unknown"):
        res = runs[label]
        errs[label] = max(np.abs(res[c][n:] - ref[c][:-n]).max() for c in ("vessel.x", "vessel.y"))
    print(f"shift error: known limits {errs['known']:.2e} m, unknown {errs['unknown']:.2e} m")
    # 8.8e-5 m measured: the thrusters re-allocate the saturated command on the capability boundary
    # only to O(sqrt(mu)) ~ 1e-5 T_ref (docs/thrusters.md); 4 orders of magnitude below the other
    assert errs["known"] < 5e-4
    assert errs["unknown"] > 0.1


# ---- issue 17: the allocation, the limits and the dynamics against hand-computed values ---------------
def _unit_layout(t_max, eps=1e-8):
    """Two azimuths at x = +1 m and x = -1 m on the centreline, each of maximum thrust ``t_max`` [N]
    (DNV factors chosen so that T = eta1 (1 m * 1 kW * 1)^(2/3) = eta1 exactly), l_N = 1 m. By hand:
    surge and sway capacity 2 t_max (both thrusters ahead / to starboard, no moment), yaw capacity
    2 t_max * 1 m (one to starboard, one to port: no net force)."""
    return th.Layout(thrusters=(th.Thruster("fwd", 1.0, 0.0, brake_power_kw=1.0, diameter=1.0, eta1=t_max, eta_m=1.0),
                                th.Thruster("aft", -1.0, 0.0, brake_power_kw=1.0, diameter=1.0, eta1=t_max, eta_m=1.0)),
                     moment_arm=1.0, eps=eps)


def test_nominal_thrust_factors_of_dnv_st_0111():
    """T = eta1 eta2 (D P_B eta_M)^(2/3) with the standard's figures typed here: eta1 = 800 (open),
    900 (tunnel), 1200 (ducted) N / (m kW)^(2/3); eta_M = 0.93 (azimuth, tunnel), 0.97 (shaft)."""
    assert th.ETA1 == {"open": 800.0, "tunnel": 900.0, "ducted": 1200.0}
    assert th.ETA_M == {"azimuth": 0.93, "tunnel": 0.93, "shaft": 0.97}
    # a reduction factor eta2 = 0.9 scales the thrust by 0.9 (it multiplies, DNV-ST-0111 [3.9.2])
    assert th.nominal_thrust(4.0, 4500.0, eta2=0.9) == pytest.approx(0.9 * 1200.0 * 16740.0 ** (2 / 3), rel=1e-14)
    # an open shaft propeller of 3 m and 2000 kW: 800 * (3 * 2000 * 0.97)^(2/3) = 800 * 5820^(2/3)
    assert th.nominal_thrust(3.0, 2000.0, eta1=800.0, eta_m=0.97) == pytest.approx(800.0 * 5820.0 ** (2 / 3), rel=1e-14)
    assert th.Thruster("t", 0.0, 0.0, brake_power_kw=2000.0, diameter=3.0, eta1=800.0, eta2=0.5,
                       eta_m=0.97).t_max == pytest.approx(400.0 * 5820.0 ** (2 / 3), rel=1e-14)


def test_axis_capacity_of_a_two_thruster_layout_by_hand():
    # 0.25 N thrusters: [0.5 N, 0.5 N, 0.5 N m] (the bisection starts from 0, whatever the scale)
    al = th.Allocator(_unit_layout(0.25))
    assert th.axis_capacity(al) == pytest.approx([0.5, 0.5, 0.5], rel=1e-5)
    # the bisection stops as soon as the bracket is at most tol * hi: with tol = 1/2 on 1 N thrusters,
    # the bracket [0, 2] is halved once (1 is feasible) to [1, 2], whose width 1 is 1/2 * 2: result 1
    assert th.axis_capacity(th.Allocator(_unit_layout(1.0)), tol=0.5) == pytest.approx([1.0, 1.0, 1.0], rel=1e-15)


def test_pure_surge_at_full_capacity_is_met_exactly(alloc):
    """X = 6 T_max, Y = N = 0: every thruster ahead at full thrust (by hand), the least-norm solution,
    on the boundary of every disc, is the allocation (fast path): met exactly."""
    T = 785268.57
    a = th.Allocator().allocate([6 * alloc.t_max[0], 0.0, 0.0])
    assert a.feasible and a.iterations == 0
    assert a.f == pytest.approx(np.tile([T, 0.0], 6), rel=1e-8, abs=1e-9)
    assert a.f[0::2] == pytest.approx(np.full(6, alloc.t_max[0]), rel=1e-13)
    assert a.tau == pytest.approx([6 * alloc.t_max[0], 0.0, 0.0], rel=1e-13, abs=1e-9)


def test_feasible_command_beyond_the_fast_path_keeps_every_disc_and_is_returned_by_saturate():
    """A yaw moment near the capacity with a small surge and sway: the least-norm allocation puts a
    thruster 11 % above its limit (by the closed form A^+ t), the allocation does not, meets the
    command (feasible), and saturate() returns the command itself."""
    al = th.Allocator()
    tau = np.array([6e5, 5e5, -3.0e8])
    A = _matrix(al)
    t = np.array([6e5, 5e5, -3.0e8 / 92.5]) / np.mean(al.t_max)
    g_ln = A.T @ np.linalg.solve(A @ A.T, t)
    assert np.hypot(*g_ln.reshape(-1, 2).T).max() > 1.1
    a = al.allocate(tau)
    assert a.feasible and a.iterations > 0
    assert np.all(np.hypot(a.f[0::2], a.f[1::2]) <= al.t_max * (1 + 1e-12))
    assert np.linalg.norm((a.tau - tau) / [785268.57, 785268.57, 785268.57 * 92.5]) < 1e-6
    assert np.array_equal(al.saturate(tau), tau)


def test_integer_commands_give_float_forces():
    al = th.Allocator()
    a = al.allocate([1000000, -200000, 30000000])
    assert a.tau.dtype == np.float64 and np.array_equal(a.tau, [1e6, -2e5, 3e7])
    s = al.saturate([1000000, -200000, 30000000])
    assert s.dtype == np.float64 and np.array_equal(s, [1e6, -2e5, 3e7])


def test_capacity_scale_scales_every_thruster():
    """capacity_scale = 0.5: each thruster's maximum is half the DNV figure, pure surge is met up to
    3 T_max (six at half thrust) and not beyond, and a command far outside puts every thruster at
    half its installed thrust."""
    T = 785268.57
    al = th.Allocator(capacity_scale=0.5)
    assert al.t_max == pytest.approx(np.full(6, 0.5 * T), rel=1e-8)
    assert al.allocate([0.999 * 3 * T, 0.0, 0.0]).feasible
    assert not al.allocate([1.001 * 3 * T, 0.0, 0.0]).feasible
    a = al.allocate([1.5e8, 1.2e8, -3e9])
    assert np.hypot(a.f[0::2], a.f[1::2]) == pytest.approx(np.full(6, 0.5 * T), rel=1e-8)
    assert al.power(np.full(6, 0.5 * T)) == pytest.approx(np.full(6, 4.5e6 * 0.5 ** 1.5), rel=1e-8)


def test_unlimited_allocator_has_no_maximum_and_never_saturates():
    al = th.Allocator(capacity_scale=math.inf)
    assert np.all(np.isinf(al.t_max))
    a = al.allocate([1.5e8, 1.2e8, -3e9])
    assert not al.saturated(a)
    # its thrusters follow the rate limit of an unlimited thruster: none (R = rate * inf), the lag
    # alone, without a floating-point warning (the thrusters FMU with capacity_scale = 0 runs this
    # at every step)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        T, _ = th.advance(np.zeros(6), np.zeros(6), np.full(6, 5e7), np.zeros(6), al.t_max,
                          th.Dynamics(t_lag=1.0, thrust_rate=0.1, azimuth_rate=math.inf), 1.0)
    assert T == pytest.approx(np.full(6, 5e7 * (1 - math.exp(-1.0))), rel=1e-12)


def test_saturated_from_99_9_percent_of_the_maximum():
    """The flag of a met command: a thruster set to at least 99.9 % of its maximum thrust (1 N
    thrusters, so that the thrust fraction is exact)."""
    al = th.Allocator(_unit_layout(1.0))
    assert al.t_max.tolist() == [1.0, 1.0]
    at = th.Allocation(np.array([0.999, 0.0, 0.0, 0.0]), np.array([0.999, 0.0, 0.0]), True, 0)
    below = th.Allocation(np.array([0.0, 0.9989, 0.0, 0.0]), np.array([0.0, 0.9989, 0.9989]), True, 0)
    assert al.saturated(at)
    assert not al.saturated(below)


def test_newton_on_a_quadratic_dual_is_the_regularised_least_squares_in_one_step():
    """Where every thruster stays inside its disc the dual is quadratic, and one Newton step reaches
    its optimum: g = A^T (A A^T + mu I)^-1 t, the closed form of min 1/2 |g|^2 + 1/(2 mu) |A g - t|^2
    (mu = 1e-2 here, so that it differs from the least-norm solution). The count: one step, seen to
    meet the tolerance at the start of the second iteration."""
    al = th.Allocator()
    A = _matrix(al)
    tau = np.array([1e6, 5e5, 2e7])
    t = tau / np.mean(al.t_max) * np.array([1.0, 1.0, 1 / 92.5])
    assert np.linalg.norm(t) > 1.0                        # a tolerance tol (1 + |t|) above tol * 2
    mu = 1e-2
    exact = A.T @ np.linalg.solve(A @ A.T + mu * np.eye(3), t)
    least_norm = A.T @ np.linalg.solve(A @ A.T, t)
    assert np.abs(exact - least_norm).max() > 1e-4
    g, iterations, converged, w = al._newton(t, mu)
    assert converged and iterations == 1
    assert g.ravel() == pytest.approx(exact, rel=1e-12, abs=1e-14)
    assert w == pytest.approx(np.linalg.solve(A @ A.T + mu * np.eye(3), t), rel=1e-12)
    # capped at one iteration: the step is taken (the optimum), not yet seen to converge
    g, iterations, converged, _ = al._newton(t, mu, max_iter=1)
    assert g.ravel() == pytest.approx(exact, rel=1e-12, abs=1e-14)
    assert iterations == 1 and not converged


def test_newton_gives_up_after_100_iterations(alloc):
    """The class docstring's cap: Newton at mu stops after 100 iterations on a command where it
    cycles (then the continuation runs)."""
    g, iterations, converged, _ = th.Allocator()._newton(alloc._S * CYCLING[0], 1e-8)
    assert iterations == 100 and not converged
    assert np.all(np.hypot(*g.T) <= 1.0 + 1e-12)


@pytest.mark.parametrize("eps, stages", [
    (1e-8, [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8]),
    (6e-8, [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 6e-8]),
    (1e-18, [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13, 1e-14, 1e-15,
             1e-16, 1e-18]),
], ids=["1e-8", "6e-8", "1e-18"])
def test_continuation_schedule(eps, stages):
    """The continuation of the class docstring, with Newton replaced by a recorder: the stages mu_k
    = 1e-2, 1e-3, ... above mu, then mu; each stage starts from the previous optimum times
    mu_(k-1) / mu_k; the iterations add up, including those spent before; converged is the last
    stage's."""
    al = th.Allocator(th.Layout(th.DRILLSHIP.thrusters, eps=eps))
    calls = []

    def newton(t, mu, w=None):
        calls.append((mu, None if w is None else list(w)))
        k = len(calls)
        return np.zeros((6, 2)), k, k == len(stages), [1.0 * k, -2.0 * k, 3.0 * k]

    al._newton = newton
    g, iterations, converged = al._continuation(np.array([1.0, 2.0, 3.0]), 100)
    assert [mu for mu, _ in calls] == pytest.approx(stages, rel=1e-15)
    assert calls[0][1] is None
    for k in range(1, len(stages)):
        assert calls[k][1] == pytest.approx(np.array([1.0, -2.0, 3.0]) * k * stages[k - 1] / stages[k], rel=1e-14)
    assert iterations == 100 + sum(range(1, len(stages) + 1))
    assert converged


# ---- issue 17: dynamics by hand --------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, message", [
    ({"t_lag": -1.0}, "t_lag = -1.0"), ({"t_lag": math.inf}, "t_lag = inf"), ({"t_lag": math.nan}, "t_lag = nan"),
    ({"thrust_rate": 0.0}, "thrust_rate = 0.0"), ({"thrust_rate": -0.1}, "thrust_rate = -0.1"),
    ({"azimuth_rate": 0.0}, "azimuth_rate = 0.0")])
def test_dynamics_refuses_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=f"^{message}: t_lag must be finite >= 0, rates > 0"):
        th.Dynamics(**kwargs)


def test_dynamics_accepts_its_limits():
    """t_lag = 0 (no lag), rates of 1 and infinite rates (none) are valid."""
    for kwargs in ({"t_lag": 0.0, "thrust_rate": 1.0, "azimuth_rate": 1.0},
                   {"t_lag": 1.0, "thrust_rate": math.inf, "azimuth_rate": math.inf}):
        dyn = th.Dynamics(**kwargs)
        assert (dyn.t_lag, dyn.thrust_rate, dyn.azimuth_rate) == tuple(kwargs.values())


def test_instantaneous_thrust_with_a_rate_limited_azimuth():
    """No lag and no thrust rate limit: the thrust is the set-point at once (respond and advance),
    while the azimuth turns at 0.2 rad/s."""
    dyn = th.Dynamics(t_lag=0.0, thrust_rate=math.inf, azimuth_rate=0.2)
    T_ref, a_ref = np.array([3e5, -2e5, 0.0, 1e5, 7e5, 5e4]), np.full(6, 1.0)
    T, a = th.respond(np.zeros(6), np.zeros(6), T_ref, a_ref, dyn)
    assert np.array_equal(T, T_ref) and np.array_equal(a, np.zeros(6))
    T, a = th.advance(np.zeros(6), np.zeros(6), T_ref, a_ref, np.full(6, 1e6), dyn, 2.0)
    assert np.array_equal(T, T_ref)
    assert a == pytest.approx(np.full(6, 0.4), rel=1e-15)


def test_instantaneous_azimuth_with_a_lagged_thrust():
    dyn = th.Dynamics(t_lag=2.0, thrust_rate=math.inf, azimuth_rate=math.inf)
    a_ref = np.array([0.5, -1.0, 2.0, 3.0, -3.0, 0.0])
    T, a = th.respond(np.zeros(6), np.zeros(6), np.full(6, 1e5), a_ref, dyn)
    assert np.array_equal(a, a_ref) and np.array_equal(T, np.zeros(6))
    T, a = th.advance(np.zeros(6), np.zeros(6), np.full(6, 1e5), a_ref, np.full(6, 1e6), dyn, 1.0)
    assert np.array_equal(a, a_ref)
    assert T == pytest.approx(np.full(6, 1e5 * (1 - math.exp(-0.5))), rel=1e-14)


def test_rate_limit_then_lag_with_a_two_second_time_constant():
    """t_lag = 2 s, rate 0.1 T_max/s, from 0 to T_max in 10 s: dT/dt = min(e / 2, 0.1 T_max) ramps at
    0.1 T_max/s until e = 0.2 T_max (after 8 s), then e decays as 0.2 T_max exp(-(t - 8) / 2): at
    10 s, e = 0.2 T_max / e. Thrusters of 1 N (a rate below 1 N/s) and of 1 MN."""
    dyn = th.Dynamics(t_lag=2.0, thrust_rate=0.1, azimuth_rate=math.inf)
    tmax = np.array([1.0, 1e6, 1.0, 1e6, 1.0, 1e6])
    T, _ = th.advance(np.zeros(6), np.zeros(6), tmax, np.zeros(6), tmax, dyn, 10.0)
    assert T == pytest.approx(tmax * (1 - 0.2 * math.exp(-1.0)), rel=1e-13)
    # still on the ramp after 5 s: 0.5 T_max
    T, _ = th.advance(np.zeros(6), np.zeros(6), tmax, np.zeros(6), tmax, dyn, 5.0)
    assert T == pytest.approx(0.5 * tmax, rel=1e-13)
    # starting below the knee (e = 0.1 T_max < 0.2 T_max): the lag alone, e = 0.1 T_max exp(-3 / 2)
    T, _ = th.advance(0.9 * tmax, np.zeros(6), tmax, np.zeros(6), tmax, dyn, 3.0)
    assert T == pytest.approx(tmax * (1 - 0.1 * math.exp(-1.5)), rel=1e-13)


def test_thruster_of_zero_capacity_stays_at_zero_without_warnings():
    """A thruster with T_max = 0 (its rate limit R = 0) at its zero set-point: no division by R."""
    import warnings

    dyn = th.Dynamics()
    tmax = np.array([0.0, 1e6, 1e6, 1e6, 1e6, 1e6])
    T_ref = np.array([0.0, 1e6, 1e6, 1e6, 1e6, 1e6])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        T, _ = th.advance(np.zeros(6), np.zeros(6), T_ref, np.zeros(6), tmax, dyn, 10.0)
    assert T[0] == 0.0
    assert T[1:] == pytest.approx(np.full(5, 1e6 - 1e5 * math.exp(-1.0)), rel=1e-12)


def test_wrap_to_minus_pi_exclusive_pi_inclusive():
    """(-pi, pi]: both pi and -pi map to pi, odd multiples of pi too; an angle of a float32 input is
    wrapped in double precision (1000 rad = 318 pi + 0.97353615844576...)."""
    assert th.wrap(math.pi) == math.pi
    assert th.wrap(-math.pi) == math.pi
    assert th.wrap(np.array([3 * math.pi, -3 * math.pi])) == pytest.approx([math.pi, math.pi], rel=1e-15)
    assert th.wrap(np.array([0.5, -0.5, 2 * math.pi + 0.25])) == pytest.approx([0.5, -0.5, 0.25], rel=1e-14)
    assert th.wrap(np.float32(1000.0)) == pytest.approx(1000.0 - 318 * math.pi, abs=1e-12)


#: (command [N, N, N m], dual start w) where the full Newton step lowers the dual and the half step
#: lands on the start's own dual value (to 1e-9 of the slope; found by bisection along a line of
#: starts): the line search must go on to the quarter step
ARMIJO_STARTS = [
    ([-33764082.34733083, -40706578.898798645, -608953755.4228745], [-2.1434004275103065, 0.3906266749245993, 5.345618988269129]),
    ([22082411.12362697, 13269357.953729728, -1860569023.2442012], [56.95696848995127, -37.84636998432232, 21.164039084338295]),
]


@pytest.mark.parametrize("tau, w0", ARMIJO_STARTS, ids=["start1", "start2"])
def test_newton_step_is_the_newton_direction_with_sufficient_increase(tau, w0):
    """One step of the dual's Newton iteration from a given start, against numpy: the step is a
    power-of-two fraction a of d = K^-1 r (gradient r = t - mu w - sum A_i g_i, K = mu I + sum A_i H_i
    A_i^T, H_i = I inside the disc, (I - v^ v^T) / |v| outside: the class docstring), and the dual
    rises by at least 1e-4 a r.d (Armijo's sufficient increase, the backtracking's rule)."""
    al = th.Allocator()
    mu, A = 1e-8, _matrix(al)
    t = np.asarray(tau) / np.mean(al.t_max) * np.array([1.0, 1.0, 1 / 92.5])

    def dual(w):
        v = (A.T @ w).reshape(-1, 2)
        n = np.hypot(*v.T)
        return w @ t - 0.5 * mu * w @ w - np.sum(np.where(n > 1, n - 0.5, 0.5 * n * n)), v, n

    w0 = np.asarray(w0)
    D0, v, n = dual(w0)
    g = v / np.maximum(n, 1.0)[:, None]
    r = t - mu * w0 - A @ g.ravel()
    K = mu * np.eye(3)
    for i in range(6):
        H = np.eye(2) if n[i] <= 1 else (np.eye(2) - np.outer(v[i], v[i]) / n[i] ** 2) / n[i]
        K += A[:, 2 * i:2 * i + 2] @ H @ A[:, 2 * i:2 * i + 2].T
    d = np.linalg.solve(K, r)
    # the full step lowers the dual; the half step lands on the start's value (to 1e-6 of the slope,
    # far inside the band +-1e-4 a r.d where the sign of the sufficient-increase term decides)
    assert dual(w0 + d)[0] < D0 and abs(dual(w0 + 0.5 * d)[0] - D0) < 1e-6 * (r @ d)
    _, _, _, w1 = al._newton(t, mu, w=w0, max_iter=1)
    a = np.linalg.norm(np.asarray(w1) - w0) / np.linalg.norm(d)
    assert np.asarray(w1) - w0 == pytest.approx(a * d, rel=1e-7)
    assert a == pytest.approx(0.25, rel=1e-7)                   # 1 and 1/2 refused, 1/4 taken
    assert dual(np.asarray(w1))[0] - D0 >= 1e-4 * a * (r @ d)


def test_newton_stops_at_the_first_iterate_within_its_tolerance():
    """The stopping rule of Allocator._newton: |gradient| <= tol (1 + |t|), the gradient t - mu w -
    sum A_i g_i computed here with numpy at each iterate w_k (the first k steps); for tolerances just
    below each iterate's residual, the iteration stops exactly at the next iterate that meets it."""
    al = th.Allocator()
    mu, A = 1e-8, _matrix(al)
    t = np.array([1.5e8, 1.2e8, -3e9]) / np.mean(al.t_max) * np.array([1.0, 1.0, 1 / 92.5])

    def residual(w):
        v = (A.T @ np.asarray(w)).reshape(-1, 2)
        g = v / np.maximum(np.hypot(*v.T), 1.0)[:, None]
        return np.linalg.norm(t - mu * np.asarray(w) - A @ g.ravel())

    # w_0 (the least-norm dual start) and w_1 .. w_8: Newton reaches the residual's rounding floor
    # in K steps on this command. The floor depends on the BLAS kernel numpy runs: < 1e-12 with
    # Haswell's, 1.5e-8 with OPENBLAS_CORETYPE=Sandybridge's (measured); so K is the first iterate
    # within 1e-9 (1 + |t|) (2.5e-7), well above both floors, and the rule is checked before it
    res = [residual(np.linalg.solve(A @ A.T, t))] + [residual(al._newton(t, mu, max_iter=k)[3]) for k in range(1, 9)]
    scale = 1.0 + np.linalg.norm(t)
    K = next(k for k, r in enumerate(res) if r <= 1e-9 * scale)
    assert K >= 3 and res[K - 1] > 1e-6 * scale, res
    for k in range(K):
        tol = res[k] / scale * (1 - 1e-3)                    # w_k just misses it
        expected = next(j for j in range(K + 1) if res[j] <= tol * scale)
        _, iterations, converged, _ = al._newton(t, mu, tol=tol)
        assert converged and iterations == expected > k, (k, res)
