"""PID controller FMU: thin pythonfmu wrapper of dpcosim.pid (eq. 41-43, sign erratum corrected).

Outputs the commanded body-frame thrust from the inputs at the communication point (direct
feedthrough); the integral of the error advances in doStep. Gains default to eq. 42 (no delay).
"""

import numpy as np

from dp_controller_pid_lib.dpcosim import pid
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
    internal_state = ("_integral",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.inputs(*STATE, *ENV_LOAD)
        self.outputs(*THRUST)
        for axis, unit in zip(POSE, ("m", "m", "rad")):
            self.parameter(f"{axis}_d", 0.0, unit, f"Desired {axis} (eta_d)")
        for gain, units in GAIN_UNITS.items():
            for axis, unit, value in zip(POSE, units, pid.GAINS_NODELAY[gain]):
                self.parameter(f"{gain}_{axis}", value, unit, f"{gain} gain on the {axis} error (eq. 42)")
        self._integral = np.zeros(3)

    def initialize(self):
        self._params = pid.PIDParams(
            **{g: np.array([getattr(self, f"{g}_{a}") for a in POSE]) for g in GAIN_UNITS},
            eta_d=np.array([self.x_d, self.y_d, self.psi_d]))

    def _measurement(self):
        return np.array([self.x, self.y, self.psi]), np.array([self.u, self.v, self.r])

    def compute_outputs(self):
        eta, nu = self._measurement()
        ff = np.array([getattr(self, n) for n in ENV_LOAD])
        tau = pid.control(eta, nu, self._integral, ff, self._params)
        return dict(zip(THRUST, tau.tolist()))

    def advance(self, t, h):
        eta, _ = self._measurement()
        self._integral = pid.integral_step(self._integral, eta, self._params, h)
