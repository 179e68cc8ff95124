"""Evidence for docs/environment.md (issue 22): 3 h realisations of the irregular sea at BF 6, 8 and 10.

    python docs/environment_checks.py [--seed 1] [--components 200] [--no-cosim]

Prints, per Beaufort number: Hs = 4 sqrt(m0) of the realised elevation against Table 2-1; the Welch
spectral peak against 1 / Tp (in Welch bins); the drift's 3 h mean against sum A_j^2 T_j and against
2 int S T dw; the gust std against the NPD integral and the wind force std against 2 sigma_u / U times its
mean. Then the cost of one step for N = 100 and 400, the WF motion std per Beaufort number (RAO-spectrum
integrals, S175 RAOs scaled to 185 m), and (without --no-cosim) the irregular environment FMU's cost per
step against the regular one, and bcfaa_svd run both ways. Figures: docs/figures/environment/*.png.
Needs scipy and matplotlib (the test extra).
"""

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy import integrate, signal

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dpcosim import environment as env  # noqa: E402
from dpcosim import waves  # noqa: E402

FIG = ROOT / "docs" / "figures" / "environment"
DT = 0.5              # sampling of the 3 h records [s]
T_REC = 3 * 3600.0
DIRECTION = 30.0      # waves and wind from 30 deg, ship heading north: 30 deg off the starboard bow
NPERSEG = 256         # Welch segments of the elevation (128 s: bins of 1/128 Hz; 512 printed too)
NPERSEG_DRIFT = 4096  # of the drift (2048 s)


def realise(bf, seed, n):
    state = env.beaufort_sea_state(bf)
    p = env.resolve_sea_state(env.EnvironmentParams(), beaufort=bf, direction_deg=DIRECTION)
    sea = waves.IrregularSea(state.hs, state.tp, DIRECTION, p, components=n, seed=seed, gusts=True)
    t = np.arange(0.0, T_REC, DT)
    eta, nu = np.zeros(3), np.zeros(3)
    rec = {k: [] for k in ("z", "drift", "U", "wind", "wf")}
    for tk in t:
        e = sea.evaluate(tk, eta, nu)
        rec["z"].append(e["elevation"])
        rec["drift"].append(e["tau_drift"])
        rec["U"].append(e["wind_speed"])
        rec["wind"].append(e["tau_wind"])
        rec["wf"].append(e["wf"])
    return state, p, sea, t, {k: np.array(v) for k, v in rec.items()}


def drift_T(w, chi, p):
    return waves.drift_per_amplitude2(w, chi, p)


def spectral_drift_mean(sea, p, chi):
    wp = 2 * math.pi / sea.tp
    S = lambda w: waves.jonswap(np.array([w]), sea.hs, sea.tp, sea.gamma)[0]
    return np.array([2 * integrate.quad(lambda w: S(w) * drift_T(np.array([w]), chi, p)[d][0], 0.3 * wp, 8 * wp,
                                        points=[wp], limit=400)[0] for d in range(3)])


def drift_spectrum_closed_form(mu, sea, p, chi, exact_q=False):
    """S_F(mu) = 8 int S(w) S(w + mu) T(w + mu/2)^2 dw (one-sided, per rad/s), SPEC section 10, over
    0.3-6 wp. ``exact_q``: Newman's Q = (T(w) + T(w + mu)) / 2 instead of T(w + mu/2), over the
    discretised range (w and w + mu in FREQUENCY_RANGE x wp): the spectrum the realisation has."""
    wp = 2 * math.pi / sea.tp
    lo, hi = (waves.FREQUENCY_RANGE[0] * wp, waves.FREQUENCY_RANGE[1] * wp) if exact_q else (0.3 * wp, 6 * wp)
    out = np.zeros((3, mu.size))
    for i, m in enumerate(mu):
        w = np.linspace(lo, max(hi - m, lo), 6000) if exact_q else np.linspace(lo, hi, 6000)
        S = waves.jonswap(w, sea.hs, sea.tp, sea.gamma)
        Q = 0.5 * (drift_T(w, chi, p) + drift_T(w + m, chi, p)) if exact_q else drift_T(w + m / 2, chi, p)
        integrand = 8 * S * waves.jonswap(w + m, sea.hs, sea.tp, sea.gamma) * Q**2
        out[:, i] = np.trapezoid(integrand, w, axis=1)
    return out


def step_cost(n, steps=3000):
    p = env.resolve_sea_state(env.EnvironmentParams(), beaufort=8, direction_deg=DIRECTION)
    sea = waves.IrregularSea(5.7, 10.0, DIRECTION, p, components=n, seed=1, gusts=True)
    eta, nu = np.array([1.0, 1.0, 0.1]), np.zeros(3)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for k in range(steps):
            sea.evaluate(0.1 * k, eta, nu)
        best = min(best, (time.perf_counter() - t0) / steps)
    # the drift alone (what the O(N) factoring is about) and the brute-force double sum
    t0 = time.perf_counter()
    for k in range(steps):
        sea.drift(0.1 * k, eta)
    drift = (time.perf_counter() - t0) / steps
    t0 = time.perf_counter()
    for k in range(20):
        sea.drift_bruteforce(0.1 * k, eta)
    brute = (time.perf_counter() - t0) / 20
    return best, drift, brute


def wf_std_table():
    """std of x_wf (surge), y_wf (sway), psi_wf (yaw) per Beaufort number and relative wave direction:
    sqrt(int |RAO(w, chi)|^2 S(w) dw) on a fine grid (long-crested JONSWAP, DNV gamma)."""
    rows = []
    for bf in env.BEAUFORT_NUMBERS:
        st = env.beaufort_sea_state(bf)
        wp = 2 * math.pi / st.tp
        w = np.linspace(0.5 * wp, 4 * wp, 4000)
        S = waves.jonswap(w, st.hs, st.tp, waves.dnv_peak_factor(st.hs, st.tp))
        rao = waves.rao_at(w, 185.0)
        row = [bf, st.hs, st.tp]
        for chi_deg in (180, 135, 90):        # head, bow-quartering, beam (direction travelled to)
            j = chi_deg // 10
            row += [math.sqrt(np.trapezoid(np.abs(rao[d, :, j]) ** 2 * S, w)) for d in range(3)]
        rows.append(row)
    return rows


def fmu_cost(components):
    import fmpy
    fmu = ROOT / "build" / "fmus" / "environment.fmu"
    out = {}
    for name, start in (("regular", {}), ("irregular", {"sea": "irregular", "beaufort": 8, "gusts": 1,
                                                         "components": components})):
        best = math.inf
        for _ in range(2):
            t0 = time.perf_counter()
            fmpy.simulate_fmu(str(fmu), stop_time=600.0, step_size=0.1, output_interval=0.1, start_values=start,
                              output=["tau_env_x"])
            best = min(best, time.perf_counter() - t0)
        out[name] = best / 6000
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--components", type=int, default=400)
    ap.add_argument("--no-cosim", action="store_true", help="skip the FMU and co-simulation timings")
    args = ap.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    FIG.mkdir(parents=True, exist_ok=True)

    fig_z, ax_z = plt.subplots(1, 3, figsize=(13, 3.8))
    fig_f, ax_f = plt.subplots(2, 3, figsize=(13, 6.5))
    fig_t, ax_t = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    chi = math.radians(DIRECTION) + math.pi        # heading 0: the waves travel to 210 deg
    print(f"3 h realisations, seed {args.seed}, N = {args.components} components, waves and wind from "
          f"{DIRECTION:g} deg, ship heading 0, sampled every {DT} s\n")
    for col, bf in enumerate((6, 8, 10)):
        state, p, sea, t, r = realise(bf, args.seed, args.components)
        z = r["z"]
        hs = 4 * z.std()
        f, Pz = signal.welch(z, fs=1 / DT, nperseg=NPERSEG)
        df = f[1] - f[0]
        fpk = f[np.argmax(Pz)]
        bins = (fpk - 1 / state.tp) / df
        print(f"BF {bf}: Hs table {state.hs:.2f} m, realised 4 sqrt(m0) = {hs:.3f} m ({100 * (hs / state.hs - 1):+.2f} %); "
              f"gamma = {sea.gamma:.3f}")
        print(f"       Welch peak {fpk:.5f} Hz vs 1/Tp = {1 / state.tp:.5f} Hz: {bins:+.2f} bins of {df:.5f} Hz "
              f"({'within' if abs(bins) <= 1 else 'OUTSIDE'} one bin)")
        f2, P2 = signal.welch(z, fs=1 / DT, nperseg=2 * NPERSEG)
        b2 = (f2[np.argmax(P2)] - 1 / state.tp) / (f2[1] - f2[0])
        print(f"       (segments of {2 * NPERSEG * DT:g} s: peak {f2[np.argmax(P2)]:.5f} Hz, {b2:+.2f} bins of {f2[1] - f2[0]:.5f} Hz)")
        w = 2 * math.pi * f
        ax_z[col].plot(w, Pz / (2 * math.pi), label="Welch, realised elevation")
        wf = np.linspace(0.05, 3.0, 600)
        ax_z[col].plot(wf, waves.jonswap(wf, state.hs, state.tp, sea.gamma), "k--", label="JONSWAP target")
        ax_z[col].set(title=f"BF {bf}: Hs {state.hs} m, Tp {state.tp} s, gamma {sea.gamma:.2f}",
                      xlabel="w [rad/s]", ylabel="S(w) [m^2 s/rad]", xlim=(0, 2.0))
        ax_z[col].legend(fontsize=8)
        # drift
        F = r["drift"]
        mean = F.mean(axis=0)
        disc = sea.mean_drift(0.0)
        integ = spectral_drift_mean(sea, p, chi)
        for d, name in enumerate(("X [N]", "Y [N]", "N [N m]")):
            print(f"       drift {name:8s} 3 h mean {mean[d]: .4e}; sum A^2 T {disc[d]: .4e} ({100 * (mean[d] / disc[d] - 1):+.2f} %); "
                  f"2 int S T dw {integ[d]: .4e} ({100 * (mean[d] / integ[d] - 1):+.2f} %); std {F[:, d].std():.3e}")
        fF, PF = signal.welch(F - mean, fs=1 / DT, nperseg=NPERSEG_DRIFT, axis=0)
        mu = 2 * math.pi * fF
        keep = (mu > 0) & (mu < 0.5)
        closed = drift_spectrum_closed_form(mu[keep], sea, p, chi)
        exact = drift_spectrum_closed_form(mu[keep], sea, p, chi, exact_q=True)
        var_w = np.trapezoid(PF[keep] / (2 * math.pi), mu[keep], axis=0)
        var_c = np.trapezoid(closed, mu[keep], axis=1)
        print(f"       drift variance below 0.5 rad/s, Welch / closed form: X {var_w[0] / var_c[0]:.3f}, "
              f"Y {var_w[1] / var_c[1]:.3f}, N {var_w[2] / var_c[2]:.3f}; Welch / exact-Q form: "
              f"X {var_w[0] / np.trapezoid(exact[0], mu[keep]):.3f}, Y {var_w[1] / np.trapezoid(exact[1], mu[keep]):.3f}")
        for row, d in enumerate((0, 1)):
            a = ax_f[row, col]
            a.semilogy(mu[keep], PF[keep, d] / (2 * math.pi), label="Welch, realised drift")
            a.semilogy(mu[keep], closed[d], "k--", label="8 int S(w) S(w+m) T(w+m/2)^2 dw")
            a.semilogy(mu[keep], exact[d], "r:", label="same, Q = (T(w) + T(w+m))/2, discretised range")
            a.set(title=f"BF {bf}: drift {'XY'[d]}", xlabel="difference frequency m [rad/s]",
                  ylabel="S_F(m) [N^2 s/rad]")
            lo = max(closed[d].max() * 1e-4, 1e-30)
            a.set_ylim(lo, closed[d].max() * 10)
            a.legend(fontsize=8)
        # wind
        U = r["U"]
        band = integrate.quad(lambda fr: waves.npd_spectrum(fr, sea.u0), *waves.GUST_BAND, points=[1e-3, 1e-2, 1e-1],
                              limit=400)[0]
        full = integrate.quad(lambda fr: waves.npd_spectrum(fr, sea.u0), 0, np.inf, limit=400)[0]
        print(f"       wind: 10-min mean {state.wind_speed} m/s -> 1-h mean U0 {sea.u0:.3f} m/s; realised mean "
              f"{U.mean():.3f} m/s, gust std {U.std():.3f} m/s vs NPD over {waves.GUST_BAND[0]:.2e}-{waves.GUST_BAND[1]:g} Hz "
              f"{math.sqrt(band):.3f} ({100 * (U.std() / math.sqrt(band) - 1):+.2f} %), whole spectrum {math.sqrt(full):.3f}")
        W = r["wind"]
        for d, name in enumerate(("X", "Y")):
            ratio = W[:, d].std() / abs(W[:, d].mean())
            print(f"       wind force {name}: mean {W[:, d].mean(): .4e} N, std {W[:, d].std():.4e} N, std/|mean| "
                  f"{ratio:.3f} vs 2 sigma_u / U0 = {2 * U.std() / sea.u0:.3f}; peak/mean {(W[:, d] / W[:, d].mean()).max():.2f}")
        wfm = r["wf"]
        print(f"       WF motion std: x_wf {wfm[:, 0].std():.3f} m, y_wf {wfm[:, 1].std():.3f} m, "
              f"psi_wf {math.degrees(wfm[:, 2].std()):.3f} deg\n")
        if bf == 8:
            sel = t < 1800
            ax_t[0].plot(t[sel], z[sel], lw=0.6)
            ax_t[0].set(ylabel="elevation [m]", title=f"BF 8, seed {args.seed}: first 30 min of the 3 h record")
            ax_t[1].plot(t[sel], F[sel, 1] / 1e6, lw=0.8, label="slowly varying drift Y")
            ax_t[1].axhline(disc[1] / 1e6, color="k", ls="--", label="mean sum A^2 T")
            ax_t[1].set(ylabel="drift Y [MN]")
            ax_t[1].legend(fontsize=8)
            ax_t[2].plot(t[sel], U[sel], lw=0.6, label="true wind speed (NPD gusts)")
            ax_t[2].axhline(sea.u0, color="k", ls="--", label="1-h mean U0")
            ax_t[2].axhline(state.wind_speed, color="r", ls=":", label="table's 10-min mean")
            ax_t[2].set(ylabel="wind [m/s]", xlabel="t [s]")
            ax_t[2].legend(fontsize=8)
    for fig, name in ((fig_z, "elevation_spectra.png"), (fig_f, "drift_spectra.png"), (fig_t, "series_bf8.png")):
        fig.tight_layout()
        fig.savefig(FIG / name, dpi=110)
        print(f"figure {FIG / name}")

    print("\ncost of one dpcosim.waves step (evaluate: drift + WF motion + elevation + gust + wind + current):")
    for n in (100, 400, 1600):
        full, drift, brute = step_cost(n)
        print(f"  N = {n:4d}: evaluate {1e6 * full:7.1f} us, drift alone {1e6 * drift:6.1f} us, "
              f"brute-force O(N^2) double sum {1e6 * brute:9.1f} us")

    print("\nWF motion std (S175 RAOs Froude-scaled to 185 m; long-crested JONSWAP, DNV gamma):")
    print("  BF   Hs    Tp |  head: x_wf   y_wf psi_wf |  bow-quart: x_wf y_wf psi_wf |  beam: x_wf  y_wf psi_wf")
    print("       [m]   [s]|        [m]    [m]  [deg]  |             [m]  [m]  [deg]  |        [m]   [m]  [deg]")
    for row in wf_std_table():
        bf, hs, tp, *v = row
        cells = [f"{v[i]:.3f} {v[i + 1]:.3f} {math.degrees(v[i + 2]):.3f}" for i in (0, 3, 6)]
        print(f"  {bf:2d} {hs:5.1f} {tp:5.1f} | " + " | ".join(cells))

    if not args.no_cosim:
        cost = fmu_cost(args.components)
        print(f"\nenvironment FMU through FMPy, 6000 steps of 0.1 s: regular {1e6 * cost['regular']:.1f} us/step, "
              f"irregular BF 8 with gusts, N = {args.components}: {1e6 * cost['irregular']:.1f} us/step "
              f"(ratio {cost['irregular'] / cost['regular']:.2f})")
        runs = {"regular": [], "irregular": []}
        irregular = ["--set", "environment.sea=irregular", "--set", "environment.gusts=1", "--set",
                     "environment.beaufort=6"]
        for label in ("regular", "irregular", "irregular", "regular"):     # alternated: the machine is shared
            out = subprocess.run([sys.executable, str(ROOT / "orchestration" / "cosim.py"), "--system", "bcfaa_svd",
                                  "--no-plot", "--out", f"/tmp/env_checks_{label}"]
                                 + (irregular if label == "irregular" else []), capture_output=True, text=True)
            line = [ln for ln in out.stdout.splitlines() if "wall" in ln]
            if not line:
                print(out.stdout[-300:] + out.stderr[-300:])
                continue
            runs[label].append(float(line[0].split("wall")[1].split("s,")[0]))
        if runs["regular"] and runs["irregular"]:
            print(f"  bcfaa_svd 600 s, whole co-simulation (best of 2): regular {min(runs['regular']):.2f} s wall, "
                  f"irregular BF 6 with gusts {min(runs['irregular']):.2f} s "
                  f"(ratio {min(runs['irregular']) / min(runs['regular']):.2f})")


if __name__ == "__main__":
    main()
