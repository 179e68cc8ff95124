"""Performance metrics of a DP run, computed from the results array (pure numpy).

Per DOF of e = eta - eta_d (x, y in m; psi in rad, reported also in deg):

* IAE = int |e| dt, ISE = int e^2 dt, ITAE = int t |e| dt (trapezoidal rule on the grid)
* max_excursion = max |e|; final = |e| at the end
* settling_time = first time after which |e| stays inside the band (0.5 m, 1 deg by default)
* overshoot = largest excursion past the set-point, opposite to the initial error, in % of |e0|
* per thrust channel (the thrust as delivered to the hull, ``vessel.tau_*``):
  energy = int tau^2 dt [N^2 s, (N m)^2 s] (quadratic effort) and
  wear = int |d tau / dt| dt = total variation of tau [N, N m] (a proxy of thruster wear)

Which columns are the pose and the thrust comes from the system's ``[dp]`` table
(:func:`columns_of`); the defaults are the catalogue's names (``vessel.x``, ``vessel.tau_x``, ...).
"""

import math

import numpy as np

DOFS = (("x", "vessel.x", "x_d"), ("y", "vessel.y", "y_d"), ("psi", "vessel.psi", "psi_d"))
THRUST = ("tau_x", "tau_y", "tau_n")
#: the catalogue's DP columns (systems/base/dp.toml), used when no [dp] table is given
DEFAULT_DP = {"pose": ("vessel.x", "vessel.y", "vessel.psi"),
              "thrust_commanded": ("controller.tau_x", "controller.tau_y", "controller.tau_n"),
              "thrust_delivered": ("vessel.tau_x", "vessel.tau_y", "vessel.tau_n")}


def columns_of(dp=None):
    """The DP columns {pose, thrust_commanded, thrust_delivered} of a [dp] table (None: the catalogue's)."""
    if dp is None:
        return dict(DEFAULT_DP)
    return {"pose": tuple(dp["pose"]), "thrust_commanded": tuple(dp.get("thrust_commanded") or ()),
            "thrust_delivered": tuple(dp.get("thrust_delivered") or ())}
BANDS = {"x": 0.5, "y": 0.5, "psi": math.radians(1.0)}


def _trapz(y, t):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if len(t) > 1 else 0.0


def errors(results, eta_d=(0.0, 0.0, 0.0), dp=None):
    """Dict DOF -> error time series (heading error wrapped to (-pi, pi]); ``dp``: see columns_of."""
    out = {}
    pose = columns_of(dp)["pose"]
    for (dof, _, _), col, ref in zip(DOFS, pose, eta_d):
        e = results[col] - ref
        if dof == "psi":
            e = np.mod(e + math.pi, 2 * math.pi) - math.pi
        out[dof] = e
    return out


def settling_time(t, e, band):
    outside = np.flatnonzero(np.abs(e) > band)
    if len(outside) == 0:
        return float(t[0])
    if outside[-1] == len(e) - 1:
        return math.nan            # never settles within the run
    return float(t[outside[-1] + 1])


def compute(results, eta_d=(0.0, 0.0, 0.0), bands=BANDS, dp=None):
    """All metrics as a nested dict {dof: {metric: value}}, plus thrust channels.

    ``dp``: the system's [dp] table (columns of the pose and thrust), default the catalogue's.
    """
    t = results["time"]
    metrics = {}
    cols = columns_of(dp)
    for dof, e in errors(results, eta_d, dp).items():
        a = np.abs(e)
        e0 = e[0]
        past = -np.sign(e0) * e if e0 != 0 else a
        m = {
            "IAE": _trapz(a, t),
            "ISE": _trapz(e * e, t),
            "ITAE": _trapz(t * a, t),
            "max_excursion": float(a.max()),
            "final": float(a[-1]),
            "settling_time": settling_time(t, e, bands[dof]),
            "overshoot_percent": float(max(0.0, past.max()) / abs(e0) * 100.0) if e0 != 0 else math.nan,
        }
        if dof == "psi":
            m.update({f"{k}_deg": math.degrees(v) for k, v in m.items()
                      if k in ("max_excursion", "final")})
        metrics[dof] = m
    names = results.dtype.names
    delivered = cols["thrust_delivered"] or (None,) * 3
    commanded = cols["thrust_commanded"] or (None,) * 3
    for ch, d, c in zip(THRUST, delivered, commanded):
        col = d if d in names else c
        if col in names:
            tau = results[col]
            metrics[ch] = {"energy": _trapz(tau * tau, t), "wear": float(np.sum(np.abs(np.diff(tau))))}
    return metrics


def table(metrics):
    """A plain-text summary table of the metrics."""
    lines = [f"{'DOF':<5}{'IAE':>12}{'ISE':>12}{'ITAE':>14}{'max|e|':>10}{'final|e|':>11}"
             f"{'settle[s]':>11}{'overshoot%':>12}"]
    for dof in ("x", "y", "psi"):
        m = metrics[dof]
        lines.append(f"{dof:<5}{m['IAE']:>12.4g}{m['ISE']:>12.4g}{m['ITAE']:>14.5g}"
                     f"{m['max_excursion']:>10.4g}{m['final']:>11.3g}{m['settling_time']:>11.4g}"
                     f"{m['overshoot_percent']:>12.3g}")
    lines.append(f"{'ch':<7}{'energy':>14}{'wear':>14}")
    for ch in THRUST:
        if ch in metrics:
            lines.append(f"{ch:<7}{metrics[ch]['energy']:>14.4g}{metrics[ch]['wear']:>14.4g}")
    lines.append("units: x, y in m (IAE m s, ISE m^2 s, ITAE m s^2); psi in rad; energy int tau^2 dt; "
                 "wear int |dtau/dt| dt")
    return "\n".join(lines)
