"""Every printed number of the paper, where the code takes it from (issue 17, item 2).

The paper's figures are typed again below, each beside its equation or table (Xia, Xue, Jiao 2017;
/work/shared/seed, SPEC sections 2-4). They are NOT read from the system files, the code or
tests/conftest.py's PAPER: a typo there or a changed default here is a disagreement the tests see.

Checked where the numbers live when a catalogue system runs:

* the systems: every ``systems/*.toml``, loaded by ``orchestration.system.load`` as cosim.py loads it
  (``extends`` chains of systems/base/*.toml merged, plant tables applied); a value the system does
  not set is the FMU's default start value;
* the FMUs' default start values (``fmpy.read_model_description`` of the built FMUs);
* the dpcosim constants and defaults the FMUs and the pure closed loop are built from.

Deviations a system documents are checked as documented: the ``*_nodelay`` systems (the paper's
Figs. 2-4 and 8-10) have no delay on the thrust connection and say "no delay" in their description.
"""

import inspect
import math

import numpy as np
import pytest

from orchestration import system as system_mod

# ---- the paper, typed here ----------------------------------------------------------------------
# eq. 42: PID gains without time-delay, K = diag(surge, sway, yaw)
EQ42 = {"KP": (6.5e5, 7.5e5, 6.5e8), "KI": (1e1, 1e1, 10.1), "KD": (3.5e6, 10.5e6, 7e9)}
# eq. 43: PID gains in the condition of time-delay
EQ43 = {"KP": (4.6e5, 14.2e5, 8.1e8), "KI": (10.0, 0.5, 0.4), "KD": (3.0e6, 7.4e6, 3.5e9)}
# eq. 8: K1 = diag(0.1, 0.2, 0.3)    eq. 14: K2 = 1e8 x diag(1, 1, 100)
K1 = (0.1, 0.2, 0.3)
K2 = (1e8, 1e8, 1e10)
# eq. 44 (mass matrix) and eq. 45 (damping; D23 = M23 as printed)
M44 = ((9.1948e7, 0.0, 0.0), (0.0, 9.1948e7, 9.6979e8), (0.0, 9.6979e8, 1.0724e11))
D45 = ((1.5073e6, 0.0, 0.0), (0.0, 8.1687e6, 9.6979e8), (0.0, 9.6979e8, 1.2568e11))
# section 4: T = [15 s, 10 s, 12 s]; eta0 = [-10 m, -5 m, -10 deg]; eta_d = 0; theta(0) = 0
T = (15.0, 10.0, 12.0)
ETA0 = (-10.0, -5.0, -10.0 * math.pi / 180.0)
# Table 1 (B, L, A_L, A_T, A_SS, S, C, rho as printed; units as the project reads them)
TABLE1 = {"B": 39.2, "L": 185.0, "A_L": 320.0, "A_T": 1480.0, "A_SS": 3129.0, "S": 450.0, "C": 95.0,
          "rho_water": 1024.0}
# eq. 40: V_c = 0.5 m/s
VC = 0.5
# section 4, fuzzy approximation: position [-30, 30] m, speed [-10, 10] m/s, heading [-pi/2, pi/2],
# angular velocity [-1, 1] rad/s, "quantification for unification" [-3, 3]; inputs in eq. 19 order
DOMAIN = (30.0, 30.0, math.pi / 2, 10.0, 10.0, 1.0)
UNIVERSE = 3.0
# Not printed (the rule count "N = 6^l_i" is garbled): the project's reading (SPEC section 4,
# dpcosim/fuzzy.py docstring) is 5 Gaussian sets per input, centres equally spaced on [-3, 3],
# width b = the spacing, in mu = exp(-((s - a) / b)^2) of eq. 21.
N_SETS = 5
CENTRES = (-3.0, -1.5, 0.0, 1.5, 3.0)
WIDTH = 1.5

AXES = ("x", "y", "psi")
CATALOGUE = system_mod.catalogue_names()


def _mismatches(where, got, expected, rtol=1e-12):
    """'where = got, expected' lines for the elements of got that differ from expected."""
    got, expected = np.atleast_1d(np.asarray(got, dtype=float)), np.atleast_1d(np.asarray(expected, dtype=float))
    if got.shape != expected.shape:
        return [f"{where}: shape {got.shape}, paper {expected.shape}"]
    bad = ~np.isclose(got, expected, rtol=rtol, atol=0.0)
    if not bad.any():
        return []
    return [f"{where} = {got.tolist()}, the paper's {expected.tolist()}"]


# ---- dpcosim: the constants and defaults ------------------------------------------------------------
def test_dpcosim_constants_are_the_paper():
    from dpcosim import bcfaa, closed_loop, delay_analysis, environment, fuzzy, pid, vessel

    bad = []
    bad += _mismatches("dpcosim.vessel.M_PAPER (eq. 44)", vessel.M_PAPER, M44)
    bad += _mismatches("dpcosim.vessel.D_PAPER (eq. 45)", vessel.D_PAPER, D45)
    bad += _mismatches("dpcosim.vessel.ETA0_PAPER (section 4)", vessel.ETA0_PAPER, ETA0)
    bad += _mismatches("dpcosim.vessel.DELAY_PAPER (section 4)", vessel.DELAY_PAPER, T)
    vp = vessel.VesselParams()
    bad += _mismatches("VesselParams().M (eq. 44)", vp.M, M44)
    bad += _mismatches("VesselParams().D (eq. 45)", vp.D, D45)
    for g in ("KP", "KI", "KD"):
        bad += _mismatches(f"dpcosim.pid.GAINS_NODELAY[{g}] (eq. 42)", pid.GAINS_NODELAY[g], EQ42[g])
        bad += _mismatches(f"dpcosim.pid.GAINS_DELAY[{g}] (eq. 43)", pid.GAINS_DELAY[g], EQ43[g])
        bad += _mismatches(f"PIDParams().{g} (eq. 42, the default)", getattr(pid.PIDParams(), g), EQ42[g])
    bad += _mismatches("PIDParams().eta_d (section 4)", pid.PIDParams().eta_d, (0.0, 0.0, 0.0))
    bp = bcfaa.BCFAAParams()
    bad += _mismatches("BCFAAParams().K1 (eq. 8)", bp.K1, K1)
    bad += _mismatches("BCFAAParams().K2 (eq. 14)", bp.K2, K2)
    bad += _mismatches("BCFAAParams().M (eq. 44)", bp.M, M44)
    bad += _mismatches("BCFAAParams().D (eq. 45)", bp.D, D45)
    bad += _mismatches("BCFAAParams().eta_d (section 4)", bp.eta_d, (0.0, 0.0, 0.0))
    theta0 = bcfaa.initial_theta(bp)
    if theta0.shape != (N_SETS ** 6, 3) or np.any(theta0 != 0.0):
        bad.append(f"bcfaa.initial_theta: shape {theta0.shape}, max |theta(0)| {np.abs(theta0).max()}; "
                   f"section 4: theta(0) = 0 on {N_SETS ** 6} rules")
    ep = environment.EnvironmentParams()
    for name, value in TABLE1.items():
        bad += _mismatches(f"EnvironmentParams().{name} (Table 1)", getattr(ep, name), value)
    bad += _mismatches("EnvironmentParams().current_speed (eq. 40)", ep.current_speed, VC)
    bad += _mismatches("dpcosim.fuzzy.DOMAIN (section 4)", fuzzy.DOMAIN, DOMAIN)
    bad += _mismatches("dpcosim.fuzzy.UNIVERSE (section 4)", fuzzy.UNIVERSE, UNIVERSE)
    # the analysis of the paper's designs (docs/reproduction.md) uses the same numbers
    bs, p43, p42 = delay_analysis.backstepping_design(), delay_analysis.pid_design("delay"), \
        delay_analysis.pid_design("nodelay")
    bad += _mismatches("delay_analysis.pid_design('delay').Kp (eq. 43)", np.diag(p43.Kp), EQ43["KP"])
    bad += _mismatches("delay_analysis.pid_design('delay').Ki (eq. 43)", np.diag(p43.Ki), EQ43["KI"])
    bad += _mismatches("delay_analysis.pid_design('delay').Kd (eq. 43)", np.diag(p43.Kd), EQ43["KD"])
    bad += _mismatches("delay_analysis.pid_design('nodelay').Kp (eq. 42)", np.diag(p42.Kp), EQ42["KP"])
    bad += _mismatches("delay_analysis.pid_design('nodelay').Kd (eq. 42)", np.diag(p42.Kd), EQ42["KD"])
    bad += _mismatches("delay_analysis.pid_design('nodelay').Ki (eq. 42)", np.diag(p42.Ki), EQ42["KI"])
    # eq. 14 linearised about psi = 0 (theta = 0): tau = -(I + K2 K1) eta - (M K1 + K2 - D) nu
    bad += _mismatches("delay_analysis.backstepping_design().Kp (eq. 8/14)", bs.Kp,
                       np.eye(3) + np.diag(K2) @ np.diag(K1))
    bad += _mismatches("delay_analysis.backstepping_design().Kd (eq. 8/14/44/45)", bs.Kd,
                       np.array(M44) @ np.diag(K1) + np.diag(K2) - np.array(D45))
    for des in (bs, p43, p42):
        bad += _mismatches(f"delay_analysis {des.name}.M (eq. 44)", des.M, M44)
        bad += _mismatches(f"delay_analysis {des.name}.D (eq. 45)", des.D, D45)
    # the pure closed loop's defaults: the plant's delay T
    sig = inspect.signature(closed_loop.simulate)
    bad += _mismatches("closed_loop.simulate(delays=...) default (section 4)", sig.parameters["delays"].default, T)
    assert not bad, "\n".join(bad)


def test_fuzzy_basis_domains_centres_and_width():
    """Section 4's domains scaled to [-3, 3]; eq. 21's Gaussians with the typed centres and width."""
    from dpcosim import bcfaa
    from dpcosim.fuzzy import FuzzyBasis

    for where, basis in (("FuzzyBasis()", FuzzyBasis()), ("BCFAAParams().basis", bcfaa.BCFAAParams().basis)):
        bad = []
        bad += _mismatches(f"{where}.n_sets", basis.n_sets, N_SETS)
        bad += _mismatches(f"{where}.domain (section 4)", basis.domain, DOMAIN)
        bad += _mismatches(f"{where}.centres", basis.centres, CENTRES)
        bad += _mismatches(f"{where}.width", basis.width, WIDTH)
        # the domain edges map to the universe's edges, beyond them the input saturates
        edge = np.array(DOMAIN)
        bad += _mismatches(f"{where}.scaled(domain edges)", basis.scaled(edge), [UNIVERSE] * 6)
        bad += _mismatches(f"{where}.scaled(-2 x domain edges)", basis.scaled(-2 * edge), [-UNIVERSE] * 6)
        # eq. 21 at a point, typed: s = 3 x / domain, mu_k = exp(-((s - a_k) / b)^2), normalised
        x = np.array([7.0, -12.0, 0.3, 1.5, -4.0, 0.2])
        s = 3.0 * x / np.array(DOMAIN)
        mu = np.exp(-(((s[:, None] - np.array(CENTRES)[None, :]) / WIDTH) ** 2))
        bad += _mismatches(f"{where}.memberships({x.tolist()}) (eq. 21)", basis.memberships(x).ravel(),
                           (mu / mu.sum(axis=1, keepdims=True)).ravel(), rtol=1e-12)
        assert not bad, "\n".join(bad)


# ---- the FMUs' default start values ---------------------------------------------------------------
@pytest.fixture(scope="module")
def fmu_defaults(fmus):
    """{fmu name: {variable: start value as a Python value}} from the built FMUs' modelDescription."""
    from fmpy import read_model_description

    out = {}
    for name, path in fmus.items():
        md = read_model_description(str(path))
        vals = {}
        for v in md.modelVariables:
            if v.start is None:
                continue
            vals[v.name] = float(v.start) if v.type == "Real" else (int(v.start) if v.type == "Integer" else v.start)
        out[name] = vals
    return out


def _fmu_expected():
    """The paper's number for each FMU parameter that has one: {fmu: {variable: (value, source)}}."""
    vessel = {f"{a}0": (v, "section 4 eta0") for a, v in zip(AXES, ETA0)}
    vessel.update({f"{a}0": (0.0, "section 4 nu0 = 0") for a in ("u", "v", "r")})
    env = {k: (v, "Table 1") for k, v in TABLE1.items()}
    env["current_speed"] = (VC, "eq. 40")
    pid = {f"{g}_{a}": (v, "eq. 42") for g, vals in EQ42.items() for a, v in zip(AXES, vals)}
    bcfaa = {f"K1_{a}": (v, "eq. 8") for a, v in zip(AXES, K1)}
    bcfaa.update({f"K2_{a}": (v, "eq. 14") for a, v in zip(("u", "v", "r"), K2)})
    bcfaa["n_sets"] = (N_SETS, "SPEC section 4 (5 sets per input)")
    out = {"vessel": vessel, "environment": env, "controller_pid": pid, "controller_bcfaa": bcfaa}
    for ctrl in ("controller_pid", "controller_bcfaa"):
        out[ctrl].update({f"{a}_d": (0.0, "section 4 eta_d = 0") for a in AXES})
        # the predictor's delays default to the paper's T (used only with predictor = 1)
        out[ctrl].update({f"T_{c}": (v, "section 4 T") for c, v in zip(("x", "y", "n"), T)})
    return out


@pytest.mark.parametrize("fmu", ["vessel", "environment", "controller_pid", "controller_bcfaa"])
def test_fmu_default_start_values_are_the_paper(fmu_defaults, fmu):
    bad = []
    for var, (value, source) in _fmu_expected()[fmu].items():
        if var not in fmu_defaults[fmu]:
            bad.append(f"{fmu}.fmu: no start value for {var} (paper {source}: {value})")
        else:
            bad += _mismatches(f"{fmu}.fmu: start of {var} ({source})", fmu_defaults[fmu][var], value)
    assert not bad, "\n".join(bad)


# ---- every catalogue system, as it runs -------------------------------------------------------------
def _effective(system, component, var, fmu_defaults):
    """The start value a component runs with: the system's (after extends/plant) or the FMU's default."""
    comp = system.components[component]
    if var in comp.start:
        return comp.start[var]
    fmu = comp.fmu if comp.fmu in fmu_defaults else None
    if fmu is None:
        raise AssertionError(f"system {system.name}: component {component} runs {comp.fmu!r}, not a catalogue FMU")
    if var not in fmu_defaults[fmu]:
        raise AssertionError(f"system {system.name}: {component}.{var} is neither set nor an FMU parameter")
    return fmu_defaults[fmu][var]


def test_catalogue_is_what_these_tests_cover():
    # a new system is covered by the parametrised test below; a vanished one should be noticed
    assert len(CATALOGUE) >= 28
    for name in CATALOGUE:
        assert name.startswith(("bcfaa_", "pid_")), f"system {name}: neither BCFAA nor PID, not covered"


@pytest.mark.parametrize("name", CATALOGUE)
def test_catalogue_system_runs_the_paper_numbers(name, fmu_defaults):
    s = system_mod.load(name)
    delayed = "nodelay" not in name
    bad = []

    def check(component, var, expected, source):
        got = _effective(s, component, var, fmu_defaults)
        bad.extend(f"system {name}: {m}" for m in _mismatches(f"{component}.{var} ({source})", got, expected))

    # the controller: eq. 43 for every delayed PID system, eq. 42 without delay; BCFAA: K1, K2
    ctrl = s.components["controller"].fmu
    if ctrl == "controller_pid":
        gains, eq = (EQ43, "eq. 43") if delayed else (EQ42, "eq. 42")
        for g, vals in gains.items():
            for a, v in zip(AXES, vals):
                check("controller", f"{g}_{a}", v, eq)
    elif ctrl == "controller_bcfaa":
        for a, v in zip(AXES, K1):
            check("controller", f"K1_{a}", v, "eq. 8")
        for a, v in zip(("u", "v", "r"), K2):
            check("controller", f"K2_{a}", v, "eq. 14")
        check("controller", "n_sets", N_SETS, "SPEC section 4")
    else:
        bad.append(f"system {name}: controller runs {ctrl!r}, neither controller_pid nor controller_bcfaa")
    for a in AXES:
        check("controller", f"{a}_d", 0.0, "section 4 eta_d")

    # the thrust as commanded: delayed by T on every delayed system, by nothing on *_nodelay (documented)
    delays = {c.source: c.delay for c in s.connections if c.source.startswith("controller.tau_")}
    expected_T = T if delayed else (0.0, 0.0, 0.0)
    got_T = [delays.get(f"controller.tau_{c}") for c in ("x", "y", "n")]
    if None in got_T:
        bad.append(f"system {name}: thrust connection delays {got_T}, expected {list(expected_T)} (section 4 T)")
    else:
        bad += [f"system {name}: {m}" for m in
                _mismatches("connections.thrust.delay (section 4 T)" if delayed else
                            "connections.thrust.delay (no delay, as documented)", got_T, expected_T)]
    if not delayed and "no delay" not in s.description:
        bad.append(f"system {name}: runs without the paper's delay but its description does not say "
                   f"'no delay': {s.description!r}")
    # a compensated controller predicts over the paper's T
    if _effective(s, "controller", "predictor", fmu_defaults):
        for c, v in zip(("x", "y", "n"), T):
            check("controller", f"T_{c}", v, "section 4 T, the predictor's horizon")

    # the vessel starts at eta0 at rest
    for a, v in zip(AXES, ETA0):
        check("vessel", f"{a}0", v, "section 4 eta0")
    for a in ("u", "v", "r"):
        check("vessel", f"{a}0", 0.0, "section 4 nu0 = 0")
    # the environment: Table 1 and eq. 40's current speed
    for k, v in TABLE1.items():
        check("environment", k, v, "Table 1")
    check("environment", "current_speed", VC, "eq. 40")
    assert not bad, "\n".join(bad)
