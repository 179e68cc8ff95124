"""Linear delay analysis of the paper's DP designs under a true input delay (numpy only).

Linearisation about psi = 0, nu = 0 (R(psi) = I, the Rdot term of alpha1_dot is second order):

* plain backstepping (BCFAA with theta = 0, no feedforward), eq. 8 and eq. 14:
  alpha1 = -K1 eta, alpha1_dot = -K1 nu, z2 = nu + K1 eta,
  tau = M alpha1_dot + D nu - z1 - K2 z2 = -(I + K2 K1) eta - (M K1 + K2 - D) nu;
* PID of eq. 41 (sign corrected, SPEC section 4) with the gains of eq. 42 or eq. 43:
  tau = -(KP eta + KI q + KD nu), q_dot = eta.

Plant (eq. 1/3 linearised): eta_dot = nu, M nu_dot + D nu = tau(t - T), per-channel delays
T = [T_x, T_y, T_n]. Surge is decoupled from sway-yaw (M, D, gains block diagonal); sway and yaw are
coupled through M23, D23 (and, for backstepping, through M K1 - D in the derivative gain).

Two models of the delayed loop, both exact for what they describe:

1. Continuous time: characteristic quasi-polynomial det Q(s) = 0 with
   Q(s) = s^2 M + s D + E(s) (Kp + s Kd)            (backstepping)
   Q(s) = s^3 M + s^2 D + E(s) (Ki + s Kp + s^2 Kd)  (PID, one factor s per row for q),
   E(s) = diag(exp(-s T_i)). Roots are refined by Newton's method, s <- s - 1 / tr(Q^-1 Q'),
   which is free of the enormous scale of det Q.
2. Sampled data, exactly as the co-simulation runs it: the controller samples at t_k = k h, its
   command is held (ZOH) and delivered on channel i over [t_k + T_i, t_k + T_i + h). With
   T_i = (n_i + f_i) h the delivered input over a step is u[k - n_i - 1] for f_i h and u[k - n_i]
   for (1 - f_i) h; the vessel is discretised exactly (matrix exponential), the PID integral by the
   controller's rectangle rule, and the delay line is part of the state. The closed loop is then a
   finite linear map X[k+1] = A_cl X[k]; its eigenvalues lambda give s = log(lambda) / h.

Delay margins. Definitions used throughout (report and tests):

* **per-channel margin** of channel i: the smallest delay T_i > 0 on that channel alone (the other
  two channels undelayed) at which a closed-loop root reaches the imaginary axis; below it the loop
  is stable. For channel i alone the quasi-polynomial is a(s) + exp(-s T_i) b(s) (det is linear in
  row i of Q), so the crossings are the w > 0 with |a(jw)| = |b(jw)| and
  T_i = arg(-b(jw) / a(jw)) / w (mod 2 pi / w) -- the classical exact method (Walton and Marshall
  1987). For the decoupled surge loop this is phase margin / crossover frequency.
* **common-scaling margin** c*: the largest c such that the loop is stable for all delays s T_paper
  with 0 <= s < c; the delays at which it goes unstable are c* [15, 10, 12] s. Computed for the surge
  and the sway-yaw subsystem separately (the full loop's c* is the smaller), first on the sampled
  model (bisection of the spectral radius), then on the continuous one by Newton's method on
  (w, c) from the sampled estimate.

All margins are given for both models; the sampled one is the co-simulation's (about h / 2 smaller:
the zero-order hold acts like an extra half-step delay).

Compensated loops (the end of this module): the controller FMUs' predictor, observer and
robustness filter linearised about psi = 0 around the same laws, closed around a true vessel
(M_t, D_t) whose input delays c T may differ from the T the predictor assumes and whose
measurement reaches the controller l steps late; an exact finite linear map again
(:func:`compensated_closed_loop`), its stable ranges in c (per channel, common) and l
(:func:`compensated_ranges`, ``python orchestration/margins.py --compensated``). On the nominal
model with c = 1 it has the delay-free loop's roots (the predictor removes the delay), and it
reproduces the pure closed loop with the real predictor step for step (tests).
"""

from dataclasses import dataclass, field
import math

import numpy as np

from . import pid as _pid
from .bcfaa import BCFAAParams
from .predictor import zoh
from .vessel import D_PAPER, DELAY_PAPER, M_PAPER

DOF_NAMES = ("surge", "sway", "yaw")
SUBSYSTEMS = {"surge": (0,), "sway-yaw": (1, 2)}


@dataclass(frozen=True)
class LinearDesign:
    """A linear controller tau = -(Kp eta + Kd nu + Ki q), q_dot = eta, about psi = 0.

    Attributes
    ----------
    name : str
    Kp : (3, 3) ndarray  [N/m, N/m, N m/rad]
    Kd : (3, 3) ndarray  [N s/m, N s/m, N m s/rad]
    Ki : (3, 3) ndarray or None  [N/(m s), ...]; None: no integral state
    M, D : (3, 3) ndarray
        Plant (nominal model, eq. 44-45).
    """

    name: str
    Kp: np.ndarray
    Kd: np.ndarray
    Ki: np.ndarray = None
    M: np.ndarray = field(default_factory=lambda: M_PAPER.copy())
    D: np.ndarray = field(default_factory=lambda: D_PAPER.copy())

    def sub(self, dofs):
        """The design restricted to the DOFs ``dofs`` (a decoupled block)."""
        ix = np.ix_(dofs, dofs)
        return LinearDesign(self.name, self.Kp[ix], self.Kd[ix], None if self.Ki is None else self.Ki[ix],
                            self.M[ix], self.D[ix])

    @property
    def size(self):
        return self.Kp.shape[0]


def backstepping_design(params=None, M=M_PAPER, D=D_PAPER):
    """Plain backstepping law eq. 14 (theta = 0) linearised about psi = 0 (module docstring)."""
    p = params or BCFAAParams()
    K1, K2 = np.diag(p.K1), np.diag(p.K2)
    M, D = np.asarray(M, float), np.asarray(D, float)
    return LinearDesign("backstepping", np.eye(3) + K2 @ K1, M @ K1 + K2 - D, None, M, D)


def pid_design(gains="delay", M=M_PAPER, D=D_PAPER):
    """PID of eq. 41 with the gains of eq. 43 (``"delay"``) or eq. 42 (``"nodelay"``)."""
    if gains not in ("delay", "nodelay"):
        raise ValueError(f"gains must be 'delay' (eq. 43) or 'nodelay' (eq. 42), got {gains!r}")
    g = _pid.GAINS_DELAY if gains == "delay" else _pid.GAINS_NODELAY
    eq = 43 if gains == "delay" else 42
    return LinearDesign(f"pid_eq{eq}", np.diag(g["KP"]), np.diag(g["KD"]), np.diag(g["KI"]),
                        np.asarray(M, float), np.asarray(D, float))


def paper_designs():
    """The three designs the paper runs under the delay (and eq. 42 for comparison)."""
    return [backstepping_design(), pid_design("delay"), pid_design("nodelay")]


# ---- continuous time --------------------------------------------------------------------------------
def char_matrix(design, s, delays):
    """Q(s) and dQ/ds of the delayed loop (module docstring), complex (n, n) arrays."""
    T = np.asarray(delays, dtype=float)
    E = np.exp(-s * T)
    M, D, Kp, Kd = design.M, design.D, design.Kp, design.Kd
    if design.Ki is None:
        P, dP = s * s * M + s * D, 2 * s * M + D
        C, dC = Kp + s * Kd, Kd
    else:
        P, dP = s ** 3 * M + s * s * D, 3 * s * s * M + 2 * s * D
        C, dC = design.Ki + s * Kp + s * s * Kd, Kp + 2 * s * Kd
    Q = P + E[:, None] * C
    dQ = dP + (-T * E)[:, None] * C + E[:, None] * dC
    return Q, dQ


def newton_root(design, s0, delays, tol=1e-12, maxiter=60):
    """Refine a root of det Q(s) = 0 from ``s0`` by Newton's method; returns (s, converged)."""
    s = complex(s0)
    for _ in range(maxiter):
        Q, dQ = char_matrix(design, s, delays)
        try:
            g = np.trace(np.linalg.solve(Q, dQ))
        except np.linalg.LinAlgError:
            return s, True                      # exactly singular: s is a root
        if g == 0:
            return s, False
        ds = 1.0 / g
        s -= ds
        if abs(ds) <= tol * max(1.0, abs(s)):
            return s, True
    return s, False


def _row_replaced_det_ratio(design, w, i):
    """-b(jw)/a(jw) for channel i delayed alone: det Q = a + exp(-s T_i) b (module docstring)."""
    s = 1j * w
    Q, _ = char_matrix(design, s, np.zeros(design.size))     # P + C
    M, D, Kp, Kd = design.M, design.D, design.Kp, design.Kd
    if design.Ki is None:
        P = s * s * M + s * D
        C = Kp + s * Kd
    else:
        P = s ** 3 * M + s * s * D
        C = design.Ki + s * Kp + s * s * Kd
    Qa = Q.copy()
    Qa[i] = P[i]
    Qb = Q.copy()
    Qb[i] = C[i]
    return np.linalg.det(Qa), np.linalg.det(Qb)


def channel_margin_continuous(design, i, w_min=1e-5, w_max=1e2, n_grid=4001):
    """Exact per-channel delay margin of channel ``i`` (others undelayed), continuous time.

    Returns
    -------
    dict
        ``margin`` [s] (inf if no crossing; 0 if unstable without delay), ``w`` crossover
        frequency [rad/s], ``crossings`` list of (w, smallest T) for every crossing frequency.
    """
    if rightmost_roots_continuous(design, np.zeros(design.size))[0].real > 0:
        return {"margin": 0.0, "w": float("nan"), "crossings": []}
    w = np.logspace(math.log10(w_min), math.log10(w_max), n_grid)

    def g(wi):
        a, b = _row_replaced_det_ratio(design, wi, i)
        return math.log(abs(a)) - math.log(abs(b)) if a != 0 and b != 0 else -np.inf

    gv = np.array([g(x) for x in w])
    crossings = []
    for k in np.nonzero(np.diff(np.sign(gv)) != 0)[0]:
        lo, hi = w[k], w[k + 1]
        glo = gv[k]
        for _ in range(100):
            mid = math.sqrt(lo * hi)
            gm = g(mid)
            if (gm > 0) == (glo > 0):
                lo, glo = mid, gm
            else:
                hi = mid
        wc = math.sqrt(lo * hi)
        a, b = _row_replaced_det_ratio(design, wc, i)
        z = -a / b                                   # exp(-j w T) = -a/b on the crossing
        T = (-np.angle(z)) % (2 * math.pi) / wc
        crossings.append((wc, T))
    if not crossings:
        return {"margin": float("inf"), "w": float("nan"), "crossings": []}
    wc, T = min(crossings, key=lambda c: c[1])
    return {"margin": T, "w": wc, "crossings": crossings}


# ---- sampled data --------------------------------------------------------------------------------
def sampled_closed_loop(design, delays, h=0.1):
    """Exact sampled-data closed loop X[k+1] = A_cl X[k] with the delay line as states.

    State: [eta (n), nu (n), q (n, PID only), delay line of each channel (u_i[k-1], ...)].
    Delays may be any T_i >= 0 (fractional multiples of h are exact: see module docstring).

    Returns
    -------
    (d, d) ndarray
    """
    n = design.size
    T = np.asarray(delays, dtype=float)
    Minv = np.linalg.inv(design.M)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, n:] = -Minv @ design.D
    B = np.zeros((2 * n, n))
    B[n:] = Minv
    Phi, Gam = zoh(A, B, h)
    nq = 0 if design.Ki is None else n
    steps = np.floor(T / h + 1e-9).astype(int)
    frac = T / h - steps
    frac = np.where(frac < 1e-9, 0.0, frac)
    lengths = steps + (frac > 0)
    offs = 2 * n + nq + np.concatenate(([0], np.cumsum(lengths)[:-1]))
    dim = 2 * n + nq + int(lengths.sum())
    # command u_k = -F X_k (F acts on eta, nu, q)
    F = np.zeros((n, dim))
    F[:, :n] = design.Kp
    F[:, n:2 * n] = design.Kd
    if nq:
        F[:, 2 * n:2 * n + nq] = design.Ki

    def u_row(i, lag):
        """Row vector r with u_i[k - lag] = r @ X_k."""
        if lag == 0:
            return -F[i]
        r = np.zeros(dim)
        r[offs[i] + lag - 1] = 1.0
        return r

    Acl = np.zeros((dim, dim))
    Acl[:2 * n, :2 * n] = Phi
    for i in range(n):
        if frac[i] == 0.0:
            Acl[:2 * n] += np.outer(Gam[:, i], u_row(i, steps[i]))
        else:
            P1, G1 = zoh(A, B, frac[i] * h)
            P0, G0 = zoh(A, B, (1.0 - frac[i]) * h)
            Acl[:2 * n] += np.outer(G0[:, i], u_row(i, steps[i]))            # last (1-f) h
            Acl[:2 * n] += np.outer(P0 @ G1[:, i], u_row(i, steps[i] + 1))   # first f h
    if nq:
        Acl[2 * n:2 * n + nq, 2 * n:2 * n + nq] = np.eye(nq)
        Acl[2 * n:2 * n + nq, :n] = h * np.eye(n)
    for i in range(n):
        L = lengths[i]
        if L == 0:
            continue
        Acl[offs[i]] = -F[i]
        for j in range(1, L):
            Acl[offs[i] + j, offs[i] + j - 1] = 1.0
    return Acl


def sampled_roots(design, delays, h=0.1):
    """Continuous-equivalent roots s = log(lambda) / h of the sampled loop, rightmost first
    (lambda = 0 of the pure delay line dropped); upper half plane only (conjugates omitted)."""
    lam = np.linalg.eigvals(sampled_closed_loop(design, delays, h))
    lam = lam[np.abs(lam) > 1e-12]
    s = np.log(lam.astype(complex)) / h
    s = s[s.imag >= -1e-12]
    return s[np.argsort(-s.real)]


def spectral_radius(design, delays, h=0.1):
    return float(np.max(np.abs(np.linalg.eigvals(sampled_closed_loop(design, delays, h)))))


def rightmost_roots_continuous(design, delays, h=0.1, count=4):
    """Rightmost roots of the continuous quasi-polynomial: sampled roots refined by Newton.

    Returns the ``count`` rightmost distinct refined roots (upper half plane), each the continuous
    root nearest the corresponding sampled-data root.
    """
    seeds = sampled_roots(design, delays, h)
    out = []
    for s0 in seeds[: 4 * count]:
        s, ok = newton_root(design, s0, delays)
        if ok and s.imag >= -1e-9 and all(abs(s - r) > 1e-6 * max(1, abs(s)) for r in out):
            out.append(s)
        if len(out) >= count:
            break
    out = np.array(out)
    return out[np.argsort(-out.real)]


#: spectral radius above which a sampled loop counts as unstable: 1 + 1e-9 is Re s > 1e-8 1/s at
#: h = 0.1 s, above eigenvalue round-off and below every growth rate of interest (the PID's integral
#: modes sit at |lambda| = 1 - 5e-11, Re s = -5e-10 1/s, because KI is tiny)
UNSTABLE = 1.0 + 1e-9


def _first_unstable(f, x0, x_max, dx, tol=1e-6):
    """First x from x0 towards x_max (either side of x0) with f(x) > UNSTABLE (spectral radius),
    by a scan in steps of dx and bisection to ``tol``; f(x0) stable is assumed. inf if none found."""
    sign = 1.0 if x_max >= x0 else -1.0
    lo = x0
    x = x0
    while sign * (x_max - x) > 0:
        x = x + sign * dx
        if sign * (x - x_max) > 0:
            x = x_max
        if f(x) > UNSTABLE:
            hi = x
            while abs(hi - lo) > tol:
                mid = 0.5 * (lo + hi)
                if f(mid) > UNSTABLE:
                    hi = mid
                else:
                    lo = mid
            return 0.5 * (lo + hi)
        lo = x
    return float("inf")


def channel_margin_sampled(design, i, h=0.1, T_max=60.0, guess=None, tol=1e-5):
    """Per-channel delay margin of the sampled loop (channel ``i`` alone delayed) [s].

    The scan starts 1 s below ``guess`` (the continuous margin, the sampled one is about h / 2
    smaller) after checking stability there, in steps of h / 2; inf when beyond ``T_max`` (the
    sampled model's size grows as T / h).
    """
    def f(T):
        d = np.zeros(design.size)
        d[i] = T
        return spectral_radius(design, d, h)

    if f(0.0) > UNSTABLE:
        return 0.0
    if guess is not None and math.isfinite(guess) and guess > T_max:
        return float("inf")
    start = 0.0
    if guess is not None and math.isfinite(guess) and guess > 1.0 and f(guess - 1.0) <= UNSTABLE:
        start = guess - 1.0
    return _first_unstable(f, start, T_max, h / 2, tol)


def common_margin_sampled(design, delays=DELAY_PAPER, h=0.1, c_max=4.0, dc=0.01):
    """Common-scaling margin c* of the sampled loop: unstable first at c* ``delays``."""
    d0 = np.asarray(delays, dtype=float)
    return _first_unstable(lambda c: spectral_radius(design, c * d0, h), 0.0, c_max, dc, tol=1e-7)


def common_margin_continuous(design, c_guess, delays=DELAY_PAPER, h=0.1, maxiter=50):
    """Common-scaling margin of the continuous loop, by Newton on (w, c) with det Q(jw; c T) = 0
    from the sampled estimate ``c_guess``. Returns (c, w)."""
    d0 = np.asarray(delays, dtype=float)
    roots = sampled_roots(design, c_guess * d0, h)
    roots = roots[roots.imag > 1e-6]          # the crossing pair (not the slow real PID roots)
    w = float(roots[np.argmax(roots.real)].imag)
    c = float(c_guess)
    for _ in range(maxiter):
        s = 1j * w
        Q, dQ = char_matrix(design, s, c * d0)
        E = np.exp(-s * c * d0)
        dQ_dc = (-s * d0 * E)[:, None] * _controller_poly(design, s)
        try:
            Qi = np.linalg.inv(Q)
        except np.linalg.LinAlgError:
            break                                  # exactly singular: on the root
        gw = 1j * np.trace(Qi @ dQ)
        gc = np.trace(Qi @ dQ_dc)
        J = np.array([[gw.real, gc.real], [gw.imag, gc.imag]])
        dw, dcc = np.linalg.solve(J, np.array([-1.0, 0.0]))
        w, c = w + dw, c + dcc
        if abs(dw) < 1e-12 * max(1, abs(w)) and abs(dcc) < 1e-12 * max(1, abs(c)):
            break
    return c, w


def _controller_poly(design, s):
    """C(s) of Q(s) = P(s) + E(s) C(s)."""
    if design.Ki is None:
        return design.Kp + s * design.Kd
    return design.Ki + s * design.Kp + s * s * design.Kd


# ---- reports ---------------------------------------------------------------------------------
def margins_table(designs=None, delays=DELAY_PAPER, h=0.1):
    """All margins and the rightmost roots at ``delays`` for each design (a list of dicts).

    Per design: per-channel margins (continuous exact, sampled at h) with crossover frequencies,
    common-scaling margins per subsystem (sampled and continuous), and the rightmost roots at the
    paper's delays per subsystem (sampled s = log(lambda)/h, and the continuous root by Newton).
    """
    designs = designs or paper_designs()
    d0 = np.asarray(delays, dtype=float)
    out = []
    for des in designs:
        row = {"design": des.name, "channels": [], "subsystems": {}}
        for i, name in enumerate(DOF_NAMES):
            cm = channel_margin_continuous(des, i)
            row["channels"].append({"dof": name, "margin_continuous": cm["margin"], "w_c": cm["w"],
                                    "margin_sampled": channel_margin_sampled(des, i, h, guess=cm["margin"])})
        for sname, dofs in SUBSYSTEMS.items():
            sub = des.sub(list(dofs))
            dd = d0[list(dofs)]
            cs = common_margin_sampled(sub, dd, h)
            cc, wc = common_margin_continuous(sub, cs, dd, h) if math.isfinite(cs) else (float("inf"), float("nan"))
            rs = sampled_roots(sub, dd, h)[:3]
            rc = rightmost_roots_continuous(sub, dd, h, count=3)
            row["subsystems"][sname] = {"common_sampled": cs, "common_continuous": cc, "w_common": wc,
                                        "roots_sampled": rs, "roots_continuous": rc,
                                        "roots_nodelay": rightmost_roots_continuous(sub, 0 * dd, h, count=2)}
        out.append(row)
    return out


def growth_rate(t, y, t_start, t_end):
    """Exponential growth rate [1/s] of an oscillation y(t) on [t_start, t_end]: least-squares
    slope of log of its local maxima of |y| (the envelope)."""
    t = np.asarray(t)
    a = np.abs(np.asarray(y))
    keep = (t >= t_start) & (t <= t_end)
    t, a = t[keep], a[keep]
    pk = np.nonzero((a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:]))[0] + 1
    if len(pk) < 3:
        raise ValueError("too few peaks to fit a growth rate")
    slope, _ = np.polyfit(t[pk], np.log(a[pk]), 1)
    return float(slope)


# ---- compensated loops: predictor + nominal model + true plant ------------------------------------
# The predictor (dpcosim.predictor) linearised about psi = 0 is linear in the measurement, its
# command history and its observer state: x, y follow u, v (R(psi) = I), and its exact ZOH model of
# [psi, u, v, r] with the quadrature of R(psi) [u, v] is then the exact ZOH of the 6-state model
# eta_dot = nu, M0 nu_dot + D0 nu = u + w. The loop below is therefore the linearisation of the
# controller FMU with ``predictor = 1`` step for step (same ordering of the channels, same observer
# update), closed around a true plant (M_t, D_t) whose input delays c T_i may differ from the
# controller's assumed T_i and whose measurement reaches the controller l steps late.

@dataclass(frozen=True)
class CompensatedDesign:
    """A linear law with the predictor around it, as the controller FMU runs it.

    Attributes
    ----------
    name : str
    law : LinearDesign
        The law tau_j = -(Kp eta_j + Kd nu_j + Ki q)_j at channel j's predicted state
        (``law.M``, ``law.D`` are the predictor's nominal model).
    delays : (3,) ndarray
        Delays the controller assumes [s] (multiples of h).
    observer_time_constant : float or None
        T_w of the unmeasured-load observer [s]; None or inf: off.
    filter_time_constant : float
        T_f of the robustness filter on the prediction error [s] (0: none, the prediction starts
        from the measurement; dpcosim.predictor).
    """

    name: str
    law: LinearDesign
    delays: np.ndarray = field(default_factory=lambda: DELAY_PAPER.copy())
    observer_time_constant: float = 10.0
    filter_time_constant: float = 0.0


def _zoh6(M, D, tau):
    n = M.shape[0]
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, n:] = -np.linalg.solve(M, D)
    B = np.zeros((2 * n, n))
    B[n:] = np.linalg.inv(M)
    return zoh(A, B, tau)


def compensated_closed_loop(cdes, dofs=(0, 1, 2), true_delays=None, latency_steps=0, M_true=None,
                            D_true=None, h=0.1):
    """Exact sampled closed loop X[k+1] = A X[k] of a compensated design, linearised about psi = 0.

    Parameters
    ----------
    cdes : CompensatedDesign
    dofs : sequence of int
        The decoupled block to build (``(0,)`` surge, ``(1, 2)`` sway-yaw, or all three).
    true_delays : (len(dofs),) array_like, optional
        The plant's input delays [s] (any value >= 0: fractions of h are exact, as in
        :func:`sampled_closed_loop`); default the assumed ones.
    latency_steps : int
        Measurement latency l: the controller's measurement at t_k is the vessel state of t_(k-l).
    M_true, D_true : (3, 3) array_like, optional
        True vessel (default the predictor's nominal model); the rows/columns of ``dofs`` are used.
    h : float
        Communication step [s].

    Returns
    -------
    (d, d) ndarray
        State: plant [eta, nu] (2 n), measurements x[k-1..k-l] (2 n l), observer estimate w_hat
        (n, when the observer is on), one-step prediction x_hat[k|k-1] (2 n) and the observer's
        one-step prediction of nu (n), PID integral (n, when Ki is set), command history
        u[k-1..k-H] (n H, H >= 1).
    """
    dofs = list(dofs)
    n = len(dofs)
    law = cdes.law.sub(dofs)
    M0, D0 = law.M, law.D
    ix = np.ix_(dofs, dofs)
    Mt = M0 if M_true is None else np.asarray(M_true, float)[ix]
    Dt = D0 if D_true is None else np.asarray(D_true, float)[ix]
    na = np.asarray(cdes.delays, dtype=float)[dofs]
    n_ass = np.rint(na / h).astype(int)
    if np.any(np.abs(n_ass * h - na) > 1e-9 * np.maximum(1.0, na)):
        raise ValueError(f"assumed delays {na.tolist()} s are not multiples of h = {h} s")
    Tt = na.copy() if true_delays is None else np.asarray(true_delays, dtype=float)
    if Tt.shape != (n,) or np.any(Tt < 0):
        raise ValueError(f"true_delays must be {n} values >= 0 [s], got {true_delays!r}")
    st = np.floor(Tt / h + 1e-9).astype(int)
    fr = Tt / h - st
    fr = np.where(fr < 1e-9, 0.0, fr)
    l = int(latency_steps)
    if l < 0:
        raise ValueError(f"latency_steps must be >= 0, got {latency_steps!r}")
    Tw = cdes.observer_time_constant
    Tw = math.inf if Tw is None else float(Tw)
    a = 1.0 if Tw == 0 else (0.0 if math.isinf(Tw) else -math.expm1(-h / Tw))
    nq = 0 if law.Ki is None else n
    H = int(max(n_ass.max(), (st + (fr > 0)).max(), 1))
    # layout (without the observer its estimate is no state: it would stay 0, a spurious lambda = 1)
    nw = n if a > 0 else 0
    o_x, o_y = 0, 2 * n
    o_w = o_y + 2 * n * l
    o_p = o_w + nw
    o_q = o_p + 3 * n
    o_u = o_q + nq
    dim = o_u + n * H

    def e(i):
        r = np.zeros(dim)
        r[i] = 1.0
        return r

    def hist(i, lag):
        """Row of u_i[k - lag], lag >= 1."""
        return e(o_u + (lag - 1) * n + i)

    Phi0, Gam0 = _zoh6(M0, D0, h)
    Phit, Gamt = _zoh6(Mt, Dt, h)
    Gnu_inv = np.linalg.inv(Gam0[n:])
    # the measurement the controller gets at t_k
    Y = np.eye(dim)[o_x:o_x + 2 * n] if l == 0 else np.eye(dim)[o_y + 2 * n * (l - 1): o_y + 2 * n * l]
    What = np.eye(dim)[o_w:o_w + nw] if nw else np.zeros((n, dim))
    Xh = np.eye(dim)[o_p:o_p + 2 * n]                   # one-step prediction x_hat[k|k-1]
    NuP = np.eye(dim)[o_p + 2 * n:o_p + 3 * n]          # the observer's one-step prediction of nu
    W = What + a * Gnu_inv @ (Y[n:] - NuP)              # observe(): the estimate at t_k
    Tf = float(cdes.filter_time_constant)
    beta = 1.0 if Tf == 0 else -math.expm1(-h / Tf)
    Xf = Xh + beta * (Y - Xh)                           # filtered state the prediction starts from
    # predictions, levels ascending (Predictor.command); Phi0^m and the response to w
    Nmax = int(n_ass.max())
    Ppow = [np.eye(2 * n)]
    for _ in range(Nmax):
        Ppow.append(Phi0 @ Ppow[-1])
    tau = np.zeros((n, dim))
    P = [None] * n
    Q = np.eye(dim)[o_q:o_q + nq] if nq else None
    done = np.zeros(n, dtype=bool)
    for level in np.unique(n_ass):
        chans = np.flatnonzero(n_ass == level)
        Z = Ppow[level] @ Xf
        for m in range(level):
            U = np.zeros((n, dim))
            for i in range(n):
                U[i] = hist(i, n_ass[i] - m) if m < n_ass[i] else tau[i]
            Z = Z + Ppow[level - 1 - m] @ Gam0 @ (U + W)
        for j in chans:
            P[j] = Z
            row = -(law.Kp[j] @ Z[:n] + law.Kd[j] @ Z[n:])
            if nq:
                row = row - law.Ki[j] @ Q
            tau[j] = row
        done[chans] = True
    A = np.zeros((dim, dim))
    # plant: delivered input on channel i over [t_k, t_k + h), true delay st_i + fr_i steps
    A[o_x:o_x + 2 * n] = Phit @ np.eye(dim)[o_x:o_x + 2 * n]

    def u_lag(i, lag):
        return tau[i] if lag == 0 else hist(i, lag)

    for i in range(n):
        if fr[i] == 0.0:
            A[o_x:o_x + 2 * n] += np.outer(Gamt[:, i], u_lag(i, st[i]))
        else:
            P1, G1 = _zoh6(Mt, Dt, fr[i] * h)
            P0, G0 = _zoh6(Mt, Dt, (1.0 - fr[i]) * h)
            A[o_x:o_x + 2 * n] += np.outer(G0[:, i], u_lag(i, st[i]))
            A[o_x:o_x + 2 * n] += np.outer(P0 @ G1[:, i], u_lag(i, st[i] + 1))
    # measurement line
    if l:
        A[o_y:o_y + 2 * n] = np.eye(dim)[o_x:o_x + 2 * n]
        for j in range(1, l):
            A[o_y + 2 * n * j: o_y + 2 * n * (j + 1)] = np.eye(dim)[o_y + 2 * n * (j - 1): o_y + 2 * n * j]
    # observer: w_hat <- W; nu_pred <- Phi0_nu y + Gam0_nu (u[k - n_ass] + W) (Predictor.update)
    if nw:
        A[o_w:o_w + n] = W
    Dlv = np.array([u_lag(i, n_ass[i]) for i in range(n)])
    A[o_p:o_p + 2 * n] = Phi0 @ Xf + Gam0 @ (Dlv + W)
    A[o_p + 2 * n:o_p + 3 * n] = Phi0[n:] @ Y + Gam0[n:] @ (Dlv + W)
    if nq:
        # component j adds h e_j at the pose predicted to T_j (predictor.pid_integral_step)
        A[o_q:o_q + nq] = Q + h * np.array([P[j][j] for j in range(n)])
    # command history
    A[o_u:o_u + n] = tau
    if H > 1:
        A[o_u + n:o_u + n * H] = np.eye(dim)[o_u:o_u + n * (H - 1)]
    return A


def compensated_spectral_radius(cdes, dofs, c=1.0, latency_steps=0, M_true=None, D_true=None, h=0.1,
                                channel=None):
    """Spectral radius of :func:`compensated_closed_loop` with the true delays c T (all channels of
    ``dofs``, or only ``channel``, an index into ``dofs``, with the others at T)."""
    T = np.asarray(cdes.delays, dtype=float)[list(dofs)]
    true = T.copy()
    if channel is None:
        true = c * T
    else:
        true[channel] = c * T[channel]
    A = compensated_closed_loop(cdes, dofs, true, latency_steps, M_true, D_true, h)
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def _edge(f, x_stable, x_far, dx, tol):
    """First x from ``x_stable`` towards ``x_far`` with f(x) > UNSTABLE (scan by dx, then
    bisection to ``tol``); None when f stays stable up to ``x_far``."""
    x = _first_unstable(f, x_stable, x_far, dx, tol)
    return None if math.isinf(x) else x


def compensated_ranges(cdes, M_true=None, D_true=None, h=0.1, c_min=0.5, c_max=1.5, dc=0.1, tol=2e-3,
                       max_latency_steps=10):
    """Stable ranges of a compensated design, linearised (:func:`compensated_closed_loop`).

    Returns
    -------
    dict
        ``nominal_radius``: spectral radius at c = 1, no latency (unstable designs get no ranges);
        ``channels``: per DOF (true delay c T_i on that channel alone, the others at T) the stable
        interval (c_lo, c_hi) around c = 1, an end None when the loop is still stable at ``c_min`` /
        ``c_max``; ``common``: the same with every channel at c T (the smaller interval of the two
        decoupled blocks, surge and sway-yaw); ``latency``: the largest stable measurement latency
        [s] at c = 1 (multiples of h, scanned up to ``max_latency_steps``; None: stable up to there).
    """
    blocks = list(SUBSYSTEMS.values())
    out = {"channels": {}, "common": None, "latency": None}
    rad = max(compensated_spectral_radius(cdes, b, 1.0, 0, M_true, D_true, h) for b in blocks)
    out["nominal_radius"] = rad
    if rad > UNSTABLE:
        return out

    def interval(f):
        return (_edge(f, 1.0, c_min, dc, tol), _edge(f, 1.0, c_max, dc, tol))

    for i, name in enumerate(DOF_NAMES):
        b = [blk for blk in blocks if i in blk][0]
        ch = list(b).index(i)
        out["channels"][name] = interval(
            lambda c: compensated_spectral_radius(cdes, b, c, 0, M_true, D_true, h, channel=ch))
    ends = [interval(lambda c, b=b: compensated_spectral_radius(cdes, b, c, 0, M_true, D_true, h)) for b in blocks]
    lo = [e[0] for e in ends if e[0] is not None]
    hi = [e[1] for e in ends if e[1] is not None]
    out["common"] = (max(lo) if lo else None, min(hi) if hi else None)
    for l in range(1, max_latency_steps + 1):
        if max(compensated_spectral_radius(cdes, b, 1.0, l, M_true, D_true, h) for b in blocks) > UNSTABLE:
            out["latency"] = (l - 1) * h
            break
    return out


def compensated_designs():
    """The compensated designs of the catalogue: BCFAA (plain backstepping, theta = 0) and the PID of
    eq. 43, each with the predictor as first shipped (``unfiltered``: T_w = 10 s, no filter) and with
    the robust options (dpcosim.predictor.ROBUST)."""
    from .predictor import ROBUST, UNFILTERED

    out = []
    for law in (backstepping_design(), pid_design("delay")):
        for tag, opts in (("unfiltered", UNFILTERED), ("robust", ROBUST)):
            out.append(CompensatedDesign(f"{law.name}+predictor ({tag})", law,
                                         observer_time_constant=opts["observer_time_constant"],
                                         filter_time_constant=opts["filter_time_constant"]))
    return out
