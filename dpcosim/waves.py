"""Irregular sea states and gusting wind (issue 22, SPEC section 10): pure numpy, no FMI.

* **JONSWAP** wave spectrum with DNV-RP-C205's peak factor (Pierson-Moskowitz is gamma = 1),
  optional cos^(2s) directional spreading about the mean direction.
* **Discretisation** into N components, one per frequency bin, at a random frequency inside the bin
  (a record with equally spaced frequencies repeats after 2 pi / dw), amplitude A_k = sqrt(2 S(w_k) dw)
  (times the direction bin's spreading weight when spread), random phase; everything from
  ``np.random.default_rng(seed)``, so one seed gives the same bits in every process.
* **Slowly varying wave drift** (Newman 1974): F(t) = Re sum_j sum_k A_j A_k Q_jk e^{i(phi_j - phi_k)},
  Q_jk = (T_j + T_k) / 2, with T_j the mean drift force per squared amplitude of the paper's drift model
  (eq. 36-37, dimensional form) at component j's deep-water wave length and relative direction. The
  double sum is exactly Re[(sum_j A_j T_j e^{i phi_j}) conj(sum_k A_k e^{i phi_k})]: O(N) per step.
* **Wave-frequency motion** (surge, sway, yaw): RAO superposition with the zero-speed ShipX RAOs of the
  S175 container ship (Fossen's MSS, dpcosim/data/s175_motion_rao.csv), Froude-scaled to the ship length.
* **Wind gusts**: NPD (ISO 19901-1, "Froya") spectrum at the 1-h mean wind speed, harmonic superposition.

Direction conventions are those of dpcosim/environment.py: ``direction_deg`` is where the waves come
FROM, earth-fixed (0 = from north); the relative angle chi of a component is the direction it travels TO
relative to the bow (0 = following seas, 90 = travelling to starboard, 180 = head seas), the angle of
environment.wave_load and of the RAO table. The wave phase at the ship's position (x, y) is
phi_k = w_k t + e_k + k_k (x cos b_k + y sin b_k), b_k the direction component k comes from (a crest
moves towards b_k + pi).
"""

import csv
import math
from pathlib import Path

import numpy as np

from . import environment as _env

G = _env.G
#: the frequency range of the discretisation, in units of the peak frequency wp = 2 pi / Tp: the
#: JONSWAP spectrum below 0.5 wp holds < 1e-8 of m0, above 4 wp ~0.5 % (Hs 0.25 % low)
FREQUENCY_RANGE = (0.5, 4.0)
#: most components (wave and gust) one sea may have: arrays stay small, a step stays ~O(100 us)
MAX_COMPONENTS = 2000
#: direction bins of a spread sea, over [-90, 90] deg about the mean (12 deg wide)
DIRECTION_BINS = 15
#: lambda / L up to which the eq. 37 cubics are used as printed (just below BF 11's peak wave, 1.21;
#: C_X turns negative at 1.21 and C_Y grows without bound above it: an artefact of the regression).
#: Longer waves: C(lambda / L) = C(K_MAX) (K_MAX L / lambda)^2, falling to 0 like w^4 (long waves pass a
#: ship with no reflection, so their mean drift vanishes; docs/environment.md).
K_MAX = 1.2
#: gust band [Hz]: periods longer than the averaging hour belong to the mean; 2 Hz is far above any
#: response of the ship (the NPD integral over the band is the check, docs/environment.md)
GUST_BAND = (1.0 / 3600.0, 2.0)
RAO_DATA = Path(__file__).parent / "data" / "s175_motion_rao.csv"
RAO_SHIP_LENGTH = 175.0   # Lpp of the S175 [m]


# ---- spectra ------------------------------------------------------------------------------------
def dnv_peak_factor(hs, tp):
    """JONSWAP peak factor gamma from the sea state, DNV-RP-C205 (2010) sec. 3.5.5.5 [1]:
    5 for Tp / sqrt(Hs) <= 3.6, exp(5.75 - 1.15 Tp / sqrt(Hs)) for 3.6 < Tp / sqrt(Hs) < 5, 1 above
    (Hs in m, Tp in s). Hs = 0 (calm): 1."""
    if hs <= 0.0:
        return 1.0
    r = tp / math.sqrt(hs)
    if r <= 3.6:
        return 5.0
    if r >= 5.0:
        return 1.0
    return math.exp(5.75 - 1.15 * r)


def jonswap(w, hs, tp, gamma):
    """JONSWAP spectrum S(w) [m^2 s/rad] at w [rad/s] (array), DNV-RP-C205 eq. 3.5.5.1 (SPEC section 10):
    S = (1 - 0.287 ln g) (5/16) Hs^2 wp^4 w^-5 exp(-1.25 (wp/w)^4) g^exp(-(w - wp)^2 / (2 s^2 wp^2)),
    s = 0.07 (w <= wp), 0.09 (w > wp); gamma = 1 is Pierson-Moskowitz. S(w <= 0) = 0."""
    w = np.asarray(w, dtype=float)
    wp = 2.0 * math.pi / tp
    out = np.zeros_like(w)
    pos = w > 0.0
    wk = w[pos]
    sigma = np.where(wk <= wp, 0.07, 0.09)
    pm = 5.0 / 16.0 * hs**2 * wp**4 * wk**-5.0 * np.exp(-1.25 * (wp / wk) ** 4)
    out[pos] = (1.0 - 0.287 * math.log(gamma)) * pm * gamma ** np.exp(-((wk - wp) ** 2) / (2.0 * sigma**2 * wp**2))
    return out


def spreading_weights(s, edges):
    """Share of the wave energy in each direction bin [1] (``edges`` [rad] about the mean direction,
    within [-pi/2, pi/2]) of the spreading function D(m) ~ cos^(2s)(m), |m| <= pi/2 (DNV-RP-C205
    eq. 3.5.8.4); the bins' integrals, by 64-point Gauss-Legendre per bin, normalised to sum 1."""
    x, wq = np.polynomial.legendre.leggauss(64)
    edges = np.asarray(edges, dtype=float)
    a, b = edges[:-1, None], edges[1:, None]
    m = 0.5 * (b - a) * x + 0.5 * (a + b)
    d = np.cos(m) ** (2.0 * s)
    share = (0.5 * (b - a) * d * wq).sum(axis=1).ravel()
    return share / share.sum()


def one_hour_mean_wind(u_10min):
    """The 1-h mean wind speed U0 [m/s] at 10 m whose 10-min mean is ``u_10min`` [m/s], ISO 19901-1 /
    DNV-RP-C205 eq. 2.3.2.11: U(T) = U0 [1 - 0.41 I_u ln(T / 1 h)], I_u = 0.06 (1 + 0.043 U0), T = 10 min;
    solved exactly (a quadratic in U0)."""
    c = -0.41 * math.log(10.0 / 60.0) * 0.06          # U10 = U0 (1 + c (1 + 0.043 U0))
    a, b = c * 0.043, 1.0 + c
    return (-b + math.sqrt(b * b + 4.0 * a * u_10min)) / (2.0 * a)


def npd_spectrum(f, u0, z=10.0):
    """NPD / ISO 19901-1 wind spectrum S(f) [m^2/s^2/Hz] of the longitudinal gust at height z [m] for the
    1-h mean wind speed u0 [m/s] at 10 m (DNV-RP-C205 eq. 2.3.4.13; SPEC section 10):
    S = 320 (u0/10)^2 (z/10)^0.45 / (1 + f~^0.468)^(5 / (3 x 0.468)), f~ = 172 f (z/10)^(2/3) (u0/10)^-0.75."""
    f = np.asarray(f, dtype=float)
    n = 0.468
    ft = 172.0 * f * (z / 10.0) ** (2.0 / 3.0) * (u0 / 10.0) ** -0.75
    return 320.0 * (u0 / 10.0) ** 2 * (z / 10.0) ** 0.45 / (1.0 + ft**n) ** (5.0 / (3.0 * n))


# ---- drift coefficients and RAOs -------------------------------------------------------------------
def drift_coefficients(wave_length, L):
    """eq. 37's (C_X, C_Y, C_N) at lambda / L = ``wave_length`` / L (arrays), as printed for lambda / L <=
    K_MAX, beyond it C(K_MAX) (K_MAX L / lambda)^2 (module docstring: the cubics grow without bound)."""
    k = np.asarray(wave_length, dtype=float) / L
    kc = np.minimum(k, K_MAX)
    decay = np.where(k > K_MAX, (K_MAX / np.maximum(k, K_MAX)) ** 2, 1.0)
    cx, cy, cn = _env.wave_drift_coefficients(kc * L, L)
    return cx * decay, cy * decay, cn * decay


def drift_per_amplitude2(w, chi, p):
    """Mean drift load per squared amplitude T(w, chi) [N/m^2, N/m^2, N m/m^2] of a regular wave of
    frequency w [rad/s] travelling at chi [rad] relative to the bow: the dimensional eq. 36
    (environment.wave_load with wave_drift_g = 1, a = 1 m) at the deep-water length 2 pi g / w^2.
    Returns a (3, ...) array."""
    w = np.asarray(w, dtype=float)
    cx, cy, cn = drift_coefficients(2.0 * math.pi * G / w**2, p.L)
    q = 0.5 * p.rho_water * G * p.L
    return np.array([q * cx * np.cos(chi), q * cy * np.sin(chi), q * p.L * cn * np.sin(chi)])


def _load_rao(path=RAO_DATA):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    w = np.array(sorted({float(r["w_rad_s"]) for r in rows}))
    beta = np.array(sorted({float(r["beta_deg"]) for r in rows}))
    table = np.zeros((3, w.size, beta.size), dtype=complex)
    iw = {v: i for i, v in enumerate(w)}
    ib = {v: i for i, v in enumerate(beta)}
    for r in rows:
        i, j = iw[float(r["w_rad_s"])], ib[float(r["beta_deg"])]
        for d, name in enumerate(("surge", "sway", "yaw")):
            table[d, i, j] = float(r[f"{name}_amp"]) * np.exp(1j * float(r[f"{name}_phase"]))
    return w, beta, table


RAO_W, RAO_BETA_DEG, RAO_TABLE = _load_rao()


def rao_at(w, L):
    """The S175's complex motion RAOs (surge [m/m], sway [m/m], yaw [rad/m]) Froude-scaled to a ship of
    length L [m] (scale s = L / 175: frequencies / sqrt(s), rotations / s), at frequencies ``w`` [rad/s]
    (array, linear interpolation of real and imaginary parts as MSS waveMotionRAO.m does; 0 outside the
    table's frequencies above, the first value below), at every tabulated direction 0, 10, ..., 360 deg
    (360 = 0 appended). Returns (3, len(w), 37) complex."""
    s = L / RAO_SHIP_LENGTH
    wm = np.asarray(w, dtype=float) * math.sqrt(s)          # the model frequency of the same Froude number
    out = np.empty((3, np.size(wm), RAO_BETA_DEG.size + 1), dtype=complex)
    for d in range(3):
        for j in range(RAO_BETA_DEG.size):
            col = RAO_TABLE[d, :, j]
            out[d, :, j] = (np.interp(wm, RAO_W, col.real, right=0.0)
                            + 1j * np.interp(wm, RAO_W, col.imag, right=0.0))
        out[d, :, -1] = out[d, :, 0]
    out[2] /= s
    return out


# ---- the sea ---------------------------------------------------------------------------------------
class IrregularSea:
    """A seeded realisation of a JONSWAP sea and an NPD gust, evaluated at time t and the ship's pose.

    Parameters
    ----------
    hs, tp : float
        Significant wave height [m] (>= 0) and peak period [s] (> 0).
    direction_deg : float
        Mean direction the waves come from, earth-fixed [deg].
    p : environment.EnvironmentParams
        Ship data (L, rho_water, rho_air, areas) and the mean wind (wind_speed = the table's 10-min mean,
        wind_direction_deg).
    peak_factor : float
        JONSWAP gamma [1] (>= 1); 0: DNV-RP-C205's formula (:func:`dnv_peak_factor`).
    spreading_s : float
        Exponent s of cos^(2s) spreading [1]; 0: long-crested (all components from ``direction_deg``).
    components : int
        Number of wave components N (1 ... MAX_COMPONENTS); the gust has as many.
    seed : int
        Seed of ``np.random.default_rng``. The draws come in a fixed order (wave frequencies, phases,
        directions, gust frequencies, phases), always all of them: switching spreading or gusts on or off
        keeps the rest of the realisation.
    gusts : bool
        Gusting wind (NPD at the 1-h mean) instead of the constant wind_speed.
    """

    def __init__(self, hs, tp, direction_deg, p, peak_factor=0.0, spreading_s=0.0, components=200, seed=0,
                 gusts=False):
        if not (math.isfinite(hs) and hs >= 0.0):
            raise ValueError(f"hs = {hs!r}: the significant wave height must be >= 0 m")
        if not (math.isfinite(tp) and tp > 0.0):
            raise ValueError(f"tp = {tp!r}: the peak period must be > 0 s")
        if not (peak_factor == 0.0 or (math.isfinite(peak_factor) and peak_factor >= 1.0)):
            raise ValueError(f"peak_factor = {peak_factor!r}: JONSWAP's gamma must be >= 1 (0: DNV-RP-C205's formula)")
        if not (math.isfinite(spreading_s) and spreading_s >= 0.0):
            raise ValueError(f"spreading_s = {spreading_s!r}: must be >= 0 (0: long-crested)")
        if int(components) != components or not 1 <= components <= MAX_COMPONENTS:
            raise ValueError(f"components = {components!r}: must be an integer in [1, {MAX_COMPONENTS}]")
        if not math.isfinite(direction_deg):
            raise ValueError(f"direction_deg = {direction_deg!r}: must be finite")
        n = int(components)
        self.p, self.hs, self.tp, self.n = p, float(hs), float(tp), n
        self.gamma = dnv_peak_factor(hs, tp) if peak_factor == 0.0 else float(peak_factor)
        self.spreading_s, self.seed, self.gusts = float(spreading_s), int(seed), bool(gusts)
        rng = np.random.default_rng(int(seed))
        # waves: one random frequency in each of n equal bins of FREQUENCY_RANGE x wp
        wp = 2.0 * math.pi / tp
        lo, hi = FREQUENCY_RANGE[0] * wp, FREQUENCY_RANGE[1] * wp
        self.dw = (hi - lo) / n
        self.w = lo + (np.arange(n) + rng.random(n)) * self.dw
        self.eps = 2.0 * math.pi * rng.random(n)
        # directions: each run of DIRECTION_BINS consecutive frequencies gets the bins in a random order,
        # a random direction inside its bin, and the bin's share of the energy x DIRECTION_BINS
        m = DIRECTION_BINS
        perm = np.concatenate([rng.permutation(m) for _ in range(-(-n // m))])[:n]
        inside = rng.random(n)
        edges = np.linspace(-0.5 * math.pi, 0.5 * math.pi, m + 1)
        beta0 = math.radians(direction_deg)
        if spreading_s > 0.0:
            share = spreading_weights(spreading_s, edges)
            spread = edges[perm] + inside * (edges[1] - edges[0])
            weight = m * share[perm]
        else:
            spread, weight = np.zeros(n), np.ones(n)
        self.beta = beta0 + spread                         # direction component k comes from [rad]
        self.S = jonswap(self.w, hs, tp, self.gamma)
        # the bins' weights average 1 only over whole runs of DIRECTION_BINS: rescale so that the
        # realisation keeps the discretised variance sum S dw (Hs) exactly
        weight = weight * ((self.S.sum() / (self.S * weight).sum()) if (self.S * weight).sum() > 0 else 1.0)
        self.A = np.sqrt(2.0 * self.S * self.dw * weight)
        k = self.w**2 / G                                   # deep water
        self.kx, self.ky = k * np.cos(self.beta), k * np.sin(self.beta)
        self.chi0 = self.beta + math.pi                     # direction travelled to, earth-fixed
        # drift per squared amplitude, heading-free parts: T = (qx cos chi, qy sin chi, qn sin chi)
        cx, cy, cn = drift_coefficients(2.0 * math.pi * G / self.w**2, p.L)
        q = 0.5 * p.rho_water * G * p.L
        self.qx, self.qy, self.qn = q * cx, q * cy, q * p.L * cn
        self.long_crested = spreading_s == 0.0
        # RAOs at the component frequencies for every tabulated direction (interpolated at run time)
        rao = rao_at(self.w, p.L)
        self.rao_re = np.ascontiguousarray(rao.real)
        self.rao_im = np.ascontiguousarray(rao.imag)
        # the same numbers direction-major (3, 38, n): a direction's column is contiguous (long-crested
        # seas read two per axis and step; the arithmetic is the same, so are the bits)
        self._rao_re_dir = np.ascontiguousarray(self.rao_re.transpose(0, 2, 1))
        self._rao_im_dir = np.ascontiguousarray(self.rao_im.transpose(0, 2, 1))
        self._cols = np.arange(n)
        # gusts: n log-spaced bins over GUST_BAND, a random frequency (uniform in ln f) inside each
        self.u10 = float(p.wind_speed)
        self.u0 = one_hour_mean_wind(self.u10) if self.u10 > 0.0 else 0.0
        ln_lo, ln_hi = math.log(GUST_BAND[0]), math.log(GUST_BAND[1])
        dln = (ln_hi - ln_lo) / n
        f_edges = np.exp(ln_lo + np.arange(n + 1) * dln)
        self.f = np.exp(ln_lo + (np.arange(n) + rng.random(n)) * dln)
        self.gust_eps = 2.0 * math.pi * rng.random(n)
        self.gust_amp = np.sqrt(2.0 * npd_spectrum(self.f, self.u0) * np.diff(f_edges)) if self.u0 > 0.0 \
            else np.zeros(n)
        self.gust_w = 2.0 * math.pi * self.f
        # work arrays (no allocation of N-sized arrays per step beyond the RAO gather)
        self._phi = np.empty(n)
        self._c = np.empty(n)
        self._s = np.empty(n)
        self._gphi = np.empty(n)

    # -- pieces --------------------------------------------------------------------------------
    def _phases(self, t, x, y):
        """A cos phi, A sin phi at time t [s] and position (x, y) [m] into the work arrays."""
        phi = self._phi
        np.multiply(self.w, t, out=phi)
        phi += self.eps
        if x or y:
            phi += self.kx * x + self.ky * y
        np.cos(phi, out=self._c)
        np.sin(phi, out=self._s)
        self._c *= self.A
        self._s *= self.A
        return self._c, self._s

    def elevation(self, t, x=0.0, y=0.0):
        """Wave elevation [m] at (x, y) [m] at time t [s]: sum A_k cos phi_k."""
        c, _ = self._phases(t, x, y)
        return float(c.sum())

    def drift(self, t, eta):
        """Newman's slowly varying drift load [N, N, N m] in the body frame at time t for pose ``eta``:
        Re[(sum_j A_j T_j e^{i phi_j}) conj(sum_k A_k e^{i phi_k})]. O(N)."""
        c, s = self._phases(t, eta[0], eta[1])
        return self._drift(c, s, eta[2])

    def _relative(self, psi):
        chi = self.chi0[0] - psi if self.long_crested else self.chi0 - psi
        return chi

    def _drift(self, c, s, psi):
        chi = self._relative(psi)
        cos_chi, sin_chi = np.cos(chi), np.sin(chi)
        zr, zi = c.sum(), s.sum()
        out = np.empty(3)
        for d, (q, trig) in enumerate(((self.qx, cos_chi), (self.qy, sin_chi), (self.qn, sin_chi))):
            if self.long_crested:
                pr, pi = trig * (q @ c), trig * (q @ s)
            else:
                qt = q * trig
                pr, pi = qt @ c, qt @ s
            out[d] = pr * zr + pi * zi
        return out

    def _wf(self, c, s, psi):
        """Body-frame WF motion (surge [m], sway [m], yaw [rad]): sum Re(RAO_k A_k e^{i phi_k})."""
        chi = np.mod(np.degrees(self._relative(psi)), 360.0)
        pos = chi / 10.0
        j = np.minimum(np.floor(pos).astype(int), 35)
        frac = pos - j
        out = np.empty(3)
        cols = self._cols
        for d in range(3):
            re_t, im_t = self.rao_re[d], self.rao_im[d]
            if self.long_crested:
                jj = int(j)
                re_d, im_d = self._rao_re_dir[d], self._rao_im_dir[d]
                re = re_d[jj] * (1.0 - frac) + re_d[jj + 1] * frac
                im = im_d[jj] * (1.0 - frac) + im_d[jj + 1] * frac
            else:
                re = re_t[cols, j] * (1.0 - frac) + re_t[cols, j + 1] * frac
                im = im_t[cols, j] * (1.0 - frac) + im_t[cols, j + 1] * frac
            out[d] = re @ c - im @ s
        return out

    def gust(self, t):
        """Gust velocity u_g(t) [m/s] (0 with gusts off): sum a_k cos(2 pi f_k t + e_k)."""
        if not self.gusts:
            return 0.0
        np.multiply(self.gust_w, t, out=self._gphi)
        self._gphi += self.gust_eps
        np.cos(self._gphi, out=self._gphi)
        return float(self._gphi @ self.gust_amp)

    def wind_speed(self, t):
        """True wind speed at 10 m [m/s]: U0 (1-h mean) + gust with gusts on, else the constant wind_speed."""
        if not self.gusts:
            return self.u10
        return max(self.u0 + self.gust(t), 0.0)

    def evaluate(self, t, eta, nu):
        """Everything at time t [s], pose ``eta`` and velocity ``nu`` (body) in one pass.

        Returns a dict: ``tau_wind``, ``tau_drift``, ``tau_current`` (body frame, [N, N, N m]),
        ``elevation`` [m], ``wf`` (earth-fixed x_wf, y_wf [m], psi_wf [rad]), ``wind_speed`` [m/s].
        """
        c, s = self._phases(t, eta[0], eta[1])
        psi = eta[2]
        drift = self._drift(c, s, psi)
        surge, sway, yaw = self._wf(c, s, psi)
        cp, sp = math.cos(psi), math.sin(psi)
        U = self.wind_speed(t)
        return {
            "tau_wind": _env.wind_load(eta, nu, self.p, wind_speed=U),
            "tau_drift": drift,
            "tau_current": _env.current_load(eta, self.p),
            "elevation": float(c.sum()),
            "wf": (float(cp * surge - sp * sway), float(sp * surge + cp * sway), float(yaw)),
            "wind_speed": U,
        }

    # -- closed forms ------------------------------------------------------------------------
    def mean_drift(self, psi):
        """The drift's mean sum_j A_j^2 T_j [N, N, N m] at heading psi (the j = k terms)."""
        chi = self._relative(psi) * np.ones(self.n)
        return np.array([(self.A**2 * self.qx * np.cos(chi)).sum(), (self.A**2 * self.qy * np.sin(chi)).sum(),
                         (self.A**2 * self.qn * np.sin(chi)).sum()])

    def drift_bruteforce(self, t, eta):
        """Newman's double sum written out, O(N^2) (for tests): Re sum_j sum_k A_j A_k (T_j + T_k)/2
        e^{i(phi_j - phi_k)}."""
        phi = self.w * t + self.eps + self.kx * eta[0] + self.ky * eta[1]
        chi = self._relative(eta[2]) * np.ones(self.n)
        T = np.array([self.qx * np.cos(chi), self.qy * np.sin(chi), self.qn * np.sin(chi)])
        AA = np.outer(self.A, self.A) * np.cos(phi[:, None] - phi[None, :])
        return np.array([(AA * 0.5 * (T[d][:, None] + T[d][None, :])).sum() for d in range(3)])
