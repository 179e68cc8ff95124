"""The controller slaves' shared base (fmus/common/controller_base.py) from the source tree.

The PID slave (fmus/controller_pid/dp_controller_pid.py) is imported under its source-tree name and
driven in Python as pythonfmu's wrapper drives it (tests/fmu_source.py), so these tests hold the
source modules, which a mutation tool mutates, and not the copies bundled in the FMUs (those are
held to the same laws by tests/test_fmus.py). Truth: eq. 41 typed here (tau = -R^T (KP e + KI int e
+ KD R nu) - ff, int e by the rectangle rule over each step), the paper's gains and delays
(``paper`` fixture), and the in-process closed loop's predictor (dpcosim.closed_loop, another path
to dpcosim.predictor than the slave's).
"""

import numpy as np
import pytest

from conftest import R_typed
from dpcosim import closed_loop as cl
from dpcosim import predictor, thrusters
from dpcosim.vessel import D_PAPER, M_PAPER
from fmu_source import Driver, slave_module

PID = slave_module("controller_pid", "dp_controller_pid")
CB = __import__("fmus.common.controller_base", fromlist=["DPController"])
H = 0.1
STATE = ("x", "y", "psi", "u", "v", "r")
THRUST = ("tau_x", "tau_y", "tau_n")


def pid_slave(**start):
    return Driver(PID.DPControllerPID).init(0.0, **start)


def measure(d, eta, nu, ff=(0.0, 0.0, 0.0)):
    d.set(**dict(zip(STATE, [*eta, *nu])), **dict(zip(("tau_env_x", "tau_env_y", "tau_env_n"), ff)))
    return np.array(d.get(*THRUST))


def eq41(eta, nu, integral, ff, KP, KI, KD, eta_d=np.zeros(3)):
    R = R_typed(eta[2])
    e = np.asarray(eta) - eta_d
    return -R.T @ (KP * e + KI * integral + KD * (R @ np.asarray(nu))) - np.asarray(ff)


def test_defaults_are_the_paper_eq42_gains_and_delays(paper):
    d = pid_slave()
    s = d.s
    for g in ("KP", "KI", "KD"):
        assert [getattr(s, f"{g}_{a}") for a in ("x", "y", "psi")] == getattr(paper, g).tolist(), g
    assert [s.T_x, s.T_y, s.T_n] == paper.T.tolist()
    assert (s.predictor, s.pred_step, s.observer, s.pred_use_load, s.pred_future) == (0, 0.1, 1, 0, 0)
    assert (s.T_w, s.T_f) == (100.0, 10.0)          # issue 11's robust predictor (docs/notes.md)
    assert (s.thrust_limits, s.thrust_layout, s.thrust_capacity_scale) == (0, "drillship", 1.0)
    assert (s.x_d, s.y_d, s.psi_d) == (0.0, 0.0, 0.0)
    assert CB.POSE == ("x", "y", "psi")
    assert set(CB.DPController.feedthrough) == set(STATE) | {"tau_env_x", "tau_env_y", "tau_env_n"}
    assert s._units["T_x"] == "s" and s._units["x_d"] == "m" and s._units["psi_d"] == "rad"


def test_pid_slave_is_eq41_with_the_rectangle_integral(paper):
    d = pid_slave(x_d=1.0, psi_d=0.05)
    eta_d = np.array([1.0, 0.0, 0.05])
    integral = np.zeros(3)
    rng = np.random.default_rng(7)
    for k in range(4):
        eta, nu, ff = rng.normal(size=3) * [5, 5, 0.2], rng.normal(size=3) * [0.5, 0.5, 0.01], rng.normal(size=3) * 1e4
        tau = measure(d, eta, nu, ff)
        np.testing.assert_allclose(tau, eq41(eta, nu, integral, ff, paper.KP, paper.KI, paper.KD, eta_d),
                                   rtol=1e-12)
        assert np.array_equal(measure(d, eta, nu, ff), tau)          # the same point: the cached command
        assert d.step(k * H, H)
        integral = integral + H * (eta - eta_d)


def test_pid_slave_with_the_predictor_is_the_closed_loop_controller(paper):
    """predictor = 1 with the eq. 43 gains: the command and the predictor history after each step are
    those of dpcosim.closed_loop's PIDController driving its own Predictor (T = 15/10/12 s)."""
    gains = {f"{g}_{a}": v for g, arr in (("KP", paper.KP_delay), ("KI", paper.KI_delay), ("KD", paper.KD_delay))
             for a, v in zip(("x", "y", "psi"), arr)}
    d = pid_slave(predictor=1, observer=0, **gains)
    ctrl = cl.PIDController.paper("delay")
    pred = predictor.Predictor(paper.T, H, M=M_PAPER, D=D_PAPER, observer_time_constant=None,
                               filter_time_constant=predictor.ROBUST["filter_time_constant"])
    pstate, integral = pred.initial_state(), ctrl.initial_state()
    eta, nu = paper.eta0.copy(), np.array([0.1, -0.05, 0.001])
    for k in range(5):
        tau = measure(d, eta, nu)
        u, eta_p, nu_p, aux = ctrl.compensated(pred, pstate, integral, eta, nu, np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(tau, u, rtol=1e-12, atol=1e-9)
        assert d.step(k * H, H)
        integral = ctrl.advance_predicted(integral, eta_p, nu_p, H, aux=aux)
        pstate = pred.update(pstate, eta, nu, u, load=np.zeros(3))
        np.testing.assert_allclose(d.s._integral, integral, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(d.s.predictor_state.history, pstate.history, rtol=1e-12, atol=1e-9)
        eta = eta + H * nu
    assert not np.allclose(tau, eq41(eta - H * nu, nu, integral, 0, paper.KP_delay, paper.KI_delay,
                                     paper.KD_delay))  # the prediction matters


def test_the_predictor_refuses_another_step():
    d = pid_slave(predictor=1)
    measure(d, [1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert not d.step(0.0, 0.2)
    assert d.s.log_queue[-1].msg == ("s: doStep failed at t = 0.0: the predictor is discretised at pred_step = 0.1 s, "
                                     "got a communication step of 0.2 s")
    assert pid_slave().step(0.0, 0.2)                   # without the predictor any step goes


@pytest.mark.parametrize("start, message", [
    ({"thrust_layout": "tug"}, "thrust_layout = 'tug': not one of ['drillship']"),
    ({"thrust_limits": 2}, "thrust_limits = 2: must be 0 or 1"),
    ({"thrust_limits": 0, "thrust_layout": "tug"}, "thrust_layout = 'tug': not one of ['drillship']"),
])
def test_bad_limit_parameters_are_refused(start, message):
    d = Driver(PID.DPControllerPID)
    d.set(**start)
    d.s.setup_experiment(0.0, None, None)
    with pytest.raises(Exception) as info:
        d.s.exit_initialization_mode()
    assert str(info.value) == f"initialisation failed: {message}"


def test_known_limits_saturate_the_command_and_stop_the_integral(paper):
    """thrust_limits = 1: the output is the drillship's saturation of the eq. 41 command; the integral
    of a channel pushing further into the limit does not grow (anti-windup)."""
    d = pid_slave(thrust_limits=1, thrust_capacity_scale=0.5)
    eta, nu = np.array([-200.0, 150.0, 0.5]), np.zeros(3)
    raw = eq41(eta, nu, np.zeros(3), np.zeros(3), paper.KP, paper.KI, paper.KD)
    alloc = thrusters.Allocator(thrusters.LAYOUTS["drillship"], 0.5)
    tau = measure(d, eta, nu)
    np.testing.assert_allclose(tau, alloc.saturate(raw), rtol=1e-12)
    assert np.max(np.abs(tau - raw) / np.abs(raw)) > 0.1            # really saturated
    np.testing.assert_allclose(d.s._raw, raw, rtol=1e-12)          # the law's command before saturation
    assert d.step(0.0, H)
    assert np.any(d.s._integral == 0.0)                             # held where it would wind up
    free = pid_slave()
    measure(free, eta, nu)
    assert free.step(0.0, H)
    np.testing.assert_allclose(free.s._integral, H * eta, rtol=1e-15)   # unlimited: integrates all


def test_a_new_measurement_recomputes_the_command(paper):
    d = pid_slave()
    a = measure(d, [1.0, 2.0, 0.1], [0.0, 0.0, 0.0])
    b = measure(d, [1.0, 2.5, 0.1], [0.0, 0.0, 0.0])
    assert not np.array_equal(a, b)
    np.testing.assert_allclose(b, eq41([1.0, 2.5, 0.1], np.zeros(3), np.zeros(3), np.zeros(3),
                                       paper.KP, paper.KI, paper.KD), rtol=1e-12)


def test_controller_state_restores_law_and_predictor():
    a = pid_slave(predictor=1)
    for k in range(3):
        measure(a, [1.0 + k, -2.0, 0.05], [0.1, 0.0, 0.0])
        assert a.step(k * H, H)
    state = a.s._get_fmu_state()
    assert set(CB.PREDICTOR_ATTRS) | {"_integral"} <= set(state)
    nxt = measure(a, [4.0, -2.0, 0.05], [0.1, 0.0, 0.0])
    b = pid_slave(predictor=1)
    b.s._set_fmu_state(state)
    assert np.array_equal(measure(b, [4.0, -2.0, 0.05], [0.1, 0.0, 0.0]), nxt)
