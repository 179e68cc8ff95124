"""The BCFAA law and its fuzzy basis typed again from the paper, for the tests (not imported from
dpcosim): eq. 7-8 and 14 (backstepping), eq. 19-24 (Gaussian fuzzy basis), eq. 27 (the law with the
fuzzy term) and eq. 30 (the adaptive law).

The fuzzy sets follow section 4 and the interpretation recorded in docs/notes.md: the raw state
x = [x, y, psi, u, v, r] (eq. 19) scaled from the domains of section 4 onto the universe [-3, 3]
and saturated there; five Gaussian sets per input with centres -3, -1.5, 0, 1.5, 3 and width 1.5
(the spacing). These numbers are typed here by hand, not read from dpcosim.fuzzy.
"""

import math

import numpy as np

from conftest import PAPER, R_typed

# section 4: half-widths of the domains of position [m], heading [rad], speed [m/s], yaw rate [rad/s]
DOMAIN = (30.0, 30.0, math.pi / 2, 10.0, 10.0, 1.0)
UNIVERSE = 3.0                                  # "the quantification for unification ... [-3, 3]"
CENTRES = (-3.0, -1.5, 0.0, 1.5, 3.0)           # a_i of eq. 21 (docs/notes.md)
WIDTH = 1.5                                     # b_i of eq. 21 (docs/notes.md: the spacing)


def wrap(a):
    """(-pi, pi], typed again."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


def centres_and_width(n_sets):
    """n equally spaced centres on [-3, 3] and width = spacing; the paper's five typed above."""
    if n_sets == 5:
        return CENTRES, WIDTH
    return tuple(-3.0 + 6.0 * k / (n_sets - 1) for k in range(n_sets)), 6.0 / (n_sets - 1)


def scaled_typed(x):
    """Each input mapped from its domain onto [-3, 3], saturated at the edges."""
    return [max(-UNIVERSE, min(UNIVERSE, x[j] * UNIVERSE / DOMAIN[j])) for j in range(6)]


def memberships_typed(x, n_sets=5):
    """Normalised Gaussian memberships mu(s) = exp(-((s - a) / b)^2) (eq. 21), shape (6, n_sets)."""
    centres, width = centres_and_width(n_sets)
    out = []
    for s in scaled_typed(x):
        mu = [math.exp(-(((s - a) / width) ** 2)) for a in centres]
        total = sum(mu)
        out.append([m / total for m in mu])
    return np.array(out)


def xi_typed(x, n_sets=5):
    """Eq. 24 on the full grid of rules, rule index = the first input's set most significant: the
    product of normalised memberships over inputs, as a chain of Kronecker products (np.kron)."""
    m = memberships_typed(x, n_sets)
    out = np.ones(1)
    for row in m:
        out = np.kron(out, row)
    return out


def backstepping_typed(eta, nu, tau_ff, K1=PAPER.K1, K2=PAPER.K2, eta_d=np.zeros(3)):
    """Eq. 7, 8 and 14 with Delta = 0 and eta_d_dot = 0, typed from the paper.

    Returns tau, z1, alpha1, z2, alpha1_dot.
    """
    psi, r = eta[2], nu[2]
    z1 = np.array([eta[0] - eta_d[0], eta[1] - eta_d[1], wrap(eta[2] - eta_d[2])])
    R = R_typed(psi)
    alpha1 = R.T @ (-K1 * z1)                                   # eq. 8
    z2 = nu - alpha1                                            # eq. 7
    c, s = math.cos(psi), math.sin(psi)
    RT_dot = r * np.array([[-s, c, 0.0], [-c, -s, 0.0], [0.0, 0.0, 0.0]])   # d/dt R(psi)^T
    alpha1_dot = RT_dot @ (-K1 * z1) + R.T @ (-K1 * (R @ nu))   # z1_dot = eta_dot = R nu
    tau = PAPER.M @ alpha1_dot + PAPER.D @ nu - R.T @ z1 - K2 * z2 - tau_ff   # eq. 14, R^T b -> tau_ff
    return tau, z1, alpha1, z2, alpha1_dot


def bcfaa_typed(eta, nu, theta, tau_ff, gamma, n_sets=5, **gains):
    """Eq. 27 (eq. 14 plus the fuzzy term xi(x)^T theta) and eq. 30 (theta_dot = -Gamma xi z2^T).

    Returns tau (3,) and theta_dot (N, 3).
    """
    tau0, _, _, z2, _ = backstepping_typed(eta, nu, tau_ff, **gains)
    xi = xi_typed(np.concatenate((eta, nu)), n_sets)
    tau = tau0 + theta.T @ xi                                   # eq. 27 (eq. 21/25: f_hat = theta^T xi)
    theta_dot = -np.outer(xi, np.asarray(gamma) * z2)            # eq. 30, Gamma_j = gamma_j I
    return tau, theta_dot
