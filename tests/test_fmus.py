"""The four FMUs, simulated standalone by fmpy, against independent truth typed in this file.

* vessel: fmpy.simulate_fmu with sampled (ZOH) inputs, and the mismatched vessel (mass and damping
  scaled, quadratic damping, constant load) stepped with FMU2Slave, vs scipy.integrate.solve_ivp of
  eq. 1-2 typed in the test;
* environment: disturbance = "sf" vs eq. 46 typed in the test; "svd" vs eq. 32-40 typed in the test
  (Isherwood's rows typed at the relative wind angles the test puts the wind at);
* controllers: step-by-step with FMU2Slave vs the laws typed in the test: the PID of eq. 41 (sign
  erratum corrected) with the integral, the BCFAA law of eq. 7-16/27 with the fuzzy basis of
  eq. 21-24 rule by rule and theta advanced by eq. 30; the gains typed from eq. 8, 14, 42, 43;
* modelDescription: fmpy's validation, the variable contract of issue 2, unique module names.

No test here uses dpcosim (the FMUs' bundled copy or the package itself) as its reference: a wrong
model or law in dpcosim is a wrong FMU, and these tests see it.

fmpy loads pythonfmu FMUs into this interpreter; each runs on its private copy of the model package
(``dp_<name>_lib.dpcosim``).
"""

import itertools
import math
import re
import zipfile

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import PAPER, R_typed

NAMES = ("vessel", "environment", "controller_bcfaa", "controller_pid")
STATE = ("x", "y", "psi", "u", "v", "r")
THRUST = ("tau_x", "tau_y", "tau_n")
ENV = ("tau_env_x", "tau_env_y", "tau_env_n")
# the environment's other outputs (issue 22, docs/interface.md): parts of tau_env, WF motion, elevation, wind
ENV_PARTS = ("tau_wind_x", "tau_wind_y", "tau_wind_n", "tau_drift_x", "tau_drift_y", "tau_drift_n",
             "tau_current_x", "tau_current_y", "tau_current_n")
ENV_SEA = ("x_wf", "y_wf", "psi_wf", "wave_elevation", "wind_speed_true", "wind_direction_true")
ENV_ALL = ENV + ENV_PARTS + ENV_SEA


def f_typed(t, x, u):
    """Eq. 1-2 typed again: eta_dot = R(psi) nu ; M nu_dot + D nu = tau + tau_env."""
    nu = x[3:]
    return np.concatenate((R_typed(x[2]) @ nu, np.linalg.solve(PAPER.M, u[:3] + u[3:] - PAPER.D @ nu)))


def sampled_trajectory(n, h, seed=0):
    """A smooth but busy vessel-state signal sampled at t_k = k h (inputs for env / controllers)."""
    t = np.arange(n) * h
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, 6)
    x = np.stack([
        -10 + 8 * np.sin(0.05 * t + ph[0]),
        -5 + 6 * np.cos(0.04 * t + ph[1]),
        2.5 * np.sin(0.03 * t + ph[2]),                       # heading sweeps +-143 deg
        0.8 * np.sin(0.2 * t + ph[3]),
        0.5 * np.cos(0.15 * t + ph[4]),
        0.02 * np.sin(0.1 * t + ph[5]),
    ], axis=1)
    return t, x


# ---- vessel ------------------------------------------------------------------------------------
def test_vessel_fmu_matches_solve_ivp_on_zoh_inputs(fmus):
    import fmpy

    h, n = 0.1, 1000
    t = np.arange(n + 1) * h
    names = THRUST + ENV
    signals = np.zeros(n + 1, dtype=[("time", np.float64)] + [(k, np.float64) for k in names])
    signals["time"] = t
    signals["tau_x"] = 2e6 * np.sin(0.05 * t)
    signals["tau_y"] = 1e6 * np.cos(0.03 * t)
    signals["tau_n"] = 5e8 * np.sin(0.02 * t + 0.3)
    signals["tau_env_x"] = 1e5
    signals["tau_env_y"] = -2e5 * np.sin(0.1 * t)
    signals["tau_env_n"] = 1e7
    res = fmpy.simulate_fmu(str(fmus["vessel"]), start_time=0.0, stop_time=n * h, step_size=h,
                            output_interval=h, input=signals)
    assert len(res) == n + 1
    np.testing.assert_allclose(res["time"], t, atol=1e-12)

    # Independent reference: solve_ivp over each [t_k, t_k+1) with the input held at its t_k sample
    x = np.concatenate((PAPER.eta0, np.zeros(3)))
    ref = [x]
    for k in range(n):
        u = np.array([signals[name][k] for name in names])
        sol = solve_ivp(f_typed, (t[k], t[k + 1]), x, args=(u,), method="DOP853", rtol=1e-10, atol=1e-12)
        assert sol.success
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    got = np.stack([res[name] for name in STATE], axis=1)
    assert np.abs(got[:, 2] - got[0, 2]).max() > 0.5            # the heading really turns
    pos_err = np.abs(got[:, :2] - ref[:, :2]).max()
    print(f"\nvessel FMU vs solve_ivp (ZOH inputs, h = 0.1 s, 100 s): max position error "
          f"{pos_err:.3e} m, max heading error {np.abs(got[:, 2] - ref[:, 2]).max():.3e} rad, "
          f"max velocity error {np.abs(got[:, 3:5] - ref[:, 3:5]).max():.3e} m/s")
    assert pos_err < 1e-3
    assert np.abs(got[:, 2] - ref[:, 2]).max() < 1e-6
    assert np.abs(got[:, 3:] - ref[:, 3:]).max() < 1e-6


def f_mismatch_typed(t, x, u, ms, ds, dq, bias):
    """Eq. 1-2 with the mismatch of dpcosim/vessel.py's docstring, typed again:
    ms M nu_dot + ds D nu = tau + tau_env - diag(dq) |nu| nu + bias."""
    nu = x[3:]
    force = u[:3] + u[3:] - ds * (PAPER.D @ nu) - dq * np.abs(nu) * nu + bias
    return np.concatenate((R_typed(x[2]) @ nu, np.linalg.solve(ms * PAPER.M, force)))


def test_vessel_fmu_start_values_and_mismatch_match_solve_ivp(slave):
    """Start values and the mismatched vessel (the headline systems' kind: systems/base/mismatch.toml)
    against scipy's solve_ivp of the typed model, the inputs held over each step (ZOH)."""
    ms, ds = 1.2, 0.8
    dq = np.array([1.5e6, 8.0e6, 1.2e11])          # the quadratic term ~ the linear one at 1 m/s, 1 rad/s
    bias = np.array([1e4, -1e4, 1e6])
    x = np.array([3.0, -4.0, 0.5, 0.8, -0.6, 0.02])
    start = dict(x0=3.0, y0=-4.0, psi0=0.5, u0=0.8, v0=-0.6, r0=0.02, mass_scale=ms, damping_scale=ds,
                 d_quad_x=dq[0], d_quad_y=dq[1], d_quad_n=dq[2], bias_x=bias[0], bias_y=bias[1],
                 bias_n=bias[2])
    s = slave("vessel", start)
    got = np.array(s.get(*STATE))
    np.testing.assert_array_equal(got, x)
    h, n = 0.5, 40
    rng = np.random.default_rng(3)
    x_lin = x.copy()                                # the same run without the quadratic term
    err = np.zeros(6)
    for k in range(n):
        u = rng.normal(size=6) * np.array([1e6, 1e6, 1e9, 1e5, 1e5, 1e7])
        s.set(**dict(zip(THRUST + ENV, u)))
        np.testing.assert_array_equal(s.get(*STATE), got)          # no feedthrough in the vessel
        s.step(k * h, h)
        sol = solve_ivp(f_mismatch_typed, (k * h, (k + 1) * h), x, args=(u, ms, ds, dq, bias),
                        method="DOP853", rtol=1e-11, atol=1e-13)
        x = sol.y[:, -1]
        x_lin = solve_ivp(f_mismatch_typed, (k * h, (k + 1) * h), x_lin, args=(u, ms, ds, 0 * dq, bias),
                          method="DOP853", rtol=1e-11, atol=1e-13).y[:, -1]
        got = np.array(s.get(*STATE))
        err = np.maximum(err, np.abs(got - x))
    print(f"\nmismatched vessel FMU vs solve_ivp ({n} steps of {h} s): max |error| per state {err}")
    assert np.all(err < np.array([1e-7, 1e-7, 1e-9, 1e-9, 1e-9, 1e-10])), err
    # the quadratic damping really mattered (a sign error of it is far outside the tolerance)
    assert np.abs(x[3:5] - x_lin[3:5]).max() > 1e-2


def test_vessel_fmu_defaults_are_paper(slave):
    s = slave("vessel")
    np.testing.assert_allclose(s.get(*STATE), np.concatenate((PAPER.eta0, np.zeros(3))), rtol=1e-15)


# ---- environment ----------------------------------------------------------------------------------
def test_environment_fmu_sf_equals_eq_46_at_every_communication_point(fmus):
    import fmpy

    h, n = 0.1, 6000
    res = fmpy.simulate_fmu(str(fmus["environment"]), start_time=0.0, stop_time=n * h, step_size=h,
                            output_interval=h, start_values={"disturbance": "sf"})
    assert len(res) == n + 1
    t = np.arange(n + 1) * h
    np.testing.assert_allclose(res["time"], t, atol=1e-12)
    # eq. 46: R^T b = 1e6 [sin 1.5t, cos 1.5t, sin 1.5t], at the master's grid t_k = k h
    expected = np.array([[1e6 * math.sin(1.5 * tk), 1e6 * math.cos(1.5 * tk), 1e6 * math.sin(1.5 * tk)]
                         for tk in t])
    got = np.stack([res[name] for name in ENV], axis=1)
    err = np.abs(got - expected).max()
    print(f"\nenvironment FMU (sf) vs eq. 46 at {n + 1} communication points: max |difference| {err:.3e} N")
    assert err <= 1e-6   # i.e. 1e-12 of the 1e6 N amplitude (allows a 1-ulp difference of t)


# Isherwood (1972) rows typed from ../shared/data/isherwood1972_wind_coefficients.csv (Fossen 2011's
# table) at the relative wind angles the SVD test puts the wind at: A0..A6, B0..B6, C0..C5.
ISHERWOOD_ROWS = {
    0: ((2.152, -5.0, 0.243, -0.164, 0.0, 0.0, 0.0), (0.0,) * 7, (0.0,) * 6),
    90: ((0.355, 0.0, 0.0, 0.0, -0.247, 0.0, 0.018), (0.889, 0.0, 0.138, 0.0, 0.0, -0.66, 0.0),
         (0.2627, 0.0, 0.0, 0.0, 0.0, -0.508)),
    100: ((0.601, 0.0, 0.0, 0.0, -0.372, 0.0, -0.02), (0.799, 0.0, 0.155, 0.0, 0.0, -0.55, 0.0),
          (0.2102, 0.0, -0.0195, 0.0, 0.0335, -0.492)),
    120: ((0.564, 2.54, 0.0, 0.0, -0.748, 0.0, -0.024), (0.996, 0.0, 0.184, 0.0, -0.212, -0.66, 0.34),
          (0.0801, 0.0, -0.0311, 0.0, 0.074, -0.396)),
    180: ((-2.529, 3.76, -0.174, 0.128, 0.0, 1.55, 0.0), (0.0,) * 7, (0.0,) * 6),
}


def svd_typed(psi, u, gamma_deg, p):
    """Eq. 32-40 typed again for a ship at heading ``psi`` moving at surge speed ``u`` straight into
    (u > 0, gamma = 0) or across the wind, with the wind at relative angle ``gamma_deg`` (a tabulated
    row, or 95 deg: halfway between two rows, linear in the angle). Conventions of
    dpcosim/environment.py's docstring: directions are where the medium comes from (earth-fixed),
    angles from the bow positive to starboard; loads act along the flow."""
    wrap = lambda a: (a + math.pi) % (2 * math.pi) - math.pi
    # wind, eq. 33-34 (MSS sign convention of the table: CX = -(A sum), CY, CN = -sign(gamma) (B, C sums))
    a = abs(gamma_deg)
    terms = np.array([1.0, 2 * p["A_L"] / p["L"] ** 2, 2 * p["A_T"] / p["B"] ** 2, p["L"] / p["B"],
                      p["S"] / p["L"], p["C"] / p["L"]])
    def sums(row):
        A, B, C = (np.array(v) for v in ISHERWOOD_ROWS[row])
        return (A @ np.append(terms, p["masts"]), B @ np.append(terms, p["A_SS"] / p["A_L"]), C @ terms)
    if a in ISHERWOOD_ROWS:
        sA, sB, sC = sums(a)
    else:                                           # 95 deg: the mean of the 90 and 100 deg rows
        assert a == 95
        sA, sB, sC = (0.5 * (lo + hi) for lo, hi in zip(sums(90), sums(100)))
    sign = 1.0 if gamma_deg >= 0 else -1.0
    cx, cy, cn = -sA, -sign * sB, -sign * sC
    VR = p["wind_speed"] + u if gamma_deg == 0 else p["wind_speed"]   # head wind: the ship's speed adds
    q = 0.5 * p["rho_air"] * VR ** 2
    wind = np.array([q * cx * p["A_T"], q * cy * p["A_L"], q * cn * p["A_L"] * p["L"]])
    # waves, eq. 36-37 as printed (wave_drift_g = 0): chi = angle of the direction the waves travel to
    k = p["wave_length"] / p["L"]
    Cx = 0.05 - 0.2 * k + 0.75 * k ** 2 - 0.51 * k ** 3
    Cy = 0.46 + 6.83 * k - 15.65 * k ** 2 + 8.44 * k ** 3
    Cn = -0.11 + 0.68 * k - 0.79 * k ** 2 + 0.21 * k ** 3
    chi = wrap(math.radians(p["wave_direction_deg"]) - psi) + math.pi
    qw = 0.5 * p["rho_water"] * p["L"] * p["wave_amplitude"] ** 2
    wave = np.array([qw * Cx * math.cos(chi), qw * Cy * math.sin(chi), qw * Cn * math.sin(chi)])
    # current, eq. 40 with the documented coefficients C_X = -cx cos g, C_Y = -cy sin g, C_N = -cn sin 2g
    # on the underwater areas B draft and L draft
    g = wrap(math.radians(p["current_direction_deg"]) - psi)
    qc = 0.5 * p["rho_water"] * p["current_speed"] ** 2
    current = np.array([-qc * p["B"] * p["draft"] * p["current_cx"] * math.cos(g),
                        -qc * p["L"] * p["draft"] * p["current_cy"] * math.sin(g),
                        -qc * p["B"] * p["draft"] * p["L"] * p["current_cn"] * math.sin(2 * g)])
    return wind + wave + current


def test_environment_fmu_svd_equals_typed_eq_32_40(slave):
    """The SVD load (eq. 32) of the FMU at states where the relative wind is at tabulated rows of
    Isherwood's table (and once halfway between two), against eq. 33-40 typed above."""
    table1 = dict(B=39.2, L=185.0, A_L=320.0, A_T=1480.0, A_SS=3129.0, S=450.0, C=95.0, rho_water=1024.0)
    # the FMU's documented defaults (dpcosim.environment.EnvironmentParams), typed
    defaults = dict(table1, masts=1.0, rho_air=1.226, wind_speed=10.0, wind_direction_deg=30.0,
                    wave_amplitude=1.0, wave_length=100.0, wave_direction_deg=45.0, current_speed=0.5,
                    current_direction_deg=60.0, draft=11.0, current_cx=0.6, current_cy=0.8, current_cn=0.05)
    custom = dict(wind_speed=18.0, wind_direction_deg=200.0, wave_amplitude=2.0, wave_length=150.0,
                  wave_direction_deg=-30.0, current_speed=0.8, current_direction_deg=100.0, A_L=2500.0, C=90.0)
    h = 0.1
    for start in ({}, custom):
        p = {**defaults, **start}
        s = slave("environment", dict(start, disturbance="svd"))
        k = 0
        for gamma_deg in (0, 90, -90, 95, -120, 120, 180):
            for u in ((0.0, 1.5) if gamma_deg == 0 else (0.0,)):
                # the ship's heading that puts the wind at gamma_deg from the bow
                psi = (math.radians(p["wind_direction_deg"] - gamma_deg) + math.pi) % (2 * math.pi) - math.pi
                state = dict(x=5.0 * k, y=-3.0, psi=psi, u=u, v=0.0, r=0.01 * k)
                s.set(**state)
                got = np.array(s.get(*ENV))                 # direct feedthrough: the load of this state
                expected = svd_typed(psi, u, gamma_deg, p)
                np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-6,
                                           err_msg=f"start {start}, wind at {gamma_deg} deg, u = {u}")
                s.step(k * h, h)
                k += 1


def test_environment_fmu_none_is_zero(slave):
    s = slave("environment", {"disturbance": "none"})
    for k in range(5):
        s.set(x=1.0, y=2.0, psi=0.3, u=1.0, v=1.0, r=0.1)
        np.testing.assert_array_equal(s.get(*ENV), 0.0)
        s.step(k * 0.1, 0.1)


def test_environment_fmu_rejects_unknown_disturbance(refuse):
    raised, log = refuse("environment", {"disturbance": "storm"})
    assert raised is not None and raised.startswith("FMICallException: ")
    assert any("disturbance must be one of" in m and "'storm'" in m for _, m in log), log


IRREGULAR = {"sea": "irregular", "beaufort": 8, "gusts": 1, "seed": 7, "spreading_s": 2.0, "collinear": 1,
             "direction_deg": 90.0, "components": 150}


def run_env(s, n=40, h=0.5):
    rng = np.random.default_rng(3)
    out = []
    for k in range(n):
        s.set(x=rng.normal(), y=rng.normal(), psi=0.1 * rng.normal(), u=0.1, v=-0.1, r=0.001)
        out.append(s.get(*ENV_ALL))
        s.step(k * h, h)
    return np.array(out)


def test_environment_fmu_regular_parts_and_sea_outputs(slave):
    """Regular mode (the default): tau_env is the eq. 32 sum of the parts, the WF motion and the
    elevation are 0, the true wind is the constant one (10 m/s from 30 deg); sf and none: parts 0."""
    out = run_env(slave("environment"), n=5)
    parts = out[:, 3:12].reshape(-1, 3, 3).sum(axis=1)
    np.testing.assert_allclose(out[:, :3], parts, rtol=1e-12)
    np.testing.assert_array_equal(out[:, 12:16], 0.0)
    np.testing.assert_allclose(out[:, 16:], [[10.0, math.radians(30.0)]] * 5, rtol=1e-15)
    for mode in ("sf", "none"):
        np.testing.assert_array_equal(run_env(slave("environment", {"disturbance": mode}), n=3)[:, 3:], 0.0)


def test_environment_fmu_irregular_is_finite_reproducible_and_seeded(slave):
    a = run_env(slave("environment", IRREGULAR))
    b = run_env(slave("environment", IRREGULAR))
    c = run_env(slave("environment", dict(IRREGULAR, seed=8)))
    assert np.isfinite(a).all()
    np.testing.assert_array_equal(a, b)                               # same seed, same bits
    assert not np.array_equal(a[:, 3:], c[:, 3:])                     # another seed, another sea
    np.testing.assert_array_equal(a[:, 9:12], c[:, 9:12])             # ... but the same current
    parts = a[:, 3:12].reshape(-1, 3, 3).sum(axis=1)
    np.testing.assert_allclose(a[:, :3], parts, rtol=1e-12, atol=1e-6)
    for col in (4, 7, 12, 13, 14, 15, 16):                           # drift, wind, WF, elevation vary
        assert a[:, col].std() > 0, ENV_ALL[col]
    assert 0.5 < a[:, 15].std() < 5.0                                 # BF 8: Hs 5.7 m, std ~ 1.4 m
    # the FMU's sea is dpcosim.waves' sea of the same parameters
    from dpcosim import environment, waves
    p = environment.resolve_sea_state(environment.EnvironmentParams(), beaufort=8, direction_deg=90.0)
    sea = waves.IrregularSea(5.7, 10.0, 90.0, p, spreading_s=2.0, components=150, seed=7, gusts=True)
    assert sea.elevation(0.0, 0.0, 0.0) != 0.0
    rng = np.random.default_rng(3)
    x, y = rng.normal(), rng.normal()
    assert a[0, 15] == pytest.approx(sea.elevation(0.0, x, y), rel=1e-12)


def test_environment_fmu_irregular_state_survives_get_set_fmu_state(slave):
    s = slave("environment", IRREGULAR)
    h = 0.5
    for k in range(5):
        s.set(x=0.0, y=0.0, psi=0.0, u=0.0, v=0.0, r=0.0)
        s.step(k * h, h)
    state = s.fmu.getFMUstate()
    first = run_after(s, 5, h)
    s.fmu.setFMUstate(state)
    again = run_after(s, 5, h)
    s.fmu.freeFMUstate(state)
    np.testing.assert_array_equal(again, first)
    assert np.abs(first[-1] - first[0]).max() > 0


def run_after(s, k0, h, n=5):
    out = []
    for k in range(k0, k0 + n):
        s.set(x=0.5, y=-0.5, psi=0.2, u=0.0, v=0.0, r=0.0)
        out.append(s.get(*ENV_ALL))
        s.step(k * h, h)
    return np.array(out)


@pytest.mark.parametrize("start, message", [
    ({"sea": "stormy"}, "sea must be one of ('regular', 'irregular'), got sea = 'stormy'"),
    ({"sea": "irregular", "hs": -1.0, "tp": 8.0}, "hs = -1.0 is outside its range"),
    ({"sea": "irregular", "hs": 3.0, "tp": 0.0}, "hs > 0 needs tp > 0 [s], got hs=3.0, tp=0.0"),
    ({"sea": "irregular", "wave_length": 0.0}, "tp = 0.0 (from wave_length = 0.0)"),
    ({"sea": "irregular", "peak_factor": 0.5}, "peak_factor = 0.5: JONSWAP's gamma must be >= 1"),
    ({"sea": "irregular", "components": 0}, "components = 0 is outside its range [1, 2000]"),
    ({"sea": "irregular", "components": 2001}, "components = 2001 is outside its range [1, 2000]"),
    ({"sea": "irregular", "disturbance": "sf"}, "sea = 'irregular' needs disturbance = 'svd'"),
    ({"gusts": 1}, "gusts = 1 needs sea = 'irregular'"),
    ({"wind_speed": -5.0}, "wind_speed = -5.0 is outside its range"),
    ({"beaufort": 12}, "beaufort = 12 is outside its range [0, 11]"),
])
def test_environment_fmu_refuses_bad_sea_input_naming_it(refuse, start, message):
    """Refused when leaving initialisation, the log naming the parameter and the value."""
    raised, log = refuse("environment", start)
    assert raised is not None and "fmi2ExitInitializationMode failed" in raised
    assert any(message in m for status, m in log if status == 3), log      # fmi2Error


# ---- controllers --------------------------------------------------------------------------------
def test_pid_fmu_equals_typed_eq_41_with_integral(slave):
    """tau = -R(psi)^T (KP e + KI int e + KD e_dot) - tau_env (eq. 41, sign erratum corrected, SPEC
    section 4), e = eta - eta_d with the heading wrapped, e_dot = R(psi) nu, the integral by the
    rectangle rule over each step: typed here, the gains typed from eq. 42 (the FMU's defaults) and
    eq. 43."""
    h, n = 0.1, 300
    t, X = sampled_trajectory(n, h, seed=2)
    ff = np.stack([1e5 * np.sin(0.1 * t), 2e5 * np.cos(0.07 * t), 1e7 * np.sin(0.05 * t)], axis=1)
    eq42 = dict(KP=(6.5e5, 7.5e5, 6.5e8), KI=(1e1, 1e1, 10.1), KD=(3.5e6, 10.5e6, 7e9))
    eq43 = dict(KP=(4.6e5, 14.2e5, 8.1e8), KI=(10.0, 0.5, 0.4), KD=(3.0e6, 7.4e6, 3.5e9))
    eta_d = (2.0, -1.0, math.radians(170.0))
    cases = [({}, eq42, (0.0, 0.0, 0.0)),
             ({**{f"{g}_{a}": v for g, vals in eq43.items() for a, v in zip(("x", "y", "psi"), vals)},
               "x_d": eta_d[0], "y_d": eta_d[1], "psi_d": eta_d[2]}, eq43, eta_d)]
    for start, gains, setpoint in cases:
        KP, KI, KD = (np.diag(gains[g]) for g in ("KP", "KI", "KD"))
        s = slave("controller_pid", start)
        integral = np.zeros(3)
        wrapped = False
        for k in range(n):
            eta, nu = X[k, :3], X[k, 3:]
            e = eta - np.array(setpoint)
            e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
            wrapped |= abs(eta[2] - setpoint[2]) > math.pi
            R = R_typed(eta[2])
            expected = -R.T @ (KP @ e + KI @ integral + KD @ (R @ nu)) - ff[k]
            s.set(**dict(zip(STATE, X[k])), **dict(zip(ENV, ff[k])))
            np.testing.assert_allclose(s.get(*THRUST), expected, rtol=1e-12, atol=1e-6)
            s.step(t[k], h)
            integral = integral + e * h
        assert np.abs(integral).max() > 10.0   # the integral term did matter
    assert wrapped                             # and the heading error was wrapped (psi_d = 170 deg)


def xi_rule_by_rule(x, n_sets):
    """Eq. 21-24 typed rule by rule: inputs scaled from section 4's domains to [-3, 3] (saturated),
    n_sets Gaussians per input, centres equally spaced on [-3, 3], width = their spacing (the
    project's reading, SPEC section 4); a rule's strength is the product of its inputs' memberships
    (eq. 22), normalised over all n_sets^6 rules (eq. 24)."""
    domain = np.array([30.0, 30.0, math.pi / 2, 10.0, 10.0, 1.0])
    s = np.clip(3.0 * np.asarray(x) / domain, -3.0, 3.0)
    centres = np.linspace(-3.0, 3.0, n_sets)
    width = 6.0 / (n_sets - 1)
    mu = np.exp(-(((s[:, None] - centres[None, :]) / width) ** 2))      # (6, n_sets)
    rules = np.array(list(itertools.product(range(n_sets), repeat=6)))  # (n_sets^6, 6)
    strength = np.prod(mu[np.arange(6)[None, :], rules], axis=1)
    return strength / strength.sum()


def bcfaa_typed(eta, nu, theta, ff, K1, K2, eta_d, xi):
    """Eq. 7, 8, 16/27 typed: z1 = eta - eta_d (heading wrapped), alpha1 = R^T (-K1 z1),
    z2 = nu - alpha1, alpha1_dot = dR^T/dt (-K1 z1) + R^T (-K1 R nu), and
    tau = M alpha1_dot + D nu + theta^T xi - R^T z1 - K2 z2 - tau_env. Returns (tau, z2)."""
    psi, r = eta[2], nu[2]
    z1 = np.asarray(eta) - np.asarray(eta_d)
    z1[2] = (z1[2] + math.pi) % (2 * math.pi) - math.pi
    R = R_typed(psi)
    c, s_ = math.cos(psi), math.sin(psi)
    dRT = r * np.array([[-s_, c, 0.0], [-c, -s_, 0.0], [0.0, 0.0, 0.0]])   # d R(psi)^T / dt
    K1, K2 = np.diag(K1), np.diag(K2)
    alpha1 = R.T @ (-K1 @ z1)
    z2 = np.asarray(nu) - alpha1
    alpha1_dot = dRT @ (-K1 @ z1) + R.T @ (-K1 @ (R @ nu))
    tau = PAPER.M @ alpha1_dot + PAPER.D @ nu + theta.T @ xi - R.T @ z1 - K2 @ z2 - ff
    return tau, z2


def test_bcfaa_fmu_equals_typed_eq_7_30_with_adaptation(slave):
    """The BCFAA FMU over a few steps against the law (eq. 7, 8, 16/27), the fuzzy basis rule by rule
    (eq. 21-24) and the adaptive law theta_dot = -Gamma xi z2^T (eq. 30, explicit Euler over each
    step), all typed in the test: the paper's gains (K1 eq. 8, K2 eq. 14; the FMU's defaults, with
    5 sets = 15625 rules) and a custom set on 3 sets."""
    h = 0.1
    t, X = sampled_trajectory(40, h, seed=4)
    ff = np.stack([1e5 * np.sin(0.1 * t), 2e5 * np.cos(0.07 * t), 1e7 * np.sin(0.05 * t)], axis=1)
    custom = dict(K1_x=0.05, K1_y=0.3, K1_psi=0.2, K2_u=5e7, K2_v=2e8, K2_r=3e9, gamma_x=3e9,
                  gamma_y=2e9, gamma_n=5e11, x_d=1.0, y_d=-2.0, psi_d=0.4, n_sets=3)
    cases = [  # (start values, K1, K2, Gamma, eta_d, sets, steps)
        ({}, (0.1, 0.2, 0.3), (1e8, 1e8, 1e10), (1e9, 1e9, 1e11), (0.0, 0.0, 0.0), 5, 12),
        (custom, (0.05, 0.3, 0.2), (5e7, 2e8, 3e9), (3e9, 2e9, 5e11), (1.0, -2.0, 0.4), 3, 40)]
    for start, K1, K2, gamma, eta_d, n_sets, n in cases:
        s = slave("controller_bcfaa", start)
        theta = np.zeros((n_sets ** 6, 3))
        for k in range(n):
            eta, nu = X[k, :3], X[k, 3:]
            xi = xi_rule_by_rule(X[k], n_sets)
            expected, z2 = bcfaa_typed(eta, nu, theta, ff[k], K1, K2, eta_d, xi)
            s.set(**dict(zip(STATE, X[k])), **dict(zip(ENV, ff[k])))
            got = np.array(s.get(*THRUST))
            # the law is a sum of terms up to ~1e9 N (m) that cancel: compare to their size
            scale = np.abs(PAPER.M).max() * 1e-2 + np.abs(np.diag(K2)).max()
            np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12 * scale,
                                       err_msg=f"start {start}, step {k}")
            s.step(t[k], h)
            theta = theta - h * np.outer(xi, np.array(gamma) * z2)          # eq. 30, explicit Euler
        # adaptation really moved the output: theta = 0 would be off by far more than the tolerance
        frozen, _ = bcfaa_typed(eta, nu, 0 * theta, ff[k], K1, K2, eta_d, xi)
        assert np.abs(expected - frozen).max() > 1e3


@pytest.mark.parametrize("name, inputs, outputs", [
    ("vessel", THRUST + ENV, STATE),
    ("controller_pid", STATE + ENV, THRUST),
    ("controller_bcfaa", STATE + ENV, THRUST),
])
def test_get_set_fmu_state_restores_internal_state(slave, name, inputs, outputs):
    s = slave(name)
    h = 0.1
    rng = np.random.default_rng(5)
    scale = {"tau_x": 1e6, "tau_y": 1e6, "tau_n": 1e9, "tau_env_x": 1e5, "tau_env_y": 1e5, "tau_env_n": 1e7,
             "x": 10, "y": 10, "psi": 1, "u": 1, "v": 1, "r": 0.05}
    U = [{k: rng.normal() * scale[k] for k in inputs} for _ in range(20)]
    for k in range(10):
        s.set(**U[k])
        s.step(k * h, h)
    state = s.fmu.getFMUstate()
    first = []
    for k in range(10, 20):
        s.set(**U[k])
        first.append(s.get(*outputs))
        s.step(k * h, h)
    first.append(s.get(*outputs))
    s.fmu.setFMUstate(state)
    again = []
    for k in range(10, 20):
        s.set(**U[k])
        again.append(s.get(*outputs))
        s.step(k * h, h)
    again.append(s.get(*outputs))
    s.fmu.freeFMUstate(state)
    np.testing.assert_array_equal(np.array(again), np.array(first))
    assert np.abs(np.array(first)[-1] - np.array(first)[0]).max() > 0   # the state did evolve


# ---- modelDescription and packaging -----------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validate_reports_no_problem(fmus, name):
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(fmus[name]))
    assert problems == [], problems


CONTRACT = {
    "vessel": (THRUST + ENV, STATE, False),
    "environment": (STATE, ENV_ALL, True),
    "controller_bcfaa": (STATE + ENV, THRUST, True),
    "controller_pid": (STATE + ENV, THRUST, True),
}


@pytest.mark.parametrize("name", NAMES)
def test_variable_contract(fmus, name):
    from fmpy import read_model_description

    md = read_model_description(str(fmus[name]))
    inputs, outputs, feedthrough = CONTRACT[name]
    by_causality = {}
    for v in md.modelVariables:
        by_causality.setdefault(v.causality, []).append(v.name)
        if v.type == "Real":
            assert v.unit, f"{name}.{v.name} has no unit"
        assert v.description, f"{name}.{v.name} has no description"
    assert sorted(by_causality["input"]) == sorted(inputs)
    assert sorted(by_causality["output"]) == sorted(outputs)
    units = {u.name for u in md.unitDefinitions}
    assert all(v.unit in units for v in md.modelVariables if v.type == "Real")
    assert sorted(u.variable.name for u in md.outputs) == sorted(outputs)
    assert sorted(u.variable.name for u in md.initialUnknowns) == sorted(outputs)
    for u in md.outputs:
        deps = sorted(d.name for d in u.dependencies)
        assert deps == (sorted(inputs) if feedthrough else []), (u.variable.name, deps)
    assert md.coSimulation.canGetAndSetFMUstate
    assert md.defaultExperiment is not None
    if name == "environment":
        params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
        assert params["disturbance"].type == "String" and params["disturbance"].start == "svd"
        assert float(params["current_speed"].start) == 0.5
        assert {"wind_speed", "wind_direction_deg"} <= set(params)


def test_module_names_inside_fmus_are_unique(fmus):
    modules, libs = {}, {}
    absolute = re.compile(r"^\s*(from|import)\s+dpcosim\b", re.M)
    for name in NAMES:
        with zipfile.ZipFile(fmus[name]) as z:
            modules[name] = z.read("resources/slavemodule.txt").decode().strip()
            tops = {p.split("/")[1] for p in z.namelist() if p.startswith("resources/") and p.count("/") >= 2}
            libs[name] = sorted(t for t in tops if t.endswith("_lib"))
            # the bundled model package must import itself relatively, never as top-level 'dpcosim'
            for p in z.namelist():
                if p.startswith("resources/") and p.endswith(".py") and "/pythonfmu/" not in p:
                    assert not absolute.search(z.read(p).decode()), f"{name}: {p} imports dpcosim absolutely"
        assert len(libs[name]) == 1, libs[name]
    assert len(set(modules.values())) == 4, modules
    assert len({tuple(v) for v in libs.values()}) == 4, libs
    # and none of them is the test process's own package name
    assert "dpcosim" not in modules.values()
