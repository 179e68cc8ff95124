"""Evidence for docs/observer.md (issue 23): the honest systems in a 3 h irregular BF 6 sea.

    python docs/observer_checks.py [--runs DIR] [--hours 3] [--only NAME ...]

Runs (or reuses, when DIR/<run>/results.csv is complete) and prints:

1. observer against the truth (bcfaa_sea, pid_sea, --hours long, with a 60 s position dropout at
   40 min): LF error std of x, y [m] and psi [deg] after the 20 min build-up, the dropout and the 5 min
   after it left out;
2. the load estimate: observer.tau_env_hat (bias + wind feedforward) against the mean load the
   vessel really receives (environment.tau_env + the plant's unmodelled constant load, the vessel's
   bias_* of systems/base/mismatch.toml), per axis, mean over t >= 20 min;
3. wave filtering: the commanded thrust's power in the 4-15 s band, the controller fed the observer
   against the same controller fed the raw measured pose (same seed, same sea), over 600-1200 s;
4. station keeping over 3 h after the build-up: max |position| [m], max |heading error| [deg],
   share of time at the thrusters' capability, mean power, wear;
5. the 60 s position dropout at t = 40 min: excursion, and the observer's recovery time;
6. the same controllers with the oracle (true state, true load; the paper's set-up) in the same sea,
   20-40 min;
7. one load estimate: the PID with the observer's bias (the default) against the predictor's own load
   observer with the wind feedforward only (20-40 min).

Figures: docs/figures/observer/*.png. Needs matplotlib (the test extra).
"""

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from orchestration import results as results_mod  # noqa: E402
from orchestration import system as system_mod  # noqa: E402
from orchestration.run import run_system  # noqa: E402

FIG = ROOT / "docs" / "figures" / "observer"
SYSTEMS = ROOT / "systems"
BUILDUP = 1200.0          # s: the first 20 min (start from eta0 of the paper, build-up) are not assessed
DROP_AT, DROP_LEN = 2400.0, 60.0   # s: the 60 s position dropout inside the main run
EXCLUDE = 300.0           # s after the dropout's end left out of the steady statistics
RAW_STOP = 1200.0         # s: the raw-pose runs (wave filtering compared over 600-1200 s)
AXES = ("x", "y", "n")


def variant(out, name, base, body):
    """A system file in ``out`` extending catalogue system ``base`` (absolute path) with ``body``."""
    path = out / f"{name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'extends = ["{(SYSTEMS / base).with_suffix(".toml")}"]\ndescription = "{name}"\n{body}')
    return path


RAW = """
[connections.measurement]   # raw measured pose (no wave filter); velocities still the observer's
from = ["sensors.x_meas", "sensors.y_meas", "sensors.psi_meas", "observer.u_hat", "observer.v_hat", "observer.r_hat"]
to = ["controller.x", "controller.y", "controller.psi", "controller.u", "controller.v", "controller.r"]
"""

# oracle information for both controllers alike: the true state and the true load as feedforward
# (as BCFAA reads it in today's systems; today's PID has no feedforward at all)
ORACLE = """
[connections.measurement]
from = ["vessel.x", "vessel.y", "vessel.psi", "vessel.u", "vessel.v", "vessel.r"]
to = ["controller.x", "controller.y", "controller.psi", "controller.u", "controller.v", "controller.r"]
[connections.feedforward]
from = ["environment.tau_env_x", "environment.tau_env_y", "environment.tau_env_n"]
to = ["controller.tau_env_x", "controller.tau_env_y", "controller.tau_env_n"]
[components.controller.start]
observer = 1
pred_use_load = 0
[notes]
information = "true state (paper's set-up), in the honest system's sea"
"""

OWN_LOAD = """
[connections.feedforward]   # wind feedforward only; the predictor's own load observer (T_w = 100 s)
from = ["observer.tau_ff_x", "observer.tau_ff_y", "observer.tau_ff_n"]
to = ["controller.tau_env_x", "controller.tau_env_y", "controller.tau_env_n"]
[components.controller.start]
observer = 1
pred_use_load = 0
"""


NO_RUN = False      # --no-run: use what DIR holds, a partial results.csv up to its last full row


def read_partial(csv):
    """A results.csv that may still be written: every complete row."""
    lines = Path(csv).read_text().splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    tmp = Path(csv).with_name("complete_rows.csv")
    tmp.write_text("".join(lines[:-1] if len(lines) > 2 else lines))
    return results_mod.read_csv(tmp)


def run(runs, name, system, stop, start=None):
    """Results of a run (structured array), reused when DIR/name/results.csv reaches ``stop``."""
    out = runs / name
    csv = out / "results.csv"
    if NO_RUN:
        if not csv.exists():
            print(f"  (--no-run: {csv} does not exist: skipped)")
            return None
        d = read_partial(csv)
        if d["time"][-1] < stop - 0.25:
            print(f"  (--no-run: {name} reaches only {d['time'][-1]:.0f} s of {stop:.0f} s)")
        return d
    if csv.exists():
        try:
            d = results_mod.read_csv(csv)
            if d["time"][-1] >= stop - 0.05:
                return d
        except Exception:   # an unfinished or unreadable file: run again
            pass
    print(f"  running {name} ({stop:.0f} s) ...", flush=True)
    r = run_system(system, out=out, stop_time=stop, start=start, plot=False, keep=False)
    return results_mod.read_csv(out / "results.csv")


def band_power(t, x, lo_period=4.0, hi_period=15.0, seg=1024):
    """Power of x in the band of periods [lo, hi] s (Welch, Hann windows of ``seg`` samples, 50 %
    overlap; sum of PSD x df over the band)."""
    h = t[1] - t[0]
    x = np.asarray(x, float) - np.mean(x)
    w = np.hanning(seg)
    step = seg // 2
    P = None
    n = 0
    for i in range(0, len(x) - seg + 1, step):
        X = np.fft.rfft(w * x[i:i + seg])
        p = np.abs(X) ** 2 / (np.sum(w ** 2) / h)
        P = p if P is None else P + p
        n += 1
    P = P / n
    f = np.fft.rfftfreq(seg, h)
    band = (f >= 1.0 / hi_period) & (f <= 1.0 / lo_period)
    return float(np.sum(P[band]) * (f[1] - f[0])), f, P


def window(d, t0, t1=None):
    t = d["time"]
    return (t >= t0 - 1e-9) & (t <= (t[-1] if t1 is None else t1) + 1e-9)


def observer_errors(d, m):
    ex = d["observer.x_hat"][m] - d["vessel.x"][m]
    ey = d["observer.y_hat"][m] - d["vessel.y"][m]
    ep = np.degrees(np.angle(np.exp(1j * (d["observer.psi_hat"][m] - d["vessel.psi"][m]))))
    return ex, ey, ep


def mean_load(d, m, system):
    """Mean body-frame load the vessel receives: environment + the plant's constant unmodelled load."""
    vs = system.components["vessel"].start
    bias = np.array([vs.get("bias_x", 0.0), vs.get("bias_y", 0.0), vs.get("bias_n", 0.0)])
    true = np.array([d[f"environment.tau_env_{a}"][m].mean() for a in AXES]) + bias
    est = np.array([d[f"observer.tau_env_hat_{a}"][m].mean() for a in AXES])
    return true, est


def keeping(d, m):
    pos = np.hypot(d["vessel.x"][m], d["vessel.y"][m])
    psi = np.degrees(np.abs(d["vessel.psi"][m]))
    sat = float(np.mean(d["thrusters.saturated"][m] > 0.5))
    power = float(np.mean(d["thrusters.power"][m]))
    h = d["time"][1] - d["time"][0]
    wear = [float(np.sum(np.abs(np.diff(d[f"thrusters.tau_{a}"][m])))) for a in AXES]
    return dict(pos_max=float(pos.max()), pos_std=float(np.std(pos)), psi_max=float(psi.max()), sat=sat,
                power_MW=power / 1e6, wear=wear, pos_p95=float(np.percentile(pos, 95)))


def fmt3(v, f="{:.3g}"):
    return "[" + ", ".join(f.format(x) for x in v) + "]"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=ROOT / "results" / "observer_checks")
    ap.add_argument("--hours", type=float, default=3.0)
    ap.add_argument("--only", nargs="*", default=None, help="subset of: main raw dropout oracle load")
    ap.add_argument("--no-run", action="store_true", help="run nothing: use the (possibly partial) runs in DIR")
    ap.add_argument("--main", action="append", default=[], metavar="CTRL=DIR",
                    help="the main run of CTRL (bcfaa, pid) from DIR/results.csv instead of DIR/<ctrl>_sea_<h>h")
    ap.add_argument("--dropout-run", action="append", default=[], metavar="CTRL=DIR@START",
                    help="a separate 60 s dropout run starting at START s (when the main run is too short)")
    ap.add_argument("--raw-reference", action="append", default=[], metavar="CTRL=DIR",
                    help="the observer run the raw-pose run is compared with (default: the main run)")
    args = ap.parse_args(argv)
    raw_ref = dict(a.split("=", 1) for a in args.raw_reference)
    global NO_RUN
    NO_RUN = args.no_run
    main_over = dict(a.split("=", 1) for a in args.main)
    drop_over = {k: v.split("@") for k, v in (a.split("=", 1) for a in args.dropout_run)}
    runs = args.runs
    stop = 3600.0 * args.hours
    want = set(args.only or ["main", "raw", "dropout", "oracle", "load"])
    FIG.mkdir(parents=True, exist_ok=True)
    summary = {}

    for ctrl in ("bcfaa", "pid"):
        name = f"{ctrl}_sea"
        system = system_mod.load(name)
        print(f"\n=== {name} ({system.description})")
        drop = {"sensors.dropout_start": DROP_AT, "sensors.dropout_duration": DROP_LEN}
        if ctrl in main_over:
            d = read_partial(Path(main_over[ctrl]) / "results.csv")
            print(f"  main run: {main_over[ctrl]} (to {d['time'][-1]:.0f} s)")
        else:
            d = run(runs, f"{name}_{args.hours:g}h", name, stop, start=drop)
        t_all = d["time"]
        m = window(d, BUILDUP) & ~((t_all >= DROP_AT) & (t_all < DROP_AT + DROP_LEN + EXCLUDE))
        if "main" in want:
            ex, ey, ep = observer_errors(d, m)
            print(f"1. observer LF error after 20 min (the dropout + 5 min left out): std x {ex.std():.3f} m, y {ey.std():.3f} m, "
                  f"psi {ep.std():.3f} deg (means {ex.mean():.3f} m, {ey.mean():.3f} m, {ep.mean():.3f} deg)")
            true, est = mean_load(d, m, system)
            rel = (est - true) / np.abs(true)
            print(f"2. mean load the vessel receives {fmt3(true)} N, N, N m; bias + wind ff {fmt3(est)}; "
                  f"error {fmt3(100 * rel, '{:+.1f}')} %")
            for t0, t1 in ((1200, 1800), (1800, 2400), (3000, 3600)):
                w = window(d, t0, t1)
                tr, es = mean_load(d, w, system)
                print(f"   window {t0:.0f}-{t1:.0f} s: error {fmt3(100 * (es - tr) / np.abs(tr), '{:+.1f}')} %")
            k = keeping(d, m)
            summary[name] = (k, ex.std(), ey.std(), ep.std(), rel)
            print(f"4. station keeping {d['time'][-1] / 3600:.2f} h after 20 min: max |pos| {k['pos_max']:.2f} m "
                  f"(95 % {k['pos_p95']:.2f} m), max |psi| {k['psi_max']:.2f} deg, at capability {100 * k['sat']:.1f} % "
                  f"of the time, mean power {k['power_MW']:.2f} MW, wear sum|dtau| {fmt3(k['wear'])}")
            plot_main(d, name)
        if "raw" in want:
            rp = variant(runs, f"{name}_raw", name, RAW)
            r = run(runs, f"{name}_raw", rp, RAW_STOP)
            ratios = []
            spectra = []
            ref = read_partial(Path(raw_ref[ctrl]) / "results.csv") if ctrl in raw_ref else d
            for a in AXES:
                t_end = min(RAW_STOP, ref["time"][-1], r["time"][-1])
                t_beg = 600.0 if t_end >= 1100 else 100.0     # partial runs: the common span after 100 s
                w1, w2 = window(ref, t_beg, t_end), window(r, t_beg, t_end)
                p_obs, f, P1 = band_power(ref["time"][w1], ref[f"controller.tau_{a}"][w1])
                p_raw, _, P2 = band_power(r["time"][w2], r[f"controller.tau_{a}"][w2])
                ratios.append(p_obs / p_raw)
                spectra.append((f, P1, P2))
            print(f"3. wave filtering, commanded thrust power in 4-15 s ({t_beg:.0f}-{t_end:.0f} s): observer / raw pose "
                  f"{fmt3(ratios)} (x, y, n)")
            summary[name + "_raw"] = ratios
            plot_spectra(spectra, name)
        if "dropout" in want:
            DROP_AT_, pre0 = DROP_AT, BUILDUP
            dd = d                                          # the dropout is inside the main run
            if ctrl in drop_over:
                path, at = drop_over[ctrl]
                dd, DROP_AT_ = read_partial(Path(path) / "results.csv"), float(at)
                pre0 = DROP_AT_ / 2
                print(f"  dropout run: {path}, dropout at {DROP_AT_:.0f} s")
            pre = window(dd, pre0, DROP_AT_)
            during = window(dd, DROP_AT_, DROP_AT_ + DROP_LEN + 120)
            ex, ey, ep = observer_errors(dd, slice(None))
            err = np.hypot(ex, ey)
            limit = err[pre].max()
            t = dd["time"]
            after = (t >= DROP_AT_ + DROP_LEN) & (t < DROP_AT_ + DROP_LEN + EXCLUDE)
            bad = after & (err > limit)
            t_rec = (t[bad].max() - (DROP_AT_ + DROP_LEN)) if bad.any() else 0.0
            status = dd["observer.obs_status"]
            dr = (t >= DROP_AT_) & (t < DROP_AT_ + DROP_LEN)
            print(f"5. dropout {DROP_AT_:.0f}-{DROP_AT_ + DROP_LEN:.0f} s: obs_status 1 during {100 * status[dr].mean():.0f} % "
                  f"of it; observer error max {err[dr].max():.2f} m during (pre-dropout max {limit:.2f} m); "
                  f"back under that {t_rec:.1f} s after the signal returns; ship max |pos| "
                  f"{np.hypot(dd['vessel.x'], dd['vessel.y'])[during].max():.2f} m, max |psi| "
                  f"{np.degrees(np.abs(dd['vessel.psi'][during])).max():.2f} deg (dropout + 2 min)")
            summary[name + "_dropout"] = (err[dr].max(), t_rec)
            plot_dropout(dd, err, name, DROP_AT_)
        if "oracle" in want:
            op = variant(runs, f"{name}_oracle", name, ORACLE)
            ostop = DROP_AT             # the window before the honest run's dropout: 20-40 min
            o = run(runs, f"{name}_oracle", op, ostop)
            for label, dd in (("honest", d), ("oracle (true state, true load)", o)) if o is not None else ():
                k = keeping(dd, window(dd, BUILDUP, ostop))
                summary[f"{name}_{label.split()[0]}_window"] = k
                print(f"6. {label}, same sea, {BUILDUP / 60:.0f}-{ostop / 60:.0f} min: max |pos| {k['pos_max']:.2f} m "
                      f"(95 % {k['pos_p95']:.2f}, std {k['pos_std']:.2f}), max |psi| {k['psi_max']:.2f} deg, at "
                      f"capability {100 * k['sat']:.1f} %, mean power {k['power_MW']:.2f} MW, wear {fmt3(k['wear'])}")
        if "load" in want and ctrl == "pid":
            lp = variant(runs, f"{name}_ownload", name, OWN_LOAD)
            L = run(runs, f"{name}_ownload", lp, DROP_AT)
            if L is None:
                continue
            kl = keeping(L, window(L, BUILDUP, DROP_AT))
            kd = keeping(d, window(d, BUILDUP, DROP_AT))
            print(f"7. one load estimate ({name}), 20-{DROP_AT / 60:.0f} min: observer bias -> tau_env (default) max |pos| {kd['pos_max']:.2f} m, "
                  f"std |pos| {kd['pos_std']:.2f} m, power {kd['power_MW']:.2f} MW; predictor's own observer + wind ff "
                  f"max |pos| {kl['pos_max']:.2f} m, std {kl['pos_std']:.2f} m, power {kl['power_MW']:.2f} MW")
    return summary


def plot_main(d, name):
    t = d["time"] / 60
    ex, ey, ep = observer_errors(d, slice(None))
    fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    ax[0].plot(t, d["vessel.x"], lw=0.6, label="x (LF truth)")
    ax[0].plot(t, d["vessel.y"], lw=0.6, label="y (LF truth)")
    ax[0].set_ylabel("position [m]")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, ex, lw=0.5, label="x_hat - x")
    ax[1].plot(t, ey, lw=0.5, label="y_hat - y")
    ax[1].set_ylabel("observer error [m]")
    ax[1].set_ylim(-2, 2)
    ax[1].legend(loc="upper right")
    ax[2].plot(t, ep, lw=0.5)
    ax[2].set_ylabel("psi_hat - psi [deg]")
    ax[2].set_ylim(-1, 1)
    for a, c in zip(AXES[:2], ("C0", "C1")):
        ax[3].plot(t, d[f"observer.tau_env_hat_{a}"] / 1e3, c, lw=0.6, label=f"bias + wind ff, {a}")
        ax[3].plot(t, d[f"environment.tau_env_{a}"] / 1e3, c, lw=0.3, alpha=0.4, label=f"environment load, {a}")
    ax[3].set_ylabel("load [kN]")
    ax[3].set_xlabel("time [min]")
    ax[3].legend(loc="upper right", fontsize=7)
    fig.suptitle(f"{name}: observer against the truth, irregular BF 6")
    fig.tight_layout()
    fig.savefig(FIG / f"{name}_observer.png", dpi=110)
    plt.close(fig)


def plot_spectra(spectra, name):
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    for a, (f, P1, P2), axis in zip(ax, spectra, AXES):
        a.loglog(f[1:], P2[1:], lw=0.8, label="raw measured pose")
        a.loglog(f[1:], P1[1:], lw=0.8, label="observer")
        a.axvspan(1 / 15, 1 / 4, color="0.9")
        a.set_title(f"commanded tau_{axis}")
        a.set_xlabel("frequency [Hz]")
    ax[0].set_ylabel("PSD [N^2/Hz, N^2 m^2/Hz]")
    ax[0].legend(fontsize=8)
    fig.suptitle(f"{name}: commanded thrust spectra, 600-{RAW_STOP:.0f} s, same seed (grey: 4-15 s band)")
    fig.tight_layout()
    fig.savefig(FIG / f"{name}_wave_filtering.png", dpi=110)
    plt.close(fig)


def plot_dropout(d, err, name, drop_at=DROP_AT):
    m = window(d, drop_at - 300, drop_at + DROP_LEN + EXCLUDE)
    d = d[m]
    err = err[m]
    t = d["time"] / 60
    fig, ax = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    ax[0].plot(t, np.hypot(d["vessel.x"], d["vessel.y"]), lw=0.7)
    ax[0].set_ylabel("|position| [m]")
    ax[1].plot(t, err, lw=0.7)
    ax[1].set_ylabel("observer error [m]")
    ax[2].plot(t, d["observer.obs_status"], lw=0.8, label="obs_status (1 = dead reckoning)")
    ax[2].plot(t, d["sensors.pos_valid"], lw=0.8, ls="--", label="pos_valid")
    ax[2].legend(fontsize=8)
    ax[2].set_xlabel("time [min]")
    for a in ax:
        a.axvspan(drop_at / 60, (drop_at + DROP_LEN) / 60, color="0.9")
    fig.suptitle(f"{name}: 60 s position dropout at {drop_at / 60:.0f} min, BF 6")
    fig.tight_layout()
    fig.savefig(FIG / f"{name}_dropout.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
