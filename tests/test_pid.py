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


def test_error_of_an_integer_pose_is_wrapped_in_floating_point():
    # a pose and set-point given as integers (e.g. typed in a system file): psi = 4 rad is
    # 4 - 2 pi = -2.2832 rad from psi_d = 0, not the -2 an integer array would keep
    p = PIDParams(eta_d=np.array([1, 2, 0]))
    e = pid.error([3, 1, 4], p)
    np.testing.assert_allclose(e, [2.0, -1.0, 4.0 - 2.0 * math.pi], rtol=0, atol=1e-15)


# ---- anti-windup (conditional integration under saturation) -----------------------------------
# Component i of the integral contributes -R(psi)^T (KI_i d_i) e_i to the body command, d = new - old.
# It is frozen (new_i := old_i) exactly when that contribution has a positive dot product with the
# excess tau_raw - tau_sat. Gains KI = [10, 0.5, 0.4] (eq. 43), typed.
KI43 = PIDParams(KI=np.array([10.0, 0.5, 0.4]))


def test_antiwindup_without_saturation_returns_the_new_integral_as_floats():
    # every integral component grows and pushes the command the way it already points
    # (-R^T KI d is along tau_raw): without saturation nothing is frozen all the same
    new = [1, 2, 3]
    tau = [-1e6, -2e6, -3e8]
    out = pid.antiwindup(new, [0, 0, 0], 0.3, tau, tau, KI43)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [1.0, 2.0, 3.0])


def test_antiwindup_freezes_only_the_component_pushing_into_the_limit():
    # heading north (psi = 0): a growing x integral (d_x = +0.1 m s) adds -KI_x d_x = -1 N to X.
    # The command X was saturated from -3e6 to -2e6 N: excess -1e6 N along X, the same direction ->
    # frozen. The y and psi integrals grow too, but Y and N are not saturated (dot product 0) -> kept.
    old = np.array([5.0, -2.0, 0.25])
    new = old + [0.1, 0.1, 0.01]
    out = pid.antiwindup(new, old, 0.0, [-3e6, 1e5, 1e7], [-2e6, 1e5, 1e7], KI43)
    np.testing.assert_array_equal(out, [5.0, -1.9, 0.26])
    # the x integral unwinding (d_x = -0.1: +1 N on X, against the excess) is kept
    new = old - [0.1, 0.0, 0.0]
    out = pid.antiwindup(new, old, 0.0, [-3e6, 1e5, 1e7], [-2e6, 1e5, 1e7], KI43)
    np.testing.assert_array_equal(out, new)
    # d_x = -0.1 against a positive excess (+3e6 saturated to +2e6): the -(-1 N) = +1 N is along it
    out = pid.antiwindup(new, old, 0.0, [3e6, 1e5, 1e7], [2e6, 1e5, 1e7], KI43)
    np.testing.assert_array_equal(out, old)


def test_antiwindup_freezes_even_a_tiny_contribution_along_the_excess():
    # d_x = 1e-3 m s: the contribution is only -KI_x d_x = -0.01 N; excess -1 N -> dot 0.01 > 0: frozen
    old = np.array([1.0, 1.0, 1.0])
    new = old + [1e-3, 0.0, 0.0]
    out = pid.antiwindup(new, old, 0.0, [-11.0, 0.0, 0.0], [-10.0, 0.0, 0.0], KI43)
    np.testing.assert_array_equal(out, old)


def test_antiwindup_uses_the_body_frame_of_the_heading():
    # heading east (psi = pi/2): the x (north) integral enters the body command along
    # -R^T e_x = -[cos psi, -sin psi, 0] = [0, +1, 0]: a growing x integral (d_x = +0.2)
    # adds +KI_x d_x = +2 N to Y. Excess along +Y -> frozen; the same excess along +X -> kept.
    old = np.zeros(3)
    new = np.array([0.2, 0.0, 0.0])
    psi = math.pi / 2
    np.testing.assert_array_equal(pid.antiwindup(new, old, psi, [0.0, 5e6, 0.0], [0.0, 4e6, 0.0], KI43), old)
    np.testing.assert_array_equal(pid.antiwindup(new, old, psi, [5e6, 0.0, 0.0], [4e6, 0.0, 0.0], KI43), new)
    # and the y (east) integral at psi = pi/2: -R^T e_y = -[sin psi, cos psi, 0] = [-1, 0, 0]:
    # a growing y integral pushes -X; excess -X -> frozen, excess +Y -> kept
    new = np.array([0.0, 0.2, 0.0])
    np.testing.assert_array_equal(pid.antiwindup(new, old, psi, [-5e6, 0.0, 0.0], [-4e6, 0.0, 0.0], KI43), old)
    np.testing.assert_array_equal(pid.antiwindup(new, old, psi, [0.0, 5e6, 0.0], [0.0, 4e6, 0.0], KI43), new)


def test_antiwindup_decides_on_the_change_not_the_value():
    # the integral is large and positive, but it moves down (d_x = -0.1): +KI_x 0.1 = +1 N on X.
    # Excess along +X -> frozen at the old value (the sum new + old would point the other way).
    old = np.array([5.0, 0.0, 0.0])
    new = np.array([4.9, 0.0, 0.0])
    out = pid.antiwindup(new, old, 0.0, [3e6, 0.0, 0.0], [2e6, 0.0, 0.0], KI43)
    np.testing.assert_array_equal(out, old)


def test_antiwindup_of_an_integer_integral_keeps_the_fractional_old_value():
    # new given as integers, old fractional: the frozen component is 0.5, not int(0.5) = 0
    out = pid.antiwindup([1, 0, 0], [0.5, 0.0, 0.0], 0.0, [-3e6, 0.0, 0.0], [-2e6, 0.0, 0.0], KI43)
    np.testing.assert_array_equal(out, [0.5, 0.0, 0.0])


def test_antiwindup_without_integral_gain_never_freezes_and_stays_warning_free():
    # KI_x = 0 (a PD channel): the x integral contributes nothing to the command, so it is never
    # frozen whatever the excess; components that did not move (d = 0) raise no floating-point warning
    import warnings

    p = PIDParams(KI=np.array([0.0, 0.5, 0.4]))
    old = np.array([1.0, 2.0, 3.0])
    new = np.array([1.5, 2.0, 3.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = pid.antiwindup(new, old, 0.0, [-3e6, 5e6, 1e9], [-2e6, 4e6, 9e8], p)
    np.testing.assert_array_equal(out, new)
