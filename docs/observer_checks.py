"""Evidence for docs/observer.md (issue 23): the honest systems in a 3 h irregular BF 6 sea.

    python docs/observer_checks.py [--runs DIR] [--seeds 1,2,3] [--no-run] [--json FILE] [--raw-tv 0,1]
                                   [--oracle-from OLD_JSON]

Runs (or reuses, when DIR/<run>/results.csv reaches its stop time; ``--no-run``: whatever DIR holds,
a partial file up to its last full row) and prints, at h = 0.1 s:

1. observer against the truth (bcfaa_sea, pid_sea, 3 h, seeds 1, 2, 3, a 60 s position dropout at
   40 min): LF error std of x, y [m] and psi [deg] after the 20 min build-up, the dropout and the 5 min
   after it left out;
2. the load estimate: observer.tau_env_hat (bias + wind feedforward) against the mean load the
   vessel really receives: environment.tau_env + the plant's unmodelled load, defined as in
   docs/observer.md: the vessel's constant bias_* of systems/base/mismatch.toml (body frame); the mean
   of the velocity-dependent model error (-(D_true - D) nu - d_quad |nu| nu, from the true nu) is
   printed beside it to show its size; per axis, mean over t >= 20 min;
3. wave filtering: the commanded thrust's power in the 4-15 s band, the controller fed the observer
   (the main run, seed 1) against the same controller fed the raw measurement (``*_sea_raw``: pose =
   measurement, velocity = the measurement differenced between DGNSS fixes, dpcosim/rawnav.py), same
   seed, same sea, over 600-2400 s; the raw case also with a 1 s low pass on the differenced velocity
   (rawnav.T_v = 1) to show how much of it is differenced noise;
4. station keeping over 3 h after the build-up: max |position| [m], max |heading error| [deg] (the
   dropout included), share of time at the thrusters' capability, mean power, wear;
5. the 60 s position dropout at t = 40 min: excursion, and the observer's recovery time;
6. the same controllers with the oracle information (``*_sea_oracle``: true state, true load; the
   paper's set-up) in the same sea, 3 h, seed 1, the same window as 4.

Writes docs/observer_results.json (the figures, read by orchestration/report.py's "Honest
information" section) and docs/figures/observer/*.png. Needs matplotlib (the test extra).
The runs, by hand: ``cosim.py --system bcfaa_sea --stop-time 10800 --set environment.seed=S --set
sensors.seed=S --set sensors.dropout_start=2400 --set sensors.dropout_duration=60`` (the main runs;
the oracle runs the same), ``--system bcfaa_sea_raw --stop-time 2400 --set rawnav.T_v=0|1``.
"""

import argparse
import json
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
RAW_STOP = 2400.0         # s: the raw-measurement runs (wave filtering compared over 600-2400 s)
RAW_FROM = 600.0
STOP = 10800.0            # s: the main and oracle runs (3 h)
RAW_TV = (0.0, 1.0)       # s: rawnav.T_v of the raw-measurement runs (0: plain differencing, the reference)
JSON = ROOT / "docs" / "observer_results.json"
AXES = ("x", "y", "n")


def variant(out, name, base, body):
    """A system file in ``out`` extending catalogue system ``base`` (absolute path) with ``body``."""
    path = out / f"{name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'extends = ["{(SYSTEMS / base).with_suffix(".toml")}"]\ndescription = "{name}"\n{body}')
    return path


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
    """Mean body-frame load the vessel receives: environment + the plant's constant unmodelled load
    (the vessel's bias_*, docs/observer.md); and the estimate's mean."""
    vs = system.components["vessel"].start
    bias = np.array([vs.get("bias_x", 0.0), vs.get("bias_y", 0.0), vs.get("bias_n", 0.0)])
    true = np.array([d[f"environment.tau_env_{a}"][m].mean() for a in AXES]) + bias
    est = np.array([d[f"observer.tau_env_hat_{a}"][m].mean() for a in AXES])
    return true, est


def mismatch_load(d, m, system):
    """Mean of the velocity-dependent model error the vessel applies besides its bias:
    -(D_true - D) nu - diag(d_quad) |nu| nu (dpcosim/vessel.py), from the true nu [N, N, N m]."""
    from dpcosim.vessel import D_PAPER

    vs = system.components["vessel"].start
    nu = np.stack([d["vessel.u"][m], d["vessel.v"][m], d["vessel.r"][m]])
    dD = (vs.get("damping_scale", 1.0) - 1.0) * np.asarray(D_PAPER)
    dq = np.array([vs.get("d_quad_x", 0.0), vs.get("d_quad_y", 0.0), vs.get("d_quad_n", 0.0)])
    load = -dD @ nu - dq[:, None] * np.abs(nu) * nu
    return load.mean(axis=1)


def keeping(d, m):
    pos = np.hypot(d["vessel.x"][m], d["vessel.y"][m])
    psi = np.degrees(np.abs(np.angle(np.exp(1j * d["vessel.psi"][m]))))
    sat = float(np.mean(d["thrusters.saturated"][m] > 0.5))
    power = float(np.mean(d["thrusters.power"][m]))
    wear = [float(np.sum(np.abs(np.diff(d[f"thrusters.tau_{a}"][m])))) for a in AXES]
    rms = [float(np.sqrt(np.mean(d[f"thrusters.tau_{a}"][m] ** 2))) for a in AXES]
    h = float(d["time"][1] - d["time"][0])
    energy_MWh = float(np.sum(d["thrusters.power"][m]) * h / 3.6e9)
    return dict(pos_max=float(pos.max()), pos_std=float(np.std(pos)), psi_max=float(psi.max()), sat=sat,
                power_MW=power / 1e6, wear=wear, thrust_rms=rms, energy_MWh=energy_MWh,
                pos_p95=float(np.percentile(pos, 95)), psi_std=float(np.std(np.degrees(d["vessel.psi"][m]))),
                hours=float((d["time"][m][-1] - d["time"][m][0]) / 3600.0))


def fmt3(v, f="{:.3g}"):
    return "[" + ", ".join(f.format(x) for x in v) + "]"


def dropout_figures(dd, drop_at):
    pre = window(dd, drop_at / 2, drop_at)
    during = window(dd, drop_at, drop_at + DROP_LEN + 120)
    ex, ey, _ = observer_errors(dd, slice(None))
    err = np.hypot(ex, ey)
    limit = float(err[pre].max())
    t = dd["time"]
    after = (t >= drop_at + DROP_LEN) & (t < drop_at + DROP_LEN + EXCLUDE)
    bad = after & (err > limit)
    t_rec = float(t[bad].max() - (drop_at + DROP_LEN)) if bad.any() else 0.0
    dr = (t >= drop_at) & (t < drop_at + DROP_LEN)
    status = dd["observer.obs_status"]
    return err, dict(status_share=float(status[dr].mean()), err_max=float(err[dr].max()), pre_max=limit,
                     recovery_s=t_rec, ship_pos=float(np.hypot(dd["vessel.x"], dd["vessel.y"])[during].max()),
                     ship_psi=float(np.degrees(np.abs(dd["vessel.psi"][during])).max()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=ROOT / "results" / "honest")
    ap.add_argument("--seeds", default="1,2,3", help="seeds of the main runs (seed 1 also: raw, oracle)")
    ap.add_argument("--no-run", action="store_true", help="run nothing: use the (possibly partial) runs in DIR")
    ap.add_argument("--json", type=Path, default=JSON, help="where the figures are written (default %(default)s)")
    ap.add_argument("--raw-tv", default=",".join(f"{x:g}" for x in RAW_TV),
                    help="rawnav.T_v of the raw-measurement runs [s] (default %(default)s; 0 is the reference)")
    ap.add_argument("--oracle-from", type=Path, metavar="JSON",
                    help="do not run the oracle systems: take their figures (and window) from this earlier "
                         "observer_results.json; the oracle runs do not read the observer, so a retuned "
                         "observer leaves them unchanged. The honest side is recomputed over that window")
    args = ap.parse_args(argv)
    global NO_RUN
    NO_RUN = args.no_run
    runs = args.runs
    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    FIG.mkdir(parents=True, exist_ok=True)
    out = {"h": 0.1, "buildup_s": BUILDUP, "dropout": [DROP_AT, DROP_LEN], "runs": str(runs), "main": {},
           "raw": {}, "oracle": {}, "dropout_runs": {}}

    for ctrl in ("bcfaa", "pid"):
        name = f"{ctrl}_sea"
        system = system_mod.load(name)
        print(f"\n=== {name} ({system.description})")
        main_runs = {}
        for seed in seeds:
            start = {"sensors.dropout_start": DROP_AT, "sensors.dropout_duration": DROP_LEN,
                     "environment.seed": seed, "sensors.seed": seed}
            d = run(runs, f"{name}_3h_s{seed}", name, STOP, start=start)
            if d is None or d["time"][-1] < BUILDUP + 600:
                continue
            main_runs[seed] = d
            t = d["time"]
            m = window(d, BUILDUP) & ~((t >= DROP_AT) & (t < DROP_AT + DROP_LEN + EXCLUDE))
            ex, ey, ep = observer_errors(d, m)
            true, est = mean_load(d, m, system)
            rel = (est - true) / np.abs(true)
            mis = mismatch_load(d, m, system)
            k = keeping(d, window(d, BUILDUP))                   # the dropout included
            err, dr = dropout_figures(d, DROP_AT) if t[-1] >= DROP_AT + DROP_LEN + EXCLUDE else (None, None)
            out["main"][f"{name}/{seed}"] = dict(t_end=float(t[-1]), err_std=[float(ex.std()), float(ey.std()),
                                                 float(ep.std())], err_mean=[float(ex.mean()), float(ey.mean()),
                                                 float(ep.mean())], load_true=true.tolist(), load_est=est.tolist(),
                                                 load_rel=rel.tolist(), mismatch_mean=mis.tolist(), keeping=k,
                                                 dropout=dr)
            print(f"[seed {seed}, {t[-1] / 3600:.2f} h]")
            print(f"1. observer LF error after 20 min (dropout + 5 min left out): std x {ex.std():.3f} m, y {ey.std():.3f} m, "
                  f"psi {ep.std():.3f} deg (means {ex.mean():.3f} m, {ey.mean():.3f} m, {ep.mean():.3f} deg)")
            print(f"2. mean load received (env + bias_*) {fmt3(true)} N, N, N m; bias + wind ff {fmt3(est)}; "
                  f"error {fmt3(100 * rel, '{:+.1f}')} %; velocity-dependent model error, mean {fmt3(mis)} "
                  f"({fmt3(100 * mis / np.abs(true), '{:+.2f}')} % of the load)")
            for t0, t1 in ((1200, 1800), (1800, 2400), (3000, 3600), (7200, 10800)):
                if t[-1] >= t1:
                    w = window(d, t0, t1)
                    tr, es = mean_load(d, w, system)
                    print(f"   window {t0:.0f}-{t1:.0f} s: error {fmt3(100 * (es - tr) / np.abs(tr), '{:+.1f}')} %")
            print(f"4. station keeping {k['hours']:.2f} h after 20 min (dropout included): max |pos| {k['pos_max']:.2f} m "
                  f"(95 % {k['pos_p95']:.2f} m), max |psi| {k['psi_max']:.2f} deg, at capability {100 * k['sat']:.1f} % "
                  f"of the time, mean power {k['power_MW']:.2f} MW, wear sum|dtau| {fmt3(k['wear'])}")
            if dr:
                print(f"5. dropout {DROP_AT:.0f}-{DROP_AT + DROP_LEN:.0f} s: obs_status 1 during {100 * dr['status_share']:.0f} % "
                      f"of it; observer error max {dr['err_max']:.2f} m during (its max over 20-40 min {dr['pre_max']:.2f} m); "
                      f"back under that {dr['recovery_s']:.1f} s after the signal returns; ship max |pos| "
                      f"{dr['ship_pos']:.2f} m, max |psi| {dr['ship_psi']:.2f} deg (dropout + 2 min)")
                if seed == seeds[0]:
                    plot_dropout(d, err, name, DROP_AT)
            if seed == seeds[0]:
                plot_main(d, name)
        d = main_runs.get(seeds[0])
        if d is None:
            continue
        spectra = {}
        for tv in [float(x) for x in args.raw_tv.split(",") if x.strip()]:
            r = run(runs, f"{name}_raw_Tv{tv:g}", f"{name}_raw", RAW_STOP, start={"rawnav.T_v": tv,
                    "environment.seed": seeds[0], "sensors.seed": seeds[0]})
            if r is None:
                continue
            t_end = min(RAW_STOP, d["time"][-1], r["time"][-1])
            w1, w2 = window(d, RAW_FROM, t_end), window(r, RAW_FROM, t_end)
            ratios, sp = [], []
            for a in AXES:
                p_obs, f, P1 = band_power(d["time"][w1], d[f"controller.tau_{a}"][w1])
                p_raw, _, P2 = band_power(r["time"][w2], r[f"controller.tau_{a}"][w2])
                ratios.append(p_obs / p_raw)
                sp.append((f, P1, P2))
            # what the controller is fed, in the band: the pose and velocity errors against the LF truth
            feed = {}
            for src, dd, ww in (("observer", d, w1), ("rawnav", r, w2)):
                feed[src] = [band_power(dd["time"][ww], dd[f"{src}.{v}_hat"][ww] - dd[f"vessel.{v}"][ww])[0]
                             for v in ("x", "y", "psi", "u", "v", "r")]
            k_raw = keeping(r, window(r, BUILDUP, t_end))
            k_obs = keeping(d, window(d, BUILDUP, t_end))
            out["raw"][f"{name}/Tv{tv:g}"] = dict(window=[RAW_FROM, float(t_end)], ratio=ratios, feed=feed,
                                                  keeping_raw=k_raw, keeping_obs=k_obs)
            spectra[tv] = sp
            print(f"3. wave filtering (rawnav.T_v = {tv:g} s), commanded thrust power in 4-15 s ({RAW_FROM:.0f}-{t_end:.0f} s): "
                  f"observer / raw measurement {fmt3(ratios)} (x, y, n); in-band power of the fed pose/velocity error "
                  f"x, y, psi, u, v, r: observer {fmt3(feed['observer'])}, raw {fmt3(feed['rawnav'])}; raw case "
                  f"20-{t_end / 60:.0f} min: max |pos| {k_raw['pos_max']:.2f} m, at capability {100 * k_raw['sat']:.1f} %, "
                  f"power {k_raw['power_MW']:.2f} MW (observer {k_obs['pos_max']:.2f} m, {100 * k_obs['sat']:.1f} %, "
                  f"{k_obs['power_MW']:.2f} MW)")
        if spectra:
            plot_spectra(spectra, name, window=(RAW_FROM, t_end))
        if args.oracle_from is not None:
            prev = json.loads(args.oracle_from.read_text())["oracle"].get(name)
            if prev is not None:
                t0, t1 = prev["window"]
                t1 = min(t1, float(d["time"][-1]))
                k = keeping(d, window(d, t0, t1))
                out["oracle"][name] = dict(window=[t0, t1], honest=k, oracle=prev["oracle"],
                                           oracle_from=str(args.oracle_from))
                o_k = prev["oracle"]
                for label, kk in (("honest", k), ("oracle", o_k)):
                    print(f"6. {label:<6} same sea, {t0 / 60:.0f}-{t1 / 60:.0f} min: max |pos| {kk['pos_max']:.2f} m "
                          f"(95 % {kk['pos_p95']:.2f}), max |psi| {kk['psi_max']:.2f} deg, mean power "
                          f"{kk['power_MW']:.2f} MW, wear {fmt3(kk['wear'])}"
                          + ("" if label == "honest" else f" (from {args.oracle_from})"))
            continue
        o = run(runs, f"{name}_oracle_3h_s{seeds[0]}", f"{name}_oracle", STOP,
                start={"sensors.dropout_start": DROP_AT, "sensors.dropout_duration": DROP_LEN,
                       "environment.seed": seeds[0], "sensors.seed": seeds[0]})
        if o is not None:
            t_end = min(o["time"][-1], d["time"][-1])
            row = {}
            for label, dd in (("honest", d), ("oracle", o)):
                k = keeping(dd, window(dd, BUILDUP, t_end))
                row[label] = k
                print(f"6. {label:<6} same sea, 20-{t_end / 60:.0f} min: max |pos| {k['pos_max']:.2f} m "
                      f"(95 % {k['pos_p95']:.2f}, std {k['pos_std']:.2f}), max |psi| {k['psi_max']:.2f} deg (std "
                      f"{k['psi_std']:.2f}), at capability {100 * k['sat']:.1f} %, mean power {k['power_MW']:.2f} MW, "
                      f"energy {k['energy_MWh']:.2f} MWh, rms thrust {fmt3(k['thrust_rms'])}, wear {fmt3(k['wear'])}")
            out["oracle"][name] = dict(window=[BUILDUP, float(t_end)], **row)
    args.json.write_text(json.dumps(out, indent=1))
    print(f"\nwrote {args.json}")
    return out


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


def plot_spectra(spectra, name, window=(RAW_FROM, RAW_STOP)):
    """spectra: {T_v: [(f, P_observer, P_raw) per axis]}; window: the compared interval [s]."""
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.8))
    first = True
    for tv, sp in spectra.items():
        for a, (f, P1, P2), axis in zip(ax, sp, AXES):
            a.loglog(f[1:], P2[1:], lw=0.8, label=f"raw measurement (differenced, T_v = {tv:g} s)")
            if first:
                a.loglog(f[1:], P1[1:], "k", lw=1.0, label="observer")
                a.axvspan(1 / 15, 1 / 4, color="0.9")
                a.set_title(f"commanded tau_{axis}")
                a.set_xlabel("frequency [Hz]")
        first = False
    ax[0].set_ylabel("PSD [N^2/Hz, N^2 m^2/Hz]")
    ax[0].legend(fontsize=7)
    fig.suptitle(f"{name}: commanded thrust spectra, {window[0]:.0f}-{window[1]:.0f} s, same seed (grey: 4-15 s band)")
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
