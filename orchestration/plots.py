"""Figures like the paper's Figs. 2-13: ship motion, errors, forces and moment; runs overlaid.

``plot_runs`` draws a DP system (its [dp] table names the pose and thrust columns);
``plot_outputs`` draws any system: one panel per output (outputs.png).
"""

import math
from pathlib import Path

import matplotlib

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
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "forces.png"))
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
