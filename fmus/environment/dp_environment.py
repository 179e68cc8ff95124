"""Environment FMU: thin pythonfmu wrapper of dpcosim.environment (eq. 32-40, 46).

Takes the vessel state (loads depend on heading and relative wind), outputs the body-frame load
R(psi)^T b at the communication point. ``disturbance`` selects ``svd`` | ``sf`` | ``none``.

Sea state (DNV-ST-0111 Level 1, issue 13): ``beaufort`` = 1-11 takes wind speed, Hs, Tp and current
speed from the standard's table (dpcosim/data/dnv_st0111_beaufort.csv); ``hs`` > 0 (or a Beaufort
number) replaces ``wave_amplitude`` / ``wave_length`` by the regular wave of (Hs, Tp)
(``wave_amplitude_rule``, dpcosim.environment.regular_wave); ``collinear`` = 1 makes wind, waves and
current come from ``direction_deg``. All off by default: the paper's defaults stay the defaults.

Real sea states (issue 22, dpcosim/waves.py, docs/environment.md): ``sea = "irregular"`` replaces the
regular wave by a seeded JONSWAP sea (Hs, Tp from ``beaufort``, else ``hs``/``tp``, else the sea of the
regular wave's energy and period: Hs = 2 sqrt 2 wave_amplitude, Tp = sqrt(2 pi wave_length / g)) with
Newman's slowly varying drift (the dimensional eq. 36-37 whatever ``wave_drift_g``), wave-frequency
motion (S175 RAOs) and, with ``gusts = 1``, an NPD gusting wind. ``sea = "regular"`` (default) is the
paper's mode, computed exactly as before. Outputs in every mode: the total load tau_env, its parts
(wind, drift, current; 0 for sf and none), the WF motion and the elevation (0 in regular mode), the
true wind (the constant one in regular svd mode, 0 for sf and none).
"""

import dataclasses
import math

import numpy as np

from dp_environment_lib.dpcosim import environment, waves
from dp_environment_lib.dpcosim.gnc import ssa
from dp_environment_lib.dpcosim.variables import ENV_OUTPUTS, STATE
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

# inclusive (min, max) of every Real parameter: physical quantities >= 0 (lengths and L, A_L, which
# divide, > 0), directions finite within two turns
DIRECTION = (-720.0, 720.0)
BOUNDS = {
    "B": (1.0, 200.0), "L": (1.0, 500.0), "A_L": (1.0, 1e5), "A_T": (0.0, 1e5), "A_SS": (0.0, 1e5),
    "S": (0.0, 1e4), "C": (0.0, 500.0), "masts": (0.0, 20.0), "rho_water": (0.0, 2000.0),
    "rho_air": (0.0, 10.0), "wind_speed": (0.0, 100.0), "wind_direction_deg": DIRECTION,
    "wave_amplitude": (0.0, 50.0), "wave_length": (0.0, 5000.0), "wave_direction_deg": DIRECTION,
    "current_speed": (0.0, 10.0), "current_direction_deg": DIRECTION, "draft": (0.0, 50.0),
    "current_cx": (-10.0, 10.0), "current_cy": (-10.0, 10.0), "current_cn": (-10.0, 10.0),
    "wave_drift_g": (0.0, 1.0),
    "hs": (0.0, 30.0), "tp": (0.0, 40.0), "direction_deg": DIRECTION,
    "peak_factor": (0.0, 20.0), "spreading_s": (0.0, 100.0),
}
SEA_MODES = ("regular", "irregular")


class DPEnvironment(DPSlave):
    description = ("Environmental loads on the DP ship of Xia, Xue & Jiao (2017): SVD (Isherwood wind, "
                   "wave drift, current; eq. 32-40), SF (eq. 46) or none; body frame")
    feedthrough = STATE

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.inputs(*STATE)
        self.outputs(*ENV_OUTPUTS)
        self.string_parameter("disturbance", "svd", "Environmental load: svd | sf | none")
        defaults = environment.EnvironmentParams()
        for field in dataclasses.fields(environment.EnvironmentParams):
            unit, text = PARAMETERS[field.name]
            lo, hi = BOUNDS[field.name]
            self.parameter(field.name, getattr(defaults, field.name), unit, text, min=lo, max=hi)
        # sea-state inputs (DNV-ST-0111 Level 1); the defaults leave the parameters above as they are
        self.integer_parameter("beaufort", 0, "Beaufort number 1-11: wind, Hs, Tp, current from "
                               "DNV-ST-0111 Table 2-1 (0 = off)", min=0, max=11)
        self.parameter("hs", 0.0, "m", "Significant wave height; > 0: the waves are the regular wave "
                       "of (hs, tp) (0 = off: wave_amplitude, wave_length)", min=BOUNDS["hs"][0],
                       max=BOUNDS["hs"][1])
        self.parameter("tp", 0.0, "s", "Peak period (with hs)", min=BOUNDS["tp"][0], max=BOUNDS["tp"][1])
        self.string_parameter("wave_amplitude_rule", "energy", "Regular wave of (Hs, Tp): energy "
                              "(a = Hs / (2 sqrt 2)) | height (a = Hs / 2); lambda = g Tp^2 / (2 pi)")
        self.integer_parameter("collinear", 0, "1: wind, waves and current all come from direction_deg",
                               min=0, max=1)
        self.parameter("direction_deg", 0.0, "deg", "Common direction the environment comes from, "
                       "earth-fixed (with collinear = 1)", min=DIRECTION[0], max=DIRECTION[1])
        # real sea states (issue 22, dpcosim/waves.py)
        self.string_parameter("sea", "regular", "regular (the paper's regular-wave mean drift, as before) | "
                              "irregular (seeded JONSWAP sea: slowly varying drift, WF motion, elevation)")
        self.integer_parameter("seed", 0, "Seed of the irregular sea and the gusts (numpy default_rng)",
                               min=0, max=2**31 - 1)
        self.parameter("peak_factor", 0.0, "1", "JONSWAP peak factor gamma >= 1 (1 = Pierson-Moskowitz; "
                       "0 = DNV-RP-C205's formula from Hs, Tp)", min=BOUNDS["peak_factor"][0],
                       max=BOUNDS["peak_factor"][1])
        self.parameter("spreading_s", 0.0, "1", "Directional spreading cos^(2s) about the mean wave "
                       "direction (0 = long-crested)", min=BOUNDS["spreading_s"][0], max=BOUNDS["spreading_s"][1])
        self.integer_parameter("gusts", 0, "1: gusting wind (NPD / ISO 19901-1 at the 1-h mean of the "
                               "10-min mean wind_speed), irregular sea only", min=0, max=1)
        self.integer_parameter("components", 400, f"Number of wave (and gust) components, 1-"
                               f"{waves.MAX_COMPONENTS} (irregular sea)", min=1, max=waves.MAX_COMPONENTS)

    def initialize(self):
        if self.disturbance not in environment.DISTURBANCES:
            raise ValueError(f"disturbance must be one of {environment.DISTURBANCES}, "
                             f"got {self.disturbance!r}")
        if self.sea not in SEA_MODES:
            raise ValueError(f"sea must be one of {SEA_MODES}, got sea = {self.sea!r}")
        params = environment.EnvironmentParams(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(environment.EnvironmentParams)})
        self._params = environment.resolve_sea_state(
            params, beaufort=self.beaufort, hs=self.hs, tp=self.tp, rule=self.wave_amplitude_rule,
            direction_deg=self.direction_deg if self.collinear else None)
        self._sea = None
        if self.sea == "regular":
            for name in ("gusts", "spreading_s"):
                if getattr(self, name):
                    raise ValueError(f"{name} = {getattr(self, name)!r} needs sea = 'irregular' (sea = 'regular')")
            return
        if self.disturbance != "svd":
            raise ValueError(f"sea = 'irregular' needs disturbance = 'svd', got disturbance = {self.disturbance!r}")
        if self.peak_factor != 0.0 and self.peak_factor < 1.0:
            raise ValueError(f"peak_factor = {self.peak_factor!r}: JONSWAP's gamma must be >= 1 "
                             f"(0 = DNV-RP-C205's formula)")
        if self.beaufort:
            state = environment.beaufort_sea_state(self.beaufort)
            hs, tp = state.hs, state.tp
        elif self.hs:
            hs, tp = self.hs, self.tp
        else:   # the irregular sea of the regular wave's energy (or height) and period
            factor = 2.0 * math.sqrt(2.0) if self.wave_amplitude_rule == "energy" else 2.0
            hs = factor * self.wave_amplitude
            tp = math.sqrt(2.0 * math.pi * self.wave_length / environment.G)
            if not tp > 0.0:
                raise ValueError(f"tp = {tp!r} (from wave_length = {self.wave_length!r}): the peak period "
                                 f"must be > 0 s")
        self._sea = waves.IrregularSea(hs, tp, self._params.wave_direction_deg, self._params,
                                       peak_factor=self.peak_factor, spreading_s=self.spreading_s,
                                       components=self.components, seed=self.seed, gusts=bool(self.gusts))

    def compute_outputs(self):
        eta = np.array([self.x, self.y, self.psi])
        nu = np.array([self.u, self.v, self.r])
        p = self._params
        if self._sea is None:
            load = environment.load(self.disturbance, self._time, eta, nu, p)
            if self.disturbance == "svd":
                parts = (environment.wind_load(eta, nu, p), environment.wave_load(eta, p),
                         environment.current_load(eta, p))
                wind = (p.wind_speed, ssa(math.radians(p.wind_direction_deg)))
            else:   # sf is one lumped disturbance; none is calm
                parts = (np.zeros(3),) * 3
                wind = (0.0, 0.0)
            values = load.tolist() + [float(v) for part in parts for v in part] + [0.0] * 4 + list(wind)
        else:
            # The sea at the host's time rounded to the nanosecond: hosts reach the same point on
            # grids of their own (FMPy's t0 + k h = 0.30000000000000004, libcosim's 300000000 ns =
            # 0.3), and one seed must give the same bits in every host (issue 22)
            e = self._sea.evaluate(round(self._time * 1e9) / 1e9, eta, nu)
            total = e["tau_wind"] + e["tau_drift"] + e["tau_current"]
            values = (total.tolist() + e["tau_wind"].tolist() + e["tau_drift"].tolist()
                      + e["tau_current"].tolist() + list(e["wf"]) + [e["elevation"], e["wind_speed"],
                                                                     ssa(math.radians(p.wind_direction_deg))])
        return dict(zip(ENV_OUTPUTS, values))

    def advance(self, t, h):
        pass  # memoryless: the load is a function of time, the vessel state and the seeded sea
