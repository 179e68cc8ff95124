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

import numpy as np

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


def initial_theta(params):
    """theta(0) = 0 (section 4), shape (N, 3)."""
    return np.zeros((params.basis.size, 3))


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
    z1, _, z2 = errors(eta, nu, params)
    if xi is None:
        xi = params.basis.xi(np.concatenate((eta, nu)))
    known = params.M @ alpha1_dot(eta, nu, params) + params.D @ np.asarray(nu, dtype=float)
    fuzzy = theta.T @ xi                                                      # eq. 21/25
    R = rotation(eta[2])
    return known + fuzzy - R.T @ z1 - params.K2 * z2 - np.asarray(tau_env_ff, dtype=float)


def theta_dot(eta, nu, params, xi=None):
    """Adaptive law of eq. 30: theta_dot = -Gamma xi(x) z2^T, shape (N, 3)."""
    _, _, z2 = errors(eta, nu, params)
    if xi is None:
        xi = params.basis.xi(np.concatenate((eta, nu)))
    return -np.outer(xi, params.gamma * z2)
