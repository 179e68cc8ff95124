"""dpcosim.pid: eq. 41-43 with the sign erratum of SPEC section 4 and the heading error wrapped.

Oracles: hand-computed thrust for unit errors, the corrected law typed again, the eigenvalues of
the linearised continuous-time closed loop (typed from eq. 42, 44, 45), and the closed-form
solution of the decoupled surge loop.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from conftest import PAPER, R_typed
from dpcosim import pid, vessel
from dpcosim.pid import PIDParams

ZERO = np.zeros(3)


def test_gains_are_eq_42_and_43(paper):
    np.testing.assert_array_equal(pid.GAINS_NODELAY["KP"], paper.KP)
    np.testing.assert_array_equal(pid.GAINS_NODELAY["KI"], paper.KI)
    np.testing.assert_array_equal(pid.GAINS_NODELAY["KD"], paper.KD)
    np.testing.assert_array_equal(pid.GAINS_DELAY["KP"], paper.KP_delay)
    np.testing.assert_array_equal(pid.GAINS_DELAY["KI"], paper.KI_delay)
    np.testing.assert_array_equal(pid.GAINS_DELAY["KD"], paper.KD_delay)
    p = PIDParams()
    np.testing.assert_array_equal(p.KP, paper.KP)
    np.testing.assert_array_equal(p.KI, paper.KI)
    np.testing.assert_array_equal(p.KD, paper.KD)
    np.testing.assert_array_equal(p.eta_d, 0.0)


def test_thrust_opposes_the_error_sign_erratum():
    p = PIDParams()
    # 1 m north of the set-point, heading north: push south (astern) with KP_x = 6.5e5 N
    np.testing.assert_allclose(pid.control(np.array([1.0, 0, 0]), ZERO, ZERO, ZERO, p), [-6.5e5, 0, 0],
                               atol=1e-9)
    # 1 m east, heading north: push west (to port), KP_y = 7.5e5 N
    np.testing.assert_allclose(pid.control(np.array([0, 1.0, 0]), ZERO, ZERO, ZERO, p), [0, -7.5e5, 0],
                               atol=1e-9)
    # 1 m north, heading east: south is the ship's starboard side -> +Y = +6.5e5 N
    np.testing.assert_allclose(pid.control(np.array([1.0, 0, math.pi / 2]), ZERO, ZERO, ZERO, p)
                               - pid.control(np.array([0.0, 0, math.pi / 2]), ZERO, ZERO, ZERO, p),
                               [0, 6.5e5, 0], atol=1e-6)
    # heading 0.1 rad to starboard of the set-point: yaw moment -KP_psi * 0.1 = -6.5e7 N m
    np.testing.assert_allclose(pid.control(np.array([0, 0, 0.1]), ZERO, ZERO, ZERO, p)[2], -6.5e7, rtol=1e-12)
    # moving ahead at 1 m/s: damping -KD_x = -3.5e6 N ; integral 1 m s: -KI_x = -10 N
    np.testing.assert_allclose(pid.control(ZERO, np.array([1.0, 0, 0]), ZERO, ZERO, p), [-3.5e6, 0, 0],
                               atol=1e-9)
    np.testing.assert_allclose(pid.control(ZERO, ZERO, np.array([1.0, 0, 0]), ZERO, p), [-10.0, 0, 0],
                               atol=1e-12)


def test_heading_error_wrapped():
    # psi = 350 deg, psi_d = 0: e_psi = -10 deg, so the moment turns to starboard (positive)
    p = PIDParams()
    eta = np.array([0.0, 0.0, math.radians(350.0)])
    assert pid.error(eta, p)[2] == pytest.approx(math.radians(-10.0), abs=1e-12)
    tau = pid.control(eta, ZERO, ZERO, ZERO, p)
    assert tau[2] == pytest.approx(6.5e8 * math.radians(10.0), rel=1e-9)   # = 1.1345e8 N m
    # and the other way round around +-180 deg
    p2 = PIDParams(eta_d=np.array([0.0, 0.0, math.radians(179.0)]))
    assert pid.error(np.array([0.0, 0.0, math.radians(-179.0)]), p2)[2] == pytest.approx(math.radians(2.0))


@pytest.mark.parametrize("seed", range(5))
def test_control_matches_corrected_law_typed(seed):
    rng = np.random.default_rng(seed)
    eta = rng.uniform([-20, -20, -3], [20, 20, 3])
    nu = rng.uniform([-2, -2, -0.2], [2, 2, 0.2])
    integral = rng.normal(size=3) * 50
    ff = rng.normal(size=3) * np.array([1e5, 1e5, 1e7])
    eta_d = rng.uniform([-5, -5, -1], [5, 5, 1])
    KP, KI, KD = PAPER.KP_delay, PAPER.KI_delay, PAPER.KD_delay
    p = PIDParams(KP=KP, KI=KI, KD=KD, eta_d=eta_d)
    e = eta - eta_d
    e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
    R = R_typed(eta[2])
    expected = -R.T @ (KP * e + KI * integral + KD * (R @ nu)) - ff
    np.testing.assert_allclose(pid.control(eta, nu, integral, ff, p), expected, rtol=1e-12)


def test_integral_step_adds_e_h():
    p = PIDParams(eta_d=np.array([1.0, 2.0, 0.0]))
    eta = np.array([3.0, -1.0, math.radians(350.0)])
    I = pid.integral_step(np.array([0.5, 0.5, 0.5]), eta, p, 0.1)
    # e = [2, -3, -10 deg] -> I = 0.5 + 0.1 e
    np.testing.assert_allclose(I, [0.7, 0.2, 0.5 + 0.1 * math.radians(-10.0)], rtol=1e-12)


def simulate(eta0, T, p=None, h=0.1):
    p = p or PIDParams()
    vp = vessel.VesselParams()
    x = np.concatenate((eta0, ZERO))
    I = np.zeros(3)
    out = [x]
    for _ in range(int(round(T / h))):
        tau = pid.control(x[:3], x[3:], I, ZERO, p)
        I = pid.integral_step(I, x[:3], p, h)
        x = vessel.step(x, np.concatenate((tau, ZERO)), h, vp)
        out.append(x)
    return np.arange(len(out)) * h, np.array(out)


def closed_loop_matrix():
    """Linearised (psi ~ 0) continuous closed loop, state [eta, nu, int e]."""
    M, D = PAPER.M, PAPER.D
    KP, KI, KD = np.diag(PAPER.KP), np.diag(PAPER.KI), np.diag(PAPER.KD)
    Mi = np.linalg.inv(M)
    Z, I = np.zeros((3, 3)), np.eye(3)
    return np.block([[Z, I, Z], [-Mi @ KP, -Mi @ (D + KD), -Mi @ KI], [I, Z, Z]])


def test_closed_loop_pid_stable_and_converging(paper):
    ev = np.linalg.eigvals(closed_loop_matrix())
    assert np.all(ev.real < 0)
    # slowest mode that matters for the transient: the yaw-dominated real root ~ -0.00468 1/s
    # (the three integral modes ~ -1e-5 .. -1e-8 1/s carry almost no amplitude)
    slow = max(e.real for e in ev if e.real < -1e-3)
    t, X = simulate(paper.eta0, 600.0)
    err = np.abs(X[:, :3])
    assert np.all(np.isfinite(X))
    assert err[-1, 0] < 5e-3 and err[-1, 1] < 0.1 and err[-1, 2] < math.radians(1.0)
    # converging: the error norm over each successive 100 s window shrinks
    norms = [np.linalg.norm(X[i, :3] * [1, 1, 50]) for i in range(0, 6001, 1000)]
    assert all(b < a for a, b in zip(norms, norms[1:]))
    # the late heading decay follows the slowest closed-loop eigenvalue
    ratio = X[6000, 2] / X[4000, 2]
    assert ratio == pytest.approx(math.exp(slow * 200.0), rel=0.03)


def test_surge_only_matches_linear_closed_form():
    # Surge decouples (M, D diagonal in surge): M11 xdd + (D11 + KD) xd + KP x + KI int x = 0.
    m, c, k, ki = 9.1948e7, 1.5073e6 + 3.5e6, 6.5e5, 10.0
    # M11 s^2 + (D11 + KD) s + KP = 0: s = (-5.0073e6 +- sqrt(5.0073e6^2 - 4 * 9.1948e7 * 6.5e5)) / 1.83896e8
    #                               = -0.027229 +- 0.079547 j
    roots = np.roots([m, c, k])
    np.testing.assert_allclose(sorted(roots.imag), [-0.079547, 0.079547], rtol=1e-4)
    np.testing.assert_allclose(roots.real, [-0.027229, -0.027229], rtol=1e-4)
    t, X = simulate(np.array([-10.0, 0.0, 0.0]), 300.0)
    np.testing.assert_array_equal(X[:, [1, 2, 4, 5]], 0.0)
    A = np.array([[0.0, 1.0, 0.0], [-k / m, -c / m, -ki / m], [1.0, 0.0, 0.0]])
    ref = np.array([(expm(A * tk) @ [-10.0, 0.0, 0.0])[0] for tk in t])
    # the sampled controller (ZOH at h = 0.1 s) follows the continuous law to 0.5 % of the offset
    assert np.abs(X[:, 0] - ref).max() < 0.05
    # observed oscillation: zero crossings every half period pi / 0.079547 = 39.5 s
    crossings = t[1:][np.sign(X[1:, 0]) != np.sign(X[:-1, 0])]
    assert np.diff(crossings)[:4] == pytest.approx(math.pi / 0.079547, rel=0.03)
    # observed decay: successive extrema of the same sign shrink by exp(-0.027229 * 79 s)
    peaks = [np.abs(X[(t > a) & (t < b), 0]).max() for a, b in zip(crossings[:-1], crossings[1:])]
    assert peaks[2] / peaks[0] == pytest.approx(math.exp(-0.027229 * 2 * math.pi / 0.079547), rel=0.05)
