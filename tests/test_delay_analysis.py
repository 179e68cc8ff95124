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
    steps (a shift register per channel). Returns the one-step matrix of
    [eta, nu, q, u_{k-1} .. u_{k-n_i} per channel]."""
    Kp, Kd, Ki = TYPED_DESIGNS[design]
    ix = np.ix_(dofs, dofs)
    Kp, Kd, M, D = Kp[ix], Kd[ix], M_T[ix], D_T[ix]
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
