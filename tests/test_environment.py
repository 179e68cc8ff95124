"""dpcosim.environment: Isherwood wind (eq. 33-35), wave drift (eq. 36-37), current (eq. 40), SF (eq. 46).

Oracles: the coefficient rows of tests/data/isherwood1972_wind_coefficients.csv and Table 1
combined by hand (arithmetic written out below), the polynomials of eq. 37 evaluated by hand,
and physical sanity (which way a load pushes, parity in the relative angle, V^2 scaling).

Ship data, Table 1: B = 39.2, L = 185, A_L = 320, A_T = 1480, A_SS = 3129, S = 450, C = 95, masts = 1:
    2 A_L / L^2 = 640 / 34225        = 0.0186997809
    2 A_T / B^2 = 2960 / 1536.64     = 1.9262807164
    L / B       = 185 / 39.2         = 4.7193877551
    S / L       = 450 / 185          = 2.4324324324
    C / L       = 95 / 185           = 0.5135135135
    A_SS / A_L  = 3129 / 320         = 9.778125
"""

import math

import numpy as np
import pytest

from dpcosim import environment as env
from dpcosim.environment import EnvironmentParams

aL, aT, LB, SL, CL, SS = 640 / 34225, 2960 / 1536.64, 185 / 39.2, 450 / 185, 95 / 185, 3129 / 320

# Sums of the regression of eq. 34 at the tabulated rows (CSV figures x the ratios above).
# gamma = 0 deg: A = (2.152, -5.0, 0.243, -0.164, 0, 0, 0); B, C rows are all zero.
A_0 = 2.152 - 5.0 * aL + 0.243 * aT - 0.164 * LB              # = 1.7526077179
# gamma = 90 deg: A0 = 0.355, A4 = -0.247, A6 = 0.018; B0 = 0.889, B2 = 0.138, B5 = -0.66;
#                 C0 = 0.2627, C5 = -0.508
A_90 = 0.355 - 0.247 * SL + 0.018 * 1                         # = -0.2278108108
B_90 = 0.889 + 0.138 * aT - 0.66 * CL                         # = 0.8159078199
C_90 = 0.2627 - 0.508 * CL                                    # = 0.00183513514
# gamma = 120 deg (the only rows with B6, the A_SS / A_L term):
A_120 = 0.564 + 2.54 * aL - 0.748 * SL - 0.024 * 1            # = -1.2319620161
B_120 = 0.996 + 0.184 * aT - 0.212 * SL - 0.66 * CL + 0.34 * SS   # = 3.8204035572
C_120 = 0.0801 - 0.0311 * aT + 0.074 * SL - 0.396 * CL        # = -0.00315868163
# gamma = 180 deg: A = (-2.529, 3.76, -0.174, 0.128, 0, 1.55, 0); B, C rows are all zero.
A_180 = -2.529 + 3.76 * aL - 0.174 * aT + 0.128 * LB + 1.55 * CL   # = -1.3938340900


def test_wind_load_at_hand_computed_states():
    """dpcosim.environment.wind_load (eq. 33-35) at states whose relative wind falls on a tabulated row,
    against q C A worked out by hand from the regression sums of the module docstring (the decimals,
    to 1e-8 relative, not the expressions above): A_90 = -0.2278108108, B_90 = 0.8159078199, C_90 = 0.00183513514,
    A_120 = -1.2319620161, B_120 = 3.8204035572, C_120 = -0.00315868163, A_180 = -1.3938340900."""
    # heading 30 deg, wind from 150 deg at 8 m/s, ship at rest: from starboard, gamma = +120 deg.
    # q = 0.5 * 1.226 * 64 = 39.232 Pa; X = q (1.2319620161) 1480, Y = q (-3.8204035572) 320,
    # N = q (0.00315868163) 320 * 185
    q = 39.232
    np.testing.assert_allclose(wind(150.0, psi=math.radians(30.0), speed=8.0),
                               [q * 1.2319620161 * 1480, q * -3.8204035572 * 320, q * 0.00315868163 * 320 * 185],
                               rtol=1e-8)
    # heading east (90 deg), wind from north at 6 m/s: from port, gamma = -90 deg; q = 0.5 * 1.226 * 36
    # = 22.068 Pa; X = q (0.2278108108) 1480, Y = q (+0.8159078199) 320, N = q (+0.00183513514) 320 * 185
    q = 22.068
    np.testing.assert_allclose(wind(0.0, psi=math.pi / 2, speed=6.0),
                               [q * 0.2278108108 * 1480, q * 0.8159078199 * 320, q * 0.00183513514 * 320 * 185],
                               rtol=1e-8)
    # still air, ship going astern at 4 m/s: the air comes from astern, gamma = 180 deg;
    # q = 0.5 * 1.226 * 16 = 9.808 Pa, X = q (1.3938340900) 1480 = +20232.67 N (drag against the motion)
    np.testing.assert_allclose(wind(0.0, nu=(-4.0, 0.0, 0.0), speed=0.0), [9.808 * 1.39383409 * 1480, 0.0, 0.0],
                               rtol=1e-8, atol=1e-9)
    assert 9.808 * 1.39383409 * 1480 == pytest.approx(20232.67, abs=0.01)
    # exactly 1 m/s of relative wind is no special case: 1/100 of the 10 m/s load
    np.testing.assert_allclose(wind(90.0, speed=1.0), 0.01 * wind(90.0), rtol=1e-12)
    # no relative wind: a zero load of the right shape
    assert wind(0.0, speed=0.0).shape == (3,)


def test_isherwood_table_loader_reads_the_published_rows():
    """The CSV loader (run at import) called again: 19 rows 0, 10, ..., 180 deg and the figures of
    Isherwood's table (Fossen 2011) typed from the rows used above."""
    for loaded in (env._load_isherwood(), env._load_isherwood(env.DATA)):
        gamma, A, B, C = loaded
        np.testing.assert_array_equal(gamma, np.arange(0.0, 181.0, 10.0))
        assert A.shape == (19, 7) and B.shape == (19, 7) and C.shape == (19, 6)
        np.testing.assert_array_equal(A[0], [2.152, -5.0, 0.243, -0.164, 0.0, 0.0, 0.0])
        np.testing.assert_array_equal(A[9], [0.355, 0.0, 0.0, 0.0, -0.247, 0.0, 0.018])
        np.testing.assert_array_equal(B[9], [0.889, 0.0, 0.138, 0.0, 0.0, -0.66, 0.0])
        np.testing.assert_array_equal(C[9], [0.2627, 0.0, 0.0, 0.0, 0.0, -0.508])
        np.testing.assert_array_equal(A[12], [0.564, 2.54, 0.0, 0.0, -0.748, 0.0, -0.024])
        np.testing.assert_array_equal(B[12], [0.996, 0.0, 0.184, 0.0, -0.212, -0.66, 0.34])
        np.testing.assert_array_equal(C[12], [0.0801, 0.0, -0.0311, 0.0, 0.074, -0.396])
        np.testing.assert_array_equal(A[18], [-2.529, 3.76, -0.174, 0.128, 0.0, 1.55, 0.0])
        np.testing.assert_array_equal(B[[0, 18]], 0.0)
        np.testing.assert_array_equal(C[[0, 18]], 0.0)


def test_isherwood_tables_are_computed_once_per_ship_and_work_without_the_cache():
    from types import SimpleNamespace
    import dataclasses

    p = EnvironmentParams(L=170.0, B=32.0, C=80.0)          # a ship no other test uses
    env._isherwood_tables.cache_clear()
    first = [env.isherwood_coefficients(math.radians(g), p) for g in (20.0, 75.0, -140.0)]
    info = env._isherwood_tables.cache_info()
    assert (info.misses, info.hits) == (1, 2)
    # an unhashable parameter object (no cache possible) gives the same coefficients
    q = SimpleNamespace(**dataclasses.asdict(p))
    with pytest.raises(TypeError):
        hash(q)
    again = [env.isherwood_coefficients(math.radians(g), q) for g in (20.0, 75.0, -140.0)]
    np.testing.assert_array_equal(again, first)
    # and they are the regression of eq. 34 at the 20 deg row, by hand:
    # CX = -(1.818 - 3.97 * 2 A_L / L^2 + 0.211 * 2 A_T / B^2 - 0.143 L / B + 0.033 M)
    cx = -(1.818 - 3.97 * 640 / 170**2 + 0.211 * 2960 / 32**2 - 0.143 * 170 / 32 + 0.033)
    # CY = -(0.176 + 0.71 * 2 A_L / L^2), CN = -(0.1106 + 0.204 * 2 A_L / L^2 - 0.17 * C / L) (from starboard)
    cy = -(0.176 + 0.71 * 640 / 170**2)
    cn = -(0.1106 + 0.204 * 640 / 170**2 - 0.17 * 80 / 170)
    np.testing.assert_allclose(first[0], [cx, cy, cn], rtol=1e-12)


def test_data_file_carries_the_published_figures():
    # The project's own data file must hold the same numbers as the shared CSV.
    import csv
    from pathlib import Path

    # the reference copy of the published table shipped with the tests (tests/data/, the project's
    # seed data), kept apart from the data file the code reads
    shared = Path(__file__).resolve().parent / "data" / "isherwood1972_wind_coefficients.csv"

    def read(path):
        with open(path, newline="") as f:
            rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
        return {float(r["gamma_deg"]): {k: float(v) for k, v in r.items()} for r in rows}

    assert read(shared) == read(env.DATA)


# Isherwood convention of the model: gamma from the bow, positive = wind from starboard.
# CX = -(A sum); beam wind from starboard pushes to port, so CY(+gamma) = -(B sum), CN(+gamma) = -(C sum).
@pytest.mark.parametrize("gamma_deg, expected", [
    (0.0, (-A_0, 0.0, 0.0)),
    (90.0, (-A_90, -B_90, -C_90)),
    (-90.0, (-A_90, B_90, C_90)),
    (120.0, (-A_120, -B_120, -C_120)),
    (180.0, (-A_180, 0.0, 0.0)),
])
def test_isherwood_coefficients_at_tabulated_angles(gamma_deg, expected):
    cx, cy, cn = env.isherwood_coefficients(math.radians(gamma_deg), EnvironmentParams())
    np.testing.assert_allclose([cx, cy, cn], expected, rtol=1e-12, atol=1e-15)


def test_isherwood_interpolates_linearly_between_rows():
    p = EnvironmentParams()
    lo = np.array(env.isherwood_coefficients(math.radians(90.0), p))
    hi = np.array(env.isherwood_coefficients(math.radians(100.0), p))
    mid = np.array(env.isherwood_coefficients(math.radians(93.0), p))
    np.testing.assert_allclose(mid, 0.7 * lo + 0.3 * hi, rtol=1e-12)


def wind(direction_deg, psi=0.0, nu=(0.0, 0.0, 0.0), speed=10.0, **kw):
    p = EnvironmentParams(wind_speed=speed, wind_direction_deg=direction_deg, **kw)
    return env.wind_load(np.array([0.0, 0.0, psi]), np.array(nu, dtype=float), p)


def test_wind_forces_by_hand():
    # q = 0.5 rho_air V^2 = 0.5 * 1.226 * 10^2 = 61.3 Pa
    # Head wind (from north, heading north): X = q CX A_T = 61.3 * (-1.7526077) * 1480 = -159003.58 N
    np.testing.assert_allclose(wind(0.0), [61.3 * -A_0 * 1480, 0.0, 0.0], rtol=1e-9, atol=1e-6)
    assert 61.3 * -A_0 * 1480 == pytest.approx(-159003.58, abs=0.01)
    # Beam wind from starboard (from east, heading north): X = 61.3 * 0.2278108 * 1480 = 20667.91 N,
    # Y = 61.3 * (-0.8159078) * 320 = -16004.85 N, N = 61.3 * (-0.0018351) * 320 * 185 = -6659.63 N m
    np.testing.assert_allclose(wind(90.0), [20667.908, -16004.8478, -6659.632], rtol=1e-6)
    # Following wind: X = 61.3 * 1.3938341 * 1480 = 126454.20 N
    np.testing.assert_allclose(wind(180.0), [126454.204, 0.0, 0.0], rtol=1e-7, atol=1e-6)


def test_head_wind_pushes_astern():
    X, Y, N = wind(0.0)
    assert X < 0 and Y == pytest.approx(0.0, abs=1e-6) and N == pytest.approx(0.0, abs=1e-6)
    # the same with the ship heading east and the wind from east
    X, Y, N = wind(90.0, psi=math.pi / 2)
    assert X < 0 and abs(Y) < 1e-6 * abs(X)


def test_beam_wind_pushes_to_the_lee_side():
    # heading north: wind from east = from starboard -> pushed to port (Y < 0)
    assert wind(90.0)[1] < 0
    # wind from west = from port -> pushed to starboard (Y > 0)
    assert wind(270.0)[1] > 0
    # heading east, wind from north = from port -> Y > 0 (south); from south = from starboard -> Y < 0
    assert wind(0.0, psi=math.pi / 2)[1] > 0
    assert wind(180.0, psi=math.pi / 2)[1] < 0
    # any heading and wind direction: a wind from starboard (sin(gamma) > 0) pushes to port (Y < 0)
    # and a wind from port to starboard, for relative angles away from head and following winds
    for beta in range(0, 360, 15):
        for psi in (0.0, 1.0, -2.0):
            gamma = math.radians(beta) - psi
            if abs(math.sin(gamma)) > math.sin(math.radians(20.0)):
                Y = wind(float(beta), psi=psi)[1]
                assert Y * math.sin(gamma) < 0, (beta, psi, Y)


def test_yaw_moment_sign_follows_centroid_position():
    # Beam wind from starboard on a ship whose lateral area centroid is well forward (C = 60 m) turns
    # the bow to port (N < 0); with the centroid well aft (C = 130 m) the stern goes to port (N > 0).
    # C90 sum: 0.2627 - 0.508 * 60/185 = +0.0979 ; 0.2627 - 0.508 * 130/185 = -0.0943
    assert wind(90.0, C=60.0)[2] < 0
    assert wind(90.0, C=130.0)[2] > 0


@pytest.mark.parametrize("gamma", [5.0, 30.0, 45.0, 77.0, 90.0, 120.0, 135.0, 170.0])
def test_wind_parity_in_relative_angle(gamma):
    # X even, Y and N odd in the relative wind angle (heading north: wind from +gamma vs -gamma)
    a = wind(gamma)
    b = wind(-gamma)
    assert a[0] == pytest.approx(b[0], rel=1e-9)
    assert a[1] == pytest.approx(-b[1], rel=1e-9)
    assert a[2] == pytest.approx(-b[2], rel=1e-9, abs=1e-9)
    assert abs(a[1]) > 0


@pytest.mark.parametrize("gamma", [0.0, 40.0, 90.0, 150.0])
def test_wind_scales_with_V_squared(gamma):
    np.testing.assert_allclose(wind(gamma, speed=20.0), 4.0 * wind(gamma, speed=10.0), rtol=1e-12,
                               atol=1e-9)


def test_wind_relative_to_moving_ship():
    # moving ahead at 5 m/s into still air is a 5 m/s head wind
    np.testing.assert_allclose(wind(0.0, nu=(5.0, 0.0, 0.0), speed=0.0), wind(0.0, speed=5.0),
                               rtol=1e-12, atol=1e-9)
    # moving ahead at 10 m/s with a 10 m/s following wind: no relative wind at all
    np.testing.assert_allclose(wind(180.0, nu=(10.0, 0.0, 0.0), speed=10.0), 0.0, atol=1e-9)
    # sway to starboard into still air = wind from starboard -> pushed to port
    assert wind(0.0, nu=(0.0, 3.0, 0.0), speed=0.0)[1] < 0
    # no wind, no motion: nothing
    np.testing.assert_array_equal(wind(0.0, speed=0.0), 0.0)


# ---- waves, eq. 36-37 ---------------------------------------------------------------------------
def test_wave_drift_polynomials_by_hand():
    # lambda/L = 0.5: CX = 0.05 - 0.1 + 0.1875 - 0.06375 = 0.07375
    #                 CY = 0.46 + 3.415 - 3.9125 + 1.055 = 1.0175
    #                 CN = -0.11 + 0.34 - 0.1975 + 0.02625 = 0.05875
    np.testing.assert_allclose(env.wave_drift_coefficients(92.5, 185.0), [0.07375, 1.0175, 0.05875],
                               rtol=1e-12)
    # lambda/L = 1: CX = 0.05 - 0.2 + 0.75 - 0.51 = 0.09 ; CY = 0.46 + 6.83 - 15.65 + 8.44 = 0.08 ;
    #               CN = -0.11 + 0.68 - 0.79 + 0.21 = -0.01
    np.testing.assert_allclose(env.wave_drift_coefficients(185.0, 185.0), [0.09, 0.08, -0.01],
                               rtol=1e-12)


def waves(direction_deg, psi=0.0, **kw):
    p = EnvironmentParams(wave_direction_deg=direction_deg, **kw)
    return env.wave_load(np.array([0.0, 0.0, psi]), p)


def test_wave_drift_forces_by_hand():
    # q = 0.5 rho L a^2 = 0.5 * 1024 * 185 * 1^2 = 94720 N/m ; lambda/L = 0.5
    # head seas: X = -94720 * 0.07375 = -6985.6 N
    np.testing.assert_allclose(waves(0.0, wave_length=92.5), [-6985.6, 0.0, 0.0], rtol=1e-12, atol=1e-9)
    # beam seas from starboard: Y = -94720 * 1.0175 = -96377.6 N ; N = -94720 * 0.05875 = -5564.8 N m
    np.testing.assert_allclose(waves(90.0, wave_length=92.5), [0.0, -96377.6, -5564.8], rtol=1e-12,
                               atol=1e-9)
    # amplitude enters squared: a = 2 m -> 4 x
    np.testing.assert_allclose(waves(0.0, wave_length=92.5, wave_amplitude=2.0), [-4 * 6985.6, 0, 0],
                               rtol=1e-12, atol=1e-9)


def test_wave_drift_acts_along_propagation_direction():
    # default lambda = 100 m: CX, CY > 0, so the earth-frame drift force has a positive component
    # along the direction the waves travel to, for every wave direction and heading.
    for beta in range(0, 360, 10):
        for psi in (0.0, 0.5, -2.5):
            X, Y, _ = waves(float(beta), psi=psi)
            c, s = math.cos(psi), math.sin(psi)
            F = np.array([c * X - s * Y, s * X + c * Y])
            to = -np.array([math.cos(math.radians(beta)), math.sin(math.radians(beta))])
            assert F @ to > 0
    # following seas push ahead, head seas astern
    assert waves(180.0)[0] > 0 and waves(0.0)[0] < 0


# ---- current, eq. 40 ----------------------------------------------------------------------------
def test_current_default_speed_is_paper():
    assert EnvironmentParams().current_speed == 0.5


def current(direction_deg, psi=0.0, **kw):
    p = EnvironmentParams(current_direction_deg=direction_deg, **kw)
    return env.current_load(np.array([0.0, 0.0, psi]), p)


def test_current_loads_by_hand():
    # q = 0.5 rho Vc^2 = 0.5 * 1024 * 0.25 = 128 Pa ; A_T = B * draft = 39.2 * 11 = 431.2 m^2,
    # A_S = L * draft = 185 * 11 = 2035 m^2
    # head current:  X = -128 * 431.2 * 0.6 = -33116.16 N
    np.testing.assert_allclose(current(0.0), [-33116.16, 0.0, 0.0], rtol=1e-12, atol=1e-9)
    # beam current from starboard: Y = -128 * 2035 * 0.8 = -208384 N
    np.testing.assert_allclose(current(90.0), [0.0, -208384.0, 0.0], rtol=1e-12, atol=1e-9)
    # 45 deg: N = -128 * 431.2 * 185 * 0.05 * sin 90 deg = -510540.8 N m
    assert current(45.0)[2] == pytest.approx(-510540.8, rel=1e-12)
    # default direction 60 deg, heading north: X = -33116.16 cos 60 = -16558.08,
    # Y = -208384 sin 60 = -180465.84, N = -510540.8 sin 120 = -442141.30
    p = EnvironmentParams()
    np.testing.assert_allclose(env.current_load(np.zeros(3), p), [-16558.08, -180465.8377, -442141.3025],
                               rtol=1e-9)
    # Vc enters squared
    np.testing.assert_allclose(current(0.0, current_speed=1.0), [-4 * 33116.16, 0, 0], rtol=1e-12,
                               atol=1e-9)


def test_svd_is_sum_of_wind_wave_current():
    p = EnvironmentParams()
    eta, nu = np.array([1.0, 2.0, 0.3]), np.array([0.2, -0.1, 0.01])
    total = env.wind_load(eta, nu, p) + env.wave_load(eta, p) + env.current_load(eta, p)
    np.testing.assert_allclose(env.svd_load(eta, nu, p), total, rtol=1e-15)
    np.testing.assert_allclose(env.load("svd", 12.3, eta, nu, p), total, rtol=1e-15)


# ---- SF, none, errors ---------------------------------------------------------------------------
@pytest.mark.parametrize("t", [0.0, 0.1, 1.0, 2.7, 33.3, 600.0, 1234.5678])
def test_sf_is_eq_46_exactly(t):
    expected = [1e6 * math.sin(1.5 * t), 1e6 * math.cos(1.5 * t), 1e6 * math.sin(1.5 * t)]
    np.testing.assert_array_equal(env.sf_load(t), expected)
    # state does not matter
    np.testing.assert_array_equal(env.load("sf", t, np.array([5.0, 6.0, 1.0]), np.ones(3),
                                           EnvironmentParams()), expected)


def test_none_is_zero():
    np.testing.assert_array_equal(env.load("none", 3.0, np.array([5.0, 6.0, 1.0]), np.ones(3),
                                           EnvironmentParams()), np.zeros(3))


@pytest.mark.parametrize("name", ["SVD", "wind", "", "sinus"])
def test_unknown_disturbance_raises(name):
    with pytest.raises(ValueError, match=rf"^disturbance must be one of \('svd', 'sf', 'none'\), got {name!r}$"):
        env.load(name, 0.0, np.zeros(3), np.zeros(3), EnvironmentParams())


def test_relative_angle_convention():
    # wind from east, heading north: from starboard, +90 deg ; heading east: from ahead
    assert env.relative_angle(90.0, 0.0) == pytest.approx(math.pi / 2)
    assert env.relative_angle(90.0, math.pi / 2) == pytest.approx(0.0, abs=1e-15)
    assert env.relative_angle(0.0, math.pi / 2) == pytest.approx(-math.pi / 2)
    assert env.relative_angle(180.0, 0.0) == pytest.approx(math.pi)


# ---- sea states (issue 13): DNV-ST-0111 Table 2-1, the regular wave of (Hs, Tp), eq. 36's form ----------
# The standard's table typed in by hand (BF: wind [m/s], Hs [m], Tp [s], current [m/s]).
DNV_TABLE = {1: (1.5, 0.1, 3.5, 0.25), 2: (3.4, 0.4, 4.5, 0.50), 3: (5.4, 0.8, 5.5, 0.75),
             4: (7.9, 1.3, 6.5, 0.75), 5: (10.7, 2.1, 7.5, 0.75), 6: (13.8, 3.1, 8.5, 0.75),
             7: (17.1, 4.2, 9.0, 0.75), 8: (20.7, 5.7, 10.0, 0.75), 9: (24.4, 7.4, 10.5, 0.75),
             10: (28.4, 9.5, 11.5, 0.75), 11: (32.6, 12.1, 12.0, 0.75)}


def test_beaufort_table_carries_the_published_figures():
    from pathlib import Path
    import csv

    for n, row in DNV_TABLE.items():
        s = env.beaufort_sea_state(n)
        assert (s.wind_speed, s.hs, s.tp, s.current_speed) == row
    # the reference copy of DNV-ST-0111 Table 2-1 shipped with the tests (tests/data/)
    path = Path(__file__).resolve().parent / "data" / "dnv_st0111_beaufort.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert {int(r["beaufort"]): tuple(float(r[k]) for k in ("wind_speed_m_s", "hs_m", "tp_s", "current_m_s"))
            for r in rows} == DNV_TABLE


@pytest.mark.parametrize("bad", [0, 12, 5.5, -1])
def test_beaufort_number_outside_the_table_is_refused(bad):
    with pytest.raises(ValueError, match=rf"^Beaufort number must be an integer in 1-11 \(DNV-ST-0111 Table 2-1\), "
                                         rf"got {bad!r}$"):
        env.beaufort_sea_state(bad)


def test_beaufort_table_loader():
    """The CSV loader (run at import) called again, against the table typed above."""
    for table in (env._load_beaufort(), env._load_beaufort(env.BEAUFORT_DATA)):
        assert table == {n: env.SeaState(*row) for n, row in DNV_TABLE.items()}
        assert all(type(s.wind_speed) is float and type(s.current_speed) is float for s in table.values())
    assert env.BEAUFORT_NUMBERS == tuple(range(1, 12))


def test_sea_state_along_the_table():
    for n, (v, hs, tp, vc) in DNV_TABLE.items():
        s = env.sea_state_at_wind(v)
        assert (s.hs, s.tp, s.current_speed) == pytest.approx((hs, tp, vc), abs=1e-12)
    # halfway between BF 7 (17.1 m/s) and BF 8 (20.7 m/s): the mean of the two rows
    s = env.sea_state_at_wind(18.9)
    assert s.wind_speed == 18.9
    assert (s.hs, s.tp, s.current_speed) == pytest.approx((4.95, 9.5, 0.75), abs=1e-12)
    # halfway between BF 1 (1.5 m/s) and BF 2 (3.4 m/s): the mean of the two rows
    s = env.sea_state_at_wind(2.45)
    assert (s.wind_speed, s.hs, s.tp, s.current_speed) == pytest.approx((2.45, 0.25, 4.0, 0.375), abs=1e-12)
    # below BF 1: Hs and current fall linearly to calm, Tp stays BF 1's
    s = env.sea_state_at_wind(0.75)
    assert (s.hs, s.tp, s.current_speed) == pytest.approx((0.05, 3.5, 0.125), abs=1e-12)
    assert env.sea_state_at_wind(0.0) == env.SeaState(0.0, 0.0, 3.5, 0.0)
    for bad in (-0.1, 32.7, math.nan):
        with pytest.raises(ValueError, match=rf"^wind speed must be in \[0, 32.6\] m/s \(DNV-ST-0111 Table 2-1, "
                                             rf"BF 0-11\), got {bad!r}$"):
            env.sea_state_at_wind(bad)


def test_regular_wave_of_equal_energy_and_deep_water_length():
    a, lam = env.regular_wave(4.0, 10.0)
    # energy per unit area: rho g a^2 / 2 (regular) = rho g Hs^2 / 16 (irregular, Hs = 4 sqrt(m0))
    assert a * a / 2 == pytest.approx(4.0**2 / 16, rel=1e-14)
    assert lam == pytest.approx(9.81 * 100 / (2 * math.pi), rel=1e-14) and lam == pytest.approx(156.131, abs=1e-3)
    a_h, lam_h = env.regular_wave(4.0, 10.0, rule="height")
    assert (a_h, lam_h) == (2.0, lam)
    with pytest.raises(ValueError, match="rule"):
        env.regular_wave(4.0, 10.0, rule="crest")
    # calm and small seas are valid (a = 0 m, lambda = 0 m are the limits), negative ones are not
    assert env.regular_wave(0.0, 5.0) == (0.0, pytest.approx(9.81 * 25 / (2 * math.pi), rel=1e-14))
    assert env.regular_wave(2.0, 0.0) == (pytest.approx(2.0 / (2 * math.sqrt(2)), rel=1e-14), 0.0)
    assert env.regular_wave(0.5, 0.5, rule="height") == (0.25, pytest.approx(9.81 * 0.25 / (2 * math.pi), rel=1e-14))
    for hs, tp in ((-0.1, 5.0), (1.0, -2.0), (math.nan, 5.0)):
        with pytest.raises(ValueError, match=rf"^Hs and Tp must be >= 0, got hs={hs!r}, tp={tp!r}$"):
            env.regular_wave(hs, tp)


def test_eq36_dimensional_form_is_g_times_the_print_and_N_carries_L():
    eta = np.array([0.0, 0.0, 0.3])
    printed = env.wave_load(eta, EnvironmentParams(wave_direction_deg=70.0))
    dim = env.wave_load(eta, EnvironmentParams(wave_direction_deg=70.0, wave_drift_g=1.0))
    np.testing.assert_allclose(dim[:2], 9.81 * printed[:2], rtol=1e-14)
    np.testing.assert_allclose(dim[2], 9.81 * 185.0 * printed[2], rtol=1e-14)
    # by hand, beam sea from starboard (chi = -90 deg: waves travel to port), a = 1 m, lambda = 100 m:
    # Y = -1/2 rho g L a^2 C_Y(100/185); C_Y from eq. 37
    k = 100 / 185
    cy = 0.46 + 6.83 * k - 15.65 * k**2 + 8.44 * k**3
    y = env.wave_load(np.zeros(3), EnvironmentParams(wave_direction_deg=90.0, wave_drift_g=1.0))[1]
    assert y == pytest.approx(-0.5 * 1024 * 9.81 * 185 * 1.0 * cy, rel=1e-12)


def test_defaults_keep_the_printed_eq36():
    assert EnvironmentParams().wave_drift_g == 0.0
    p = EnvironmentParams()
    assert env.resolve_sea_state(p) is p


def test_resolve_sea_state():
    p = EnvironmentParams()
    q = env.resolve_sea_state(p, beaufort=8, direction_deg=135.0)
    a, lam = 5.7 / (2 * math.sqrt(2)), 9.81 * 10.0**2 / (2 * math.pi)
    assert (q.wind_speed, q.current_speed) == (20.7, 0.75)
    assert (q.wave_amplitude, q.wave_length) == pytest.approx((a, lam), rel=1e-14)
    assert q.wind_direction_deg == q.wave_direction_deg == q.current_direction_deg == 135.0
    assert (q.A_L, q.L, q.wave_drift_g) == (p.A_L, p.L, p.wave_drift_g)
    # the Beaufort sea with the "height" rule: a = Hs / 2
    q = env.resolve_sea_state(p, beaufort=8, rule="height")
    assert (q.wave_amplitude, q.wind_direction_deg) == (5.7 / 2, p.wind_direction_deg)
    # small seas are valid
    small = env.resolve_sea_state(p, hs=0.5, tp=0.8)
    assert (small.wave_amplitude, small.wave_length) == pytest.approx(
        (0.5 / (2 * math.sqrt(2)), 9.81 * 0.64 / (2 * math.pi)), rel=1e-14)
    r = env.resolve_sea_state(p, hs=3.0, tp=8.0, rule="height")
    assert (r.wave_amplitude, r.wave_length) == pytest.approx((1.5, 9.81 * 64 / (2 * math.pi)), rel=1e-14)
    assert (r.wind_speed, r.wind_direction_deg, r.current_direction_deg) == (p.wind_speed, 30.0, 60.0)
    for kwargs, msg in (({"beaufort": 3, "hs": 1.0, "tp": 5.0}, "not both"), ({"beaufort": 3, "hs": 1.0}, "not both"),
                        ({"beaufort": 3, "tp": 5.0}, "not both"), ({"hs": 1.0}, "tp > 0"), ({"hs": -1.0, "tp": 5.0}, "tp > 0"),
                        ({"tp": 5.0}, "without hs"), ({"rule": "x"}, "rule"), ({"direction_deg": math.inf}, "finite")):
        with pytest.raises(ValueError, match=msg):
            env.resolve_sea_state(p, **kwargs)


def test_with_sea_state_sets_a_collinear_environment():
    # BF 6 of DNV-ST-0111: 13.8 m/s, Hs 3.1 m, Tp 8.5 s, 0.75 m/s; all from 200 deg
    p = EnvironmentParams(wave_drift_g=1.0, L=170.0)
    q = env.with_sea_state(p, env.SeaState(13.8, 3.1, 8.5, 0.75), 200.0)
    assert (q.wind_speed, q.current_speed) == (13.8, 0.75)
    assert q.wind_direction_deg == q.wave_direction_deg == q.current_direction_deg == 200.0
    assert (q.wave_amplitude, q.wave_length) == pytest.approx((3.1 / (2 * math.sqrt(2)), 9.81 * 8.5**2 / (2 * math.pi)),
                                                              rel=1e-14)
    # ship data and the eq. 36 form are kept; every other field as well
    assert (q.L, q.B, q.A_L, q.draft, q.wave_drift_g, q.current_cx) == (170.0, 39.2, 320.0, 11.0, 1.0, 0.6)
    # the "height" rule: a = Hs / 2
    h = env.with_sea_state(p, env.SeaState(13.8, 3.1, 8.5, 0.75), 200.0, rule="height")
    assert (h.wave_amplitude, h.wave_length) == (1.55, q.wave_length)
    with pytest.raises(ValueError, match="rule"):
        env.with_sea_state(p, env.SeaState(13.8, 3.1, 8.5, 0.75), 200.0, rule="x")


def test_environment_fmu_sea_state_inputs_equal_pure_model(slave):
    """Through FMI: a Beaufort number, a collinear direction and the dimensional eq. 36 give the loads
    of dpcosim at every communication point; (hs, tp) likewise."""
    states = [np.array([1.0, -2.0, psi, 0.1, -0.05, 0.001]) for psi in np.radians([0.0, 40.0, -100.0, 170.0])]
    cases = [({"beaufort": 6, "collinear": 1, "direction_deg": 120.0, "wave_drift_g": 1.0},
              env.resolve_sea_state(EnvironmentParams(wave_drift_g=1.0), beaufort=6, direction_deg=120.0)),
             ({"hs": 2.5, "tp": 8.0, "wave_amplitude_rule": "height"},
              env.resolve_sea_state(EnvironmentParams(), hs=2.5, tp=8.0, rule="height"))]
    names = ("x", "y", "psi", "u", "v", "r")
    for start, p in cases:
        s = slave("environment", dict(start, disturbance="svd"))
        for k, x in enumerate(states):
            s.set(**dict(zip(names, x)))
            np.testing.assert_allclose(s.get("tau_env_x", "tau_env_y", "tau_env_n"),
                                       env.svd_load(x[:3], x[3:], p), rtol=1e-12, atol=1e-9)
            s.step(0.1 * k, 0.1)


def test_environment_fmu_refuses_beaufort_and_hs_together(slave):
    with pytest.raises(Exception):
        slave("environment", {"beaufort": 4, "hs": 1.0, "tp": 5.0})


def test_wind_load_at_an_instantaneous_speed_is_the_load_of_that_constant_wind():
    """issue 22: a gusting wind reuses eq. 33-35 with the instantaneous speed (dpcosim.waves); it is the
    load of a constant wind of that speed, bit for bit, and the default (None) is p.wind_speed."""
    import dataclasses
    p = EnvironmentParams(wind_direction_deg=70.0)
    eta, nu = np.array([1.0, 2.0, 0.3]), np.array([0.5, -0.2, 0.01])
    for U in (0.0, 7.3, 23.9):
        np.testing.assert_array_equal(env.wind_load(eta, nu, p, wind_speed=U),
                                      env.wind_load(eta, nu, dataclasses.replace(p, wind_speed=U)))
    np.testing.assert_array_equal(env.wind_load(eta, nu, p), env.wind_load(eta, nu, p, wind_speed=10.0))
    # V^2: at rest, twice the speed is four times the load
    rest = np.zeros(3)
    np.testing.assert_allclose(env.wind_load(eta, rest, p, wind_speed=20.0),
                               4 * env.wind_load(eta, rest, p, wind_speed=10.0), rtol=1e-12)
