"""Figures like the paper's Figs. 2-13 and the DP engineer's views: track, motion, errors, forces; runs overlaid.

``plot_runs`` draws a DP system (its [dp] table names the pose and thrust columns);
``plot_outputs`` draws any system: one panel per output (outputs.png).
"""

import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .metrics import BANDS, columns_of, errors  # noqa: E402

MOTION = (("vessel.x", "north x [m]", 1.0), ("vessel.y", "east y [m]", 1.0),
          ("vessel.psi", "heading psi [deg]", 180 / math.pi))
#: thrust channels: name, label, unit, scale from SI (forces in kN, the moment in MN m: one unit each)
FORCES = (("tau_x", "surge force X", "kN", 1e-3), ("tau_y", "sway force Y", "kN", 1e-3),
          ("tau_n", "yaw moment N", "MN m", 1e-6))
#: the station-keeping criterion drawn on the track (docs/capability.md: within 5 m of the set-point)
CRITERION_RADIUS_M = 5.0


def _figure(title, n=3):
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.5 * n), sharex=True)
    fig.suptitle(title)
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _si(value, unit):
    """A force or moment in readable units for an annotation (``150 MN``, ``785 kN``, ``12 MN m``)."""
    base, _, rest = unit.partition(" ")      # "kN" / "MN" + " m" for a moment
    tail = f" {rest}" if rest else ""
    for scale, prefix in ((1e6, "MN"), (1e3, "kN"), (1.0, "N")):
        if abs(value) >= scale or scale == 1.0:
            return f"{value / scale:.3g} {prefix}{tail}"


def robust_limits(series, spike_ratio=5.0, margin=0.12):
    """(lo, hi) of the y-axis for ``series`` (arrays) that a short spike does not set.

    The samples whose magnitude exceeds ``spike_ratio`` times the 99th percentile of all
    magnitudes (the t = 0 command of a backstepping law: 1.5e8 N, a thousand times its steady
    thrust) are left out; the axis spans the rest plus ``margin``. Returns None for no data.
    """
    series = [np.asarray(v, dtype=float).ravel() for v in series]
    values = np.concatenate([v for v in series if len(v)]) if any(len(v) for v in series) else np.array([])
    values = values[np.isfinite(values)]
    if not len(values):
        return None
    cap = spike_ratio * max(np.percentile(np.abs(values), 99), 1e-12) if np.isfinite(spike_ratio) else np.inf
    kept = values[np.abs(values) <= cap]
    lo, hi = float(kept.min(initial=0.0)), float(kept.max(initial=0.0))
    pad = margin * max(hi - lo, 1e-12)
    return lo - pad, hi + pad


def _mark_outside(ax, drawn, limits, unit, scale):
    """One note for the samples of ``drawn`` = [(t, y, color, kind), ...] (scaled) outside
    ``limits``: the peak of each curve that leaves the axis, e.g. "off the axis: commanded peak
    150 MN at t = 0 s; delivered peak 150 MN at t = 15 s", with an arrow to the first."""
    lo, hi = limits
    notes, target = [], None
    for t, y, color, kind in drawn:
        outside = (y > hi) | (y < lo)
        if not outside.any():
            continue
        i = int(np.argmax(np.abs(np.where(outside, y, 0.0))))
        notes.append(f"{kind} peak {_si(y[i] / scale, unit)} at t = {t[i]:.3g} s")
        if target is None:
            target = (t[i], hi if y[i] > hi else lo, y[i] > hi, color)
    if not notes:
        return
    t_i, edge, top, color = target
    ax.annotate("off the axis: " + "; ".join(notes), xy=(t_i, edge),
                xytext=(0.12, 0.9 if top else 0.1), textcoords="axes fraction",
                va="top" if top else "bottom", fontsize=7.5, color="k",
                bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.7", alpha=0.9),
                arrowprops=dict(arrowstyle="->", color=color, lw=0.8))


def body_errors(res, eta_d, dp=None):
    """Position error in the ship's frame and heading error: (e_surge, e_sway [m], e_psi [rad]).

    ``e_b = R(psi)^T (p - p_d)`` (Fossen 2011, eq. 2.18 with z = 0): e_surge > 0 means the ship is
    ahead of the set-point along its own bow direction, e_sway > 0 to starboard of it.
    """
    e = errors(res, eta_d, dp)
    psi = res[columns_of(dp)["pose"][2]]
    c, s = np.cos(psi), np.sin(psi)
    return c * e["x"] + s * e["y"], -s * e["x"] + c * e["y"], e["psi"]


def _ship(ax, east, north, psi, length, color):
    """A small ship outline (pointed bow) at (east, north), bow along the heading psi [rad]
    (clockwise from north)."""
    # hull in (along, across) units of the length: stern square, bow pointed
    hull = np.array([[0.5, 0.0], [0.25, 0.18], [-0.5, 0.18], [-0.5, -0.18], [0.25, -0.18], [0.5, 0.0]]) * length
    along, across = hull[:, 0], hull[:, 1]
    # body (along = bow, across = starboard) -> (north, east): R(psi)
    n = north + along * math.cos(psi) - across * math.sin(psi)
    e = east + along * math.sin(psi) + across * math.cos(psi)
    ax.fill(e, n, facecolor="none", edgecolor=color, lw=0.9)


def _along_track(east, north, n):
    """Indices of ``n`` points equally spaced in distance along the track (first and last
    included), so that the outlines do not pile up where the ship stands still."""
    d = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(east), np.diff(north)))])
    if d[-1] <= 0:
        return [0]
    return sorted({int(np.searchsorted(d, x)) for x in np.linspace(0, d[-1], n)} | {len(d) - 1})


def plot_track(runs, out_dir, title="", dp=None, outlines=8):
    """track.png: the north-east track of each run (east to the right, north up, equal scale),
    the set-point and the criterion's 5 m circle, the heading as ship outlines at ``outlines``
    moments (not to scale: each is a fifth of the track's extent). Returns the file written."""
    pose = columns_of(dp)["pose"]
    fig, ax = plt.subplots(figsize=(7, 7))
    fig.suptitle(f"Track, north-east {title}".strip())
    eta_d = runs[0][2]
    ax.plot(eta_d[1], eta_d[0], marker="+", color="k", ms=14, mew=1.5, ls="none", label="set-point")
    ax.add_patch(plt.Circle((eta_d[1], eta_d[0]), CRITERION_RADIUS_M, fill=False, color="k", ls="--", lw=0.8,
                            label=f"{CRITERION_RADIUS_M:g} m of the set-point"))
    norths = [eta_d[0] - CRITERION_RADIUS_M, eta_d[0] + CRITERION_RADIUS_M]
    easts = [eta_d[1] - CRITERION_RADIUS_M, eta_d[1] + CRITERION_RADIUS_M]
    for label, res, _ in runs:
        norths += [float(res[pose[0]].min()), float(res[pose[0]].max())]
        easts += [float(res[pose[1]].min()), float(res[pose[1]].max())]
    extent = max(max(norths) - min(norths), max(easts) - min(easts))
    length = extent / 5
    for label, res, _ in runs:
        north, east, psi, t = res[pose[0]], res[pose[1]], res[pose[2]], res["time"]
        (line,) = ax.plot(east, north, lw=1.2, label=label)
        color = line.get_color()
        for i in _along_track(east, north, outlines):
            _ship(ax, float(east[i]), float(north[i]), float(psi[i]), length, color)
        ax.plot(east[0], north[0], "o", color=color, ms=4)
        ax.annotate(f"t = {t[0]:g} s", (east[0], north[0]), textcoords="offset points", xytext=(4, -10),
                    fontsize=7, color=color)
        ax.annotate(f"t = {t[-1]:g} s", (east[-1], north[-1]), textcoords="offset points", xytext=(4, 6),
                    fontsize=7, color=color)
    half = extent / 2 + 0.65 * length        # a square window: equal scale on both axes
    ce, cn = (min(easts) + max(easts)) / 2, (min(norths) + max(norths)) / 2
    ax.set_xlim(ce - half, ce + half)
    ax.set_ylim(cn - half, cn + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, title=f"heading: outlines at {outlines} moments (not to scale)",
                        title_fontsize=7)
    out_dir = Path(out_dir)
    return _save(fig, out_dir / "track.png")


def _env_column(names, delivered, ch):
    """The environmental load of channel ``ch`` on the hull: ``<vessel>.tau_env_<c>`` next to the
    delivered thrust, else any ``*.tau_env_<c>`` column; None without one."""
    if delivered and delivered.rsplit(".", 1)[0] + f".tau_env_{ch[-1]}" in names:
        return delivered.rsplit(".", 1)[0] + f".tau_env_{ch[-1]}"
    return next((n for n in names if n.endswith(f".tau_env_{ch[-1]}")), None)


def plot_runs(runs, out_dir, title="", dp=None):
    """Write track.png, motion.png, errors.png, forces.png (and thrusters.png with thrusters) for
    ``runs`` = [(label, results, eta_d), ...].

    * track.png: north-east track, set-point, 5 m circle, heading outlines (:func:`plot_track`);
    * motion.png: north, east, heading against time (earth-fixed), with the set-point;
    * errors.png: position error in the ship's frame (surge, sway) and heading error
      (:func:`body_errors`), with the settling bands of the metrics (0.5 m, 1 deg);
    * forces.png: thrust delivered and commanded in kN (the moment in MN m), the environmental
      load to balance (-tau_env), and with a thrusters component its pure-axis capability. The
      y-axis comes from :func:`robust_limits`: a t = 0 command spike does not set it, and is marked.

    ``dp``: the [dp] table of the runs' system (pose and thrust columns; default the catalogue's).
    Returns the list of files written.
    """
    cols = columns_of(dp)
    motion = [(c, label, scale) for c, (_, label, scale) in zip(cols["pose"], MOTION)]
    delivered = cols["thrust_delivered"] or (None,) * 3
    commanded = cols["thrust_commanded"] or (None,) * 3
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [plot_track(runs, out_dir, title, dp)]

    fig, axes = _figure(f"Ship motion, earth-fixed {title}".strip())
    for label, res, eta_d in runs:
        for ax, (col, ylabel, scale) in zip(axes, motion):
            ax.plot(res["time"], res[col] * scale, label=label)
            ax.set_ylabel(ylabel)
    for ax, ref, (_, _, scale) in zip(axes, runs[0][2], MOTION):
        ax.axhline(ref * scale, color="k", lw=0.8, ls=":", label="set-point")
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "motion.png"))

    fig, axes = _figure(f"Errors in the ship's frame {title}".strip())
    bands = (BANDS["x"], BANDS["y"], math.degrees(BANDS["psi"]))
    for label, res, eta_d in runs:
        for ax, e, scale in zip(axes, body_errors(res, eta_d, dp), (1.0, 1.0, 180 / math.pi)):
            ax.plot(res["time"], e * scale, label=label)
    for ax, band, unit, ylabel in zip(axes, bands, ("m", "m", "deg"), ("surge error (ahead) [m]",
                                                                   "sway error (starboard) [m]", "heading error [deg]")):
        ax.axhspan(-band, band, color="g", alpha=0.12, lw=0, label=f"settled band +-{band:g} {unit}")
        ax.set_ylabel(ylabel)
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "errors.png"))

    t_all = np.concatenate([res["time"] for _, res, _ in runs])
    t0, t1 = float(t_all.min()), float(t_all.max())
    t_zoom = t0 + (t1 - t0) / 3
    fig, grid = plt.subplots(3, 2, figsize=(13, 7.5), sharex="col", gridspec_kw={"width_ratios": (3, 2)})
    fig.suptitle(f"Forces and moment {title}".strip())
    grid[0, 0].set_title("whole run (a short spike is left off the axis and marked)", fontsize=9)
    grid[0, 1].set_title(f"from t = {t_zoom:g} s: the thrust against the load", fontsize=9)
    for row, (ch, name, unit, scale), d_col, c_col in zip(grid, FORCES, delivered, commanded):
        drawn = []
        for label, res, _ in runs:
            names, t = res.dtype.names, res["time"]
            curves = []
            if d_col in names:
                curves.append((res[d_col] * scale, dict(lw=1.1), f"{label}: delivered", "delivered"))
            if c_col in names:
                curves.append((res[c_col] * scale, dict(ls="--", lw=0.8), f"{label}: commanded", "commanded"))
            env = _env_column(names, d_col, ch)
            color = None
            for y, style, text, kind in curves:
                for ax in row:
                    (line,) = ax.plot(t, y, color=color, label=text, **style)
                color = line.get_color()
                drawn.append((t, y, color, f"{label} {kind}" if len(runs) > 1 else kind))
            if env is not None:
                y = -res[env] * scale
                for ax in row:
                    ax.plot(t, y, color="0.45", lw=0.9, ls="-.",
                            label="-environmental load (the FMU's)" if label == runs[0][0] else None)
                drawn.append((t, y, "0.45", "load"))
        cap = _capability(runs, ch)
        for ax in row:
            if cap is not None:
                ax.axhline(cap * scale, color="r", lw=0.8, ls=":", label="thrusters' capability (pure axis)")
                ax.axhline(-cap * scale, color="r", lw=0.8, ls=":")
            ax.grid(True, alpha=0.3)
        extra = [np.array([1.1 * cap * scale, -1.1 * cap * scale])] if cap is not None else []
        limits = robust_limits([y for _, y, _, _ in drawn] + extra)
        if limits is not None:
            row[0].set_ylim(*limits)
            _mark_outside(row[0], drawn, limits, unit, scale)
        late = robust_limits([y[t >= t_zoom] for t, y, _, _ in drawn], spike_ratio=np.inf)   # capability off-axis here
        if late is not None:
            row[1].set_ylim(*late)
        row[1].set_xlim(t_zoom, t1)
        row[0].set_ylabel(f"{name} [{unit}]")
    grid[0, 1].legend(loc="upper right", fontsize=7)
    for ax in grid[-1]:
        ax.set_xlabel("time [s]")
    files.append(_save(fig, out_dir / "forces.png"))
    files += plot_thrusters(runs, out_dir)
    return files


def _capability(runs, ch, prefix="thrusters"):
    """The thrusters' pure-axis capacity tau_max of channel ``ch`` [N or N m] in the first run
    that has one, else None."""
    for _, res, _ in runs:
        col = f"{prefix}.tau_max_{ch[-1]}"
        if col in res.dtype.names and res[col][0] > 0:
            return float(res[col][0])
    return None


# ---- thrusters (issue 12): only for results with a thrusters component -------------------------------
def plot_thrusters(runs, out_dir, prefix="thrusters"):
    """thrusters.png (one run) or thrusters_<label>.png (each run with thrusters): per-thruster
    thrust and azimuth over time, total brake power. Returns the files written."""
    from .metrics import thruster_columns

    with_thrusters = [(label, res) for label, res, _ in runs if f"{prefix}.power" in res.dtype.names]
    files = []
    for label, res in with_thrusters:
        thrust, azimuth, _ = thruster_columns(res.dtype.names, prefix)
        fig, axes = _figure(f"Thrusters ({label})")
        t = res["time"]
        for i, (ct, ca) in enumerate(zip(thrust, azimuth), start=1):
            axes[0].plot(t, res[ct] / 1e3, lw=0.8, label=f"T{i}")
            axes[1].plot(t, np.degrees(np.unwrap(res[ca])), lw=0.8, label=f"T{i}")
        axes[0].set_ylabel("thrust [kN]")
        axes[1].set_ylabel("azimuth, unwrapped [deg]")
        axes[2].plot(t, res[f"{prefix}.power"] / 1e6, color="k", lw=0.9)
        axes[2].set_ylabel("total power [MW]")
        if f"{prefix}.saturated" in res.dtype.names:
            ax = axes[2].twinx()
            ax.fill_between(t, 0, res[f"{prefix}.saturated"], color="r", alpha=0.15, step="post")
            ax.set_ylim(0, 1.05)
            ax.set_ylabel("saturated", color="r")
        axes[0].legend(loc="best", fontsize=7, ncol=3)
        name = "thrusters.png" if len(with_thrusters) == 1 else f"thrusters_{label}.png"
        files.append(_save(fig, out_dir / name))
    return files


def plot_outputs(results, out_dir, columns, title="", name="outputs.png"):
    """One panel per column of ``columns`` against time (any system; outputs.png).

    Real columns are lines; Integer, Enumeration and Boolean columns are steps (held over the
    communication step, as the master holds them); String columns are steps over the index of
    each distinct text, labelled with the texts (up to 8). Returns the file written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    columns = [c for c in columns if c in results.dtype.names and c != "time"]
    n = max(1, len(columns))
    ncol = 1 if n <= 6 else 2
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(8 * ncol / 1.3, 1.6 * nrow + 1.2), sharex=True, squeeze=False)
    fig.suptitle(f"Outputs {title}".strip())
    t = results["time"]
    flat = axes.ravel()
    for ax, col in zip(flat, columns):
        y = results[col]
        if y.dtype == object:             # String: index of each distinct text
            texts = list(dict.fromkeys(y.tolist()))
            code = {s: i for i, s in enumerate(texts)}
            ax.step(t, [code[v] for v in y], where="post")
            if len(texts) <= 8:
                ax.set_yticks(range(len(texts)), [repr(s) for s in texts], fontsize=7)
            else:
                col = f"{col}\n(text no.)"
        elif y.dtype.kind in "iub":
            ax.step(t, y.astype(float), where="post")
        else:
            ax.plot(t, y)
        ax.set_ylabel(col, fontsize=8)
        ax.grid(True, alpha=0.3)
    for ax in flat[len(columns):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    return _save(fig, out_dir / name)


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
