"""dpcosim.fuzzy: the Gaussian fuzzy basis of eq. 19-24 against numbers computed by hand.

Oracles: memberships and basis values at states where every scaled input sits on a centre or
midway between two (exp(-k^2), exp(-(k/2)^2) in closed form), ratios of memberships that only the
Gaussian width of eq. 21 fixes, the section 4 domains typed again (tests/bcfaa_typed.py), and the
basis written as a chain of np.kron of the typed memberships. The width is docs/notes.md's reading
(width = spacing of the centres = 1.5): a wider or narrower Gaussian changes every number below.
"""

import math

import numpy as np
import pytest

from bcfaa_typed import CENTRES, DOMAIN, WIDTH, backstepping_typed, memberships_typed, xi_typed
from dpcosim import bcfaa
from dpcosim.bcfaa import BCFAAParams
from dpcosim.fuzzy import FuzzyBasis

E = math.e

# normalised memberships of one input at s = 0 (x = 0): exp(-k^2), k = -2..2, over their sum
# 1 + 2/e + 2/e^4 = 1.772390160120353 (computed by hand)
ROW_AT_CENTRE = np.array([0.010333864010783306, 0.20756120714778833, 0.5642098576828567,
                          0.20756120714778833, 0.010333864010783306])


@pytest.fixture(scope="module")
def basis():
    return FuzzyBasis()


def test_paper_universe_centres_width_and_domains(basis):
    # section 4: position +-30 m, heading +-pi/2, speed +-10 m/s, yaw rate +-1 rad/s onto [-3, 3]
    assert basis.n_sets == 5
    assert basis.size == 15625 == 5 ** 6
    np.testing.assert_array_equal(basis.domain, DOMAIN)
    np.testing.assert_allclose(basis.centres, CENTRES, rtol=0, atol=1e-15)
    assert basis.width == pytest.approx(WIDTH, rel=1e-15)
    assert FuzzyBasis(n_sets=3).size == 729
    assert FuzzyBasis(n_sets=4).size == 4096


def test_scaling_maps_domains_onto_universe_and_saturates(basis):
    edge = np.array(DOMAIN)
    np.testing.assert_allclose(basis.scaled(edge), 3.0, rtol=1e-15)
    np.testing.assert_allclose(basis.scaled(-edge), -3.0, rtol=1e-15)
    np.testing.assert_allclose(basis.scaled(0.5 * edge), 1.5, rtol=1e-15)
    np.testing.assert_allclose(basis.scaled([7.5, -12.0, math.pi / 6, 2.0, -4.0, 0.1]),
                               [0.75, -1.2, 1.0, 0.6, -1.2, 0.3], rtol=1e-14)
    np.testing.assert_array_equal(basis.scaled(10 * edge), 3.0)       # saturated, not extrapolated
    np.testing.assert_array_equal(basis.scaled(-10 * edge), -3.0)
    np.testing.assert_array_equal(basis.scaled(1.0001 * edge), 3.0)


def test_memberships_at_the_origin_by_hand(basis):
    m = basis.memberships(np.zeros(6))
    assert m.shape == (6, 5)
    np.testing.assert_allclose(m, np.tile(ROW_AT_CENTRE, (6, 1)), rtol=1e-13)
    xi = basis.xi(np.zeros(6))
    # the middle rule fires with (1/S)^6, the corner rule with (e^-4 / S)^6
    assert xi[(15625 - 1) // 2] == pytest.approx(0.5642098576828567 ** 6, rel=1e-12)
    assert xi[0] == pytest.approx(0.010333864010783306 ** 6, rel=1e-12)
    assert xi[-1] == pytest.approx(0.010333864010783306 ** 6, rel=1e-12)


def test_membership_ratios_fixed_by_the_width(basis):
    # At a centre (s = 1.5: u = 5 m/s) the neighbours are down by exp(-(1.5/b)^2) = 1/e, the next
    # by exp(-(3/b)^2) = e^-4; midway (s = 0.75: x = 7.5 m) the two nearest sets cross and the one
    # beyond is e^2 below them: exp(-(0.75/b)^2) / exp(-(2.25/b)^2) = e^(2.25 - 0.25).
    x = np.array([7.5, 0.0, 0.0, 5.0, -5.0, 0.0])
    m = basis.memberships(x)
    assert m[0, 2] == pytest.approx(m[0, 3], rel=1e-12)
    assert m[0, 2] / m[0, 1] == pytest.approx(E ** 2, rel=1e-12)
    assert m[0, 3] / m[0, 4] == pytest.approx(E ** 2, rel=1e-12)
    assert m[3, 3] / m[3, 2] == pytest.approx(E, rel=1e-12)
    assert m[3, 3] / m[3, 4] == pytest.approx(E, rel=1e-12)
    assert m[3, 3] / m[3, 1] == pytest.approx(E ** 4, rel=1e-12)
    assert m[3, 3] / m[3, 0] == pytest.approx(E ** 9, rel=1e-12)
    np.testing.assert_allclose(m[4], m[3][::-1], rtol=1e-14)     # s = -1.5 mirrors s = 1.5
    np.testing.assert_allclose(m.sum(axis=1), 1.0, rtol=1e-15)


def test_saturated_input_keeps_the_outer_set_active(basis):
    # beyond the domain the input sits at s = 3: memberships exp(-(3 - a)^2 / 1.5^2) = e^-16, e^-9,
    # e^-4, e^-1, 1 over their sum
    raw = np.array([E ** -16, E ** -9, E ** -4, E ** -1, 1.0])
    m = basis.memberships(np.array([100.0, -100.0, 3.0, 50.0, -50.0, 5.0]))
    np.testing.assert_allclose(m[0], raw / raw.sum(), rtol=1e-13)
    np.testing.assert_allclose(m[1], raw[::-1] / raw.sum(), rtol=1e-13)
    np.testing.assert_allclose(m[2], raw / raw.sum(), rtol=1e-13)     # 3 rad > pi/2


@pytest.mark.parametrize("x", [
    np.array([7.5, -15.0, 0.2, 5.0, -1.0, 0.05]),
    np.array([-29.0, 31.0, -1.6, -9.5, 11.0, -0.99]),
    np.array([0.3, 0.0, -0.01, 0.02, 0.0, 0.0]),
])
def test_basis_equals_kron_of_typed_memberships(basis, x):
    np.testing.assert_allclose(basis.memberships(x), memberships_typed(x), rtol=1e-13)
    np.testing.assert_allclose(basis.xi(x), xi_typed(x), rtol=1e-12, atol=1e-300)
    b4 = FuzzyBasis(n_sets=4)      # centres -3, -1, 1, 3, width 2
    np.testing.assert_allclose(b4.xi(x), xi_typed(x, n_sets=4), rtol=1e-12, atol=1e-300)


def test_one_adaptation_step_moves_the_fuzzy_thrust_by_gamma_xi_squared():
    # eq. 30 then eq. 27: after one Euler step from theta = 0 the fuzzy thrust of channel j is
    # xi^T theta_j = -h gamma_j |xi|^2 z2_j, and |xi|^2 = prod_inputs (sum_k m_k^2) (the basis is
    # separable). At x = 15 m, y = -15 m (s = +-1.5), all else 0, every row is a shifted
    # exp(-d^2) / sum: sum_k m_k^2 is by hand
    #   at s = 0:    (1 + 2e^-2 + 2e^-8) / (1 + 2e^-1 + 2e^-4)^2
    #   at s = 1.5:  (1 + 2e^-2 + e^-8 + e^-18) / (1 + 2e^-1 + e^-4 + e^-9)^2
    eta, nu = np.array([15.0, -15.0, 0.0]), np.zeros(3)
    at_centre = (1 + 2 * E ** -2 + 2 * E ** -8) / (1 + 2 * E ** -1 + 2 * E ** -4) ** 2
    off_centre = (1 + 2 * E ** -2 + E ** -8 + E ** -18) / (1 + 2 * E ** -1 + E ** -4 + E ** -9) ** 2
    xi_sq = off_centre ** 2 * at_centre ** 4
    gamma = np.array([1e9, 2e9, 1e11])
    p = BCFAAParams(gamma=gamma)
    z2 = backstepping_typed(eta, nu, np.zeros(3))[3]
    np.testing.assert_allclose(z2, [1.5, -3.0, 0.0], atol=1e-15)      # -alpha1 = K1 z1
    h = 0.1
    theta = bcfaa.initial_theta(p) + h * bcfaa.theta_dot(eta, nu, p)
    moved = bcfaa.control(eta, nu, theta, np.zeros(3), p) - bcfaa.control(eta, nu, 0 * theta, np.zeros(3), p)
    np.testing.assert_allclose(moved, -h * gamma * xi_sq * z2, rtol=1e-10, atol=1e-6)
    assert abs(moved[0]) > 1e5                                         # N: a real move


def test_rejects_too_few_sets_naming_the_value():
    with pytest.raises(ValueError, match=r"n_sets must be >= 2, got 1"):
        FuzzyBasis(n_sets=1)
    with pytest.raises(ValueError, match=r"n_sets must be >= 2, got 0"):
        FuzzyBasis(n_sets=0)
    assert FuzzyBasis(n_sets=2).size == 64                            # 2 is allowed
