"""The DP vessel: 3-DOF low-frequency model, eq. 1-3, with M and D of eq. 44-45.

State ``x = [eta, nu] = [x, y, psi, u, v, r]``; input ``u = [tau (delivered thrust), tau_env]``,
both body-fixed. The delay T of eq. 3 is *not* here: it lives on the thrust connection of the
co-simulation (the vessel integrates the thrust as delivered to the hull).

The vessel may differ from the controllers' nominal model (the paper's Delta of eq. 1, which it
does not define). The mismatch is parameterised as

    M_true = mass_scale * M,   D_true = damping_scale * D,
    Delta_v = -diag(d_quad) |nu| nu + bias          (quadratic damping, constant unmodelled load)

so that  M_true nu_dot + D_true nu = tau + tau_env + Delta_v.  Relative to the nominal model,
Delta = (M - M_true) nu_dot + (D - D_true) nu + Delta_v. The defaults (1, 1, 0, 0) give Delta = 0
exactly: the paper's nominal model.
"""

from dataclasses import dataclass, field
import math

import numpy as np

from . import kernels as _kernels
from .gnc import rotation

# eq. 44: total mass matrix (rigid body + added mass) [kg, kg m, kg m^2]
M_PAPER = np.array([
    [9.1948e7, 0.0, 0.0],
    [0.0, 9.1948e7, 9.6979e8],
    [0.0, 9.6979e8, 1.0724e11],
])
# eq. 45: linear damping matrix [N s/m, N s, N m s]; D23 = M23 as printed.
D_PAPER = np.array([
    [1.5073e6, 0.0, 0.0],
    [0.0, 8.1687e6, 9.6979e8],
    [0.0, 9.6979e8, 1.2568e11],
])
# Section 4: initial pose [m, m, rad] and input delay T [s] (surge, sway, yaw).
ETA0_PAPER = np.array([-10.0, -5.0, math.radians(-10.0)])
DELAY_PAPER = np.array([15.0, 10.0, 12.0])


@dataclass(frozen=True)
class VesselParams:
    """Physical parameters of the simulated (true) vessel.

    Parameters
    ----------
    M, D : (3, 3) ndarray
        Nominal mass and damping matrices (eq. 44-45).
    mass_scale, damping_scale : float
        Mismatch factors of the true vessel against the nominal model [1].
    d_quad : (3,) ndarray
        Quadratic damping [N s^2/m^2, N s^2/m^2, N m s^2/rad^2].
    bias : (3,) ndarray
        Constant unmodelled body-frame load [N, N, N m].
    max_substep : float
        Largest RK4 step [s]; a communication step is split into equal substeps no longer than this.
    """

    M: np.ndarray = field(default_factory=lambda: M_PAPER.copy())
    D: np.ndarray = field(default_factory=lambda: D_PAPER.copy())
    mass_scale: float = 1.0
    damping_scale: float = 1.0
    d_quad: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max_substep: float = 0.01

    def __post_init__(self):
        if not (self.mass_scale > 0 and math.isfinite(self.mass_scale)):
            raise ValueError(f"mass_scale must be positive and finite, got {self.mass_scale!r}")
        if not (self.damping_scale > 0 and math.isfinite(self.damping_scale)):
            raise ValueError(f"damping_scale must be positive and finite, got {self.damping_scale!r}")
        if not (self.max_substep > 0 and math.isfinite(self.max_substep)):
            raise ValueError(f"max_substep must be positive and finite, got {self.max_substep!r}")
        # Cache the factorised true mass matrix: the RHS is evaluated 4 times per substep.
        object.__setattr__(self, "_Minv", np.linalg.inv(self.mass_scale * np.asarray(self.M)))
        object.__setattr__(self, "_D", self.damping_scale * np.asarray(self.D))
        # the same numbers as Python floats, for the scalar RK4 of step()
        object.__setattr__(self, "_Minv_rows", tuple(tuple(r) for r in self._Minv.tolist()))
        object.__setattr__(self, "_D_rows", tuple(tuple(r) for r in self._D.tolist()))
        object.__setattr__(self, "_d_quad_list", tuple(np.broadcast_to(np.asarray(self.d_quad, dtype=float), (3,)).tolist()))
        object.__setattr__(self, "_bias_list", tuple(np.broadcast_to(np.asarray(self.bias, dtype=float), (3,)).tolist()))

    @property
    def is_nominal(self):
        """True when the vessel is the paper's nominal model (Delta = 0)."""
        return self.mass_scale == 1.0 and self.damping_scale == 1.0 and not np.any(self.d_quad) and not np.any(self.bias)


def rhs(t, x, u, params):
    """State derivative of eq. 1 (eq. 3 with the delay taken out to the connection).

    Parameters
    ----------
    t : float
        Time [s] (the model is time invariant).
    x : (6,) ndarray
        ``[x, y, psi, u, v, r]`` [m, m, rad, m/s, m/s, rad/s].
    u : (6,) ndarray
        ``[tau_x, tau_y, tau_n, tau_env_x, tau_env_y, tau_env_n]`` [N, N, N m, N, N, N m].
    params : VesselParams

    Returns
    -------
    (6,) ndarray
        ``[eta_dot, nu_dot]``.
    """
    nu = x[3:]
    eta_dot = rotation(x[2]) @ nu                                     # eq. 1, kinematics
    force = u[:3] + u[3:] - params._D @ nu - params.d_quad * np.abs(nu) * nu + params.bias
    nu_dot = params._Minv @ force                                     # eq. 1, kinetics
    return np.concatenate((eta_dot, nu_dot))


def step(x, u, h, params):
    """Advance the state over one communication step ``h`` [s] with ``u`` held constant (ZOH).

    Classical RK4 on ``ceil(h / max_substep)`` equal substeps. With max_substep = 0.01 s and the
    fastest mode of -M^-1 D at 1.17 1/s, the local error per substep is ~(0.012)^5 / 120 of the
    state scale, so the trajectory does not depend on the communication step beyond ~1e-10.

    The substeps are :func:`rk4` (floats; its compiled twin where the kernels are on: the same
    source, the same bits).
    """
    if not h > 0:
        raise ValueError(f"step size must be positive, got {h!r}")
    n = max(1, math.ceil(h / params.max_substep - 1e-9))
    dt = h / n
    if _kernels.ENABLED:                        # the compiled twin of rk4 (dpcosim/kernels.py)  # pragma: no mutate
        return _kernels.vessel_step(x, u, n, dt, params, rk4)  # pragma: no mutate
    return rk4(x, u, n, dt, params._Minv_rows, params._D_rows, params._d_quad_list, params._bias_list)


# ---- eq. 1 with RK4 on floats: one source, run as it is or compiled ---------------------------------
# Written for numba as well as for Python (floats, tuples or numpy arrays; math only):
# dpcosim.kernels.compiled() gives the compiled twin of this very source (the same float operations
# in the same order, no fast-math: the same bits).
def rk4(x, u, n, dt, Minv, D, q, b):
    """``n`` classical RK4 substeps of ``dt`` [s] of eq. 1 from ``x`` with the input ``u`` held.

    :func:`rhs` and the RK4 stages written out on floats, in numpy's order of operations
    (force = tau + tau_env - D nu - q |nu| nu + b, nu_dot = M_true^-1 force): numpy's per-call
    overhead on 3- and 6-vectors was 90 % of the cost. It agrees with the same RK4 on arrays of
    :func:`rhs` (tests/test_vessel.py) to rounding (numpy's 3x3 products may use fused multiply-adds;
    ~1e-16 relative).

    Parameters
    ----------
    x : (6,) sequence of float
        ``[x, y, psi, u, v, r]`` [m, m, rad, m/s, m/s, rad/s].
    u : (6,) sequence of float
        ``[tau, tau_env]`` [N, N, N m, N, N, N m], held.
    n : int
        Number of substeps.
    dt : float
        Substep [s].
    Minv, D : (3, 3) nested sequences or arrays of float
        M_true^-1 [1/kg, ...] and D_true [N s/m, ...] (VesselParams ``_Minv``, ``_D``).
    q, b : (3,) sequences of float
        Quadratic damping [N s^2/m^2, N s^2/m^2, N m s^2/rad^2] and bias [N, N, N m].

    Returns
    -------
    (6,) ndarray
        The state after ``n dt``.
    """
    a11, a12, a13 = Minv[0][0], Minv[0][1], Minv[0][2]
    a21, a22, a23 = Minv[1][0], Minv[1][1], Minv[1][2]
    a31, a32, a33 = Minv[2][0], Minv[2][1], Minv[2][2]
    d11, d12, d13 = D[0][0], D[0][1], D[0][2]
    d21, d22, d23 = D[1][0], D[1][1], D[1][2]
    d31, d32, d33 = D[2][0], D[2][1], D[2][2]
    q1, q2, q3 = q[0], q[1], q[2]
    b1, b2, b3 = b[0], b[1], b[2]
    X, Y, P, U, V, R = float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]), float(x[5])
    g1, g2, g3 = float(u[0]) + float(u[3]), float(u[1]) + float(u[4]), float(u[2]) + float(u[5])
    hd = 0.5 * dt
    sd = dt / 6.0

    def f(P, U, V, R):
        """eq. 1 at one stage: (x_dot, y_dot, psi_dot, u_dot, v_dot, r_dot)."""
        c, s = math.cos(P), math.sin(P)
        f1 = g1 - (d11 * U + d12 * V + d13 * R) - q1 * abs(U) * U + b1
        f2 = g2 - (d21 * U + d22 * V + d23 * R) - q2 * abs(V) * V + b2
        f3 = g3 - (d31 * U + d32 * V + d33 * R) - q3 * abs(R) * R + b3
        return (c * U - s * V, s * U + c * V, R,
                a11 * f1 + a12 * f2 + a13 * f3, a21 * f1 + a22 * f2 + a23 * f3, a31 * f1 + a32 * f2 + a33 * f3)

    for _ in range(n):
        k1x, k1y, k1p, k1u, k1v, k1r = f(P, U, V, R)
        k2x, k2y, k2p, k2u, k2v, k2r = f(P + hd * k1p, U + hd * k1u, V + hd * k1v, R + hd * k1r)
        k3x, k3y, k3p, k3u, k3v, k3r = f(P + hd * k2p, U + hd * k2u, V + hd * k2v, R + hd * k2r)
        k4x, k4y, k4p, k4u, k4v, k4r = f(P + dt * k3p, U + dt * k3u, V + dt * k3v, R + dt * k3r)
        X = X + sd * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        Y = Y + sd * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        P = P + sd * (k1p + 2.0 * k2p + 2.0 * k3p + k4p)
        U = U + sd * (k1u + 2.0 * k2u + 2.0 * k3u + k4u)
        V = V + sd * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        R = R + sd * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
    out = np.empty(6)
    out[0], out[1], out[2], out[3], out[4], out[5] = X, Y, P, U, V, R
    return out


_kernels.register(rk4)      # its compiled twin: this source, the same bits (dpcosim/kernels.py)
