"""dpcosim.waves: irregular sea, Newman drift, wave-frequency motion and NPD gusts (issue 22).

Oracles: closed-form integrals of the Pierson-Moskowitz spectrum (substituting x = 1.25 (wp/w)^4:
m_n = (5/16) Hs^2 wp^n Gamma(1 - n/4) 1.25^(n/4 - 1) / 4, so m0 = Hs^2 / 16), DNV-RP-C205's peak-factor
formula and its mean-period fit, the NPD spectrum integrated by scipy.integrate.quad, Newman's double
sum written out O(N^2), the realised records of 3 h (statistics of the realisation against the input).
"""

import math

import numpy as np
import pytest
from scipy import integrate

from dpcosim import environment as env
from dpcosim import waves

P = env.EnvironmentParams()


def sea(hs=5.7, tp=10.0, direction=90.0, p=P, **kw):
    return waves.IrregularSea(hs, tp, direction, p, **kw)


def record(s, fn, T=10800.0, dt=0.5):
    t = np.arange(0.0, T, dt)
    return t, np.array([fn(tk) for tk in t])


# ---- spectra ------------------------------------------------------------------------------------
def test_dnv_peak_factor_values():
    # DNV-RP-C205 3.5.5.5, by hand: BF 8 (5.7 m, 10 s): Tp/sqrt(Hs) = 10 / 2.38747 = 4.18854,
    # exp(5.75 - 1.15 * 4.18854) = exp(0.93318) = 2.54258; BF 10 (9.5 m, 11.5 s): 3.73109, exp(1.45925) = 4.30270
    assert waves.dnv_peak_factor(5.7, 10.0) == pytest.approx(2.54258, rel=1e-5)
    assert waves.dnv_peak_factor(9.5, 11.5) == pytest.approx(4.30270, rel=1e-5)
    assert waves.dnv_peak_factor(2.1, 7.5) == 1.0            # BF 5: Tp/sqrt(Hs) = 5.18 >= 5
    assert waves.dnv_peak_factor(12.1, 12.0) == 5.0          # BF 11: 3.45 <= 3.6
    assert waves.dnv_peak_factor(1.0, 3.6) == 5.0            # the edges
    assert waves.dnv_peak_factor(1.0, 5.0) == 1.0
    assert waves.dnv_peak_factor(1.0, 3.6001) == pytest.approx(math.exp(5.75 - 1.15 * 3.6001))
    assert waves.dnv_peak_factor(0.0, 8.0) == 1.0


@pytest.mark.parametrize("n", [0, 1, 2])
def test_pierson_moskowitz_moments_are_the_closed_form(n):
    hs, tp = 3.1, 8.5
    wp = 2 * math.pi / tp
    got = integrate.quad(lambda w: w**n * waves.jonswap(np.array([w]), hs, tp, 1.0)[0], 0.0, np.inf,
                         limit=200)[0]
    want = 5 / 16 * hs**2 * wp**n * math.gamma(1 - n / 4) * 1.25 ** (n / 4 - 1) / 4
    assert got == pytest.approx(want, rel=1e-7)
    if n == 0:
        assert got == pytest.approx(hs**2 / 16, rel=1e-7)


@pytest.mark.parametrize("gamma", [2.0, 3.3, 5.0])
def test_jonswap_m0_and_mean_period_match_dnv(gamma):
    """JONSWAP's normalisation 1 - 0.287 ln g keeps m0 ~ Hs^2 / 16 (DNV: 'a good approximation'), and
    T1 = 2 pi m0 / m1 follows DNV-RP-C205 eq. 3.5.5.4's fit T1/Tp = 0.7303 + 0.04936 g - 0.006556 g^2
    + 0.000361 g^3 (within 1 %)."""
    hs, tp = 5.7, 10.0
    S = lambda w, n: w**n * waves.jonswap(np.array([w]), hs, tp, gamma)[0]
    wp = 2 * math.pi / tp
    pts = [0.8 * wp, wp, 1.2 * wp]
    m0 = integrate.quad(S, 0, 3 * wp, args=(0,), points=pts, limit=400)[0] + integrate.quad(S, 3 * wp, np.inf, args=(0,))[0]
    m1 = integrate.quad(S, 0, 3 * wp, args=(1,), points=pts, limit=400)[0] + integrate.quad(S, 3 * wp, np.inf, args=(1,))[0]
    assert m0 == pytest.approx(hs**2 / 16, rel=0.02)
    fit = 0.7303 + 0.04936 * gamma - 0.006556 * gamma**2 + 0.000361 * gamma**3
    assert 2 * math.pi * m0 / m1 / tp == pytest.approx(fit, rel=0.01)
    # the peak is at wp and the peak factor multiplies PM's value there
    w = np.array([wp])
    assert waves.jonswap(w, hs, tp, gamma)[0] == pytest.approx(
        (1 - 0.287 * math.log(gamma)) * gamma * waves.jonswap(w, hs, tp, 1.0)[0], rel=1e-12)


def test_spreading_weights():
    edges = np.linspace(-math.pi / 2, math.pi / 2, 16)
    w = waves.spreading_weights(1.0, edges)
    # cos^2 normalised over [-pi/2, pi/2] is (2/pi) cos^2: the bin integral is (m + sin(2m)/2)/pi
    F = lambda m: (m + 0.5 * np.sin(2 * m)) / math.pi
    np.testing.assert_allclose(w, F(edges[1:]) - F(edges[:-1]), rtol=1e-10)
    assert w.sum() == pytest.approx(1.0, abs=1e-14)
    assert np.argmax(waves.spreading_weights(20.0, edges)) == 7 and waves.spreading_weights(20.0, edges)[7] > 0.3


# ---- the realisation ----------------------------------------------------------------------------
@pytest.mark.parametrize("spreading", [0.0, 2.0])
def test_realised_hs_is_the_input(spreading):
    s = sea(hs=5.7, tp=10.0, spreading_s=spreading, components=200, seed=4)
    _, z = record(s, s.elevation)
    hs_real = 4 * z.std()
    assert hs_real == pytest.approx(5.7, rel=0.03)
    # and the discretisation holds sum S dw: 4 sqrt(sum A^2/2) within 1 % of the input (tail above 4 wp)
    assert 4 * math.sqrt((s.A**2 / 2).sum()) == pytest.approx(5.7, rel=0.01)


def test_frequencies_one_random_per_bin_and_record_does_not_repeat():
    s = sea(components=100, seed=1)
    wp = 2 * math.pi / 10.0
    edges = 0.5 * wp + np.arange(101) * s.dw
    assert np.all((s.w > edges[:-1]) & (s.w < edges[1:]))
    assert np.std(np.diff(s.w)) > 0.2 * s.dw          # not equally spaced
    assert s.dw == pytest.approx(3.5 * wp / 100)


def test_same_seed_same_bits_other_seed_other_sea():
    a, b, c = sea(seed=11, gusts=True, spreading_s=1.0), sea(seed=11, gusts=True, spreading_s=1.0), \
        sea(seed=12, gusts=True, spreading_s=1.0)
    eta, nu = np.array([1.0, 2.0, 0.4]), np.zeros(3)
    ra, rb, rc = (x.evaluate(100.0, eta, nu) for x in (a, b, c))
    for key in ra:
        np.testing.assert_array_equal(np.asarray(ra[key]), np.asarray(rb[key]))
    assert ra["elevation"] != rc["elevation"] and not np.array_equal(ra["tau_drift"], rc["tau_drift"])
    assert ra["wind_speed"] != rc["wind_speed"]
    # switching gusts off or the spreading off keeps the frequencies and phases
    d = sea(seed=11)
    np.testing.assert_array_equal(d.w, a.w)
    np.testing.assert_array_equal(d.eps, a.eps)


# ---- Newman's drift -----------------------------------------------------------------------------
@pytest.mark.parametrize("spreading", [0.0, 3.0])
def test_factored_drift_equals_the_double_sum(spreading):
    s = sea(spreading_s=spreading, components=40, seed=2)
    for t, eta in ((0.0, [0.0, 0.0, 0.0]), (77.7, [3.0, -4.0, 0.7]), (5000.0, [-1.0, 2.0, -2.5])):
        fast, slow = s.drift(t, np.array(eta)), s.drift_bruteforce(t, np.array(eta))
        np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=0)
        assert np.all(np.abs(slow) > 0)


def test_drift_mean_is_sum_a2_t_and_twice_the_spectral_integral():
    hs, tp = 5.7, 10.0
    s = sea(hs, tp, direction=60.0, components=300, seed=9)     # from 60 deg, ship heading north: chi = 240 deg
    eta = np.zeros(3)
    _, F = record(s, lambda t: s.drift(t, eta))
    mean = F.mean(axis=0)
    target = s.mean_drift(0.0)
    np.testing.assert_allclose(mean, target, rtol=0.03)
    # 2 int S(w) T(w) dw, T the dimensional eq. 36 at lambda = 2 pi g / w^2 (written out here)
    chi = math.radians(240.0)
    def T(w):
        lam = 2 * math.pi * 9.81 / w**2
        cx, cy, cn = waves.drift_coefficients(lam, P.L)
        q = 0.5 * 1024.0 * 9.81 * 185.0
        return np.array([q * cx * math.cos(chi), q * cy * math.sin(chi), q * 185.0 * cn * math.sin(chi)])
    wp = 2 * math.pi / tp
    integral = np.array([2 * integrate.quad(lambda w: waves.jonswap(np.array([w]), hs, tp, s.gamma)[0] * T(w)[d],
                                            0.3 * wp, 8 * wp, points=[wp], limit=400)[0] for d in range(3)])
    np.testing.assert_allclose(mean, integral, rtol=0.03)
    assert mean[1] < 0            # waves travelling to 240 deg push the ship to port


def test_drift_coefficients_beyond_the_cubics_fall_to_zero():
    L = 185.0
    k = np.array([0.3, 1.0, waves.K_MAX])
    np.testing.assert_array_equal(np.array(waves.drift_coefficients(k * L, L)),
                                  np.array(env.wave_drift_coefficients(k * L, L)))
    at = np.array(env.wave_drift_coefficients(waves.K_MAX * L, L))
    np.testing.assert_allclose(np.array(waves.drift_coefficients(2 * waves.K_MAX * L, L)), at / 4, rtol=1e-12)
    assert np.all(np.abs(np.array(waves.drift_coefficients(50 * L, L))) < 1e-3 * np.abs(at))


# ---- wave-frequency motion ----------------------------------------------------------------------
def test_wf_motion_follows_the_long_wave_kinematics():
    """In long waves a ship moves with the water: surge RAO -> |cos chi|, sway -> |sin chi| (m/m), both
    lagging the elevation by 90 deg along the direction the waves travel; yaw -> 0."""
    w = np.array([0.12])
    rao = waves.rao_at(w, 185.0)
    assert abs(rao[0, 0, 18]) == pytest.approx(1.0, abs=0.02)        # head seas, surge
    assert abs(rao[1, 0, 9]) == pytest.approx(1.0, abs=0.03)         # beam, sway
    assert np.angle(rao[1, 0, 9]) == pytest.approx(-math.pi / 2, abs=0.02)
    assert np.abs(rao[2, 0, :]).max() < 0.002
    # a beam sea (waves from east, ship heading north) moves the ship east-west only
    s = sea(hs=5.7, tp=10.0, direction=90.0, components=200, seed=3)
    wf = np.array([s.evaluate(t, np.zeros(3), np.zeros(3))["wf"] for t in np.arange(0, 1800, 0.5)])
    assert wf[:, 1].std() > 10 * wf[:, 0].std()
    # sway std against the RAO-spectrum integral sum |RAO|^2 A^2 / 2
    r = waves.rao_at(s.w, 185.0)[1, :, 9]
    assert wf[:, 1].std() == pytest.approx(math.sqrt((np.abs(r) ** 2 * s.A**2 / 2).sum()), rel=0.1)


# ---- gusts -----------------------------------------------------------------------------------------
def test_one_hour_mean_converts_back():
    for u10 in (13.8, 20.7, 28.4):
        u0 = waves.one_hour_mean_wind(u10)
        iu = 0.06 * (1 + 0.043 * u0)
        assert u0 * (1 - 0.41 * iu * math.log(10 / 60)) == pytest.approx(u10, rel=1e-12)
        assert u0 < u10


def test_gust_std_is_the_npd_integral():
    p = env.EnvironmentParams(wind_speed=20.7)          # BF 8
    s = sea(p=p, gusts=True, components=200, seed=5)
    u0 = waves.one_hour_mean_wind(20.7)
    band = integrate.quad(lambda f: waves.npd_spectrum(f, u0), *waves.GUST_BAND, points=[1e-3, 1e-2, 1e-1],
                          limit=400)[0]
    assert (s.gust_amp**2 / 2).sum() == pytest.approx(band, rel=0.02)
    t, U = record(s, s.wind_speed)
    assert U.std() == pytest.approx(math.sqrt(band), rel=0.05)
    assert U.mean() == pytest.approx(u0, rel=0.02)
    # SPEC section 10: ~2.5 m/s at BF 8 (the whole spectrum; the band holds ~98 % of it)
    assert math.sqrt(band) == pytest.approx(2.5, rel=0.05)
    off = sea(p=p, gusts=False, components=200, seed=5)
    assert off.wind_speed(123.0) == 20.7


# ---- refusals --------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, name, value", [
    (dict(hs=-1.0), "hs", "-1.0"),
    (dict(tp=0.0), "tp", "0.0"),
    (dict(tp=-3.0), "tp", "-3.0"),
    (dict(peak_factor=0.5), "peak_factor", "0.5"),
    (dict(components=0), "components", "0"),
    (dict(components=waves.MAX_COMPONENTS + 1), "components", str(waves.MAX_COMPONENTS + 1)),
    (dict(spreading_s=-1.0), "spreading_s", "-1.0"),
    (dict(hs=float("nan")), "hs", "nan"),
])
def test_bad_input_is_refused_naming_parameter_and_value(kw, name, value):
    kw = dict(kw)        # a copy: the parametrised dict is shared by every run of the test (mutmut runs it twice)
    args = dict(hs=5.7, tp=10.0, direction=90.0)
    args.update({k: kw.pop(k) for k in ("hs", "tp") if k in kw})
    with pytest.raises(ValueError, match=rf"^{name} = {value}"):
        sea(args["hs"], args["tp"], args["direction"], **kw)


def test_calm_sea_and_calm_air_give_zero_not_nan():
    s = sea(hs=0.0, p=env.EnvironmentParams(wind_speed=0.0, current_speed=0.0), gusts=True)
    e = s.evaluate(10.0, np.zeros(3), np.zeros(3))
    for key, value in e.items():
        np.testing.assert_array_equal(np.asarray(value, dtype=float), 0.0 * np.asarray(value, dtype=float))


def test_same_seed_same_bits_in_another_process():
    """np.random.default_rng(seed) and numpy's float arithmetic: a fresh interpreter gives the same bits."""
    import subprocess
    import sys
    code = ("import numpy as np; from dpcosim import waves, environment as env; "
            "s = waves.IrregularSea(5.7, 10.0, 90.0, env.EnvironmentParams(), spreading_s=2.0, seed=21, gusts=True); "
            "e = s.evaluate(321.0, np.array([1.0, -1.0, 0.2]), np.zeros(3)); "
            "print(' '.join(float(v).hex() for v in list(e['tau_drift']) + list(e['wf']) + [e['elevation'], e['wind_speed']]))")
    from pathlib import Path
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1]).stdout.split()
    s = sea(spreading_s=2.0, seed=21, gusts=True)
    e = s.evaluate(321.0, np.array([1.0, -1.0, 0.2]), np.zeros(3))
    here = [float(v).hex() for v in list(e["tau_drift"]) + list(e["wf"]) + [e["elevation"], e["wind_speed"]]]
    assert out == here


@pytest.mark.parametrize("psi", [0.0, math.pi / 2, math.pi])
def test_wf_motion_in_long_waves_is_the_water_particle_displacement(psi):
    """Swell of 25 s from the west (lambda_p ~ 975 m >> L): the ship moves east-west with the water,
    earth-fixed y_wf ~ the particle displacement sum A sin phi (90 deg behind the elevation) and x_wf ~ 0,
    whatever the heading (beam seas at psi = 0 and pi, following seas at pi / 2): the phase convention,
    the RAO direction and the rotation to earth axes together."""
    s = sea(hs=2.0, tp=25.0, direction=270.0, components=200, seed=6)
    t = np.arange(0.0, 1200.0, 1.0)
    eta = np.array([0.0, 0.0, psi])
    wf = np.array([s.evaluate(tk, eta, np.zeros(3))["wf"] for tk in t])
    xi = np.array([(s.A * np.sin(s.w * tk + s.eps)).sum() for tk in t])
    assert np.corrcoef(wf[:, 1], xi)[0, 1] > 0.95
    assert wf[:, 1].std() == pytest.approx(xi.std(), rel=0.15)
    assert wf[:, 0].std() < 0.1 * wf[:, 1].std()
