"""Delay compensation (dpcosim.predictor, dpcosim.closed_loop) against independent truth.

* the matrix exponential and the ZOH integral against scipy (scipy in the tests only);
* the prediction against the vessel's own integrator (vessel.step) when the future commands are
  known (held), to 1e-9;
* the disturbance observer and the steady state under a constant unmeasured load;
* the compensated closed loops with the paper's delays: settling, and BCFAA's IAE against the ideal
  bound IAE_nodelay + |e0| T (the no-delay response shifted by the delay);
* the controller FMUs with ``predictor`` = 1 against the pure closed loop, and FMU state restore.

The 600 s closed-loop runs use vessel.step with one RK4 substep per 0.1 s step (local error
~(1.2 * 0.1)^5 / 120 ~ 2e-7 of the state scale): every assertion on them is far coarser.
"""

import dataclasses
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from dpcosim import closed_loop as cl
from dpcosim import predictor as P
from dpcosim import vessel
from dpcosim.environment import EnvironmentParams, svd_load

T_PAPER = [15.0, 10.0, 12.0]
FAST = vessel.VesselParams(max_substep=0.1)
# A constant unmeasured load: the SVD load of the default sea state at the initial pose, frozen
# (what the PID, which has no feedforward, meets on average), as a vessel ``bias``.
SVD_MEAN = svd_load(vessel.ETA0_PAPER, np.zeros(3), EnvironmentParams())


# ---- matrix exponential -------------------------------------------------------------------------
@pytest.mark.parametrize("scale", [1e-3, 1.0, 30.0])
def test_expm_matches_scipy(scale):
    rng = np.random.default_rng(1)
    for n in (1, 4, 7):
        A = scale * rng.normal(size=(n, n))
        ref = scipy.linalg.expm(A)
        assert np.max(np.abs(P.expm(A) - ref)) <= 1e-12 * max(1.0, np.max(np.abs(ref)))


def test_zoh_of_the_vessel_matches_scipy_and_the_integral():
    pr = P.Predictor(observer_time_constant=None)
    Minv = np.linalg.inv(vessel.M_PAPER)
    A = np.zeros((4, 4))
    A[0, 3] = 1.0
    A[1:, 1:] = -Minv @ vessel.D_PAPER
    B = np.zeros((4, 3))
    B[1:] = Minv
    assert np.allclose(pr.Phi, scipy.linalg.expm(A * 0.1), rtol=0, atol=1e-14)
    G, _ = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(A * s) @ B, 0.0, 0.1, epsabs=1e-22, epsrel=1e-13)
    assert np.max(np.abs(pr.Gamma - G)) <= 1e-11 * np.max(np.abs(G))


def test_non_multiple_delays_are_refused():
    with pytest.raises(ValueError, match="not integer multiples"):
        P.Predictor(delays=[15.0, 10.05, 12.0], h=0.1)
    with pytest.raises(ValueError):
        P.Predictor(delays=[-1.0, 10.0, 12.0], h=0.1)
    assert list(P.Predictor(delays=[15.0, 10.0, 12.0], h=0.1).n) == [150, 100, 120]


# ---- the prediction is exact when the future commands are known ---------------------------------------
def _filled(pr, rng, w_hat=None):
    st = pr.initial_state()
    hist = rng.normal(size=(pr.N, 3)) * np.array([1e6, 1e6, 1e8])
    for u in hist:
        st = pr.update(st, np.zeros(3), np.zeros(3), u)
    if w_hat is not None:
        st = dataclasses.replace(st, w_hat=np.asarray(w_hat, float), primed=False)
    return st, hist


def _truth(pr, hist, eta, nu, current, bias=np.zeros(3)):
    vp = vessel.VesselParams(max_substep=0.002, bias=bias)
    x = np.concatenate((eta, nu))
    traj = [x]
    N = pr.N
    for m in range(N):
        U = np.array([hist[N - pr.n[i] + m, i] if m < pr.n[i] else current[i] for i in range(3)])
        x = vessel.step(x, np.concatenate((U, np.zeros(3))), 0.1, vp)
        traj.append(x)
    return np.array(traj)


@pytest.mark.parametrize("delays", [T_PAPER, [3.0, 3.0, 0.0]])
def test_prediction_matches_vessel_step(delays):
    rng = np.random.default_rng(2)
    pr = P.Predictor(delays=delays, observer_time_constant=None, filter_time_constant=0.0)
    st, hist = _filled(pr, rng)
    eta, nu = np.array([3.0, -2.0, 0.3]), np.array([0.2, -0.1, 0.01])
    current = np.array([2e6, -1e6, 5e7])
    ep, vp = pr.predict(st, eta, nu, current=current)
    traj = _truth(pr, hist, eta, nu, current)
    for j in range(3):
        assert np.max(np.abs(ep[j] - traj[pr.n[j], :3])) < 1e-9
        assert np.max(np.abs(vp[j] - traj[pr.n[j], 3:])) < 1e-11


def test_prediction_with_a_known_constant_load_is_exact():
    rng = np.random.default_rng(3)
    w = np.array([3e5, -2e5, 4e7])
    pr = P.Predictor(observer_time_constant=None, filter_time_constant=0.0)
    st, hist = _filled(pr, rng, w_hat=w)
    eta, nu = np.array([1.0, 2.0, -0.2]), np.array([-0.1, 0.05, -0.002])
    current = np.array([-1e6, 3e5, 2e7])
    ep, vp = pr.predict(st, eta, nu, current=current)
    traj = _truth(pr, hist, eta, nu, current, bias=w)
    for j in range(3):
        assert np.max(np.abs(ep[j] - traj[pr.n[j], :3])) < 1e-9


def test_command_uses_the_state_predicted_to_each_channels_own_delay():
    rng = np.random.default_rng(4)
    pr = P.Predictor(observer_time_constant=None, filter_time_constant=0.0)
    st, hist = _filled(pr, rng)
    eta, nu = np.array([1.0, 2.0, 0.1]), np.array([0.1, 0.05, 0.001])
    calls = []

    def law(e, v):
        calls.append((e, v))
        return np.array([1e5 * e[0], -2e5 * e[1], 3e7 * e[2]])

    tau, ep, vp = pr.command(st, eta, nu, law)
    assert len(calls) == 3                                       # once per distinct delay
    # sway (10 s, the shortest) needs no unknown input; yaw holds the sway command just computed
    ep_s, _ = pr.predict(st, eta, nu, current=np.array([123.0, tau[1] + 1e6, 456.0]))
    assert np.allclose(ep[1], ep_s[1], rtol=0, atol=1e-12)      # whatever the current commands
    ep_all, _ = pr.predict(st, eta, nu, current=tau)
    assert np.allclose(ep, ep_all, rtol=0, atol=1e-9)
    assert tau == pytest.approx([1e5 * ep[0, 0], -2e5 * ep[1, 1], 3e7 * ep[2, 2]])


def test_functions_are_pure():
    rng = np.random.default_rng(5)
    pr = P.Predictor()
    st, _ = _filled(pr, rng)
    copy = {f: np.copy(getattr(st, f)) for f in st.FIELDS}
    eta, nu = np.array([1.0, 2.0, 0.1]), np.array([0.1, 0.05, 0.001])
    eta0, nu0 = eta.copy(), nu.copy()
    u = np.array([1e5, 2e5, 3e7])
    pr.command(st, eta, nu, lambda e, v: u)
    st2 = pr.update(st, eta, nu, u)
    for f in st.FIELDS:
        assert np.array_equal(getattr(st, f), copy[f])
    assert np.array_equal(eta, eta0) and np.array_equal(nu, nu0)
    assert st2.head == (st.head + 1) % pr.L and np.array_equal(st2.history[st2.head], u)


# ---- robustness filter ------------------------------------------------------------------------
def test_filter_is_transparent_on_the_nominal_model():
    """Open loop on the nominal vessel with random commands through the delays: the filter's
    one-step model prediction x_hat is the next measurement (to the vessel's RK4 error), so the
    filtered state the prediction starts from is the measurement."""
    pr = P.Predictor(observer_time_constant=None, filter_time_constant=10.0)
    rng = np.random.default_rng(8)
    vp = vessel.VesselParams(max_substep=0.005)
    st = pr.initial_state()
    x = np.array([3.0, -2.0, 0.4, 0.1, -0.05, 0.002])
    n = 300
    u_seq = rng.normal(size=(n, 3)) * np.array([1e6, 1e6, 1e8])
    hist = np.zeros((pr.N + n, 3))
    hist[pr.N:] = u_seq
    worst = 0.0
    for k in range(n):
        ef, vf = pr.filtered(st, x[:3], x[3:])
        worst = max(worst, np.max(np.abs(np.concatenate((ef, vf)) - x)))
        st = pr.update(st, x[:3], x[3:], u_seq[k])
        delivered = np.array([hist[pr.N + k - pr.n[i], i] for i in range(3)])
        x = vessel.step(x, np.concatenate((delivered, np.zeros(3))), 0.1, vp)
    assert np.max(np.abs(x[:2])) > 1.0
    assert worst < 1e-9


def test_filter_follows_a_prediction_error_with_its_time_constant():
    """A measurement the model did not predict (a jump of 1 m in x, vessel at rest, no input)
    reaches the filtered state as 1 - (1 - beta)^k, beta = 1 - exp(-h / T_f)."""
    pr = P.Predictor(observer_time_constant=None, filter_time_constant=10.0)
    st = pr.update(pr.initial_state(), np.zeros(3), np.zeros(3), np.zeros(3))
    eta = np.array([1.0, 0.0, 0.0])
    for k in range(1, 51):
        ef, vf = pr.filtered(st, eta, np.zeros(3))
        st = pr.update(st, eta, np.zeros(3), np.zeros(3))
    # x_f[k] = x_f[k-1] + h u_f[k-1] + beta (1 - ...): velocity error stays 0, position first order
    assert ef[0] == pytest.approx(1.0 - math.exp(-0.1 * 50 / 10.0), rel=1e-12)
    assert np.all(vf == 0.0)


def test_filter_wraps_the_heading():
    x_hat = np.array([0.0, 0.0, math.pi - 0.01, 0.0, 0.0, 0.0])
    eta_f, _ = P.filter_step(x_hat, np.array([0.0, 0.0, -math.pi + 0.01]), np.zeros(3), 0.5)
    # the short way round: half of the 0.02 rad difference, expressed near the measured heading
    assert eta_f[2] == pytest.approx(-math.pi + 0.01 - 0.01, abs=1e-12)


# ---- observer and steady state ----------------------------------------------------------------------
def test_observer_estimates_a_constant_unmeasured_load():
    """Open loop, nominal vessel plus a bias: w_hat converges as (1 - a)^k, a = 1 - exp(-h / T_w)."""
    w = np.array([2e5, -1.5e5, 1e7])
    pr = P.Predictor(observer_time_constant=5.0)
    vp = vessel.VesselParams(bias=w, max_substep=0.05)
    rng = np.random.default_rng(6)
    st = pr.initial_state()
    x = np.concatenate((vessel.ETA0_PAPER, np.zeros(3)))
    n = 600
    u_seq = rng.normal(size=(n, 3)) * np.array([1e5, 1e5, 1e7])
    hist = np.zeros((pr.N + n, 3))
    hist[pr.N:] = u_seq
    for k in range(n):
        st = pr.update(st, x[:3], x[3:], u_seq[k])
        delivered = np.array([hist[pr.N + k - pr.n[i], i] for i in range(3)])
        x = vessel.step(x, np.concatenate((delivered, np.zeros(3))), 0.1, vp)
    w_hat = pr.observe(st, x[3:])
    expected_error = (1 - pr.alpha) ** n           # k = 1..n residuals, the first one at k = 1
    assert np.allclose(w_hat, w, rtol=3 * expected_error + 1e-6)


@pytest.mark.parametrize("observer", [True, False])
def test_equilibrium_under_unmeasured_load_keeps_zero_error(observer):
    """PID (eq. 43) compensated, at the zero-error equilibrium under a constant load w: thrust -w
    from the integral, the delay line full of -w. With the observer (converged) the prediction is
    exact and the loop stays at e = 0: zero steady-state error. Without it the predictor takes the
    thrust balancing w for an acceleration and the loop leaves e = 0."""
    w = SVD_MEAN
    ctrl = cl.PIDController.paper("delay")
    integral0 = w / ctrl.params.KI                       # -R^T (KI I) = -w at psi = 0
    pr = P.Predictor(T_PAPER, 0.1, observer_time_constant=10.0 if observer else None)
    hist = np.tile(-w, (pr.L, 1))
    st = P.PredictorState(history=hist, head=pr.L - 1, w_hat=w.copy() if observer else np.zeros(3),
                          nu_pred=np.zeros(3), primed=observer)
    run = cl.simulate(ctrl, "none", T_PAPER, compensate=True, stop_time=60.0, eta0=np.zeros(3),
                      vessel_params=vessel.VesselParams(bias=w, max_substep=0.1),
                      predictor_options=dict(observer_time_constant=10.0 if observer else None),
                      controller_state0=integral0, predictor_state0=st, history0=hist)
    err = np.max(np.abs(run["e"][:, :2]))
    if observer:
        assert err < 1e-9
    else:
        assert err > 1e-2


# ---- compensated closed loops --------------------------------------------------------------------
_RUNS = {}

CONTROLLERS = {
    "bcfaa": lambda: cl.BCFAAController(),
    "pid_eq43": lambda: cl.PIDController.paper("delay"),
    "pid_eq42": lambda: cl.PIDController.paper("nodelay"),
}
LOADS = {
    "calm": dict(disturbance="none"),
    "unmeasured_load": dict(disturbance="none", vessel_params=vessel.VesselParams(bias=SVD_MEAN, max_substep=0.1)),
    "sf": dict(disturbance="sf"),
}


def run_of(ctrl, load, delays=T_PAPER, compensate=True):
    key = (ctrl, load, tuple(delays), compensate)
    if key not in _RUNS:
        kw = dict(LOADS[load])
        kw.setdefault("vessel_params", FAST)
        # BCFAA: the measured load feeds forward (eq. 16's -R^T b); the PID has no feedforward
        kw["feedforward"] = ctrl == "bcfaa" and load == "sf"
        _RUNS[key] = cl.simulate(CONTROLLERS[ctrl](), delays=delays, compensate=compensate,
                                 stop_time=600.0, **kw)
    return _RUNS[key]


@pytest.mark.parametrize("load", list(LOADS))
@pytest.mark.parametrize("ctrl", list(CONTROLLERS))
def test_compensated_loop_settles(ctrl, load):
    run = run_of(ctrl, load)
    e = run["e"][-1]
    print(f"{ctrl} {load}: final e = {e[0]:.4f} m, {e[1]:.4f} m, {math.degrees(e[2]):.4f} deg")
    assert not run["diverged"]
    assert abs(e[0]) < 0.5 and abs(e[1]) < 0.5 and abs(math.degrees(e[2])) < 1.0


def test_compensated_bcfaa_iae_within_ideal_bound():
    run = run_of("bcfaa", "calm")
    nodelay = run_of("bcfaa", "calm", delays=[0.0, 0.0, 0.0], compensate=False)
    ratio = cl.iae(run) / cl.ideal_bound(nodelay, T_PAPER)
    print("IAE / (IAE_nodelay + |e0| T):", np.round(ratio, 4))
    assert np.all(ratio <= 1.15)


def test_shortest_horizon_prediction_is_exact_along_the_closed_loop():
    """Sway (10 s) needs no future input: its prediction along the compensated run must equal the
    state the run reaches 10 s later (to the 1-substep RK4 error of the run)."""
    for ctrl in ("pid_eq43", "bcfaa"):
        err, _ = cl.prediction_error(run_of(ctrl, "calm"))
        print(f"{ctrl}: max prediction error along the run (x at +15 s, y at +10 s, psi at +12 s):", err)
        assert err[1] < 1e-5


def test_future_commands_from_the_law_make_the_prediction_exact():
    """future="law": the shorter-delay channels' future commands are their law on the predicted
    state, which is what the compensated loop will issue: on the nominal model with the PID (whose
    integral, held over the horizon, moves by KI e h per step only) the predictions become exact."""
    run = cl.simulate(cl.PIDController.paper("delay"), "none", T_PAPER, compensate=True, stop_time=60.0,
                      vessel_params=vessel.VesselParams(max_substep=0.05),
                      predictor_options=dict(future="law"))
    err, _ = cl.prediction_error(run)
    hold, _ = cl.prediction_error(run_of("pid_eq43", "calm"))
    print("future='law' prediction error:", err, " hold:", hold)
    assert err[0] < 1e-5 and err[1] < 1e-9 and err[2] < 1e-7
    assert hold[0] > 100 * err[0]


# ---- the controller FMUs with the predictor on -----------------------------------------------------
@pytest.mark.parametrize("name", ["controller_bcfaa", "controller_pid"])
def test_fmu_predictor_matches_pure_loop_and_restores_state(name, slave):
    ctrl = cl.BCFAAController() if name == "controller_bcfaa" else cl.PIDController()
    run = cl.simulate(ctrl, "none", T_PAPER, compensate=True, stop_time=20.0, vessel_params=FAST)
    s = slave(name, {"predictor": 1})
    state_names = ("x", "y", "psi", "u", "v", "r")
    tau_names = ("tau_x", "tau_y", "tau_n")
    taus, saved = [], None
    K = len(run["t"])
    for k in range(K):
        s.set(**dict(zip(state_names, run["x"][k])))
        taus.append(s.get(*tau_names))
        if k == 100:
            saved = s.fmu.getFMUstate()
        if k < K - 1:
            s.step(run["t"][k], 0.1)
    taus = np.array(taus)
    scale = np.max(np.abs(run["tau_cmd"]), axis=0)
    assert np.max(np.abs(taus - run["tau_cmd"]) / scale) < 1e-12
    # restore at k = 100 and replay: bit-identical commands
    s.fmu.setFMUstate(saved)
    replay = []
    for k in range(100, K):
        s.set(**dict(zip(state_names, run["x"][k])))
        replay.append(s.get(*tau_names))
        if k < K - 1:
            s.fmu.doStep(currentCommunicationPoint=run["t"][k], communicationStepSize=0.1)
    assert np.array_equal(np.array(replay), taus[100:])
    s.fmu.freeFMUstate(saved)
