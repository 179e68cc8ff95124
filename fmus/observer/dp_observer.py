"""Observer FMU: thin pythonfmu wrapper of dpcosim.observer (Fossen & Strand 1999 passive observer,
wave filtering, bias estimation; the measured-wind feedforward) or, with ``method = "ekf"``, of
dpcosim.ekf (an extended Kalman filter on the same model, the same inputs and outputs;
docs/observer_ekf.md).

Inputs: the measured pose x_meas, y_meas, psi_meas and pos_valid (the sensors FMU), the thrust that
reaches the hull tau_x, tau_y, tau_n (the thrusters FMU's delivered force: a DP system knows it from
the thruster feedback, rpm / pitch / azimuth; dpcosim/observer.py "Thrust input"), and the measured
relative wind wind_speed_rel, wind_angle_rel (the anemometer). Outputs at the communication point,
from the observer's state (no direct feedthrough, so no algebraic loop through the controller):

* x_hat, y_hat, psi_hat, u_hat, v_hat, r_hat: the low-frequency pose and velocity estimates;
* bias_x, bias_y, bias_n: R(psi_hat)^T b_hat, the bias load estimate, body frame;
* x_wf_hat, y_wf_hat, psi_wf_hat: the wave-frequency motion estimate (C_w xi_hat);
* obs_status: 0 position aided, 1 dead reckoning (no valid position: dropout, or none yet);
* tau_ff_x/y/n: the wind feedforward (filtered measured wind, nominal Isherwood model);
* tau_env_hat_x/y/n = tau_ff + bias: the one estimate of the environmental load that the
  controllers' tau_env input receives (the observer's model includes tau_ff, so b_hat is the rest).

The wind feedforward lives here (one FMU, one step, shared by both controllers alike). The observer
is tuned by dpcosim.observer.tune from the nominal M, D (eq. 44-45) and the peak period ``tp``; the
EKF by dpcosim.ekf.tune from the same M, D, tp, lam, T_b and its ``ekf_*`` noise figures (SPEC
section 10's sensor figures as defaults). ``method`` other than "passive" or "ekf" is refused in
initialisation (ValueError naming the parameter and the value).
Non-finite inputs are refused by the base (doStep / setReal fail with a message naming the input).
"""

import math

import numpy as np

from dp_observer_lib.dpcosim import ekf, observer, environment
from dp_observer_lib.dpcosim.gnc import rotation
from dp_observer_lib.dpcosim.variables import (BIAS, ENV_LOAD_HAT, ESTIMATE, MEASUREMENT, THRUST,
                                               WF_ESTIMATE, WIND_FF)
from dp_observer_lib.dpcosim.vessel import D_PAPER, M_PAPER
from dp_observer_lib.fmu_base import DPSlave

STATE_ATTRS = ("_obs_xi", "_obs_eta", "_obs_b", "_obs_nu", "_obs_started", "_obs_aided", "_wind_filt",
               "_wind_started", "_obs_P")
METHODS = ("passive", "ekf")


class DPObserver(DPSlave):
    description = ("DP observer: nonlinear passive observer (Fossen & Strand 1999) or an extended Kalman "
                   "filter (method), with wave filtering and bias estimation, dead reckoning on position "
                   "loss; wind feedforward from the measured relative wind through the nominal Isherwood model")
    feedthrough = ()
    internal_state = STATE_ATTRS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.inputs(*MEASUREMENT, *THRUST)
        self.outputs(*ESTIMATE, *BIAS, *WF_ESTIMATE, "obs_status", *WIND_FF, *ENV_LOAD_HAT)
        self.parameter("tp", 8.5, "s", "Peak period the wave filter is tuned to, w0 = 2 pi / tp "
                       "(8.5 s: DNV-ST-0111 BF 6)", min=1.0, max=30.0)
        self.parameter("lam", 0.1, "1", "Wave filter relative damping (lambda)", min=0.01, max=1.0)
        self.parameter("zeta", 1.0, "1", "Notch relative damping (zeta > lambda)", min=0.01, max=5.0)
        self.parameter("wc_ratio", 1.1, "1", "Filter cut-off wc / w0", min=1.0, max=10.0)
        self.parameter("T_b", 1.0e4, "s", "Bias time constant (1e4 s: dpcosim/observer.py, the leak)", min=1.0, max=1e7)
        self.parameter("wv_ratio", 0.2, "1", "Velocity-error bandwidth w_v / w0 (K4 = w_v wc M_ii)",
                       min=1e-4, max=1.0)
        self.parameter("wb_ratio", 0.04, "1", "Bias corner w_b / w0 (K3 = w_b (K4 + wc D_ii))", min=1e-5, max=1.0)
        self.integer_parameter("substeps", 2, "RK4 substeps per communication step", min=1, max=100)
        self.parameter("x_hat0", 0.0, "m", "Initial north estimate until the first valid position")
        self.parameter("y_hat0", 0.0, "m", "Initial east estimate until the first valid position")
        self.parameter("psi_hat0", 0.0, "rad", "Initial heading estimate until the first measurement")
        self.integer_parameter("wind_ff", 1, "1: wind feedforward from the anemometer; 0: none", min=0, max=1)
        self.parameter("wind_filter", 20.0, "s", "Time constant of the low pass on the measured relative "
                       "wind (0: none)", min=0.0, max=1000.0)
        self.parameter("wind_model_scale", 1.0, "1", "Factor on the nominal wind model's load",
                       min=0.0, max=10.0)
        self.string_parameter("method", "passive", "Estimator: passive (Fossen & Strand 1999, dpcosim/observer.py) "
                              "| ekf (extended Kalman filter, dpcosim/ekf.py; same model, inputs, outputs)")
        # the EKF's noise figures (dpcosim.ekf.tune; used with method = "ekf" only)
        self.parameter("ekf_pos_white", 0.2, "m", "EKF R: DGNSS white noise std per axis", min=1e-3, max=100.0)
        self.parameter("ekf_pos_gm", 0.4, "m", "EKF R: DGNSS Gauss-Markov drift std per axis", min=0.0, max=100.0)
        self.parameter("ekf_pos_period", 1.0, "s", "EKF R: DGNSS fix period (a held fix counts once)",
                       min=1e-3, max=100.0)
        self.parameter("ekf_psi_white", math.radians(0.07), "rad", "EKF R: gyro white noise std",
                       min=1e-6, max=0.5)
        self.parameter("ekf_psi_bias", math.radians(0.1), "rad", "EKF R: gyro slow bias std", min=0.0, max=0.5)
        self.parameter("ekf_wf_std_xy", 0.1, "m", "EKF Q: std of the WF surge/sway motion", min=0.0, max=100.0)
        self.parameter("ekf_wf_std_psi", math.radians(0.1), "rad", "EKF Q: std of the WF yaw motion",
                       min=0.0, max=1.0)
        self.parameter("ekf_force_std_x", 2.0e4, "N", "EKF Q: std of the fast unmodelled surge force",
                       min=0.0, max=1e9)
        self.parameter("ekf_force_std_y", 1.5e5, "N", "EKF Q: std of the fast unmodelled sway force",
                       min=0.0, max=1e9)
        self.parameter("ekf_force_std_n", 1.0e6, "N.m", "EKF Q: std of the fast unmodelled yaw moment",
                       min=0.0, max=1e12)
        self.parameter("ekf_force_corr", 10.0, "s", "EKF Q: correlation time of the fast unmodelled load",
                       min=1e-3, max=1e5)
        self.parameter("ekf_bias_std_x", 2.0e4, "N", "EKF Q: change of the surge bias over ekf_bias_corr",
                       min=0.0, max=1e9)
        self.parameter("ekf_bias_std_y", 1.5e5, "N", "EKF Q: change of the sway bias over ekf_bias_corr",
                       min=0.0, max=1e9)
        self.parameter("ekf_bias_std_n", 1.5e6, "N.m", "EKF Q: change of the yaw bias over ekf_bias_corr",
                       min=0.0, max=1e12)
        self.parameter("ekf_bias_corr", 100.0, "s", "EKF Q: time over which the bias changes by ekf_bias_std",
                       min=1e-3, max=1e7)
        self.integer_parameter("ekf_substeps", 1, "EKF: RK4 substeps of the state prediction per step",
                               min=1, max=100)
        self._obs_xi = None
        self._obs_eta = None
        self._obs_b = None
        self._obs_nu = None
        self._obs_started = False
        self._obs_aided = False
        self._wind_filt = None
        self._wind_started = False
        self._ff_cache = None
        self._obs_P = None

    def initialize(self):
        if self.method not in METHODS:
            raise ValueError(f"method = {self.method!r} is not one of {', '.join(METHODS)}")
        self._ekf = self.method == "ekf"
        if self._ekf:
            self._params = ekf.tune(
                M_PAPER, D_PAPER, self.tp, lam=self.lam, T_b=self.T_b,
                wf_std=(self.ekf_wf_std_xy, self.ekf_wf_std_xy, self.ekf_wf_std_psi),
                pos_white=self.ekf_pos_white, pos_gm=self.ekf_pos_gm, pos_period=self.ekf_pos_period,
                psi_white=self.ekf_psi_white, psi_bias=self.ekf_psi_bias,
                force_std=(self.ekf_force_std_x, self.ekf_force_std_y, self.ekf_force_std_n),
                force_corr=self.ekf_force_corr,
                bias_std=(self.ekf_bias_std_x, self.ekf_bias_std_y, self.ekf_bias_std_n),
                bias_corr=self.ekf_bias_corr)
            self._observer = ekf.ExtendedKalmanFilter(self._params, substeps=self.ekf_substeps)
        else:
            if not self.zeta > self.lam:
                raise ValueError(f"zeta = {self.zeta} must exceed lam = {self.lam} (a notch, K1 of eq. 36)")
            self._params = observer.tune(M_PAPER, D_PAPER, self.tp, lam=self.lam, zeta=self.zeta,
                                         wc_ratio=self.wc_ratio, T_b=self.T_b, wv_ratio=self.wv_ratio,
                                         wb_ratio=self.wb_ratio)
            self._observer = observer.PassiveObserver(self._params, substeps=self.substeps)
        self._wind = observer.WindFeedforward(T_f=self.wind_filter, ship=environment.EnvironmentParams(),
                                              scale=self.wind_model_scale)
        self._ff_cache = None
        if self._obs_xi is None:
            self._obs_xi = np.zeros(6)
            self._obs_eta = np.array([self.x_hat0, self.y_hat0, self.psi_hat0], dtype=float)
            self._obs_b = np.zeros(3)
            self._obs_nu = np.zeros(3)
            self._obs_started = False
            self._obs_aided = False
            self._wind_filt = np.zeros(2)
            self._wind_started = False
            self._obs_P = np.zeros((ekf.N_STATES, ekf.N_STATES)) if self._ekf else None

    def _state(self, eta=None, started=None):
        eta = self._obs_eta if eta is None else eta
        started = bool(self._obs_started) if started is None else started
        if self._ekf:
            return ekf.EKFState(self._obs_xi, eta, self._obs_b, self._obs_nu, self._obs_P, started)
        return observer.ObserverState(self._obs_xi, eta, self._obs_b, self._obs_nu, started)

    def _tau_ff(self):
        if not (self.wind_ff and self._wind_started):
            return np.zeros(3)
        # the outputs at t and the step from t take the same feedforward: computed once per filter
        # state (a step or a restored state replaces the _wind_filt array; the cache holds the one it saw)
        c = self._ff_cache
        if c is None or c[0] is not self._wind_filt:
            c = self._ff_cache = (self._wind_filt, self._wind.load(self._wind_filt))
        return c[1].copy()

    def compute_outputs(self):
        eta, nu, xi, b = self._obs_eta, self._obs_nu, self._obs_xi, self._obs_b
        bias = rotation(float(eta[2])).T @ b
        ff = self._tau_ff()
        out = dict(zip(ESTIMATE, (*eta.tolist(), *nu.tolist())))
        out.update(zip(BIAS, bias.tolist()))
        out.update(zip(WF_ESTIMATE, xi[3:6].tolist()))
        # the status of the last step (from the state: no feedthrough of pos_valid)
        out["obs_status"] = float(observer.AIDED if self._obs_aided else observer.DEAD_RECKONING)
        out.update(zip(WIND_FF, ff.tolist()))
        out.update(zip(ENV_LOAD_HAT, (ff + bias).tolist()))
        return out

    def advance(self, t, h):
        y = np.array([self.x_meas, self.y_meas, self.psi_meas])
        valid = self.pos_valid >= 0.5
        ff = self._tau_ff()
        tau = np.array([self.tau_x, self.tau_y, self.tau_n]) + ff   # the observer's model knows tau_ff
        state = self._state()
        if not state.started and not valid:
            # no position yet: the heading is measured; keep the initial position estimate
            state = self._state(eta=np.array([state.eta[0], state.eta[1], y[2]]), started=False)
        new = self._observer.step(state, y, valid, tau, h=h)
        self._obs_xi, self._obs_eta, self._obs_b, self._obs_nu = new.xi, new.eta, new.b, new.nu
        if self._ekf:
            self._obs_P = new.P
        self._obs_started = bool(new.started)
        self._obs_aided = bool(new.started and valid)
        self._wind_filt = self._wind.update(self._wind_filt, self.wind_speed_rel, self.wind_angle_rel,
                                            self._wind_started, h=h)
        self._wind_started = True
