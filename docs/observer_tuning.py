"""EKF Q exploration for the wave-filtering target (issue 23, docs/observer_ekf.md "Tuning").

    python docs/observer_tuning.py --runs DIR [--stop 1800] [--from 600] [--assess-from 1200]
                                   [--controllers pid,bcfaa] NAME[:comp.var=v,...] ...

Runs (or reuses) short honest runs of bcfaa_sea and pid_sea (seed 1), one per setting, one process at
a time, and the raw-measurement references (``*_sea_raw``, rawnav.T_v = 0, the default observer
settings) once, and prints per setting and controller: the commanded thrust's power in the 4-15 s
band against the raw run's (x, y, n) over [--from, --stop] s; the observer's LF error std (x, y [m],
psi [deg]), the load estimate's error against the mean load received [%], the max excursion [m] /
heading [deg] and the mean power [MW] over [--assess-from, --stop] s. The figures are computed by the
functions of docs/observer_checks.py. Appends every row to DIR/tuning.json.

    python docs/observer_tuning.py --spectrum RUN/results.csv [--force-std X,Y,N ...]

The argument for the Q (docs/observer_ekf.md "Tuning"), from one honest run: (a) the two-sided
spectral density S_F [N^2 s] of the fast unmodelled load the plant really has (environment.tau_env
minus the wind feedforward observer.tau_ff, body frame: gusts' residue, slowly varying drift) in
period bands, against the white intensity q_nu = 2 force_std^2 force_corr the filter assumes, and the
force_std that matches S_F at the wave band's long-period edge (12-18 s); (b) the steady linear filter
(psi = 0, scipy's DARE; needs scipy, the test extra): in-band (4-15 s) power of eta_hat, nu_hat and
b_hat driven by the run's measured measurement error (y - LF truth: WF motion + sensor noise), per
force_std setting, and its ratio to the first setting's.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs"))

import observer_checks as oc  # noqa: E402
from orchestration import system as system_mod  # noqa: E402


def parse(spec):
    name, _, rest = spec.partition(":")
    start = {}
    for kv in filter(None, rest.split(",")):
        k, v = kv.split("=")
        start[k] = float(v)
    return name, start


BANDS = ((100, 200), (50, 100), (30, 50), (15, 30), (12, 18), (4, 15))    # periods [s]
FORCE_CORR = 10.0                                                          # s, the FMU's ekf_force_corr


def welch(x, h, seg):
    """One-sided Welch PSD per Hz of x (Hann, 50 % overlap) and its frequencies [Hz]."""
    x = np.asarray(x, float) - np.mean(x)
    w = np.hanning(seg)
    P, n = 0.0, 0
    for i in range(0, len(x) - seg + 1, seg // 2):
        P = P + np.abs(np.fft.rfft(w * x[i:i + seg])) ** 2 / (np.sum(w ** 2) / h)
        n += 1
    return P / n, np.fft.rfftfreq(seg, h)


def load_spectrum(d, t0=600.0, seg=2048):
    """S_F [N^2 s] (two-sided, so that white noise of intensity q has S_F = q) of the fast
    unmodelled load environment.tau_env - observer.tau_ff per axis, mean over each band of BANDS."""
    t = d["time"]
    m = t >= t0
    h = float(t[1] - t[0])
    out = {}
    for a in oc.AXES:
        P, f = welch(d[f"environment.tau_env_{a}"][m] - d[f"observer.tau_ff_{a}"][m], h, seg)
        S = P / 2.0
        out[a] = {b: float(S[(f >= 1.0 / b[1]) & (f <= 1.0 / b[0])].mean()) for b in BANDS}
    return out


def linear_band(d, force_std, t0=600.0, seg=1024):
    """In-band (4-15 s) power of the steady linear EKF's a-priori estimates (15 states) driven by the
    run's measured error y - LF truth (each axis's Welch PSD, cross-spectra neglected)."""
    import math
    from scipy.linalg import solve_discrete_are
    from dpcosim import ekf
    from dpcosim.vessel import D_PAPER, M_PAPER

    t = d["time"]
    m = t >= t0
    h = float(t[1] - t[0])
    e = [d["observer.x_meas"][m] - d["vessel.x"][m], d["observer.y_meas"][m] - d["vessel.y"][m],
         np.angle(np.exp(1j * (d["observer.psi_meas"][m] - d["vessel.psi"][m])))]
    Sy = [welch(x, h, seg)[0] for x in e]
    f = np.fft.rfftfreq(seg, h)
    band = np.where((f >= 1 / 15) & (f <= 1 / 4))[0]
    p = ekf.tune(M_PAPER, D_PAPER, 8.5, force_std=force_std, force_corr=FORCE_CORR)
    flt = ekf.ExtendedKalmanFilter(p, h=h)
    Phi = ekf.expm(ekf.jacobian(p, np.zeros(ekf.N_STATES)) * h)
    Qc = p.Q_c(0.0)
    Qd = (Phi @ Qc @ Phi.T + Qc) * h / 2
    P = solve_discrete_are(Phi.T, p.H.T, Qd, flt.R)
    K = P @ p.H.T @ np.linalg.inv(p.H @ P @ p.H.T + flt.R)
    A, B = Phi @ (np.eye(ekf.N_STATES) - K @ p.H), Phi @ K
    power = np.zeros(ekf.N_STATES)
    for i in band:
        G = np.linalg.solve(np.exp(2j * math.pi * f[i] * h) * np.eye(ekf.N_STATES) - A, B)
        power += np.abs(G) ** 2 @ np.array([S[i] for S in Sy]) * (f[1] - f[0])
    slowest = float((-(np.log(np.linalg.eigvals(A).astype(complex)) / h).real).min())
    return dict(eta=power[6:9].tolist(), b=power[9:12].tolist(), nu=power[12:15].tolist(),
                slowest_pole=slowest, steady_std_eta=np.sqrt(np.diag(P)[6:9]).tolist())


def spectrum_report(csv, settings):
    d = oc.read_partial(csv)
    S = load_spectrum(d)
    print(f"fast unmodelled load S_F [N^2 s] of {csv} (t >= 600 s), by period band [s]:")
    for a in oc.AXES:
        edge = S[a][(12, 18)]
        print(f"  {a}: " + ", ".join(f"{b[0]}-{b[1]}: {v:.3g}" for b, v in S[a].items())
              + f"; matched at 12-18 s: force_std = sqrt(S / (2 x {FORCE_CORR:g} s)) = {np.sqrt(edge / (2 * FORCE_CORR)):.3g}")
    base = None
    for fs in settings:
        r = linear_band(d, fs)
        q = [2 * x ** 2 * FORCE_CORR for x in fs]
        line = (f"  force_std {fs} (q_nu {', '.join(f'{x:.3g}' for x in q)}): in-band eta_hat {', '.join(f'{x:.3g}' for x in r['eta'])}, "
                f"nu_hat {', '.join(f'{x:.3g}' for x in r['nu'])}, b_hat {', '.join(f'{x:.3g}' for x in r['b'])}; "
                f"slowest pole {r['slowest_pole']:.4f} 1/s")
        if base is None:
            base = r
        else:
            line += (f"; / first: eta {', '.join(f'{x / y:.2f}' for x, y in zip(r['eta'], base['eta']))}, "
                     f"nu {', '.join(f'{x / y:.2f}' for x, y in zip(r['nu'], base['nu']))}")
        print(line)


def main(argv=None):
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] == "--spectrum":
        settings = [tuple(float(v) for v in s.split(",")) for s in argv[2:] if s != "--force-std"]
        spectrum_report(argv[1], settings or [(1e5, 5e5, 4e6)])
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--stop", type=float, default=2400.0)
    ap.add_argument("--from", dest="t0", type=float, default=1200.0)
    ap.add_argument("--assess-from", dest="t1", type=float, default=1200.0,
                    help="start of the LF error, load and station statistics [s] (after the build-up)")
    ap.add_argument("--controllers", default="bcfaa,pid")
    ap.add_argument("settings", nargs="+")
    a = ap.parse_args(argv)
    rows = {}
    for ctrl in a.controllers.split(","):
        name = f"{ctrl}_sea"
        system = system_mod.load(name)
        raw = oc.run(a.runs, f"{name}_raw", f"{name}_raw", a.stop, start={"rawnav.T_v": 0.0})
        wr = oc.window(raw, a.t0, a.stop)
        p_raw = [oc.band_power(raw["time"][wr], raw[f"controller.tau_{x}"][wr])[0] for x in oc.AXES]
        for spec in a.settings:
            label, start = parse(spec)
            d = oc.run(a.runs, f"{name}_{label}", name, a.stop, start=start or None)
            w = oc.window(d, a.t0, a.stop)
            p = [oc.band_power(d["time"][w], d[f"controller.tau_{x}"][w])[0] for x in oc.AXES]
            ratio = [pi / pr for pi, pr in zip(p, p_raw)]
            wa = oc.window(d, a.t1, a.stop)
            ex, ey, ep = oc.observer_errors(d, wa)
            true, est = oc.mean_load(d, wa, system)
            k = oc.keeping(d, wa)
            r = dict(setting=start, ratio=ratio, band=p, band_raw=p_raw,
                     err_std=[float(ex.std()), float(ey.std()), float(ep.std())],
                     load_rel=(100 * (est - true) / np.abs(true)).tolist(),
                     pos_max=k["pos_max"], psi_max=k["psi_max"], power_MW=k["power_MW"])
            rows[f"{name}/{label}"] = r
            print(f"{name:10s} {label:14s} ratio x/y/n {ratio[0]:.4f} / {ratio[1]:.3f} / {ratio[2]:.3f}  "
                  f"err {r['err_std'][0]:.3f} / {r['err_std'][1]:.3f} m / {r['err_std'][2]:.3f} deg  "
                  f"load {r['load_rel'][0]:+.1f} / {r['load_rel'][1]:+.1f} / {r['load_rel'][2]:+.1f} %  "
                  f"max {k['pos_max']:.2f} m / {k['psi_max']:.2f} deg  power {k['power_MW']:.2f} MW", flush=True)
    out = a.runs / "tuning.json"
    old = json.loads(out.read_text()) if out.exists() else {}
    old.update(rows)
    out.write_text(json.dumps(old, indent=1))


if __name__ == "__main__":
    main()
