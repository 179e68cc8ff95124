"""Figures like the paper's Figs. 2-13: ship motion, errors, forces and moment; runs overlaid.

``plot_runs`` draws a DP system (its [dp] table names the pose and thrust columns);
``plot_outputs`` draws any system: one panel per output (outputs.png).
"""

import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .metrics import columns_of, errors  # noqa: E402

MOTION = (("vessel.x", "x [m]", 1.0), ("vessel.y", "y [m]", 1.0), ("vessel.psi", "psi [deg]", 180 / math.pi))
FORCES = (("tau_x", "X [N]"), ("tau_y", "Y [N]"), ("tau_n", "N [N m]"))


def _figure(title):
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    fig.suptitle(title)
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def plot_runs(runs, out_dir, title="", dp=None):
    """Write motion.png, errors.png, forces.png for ``runs`` = [(label, results, eta_d), ...].

    ``dp``: the [dp] table of the runs' system (pose and thrust columns; default the catalogue's).
    Returns the list of files written.
    """
    cols = columns_of(dp)
    motion = [(c, label, scale) for c, (_, label, scale) in zip(cols["pose"], MOTION)]
    delivered = cols["thrust_delivered"] or (None,) * 3
    commanded = cols["thrust_commanded"] or (None,) * 3
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []

    fig, axes = _figure(f"Ship motion {title}".strip())
    for label, res, eta_d in runs:
        for ax, (col, ylabel, scale), ref in zip(axes, motion, eta_d):
            ax.plot(res["time"], res[col] * scale, label=label)
            ax.set_ylabel(ylabel)
    for ax, ref, (_, _, scale) in zip(axes, runs[0][2], MOTION):
        ax.axhline(ref * scale, color="k", lw=0.8, ls=":", label="desired")
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "motion.png"))

    fig, axes = _figure(f"Errors {title}".strip())
    for label, res, eta_d in runs:
        e = errors(res, eta_d, dp)
        for ax, dof, scale, ylabel in zip(axes, ("x", "y", "psi"), (1, 1, 180 / math.pi),
                                          ("e_x [m]", "e_y [m]", "e_psi [deg]")):
            ax.plot(res["time"], e[dof] * scale, label=label)
            ax.set_ylabel(ylabel)
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "errors.png"))

    fig, axes = _figure(f"Forces and moment {title}".strip())
    for label, res, _ in runs:
        names = res.dtype.names
        for ax, (ch, ylabel), d_col, c_col in zip(axes, FORCES, delivered, commanded):
            line = None
            if d_col in names:
                (line,) = ax.plot(res["time"], res[d_col], label=f"{label} (delivered)")
            if c_col in names:
                ax.plot(res["time"], res[c_col], ls="--", lw=0.8,
                        color=line.get_color() if line else None, label=f"{label} (commanded)")
            ax.set_ylabel(ylabel)
            _limit_lines(ax, res, ch)
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "forces.png"))
    files += plot_thrusters(runs, out_dir)
    return files


# ---- thrusters (issue 12): only for results with a thrusters component -------------------------------
def _limit_lines(ax, res, ch, prefix="thrusters"):
    """The layout's pure-axis capacity +-tau_max of channel ``ch`` as lines (if the run has one)."""
    col = f"{prefix}.tau_max_{ch[-1]}"
    if col in res.dtype.names and res[col][0] > 0:
        cap = float(res[col][0])
        ax.axhline(cap, color="r", lw=0.8, ls=":", label="capacity (pure axis)")
        ax.axhline(-cap, color="r", lw=0.8, ls=":")
        lo, hi = ax.get_ylim()
        ax.set_ylim(min(lo, -1.2 * cap), max(hi, 1.2 * cap))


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
