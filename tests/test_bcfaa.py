"""dpcosim.bcfaa and dpcosim.fuzzy: eq. 7-30 as read in SPEC section 4.

Oracles: the backstepping law of eq. 14 and alpha1_dot typed again here, a central finite
difference of alpha1 along eta_dot = R(psi) nu, the rule-by-rule formula of eq. 24 evaluated by an
explicit loop, and the closed-loop behaviour on the pure vessel.
"""

import itertools
import math

import numpy as np
import pytest

from bcfaa_typed import backstepping_typed, bcfaa_typed, xi_typed
from conftest import PAPER, R_typed
from dpcosim import bcfaa, closed_loop, vessel
from dpcosim.bcfaa import BCFAAParams
from dpcosim.fuzzy import FuzzyBasis

RNG = np.random.default_rng(7)


def random_states(n, rng=RNG):
    out = []
    for _ in range(n):
        eta = rng.uniform([-20, -20, -3.0], [20, 20, 3.0])
        nu = rng.uniform([-2, -2, -0.3], [2, 2, 0.3])
        out.append((eta, nu))
    return out


# ---- parameters ---------------------------------------------------------------------------------
def test_default_params_are_paper(paper):
    p = BCFAAParams()
    np.testing.assert_array_equal(p.K1, paper.K1)
    np.testing.assert_array_equal(p.K2, paper.K2)
    np.testing.assert_array_equal(p.eta_d, 0.0)
    np.testing.assert_array_equal(p.M, paper.M)
    np.testing.assert_array_equal(p.D, paper.D)
    assert p.basis.n_sets == 5
    # Gamma is not in the paper: the documented choice (docs/notes.md, docs/reproduction.md)
    np.testing.assert_array_equal(p.gamma, [1e9, 1e9, 1e11])
    theta = bcfaa.initial_theta(p)
    assert theta.shape == (15625, 3)
    np.testing.assert_array_equal(theta, 0.0)
    # column-major: each channel's weights contiguous (eq. 30 updates, and the compiled kernels read,
    # one column at a time)
    assert theta.flags.f_contiguous and theta[:, 1].flags.c_contiguous


# ---- errors, alpha1, alpha1_dot ---------------------------------------------------------------------
@pytest.mark.parametrize("eta, nu", random_states(6))
def test_errors_and_alpha1_dot_match_typed_formulas(eta, nu):
    p = BCFAAParams()
    _, z1_t, a1_t, z2_t, a1dot_t = backstepping_typed(eta, nu, np.zeros(3))
    z1, a1, z2 = bcfaa.errors(eta, nu, p)
    np.testing.assert_allclose(z1, z1_t, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(a1, a1_t, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(z2, z2_t, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(bcfaa.alpha1_dot(eta, nu, p), a1dot_t, rtol=1e-12, atol=1e-16)


def test_heading_error_is_wrapped():
    p = BCFAAParams()
    z1, _, _ = bcfaa.errors(np.array([0.0, 0.0, math.radians(350.0)]), np.zeros(3), p)
    assert z1[2] == pytest.approx(math.radians(-10.0), abs=1e-12)
    p2 = BCFAAParams(eta_d=np.array([0.0, 0.0, math.radians(170.0)]))
    z1, _, _ = bcfaa.errors(np.array([0.0, 0.0, math.radians(-170.0)]), np.zeros(3), p2)
    assert z1[2] == pytest.approx(math.radians(20.0), abs=1e-12)


@pytest.mark.parametrize("psi", [math.pi, -math.pi, 3 * math.pi, -3 * math.pi])
def test_heading_error_of_half_a_turn_is_plus_pi_in_the_law(psi):
    # (-pi, pi] is half-open: an error of exactly +-pi (or an odd multiple) is +pi, in the law's
    # float path (eq. 8's K1 z1 and eq. 14's R^T z1) as in errors()
    p = BCFAAParams()
    eta, nu = np.array([2.0, -1.0, psi]), np.array([0.1, -0.2, 0.01])
    tau_t, z1_t, _, z2_t, _ = backstepping_typed(eta, nu, np.zeros(3))
    assert z1_t[2] == math.pi
    assert bcfaa.errors(eta, nu, p)[0][2] == math.pi
    np.testing.assert_allclose(bcfaa.z2_of(eta, nu, p), z2_t, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(bcfaa.control(eta, nu, bcfaa.initial_theta(p), np.zeros(3), p), tau_t,
                               rtol=1e-10)


def test_float_heading_wrap_is_gnc_ssa_bit_for_bit():
    # the law's float path wraps the heading error with the arithmetic of gnc.ssa (its docstring),
    # so the pure law, the FMU and the compiled kernels agree to the last bit
    from dpcosim import gnc

    angles = np.concatenate((np.linspace(-20.0, 20.0, 4001), [math.pi, -math.pi, 2 * math.pi, 1e-17]))
    for a in angles:
        assert bcfaa._ssa(float(a)) == gnc.ssa(float(a)), a


def test_integer_inputs_are_taken_as_floats():
    # a set point and a state given as integers (e.g. from a hand-written script): the heading error
    # 4 rad wraps to 4 - 2 pi, it is not truncated to an integer
    p = BCFAAParams(eta_d=np.array([0, 0, 0]))
    eta, nu = np.array([1, 2, 4]), np.array([0, 1, 0])
    z1, a1, z2 = bcfaa.errors(eta, nu, p)
    _, z1_t, a1_t, z2_t, _ = backstepping_typed(eta.astype(float), nu.astype(float), np.zeros(3))
    assert z1[2] == pytest.approx(4.0 - 2 * math.pi, rel=1e-15)
    np.testing.assert_allclose(z1, z1_t, rtol=1e-14)
    np.testing.assert_allclose(z2, z2_t, rtol=1e-13)


@pytest.mark.parametrize("eta, nu", random_states(8))
def test_alpha1_dot_equals_finite_difference_along_trajectory(eta, nu):
    # alpha1 depends on eta only; d/dt alpha1(eta(t)) with eta_dot = R(psi) nu:
    # (alpha1(eta + eps R nu) - alpha1(eta - eps R nu)) / (2 eps)
    p = BCFAAParams(eta_d=np.array([1.0, -2.0, 0.3]))
    eps = 1e-5
    d = R_typed(eta[2]) @ nu
    fd = (bcfaa.errors(eta + eps * d, nu, p)[1] - bcfaa.errors(eta - eps * d, nu, p)[1]) / (2 * eps)
    np.testing.assert_allclose(bcfaa.alpha1_dot(eta, nu, p), fd, rtol=1e-7, atol=1e-10)


def test_alpha1_dot_equals_finite_difference_on_vessel_trajectory():
    # the same along a real trajectory of the vessel: x(h), x(2h) from vessel.step, and the
    # second-order one-sided difference (-3 a(0) + 4 a(h) - a(2h)) / (2h)
    p = BCFAAParams()
    vp = vessel.VesselParams()
    x0 = np.array([-8.0, 4.0, 0.6, 0.4, -0.3, 0.02])
    u = np.array([1e6, -1e6, 1e9, 0.0, 0.0, 0.0])
    h = 1e-3
    x1 = vessel.step(x0, u, h, vp)
    x2 = vessel.step(x1, u, h, vp)
    a = [bcfaa.errors(x[:3], x[3:], p)[1] for x in (x0, x1, x2)]
    fd = (-3 * a[0] + 4 * a[1] - a[2]) / (2 * h)
    np.testing.assert_allclose(bcfaa.alpha1_dot(x0[:3], x0[3:], p), fd, rtol=1e-5, atol=1e-9)


# ---- the control law ------------------------------------------------------------------------------
@pytest.mark.parametrize("eta, nu", random_states(6))
def test_theta_zero_is_plain_backstepping_eq14(eta, nu):
    p = BCFAAParams()
    ff = RNG.normal(size=3) * np.array([1e5, 1e5, 1e7])
    tau_t = backstepping_typed(eta, nu, ff)[0]
    tau = bcfaa.control(eta, nu, bcfaa.initial_theta(p), ff, p)
    np.testing.assert_allclose(tau, tau_t, rtol=1e-10, atol=1e-6 * np.abs(tau_t).max())


def test_backstepping_with_setpoint_and_custom_gains():
    K1, K2 = np.array([0.05, 0.4, 0.2]), np.array([3e7, 5e7, 2e9])
    eta_d = np.array([5.0, -3.0, math.radians(175.0)])
    p = BCFAAParams(K1=K1, K2=K2, eta_d=eta_d)
    eta, nu = np.array([2.0, 1.0, math.radians(-170.0)]), np.array([0.2, 0.1, -0.01])
    tau_t = backstepping_typed(eta, nu, np.zeros(3), K1=K1, K2=K2, eta_d=eta_d)[0]
    np.testing.assert_allclose(bcfaa.control(eta, nu, bcfaa.initial_theta(p), np.zeros(3), p), tau_t,
                               rtol=1e-10)


def test_fuzzy_term_adds_xi_transpose_theta():
    # tau(theta) - tau(0) = sum_i theta_i xi_i (eq. 21/25), per output channel
    p = BCFAAParams(basis=FuzzyBasis(n_sets=3))
    eta, nu = np.array([3.0, -4.0, 0.2]), np.array([0.5, 0.1, 0.01])
    theta = RNG.normal(size=(729, 3)) * 1e6
    xi = p.basis.xi(np.concatenate((eta, nu)))
    expected = np.array([sum(theta[i, j] * xi[i] for i in range(729)) for j in range(3)])
    diff = bcfaa.control(eta, nu, theta, np.zeros(3), p) - bcfaa.control(eta, nu, 0 * theta, np.zeros(3), p)
    np.testing.assert_allclose(diff, expected, rtol=1e-8)


def test_feedforward_enters_with_minus_sign():
    p = BCFAAParams()
    eta, nu = np.array([1.0, 2.0, 0.1]), np.zeros(3)
    th = bcfaa.initial_theta(p)
    ff = np.array([1e5, -2e5, 3e7])
    np.testing.assert_allclose(bcfaa.control(eta, nu, th, ff, p) - bcfaa.control(eta, nu, th, 0 * ff, p),
                               -ff, rtol=1e-9)


@pytest.mark.parametrize("eta, nu", random_states(3))
def test_control_channel_is_one_channel_of_eq_27_typed(eta, nu):
    # what the compensated law evaluates per predicted state: channel j of eq. 27 alone
    p = BCFAAParams(basis=FuzzyBasis(n_sets=3))
    theta = RNG.normal(size=(729, 3)) * np.array([1e6, 1e6, 1e8])
    ff = RNG.normal(size=3) * np.array([1e5, 1e5, 1e7])
    tau_t, _ = bcfaa_typed(eta, nu, theta, ff, p.gamma, n_sets=3)
    xi = xi_typed(np.concatenate((eta, nu)), n_sets=3)
    fuzzy = theta.T @ xi
    for j in range(3):
        got = bcfaa.control_channel(eta, nu, theta, ff, p, j, xi)
        assert isinstance(got, float)
        assert got == pytest.approx(tau_t[j], rel=1e-10, abs=1e-6 * abs(fuzzy[j]))


# ---- adaptive law, eq. 30 -------------------------------------------------------------------------
def test_theta_dot_is_eq_30():
    gamma = np.array([2e9, 3e9, 4e11])
    p = BCFAAParams(gamma=gamma, basis=FuzzyBasis(n_sets=3))
    eta, nu = np.array([3.0, -4.0, 0.2]), np.array([0.5, 0.1, 0.01])
    z2 = backstepping_typed(eta, nu, np.zeros(3))[3]
    xi = p.basis.xi(np.concatenate((eta, nu)))
    td = bcfaa.theta_dot(eta, nu, p)
    assert td.shape == (729, 3)
    for i in (0, 17, 364, 728):
        for j in range(3):
            assert td[i, j] == pytest.approx(-gamma[j] * xi[i] * z2[j], rel=1e-12, abs=1e-300)
    # sign: the fuzzy thrust correction xi^T theta_dot opposes z2 in every channel
    rate = xi @ td
    assert np.all(rate * z2 < 0)
    # gamma = 0 freezes theta
    np.testing.assert_array_equal(bcfaa.theta_dot(eta, nu, BCFAAParams(gamma=np.zeros(3))), 0.0)


def test_theta_step_inplace_is_euler_step_of_eq_30_bit_for_bit():
    # theta <- theta + h theta_dot with theta_dot = -Gamma xi z2^T typed here, to the last bit,
    # in place, with and without the caller's scratch buffer
    gamma = np.array([2e9, 3e9, 4e11])
    p = BCFAAParams(gamma=gamma, basis=FuzzyBasis(n_sets=3))
    eta, nu = np.array([3.0, -4.0, 0.2]), np.array([0.5, 0.1, 0.01])
    xi = xi_typed(np.concatenate((eta, nu)), n_sets=3)
    z2 = tuple(backstepping_typed(eta, nu, np.zeros(3))[3])
    theta0 = np.asfortranarray(RNG.normal(size=(729, 3)) * 1e6)
    h = 0.1
    expected = theta0 + h * -np.outer(xi, gamma * np.array(z2))
    for tmp in (None, np.empty(729)):
        theta = theta0.copy(order="F")
        out = bcfaa.theta_step_inplace(theta, xi, p, z2, h, tmp=tmp)
        assert out is theta
        np.testing.assert_array_equal(theta, expected)


def test_theta_step_inplace_uses_the_given_scratch_buffer():
    # the buffer is there so that the numpy step allocates no (N,) temporaries: with it, the step's
    # peak allocation stays far below one column of 15625 floats (125 kB); without it, one column
    from dpcosim import kernels

    previous = kernels.set_enabled(False)      # the numpy reference (the compiled one allocates nothing)
    try:
        _scratch_buffer_peaks()
    finally:
        kernels.set_enabled(previous)


def _scratch_buffer_peaks():
    import tracemalloc

    p = BCFAAParams()
    xi = xi_typed(np.zeros(6))
    theta, tmp = bcfaa.initial_theta(p), np.empty(15625)
    bcfaa.theta_step_inplace(theta, xi, p, (0.1, 0.2, 0.3), 0.1, tmp=tmp)      # warm-up
    tracemalloc.start()
    try:
        bcfaa.theta_step_inplace(theta, xi, p, (0.1, 0.2, 0.3), 0.1, tmp=tmp)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        bcfaa.theta_step_inplace(theta, xi, p, (0.1, 0.2, 0.3), 0.1)
        peak_own = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20_000 and peak_own > 15625 * 8


@pytest.mark.parametrize("z2, raw, sat, expected", [
    # surge saturated high and eq. 30 pushing it higher (z2 < 0): frozen; sway saturated high with
    # z2 > 0 (pulls back): adapts; yaw unsaturated: adapts
    ((-1.0, 0.5, -0.2), (5e7, 5e7, 1e6), (4e6, 4e6, 1e6), (0.0, 0.5, -0.2)),
    # saturated low: z2 > 0 would lower further (frozen), z2 < 0 raises (adapts); unsaturated z2 < 0
    ((0.3, -0.3, -0.4), (-5e7, -5e7, -2e6), (-4e6, -4e6, -2e6), (0.0, -0.3, -0.4)),
    # a tiny excess and a tiny error still freeze (the test is the sign, not a size)
    ((-0.1, 0.1, 0.0), (4e6 + 0.5, -4e6 - 0.5, 3e6), (4e6, -4e6, 2e6), (0.0, 0.0, 0.0)),
    # nothing saturated: unchanged
    ((-1.0, 2.0, -3.0), (1e6, -1e6, 2e6), (1e6, -1e6, 2e6), (-1.0, 2.0, -3.0)),
])
def test_antiwindup_z2_freezes_only_what_winds_up(z2, raw, sat, expected):
    out = bcfaa.antiwindup_z2(z2, np.array(raw), np.array(sat))
    assert isinstance(out, tuple) and out == expected


# ---- fuzzy basis, eq. 19-24 -----------------------------------------------------------------------
DOMAIN = [30.0, 30.0, math.pi / 2, 10.0, 10.0, 1.0]   # section 4: position, heading, speed, yaw rate


def xi_brute_force(x, n_sets):
    """Eq. 24 rule by rule: xi_i = prod_j mu_j^i(x_j) / sum_i prod_j mu_j^i(x_j)."""
    centres = [-3.0 + 6.0 * k / (n_sets - 1) for k in range(n_sets)]
    width = 6.0 / (n_sets - 1)
    s = [max(-3.0, min(3.0, x[j] * 3.0 / DOMAIN[j])) for j in range(6)]
    strengths = []
    for rule in itertools.product(range(n_sets), repeat=6):          # full grid of rules
        w = 1.0
        for j, k in enumerate(rule):
            w *= math.exp(-(((s[j] - centres[k]) / width) ** 2))      # eq. 21 Gaussian membership
        strengths.append(w)
    total = sum(strengths)
    return np.array(strengths) / total


POINTS = [
    np.zeros(6),
    np.array([-10.0, -5.0, -0.1745, 0.0, 0.0, 0.0]),
    np.array([12.3, -27.0, 1.2, 3.3, -8.0, 0.4]),
    np.array([100.0, -100.0, 3.0, 50.0, -50.0, 5.0]),   # outside the domains: saturated
]


@pytest.mark.parametrize("x", POINTS)
def test_fuzzy_basis_equals_rule_by_rule_eq_24_three_sets(x):
    b = FuzzyBasis(n_sets=3)
    xi = b.xi(x)
    assert xi.shape == (729,)
    np.testing.assert_allclose(xi, xi_brute_force(x, 3), rtol=1e-12, atol=1e-300)


def test_fuzzy_basis_equals_rule_by_rule_eq_24_paper_size():
    x = POINTS[2]
    xi = FuzzyBasis().xi(x)
    assert xi.shape == (15625,)
    np.testing.assert_allclose(xi, xi_brute_force(x, 5), rtol=1e-11, atol=1e-300)


@pytest.mark.parametrize("x", POINTS)
def test_fuzzy_basis_sums_to_one_and_is_nonnegative(x):
    xi = FuzzyBasis().xi(x)
    assert xi.size == 5 ** 6 == 15625
    assert xi.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(xi >= 0)


def test_fuzzy_basis_peaks_at_grid_centre():
    # x = 0 is the centre of the middle set of every input: the middle rule (index (5^6 - 1) / 2)
    # fires hardest
    xi = FuzzyBasis().xi(np.zeros(6))
    assert int(np.argmax(xi)) == (15625 - 1) // 2


def test_fuzzy_basis_rejects_too_few_sets():
    with pytest.raises(ValueError):
        FuzzyBasis(n_sets=1)


# ---- closed loop ----------------------------------------------------------------------------------
def test_closed_loop_bcfaa_converges_calm_water_no_delay(paper):
    """Default BCFAA (adaptation on) on the nominal pure vessel, no delay, no disturbance."""
    p = BCFAAParams()
    vp = vessel.VesselParams()
    h = 0.1
    x = np.concatenate((paper.eta0, np.zeros(3)))
    theta = bcfaa.initial_theta(p)
    peak = 0.0
    for k in range(6000):
        eta, nu = x[:3], x[3:]
        xi = p.basis.xi(x)
        tau = bcfaa.control(eta, nu, theta, np.zeros(3), p, xi=xi)
        theta = theta + h * bcfaa.theta_dot(eta, nu, p, xi=xi)
        x = vessel.step(x, np.concatenate((tau, np.zeros(3))), h, vp)
        peak = max(peak, np.abs(x[:2]).max())
        if k == 999:
            assert np.abs(x[:3]).max() < 0.05     # well on its way after 100 s
    assert np.all(np.isfinite(x))
    assert peak < 11.0                              # no excursion beyond the initial offset
    assert np.abs(x[:2]).max() < 1e-3               # m, after 600 s
    assert abs(x[2]) < 1e-3                         # rad
    assert np.abs(x[3:]).max() < 1e-4


def test_closed_loop_adaptive_run_equals_eq_27_30_typed_on_mismatched_vessel():
    """closed_loop.simulate (BCFAA, adaptation on, no delay) against the same loop built in the test
    from eq. 14/27 and eq. 30 typed here, with the fuzzy basis of eq. 24 typed here (centres -3..3,
    width 1.5): 20 s on a vessel the nominal model does not match, so theta grows and the fuzzy term
    xi^T theta is a real part of the thrust. The plant (vessel.step) is the same on both sides."""
    vp = vessel.VesselParams(mass_scale=1.1, damping_scale=0.8, bias=np.array([2e5, -2e5, 1e7]))
    h, K = 0.1, 200
    run = closed_loop.simulate(closed_loop.BCFAAController(), "none", delays=(0.0, 0.0, 0.0),
                               vessel_params=vp, stop_time=K * h, h=h)
    assert not run["diverged"]
    gamma = np.array([1e9, 1e9, 1e11])           # the law's default adaptation gains (the paper gives none)
    x = np.concatenate((PAPER.eta0, np.zeros(3)))
    theta = np.zeros((15625, 3))
    fuzzy = np.zeros((K + 1, 3))
    for k in range(K + 1):
        np.testing.assert_allclose(run["x"][k], x, rtol=1e-9, atol=1e-10, err_msg=f"state at step {k}")
        eta, nu = x[:3], x[3:]
        tau, theta_dot = bcfaa_typed(eta, nu, theta, np.zeros(3), gamma)
        fuzzy[k] = theta.T @ xi_typed(x)
        np.testing.assert_allclose(run["tau_cmd"][k], tau, rtol=1e-9, atol=1e-3, err_msg=f"tau at step {k}")
        theta = theta + h * theta_dot            # explicit Euler over [t_k, t_k + h)
        x = vessel.step(x, np.concatenate((tau, np.zeros(3))), h, vp)
    # the fuzzy term mattered: far above the tolerance of the comparison, in every channel
    assert np.all(np.abs(fuzzy).max(axis=0) > np.array([1e5, 1e5, 1e7]))
