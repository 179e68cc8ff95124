"""The vessel FMU and a co-simulation of a catalogue system, held to physics outside vessel.py.

The FMUs carry their own copy of dpcosim, so comparing them with dpcosim.vessel confirms the wiring,
not the model. Here the oracle is eq. 1 of the mismatched vessel typed in the test (module docstring
of dpcosim.vessel; the catalogue's mismatch of systems/base/mismatch.toml typed again) and
integrated by scipy's solve_ivp over every communication step with the step's inputs held (ZOH),
as the FMU holds them.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import PAPER, R_typed

# systems/base/mismatch.toml as documented: mass +10 %, linear damping -20 %, quadratic damping equal
# to D11, D22, D33 of eq. 45, constant unmodelled load
MISMATCH = {"mass_scale": 1.1, "damping_scale": 0.8, "d_quad_x": 1.5073e6, "d_quad_y": 8.1687e6,
            "d_quad_n": 1.2568e11, "bias_x": 2.0e5, "bias_y": 2.0e5, "bias_n": 1.0e7}
D_QUAD = np.array([1.5073e6, 8.1687e6, 1.2568e11])
BIAS = np.array([2.0e5, 2.0e5, 1.0e7])
STATE = ("x", "y", "psi", "u", "v", "r")


def f_mismatch(t, x, u, d_quad=D_QUAD):
    """1.1 M nu_dot + 0.8 D nu = tau + tau_env - diag(d_quad) |nu| nu + bias; eta_dot = R(psi) nu."""
    nu = x[3:]
    force = u[:3] + u[3:] - 0.8 * PAPER.D @ nu - d_quad * np.abs(nu) * nu + BIAS
    return np.concatenate((R_typed(x[2]) @ nu, np.linalg.solve(1.1 * PAPER.M, force)))


def zoh_step(x, u, h, d_quad=D_QUAD):
    sol = solve_ivp(f_mismatch, (0.0, h), x, args=(u, d_quad), method="DOP853", rtol=1e-11, atol=1e-12)
    return sol.y[:, -1]


def test_catalogue_systems_run_the_documented_mismatch():
    from orchestration import system

    for name in ("bcfaa_svd", "bcfaa_sf", "pid_svd", "pid_sf", "bcfaa_svd_nodelay_mismatch"):
        start = system.load(name).components["vessel"].start
        assert {k: start[k] for k in MISMATCH} == MISMATCH, name


def test_vessel_fmu_in_a_typed_pd_loop_matches_solve_ivp(slave):
    """The vessel FMU with the catalogue's mismatch, in closed loop with a PD law typed here (body
    frame, computed from the FMU's outputs at each communication point, held over the step), against
    the same loop with the typed model integrated by solve_ivp. The quadratic term is a third of the
    damping force at the start; with its sign flipped the ship ends up metres away."""
    from orchestration import system

    x0 = np.array([-10.0, -5.0, math.radians(-10.0), 1.0, -0.6, 0.01])
    start = dict(system.load("bcfaa_svd").components["vessel"].start)
    start.update(dict(zip(("x0", "y0", "psi0", "u0", "v0", "r0"), x0)))
    s = slave("vessel", start)
    Kp, Kd = np.array([4e5, 4e5, 4e8]), np.array([6e6, 6e6, 6e9])
    env = np.array([-5e4, 1e5, 2e6])                  # a constant environment load, body frame

    def pd(x):
        return -(R_typed(x[2]).T @ (Kp * x[:3])) - Kd * x[3:]

    h, t = 1.0, 0.0
    xo = x0.copy()                                    # the oracle's closed loop
    xf = x0.copy()                                    # a flipped quadratic term, for scale
    for k in range(60):
        xs = s.get(*STATE)
        np.testing.assert_allclose(xs[:2], xo[:2], atol=1e-6, err_msg=f"t = {t}")
        np.testing.assert_allclose(xs[2:], xo[2:], atol=1e-9, err_msg=f"t = {t}")
        tau = pd(xs)
        s.set(**dict(zip(("tau_x", "tau_y", "tau_n", "tau_env_x", "tau_env_y", "tau_env_n"),
                         np.concatenate((tau, env)))))
        s.step(t, h)
        xo = zoh_step(xo, np.concatenate((pd(xo), env)), h)
        xf = zoh_step(xf, np.concatenate((pd(xf), env)), h, -D_QUAD)
        t += h
    np.testing.assert_allclose(s.get(*STATE)[:2], xo[:2], atol=1e-6)
    assert np.abs(xf[:2] - xo[:2]).max() > 1.0


def test_bcfaa_svd_cosimulation_vessel_matches_solve_ivp(tmp_path):
    """A short co-simulation (15 s) of bcfaa_svd (BCFAA + predictor, SVD loads, the mismatched vessel):
    replaying the recorded delivered thrust and environment load of every step through the typed
    model reproduces the recorded vessel state. Started at 1 m/s ahead so that the quadratic
    damping is a large part of the force."""
    from orchestration.run import run_system

    x0 = {"vessel.u0": 1.0, "vessel.v0": -0.5, "vessel.r0": 0.005}
    res = run_system("bcfaa_svd", out=tmp_path, stop_time=15.0, plot=False, start=x0).results
    X = np.column_stack([res[f"vessel.{n}"] for n in STATE])
    U = np.column_stack([res[f"vessel.{n}"] for n in
                         ("tau_x", "tau_y", "tau_n", "tau_env_x", "tau_env_y", "tau_env_n")])
    h = float(res["time"][1] - res["time"][0])
    assert h == pytest.approx(0.1) and len(X) == 151
    np.testing.assert_allclose(X[0], [-10.0, -5.0, math.radians(-10.0), 1.0, -0.5, 0.005])
    assert np.any(U[:, :3] != 0.0) and np.all(U[:, :3][:100] == 0.0)   # thrust arrives after T = 10 s
    x, xf = X[0].copy(), X[0].copy()
    for k in range(len(X) - 1):
        x = zoh_step(x, U[k], h)
        xf = zoh_step(xf, U[k], h, -D_QUAD)
    np.testing.assert_allclose(X[-1, :2], x[:2], atol=1e-6)
    np.testing.assert_allclose(X[-1, 2:], x[2:], atol=1e-9)
    assert np.abs(xf[:2] - x[:2]).max() > 1.0
