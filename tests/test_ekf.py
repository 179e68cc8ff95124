"""The DP extended Kalman filter (dpcosim/ekf.py) against independent truth.

The model is typed again here (not taken from dpcosim.ekf): the continuous linear system at psi = 0
(wave filter, kinematics, Markov bias, M nu' = -D nu + b + tau), discretised with scipy.linalg.expm
(Phi) and Van Loan's exact process-noise integral; the steady-state covariance and gain are
scipy.linalg.solve_discrete_are's. The truth of the closed-loop cases is a ship at rest under a
constant earth-fixed load, or the same model's exact (expm) response.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are

from dpcosim import ekf, vessel

M, D = vessel.M_PAPER, vessel.D_PAPER
TP = 8.5


@pytest.fixture(scope="module")
def p():
    return ekf.tune(M, D, TP)


def continuous(p):
    """(A, Q_c, H) of the linear model at psi = 0, nu = 0, b = 0, typed from the module docstring."""
    w0, lam = p.w0, p.lam
    A = np.zeros((15, 15))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 0:3] = -np.diag(w0 ** 2)
    A[3:6, 3:6] = -np.diag(2 * lam * w0)
    A[6:9, 12:15] = np.eye(3)                      # eta' = R(0) nu
    A[9:12, 9:12] = -np.diag(1 / p.T_b)
    Minv = np.linalg.inv(M)
    A[12:15, 9:12] = Minv
    A[12:15, 12:15] = -Minv @ D
    Q = np.zeros((15, 15))
    Q[3:6, 3:6] = np.diag(p.q_w)
    Q[9:12, 9:12] = np.diag(p.q_b)
    Q[12:15, 12:15] = Minv @ np.diag(p.q_nu) @ Minv.T
    H = np.zeros((3, 15))
    H[:, 3:6] = np.eye(3)
    H[:, 6:9] = np.eye(3)
    return A, Q, H


def van_loan(A, Q, h):
    """(Phi, Q_d) exactly: Q_d = int_0^h exp(A s) Q exp(A^T s) ds (Van Loan 1978)."""
    n = A.shape[0]
    C = np.zeros((2 * n, 2 * n))
    C[:n, :n] = -A
    C[:n, n:] = Q
    C[n:, n:] = A.T
    E = expm(C * h)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


def test_tuning_figures_by_hand(p):
    # R: DGNSS 0.2 m white + 0.4 m Gauss-Markov per 1 Hz fix, gyro 0.07 deg white + 0.1 deg bias
    assert p.r[:2].tolist() == pytest.approx([0.2, 0.2], rel=1e-12)
    assert p.r[2] == pytest.approx(math.radians(0.07) ** 2 + math.radians(0.1) ** 2, rel=1e-12)
    f = ekf.ExtendedKalmanFilter(p, h=0.1)
    assert np.diag(f.R).tolist() == pytest.approx([2.0, 2.0, p.r[2]], rel=1e-12)     # held 10 steps
    w0 = 2 * math.pi / TP
    assert p.q_w[0] == pytest.approx(4 * 0.1 * w0 * 0.1 ** 2, rel=1e-12)
    # fast-force noise: force_std 2e4 N, 1.5e5 N, 1e6 N m over 10 s (the plant's load density at 12-18 s)
    assert p.q_nu.tolist() == pytest.approx([2 * 4e8 * 10, 2 * 2.25e10 * 10, 2 * 1e12 * 10], rel=1e-12)
    assert p.q_b.tolist() == pytest.approx([4e8 / 100, 2.25e10 / 100, 2.25e12 / 100], rel=1e-12)


def test_wf_intensity_gives_the_stationary_std():
    """The WF model driven by q of wf_intensity has the stationary output std asked for: the
    continuous Lyapunov equation A P + P A^T + G q G^T = 0 solved by Kronecker products."""
    w0, lam, std = 0.74, 0.1, 0.087
    q = ekf.wf_intensity(std, w0, lam)
    A = np.array([[0.0, 1.0], [-w0 ** 2, -2 * lam * w0]])
    G = np.array([[0.0], [1.0]])
    P = np.linalg.solve(np.kron(np.eye(2), A) + np.kron(A, np.eye(2)), -(G @ G.T * q).ravel()).reshape(2, 2)
    assert math.sqrt(P[1, 1]) == pytest.approx(std, rel=1e-10)


def test_expm_equals_scipy():
    rng = np.random.default_rng(3)
    for scale in (0.01, 0.3, 3.0, 40.0):            # no scaling, and 1 to 7 squarings
        A = rng.normal(size=(15, 15)) * scale / 15
        np.testing.assert_allclose(ekf.expm(A), expm(A), rtol=1e-10, atol=1e-12 * np.abs(expm(A)).max())


def test_jacobian_equals_finite_differences(p):
    f = ekf.ExtendedKalmanFilter(p)
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.normal(size=6) * 0.1, [3.0, -2.0, 2.2], [2e5, -3e5, 4e6], [0.3, -0.2, 0.004]])
    tau = np.array([1e5, -2e5, 3e6])
    J = ekf.jacobian(p, x)
    for j in range(15):
        dx = np.zeros(15)
        dx[j] = 1e-6 * max(1.0, abs(x[j]))
        col = (f.f(x + dx, tau) - f.f(x - dx, tau)) / (2 * dx[j])
        np.testing.assert_allclose(J[:, j], col, rtol=1e-6, atol=1e-12)


def test_steady_state_gain_is_the_riccati_solution(p):
    """Linear case (psi = 0, inputs 0, so the state stays 0 and Phi, Q_d are constant): the EKF's
    a-priori covariance converges to the DARE's P, its gain to P H^T (H P H^T + R)^-1. Step 1 s
    (R then counts a fix once); Phi from scipy's expm of the typed A, Q_d as the module states
    (trapezoid); Van Loan's exact Q_d differs from it by < 1e-3 relative."""
    h = 1.0
    f = ekf.ExtendedKalmanFilter(p, h=h)
    A, Qc, H = continuous(p)
    Phi = expm(A * h)
    Qd = 0.5 * h * (Phi @ Qc @ Phi.T + Qc)
    phi_e, qd_e = van_loan(A, Qc, h)
    assert np.abs(Qd - qd_e).max() <= 2e-3 * np.abs(qd_e).max()
    Phi_ekf, Qd_ekf = f.discretise(np.zeros(15), h)
    np.testing.assert_allclose(Phi_ekf, Phi, rtol=1e-9, atol=1e-13)
    R = np.diag(p.r)
    P = solve_discrete_are(Phi.T, H.T, Qd, R)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    st = ekf.EKFState()
    for _ in range(3500):                       # slowest closed-loop mode < 220 s: > 16 time constants
        st = f.step(st, np.zeros(3), True, np.zeros(3))
    assert np.all(st.vector() == 0)
    scale = np.sqrt(np.outer(np.diag(P), np.diag(P)))       # each entry against its variances
    assert np.abs((st.P - P) / scale).max() < 1e-6
    np.testing.assert_allclose(np.diag(st.P), np.diag(P), rtol=1e-6)
    Kf = f.gain(st.P)
    np.testing.assert_allclose(Kf, K, rtol=1e-5, atol=1e-9 * np.abs(K).max())


def steady_filter(p, h=0.1):
    """(Phi, K, H, G) of the steady linear filter at psi = 0 (DARE) and the exact zero-order-hold
    input matrix G of tau."""
    A, Qc, H = continuous(p)
    Phi = expm(A * h)
    Qd = 0.5 * h * (Phi @ Qc @ Phi.T + Qc)
    R = ekf.ExtendedKalmanFilter(p, h=h).R
    P = solve_discrete_are(Phi.T, H.T, Qd, R)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    C = np.zeros((18, 18))
    C[:15, :15] = A
    C[12:15, 15:] = np.linalg.inv(M)
    G = expm(C * h)[:15, 15:]
    return Phi, K, H, G


def band_transfer(p, h=0.1, n=200):
    """Mean over the 4-15 s band (n frequencies, evenly spaced in rad/s) of |G_ii|^2 of the steady
    filter's transfer from the measured pose y_i to the a-priori estimate eta^_i, per axis (G from
    x^-_{k+1} = Phi (I - K H) x^-_k + Phi K y_k)."""
    Phi, K, H, _ = steady_filter(p, h)
    A, B = Phi @ (np.eye(15) - K @ H), Phi @ K
    out = np.zeros(3)
    for w in np.linspace(2 * math.pi / 15, 2 * math.pi / 4, n):
        G = np.linalg.solve(np.exp(1j * w * h) * np.eye(15) - A, B)
        out += np.abs(np.diag(G[6:9, :])) ** 2
    return out / n


def test_default_q_keeps_the_wave_band_out_of_the_pose_estimate(p):
    """Issue 23's wave-filtering target is a tenth of the raw-fed command's 4-15 s power. The raw
    reference feeds the controller the measured pose itself (transfer 1); the default Q (force_std
    2e4 N, 1.5e5 N, 1e6 N m: the plant's fast unmodelled load's density at 12-18 s, docs/observer_ekf.md
    "Tuning") passes at most 10 % of the band's pose power (flat across the band) to eta^ on every axis:
    0.7 / 0.5 / 7.3 %. The first tuning (1e5, 5e5, 4e6 N m: the load's level near zero frequency)
    passed 24 % in yaw, and in the 3 h BF 6 runs its command reached 0.23 of the raw one in yaw (PID)
    and sway (BCFAA)."""
    new = band_transfer(p)
    np.testing.assert_allclose(new, [0.0068, 0.0045, 0.0731], rtol=0.05)
    assert np.all(new <= 0.1), new
    old = band_transfer(ekf.tune(M, D, TP, force_std=(1.0e5, 5.0e5, 4.0e6)))
    assert old[2] > 0.2 and np.all(new < 0.35 * old), (old, new)


def test_bias_converges_to_a_constant_load(p):
    """Ship at rest (psi = 0) under a constant load b0 balanced by the thrust (tau = -b0): the
    bias estimate reaches the steady filter's fixed point x = Phi (I - K H) x + Phi K y + G tau
    (DARE gain, solved here) within 0.2 % of b0 after 6 of its slowest time constants T_s, and has
    covered at least 1 - e^-1 of the way after 2 T_s. The fixed point is short of b0 by the leak
    of the Markov bias b' = -b / T_b (T_b = 1e4 s, the passive observer's): 0.5-0.8 % with the
    default Q (force_std 2e4 N, 1.5e5 N, 1e6 N m, docs/observer_ekf.md "Tuning"; the first tuning,
    force_std 1e5 / 5e5 / 4e6, had T_s = 224 s and a leak of 1.4-2.4 %: the less fast force noise the
    filter assumes, the more of a slow innovation it gives the bias). Step 0.5 s (the filter's R
    follows the step: a fix held two steps)."""
    h = 0.5
    Phi, K, H, G = steady_filter(p, h)
    A_cl = Phi @ (np.eye(15) - K @ H)
    Ts = -h / np.log(np.abs(np.linalg.eigvals(A_cl))).max()
    assert 60 < Ts < 90                         # 74.6 s with the default tuning (224 s with the first)
    b0 = np.array([2e5, -4e5, 3e6])
    x_ss = np.linalg.solve(np.eye(15) - A_cl, G @ -b0)
    leak = (b0 - x_ss[9:12]) / b0
    assert np.all((0.004 < leak) & (leak < 0.01)), leak      # 0.75, 0.50, 0.81 %
    f = ekf.ExtendedKalmanFilter(p, h=h)
    st = ekf.EKFState()
    err = {}
    n2, n6 = int(2 * Ts / h), int(6 * Ts / h)
    for k in range(n6):
        st = f.step(st, np.zeros(3), True, -b0)
        if k + 1 in (n2, n6):
            err[k + 1] = np.abs(st.b - b0) / np.abs(b0)
    assert np.all(err[n2] < math.exp(-1)), err[n2]
    assert np.all(np.abs(st.b - x_ss[9:12]) < 0.002 * np.abs(b0)), (st.b, x_ss[9:12])
    assert np.hypot(*st.eta[:2]) < 0.01


@pytest.mark.parametrize("psi0", [2.0, -2.5])
def test_bias_is_earth_fixed_at_any_heading(p, psi0):
    """The ship at rest at heading psi0 under the load whose body-frame components are those of
    the psi = 0 case (tau = -b_body, earth-fixed load R(psi0) b_body): the filter is the psi = 0
    filter seen in a rotated earth frame (the bias noise is given per hull axis and rotated,
    EKFParams.Q_c), so the load estimate in the body frame, R(psi0)^T b^, settles where the psi = 0
    case's fixed point does (within 0.2 % of the load; the rotation and its Jacobian in play)."""
    h = 0.5
    b_body = np.array([2e5, -4e5, 3e6])
    Phi, K, H, G = steady_filter(p, h)
    x_ss = np.linalg.solve(np.eye(15) - Phi @ (np.eye(15) - K @ H), G @ -b_body)
    f = ekf.ExtendedKalmanFilter(p, h=h)
    R0 = np.array([[math.cos(psi0), -math.sin(psi0), 0], [math.sin(psi0), math.cos(psi0), 0], [0, 0, 1]])
    st = ekf.EKFState()
    for _ in range(int(1600 / h)):
        st = f.step(st, np.array([0.0, 0.0, psi0]), True, -b_body)
    got = R0.T @ st.b
    assert np.all(np.abs(got - x_ss[9:12]) < 0.002 * np.abs(b_body)), (got, x_ss[9:12])
    assert abs(st.eta[2] - psi0) < 1e-4 and np.hypot(*st.eta[:2]) < 0.01


def test_dead_reckoning_follows_the_model_and_its_covariance(p):
    """After 30 s at rest (no load: the linear case), a 60 s position dropout with garbage
    positions fed in: the position is dead reckoning (eta^ follows the model: the ship at rest
    stays put, however far the garbage), the heading stays aided, and the covariance of the
    position grows as the model predicts: Phi P Phi^T + Q_d with Van Loan's exact Q_d and the
    heading update, typed here."""
    h = 0.1
    f = ekf.ExtendedKalmanFilter(p, h=h)
    b0 = np.zeros(3)
    st = ekf.EKFState()
    for _ in range(int(30 / h)):               # any a-priori P will do: compared from where it is
        st = f.step(st, np.zeros(3), True, -b0)
    eta0 = st.eta.copy()
    A, Qc, H = continuous(p)
    Phi, Qd = van_loan(A, Qc, h)
    Pm = st.P.copy()
    Hp = H[2:3]
    Rp = f.R[2:3, 2:3]
    var_x = [Pm[6, 6]]
    for k in range(int(60 / h)):
        st = f.step(st, np.array([1e3, -1e3, 0.0]), False, -b0)       # garbage: must be ignored
        K = Pm @ Hp.T @ np.linalg.inv(Hp @ Pm @ Hp.T + Rp)
        Pm = Phi @ (np.eye(15) - K @ Hp) @ Pm @ Phi.T + Qd
        var_x.append(Pm[6, 6])
    assert np.abs(st.eta[:2] - eta0[:2]).max() < 0.01
    np.testing.assert_allclose(st.P[6, 6], var_x[-1], rtol=2e-3)
    np.testing.assert_allclose(st.P[7, 7], Pm[7, 7], rtol=2e-3)
    # it grows: the position std at least doubles over 60 s (velocity noise integrated twice)
    assert math.sqrt(var_x[-1]) > 2 * math.sqrt(var_x[0])
    # signal back: the fix pulls the estimate (the garbage now counts)
    st2 = f.step(st, np.array([1e3, -1e3, 0.0]), True, -b0)
    assert st2.eta[0] > st.eta[0] + 1.0


def typed_model(t, x, tau=np.zeros(3)):
    """The EKF's noise-free model typed from the module docstring (nonlinear in psi)."""
    w0, lam = 2 * math.pi / TP, 0.1
    c, s = math.cos(x[8]), math.sin(x[8])
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    dx = np.zeros(15)
    dx[0:3] = x[3:6]
    dx[3:6] = -w0 ** 2 * x[0:3] - 2 * lam * w0 * x[3:6]
    dx[6:9] = R @ x[12:15]
    dx[9:12] = -x[9:12] / 1e4
    dx[12:15] = np.linalg.solve(M, -D @ x[12:15] + R.T @ x[9:12] + tau)
    return dx


def test_dead_reckoning_mean_is_the_exact_model_response(p):
    """Dead reckoning from a state with a velocity, a bias and a WF motion: with the position
    invalid and the heading measured as the model's own heading (so its innovation is zero), the
    EKF's estimate follows the noise-free model, integrated here by scipy's solve_ivp (rtol 1e-10),
    for 60 s (RK4 at 0.1 s: to 1e-6)."""
    from scipy.integrate import solve_ivp

    f = ekf.ExtendedKalmanFilter(p, h=0.1)
    x0 = np.zeros(15)
    x0[0:6] = [0.01, 0.0, 0.0, 0.05, -0.03, 0.001]
    x0[9:12] = [1e5, -2e5, 1e6]
    x0[12:15] = [0.2, -0.1, 0.001]
    tau = np.array([-5e4, 1e5, -2e6])
    ts = np.arange(601) * 0.1
    sol = solve_ivp(typed_model, (0, 60), x0, t_eval=ts, args=(tau,), rtol=1e-10, atol=1e-12)
    st = ekf.EKFState(x0[0:6].copy(), x0[6:9].copy(), x0[9:12].copy(), x0[12:15].copy(), np.diag(p.p0), True)
    for k in range(600):
        psi_meas = sol.y[8, k] + sol.y[5, k]            # y_psi = psi + psi_wf of the model
        st = f.step(st, np.array([1e3, 1e3, psi_meas]), False, tau)
    want = sol.y[:, -1]
    np.testing.assert_allclose(st.vector(), want, rtol=1e-5, atol=1e-6)


def test_heading_innovation_wraps():
    """Measured heading around +-pi (alternating +pi - e, -pi + e): the estimate stays at pi
    (mod 2 pi), no 2 pi jump into the innovation."""
    p = ekf.tune(M, D, TP)
    f = ekf.ExtendedKalmanFilter(p)
    st = ekf.EKFState()
    for k in range(300):
        y = np.array([0.0, 0.0, math.pi - 0.001 if k % 2 else -math.pi + 0.001])
        st = f.step(st, y, True, np.zeros(3))
        assert abs(math.remainder(st.eta[2] - math.pi, 2 * math.pi)) < 0.01


@pytest.mark.parametrize("which, name", [(("y", 0), "x_meas"), (("y", 2), "psi_meas"), (("tau", 1), "tau_y")])
def test_nan_inputs_refused_naming_the_input(p, which, name):
    f = ekf.ExtendedKalmanFilter(p)
    y, tau = np.zeros(3), np.zeros(3)
    (y if which[0] == "y" else tau)[which[1]] = math.nan
    with pytest.raises(ValueError, match=f"EKF refuses non-finite input {name} = nan"):
        f.step(ekf.EKFState(), y, True, tau)


@pytest.mark.parametrize("kw, name", [({"Tp": 0.0}, "Tp"), ({"pos_white": -1.0}, "pos_white"),
                                      ({"bias_corr": math.inf}, "bias_corr"),
                                      ({"force_std": (1.0, math.nan, 1.0)}, "force_std")])
def test_tuning_refuses_bad_figures(kw, name):
    args = dict(Tp=TP)
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        ekf.tune(M, D, **args)


def test_no_valid_position_yet_holds_the_state(p):
    f = ekf.ExtendedKalmanFilter(p)
    st = f.step(ekf.EKFState(), np.array([5.0, 5.0, 0.1]), False, np.ones(3))
    assert not st.started and np.all(st.eta == 0)
    st = f.step(st, np.array([5.0, 5.0, 0.1]), True, np.zeros(3))
    assert st.started and st.eta[:2] == pytest.approx([5.0, 5.0], abs=0.05)
