"""The passive observer (dpcosim/observer.py) against closed forms, and the wind feedforward.

Truth: Fossen & Strand (1999): with K1, K2 of their eq. (as SPEC 10 writes them) the measurement
part of the error dynamics has the characteristic polynomial (s^2 + 2 z w0 s + w0^2)(s + wc) per axis
and the transfer h0(s) = (s^2 + 2 l w0 s + w0^2) / ((s^2 + 2 z w0 s + w0^2)(s + wc)); the settled bias
under a constant load b / (1 + (K4 + wc D) / (T_b K3)) (0.9966 at T_b = 1e4 s) (derived in the module docstring from the
equilibrium of the equations); a pure sinusoid at w0 is removed by the notch; Isherwood's load of
dpcosim.environment.wind_load for the same relative wind.
"""

import math

import numpy as np
import pytest

from dpcosim import environment, observer, vessel
from dpcosim.gnc import rotation

M, D = vessel.M_PAPER, vessel.D_PAPER
TP = 8.5


@pytest.fixture
def p():
    return observer.tune(M, D, TP)


def test_tuning_order_and_scaling(p):
    w0 = 2 * math.pi / TP
    assert np.allclose(p.w0, w0) and np.allclose(p.wc, 1.1 * w0) and np.allclose(p.lam, 0.1)
    ratio = p.K3 / (p.K4 + p.wc * np.diag(D))
    assert np.all(1 / p.T_b < ratio) and np.all(ratio < p.w0) and np.all(p.w0 < p.wc)
    assert np.allclose(p.K4, 0.2 * w0 * 1.1 * w0 * np.diag(M))
    with pytest.raises(ValueError, match="1/T_b < K3/K4 < w0 < wc"):
        observer.tune(M, D, TP, T_b=10.0)


def test_measurement_part_poles_are_the_closed_form(p):
    """K3 = K4 = 0: the error dynamics are block triangular; the (xi, eta) block's eigenvalues are
    the roots of (s^2 + 2 z w0 s + w0^2)(s + wc) (three times: one per axis)."""
    from dataclasses import replace
    q = replace(p, K3=np.zeros(3), K4=np.zeros(3))
    A = observer.error_dynamics(q)
    ev = np.sort_complex(np.linalg.eigvals(A[:9, :9]))
    w0, wc, z = p.w0[0], p.wc[0], p.zeta[0]
    expected = np.sort_complex(np.tile(np.roots(np.polymul([1, 2 * z * w0, w0 * w0], [1, wc])), 3))
    # z = 1: a double root at -w0 (sensitive: sqrt of rounding), so compare loosely there
    assert np.allclose(ev, expected, atol=1e-6)
    # the other blocks: -1/T_b and the eigenvalues of -M^-1 D
    rest = np.sort(np.linalg.eigvals(A[9:, 9:]).real)
    assert np.allclose(rest, np.sort(np.concatenate([-1 / p.T_b, np.linalg.eigvals(-np.linalg.solve(M, D)).real])))


def test_h0_from_the_state_space_is_fossen_strand(p):
    """Transfer from a velocity error nu~ to y~ through the (xi, eta) block, at a few frequencies."""
    A = observer.error_dynamics(p)[:9, :9]
    B = np.zeros((9, 3)); B[6:9] = np.eye(3)
    C = np.zeros((3, 9)); C[:, 3:6] = np.eye(3); C[:, 6:9] = np.eye(3)
    for w in (0.01, 0.3, p.w0[0], 2.0):
        G = C @ np.linalg.solve(1j * w * np.eye(9) - A, B)
        assert np.allclose(np.diag(G), observer.h0(p, 1j * w), rtol=1e-9)
        assert np.allclose(G - np.diag(np.diag(G)), 0, atol=1e-12)
    assert abs(observer.h0(p, 1j * p.w0[0]) * p.wc[0]) < 0.1 * 1.1   # the notch: |h0(j w0)| wc = 2 l / (2 z) ...


def test_full_error_dynamics_stable_and_loop_phase(p):
    ev = np.linalg.eigvals(observer.error_dynamics(p))
    assert ev.real.max() < -0.01                     # measured -0.021 1/s (the bias mode)
    w = np.logspace(-6, 3, 4000)
    phase = [np.degrees(np.angle(observer.h0(p, 1j * w, i) * observer.hb(p, 1j * w, i))) for i in range(3)]
    # what docs/observer.md states: SPR (|phase| < 90) fails by 3 (surge) ... 25 deg (yaw)
    assert [round(ph.min(), 1) for ph in phase] == [-92.8, -94.2, -114.6]
    assert all(ph.max() < 3.0 for ph in phase)


def test_rk4_step_matches_the_exact_linear_map(p):
    """One observer step at h = 0.1 s (2 RK4 substeps) against expm(A h) of the error dynamics:
    the observer driven by y = 0, tau = 0 from a perturbed state is the error system itself."""
    from dpcosim.predictor import expm
    obs = observer.PassiveObserver(p, h=0.1, substeps=2)
    rng = np.random.default_rng(0)
    z0 = rng.normal(size=15) * np.r_[np.full(6, 0.1), 0.1, 0.1, 0.001, 1e4, 1e4, 1e6, 0.01, 0.01, 1e-4]
    st = observer.ObserverState(z0[:6], z0[6:9], z0[9:12], z0[12:15], True)
    new = obs.step(st, np.zeros(3), True, np.zeros(3))
    got = np.concatenate([new.xi, new.eta, new.b, new.nu])
    # the error e = -z (truth 0): e' = A e, so z' = A z
    exact = expm(observer.error_dynamics(p) * 0.1) @ z0
    scale = np.abs(z0) + 1e-30
    assert np.max(np.abs(got - exact) / np.maximum(scale, np.abs(exact))) < 1e-5
    # RK4's amplification over 100 steps stays bounded (stable at h = 0.1 s)
    for _ in range(1000):
        st = obs.step(st, np.zeros(3), True, np.zeros(3))
    assert np.all(np.abs(np.concatenate([st.xi, st.eta, st.nu])) < np.abs(z0).max())


def closed_loop(p, T=1200.0, h=0.1, load=np.zeros(3), wf=lambda t: np.zeros(3), valid=lambda t: True,
                x0=np.zeros(6)):
    """Vessel (Euler substeps of eq. 1, nominal) under a PD on the true state, the observer fed
    the measured pose LF + WF and the thrust. Returns t, truth eta, estimates."""
    obs = observer.PassiveObserver(p, h=h, substeps=2)
    Minv = np.linalg.inv(M)
    eta, nu = x0[:3].copy(), x0[3:].copy()
    st = obs.start(eta + wf(0.0))
    Kp, Kd = np.diag([4.6e5, 14.2e5, 8.1e8]), np.diag([3e6, 7.4e6, 3.5e9])
    rec = []
    n = int(round(T / h))
    for k in range(n):
        t = k * h
        R = rotation(eta[2])
        tau = -R.T @ (Kp @ (eta - [0, 0, 0])) - Kd @ nu
        y = eta + wf(t)
        rec.append((t, *eta, *nu, *st.eta, *st.nu, *(R.T @ st.b), *st.xi[3:6], valid(t)))
        st = obs.step(st, y, valid(t), tau)
        for _ in range(10):
            Rk = rotation(eta[2])
            nu = nu + h / 10 * Minv @ (-D @ nu + Rk.T @ load + tau)
            eta = eta + h / 10 * Rk @ nu
    return np.array(rec)


def test_converges_on_noiseless_lf_plus_wf(p):
    """LF motion from an offset start: the estimate converges to the truth (to 1e-5 m). Plus WF
    motion at w0 (1 m, 1 m, 1 deg): the notch passes l / z of it at w0 and the low pass wc / |j w0 +
    wc| of that (h0 of the module docstring times wc), so the LF estimate carries a residual WF
    ripple of 0.1 x 0.74 = 7.4 % of the WF amplitude, and none of the offset start."""
    w0, wc = p.w0[0], p.wc[0]
    r = closed_loop(p, T=900.0, x0=np.array([5.0, -3.0, 0.05, 0, 0, 0]))
    late = r[:, 0] > 600
    assert np.abs(r[late, 7:10] - r[late, 1:4]).max() < 1e-5
    assert np.abs(r[late, 10:13] - r[late, 4:7]).max() < 1e-6      # velocity estimate
    amp = np.array([1.0, 1.0, math.radians(1.0)])
    wf = lambda t: amp * np.sin(w0 * t + np.array([0.0, 1.0, 2.0]))
    r = closed_loop(p, T=900.0, wf=wf, x0=np.array([5.0, -3.0, 0.05, 0, 0, 0]))
    err = r[late, 7:10] - r[late, 1:4]
    ripple = 0.1 * wc / abs(1j * w0 + wc)
    # (measured 0.076, 0.076, 0.085: the velocity / bias injection, ignored by the formula, adds up
    # to 15 % in yaw, where wc D33 is large)
    np.testing.assert_allclose(np.abs(err).max(axis=0) / amp, ripple, rtol=0.2)
    # the WF estimate holds the rest of the WF motion (the same ripple with the other sign, ~)
    wf_true = np.array([wf(t) for t in r[late, 0]])
    assert np.all(np.abs(r[late, 16:19] - wf_true).max(axis=0) / amp < 0.15)
    # without the filter (raw measurement as the estimate) the error would be the full 1 m


def test_bias_converges_to_a_constant_load_closed_form(p):
    load = np.array([1e5, 1e5, 1e7])       # earth-fixed, constant
    r = closed_loop(p, T=1200.0, load=load)
    bias = r[-1, 13:16]
    psi = r[-1, 3]
    body = rotation(psi).T @ load
    expected = 1.0 / (1.0 + (p.K4 + p.wc * np.diag(D)) / (p.T_b * p.K3))   # 0.9966 every axis
    assert np.allclose(expected, expected[0]) and expected[0] == pytest.approx(0.9966, abs=1e-4)
    np.testing.assert_allclose(bias / body, expected, atol=0.01)
    assert np.all(np.abs(r[r[:, 0] >= 300, 13:16] / body - 1) < 0.1)   # within 10 % after 5 min


def test_dead_reckoning_on_dropout_then_recovers(p):
    load = np.array([1e5, -5e4, 0.0])
    valid = lambda t: not (600 <= t < 660)
    r = closed_loop(p, T=800.0, load=load, valid=valid)
    t = r[:, 0]
    err = np.hypot(r[:, 7] - r[:, 1], r[:, 8] - r[:, 2])
    assert err[(t > 500) & (t < 600)].max() < 0.05
    assert err[(t >= 600) & (t < 660)].max() < 1.0       # dead reckoning on b^, tau: drifts slowly
    assert err[t > 780].max() < 0.05                     # recovered within 2 min
    obs = observer.PassiveObserver(p)
    st = obs.start([0, 0, 0])
    assert np.all(obs.innovation(st, [5, 5, 0.1], False)[:2] == 0)
    assert obs.innovation(st, [5, 5, 0.1], False)[2] == pytest.approx(0.1)


def test_heading_innovation_wrapped(p):
    obs = observer.PassiveObserver(p)
    st = obs.start([0, 0, math.pi - 0.01])
    assert obs.innovation(st, [0, 0, -math.pi + 0.01], True)[2] == pytest.approx(0.02)


def test_refuses_non_finite_inputs(p):
    obs = observer.PassiveObserver(p)
    st = obs.start([0, 0, 0])
    with pytest.raises(ValueError, match="non-finite"):
        obs.step(st, [math.nan, 0, 0], True, np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        obs.step(st, [0, 0, 0], True, [0, math.inf, 0])


def test_wind_feedforward_is_isherwood_of_the_relative_wind():
    ship = environment.EnvironmentParams(wind_speed=13.8, wind_direction_deg=30.0)
    ff = observer.WindFeedforward(T_f=0.0)
    for psi, u, v in ((0.0, 0.0, 0.0), (0.4, 0.5, -0.2), (-2.0, 0.0, 0.3)):
        eta, nu = np.array([0, 0, psi]), np.array([u, v, 0.0])
        from dpcosim.sensors import relative_wind
        speed, angle = relative_wind(13.8, math.radians(30.0), psi, u, v)
        f = ff.update(np.zeros(2), speed, angle, started=False)
        assert ff.load(f) == pytest.approx(environment.wind_load(eta, nu, ship), rel=1e-12)
    # the low pass: a step of the relative velocity reaches 1 - exp(-1) after T_f
    lp = observer.WindFeedforward(T_f=20.0, h=0.1)
    f = lp.update(None, 0.0, 0.0, started=False)
    for _ in range(200):
        f = lp.update(f, 10.0, 0.0, started=True)
    assert f[0] == pytest.approx(10 * (1 - math.exp(-1.0)), rel=1e-12)
