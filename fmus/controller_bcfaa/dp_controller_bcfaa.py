"""BCFAA controller FMU: thin pythonfmu wrapper of dpcosim.bcfaa (eq. 7-30).

Outputs the commanded body-frame thrust from the inputs at the communication point (direct
feedthrough); the fuzzy weights theta (eq. 30) advance in doStep. theta(0) = 0.

Delay compensation (``predictor`` = 1, default 0 = the paper's design): dpcosim.predictor predicts
the state at t + T_j from the measurement, the nominal model and this controller's own command
history; channel j's command is the law at the state predicted to T_j, and column j of theta
advances with that same predicted state (eq. 30 at the state the command acts on). The predictor's
history and observer are FMU state. ``pred_step`` must equal the communication step.
"""

import numpy as np

from dp_controller_bcfaa_lib.dpcosim import bcfaa, predictor
from dp_controller_bcfaa_lib.dpcosim.fuzzy import FuzzyBasis
from dp_controller_bcfaa_lib.dpcosim.variables import ENV_LOAD, STATE, THRUST
from dp_controller_bcfaa_lib.fmu_base import DPSlave

POSE = ("x", "y", "psi")
BODY = ("u", "v", "r")
DEFAULTS = bcfaa.BCFAAParams()


class DPControllerBCFAA(DPSlave):
    description = ("Backstepping control with fuzzy approximation (BCFAA) of Xia, Xue & Jiao (2017) "
                   "eq. 7-30; body-frame thrust command")
    feedthrough = STATE + ENV_LOAD
    internal_state = ("_theta",) + predictor.ATTRS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.inputs(*STATE, *ENV_LOAD)
        self.outputs(*THRUST)
        for axis, unit in zip(POSE, ("m", "m", "rad")):
            self.parameter(f"{axis}_d", 0.0, unit, f"Desired {axis} (eta_d)")
        for axis, value in zip(POSE, DEFAULTS.K1):
            self.parameter(f"K1_{axis}", value, "1/s", f"K1 gain on z1 {axis} (eq. 8)")
        for axis, unit, value in zip(BODY, ("N.s/m", "N.s/m", "N.m.s/rad"), DEFAULTS.K2):
            self.parameter(f"K2_{axis}", value, unit, f"K2 gain on z2 {axis} (eq. 14)")
        for dof, value in zip(("x", "y", "n"), DEFAULTS.gamma):
            self.parameter(f"gamma_{dof}", value, "1",
                           f"Adaptation gain Gamma of eq. 30 for tau_{dof} (0 freezes theta)")
        self.integer_parameter("n_sets", DEFAULTS.basis.n_sets,
                               "Gaussian fuzzy sets per input (rules = n_sets^6)")
        predictor.fmu_parameters(self)
        self._theta = None
        self._cache = None
        for a in predictor.ATTRS:
            setattr(self, a, None)

    def initialize(self):
        self._params = bcfaa.BCFAAParams(
            K1=np.array([getattr(self, f"K1_{a}") for a in POSE]),
            K2=np.array([getattr(self, f"K2_{a}") for a in BODY]),
            gamma=np.array([self.gamma_x, self.gamma_y, self.gamma_n]),
            eta_d=np.array([self.x_d, self.y_d, self.psi_d]),
            basis=FuzzyBasis(n_sets=self.n_sets))
        if self._theta is None or self._theta.shape[0] != self._params.basis.size:
            self._theta = bcfaa.initial_theta(self._params)
        elif not self._theta.flags.f_contiguous:  # restored (serialised row-major): own column-major copy
            self._theta = np.asfortranarray(self._theta)
        self._cache = None
        self._pred = predictor.fmu_predictor(self, self._params.M, self._params.D)

    def _measurement(self):
        return np.array([self.x, self.y, self.psi]), np.array([self.u, self.v, self.r])

    def _inputs_key(self):
        return (self.x, self.y, self.psi, self.u, self.v, self.r,
                self.tau_env_x, self.tau_env_y, self.tau_env_n)

    def _command(self):
        """The command at the current communication point and what eq. 30 needs from it, computed
        once per communication point: doStep reuses what the outputs were computed from when the
        inputs are unchanged (the cache is dropped whenever theta or the predictor state move)."""
        key = self._inputs_key()
        cached = self._cache
        if cached is not None and cached[0] == key:
            return cached[1]
        eta, nu = np.array(key[:3]), np.array(key[3:6])
        ff = np.array(key[6:])
        if self._pred is not None:
            tau, eta_p, nu_p, xi = predictor.bcfaa_compensated(
                self._pred, predictor.state_from_attrs(self), eta, nu, self._theta, ff, self._params)
            value = (eta, nu, ff, tau, eta_p, nu_p, xi)
        else:
            xi = self._params.basis.xi(np.concatenate((eta, nu)))
            tau = bcfaa.control(eta, nu, self._theta, ff, self._params, xi=xi)
            value = (eta, nu, ff, tau, None, None, xi)
        self._cache = (key, value)
        return value

    def compute_outputs(self):
        tau = self._command()[3]
        return dict(zip(THRUST, tau.tolist()))

    def advance(self, t, h):
        if self._pred is not None:
            predictor.fmu_check_step(self, h)
        eta, nu, ff, tau, eta_p, nu_p, xi = self._command()
        self._cache = None
        if self._pred is not None:
            predictor.bcfaa_theta_step(self._theta, eta_p, nu_p, self._params, h, out=self._theta, **xi)
            state = self._pred.update(predictor.state_from_attrs(self), eta, nu, tau, load=ff)
            predictor.state_to_attrs(self, state)
        else:
            # theta + h theta_dot (eq. 30, explicit Euler), in place: the same numbers
            bcfaa.theta_step_inplace(self._theta, xi, self._params, bcfaa.z2_of(eta, nu, self._params), h)
