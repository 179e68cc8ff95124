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
    """Smallest x in (x0, x_max] with f(x) > UNSTABLE (spectral radius), by scan and bisection;
    f(x0) stable is assumed. inf if none found."""
    lo = x0
    x = x0
    while x < x_max:
        x = min(x + dx, x_max)
        if f(x) > UNSTABLE:
            hi = x
            while hi - lo > tol:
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
