"""BCFAA controller FMU: thin pythonfmu wrapper of dpcosim.bcfaa (eq. 7-30).

Outputs the commanded body-frame thrust from the inputs at the communication point (direct
feedthrough); the fuzzy weights theta (eq. 30) advance in doStep. theta(0) = 0.

Delay compensation (``predictor`` = 1, default 0 = the paper's design; fmus/common/controller_base.py):
channel j's command is the law at the state predicted to t + T_j, and column j of theta advances
with that same predicted state (eq. 30 at the state the command acts on).

Known thruster limits (``thrust_limits`` = 1, fmus/common/controller_base.py): the command is
saturated to the layout's capability, and the adaptation of a channel stops where it would wind up
(dpcosim.bcfaa.antiwindup_z2).
"""

import numpy as np

from dp_controller_bcfaa_lib.controller_base import POSE, DPController
from dp_controller_bcfaa_lib.dpcosim import bcfaa, predictor
from dp_controller_bcfaa_lib.dpcosim.fuzzy import FuzzyBasis

BODY = ("u", "v", "r")
DEFAULTS = bcfaa.BCFAAParams()
#: most fuzzy sets per input: theta has n_sets^6 rows (9^6 = 531441 rules, theta 12.8 MB, its basis
#: evaluated every step); more would make the FMU allocate and compute without a useful bound
MAX_SETS = 9


class DPControllerBCFAA(DPController):
    description = ("Backstepping control with fuzzy approximation (BCFAA) of Xia, Xue & Jiao (2017) "
                   "eq. 7-30; body-frame thrust command")
    law_state = ("_theta",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for axis, value in zip(POSE, DEFAULTS.K1):
            self.parameter(f"K1_{axis}", value, "1/s", f"K1 gain on z1 {axis} (eq. 8)", min=0.0)
        for axis, unit, value in zip(BODY, ("N.s/m", "N.s/m", "N.m.s/rad"), DEFAULTS.K2):
            self.parameter(f"K2_{axis}", value, unit, f"K2 gain on z2 {axis} (eq. 14)", min=0.0)
        for dof, value in zip(("x", "y", "n"), DEFAULTS.gamma):
            self.parameter(f"gamma_{dof}", value, "1",
                           f"Adaptation gain Gamma of eq. 30 for tau_{dof} (0 freezes theta)", min=0.0)
        self.integer_parameter("n_sets", DEFAULTS.basis.n_sets,
                               "Gaussian fuzzy sets per input (rules = n_sets^6)", min=2, max=MAX_SETS)
        self.predictor_parameters()
        self.limit_parameters()
        self._theta = None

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
        self.init_limits()
        self.init_predictor(self._params.M, self._params.D)

    def command(self, eta, nu, ff):
        if self._pred is not None:
            tau, eta_p, nu_p, aux = predictor.bcfaa_compensated(
                self._pred, self.predictor_state, eta, nu, self._theta, ff, self._params)
            return tau, eta, nu, eta_p, nu_p, aux
        xi = self._params.basis.xi(np.concatenate((eta, nu)))
        return bcfaa.control(eta, nu, self._theta, ff, self._params, xi=xi), eta, nu, None, None, xi

    def advance_law(self, command, h):
        tau, eta, nu, eta_p, nu_p, xi = command
        limited = self._limits is not None
        if self._pred is not None:
            if limited:     # anti-windup: channel j's adaptation signal z2_j(P_j), masked
                z2 = [tuple(z) for z in xi["z2"]]
                masked = bcfaa.antiwindup_z2([z2[j][j] for j in range(3)], self._raw, tau)
                z2 = [z[:j] + (masked[j],) + z[j + 1:] for j, z in enumerate(z2)]
                xi = {**xi, "z2": z2}
            predictor.bcfaa_theta_step(self._theta, eta_p, nu_p, self._params, h, out=self._theta, **xi)
        else:
            # theta + h theta_dot (eq. 30, explicit Euler), in place: the same numbers
            z2 = bcfaa.z2_of(eta, nu, self._params)
            if limited:     # anti-windup: no adaptation further into the limits
                z2 = bcfaa.antiwindup_z2(z2, self._raw, tau)
            bcfaa.theta_step_inplace(self._theta, xi, self._params, z2, h)
