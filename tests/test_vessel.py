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


@pytest.mark.parametrize("name", ["M", "D"])
def test_matrices_symmetric_positive_definite(paper, name):
    A = getattr(paper, name)
    np.testing.assert_array_equal(A, A.T)
    np.linalg.cholesky(A)  # raises LinAlgError unless positive definite
    assert np.all(np.linalg.eigvalsh(A) > 0)


def test_eigenvalues_of_minus_Minv_D(paper):
    ev = np.sort(np.linalg.eigvals(-np.linalg.solve(paper.M, paper.D)).real)
    # surge decouples: -D11/M11 = -1.5073e6 / 9.1948e7 = -0.0163929612...
    assert -1.5073e6 / 9.1948e7 == pytest.approx(-0.01639296, rel=1e-6)
    np.testing.assert_allclose(ev, [-1.1746, -0.01639, -0.00822], rtol=2e-3)
    # sway-yaw block: det(s M + D) = 0 -> (M22 s + D22)(M33 s + D33) - (M23 s + D23)^2 = 0
    a = 9.1948e7 * 1.0724e11 - 9.6979e8**2
    b = 9.1948e7 * 1.2568e11 + 8.1687e6 * 1.0724e11 - 2 * 9.6979e8 * 9.6979e8
    c = 8.1687e6 * 1.2568e11 - 9.6979e8**2
    roots = np.sort(np.roots([a, b, c]).real)
    np.testing.assert_allclose(roots, [ev[0], ev[2]], rtol=1e-10)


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
        with pytest.raises(ValueError):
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


@pytest.mark.parametrize("kwargs", [dict(mass_scale=0.0), dict(damping_scale=-1.0),
                                    dict(mass_scale=float("nan")), dict(max_substep=0.0)])
def test_invalid_params_rejected(kwargs):
    with pytest.raises(ValueError):
        VesselParams(**kwargs)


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
