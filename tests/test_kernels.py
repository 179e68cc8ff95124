"""The compiled kernels (dpcosim/kernels.py, numba) against their numpy reference (issue 16).

Every public function with a kernel hook is called twice on the same inputs, with the kernels off
(the numpy code: the reference) and on, through ``kernels.set_enabled``. The kernels repeat the
reference's float arithmetic in its order and call numpy's own routines where the reference does
(its float64 exp loop, the dgemv / ddot / dgemm of its BLAS, its pairwise summation), so the
results must be the same bits; the one exception is the predictor's horizon over more than one step
in the opt-in fast mode (``DPCOSIM_NUMBA=fast``), an O(m) recursion where the reference multiplies by
a dense kernel (equal to rounding, 1e-13); the default, exact mode gives numpy's product's bits there
too (the BLAS kernel's lanes replayed on the kernel's non-zero part). Then whole co-simulations of every catalogue system: the exact mode gives numpy's bits,
the fast mode numpy's bits wherever no horizon is longer than one step, else 1e-12 relative (or,
on the switching *_thrusters loops, 10x numpy's own one-ulp sensitivity).

Without numba (or with DPCOSIM_NUMBA=0) only the switch tests run; the others are skipped.
"""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dpcosim import bcfaa, closed_loop, environment, fuzzy, kernels, predictor, vessel
from kernel_paths import describe, expected_paths

ROOT = Path(__file__).resolve().parent.parent
compiled = pytest.mark.skipif(kernels._jit is None, reason=f"no compiled kernels: {kernels.REASON}")


@pytest.fixture
def both():
    """``both(f, exact=False) -> (numpy result, compiled result)``; the switches are restored afterwards."""
    before, exact0 = kernels.ENABLED, kernels.EXACT

    def run(f, exact=False):
        kernels.set_enabled(False)
        ref = f()
        kernels.set_enabled(True, exact=exact)
        got = f()
        return ref, got
    yield run
    kernels.set_enabled(before, exact=exact0)


def same(ref, got):
    """The same bits (shape, values, signs of zeros)."""
    ref, got = np.asarray(ref), np.asarray(got)
    return ref.shape == got.shape and ref.tobytes() == got.tobytes()


def rel(ref, got):
    """max |got - ref| / max |ref| (scale-relative, so components crossing zero do not blow up)."""
    ref, got = np.asarray(ref, dtype=float), np.asarray(got, dtype=float)
    assert ref.shape == got.shape
    scale = np.max(np.abs(ref))
    return float(np.max(np.abs(got - ref)) / scale) if scale > 0 else float(np.max(np.abs(got)))


# ---- the switch -----------------------------------------------------------------------------------------
def test_disabled_by_environment_variable_runs_numpy():
    code = ("import dpcosim.kernels as k, dpcosim.fuzzy as f, numpy as np; "
            "x = f.FuzzyBasis().xi(np.zeros(6)); print(k.ENABLED, '|', k.status(), '|', x.sum())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT),
                         env={**os.environ, "DPCOSIM_NUMBA": "0"}, check=True).stdout
    enabled, status, total = (s.strip() for s in out.split("|"))
    assert enabled == "False" and "disabled by DPCOSIM_NUMBA" in status
    assert abs(float(total) - 1.0) < 1e-12


@compiled
@pytest.mark.parametrize("value, exact", [(None, True), ("1", True), ("exact", True), ("fast", False)])
def test_exact_mode_is_the_default_and_fast_the_opt_in(value, exact):
    code = "import dpcosim.kernels as k; print(k.ENABLED, '|', k.EXACT, '|', k.status())"
    env = {k: v for k, v in os.environ.items() if k != "DPCOSIM_NUMBA"}
    if value is not None:
        env["DPCOSIM_NUMBA"] = value
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT), env=env,
                         check=True).stdout
    enabled, got, status = (s.strip() for s in out.split("|"))
    assert enabled == "True" and got == str(exact)
    assert ("exact mode: numpy's bits" if exact else "fast horizons") in status


def test_without_numba_the_numpy_code_runs():
    # numba made unimportable (a None entry in sys.modules makes ``import numba`` raise ImportError)
    code = ("import sys; sys.modules['numba'] = None; import dpcosim.kernels as k, dpcosim.vessel as v; "
            "import numpy as np; x = v.step(np.zeros(6), np.ones(6), 0.1, v.VesselParams()); "
            "print(k.ENABLED, '|', k.REASON, '|', x[3])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT),
                         env={k: v for k, v in os.environ.items() if k != "DPCOSIM_NUMBA"}, check=True).stdout
    enabled, reason, u = (s.strip() for s in out.split("|"))
    assert enabled == "False" and "numba is not importable" in reason
    assert float(u) > 0   # pushed forward by the unit surge thrust


@compiled
def test_kernel_copy_is_content_addressed_with_a_fixed_stamp(tmp_path):
    # two "FMU extractions" of the same source at different paths load the one cached copy
    code = ("import dpcosim.kernels as k, os; p = k._jit.__file__; print(p, os.stat(p).st_mtime)")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    outs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT),
                           env=env, check=True).stdout.split() for _ in range(2)]
    path, stamp = outs[0]
    assert outs[1] == outs[0]
    assert Path(path).is_relative_to(tmp_path / "dpcosim-kernels")
    assert Path(path).read_bytes() == (ROOT / "dpcosim" / "_kernels_jit.py").read_bytes()
    assert float(stamp) == kernels._STAMP


# ---- one kernel at a time -----------------------------------------------------------------------------
@compiled
@pytest.mark.parametrize("n_sets", [2, 3, 5, 7, 9, 13])
def test_fuzzy_basis(both, n_sets):
    basis = fuzzy.FuzzyBasis(n_sets=n_sets)
    rng = np.random.default_rng(n_sets)
    # inside the domain, on its edges and beyond (saturated)
    xs = [np.zeros(6), np.array(fuzzy.DOMAIN), -2.0 * np.array(fuzzy.DOMAIN)]
    xs += [rng.uniform(-1.2, 1.2, 6) * fuzzy.DOMAIN for _ in range(20)]
    for x in xs:
        ref, got = both(lambda: basis.xi(x))
        assert got.shape == (basis.size,)
        assert same(ref, got)          # numpy's exp loop, its pairwise row sums (n_sets >= 8 too)
        assert abs(got.sum() - 1.0) < 1e-12


@compiled
def test_vessel_step_same_bits(both):
    rng = np.random.default_rng(1)
    for vp in (vessel.VesselParams(), vessel.VesselParams(**closed_loop.MISMATCH_DEMO),
               vessel.VesselParams(max_substep=0.03)):
        for h in (0.1, 0.05, 0.25):
            x = rng.normal(size=6) * [10, 10, 1, 1, 1, 0.05]
            u = np.concatenate((rng.normal(size=3) * [1e6, 1e6, 1e8], rng.normal(size=3) * [1e5, 1e5, 1e7]))
            ref, got = both(lambda: vessel.step(x, u, h, vp))
            assert same(ref, got), (ref, got)
    # the compiled twin ran, not the reference again: a numba dispatcher of this very source (issue 25:
    # the hand-written _kernels_jit.vessel_step copy is gone)
    twin = kernels.compiled(vessel.rk4)
    assert twin is not vessel.rk4 and twin.py_func.__code__.co_code == vessel.rk4.__code__.co_code
    assert not hasattr(kernels._jit, "vessel_step") and twin.signatures


@compiled
def test_law_terms_compiled_is_the_reference_bit_for_bit():
    """bcfaa.law_terms (the law's non-fuzzy part, eq. 7-8, 16/27) and its compiled twin, the one the
    compiled compensated command calls (kernels.linked().bcfaa_terms): the same bits on random
    states (headings over several turns, so that the wrap of z1_psi acts), set-points and gains,
    and the same numbers as the readable form bcfaa.errors / alpha1_dot to rounding."""
    law = bcfaa.BCFAAParams()
    twin = kernels.linked().bcfaa_terms
    assert twin is kernels.compiled(bcfaa.law_terms) and twin.py_func.__code__.co_code == bcfaa.law_terms.__code__.co_code
    arrays = kernels._law_arrays(law)[:5]
    rng = np.random.default_rng(7)
    for _ in range(300):
        eta, nu = rng.normal(size=3) * [20, 20, 8], rng.normal(size=3) * [1, 1, 0.05]
        ref = bcfaa.law_terms(eta, nu, *law._scalars)
        got = twin(eta, nu, *arrays)
        assert same(np.array(ref), np.array(got))
        known, rtz1, k2z2, z2 = ref
        z1, _, z2_np = bcfaa.errors(eta, nu, law)
        known_np = law.M @ bcfaa.alpha1_dot(eta, nu, law) + law.D @ nu
        assert rel(z2_np, z2) < 1e-13 and rel(known_np, known) < 1e-12
        assert rel(bcfaa.rotation(eta[2]).T @ z1, rtz1) < 1e-13 and rel(law.K2 * z2_np, k2z2) < 1e-13


@compiled
def test_observer_step_same_bits(both):
    """The passive observer's RK4 substeps (issue 25), compiled from the reference's own source
    (observer.observer_rk4): the reference's bits for random states, measurements
    (heading innovations across +-pi, so that the wrap acts), loads, validity, 1-20 substeps and
    steps of 0.1 and 1 s; a step whose innovation has a NaN heading is refused alike."""
    from dpcosim import observer
    p = observer.tune(vessel.M_PAPER, vessel.D_PAPER, 8.5)
    rng = np.random.default_rng(3)
    for substeps in (1, 2, 20):
        obs = observer.PassiveObserver(p, substeps=substeps)
        for trial in range(40):
            st = observer.ObserverState(rng.normal(size=6), rng.normal(size=3) * [10, 10, 3],
                                        rng.normal(size=3) * [1e5, 1e5, 1e7], rng.normal(size=3) * [1, 1, 0.05], True)
            y = rng.normal(size=3) * [10, 10, 4]
            tau = rng.normal(size=3) * [1e6, 1e6, 1e8]
            valid, h = bool(trial % 3), (0.1, 1.0)[trial % 2]
            ref, got = both(lambda: obs.step(st, y, valid, tau, h=h))
            for f in ("xi", "eta", "b", "nu"):
                assert same(getattr(ref, f), getattr(got, f)), (substeps, trial, f)
            assert got.started
    # the compiled twin ran, not the reference again: a numba dispatcher of this very source
    twin = kernels.compiled(observer.observer_rk4)
    assert twin is not observer.observer_rk4 and twin.py_func.__code__.co_code == observer.observer_rk4.__code__.co_code


@compiled
def test_thrust_allocation_same_bits(both):
    """The allocation's dual Newton (issue 25): numpy's / Python's bits (forces, achieved force,
    iterations, feasibility, convergence) on commands from well inside the capability to ten times
    beyond it (Newton, and the continuation where Newton fails), for two capacity scales."""
    from dpcosim import thrusters
    rng = np.random.default_rng(4)
    used = 0
    for scale in (1.0, 0.5):
        al = thrusters.Allocator(thrusters.DRILLSHIP, scale)
        for _ in range(150):
            c = rng.normal(size=3) * [2e6, 2e6, 2e8] * rng.choice([0.3, 1.0, 3.0, 10.0])
            ref, got = both(lambda: al.allocate(c))
            assert same(ref.f, got.f) and same(ref.tau, got.tau)
            assert (ref.iterations, ref.feasible, ref.converged) == (got.iterations, got.feasible, got.converged)
            used += ref.iterations > 0
    assert used > 50                      # the Newton ran on many of them
    twin = kernels.compiled(thrusters.dual_newton)   # the compiled twin of this very source ran
    assert twin is not thrusters.dual_newton and twin.py_func.__code__.co_code == thrusters.dual_newton.__code__.co_code


@compiled
def test_ssa_float_compiled_is_ssa_bit_for_bit():
    """gnc.ssa_float compiled (the observer's twin calls it) against gnc.ssa on one float (tests/test_gnc.py
    holds the plain function): random angles over 14 decades, multiples of pi, zeros; the same bits."""
    from numba import njit

    from dpcosim import gnc
    rng = np.random.default_rng(25)
    xs = list(rng.normal(size=4000) * 10.0 ** rng.uniform(-8, 6, 4000))
    xs += [k * math.pi for k in range(-7, 8)] + [0.0, -0.0, 5e-324, 1e300, -1e300]
    xs += [float(np.nextafter(s * math.pi, 0.0)) for s in (-3, -1, 1, 3)]
    twin = njit(gnc.ssa_float)
    assert same(np.array([gnc.ssa(x) for x in xs]), np.array([twin(x) for x in xs]))


@compiled
def test_svd_load_same_bits(both, monkeypatch):
    # an empty memo of the parameter-only constants: they are computed here, not found from an
    # earlier test (a forked mutation-test worker inherits the memo of its parent)
    monkeypatch.setattr(kernels, "_SVD", {})
    rng = np.random.default_rng(2)
    params = [environment.EnvironmentParams(),
              environment.EnvironmentParams(wind_speed=20.0, wind_direction_deg=270.0, wave_direction_deg=-30.0,
                                            current_direction_deg=180.0, wave_length=150.0),
              environment.EnvironmentParams(wave_drift_g=1.0, wave_direction_deg=100.0),  # eq. 36 with g
              environment.EnvironmentParams(wave_amplitude=2.5, wave_direction_deg=-60.0, current_speed=0.8)]
    cases = [(np.zeros(3), np.zeros(3)), (np.array([0.0, 0.0, math.pi]), np.zeros(3))]
    cases += [(rng.normal(size=3) * [20, 20, 3], rng.normal(size=3) * [2, 2, 0.1]) for _ in range(30)]
    for p in params:
        # a ship moving with the wind: relative wind 0 (VR2 = 0 branch)
        beta = math.radians(p.wind_direction_deg)
        still = (np.zeros(3), np.array([-p.wind_speed * math.cos(beta), -p.wind_speed * math.sin(beta), 0.0]))
        for eta, nu in cases + [still]:
            ref, got = both(lambda: environment.svd_load(eta, nu, p))
            assert np.array_equal(ref, got), (eta, nu, ref, got)


@compiled
def test_theta_step_same_bits(both):
    params = bcfaa.BCFAAParams()
    rng = np.random.default_rng(3)
    theta0 = np.asfortranarray(rng.normal(size=(params.basis.size, 3)) * 1e5)
    xs = [rng.normal(size=6) for _ in range(3)]
    xi = [params.basis.xi(x) for x in xs]
    z2 = [tuple(rng.normal(size=3) * 0.1) for _ in range(3)]
    ref, got = both(lambda: bcfaa.theta_step_inplace(theta0.copy(order="F"), xi[0], params, z2[0], 0.1))
    assert np.array_equal(ref, got)
    eta_p = np.array([x[:3] for x in xs])
    nu_p = np.array([x[3:] for x in xs])
    ref, got = both(lambda: predictor.bcfaa_theta_step(theta0, eta_p, nu_p, params, 0.1, xi=xi, z2=z2))
    assert np.array_equal(ref, got)
    assert not np.shares_memory(got, theta0)
    inplace = theta0.copy(order="F")
    ref, got = both(lambda: predictor.bcfaa_theta_step(inplace.copy(order="F"), eta_p, nu_p, params, 0.1,
                                                        xi=xi, z2=z2))
    assert np.array_equal(ref, got)


@compiled
def test_law(both):
    params = bcfaa.BCFAAParams(eta_d=np.array([1.0, -2.0, 0.3]))
    rng = np.random.default_rng(4)
    theta = np.asfortranarray(rng.normal(size=(params.basis.size, 3)) * 1e6)
    for _ in range(10):
        eta, nu, ff = rng.normal(size=3) * [10, 10, 2], rng.normal(size=3), rng.normal(size=3) * 1e5
        ref, got = both(lambda: bcfaa.control(eta, nu, theta, ff, params))
        assert same(ref, got)
        # the per-channel law of the compensated controllers (np.dot of theta's column: cblas_ddot)
        xi = params.basis.xi(np.concatenate((eta, nu)))
        for j in range(3):
            ref, got = both(lambda: predictor.BCFAALaw(theta, ff, params)(eta, nu, (j,))[j])
            assert same(ref, got)
            ref, got = both(lambda: kernels._jit.ddot(kernels.ROUTINES, xi.shape[0], theta[:, j], xi)
                            if kernels.ENABLED else float(np.dot(theta[:, j], xi)))
            assert same(ref, got)      # the kernels' ddot (the compensated command's) is numpy's np.dot


def _predictor_state(pred, rng, primed=True):
    return predictor.PredictorState(history=rng.normal(size=(pred.L, 3)) * [1e6, 1e6, 1e8],
                                    head=int(rng.integers(pred.L)), w_hat=rng.normal(size=3) * 1e4,
                                    nu_pred=rng.normal(size=3) * 0.1, primed=primed,
                                    x_hat=rng.normal(size=6) * [10, 10, 1, 1, 1, 0.1])


@compiled
@pytest.mark.parametrize("delays", [(15.0, 10.0, 12.0), (5.0, 5.0, 5.0), (0.0, 2.0, 1.0), (0.0, 0.0, 0.0)])
def test_predictor_horizon_inputs_and_update(both, delays):
    rng = np.random.default_rng(5)
    for options in ({"use_measured_load": True}, predictor.UNFILTERED, {"observer_time_constant": 0.0},
                    {"observer_time_constant": None}):
        pred = predictor.Predictor(delays, 0.1, **options)
        for primed in (True, False):
            state = _predictor_state(pred, rng, primed)
            eta, nu = np.array([-10.0, -5.0, -0.17]), np.array([0.3, -0.2, 0.01])
            current = rng.normal(size=3) * 1e6
            for m0, m1 in ((0, pred.N), (0, pred.N // 2), (pred.N // 2, pred.N), (0, min(1, pred.N))):
                ref, got = both(lambda: pred._inputs_range(state, current, m0, m1))
                assert same(ref, got)
                U = ref
                w = rng.normal(size=3) * 1e5
                (re_, rn), (ge, gn) = both(lambda: pred._end_state(eta, nu, U, w), exact=True)
                assert same(re_, ge) and same(rn, gn)          # numpy's dense product, its BLAS calls
                (re_, rn), (ge, gn) = both(lambda: pred._end_state(eta, nu, U, w))
                if U.shape[0] <= 1:                              # one step: the dense product always
                    assert same(re_, ge) and same(rn, gn)
                else:                                            # the fast recursion: equal to rounding
                    assert rel(re_, ge) < 1e-13 and rel(rn, gn) < 1e-13, (rel(re_, ge), rel(rn, gn))
            load = rng.normal(size=3) * 1e5
            ref, got = both(lambda: pred.update(state, eta, nu, current, load=load))
            for f in predictor.PredictorState.FIELDS:
                assert same(getattr(ref, f), getattr(got, f)), (options, primed, f)
            assert not np.shares_memory(got.history, state.history)


@compiled
@pytest.mark.parametrize("delays, h, mass", [((15.0, 10.0, 12.0), 0.1, 1.0), ((15.0, 10.0, 12.0), 0.1, 1.3),
                                             ((2.0, 0.5, 3.3), 0.1, 1.0), ((15.0, 10.0, 12.0), 0.05, 1.0)])
def test_horizon_product_without_the_zero_columns_is_numpys_product(delays, h, mass):
    # exact mode's dense product [Phi^m | K_w | K] [z0, w, U] without each row block's zero columns
    # (horizon_product, BLAS on the leading columns) and without the matrix (horizon_lanes, the
    # BLAS kernel's lanes replayed on the block-Toeplitz part): the same bits as numpy's full
    # product for every horizon length m of the predictor (the catalogue's 15/10/12 s at 0.1 s, a
    # mismatched nominal mass, other shapes), on random vectors over 8 decades, zeros, negative
    # zeros and partly zero vectors; a non-finite element takes the full product (NaN where numpy
    # has NaN)
    rng = np.random.default_rng(16)
    pred = predictor.Predictor(delays, h, M=predictor.M_PAPER * mass)
    big, lda = pred._big, pred._big.shape[1]
    P8, R = kernels._predictor_arrays(pred)[12:14]
    assert R.shape[0] == 4                                  # the structure found
    # the replay (ROUTINES[5]) and the trimmed product (ROUTINES[6]) are verified at load against this
    # machine's BLAS kernel (measured on the project's machine: both hold); where one fails the
    # exact mode falls back, and whatever path it takes must give numpy's bits (below)
    groups = (1, 3, kernels._jit.HORIZON_GROUP, 0) if kernels.ROUTINES[6] else (0,)
    for m in range(1, pred.N + 1):
        rows, cols = 4 * (m + 1), 7 + 3 * m
        vecs = [rng.normal(size=cols) * 10.0 ** rng.uniform(-4, 4, cols) for _ in range(3)]
        vecs += [np.zeros(cols), -np.zeros(cols), np.where(rng.random(cols) < 0.5, 0.0, rng.normal(size=cols))]
        vecs.append(np.where(np.arange(cols) == cols - 1, np.inf, rng.normal(size=cols)))
        for vec in vecs:
            with np.errstate(invalid="ignore"):
                ref = big[:rows, :cols] @ vec
            for group in groups:
                got = np.empty(rows)
                kernels._jit.horizon_product(kernels.ROUTINES, big, lda, m, vec, got, group)
                assert same(ref, got), (m, group)
            got = np.empty(rows)
            kernels._jit.horizon_lanes(kernels.ROUTINES, big, P8, R, lda, m, vec, got)
            assert same(ref, got), m


@compiled
@pytest.mark.parametrize("delays", [(15.0, 10.0, 12.0), (10.0, 10.0, 12.0), (0.0, 3.0, 3.0), (0.1, 0.2, 0.3),
                                    (0.0, 0.0, 0.0)])
def test_compensated_bcfaa_command(both, delays):
    rng = np.random.default_rng(6)
    params = bcfaa.BCFAAParams()
    pred = predictor.Predictor(delays, 0.1)
    # the fast mode's horizons differ from the reference's by rounding where a level spans > 1 step
    long = bool(np.any(np.diff(np.concatenate(([0], pred.levels))) > 1))
    for primed in (True, False):
        state = _predictor_state(pred, rng, primed)
        theta = np.asfortranarray(rng.normal(size=(params.basis.size, 3)) * 1e6)
        for _ in range(3):
            eta, nu, ff = rng.normal(size=3) * [10, 10, 1], rng.normal(size=3) * 0.5, rng.normal(size=3) * 1e5
            for exact in (True, False):
                ref, got = both(lambda: predictor.bcfaa_compensated(pred, state, eta, nu, theta, ff, params),
                                exact=exact)
                if exact or not long:
                    assert all(same(a, b) for a, b in zip(ref[:3], got[:3]))       # tau, eta_p, nu_p
                    assert all(same(ref[3][k][j], got[3][k][j]) for k in ("xi", "z2") for j in range(3))
                else:
                    for a, b in zip(ref[:3], got[:3]):
                        assert rel(a, b) < 1e-12
                    for j in range(3):
                        assert rel(ref[3]["xi"][j], got[3]["xi"][j]) < 1e-12
                        assert rel(ref[3]["z2"][j], got[3]["z2"][j]) < 1e-12


@compiled
def test_numpy_routines_found_and_their_fallback_loops(record_property):
    """numpy's exp loop and BLAS are found on this install (a numpy wheel) whatever kernel its
    OpenBLAS runs; the two horizon paths are kept where the load-time checks must keep them on this
    kernel (tests/kernel_paths.py); without the routines (addresses 0) the kernels' own loops agree
    to rounding."""
    import glob

    wheel_blas = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas64_*"))
    path = describe(kernels)
    record_property("kernel_paths", path)
    print(path)
    assert kernels.ROUTINES[0] != 0, path
    if wheel_blas:
        assert all(kernels.ROUTINES[2:5] != 0), path
        for flag, want in zip(kernels.ROUTINES[5:], expected_paths()):
            if want is not None:
                assert bool(flag) is want, path
    none = np.zeros(5, dtype=np.int64)
    rng = np.random.default_rng(7)
    J = kernels._jit
    x = -rng.uniform(0.0, 3.0, (6, 5)) ** 2
    out = np.empty((6, 5))
    J.np_exp(none, x, out, np.zeros(5, dtype=np.int64))
    assert rel(np.exp(x), out) < 1e-15
    A, v = rng.normal(size=(12, 9)), rng.normal(size=9)
    y = np.empty(12)
    J.gemv_rows(none, A, 0, 9, 12, 9, v, y)
    assert rel(A @ v, y) < 1e-14
    B, Z = rng.normal(size=(9, 4)), rng.normal(size=(7, 4))
    C = np.empty((9, 7))
    J.gemm_nt(none, B, 4, Z, 4, 9, 7, 4, C)
    assert rel(B @ Z.T, C) < 1e-14
    assert abs(J.ddot(none, 9, v, A[0]) - float(np.dot(v, A[0]))) < 1e-14 * np.abs(v * A[0]).sum()
    for n in (1, 7, 8, 9, 100, 128, 129, 300, 1031):
        a = rng.normal(size=n)
        assert J.pairwise_sum(a, 0, n) == np.sum(a)      # numpy's pairwise order: the same bits


@compiled
def test_closed_loop_in_process(both):
    """The pure closed loop of bcfaa_svd (compensated, mismatch, SVD with feedforward), 60 s."""
    def run():
        return closed_loop.simulate(closed_loop.BCFAAController(), "svd", (15.0, 10.0, 12.0), compensate=True,
                                    vessel_params=vessel.VesselParams(**closed_loop.MISMATCH_DEMO),
                                    stop_time=60.0, feedforward=True)
    ref, got = both(run)
    for key in ("x", "tau_cmd", "w_hat"):
        r, g = ref[key][np.isfinite(ref[key][:, 0])], got[key][np.isfinite(got[key][:, 0])]
        assert rel(r, g) < 1e-12, key
    assert rel(ref["controller_state"], got["controller_state"]) < 1e-12
    ref, got = both(run, exact=True)               # exact mode: numpy's bits
    for key in ("x", "tau_cmd", "w_hat", "controller_state"):
        assert same(ref[key], got[key]), key


# ---- every catalogue system, co-simulated (the FMUs' private kernels switched in this process) ----------
def _cosim(name, fmus, stop, start=None):
    from orchestration import system as system_mod
    from orchestration.errors import CosimError
    from orchestration.master import Master

    system = system_mod.with_overrides(system_mod.load(name), stop_time=stop, start=start)
    master = Master(system, {k: str(v) for k, v in fmus.items()})
    rows = []
    try:
        master.run(rows.append, logging_on=False)
        error = None
    except CosimError as exc:
        error = type(exc).__name__
    return np.array(rows), master.columns, error


def _long_horizons(name):
    """True when the system's controller predicts over more than one step (the fast mode's
    recursion then runs; it rounds differently from the reference's dense product)."""
    from orchestration import system as system_mod

    start = system_mod.load(name).components["controller"].start
    return bool(start.get("predictor", 0)) and max(start.get(f"T_{a}", 0.0) for a in "xyn") > 0.1 + 1e-9


@compiled
@pytest.mark.parametrize("name", __import__("orchestration.system", fromlist=["x"]).catalogue_names())
def test_catalogue_cosimulation_compiled_equals_numpy(name, fmus):
    """30 s of each catalogue system (the benchmark does 600 s), every recorded value:

    * compiled in exact mode: the same bits as numpy;
    * compiled in the default (fast) mode: the same bits where no prediction horizon is longer than
      one step (no predictor, or no delay); otherwise 1e-12 relative (scale: the signal's largest
      magnitude over the run), except on a loop with limited thrusters, which switches (the
      allocation's feasibility test, anti-windup): there the numpy loop itself moves by ~1e-8 when
      the initial x changes by one ulp (measured 9.5e-9 to 4.7e-8 on the *_thrusters systems), so no
      rounding difference stays within 1e-12; the compiled run must then lie within 10x of that
      one-ulp sensitivity of the numpy loop, measured here on the same system."""
    before, exact0 = kernels.ENABLED, kernels.EXACT
    try:
        # a first step loads the FMUs' private copies of dpcosim, which set_enabled then switches too
        kernels.set_enabled(True, exact=False)
        _cosim(name, fmus, 0.1)
        kernels.set_enabled(True, exact=True)
        exact, cols, err_exact = _cosim(name, fmus, 30.0)
        kernels.set_enabled(True, exact=False)
        got, _, err_got = _cosim(name, fmus, 30.0)
        kernels.set_enabled(False)
        ref, cols_ref, err_ref = _cosim(name, fmus, 30.0)
        assert cols == cols_ref and err_got == err_ref == err_exact and got.shape == ref.shape
        assert same(ref, exact)
        if not _long_horizons(name):
            assert same(ref, got)
            return
        worst = max((rel(ref[:, i], got[:, i]), c) for i, c in enumerate(cols))
        if worst[0] >= 1e-12:
            system = __import__("orchestration.system", fromlist=["x"]).load(name)
            # a loop with limited thrusters (the *_thrusters systems, the honest *_sea ones)
            assert "thrusters" in system.components, worst
            x0 = float(system.components["vessel"].start.get("x0", -10.0))
            nudged, _, err_nudged = _cosim(name, fmus, 30.0, start={"vessel.x0": float(np.nextafter(x0, np.inf))})
            assert err_nudged == err_ref and nudged.shape == ref.shape
            sensitivity = max(rel(ref[:, i], nudged[:, i]) for i in range(len(cols)))
            assert sensitivity > 1e-12 and worst[0] < 10 * sensitivity, (worst, sensitivity)
    finally:
        kernels.set_enabled(before, exact=exact0)
