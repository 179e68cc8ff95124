"""The observer's step against the exact solution of its equations, typed here (issue 27, item 3).

Truth: over one step the measured pose y, the heading in R(y_psi) and the thrust tau are held, so
Fossen & Strand's equations as SPEC 10 writes them (typed again below, not taken from
dpcosim.observer) are an affine linear system z' = F z + g, whose exact step is the matrix
exponential of the augmented system [[F, g], [0, 0]] (scipy.linalg.expm); RK4 with two substeps of
0.05 s agrees with it to ~1e-8 relative for this observer's fastest mode (~1.3 rad/s). The tuning
figures are the formulas of the module docstring by hand; the wind feedforward is Isherwood through
dpcosim.environment.wind_load, an independently tested module.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from dpcosim import environment, observer, vessel
from dpcosim.sensors import relative_wind

M, D = vessel.M_PAPER, vessel.D_PAPER
TP = 8.5


@pytest.fixture
def p():
    return observer.tune(M, D, TP)


def rot(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def exact_step(p, z0, y, tau, valid, h):
    """The typed observer equations, y~ = y - eta - xi[3:6] (position part 0 when not valid)."""
    w0, lam, zeta, wc = p.w0, p.lam, p.zeta, p.wc
    K1 = np.vstack([np.diag(-2 * (zeta - lam) * wc / w0), np.diag(2 * w0 * (zeta - lam))])
    Aw = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.diag(w0 ** 2), -np.diag(2 * lam * w0)]])
    R = rot(y[2])
    Minv = np.linalg.inv(M)
    S = np.diag([1.0, 1.0, 1.0]) if valid else np.diag([0.0, 0.0, 1.0])   # which y~ components are used
    # y~ = S (y - eta - C_w xi) = S y - S E z
    E = np.zeros((3, 15)); E[:, 3:6] = np.eye(3); E[:, 6:9] = np.eye(3)
    F = np.zeros((15, 15)); g = np.zeros(15)
    yt_z, yt_c = -S @ E, S @ y
    F[0:6, 0:6] = Aw; F[0:6] += K1 @ yt_z; g[0:6] = K1 @ yt_c
    F[6:9, 12:15] = R; F[6:9] += np.diag(wc) @ yt_z; g[6:9] = wc * yt_c
    F[9:12, 9:12] = -np.diag(1 / p.T_b); F[9:12] += np.diag(p.K3) @ yt_z; g[9:12] = p.K3 * yt_c
    F[12:15, 12:15] = -Minv @ D; F[12:15, 9:12] = Minv @ R.T
    F[12:15] += Minv @ R.T @ np.diag(p.K4) @ yt_z
    g[12:15] = Minv @ (tau + R.T @ (p.K4 * yt_c))
    aug = np.zeros((16, 16)); aug[:15, :15] = F; aug[:15, 15] = g
    return (expm(aug * h) @ np.r_[z0, 1.0])[:15]


def state_of(z):
    return observer.ObserverState(z[:6].copy(), z[6:9].copy(), z[9:12].copy(), z[12:15].copy(), True)


def vec(st):
    return np.concatenate([st.xi, st.eta, st.b, st.nu])


Z0 = np.r_[0.3, -0.2, 0.01, 0.05, -0.04, 0.002,      # xi
           1.0, -2.0, 0.4,                            # eta
           2e4, -3e4, 1e6,                            # b (earth-fixed)
           0.1, -0.05, 0.002]                         # nu
Y = np.array([1.6, -2.3, 0.43])
TAU = np.array([1.2e5, -8e4, 3e6])


@pytest.mark.parametrize("valid", [True, False])
def test_one_step_with_heading_thrust_and_measurement_is_the_exact_affine_solution(p, valid):
    obs = observer.PassiveObserver(p, h=0.1, substeps=2)
    got = vec(obs.step(state_of(Z0), Y, valid, TAU))
    exact = exact_step(p, Z0, Y, TAU, valid, 0.1)
    change = exact - Z0
    # RK4's error here: at most 3e-7 of each component's change over the step (measured)
    assert np.all(np.abs(got - exact) <= 1e-5 * np.abs(change) + 1e-14 * np.abs(Z0)), (got - exact) / change


def test_step_length_argument_and_defaults(p):
    """``h`` overrides the step; the defaults are h = 0.1 s and two RK4 substeps (docstring)."""
    obs = observer.PassiveObserver(p)
    assert (obs.h, obs.substeps) == (0.1, 2)
    np.testing.assert_array_equal(vec(obs.step(state_of(Z0), Y, True, TAU)),
                                  vec(observer.PassiveObserver(p, h=0.1, substeps=2).step(state_of(Z0), Y, True, TAU)))
    got = vec(obs.step(state_of(Z0), Y, True, TAU, h=0.3))
    exact = exact_step(p, Z0, Y, TAU, True, 0.3)
    assert np.all(np.abs(got - exact) <= 1e-3 * np.abs(exact - Z0) + 1e-14 * np.abs(Z0))
    # one substep is RK4 once over the step: close to the exact map, not the same bits as two
    one = vec(observer.PassiveObserver(p, substeps=1).step(state_of(Z0), Y, True, TAU))
    exact = exact_step(p, Z0, Y, TAU, True, 0.1)
    assert np.all(np.abs(one - exact) <= 1e-3 * np.abs(exact - Z0) + 1e-14 * np.abs(Z0))
    assert not np.array_equal(one, vec(obs.step(state_of(Z0), Y, True, TAU)))
    with pytest.raises(ValueError, match=r"^substeps must be >= 1, got 0$"):
        observer.PassiveObserver(p, substeps=0)


def test_the_step_is_pure(p):
    obs = observer.PassiveObserver(p)
    st = state_of(Z0)
    y, tau = Y.copy(), TAU.copy()
    obs.step(st, y, True, tau)
    np.testing.assert_array_equal(vec(st), Z0)
    np.testing.assert_array_equal(y, Y)
    np.testing.assert_array_equal(tau, TAU)


def test_start_waits_for_the_first_valid_position_then_starts_there(p):
    obs = observer.PassiveObserver(p)
    st = observer.ObserverState()
    assert st.started is False
    nxt = obs.step(st, [5.0, 6.0, 0.1], False, TAU)
    assert nxt is not st and nxt.started is False
    np.testing.assert_array_equal(vec(nxt), np.zeros(15))
    started = obs.step(st, [5.0, 6.0, 0.1], True, TAU)
    # started at the measured pose (xi = nu = b = 0), then one step: the same as stepping the start
    expected = obs.step(obs.start([5.0, 6.0, 0.1]), [5.0, 6.0, 0.1], True, TAU)
    assert started.started is True
    np.testing.assert_array_equal(vec(started), vec(expected))
    st0 = obs.start([5.0, 6.0, 0.1])
    assert st0.started is True and list(st0.eta) == [5.0, 6.0, 0.1]
    assert not np.any(np.r_[st0.xi, st0.b, st0.nu])
    c = st0.copy()
    assert c.started is True and c.eta is not st0.eta
    np.testing.assert_array_equal(vec(c), vec(st0))


def test_innovation_subtracts_the_wf_estimate(p):
    obs = observer.PassiveObserver(p)
    st = state_of(Z0)
    yt = obs.innovation(st, Y, True)
    np.testing.assert_allclose(yt, [1.6 - 1.0 - 0.05, -2.3 + 2.0 + 0.04, 0.43 - 0.4 - 0.002], rtol=1e-13)


def test_non_finite_refusal_message(p):
    obs = observer.PassiveObserver(p)
    with pytest.raises(ValueError, match=r"^observer refuses non-finite inputs: y = \[nan, 0.0, 0.0\], "
                                         r"tau = \[0.0, 0.0, 0.0\]$"):
        obs.step(obs.start([0, 0, 0]), [math.nan, 0, 0], True, [0, 0, 0])
    with pytest.raises(ValueError, match="non-finite"):
        obs.step(obs.start([0, 0, 0]), [0, 0, 0], True, [0, 0, math.nan])


def test_tune_formulas_by_hand():
    q = observer.tune(M, D, 10.0, lam=0.05, zeta=0.9, wc_ratio=1.3, T_b=500.0, wv_ratio=0.3, wb_ratio=0.02)
    w0 = 2 * math.pi / 10.0
    np.testing.assert_allclose(q.w0, [w0] * 3, rtol=1e-15)
    np.testing.assert_allclose(q.wc, [1.3 * w0] * 3, rtol=1e-15)
    np.testing.assert_allclose(q.lam, [0.05] * 3)
    np.testing.assert_allclose(q.zeta, [0.9] * 3)
    np.testing.assert_allclose(q.T_b, [500.0] * 3)
    K4 = 0.3 * w0 * 1.3 * w0 * np.diag(M)
    np.testing.assert_allclose(q.K4, K4, rtol=1e-14)
    np.testing.assert_allclose(q.K3, 0.02 * w0 * (K4 + 1.3 * w0 * np.diag(D)), rtol=1e-14)
    np.testing.assert_array_equal(q.M, M)
    np.testing.assert_array_equal(q.D, D)
    # the defaults of the docstring: l = 0.1, z = 1, wc = 1.1 w0, T_b = 1e4 s, w_v = 0.2 w0, w_b = 0.04 w0
    d = observer.tune(M, D, TP)
    w0 = 2 * math.pi / TP
    np.testing.assert_allclose(d.zeta, 1.0)
    np.testing.assert_allclose(d.T_b, 1e4)
    np.testing.assert_allclose(d.K3, 0.04 * w0 * (0.2 * w0 * 1.1 * w0 * np.diag(M) + 1.1 * w0 * np.diag(D)),
                               rtol=1e-14)
    np.testing.assert_allclose(d.K2, np.diag([1.1 * w0] * 3), rtol=1e-15)


@pytest.mark.parametrize("kw, message", [
    (dict(Tp=0.0), r"^Tp must be positive and finite, got 0.0$"),
    (dict(Tp=-8.0), r"^Tp must be positive and finite, got -8.0$"),
    (dict(Tp=math.inf), r"^Tp must be positive and finite, got inf$"),
    (dict(T_b=10.0), r"^observer tuning breaks 1/T_b < K3/K4 < w0 < wc: 1/T_b = 0.1, K3/K4 = 0.02957, "
                     r"w0 = 0.7392, wc = 0.8131 rad/s$"),
    (dict(wc_ratio=0.9), r"^observer tuning breaks"),       # wc below w0
    (dict(wb_ratio=1.5), r"^observer tuning breaks"),       # bias corner above w0
    (dict(D=-D), r"^observer tuning breaks"),               # negative damping
])
def test_tune_refuses_bad_orderings(kw, message):
    args = dict(M=M, D=D, Tp=TP)
    args.update(kw)
    with pytest.raises(ValueError, match=message):
        observer.tune(**args)


def test_tune_accepts_the_edges_of_the_ordering_only_strictly():
    w0 = 2 * math.pi / TP
    observer.tune(M, D, TP, T_b=1.0 / (0.04 * w0) * 1.001)
    with pytest.raises(ValueError):
        observer.tune(M, D, TP, wb_ratio=1.0)                 # w_b = w0
    with pytest.raises(ValueError):
        observer.tune(M, D, TP, wc_ratio=1.0)                 # wc = w0
    observer.tune(M, np.diag([0.0, 1.0, 1.0]), TP)           # zero damping on an axis is allowed


def test_wind_feedforward_one_metre_per_second_scale_and_step_argument():
    ship = environment.EnvironmentParams(wind_speed=1.0, wind_direction_deg=-60.0)
    speed, angle = relative_wind(1.0, math.radians(-60.0), 0.0, 0.0, 0.0)
    assert speed == pytest.approx(1.0)
    expected = environment.wind_load(np.zeros(3), np.zeros(3), ship)
    np.testing.assert_allclose(observer.wind_load_relative(1.0, angle, environment.EnvironmentParams()), expected,
                               rtol=1e-12)
    # the angle is wrapped before Isherwood's table: +- 2 pi gives the same load
    np.testing.assert_allclose(observer.wind_load_relative(1.0, angle + 2 * math.pi, environment.EnvironmentParams()),
                               expected, rtol=1e-12)
    np.testing.assert_array_equal(observer.wind_load_relative(0.0, 0.3, environment.EnvironmentParams()), np.zeros(3))
    half = observer.WindFeedforward(T_f=0.0, scale=0.5)
    f = half.update(None, speed, angle, started=False)
    np.testing.assert_allclose(half.load(f), 0.5 * expected, rtol=1e-12)
    # the default filter: T_f = 20 s at h = 0.1 s
    ff = observer.WindFeedforward()
    assert ff.T_f == 20.0 and ff.a == pytest.approx(1 - math.exp(-0.1 / 20.0), rel=1e-14)
    assert ff.scale == 1.0
    # a step h passed to update: weight 1 - exp(-h / T_f)
    v = ff.update(np.array([2.0, 0.0]), 4.0, 0.0, started=True, h=5.0)
    np.testing.assert_allclose(v, [2.0 + 2.0 * (1 - math.exp(-0.25)), 0.0], rtol=1e-14)
    v = ff.update(np.array([2.0, 0.0]), 4.0, math.pi / 2, started=True)
    a = 1 - math.exp(-0.005)
    np.testing.assert_allclose(v, [2.0 - 2.0 * a, 4.0 * a], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(observer.WindFeedforward.velocity(2.0, math.pi / 6), [math.sqrt(3), 1.0], rtol=1e-15)
    with pytest.raises(ValueError, match=r"^wind filter T_f must be finite and >= 0, got -1.0$"):
        observer.WindFeedforward(T_f=-1.0)
    with pytest.raises(ValueError, match=r"^wind filter T_f must be finite and >= 0, got inf$"):
        observer.WindFeedforward(T_f=math.inf)
    # a custom nominal ship: the load scales with its air density
    big = environment.EnvironmentParams(rho_air=2 * environment.EnvironmentParams().rho_air)
    fx = observer.WindFeedforward(T_f=0.0, ship=big).load(np.array([10.0, 0.0]))
    fx1 = observer.WindFeedforward(T_f=0.0).load(np.array([10.0, 0.0]))
    np.testing.assert_allclose(fx, 2 * fx1, rtol=1e-12)


# ---- the edges the mutation run found untested (issue 27) ----------------------------------------
def test_transfers_per_axis_against_the_state_space_for_a_general_tuning():
    """zeta != 1, lam != 0.1, and axes with different w0: h0 of each axis (the default is surge)
    against C (sI - A)^-1 B of the (xi, eta) block, and H_B(s) = K4 + K3 / (s + 1/T_b) typed."""
    from dataclasses import replace
    q = observer.tune(M, D, 9.0, lam=0.05, zeta=0.8, T_b=2000.0)
    q = replace(q, w0=np.array([0.6, 0.7, 0.8]), wc=np.array([0.75, 0.9, 1.0]), zeta=np.array([0.8, 0.9, 0.7]),
                T_b=np.array([2000.0, 3000.0, 4000.0]))
    A = observer.error_dynamics(q)[:9, :9]
    B = np.zeros((9, 3)); B[6:9] = np.eye(3)
    C = np.zeros((3, 9)); C[:, 3:6] = np.eye(3); C[:, 6:9] = np.eye(3)
    for w in (0.05, 0.6, 1.7):
        Gs = np.diag(C @ np.linalg.solve(1j * w * np.eye(9) - A, B))
        for i in range(3):
            z, l, w0, wc = q.zeta[i], q.lam[i], q.w0[i], q.wc[i]
            s = 1j * w
            typed = (s * s + 2 * l * w0 * s + w0 * w0) / ((s * s + 2 * z * w0 * s + w0 * w0) * (s + wc))
            assert observer.h0(q, s, i) == pytest.approx(typed, rel=1e-13)
            assert Gs[i] == pytest.approx(typed, rel=1e-9)
            assert observer.hb(q, s, i) == pytest.approx(q.K4[i] + q.K3[i] / (s + 1 / q.T_b[i]), rel=1e-14)
        assert observer.h0(q, 1j * w) == observer.h0(q, 1j * w, 0)
        assert observer.hb(q, 1j * w) == observer.hb(q, 1j * w, 0)
    # H_B at s = 0: the static gain K4 + K3 T_b of the settled bias (module docstring)
    for i in range(3):
        assert observer.hb(q, 0.0, i) == pytest.approx(q.K4[i] + q.K3[i] * q.T_b[i], rel=1e-14)


def test_tune_accepts_short_peak_periods_and_refuses_the_bias_corner_at_the_leak():
    w0 = 2 * math.pi / 0.9
    q = observer.tune(M, D, 0.9)
    assert q.w0[0] == pytest.approx(w0, rel=1e-15)
    # 1/T_b == w_b exactly (T_b = 32 s, w_b = 1/32 rad/s: a ratio found within a few ulps): refused,
    # the ordering is strict; a T_b a little longer is accepted
    w0 = 2.0 * math.pi / TP
    r = 0.03125 / w0
    for _ in range(8):
        if r * w0 == 0.03125:
            break
        r = np.nextafter(r, math.inf if r * w0 < 0.03125 else 0.0)
    assert r * w0 == 0.03125 and 1.0 / 32.0 == 0.03125
    with pytest.raises(ValueError, match="1/T_b < K3/K4"):
        observer.tune(M, D, TP, T_b=32.0, wb_ratio=float(r))
    observer.tune(M, D, TP, T_b=32.001, wb_ratio=float(r))


def test_started_state_is_float_and_the_unfiltered_wind_is_the_sample():
    obs = observer.PassiveObserver(observer.tune(M, D, TP))
    st = obs.start([5, 6, 0])
    assert st.eta.dtype == float and st.xi.dtype == float and st.b.dtype == float and st.nu.dtype == float
    st.eta += 0.25                                   # in place, as a host restoring a state may do
    assert list(st.eta) == [5.25, 6.25, 0.25]
    ff = observer.WindFeedforward(T_f=0.0)
    assert ff.a == 1.0 and ff.weight(0.1) == 1.0
    v = ff.update(np.array([3.0, -1.0]), 7.0, 0.0, started=True)
    np.testing.assert_array_equal(v, [7.0, 0.0])
