"""PID controller FMU: thin pythonfmu wrapper of dpcosim.pid (eq. 41-43, sign erratum corrected).

Outputs the commanded body-frame thrust from the inputs at the communication point (direct
feedthrough); the integral of the error advances in doStep. Gains default to eq. 42 (no delay).

Delay compensation (``predictor`` = 1, default 0 = the paper's design): dpcosim.predictor predicts
the state at t + T_j from the measurement, the nominal model (eq. 44-45) and this controller's own
command history; channel j's command is the law at the state predicted to T_j, and component j of
the integral adds the error of that same predicted state. The predictor's history and observer are
FMU state. ``pred_step`` must equal the communication step.
"""

import numpy as np

from dp_controller_pid_lib.dpcosim import pid, predictor
from dp_controller_pid_lib.dpcosim.vessel import D_PAPER, M_PAPER
from dp_controller_pid_lib.dpcosim.variables import ENV_LOAD, STATE, THRUST
from dp_controller_pid_lib.fmu_base import DPSlave

GAIN_UNITS = {
    "KP": ("N/m", "N/m", "N.m/rad"),
    "KI": ("N/(m.s)", "N/(m.s)", "N.m/(rad.s)"),
    "KD": ("N.s/m", "N.s/m", "N.m.s/rad"),
}
POSE = ("x", "y", "psi")


class DPControllerPID(DPSlave):
    description = ("PID DP controller of Xia, Xue & Jiao (2017) eq. 41-43, tau = -R^T (KP e + KI int e "
                   "+ KD e_dot); body-frame thrust command")
    feedthrough = STATE + ENV_LOAD
    internal_state = ("_integral",) + predictor.ATTRS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.inputs(*STATE, *ENV_LOAD)
        self.outputs(*THRUST)
        for axis, unit in zip(POSE, ("m", "m", "rad")):
            self.parameter(f"{axis}_d", 0.0, unit, f"Desired {axis} (eta_d)")
        for gain, units in GAIN_UNITS.items():
            for axis, unit, value in zip(POSE, units, pid.GAINS_NODELAY[gain]):
                self.parameter(f"{gain}_{axis}", value, unit, f"{gain} gain on the {axis} error (eq. 42)")
        predictor.fmu_parameters(self)
        self._integral = np.zeros(3)
        for a in predictor.ATTRS:
            setattr(self, a, None)

    def initialize(self):
        self._params = pid.PIDParams(
            **{g: np.array([getattr(self, f"{g}_{a}") for a in POSE]) for g in GAIN_UNITS},
            eta_d=np.array([self.x_d, self.y_d, self.psi_d]))
        self._pred = predictor.fmu_predictor(self, M_PAPER, D_PAPER)

    def _measurement(self):
        return np.array([self.x, self.y, self.psi]), np.array([self.u, self.v, self.r])

    def _compensated(self, eta, nu, ff):
        law = lambda e, v: pid.control(e, v, self._integral, ff, self._params)
        return self._pred.command(predictor.state_from_attrs(self), eta, nu, law, load=ff)

    def compute_outputs(self):
        eta, nu = self._measurement()
        ff = np.array([getattr(self, n) for n in ENV_LOAD])
        if self._pred is not None:
            tau = self._compensated(eta, nu, ff)[0]
        else:
            tau = pid.control(eta, nu, self._integral, ff, self._params)
        return dict(zip(THRUST, tau.tolist()))

    def advance(self, t, h):
        eta, nu = self._measurement()
        if self._pred is not None:
            predictor.fmu_check_step(self, h)
            ff = np.array([getattr(self, n) for n in ENV_LOAD])
            tau, eta_p, _ = self._compensated(eta, nu, ff)
            self._integral = predictor.pid_integral_step(self._integral, eta_p, self._params, h)
            state = self._pred.update(predictor.state_from_attrs(self), eta, nu, tau, load=ff)
            predictor.state_to_attrs(self, state)
        else:
            self._integral = pid.integral_step(self._integral, eta, self._params, h)
