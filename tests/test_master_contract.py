"""The master's timing contract (SPEC section 6, master.py docstring), to machine precision.

Short runs of the catalogue systems through ``run_system``; the truth is the pure model code of
``dpcosim`` (pid, bcfaa, environment, vessel), evaluated here on the rows of each run:

* delayed thrust: ``vessel.tau_i[k] == controller.tau_i[k - n_i]`` and ``0.0`` for ``k < n_i``
  (n = 150, 100, 120 at h = 0.1 s), and the vessel integrates exactly that input over [t_k, t_k + h);
* T = 0: ``vessel.tau == controller.tau`` at every row, and the controller output of row k is the
  control law at the vessel state of row k with the integrator state reconstructed from the rows:
  Jacobi ``I_k = h sum_{j<k} e_j``; Gauss-Seidel (the controller steps after the vessel, so it
  integrates over [t_j, t_j + h) with e(t_{j+1})) ``I_k = h sum_{j=1..k} e_j``;
* the time column is ``t0 + k h`` computed from k, never accumulated.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from dpcosim import bcfaa, environment, pid, vessel
from orchestration import system as system_mod
from orchestration.build import DEFAULT_OUT, ensure_fmus
from orchestration.errors import DivergenceError
from orchestration.master import Master
from orchestration.results import read_csv
from orchestration.run import run_system

FMU_DIR = Path(os.environ.get("DPCOSIM_FMU_DIR", DEFAULT_OUT))
H = 0.1
THRUST = ("tau_x", "tau_y", "tau_n")
ENV = ("tau_env_x", "tau_env_y", "tau_env_n")
PAPER_DELAY_STEPS = (150, 100, 120)     # [15, 10, 12] s at h = 0.1 s
ALGORITHMS = ("jacobi", "gauss-seidel")


@pytest.fixture(scope="module")
def fmu_paths():
    paths = ensure_fmus(FMU_DIR, quiet=True)
    return {k: str(v) for k, v in paths.items()}


@pytest.fixture(scope="module")
def run(fmu_paths, tmp_path_factory):
    """``run(system, algorithm, stop_time)`` -> results array, each run done once per module."""
    cache = {}

    def do(system, algorithm="jacobi", stop_time=30.0, **kw):
        key = (str(system), algorithm, stop_time, json.dumps(kw, sort_keys=True, default=str))
        if key not in cache:
            out = tmp_path_factory.mktemp("run")
            r = run_system(system, out=out, stop_time=stop_time, algorithm=algorithm, plot=False,
                           fmu_dir=FMU_DIR, **kw)
            assert r.ok and r.metadata["status"] == "ok"
            cache[key] = r.results
        return cache[key]

    return do


def derived(tmp_path_factory, base, body, name="derived.toml"):
    """A system file extending a catalogue system with ``body``."""
    path = tmp_path_factory.mktemp("sys") / name
    path.write_text(f"extends = {json.dumps(str(system_mod.CATALOGUE / (base + '.toml')))}\n{body}")
    return path


def cols(res, comp, names):
    return np.column_stack([res[f"{comp}.{n}"] for n in names])


def state(res):
    return cols(res, "vessel", ("x", "y", "psi")), cols(res, "vessel", ("u", "v", "r"))


def pid_reference(res, params, h, gauss_seidel):
    """Controller output per row from the pure PID law, integrator reconstructed from the rows."""
    eta, nu = state(res)
    integral = np.zeros(3)
    out = []
    for k in range(len(res)):
        if gauss_seidel and k > 0:
            integral = pid.integral_step(integral, eta[k], params, h)
        out.append(pid.control(eta[k], nu[k], integral, np.zeros(3), params))
        if not gauss_seidel:
            integral = pid.integral_step(integral, eta[k], params, h)
    return np.array(out)


def bcfaa_reference(res, params, h, gauss_seidel):
    """Controller output per row from the pure BCFAA law; theta (eq. 30) reconstructed from the rows.

    The disturbance feedforward is the environment output of the same row (undelayed connection).
    """
    eta, nu = state(res)
    ff = cols(res, "environment", ENV)
    theta = bcfaa.initial_theta(params)
    out = []
    for k in range(len(res)):
        if gauss_seidel and k > 0:
            theta = theta + h * bcfaa.theta_dot(eta[k], nu[k], params)
        out.append(bcfaa.control(eta[k], nu[k], theta, ff[k], params))
        if not gauss_seidel:
            theta = theta + h * bcfaa.theta_dot(eta[k], nu[k], params)
    return np.array(out)


def assert_close_per_channel(actual, expected, rel=1e-9):
    """|actual - expected| <= rel * max|expected| per channel (robust at zero crossings)."""
    scale = np.max(np.abs(expected), axis=0)
    err = np.max(np.abs(actual - expected), axis=0)
    assert np.all(err <= rel * scale), f"max error {err} vs scale {scale}"
    return err / scale


# ---- (a) the paper's delay T = [15, 10, 12] s on connections.thrust -----------------------------
@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("system", ["pid_svd", "bcfaa_svd"])
def test_delayed_thrust_is_the_command_shifted_exactly(run, system, algorithm):
    res = run(system, algorithm, 32.0)
    assert len(res) == 321
    for ch, n in zip(THRUST, PAPER_DELAY_STEPS):
        delivered, command = res[f"vessel.{ch}"], res[f"controller.{ch}"]
        assert np.all(delivered[:n] == 0.0), ch                      # the connection's initial value
        assert np.array_equal(delivered[n:], command[:-n]), ch      # bit-exact shift by n_i rows
        assert np.all(command[:n] != 0.0), ch                        # (the test is not vacuous)
        # one row less or more of lag would not match
        assert not np.array_equal(delivered[n + 1:], command[:-n - 1])
        assert not np.array_equal(delivered[n - 1:], command[:-n + 1])


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("system", ["pid_svd_uncompensated", "bcfaa_svd_uncompensated", "pid_svd",
                                    "pid_svd_nodelay", "bcfaa_svd_nodelay"])
def test_vessel_integrates_the_recorded_input_over_the_step(run, system, algorithm):
    """x_{k+1} = vessel.step(x_k, [delivered tau_k, environment load_k], h): the value the vessel
    receives over [t_k, t_k + h) is the one recorded in row k (both orderings: the vessel steps first).
    The vessel parameters are the system file's (the delayed systems run a mismatched vessel)."""
    res = run(system, algorithm, 32.0)
    x = cols(res, "vessel", ("x", "y", "psi", "u", "v", "r"))
    u = np.column_stack([cols(res, "vessel", THRUST), cols(res, "environment", ENV)])
    st = system_mod.load(system).components["vessel"].start
    params = vessel.VesselParams(
        mass_scale=st.get("mass_scale", 1.0), damping_scale=st.get("damping_scale", 1.0),
        d_quad=np.array([st.get(f"d_quad_{c}", 0.0) for c in "xyn"]),
        bias=np.array([st.get(f"bias_{c}", 0.0) for c in "xyn"]))
    pred = np.array([vessel.step(x[k], u[k], H, params) for k in range(len(res) - 1)])
    np.testing.assert_allclose(x[1:], pred, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_delayed_pid_output_is_the_law_at_the_current_measurement(run, algorithm):
    """The delay is on the thrust, not the measurement: the command of row k uses the state of row k
    (with the eq. 43 gains of the delayed systems)."""
    res = run("pid_svd_uncompensated", algorithm, 32.0)
    params = pid.PIDParams(KP=pid.GAINS_DELAY["KP"], KI=pid.GAINS_DELAY["KI"], KD=pid.GAINS_DELAY["KD"])
    ref = pid_reference(res, params, H, algorithm == "gauss-seidel")
    assert_close_per_channel(cols(res, "controller", THRUST), ref)


# ---- (b) T = 0 -----------------------------------------------------------------------------------
@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("system", ["pid_svd_nodelay", "bcfaa_svd_nodelay"])
def test_without_delay_the_vessel_gets_the_command_of_the_same_row(run, system, algorithm):
    res = run(system, algorithm, 32.0)
    for ch in THRUST:
        assert np.array_equal(res[f"vessel.{ch}"], res[f"controller.{ch}"]), ch


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_pid_output_equals_the_pure_law_with_the_reconstructed_integral(run, algorithm):
    res = run("pid_svd_nodelay", algorithm, 100.0)
    params = pid.PIDParams()                                       # eq. 42 gains, eta_d = 0
    gs = algorithm == "gauss-seidel"
    tau = cols(res, "controller", THRUST)
    assert_close_per_channel(tau, pid_reference(res, params, H, gs))
    # the other ordering's integrator is measurably wrong: the check discriminates the two
    wrong = pid_reference(res, params, H, not gs)
    scale = np.max(np.abs(wrong), axis=0)
    assert np.max(np.abs(tau - wrong) / scale) > 1e-7


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_bcfaa_output_equals_the_pure_law_with_the_reconstructed_theta(run, algorithm):
    res = run("bcfaa_svd_nodelay", algorithm, 32.0)
    params = bcfaa.BCFAAParams()
    gs = algorithm == "gauss-seidel"
    tau = cols(res, "controller", THRUST)
    assert_close_per_channel(tau, bcfaa_reference(res, params, H, gs))
    # theta matters (a frozen theta or the other ordering would not match)
    frozen = np.array([bcfaa.control(e, n, bcfaa.initial_theta(params), f, params) for e, n, f in
                       zip(*state(res), cols(res, "environment", ENV))])
    assert np.max(np.abs(tau - frozen) / np.max(np.abs(frozen), axis=0)) > 1e-4
    wrong = bcfaa_reference(res, params, H, not gs)
    assert np.max(np.abs(tau - wrong) / np.max(np.abs(wrong), axis=0)) > 1e-6


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("system", ["pid_svd_nodelay", "bcfaa_svd"])
def test_environment_output_is_the_svd_load_of_the_same_row(run, system, algorithm):
    res = run(system, algorithm, 32.0)
    eta, nu = state(res)
    p = environment.EnvironmentParams()
    ref = np.array([environment.svd_load(e, n, p) for e, n in zip(eta, nu)])
    assert_close_per_channel(cols(res, "environment", ENV), ref)


def test_time_column_is_t0_plus_k_h_never_accumulated(run):
    res = run("pid_svd_nodelay", "jacobi", 100.0)
    t = res["time"]
    assert len(t) == 1001
    assert np.array_equal(t, 0.0 + np.arange(1001) * 0.1)
    assert t[1000] == 100.0 and t[-1] == 100.0
    assert t[3] == 3 * 0.1                                   # 0.30000000000000004, as k * h gives
    # what accumulation would have produced (and does not match)
    acc = np.cumsum(np.r_[0.0, np.full(1000, 0.1)])
    assert acc[-1] != 100.0 and not np.array_equal(t, acc)


def test_time_grid_with_a_nonzero_start_time(run, tmp_path_factory):
    path = derived(tmp_path_factory, "pid_svd_nodelay",
                   "[experiment]\nstart_time = 2.5\nstop_time = 7.5\n")
    res = run(path, "jacobi", None)
    assert np.array_equal(res["time"], 2.5 + np.arange(51) * 0.1)
    assert res["time"][-1] == 7.5


def test_mixed_zero_and_nonzero_delays_on_one_connection(run, tmp_path_factory):
    path = derived(tmp_path_factory, "pid_svd_nodelay",
                   "[connections.thrust]\ndelay = [0.0, 0.5, 1.0]\n", name="mixed.toml")
    for algorithm in ALGORITHMS:
        res = run(path, algorithm, 5.0)
        assert np.array_equal(res["vessel.tau_x"], res["controller.tau_x"])
        for ch, n in (("tau_y", 5), ("tau_n", 10)):
            assert np.all(res[f"vessel.{ch}"][:n] == 0.0)
            assert np.array_equal(res[f"vessel.{ch}"][n:], res[f"controller.{ch}"][:-n])


def test_a_delay_on_the_measurement_connection(run, tmp_path_factory):
    """Any connection may carry a delay: the controller then sees the state 3 rows old (0 before)."""
    path = derived(tmp_path_factory, "pid_svd_nodelay",
                   "[connections.measurement]\ndelay = 0.3\n", name="meas.toml")
    res = run(path, "jacobi", 5.0)
    for var in ("x", "y", "psi", "u", "v", "r"):
        seen, true = res[f"controller.{var}"], res[f"vessel.{var}"]
        assert np.all(seen[:3] == 0.0)
        assert np.array_equal(seen[3:], true[:-3])
    # and the command is the law at the delayed measurement
    eta = cols(res, "controller", ("x", "y", "psi"))
    nu = cols(res, "controller", ("u", "v", "r"))
    params, integral, ref = pid.PIDParams(), np.zeros(3), []
    for k in range(len(res)):
        ref.append(pid.control(eta[k], nu[k], integral, np.zeros(3), params))
        integral = pid.integral_step(integral, eta[k], params, H)
    assert_close_per_channel(cols(res, "controller", THRUST), np.array(ref))


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_delayed_inputs_are_history_in_both_orderings(run, tmp_path_factory, algorithm):
    """BCFAA with a delayed measurement and the undelayed feedforward: Gauss-Seidel refreshes the
    feedforward before the controller steps, but the delayed measurement stays the value of row k,
    so theta (which depends on the measurement only) evolves as in Jacobi."""
    path = derived(tmp_path_factory, "bcfaa_svd_nodelay",
                   "[connections.measurement]\ndelay = 0.3\n", name="bcfaa_meas.toml")
    res = run(path, algorithm, 5.0)
    for var in ("x", "y", "psi", "u", "v", "r"):
        assert np.all(res[f"controller.{var}"][:3] == 0.0)
        assert np.array_equal(res[f"controller.{var}"][3:], res[f"vessel.{var}"][:-3])
    eta = cols(res, "controller", ("x", "y", "psi"))
    nu = cols(res, "controller", ("u", "v", "r"))
    ff = cols(res, "environment", ENV)
    params = bcfaa.BCFAAParams()
    theta, ref = bcfaa.initial_theta(params), []
    for k in range(len(res)):
        ref.append(bcfaa.control(eta[k], nu[k], theta, ff[k], params))
        theta = theta + H * bcfaa.theta_dot(eta[k], nu[k], params)
    assert_close_per_channel(cols(res, "controller", THRUST), np.array(ref))


# ---- (c) Jacobi vs Gauss-Seidel ------------------------------------------------------------------
@pytest.mark.parametrize("system", ["pid_svd_nodelay", "bcfaa_svd_nodelay"])
def test_jacobi_and_gauss_seidel_differ_slightly(run, system):
    j = run(system, "jacobi", 32.0)
    g = run(system, "gauss-seidel", 32.0)
    vessel_cols = [f"vessel.{v}" for v in ("x", "y", "psi", "u", "v", "r")]
    env_cols = [f"environment.{v}" for v in ENV]
    for c in vessel_cols + env_cols:                    # the vessel's first step is the same
        assert np.array_equal(j[c][:2], g[c][:2]), c
    for c in [f"controller.{v}" for v in THRUST]:
        assert j[c][0] == g[c][0]                       # the first command too
    assert any(not np.array_equal(j[c][2:], g[c][2:]) for c in vessel_cols)
    for c, scale in (("vessel.x", 10.0), ("vessel.y", 5.0)):
        d = np.max(np.abs(j[c] - g[c]))
        assert 0.0 < d < 0.01 * scale, (c, d)           # close: below 1 % of the initial offset


# ---- master mechanics -----------------------------------------------------------------------------
def _master(path_or_name, fmu_paths, **over):
    system = system_mod.with_overrides(system_mod.load(path_or_name), **over)
    return Master(system, fmu_paths)


def _count_calls(m):
    """Count getReal, setReal and doStep per component of master ``m`` (its Slave objects)."""
    counts = {n: {"get": 0, "set": 0, "step": 0} for n in m.slaves}
    for name, s in m.slaves.items():
        def wrap(fn, key, name=name):
            def inner(*a, **k):
                counts[name][key] += 1
                return fn(*a, **k)
            return inner
        s.get_real = wrap(s.get_real, "get")
        s.set_real = wrap(s.set_real, "set")
        s.do_step = wrap(s.do_step, "step")
    return counts


def test_jacobi_makes_one_get_and_one_set_per_fmu_per_communication_point(fmu_paths):
    m = _master("bcfaa_svd", fmu_paths, stop_time=1.0)
    counts = _count_calls(m)
    rows = []
    m.run(rows.append)
    assert len(rows) == 11
    for name in m.slaves:
        assert counts[name] == {"get": 11, "set": 11, "step": 10}, name


def test_every_fmu_is_released_on_success_and_on_error(fmu_paths):
    m = _master("pid_svd_nodelay", fmu_paths, stop_time=2.0)
    rows = []
    m.run(rows.append)
    assert len(rows) == 21
    assert all(not s._instantiated and s._unzipdir is None for s in m.slaves.values())

    m = _master("pid_svd_nodelay", fmu_paths, stop_time=2.0)
    dirs = []

    def failing_sink(row):
        dirs.extend(s._unzipdir for s in m.slaves.values())
        if len(rows) == 5:
            raise RuntimeError("sink failed")
        rows.append(row)

    rows = []
    with pytest.raises(RuntimeError, match="sink failed"):
        m.run(failing_sink)
    assert len(rows) == 5
    assert all(not s._instantiated and s._unzipdir is None for s in m.slaves.values())
    assert dirs and not any(Path(d).exists() for d in dirs)   # extracted FMUs removed


def test_divergence_stops_the_run_and_keeps_the_rows(fmu_paths, tmp_path_factory):
    path = derived(tmp_path_factory, "pid_svd_nodelay", '[divergence]\n"vessel.u" = 0.05\n',
                   name="div.toml")
    out = tmp_path_factory.mktemp("div")
    r = run_system(path, out=out, stop_time=60.0, plot=False, fmu_dir=FMU_DIR, raise_errors=False)
    assert isinstance(r.error, DivergenceError)
    assert "diverged at t =" in str(r.error) and "vessel.u" in str(r.error)
    u = r.results["vessel.u"]
    assert abs(u[-1]) > 0.05 and np.all(np.abs(u[:-1]) <= 0.05)      # stopped at the first excess
    assert r.results["time"][-1] < 60.0
    assert f"t = {r.results['time'][-1]:g} s" in str(r.error)
    csv = read_csv(out / "results.csv")
    assert len(csv) == len(r.results)
    assert np.array_equal(csv["vessel.u"], u)
    md = json.loads((out / "metadata.json").read_text())
    assert md["status"] == "DivergenceError" and md["rows"] == len(u)
    with pytest.raises(DivergenceError):
        run_system(path, out=out, stop_time=60.0, plot=False, fmu_dir=FMU_DIR)


def test_recorded_columns(fmu_paths):
    m = _master("bcfaa_svd", fmu_paths)
    assert m.columns[0] == "time"
    for c in ("vessel.x", "vessel.r", "environment.tau_env_n", "controller.tau_x", "vessel.tau_x",
              "vessel.tau_y", "vessel.tau_n"):
        assert c in m.columns
    assert len(set(m.columns)) == len(m.columns)
    # issue 15: every input is recorded, the undelayed ones after the delayed-connection ones
    assert m.columns.index("vessel.tau_env_x") > m.columns.index("vessel.tau_n")
    assert "controller.x" in m.columns and "environment.psi" in m.columns
    assert [r.line.steps.tolist() for r in m.routes if (r.src, r.dst) == ("controller", "vessel")] \
        == [list(PAPER_DELAY_STEPS)]
    assert m.feedthrough_order == ["environment", "controller"] and m.no_feedthrough == ["vessel"]



@pytest.mark.parametrize("system", ["bcfaa_svd", "pid_svd_nodelay"])
def test_gauss_seidel_makes_one_get_and_at_most_one_set_per_fmu_per_step(fmu_paths, system):
    """Issue 3's call budget holds for Gauss-Seidel too: the outputs read after a step and the
    inputs set before it are reused at the next point where they are still those of t_k (the
    bit-identical results are checked by the timing-contract tests above). Over 20 steps: 21 reads
    per FMU (one per point), at most 21 sets, 20 steps."""
    m = _master(system, fmu_paths, algorithm="gauss-seidel", stop_time=2.0)
    counts = _count_calls(m)
    rows = []
    m.run(rows.append)
    assert len(rows) == 21
    for name, c in counts.items():
        assert c["get"] == 21 and 1 <= c["set"] <= 21 and c["step"] == 20, (name, c)
