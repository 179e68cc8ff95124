"""Observer FMU: thin pythonfmu wrapper of dpcosim.observer (Fossen & Strand 1999 passive observer,
wave filtering, bias estimation; the measured-wind feedforward).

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
is tuned by dpcosim.observer.tune from the nominal M, D (eq. 44-45) and the peak period ``tp``.
Non-finite inputs are refused by the base (doStep / setReal fail with a message naming the input).
"""

import math

import numpy as np

from dp_observer_lib.dpcosim import observer, environment
from dp_observer_lib.dpcosim.gnc import rotation
from dp_observer_lib.dpcosim.variables import (BIAS, ENV_LOAD_HAT, ESTIMATE, MEASUREMENT, THRUST,
                                               WF_ESTIMATE, WIND_FF)
from dp_observer_lib.dpcosim.vessel import D_PAPER, M_PAPER
from dp_observer_lib.fmu_base import DPSlave

STATE_ATTRS = ("_obs_xi", "_obs_eta", "_obs_b", "_obs_nu", "_obs_started", "_obs_aided", "_wind_filt",
               "_wind_started")


class DPObserver(DPSlave):
    description = ("DP observer: nonlinear passive observer (Fossen & Strand 1999) with wave filtering "
                   "and bias estimation, dead reckoning on position loss; wind feedforward from the "
                   "measured relative wind through the nominal Isherwood model")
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
        self._obs_xi = None
        self._obs_eta = None
        self._obs_b = None
        self._obs_nu = None
        self._obs_started = False
        self._obs_aided = False
        self._wind_filt = None
        self._wind_started = False
        self._ff_cache = None

    def initialize(self):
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

    def _state(self):
        return observer.ObserverState(self._obs_xi, self._obs_eta, self._obs_b, self._obs_nu,
                                      bool(self._obs_started))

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
            state = observer.ObserverState(state.xi, np.array([state.eta[0], state.eta[1], y[2]]),
                                           state.b, state.nu, False)
        new = self._observer.step(state, y, valid, tau, h=h)
        self._obs_xi, self._obs_eta, self._obs_b, self._obs_nu = new.xi, new.eta, new.b, new.nu
        self._obs_started = bool(new.started)
        self._obs_aided = bool(new.started and valid)
        self._wind_filt = self._wind.update(self._wind_filt, self.wind_speed_rel, self.wind_angle_rel,
                                            self._wind_started, h=h)
        self._wind_started = True
