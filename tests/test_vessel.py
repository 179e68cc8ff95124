"""dpcosim.vessel: eq. 1-3 with M, D of eq. 44-45, against closed forms and scipy.

Oracles: the printed matrices (typed in conftest.PAPER), hand arithmetic, scipy.linalg.expm for
the linear velocity dynamics and scipy.integrate.solve_ivp as an independent integrator.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from conftest import PAPER, R_typed
from dpcosim import vessel
from dpcosim.vessel import VesselParams


def f_typed(t, x, u, M=PAPER.M, D=PAPER.D):
    """Eq. 1 typed again: eta_dot = R(psi) nu, M nu_dot + D nu = tau + tau_env."""
    nu = x[3:]
    return np.concatenate((R_typed(x[2]) @ nu, np.linalg.solve(M, u[:3] + u[3:] - D @ nu)))


def run(x0, u, h, n, params):
    x = np.array(x0, dtype=float)
    for _ in range(n):
        x = vessel.step(x, u, h, params)
    return x


# ---- the matrices ---------------------------------------------------------------------------------
def test_matrices_are_eq_44_45_as_printed(paper):
    np.testing.assert_array_equal(vessel.M_PAPER, paper.M)
    np.testing.assert_array_equal(vessel.D_PAPER, paper.D)
    np.testing.assert_array_equal(vessel.ETA0_PAPER, paper.eta0)
    np.testing.assert_array_equal(vessel.DELAY_PAPER, paper.T)


def test_free_decay_dissipates_kinetic_energy_at_the_rate_nu_D_nu(paper):
    """Passivity of eq. 1 with M, D of eq. 44-45 symmetric positive definite: along the free decay of
    dpcosim.vessel, E = 1/2 nu^T M nu (typed M) falls, and E(t0) - E(t1) = int nu^T D nu dt (typed D)."""
    M, D = paper.M, paper.D
    p = VesselParams()
    h, n = 0.02, 1000                       # 20 s, sampled every 0.02 s for Simpson's rule
    x = np.array([0.0, 0.0, 0.0, 0.6, -0.4, 0.012])
    nus = [x[3:].copy()]
    for _ in range(n):
        x = vessel.step(x, np.zeros(6), h, p)
        nus.append(x[3:].copy())
    nus = np.array(nus)
    E = 0.5 * np.einsum("ki,ij,kj->k", nus, M, nus)
    P = np.einsum("ki,ij,kj->k", nus, D, nus)          # dissipated power [W]
    assert np.all(np.diff(E) < 0) and np.all(P > 0)
    assert E[-1] < 0.5 * E[0]                          # the decay is real, not a rounding effect
    simpson = h / 3 * (P[0] + P[-1] + 4 * P[1:-1:2].sum() + 2 * P[2:-1:2].sum())
    assert E[0] - E[-1] == pytest.approx(simpson, rel=1e-7)      # Simpson: ~1e-8 here


def test_eigenmodes_decay_at_the_hand_computed_rates(paper):
    """Each eigenmode of nu_dot = -M^-1 D nu, started alone in dpcosim.vessel, stays on its direction
    and decays as exp(s t), with the rates s computed by hand from eq. 44-45."""
    (M11, _, _), (_, M22, M23), (_, _, M33) = paper.M
    (D11, _, _), (_, D22, D23), (_, _, D33) = paper.D
    # surge decouples: s = -D11 / M11 = -1.5073e6 / 9.1948e7 = -0.0163929612...
    # sway-yaw: det(s M + D) = 0 -> (M22 s + D22)(M33 s + D33) - (M23 s + D23)^2 = 0
    a = M22 * M33 - M23**2
    b = M22 * D33 + D22 * M33 - 2 * M23 * D23
    c = D22 * D33 - D23**2
    s_fast = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    s_slow = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    # the rates as quoted in docs (1.17 1/s fastest, 0.0082 1/s slowest)
    np.testing.assert_allclose([s_fast, -D11 / M11, s_slow], [-1.1746, -0.016393, -0.0082218], rtol=1e-4)
    p = VesselParams()
    for s, nu0, t_end in (
            (-D11 / M11, np.array([0.8, 0.0, 0.0]), 60.0),
            # (s M + D) [v, r] = 0, first row: v / r = -(M23 s + D23) / (M22 s + D22)
            (s_fast, np.array([0.0, -(M23 * s_fast + D23) / (M22 * s_fast + D22) * 0.002, 0.002]), 4.0),
            (s_slow, np.array([0.0, -(M23 * s_slow + D23) / (M22 * s_slow + D22) * 0.002, 0.002]), 100.0)):
        x = run(np.concatenate(([0.0, 0.0, 0.0], nu0)), np.zeros(6), 0.5, int(t_end / 0.5), p)
        np.testing.assert_allclose(x[3:], math.exp(s * t_end) * nu0, rtol=1e-8, atol=1e-13)


# ---- steady state and free decay ------------------------------------------------------------------
def test_constant_thrust_gives_steady_velocity_Dinv_tau():
    tau = np.array([1e6, 5e5, 0.0])
    # Surge: u = 1e6 / 1.5073e6 = 0.663437935...
    # Sway-yaw: det = 8.1687e6 * 1.2568e11 - (9.6979e8)^2 = 1.026642216e18 - 9.404926441e17
    #         = 8.61495719e16;  v = 1.2568e11 * 5e5 / det = 0.729429045...,
    #           r = -9.6979e8 * 5e5 / det = -0.005628524777...
    expected = np.array([0.663437935381145, 0.7294290454854832, -0.005628524777381976])
    # 4000 s = 33 time constants of the slowest mode (1 / 0.00822 s); RK4 substeps of 0.25 s are
    # stable (0.25 * 1.17 << 2.8) and keep the fixed point of the linear velocity dynamics exact.
    p = VesselParams(max_substep=0.25)
    x = run(np.zeros(6), np.concatenate((tau, np.zeros(3))), 10.0, 400, p)
    np.testing.assert_allclose(x[3:], expected, rtol=1e-9, atol=1e-12)
    # the environment input enters the same way as the thrust
    x2 = run(np.zeros(6), np.concatenate((np.zeros(3), tau)), 10.0, 400, p)
    np.testing.assert_allclose(x2[3:], expected, rtol=1e-9, atol=1e-12)


def test_surge_step_response_closed_form():
    # u(t) = (X / D11) (1 - exp(-D11 t / M11)); x(t) = (X / D11) (t - M11/D11 (1 - exp(-D11 t / M11)))
    X, D11, M11, t = 2e6, 1.5073e6, 9.1948e7, 50.0
    a = D11 / M11
    u_exp = X / D11 * (1 - math.exp(-a * t))
    x_exp = X / D11 * (t - (1 - math.exp(-a * t)) / a)
    x = run(np.zeros(6), np.array([X, 0, 0, 0, 0, 0.0]), 0.1, 500, VesselParams())
    assert x[3] == pytest.approx(u_exp, rel=1e-10)
    assert x[0] == pytest.approx(x_exp, rel=1e-10)
    np.testing.assert_array_equal(x[[1, 2, 4, 5]], 0.0)


def test_free_decay_matches_matrix_exponential(paper):
    nu0 = np.array([0.5, -0.3, 0.01])
    A = -np.linalg.solve(paper.M, paper.D)
    x = np.concatenate(([3.0, -2.0, 0.4], nu0))
    p = VesselParams()
    t = 0.0
    for t_next in (1.0, 5.0, 20.0, 100.0, 200.0):
        x = run(x, np.zeros(6), 0.5, int(round((t_next - t) / 0.5)), p)
        t = t_next
        np.testing.assert_allclose(x[3:], expm(A * t) @ nu0, rtol=1e-9, atol=1e-14)


def test_step_matches_solve_ivp_full_state():
    """Full nonlinear state (rotating heading) against an independent adaptive integrator."""
    x0 = np.array([-10.0, -5.0, math.radians(-10.0), 0.3, -0.2, 0.02])
    u = np.array([2e6, -1e6, 3e9, 1e5, 2e5, -5e8])
    x = run(x0, u, 0.1, 1000, VesselParams())
    sol = solve_ivp(f_typed, (0.0, 100.0), x0, args=(u,), method="DOP853", rtol=1e-11, atol=1e-12)
    assert abs(x[2] - x0[2]) > 1.0  # the heading really turns: the kinematics is nonlinear here
    np.testing.assert_allclose(x[:2], sol.y[:2, -1], atol=1e-8)
    np.testing.assert_allclose(x[2:], sol.y[2:, -1], atol=1e-10)


def test_result_independent_of_communication_step():
    # Inputs change every 1 s and are held in between, so every h below sees the same ZOH input.
    rng = np.random.default_rng(1)
    U = rng.normal(size=(60, 6)) * np.array([2e6, 2e6, 1e9, 5e5, 5e5, 1e8])
    x0 = np.concatenate((PAPER.eta0, [0.1, 0.0, 0.0]))
    p = VesselParams()
    xa, xb, xc = x0.copy(), x0.copy(), x0.copy()
    for u in U:
        xa = run(xa, u, 0.1, 10, p)
        xb = run(xb, u, 0.05, 20, p)
        xc = run(xc, u, 1.0, 1, p)
    assert np.abs(xa[:2] - x0[:2]).max() > 1.0  # the ship has moved
    np.testing.assert_allclose(xb[:2], xa[:2], atol=1e-8)
    np.testing.assert_allclose(xc[:2], xa[:2], atol=1e-8)
    np.testing.assert_allclose(xb[2:], xa[2:], atol=1e-10)
    np.testing.assert_allclose(xc[2:], xa[2:], atol=1e-10)


def test_step_rejects_nonpositive_h():
    for h in (0.0, -0.1):
        with pytest.raises(ValueError, match=rf"step size must be positive, got {h!r}"):
            vessel.step(np.zeros(6), np.zeros(6), h, VesselParams())


def test_step_does_not_mutate_state():
    x = np.array([1.0, 2.0, 0.3, 0.1, 0.0, 0.0])
    vessel.step(x, np.ones(6) * 1e5, 0.1, VesselParams())
    np.testing.assert_array_equal(x, [1.0, 2.0, 0.3, 0.1, 0.0, 0.0])


# ---- nominal model and mismatch ---------------------------------------------------------------------
def test_default_params_are_nominal(paper):
    p = VesselParams()
    assert p.is_nominal
    assert p.mass_scale == 1.0 and p.damping_scale == 1.0
    np.testing.assert_array_equal(p.d_quad, 0.0)
    np.testing.assert_array_equal(p.bias, 0.0)
    np.testing.assert_array_equal(p.M, paper.M)
    np.testing.assert_array_equal(p.D, paper.D)
    rng = np.random.default_rng(2)
    for _ in range(5):
        x = rng.normal(size=6)
        u = rng.normal(size=6) * 1e6
        np.testing.assert_allclose(vessel.rhs(0.0, x, u, p), f_typed(0.0, x, u), rtol=1e-12, atol=1e-18)


def test_mismatch_rhs_formula(paper):
    # M_true nu_dot + D_true nu = tau + tau_env - diag(d_quad) |nu| nu + bias
    p = VesselParams(mass_scale=1.3, damping_scale=0.7, d_quad=np.array([1e5, 2e5, 3e9]),
                     bias=np.array([1e4, -2e4, 3e6]))
    assert not p.is_nominal
    x = np.array([1.0, 2.0, 0.5, 0.4, -0.6, 0.02])
    u = np.array([1e6, 2e6, 3e8, -1e5, 5e4, 1e7])
    nu = x[3:]
    force = u[:3] + u[3:] - 0.7 * paper.D @ nu - np.array([1e5, 2e5, 3e9]) * np.abs(nu) * nu \
        + np.array([1e4, -2e4, 3e6])
    expected = np.concatenate((R_typed(0.5) @ nu, np.linalg.solve(1.3 * paper.M, force)))
    np.testing.assert_allclose(vessel.rhs(0.0, x, u, p), expected, rtol=1e-12)


# The catalogue's mismatch (systems/base/mismatch.toml, closed_loop.MISMATCH_DEMO), typed again:
# mass +10 %, linear damping -20 %, quadratic damping = D11, D22, D33 of eq. 45, constant load.
MASS_SCALE, DAMPING_SCALE = 1.1, 0.8
D_QUAD = np.array([1.5073e6, 8.1687e6, 1.2568e11])
BIAS = np.array([2.0e5, 2.0e5, 1.0e7])


def f_mismatch(t, x, u, mass_scale=MASS_SCALE, damping_scale=DAMPING_SCALE, d_quad=D_QUAD, bias=BIAS):
    """Eq. 1 of the mismatched vessel, typed again (module docstring of dpcosim.vessel):
    mass_scale M nu_dot + damping_scale D nu = tau + tau_env - diag(d_quad) |nu| nu + bias."""
    nu = x[3:]
    force = u[:3] + u[3:] - damping_scale * PAPER.D @ nu - d_quad * np.abs(nu) * nu + bias
    return np.concatenate((R_typed(x[2]) @ nu, np.linalg.solve(mass_scale * PAPER.M, force)))


def test_mismatched_step_matches_solve_ivp():
    """vessel.step of the catalogue's mismatched vessel against the typed model and scipy."""
    p = VesselParams(mass_scale=MASS_SCALE, damping_scale=DAMPING_SCALE, d_quad=D_QUAD, bias=BIAS)
    x0 = np.array([-10.0, -5.0, math.radians(-10.0), 1.2, -0.8, 0.03])
    u = np.array([-1e6, 2e6, -3e9, 1e5, -2e5, 5e8])
    x = run(x0, u, 0.5, 120, p)
    sol = solve_ivp(f_mismatch, (0.0, 60.0), x0, args=(u,), method="DOP853", rtol=1e-11, atol=1e-12)
    # the quadratic term matters here: without it (or with its sign flipped) the run is metres away
    off = solve_ivp(f_mismatch, (0.0, 60.0), x0, args=(u, MASS_SCALE, DAMPING_SCALE, -D_QUAD),
                    method="DOP853", rtol=1e-9, atol=1e-9)
    assert np.abs(off.y[:2, -1] - sol.y[:2, -1]).max() > 1.0
    np.testing.assert_allclose(x[:2], sol.y[:2, -1], atol=1e-7)
    np.testing.assert_allclose(x[2:], sol.y[2:, -1], atol=1e-10)


@pytest.mark.parametrize("u0", [0.9, -0.9])
def test_quadratic_surge_free_decay_closed_form(u0):
    # m u_dot = -d u - q |u| u  (pure surge, no load): with a = d / m, b = q / m, for u0 > 0
    #   u(t) = a u0 exp(-a t) / (a + b u0 (1 - exp(-a t))),  x(t) = ln(1 + b u0 (1 - exp(-a t)) / a) / b
    # and u, x odd in u0 (|u| u is odd). m = 1.1 M11, d = 0.8 D11, q = D11.
    m, d, q, t = 1.1 * 9.1948e7, 0.8 * 1.5073e6, 1.5073e6, 80.0
    a, b, w = d / m, q / m, abs(u0)
    e = math.exp(-a * t)
    u_exp = math.copysign(a * w * e / (a + b * w * (1 - e)), u0)
    x_exp = math.copysign(math.log(1 + b * w * (1 - e) / a) / b, u0)
    p = VesselParams(mass_scale=1.1, damping_scale=0.8, d_quad=np.array([q, 0.0, 0.0]))
    x = run(np.array([0.0, 0.0, 0.0, u0, 0.0, 0.0]), np.zeros(6), 1.0, int(t), p)
    assert x[3] == pytest.approx(u_exp, rel=1e-10)
    assert x[0] == pytest.approx(x_exp, rel=1e-10)
    # without the quadratic term the ship would still be doing 0.35 m/s: here 0.205
    assert abs(x[3]) < 0.7 * abs(u0) * e
    np.testing.assert_array_equal(x[[1, 2, 4, 5]], 0.0)


def test_quadratic_damping_steady_velocity():
    """Constant thrust: the steady velocity solves D_true nu + diag(d_quad) |nu| nu = tau + bias
    (fsolve in the test); in surge by hand, u = (-d + sqrt(d^2 + 4 q X)) / (2 q)."""
    from scipy.optimize import fsolve

    tau = np.array([1e6, -8e5, 2e8])
    Dt = DAMPING_SCALE * PAPER.D
    scale = np.array([1e6, 1e6, 1e9])                 # residual in units of the loads' size
    expected = fsolve(lambda nu: (Dt @ nu + D_QUAD * np.abs(nu) * nu - tau - BIAS) / scale,
                      np.linalg.solve(Dt, tau + BIAS), xtol=1e-14)
    assert np.abs(Dt @ expected + D_QUAD * np.abs(expected) * expected - tau - BIAS).max() < 1e-6
    d, q, X = 0.8 * 1.5073e6, 1.5073e6, 1e6 + 2e5
    assert expected[0] == pytest.approx((-d + math.sqrt(d * d + 4 * q * X)) / (2 * q), rel=1e-12)
    assert expected[1] < 0 and np.all(np.abs(expected) > 1e-3)
    p = VesselParams(mass_scale=MASS_SCALE, damping_scale=DAMPING_SCALE, d_quad=D_QUAD, bias=BIAS,
                     max_substep=0.25)
    # 3000 s: the slowest linearised mode is slower than the nominal 0.0082 1/s only by the mass (1.1)
    x = run(np.zeros(6), np.concatenate((tau, np.zeros(3))), 10.0, 300, p)
    np.testing.assert_allclose(x[3:], expected, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("kwargs", [
    dict(mass_scale=1.2), dict(damping_scale=0.8), dict(d_quad=np.array([1e6, 1e6, 1e10])),
    dict(bias=np.array([1e5, 0.0, 0.0])),
])
def test_mismatch_changes_response(kwargs):
    x0 = np.concatenate((PAPER.eta0, [0.5, 0.2, 0.005]))
    u = np.array([1e6, 1e6, 1e8, 0, 0, 0.0])
    nominal = run(x0, u, 1.0, 60, VesselParams())
    mismatched = run(x0, u, 1.0, 60, VesselParams(**kwargs))
    assert not VesselParams(**kwargs).is_nominal
    assert np.abs(mismatched[:2] - nominal[:2]).max() > 1e-2


@pytest.mark.parametrize("field, value", [
    ("mass_scale", 0.0), ("mass_scale", -1.0), ("mass_scale", float("nan")), ("mass_scale", float("inf")),
    ("damping_scale", 0.0), ("damping_scale", -1.0), ("damping_scale", float("inf")),
    ("max_substep", 0.0), ("max_substep", -0.01), ("max_substep", float("nan")),
])
def test_invalid_params_rejected(field, value):
    # the message names the field and the value
    with pytest.raises(ValueError, match=rf"^{field} must be positive and finite, got {value!r}$"):
        VesselParams(**{field: value})


def test_general_M_and_D_against_solve_ivp():
    """A vessel with fully coupled M and D (every entry non-zero, unlike eq. 44-45) and mismatch:
    vessel.step and vessel.rhs take the matrices as given, against the typed model and scipy."""
    M = np.array([[9e7, 4e6, -3e7], [4e6, 1.1e8, 8e8], [-3e7, 8e8, 1e11]])
    D = np.array([[1.6e6, 2e5, -4e6], [3e5, 8e6, 9e8], [-5e6, 1e9, 1.3e11]])
    d_quad, bias = np.array([1e6, 5e6, 1e11]), np.array([1e5, -2e5, 3e6])
    assert np.all(np.linalg.eigvalsh(M) > 0)
    p = VesselParams(M=M, D=D, mass_scale=1.2, damping_scale=0.9, d_quad=d_quad, bias=bias)
    x0 = np.array([1.0, -2.0, 0.3, 0.7, -0.5, 0.02])
    u = np.array([1e6, -5e5, 2e9, -2e5, 1e5, 1e8])

    def f(t, x):
        nu = x[3:]
        force = u[:3] + u[3:] - 0.9 * D @ nu - d_quad * np.abs(nu) * nu + bias
        return np.concatenate((R_typed(x[2]) @ nu, np.linalg.solve(1.2 * M, force)))

    np.testing.assert_allclose(vessel.rhs(0.0, x0, u, p), f(0.0, x0), rtol=1e-12)
    x = run(x0, u, 0.5, 60, p)
    sol = solve_ivp(f, (0.0, 30.0), x0, method="DOP853", rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(x[:2], sol.y[:2, -1], atol=1e-7)
    np.testing.assert_allclose(x[2:], sol.y[2:, -1], atol=1e-10)


def rk4_on_arrays(x, u, h, params):
    """Classical RK4 on the array RHS vessel.rhs, ceil(h / max_substep) equal substeps (the oracle)."""
    n = max(1, math.ceil(h / params.max_substep - 1e-9))
    dt = h / n
    x = np.array(x, dtype=float)
    for _ in range(n):
        k1 = vessel.rhs(0.0, x, u, params)
        k2 = vessel.rhs(0.0, x + 0.5 * dt * k1, u, params)
        k3 = vessel.rhs(0.0, x + 0.5 * dt * k2, u, params)
        k4 = vessel.rhs(0.0, x + dt * k3, u, params)
        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def test_scalar_rk4_is_the_array_rk4_to_rounding():
    """vessel.step (RK4 on Python floats, for speed) against the same RK4 written on arrays."""
    rng = np.random.default_rng(7)
    for i in range(300):
        p = VesselParams(mass_scale=rng.uniform(0.5, 2), damping_scale=rng.uniform(0.5, 2),
                         d_quad=rng.uniform(0, 1e7, 3) * (i % 2), bias=rng.normal(size=3) * 1e5,
                         max_substep=float(rng.choice([0.01, 0.03, 0.25])))
        x = rng.normal(size=6) * [10, 10, 2, 1, 1, 0.05]
        u = rng.normal(size=6) * [1e6, 1e6, 1e9, 1e5, 1e5, 1e8]
        h = float(rng.choice([0.1, 0.013, 0.5, 1.0]))
        np.testing.assert_allclose(vessel.step(x, u, h, p), rk4_on_arrays(x, u, h, p),
                                   rtol=1e-14, atol=1e-15)
