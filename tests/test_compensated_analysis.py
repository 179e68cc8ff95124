"""Linear analysis of the compensated loops (delay_analysis.compensated_closed_loop) against
independent truth, and the robust design's ranges.

* The sampled compensated loop against the real predictor (dpcosim.predictor, the code the FMUs
  run) in the pure closed loop: surge-only motion of the nonlinear model (psi = y = 0) is exactly
  linear, so A^k X0 must reproduce the simulated trajectory, with a true delay != assumed, a
  measurement latency, a mismatched vessel, the observer and the robustness filter.
* c = 1 on the nominal model without observer: the compensated loop's eigenvalues are the
  delay-free loop's (sampled_closed_loop with T = 0), plus zeros (the predictor removes the delay).
* The spectral radius against the growth rate of a simulated unstable compensated loop.
* The first predictor against the issue's measured co-simulations: unstable for a true delay 3 %
  off and for 0.5 s of latency, stable with 0.1 s; the robust options stable over the whole grid.
"""

import math

import numpy as np
import pytest

from dpcosim import closed_loop as cl
from dpcosim import delay_analysis as da
from dpcosim import predictor as P
from dpcosim import vessel

T = da.DELAY_PAPER
H = 0.1


def _design(law, opts):
    return da.CompensatedDesign("test", law, observer_time_constant=opts["observer_time_constant"],
                                filter_time_constant=opts["filter_time_constant"])


@pytest.mark.parametrize("opts", [P.UNFILTERED, P.ROBUST], ids=["unfiltered", "robust"])
def test_sampled_compensated_loop_reproduces_the_predictor_in_simulation(opts):
    """PID eq. 43 + predictor, surge only: true delay 1.2 T (18 s), 3 steps of measurement latency,
    vessel mass +10 %, damping -20 % (linear in surge). The analysis's loop matrix, iterated from
    the same initial state, gives the simulated x(t_k) to rounding."""
    lat, c = 3, 1.2
    vp = vessel.VesselParams(mass_scale=1.1, damping_scale=0.8, max_substep=0.001)
    run = cl.simulate(cl.PIDController.paper("delay"), "none", T, compensate=True, vessel_params=vp,
                      stop_time=60.0, eta0=[1.0, 0.0, 0.0], true_delays=c * T, latency_steps=lat,
                      predictor_options=opts, diverge_limit=1e30)
    cdes = _design(da.pid_design("delay"), opts)
    A = da.compensated_closed_loop(cdes, (0,), true_delays=[c * T[0]], latency_steps=lat,
                                   M_true=1.1 * vessel.M_PAPER, D_true=0.8 * vessel.D_PAPER, h=H)
    X = np.zeros(A.shape[0])
    X[0] = 1.0          # x0; the measurements before t = l h are 0, so is the filter's start
    xs = []
    for _ in range(len(run["t"])):
        xs.append(X[0])
        X = A @ X
    xs = np.array(xs)
    sim = run["x"][:, 0]
    assert np.max(np.abs(sim)) > 0.5
    # vessel.step is RK4 with 1 ms substeps (error ~1e-13 relative); the matrix is exact ZOH
    assert np.max(np.abs(xs - sim)) < 1e-8


def test_exact_predictor_on_the_nominal_model_gives_the_delay_free_roots():
    """c = 1, nominal vessel, no latency, no observer: the compensated loop has the eigenvalues of
    the delay-free loop, and its spectral radius is theirs (the predictor removes the delay exactly;
    the delay line's eigenvalues are 0, a Jordan block of size n_i that eigvals returns as a ring of
    radius ~eps^(1/n_i) ~ 0.8, well inside). Sway and yaw get the same delay: with T_y < T_n the
    yaw prediction holds the current sway command over T_n - T_y (not exact, module docstring of
    dpcosim.predictor) and the roots move (0.8774 -> 0.8609 for the paper's delays)."""
    law = da.backstepping_design()
    cdes = da.CompensatedDesign("bs", law, delays=np.array([15.0, 12.0, 12.0]), observer_time_constant=None,
                                filter_time_constant=0.0)
    for dofs in da.SUBSYSTEMS.values():
        dofs = list(dofs)
        lam = np.linalg.eigvals(da.compensated_closed_loop(cdes, dofs))
        ref = np.linalg.eigvals(da.sampled_closed_loop(law.sub(dofs), np.zeros(len(dofs)), H))
        ref = ref[np.abs(ref) > 1e-6]
        assert len(ref) == 2 * len(dofs)
        for r in ref:
            assert np.min(np.abs(lam - r)) < 1e-5     # near the ring: perturbed by ~1e-7
        assert np.max(np.abs(lam)) == pytest.approx(np.max(np.abs(ref)), abs=1e-9)


def test_spectral_radius_matches_the_simulated_growth_rate():
    """The first predictor with the PID of eq. 43 on the strong-light vessel (mass -20 %, damping
    +30 %), true delay 1.2 T and 0.5 s of latency grows slowly in sway-yaw; the analysis's rate
    log(rho) / h against the envelope of the simulated (linear-amplitude) sway."""
    lat, c = 5, 1.2
    cdes = _design(da.pid_design("delay"), P.UNFILTERED)
    Mt, Dt = 0.8 * vessel.M_PAPER, 1.3 * vessel.D_PAPER
    rho = da.compensated_spectral_radius(cdes, (1, 2), c, lat, Mt, Dt)
    rate = math.log(rho) / H
    assert rate > 0.01
    vp = vessel.VesselParams(mass_scale=0.8, damping_scale=1.3, max_substep=0.1)
    run = cl.simulate(cl.PIDController.paper("delay"), "none", T, compensate=True, vessel_params=vp,
                      stop_time=700.0, eta0=[0.0, 1e-4, 0.0], latency_steps=lat, true_delays=c * T,
                      predictor_options=P.UNFILTERED, diverge_limit=1e30)
    got = da.growth_rate(run["t"], run["x"][:, 1], 300.0, 700.0)
    print(f"growth rate: analysis {rate:.5f} 1/s, simulation {got:.5f} 1/s")
    assert got == pytest.approx(rate, rel=0.05)


def test_first_predictor_is_fragile_as_measured_in_cosimulation():
    """Issue 11's table (co-simulation of bcfaa_svd): diverges for 0.97 T and 1.03 T and with 0.5 s
    of latency, settles with 0.1 s. The linearised loop (theta = 0, nominal vessel) agrees."""
    cdes = _design(da.backstepping_design(), P.UNFILTERED)
    for c in (0.97, 1.03):
        assert max(da.compensated_spectral_radius(cdes, b, c) for b in da.SUBSYSTEMS.values()) > da.UNSTABLE
    assert max(da.compensated_spectral_radius(cdes, b, 1.0, 5) for b in da.SUBSYSTEMS.values()) > da.UNSTABLE
    assert max(da.compensated_spectral_radius(cdes, b, 1.0, 1) for b in da.SUBSYSTEMS.values()) < 1.0


VESSELS = [(1.0, 1.0), (1.1, 0.8), (1.2, 0.7), (0.8, 1.3)]


@pytest.mark.parametrize("law", ["backstepping", "pid_eq43"])
def test_robust_options_are_stable_over_the_grid(law):
    """The must-show grid, linearised: c = 0.8, 1.2 on all channels together, latency 0 and 0.5 s,
    on the nominal vessel, the mismatch of systems/base/mismatch.toml and both strong corners."""
    des = da.backstepping_design() if law == "backstepping" else da.pid_design("delay")
    cdes = _design(des, P.ROBUST)
    for ms, ds in VESSELS:
        for c in (0.8, 1.2):
            for lat in (0, 5):
                for b in da.SUBSYSTEMS.values():
                    r = da.compensated_spectral_radius(cdes, b, c, lat, ms * vessel.M_PAPER, ds * vessel.D_PAPER)
                    assert r < 1.0, (law, ms, ds, c, lat, b, r)


def test_ranges_of_the_first_bcfaa_predictor():
    """compensated_ranges finds the edges: the first predictor's surge range brackets c = 1 tightly
    and its ends are crossings (stable just inside, unstable just outside)."""
    cdes = _design(da.backstepping_design(), P.UNFILTERED)
    r = da.compensated_ranges(cdes, c_min=0.9, c_max=1.1, dc=0.02, max_latency_steps=6)
    lo, hi = r["channels"]["surge"]
    assert 0.95 < lo < 1.0 < hi < 1.05
    f = lambda c: da.compensated_spectral_radius(cdes, (0,), c, channel=0)
    assert f(lo + 0.003) < da.UNSTABLE < f(lo - 0.003)
    assert f(hi - 0.003) < da.UNSTABLE < f(hi + 0.003)
    assert r["latency"] == pytest.approx(0.1)


def test_margins_compensated_table():
    """margins.py --compensated: one row per design and vessel, the ranges as printed."""
    from orchestration import margins

    rows = margins.compensated_compute(vessels={"nominal": (1.0, 1.0)},
                                       designs=[_design(da.backstepping_design(), P.UNFILTERED)])
    text = margins.compensated_markdown(rows)
    line = [l for l in text.splitlines() if l.startswith("| test | nominal")][0]
    cells = [c.strip() for c in line.strip("|").split("|")]
    lo, hi = rows[0]["common"]
    assert cells[6] == f"{lo:.3f} ... {hi:.3f}" and 0.95 < lo < 1.0 < hi < 1.05
    assert cells[7] == "0.1"


def test_bad_arguments_are_refused_with_the_value():
    cdes = _design(da.pid_design("delay"), P.UNFILTERED)
    odd = da.CompensatedDesign("odd", da.pid_design("delay"), delays=np.array([15.05, 10.0, 12.0]))
    with pytest.raises(ValueError, match=r"assumed delays \[15\.05\] s are not multiples of h = 0\.1 s"):
        da.compensated_closed_loop(odd, (0,))
    with pytest.raises(ValueError, match=r"true_delays must be 2 values >= 0 \[s\], got \[10\.0\]"):
        da.compensated_closed_loop(cdes, (1, 2), true_delays=[10.0])
    with pytest.raises(ValueError, match=r"true_delays must be 1 values >= 0 \[s\], got \[-0\.1\]"):
        da.compensated_closed_loop(cdes, (0,), true_delays=[-0.1])
    with pytest.raises(ValueError, match="latency_steps must be >= 0, got -1"):
        da.compensated_closed_loop(cdes, (0,), latency_steps=-1)
    # a multiple of h up to rounding (1e-9 relative) is accepted, 1e-6 s off is not
    ok = da.CompensatedDesign("ok", da.pid_design("delay"), delays=np.array([15.0 + 1e-9, 10.0, 12.0]))
    da.compensated_closed_loop(ok, (0,), true_delays=[15.0])
    off = da.CompensatedDesign("off", da.pid_design("delay"), delays=np.array([15.0 + 1e-6, 10.0, 12.0]))
    with pytest.raises(ValueError, match="not multiples of h"):
        da.compensated_closed_loop(off, (0,), true_delays=[15.0])
    # a true delay of 0 or below 1 s is a valid plant (the docstring: any value >= 0)
    assert da.compensated_closed_loop(cdes, (0,), true_delays=[0.0]).shape[0] > 0
    assert da.compensated_closed_loop(cdes, (0,), true_delays=[0.55]).shape[0] > 0
    # below 1 s the tolerance is 1e-9 s absolute: 1.5e-9 s off is refused
    short = da.CompensatedDesign("short", da.pid_design("delay"), delays=np.array([1.0 + 1.5e-9, 0.5, 0.6]))
    with pytest.raises(ValueError, match="not multiples of h"):
        da.compensated_closed_loop(short, (0,), true_delays=[1.0])


def test_compensated_design_defaults_are_the_first_predictor_at_the_paper_delays(paper):
    """CompensatedDesign(name, law) is the predictor as first shipped (docs/notes.md: T_w = 10 s, the
    prediction from the raw measurement, no filter) at the paper's delays T = [15, 10, 12] s."""
    law = da.pid_design("delay")
    d = da.CompensatedDesign("d", law)
    assert np.array_equal(d.delays, paper.T)
    typed = da.CompensatedDesign("t", law, delays=np.array([15.0, 10.0, 12.0]), observer_time_constant=10.0,
                                 filter_time_constant=0.0)
    for b in da.SUBSYSTEMS.values():
        assert np.array_equal(da.compensated_closed_loop(d, b), da.compensated_closed_loop(typed, b))
    # the delays default is a copy: changing one design's array leaves the next default alone
    d.delays[0] = 1.0
    assert da.CompensatedDesign("e", law).delays[0] == 15.0


def test_compensated_designs_are_the_catalogues_four(paper):
    """BCFAA (plain backstepping, theta = 0) and PID eq. 43, each with the first predictor
    (T_w = 10 s, no filter) and the robust one (docs/notes.md: T_w = 100 s, T_f = 10 s)."""
    des = da.compensated_designs()
    assert [d.name for d in des] == ["backstepping+predictor (unfiltered)", "backstepping+predictor (robust)",
                                     "pid_eq43+predictor (unfiltered)", "pid_eq43+predictor (robust)"]
    assert [(d.observer_time_constant, d.filter_time_constant) for d in des] == [(10.0, 0.0), (100.0, 10.0)] * 2
    for d in des:
        assert np.array_equal(d.delays, paper.T)
    assert np.allclose(des[0].law.Kp, np.eye(3) + np.diag(paper.K2 * paper.K1)) and des[0].law.Ki is None
    assert np.allclose(np.diag(des[2].law.Kp), paper.KP_delay) and np.allclose(np.diag(des[2].law.Ki), paper.KI_delay)


def fine_grid_compensated_run(ctrl, opts, true_delays, latency, ms, ds, m, stop_time, eta0=(1.0, 0.0, 0.0)):
    """The real controller and predictor (dpcosim.closed_loop / dpcosim.predictor, as in
    cl.simulate) at t_k = k h, around a plant written out here: the linear vessel (mass x ms,
    linear damping x ds; psi stays 0 in surge-only motion, so R = I) on a grid m times finer than h,
    each channel receiving the command of t_k over [t_k + T_i, t_k + T_i + h) for true delays T_i
    that are multiples of h / m (not of h), the measurement ``latency`` steps late (0 before).
    Started off sway or yaw (psi != 0) the run is linear only to the amplitude (R(psi) in the
    predictor and the laws): keep eta0 small there. Returns x(t_k)."""
    from scipy.linalg import expm

    dt = H / m
    shift = np.rint(np.asarray(true_delays) / dt).astype(int)
    assert np.allclose(shift * dt, true_delays)
    Mt, Dt = ms * vessel.M_PAPER, ds * vessel.D_PAPER
    aug = np.zeros((9, 9))
    aug[:3, 3:6] = np.eye(3) * dt
    aug[3:6, 3:6] = -np.linalg.solve(Mt, Dt) * dt
    aug[3:6, 6:] = np.linalg.inv(Mt) * dt
    E = expm(aug)
    Phi, Gam = E[:6, :6], E[:6, 6:]
    pred = P.Predictor(T, H, **opts)
    pstate, cstate = pred.initial_state(), ctrl.initial_state()
    x = np.concatenate((np.asarray(eta0, dtype=float), np.zeros(3)))
    X, cmds = [], []
    zero = np.zeros(3)
    for k in range(int(round(stop_time / H)) + 1):
        X.append(x.copy())
        y = x if latency == 0 else (X[k - latency] if k >= latency else np.zeros(6))
        u, eta_p, nu_p, aux = ctrl.compensated(pred, pstate, cstate, y[:3], y[3:], zero, zero)
        cmds.append(np.array(u, dtype=float))
        for r in range(m):
            src = (k * m + r - shift) // m
            tau = np.array([cmds[src[i]][i] if src[i] >= 0 else 0.0 for i in range(3)])
            x = Phi @ x + Gam @ tau
        cstate = ctrl.advance_predicted(cstate, eta_p, nu_p, H, aux=aux)
        pstate = pred.update(pstate, y[:3], y[3:], u, load=zero)
    return np.array(X)


CASES = {   # law, predictor options, true surge delay (a fraction of h off the grid), latency, vessel
    "pid_unfiltered_frac": ("pid", P.UNFILTERED, 15.37, 0, (1.0, 1.0)),
    "pid_robust_frac": ("pid", P.ROBUST, 14.23, 2, (1.1, 0.8)),
    "bs_observer_off": ("bs", {"observer_time_constant": None, "filter_time_constant": 0.0}, 15.55, 1, (0.9, 1.2)),
    "bs_observer_instant": ("bs", {"observer_time_constant": 0.0, "filter_time_constant": 3.0}, 16.09, 1, (1.0, 1.0)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_compensated_loop_with_fractional_true_delays_matches_a_fine_grid_run(case):
    """True delays between grid points (the co-simulation's delay line is on the grid, the analysis's
    ranges bisect in c), the observer off or instantaneous, with and without the filter, both laws:
    the analysis's A^k X0 against the real predictor and law around a fine-grid plant."""
    law, opts, Tt, lat, (ms, ds) = CASES[case]
    if law == "pid":
        ctrl, des = cl.PIDController.paper("delay"), da.pid_design("delay")
    else:
        ctrl, des = cl.BCFAAController(cl.bcfaa.BCFAAParams(gamma=np.zeros(3))), da.backstepping_design()
    sim = fine_grid_compensated_run(ctrl, opts, [Tt, 10.0, 12.0], lat, ms, ds, 10, 40.0)
    A = da.compensated_closed_loop(_design(des, opts), (0,), true_delays=[Tt], latency_steps=lat,
                                   M_true=ms * vessel.M_PAPER, D_true=ds * vessel.D_PAPER, h=H)
    X = np.zeros(A.shape[0])
    X[0] = 1.0
    xs = []
    for _ in range(len(sim)):
        xs.append(X[0])
        X = A @ X
    assert np.max(np.abs(sim[:, 0])) > 0.5
    assert np.max(np.abs(np.array(xs) - sim[:, 0])) < 1e-9


def test_ranges_of_an_unstable_law_stop_at_the_nominal_radius():
    """A law unstable without delay (backstepping with its derivative gain negated): the exact
    predictor at c = 1 (no observer, nominal vessel, T_y = T_n so that it is exact: see
    test_exact_predictor_on_the_nominal_model_gives_the_delay_free_roots) has the delay-free loop's
    spectral radius, > 1,
    and compensated_ranges returns it with no ranges; on a mismatched vessel, at h = 0.2 s, the
    radius is that of the loop on that vessel at that step, without latency."""
    bs = da.backstepping_design()
    bad = da.LinearDesign("bad", bs.Kp, -bs.Kd, None, bs.M, bs.D)
    cdes = da.CompensatedDesign("bad", bad, delays=np.array([15.0, 12.0, 12.0]), observer_time_constant=None,
                                filter_time_constant=0.0)
    r = da.compensated_ranges(cdes)
    free = max(float(np.max(np.abs(np.linalg.eigvals(da.sampled_closed_loop(bad.sub(list(b)), np.zeros(len(b)), H)))))
               for b in da.SUBSYSTEMS.values())
    assert free > 1.0
    assert r == {"channels": {}, "common": None, "latency": None, "nominal_radius": pytest.approx(free, rel=1e-9)}
    Mt, Dt = 1.2 * vessel.M_PAPER, 0.7 * vessel.D_PAPER
    r2 = da.compensated_ranges(cdes, M_true=Mt, D_true=Dt, h=0.2)
    want = max(da.compensated_spectral_radius(cdes, b, 1.0, 0, Mt, Dt, 0.2) for b in da.SUBSYSTEMS.values())
    assert r2["nominal_radius"] == pytest.approx(want, rel=1e-12)
    for other in (max(da.compensated_spectral_radius(cdes, b, 1.0, 0, None, Dt, 0.2) for b in da.SUBSYSTEMS.values()),
                  max(da.compensated_spectral_radius(cdes, b, 1.0, 0, Mt, None, 0.2) for b in da.SUBSYSTEMS.values()),
                  max(da.compensated_spectral_radius(cdes, b, 1.0, 0, Mt, Dt, 0.1) for b in da.SUBSYSTEMS.values()),
                  max(da.compensated_spectral_radius(cdes, b, 1.0, 1, Mt, Dt, 0.2) for b in da.SUBSYSTEMS.values())):
        assert abs(other / want - 1) > 1e-9          # each ingredient matters


def test_ranges_stable_to_the_ends_of_the_scan_are_open():
    """The robust predictor (docs/notes.md: stable over 0.8 ... 1.2 T and 0.5 s of latency) scanned over
    0.95 ... 1.05 and up to 2 steps of latency: every end is None (still stable there), not a number."""
    cdes = _design(da.pid_design("delay"), P.ROBUST)
    r = da.compensated_ranges(cdes, c_min=0.95, c_max=1.05, dc=0.1, max_latency_steps=2)
    assert r["nominal_radius"] < 1.0
    assert r["channels"] == {"surge": (None, None), "sway": (None, None), "yaw": (None, None)}
    assert r["common"] == (None, None) and r["latency"] is None


@pytest.mark.parametrize("law", ["pid", "bs"])
def test_compensated_sway_yaw_loop_with_fractional_true_delays_matches_a_fine_grid_run(law):
    """The coupled sway-yaw block (two channels predicted to different horizons, 10 and 12 s, the
    yaw prediction holding the current sway command over the last 2 s) at a small amplitude, true
    delays 10.13 s and 11.96 s, one step of latency, the first predictor: A^k X0 against the real
    predictor and law around the fine-grid plant, to 1e-6 of the amplitude (the runs are linear to
    the amplitude: R(psi) with psi ~ 1e-5 rad)."""
    if law == "pid":
        ctrl, des = cl.PIDController.paper("delay"), da.pid_design("delay")
    else:
        ctrl, des = cl.BCFAAController(cl.bcfaa.BCFAAParams(gamma=np.zeros(3))), da.backstepping_design()
    eta0 = np.array([0.0, 1e-4, 1e-5])
    sim = fine_grid_compensated_run(ctrl, P.UNFILTERED, [15.0, 10.13, 11.96], 1, 1.1, 0.8, 10, 30.0, eta0=eta0)
    A = da.compensated_closed_loop(_design(des, P.UNFILTERED), (1, 2), true_delays=[10.13, 11.96], latency_steps=1,
                                   M_true=1.1 * vessel.M_PAPER, D_true=0.8 * vessel.D_PAPER, h=H)
    X = np.zeros(A.shape[0])
    X[:2] = eta0[1:]
    xs = []
    for _ in range(len(sim)):
        xs.append(X[:2].copy())
        X = A @ X
    amp = np.max(np.abs(sim[:, 1:3]), axis=0)
    assert np.all(amp > 0.5 * np.abs(eta0[1:]))
    assert np.all(np.max(np.abs(np.array(xs) - sim[:, 1:3]), axis=0) < 1e-6 * amp)
    assert np.max(np.abs(sim[:, 0])) < 1e-4 * amp.max()   # surge: only the second-order coupling R(psi)


def test_range_scan_defaults_are_the_ones_the_table_states():
    """The compensated table (orchestration/margins.py, docs/reproduction.md) tells its reader that c
    was scanned over 0.5 ... 1.5 in steps of 0.1 and the latency up to 1 s: compensated_ranges'
    defaults must be that scan (c_min, c_max, dc, max_latency_steps h), and the step of the unstable
    threshold is the printed 1 + 1e-9."""
    import inspect
    import re

    from orchestration import margins

    text = margins.compensated_markdown([])
    lo, hi, step = map(float, re.search(r"scanned over ([\d.]+) \.\.\. ([\d.]+) in steps of ([\d.]+)", text).groups())
    lat = float(re.search(r"latency at c = 1 \(scanned up to ([\d.]+) s\)", text).group(1))
    h = float(re.search(r"sampled at h = ([\d.]+) s", text).group(1))
    p = inspect.signature(da.compensated_ranges).parameters
    assert (p["c_min"].default, p["c_max"].default, p["dc"].default) == (lo, hi, step)
    assert p["h"].default == h and p["max_latency_steps"].default * h == pytest.approx(lat)
    assert "unstable means above 1 + 1e-9" in text and da.UNSTABLE == 1.0 + 1e-9


def test_range_scan_stops_where_the_table_says():
    """The first predictor with the backstepping law at short delays (1.5, 0.7, 0.8 s): the surge loop is
    stable for c up to 2 and unstable from 2.1, and the loop tolerates 10 steps of latency, not 11.
    With the default scan (0.5 ... 1.5, latency up to 1 s, as the table states) those ends are open
    (None): beyond the scan, not an edge inside it."""
    cdes = da.CompensatedDesign("short", da.backstepping_design(), delays=np.array([1.5, 0.7, 0.8]),
                                observer_time_constant=10.0, filter_time_constant=0.0)
    surge = lambda c, l=0: da.compensated_spectral_radius(cdes, (0,), c, l)
    assert surge(2.0) < da.UNSTABLE < surge(2.2)
    lat = lambda l: max(da.compensated_spectral_radius(cdes, b, 1.0, l) for b in da.SUBSYSTEMS.values())
    assert lat(10) < da.UNSTABLE < lat(11)
    r = da.compensated_ranges(cdes)
    assert r["latency"] is None
    assert r["channels"]["surge"][1] is None and r["common"][1] is None
    for lo, hi in list(r["channels"].values()) + [r["common"]]:
        assert (lo is None or 0.5 <= lo < 1.0) and (hi is None or 1.0 < hi <= 1.5)


def test_ranges_on_a_mismatched_vessel_at_another_step_are_crossings():
    """compensated_ranges on the strong-heavy vessel (mass x1.2, damping x0.7) at h = 0.05 s, short delays:
    every finite end is a crossing of that very loop (that vessel, that step; per channel with the
    others at T, common with all channels at c T): stable 0.006 inside, unstable 0.006 outside (the
    ends move by ~0.015 with the damping of the nominal vessel); the latency is the last stable one,
    the next step is unstable."""
    cdes = da.CompensatedDesign("short", da.backstepping_design(), delays=np.array([1.5, 0.7, 0.8]),
                                observer_time_constant=10.0, filter_time_constant=0.0)
    Mt, Dt, h = 1.2 * vessel.M_PAPER, 0.7 * vessel.D_PAPER, 0.05
    # scanned up to 28 steps of latency: the first unstable one (1.4 s), at the end of the scan
    r = da.compensated_ranges(cdes, M_true=Mt, D_true=Dt, h=h, c_min=0.2, c_max=3.0, dc=0.25, tol=2e-3,
                              max_latency_steps=28)
    blocks = {"surge": ((0,), 0), "sway": ((1, 2), 0), "yaw": ((1, 2), 1)}
    finite = 0
    for name, (b, ch) in blocks.items():
        f = lambda c: da.compensated_spectral_radius(cdes, b, c, 0, Mt, Dt, h, channel=ch)
        lo, hi = r["channels"][name]
        if lo is not None:
            finite += 1
            assert f(lo + 0.006) < da.UNSTABLE < f(lo - 0.006), (name, lo)
        if hi is not None:
            finite += 1
            assert f(hi - 0.006) < da.UNSTABLE < f(hi + 0.006), (name, hi)
    assert finite >= 2                                # surge and sway have an upper edge
    common = lambda c: max(da.compensated_spectral_radius(cdes, b, c, 0, Mt, Dt, h) for b in da.SUBSYSTEMS.values())
    assert r["common"][0] is None and common(r["common"][1] - 0.006) < da.UNSTABLE < common(r["common"][1] + 0.006)
    lat = lambda l: max(da.compensated_spectral_radius(cdes, b, 1.0, l, Mt, Dt, h) for b in da.SUBSYSTEMS.values())
    L = int(round(r["latency"] / h))
    assert lat(L) < da.UNSTABLE < lat(L + 1) and all(lat(l) < da.UNSTABLE for l in range(1, L))


def zoh_loop_run(ctrl, opts, delays, h, latency, ds, steps, eta0):
    """The real controller and predictor (dpcosim.closed_loop / dpcosim.predictor) at step h around
    the linear vessel written out here (nominal mass, linear damping x ds, exact ZOH by the matrix
    exponential of the augmented system, R = I), each channel receiving the command of t_(k - n_i),
    the measurement ``latency`` steps late (0 before). Returns x(t_k), k = 0..steps."""
    from scipy.linalg import expm

    Mt, Dt = vessel.M_PAPER, ds * vessel.D_PAPER
    aug = np.zeros((9, 9))
    aug[:3, 3:6] = np.eye(3) * h
    aug[3:6, 3:6] = -np.linalg.solve(Mt, Dt) * h
    aug[3:6, 6:] = np.linalg.inv(Mt) * h
    E = expm(aug)
    Phi, Gam = E[:6, :6], E[:6, 6:]
    n = np.rint(np.asarray(delays) / h).astype(int)
    pred = P.Predictor(delays, h, **opts)
    pstate, cstate = pred.initial_state(), ctrl.initial_state()
    x = np.concatenate((np.asarray(eta0, dtype=float), np.zeros(3)))
    X, cmds = [], []
    zero = np.zeros(3)
    for k in range(steps + 1):
        X.append(x.copy())
        y = x if latency == 0 else (X[k - latency] if k >= latency else np.zeros(6))
        u, eta_p, nu_p, aux = ctrl.compensated(pred, pstate, cstate, y[:3], y[3:], zero, zero)
        cmds.append(np.array(u, dtype=float))
        tau = np.array([cmds[k - n[i]][i] if k >= n[i] else 0.0 for i in range(3)])
        x = Phi @ x + Gam @ tau
        cstate = ctrl.advance_predicted(cstate, eta_p, nu_p, h, aux=aux)
        pstate = pred.update(pstate, y[:3], y[3:], u, load=zero)
    return np.array(X)


def _envelope_ratio(X, dof, early, late):
    """max |x_dof| over the late window / over the early window (windows in steps)."""
    a = np.abs(X[:, dof])
    return a[late[0]:late[1]].max() / a[early[0]:early[1]].max()


def test_ranges_latency_zero_when_one_step_destabilises():
    """The first predictor (T_w = 10 s, no filter) with the backstepping law at the paper's delays,
    sampled at h = 1 s (one step of latency: the measurement 1 s late; issue 11's co-simulation
    diverges with 0.5 s): simulated with the real predictor and law around the linear vessel, the
    loop decays without latency in surge and sway-yaw, and one step of latency makes surge grow.
    compensated_ranges must report a tolerated latency of 0 s (not one step more)."""
    h = 1.0
    bs = cl.BCFAAController(cl.bcfaa.BCFAAParams(gamma=np.zeros(3)))
    for eta0, dofs in (([1.0, 0.0, 0.0], (0,)), ([0.0, 1e-3, 1e-5], (1,))):
        X0 = zoh_loop_run(bs, P.UNFILTERED, T, h, 0, 1.0, 100, eta0)
        X1 = zoh_loop_run(bs, P.UNFILTERED, T, h, 1, 1.0, 100, eta0)
        for d in dofs:
            assert _envelope_ratio(X0, d, (20, 50), (70, 100)) < 0.1, ("no latency decays", d)
        if dofs == (0,):
            assert _envelope_ratio(X1, 0, (20, 50), (70, 100)) > 10.0     # one step: grows
    cdes = _design(da.backstepping_design(), P.UNFILTERED)
    r = da.compensated_ranges(cdes, h=h, c_min=0.9, c_max=1.1, dc=0.1, max_latency_steps=3)
    assert r["nominal_radius"] < 1.0
    assert r["latency"] == 0.0


def test_ranges_latency_on_a_more_damped_vessel():
    """A P-D law whose surge damping is mostly the hull's own (surge KP 4 x eq. 43, KD eq. 43, sway and
    yaw eq. 43's KP, KD; no integral), observer off, no filter, paper delays, h = 1 s, on a vessel with
    3 x the nominal linear damping: simulated with the real predictor and law around that vessel, it
    decays with 1, 2 and 3 steps of latency (every DOF) and surge grows with 4; with the nominal
    damping surge already grows with 2 steps. compensated_ranges(D_true=3 D) must give 3 s: the
    latency of the true vessel, not of the nominal damping."""
    h, ds = 1.0, 3.0
    g = cl.pid.GAINS_DELAY
    KP = np.array([4.0 * g["KP"][0], g["KP"][1], g["KP"][2]])
    ctrl = cl.PIDController(cl.pid.PIDParams(KP=KP, KI=np.zeros(3), KD=g["KD"].copy()))
    off = {"observer_time_constant": None, "filter_time_constant": 0.0}
    eta0 = [1.0, 1e-3, 1e-5]          # surge exactly linear; sway-yaw linear to the amplitude
    early, late = (100, 200), (400, 500)
    for lat in (1, 2, 3):
        X = zoh_loop_run(ctrl, off, T, h, lat, ds, 500, eta0)
        for d in (0, 1, 2):
            assert _envelope_ratio(X, d, early, late) < 0.6, (lat, d)
    X = zoh_loop_run(ctrl, off, T, h, 4, ds, 500, eta0)
    assert _envelope_ratio(X, 0, early, late) > 5.0
    X = zoh_loop_run(ctrl, off, T, h, 2, 1.0, 500, [1.0, 0.0, 0.0])
    assert _envelope_ratio(X, 0, early, late) > 2.0            # the nominal damping: 2 steps too many
    law = da.LinearDesign("pd", np.diag(KP), np.diag(g["KD"]), None, vessel.M_PAPER, vessel.D_PAPER)
    cdes = da.CompensatedDesign("pd", law, delays=T.copy(), observer_time_constant=None, filter_time_constant=0.0)
    r = da.compensated_ranges(cdes, M_true=vessel.M_PAPER, D_true=ds * vessel.D_PAPER, h=h, c_min=0.9,
                              c_max=1.1, dc=0.1, max_latency_steps=6)
    assert r["latency"] == pytest.approx(3.0)


@pytest.mark.parametrize("dofs", [(0,), (1, 2)], ids=["surge", "sway_yaw"])
def test_zero_delay_compensated_loop_is_the_typed_matrix(dofs):
    """Assumed and true delays 0, no latency, observer off, no filter: the predictor predicts nothing
    (x_hat = the measurement), so the loop is the plain sampled loop x+ = (Phi_t - Gam_t K) x on the
    true vessel (mass x 1.1, damping x 0.8; ZOH by the matrix exponential here). The state is the
    documented one: plant [eta, nu] (2n), the one-step prediction x_hat[k|k-1] (2n) and the observer's
    nu prediction (n), both (Phi_0 - Gam_0 K) x on the nominal model, and one slot of command history
    u[k-1] = -K x (n): (2n + 3n + n) square, every column but the plant's zero."""
    from scipy.linalg import expm

    dofs = list(dofs)
    n = len(dofs)
    bs = da.backstepping_design()
    ix = np.ix_(dofs, dofs)
    K = np.hstack((bs.Kp[ix], bs.Kd[ix]))

    def zoh(M, D):
        aug = np.zeros((3 * n, 3 * n))
        aug[:n, n:2 * n] = np.eye(n) * H
        aug[n:2 * n, n:2 * n] = -np.linalg.solve(M, D) * H
        aug[n:2 * n, 2 * n:] = np.linalg.inv(M) * H
        E = expm(aug)
        return E[:2 * n, :2 * n], E[:2 * n, 2 * n:]

    Mt, Dt = 1.1 * vessel.M_PAPER, 0.8 * vessel.D_PAPER
    Phit, Gamt = zoh(Mt[ix], Dt[ix])
    Phi0, Gam0 = zoh(vessel.M_PAPER[ix], vessel.D_PAPER[ix])
    want = np.zeros((6 * n, 6 * n))
    want[:2 * n, :2 * n] = Phit - Gamt @ K
    want[2 * n:4 * n, :2 * n] = Phi0 - Gam0 @ K
    want[4 * n:5 * n, :2 * n] = (Phi0 - Gam0 @ K)[n:]
    want[5 * n:, :2 * n] = -K
    cdes = da.CompensatedDesign("zero", bs, delays=np.zeros(3), observer_time_constant=None, filter_time_constant=0.0)
    A = da.compensated_closed_loop(cdes, dofs, true_delays=np.zeros(n), M_true=Mt, D_true=Dt, h=H)
    assert A.shape == want.shape
    scale = np.abs(want).max(axis=1, keepdims=True)     # rows of very different units (N vs m)
    assert np.all(np.abs(A - want) <= 1e-9 * scale)


def _zoh_typed(M, D, h):
    """ZOH of M nu' + D nu = tau, eta' = nu (R = I) by the matrix exponential, typed here."""
    from scipy.linalg import expm

    n = M.shape[0]
    aug = np.zeros((3 * n, 3 * n))
    aug[:n, n:2 * n] = np.eye(n) * h
    aug[n:2 * n, n:2 * n] = -np.linalg.solve(M, D) * h
    aug[n:2 * n, 2 * n:] = np.linalg.inv(M) * h
    E = expm(aug)
    return E[:2 * n, :2 * n], E[:2 * n, 2 * n:]


@pytest.mark.parametrize("dofs", [(0,), (1, 2)], ids=["surge", "sway_yaw"])
def test_zero_delay_loop_with_one_step_of_latency_is_the_typed_matrix(dofs):
    """Every delay 0, the measurement one step late, observer off, no filter, true vessel mass x 1.1 and
    damping x 0.8: the state is the documented one, plant x (2n), the measurement slot y = x[k-1] (2n),
    x_hat[k|k-1] (2n), the nu prediction (n), one command slot (n): x+ = Phi_t x - Gam_t K y, y+ = x,
    x_hat+ = (Phi_0 - Gam_0 K) y, nu_pred+ = its nu rows, u+ = -K y (typed here)."""
    dofs = list(dofs)
    n = len(dofs)
    bs = da.backstepping_design()
    ix = np.ix_(dofs, dofs)
    K = np.hstack((bs.Kp[ix], bs.Kd[ix]))
    Mt, Dt = 1.1 * vessel.M_PAPER, 0.8 * vessel.D_PAPER
    Phit, Gamt = _zoh_typed(Mt[ix], Dt[ix], H)
    Phi0, Gam0 = _zoh_typed(vessel.M_PAPER[ix], vessel.D_PAPER[ix], H)
    want = np.zeros((8 * n, 8 * n))
    y = slice(2 * n, 4 * n)
    want[:2 * n, :2 * n] = Phit
    want[:2 * n, y] = -Gamt @ K
    want[y, :2 * n] = np.eye(2 * n)
    want[4 * n:6 * n, y] = Phi0 - Gam0 @ K
    want[6 * n:7 * n, y] = (Phi0 - Gam0 @ K)[n:]
    want[7 * n:, y] = -K
    cdes = da.CompensatedDesign("zero", bs, delays=np.zeros(3), observer_time_constant=None, filter_time_constant=0.0)
    A = da.compensated_closed_loop(cdes, dofs, true_delays=np.zeros(n), latency_steps=1, M_true=Mt, D_true=Dt, h=H)
    assert A.shape == want.shape
    scale = np.abs(want).max(axis=1, keepdims=True) + 1e-300
    assert np.all(np.abs(A - want) <= 1e-9 * scale)


def test_two_step_delay_loop_reproduces_the_predictor_in_simulation():
    """Assumed and true delays of 2 steps (h = 1 s, 2 s on every channel: two command slots), the first
    predictor (observer T_w = 10 s, no filter) and the backstepping law, surge: A^k X0 is the run of the
    real predictor and law around the linear vessel (zoh_loop_run), eta and nu, to rounding."""
    h = 1.0
    bs = cl.BCFAAController(cl.bcfaa.BCFAAParams(gamma=np.zeros(3)))
    delays = np.array([2.0, 2.0, 2.0])
    X = zoh_loop_run(bs, P.UNFILTERED, delays, h, 0, 1.0, 40, [1.0, 0.0, 0.0])
    cdes = da.CompensatedDesign("bs", da.backstepping_design(), delays=delays,
                                observer_time_constant=P.UNFILTERED["observer_time_constant"],
                                filter_time_constant=P.UNFILTERED["filter_time_constant"])
    A = da.compensated_closed_loop(cdes, (0,), h=h)
    Z = np.zeros(A.shape[0])
    Z[0] = 1.0
    xs = []
    for _ in range(len(X)):
        xs.append(Z[:2].copy())
        Z = A @ Z
    xs = np.array(xs)
    assert np.max(np.abs(X[:, 0])) > 0.5 and np.max(np.abs(X[:, 3])) > 1e-3
    assert np.max(np.abs(xs[:, 0] - X[:, 0])) < 1e-9
    assert np.max(np.abs(xs[:, 1] - X[:, 3])) < 1e-9


def test_compensated_radius_default_is_the_assumed_delay(paper):
    """The default c = 1 (true delay = assumed): on the nominal model without observer or filter the
    predictor removes the delay, so the radius is the delay-free loop's, rho(Phi - Gam K), typed here
    (surge, backstepping eq. 14 with the paper's K1, K2, h = 1 s, T = 15 s); c = 2 is not."""
    h = 1.0
    m, d = vessel.M_PAPER[:1, :1], vessel.D_PAPER[:1, :1]
    k1, k2 = paper.K1[0], paper.K2[0]
    K = np.array([[1.0 + k2 * k1, m[0, 0] * k1 + k2 - d[0, 0]]])
    Phi, Gam = _zoh_typed(m, d, h)
    rho = np.max(np.abs(np.linalg.eigvals(Phi - Gam @ K)))
    cdes = da.CompensatedDesign("bs", da.backstepping_design(), observer_time_constant=None, filter_time_constant=0.0)
    assert da.compensated_spectral_radius(cdes, (0,), h=h) == pytest.approx(rho, abs=1e-6)
    assert abs(da.compensated_spectral_radius(cdes, (0,), c=2.0, h=h) - rho) > 1e-3


def test_compensated_radius_of_one_channel_with_integer_delays():
    """channel = 0 scales only sway's true delay (c T_v, yaw at T_r): the radius is that of the loop with
    the true delays [c T_v, T_r] typed here, not of both scaled; and delays typed as integers (15, 12
    s) are the same seconds as 15.0, 12.0 (1.05 x 12 = 12.6 s, not truncated to 12). Backstepping, no
    observer or filter, h = 1 s."""
    law = da.backstepping_design()
    opts = dict(observer_time_constant=None, filter_time_constant=0.0)
    cf = da.CompensatedDesign("f", law, delays=np.array([15.0, 12.0, 12.0]), **opts)
    ci = da.CompensatedDesign("i", law, delays=[15, 12, 12], **opts)
    h, c = 1.0, 1.05

    def rho(true):
        return np.max(np.abs(np.linalg.eigvals(da.compensated_closed_loop(cf, (1, 2), true_delays=true, h=h))))

    one, both, none = rho([c * 12.0, 12.0]), rho([c * 12.0, c * 12.0]), rho([12.0, 12.0])
    assert abs(one - both) > 1e-4 and abs(one - none) > 1e-4
    for cdes in (cf, ci):
        assert da.compensated_spectral_radius(cdes, (1, 2), c=c, h=h, channel=0) == pytest.approx(one, abs=1e-9)
        assert da.compensated_spectral_radius(cdes, (1, 2), c=c, h=h) == pytest.approx(both, abs=1e-9)


def test_designs_keep_the_vessel_they_are_given(paper):
    """backstepping_design / pid_design with a vessel of mass x 1.1 and damping x 3 carry that vessel
    (M, D): the backstepping gain Kd = M K1 + K2 - D cancels the damping, so the delay-free Q(s) is
    M s^2 + (M K1 + K2) s + I + K2 K1; the PID's is M s^3 + D s^2 + Kd s^2 + Kp s + Ki (eq. 43's gains,
    typed from the paper)."""
    M, D = 1.1 * vessel.M_PAPER, 3.0 * vessel.D_PAPER
    K1, K2 = np.diag(paper.K1), np.diag(paper.K2)
    bs = da.backstepping_design(M=M, D=D)
    pid = da.pid_design("delay", M=M, D=D)
    for des in (bs, pid):
        assert np.array_equal(des.M, M) and np.array_equal(des.D, D)
    for s in (0.05 + 0.1j, -0.02 + 0.3j):
        want_bs = s * s * M + s * (M @ K1 + K2) + np.eye(3) + K2 @ K1
        want_pid = (s ** 3 * M + s * s * D + s * s * np.diag(paper.KD_delay) + s * np.diag(paper.KP_delay)
                    + np.diag(paper.KI_delay))
        for des, want in ((bs, want_bs), (pid, want_pid)):
            Q, _ = da.char_matrix(des, s, np.zeros(3))
            assert np.allclose(Q, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
