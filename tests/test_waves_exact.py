"""dpcosim.waves term by term against the formulas typed here (issue 27, item 3).

Truth: the realisation as the module docstring and IrregularSea's docstring define it, written out
again: draws from ``np.random.default_rng(seed)`` in the documented order (wave frequencies, phases,
direction permutations and positions, gust frequencies, phases), A_k = sqrt(2 S(w_k) dw w_k) with the
JONSWAP formula of DNV-RP-C205 eq. 3.5.5.1 typed, the elevation sum A_k cos phi_k, Newman's mean
drift sum A_k^2 T_k with eq. 36 in its dimensional form (dpcosim.environment.wave_load, tested on its
own against the paper), the RAO table read from a CSV written here, its Froude scaling and its
linear interpolation by hand, and the earth-fixed WF motion as R(psi) (surge, sway).
"""

import math

import numpy as np
import pytest

from dpcosim import environment as env
from dpcosim import waves

P = env.EnvironmentParams()
G = 9.81


def sea(hs=5.7, tp=10.0, direction=90.0, p=P, **kw):
    return waves.IrregularSea(hs, tp, direction, p, **kw)


def jonswap_typed(w, hs, tp, gamma):
    wp = 2 * math.pi / tp
    out = []
    for wk in w:
        if wk <= 0:
            out.append(0.0)
            continue
        sig = 0.07 if wk <= wp else 0.09
        pm = 5 / 16 * hs**2 * wp**4 / wk**5 * math.exp(-1.25 * (wp / wk) ** 4)
        out.append((1 - 0.287 * math.log(gamma)) * pm * gamma ** math.exp(-((wk - wp) ** 2) / (2 * sig**2 * wp**2)))
    return np.array(out)


def realisation(hs, tp, direction_deg, n, seed, s_spread, gamma):
    """The documented draws and amplitudes, typed."""
    rng = np.random.default_rng(seed)
    wp = 2 * math.pi / tp
    lo, hi = 0.5 * wp, 4.0 * wp
    dw = (hi - lo) / n
    w = np.array([lo + (i + u) * dw for i, u in enumerate(rng.random(n))])
    eps = 2 * math.pi * rng.random(n)
    perm = np.concatenate([rng.permutation(15) for _ in range(math.ceil(n / 15))])[:n]
    inside = rng.random(n)
    edges = np.linspace(-math.pi / 2, math.pi / 2, 16)
    if s_spread > 0:
        share = waves.spreading_weights(s_spread, edges)
        beta = math.radians(direction_deg) + edges[perm] + inside * (math.pi / 15)
        weight = 15 * share[perm]
    else:
        beta = np.full(n, math.radians(direction_deg))
        weight = np.ones(n)
    S = jonswap_typed(w, hs, tp, gamma)
    if (S * weight).sum() > 0:
        weight = weight * S.sum() / (S * weight).sum()
    A = np.sqrt(2 * S * dw * weight)
    # gusts: log-spaced bins over [1/3600, 2] Hz
    lnlo, lnhi = math.log(1 / 3600), math.log(2.0)
    dln = (lnhi - lnlo) / n
    f = np.exp(lnlo + (np.arange(n) + rng.random(n)) * dln)
    geps = 2 * math.pi * rng.random(n)
    return dict(w=w, dw=dw, eps=eps, beta=beta, A=A, S=S, f=f, geps=geps, dln=dln, lnlo=lnlo)


@pytest.mark.parametrize("spread, n", [(0.0, 37), (2.5, 37), (4.0, 15)])
def test_the_realisation_is_the_documented_draws(spread, n):
    s = sea(hs=4.1, tp=9.0, direction=-35.0, components=n, seed=17, spreading_s=spread, peak_factor=2.2)
    r = realisation(4.1, 9.0, -35.0, n, 17, spread, 2.2)
    assert s.n == n and s.gamma == 2.2 and s.seed == 17 and s.spreading_s == spread
    assert s.dw == pytest.approx(r["dw"], rel=1e-15)
    np.testing.assert_allclose(s.w, r["w"], rtol=1e-15)
    np.testing.assert_allclose(s.eps, r["eps"], rtol=1e-15)
    np.testing.assert_allclose(s.beta, r["beta"], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(s.S, r["S"], rtol=1e-12)
    np.testing.assert_allclose(s.A, r["A"], rtol=1e-12)
    np.testing.assert_allclose(s.f, r["f"], rtol=1e-14)
    np.testing.assert_allclose(s.gust_eps, r["geps"], rtol=1e-15)
    # deep-water wave numbers along the direction each component comes from
    k = r["w"] ** 2 / G
    np.testing.assert_allclose(s.kx, k * np.cos(r["beta"]), rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(s.ky, k * np.sin(r["beta"]), rtol=1e-13, atol=1e-18)
    assert s.long_crested is (spread == 0.0)


def test_default_peak_factor_is_dnvs_and_calm_sea_has_no_amplitude():
    s = sea(hs=5.7, tp=10.0, components=20)
    assert s.gamma == waves.dnv_peak_factor(5.7, 10.0)
    assert s.n == 20 and s.hs == 5.7 and s.tp == 10.0 and s.gusts is False
    calm = sea(hs=0.0, tp=10.0, components=30, spreading_s=2.0)
    np.testing.assert_array_equal(calm.A, np.zeros(30))
    d = sea(components=200)
    assert d.n == 200 and d.seed == 0 and d.spreading_s == 0.0


def test_elevation_and_phases_at_a_position_typed():
    s = sea(hs=3.0, tp=8.0, direction=30.0, components=25, seed=3, spreading_s=1.5)
    for t, x, y in ((0.0, 0.0, 0.0), (12.3, 40.0, -25.0), (401.0, -7.0, 0.0), (55.5, 0.0, 13.0)):
        k = s.w**2 / G
        phi = s.w * t + s.eps + k * (x * np.cos(s.beta) + y * np.sin(s.beta))
        assert s.elevation(t, x, y) == pytest.approx((s.A * np.cos(phi)).sum(), rel=1e-12, abs=1e-12)
        e = s.evaluate(t, np.array([x, y, 0.3]), np.zeros(3))["elevation"]
        assert e == pytest.approx((s.A * np.cos(phi)).sum(), rel=1e-12, abs=1e-12)


def test_drift_per_amplitude2_is_eq36_dimensional_at_the_deep_water_length():
    for w, chi in ((0.6, 0.3), (0.7, 2.0), (0.9, -1.2)):
        lam = 2 * math.pi * G / w**2
        assert lam / P.L <= waves.K_MAX
        # environment.wave_load: chi = (direction from) - psi + pi, so "from" = chi - pi at psi = 0
        p = env.EnvironmentParams(wave_amplitude=1.0, wave_length=lam, wave_direction_deg=math.degrees(chi - math.pi),
                                  wave_drift_g=1.0)
        want = env.wave_load(np.zeros(3), p)
        np.testing.assert_allclose(waves.drift_per_amplitude2(w, chi, P), want, rtol=1e-12, atol=1e-9)
    # arrays, and beyond K_MAX the decayed coefficients
    w = np.array([0.3, 0.6])
    T = waves.drift_per_amplitude2(w, 0.4, P)
    assert T.shape == (3, 2)
    cx, cy, cn = waves.drift_coefficients(2 * math.pi * G / w**2, P.L)
    q = 0.5 * P.rho_water * G * P.L
    np.testing.assert_allclose(T, [q * cx * math.cos(0.4), q * cy * math.sin(0.4), q * P.L * cn * math.sin(0.4)],
                               rtol=1e-14)


def test_drift_coefficients_decay_by_hand():
    L = 100.0
    c12 = np.array(env.wave_drift_coefficients(1.2 * L, L))
    got = np.array(waves.drift_coefficients(np.array([1.2 * L, 1.5 * L, 3.0 * L]), L))
    np.testing.assert_allclose(got[:, 0], c12, rtol=1e-15)
    np.testing.assert_allclose(got[:, 1], c12 * (1.2 / 1.5) ** 2, rtol=1e-14)
    np.testing.assert_allclose(got[:, 2], c12 * (1.2 / 3.0) ** 2, rtol=1e-14)
    np.testing.assert_allclose(np.array(waves.drift_coefficients(0.5 * L, L)),
                               np.array(env.wave_drift_coefficients(0.5 * L, L)), rtol=1e-15)


@pytest.mark.parametrize("spread", [0.0, 2.0])
def test_mean_drift_is_sum_a2_t_typed(spread):
    s = sea(hs=5.0, tp=9.0, direction=120.0, components=30, seed=8, spreading_s=spread)
    for psi in (0.0, 0.6, -2.2):
        chi = s.beta + math.pi - psi
        T = waves.drift_per_amplitude2(s.w, chi, P)
        np.testing.assert_allclose(s.mean_drift(psi), (s.A**2 * T).sum(axis=1), rtol=1e-12)
        # the drift at a time and pose is Newman's double sum with T of the typed eq. 36
        t, eta = 33.0, np.array([4.0, -6.0, psi])
        phi = s.w * t + s.eps + s.kx * eta[0] + s.ky * eta[1]
        c = s.A * np.exp(1j * phi)
        want = [np.real(np.sum(np.outer(c, np.conj(c)) * 0.5 * (T[d][:, None] + T[d][None, :]))) for d in range(3)]
        np.testing.assert_allclose(s.drift(t, eta), want, rtol=1e-9)
        np.testing.assert_allclose(s.evaluate(t, eta, np.zeros(3))["tau_drift"], want, rtol=1e-9)


def test_rao_table_parser_reads_amplitude_and_phase(tmp_path):
    f = tmp_path / "rao.csv"
    f.write_text("# a comment line\n"
                 "w_rad_s,beta_deg,surge_amp,surge_phase,sway_amp,sway_phase,yaw_amp,yaw_phase\n"
                 "0.5,10,1.0,0.5,2.0,-1.0,0.1,3.0\n"
                 "# another\n"
                 "0.2,0,0.5,0.0,0.0,0.0,0.2,1.5\n"
                 "0.2,10,0.25,1.0,3.0,2.0,0.3,0.1\n"
                 "0.5,0,0.7,-0.3,0.4,0.2,0.05,-2.0\n")
    w, beta, table = waves._load_rao(f)
    np.testing.assert_array_equal(w, [0.2, 0.5])
    np.testing.assert_array_equal(beta, [0.0, 10.0])
    assert table.shape == (3, 2, 2) and table.dtype == complex
    e = lambda a, ph: a * complex(math.cos(ph), math.sin(ph))
    want = np.array([[[e(0.5, 0.0), e(0.25, 1.0)], [e(0.7, -0.3), e(1.0, 0.5)]],
                     [[e(0.0, 0.0), e(3.0, 2.0)], [e(0.4, 0.2), e(2.0, -1.0)]],
                     [[e(0.2, 1.5), e(0.3, 0.1)], [e(0.05, -2.0), e(0.1, 3.0)]]])
    np.testing.assert_allclose(table, want, rtol=1e-15, atol=1e-16)


def test_shipped_rao_table_first_rows_typed():
    w, beta, table = waves._load_rao()
    np.testing.assert_array_equal(w, waves.RAO_W)
    np.testing.assert_array_equal(beta, np.arange(0.0, 360.0, 10.0))
    assert w[0] == 0.1047198 and w[-1] == 3.141593 and w.size == 36
    # the first rows of dpcosim/data/s175_motion_rao.csv, typed
    assert table[0, 0, 0] == pytest.approx(0.995895 * np.exp(-7.84965j), rel=1e-15)
    assert table[1, 0, 1] == pytest.approx(0.17234 * np.exp(67.5438j), rel=1e-15)
    assert table[2, 0, 2] == pytest.approx(0.000303455 * np.exp(91.09j), rel=1e-15)
    np.testing.assert_array_equal(table, waves.RAO_TABLE)


def test_rao_froude_scaling_interpolation_and_ends():
    W, T = waves.RAO_W, waves.RAO_TABLE
    # at the S175's own length: the table at its frequencies, 360 deg = 0 deg
    r = waves.rao_at(W[[3, 10]], 175.0)
    assert r.shape == (3, 2, 37)
    np.testing.assert_allclose(r[:, :, :36], T[:, [3, 10], :], rtol=1e-14)
    np.testing.assert_array_equal(r[:, :, 36], r[:, :, 0])
    # twice as long: frequencies / sqrt(2), translations the same, rotations / 2
    r2 = waves.rao_at(W[[3, 10]] / math.sqrt(2), 350.0)
    np.testing.assert_allclose(r2[:2], r[:2], rtol=1e-12)
    np.testing.assert_allclose(r2[2], r[2] / 2, rtol=1e-12)
    # halfway between two tabulated frequencies: the mean of the real and imaginary parts
    mid = 0.5 * (W[4] + W[5])
    rm = waves.rao_at([mid], 175.0)[:, 0, :36]
    np.testing.assert_allclose(rm, 0.5 * (T[:, 4, :] + T[:, 5, :]), rtol=1e-12, atol=1e-15)
    # above the table: 0; below: the first value
    np.testing.assert_array_equal(waves.rao_at([W[-1] * 1.5], 175.0), 0)
    np.testing.assert_allclose(waves.rao_at([W[0] / 2], 175.0)[:, 0, :36], T[:, 0, :], rtol=1e-15)


def wf_typed(s, t, eta):
    """sum Re(RAO(w_k, chi_k) A_k e^{i phi_k}), RAO linear in direction between the 10 deg columns."""
    phi = s.w * t + s.eps + s.kx * eta[0] + s.ky * eta[1]
    rao = waves.rao_at(s.w, P.L)
    out = np.zeros(3)
    for k in range(s.n):
        chi = math.degrees(s.beta[k] + math.pi - eta[2]) % 360.0
        j = min(int(chi // 10), 35)
        fr = chi / 10 - j
        for d in range(3):
            R = rao[d, k, j] * (1 - fr) + rao[d, k, j + 1] * fr
            out[d] += (R * s.A[k] * np.exp(1j * phi[k])).real
    c, sn = math.cos(eta[2]), math.sin(eta[2])
    return np.array([c * out[0] - sn * out[1], sn * out[0] + c * out[1], out[2]])


@pytest.mark.parametrize("spread", [0.0, 3.0])
def test_wf_motion_is_the_rao_sum_rotated_to_earth(spread):
    s = sea(hs=4.0, tp=9.0, direction=47.0, components=20, seed=12, spreading_s=spread)
    for t, eta in ((0.0, [0.0, 0.0, 0.0]), (71.3, [5.0, -3.0, 0.8]), (1e3, [-20.0, 11.0, -2.9]),
                   (5.0, [0.0, 0.0, math.radians(47.0 + 180.0 - 355.0)])):   # chi = 355 deg: the last column
        got = s.evaluate(t, np.array(eta), np.zeros(3))["wf"]
        np.testing.assert_allclose(got, wf_typed(s, t, np.array(eta)), rtol=1e-10, atol=1e-14)


def test_evaluate_wind_current_and_gusts():
    p = env.EnvironmentParams(wind_speed=15.0, wind_direction_deg=20.0, current_speed=0.7,
                              current_direction_deg=-40.0)
    eta, nu = np.array([1.0, 2.0, 0.5]), np.array([0.3, -0.1, 0.01])
    steady = sea(p=p, components=30, seed=2)
    e = steady.evaluate(50.0, eta, nu)
    assert e["wind_speed"] == 15.0 and steady.wind_speed(50.0) == 15.0 and steady.gust(50.0) == 0.0
    np.testing.assert_array_equal(e["tau_wind"], env.wind_load(eta, nu, p, wind_speed=15.0))
    np.testing.assert_array_equal(e["tau_current"], env.current_load(eta, p))
    g = sea(p=p, components=30, seed=2, gusts=True)
    u0 = waves.one_hour_mean_wind(15.0)
    assert g.u0 == u0 and g.u10 == 15.0
    for t in (0.0, 17.0, 999.9):
        ug = (g.gust_amp * np.cos(2 * math.pi * g.f * t + g.gust_eps)).sum()
        assert g.gust(t) == pytest.approx(ug, rel=1e-12, abs=1e-12)
        assert g.wind_speed(t) == pytest.approx(max(u0 + ug, 0.0), rel=1e-12)
        e = g.evaluate(t, eta, nu)
        np.testing.assert_allclose(e["tau_wind"], env.wind_load(eta, nu, p, wind_speed=u0 + ug), rtol=1e-12)
    # the gust amplitudes: sqrt(2 S_NPD(f_k) df_k) over the log bins, typed
    lnlo, lnhi = math.log(1 / 3600), math.log(2.0)
    edges = np.exp(lnlo + np.arange(31) * (lnhi - lnlo) / 30)
    np.testing.assert_allclose(g.gust_amp, np.sqrt(2 * waves.npd_spectrum(g.f, u0) * np.diff(edges)), rtol=1e-12)
    assert np.all((g.f > edges[:-1]) & (g.f < edges[1:]))
    # a light wind: U0 + gust (about 0.28 m/s here), clipped at 0 only
    light = sea(p=env.EnvironmentParams(wind_speed=0.3), components=200, seed=1, gusts=True)
    speeds = [light.wind_speed(t) for t in np.arange(0, 600, 0.5)]
    raw = [light.u0 + light.gust(t) for t in np.arange(0, 600, 0.5)]
    assert speeds == [max(r, 0.0) for r in raw] and 0 < min(speeds) < 0.3


def test_one_hour_mean_by_the_quadratic_typed():
    # U10 = U0 (1 + c (1 + 0.043 U0)), c = -0.41 x 0.06 ln(1/6): solved by hand
    c = -0.41 * 0.06 * math.log(1 / 6)
    for u10 in (5.0, 20.7):
        a, b = 0.043 * c, 1 + c
        u0 = (-b + math.sqrt(b * b + 4 * a * u10)) / (2 * a)
        assert waves.one_hour_mean_wind(u10) == pytest.approx(u0, rel=1e-14)


def test_npd_spectrum_typed_at_a_height():
    for f, u0, z in ((0.01, 18.0, 10.0), (0.2, 25.0, 30.0), (1e-3, 8.0, 50.0)):
        ft = 172 * f * (z / 10) ** (2 / 3) * (u0 / 10) ** -0.75
        want = 320 * (u0 / 10) ** 2 * (z / 10) ** 0.45 / (1 + ft**0.468) ** (5 / (3 * 0.468))
        assert waves.npd_spectrum(f, u0, z) == pytest.approx(want, rel=1e-13)
    assert waves.npd_spectrum(0.05, 12.0) == waves.npd_spectrum(0.05, 12.0, 10.0)


def test_jonswap_typed_both_sides_of_the_peak_and_at_zero():
    w = np.array([-0.2, 0.0, 0.4, 0.62, 2 * math.pi / 10.0, 0.7, 1.3])
    np.testing.assert_allclose(waves.jonswap(w, 5.7, 10.0, 3.3), jonswap_typed(w, 5.7, 10.0, 3.3), rtol=1e-13)
    assert waves.jonswap(np.array([0.0]), 1.0, 8.0, 3.3)[0] == 0.0


def test_spreading_weights_of_unequal_bins_by_hand():
    # cos^(2s) with s = 2: (8 / 3pi) cos^4 over [-pi/2, pi/2]; its primitive (3m/8 + sin 2m / 4 + sin 4m / 32)
    edges = np.array([-math.pi / 2, -0.3, 0.1, math.pi / 2])
    F = lambda m: (3 * m / 8 + np.sin(2 * m) / 4 + np.sin(4 * m) / 32) * 8 / (3 * math.pi)
    np.testing.assert_allclose(waves.spreading_weights(2.0, edges), np.diff(F(edges)), rtol=1e-12)


def test_peak_factor_between_the_edges():
    # Tp / sqrt(Hs) = 4.5 (Hs = 4 m, Tp = 9 s): exp(5.75 - 5.175) = exp(0.575)
    assert waves.dnv_peak_factor(4.0, 9.0) == pytest.approx(math.exp(0.575), rel=1e-14)
    assert waves.dnv_peak_factor(4.0, 3.6 * 2 * 0.9999) == 5.0
    assert waves.dnv_peak_factor(4.0, 5.0 * 2 * 1.0001) == 1.0
    assert waves.dnv_peak_factor(4.0, 3.6 * 2 * 1.0001) == pytest.approx(math.exp(5.75 - 1.15 * 3.6 * 1.0001), rel=1e-12)
    assert waves.dnv_peak_factor(4.0, 5.0 * 2 * 0.9999) == pytest.approx(math.exp(5.75 - 1.15 * 5.0 * 0.9999), rel=1e-12)


@pytest.mark.parametrize("kw, message", [
    (dict(hs=math.inf), r"^hs = inf: the significant wave height must be >= 0 m$"),
    (dict(tp=math.nan), r"^tp = nan: the peak period must be > 0 s$"),
    (dict(peak_factor=math.inf), r"^peak_factor = inf: JONSWAP's gamma must be >= 1 \(0: DNV-RP-C205's formula\)$"),
    (dict(spreading_s=math.inf), r"^spreading_s = inf: must be >= 0 \(0: long-crested\)$"),
    (dict(components=2.5), r"^components = 2.5: must be an integer in \[1, 2000\]$"),
    (dict(direction=math.nan), r"^direction_deg = nan: must be finite$"),
])
def test_refusals_word_for_word(kw, message):
    args = dict(hs=5.7, tp=10.0, direction=90.0)
    args.update(kw)
    with pytest.raises(ValueError, match=message):
        waves.IrregularSea(args.pop("hs"), args.pop("tp"), args.pop("direction"), P, **args)


def test_edges_of_the_inputs_are_accepted():
    for kw in (dict(components=1), dict(components=waves.MAX_COMPONENTS), dict(peak_factor=1.0),
               dict(hs=0.0), dict(components=7.0)):
        s = sea(**kw)
        assert s.n == int(kw.get("components", 200))


# ---- the edges the mutation run found untested (issue 27) ----------------------------------------
def test_jonswap_of_integer_frequencies_is_the_float_spectrum():
    np.testing.assert_array_equal(waves.jonswap([1, 2], 5.7, 10.0, 3.3), waves.jonswap([1.0, 2.0], 5.7, 10.0, 3.3))
    assert waves.jonswap([1], 5.7, 10.0, 3.3)[0] > 0.01


def test_weak_spreading_and_a_small_sea_are_spread_and_rescaled():
    """0 < s <= 1 is a spread sea; the energy rescaling also holds when sum S w < 1 (a small sea)."""
    for spread, hs in ((1.0, 4.1), (0.4, 4.1), (2.0, 0.3)):
        s = sea(hs=hs, tp=9.0, direction=-35.0, components=37, seed=17, spreading_s=spread, peak_factor=2.2)
        r = realisation(hs, 9.0, -35.0, 37, 17, spread, 2.2)
        assert not s.long_crested
        np.testing.assert_allclose(s.beta, r["beta"], rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(s.A, r["A"], rtol=1e-12)
        assert (s.A**2).sum() / 2 == pytest.approx(s.S.sum() * s.dw, rel=1e-12)   # Hs kept exactly


def test_short_peak_periods_are_accepted():
    s = sea(hs=0.05, tp=0.8, components=10)
    assert s.tp == 0.8 and np.isfinite(s.evaluate(1.0, np.zeros(3), np.zeros(3))["elevation"])


def test_gusts_in_a_light_wind():
    light = sea(p=env.EnvironmentParams(wind_speed=0.5), components=50, seed=1, gusts=True)
    assert 0 < light.u0 < 0.5 and np.all(light.gust_amp > 0)
    assert np.ptp([light.wind_speed(t) for t in np.arange(0, 300, 1.0)]) > 0


def test_one_component_sea():
    s = sea(hs=2.0, tp=8.0, direction=10.0, components=1, seed=5)
    eta = np.array([3.0, 1.0, 0.4])
    e = s.evaluate(20.0, eta, np.zeros(3))
    phi = s.w[0] * 20.0 + s.eps[0] + s.kx[0] * 3.0 + s.ky[0] * 1.0
    assert e["elevation"] == pytest.approx(s.A[0] * math.cos(phi), rel=1e-12)
    T = waves.drift_per_amplitude2(s.w, s.beta + math.pi - 0.4, P)[:, 0]
    np.testing.assert_allclose(e["tau_drift"], s.A[0] ** 2 * T, rtol=1e-12)     # one component: its mean
    np.testing.assert_allclose(e["wf"], wf_typed(s, 20.0, eta), rtol=1e-10, atol=1e-14)


def test_wf_motion_at_a_relative_angle_a_rounding_below_zero():
    """chi = -4e-16 rad: np.mod gives 360.0 deg, the last column (360 = 0), not past the table."""
    s = sea(hs=3.0, tp=9.0, direction=30.0, components=12, seed=2)
    psi = np.nextafter(s.chi0[0], math.inf)
    chi = np.mod(np.degrees(s.chi0[0] - psi), 360.0)
    assert chi == 360.0
    got = s.evaluate(4.0, np.array([0.0, 0.0, psi]), np.zeros(3))["wf"]
    want = wf_typed(s, 4.0, np.array([0.0, 0.0, psi]))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-14)


def test_elevation_defaults_to_the_origin():
    s = sea(components=30, seed=4, direction=30.0)
    for t in (0.0, 3.3, 100.0):
        assert s.elevation(t) == s.elevation(t, 0.0, 0.0)
    assert s.elevation(3.3) != s.elevation(3.3, 1.0, 0.0) and s.elevation(3.3) != s.elevation(3.3, 0.0, 1.0)
