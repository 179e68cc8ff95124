"""The irregular sea, the sensors and the observer at loop and FMU level against independent truth
(issue 27, item 3: each planted bug of tests/mutation/bugs.py in these modules is caught by a
closed-loop or FMU-level test).

Truth:
- the environment FMU's slowly varying drift in a long-crested beam sea: its mean is twice the
  spectral integral 2 int S(w) T(w) dw (Newman 1974; the JONSWAP spectrum of DNV-RP-C205 eq. 3.5.5.1
  and eq. 36's dimensional drift per squared amplitude typed here, from dpcosim.environment's eq. 37
  coefficients, beyond lambda / L = 1.2 decayed as (1.2 L / lambda)^2, the rule waves.py documents);
- the sensors FMU's DGNSS white noise: its standard deviation is the parameter (0.2 m, SPEC 10);
- a DP loop whose controller is fed by the observer (PD on eta^, nu^ plus the bias feedforward
  -R^T b^) under a constant surge load: with the vessel obeying the observer's own model and a
  noiseless measured pose, the estimation error obeys Fossen & Strand's linear error dynamics
  (typed here, the affine leak term b / T_b included), so b^(t) is known in closed form from the
  matrix exponential.
"""

import math

import numpy as np
import pytest
from scipy import integrate
from scipy.linalg import expm

from dpcosim import environment as env
from dpcosim import observer, vessel

G = 9.81


def jonswap(w, hs, tp, gamma):
    wp = 2 * math.pi / tp
    sig = 0.07 if w <= wp else 0.09
    pm = 5 / 16 * hs**2 * wp**4 / w**5 * math.exp(-1.25 * (wp / w) ** 4)
    return (1 - 0.287 * math.log(gamma)) * pm * gamma ** math.exp(-((w - wp) ** 2) / (2 * sig**2 * wp**2))


def test_environment_fmu_irregular_mean_drift_is_the_spectral_integral(slave):
    """A long-crested beam sea from the east (Hs 5.7 m, Tp 10 s, DNV's gamma), the ship at rest heading
    north: the mean sway drift over 40 min against 2 int S T_y dw. Measured: 1.010 of the integral for
    this seed (a 40 min record of a slowly varying force: 15 % allowed); the drift sum with a sign
    error in its cross terms has mean ~0."""
    hs, tp = 5.7, 10.0
    s = slave("environment", {"sea": "irregular", "hs": hs, "tp": tp, "collinear": 1, "direction_deg": 90.0,
                              "components": 150, "seed": 3, "wind_speed": 0.0, "current_speed": 0.0})
    h, n = 1.0, 2400
    drift = []
    for k in range(n):
        s.set(x=0.0, y=0.0, psi=0.0, u=0.0, v=0.0, r=0.0)
        drift.append(s.get("tau_drift_x", "tau_drift_y", "tau_drift_n"))
        s.step(k * h, h)
    mean = np.array(drift).mean(axis=0)
    # DNV-RP-C205 3.5.5.5: Tp / sqrt(Hs) = 4.1885 -> gamma = exp(5.75 - 1.15 x 4.1885)
    gamma = math.exp(5.75 - 1.15 * tp / math.sqrt(hs))
    L, rho = 185.0, 1024.0
    chi = math.radians(90.0 + 180.0)       # travelling west: to port

    def T_y(w):
        lam = 2 * math.pi * G / w**2
        k = min(lam / L, 1.2)
        _, cy, _ = env.wave_drift_coefficients(k * L, L)
        cy = cy * (1.2 / (lam / L)) ** 2 if lam / L > 1.2 else cy
        return 0.5 * rho * G * L * cy * math.sin(chi)

    wp = 2 * math.pi / tp
    integral = 2 * integrate.quad(lambda w: jonswap(w, hs, tp, gamma) * T_y(w), 0.5 * wp, 4 * wp, points=[wp],
                                  limit=400)[0]
    assert integral < 0                                    # pushed to port
    assert mean[1] / integral == pytest.approx(1.0, abs=0.15)
    assert abs(mean[0]) < 0.05 * abs(mean[1])              # beam sea: no mean surge drift


def test_sensors_fmu_dgnss_white_noise_std_is_the_parameter(slave):
    """White noise only (drift std 0, no latency), 1 Hz samples on a 1 s grid: 2 x 2000 samples,
    std 0.2 m within 5 % (the estimate's own std is 1.1 %); the two axes and neighbours uncorrelated."""
    s = slave("sensors", {"seed": 12, "sample_step": 1.0, "pos_gm_std": 0.0, "pos_latency": 0.0})
    xy = []
    for k in range(2000):
        s.set(x=10.0, y=-5.0, psi=0.0, u=0.0, v=0.0, r=0.0, x_wf=0.0, y_wf=0.0, psi_wf=0.0,
              wind_speed_true=0.0, wind_direction_true=0.0)
        xy.append(s.get("x_meas", "y_meas"))
        s.step(k * 1.0, 1.0)
    e = np.array(xy) - [10.0, -5.0]
    assert e.std(axis=0) == pytest.approx([0.2, 0.2], rel=0.05)
    assert abs(e.mean()) < 0.02
    assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 0.07
    assert abs(np.corrcoef(e[:-1, 0], e[1:, 0])[0, 1]) < 0.07


def error_system(p):
    """Fossen & Strand's estimation error (truth - estimate) at psi = 0 with a constant true bias b
    and no WF motion, typed: state [xi~ (6), eta~ (3), b~ (3), nu~ (3)], plus b in the affine term."""
    w0, lam, zeta, wc = p.w0, p.lam, p.zeta, p.wc
    K1 = np.vstack([np.diag(-2 * (zeta - lam) * wc / w0), np.diag(2 * w0 * (zeta - lam))])
    Aw = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.diag(w0 ** 2), -np.diag(2 * lam * w0)]])
    C = np.zeros((3, 15)); C[:, 3:6] = np.eye(3); C[:, 6:9] = np.eye(3)   # y~ = C_w xi~ + eta~
    Minv = np.linalg.inv(vessel.M_PAPER)
    A = np.zeros((15, 15))
    A[0:6, 0:6] = Aw; A[0:6] -= K1 @ C
    A[6:9, 12:15] = np.eye(3); A[6:9] -= np.diag(wc) @ C
    A[9:12, 9:12] = -np.diag(1 / p.T_b); A[9:12] -= np.diag(p.K3) @ C     # b~' = (b - b~)/T_b - K3 y~
    A[12:15, 12:15] = -Minv @ vessel.D_PAPER; A[12:15, 9:12] = Minv; A[12:15] -= Minv @ np.diag(p.K4) @ C
    return A


def test_observer_in_the_dp_closed_loop_bias_estimate_follows_the_error_dynamics():
    p = observer.tune(vessel.M_PAPER, vessel.D_PAPER, 8.5)
    obs = observer.PassiveObserver(p, h=0.1, substeps=2)
    M, D = vessel.M_PAPER, vessel.D_PAPER
    Minv = np.linalg.inv(M)
    b = np.array([2e5, 0.0, 0.0])            # constant surge load, earth-fixed
    Kp, Kd = np.diag([4.6e5, 14.2e5, 8.1e8]), np.diag([3e6, 7.4e6, 3.5e9])
    eta, nu = np.zeros(3), np.zeros(3)
    st = obs.start(eta)
    h, n = 0.1, 3000
    A = error_system(p)
    aug = np.zeros((16, 16)); aug[:15, :15] = A; aug[9:12, 15] = b / p.T_b
    e0 = np.r_[np.zeros(9), b, np.zeros(3), 1.0]
    checks = {300: None, 600: None, 1200: None, 2999: None}
    for k in range(n):
        R = np.eye(3)                          # heading stays 0: surge only (M, D decoupled in surge)
        tau = -Kp @ st.eta - Kd @ st.nu - R.T @ st.b           # the controller fed by the observer
        if k in checks:
            checks[k] = st.b.copy()
        st = obs.step(st, eta, True, tau)
        for _ in range(10):                    # the vessel: the observer's model with the true load, RK4
            f = lambda e, v: (R @ v, Minv @ (-D @ v + R.T @ b + tau))
            dt = h / 10
            k1 = f(eta, nu); k2 = f(eta + dt / 2 * k1[0], nu + dt / 2 * k1[1])
            k3 = f(eta + dt / 2 * k2[0], nu + dt / 2 * k2[1]); k4 = f(eta + dt * k3[0], nu + dt * k3[1])
            eta = eta + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            nu = nu + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    assert abs(eta[2]) < 1e-12 and abs(eta[1]) < 1e-12
    for k, b_hat in checks.items():
        want = b - (expm(aug * k * h) @ e0)[9:12]
        # measured: within 0.1 % of the load (the measurement held over a step); b^ / b is 0.58 at
        # 30 s, 0.86 at 60 s, 0.98 at 120 s, 0.9966 at 300 s (half the bias gain: 0.32, 0.58, 0.84, 0.985)
        assert b_hat[0] == pytest.approx(want[0], abs=0.02 * b[0]), (k, b_hat[0] / b[0], want[0] / b[0])
    # the bias feedforward holds the ship on station once b^ has converged
    assert abs(eta[0]) < 0.05
