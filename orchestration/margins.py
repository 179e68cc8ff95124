"""Delay margins and rightmost roots of the paper's designs: ``python orchestration/margins.py``.

Prints (markdown, for docs/reproduction.md) the per-channel and common-scaling delay margins of the
plain backstepping law (BCFAA with theta = 0) and the PID of eq. 43 and eq. 42, linearised about
psi = 0, next to SPEC section 5's figures; the rightmost closed-loop roots at T = [15, 10, 12] s; and,
with ``--confirm``, the growth rates of the uncompensated loops measured in the nonlinear pure-model
simulation. ``--ablation`` adds the adaptive-vs-frozen BCFAA table (about a minute), ``--prediction``
the error of the predictor's future-command approximation along a compensated run, ``--compensated`` the
stable ranges of the compensated designs (predictor + nominal model + true plant: the true delay
as a factor c of the assumed T, per channel and common, and the measurement latency) on the
nominal vessel and the mismatched ones (several minutes), ``--json FILE`` writes everything as JSON. Definitions: dpcosim/delay_analysis.py.

The report calls :func:`margins_markdown` (and :func:`ablation_markdown`) directly.
"""

import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import orchestration  # noqa: E402,F401  (before numpy: single-threaded BLAS, orchestration/__init__.py)
import numpy as np  # noqa: E402

from dpcosim import closed_loop as cl                      # noqa: E402
from dpcosim import delay_analysis as da                   # noqa: E402

T_PAPER = da.DELAY_PAPER
#: SPEC section 5: "delay margins about 1.3 s" (backstepping, surge and sway), "about 7 s" (PID eq. 43, surge)
SPEC_FIGURES = {("backstepping", "surge"): "~1.3", ("backstepping", "sway"): "~1.3",
                ("pid_eq43", "surge"): "~7"}


def _fmt(x, nd=3):
    return "inf" if not math.isfinite(x) else f"{x:.{nd}f}"


def _root(s):
    return f"{s.real:+.4g} {'+' if s.imag >= 0 else '-'} {abs(s.imag):.4g}j"


def compute(h=0.1, confirm=False):
    """Margins table (dpcosim.delay_analysis.margins_table) plus, optionally, simulated growth rates."""
    table = da.margins_table(h=h)
    if confirm:
        for row, ctrl in zip(table, (cl.BCFAAController(cl.bcfaa.BCFAAParams(gamma=np.zeros(3))),
                                     cl.PIDController.paper("delay"), cl.PIDController.paper("nodelay"))):
            for sname, dofs in da.SUBSYSTEMS.items():
                sub = row["subsystems"][sname]
                rate = sub["roots_sampled"][0].real
                if sname == "surge":
                    eta0, col = [1e-6, 0.0, 0.0], 0
                else:
                    eta0, col = [0.0, 1e-10, 1e-12], 1
                # a window of ~8 e-folds after the faster modes have died out, amplitude still small
                t0 = 3.0 / max(rate, 1e-3)
                t1 = t0 + 8.0 / max(rate, 1e-3)
                run = cl.simulate(ctrl, "none", T_PAPER, stop_time=t1, eta0=eta0, h=h, diverge_limit=1e30)
                try:
                    sub["growth_simulated"] = da.growth_rate(run["t"], run["x"][:, col], t0, t1)
                except ValueError:
                    sub["growth_simulated"] = float("nan")
                sub["growth_window"] = (t0, t1)
    return table


def margins_markdown(table, h=0.1):
    """Markdown text of the margins, the roots and (if computed) the simulated growth rates."""
    out = []
    out.append(f"Delay margins (linearised about psi = 0; 'alone' = that channel delayed, the others not; "
               f"sampled = the co-simulation's ZOH loop at h = {h} s):\n")
    out.append("| design | DOF | margin alone, continuous [s] | crossover [rad/s] | margin alone, sampled [s] "
               "| SPEC 5 [s] | paper delay T [s] |")
    out.append("|---|---|---|---|---|---|---|")
    for row in table:
        for i, ch in enumerate(row["channels"]):
            spec = SPEC_FIGURES.get((row["design"], ch["dof"]), "")
            out.append(f"| {row['design']} | {ch['dof']} | {_fmt(ch['margin_continuous'])} | {_fmt(ch['w_c'], 4)} "
                       f"| {_fmt(ch['margin_sampled'])} | {spec} | {T_PAPER[i]:g} |")
    out.append("\nCommon-scaling margin c*: the loop is stable for the delays c [15, 10, 12] s, 0 <= c < c*; "
               "unstable first at c* T:\n")
    out.append("| design | subsystem | c* continuous | delays at c* [s] | c* sampled | crossing w [rad/s] |")
    out.append("|---|---|---|---|---|---|")
    for row in table:
        for sname, dofs in da.SUBSYSTEMS.items():
            sub = row["subsystems"][sname]
            delays = ", ".join(f"{sub['common_continuous'] * T_PAPER[d]:.3f}" for d in dofs)
            out.append(f"| {row['design']} | {sname} | {_fmt(sub['common_continuous'], 4)} | {delays} "
                       f"| {_fmt(sub['common_sampled'], 4)} | {_fmt(sub['w_common'], 4)} |")
    out.append("\nRightmost closed-loop roots at T = [15, 10, 12] s (upper half plane; s = log(lambda)/h of the "
               "sampled loop, and the continuous quasi-polynomial's root by Newton):\n")
    has_sim = any("growth_simulated" in row["subsystems"]["surge"] for row in table)
    head = "| design | subsystem | sampled [1/s] | continuous [1/s] | no delay, rightmost [1/s] |"
    if has_sim:
        head += " growth in simulation [1/s] |"
    out.append(head)
    out.append("|---|---|---|---|---|" + ("---|" if has_sim else ""))
    for row in table:
        for sname in da.SUBSYSTEMS:
            sub = row["subsystems"][sname]
            rs = "<br>".join(_root(s) for s in sub["roots_sampled"][:2])
            rc = "<br>".join(_root(s) for s in sub["roots_continuous"][:2])
            # (the PID's real roots near -1e-5 1/s are its integral modes: KI is tiny)
            r0 = _root(sub["roots_nodelay"][0])
            line = f"| {row['design']} | {sname} | {rs} | {rc} | {r0} |"
            if has_sim:
                line += f" {sub['growth_simulated']:+.4f} |"
            out.append(line)
    return "\n".join(out)


#: true vessels of the compensated analysis: (mass scale, linear damping scale) of the nominal model;
#: the mismatch of systems/base/mismatch.toml and the two corners of the stronger one (mass +-20 %,
#: damping -+30 %). Quadratic damping and the constant load of mismatch.toml have no linear part at rest.
VESSELS = {"nominal": (1.0, 1.0), "mismatch.toml": (1.1, 0.8), "mass x1.2, damping x0.7": (1.2, 0.7),
           "mass x0.8, damping x1.3": (0.8, 1.3)}


def compensated_compute(h=0.1, vessels=None, designs=None):
    """Stable ranges (delay_analysis.compensated_ranges) of every compensated design on every vessel."""
    rows = []
    for des in designs or da.compensated_designs():
        for vname, (ms, ds) in (vessels or VESSELS).items():
            r = da.compensated_ranges(des, M_true=ms * des.law.M, D_true=ds * des.law.D, h=h)
            rows.append({"design": des.name, "vessel": vname, **r})
    return rows


def _rng(iv, lo=0.5, hi=1.5):
    if iv is None:
        return "unstable at c = 1"
    a = f"< {lo:g}" if iv[0] is None else f"{iv[0]:.3f}"
    b = f"> {hi:g}" if iv[1] is None else f"{iv[1]:.3f}"
    return f"{a} ... {b}"


def compensated_markdown(rows, h=0.1):
    out = [f"Compensated loops, linearised (predictor with its nominal model and observer, law with theta = 0, "
           f"true vessel, true delay c T, measurement latency L; sampled at h = {h} s, "
           "dpcosim.delay_analysis.compensated_ranges). Stable range of c around 1 (the loop is unstable just "
           "outside each end; scanned over 0.5 ... 1.5 in steps of 0.1, then bisected), and the largest "
           "stable latency at c = 1 (scanned up to 1 s). The PID's spectral radius prints as 1.000000: its "
           "integral modes sit at 1 - 5e-10 (KI is tiny); unstable means above 1 + 1e-9.\n",
           "| design | vessel | spectral radius at c = 1 | c, surge alone | c, sway alone | c, yaw alone "
           "| c, all channels | latency L [s] |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ch = r["channels"]
        stable = r["nominal_radius"] <= da.UNSTABLE
        lat = "-" if not stable else (">= 1" if r["latency"] is None else f"{r['latency']:.1f}")
        cells = [_rng(ch.get(d) if stable else None) for d in da.DOF_NAMES]
        out.append(f"| {r['design']} | {r['vessel']} | {r['nominal_radius']:.6f} | " + " | ".join(cells)
                   + f" | {_rng(r['common'] if stable else None)} | {lat} |")
    return "\n".join(out)


def ablation_markdown(rows):
    out = ["| vessel | theta | IAE x [m s] | IAE y [m s] | IAE psi [deg s] | final x [m] | final y [m] "
           "| final psi [deg] |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        th = "adaptive (Gamma = " + ", ".join(f"{g:.0e}" for g in r["gamma"]) + ")" if r["adaptive"] else "frozen at 0"
        i, f = r["iae"], r["final"]
        out.append(f"| {r['vessel']} | {th} | {i[0]:.2f} | {i[1]:.2f} | {math.degrees(i[2]):.2f} | {f[0]:+.4f} "
                   f"| {f[1]:+.4f} | {math.degrees(f[2]):+.4f} |")
    return "\n".join(out)


def prediction_markdown(h=0.1, stop_time=300.0):
    """Error of the predictor's future-command approximations along compensated runs (nominal
    vessel, calm): the predictions each run used against the states it reached."""
    out = ["| controller | future commands | max error x at +15 s [m] | y at +10 s [m] | psi at +12 s [deg] "
           "| same, t >= 30 s: x [m] | psi [deg] | IAE x, y [m s], psi [deg s] |",
           "|---|---|---|---|---|---|---|---|"]
    for ctrl in (cl.BCFAAController(), cl.PIDController.paper("delay")):
        for future in ("hold", "law"):
            run = cl.simulate(ctrl, "none", T_PAPER, compensate=True, stop_time=stop_time, h=h,
                              predictor_options=dict(future=future))
            e, _ = cl.prediction_error(run)
            e30, _ = cl.prediction_error(run, t_from=30.0)
            i = cl.iae(run)
            out.append(f"| {ctrl.name} | {future} | {e[0]:.2e} | {e[1]:.2e} | {math.degrees(e[2]):.2e} "
                       f"| {e30[0]:.2e} | {math.degrees(e30[2]):.2e} | {i[0]:.2f}, {i[1]:.2f}, "
                       f"{math.degrees(i[2]):.2f} |")
    return "\n".join(out)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, complex):
        return {"re": obj.real, "im": obj.imag}
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    return obj


def main(argv=None):
    from orchestration import cli
    ap = cli.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, default=0.1, help="communication step of the sampled analysis [s]")
    ap.add_argument("--confirm", action="store_true", help="measure the growth rates in simulation")
    ap.add_argument("--ablation", action="store_true", help="adaptive vs frozen BCFAA (about a minute)")
    ap.add_argument("--prediction", action="store_true", help="error of the future-command approximation")
    ap.add_argument("--compensated", action="store_true",
                    help="stable ranges of the compensated designs (true delay c T, latency; several minutes)")
    ap.add_argument("--json", type=Path, help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)
    table = compute(args.h, args.confirm)
    print(margins_markdown(table, args.h))
    result = {"margins": table}
    if args.compensated:
        rows = compensated_compute(args.h)
        print("\n" + compensated_markdown(rows, args.h))
        result["compensated"] = rows
    if args.prediction:
        print("\nPredictor: error of the future-command approximation over the unknown part of the horizon "
              "(compensated runs, nominal vessel, calm, 300 s):\n")
        print(prediction_markdown(args.h))
    if args.ablation:
        rows = cl.ablation()
        print("\nAblation: BCFAA adaptive vs theta frozen at 0, T = [15, 10, 12] s compensated, SVD with "
              "feedforward, 600 s; mismatch = closed_loop.MISMATCH_DEMO:\n")
        print(ablation_markdown(rows))
        rows0 = cl.ablation(delays=(0.0, 0.0, 0.0), compensate=False)
        print("\nThe same without delay (no compensation):\n")
        print(ablation_markdown(rows0))
        result["ablation"] = rows
        result["ablation_nodelay"] = rows0
    if args.json:
        args.json.write_text(json.dumps(_jsonable(result), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
