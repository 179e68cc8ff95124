"""PID set-point controller of section 3.3, eq. 41-43, with the sign erratum corrected.

As printed, eq. 41 ``tau = KP e + KI int(e) + KD e_dot`` with e = eta - eta_d is positive feedback
and also mixes frames. We implement (SPEC section 4)

    tau = -R(psi)^T (KP e + KI int_0^t e dt + KD e_dot),  e = eta - eta_d,  e_dot = R(psi) nu,

with the heading error wrapped to (-pi, pi]. e_dot uses the measured velocity (eq. 1) instead of
differentiating the position. The integral is the sampled controller's rectangle rule: over a
communication step [t_k, t_k + h) it adds e(t_k) h, consistent with the zero-order hold.
"""

from dataclasses import dataclass, field

import numpy as np

from .gnc import rotation, ssa

# eq. 42: gains without time-delay; eq. 43: gains for the time-delay case.
GAINS_NODELAY = {
    "KP": np.array([6.5e5, 7.5e5, 6.5e8]),
    "KI": np.array([1e1, 1e1, 10.1]),
    "KD": np.array([3.5e6, 10.5e6, 7e9]),
}
GAINS_DELAY = {
    "KP": np.array([4.6e5, 14.2e5, 8.1e8]),
    "KI": np.array([10.0, 0.5, 0.4]),
    "KD": np.array([3.0e6, 7.4e6, 3.5e9]),
}


@dataclass(frozen=True)
class PIDParams:
    """Diagonal PID gains and set-point.

    Parameters
    ----------
    KP : (3,) ndarray  [N/m, N/m, N m/rad]
    KI : (3,) ndarray  [N/(m s), N/(m s), N m/(rad s)]
    KD : (3,) ndarray  [N s/m, N s/m, N m s/rad]
    eta_d : (3,) ndarray  desired pose [m, m, rad]
    """

    KP: np.ndarray = field(default_factory=lambda: GAINS_NODELAY["KP"].copy())
    KI: np.ndarray = field(default_factory=lambda: GAINS_NODELAY["KI"].copy())
    KD: np.ndarray = field(default_factory=lambda: GAINS_NODELAY["KD"].copy())
    eta_d: np.ndarray = field(default_factory=lambda: np.zeros(3))


def error(eta, params):
    """e = eta - eta_d with the heading error wrapped."""
    e = np.asarray(eta, dtype=float) - params.eta_d
    e[2] = ssa(e[2])
    return e


def control(eta, nu, integral, tau_env_ff, params):
    """Commanded body-frame thrust [N, N, N m]; ``integral`` is int_0^t e dt [m s, m s, rad s]."""
    R = rotation(eta[2])
    e = error(eta, params)
    # the numeric inputs meet float arrays (R, the gains): numpy promotes them to float64
    e_dot = R @ np.asarray(nu)
    tau_earth = params.KP * e + params.KI * np.asarray(integral) + params.KD * e_dot
    return -R.T @ tau_earth - np.asarray(tau_env_ff)


def integral_step(integral, eta, params, h):
    """Integrator update over one communication step of length ``h`` [s]."""
    return np.asarray(integral) + h * error(eta, params)     # error() is float: the sum is too


def antiwindup(integral_new, integral_old, psi, tau_raw, tau_sat, params):
    """Integral after a step under saturation (conditional integration, anti-windup).

    Component i of the (earth-frame) integral adds -R(psi)^T e_i KI_i d_i to the body-frame command
    (d = integral_new - integral_old). When the command ``tau_raw`` had to be saturated to
    ``tau_sat`` and that contribution points along the excess ``tau_raw - tau_sat`` (positive dot
    product), component i keeps its old value: the integral does not wind up on an error the
    thrusters cannot remove. Components x and y act on the forces X, Y only and psi on the moment N
    only, so each dot product is in one unit.

    Parameters
    ----------
    integral_new, integral_old : (3,) array_like
        Integral after / before the step [m s, m s, rad s].
    psi : float
        Heading the command was computed at [rad].
    tau_raw, tau_sat : (3,) array_like
        Command before and after saturation [N, N, N m].
    params : PIDParams
    """
    new = np.array(integral_new, dtype=float)     # a float copy: components are reset in place
    old = np.asarray(integral_old)
    excess = np.asarray(tau_raw) - np.asarray(tau_sat)
    if not excess.any():
        return new
    RT = rotation(psi).T
    for i in range(3):
        contribution = -RT[:, i] * (params.KI[i] * (new[i] - old[i]))
        if float(contribution @ excess) > 0.0:
            new[i] = old[i]
    return new
