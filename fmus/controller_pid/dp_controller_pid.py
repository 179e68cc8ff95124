"""PID controller FMU: thin pythonfmu wrapper of dpcosim.pid (eq. 41-43, sign erratum corrected).

Outputs the commanded body-frame thrust from the inputs at the communication point (direct
feedthrough); the integral of the error advances in doStep. Gains default to eq. 42 (no delay).

Delay compensation (``predictor`` = 1, default 0 = the paper's design; fmus/common/controller_base.py,
nominal model of eq. 44-45): channel j's command is the law at the state predicted to t + T_j, and
component j of the integral adds the error of that same predicted state.

Known thruster limits (``thrust_limits`` = 1, fmus/common/controller_base.py): the command is
saturated to the layout's capability, and the integral stops where it would wind up
(dpcosim.pid.antiwindup).
"""

import numpy as np

from dp_controller_pid_lib.controller_base import POSE, DPController
from dp_controller_pid_lib.dpcosim import pid, predictor
from dp_controller_pid_lib.dpcosim.vessel import D_PAPER, M_PAPER

GAIN_UNITS = {
    "KP": ("N/m", "N/m", "N.m/rad"),
    "KI": ("N/(m.s)", "N/(m.s)", "N.m/(rad.s)"),
    "KD": ("N.s/m", "N.s/m", "N.m.s/rad"),
}


class DPControllerPID(DPController):
    description = ("PID DP controller of Xia, Xue & Jiao (2017) eq. 41-43, tau = -R^T (KP e + KI int e "
                   "+ KD e_dot); body-frame thrust command")
    law_state = ("_integral",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for gain, units in GAIN_UNITS.items():
            for axis, unit, value in zip(POSE, units, pid.GAINS_NODELAY[gain]):
                self.parameter(f"{gain}_{axis}", value, unit, f"{gain} gain on the {axis} error (eq. 42)",
                               min=0.0)     # eq. 41-42: positive (semi-)definite gains
        self.predictor_parameters()
        self.limit_parameters()
        self._integral = np.zeros(3)

    def initialize(self):
        self._params = pid.PIDParams(
            **{g: np.array([getattr(self, f"{g}_{a}") for a in POSE]) for g in GAIN_UNITS},
            eta_d=np.array([self.x_d, self.y_d, self.psi_d]))
        self.init_limits()
        self.init_predictor(M_PAPER, D_PAPER)

    def command(self, eta, nu, ff):
        if self._pred is not None:
            law = lambda e, v: pid.control(e, v, self._integral, ff, self._params)
            tau, eta_p, _ = self._pred.command(self.predictor_state, eta, nu, law, load=ff)
            return tau, eta, eta_p
        return pid.control(eta, nu, self._integral, ff, self._params), eta, None

    def advance_law(self, command, h):
        tau, eta, eta_p = command
        if self._pred is not None:
            new = predictor.pid_integral_step(self._integral, eta_p, self._params, h)
        else:
            new = pid.integral_step(self._integral, eta, self._params, h)
        if self._limits is not None:    # anti-windup: no integration further into the limits
            new = pid.antiwindup(new, self._integral, eta[2], self._raw, tau, self._params)
        self._integral = new
