"""dpcosim.closed_loop against loops built here from independent truth.

The oracle of most tests is a closed loop written out in this file:

* the laws typed from the paper: PID as SPEC section 4 states it (eq. 41 with the sign erratum,
  e_dot = R nu), BCFAA eq. 7-8/14 and 21-24/27/30 from tests/bcfaa_typed.py;
* the vessel of eq. 1 (with the mismatch of dpcosim.vessel's docstring) integrated by scipy's
  DOP853 at rtol 1e-12 (or, where a test sets the RK4 substep, classical RK4 typed here);
* the input delay by hand: the thrust on channel i over [t_k, t_k + h) is the command of step
  k - n_i, 0 (or the given ``history0`` row) before;
* the measurement latency by hand: the controller sees the state of step k - l, 0 before;
* the SF load typed from eq. 46, the SVD load from dpcosim.environment (its own tests hold it).

The compensated loops replay dpcosim.predictor's Predictor (held by tests/test_predictor*.py) with
the typed laws, the typed eq. 30 at the predicted states, and, as a physics check, the Artstein
property: with equal delays on the nominal model the compensated loop is the delay-free one shifted
by the delay. Short horizons (at most 2 s) and small fuzzy bases: the file runs in ~2 s.
"""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bcfaa_typed import bcfaa_typed, wrap, xi_typed
from conftest import PAPER, R_typed
from dpcosim import bcfaa, closed_loop as cl, pid
from dpcosim.environment import EnvironmentParams, load as env_load
from dpcosim.fuzzy import FuzzyBasis
from dpcosim.predictor import Predictor
from dpcosim.vessel import VesselParams

ROOT = Path(__file__).resolve().parent.parent

# the mismatch of MISMATCH_DEMO as its docstring states it: +10 % mass, -20 % linear damping,
# quadratic damping equal to the linear one at 1 m/s (1 rad/s), 2e5 N / 2e5 N / 1e7 N m bias
MISMATCH_TYPED = dict(mass=1.1, damp=0.8, d_quad=np.diag(PAPER.D).copy(), bias=np.array([2e5, 2e5, 1e7]))
NOMINAL = dict(mass=1.0, damp=1.0, d_quad=np.zeros(3), bias=np.zeros(3))


# ---- the vessel (eq. 1, dpcosim.vessel's mismatch), integrated by scipy or typed RK4 ------------------
def rhs_typed(x, force_in, vessel):
    """M_true nu_dot + D_true nu = tau + tau_env - d_quad |nu| nu + bias,  eta_dot = R(psi) nu."""
    nu = x[3:]
    force = force_in - vessel["damp"] * PAPER.D @ nu - vessel["d_quad"] * np.abs(nu) * nu + vessel["bias"]
    return np.concatenate((R_typed(x[2]) @ nu, np.linalg.solve(vessel["mass"] * PAPER.M, force)))


def scipy_step(vessel):
    def step(x, force, h):
        sol = solve_ivp(lambda t, z: rhs_typed(z, force, vessel), (0.0, h), x, method="DOP853",
                        rtol=1e-12, atol=1e-14)
        return sol.y[:, -1]
    return step


def rk4_step(vessel, dt):
    """Classical RK4 with equal substeps of at most ``dt`` [s]."""
    def step(x, force, h):
        n = max(1, math.ceil(h / dt - 1e-9))
        d = h / n
        for _ in range(n):
            k1 = rhs_typed(x, force, vessel)
            k2 = rhs_typed(x + 0.5 * d * k1, force, vessel)
            k3 = rhs_typed(x + 0.5 * d * k2, force, vessel)
            k4 = rhs_typed(x + d * k3, force, vessel)
            x = x + d / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x
    return step


# ---- the laws, typed ---------------------------------------------------------------------------
def pid_typed(KP, KI, KD, eta_d, h):
    """(law, advance, advance at the predicted states) of the PID of SPEC section 4."""
    def err(eta):
        e = np.asarray(eta, dtype=float) - eta_d
        return np.array([e[0], e[1], wrap(e[2])])

    def law(integral, eta, nu, ff):
        R = R_typed(eta[2])
        return -R.T @ (KP * err(eta) + KI * integral + KD * (R @ nu)) - ff

    def advance(integral, eta, nu):
        return integral + h * err(eta)             # rectangle rule over [t_k, t_k + h)

    def advance_p(integral, eta_p, nu_p):          # component j: the error at the state predicted to T_j
        return integral + h * np.array([err(eta_p[j])[j] for j in range(3)])

    return law, advance, advance_p


def bcfaa_laws(gamma, n_sets, eta_d, h):
    """(law, advance, advance at the predicted states) of eq. 27 / 30 (tests/bcfaa_typed.py)."""
    def law(theta, eta, nu, ff):
        return bcfaa_typed(eta, nu, theta, ff, gamma, n_sets, eta_d=eta_d)[0]

    def advance(theta, eta, nu):
        return theta + h * bcfaa_typed(eta, nu, theta, np.zeros(3), gamma, n_sets, eta_d=eta_d)[1]

    def advance_p(theta, eta_p, nu_p):             # column j: eq. 30 at the state predicted to T_j
        new = theta.copy()
        for j in range(3):
            new[:, j] += h * bcfaa_typed(eta_p[j], nu_p[j], theta, np.zeros(3), gamma, n_sets,
                                         eta_d=eta_d)[1][:, j]
        return new

    return law, advance, advance_p


def sf_typed(t, eta, nu):
    """Eq. 46 (body frame)."""
    return 1e6 * np.array([math.sin(1.5 * t), math.cos(1.5 * t), math.sin(1.5 * t)])


def mooring(t, eta, nu):
    """A load that depends on t, eta and nu elementwise (a soft mooring, a damper, a swell)."""
    return (-np.array([2e6, 3e6, 4e8]) * np.asarray(eta) - np.array([1e6, 1e6, 1e8]) * np.asarray(nu)
            + np.array([3e5, -2e5, 1e7]) * math.cos(0.7 * t))


def hand_loop(laws, state, *, K, h, n, eta0, nu0=(0.0, 0.0, 0.0), load=None, ff=False, lat=0,
              history0=None, integrate, pred=None):
    """The closed loop of SPEC section 6, written out: see the module docstring."""
    law, advance, advance_p = laws
    load = load or (lambda t, eta, nu: np.zeros(3))
    X = np.full((K + 1, 6), np.nan)
    cmd, dlv, env, what = (np.full((K + 1, 3), np.nan) for _ in range(4))
    epred = np.full((K + 1, 3, 3), np.nan)
    pstate = pred.initial_state() if pred is not None else None
    x = np.concatenate((np.asarray(eta0, dtype=float), np.asarray(nu0, dtype=float)))
    diverged = False
    for k in range(K + 1):
        X[k] = x
        w = np.asarray(load(k * h, x[:3].copy(), x[3:].copy()), dtype=float)
        y = x if lat == 0 else (X[k - lat] if k >= lat else np.zeros(6))    # latency l: x(t_(k-l)), 0 before
        f = w if ff else np.zeros(3)
        if pred is None:
            u = law(state, y[:3], y[3:], f)
        else:
            u, eta_p, nu_p = pred.command(pstate, y[:3], y[3:], lambda e, v: law(state, e, v, f), load=w)
            what[k] = pred.observe(pstate, y[3:])
            epred[k] = eta_p
        if not np.all(np.isfinite(u)):
            diverged = True
            break
        cmd[k], env[k] = u, w
        for i in range(3):                   # the delay line: u_i[k - n_i], else history0 / 0
            m = k - n[i]
            dlv[k, i] = cmd[m, i] if m >= 0 else (0.0 if history0 is None else history0[-m - 1][i])
        if k == K:
            break
        x = integrate(x, dlv[k] + w, h)
        if pred is None:
            state = advance(state, y[:3], y[3:])
        else:
            state = advance_p(state, eta_p, nu_p)
            pstate = pred.update(pstate, y[:3], y[3:], u, load=w)
        if not np.all(np.isfinite(x)):
            diverged = True
            break
    return dict(x=X, tau_cmd=cmd, tau_delivered=dlv, tau_env=env, w_hat=what, eta_pred=epred,
                state=state, diverged=diverged)


def same(actual, expected, rel=1e-9):
    """Equal NaN pattern and shape; elsewhere |a - b| <= rel * (largest |b| of the column)."""
    a = np.asarray(actual, dtype=float)
    b = np.asarray(expected, dtype=float)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    a2 = np.nan_to_num(a).reshape(a.shape[0], -1)
    b2 = np.nan_to_num(b).reshape(b.shape[0], -1)
    scale = np.max(np.abs(b2), axis=0)
    scale[scale == 0] = 1.0
    worst = float(np.max(np.abs(a2 - b2) / scale)) if a2.size else 0.0
    assert worst <= rel, f"relative error {worst:.3e} > {rel:.1e}"


def error_typed(X, eta_d):
    e = X[:, :3] - eta_d
    e[:, 2] = [wrap(v) if np.isfinite(v) else v for v in e[:, 2]]
    return e


def check_run(run, hand, eta_d, rel=1e-9):
    for key in ("t", "x", "e", "tau_cmd", "tau_delivered", "tau_env", "w_hat", "eta_pred"):
        assert run[key].dtype == np.float64, key         # float arrays (NaN-padded), not objects
    for key in ("x", "tau_cmd", "tau_delivered", "tau_env", "eta_pred"):
        same(run[key], hand[key], rel)
    # the load observer divides the one-step residual of nu by Gamma_nu ~ h / M: it magnifies the
    # ~1e-12 difference between the vessel's RK4 and scipy's solution about 1e3 times
    same(run["w_hat"], hand["w_hat"], 1e3 * rel)
    same(run["e"], error_typed(hand["x"], eta_d), rel)
    assert run["diverged"] is hand["diverged"]


# ---- PID, uncompensated ---------------------------------------------------------------------------
PID_ETA_D = np.array([2.0, -1.0, 3.0])


def pid_ctrl():
    return cl.PIDController(pid.PIDParams(KP=PAPER.KP_delay.copy(), KI=PAPER.KI_delay.copy(),
                                          KD=PAPER.KD_delay.copy(), eta_d=PID_ETA_D.copy()))


def pid_laws(h=0.1):
    return pid_typed(PAPER.KP_delay, PAPER.KI_delay, PAPER.KD_delay, PID_ETA_D, h)


def test_pid_run_equals_the_typed_loop_with_the_delay_line_by_hand():
    """PID (eq. 43 gains), SF load (eq. 46) not fed forward (the default), per-channel delays 0.3 /
    0.1 / 0.2 s, a heading error of -6 rad (wrapped to 0.283 rad in the law and in ``e``), moving start."""
    eta0, nu0 = np.array([-10.0, -5.0, -3.0]), np.array([0.1, -0.05, 0.002])
    run = cl.simulate(pid_ctrl(), "sf", (0.3, 0.1, 0.2), eta0=eta0, nu0=nu0, stop_time=2.0)
    hand = hand_loop(pid_laws(), np.zeros(3), K=20, h=0.1, n=(3, 1, 2), eta0=eta0, nu0=nu0,
                     load=sf_typed, integrate=scipy_step(NOMINAL))
    assert np.allclose(run["t"], 0.1 * np.arange(21), rtol=0, atol=1e-12)
    check_run(run, hand, PID_ETA_D)
    same(run["controller_state"][None], hand["state"][None])
    assert run["delay_steps"].tolist() == [3, 1, 2]
    assert run["diverged"] is False
    # the delay line itself: nothing on channel i before T_i, then the command of T_i earlier
    assert np.all(run["tau_delivered"][:3, 0] == 0) and np.all(run["tau_delivered"][:1, 1] == 0)
    assert np.array_equal(run["tau_delivered"][3:, 0], run["tau_cmd"][:-3, 0])
    assert np.array_equal(run["tau_delivered"][2:, 2], run["tau_cmd"][:-2, 2])
    assert abs(run["e"][0, 2] - (-6.0 + 2 * math.pi)) < 1e-12


def test_pid_initial_integral_is_taken_as_floats():
    """controller_state0 (the PID integral, here integers) starts the typed loop's integral."""
    eta0 = np.array([-3.0, 2.0, 0.1])
    run = cl.simulate(pid_ctrl(), "sf", (0.2, 0.1, 0.1), eta0=eta0, stop_time=1.0,
                      controller_state0=np.array([30, -20, 4]))
    hand = hand_loop(pid_laws(), np.array([30.0, -20.0, 4.0]), K=10, h=0.1, n=(2, 1, 1), eta0=eta0,
                     load=sf_typed, integrate=scipy_step(NOMINAL))
    check_run(run, hand, PID_ETA_D)
    same(run["controller_state"][None], hand["state"][None])


@pytest.mark.parametrize("lat", [1, 3])
def test_measurement_latency_by_hand(lat):
    """latency l: the controller at t_k sees x(t_(k-l)), zeros before (the connection's initial
    value); a zero delay on yaw (its command acts at once)."""
    eta0, nu0 = np.array([-4.0, 3.0, 0.2]), np.array([0.05, 0.02, -0.001])
    run = cl.simulate(pid_ctrl(), "sf", (0.1, 0.2, 0.0), eta0=eta0, nu0=nu0, stop_time=1.5,
                      latency_steps=lat)
    hand = hand_loop(pid_laws(), np.zeros(3), K=15, h=0.1, n=(1, 2, 0), eta0=eta0, nu0=nu0,
                     load=sf_typed, lat=lat, integrate=scipy_step(NOMINAL))
    check_run(run, hand, PID_ETA_D)
    assert np.array_equal(run["tau_delivered"][:, 2], run["tau_cmd"][:, 2])


def test_negative_latency_is_refused_with_its_value():
    with pytest.raises(ValueError, match=r"^latency_steps must be >= 0, got -2$"):
        cl.simulate(pid_ctrl(), "none", (0.1, 0.1, 0.1), stop_time=0.2, latency_steps=-2)


def test_history0_feeds_the_delay_line_before_the_first_command_arrives():
    """history0 row l-1 = u[-l]: channel i receives history0[n_i - k - 1, i] at steps k < n_i."""
    hist = 1e6 * np.array([[1.0, -2.0, 30.0], [-0.5, 4.0, -10.0], [2.5, 7.0, 20.0]])
    eta0 = np.array([-3.0, 2.0, 0.1])
    run = cl.simulate(pid_ctrl(), "none", (0.3, 0.1, 0.2), eta0=eta0, stop_time=1.0, history0=hist)
    hand = hand_loop(pid_laws(), np.zeros(3), K=10, h=0.1, n=(3, 1, 2), eta0=eta0, history0=hist,
                     integrate=scipy_step(NOMINAL))
    check_run(run, hand, PID_ETA_D)
    assert run["tau_delivered"][:3, 0].tolist() == [hist[2, 0], hist[1, 0], hist[0, 0]]


def test_true_delays_act_on_the_plant_and_the_assumption_is_unused_without_compensation():
    """true_delays set the plant's delay line; uncompensated, the assumed ``delays`` (here not even
    on the grid) and the predictor options are not used (no predictor is built)."""
    eta0 = np.array([-3.0, 2.0, 0.1])
    run = cl.simulate(pid_ctrl(), "sf", delays=(0.05, 0.05, 0.05), true_delays=(0.2, 0.0, 0.1),
                      eta0=eta0, stop_time=1.0, predictor_options={"future": "neither"})
    hand = hand_loop(pid_laws(), np.zeros(3), K=10, h=0.1, n=(2, 0, 1), eta0=eta0, load=sf_typed,
                     integrate=scipy_step(NOMINAL))
    check_run(run, hand, PID_ETA_D)
    assert run["delay_steps"].tolist() == [2, 0, 1]


# ---- BCFAA, uncompensated ---------------------------------------------------------------------------
BC_ETA_D = np.array([1.0, 0.5, 0.1])
GAMMA = np.array([1e9, 1e9, 1e11])


def test_bcfaa_adaptive_run_with_feedforward_on_a_mismatched_vessel_equals_the_typed_loop():
    """BCFAA eq. 27/30 on a 3-set basis (729 rules), a load depending on t, eta and nu fed forward
    (eq. 14/16), the mismatched vessel, theta(0) given as an integer C-ordered array."""
    params = bcfaa.BCFAAParams(basis=FuzzyBasis(n_sets=3), eta_d=BC_ETA_D.copy(), gamma=GAMMA.copy())
    theta0 = (np.arange(729 * 3).reshape(729, 3) % 7 - 3) * 1000       # int64, C order
    theta0_copy = theta0.copy()
    vp = VesselParams(mass_scale=1.1, damping_scale=0.8, d_quad=np.diag(PAPER.D).copy(),
                      bias=np.array([2e5, 2e5, 1e7]))
    eta0, nu0 = np.array([-6.0, 4.0, -0.3]), np.array([0.2, -0.1, 0.01])
    run = cl.simulate(cl.BCFAAController(params), mooring, (0.2, 0.3, 0.1), vessel_params=vp,
                      eta0=eta0, nu0=nu0, stop_time=1.5, feedforward=True, controller_state0=theta0)
    hand = hand_loop(bcfaa_laws(GAMMA, 3, BC_ETA_D, 0.1), theta0.astype(float), K=15, h=0.1, n=(2, 3, 1),
                     eta0=eta0, nu0=nu0, load=mooring, ff=True, integrate=scipy_step(MISMATCH_TYPED))
    check_run(run, hand, BC_ETA_D)
    same(run["controller_state"], hand["state"])
    assert np.array_equal(theta0, theta0_copy)                         # the caller's theta is untouched
    assert run["controller_state"].flags.f_contiguous


def test_own_state_is_a_private_column_major_float_copy():
    ctrl = cl.BCFAAController(bcfaa.BCFAAParams(basis=FuzzyBasis(n_sets=2)))
    given = np.arange(64 * 3).reshape(64, 3)
    own = ctrl.own_state(given)
    assert own.flags.f_contiguous and own.dtype == np.float64 and own is not given
    assert np.array_equal(own, given)
    own[0, 0] = -1.0
    assert given[0, 0] == 0


def test_advance_predicted_is_eq_30_at_each_channels_predicted_state_in_place():
    """Column j of theta moves by h (-gamma_j xi(P_j) z2_j(P_j)) (eq. 30 at P_j = (eta_p[j], nu_p[j]),
    typed), updated in place (the loop's own copy, BCFAAController.own_state)."""
    params = bcfaa.BCFAAParams(basis=FuzzyBasis(n_sets=3), eta_d=BC_ETA_D.copy(), gamma=GAMMA.copy())
    ctrl = cl.BCFAAController(params)
    rng = np.random.default_rng(7)
    theta = ctrl.own_state(rng.normal(size=(729, 3)) * 1e5)
    eta_p = np.array([[-5.0, 2.0, 0.3], [4.0, -1.0, -0.2], [1.0, 6.0, 0.5]])
    nu_p = np.array([[0.3, -0.2, 0.01], [-0.1, 0.4, 0.02], [0.2, 0.1, -0.03]])
    expected = bcfaa_laws(GAMMA, 3, BC_ETA_D, 0.1)[2](theta.copy(), eta_p, nu_p)
    out = ctrl.advance_predicted(theta, eta_p, nu_p, 0.1)
    assert out is theta
    same(out, expected, 1e-12)


# ---- disturbances ------------------------------------------------------------------------------------
def test_svd_load_with_default_and_given_environment_parameters():
    """The SVD load at every step is environment.load at the state of that step, with
    EnvironmentParams() by default and the given parameters otherwise."""
    eta0, nu0 = np.array([-3.0, 2.0, 0.4]), np.array([0.3, -0.2, 0.01])
    for p in (None, EnvironmentParams(wind_speed=20.0, wind_direction_deg=60.0, current_speed=1.0)):
        run = cl.simulate(pid_ctrl(), "svd", (0.2, 0.1, 0.1), eta0=eta0, nu0=nu0, stop_time=0.6,
                          env_params=p)
        pp = p or EnvironmentParams()
        expected = [env_load("svd", 0.1 * k, run["x"][k, :3], run["x"][k, 3:], pp) for k in range(7)]
        same(run["tau_env"], expected, 1e-14)
    with_default = cl.simulate(pid_ctrl(), "svd", (0.2, 0.1, 0.1), eta0=eta0, nu0=nu0, stop_time=0.0)
    assert not np.allclose(run["tau_env"][0], with_default["tau_env"][0])


# ---- divergence ----------------------------------------------------------------------------------------
def test_a_non_finite_command_stops_the_run_and_pads_with_nan():
    """The load (fed forward) becomes NaN at t = 0.4 s: the command of that step is not finite, the
    run stops there; the states up to it are recorded, the rest is NaN."""
    def load(t, eta, nu):
        return np.full(3, np.nan) if t > 0.35 else sf_typed(t, eta, nu)

    eta0 = np.array([-3.0, 2.0, 0.1])
    run = cl.simulate(pid_ctrl(), load, (0.1, 0.1, 0.1), eta0=eta0, stop_time=1.0, feedforward=True)
    hand = hand_loop(pid_laws(), np.zeros(3), K=10, h=0.1, n=(1, 1, 1), eta0=eta0, load=load, ff=True,
                     integrate=scipy_step(NOMINAL))
    assert hand["diverged"] and np.isfinite(hand["x"][4]).all() and np.isnan(hand["x"][5]).all()
    assert np.isnan(hand["tau_env"][4]).all() and np.isnan(hand["tau_delivered"][4]).all()
    check_run(run, hand, PID_ETA_D)
    assert run["diverged"] is True


def test_a_non_finite_state_stops_the_run():
    def load(t, eta, nu):
        return np.array([np.inf, 0.0, 0.0]) if t > 0.15 else np.zeros(3)

    run = cl.simulate(pid_ctrl(), load, (0.5, 0.5, 0.5), eta0=(1.0, 1.0, 0.0), stop_time=1.0)
    assert run["diverged"] is True
    assert np.isfinite(run["x"][:3]).all() and np.isnan(run["x"][3:]).all()
    assert np.isnan(run["tau_cmd"][3:]).all() and np.isfinite(run["tau_cmd"][:3]).all()


@pytest.mark.parametrize("eta0, limit, stops", [
    ((-10.0, -5.0, 0.0), 7.0, True),     # |x| beyond the limit, |y| not
    ((1.0, -8.0, 0.0), 7.0, True),       # |y| beyond, |x| and |psi| not
    ((1.0, 2.0, 3.0), 2.5, False),       # only the heading is beyond (it is not a position)
    ((-10.0, 0.0, 0.0), 10.0, False),    # exactly at the limit: not beyond
])
def test_diverge_limit_on_x_and_y(eta0, limit, stops):
    """At rest with no thrust yet (delays beyond the run) and no load, the state stays eta0 exactly;
    the run stops after the first step when |x| or |y| exceeds the limit."""
    run = cl.simulate(pid_ctrl(), "none", (1.0, 1.0, 1.0), eta0=eta0, stop_time=0.5, diverge_limit=limit)
    assert run["diverged"] is stops
    assert np.array_equal(run["x"][0], np.concatenate((eta0, np.zeros(3))))
    if stops:
        assert np.isnan(run["x"][1:]).all() and np.isfinite(run["tau_cmd"][0]).all()
        assert np.isnan(run["tau_cmd"][1:]).all()
    else:
        assert np.array_equal(run["x"][-1], run["x"][0])


def test_default_diverge_limit_is_10_km():
    """A constant surge force (closed form x(t) = F/d (t - (1 - e^(-t d/m)) / d/m) from rest, no thrust
    yet) chosen so that x(1 s) = 10000.5 m: the default limit (1e4 m, the docstring) stops the run at
    that step; x(0.9 s) ~ 8100 m does not."""
    m, d = PAPER.M[0, 0], PAPER.D[0, 0]
    lam = d / m
    F = 10000.5 * d / (1.0 - (1.0 - math.exp(-lam)) / lam)
    run = cl.simulate(pid_ctrl(), lambda t, eta, nu: np.array([F, 0.0, 0.0]), (5.0, 5.0, 5.0),
                      eta0=(0.0, 0.0, 0.0), stop_time=2.0)
    assert run["diverged"] is True
    assert 7000 < run["x"][9, 0] < 1e4 and np.isnan(run["x"][10:]).all()


# ---- defaults ---------------------------------------------------------------------------------------------
def test_defaults_are_the_catalogue_experiment_and_the_paper_case():
    """Default horizon and step: the catalogue's base experiment (systems/base/dp.toml); delays the
    paper's T (section 4); start at eta0 of section 4 at rest; no load, uncompensated."""
    with open(ROOT / "systems" / "base" / "dp.toml", "rb") as f:
        exp = tomllib.load(f)["experiment"]
    run = cl.simulate(pid_ctrl(), vessel_params=VesselParams(max_substep=0.1))
    assert len(run["t"]) == round(exp["stop_time"] / exp["step_size"]) + 1
    assert abs(run["t"][-1] - exp["stop_time"]) < 1e-9 and abs(run["t"][1] - exp["step_size"]) < 1e-15
    assert run["delay_steps"].tolist() == list(np.rint(PAPER.T / exp["step_size"]).astype(int))
    assert np.array_equal(run["x"][0], np.concatenate((PAPER.eta0, np.zeros(3))))
    assert np.all(run["tau_env"] == 0) and np.isnan(run["w_hat"]).all()     # no load, no predictor


# ---- compensated loops ------------------------------------------------------------------------------
def const_load(t, eta, nu):
    return np.array([4e5, -3e5, 2e7])


def test_compensated_pid_replays_the_predictor_with_the_measured_load():
    """PID through the predictor (h = 0.05 s, delays 0.15 / 0.05 / 0.1 s), the measured load used by
    the predictor (use_measured_load) but not fed forward, fast observer and filter, mismatched
    vessel: commands, predictions, observer estimate and states as the replay."""
    h = 0.05
    opts = dict(use_measured_load=True, observer_time_constant=0.5, filter_time_constant=0.3)
    eta0, nu0 = np.array([-4.0, 3.0, 0.2]), np.array([0.05, 0.02, -0.001])
    run = cl.simulate(pid_ctrl(), const_load, (0.15, 0.05, 0.1), compensate=True, h=h, stop_time=1.0,
                      eta0=eta0, nu0=nu0, predictor_options=opts,
                      vessel_params=VesselParams(mass_scale=1.1, damping_scale=0.8,
                                                 d_quad=np.diag(PAPER.D).copy(), bias=np.array([2e5, 2e5, 1e7])))
    hand = hand_loop(pid_laws(h), np.zeros(3), K=20, h=h, n=(3, 1, 2), eta0=eta0, nu0=nu0, load=const_load,
                     integrate=scipy_step(MISMATCH_TYPED), pred=Predictor((0.15, 0.05, 0.1), h, **opts))
    check_run(run, hand, PID_ETA_D)
    same(run["controller_state"][None], hand["state"][None])
    assert np.all(np.isfinite(run["w_hat"])) and np.any(run["w_hat"] != 0)


def test_compensated_bcfaa_replays_the_predictor_with_latency_and_true_delays():
    """BCFAA (64 rules, adaptive) through the predictor assuming 0.2 / 0.1 / 0.3 s on a plant with
    0.3 / 0.1 / 0.2 s and one step of measurement latency, measured load used by the predictor only."""
    params = bcfaa.BCFAAParams(basis=FuzzyBasis(n_sets=2), eta_d=BC_ETA_D.copy(), gamma=GAMMA.copy())
    opts = dict(use_measured_load=True)
    eta0 = np.array([-6.0, 4.0, -0.3])
    run = cl.simulate(cl.BCFAAController(params), mooring, (0.2, 0.1, 0.3), compensate=True, stop_time=1.2,
                      eta0=eta0, true_delays=(0.3, 0.1, 0.2), latency_steps=1, predictor_options=opts)
    hand = hand_loop(bcfaa_laws(GAMMA, 2, BC_ETA_D, 0.1), np.zeros((64, 3)), K=12, h=0.1, n=(3, 1, 2),
                     eta0=eta0, load=mooring, lat=1, integrate=scipy_step(NOMINAL),
                     pred=Predictor((0.2, 0.1, 0.3), 0.1, **opts))
    check_run(run, hand, BC_ETA_D)
    same(run["controller_state"], hand["state"])


def test_compensated_loop_with_equal_delays_is_the_delay_free_loop_shifted():
    """Artstein: equal delays T = 0.3 s, nominal vessel, no load: the compensated PID loop rests at
    eta0 until T, then x_comp(t + T) = x_nodelay(t) (the delay-free typed loop, scipy)."""
    eta0 = np.array([-4.0, 3.0, 0.2])
    run = cl.simulate(pid_ctrl(), "none", (0.3, 0.3, 0.3), compensate=True, eta0=eta0, stop_time=1.5)
    free = hand_loop(pid_laws(), np.zeros(3), K=12, h=0.1, n=(0, 0, 0), eta0=eta0,
                     integrate=scipy_step(NOMINAL))
    assert np.array_equal(run["x"][:4], np.tile(np.concatenate((eta0, np.zeros(3))), (4, 1)))
    same(run["x"][3:], free["x"], 1e-8)


# ---- helpers: prediction error, IAE, ideal bound ------------------------------------------------------
def test_prediction_error_by_hand():
    """err[k, j] = eta_pred[k, j, j] - x[k + n_j, j] (heading wrapped), NaN where t_k + T_j is past the
    run; max |err| over t_k >= t_from, with the sample at t_from itself included."""
    rng = np.random.default_rng(3)
    K, n = 9, np.array([2, 1, 3])
    X = 0.1 * rng.normal(size=(K, 6))
    X[:, 2] = rng.uniform(-0.5, 0.5, K)
    P = 0.1 * rng.normal(size=(K, 3, 3))
    P[:, 2, 2] = rng.uniform(-0.5, 0.5, K)
    P[1, 2, 2] = X[1 + n[2], 2] + 5.0        # wrapped: 5 - 2 pi
    for j in range(3):                       # the largest error of every channel at k = 4
        P[4, j, j] = X[4 + n[j], j] + (3.0 if j == 2 else 50.0)
    run = {"t": 0.1 * np.arange(K), "x": X, "eta_pred": P, "delay_steps": n}
    expected = np.full((K, 3), np.nan)
    for k in range(K):
        for j in range(3):
            if k + n[j] < K:
                d = P[k, j, j] - X[k + n[j], j]
                expected[k, j] = wrap(d) if j == 2 else d
    worst, err = cl.prediction_error(run)
    same(err, expected, 1e-15)
    assert worst.shape == (3,)
    same(worst[None], np.nanmax(np.abs(expected), axis=0)[None], 1e-15)
    worst4, _ = cl.prediction_error(run, t_from=run["t"][4])
    same(worst4[None], np.abs(expected[4])[None], 1e-15)
    worst5, _ = cl.prediction_error(run, t_from=run["t"][5])
    assert np.all(worst5 < worst4)


def test_iae_is_the_trapezoid_of_abs_e_up_to_t_end():
    t = 0.1 * np.arange(6)
    e = np.array([[1.0, -2.0, 0.5], [0.5, -1.0, 0.25], [-0.2, 0.0, 0.0],
                  [0.0, 1.0, -0.1], [0.3, 0.5, 0.0], [0.1, 0.0, 0.2]])
    run = {"t": t, "e": e}
    a = np.abs(e)
    full = sum(0.05 * (a[i] + a[i + 1]) for i in range(5))
    same(cl.iae(run)[None], full[None], 1e-14)
    upto = sum(0.05 * (a[i] + a[i + 1]) for i in range(3))          # t_end = 0.3 s, t[3] = 0.30000000000000004
    same(cl.iae(run, t_end=0.3)[None], upto[None], 1e-14)
    same(cl.iae(run, t_end=0.2)[None], sum(0.05 * (a[i] + a[i + 1]) for i in range(2))[None], 1e-14)


def test_ideal_bound_is_iae_nodelay_plus_e0_times_t():
    t = 0.5 * np.arange(4)
    e = np.array([[-10.0, -5.0, -0.2], [-6.0, -2.0, -0.1], [-3.0, -1.0, 0.0], [-1.0, 0.0, 0.05]])
    run = {"t": t, "e": e}
    a = np.abs(e)
    iae_hand = sum(0.25 * (a[i] + a[i + 1]) for i in range(3))
    same(cl.ideal_bound(run, [15, 10, 12])[None], (iae_hand + np.array([150.0, 50.0, 2.4]))[None], 1e-14)
    same(cl.ideal_bound(run, [15, 10, 12], e0=[1, -2, 0.5])[None],
         (iae_hand + np.array([15.0, 20.0, 6.0]))[None], 1e-14)


# ---- the paper's PID gain sets ----------------------------------------------------------------------------
def test_pid_paper_gain_sets():
    d, nd = cl.PIDController.paper("delay"), cl.PIDController.paper("nodelay")
    default = cl.PIDController.paper()                       # the docstring: eq. 43 by default
    assert np.array_equal(default.params.KP, PAPER.KP_delay) and np.array_equal(default.params.KD, PAPER.KD_delay)
    for c, (KP, KI, KD) in ((d, (PAPER.KP_delay, PAPER.KI_delay, PAPER.KD_delay)),
                            (nd, (PAPER.KP, PAPER.KI, PAPER.KD))):
        assert np.array_equal(c.params.KP, KP) and np.array_equal(c.params.KI, KI)
        assert np.array_equal(c.params.KD, KD)
    # the label of the margins tables names the gain set
    assert isinstance(d.name, str) and isinstance(nd.name, str)
    assert "nodelay" in nd.name and "nodelay" not in d.name and "delay" in d.name and d.name != "pid"


# ---- ablation ----------------------------------------------------------------------------------------
def trapezoid_iae(t, e):
    a = np.abs(e)
    return sum(0.5 * (a[i] + a[i + 1]) * (t[i + 1] - t[i]) for i in range(len(t) - 1))


def hand_ablation(delays, load, gamma, vessels, h, K, ff, compensate, integrate):
    n = np.rint(np.asarray(delays) / h).astype(int)
    rows = []
    for name, vessel in vessels:
        for adaptive in (False, True):
            g = np.asarray(gamma, dtype=float) if adaptive else np.zeros(3)
            hand = hand_loop(bcfaa_laws(g, 5, np.zeros(3), h), np.zeros((5 ** 6, 3)), K=K, h=h, n=n,
                             eta0=PAPER.eta0, load=load, ff=ff, integrate=integrate(vessel),
                             pred=Predictor(delays, h) if compensate else None)
            e = error_typed(hand["x"], np.zeros(3))
            rows.append(dict(vessel=name, adaptive=adaptive, gamma=g, iae=trapezoid_iae(h * np.arange(K + 1), e),
                             final=e[-1], diverged=False))
    return rows


def check_rows(rows, expected, rel):
    assert len(rows) == len(expected)
    for r, x in zip(rows, expected):
        assert sorted(r) == sorted(x)
        assert r["vessel"] == x["vessel"] and r["adaptive"] is x["adaptive"] and r["diverged"] is False
        assert np.array_equal(r["gamma"], x["gamma"])
        same(r["iae"][None], x["iae"][None], rel)
        same(r["final"][None], x["final"][None], rel)


def test_ablation_defaults_are_the_compensated_headline_case():
    """Defaults: SVD fed forward, compensated, h = 0.1 s, RK4 substep 0.01 s, Gamma = (1e9, 1e9, 1e11)
    (the docstring), the mismatch of MISMATCH_DEMO; nominal and mismatched vessel, theta frozen and
    adaptive, against the typed loops (15625 rules) replaying the predictor (short delays, 0.5 s)."""
    delays = (0.2, 0.1, 0.3)
    rows = cl.ablation(delays=delays, stop_time=0.5)
    p = EnvironmentParams()
    expected = hand_ablation(delays, lambda t, eta, nu: env_load("svd", t, eta, nu, p), GAMMA,
                             (("nominal", NOMINAL), ("mismatch", MISMATCH_TYPED)), 0.1, 5, True, True, scipy_step)
    check_rows(rows, expected, 1e-9)


def test_ablation_default_experiment_is_the_catalogue_one(monkeypatch):
    """Without arguments the ablation runs the headline experiment: the paper's T, SVD, 600 s at
    0.1 s (systems/base/dp.toml). Four 600 s runs are too long here: simulate is replaced by a
    recorder of its arguments (the rows are then built from its placeholder runs)."""
    with open(ROOT / "systems" / "base" / "dp.toml", "rb") as f:
        exp = tomllib.load(f)["experiment"]
    calls = []

    def recorder(controller, disturbance, delays, **kw):
        calls.append(dict(kw, disturbance=disturbance, delays=delays, gamma=controller.params.gamma))
        return {"t": np.array([0.0, 1.0]), "e": np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]]), "diverged": False}

    monkeypatch.setattr(cl, "simulate", recorder)
    rows = cl.ablation()
    assert len(calls) == 4
    for c in calls:
        assert c["stop_time"] == exp["stop_time"] and c["h"] == exp["step_size"]
        assert np.array_equal(c["delays"], PAPER.T) and c["disturbance"] == "svd"
        assert c["compensate"] is True and c["feedforward"] is True
        assert c["vessel_params"].max_substep == VesselParams().max_substep     # the vessel's own default
    assert [r["final"].tolist() for r in rows] == [[3.0, 2.0, 1.0]] * 4
    assert [r["iae"].tolist() for r in rows] == [[2.0, 2.0, 2.0]] * 4


def test_ablation_with_every_option_given():
    """Gamma, mismatch, h, RK4 substep (one substep per step: the typed RK4), SF without
    feedforward, uncompensated: the typed loops."""
    gamma = np.array([3e9, 2e9, 5e10])
    mismatch = dict(mass_scale=0.9, damping_scale=1.2, bias=np.array([-1e5, 5e4, 0.0]))
    delays = (0.1, 0.05, 0.15)
    rows = cl.ablation(delays=delays, disturbance="sf", gamma=gamma, mismatch=mismatch, stop_time=0.5,
                       h=0.05, max_substep=0.05, feedforward=False, compensate=False)
    typed_mm = dict(mass=0.9, damp=1.2, d_quad=np.zeros(3), bias=np.array([-1e5, 5e4, 0.0]))
    expected = hand_ablation(delays, sf_typed, gamma, (("nominal", NOMINAL), ("mismatch", typed_mm)), 0.05, 10,
                             False, False, lambda v: rk4_step(v, 0.05))
    check_rows(rows, expected, 1e-12)
