"""Backstepping control with fuzzy approximation (BCFAA), eq. 7-30, read as in SPEC section 4.

Control law (eq. 16 / 27 with the known part of eq. 17-18 from the nominal model):

    z1    = eta - eta_d                      (heading wrapped)            eq. 7
    alpha1 = R(psi)^T (eta_d_dot - K1 z1)                                  eq. 8
    z2    = nu - alpha1                                                    eq. 7
    tau   = M alpha1_dot + D nu + xi(x)^T theta - R(psi)^T z1 - K2 z2 - tau_env_ff   eq. 16/27
    theta_dot = -Gamma xi(x) z2^T                                          eq. 30

The fuzzy term learns the remainder of f in eq. 17 (the model mismatch Delta); theta(0) = 0, so at
t = 0 the law is the plain backstepping law of eq. 14 (with Delta unknown, i.e. 0). The disturbance
feedforward ``-R^T b`` of eq. 14/16 enters as the measured body-frame load ``tau_env_ff`` (zero when
the system does not wire it). eta_d is constant (set-point regulation), so eta_d_dot = 0.

The state (eta, nu) the law uses is whatever the caller passes: the measurement, or its prediction
over the input delay when delay compensation is on.
"""

from dataclasses import dataclass, field
import math

import numpy as np

from . import kernels as _kernels
from .fuzzy import FuzzyBasis
from .gnc import rotation, rotation_dot, ssa
from .vessel import D_PAPER, M_PAPER


@dataclass(frozen=True)
class BCFAAParams:
    """Parameters of the BCFAA law.

    Parameters
    ----------
    K1 : (3,) ndarray
        Diagonal of K1 [1/s] (paper: 0.1, 0.2, 0.3).
    K2 : (3,) ndarray
        Diagonal of K2 [N s/m, N s/m, N m s/rad] (paper: 1e8 * (1, 1, 100)).
    gamma : (3,) ndarray
        Adaptation gains Gamma_i = gamma_i I per output channel of eq. 28/30 (the paper gives none)
        [N^2 s/m per unit basis, ...]. Zero freezes theta at its initial value.
    eta_d : (3,) ndarray
        Desired pose [m, m, rad].
    M, D : (3, 3) ndarray
        Nominal model of the controller (eq. 44-45).
    basis : FuzzyBasis
    """

    K1: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.2, 0.3]))
    K2: np.ndarray = field(default_factory=lambda: 1e8 * np.array([1.0, 1.0, 100.0]))
    gamma: np.ndarray = field(default_factory=lambda: np.array([1e9, 1e9, 1e11]))
    eta_d: np.ndarray = field(default_factory=lambda: np.zeros(3))
    M: np.ndarray = field(default_factory=lambda: M_PAPER.copy())
    D: np.ndarray = field(default_factory=lambda: D_PAPER.copy())
    basis: FuzzyBasis = field(default_factory=FuzzyBasis)

    def __post_init__(self):
        # the small algebra of the law on Python floats (numpy's per-call cost dominates on 3-vectors)
        f = lambda a: tuple(np.asarray(a, dtype=float).tolist())
        object.__setattr__(self, "_scalars", (f(self.K1), f(self.K2), f(self.eta_d),
                                              tuple(f(r) for r in np.asarray(self.M)),
                                              tuple(f(r) for r in np.asarray(self.D))))


def initial_theta(params):
    """theta(0) = 0 (section 4), shape (N, 3), column-major: each channel's weights are contiguous
    (the law reads one column per predicted state, eq. 30 updates one column at a time)."""
    return np.zeros((params.basis.size, 3), order="F")


def _ssa(a):
    """gnc.ssa on a float (same arithmetic as its numpy form)."""
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return w + 2.0 * math.pi if w <= -math.pi else w


# ---- the law's non-fuzzy part on floats: one source, run as it is or compiled ----------------------
# Written for numba as well as for Python (floats, tuples or numpy arrays; math only): the compiled
# compensated command (dpcosim/_kernels_jit.py bcfaa_command) calls the compiled twin of this very
# source (dpcosim.kernels.link: the same float operations in the same order, the same bits).
def _known_row(Mi, Di, ad0, ad1, ad2, u, v, r):
    """Row i of M alpha1_dot + D nu (Mi, Di the rows of M and D)."""
    return (Mi[0] * ad0 + Mi[1] * ad1 + Mi[2] * ad2) + (Di[0] * u + Di[1] * v + Di[2] * r)


def law_terms(eta, nu, K1, K2, eta_d, M, D):
    """The non-fuzzy part of eq. 16/27 at (eta, nu), on floats.

    Parameters
    ----------
    eta, nu : (3,) sequences of float
        Pose [m, m, rad] and body velocity [m/s, m/s, rad/s].
    K1, K2 : (3,) sequences of float
        The gains' diagonals [1/s], [N s/m, N s/m, N m s/rad].
    eta_d : (3,) sequence of float
        Set-point [m, m, rad].
    M, D : (3, 3) nested sequences or arrays of float
        The controller's nominal model (eq. 44-45).

    Returns
    -------
    known, rtz1, k2z2, z2 : 3-tuples of float
        M alpha1_dot + D nu [N, N, N m], R^T z1 [m, m, rad], K2 z2 [N, N, N m] and z2 of eq. 7
        [m/s, m/s, rad/s] (the command is known + theta^T xi - R^T z1 - K2 z2 - feedforward).
    """
    x, y, psi = float(eta[0]), float(eta[1]), float(eta[2])
    u, v, r = float(nu[0]), float(nu[1]), float(nu[2])
    z1x, z1y, z1n = x - eta_d[0], y - eta_d[1], _ssa(psi - eta_d[2])
    c, s = math.cos(psi), math.sin(psi)
    a0, a1, a2 = -K1[0] * z1x, -K1[1] * z1y, -K1[2] * z1n       # -K1 z1
    al0, al1, al2 = c * a0 + s * a1, -s * a0 + c * a1, a2       # alpha1 = R^T (-K1 z1), eq. 8
    z2 = (u - al0, v - al1, r - al2)                            # eq. 7
    e0, e1 = c * u - s * v, s * u + c * v                        # z1_dot = R nu
    b0, b1, b2 = -K1[0] * e0, -K1[1] * e1, -K1[2] * r            # -K1 z1_dot
    # alpha1_dot = Rdot^T (-K1 z1) + R^T (-K1 z1_dot), Rdot = r dR/dpsi
    ad0 = (r * -s) * a0 + (r * c) * a1 + (c * b0 + s * b1)
    ad1 = (r * -c) * a0 + (r * -s) * a1 + (-s * b0 + c * b1)
    ad2 = b2
    known = (_known_row(M[0], D[0], ad0, ad1, ad2, u, v, r), _known_row(M[1], D[1], ad0, ad1, ad2, u, v, r),
             _known_row(M[2], D[2], ad0, ad1, ad2, u, v, r))
    rtz1 = (c * z1x + s * z1y, -s * z1x + c * z1y, z1n)
    k2z2 = (K2[0] * z2[0], K2[1] * z2[1], K2[2] * z2[2])
    return known, rtz1, k2z2, z2


_kernels.link("bcfaa_terms", law_terms, _ssa, _known_row)   # the compiled command's twin (dpcosim/kernels.py)


def _terms(eta, nu, params):
    """:func:`law_terms` with the parameters' floats: ([(known_i, rtz1_i, k2z2_i) per channel], z2)."""
    known, rtz1, k2z2, z2 = law_terms(eta, nu, *params._scalars)
    return [(known[0], rtz1[0], k2z2[0]), (known[1], rtz1[1], k2z2[1]), (known[2], rtz1[2], k2z2[2])], z2


def errors(eta, nu, params):
    """Backstepping errors z1, z2 and the virtual control alpha1 (eq. 7-8)."""
    z1 = np.asarray(eta, dtype=float) - params.eta_d
    z1[2] = ssa(z1[2])
    alpha1 = rotation(eta[2]).T @ (-params.K1 * z1)               # eq. 8, eta_d_dot = 0
    z2 = np.asarray(nu, dtype=float) - alpha1                     # eq. 7
    return z1, alpha1, z2


def alpha1_dot(eta, nu, params):
    """Analytic time derivative of alpha1 (eq. 8 differentiated along eta_dot = R(psi) nu, eq. 1).

    alpha1_dot = d(R^T)/dt (-K1 z1) + R^T (-K1 z1_dot),  z1_dot = eta_dot = R(psi) nu.
    """
    z1, _, _ = errors(eta, nu, params)
    R = rotation(eta[2])
    Rdot = rotation_dot(eta[2], nu[2])
    z1_dot = R @ np.asarray(nu, dtype=float)
    return Rdot.T @ (-params.K1 * z1) + R.T @ (-params.K1 * z1_dot)


def control(eta, nu, theta, tau_env_ff, params, xi=None):
    """Commanded body-frame thrust tau = [X, Y, N] of eq. 16/27 [N, N, N m].

    ``xi`` may be passed when the caller has already evaluated the basis at (eta, nu).
    """
    terms, _ = _terms(eta, nu, params)
    if xi is None:
        xi = params.basis.xi(np.concatenate((eta, nu)))
    fuzzy = (theta.T @ xi).tolist()                                              # eq. 21/25
    ff = np.asarray(tau_env_ff, dtype=float).tolist()
    return np.array([known + fz - rtz1 - k2z2 - f
                     for (known, rtz1, k2z2), fz, f in zip(terms, fuzzy, ff)])


def control_channel(eta, nu, theta, tau_env_ff, params, j, xi):
    """Channel ``j`` of :func:`control` alone (one column of theta): the same float arithmetic,
    with the fuzzy term as the dot product of column j (what the compensated law needs per
    predicted state). Returns a float."""
    terms, _ = _terms(eta, nu, params)
    known, rtz1, k2z2 = terms[j]
    return known + float(np.dot(theta[:, j], xi)) - rtz1 - k2z2 - float(tau_env_ff[j])


def z2_of(eta, nu, params):
    """z2 of eq. 7 as a 3-tuple of floats (the arithmetic of :func:`control`)."""
    return _terms(eta, nu, params)[1]


def theta_dot(eta, nu, params, xi=None):
    """Adaptive law of eq. 30: theta_dot = -Gamma xi(x) z2^T, shape (N, 3)."""
    z2 = np.array(z2_of(eta, nu, params))
    if xi is None:
        xi = params.basis.xi(np.concatenate((eta, nu)))
    # -(xi_i gamma_j z2_j), column-major like initial_theta so theta + h theta_dot stays so
    return -np.outer(params.gamma * z2, xi).T


def theta_step_inplace(theta, xi, params, z2, h, tmp=None):
    """theta <- theta + h theta_dot (eq. 30) in place, bit for bit ``theta + h * theta_dot(...)``
    (``theta + h (-(xi g z2)) == theta - h (xi g z2)`` exactly), column by column without the
    (N, 3) temporaries. ``z2`` is the 3-tuple of :func:`z2_of`; ``tmp`` an optional (N,) buffer."""
    g = params.gamma
    if _kernels.ENABLED:                        # compiled (dpcosim/kernels.py); this code is the reference  # pragma: no mutate block
        return _kernels.theta_step(theta, (xi, xi, xi), [float(g[j] * z2[j]) for j in range(3)], h)
    tmp = np.empty(theta.shape[0]) if tmp is None else tmp
    for j in range(3):
        c = float(g[j] * z2[j])
        np.multiply(xi, c, out=tmp)
        np.multiply(tmp, h, out=tmp)
        col = theta[:, j]
        np.subtract(col, tmp, out=col)
    return theta


def antiwindup_z2(z2, tau_raw, tau_sat):
    """z2 for the adaptive law under saturation (conditional adaptation, anti-windup).

    Eq. 30 moves channel j's fuzzy output xi^T theta_j by -h gamma_j |xi|^2 z2_j: towards
    -sign(z2_j). When the law's command ``tau_raw`` had to be saturated to ``tau_sat`` (known
    thruster limits) and that move would push channel j further beyond the limit (excess_j =
    tau_raw_j - tau_sat_j and -z2_j of the same sign), the adaptation of channel j stops for this
    step (z2_j -> 0): theta does not wind up on an error the thrusters cannot remove. A move back
    towards the feasible set, and every channel without excess, adapts as usual.

    Parameters
    ----------
    z2 : sequence of 3 floats
        z2 of eq. 7 (the adaptation signal of each channel).
    tau_raw, tau_sat : (3,) array_like
        Command before and after saturation [N, N, N m].

    Returns
    -------
    tuple of 3 floats
    """
    out = []
    for zj, raw, sat in zip(z2, np.asarray(tau_raw, dtype=float).tolist(),
                            np.asarray(tau_sat, dtype=float).tolist()):
        excess = raw - sat
        out.append(0.0 if excess * -zj > 0.0 else zj)
    return tuple(out)
