"""Delay analysis of the paper's designs (dpcosim.delay_analysis) against independent truth.

* The decoupled surge loop, by hand: crossover of |L(jw)| = 1 from numpy polynomial roots, margin =
  phase margin / w_c (no code path of the module).
* The sampled-data closed-loop matrix against the pure nonlinear simulation (the surge-only motion
  of the nonlinear model with psi = y = 0 is exactly linear).
* Growth rates of the uncompensated delayed loops in the nonlinear simulation against the real part
  of the rightmost root.
"""

import math

import numpy as np
import pytest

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


def test_spec_section5_claims_in_numbers():
    """SPEC 5: backstepping margins ~1.3 s in surge and sway, PID eq. 43 ~7 s in surge. Measured:
    backstepping surge 1.28 s (confirmed), sway 1.04 s alone (lower than 1.3 s), yaw 25.8 s alone;
    PID eq. 43 surge 9.06 s (not 7 s: 7.14 s is the surge margin of eq. 42's gains) and sway 4.95 s
    alone -- so eq. 43 is unstable in sway too at T_y = 10 s."""
    bs, p43, p42 = da.backstepping_design(), da.pid_design("delay"), da.pid_design("nodelay")
    m = {(d.name, i): da.channel_margin_continuous(d, i)["margin"] for d in (bs, p43, p42) for i in range(3)}
    assert m[("backstepping", 0)] == pytest.approx(1.2819, abs=1e-3)
    assert m[("backstepping", 1)] == pytest.approx(1.0357, abs=1e-3)
    assert m[("pid_eq43", 0)] == pytest.approx(9.0555, abs=1e-3)
    assert m[("pid_eq43", 1)] == pytest.approx(4.9501, abs=1e-3)
    assert m[("pid_eq42", 0)] == pytest.approx(7.1385, abs=1e-3)
    # every design is unstable at the paper's delays: a root in the right half plane per subsystem
    for des in (bs, p43, p42):
        for dofs in da.SUBSYSTEMS.values():
            sub = des.sub(list(dofs))
            r = da.rightmost_roots_continuous(sub, da.DELAY_PAPER[list(dofs)], count=1)
            assert r[0].real > 0.01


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
