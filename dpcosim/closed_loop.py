"""Pure-model closed loop: vessel + environment + controller + exact input delay + optional predictor.

The same timing as the co-simulation (SPEC section 6): on the grid t_k = k h the controller computes
its command u[k] from the measurement x(t_k) (direct feedthrough), the vessel receives on channel i
over [t_k, t_k + h) the command u_i[k - n_i] (0 before t = T_i), the environment load is evaluated
at t_k and held over the step, and then the controller advances its internal state. Used by the
tests, the delay analysis (simulation check of the roots), the ablation and the report.

    >>> from dpcosim import closed_loop as cl
    >>> run = cl.simulate(cl.BCFAAController(), "none", [15, 10, 12], compensate=True, stop_time=600)
    >>> run["e"][-1]           # final error [m, m, rad]
"""

from dataclasses import dataclass, field
import math

import numpy as np

from . import bcfaa, pid
from .environment import EnvironmentParams, load as env_load
from .gnc import ssa
from .predictor import Predictor, bcfaa_compensated, bcfaa_theta_step, delay_steps, pid_integral_step
from .vessel import D_PAPER, ETA0_PAPER, VesselParams, step

#: A demonstration mismatch Delta of the true vessel against the nominal model (the paper defines
#: none): +10 % mass, -20 % linear damping (typical identification uncertainty of hydrodynamic
#: coefficients), quadratic damping equal to the linear one at 1 m/s (1 rad/s), and a constant
#: unmodelled load of the order of the SVD mean load (2e5 N) in surge and sway and 1e7 N m in yaw.
MISMATCH_DEMO = dict(mass_scale=1.1, damping_scale=0.8, d_quad=np.diag(D_PAPER).copy(),
                     bias=np.array([2e5, 2e5, 1e7]))


@dataclass(frozen=True)
class BCFAAController:
    """BCFAA law (dpcosim.bcfaa) as a closed-loop controller; internal state theta (N, 3).

    The fuzzy basis xi of the last few states is memoised (the compensated loop needs xi at each
    predicted state twice: for the command and for eq. 30), which changes no number.
    """

    params: bcfaa.BCFAAParams = field(default_factory=bcfaa.BCFAAParams)
    name: str = "bcfaa"

    def __post_init__(self):
        object.__setattr__(self, "_xi_cache", {})

    def xi(self, eta, nu):
        x = np.concatenate((eta, nu))
        key = x.tobytes()
        cache = self._xi_cache
        if key not in cache:
            if len(cache) > 8:
                cache.clear()
            cache[key] = self.params.basis.xi(x)
        return cache[key]

    def initial_state(self):
        return bcfaa.initial_theta(self.params)

    def own_state(self, theta):
        """A private column-major copy of a given theta (the loop then updates it in place)."""
        return np.array(theta, dtype=float, order="F")

    def law(self, theta, eta, nu, ff):
        return bcfaa.control(eta, nu, theta, ff, self.params, xi=self.xi(eta, nu))

    def advance(self, theta, eta, nu, h):
        """Uncompensated: eq. 30 at the measurement (as the FMU), in place."""
        return bcfaa.theta_step_inplace(theta, self.xi(eta, nu), self.params,
                                        bcfaa.z2_of(eta, nu, self.params), h)

    def compensated(self, pred, pstate, theta, eta, nu, ff, load):
        """Compensated command (the same computation as the controller FMU); returns
        ``(tau, eta_p, nu_p, xi)``."""
        return bcfaa_compensated(pred, pstate, eta, nu, theta, ff, self.params, load=load)

    def advance_predicted(self, theta, eta_p, nu_p, h, aux=None):
        if aux is None:
            aux = {"xi": [self.xi(eta_p[j], nu_p[j]) for j in range(3)]}
        return bcfaa_theta_step(theta, eta_p, nu_p, self.params, h, out=theta, **aux)


@dataclass(frozen=True)
class PIDController:
    """PID law (dpcosim.pid) as a closed-loop controller; internal state the error integral (3,)."""

    params: pid.PIDParams = field(default_factory=pid.PIDParams)
    name: str = "pid"

    @classmethod
    def paper(cls, gains="delay"):
        """Gains of eq. 43 (``"delay"``, the default: the paper's gains for the delayed loop) or
        eq. 42 (``"nodelay"``)."""
        g = pid.GAINS_DELAY if gains == "delay" else pid.GAINS_NODELAY
        return cls(pid.PIDParams(KP=g["KP"].copy(), KI=g["KI"].copy(), KD=g["KD"].copy()),
                   name=f"pid_{gains}")

    def initial_state(self):
        return np.zeros(3)

    def law(self, integral, eta, nu, ff):
        return pid.control(eta, nu, integral, ff, self.params)

    def advance(self, integral, eta, nu, h):
        return pid.integral_step(integral, eta, self.params, h)

    def own_state(self, integral):
        return np.array(integral, dtype=float)

    def compensated(self, pred, pstate, integral, eta, nu, ff, load):
        law = lambda e, v: self.law(integral, e, v, ff)
        return pred.command(pstate, eta, nu, law, load=load) + (None,)

    def advance_predicted(self, integral, eta_p, nu_p, h, aux=None):
        return pid_integral_step(integral, eta_p, self.params, h)


def _disturbance_fn(disturbance, env_params):
    if callable(disturbance):
        return disturbance
    env_params = env_params or EnvironmentParams()
    return lambda t, eta, nu: env_load(disturbance, t, eta, nu, env_params)


def simulate(controller, disturbance="none", delays=(15.0, 10.0, 12.0), compensate=False,
             vessel_params=None, stop_time=600.0, h=0.1, eta0=None, nu0=None, feedforward=False,
             env_params=None, predictor_options=None, diverge_limit=1e4, controller_state0=None,
             predictor_state0=None, history0=None, true_delays=None, latency_steps=0):
    """Run the pure closed loop on t_k = k h, k = 0..K, K = round(stop_time / h).

    Parameters
    ----------
    controller : BCFAAController or PIDController
    disturbance : {"none", "sf", "svd"} or callable
        Environment load (body frame), or ``f(t, eta, nu) -> (3,)`` [N, N, N m].
    delays : (3,) array_like
        Input delays T [s], integer multiples of ``h``: the plant's, and the predictor's assumption.
    compensate : bool
        Use the predictor (dpcosim.predictor) with ``delays``.
    vessel_params : VesselParams, optional
        True vessel (mismatch parameters); default the nominal model.
    stop_time, h : float
        Stop time and communication step [s].
    eta0, nu0 : (3,) array_like, optional
        Initial pose / velocity (default section 4: [-10 m, -5 m, -10 deg], 0).
    feedforward : bool
        Wire the environment load into the controller's ``tau_env_ff`` input (eq. 14/16's -R^T b).
    env_params : EnvironmentParams, optional
    predictor_options : dict, optional
        Keyword arguments of :class:`dpcosim.predictor.Predictor` (observer_time_constant, ...).
    diverge_limit : float
        Stop (and flag ``diverged``) when |x| or |y| exceeds this [m] (default 1e4 m = 10 km, far
        beyond any station-keeping excursion); later samples are NaN.
    controller_state0, predictor_state0 : optional
        Initial controller state (theta or the PID integral) and PredictorState (default: fresh).
    history0 : (L, 3) array_like, optional
        Commands "issued" before t = 0 on the delay line, row l-1 = u[-l] (default zeros: the
        connection's initial value). Must agree with ``predictor_state0`` when both are given.
    true_delays : (3,) array_like, optional
        The plant's input delays [s] when they differ from the controller's assumption ``delays``
        (multiples of ``h``); set on the plant side only, the predictor still uses ``delays``.
    latency_steps : int
        Measurement latency l: the controller's measurement at t_k is the state of t_(k-l), and 0
        before t = l h (a delayed connection's initial value, as in the co-simulation master).

    Returns
    -------
    dict of ndarrays
        ``t`` (K+1,), ``x`` (K+1, 6) state, ``e`` (K+1, 3) error (heading wrapped), ``tau_cmd``
        (K+1, 3) commands issued at t_k, ``tau_delivered`` (K+1, 3) thrust on the hull over
        [t_k, t_k + h), ``tau_env`` (K+1, 3), ``w_hat`` (K+1, 3) observer estimate (compensated),
        ``diverged`` (bool), ``controller_state`` (final).
    """
    vp = vessel_params or VesselParams()
    n = delay_steps(delays if true_delays is None else true_delays, h)     # the plant's
    lat = int(latency_steps)
    if lat < 0:
        raise ValueError(f"latency_steps must be >= 0, got {latency_steps!r}")
    K = int(round(stop_time / h))
    dist = _disturbance_fn(disturbance, env_params)
    eta0 = ETA0_PAPER if eta0 is None else np.asarray(eta0, dtype=float)
    nu0 = np.zeros(3) if nu0 is None else np.asarray(nu0, dtype=float)
    pred = Predictor(delays, h, **(predictor_options or {})) if compensate else None
    pstate = (predictor_state0 or pred.initial_state()) if compensate else None
    cstate = controller.initial_state() if controller_state0 is None else controller.own_state(controller_state0)
    eta_d = controller.params.eta_d

    t = np.arange(K + 1) * h
    X = np.full((K + 1, 6), np.nan)
    cmd = np.full((K + 1, 3), np.nan)
    dlv = np.full((K + 1, 3), np.nan)
    env = np.full((K + 1, 3), np.nan)
    what = np.full((K + 1, 3), np.nan)
    epred = np.full((K + 1, 3, 3), np.nan)
    L = max(1, int(n.max()))
    buf = np.zeros((L + 1, 3))     # buf[l] = u[k - l], l = 0..L (row 0: the current command)
    if history0 is not None:
        buf[:L] = np.asarray(history0, dtype=float)[:L]   # rolled by one before first use
    x = np.concatenate((eta0, nu0))
    diverged = False
    for k in range(K + 1):
        X[k] = x
        tk = t[k]
        env_k = np.asarray(dist(tk, x[:3], x[3:]), dtype=float)
        # what the controller measures: the state of t_(k - lat), 0 before (the connection's initial value)
        y = x if lat == 0 else (X[k - lat] if k >= lat else np.zeros(6))
        eta, nu = y[:3], y[3:]
        ff = env_k if feedforward else np.zeros(3)
        if compensate:
            u, eta_p, nu_p, xi_p = controller.compensated(pred, pstate, cstate, eta, nu, ff, env_k)
            what[k] = pred.observe(pstate, nu)
            epred[k] = eta_p
        else:
            u = controller.law(cstate, eta, nu, ff)
        if not np.all(np.isfinite(u)):
            diverged = True
            break
        buf = np.roll(buf, 1, axis=0)
        buf[0] = u
        delivered = buf[n, np.arange(3)]
        cmd[k], dlv[k], env[k] = u, delivered, env_k
        if k == K:
            break
        x = step(x, np.concatenate((delivered, env_k)), h, vp)
        if compensate:
            cstate = controller.advance_predicted(cstate, eta_p, nu_p, h, aux=xi_p)
            pstate = pred.update(pstate, eta, nu, u, load=env_k)
        else:
            cstate = controller.advance(cstate, eta, nu, h)
        if not np.all(np.isfinite(x)) or max(abs(x[0]), abs(x[1])) > diverge_limit:
            diverged = True
            break
    e = X[:, :3] - eta_d
    e[:, 2] = ssa(e[:, 2])
    return {"t": t, "x": X, "e": e, "tau_cmd": cmd, "tau_delivered": dlv, "tau_env": env,
            "w_hat": what, "eta_pred": epred, "delay_steps": n, "diverged": diverged,
            "controller_state": cstate}


def prediction_error(run, t_from=0.0):
    """Error of the compensated run's own predictions: for channel j, the coordinate j of the pose
    predicted at t_k to t_k + T_j (x for surge, y for sway, psi for yaw) minus the pose the run
    reached at t_k + T_j. Returns (max |error| per channel (3,), error history (K+1, 3) NaN-padded).
    On the nominal vessel without unmeasured load only the future-command approximation remains."""
    n = run["delay_steps"]
    X = run["x"]
    K = len(run["t"])
    err = np.full((K, 3), np.nan)
    for j in range(3):
        if n[j] < K:
            err[: K - n[j], j] = run["eta_pred"][: K - n[j], j, j] - X[n[j]:, j]
    err[:, 2] = ssa(err[:, 2])
    keep = run["t"] >= t_from
    return np.nanmax(np.abs(err[keep]), axis=0), err


def iae(run, t_end=None):
    """Integral of |e| per DOF [m s, m s, rad s] (trapezoid on the grid, up to ``t_end``)."""
    t, e = run["t"], run["e"]
    if t_end is not None:
        keep = t <= t_end + 1e-9
        t, e = t[keep], e[keep]
    a = np.abs(e)
    return np.sum(0.5 * (a[1:] + a[:-1]) * np.diff(t)[:, None], axis=0)


def ideal_bound(run_nodelay, delays, e0=None):
    """Ideal delayed IAE per DOF: IAE_nodelay + |e0_i| T_i (the no-delay response shifted by T_i:
    before the first command arrives nothing can act; no causal controller does better)."""
    e0 = run_nodelay["e"][0] if e0 is None else np.asarray(e0, dtype=float)
    return iae(run_nodelay) + np.abs(e0) * np.asarray(delays, dtype=float)


def ablation(delays=(15.0, 10.0, 12.0), disturbance="svd", gamma=None, mismatch=None, stop_time=600.0,
             h=0.1, max_substep=0.01, feedforward=True, compensate=True):
    """Adaptive BCFAA against theta frozen at 0 (gamma = 0), on the nominal and a mismatched vessel.

    Parameters
    ----------
    delays, disturbance, stop_time, h, feedforward, compensate
        As in :func:`simulate` (default: the headline case, T = [15, 10, 12] s compensated, SVD with
        the measured load fed forward as in eq. 16).
    gamma : (3,) array_like, optional
        Adaptation gains of the adaptive runs (default bcfaa.BCFAAParams().gamma = [1e9, 1e9, 1e11]).
        What that default means: near a state x, eq. 30 makes the fuzzy term xi^T theta an integral
        of z2 with gain gamma_i |xi(x)|^2 (|xi(0)|^2 = 4.39e-3 for 5 sets on 6 inputs), so the
        default is gamma_i = K2_i / (|xi(0)|^2 T_I) with the same integral time T_I = 22.8 s on every
        channel -- slow against the z2 loop (M_ii / K2_i ~ 1 s), comparable to the z1 loop
        (1 / K1 = 10, 5, 3.3 s). A sweep of a common factor (x0.1 ... x10) on the pure model, with
        MISMATCH_DEMO, SVD or SF, with and without the delay, finds no uniformly better factor:
        the x and y IAE are lowest at x1 - x3, the yaw IAE at x0.3 - x0.5; x3 and above degrade
        sway and yaw markedly (x10: yaw IAE x3). The default is kept.
    mismatch : dict, optional
        VesselParams mismatch of the "mismatch" runs (default :data:`MISMATCH_DEMO`).
    max_substep : float
        Vessel RK4 substep [s].

    Returns
    -------
    list of dict
        One row per (vessel, adaptation): ``vessel`` ("nominal" / "mismatch"), ``adaptive`` (bool),
        ``gamma``, ``iae`` (3,) [m s, m s, rad s], ``final`` (3,) error at stop_time, ``diverged``.
    """
    gamma = bcfaa.BCFAAParams().gamma if gamma is None else np.asarray(gamma, dtype=float)
    mismatch = MISMATCH_DEMO if mismatch is None else mismatch
    rows = []
    for vessel_name, mm in (("nominal", {}), ("mismatch", mismatch)):
        vp = VesselParams(max_substep=max_substep, **mm)
        for adaptive in (False, True):
            g = gamma if adaptive else np.zeros(3)
            run = simulate(BCFAAController(bcfaa.BCFAAParams(gamma=g)), disturbance, delays,
                           compensate=compensate, vessel_params=vp, stop_time=stop_time, h=h,
                           feedforward=feedforward)
            rows.append({"vessel": vessel_name, "adaptive": adaptive, "gamma": g, "iae": iae(run),
                         "final": run["e"][-1], "diverged": run["diverged"]})
    return rows
