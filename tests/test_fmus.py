"""The four FMUs, simulated standalone by fmpy, against independent truth and their pure models.

* vessel: fmpy.simulate_fmu with sampled (ZOH) inputs vs scipy.integrate.solve_ivp of eq. 1-2 typed
  in the test;
* environment: disturbance = "sf" vs eq. 46 typed in the test; "svd" vs dpcosim.environment;
* controllers: step-by-step with FMU2Slave vs dpcosim.pid / dpcosim.bcfaa, the integral and theta
  advanced in the test;
* modelDescription: fmpy's validation, the variable contract of issue 2, unique module names.

fmpy loads pythonfmu FMUs into this interpreter; each runs on its private copy of the model package
(``dp_<name>_lib.dpcosim``), independent of the ``dpcosim`` the tests import.
"""

import math
import re
import zipfile

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import PAPER, R_typed
from dpcosim import bcfaa, environment, pid, vessel
from dpcosim.fuzzy import FuzzyBasis

NAMES = ("vessel", "environment", "controller_bcfaa", "controller_pid")
STATE = ("x", "y", "psi", "u", "v", "r")
THRUST = ("tau_x", "tau_y", "tau_n")
ENV = ("tau_env_x", "tau_env_y", "tau_env_n")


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


def test_vessel_fmu_start_values_and_mismatch_equal_pure_model(slave):
    start = dict(x0=3.0, y0=-4.0, psi0=0.5, u0=0.2, v0=-0.1, r0=0.01, mass_scale=1.2,
                 damping_scale=0.8, d_quad_x=1e5, d_quad_y=2e5, d_quad_n=1e10, bias_x=1e4,
                 bias_y=-1e4, bias_n=1e6)
    s = slave("vessel", start)
    p = vessel.VesselParams(mass_scale=1.2, damping_scale=0.8, d_quad=np.array([1e5, 2e5, 1e10]),
                            bias=np.array([1e4, -1e4, 1e6]))
    x = np.array([3.0, -4.0, 0.5, 0.2, -0.1, 0.01])
    np.testing.assert_array_equal(s.get(*STATE), x)
    h = 0.2
    rng = np.random.default_rng(3)
    for k in range(50):
        u = rng.normal(size=6) * np.array([1e6, 1e6, 1e9, 1e5, 1e5, 1e7])
        s.set(**dict(zip(THRUST + ENV, u)))
        np.testing.assert_array_equal(s.get(*STATE), x)            # no feedthrough in the vessel
        s.step(k * h, h)
        x = vessel.step(x, u, h, p)
        np.testing.assert_allclose(s.get(*STATE), x, rtol=1e-13, atol=1e-13)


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


def test_environment_fmu_svd_equals_pure_model(slave):
    h, n = 0.1, 200
    t, X = sampled_trajectory(n, h, seed=1)
    cases = [({}, environment.EnvironmentParams()),
             (dict(wind_speed=18.0, wind_direction_deg=200.0, wave_amplitude=2.0, wave_length=150.0,
                   wave_direction_deg=-30.0, current_speed=0.8, current_direction_deg=100.0, A_L=2500.0,
                   C=90.0),
              environment.EnvironmentParams(wind_speed=18.0, wind_direction_deg=200.0, wave_amplitude=2.0,
                                            wave_length=150.0, wave_direction_deg=-30.0, current_speed=0.8,
                                            current_direction_deg=100.0, A_L=2500.0, C=90.0))]
    for start, p in cases:
        s = slave("environment", dict(start, disturbance="svd"))
        for k in range(n):
            s.set(**dict(zip(STATE, X[k])))
            # direct feedthrough: the load at t_k is that of the state set at t_k
            np.testing.assert_allclose(s.get(*ENV), environment.svd_load(X[k, :3], X[k, 3:], p),
                                       rtol=1e-12, atol=1e-9)
            s.step(t[k], h)


def test_environment_fmu_none_is_zero(slave):
    s = slave("environment", {"disturbance": "none"})
    for k in range(5):
        s.set(x=1.0, y=2.0, psi=0.3, u=1.0, v=1.0, r=0.1)
        np.testing.assert_array_equal(s.get(*ENV), 0.0)
        s.step(k * 0.1, 0.1)


def test_environment_fmu_rejects_unknown_disturbance(slave):
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException):
        slave("environment", {"disturbance": "storm"})


# ---- controllers --------------------------------------------------------------------------------
def test_pid_fmu_equals_pure_pid_with_integral(slave):
    h, n = 0.1, 300
    t, X = sampled_trajectory(n, h, seed=2)
    ff = np.stack([1e5 * np.sin(0.1 * t), 2e5 * np.cos(0.07 * t), 1e7 * np.sin(0.05 * t)], axis=1)
    gains = dict(KP=PAPER.KP_delay, KI=PAPER.KI_delay, KD=PAPER.KD_delay)
    eta_d = np.array([2.0, -1.0, math.radians(170.0)])
    cases = [({}, pid.PIDParams()),
             ({**{f"{g}_{a}": v for g, vals in gains.items() for a, v in zip(("x", "y", "psi"), vals)},
               "x_d": eta_d[0], "y_d": eta_d[1], "psi_d": eta_d[2]},
              pid.PIDParams(**gains, eta_d=eta_d))]
    for start, p in cases:
        s = slave("controller_pid", start)
        integral = np.zeros(3)
        for k in range(n):
            eta, nu = X[k, :3], X[k, 3:]
            s.set(**dict(zip(STATE, X[k])), **dict(zip(ENV, ff[k])))
            np.testing.assert_allclose(s.get(*THRUST), pid.control(eta, nu, integral, ff[k], p),
                                       rtol=1e-12, atol=1e-6)
            s.step(t[k], h)
            e = eta - p.eta_d
            e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
            integral = integral + e * h                                 # rectangle rule, ZOH
        assert np.abs(integral).max() > 10.0   # the integral term did matter


def test_bcfaa_fmu_equals_pure_bcfaa_with_adaptation(slave):
    h, n = 0.1, 40
    t, X = sampled_trajectory(n, h, seed=4)
    ff = np.stack([1e5 * np.sin(0.1 * t), 2e5 * np.cos(0.07 * t), 1e7 * np.sin(0.05 * t)], axis=1)
    custom = dict(K1_x=0.05, K1_y=0.3, K1_psi=0.2, K2_u=5e7, K2_v=2e8, K2_r=3e9, gamma_x=3e9,
                  gamma_y=2e9, gamma_n=5e11, x_d=1.0, y_d=-2.0, psi_d=0.4, n_sets=3)
    cases = [({}, bcfaa.BCFAAParams()),
             (custom, bcfaa.BCFAAParams(K1=np.array([0.05, 0.3, 0.2]), K2=np.array([5e7, 2e8, 3e9]),
                                        gamma=np.array([3e9, 2e9, 5e11]), eta_d=np.array([1.0, -2.0, 0.4]),
                                        basis=FuzzyBasis(n_sets=3)))]
    for start, p in cases:
        s = slave("controller_bcfaa", start)
        theta = bcfaa.initial_theta(p)
        for k in range(n):
            eta, nu = X[k, :3], X[k, 3:]
            s.set(**dict(zip(STATE, X[k])), **dict(zip(ENV, ff[k])))
            expected = bcfaa.control(eta, nu, theta, ff[k], p)
            got = s.get(*THRUST)
            np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-6)
            s.step(t[k], h)
            theta = theta + h * bcfaa.theta_dot(eta, nu, p)            # explicit Euler over [t_k, t_k+h)
        # adaptation really moved the output: theta = 0 would be off by far more than the tolerance
        frozen = bcfaa.control(eta, nu, 0 * theta, ff[k], p)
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
    "environment": (STATE, ENV, True),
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
