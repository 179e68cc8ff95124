"""Environment FMU: thin pythonfmu wrapper of dpcosim.environment (eq. 32-40, 46).

Takes the vessel state (loads depend on heading and relative wind), outputs the body-frame load
R(psi)^T b at the communication point. ``disturbance`` selects ``svd`` | ``sf`` | ``none``.

Sea state (DNV-ST-0111 Level 1, issue 13): ``beaufort`` = 1-11 takes wind speed, Hs, Tp and current
speed from the standard's table (dpcosim/data/dnv_st0111_beaufort.csv); ``hs`` > 0 (or a Beaufort
number) replaces ``wave_amplitude`` / ``wave_length`` by the regular wave of (Hs, Tp)
(``wave_amplitude_rule``, dpcosim.environment.regular_wave); ``collinear`` = 1 makes wind, waves and
current come from ``direction_deg``. All off by default: the paper's defaults stay the defaults.
"""

import dataclasses

import numpy as np

from dp_environment_lib.dpcosim import environment
from dp_environment_lib.dpcosim.variables import ENV_LOAD, STATE
from dp_environment_lib.fmu_base import DPSlave

# unit and description of every sea-state / ship-data parameter (defaults: EnvironmentParams)
PARAMETERS = {
    "B": ("m", "Beam (Table 1)"),
    "L": ("m", "Length (Table 1)"),
    "A_L": ("m2", "Lateral projected area above water (Table 1, as printed)"),
    "A_T": ("m2", "Transverse (frontal) projected area above water (Table 1, as printed)"),
    "A_SS": ("m2", "Lateral projected area of superstructure (Table 1, as printed)"),
    "S": ("m", "Perimeter of the lateral projection (Table 1)"),
    "C": ("m", "Distance from bow to centroid of the lateral area (Table 1)"),
    "masts": ("1", "Number of mast / king-post groups (Isherwood's M, eq. 34's G)"),
    "rho_water": ("kg/m3", "Water density (Table 1)"),
    "rho_air": ("kg/m3", "Air density"),
    "wind_speed": ("m/s", "True wind speed"),
    "wind_direction_deg": ("deg", "Direction the wind comes from, earth-fixed (0 = north)"),
    "wave_amplitude": ("m", "Regular wave amplitude (eq. 36)"),
    "wave_length": ("m", "Wave length lambda (eq. 37)"),
    "wave_direction_deg": ("deg", "Direction the waves come from, earth-fixed"),
    "current_speed": ("m/s", "Current speed V_c (eq. 40)"),
    "current_direction_deg": ("deg", "Direction the current comes from, earth-fixed"),
    "draft": ("m", "Draft, for the underwater areas of eq. 40"),
    "current_cx": ("1", "Current surge coefficient amplitude (eq. 40)"),
    "current_cy": ("1", "Current sway coefficient amplitude (eq. 40)"),
    "current_cn": ("1", "Current yaw coefficient amplitude (eq. 40)"),
    "wave_drift_g": ("1", "Form of eq. 36: 0 = as printed (1/2 rho L a^2 C, no g); "
                     "1 = dimensional (1/2 rho g L a^2 C [N], N with L^2 [N m]; docs/notes.md)"),
}


class DPEnvironment(DPSlave):
    description = ("Environmental loads on the DP ship of Xia, Xue & Jiao (2017): SVD (Isherwood wind, "
                   "wave drift, current; eq. 32-40), SF (eq. 46) or none; body frame")
    feedthrough = STATE

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.inputs(*STATE)
        self.outputs(*ENV_LOAD)
        self.string_parameter("disturbance", "svd", "Environmental load: svd | sf | none")
        defaults = environment.EnvironmentParams()
        for field in dataclasses.fields(environment.EnvironmentParams):
            unit, text = PARAMETERS[field.name]
            self.parameter(field.name, getattr(defaults, field.name), unit, text)
        # sea-state inputs (DNV-ST-0111 Level 1); the defaults leave the parameters above as they are
        self.integer_parameter("beaufort", 0, "Beaufort number 1-11: wind, Hs, Tp, current from "
                               "DNV-ST-0111 Table 2-1 (0 = off)")
        self.parameter("hs", 0.0, "m", "Significant wave height; > 0: the waves are the regular wave "
                       "of (hs, tp) (0 = off: wave_amplitude, wave_length)")
        self.parameter("tp", 0.0, "s", "Peak period (with hs)")
        self.string_parameter("wave_amplitude_rule", "energy", "Regular wave of (Hs, Tp): energy "
                              "(a = Hs / (2 sqrt 2)) | height (a = Hs / 2); lambda = g Tp^2 / (2 pi)")
        self.integer_parameter("collinear", 0, "1: wind, waves and current all come from direction_deg")
        self.parameter("direction_deg", 0.0, "deg", "Common direction the environment comes from, "
                       "earth-fixed (with collinear = 1)")

    def initialize(self):
        if self.disturbance not in environment.DISTURBANCES:
            raise ValueError(f"disturbance must be one of {environment.DISTURBANCES}, "
                             f"got {self.disturbance!r}")
        params = environment.EnvironmentParams(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(environment.EnvironmentParams)})
        self._params = environment.resolve_sea_state(
            params, beaufort=self.beaufort, hs=self.hs, tp=self.tp, rule=self.wave_amplitude_rule,
            direction_deg=self.direction_deg if self.collinear else None)

    def compute_outputs(self):
        eta = np.array([self.x, self.y, self.psi])
        nu = np.array([self.u, self.v, self.r])
        load = environment.load(self.disturbance, self._time, eta, nu, self._params)
        return dict(zip(ENV_LOAD, load.tolist()))

    def advance(self, t, h):
        pass  # memoryless: the load is a function of time and the vessel state
