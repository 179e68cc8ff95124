"""Performance metrics of a DP run, computed from the results array (pure numpy).

Per DOF of e = eta - eta_d (x, y in m; psi in rad, reported also in deg):

* IAE = int |e| dt, ISE = int e^2 dt, ITAE = int t |e| dt (trapezoidal rule on the grid)
* max_excursion = max |e|; final = |e| at the end
* settling_time = first time after which |e| stays inside the band (0.5 m, 1 deg by default)
* overshoot = largest excursion past the set-point, opposite to the initial error, in % of |e0|
* with a thrusters component (``thruster_metrics``): brake energy [J], mean and peak power, time
  spent saturated, largest thrust per thruster, azimuth travel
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
    metrics.update(thruster_metrics(results))
    return metrics


#: units of the table's rows: psi in deg as in the figures (metrics.json keeps SI: rad)
TABLE_UNITS = {"x": ("m", 1.0), "y": ("m", 1.0), "psi": ("deg", 180 / math.pi)}
#: thrust channels in the table: unit and scale of tau (energy int tau^2 dt, wear int |dtau/dt| dt)
CHANNEL_UNITS = {"tau_x": ("MN", 1e-6), "tau_y": ("MN", 1e-6), "tau_n": ("MN m", 1e-6)}


def _num(value, fmt, width, missing="-"):
    """``value`` formatted, or ``missing`` (right-aligned) for nan / None."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return f"{missing:>{width}}"
    return f"{value:>{width}{fmt}}"


def table(metrics):
    """A plain-text summary table of the metrics, one unit per quantity (x, y in m; psi in deg,
    as in the figures; a settling time that never came is "not settled")."""
    lines = [f"{'DOF':<5}{'unit':>5}{'IAE':>11}{'ISE':>11}{'ITAE':>12}{'max|e|':>9}{'final|e|':>10}"
             f"{'settle [s]':>13}{'overshoot %':>12}"]
    for dof in ("x", "y", "psi"):
        m = metrics[dof]
        unit, k = TABLE_UNITS[dof]
        lines.append(f"{dof:<5}{unit:>5}{m['IAE'] * k:>11.4g}{m['ISE'] * k * k:>11.4g}{m['ITAE'] * k:>12.5g}"
                     f"{m['max_excursion'] * k:>9.4g}{m['final'] * k:>10.3g}"
                     f"{_num(m['settling_time'], '.4g', 13, 'not settled')}"
                     f"{_num(m['overshoot_percent'], '.3g', 12)}")
    lines.append(f"{'ch':<7}{'energy':>22}{'wear':>16}")
    for ch in THRUST:
        if ch in metrics:
            unit, k = CHANNEL_UNITS[ch]
            energy = f"{metrics[ch]['energy'] * k * k:.4g} {unit}^2 s"
            wear = f"{metrics[ch]['wear'] * k:.4g} {unit}"
            lines.append(f"{ch:<7}{energy:>22}{wear:>16}")
    lines += thruster_table(metrics)
    lines.append("IAE [unit s], ISE [unit^2 s], ITAE [unit s^2], max|e| and final|e| [unit]; "
                 "energy = int tau^2 dt, wear = int |dtau/dt| dt (total variation of tau); "
                 "metrics.json: SI (psi in rad, N, N m)")
    return "\n".join(lines)


# ---- thrusters (issue 12): only for results with a thrusters component -------------------------------
def thruster_columns(names, prefix="thrusters"):
    """(thrust, azimuth, power) column lists of the thrusters component in ``names`` (empty if none)."""
    def cols(kind):
        out, i = [], 1
        while f"{prefix}.{kind}_{i}" in names:
            out.append(f"{prefix}.{kind}_{i}")
            i += 1
        return out
    return cols("thrust"), cols("azimuth"), cols("power")


def thruster_metrics(results, prefix="thrusters"):
    """{"thrusters": {...}} for results with a thrusters component (dpcosim.thrusters), else {}.

    * ``energy_J``: int P dt of the total brake power [J] (trapezoidal rule);
    * ``mean_power_W``, ``peak_power_W``;
    * ``time_saturated_s``: time during which the command was at or beyond the layout's capability
      (the FMU's ``saturated`` = 1, held over the step to the next point: infeasible, or a thruster
      set to >= 99.9 % of its maximum thrust), ``saturated_fraction`` of the run;
    * ``max_thrust_N``: per thruster, the largest |T_i| [N];
    * ``azimuth_travel_rad``: total azimuth turning of all thrusters (a wear proxy) [rad].
    """
    names = results.dtype.names
    if f"{prefix}.power" not in names:
        return {}
    t = results["time"]
    thrust, azimuth, _ = thruster_columns(names, prefix)
    power = results[f"{prefix}.power"]
    h = np.diff(t)
    sat = results[f"{prefix}.saturated"] if f"{prefix}.saturated" in names else np.zeros(len(t))
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    time_sat = float(np.sum(sat[:-1] * h))
    turn = sum(float(np.sum(np.abs(np.mod(np.diff(results[c]) + math.pi, 2 * math.pi) - math.pi)))
               for c in azimuth)
    return {"thrusters": {
        "energy_J": _trapz(power, t),
        "mean_power_W": _trapz(power, t) / duration if duration else float(power[0]),
        "peak_power_W": float(power.max()),
        "time_saturated_s": time_sat,
        "saturated_fraction": time_sat / duration if duration else float(sat[0]),
        "max_thrust_N": [float(np.abs(results[c]).max()) for c in thrust],
        "azimuth_travel_rad": turn,
    }}


def thruster_table(metrics):
    """Lines of :func:`table` for the thrusters (none without them)."""
    m = metrics.get("thrusters")
    if not m:
        return []
    return [f"thrusters: energy {m['energy_J'] / 3.6e9:.4g} MWh ({m['energy_J']:.4g} J), mean power {m['mean_power_W'] / 1e6:.3g} MW, peak "
            f"{m['peak_power_W'] / 1e6:.3g} MW, saturated {m['time_saturated_s']:.1f} s "
            f"({100 * m['saturated_fraction']:.1f} %), azimuth travel {m['azimuth_travel_rad']:.3g} rad"]
