"""Figures like the paper's Figs. 2-13: ship motion, errors, forces and moment; runs overlaid."""

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .metrics import errors  # noqa: E402

MOTION = (("vessel.x", "x [m]", 1.0), ("vessel.y", "y [m]", 1.0), ("vessel.psi", "psi [deg]", 180 / math.pi))
FORCES = (("tau_x", "X [N]"), ("tau_y", "Y [N]"), ("tau_n", "N [N m]"))


def _figure(title):
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    fig.suptitle(title)
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def plot_runs(runs, out_dir, title=""):
    """Write motion.png, errors.png, forces.png for ``runs`` = [(label, results, eta_d), ...].

    Returns the list of files written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []

    fig, axes = _figure(f"Ship motion {title}".strip())
    for label, res, eta_d in runs:
        for ax, (col, ylabel, scale), ref in zip(axes, MOTION, eta_d):
            ax.plot(res["time"], res[col] * scale, label=label)
            ax.set_ylabel(ylabel)
    for ax, ref, (_, _, scale) in zip(axes, runs[0][2], MOTION):
        ax.axhline(ref * scale, color="k", lw=0.8, ls=":", label="desired")
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "motion.png"))

    fig, axes = _figure(f"Errors {title}".strip())
    for label, res, eta_d in runs:
        e = errors(res, eta_d)
        for ax, dof, scale, ylabel in zip(axes, ("x", "y", "psi"), (1, 1, 180 / math.pi),
                                          ("e_x [m]", "e_y [m]", "e_psi [deg]")):
            ax.plot(res["time"], e[dof] * scale, label=label)
            ax.set_ylabel(ylabel)
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "errors.png"))

    fig, axes = _figure(f"Forces and moment {title}".strip())
    for label, res, _ in runs:
        names = res.dtype.names
        for ax, (ch, ylabel) in zip(axes, FORCES):
            delivered, commanded = f"vessel.{ch}", f"controller.{ch}"
            line = None
            if delivered in names:
                (line,) = ax.plot(res["time"], res[delivered], label=f"{label} (delivered)")
            if commanded in names:
                ax.plot(res["time"], res[commanded], ls="--", lw=0.8,
                        color=line.get_color() if line else None, label=f"{label} (commanded)")
            ax.set_ylabel(ylabel)
    axes[0].legend(loc="best", fontsize=8)
    files.append(_save(fig, out_dir / "forces.png"))
    return files


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
