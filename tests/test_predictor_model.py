"""dpcosim.predictor piece by piece against truth built in this file (short horizons, fast).

Oracles, none of them the predictor's own code:

* the ZOH of the 4-state linear model z = [psi, u, v, r] from scipy.linalg.expm of the augmented
  matrix [[A, B], [0, 0]] h, with A, B typed from eq. 44-45 (tests/conftest.py);
* the plant state over the horizon: scipy's solve_ivp of eq. 1 (the kinematics R(psi) nu and the
  linear kinetics) step by step with the delivered input held, to 1e-12;
* a delay buffer built by hand from the command list (u_i[k - n_i], current command beyond);
* the observer's and the robustness filter's first-order closed forms, a = 1 - exp(-h / T_w),
  beta = 1 - exp(-h / T_f);
* eq. 30 of dpcosim.bcfaa (theta_dot) and the PID error typed again, for the controller-state steps.

Short delays (n = 3, 1, 2 steps of 0.1 s) keep every test well under a second; the 15/10/12 s
horizons of the paper are covered by tests/test_predictor.py.
"""

import dataclasses
import math
import warnings

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from conftest import PAPER, R_typed
from dpcosim import bcfaa, pid
from dpcosim import predictor as P

H = 0.1
SHORT = (0.3, 0.1, 0.2)              # n = 3, 1, 2
U_SCALE = np.array([1e6, 1e6, 1e8])


# ---- truth ----------------------------------------------------------------------------------------
def linear_model(M=PAPER.M, D=PAPER.D):
    Minv = np.linalg.inv(M)
    A = np.zeros((4, 4))
    A[0, 3] = 1.0
    A[1:, 1:] = -Minv @ D
    B = np.zeros((4, 3))
    B[1:] = Minv
    return A, B


def zoh_truth(tau, M=PAPER.M, D=PAPER.D):
    A, B = linear_model(M, D)
    aug = np.zeros((7, 7))
    aug[:4, :4] = A
    aug[:4, 4:] = B
    E = scipy.linalg.expm(aug * tau)
    return E[:4, :4], E[:4, 4:]


def plant_step(x, u, h=H):
    """One step of eq. 1 (nominal linear kinetics, exact kinematics) with u held, by solve_ivp."""
    Minv = np.linalg.inv(PAPER.M)

    def f(t, s):
        nu = s[3:]
        return np.concatenate((R_typed(s[2]) @ nu, Minv @ (-PAPER.D @ nu + u)))

    sol = scipy.integrate.solve_ivp(f, (0.0, h), x, method="DOP853", rtol=1e-13, atol=1e-13)
    return sol.y[:, -1]


def plant_trajectory(eta, nu, U, w=np.zeros(3)):
    x = np.concatenate((eta, nu))
    out = [x]
    for u in U:
        x = plant_step(x, np.asarray(u) + w)
        out.append(x)
    return np.array(out)


def filled(pr, commands):
    """A predictor state after the given commands (measurements at rest)."""
    st = pr.initial_state()
    for u in commands:
        st = pr.update(st, np.zeros(3), np.zeros(3), u)
    return st


def hand_inputs(n, commands, current, N):
    """Row m, column i: u_i[k + m - n_i] from the command list (commands[-1] = u[k-1]), or the
    current command where k + m - n_i >= k; 0 before the first command."""
    K = len(commands)
    U = np.zeros((N, 3))
    for m in range(N):
        for i in range(3):
            idx = K + m - n[i]
            U[m, i] = current[i] if idx >= K else (commands[idx][i] if idx >= 0 else 0.0)
    return U


ETA = np.array([3.0, -2.0, 0.4])
NU = np.array([0.3, -0.1, 0.01])


# ---- constants and defaults typed from the docs -----------------------------------------------------
def test_robust_and_unfiltered_options_are_the_documented_designs():
    assert P.ROBUST == {"observer_time_constant": 100.0, "filter_time_constant": 10.0}
    assert P.UNFILTERED == {"observer_time_constant": 10.0, "filter_time_constant": 0.0}


def test_gauss_legendre_rule_is_the_three_point_rule_on_0_1():
    np.testing.assert_allclose(P.GAUSS_NODES, [(5 - math.sqrt(15)) / 10, 0.5, (5 + math.sqrt(15)) / 10], rtol=1e-15)
    np.testing.assert_allclose(P.GAUSS_WEIGHTS, [5 / 18, 8 / 18, 5 / 18], rtol=1e-15)
    # exact for polynomials up to degree 5 on [0, 1]
    for p in range(6):
        assert P.GAUSS_WEIGHTS @ P.GAUSS_NODES ** p == pytest.approx(1.0 / (p + 1), rel=1e-14)


def test_default_predictor_is_the_papers_delays_model_and_the_robust_design():
    pr = P.Predictor()
    assert list(pr.n) == [150, 100, 120] and pr.h == 0.1 and pr.N == 150 and pr.L == 150
    np.testing.assert_allclose(pr.delays, [15.0, 10.0, 12.0], rtol=1e-15)
    assert pr.future == "hold" and pr.use_measured_load is False
    assert pr.observer_time_constant == 100.0 and pr.filter_time_constant == 10.0
    assert pr.alpha == pytest.approx(1.0 - math.exp(-0.1 / 100.0), rel=1e-14)
    assert pr.beta == pytest.approx(1.0 - math.exp(-0.1 / 10.0), rel=1e-14)
    Phi, Gamma = zoh_truth(0.1)
    np.testing.assert_allclose(pr.Phi, Phi, rtol=0, atol=1e-14)
    assert np.max(np.abs(pr.Gamma - Gamma)) <= 1e-12 * np.max(np.abs(Gamma))
    assert list(pr.levels) == [100, 120, 150]


def test_observer_and_filter_gains_limits():
    assert P.Predictor(SHORT, H, observer_time_constant=0.0).alpha == 1.0            # dead-beat
    assert P.Predictor(SHORT, H, observer_time_constant=None).alpha == 0.0           # off
    assert P.Predictor(SHORT, H, observer_time_constant=math.inf).alpha == 0.0
    assert P.Predictor(SHORT, H, observer_time_constant=5.0).alpha == pytest.approx(1 - math.exp(-0.02), rel=1e-14)
    assert P.Predictor(SHORT, H, filter_time_constant=0.0).beta == 1.0               # no filter
    assert P.Predictor(SHORT, H, filter_time_constant=2.0).beta == pytest.approx(1 - math.exp(-0.05), rel=1e-14)
    pr = P.Predictor((0.0, 0.0, 0.0), H)
    assert pr.N == 0 and pr.L == 1 and list(pr.n) == [0, 0, 0]


def test_initial_state_is_empty():
    pr = P.Predictor(SHORT, H)
    st = pr.initial_state()
    assert st.history.shape == (3, 3) and not st.history.any()
    assert st.head == 0 and st.primed is False
    for f in ("w_hat", "nu_pred"):
        assert np.array_equal(getattr(st, f), np.zeros(3))
    assert np.array_equal(st.x_hat, np.zeros(6))
    assert P.PredictorState.FIELDS == ("history", "head", "w_hat", "nu_pred", "primed", "x_hat")


# ---- refusals name the field and value -----------------------------------------------------------------
def test_bad_arguments_are_refused_with_the_value():
    with pytest.raises(ValueError, match=r"^future must be 'hold' or 'law', got 'soon'$"):
        P.Predictor(SHORT, H, future="soon")
    for bad in (-1.0, math.nan):
        with pytest.raises(ValueError, match=r"^observer_time_constant must be >= 0 \(inf or None: off\), got (-1.0|nan)$"):
            P.Predictor(SHORT, H, observer_time_constant=bad)
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match=r"^filter_time_constant must be finite and >= 0 \(0: off\), got " + str(bad) + "$"):
            P.Predictor(SHORT, H, filter_time_constant=bad)
    with pytest.raises(ValueError, match=r"^expm needs a square matrix, got shape \(2, 3\)$"):
        P.expm(np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"^expm needs a square matrix, got shape \(3,\)$"):
        P.expm(np.ones(3))
    with pytest.raises(ValueError, match="^expm: matrix has non-finite entries$"):
        P.expm([[1.0, math.inf], [0.0, 1.0]])
    with pytest.raises(ValueError, match="^expm: matrix has non-finite entries$"):
        P.expm([[1.0, math.nan], [0.0, 1.0]])
    pr = P.Predictor(SHORT, H)
    with pytest.raises(ValueError, match="^horizon 4 steps exceeds the predictor's 3$"):
        pr.trajectory(ETA, NU, np.zeros((4, 3)), np.zeros(3))


def test_delay_steps_refusals_and_tolerance():
    with pytest.raises(ValueError, match=r"^need three delays \(surge, sway, yaw\), got array\(\[1\., 2\.\]\)$"):
        P.delay_steps([1, 2], 0.1)
    for h in (0.0, -0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match=f"^step h must be positive and finite, got {h}$"):
            P.delay_steps([1.0, 1.0, 1.0], h)
    with pytest.raises(ValueError, match=r"^delays must be finite and >= 0, got array\(\[-1\., 10\., 12\.\]\)$"):
        P.delay_steps([-1, 10, 12], 0.1)                    # integer seconds, shown as floats
    for d in ([-0.1, 1.0, 1.0], [math.inf, 1.0, 1.0], [math.nan, 1.0, 1.0]):
        with pytest.raises(ValueError, match=r"^delays must be finite and >= 0, got array\(\[.*\]\)$"):
            P.delay_steps(d, 0.1)
    with pytest.raises(ValueError, match=r"^delays \[15.0, 10.05, 12.0\] s are not integer multiples of the "
                                         r"step h = 0.1 s; the predictor needs T_i = n_i h exactly$"):
        P.delay_steps([15.0, 10.05, 12.0], 0.1)
    # tolerance 1e-9 relative, 1e-9 absolute below 1 s
    n = P.delay_steps([15.0 + 1.2e-8, 10.0, 0.5 + 0.9e-9], 0.1)
    assert n.dtype.kind == "i" and list(n) == [150, 100, 5]
    with pytest.raises(ValueError, match="not integer multiples"):
        P.delay_steps([15.0 + 1.8e-8, 10.0, 12.0], 0.1)
    with pytest.raises(ValueError, match="not integer multiples"):
        P.delay_steps([15.0, 10.0, 0.5 + 1.5e-9], 0.1)
    assert list(P.delay_steps([0.0, 0.0, 0.0], 0.1)) == [0, 0, 0]


# ---- matrix exponential and ZOH ------------------------------------------------------------------------
def test_expm_small_and_zero_matrices():
    np.testing.assert_array_equal(P.expm(np.zeros((3, 3))), np.eye(3))
    assert P.expm(np.zeros((0, 0))).shape == (0, 0)
    # norm <= 1/4: no scaling; a nilpotent matrix: exp = I + A + A^2 / 2 exactly
    A = np.array([[0.0, 0.2, 0.0], [0.0, 0.0, 0.05], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(P.expm(A), np.eye(3) + A + A @ A / 2, rtol=0, atol=1e-16)
    # a rotation generator of angle 3 (norm 3: scaled by 2^-4): exact cos / sin
    G = np.array([[0.0, -3.0], [3.0, 0.0]])
    np.testing.assert_allclose(P.expm(G), [[math.cos(3), -math.sin(3)], [math.sin(3), math.cos(3)]],
                               rtol=0, atol=2e-15)
    # large norm: exp(diag) of a stiff diagonal
    np.testing.assert_allclose(P.expm(np.diag([-40.0, 2.0])), np.diag([math.exp(-40.0), math.exp(2.0)]),
                               rtol=1e-13)


@pytest.mark.parametrize("tau", [0.1, 0.037, 2.5])
def test_zoh_is_the_exponential_of_the_augmented_matrix(tau):
    A, B = linear_model()
    Phi, Gamma = P.zoh(A, B, tau)
    Phi_t, Gamma_t = zoh_truth(tau)
    np.testing.assert_allclose(Phi, Phi_t, rtol=0, atol=1e-13)
    assert np.max(np.abs(Gamma - Gamma_t)) <= 1e-12 * np.max(np.abs(Gamma_t))
    assert Phi.shape == (4, 4) and Gamma.shape == (4, 3)


def test_gauss_node_matrices_are_the_zoh_at_the_nodes():
    pr = P.Predictor(SHORT, H)
    for c, Pc, Gc in zip([(5 - math.sqrt(15)) / 10, 0.5, (5 + math.sqrt(15)) / 10], pr.Phi_c, pr.Gamma_c):
        Phi_t, Gamma_t = zoh_truth(c * H)
        np.testing.assert_allclose(Pc, Phi_t, rtol=0, atol=1e-14)
        assert np.max(np.abs(Gc - Gamma_t)) <= 1e-12 * np.max(np.abs(Gamma_t))
    Phi_t, Gamma_t = zoh_truth(H)
    np.testing.assert_allclose(pr.Gamma_nu_inv @ Gamma_t[1:], np.eye(3), rtol=0, atol=1e-9)


def test_other_nominal_model_is_used():
    M2, D2 = 1.3 * PAPER.M, 0.6 * PAPER.D
    pr = P.Predictor(SHORT, H, M=M2, D=D2)
    Phi_t, Gamma_t = zoh_truth(H, M2, D2)
    np.testing.assert_allclose(pr.Phi, Phi_t, rtol=0, atol=1e-14)
    assert np.max(np.abs(pr.Gamma - Gamma_t)) <= 1e-12 * np.max(np.abs(Gamma_t))


# ---- the horizon: inputs and trajectory --------------------------------------------------------------
@pytest.mark.parametrize("delays", [SHORT, (0.2, 0.0, 0.2)])
def test_inputs_are_the_hand_built_delay_buffer(delays):
    rng = np.random.default_rng(11)
    pr = P.Predictor(delays, H)
    for K in (0, 2, 7):                                      # empty, partly filled, wrapped ring buffer
        commands = list(rng.normal(size=(K, 3)) * U_SCALE)
        st = filled(pr, commands)
        current = rng.normal(size=3) * U_SCALE
        U = pr.inputs(st, current)
        np.testing.assert_array_equal(U, hand_inputs(pr.n, commands, current, pr.N))
        for m0, m1 in ((0, pr.N), (1, pr.N), (0, 1)):
            np.testing.assert_array_equal(pr._inputs_range(st, current, m0, m1), U[m0:m1])
        # delivered now: u_i[k - n_i], the current command where n_i = 0
        delivered = np.array([current[i] if pr.n[i] == 0 else (commands[-pr.n[i]][i] if K >= pr.n[i] else 0.0)
                              for i in range(3)])
        np.testing.assert_array_equal(pr.delivered_now(st, current), delivered)
        # the last command, by default
        if K:
            np.testing.assert_array_equal(pr._past(st, np.ones(3, dtype=int)), commands[-1])


def test_trajectory_is_the_plant_over_the_horizon():
    rng = np.random.default_rng(12)
    pr = P.Predictor(SHORT, H)
    U = rng.normal(size=(3, 3)) * U_SCALE
    w = np.array([2e5, -1e5, 3e7])
    truth = plant_trajectory(ETA, NU, U, w)
    ep, vp = pr.trajectory(ETA, NU, U, w)
    assert ep.shape == (4, 3) and vp.shape == (4, 3)
    np.testing.assert_allclose(ep, truth[:, :3], rtol=0, atol=1e-11)
    np.testing.assert_allclose(vp, truth[:, 3:], rtol=0, atol=1e-13)
    for m in (1, 2, 3):
        e1, v1 = pr._end_state(ETA, NU, U[:m], w)
        np.testing.assert_allclose(e1, truth[m, :3], rtol=0, atol=1e-11)
        np.testing.assert_allclose(v1, truth[m, 3:], rtol=0, atol=1e-13)
        e2, v2 = pr.trajectory(ETA, NU, U[:m], w)
        np.testing.assert_allclose(e2, truth[: m + 1, :3], rtol=0, atol=1e-11)
    # horizon 0: the measurement itself
    e0, v0 = pr.trajectory(ETA, NU, np.zeros((0, 3)), w)
    np.testing.assert_array_equal(e0, ETA[None, :])
    np.testing.assert_array_equal(v0, NU[None, :])


def test_prediction_is_the_plant_at_each_channels_delay():
    rng = np.random.default_rng(13)
    pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0)
    commands = list(rng.normal(size=(5, 3)) * U_SCALE)
    st = filled(pr, commands)
    current = rng.normal(size=3) * U_SCALE
    truth = plant_trajectory(ETA, NU, hand_inputs(pr.n, commands, current, pr.N))
    ep, vp = pr.predict(st, ETA, NU, current=current)
    for j in range(3):
        np.testing.assert_allclose(ep[j], truth[pr.n[j], :3], rtol=0, atol=1e-11)
        np.testing.assert_allclose(vp[j], truth[pr.n[j], 3:], rtol=0, atol=1e-13)
    # without ``current``: the last command held
    truth = plant_trajectory(ETA, NU, hand_inputs(pr.n, commands, commands[-1], pr.N))
    ep, _ = pr.predict(st, ETA, NU)
    for j in range(3):
        np.testing.assert_allclose(ep[j], truth[pr.n[j], :3], rtol=0, atol=1e-11)


def test_measured_load_enters_the_prediction_only_when_asked():
    rng = np.random.default_rng(14)
    load = np.array([3e5, -2e5, 4e7])
    commands = list(rng.normal(size=(4, 3)) * U_SCALE)
    current = rng.normal(size=3) * U_SCALE
    U = hand_inputs((3, 1, 2), commands, current, 3)
    with_load, without = plant_trajectory(ETA, NU, U, load), plant_trajectory(ETA, NU, U)
    for use, truth in ((True, with_load), (False, without)):
        pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0, use_measured_load=use)
        st = filled(pr, commands)
        ep, _ = pr.predict(st, ETA, NU, current=current, load=load)
        np.testing.assert_allclose(ep[0], truth[3, :3], rtol=0, atol=1e-11)
    pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0, use_measured_load=True)
    ep, _ = pr.predict(filled(pr, commands), ETA, NU, current=current)                 # no load given
    np.testing.assert_allclose(ep[0], without[3, :3], rtol=0, atol=1e-11)


def test_prediction_and_command_use_the_observers_current_estimate():
    """Dead-beat observer, nominal plant with an unknown constant load w: after one residual the
    estimate is w, and both predict and command continue the plant with it (at the measurement
    where the estimate is formed: w_hat + a Gamma_nu^-1 (nu - nu_pred))."""
    w = np.array([2e5, -1.5e5, 1e7])
    pr = P.Predictor(SHORT, H, observer_time_constant=0.0, filter_time_constant=0.0)
    x0 = np.concatenate((ETA, NU))
    st = pr.update(pr.initial_state(), x0[:3], x0[3:], np.zeros(3))
    x1 = plant_step(x0, w)                                   # no command delivered yet: the load only
    current = np.array([3e5, -2e5, 1e7])
    truth = plant_trajectory(x1[:3], x1[3:], hand_inputs(pr.n, [np.zeros(3)], current, pr.N), w)
    ep, _ = pr.predict(st, x1[:3], x1[3:], current=current)
    for j in range(3):
        np.testing.assert_allclose(ep[j], truth[pr.n[j], :3], rtol=0, atol=1e-9)
    # command with a law that ignores the state: the same inputs, the same predictions
    tau, ep_c, _ = pr.command(st, x1[:3], x1[3:], lambda e, v: current)
    for j in range(3):
        np.testing.assert_allclose(ep_c[j], truth[pr.n[j], :3], rtol=0, atol=1e-9)


def test_command_adds_the_measured_load_when_asked():
    load = np.array([3e5, -2e5, 4e7])
    current = np.array([1e5, 2e5, 3e6])
    U = hand_inputs((3, 1, 2), [], current, 3)
    truth = plant_trajectory(ETA, NU, U, load)
    pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0, use_measured_load=True)
    _, ep, _ = pr.command(pr.initial_state(), ETA, NU, lambda e, v: current, load=load)
    for j in range(3):
        np.testing.assert_allclose(ep[j], truth[pr.n[j], :3], rtol=0, atol=1e-11)


# ---- the compensated command --------------------------------------------------------------------------
def test_command_evaluates_the_law_at_each_channels_prediction_in_ascending_delay():
    """n = 3, 1, 2: sway (1 step) from history only; yaw (2 steps) with sway's new command held from
    step 1; surge (3 steps) with the new sway and yaw commands. Built by hand with the plant."""
    rng = np.random.default_rng(15)
    pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0)
    commands = list(rng.normal(size=(4, 3)) * U_SCALE)
    st = filled(pr, commands)
    K = np.array([1e5, -2e5, 3e7])

    def law(e, v):
        return K * e + np.array([1e6, 1e6, 1e8]) * v

    calls = []

    def counted(e, v):
        calls.append(e.copy())
        return law(e, v)

    tau, ep, vp = pr.command(st, ETA, NU, counted)
    assert len(calls) == 3
    # sway: history inputs only
    U_sway = hand_inputs(pr.n, commands, np.full(3, np.nan), 1)
    x1 = plant_trajectory(ETA, NU, U_sway)[-1]
    t_sway = law(x1[:3], x1[3:])[1]
    U_yaw = hand_inputs(pr.n, commands, [np.nan, t_sway, np.nan], 2)
    x2 = plant_trajectory(ETA, NU, U_yaw)[-1]
    t_yaw = law(x2[:3], x2[3:])[2]
    U_surge = hand_inputs(pr.n, commands, [np.nan, t_sway, t_yaw], 3)
    x3 = plant_trajectory(ETA, NU, U_surge)[-1]
    t_surge = law(x3[:3], x3[3:])[0]
    np.testing.assert_allclose(tau, [t_surge, t_sway, t_yaw], rtol=1e-10)
    for j, x in zip((0, 1, 2), (x3, x1, x2)):
        np.testing.assert_allclose(ep[j], x[:3], rtol=0, atol=1e-11)
        np.testing.assert_allclose(vp[j], x[3:], rtol=0, atol=1e-13)


def test_per_channel_law_is_asked_only_for_its_channels():
    pr = P.Predictor((0.2, 0.1, 0.2), H, observer_time_constant=None, filter_time_constant=0.0)
    st = filled(pr, [np.array([1e6, 2e6, 3e7])] * 2)
    asked = []

    class Law:
        per_channel = True

        def __call__(self, e, v, channels):
            asked.append(list(channels))
            out = np.full(3, np.nan)
            out[channels] = 7.0 * (np.asarray(channels) + 1)
            return out

    tau, _, _ = pr.command(st, ETA, NU, Law())
    assert asked == [[1], [0, 2]]
    np.testing.assert_array_equal(tau, [7.0, 14.0, 21.0])


def _assert_levels_follow_the_law_by_hand(n, commands, law, tau, ep, steps):
    """Hand loop of future='law': at step m channel i delivers history if m < n_i, else law_i of the
    state at step m; each channel's level state and command must be the hand loop's."""
    x = np.concatenate((ETA, NU))
    states = [x]
    for m in range(steps):
        u = np.array([commands[len(commands) + m - n[i]][i] if m < n[i] else law(x[:3], x[3:])[i]
                      for i in range(3)])
        x = plant_step(x, u)
        states.append(x)
    for j in range(3):
        np.testing.assert_allclose(ep[j], states[n[j]][:3], rtol=0, atol=1e-11)
    np.testing.assert_allclose(tau, [law(states[n[j]][:3], states[n[j]][3:])[j] for j in range(3)], rtol=1e-10)


def test_future_from_the_law_continues_the_prediction_with_the_law():
    """future="law": over the steps where a shorter-delay channel's input is a future command, it is
    that channel's law at the state predicted for that step (hand loop with the plant)."""
    rng = np.random.default_rng(16)
    pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0, future="law")
    commands = list(rng.normal(size=(4, 3)) * U_SCALE)
    st = filled(pr, commands)
    K = np.array([1e5, -2e5, 3e7])

    def law(e, v):
        return K * e + np.array([1e6, 1e6, 1e8]) * v

    tau, ep, _ = pr.command(st, ETA, NU, law)
    _assert_levels_follow_the_law_by_hand(pr.n, commands, law, tau, ep, steps=3)
    # and it differs from the hold (the law moves over the extra steps)
    hold = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0)
    tau_h, ep_h, _ = hold.command(filled(hold, commands), ETA, NU, law)
    assert np.max(np.abs(ep_h[0] - ep[0])) > 1e-8        # 1.3e-7 m: 1e4 x the tolerance above


def test_future_from_the_law_over_longer_segments_and_its_law_evaluations():
    """n = 5, 1, 3: the yaw level continues steps 1, 2 (sway's law at step 2 only: at step 1 = n_y
    the input is sway's command just computed), the surge level steps 3, 4 (sway's, then sway's
    and yaw's laws). The law is evaluated 3 times for the levels and once per step where some
    channel's input is a future command: 6 in all."""
    rng = np.random.default_rng(19)
    delays = (0.5, 0.1, 0.3)
    pr = P.Predictor(delays, H, observer_time_constant=None, filter_time_constant=0.0, future="law")
    commands = list(rng.normal(size=(6, 3)) * U_SCALE)
    st = filled(pr, commands)
    K = np.array([1e5, -2e5, 3e7])
    calls = []

    def law(e, v):
        calls.append(1)
        return K * e + np.array([1e6, 1e6, 1e8]) * v

    tau, ep, _ = pr.command(st, ETA, NU, law)
    assert len(calls) == 6
    _assert_levels_follow_the_law_by_hand(pr.n, commands, law, tau, ep, steps=5)


# ---- observer, update, filter ----------------------------------------------------------------------
def test_update_pushes_the_command_and_predicts_nu_one_step():
    rng = np.random.default_rng(17)
    pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0)
    commands = list(rng.normal(size=(4, 3)) * U_SCALE)
    st = filled(pr, commands)
    u_now = rng.normal(size=3) * U_SCALE
    st2 = pr.update(st, ETA, NU, u_now)
    assert st2.primed is True and st2.head == (st.head + 1) % 3
    np.testing.assert_array_equal(st2.history[st2.head], u_now)
    np.testing.assert_array_equal(pr._past(st2, np.array([1, 2, 3])),
                                  [u_now[0], commands[-1][1], commands[-2][2]])
    delivered = np.array([commands[-3][0], u_now[1] * 0 + commands[-1][1], commands[-2][2]])
    np.testing.assert_allclose(st2.nu_pred, plant_step(np.concatenate((ETA, NU)), delivered)[3:], rtol=0, atol=1e-13)
    # no filter: x_hat stays the initial zeros (a (6,) array, saved with the FMU state)
    assert isinstance(st2.x_hat, np.ndarray) and st2.x_hat is not st.x_hat
    np.testing.assert_array_equal(st2.x_hat, np.zeros(6))
    # a measured load is not used unless asked for
    st3 = pr.update(st, ETA, NU, u_now, load=np.array([1e6, 1e6, 1e8]))
    np.testing.assert_array_equal(st3.nu_pred, st2.nu_pred)
    assert st2.history is not st.history and not np.array_equal(st.history[st2.head], u_now)


def test_update_with_measured_load_and_zero_delay_channel():
    pr = P.Predictor((0.2, 0.0, 0.1), H, observer_time_constant=None, filter_time_constant=0.0,
                     use_measured_load=True)
    st = filled(pr, [np.array([1e6, 2e6, 3e7]), np.array([-1e6, -2e6, -3e7])])
    u_now = np.array([5e5, 6e5, 7e7])
    load = np.array([1e5, 2e5, 3e6])
    st2 = pr.update(st, ETA, NU, u_now, load=load)
    delivered = np.array([1e6, u_now[1], -3e7])              # u_x[k-2], u_y[k] (no delay), u_n[k-1]
    np.testing.assert_allclose(st2.nu_pred, plant_step(np.concatenate((ETA, NU)), delivered + load)[3:],
                               rtol=0, atol=1e-13)
    # asked for, but none given: nothing added
    st3 = pr.update(st, ETA, NU, u_now)
    np.testing.assert_allclose(st3.nu_pred, plant_step(np.concatenate((ETA, NU)), delivered)[3:], rtol=0, atol=1e-13)


def test_dead_beat_observer_finds_a_constant_load_in_one_step():
    """Nominal plant (exact ZOH) with an unknown constant load w: the one-step residual of nu is
    Gamma_nu w, so T_w = 0 gives w_hat = w after one residual, T_w = 5 s the error (1 - a)^k w."""
    w = np.array([2e5, -1.5e5, 1e7])
    for T_w, k in ((0.0, 1), (5.0, 4)):
        pr = P.Predictor(SHORT, H, observer_time_constant=T_w, filter_time_constant=0.0)
        a = 1.0 if T_w == 0 else 1 - math.exp(-H / T_w)
        st = pr.initial_state()
        x = np.concatenate((ETA, NU))
        assert np.array_equal(pr.observe(st, NU), np.zeros(3))           # not primed: no residual
        for _ in range(k):
            st = pr.update(st, x[:3], x[3:], np.zeros(3))
            x = plant_step(x, w)
        np.testing.assert_allclose(pr.observe(st, x[3:]), (1 - (1 - a) ** k) * w, rtol=1e-7)
    # off: never moves
    pr = P.Predictor(SHORT, H, observer_time_constant=None)
    st = pr.update(pr.initial_state(), ETA, NU, np.zeros(3))
    st = dataclasses.replace(st, w_hat=np.array([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(pr.observe(st, NU + 1.0), [1.0, 2.0, 3.0])


def test_filter_step_closed_form():
    x_hat = np.array([1.0, 2.0, 0.3, 0.1, 0.2, 0.03])
    eta, nu = np.array([1.5, 1.0, 0.5]), np.array([0.0, 0.4, 0.01])
    beta = 0.25
    ef, vf = P.filter_step(x_hat, eta, nu, beta)
    # x_hat + beta (y - x_hat)
    np.testing.assert_allclose(ef, [1.125, 1.75, 0.35], rtol=1e-15)
    np.testing.assert_allclose(vf, [0.075, 0.25, 0.025], rtol=1e-14)
    # heading across +-pi: measured -pi + 0.1, predicted pi - 0.1: 0.2 rad apart the short way;
    # filtered 0.75 of the way back from the measurement: -pi + 0.1 - 0.75 * 0.2
    x_hat[2] = math.pi - 0.1
    ef, _ = P.filter_step(x_hat, np.array([0.0, 0.0, -math.pi + 0.1]), nu, beta)
    assert ef[2] == pytest.approx(-math.pi + 0.1 - 0.15, abs=1e-14)
    ef, _ = P.filter_step(x_hat, np.array([0.0, 0.0, math.pi - 0.3]), nu, beta)
    assert ef[2] == pytest.approx(math.pi - 0.3 + 0.75 * 0.2, abs=1e-14)


def test_filter_step_of_integer_arrays_wraps_in_floating_point():
    # predicted heading 0, measured 4 rad: 4 - 2 pi = -2.2832 rad the short way (not int(-2.28) = -2)
    ef, vf = P.filter_step(np.zeros(6, dtype=int), np.array([2, 0, 4]), np.array([1, 0, 0]), 0.5)
    np.testing.assert_allclose(ef, [1.0, 0.0, 4.0 - 0.5 * (4.0 - 2 * math.pi)], rtol=0, atol=1e-15)
    np.testing.assert_allclose(vf, [0.5, 0.0, 0.0], rtol=0, atol=1e-15)


def test_filtered_state_and_its_one_step_model_prediction():
    pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=2.0)
    beta = 1 - math.exp(-H / 2.0)
    st = pr.initial_state()
    # not primed: the measurement itself, as floats (also for an integer measurement)
    ef, vf = pr.filtered(st, ETA, NU)
    np.testing.assert_array_equal(ef, ETA)
    np.testing.assert_array_equal(vf, NU)
    for p in (pr, P.Predictor(SHORT, H, filter_time_constant=0.0)):
        ef, vf = p.filtered(st, [1, 2, 3], [0, 1, 0])
        assert ef.dtype == np.float64 and vf.dtype == np.float64
        np.testing.assert_array_equal(np.concatenate((ef, vf)), [1.0, 2.0, 3.0, 0.0, 1.0, 0.0])
    st = filled(pr, [np.array([1e6, 2e6, 3e7]), np.array([-1e6, 5e5, -3e7])])
    x_hat = np.array([2.9, -2.1, 0.38, 0.25, -0.12, 0.012])
    st = dataclasses.replace(st, x_hat=x_hat)
    ef, vf = pr.filtered(st, ETA, NU)
    np.testing.assert_allclose(ef, x_hat[:3] + beta * (ETA - x_hat[:3]), rtol=1e-14)
    np.testing.assert_allclose(vf, x_hat[3:] + beta * (NU - x_hat[3:]), rtol=1e-13)
    # update: x_hat <- one plant step from the filtered state with the delivered input
    u_now = np.array([4e5, 3e5, 2e7])
    st2 = pr.update(st, ETA, NU, u_now)
    delivered = pr.delivered_now(st, u_now)
    np.testing.assert_array_equal(delivered, [0.0, -1e6 * 0 + 5e5, 3e7])
    truth = plant_step(np.concatenate((ef, vf)), delivered)
    np.testing.assert_allclose(st2.x_hat, truth, rtol=0, atol=1e-12)
    # the prediction starts from the filtered state
    truth = plant_trajectory(ef, vf, pr.inputs(st, np.zeros(3)))
    ep, _ = pr.predict(st, ETA, NU, current=np.zeros(3))
    np.testing.assert_allclose(ep[0], truth[3, :3], rtol=0, atol=1e-11)


def test_filter_with_zero_delays_uses_a_one_step_model():
    pr = P.Predictor((0.0, 0.0, 0.0), H, observer_time_constant=None, filter_time_constant=1.0)
    st = pr.update(pr.initial_state(), ETA, NU, np.array([1e6, 0.0, 0.0]))
    np.testing.assert_allclose(st.x_hat, plant_step(np.concatenate((ETA, NU)), np.array([1e6, 0.0, 0.0])),
                               rtol=0, atol=1e-12)


# ---- controller internal states at the predicted states ------------------------------------------------
def test_pid_integral_step_adds_each_channels_error_at_its_prediction():
    params = pid.PIDParams(eta_d=np.array([1.0, -1.0, 0.5]))
    eta_p = np.array([[3.0, 9.0, 9.0], [9.0, 2.0, 9.0], [9.0, 9.0, 0.5 - math.radians(350.0)]])
    out = P.pid_integral_step(np.array([1.0, 2.0, 3.0]), eta_p, params, 0.1)
    # e_x = 3 - 1, e_y = 2 + 1, e_psi = -350 deg wrapped = +10 deg
    np.testing.assert_allclose(out, [1.2, 2.3, 3.0 + 0.1 * math.radians(10.0)], rtol=1e-14)
    out = P.pid_integral_step([0, 0, 0], np.array([[1, 0, 0], [0, -1, 0], [0, 0, 4]]), pid.PIDParams(), 0.5)
    np.testing.assert_allclose(out, [0.5, -0.5, 0.5 * (4 - 2 * math.pi)], rtol=1e-14)


@pytest.fixture(scope="module")
def bc():
    params = bcfaa.BCFAAParams()
    rng = np.random.default_rng(18)
    theta = np.asfortranarray(rng.normal(size=(params.basis.xi(np.zeros(6)).size, 3)) * 1e5)
    eta_p = np.array([[-9.0, -4.0, -0.15], [-8.5, -4.5, -0.2], [-9.5, -3.5, -0.1]])
    nu_p = np.array([[0.1, 0.05, 0.001], [0.12, 0.02, 0.002], [0.08, 0.06, -0.001]])
    return params, theta, eta_p, nu_p


def test_bcfaa_theta_step_is_eq30_per_column_at_each_prediction(bc):
    params, theta, eta_p, nu_p = bc
    expected = np.column_stack([(theta + 0.1 * bcfaa.theta_dot(eta_p[j], nu_p[j], params))[:, j] for j in range(3)])
    theta0 = theta.copy()
    out = P.bcfaa_theta_step(theta, eta_p, nu_p, params, 0.1)
    np.testing.assert_allclose(out, expected, rtol=1e-13, atol=1e-9)
    np.testing.assert_array_equal(theta, theta0)                        # not mutated
    # with the basis and z2 given, into a given array, in place: the same numbers
    xi = [params.basis.xi(np.concatenate((eta_p[j], nu_p[j]))) for j in range(3)]
    z2 = [bcfaa.z2_of(eta_p[j], nu_p[j], params) for j in range(3)]
    buf = np.zeros_like(theta)
    got = P.bcfaa_theta_step(theta, eta_p, nu_p, params, 0.1, xi=xi, out=buf, z2=z2)
    assert got is buf
    np.testing.assert_array_equal(buf, out)
    th = theta.copy(order="F")
    assert P.bcfaa_theta_step(th, eta_p, nu_p, params, 0.1, out=th) is th
    np.testing.assert_array_equal(th, out)
    # the basis and z2 the caller gives are the ones used (zero basis or zero z2: no adaptation)
    zeros_xi = [np.zeros_like(x) for x in xi]
    np.testing.assert_array_equal(P.bcfaa_theta_step(theta, eta_p, nu_p, params, 0.1, xi=zeros_xi), theta)
    np.testing.assert_array_equal(P.bcfaa_theta_step(theta, eta_p, nu_p, params, 0.1, z2=[(0.0, 0.0, 0.0)] * 3),
                                  theta)
    # an integer theta (all zeros) gets the floating-point update, in a new column-major array
    got = P.bcfaa_theta_step(np.zeros(theta.shape, dtype=int), eta_p, nu_p, params, 0.1)
    assert got.dtype == np.float64 and got.flags.f_contiguous
    np.testing.assert_allclose(got, out - theta, rtol=1e-9, atol=1e-9)
    # all rows the measurement: theta + h theta_dot at the measurement (the uncompensated law)
    same = np.tile(eta_p[0], (3, 1)), np.tile(nu_p[0], (3, 1))
    np.testing.assert_allclose(P.bcfaa_theta_step(theta, *same, params, 0.1),
                               theta + 0.1 * bcfaa.theta_dot(eta_p[0], nu_p[0], params), rtol=1e-13, atol=1e-9)


def test_bcfaa_law_is_eq16_per_channel_and_keeps_the_basis(bc):
    params, theta, eta_p, nu_p = bc
    ff = np.array([1e5, -2e5, 3e6])
    law = P.BCFAALaw(theta, ff, params)
    assert law.per_channel is True
    for j in range(3):
        ref = bcfaa.control(eta_p[j], nu_p[j], theta, ff, params)
        np.testing.assert_allclose(law(eta_p[j], nu_p[j]), ref, rtol=1e-13)
        out = law(eta_p[j], nu_p[j], [j])
        assert out[j] == pytest.approx(ref[j], rel=1e-13) and np.count_nonzero(out) == 1
        np.testing.assert_array_equal(law.xi_at(eta_p[j], nu_p[j]),
                                      params.basis.xi(np.concatenate((eta_p[j], nu_p[j]))))
        assert law.z2_at(eta_p[j], nu_p[j]) == pytest.approx(bcfaa.z2_of(eta_p[j], nu_p[j], params), rel=1e-15)


def test_bcfaa_law_evaluates_the_basis_once_per_state(bc):
    params, theta, eta_p, nu_p = bc
    count = []

    class Counting:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def xi(self, x):
            count.append(1)
            return self.inner.xi(x)

    class Params:
        basis = Counting(params.basis)

        def __getattr__(self, name):
            return getattr(params, name)

    law = P.BCFAALaw(theta, np.zeros(3), Params())
    tau = law(eta_p[0], nu_p[0], [0])
    tau1 = law(eta_p[0], nu_p[0], [1])
    xi = law.xi_at(eta_p[0], nu_p[0])
    law.z2_at(eta_p[0], nu_p[0])
    assert len(count) == 1 and law.xi_at(eta_p[0], nu_p[0]) is xi
    law(eta_p[1], nu_p[1])
    assert len(count) == 2
    ref = bcfaa.control(eta_p[0], nu_p[0], theta, np.zeros(3), params)
    assert tau[0] == pytest.approx(ref[0], rel=1e-13) and tau1[1] == pytest.approx(ref[1], rel=1e-13)


def test_bcfaa_compensated_is_the_command_of_the_bcfaa_law(bc):
    params, theta, _, _ = bc
    pr = P.Predictor(SHORT, H, observer_time_constant=None, filter_time_constant=0.0, use_measured_load=True)
    commands = [np.array([1e6, -1e6, 1e8]), np.array([2e6, 5e5, -1e8]), np.array([-1e6, 1e6, 5e7])]
    st = filled(pr, commands)
    eta, nu = np.array([-9.0, -4.0, -0.15]), np.array([0.1, 0.05, 0.001])
    ff = np.array([1e5, -2e5, 3e6])
    for load in (None, np.array([3e5, 1e5, 1e7])):
        tau, ep, vp, aux = P.bcfaa_compensated(pr, st, eta, nu, theta, ff, params, load=load)
        ref_tau, ref_ep, ref_vp = pr.command(st, eta, nu, lambda e, v: bcfaa.control(e, v, theta, ff, params),
                                             load=ff if load is None else load)
        np.testing.assert_allclose(tau, ref_tau, rtol=1e-12)
        np.testing.assert_array_equal(ep, ref_ep)
        for j in range(3):
            np.testing.assert_array_equal(aux["xi"][j], params.basis.xi(np.concatenate((ep[j], vp[j]))))
            assert aux["z2"][j] == pytest.approx(bcfaa.z2_of(ep[j], vp[j], params), rel=1e-15)
