"""Metrics of orchestration/metrics.py on synthetic series with closed-form answers.

IAE, ISE and ITAE of e = e0 exp(-a t) over [0, T]:
    IAE  = |e0| / a (1 - exp(-a T))
    ISE  = e0^2 / (2 a) (1 - exp(-2 a T))
    ITAE = |e0| (1 - exp(-a T) (1 + a T)) / a^2
"""

import math

import numpy as np
import pytest

from orchestration import metrics
from orchestration.results import as_structured

COLUMNS = ("time", "vessel.x", "vessel.y", "vessel.psi")


def results_of(t, x, y, psi, **extra):
    cols = list(COLUMNS) + list(extra)
    data = np.column_stack([t, x, y, psi] + [extra[c] for c in extra])
    return as_structured(cols, data.tolist())


def exp_closed_form(e0, a, T):
    iae = abs(e0) / a * (1 - math.exp(-a * T))
    ise = e0 * e0 / (2 * a) * (1 - math.exp(-2 * a * T))
    itae = abs(e0) * (1 - math.exp(-a * T) * (1 + a * T)) / a**2
    return iae, ise, itae


@pytest.fixture(scope="module")
def decay():
    T, dt = 40.0, 1e-3
    t = np.arange(int(round(T / dt)) + 1) * dt
    eta_d = (3.0, -2.0, 0.5)
    cases = {"x": (-10.0, 0.1), "y": (5.0, 0.25), "psi": (-0.2, 0.3)}
    e = {dof: e0 * np.exp(-a * t) for dof, (e0, a) in cases.items()}
    res = results_of(t, eta_d[0] + e["x"], eta_d[1] + e["y"], eta_d[2] + e["psi"])
    return T, cases, eta_d, metrics.compute(res, eta_d)


@pytest.mark.parametrize("dof", ["x", "y", "psi"])
def test_iae_ise_itae_of_an_exponential_decay(decay, dof):
    T, cases, _, m = decay
    iae, ise, itae = exp_closed_form(*cases[dof], T)
    assert m[dof]["IAE"] == pytest.approx(iae, rel=1e-5)
    assert m[dof]["ISE"] == pytest.approx(ise, rel=1e-5)
    assert m[dof]["ITAE"] == pytest.approx(itae, rel=1e-5)


def test_excursion_final_and_no_overshoot_of_a_monotone_decay(decay):
    T, cases, _, m = decay
    for dof, (e0, a) in cases.items():
        assert m[dof]["max_excursion"] == pytest.approx(abs(e0), rel=1e-12)
        assert m[dof]["final"] == pytest.approx(abs(e0) * math.exp(-a * T), rel=1e-9)
        assert m[dof]["overshoot_percent"] == 0.0
    assert m["psi"]["max_excursion_deg"] == pytest.approx(math.degrees(0.2), rel=1e-12)
    # settling into 0.5 m: 10 exp(-0.1 t) = 0.5 at t = 10 ln 20 (first sample after it)
    assert m["x"]["settling_time"] == pytest.approx(10 * math.log(20), abs=2e-3)
    # 1 deg band: 0.2 exp(-0.3 t) = pi/180
    assert m["psi"]["settling_time"] == pytest.approx(math.log(0.2 / math.radians(1)) / 0.3, abs=2e-3)


def test_heading_error_is_wrapped():
    t = np.arange(11) * 1.0
    psi_d = math.pi - 0.01
    psi = np.full(11, -math.pi + 0.01)    # 0.02 rad past the set-point, across the +-pi seam
    res = results_of(t, np.zeros(11), np.zeros(11), psi)
    e = metrics.errors(res, (0.0, 0.0, psi_d))["psi"]
    np.testing.assert_allclose(e, 0.02, rtol=1e-9)
    m = metrics.compute(res, (0.0, 0.0, psi_d))
    assert m["psi"]["IAE"] == pytest.approx(0.2, rel=1e-9)


def test_settling_time_on_a_hand_made_series():
    t = np.arange(11) * 2.0
    e = np.array([5, 3, 1, 0.4, -0.6, 0.3, 0.2, 0.1, 0.0, 0.0, 0.0])
    assert metrics.settling_time(t, e, 0.5) == 10.0        # last outside at index 4 -> t[5]
    assert metrics.settling_time(t, e, 0.7) == 6.0         # last outside at index 2 (|1| > 0.7)
    assert metrics.settling_time(t, np.full(11, 0.1), 0.5) == 0.0
    assert math.isnan(metrics.settling_time(t, np.r_[np.zeros(10), 1.0], 0.5))


def test_overshoot_on_a_hand_made_series():
    t = np.arange(6) * 1.0
    x = np.array([5.0, 2.0, -1.5, -0.5, 0.2, 0.0])        # past the set-point by 1.5 m: 30 %
    y = np.array([-4.0, -1.0, 1.0, 0.5, 0.0, 0.0])        # from below, past by 1.0 m: 25 %
    psi = np.array([0.1, 0.05, 0.02, 0.01, 0.0, 0.0])     # never past: 0 %
    m = metrics.compute(results_of(t, x, y, psi))
    assert m["x"]["overshoot_percent"] == pytest.approx(30.0, rel=1e-12)
    assert m["y"]["overshoot_percent"] == pytest.approx(25.0, rel=1e-12)
    assert m["psi"]["overshoot_percent"] == 0.0
    assert m["x"]["max_excursion"] == 5.0 and m["y"]["max_excursion"] == 4.0
    assert m["x"]["final"] == 0.0
    # IAE by hand (trapezoid on unit steps): x: (5+2)/2 + (2+1.5)/2 + (1.5+.5)/2 + (.5+.2)/2 + .2/2
    assert m["x"]["IAE"] == pytest.approx(3.5 + 1.75 + 1.0 + 0.35 + 0.1, rel=1e-12)


def test_overshoot_undefined_without_initial_error():
    t = np.arange(4) * 1.0
    m = metrics.compute(results_of(t, np.array([0.0, 1.0, 0.0, 0.0]), np.zeros(4), np.zeros(4)))
    assert math.isnan(m["x"]["overshoot_percent"])


def test_wear_is_total_variation_and_energy_is_the_integral_of_tau_squared():
    t = np.arange(5) * 0.5
    tau_x = np.array([0.0, 2.0, -1.0, -1.0, 3.0])           # TV = 2 + 3 + 0 + 4 = 9
    tau_y = np.full(5, 4.0)                                  # constant: wear 0, energy 16 * 2 s
    tau_n = np.array([1e6, -1e6, 1e6, -1e6, 1e6])            # TV = 8e6
    z = np.zeros(5)
    m = metrics.compute(results_of(t, z, z, z, **{"vessel.tau_x": tau_x, "vessel.tau_y": tau_y,
                                                  "vessel.tau_n": tau_n}))
    assert m["tau_x"]["wear"] == 9.0
    assert m["tau_y"]["wear"] == 0.0
    assert m["tau_n"]["wear"] == 8e6
    assert m["tau_y"]["energy"] == pytest.approx(32.0, rel=1e-12)
    # trapezoid of tau_x^2 = [0, 4, 1, 1, 9]: 0.5 * ((0+4) + (4+1) + (1+1) + (1+9)) / 2
    assert m["tau_x"]["energy"] == pytest.approx(0.25 * (4 + 5 + 2 + 10), rel=1e-12)


def test_wear_of_a_sine_is_four_amplitudes_per_period():
    t = np.arange(0, 100.0 + 1e-9, 1e-3)
    tau = 2.5e5 * np.sin(2 * math.pi * t / 10.0)            # 10 periods
    z = np.zeros_like(t)
    m = metrics.compute(results_of(t, z, z, z, **{"vessel.tau_x": tau}))
    assert m["tau_x"]["wear"] == pytest.approx(10 * 4 * 2.5e5, rel=1e-6)
    assert m["tau_x"]["energy"] == pytest.approx(2.5e5**2 * 50.0, rel=1e-6)


def test_delivered_thrust_is_preferred_over_the_command():
    t = np.arange(3) * 1.0
    z = np.zeros(3)
    res = results_of(t, z, z, z, **{"controller.tau_x": np.array([0.0, 10.0, 0.0]),
                                    "vessel.tau_x": np.array([0.0, 0.0, 1.0]),
                                    "controller.tau_y": np.array([0.0, 5.0, 5.0])})
    m = metrics.compute(res)
    assert m["tau_x"]["wear"] == 1.0            # from vessel.tau_x (what the hull got)
    assert m["tau_y"]["wear"] == 5.0            # falls back to the command
    assert "tau_n" not in m


def test_table_lists_every_dof_and_channel():
    t = np.arange(4) * 1.0
    z = np.zeros(4)
    x = np.array([1.0, 0.5, 0.1, 0.0])
    m = metrics.compute(results_of(t, x, x, x, **{"vessel.tau_x": x, "vessel.tau_y": x, "vessel.tau_n": x}))
    text = metrics.table(m)
    lines = text.splitlines()
    assert "IAE" in lines[0] and "ITAE" in lines[0] and "settle" in lines[0]
    for name in ("x", "y", "psi", "tau_x", "tau_y", "tau_n"):
        assert any(line.split()[0] == name for line in lines[1:] if line.split())


def test_dp_columns_come_from_the_dp_table():
    """Issue 15: with pose and thrust declared under other names, the metrics are the closed forms
    of those columns (and a table that names nothing of the catalogue needs no vessel.*)."""
    t = np.linspace(0.0, 20.0, 2001)
    e0, a = 4.0, 0.3
    data = np.column_stack([t, e0 * np.exp(-a * t), 0 * t, 0 * t, 2.0 * np.ones_like(t)])
    res = as_structured(["time", "ship.north", "ship.east", "ship.heading", "hull.fx"], data.tolist())
    dp = {"pose": ("ship.north", "ship.east", "ship.heading"), "thrust_delivered": ("hull.fx", "hull.fy", "hull.fn")}
    m = metrics.compute(res, (0.0, 0.0, 0.0), dp=dp)
    iae, ise, itae = exp_closed_form(e0, a, 20.0)
    assert m["x"]["IAE"] == pytest.approx(iae, rel=1e-5)
    assert m["x"]["ISE"] == pytest.approx(ise, rel=1e-4)
    assert m["tau_x"]["energy"] == pytest.approx(4.0 * 20.0, rel=1e-12)      # int 2^2 dt
    assert "tau_y" not in m                                                  # hull.fy is not recorded
    with pytest.raises(ValueError, match="vessel.x"):
        metrics.compute(res)                                                 # the catalogue's names are absent


def test_generic_figure_draws_every_type(tmp_path):
    from orchestration.plots import plot_outputs
    from orchestration.results import as_structured as typed
    rows = [[0.1 * k, 0.5 * k, k, k % 2 == 0, f"n{k % 3}", 1 + k % 3] for k in range(20)]
    res = typed(["time", "a.r", "a.i", "a.b", "a.s", "a.e"], rows,
                ["Real", "Real", "Integer", "Boolean", "String", "Enumeration"])
    path = plot_outputs(res, tmp_path, ["a.r", "a.i", "a.b", "a.s", "a.e", "a.missing"], title="(t)")
    assert path.name == "outputs.png" and path.stat().st_size > 10_000
