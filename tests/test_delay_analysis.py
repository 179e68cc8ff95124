"""Delay analysis of the paper's designs (dpcosim.delay_analysis) against independent truth.

* The decoupled surge loop, by hand: crossover of |L(jw)| = 1 from numpy polynomial roots, margin =
  phase margin / w_c (no code path of the module).
* The sampled-data closed-loop matrix against the pure nonlinear simulation (the surge-only motion
  of the nonlinear model with psi = y = 0 is exactly linear).
* Growth rates of the uncompensated delayed loops in the nonlinear simulation against the real part
  of the rightmost root.
* SPEC section 5's claims (the paper's designs are unstable under T = 15 / 10 / 12 s; the delay
  margins) on a sampled loop built in this file from M, D and the gains typed from the paper (ZOH
  by scipy's expm, the delay as a shift register): its spectral radius, and the code's sampled
  margins confirmed to one step.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from dpcosim import closed_loop as cl
from dpcosim import delay_analysis as da


def surge_margin_by_hand(M, D, kp, kd, ki=0.0):
    """Delay margin of L(s) = (ki + kp s + kd s^2) / (s^2 (M s + D)) (PID) or (kp + kd s)/(s (M s + D))
    (PD, ki = 0 and the polynomial one degree lower), from |L(jw)| = 1 in W = w^2."""
    if ki == 0.0:
        # |kp + j w kd|^2 = w^2 (M^2 w^2 + D^2):  M^2 W^2 + (D^2 - kd^2) W - kp^2 = 0
        W = np.roots([M * M, D * D - kd * kd, -kp * kp])
        L = lambda s: (kp + kd * s) / (s * (M * s + D))
    else:
        # |ki - kd W + j w kp|^2 = W^2 (M^2 W + D^2)
        W = np.roots([M * M, D * D - kd * kd, 2 * ki * kd - kp * kp, -ki * ki])
        L = lambda s: (ki + kp * s + kd * s * s) / (s * s * (M * s + D))
    W = W[(abs(W.imag) < 1e-9 * abs(W)) & (W.real > 0)].real
    margins = []
    for w in np.sqrt(W):
        pm = (math.pi + np.angle(L(1j * w))) % (2 * math.pi)
        margins.append((pm / w, w))
    return min(margins)


@pytest.mark.parametrize("design", ["backstepping", "pid_eq43", "pid_eq42"])
def test_surge_margin_matches_phase_margin_over_crossover(design, paper):
    M, D = paper.M[0, 0], paper.D[0, 0]
    if design == "backstepping":
        kp = 1.0 + paper.K2[0] * paper.K1[0]
        kd = M * paper.K1[0] + paper.K2[0] - D       # eq. 14 linearised: D nu cancels damping
        truth, wc = surge_margin_by_hand(M, D, kp, kd)
        des = da.backstepping_design()
    else:
        sfx = "_delay" if design == "pid_eq43" else ""
        truth, wc = surge_margin_by_hand(M, D, getattr(paper, "KP" + sfx)[0], getattr(paper, "KD" + sfx)[0],
                                         getattr(paper, "KI" + sfx)[0])
        des = da.pid_design("delay" if design == "pid_eq43" else "nodelay")
    got = da.channel_margin_continuous(des, 0)
    assert got["margin"] == pytest.approx(truth, rel=1e-8)
    assert got["w"] == pytest.approx(wc, rel=1e-8)
    # the co-simulation's sampled loop: the zero-order hold costs about half a step
    sampled = da.channel_margin_sampled(des, 0, h=0.1, guess=got["margin"])
    assert sampled == pytest.approx(truth - 0.05, abs=0.01)


# ---- SPEC section 5's claims, against a sampled loop built here from the typed paper ---------------
# eq. 44-45, typed again
M_T = np.array([[9.1948e7, 0.0, 0.0], [0.0, 9.1948e7, 9.6979e8], [0.0, 9.6979e8, 1.0724e11]])
D_T = np.array([[1.5073e6, 0.0, 0.0], [0.0, 8.1687e6, 9.6979e8], [0.0, 9.6979e8, 1.2568e11]])
K1_T, K2_T = np.diag([0.1, 0.2, 0.3]), 1e8 * np.diag([1.0, 1.0, 100.0])      # eq. 8, eq. 14
# Eq. 14 (theta = 0, eta_d = 0) linearised about psi = 0, R = I: alpha1 = -K1 eta, alpha1_dot = -K1 nu,
# z2 = nu + K1 eta, so tau = -M K1 nu + D nu - eta - K2 (nu + K1 eta) = -(I + K2 K1) eta - (M K1 + K2 - D) nu.
TYPED_DESIGNS = {
    "backstepping": (np.eye(3) + K2_T @ K1_T, M_T @ K1_T + K2_T - D_T, None),
    # eq. 41 (sign corrected) linearised: tau = -(KP eta + KD nu + KI q), q_dot = eta; eq. 43 and eq. 42
    "pid_eq43": (np.diag([4.6e5, 14.2e5, 8.1e8]), np.diag([3.0e6, 7.4e6, 3.5e9]), np.diag([10.0, 0.5, 0.4])),
    "pid_eq42": (np.diag([6.5e5, 7.5e5, 6.5e8]), np.diag([3.5e6, 10.5e6, 7e9]), np.diag([1e1, 1e1, 10.1])),
}


def typed_sampled_loop(design, dofs, steps, h=0.1):
    """The co-simulation's loop at t_k = k h on the DOFs ``dofs``, written out here: the vessel
    M nu_dot + D nu = tau (eta_dot = nu) with tau held over each step (ZOH, scipy's expm of the
    augmented matrix), the controller's command u_k = -(Kp eta_k + Kd nu_k + Ki q_k) (q_{k+1} =
    q_k + h eta_k, the rectangle rule), and the thrust of channel i delayed by ``steps[i]`` whole
    steps (a shift register per channel). ``design``: a key of TYPED_DESIGNS (the paper's M, D), or
    a tuple (Kp, Kd, Ki, M, D). Returns the one-step matrix of
    [eta, nu, q, u_{k-1} .. u_{k-n_i} per channel]."""
    if isinstance(design, str):
        Kp, Kd, Ki = TYPED_DESIGNS[design]
        M, D = M_T, D_T
    else:
        Kp, Kd, Ki, M, D = design
    ix = np.ix_(dofs, dofs)
    Kp, Kd, M, D = Kp[ix], Kd[ix], M[ix], D[ix]
    Ki = None if Ki is None else Ki[ix]
    n = len(dofs)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, n:] = -np.linalg.solve(M, D)
    B = np.vstack((np.zeros((n, n)), np.linalg.inv(M)))
    aug = np.zeros((3 * n, 3 * n))
    aug[:2 * n, :2 * n], aug[:2 * n, 2 * n:] = A * h, B * h
    E = expm(aug)
    Phi, Gam = E[:2 * n, :2 * n], E[:2 * n, 2 * n:]
    nq = 0 if Ki is None else n
    base = 2 * n + nq
    start = base + np.concatenate(([0], np.cumsum(steps)[:-1])).astype(int)
    dim = base + int(np.sum(steps))
    F = np.zeros((n, dim))                       # u_k = F z_k
    F[:, :n], F[:, n:2 * n] = -Kp, -Kd
    if nq:
        F[:, 2 * n:base] = -Ki
    Acl = np.zeros((dim, dim))
    Acl[:2 * n, :2 * n] = Phi
    for i in range(n):
        if steps[i] == 0:                        # the thrust of this step is this step's command
            applied = F[i]
        else:                                    # ... or the one of steps[i] steps ago (last register)
            applied = np.zeros(dim)
            applied[start[i] + steps[i] - 1] = 1.0
            Acl[start[i]] = F[i]                 # the register takes u_k, the others shift by one
            for j in range(1, steps[i]):
                Acl[start[i] + j, start[i] + j - 1] = 1.0
        Acl[:2 * n] += np.outer(Gam[:, i], applied)
    if nq:
        Acl[2 * n:base, 2 * n:base] = np.eye(n)
        Acl[2 * n:base, :n] = h * np.eye(n)
    return Acl


def rho(design, dofs, steps):
    return float(np.abs(np.linalg.eigvals(typed_sampled_loop(design, dofs, steps))).max())


@pytest.mark.parametrize("design", ["backstepping", "pid_eq43", "pid_eq42"])
def test_spec_section5_claims_against_a_typed_sampled_loop(design):
    """SPEC 5: under the paper's T = 15 / 10 / 12 s, the backstepping law (margins about 1.3 s in
    surge and sway) and the PID of eq. 43 (about 7 s in surge) are unstable. Checked on the sampled
    loop typed above from the paper's M, D and gains, and the code's analysis held to it."""
    des = da.backstepping_design() if design == "backstepping" else \
        da.pid_design("delay" if design == "pid_eq43" else "nodelay")
    T = {(0,): [150], (1, 2): [100, 120]}                   # the paper's T in steps of h = 0.1 s
    for dofs, steps in T.items():
        r0, r = rho(design, list(dofs), [0] * len(dofs)), rho(design, list(dofs), steps)
        assert r0 < 1.0, f"{design} {dofs}: unstable without delay (spectral radius {r0})"
        assert r > 1.0, f"{design} {dofs}: stable under the paper's delay (spectral radius {r})"
        # the code's sampled loop is this one (its spectral radius, from its own construction)
        got = da.spectral_radius(des.sub(list(dofs)), np.array(steps) * 0.1)
        assert got == pytest.approx(r, rel=1e-9), (design, dofs, got, r)
    # per-channel margins (that channel alone delayed), to one step, and the code's within that step
    margins = {}
    for dof in (0, 1):
        # the code's sampled margin (its scan starts 1 s below the guess, only to be quick)
        guess = {"backstepping": (1.3, 1.0), "pid_eq43": (9.0, 4.9), "pid_eq42": (7.0, 8.4)}[design][dof]
        code = da.channel_margin_sampled(des, dof, guess=guess)
        n = int(math.floor(code / 0.1 + 1e-9))
        dofs = [0] if dof == 0 else [1, 2]
        steps = [0] * len(dofs)
        steps[dofs.index(dof)] = n
        stable = rho(design, dofs, steps)
        steps[dofs.index(dof)] = n + 1
        unstable = rho(design, dofs, steps)
        # the typed loop survives n steps of delay on this channel alone and not n + 1
        assert stable <= 1.0 + 1e-12 < unstable, (design, dof, code, stable, unstable)
        margins[dof] = n
    print(f"\n{design}: the typed sampled loop survives a surge delay of {margins[0] * 0.1:.1f} s and a sway "
          f"delay of {margins[1] * 0.1:.1f} s, not {margins[0] * 0.1 + 0.1:.1f} / {margins[1] * 0.1 + 0.1:.1f} s")
    # SPEC's figures: backstepping about 1.3 s in surge and sway, far below T_x = 15 s and T_y = 10 s;
    # PID eq. 43 below T_x in surge (about 9 s measured, not SPEC's 7 s, which is eq. 42's surge
    # margin) and below T_y = 10 s in sway too
    surge, sway = margins[0] * 0.1, margins[1] * 0.1
    if design == "backstepping":
        assert 1.0 <= surge <= 1.5 and 0.8 <= sway <= 1.5, (surge, sway)
    elif design == "pid_eq43":
        assert 8.5 <= surge <= 9.5 < 15.0 and sway < 10.0, (surge, sway)
    else:
        assert 6.5 <= surge <= 7.5, surge


def test_continuous_roots_solve_the_quasi_polynomial():
    des = da.backstepping_design().sub([1, 2])
    T = da.DELAY_PAPER[[1, 2]]
    for s in da.rightmost_roots_continuous(des, T, count=3):
        Q, _ = da.char_matrix(des, s, T)
        # det Q relative to the product of its row norms: a root makes Q singular
        assert abs(np.linalg.det(Q)) / np.prod(np.linalg.norm(Q, axis=1)) < 1e-9


def test_common_scaling_margin_is_a_crossing():
    des = da.backstepping_design().sub([0])
    cs = da.common_margin_sampled(des, da.DELAY_PAPER[[0]])
    cc, w = da.common_margin_continuous(des, cs, da.DELAY_PAPER[[0]])
    # surge alone: the common-scaling margin times 15 s is the per-channel margin
    assert cc * 15.0 == pytest.approx(da.channel_margin_continuous(da.backstepping_design(), 0)["margin"], rel=1e-8)
    assert cs * 15.0 == pytest.approx(da.channel_margin_sampled(da.backstepping_design(), 0, guess=1.28), abs=1e-4)


def test_sampled_matrix_reproduces_the_nonlinear_simulation():
    """Surge-only motion (psi = y = 0) of the nonlinear model is linear: the sampled closed-loop map
    with the delay line must reproduce the simulation exactly (to RK4 error)."""
    T = [15.0, 10.0, 12.0]
    run = cl.simulate(cl.BCFAAController(cl.bcfaa.BCFAAParams(gamma=np.zeros(3))), "none", T,
                      stop_time=60.0, eta0=[1e-3, 0.0, 0.0], diverge_limit=1e30)
    A = da.sampled_closed_loop(da.backstepping_design().sub([0]), [15.0], h=0.1)
    X = np.zeros(A.shape[0])
    X[0] = 1e-3
    xs = [X[0]]
    for _ in range(600):
        X = A @ X
        xs.append(X[0])
    xs = np.array(xs)
    assert np.max(np.abs(xs - run["x"][:, 0])) < 1e-9 * np.max(np.abs(xs))


@pytest.mark.parametrize("case", ["backstepping_surge", "backstepping_swayyaw", "pid43_surge"])
def test_uncompensated_growth_rate_matches_rightmost_root(case):
    T = [15.0, 10.0, 12.0]
    if case.startswith("backstepping"):
        ctrl = cl.BCFAAController(cl.bcfaa.BCFAAParams(gamma=np.zeros(3)))   # theta = 0: the linearised law
        des = da.backstepping_design()
    else:
        ctrl = cl.PIDController.paper("delay")
        des = da.pid_design("delay")
    if case.endswith("surge"):
        dofs, eta0, col = [0], [1e-6, 0.0, 0.0], 0
        window = (100.0, 300.0) if case.startswith("backstepping") else (300.0, 900.0)
    else:
        dofs, eta0, col = [1, 2], [0.0, 1e-10, 1e-12], 1
        window = (40.0, 120.0)
    run = cl.simulate(ctrl, "none", T, stop_time=window[1], eta0=eta0, diverge_limit=1e30)
    assert not run["diverged"]
    rate = da.growth_rate(run["t"], run["x"][:, col], *window)
    root = da.sampled_roots(des.sub(dofs), np.asarray(T)[dofs])[0]
    assert rate == pytest.approx(root.real, rel=0.05)
    assert root.real > 0


def test_uncompensated_paper_designs_diverge_from_the_paper_initial_state():
    T = [15.0, 10.0, 12.0]
    run = cl.simulate(cl.BCFAAController(), "none", T, stop_time=400.0)
    assert run["diverged"] or np.nanmax(np.abs(run["e"][:, :2])) > 100.0


# ---- closed forms of small delayed loops (mutation pass 3) ------------------------------------------
def _design(M, D, Kp, Kd, Ki=None, name="test"):
    f = lambda x: None if x is None else np.atleast_2d(np.asarray(x, dtype=float))
    return da.LinearDesign(name, f(Kp), f(Kd), f(Ki), f(M), f(D))


def _lambert_roots(m, d, k, T, branches):
    """Roots of m s + d + k exp(-s T) = 0: s = -d/m + W_j(-(k T / m) exp(d T / m)) / T (Lambert W,
    scipy), i.e. of the delayed velocity loop m nu_dot + d nu = -k nu(t - T)."""
    from scipy.special import lambertw

    return [-d / m + complex(lambertw(-(k * T / m) * math.exp(d * T / m), j)) / T for j in branches]


@pytest.mark.parametrize("pid", [False, True], ids=["pd", "pid"])
def test_characteristic_matrix_is_the_typed_quasi_polynomial_and_its_derivative(pid):
    """Q(s) of a coupled 3-DOF loop typed here from the module docstring's definition (row i of the
    controller term delayed by exp(-s T_i): the thrust of channel i), and dQ/ds against a central
    finite difference of Q (no formula of the code)."""
    rng = np.random.default_rng(7)
    M = np.array([[2.0, 0.0, 0.0], [0.0, 3.0, 0.5], [0.0, 0.5, 4.0]])
    D = np.array([[0.3, 0.0, 0.0], [0.0, 0.4, 0.1], [0.0, 0.2, 0.6]])
    Kp, Kd = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    Ki = rng.normal(size=(3, 3)) if pid else None
    des = da.LinearDesign("t", Kp, Kd, Ki, M, D)
    T = np.array([1.5, 0.7, 2.2])
    for s in (0.3 + 0.8j, -0.2 + 2.0j, 1.1 - 0.4j):
        E = np.diag(np.exp(-s * T))
        if pid:
            typed = s ** 3 * M + s ** 2 * D + E @ (Ki + s * Kp + s ** 2 * Kd)
        else:
            typed = s ** 2 * M + s * D + E @ (Kp + s * Kd)
        Q, dQ = da.char_matrix(des, s, T)
        assert np.allclose(Q, typed, rtol=1e-13, atol=1e-13)
        eps = 1e-6
        fd = (da.char_matrix(des, s + eps, T)[0] - da.char_matrix(des, s - eps, T)[0]) / (2 * eps)
        assert np.allclose(dQ, fd, rtol=1e-7, atol=1e-7)
        fdi = (da.char_matrix(des, s + 1j * eps, T)[0] - da.char_matrix(des, s - 1j * eps, T)[0]) / (2j * eps)
        assert np.allclose(dQ, fdi, rtol=1e-7, atol=1e-7)       # analytic: the same along jw


@pytest.mark.parametrize("pid", [False, True], ids=["pd", "pid"])
def test_newton_finds_the_lambert_w_roots_of_a_delayed_velocity_loop(pid):
    """m nu_dot + d nu = -k nu(t - T) (Kp = 0, Ki = 0): det Q = s^a (m s + d + k exp(-s T)), whose
    roots are Lambert W's branches. Newton from 2 % off converges to each."""
    m, d, k, T = 1.0, 0.2, 1.0, 2.0
    des = _design(m, d, 0.0, k, 0.0 if pid else None)
    for s_true in _lambert_roots(m, d, k, T, (0, 1, 2)):
        s, ok = da.newton_root(des, s_true * 1.02, [T])
        assert ok
        assert s == pytest.approx(s_true, abs=1e-10)


def test_newton_reports_an_exact_root_and_a_failure():
    """At an exact root (s = 0 of det Q = s (m s + d + k e^(-sT)): Q(0) is singular) Newton stops
    there; with one iteration from far away it reports no convergence."""
    des = _design(1.0, 0.2, 0.0, 1.0)
    assert da.newton_root(des, 0.0, [2.0]) == (0.0, True)
    s_true = _lambert_roots(1.0, 0.2, 1.0, 2.0, (0,))[0]
    s, ok = da.newton_root(des, s_true + 0.3, [2.0], maxiter=1)
    assert not ok and abs(s - s_true) > 1e-6
    s, ok = da.newton_root(des, s_true + 0.3, [2.0])        # the default iterations reach it
    assert ok and s == pytest.approx(s_true, abs=1e-10)


def test_rightmost_roots_are_the_lambert_roots_in_order():
    """The same loop, unstable (Re W_0 > 0): the rightmost continuous roots are, in order, the
    principal Lambert root, the integrator's s = 0 and the next branch; ``count`` caps the list."""
    m, d, k, T = 1.0, 0.2, 1.0, 2.0
    des = _design(m, d, 0.0, k)
    w0, w1 = _lambert_roots(m, d, k, T, (0, 1))
    got = da.rightmost_roots_continuous(des, [T], count=3)
    assert len(got) == 3
    assert got[0] == pytest.approx(w0, abs=1e-9) and w0.real > 0
    assert abs(got[1]) < 1e-9
    assert got[2] == pytest.approx(w1, abs=1e-9)
    assert np.all(got.imag >= 0)
    two = da.rightmost_roots_continuous(des, [T], count=2)
    assert len(two) == 2 and two[0] == pytest.approx(w0, abs=1e-9)
    assert len(da.rightmost_roots_continuous(des, [T])) == 4          # default count: 4


def fine_grid_run(des, delays, h, m, eta0, steps):
    """The sampled loop simulated on a grid m times finer than h, written out here: the controller
    samples at t_k = k h (u_k = -(Kp eta_k + Kd nu_k + Ki q_k), q_(k+1) = q_k + h eta_k), holds u_k
    for h, and channel i receives it over [t_k + T_i, t_k + T_i + h) (T_i a multiple of h / m, so
    the delivered input is constant on each fine step); the vessel by scipy's expm on each fine step.
    Returns eta(t_k), k = 0..steps."""
    n = des.size
    dt = h / m
    shift = np.rint(np.asarray(delays) / dt).astype(int)
    assert np.allclose(shift * dt, delays)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, n:] = -np.linalg.solve(des.M, des.D)
    aug = np.zeros((3 * n, 3 * n))
    aug[:2 * n, :2 * n] = A * dt
    aug[n:2 * n, 2 * n:] = np.linalg.inv(des.M) * dt
    E = expm(aug)
    Phi, Gam = E[:2 * n, :2 * n], E[:2 * n, 2 * n:]
    x = np.concatenate((np.asarray(eta0, float), np.zeros(n)))
    q = np.zeros(n)
    cmds = []
    out = [x[:n].copy()]
    for k in range(steps):
        u = -(des.Kp @ x[:n] + des.Kd @ x[n:] + (0.0 if des.Ki is None else des.Ki @ q))
        cmds.append(u)
        q = q + h * x[:n]
        for r in range(m):
            j = k * m + r                                  # fine step [j dt, (j + 1) dt)
            src = (j - shift) // m                         # the command each channel receives
            tau = np.array([cmds[src[i]][i] if src[i] >= 0 else 0.0 for i in range(n)])
            x = Phi @ x + Gam @ tau
        out.append(x[:n].copy())
    return np.array(out)


@pytest.mark.parametrize("pid", [False, True], ids=["pd", "pid"])
def test_sampled_loop_with_fractional_delays_matches_a_fine_grid_simulation(pid):
    """Delays that are not multiples of h (0.35 h, 1.6 h, 2.05 h: each with a fraction; and 0 and a
    whole 2 h in a second case), a coupled sway-yaw-like block: A_cl^k X0 against the fine-grid run."""
    M = np.array([[2.0, 0.0, 0.0], [0.0, 3.0, 0.5], [0.0, 0.5, 4.0]])
    D = np.array([[0.3, 0.0, 0.0], [0.0, 0.4, 0.1], [0.0, 0.2, 0.6]])
    Kp = np.array([[1.0, 0.0, 0.0], [0.0, 1.5, 0.2], [0.0, 0.1, 2.0]])
    Kd = np.array([[1.5, 0.0, 0.0], [0.0, 2.0, 0.3], [0.0, 0.2, 2.5]])
    des = da.LinearDesign("t", Kp, Kd, 0.05 * np.eye(3) if pid else None, M, D)
    h, eta0, steps = 0.5, [1.0, -0.5, 0.3], 60
    for delays in ([0.175, 0.8, 1.025], [0.0, 1.0, 0.325]):
        A = da.sampled_closed_loop(des, delays, h)
        nq = 3 if pid else 0
        # states: eta, nu, q, then per channel ceil(T_i / h) delay-line entries
        assert A.shape[0] == 6 + nq + int(np.sum(np.ceil(np.asarray(delays) / h - 1e-9)))
        X = np.zeros(A.shape[0])
        X[:3] = eta0
        got = [X[:3].copy()]
        for _ in range(steps):
            X = A @ X
            got.append(X[:3].copy())
        truth = fine_grid_run(des, delays, h, 40, eta0, steps)
        assert np.max(np.abs(truth)) > 0.1
        assert np.max(np.abs(np.array(got) - truth)) < 1e-10, delays


def test_sampled_roots_are_the_logarithms_of_the_typed_loops_eigenvalues():
    """sampled_roots / spectral_radius against the typed loop (eq. 44-45 and eq. 14 typed above):
    s = log(lambda) / h, upper half plane, the delay line's lambda = 0 dropped, rightmost first."""
    des = da.backstepping_design().sub([1, 2])
    Acl = typed_sampled_loop("backstepping", [1, 2], [3, 5])
    lam = np.linalg.eigvals(Acl)
    truth = np.log(lam[np.abs(lam) > 1e-12].astype(complex)) / 0.1
    truth = truth[truth.imag >= 0]
    got = da.sampled_roots(des, [0.3, 0.5])
    assert len(got) == len(truth)
    assert np.all(np.diff(got.real) <= 0)
    for r in truth:
        assert np.min(np.abs(got - r)) < 1e-9
    assert da.spectral_radius(des, [0.3, 0.5]) == pytest.approx(np.max(np.abs(lam)), rel=1e-12)
    # a different step: the same continuous delays, the loop typed at h = 0.05 (6 and 10 steps)
    got05 = da.sampled_roots(des, [0.3, 0.5], h=0.05)
    lam05 = np.linalg.eigvals(typed_sampled_loop("backstepping", [1, 2], [6, 10], h=0.05))
    assert got05[0].real == pytest.approx(np.max(np.log(np.abs(lam05))) / 0.05, rel=1e-9)
    # no feedback (Kp = Kd = 0): the delay line is a nilpotent shift register (lambda = 0, dropped) and
    # the roots are the plant's, s = 0 and -d / m
    free = _design(2.0, 0.6, 0.0, 0.0)
    roots = da.sampled_roots(free, [0.5])
    assert len(roots) == 2 and np.all(np.isfinite(roots))
    assert roots[0] == pytest.approx(0.0, abs=1e-12) and roots[1] == pytest.approx(-0.3, rel=1e-9)


# a decoupled 3-DOF toy loop whose every margin is a closed form (surge_margin_by_hand) and small
# (quick sampled models), yaw overdamped (real roots); analysed at h = 0.2 s (not the default 0.1 s)
# with delays under which sway-yaw stays stable up to beyond the scan's c = 4 (sway's sampled margin
# 0.86 s over T_y = 0.2 s) and yaw is undelayed
TOY = dict(M=[1.0, 2.0, 4.0], D=[0.2, 0.3, 0.5], kp=[1.0, 1.5, 2.0], kd=[1.2, 2.0, 8.0])
TOY_T = np.array([2.0, 0.2, 0.0])
TOY_H = 0.2


@pytest.fixture(scope="module")
def toy_table():
    des = da.LinearDesign("toy", np.diag(TOY["kp"]), np.diag(TOY["kd"]), None, np.diag(TOY["M"]),
                          np.diag(TOY["D"]))
    return da.margins_table([des], delays=TOY_T, h=TOY_H)


def test_margins_table_of_a_decoupled_loop_against_closed_forms(toy_table):
    """Every entry of margins_table: per-channel margins = phase margin / crossover (by hand),
    the sampled ones about h / 2 less and confirmed to one step on the typed loop; common scaling =
    min_i margin_i / T_i (surge), none (inf, no crossing) within c <= 4 for sway-yaw; the delay-free
    roots = the quadratics' roots; the delayed roots solve the typed quasi-polynomial and are the
    typed sampled loop's log(lambda) / h."""
    h = TOY_H
    assert len(toy_table) == 1
    row = toy_table[0]
    assert row["design"] == "toy"
    assert [c["dof"] for c in row["channels"]] == ["surge", "sway", "yaw"]       # SPEC's DOF order
    typed = (np.diag(TOY["kp"]), np.diag(TOY["kd"]), None, np.diag(TOY["M"]), np.diag(TOY["D"]))
    hand = []
    for i, ch in enumerate(row["channels"]):
        m, d, kp, kd = (TOY[k][i] for k in ("M", "D", "kp", "kd"))
        truth, wc = surge_margin_by_hand(m, d, kp, kd)
        hand.append((truth, wc))
        assert ch["margin_continuous"] == pytest.approx(truth, rel=1e-8)
        assert ch["w_c"] == pytest.approx(wc, rel=1e-8)
        assert ch["margin_sampled"] == pytest.approx(truth - h / 2, abs=0.1 * h)   # the hold: half a step
        n = int(math.floor(ch["margin_sampled"] / h + 1e-9))
        steps = [0, 0, 0]
        steps[i] = n
        r_n = float(np.abs(np.linalg.eigvals(typed_sampled_loop(typed, [0, 1, 2], steps, h))).max())
        steps[i] = n + 1
        r_n1 = float(np.abs(np.linalg.eigvals(typed_sampled_loop(typed, [0, 1, 2], steps, h))).max())
        assert r_n <= 1.0 < r_n1, (i, n, r_n, r_n1)
    subs = row["subsystems"]
    assert list(subs) == ["surge", "sway-yaw"]
    surge = subs["surge"]
    assert surge["common_continuous"] == pytest.approx(hand[0][0] / TOY_T[0], rel=1e-8)
    assert surge["w_common"] == pytest.approx(hand[0][1], rel=1e-8)
    # the sampled common margin of surge alone is its sampled margin over its delay
    assert surge["common_sampled"] * TOY_T[0] == pytest.approx(row["channels"][0]["margin_sampled"], abs=1e-4)
    # sway-yaw: stable for every c <= 4 (sway's sampled margin / T_y = 4.3, yaw undelayed)
    assert row["channels"][1]["margin_sampled"] / TOY_T[1] > 4.0
    sy = subs["sway-yaw"]
    assert sy["common_sampled"] == math.inf and sy["common_continuous"] == math.inf and math.isnan(sy["w_common"])
    for name, dofs in (("surge", [0]), ("sway-yaw", [1, 2])):
        sub = subs[name]
        # roots at the delays T: 3 sampled (the typed loop's), 3 continuous (typed quasi-polynomial)
        A = typed_sampled_loop(typed, dofs, list(np.rint(TOY_T[dofs] / h).astype(int)), h)
        lam = np.linalg.eigvals(A)
        s_typed = np.log(lam.astype(complex)) / h
        s_typed = s_typed[s_typed.imag >= -1e-12]
        s_typed = s_typed[np.argsort(-s_typed.real)]
        assert len(sub["roots_sampled"]) == 3
        assert np.allclose(sub["roots_sampled"], s_typed[:3], atol=1e-9)
        assert len(sub["roots_continuous"]) == 3
        for s in sub["roots_continuous"]:
            vals = [TOY["M"][i] * s * s + TOY["D"][i] * s + np.exp(-s * TOY_T[i]) * (TOY["kp"][i] + TOY["kd"][i] * s)
                    for i in dofs]
            assert min(abs(v) for v in vals) < 1e-9 * abs(s) ** 2
        # no delay: the roots of M s^2 + (D + kd) s + kp, upper half plane, the two rightmost first
        nd = np.concatenate([np.roots([TOY["M"][i], TOY["D"][i] + TOY["kd"][i], TOY["kp"][i]]) for i in dofs])
        nd = nd[nd.imag >= 0]
        nd = nd[np.argsort(-nd.real)][:2]
        assert len(sub["roots_nodelay"]) == len(nd) and np.allclose(sub["roots_nodelay"], nd, atol=1e-9)
    assert surge["roots_continuous"][0].real > 0 and surge["roots_sampled"][0].real > 0
    assert len(sy["roots_nodelay"]) == 2          # of three in the upper half plane (yaw's are real)


def test_paper_designs_are_eq14_eq43_eq42_in_that_order(paper):
    des = da.paper_designs()
    assert [d.name for d in des] == ["backstepping", "pid_eq43", "pid_eq42"]
    assert np.allclose(des[0].Kp, np.eye(3) + np.diag(paper.K2 * paper.K1))
    assert des[0].Ki is None
    assert np.allclose(np.diag(des[1].Kp), paper.KP_delay) and np.allclose(np.diag(des[1].Ki), paper.KI_delay)
    assert np.allclose(np.diag(des[2].Kp), paper.KP) and np.allclose(np.diag(des[2].Kd), paper.KD)
    for d in des:
        assert np.allclose(d.M, paper.M) and np.allclose(d.D, paper.D)


def test_growth_rate_of_a_known_envelope():
    """y = exp(sigma t) cos(w t + phi): the fitted rate is sigma (the envelope of |y| touches exp(sigma t)
    at the peaks, to the sampling); only the window counts (a different rate before and after)."""
    t = np.arange(0.0, 200.0, 0.01)
    sigma, w = 0.03, 0.7
    y = np.exp(sigma * t) * np.cos(w * t + 0.4)
    assert da.growth_rate(t, y, 20.0, 180.0) == pytest.approx(sigma, rel=1e-3)
    # decaying at -0.05 1/s up to t = 100 s, growing at +0.02 1/s after
    z = np.where(t < 100.0, np.exp(-0.05 * t), np.exp(-5.0 + 0.02 * (t - 100.0))) * np.sin(w * t)
    assert da.growth_rate(t, z, 110.0, 190.0) == pytest.approx(0.02, rel=1e-3)
    assert da.growth_rate(t, z, 5.0, 95.0) == pytest.approx(-0.05, rel=1e-3)
    assert da.growth_rate(list(t), list(z), 110.0, 190.0) == pytest.approx(0.02, rel=1e-3)   # sequences


def test_growth_rate_needs_three_peaks():
    t = np.arange(0.0, 20.0, 0.01)
    y = np.sin(0.5 * t)                        # |y| peaks at t = pi, 3 pi, 5 pi: three in [0, 17]
    assert da.growth_rate(t, y, 0.0, 17.0) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="too few peaks to fit a growth rate"):
        da.growth_rate(t, y, 0.0, 12.0)        # two peaks


def test_controller_polynomial_is_the_typed_one():
    """C(s) of Q = P + E C (module docstring): Kp + s Kd, or Ki + s Kp + s^2 Kd with the integral."""
    rng = np.random.default_rng(3)
    Kp, Kd, Ki = rng.normal(size=(3, 2, 2))
    M, D = np.eye(2), np.zeros((2, 2))
    s = 0.4 + 1.3j
    assert np.allclose(da._controller_poly(da.LinearDesign("pd", Kp, Kd, None, M, D), s), Kp + s * Kd)
    assert np.allclose(da._controller_poly(da.LinearDesign("pid", Kp, Kd, Ki, M, D), s),
                       Ki + s * Kp + s * s * Kd, rtol=1e-14)


@pytest.mark.parametrize("gains", ["delay", "nodelay"])
def test_common_margin_of_the_pid_surge_loop_is_the_hand_margin_over_15_s(gains, paper):
    """Surge alone: c* 15 s is the per-channel margin (phase margin / crossover, by hand, eq. 42/43
    gains), w the crossover (< 1 rad/s here, and the PID's slow real roots are not the crossing);
    Newton on (w, c) converges quadratically: 4 iterations from a guess 1 % off reach it to 1e-10."""
    sfx = "_delay" if gains == "delay" else ""
    T_hand, w_hand = surge_margin_by_hand(paper.M[0, 0], paper.D[0, 0], getattr(paper, "KP" + sfx)[0],
                                          getattr(paper, "KD" + sfx)[0], getattr(paper, "KI" + sfx)[0])
    des = da.pid_design(gains).sub([0])
    c_true = T_hand / 15.0
    c, w = da.common_margin_continuous(des, 1.01 * c_true, np.array([15.0]))
    assert c == pytest.approx(c_true, rel=1e-10) and w == pytest.approx(w_hand, rel=1e-10)
    c4, w4 = da.common_margin_continuous(des, 1.01 * c_true, np.array([15.0]), maxiter=4)
    assert c4 == pytest.approx(c_true, rel=1e-10) and w4 == pytest.approx(w_hand, rel=1e-10)
    c1, _ = da.common_margin_continuous(des, 1.01 * c_true, np.array([15.0]), maxiter=1)
    assert abs(c1 / c_true - 1) > 1e-8                     # one iteration is not enough: the count matters


@pytest.mark.parametrize("design", ["pid_eq43", "backstepping"])
def test_common_margin_of_the_coupled_sway_yaw_loop_solves_the_typed_determinant(design, paper):
    """Sway-yaw (coupled through M23, D23): at (w, c*) the typed 2 x 2 quasi-polynomial determinant
    vanishes (PID eq. 43 typed from eq. 43, backstepping from eq. 8/14 as in TYPED_DESIGNS); 4 Newton
    iterations from the sampled estimate suffice; the seed from the default step h = 0.1 s."""
    T = np.array([10.0, 12.0])
    M, D = paper.M[1:, 1:], paper.D[1:, 1:]
    if design == "pid_eq43":
        des, guess = da.pid_design("delay").sub([1, 2]), 0.4772 * 1.01
        C = lambda s: np.diag(paper.KI_delay[1:] + s * paper.KP_delay[1:] + s * s * paper.KD_delay[1:])
        P = lambda s: s ** 3 * M + s * s * D
    else:
        des, guess = da.backstepping_design().sub([1, 2]), 0.0983       # the sampled estimate (docs)
        Kp, Kd, _ = TYPED_DESIGNS["backstepping"]
        C = lambda s: Kp[1:, 1:] + s * Kd[1:, 1:]
        P = lambda s: s * s * M + s * D
    c, w = da.common_margin_continuous(des, guess, T)
    c4, w4 = da.common_margin_continuous(des, guess, T, maxiter=4)
    assert c4 == pytest.approx(c, rel=1e-10) and w4 == pytest.approx(w, rel=1e-10)
    s = 1j * w
    Q = P(s) + np.diag(np.exp(-s * c * T)) @ C(s)
    det = Q[0, 0] * Q[1, 1] - Q[0, 1] * Q[1, 0]
    scale = abs(Q[0, 0] * Q[1, 1]) + abs(Q[0, 1] * Q[1, 0])
    assert abs(det) < 1e-10 * scale
    if design == "pid_eq43":
        assert 0.1 < w < 0.2 and 0.45 < c < 0.5
    else:
        assert 1.3 < w < 1.5 and 0.1 < c < 0.11          # docs/reproduction.md: 0.1032, 1.4092 rad/s


def test_common_margin_sampled_is_the_crossing_to_1e_7_and_follows_h():
    """The sampled common margin of the toy surge loop: stable just below (c* - 2e-7), unstable just
    above, on the sampled loop whose fractional delays the fine-grid test holds; at h = 0.5 s the
    zero-order hold costs about h / 2 of the continuous margin (by hand) instead of 0.05 s."""
    des = da.LinearDesign("toy", np.diag(TOY["kp"]), np.diag(TOY["kd"]), None, np.diag(TOY["M"]),
                          np.diag(TOY["D"])).sub([0])
    T_hand, _ = surge_margin_by_hand(TOY["M"][0], TOY["D"][0], TOY["kp"][0], TOY["kd"][0])
    for h, zoh_cost in ((0.1, 0.05), (0.5, 0.25)):
        c = da.common_margin_sampled(des, np.array([2.0]), h)
        assert c * 2.0 == pytest.approx(T_hand - zoh_cost, abs=0.2 * zoh_cost), h
        assert da.spectral_radius(des, [(c - 2e-7) * 2.0], h) <= da.UNSTABLE < da.spectral_radius(des, [(c + 2e-7) * 2.0], h)


@pytest.mark.parametrize("m, d, kd, kp, ki, k_min", [(1.0, 0.05, 4.5, 0.4, 1.8, 0), (1.0, 0.3, 2.6, 0.06, 0.13, 2)])
def test_channel_margin_finds_every_crossing_of_a_resonant_pid_loop(m, d, kd, kp, ki, k_min):
    """m s^3 + d s^2 + exp(-sT)(ki + kp s + kd s^2) with a lightly damped pair: |L(jw)| = 1 has three
    roots W = w^2 of the cubic (by hand, two of them 2 % / 10 % apart), each with its own smallest
    delay (phase margin / w); the margin is the smallest of the three: at the lowest crossing in the
    first loop, at the highest in the second."""
    W = np.roots([m * m, d * d - kd * kd, 2 * ki * kd - kp * kp, -ki * ki])
    assert np.all(abs(W.imag) < 1e-12) and np.all(W.real > 0)
    ws = np.sort(np.sqrt(W.real))
    L = lambda s: (ki + kp * s + kd * s * s) / (s * s * (m * s + d))
    Ts = [((math.pi + np.angle(L(1j * w))) % (2 * math.pi)) / w for w in ws]
    got = da.channel_margin_continuous(_design(m, d, kp, kd, ki), 0)
    assert len(got["crossings"]) == 3
    for (wg, Tg), w, T in zip(sorted(got["crossings"]), ws, Ts):
        assert wg == pytest.approx(w, rel=1e-9) and Tg == pytest.approx(T, rel=1e-8)
    k = int(np.argmin(Ts))
    assert k == k_min and got["margin"] == pytest.approx(Ts[k], rel=1e-8) and got["w"] == pytest.approx(ws[k], rel=1e-9)


def test_channel_margin_of_an_unstable_loop_and_of_a_window_without_crossing():
    """Unstable without delay (negative net damping: s^2 - 0.1 s + 1, roots 0.05 +- 0.9987j): margin 0.
    No crossing in [w_min, w_max] (the toy surge loop crosses at 1.386 rad/s): margin inf."""
    got = da.channel_margin_continuous(_design(1.0, -0.3, 1.0, 0.2), 0)
    assert got["margin"] == 0.0 and math.isnan(got["w"]) and got["crossings"] == []
    toy = _design(TOY["M"][0], TOY["D"][0], TOY["kp"][0], TOY["kd"][0])
    got = da.channel_margin_continuous(toy, 0, w_max=1.0)
    assert got["margin"] == math.inf and math.isnan(got["w"]) and got["crossings"] == []
    got = da.channel_margin_continuous(toy, 0, w_min=1.0, w_max=2.0, n_grid=11)
    assert got["margin"] == pytest.approx(surge_margin_by_hand(TOY["M"][0], TOY["D"][0], TOY["kp"][0], TOY["kd"][0])[0], rel=1e-9)


def test_channel_margin_sampled_scan_start_guess_and_limits():
    """The sampled per-channel margin of the toy surge loop (phase margin / crossover by hand, less
    about h / 2): the same with or without the guess (the scan then starts at 0, or 1 s below a
    guess above 1 s), with a guess below 1 s; at h = 0.5 s the hold costs about 0.25 s; 0 for a loop
    unstable without delay; inf, without a scan, for a guess beyond T_max (the model grows as T / h),
    while a guess at T_max is scanned."""
    toy = _design(TOY["M"][0], TOY["D"][0], TOY["kp"][0], TOY["kd"][0])
    T_hand, _ = surge_margin_by_hand(TOY["M"][0], TOY["D"][0], TOY["kp"][0], TOY["kd"][0])
    free = da.channel_margin_sampled(toy, 0)
    assert free == pytest.approx(T_hand - 0.05, abs=0.01)
    assert da.channel_margin_sampled(toy, 0, guess=T_hand) == pytest.approx(free, abs=2e-5)     # guess < 1 s
    assert da.channel_margin_sampled(toy, 0, guess=1.5) == pytest.approx(free, abs=2e-5)        # starts at 0.5 s
    assert da.channel_margin_sampled(toy, 0, guess=math.inf) == pytest.approx(free, abs=2e-5)
    assert da.channel_margin_sampled(toy, 0, h=0.5) == pytest.approx(T_hand - 0.25, abs=0.05)
    assert da.channel_margin_sampled(toy, 0, tol=1e-9) == pytest.approx(free, abs=1e-5)
    assert da.channel_margin_sampled(_design(1.0, -0.3, 1.0, 0.2), 0) == 0.0
    assert da.channel_margin_sampled(toy, 0, T_max=5.0, guess=5.5) == math.inf
    assert da.channel_margin_sampled(toy, 0, T_max=5.0, guess=5.0) == pytest.approx(free, abs=2e-5)
    assert da.channel_margin_sampled(toy, 0, T_max=0.5) == math.inf          # stable up to T_max
    # the default T_max is 60 s: a guess of 60.5 s is not scanned
    assert da.channel_margin_sampled(toy, 0, guess=60.5) == math.inf


def test_newton_stops_at_a_stationary_point_that_is_no_root():
    """det Q = s^2 + 1 (no damping, no delay, kd = 0): at s = 0 its derivative vanishes and it is not a
    root (the roots are +-j); Newton cannot move and reports no convergence."""
    des = _design(1.0, 0.0, 1.0, 0.0)
    assert da.newton_root(des, 0.0, [0.0]) == (0.0, False)
    s, ok = da.newton_root(des, 0.1 + 0.9j, [0.0])
    assert ok and s == pytest.approx(1j, abs=1e-12)


def test_common_margin_continuous_stops_on_an_exactly_singular_q(monkeypatch):
    """An exactly singular Q(jw; c T) means (w, c) is on the crossing: the Newton iteration returns it
    as it is. Q is made singular by numpy's inverse refusing every complex matrix (the real ones of
    the sampled seed are untouched); the result is then the seed: c_guess and the imaginary part of
    the rightmost sampled root (typed loop) at c_guess T."""
    inv = np.linalg.inv

    def refuse_complex(a, *args, **kw):
        if np.iscomplexobj(a):
            raise np.linalg.LinAlgError("singular (test)")
        return inv(a, *args, **kw)

    des = da.backstepping_design().sub([0])
    lam = np.linalg.eigvals(typed_sampled_loop("backstepping", [0], [12]))     # c_guess 0.08: 1.2 s
    s = np.log(lam.astype(complex)) / 0.1
    s = s[s.imag > 1e-6]
    monkeypatch.setattr(np.linalg, "inv", refuse_complex)
    c, w = da.common_margin_continuous(des, 0.08, np.array([15.0]))
    assert c == 0.08 and w == pytest.approx(s[np.argmax(s.real)].imag, rel=1e-9)


def test_pid_design_refuses_unknown_gains(paper):
    with pytest.raises(ValueError, match=r"gains must be 'delay' \(eq\. 43\) or 'nodelay' \(eq\. 42\), got 'eq43'"):
        da.pid_design("eq43")
    assert np.allclose(np.diag(da.pid_design("nodelay").Ki), paper.KI)
    assert da.pid_design().name == "pid_eq43"                   # the default: the gains under the delay


def test_a_channel_without_feedback_has_no_delay_margin_to_lose():
    """Kp = Kd = 0 (m s^2 + d s: roots 0 and -d / m exactly, the loop is no worse delayed): the delayed
    row's controller term is zero, |a(jw)| = |b(jw)| never holds, the margin is inf."""
    free = _design(2.0, 0.6, 0.0, 0.0)
    roots = da.rightmost_roots_continuous(free, [0.0])
    assert roots[0] == 0.0 and roots[1] == pytest.approx(-0.3, rel=1e-12)
    got = da.channel_margin_continuous(free, 0)
    assert got["margin"] == math.inf and math.isnan(got["w"]) and got["crossings"] == []


def test_rightmost_roots_are_distinct():
    """With the integral (det Q = s^2 (m s + d + k e^(-sT))) the double root s = 0 is listed once, next to
    the Lambert roots; on the resonant PID loop at T = 0.3 s every listed root solves the typed
    quasi-polynomial and none twice (several sampled seeds converge to the same root there)."""
    m, d, k, T = 1.0, 0.2, 1.0, 2.0
    w0, w1, w2 = _lambert_roots(m, d, k, T, (0, 1, 2))
    got = da.rightmost_roots_continuous(_design(m, d, 0.0, k, 0.0), [T], count=4)
    assert len(got) == 4
    assert got[0] == pytest.approx(w0, abs=1e-9) and abs(got[1]) < 1e-6
    assert got[2] == pytest.approx(w1, abs=1e-9) and got[3] == pytest.approx(w2, abs=1e-9)
    m, d, kd, kp, ki, T = 1.0, 0.05, 4.5, 0.4, 1.8, 0.3
    roots = da.rightmost_roots_continuous(_design(m, d, kp, kd, ki), [T], count=4)
    assert len(roots) >= 2
    for s in roots:
        q = m * s ** 3 + d * s * s + np.exp(-s * T) * (ki + kp * s + kd * s * s)
        assert abs(q) < 1e-9 * abs(s) ** 3
    for a in range(len(roots)):
        for b in range(a):
            assert abs(roots[a] - roots[b]) > 1e-6


def test_sampled_loop_default_step_is_the_cosimulations():
    """The default step of the sampled analysis is the co-simulation's communication step, h = 0.1 s
    (SPEC): the default loop is the one built at h = 0.1 s, and differs from h = 0.2 s."""
    des = da.backstepping_design().sub([0])
    assert np.array_equal(da.sampled_closed_loop(des, [1.0]), da.sampled_closed_loop(des, [1.0], 0.1))
    assert da.sampled_closed_loop(des, [1.0]).shape != da.sampled_closed_loop(des, [1.0], 0.2).shape


# ---- the scan-and-bisect helper, on spectral radii given in closed form ----------------------------
def _window(lo, hi):
    """A 'spectral radius' that is unstable (2.0) only on the open window (lo, hi), stable (0.5) else."""
    return lambda x: 2.0 if lo < x < hi else 0.5


def test_first_unstable_finds_a_narrow_window_scanning_in_steps_of_dx_either_way():
    """A loop unstable only on (1.3, 1.45) (0.15 wide): a scan in steps of dx = 0.2 from 0 meets it at
    x = 1.4 and bisects to its lower end 1.3; scanning downwards from 0 the mirrored window gives -1.3.
    Steps of 0.4 (or 5, or one jump to x_max) would pass over it."""
    assert da._first_unstable(_window(1.3, 1.45), 0.0, 10.0, 0.2, 1e-9) == pytest.approx(1.3, abs=1e-9)
    assert da._first_unstable(_window(-1.45, -1.3), 0.0, -10.0, 0.2, 1e-9) == pytest.approx(-1.3, abs=1e-9)
    # nothing unstable up to x_max: inf (either direction)
    assert da._first_unstable(_window(20.0, 30.0), 0.0, 10.0, 0.2) == math.inf
    assert da._first_unstable(_window(-30.0, -20.0), 0.0, -10.0, 0.2) == math.inf


def test_first_unstable_never_looks_beyond_x_max():
    """x_max = 1 with steps of 0.75: the scan checks 0.75 and then x_max itself, not 1.5; a loop
    unstable only above 1.2 is stable on the whole scanned range: inf."""
    seen = []

    def f(x):
        seen.append(x)
        return 1.0 + (x - 1.2)

    assert da._first_unstable(f, 0.0, 1.0, 0.75, 1e-9) == math.inf
    assert seen == [0.75, 1.0]


def test_first_unstable_default_tolerance_and_the_bisection_by_hand():
    """Radius 1 + (x - 1.2345678), crossing at 1.2345678: the default tol (1e-6) gives it to 1e-6.
    By hand with dx = 0.5, tol = 0.125 and a crossing at 1.3: scan 0.5, 1.0 (stable), 1.5 (unstable);
    bracket [1, 1.5] -> 1.25 stable -> [1.25, 1.5] -> 1.375 unstable -> [1.25, 1.375], width 0.125 = tol:
    stop, return the midpoint 1.3125."""
    got = da._first_unstable(lambda x: 1.0 + (x - 1.2345678), 0.0, 10.0, 0.5)
    assert abs(got - 1.2345678) <= 1e-6
    seen = []

    def f(x):
        seen.append(x)
        return 1.0 + (x - 1.3)

    assert da._first_unstable(f, 0.0, 10.0, 0.5, 0.125) == 1.3125
    assert seen == [0.5, 1.0, 1.5, 1.25, 1.375]


def test_first_unstable_counts_a_radius_at_the_threshold_as_stable():
    """The threshold is 'radius > 1 + 1e-9' (UNSTABLE's comment): a loop whose radius sits exactly at
    1 + 1e-9 up to x = 2 and is 2 beyond is stable up to 2; the scan (steps 0.75) and the bisection
    (midpoints 1.875, ... on the plateau) both go on past the plateau, to 2."""
    f = lambda x: 1.0 + 1e-9 if x <= 2.0 else 2.0     # noqa: E731
    assert da._first_unstable(f, 0.0, 10.0, 0.75, 1e-9) == pytest.approx(2.0, abs=1e-9)


def test_growth_rate_window_is_closed_and_peaks_are_the_samples_themselves():
    """|y| on integer times: a floor of 0.01 with sharp peaks exp(g t) at t = 3, 7, 11; the window
    [2, 12] holds exactly these three peaks, the first one sample after t_start and the last one
    sample before t_end (the floor samples at 2 and 12 belong to the closed window): the rate is g
    exactly. The fit uses the peak samples (not their neighbours, which are the floor)."""
    g = 0.1
    t = np.arange(0.0, 15.0)
    y = np.full(t.shape, 0.01)
    for tk in (3, 7, 11):
        y[tk] = math.exp(g * tk)
    y[1::2] *= -1.0                                    # signs do not matter (|y|)
    assert da.growth_rate(t, y, 2.0, 12.0) == pytest.approx(g, rel=1e-12)


def test_growth_rate_counts_a_flat_top_once():
    """Peaks that fall midway between two samples show as flat tops of two equal samples: each is one
    peak. Tops exp(g t_k) at t_k = 2, 6, 10, 14 (held at t_k + 1), floor 0.01: the rate is g exactly
    (a second point per top at t_k + 1 would bend the fit; none would leave no peak)."""
    g = -0.07
    t = np.arange(0.0, 18.0)
    y = np.full(t.shape, 0.01)
    for tk in (2, 6, 10, 14):
        y[tk] = y[tk + 1] = math.exp(g * tk)
    assert da.growth_rate(t, y, 0.0, 17.0) == pytest.approx(g, rel=1e-12)


def test_growth_rate_error_message_is_exact():
    t = np.arange(0.0, 20.0, 0.01)
    with pytest.raises(ValueError, match=r"^too few peaks to fit a growth rate$"):
        da.growth_rate(t, np.sin(0.5 * t), 0.0, 12.0)


def test_margins_table_default_step_is_the_cosimulations(monkeypatch):
    """margins_table's default h is the co-simulation's communication step 0.1 s (SPEC): every
    sampled analysis it runs is at h = 0.1 (the analyses themselves are stubbed, this is only about
    which step they get)."""
    steps = []

    def rec(ret):
        def stub(*args, **kw):
            steps.append(kw.get("h", args[2] if len(args) > 2 else None))
            return ret
        return stub

    monkeypatch.setattr(da, "channel_margin_continuous", lambda des, i: {"margin": 5.0, "w": 0.3})
    monkeypatch.setattr(da, "channel_margin_sampled", lambda des, i, h, guess=None: steps.append(h) or 4.9)
    monkeypatch.setattr(da, "common_margin_sampled", lambda sub, dd, h: steps.append(h) or 2.0)
    monkeypatch.setattr(da, "common_margin_continuous", lambda sub, cs, dd, h: steps.append(h) or (2.0, 0.3))
    monkeypatch.setattr(da, "sampled_roots", lambda sub, dd, h: steps.append(h) or np.zeros(3, complex))
    monkeypatch.setattr(da, "rightmost_roots_continuous",
                        lambda sub, dd, h, count=4: steps.append(h) or np.zeros(count, complex))
    da.margins_table([da.backstepping_design()])
    assert len(steps) == 3 + 2 * 5 and set(steps) == {0.1}


def test_sub_design_keeps_its_name_and_takes_the_blocks():
    """sub(dofs) is the same design on the DOFs dofs: its name, and the (dofs, dofs) blocks typed here."""
    K = np.arange(9.0).reshape(3, 3)
    des = da.LinearDesign("law_x", K, K + 10, K + 20, K + 30, K + 40)
    s = des.sub([1, 2])
    assert s.name == "law_x"
    blk = np.array([[4.0, 5.0], [7.0, 8.0]])
    for got, off in ((s.Kp, 0), (s.Kd, 10), (s.Ki, 20), (s.M, 30), (s.D, 40)):
        assert np.array_equal(got, blk + off)
    assert des.sub([0]).name == "law_x" and da.LinearDesign("p", K, K).sub([2]).Ki is None
