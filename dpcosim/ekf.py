"""Discrete-time extended Kalman filter for DP: the passive observer's model, Kalman gains.

Fossen, "Handbook of marine craft hydrodynamics and motion control", 2nd ed. (Wiley 2021), sec.
13.4 ("Extended Kalman filter for DP"; 1st ed. 2011 sec. 11.3.3), and Brown & Hwang, "Introduction
to random signals and applied Kalman filtering", 4th ed. (2012), ch. 4 and 7. The model is the one of
the passive observer (dpcosim/observer.py, SPEC section 10), with white process noise added:

    xi'    = A_w xi + E_w w_w,           A_w = [[0, I], [-W^2, -2 L W]],  E_w = [0; I]     (13.x, WF)
    eta'   = R(psi) nu                                                                     (kinematics)
    b'     = -T_b^-1 b + w_b             (earth-fixed bias load, first-order Markov)
    M nu'  = -D nu + R(psi)^T b + tau + w_nu
    y      = eta + C_w xi + v,           C_w xi = xi[3:6]                                  (measurement)

state x = [xi (6), eta (3), b (3), nu (3)] (15), input tau (thrust delivered to the hull plus the wind
feedforward, body frame, as the passive observer takes it). Unlike the passive observer, which
rotates with the measured heading, the EKF rotates with its own estimate psi^ (x[8]) and
linearises about it: the Jacobian J = df/dx (:func:`jacobian`) has, besides the linear blocks,

    d(R nu)/dpsi = R'(psi) nu,    d(M^-1 R^T b)/dpsi = M^-1 R'(psi)^T b.

Discretisation over one step h (tau, y held; Brown & Hwang sec. 3.9, 7.2):

    Phi_k  = exp(J_k h)                  (Taylor series with scaling and squaring, :func:`expm`)
    Q_d    = (Phi_k Q_c Phi_k^T + Q_c) h / 2   (trapezoidal rule of int exp(J s) Q_c exp(J^T s) ds;
                                          Q_c at the heading psi^: the bias noise is given per hull
                                          axis and rotated to the earth frame, EKFParams.Q_c)
    x^-_{k+1} = x^+_k propagated through f by RK4 (``substeps`` per step, as the passive observer)

Corrector then predictor at each communication point t_k, with the measurement y_k held at t_k
(Brown & Hwang eq. 4.2.17-4.2.22; Joseph form of the covariance update, eq. 4.2.18):

    y~_k  = y_k - (eta^-_k + C_w xi^-_k)             (heading component wrapped with ssa)
    K_k   = P^-_k H^T (H P^-_k H^T + R)^-1,          H = [0 I | I | 0 | 0]  (3 x 15)
    x^+_k = x^-_k + K_k y~_k,   P^+_k = (I - K_k H) P^-_k (I - K_k H)^T + K_k R K_k^T
    P^-_{k+1} = Phi_k P^+_k Phi_k^T + Q_d

so the estimate at t_{k+1} (what the FMU outputs) is the a-priori x^-_{k+1}: no direct
feedthrough from y_k. In the linear case (psi^ = 0, nu^ = 0, b^ = 0) Phi and Q_d are constant and
P^-_k converges to the solution P of the discrete algebraic Riccati equation

    P = Phi (P - P H^T (H P H^T + R)^-1 H P) Phi^T + Q_d,

the steady Kalman gain K = P H^T (H P H^T + R)^-1 (tests/test_ekf.py checks both against
scipy.linalg.solve_discrete_are).

Position dropout (``valid`` false): the position rows of H are dropped; the heading (the gyro is a
separate, still valid sensor) keeps its update, exactly as the passive observer keeps the heading
innovation. The position is then dead reckoning: eta^ integrates nu^, nu^ is driven by tau and the
held b^, and P's position block grows as Phi P Phi^T + Q_d predicts.

Tuning (:func:`tune`; docs/observer_ekf.md): R from the sensor figures of SPEC section 10 (DGNSS
0.2 m white + 0.4 m Gauss-Markov per axis at 1 Hz, gyro 0.07 deg white + 0.1 deg bias), Q from the
wave-frequency motion's std at BF 6 and the unmodelled load's fast and slow variation at BF 6.
"""

from dataclasses import dataclass, field
import math

import numpy as np

from .gnc import ssa
from .observer import wave_filter_matrix

#: status codes (the same as dpcosim.observer's)
AIDED, DEAD_RECKONING = 0, 1

N_STATES = 15
#: index slices of the state [xi (6), eta (3), b (3), nu (3)]
XI, ETA, B, NU = slice(0, 6), slice(6, 9), slice(9, 12), slice(12, 15)
PSI = 8
#: names of the three measured inputs, for the refusal messages
Y_NAMES, TAU_NAMES = ("x_meas", "y_meas", "psi_meas"), ("tau_x", "tau_y", "tau_n")


def expm(A):
    """Matrix exponential exp(A) of a square array: truncated Taylor series (order 10) after scaling
    by 2^-s so that ||A 2^-s||_1 <= 0.5, then s squarings (Moler & Van Loan, "Nineteen dubious ways
    to compute the exponential of a matrix", SIAM Review 45(1), 2003, method 3). For ||A|| <= 0.5
    the truncation error is below 0.5^11 / 11! ~ 1e-11 relative, far below what the filter needs."""
    A = np.asarray(A, dtype=float)
    norm = np.abs(A).sum(axis=0).max()
    s = 0 if norm <= 0.5 else int(math.ceil(math.log2(norm / 0.5)))
    A = A / (2.0 ** s)
    eye = np.eye(A.shape[0])
    E = eye
    for k in range(10, 0, -1):               # Horner: I + A (I + A/2 (I + A/3 (...)))
        E = eye + (A @ E) * (1.0 / k)
    for _ in range(s):
        E = E @ E
    return E


@dataclass(frozen=True)
class EKFParams:
    """Model and noise figures of the EKF (per axis x, y, psi: arrays of 3).

    Parameters
    ----------
    w0 : ndarray
        WF peak frequency [rad/s].
    lam : ndarray
        WF relative damping [1].
    T_b : ndarray
        Bias time constant [s].
    M, D : ndarray
        (3, 3) the filter's model (eq. 44-45 of the paper).
    q_w : ndarray
        Intensity of the white noise driving the WF model's second state [m^2/s^3, m^2/s^3, rad^2/s^3].
    q_b : ndarray
        Intensity of the bias driving noise, body axes (surge, sway, yaw; rotated to the earth frame
        by :meth:`Q_c`) [N^2/s, N^2/s, N^2 m^2/s].
    q_nu : ndarray
        Intensity of the white force noise on the velocity equation [N^2 s, N^2 s, N^2 m^2 s].
    r : ndarray
        Error variance of one sample [m^2, m^2, rad^2] (position: one DGNSS fix).
    pos_period : float
        DGNSS fix period [s]: a fix held for n = pos_period / h steps enters each step with the
        variance n r (:meth:`ExtendedKalmanFilter.measurement_noise`).
    p0 : ndarray
        (15,) diagonal of the initial covariance, units of the state squared.
    """

    w0: np.ndarray
    lam: np.ndarray
    T_b: np.ndarray
    M: np.ndarray
    D: np.ndarray
    q_w: np.ndarray
    q_b: np.ndarray
    q_nu: np.ndarray
    r: np.ndarray
    p0: np.ndarray
    pos_period: float = 1.0

    @property
    def A_w(self):
        """(6, 6) WF model [[0, I], [-W^2, -2 L W]] (the passive observer's)."""
        return wave_filter_matrix(self.w0, self.lam)

    def Q_c(self, psi=0.0):
        """(15, 15) continuous process-noise intensity G Q G^T at heading ``psi`` [rad]: q_w on
        xi[3:6]; the force noise through M^-1 on nu (M^-1 diag(q_nu) M^-T); on the earth-fixed bias
        the body-frame figures q_b (surge, sway, yaw: the load on the hull) rotated to the earth
        frame, R(psi) diag(q_b) R(psi)^T, so that a heading change does not change what the filter
        expects of the load on the hull."""
        Q = np.zeros((N_STATES, N_STATES))
        Q[3:6, 3:6] = np.diag(self.q_w)
        c, s = math.cos(psi), math.sin(psi)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        Q[B, B] = R @ np.diag(self.q_b) @ R.T
        Minv = np.linalg.inv(self.M)
        Q[NU, NU] = Minv @ np.diag(self.q_nu) @ Minv.T
        return Q

    @property
    def H(self):
        """(3, 15) measurement matrix: y = eta + C_w xi."""
        H = np.zeros((3, N_STATES))
        H[:, 3:6] = np.eye(3)
        H[:, ETA] = np.eye(3)
        return H


def wf_intensity(std, w0, lam):
    """Intensity q of the white noise w driving xi2' = -w0^2 xi1 - 2 lam w0 xi2 + w such that the WF
    output xi2 has the stationary std ``std``.

    The output's transfer from w is s / (s^2 + 2 lam w0 s + w0^2), whose variance for white noise of
    intensity q is q / (4 lam w0) (the integral of |H(jw)|^2 / 2 pi; e.g. Brown & Hwang Table 3.1).
    So q = 4 lam w0 std^2."""
    return 4.0 * lam * w0 * np.asarray(std, dtype=float) ** 2


def tune(M, D, Tp, lam=0.1, T_b=1.0e4, wf_std=(0.1, 0.1, math.radians(0.1)),
         pos_white=0.2, pos_gm=0.4, pos_period=1.0, psi_white=math.radians(0.07),
         psi_bias=math.radians(0.1), force_std=(2.0e4, 1.5e5, 1.0e6), force_corr=10.0,
         bias_std=(2.0e4, 1.5e5, 1.5e6), bias_corr=100.0):
    """EKF figures for a ship (M, D) in a sea of peak period Tp [s], from the sensor figures of SPEC
    section 10 and the load's variation (docs/observer_ekf.md "Tuning").

    Parameters
    ----------
    M, D : array_like
        (3, 3) the filter's model.
    Tp : float
        Peak period [s]: w0 = 2 pi / Tp (as the passive observer).
    lam, T_b : float
        WF relative damping [1] and bias time constant [s] (the passive observer's).
    wf_std : sequence of 3 float
        Stationary std of the WF motion [m, m, rad]: q_w = 4 lam w0 wf_std^2 (:func:`wf_intensity`).
    pos_white, pos_gm : float
        DGNSS white noise and Gauss-Markov drift std per axis [m]; pos_period the fix period [s].
    psi_white, psi_bias : float
        Gyro white noise and slow bias std [rad].
    force_std, force_corr : sequence of 3 float, float
        Std [N, N, N m] and correlation time [s] of the fast unmodelled force, a first-order process
        approximated as white noise of the same low-frequency spectrum: q_nu = 2 force_std^2 force_corr.
        The defaults put q_nu at the spectral density the plant's fast unmodelled load (slowly varying
        drift, gust residue; BF 6) has at the wave band's long-period edge, periods 12-18 s (measured
        1.7e4, 1.4e5, 6.9e5, rounded up); the first defaults (1e5, 5e5, 4e6) claimed 50-210x the real
        load inside the 4-15 s band and let the wave-frequency motion into nu^ (docs/observer_ekf.md
        "Retuned for wave filtering").
    bias_std, bias_corr : sequence of 3 float, float
        The bias's change [N, N, N m] expected over bias_corr [s]: q_b = bias_std^2 / bias_corr
        (a random walk's variance grows by q_b per second).

    Returns
    -------
    EKFParams
        r = [pos_white^2 + pos_gm^2 (x2), psi_white^2 + psi_bias^2]: the whole error variance of a
        sample treated as white (the Gauss-Markov drift and the gyro bias are slower than the
        filter and cannot be averaged out; counting them keeps the filter from trusting the sensor
        more than it deserves). The filter multiplies the position's by pos_period / h, the number
        of steps a fix is held, so the held fix carries the information of one sample.

    Raises
    ------
    ValueError
        On a non-positive or non-finite figure.
    """
    M = np.asarray(M, dtype=float)
    D = np.asarray(D, dtype=float)
    figures = dict(Tp=Tp, lam=lam, T_b=T_b, pos_white=pos_white, pos_gm=pos_gm, pos_period=pos_period,
                   psi_white=psi_white, psi_bias=psi_bias, force_corr=force_corr, bias_corr=bias_corr)
    for name, value in figures.items():
        if not (math.isfinite(value) and value >= 0) or (value == 0 and name in ("Tp", "lam", "T_b", "pos_period",
                                                                                 "force_corr", "bias_corr")):
            raise ValueError(f"EKF tuning: {name} must be finite and positive, got {value!r}")
    for name, v in dict(wf_std=wf_std, force_std=force_std, bias_std=bias_std).items():
        v = np.asarray(v, dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"EKF tuning: {name} must be 3 finite values >= 0, got {v.tolist()!r}")
    three = lambda v: np.full(3, float(v))
    w0 = three(2.0 * math.pi / Tp)
    lam3 = three(lam)
    r_pos = pos_white ** 2 + pos_gm ** 2
    r_psi = psi_white ** 2 + psi_bias ** 2
    if r_pos <= 0 or r_psi <= 0:
        raise ValueError("EKF tuning: the measurement noise must be positive (R > 0)")
    wf_std = np.asarray(wf_std, dtype=float)
    q_w = wf_intensity(wf_std, w0, lam3)
    q_nu = 2.0 * np.asarray(force_std, dtype=float) ** 2 * force_corr
    q_b = np.asarray(bias_std, dtype=float) ** 2 / bias_corr
    # initial covariance: the WF motion's stationary variance (xi1 = xi2 / w0 in amplitude), the
    # position of the first fix, a bias of 5 x its change per bias_corr, velocity 0.1 m/s, 0.002 rad/s
    p0 = np.concatenate([(wf_std / w0) ** 2, wf_std ** 2, [r_pos] * 2, [r_psi],
                         (5.0 * np.asarray(bias_std, dtype=float)) ** 2, [0.1 ** 2, 0.1 ** 2, 0.002 ** 2]])
    return EKFParams(w0=w0, lam=lam3, T_b=three(T_b), M=M, D=D, q_w=q_w, q_b=q_b, q_nu=q_nu,
                     r=np.array([r_pos, r_pos, r_psi]), p0=np.maximum(p0, 1e-12),
                     pos_period=float(pos_period))


@dataclass
class EKFState:
    """xi^ (6), eta^ (3), b^ (3, earth-fixed), nu^ (3), the covariance P (15, 15) of the a-priori
    estimate; ``started`` False until the first valid pose."""

    xi: np.ndarray = field(default_factory=lambda: np.zeros(6))
    eta: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b: np.ndarray = field(default_factory=lambda: np.zeros(3))
    nu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    P: np.ndarray = field(default_factory=lambda: np.zeros((N_STATES, N_STATES)))
    started: bool = False

    def vector(self):
        return np.concatenate([self.xi, self.eta, self.b, self.nu])

    def copy(self):
        return EKFState(self.xi.copy(), self.eta.copy(), self.b.copy(), self.nu.copy(), self.P.copy(),
                        self.started)


def jacobian(p, x, Minv=None, A_w=None):
    """(15, 15) Jacobian df/dx of the EKF's model at state x (module docstring); ``Minv``, ``A_w``
    precomputed M^-1 and A_w (default: from ``p``)."""
    Minv = np.linalg.inv(p.M) if Minv is None else Minv
    A_w = p.A_w if A_w is None else A_w
    psi = x[PSI]
    c, s = math.cos(psi), math.sin(psi)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    dR = np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])      # dR/dpsi
    J = np.zeros((N_STATES, N_STATES))
    J[XI, XI] = A_w
    J[ETA, NU] = R
    J[ETA, PSI] = dR @ x[NU]
    J[B, B] = -np.diag(1.0 / p.T_b)
    J[NU, B] = Minv @ R.T
    J[NU, PSI] = Minv @ (dR.T @ x[B])
    J[NU, NU] = -(Minv @ p.D)
    return J


class ExtendedKalmanFilter:
    """The DP EKF on a fixed step (module docstring). Pure: :meth:`step` returns a new state.

    Parameters
    ----------
    params : EKFParams
    h : float
        Step [s].
    substeps : int
        RK4 substeps per step for the state's prediction (1: the fastest mode, ~1 rad/s, times
        h = 0.1 s leaves RK4's local error ~ (0.1)^5 / 120 ~ 1e-7 relative).
    """

    def __init__(self, params, h=0.1, substeps=1):
        self.p = params
        self.h = float(h)
        self.substeps = int(substeps)
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps!r}")
        self.Minv = np.linalg.inv(params.M)
        self.A_w = params.A_w
        self.Q_c = params.Q_c(0.0)
        self._qb = params.q_b
        self.H = params.H
        self.R = self.measurement_noise(self.h)
        self._MinvD = self.Minv @ params.D
        self._inv_Tb = 1.0 / params.T_b
        self._2lw0 = 2.0 * params.lam * params.w0
        self._I = np.eye(N_STATES)

    # ---- model -----------------------------------------------------------------------------
    def f(self, x, tau):
        """State derivative of the noise-free model (module docstring) with tau [N, N, N m] held."""
        c, s = math.cos(x[PSI]), math.sin(x[PSI])
        xi, nu, b = x[XI], x[NU], x[B]
        w0, lw = self.p.w0, self._2lw0
        dx = np.empty(N_STATES)
        dx[0:3] = xi[3:6]
        dx[3:6] = -w0 * w0 * xi[0:3] - lw * xi[3:6]
        dx[6] = c * nu[0] - s * nu[1]                       # R(psi) nu
        dx[7] = s * nu[0] + c * nu[1]
        dx[8] = nu[2]
        dx[9:12] = -b * self._inv_Tb
        Rtb = np.array([c * b[0] + s * b[1], -s * b[0] + c * b[1], b[2]])    # R(psi)^T b
        dx[12:15] = self.Minv @ (Rtb + tau) - self._MinvD @ nu
        return dx

    def predict_state(self, x, tau, h):
        """x propagated over h [s] by ``substeps`` classical RK4 steps with tau held."""
        dt = h / self.substeps
        for _ in range(self.substeps):
            k1 = self.f(x, tau)
            k2 = self.f(x + 0.5 * dt * k1, tau)
            k3 = self.f(x + 0.5 * dt * k2, tau)
            k4 = self.f(x + dt * k3, tau)
            x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def process_noise(self, psi):
        """Q_c at heading psi [rad] (:meth:`EKFParams.Q_c`): the bias block rotated, the rest fixed."""
        c, s = math.cos(psi), math.sin(psi)
        qx, qy = self._qb[0], self._qb[1]
        Q = self.Q_c.copy()
        Q[9, 9] = c * c * qx + s * s * qy
        Q[10, 10] = s * s * qx + c * c * qy
        Q[9, 10] = Q[10, 9] = c * s * (qx - qy)
        return Q

    def discretise(self, x, h):
        """(Phi, Q_d) over h [s] about x: Phi = exp(J h), Q_d = (Phi Q_c Phi^T + Q_c) h / 2 with
        Q_c at the heading x[8]."""
        Phi = expm(jacobian(self.p, x, self.Minv, self.A_w) * h)
        Q = self.process_noise(x[PSI])
        Qd = 0.5 * h * (Phi @ Q @ Phi.T + Q)
        return Phi, Qd

    # ---- filter ----------------------------------------------------------------------------
    def rows(self, valid):
        """Measurement rows used: all three when the position is valid, the heading's alone otherwise."""
        return slice(0, 3) if valid else slice(2, 3)

    def innovation(self, x, y, valid):
        """y~ = y - (eta^ + C_w xi^) on the used rows, heading wrapped (ssa)."""
        yt = np.array([y[0] - x[6] - x[3], y[1] - x[7] - x[4], ssa(y[2] - x[8] - x[5])])
        return yt[self.rows(valid)]

    def measurement_noise(self, h):
        """(3, 3) R of one step h [s]: diag(n r_x, n r_y, r_psi), n = max(pos_period / h, 1) the
        steps a DGNSS fix is held (the gyro is sampled every step)."""
        n = max(self.p.pos_period / h, 1.0)
        return np.diag([self.p.r[0] * n, self.p.r[1] * n, self.p.r[2]])

    def gain(self, P, valid=True):
        """Kalman gain K = P H^T (H P H^T + R)^-1 of the used rows (15 x 3, or 15 x 1 on a dropout)."""
        rows = self.rows(valid)
        H = self.H[rows]
        S = H @ P @ H.T + self.R[rows, rows]
        return np.linalg.solve(S, H @ P).T           # S symmetric: (S^-1 H P)^T = P H^T S^-1

    def correct(self, x, P, y, valid):
        """Measurement update (x^+, P^+) from the a-priori (x, P); Joseph form, symmetrised."""
        rows = self.rows(valid)
        H = self.H[rows]
        K = self.gain(P, valid)
        x = x + K @ self.innovation(x, y, valid)
        IKH = self._I - K @ H
        P = IKH @ P @ IKH.T + K @ self.R[rows, rows] @ K.T
        return x, 0.5 * (P + P.T)

    def start(self, y):
        """The state started at the measured pose ``y``: x = [0, y, 0, 0], P = diag(p0) with its
        bias block (given per hull axis) rotated to the earth frame by R(y_psi)."""
        P = np.diag(self.p.p0)
        c, s = math.cos(y[2]), math.sin(y[2])
        R = np.array([[c, -s], [s, c]])
        P[9:11, 9:11] = R @ P[9:11, 9:11] @ R.T
        return EKFState(eta=np.array(y, dtype=float), P=P, started=True)

    @staticmethod
    def check_finite(y, tau):
        """ValueError naming the first non-finite input (x_meas, y_meas, psi_meas, tau_x, tau_y, tau_n)."""
        for names, values in ((Y_NAMES, y), (TAU_NAMES, tau)):
            for name, v in zip(names, values):
                if not math.isfinite(v):
                    raise ValueError(f"EKF refuses non-finite input {name} = {float(v)!r}")

    def step(self, state, y, valid, tau, h=None):
        """Correct with the measurement ``y`` [m, m, rad] (its position rows when ``valid``), then
        predict over one step (``h`` [s], default the filter's) with the body-frame force ``tau``
        [N, N, N m] held. Returns the new a-priori :class:`EKFState`.

        Raises
        ------
        ValueError
            On a non-finite input, naming it.
        """
        y = np.asarray(y, dtype=float)
        tau = np.asarray(tau, dtype=float)
        self.check_finite(y, tau)
        h = self.h if h is None else float(h)
        if h != self.h:                         # a host with another step: R and h follow it
            self.h, self.R = h, self.measurement_noise(h)
        if not state.started:
            if not valid:                       # no position yet: nothing to estimate from
                return state.copy()
            state = self.start(y)
        x, P = self.correct(state.vector(), state.P, y, bool(valid))
        Phi, Qd = self.discretise(x, h)
        x = self.predict_state(x, tau, h)
        P = Phi @ P @ Phi.T + Qd
        return EKFState(x[XI].copy(), x[ETA].copy(), x[B].copy(), x[NU].copy(), 0.5 * (P + P.T), True)
