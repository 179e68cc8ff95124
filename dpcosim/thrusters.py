"""Thrusters of the paper's ship: layout, constrained thrust allocation and thruster dynamics.

The paper (Xia, Xue & Jiao 2017) has no actuators: its controllers command any generalized force,
and its BCFAA asks for ~1.5e8 N in the first seconds. This module gives the ship (L = 185 m,
B = 39.2 m, M11 = 9.19e7 kg with added mass, Table 1 / eq. 44: the size of a DP drillship) a
documented set of thrusters, and the three pieces a DP system has between the controller and the
hull. Pure numpy, no FMI (fmus/thrusters/ wraps it).

Layout (:data:`DRILLSHIP`). Six ducted azimuth thrusters, three forward and three aft, 4.5 MW brake
power each (a drillship has about six azimuths of 3.5-5.5 MW; SPEC section 9). Maximum thrust from
DNV-ST-0111 [3.9.2], the nominal thrust

    T = eta1 eta2 (D P)^(2/3)  [N],  P = P_B eta_M  [kW],  D [m],

with eta1 = 1200 (ducted propeller), eta_M = 0.93 (azimuth), eta2 = 1 (no further reduction; the
standard's value for our case is not available here), D = 4.0 m (our choice for a 4.5 MW ducted
azimuth): T = 1200 (4.0 * 4185)^(2/3) = 785.5 kN. The IMCA rule of thumb for azimuths (0.174
kN/kW ahead) gives 783 kN: the two agree within 0.3 %. Positions are our choice for a 185 m hull
(x forward of midship, y to starboard, m): bow (72, 0), (62, -9), (62, 9); stern (-68, -11),
(-68, 11), (-78, 0), i.e. within 0.42 L of midship and B/4 of the centreline, as on drillships of
this size. Capacity (:func:`axis_capacity`, pure forces, the other two components zero): 4.71 MN
surge, 4.57 MN sway, 3.0e8 N m yaw.

Allocation (:class:`Allocator`). Each azimuth produces a horizontal force F_i = T_i (cos a_i,
sin a_i) (the extended thrust formulation: 2 variables per thruster, linear in them), so the
generalized force is tau = B f with the 3 x 12 configuration matrix B of
:func:`configuration_matrix`. The capability of thruster i is the disc |F_i| <= T_max,i (exactly,
no polygon). In normalised thrusts g_i = F_i / T_max,i the allocation solves

    minimise  1/2 |g|^2 + 1/(2 mu) |W (B f - tau_c)|^2   subject to  |g_i| <= 1  (all i),

W = diag(1, 1, 1 / l_N) / T_ref (a moment error of l_N times a force error costs the same; l_N =
L / 2; T_ref the mean T_max), mu = 1e-8 (``Layout.eps``): the weighted least-squares force error
first, then the least sum of squared normalised thrusts (a quadratic proxy of power, which grows
as T^1.5), lexicographic up to mu. A feasible tau_c is met (error O(mu) ~ 1e-8 T_ref; a command on
the capability boundary to O(sqrt(mu)) ~ 1e-5 T_ref); an infeasible one gets the point of the
capability set nearest to it in the W norm (unique: the set is convex), every thruster then at
full thrust; not a per-axis clip. Solved through its concave dual in 3 variables by Newton's method
(:class:`Allocator`), after a fast path (the least-norm solution when it is inside every disc).

Dynamics (:class:`Dynamics`). Each thruster follows its allocated set-point (T_ref, a_ref) with a
first-order thrust lag (time constant ``t_lag``), a thrust rate limit (``thrust_rate`` times
T_max per second) and an azimuth rate limit (``azimuth_rate``); a thruster may run astern (signed
thrust, same capacity assumed) so that it never turns more than 90 deg to a new set-point.
The rate limits are those of the actuators, enforced in the dynamics: the allocation's set-point
is rate-unaware (a rate-constrained azimuth set is not convex), so while a thruster turns or ramps
the delivered force lags the allocated one. Defaults: t_lag = 1 s (Fossen's supply-vessel
propeller-speed lag, MSS / PythonVehicleSimulator ``supply.py``), thrust rate 0.1 T_max/s and
azimuth rate 0.2 rad/s (the MSS offshore supply vessel ``osv.m`` normalised thrust rate; the OSP
dp-ship demo's azimuth rate). Power per thruster P = P_B (|T| / T_max)^(3/2): the nominal-thrust
formula solved for P, so P = P_B at full thrust.

Failures (issue 24; docs/thrusters.md "Failures and redundancy groups"). ``Layout.failed`` holds
failed thrusters (``Layout.without(indices)``, ``Layout.after(case)``); the :class:`Allocator` of
such a layout solves the same problem (same W, same T_ref) with the failed thrusters' forces held at
zero, over the others. ``Layout.groups`` are the redundancy groups: the thrusters one worst-case
single failure takes (IMO MSC.1/Circ.1580 2.2 equipment classes 2 / 3, DNV DYNPOS-AUTR / AUTRO: a
switchboard section, or one engine room). :data:`DRILLSHIP` has a three-way split switchboard, each
section feeding one forward and one aft thruster (the arrangement IMCA reports for six-thruster
DP drillships: port, centre and starboard HV switchboards, "each section supplied power to two
thrusters"); :data:`DRILLSHIP_2SPLIT` the same thrusters on a two-way split (half the thrust per
failure). Failure cases: ``"intact"``, each group name, ``"worst"`` (the envelope over the groups).
Masks: bit i = thruster i + 1.

"Unlimited": with ``t_lag = 0`` and infinite rates the thrusters take their set-points at once;
with an infinite capacity scale every command is feasible. The thrusters FMU also has an exact
pass-through mode (delivered = commanded, the project's behaviour before thrusters).
"""

from dataclasses import dataclass, field, replace
import math

import numpy as np

from . import kernels as _kernels

# ---- layout --------------------------------------------------------------------------------------
ETA1 = {"open": 800.0, "tunnel": 900.0, "ducted": 1200.0}   # DNV-ST-0111 [3.9.2], N / (m kW)^(2/3)
ETA_M = {"azimuth": 0.93, "tunnel": 0.93, "shaft": 0.97}     # DNV-ST-0111 [3.9.2], mechanical losses


def nominal_thrust(diameter, brake_power_kw, eta1=ETA1["ducted"], eta2=1.0, eta_m=ETA_M["azimuth"]):
    """DNV-ST-0111 [3.9.2] nominal thrust T = eta1 eta2 (D P)^(2/3) [N], P = P_B eta_M [kW].

    Parameters
    ----------
    diameter : float
        Propeller diameter D [m].
    brake_power_kw : float
        Brake power P_B [kW].
    eta1, eta2, eta_m : float
        Propeller-type factor, reduction factor, mechanical efficiency [1].
    """
    return eta1 * eta2 * (diameter * brake_power_kw * eta_m) ** (2.0 / 3.0)


@dataclass(frozen=True)
class Thruster:
    """One azimuth thruster.

    Parameters
    ----------
    name : str
    x, y : float
        Position in the body frame, forward of midship / to starboard [m].
    brake_power_kw : float
        Installed brake power P_B [kW].
    diameter : float
        Propeller diameter D [m].
    eta1, eta2, eta_m : float
        DNV-ST-0111 nominal-thrust factors [1].
    """

    name: str
    x: float
    y: float
    brake_power_kw: float = 4500.0
    diameter: float = 4.0
    eta1: float = ETA1["ducted"]
    eta2: float = 1.0
    eta_m: float = ETA_M["azimuth"]

    @property
    def t_max(self):
        """Maximum thrust [N] (:func:`nominal_thrust`)."""
        return nominal_thrust(self.diameter, self.brake_power_kw, self.eta1, self.eta2, self.eta_m)

    @property
    def p_max(self):
        """Brake power at maximum thrust [W]."""
        return 1e3 * self.brake_power_kw


@dataclass(frozen=True)
class Layout:
    """A set of azimuth thrusters, the allocation's weighting, its redundancy groups and its failed
    thrusters.

    Parameters
    ----------
    thrusters : tuple of Thruster
    moment_arm : float
        l_N [m]: the allocation weighs a yaw-moment error of l_N times a force error like that
        force error.
    eps : float
        Weight of the normalised-thrust (power proxy) term against the force error [1].
    groups : tuple of (str, tuple of int)
        Redundancy groups: the thrusters (0-based indices) one worst-case single failure takes
        (:attr:`redundancy_groups`; module docstring, "Failures").
    failed : tuple of int
        Failed thrusters (0-based, sorted): they give no thrust, and the allocation shares the
        command among the others (:meth:`without`).
    """

    thrusters: tuple
    moment_arm: float = 92.5
    eps: float = 1e-8
    groups: tuple = ()
    failed: tuple = ()

    def __post_init__(self):
        for name, members in self.groups:
            bad = [i for i in members if not (isinstance(i, int) and 0 <= i < self.n)]
            if bad or not members:
                raise ValueError(f"redundancy group {name!r}: thruster indices {members!r} not in 0..{self.n - 1}")
            if name in FAILURE_CASE_WORDS:
                raise ValueError(f"redundancy group {name!r}: the name is a failure-case word")
        if len({name for name, _ in self.groups}) != len(self.groups):
            raise ValueError(f"redundancy group names repeat: {[name for name, _ in self.groups]!r}")
        failed = tuple(sorted(set(int(i) for i in self.failed)))
        if any(not 0 <= i < self.n for i in failed):
            raise ValueError(f"failed thrusters {self.failed!r}: indices not in 0..{self.n - 1}")
        object.__setattr__(self, "failed", failed)

    @property
    def n(self):
        return len(self.thrusters)

    @property
    def t_max(self):
        """Installed maximum thrust per thruster [N] (failed ones included: :attr:`available`)."""
        return np.array([t.t_max for t in self.thrusters])

    @property
    def p_max(self):
        return np.array([t.p_max for t in self.thrusters])

    @property
    def positions(self):
        return np.array([[t.x, t.y] for t in self.thrusters])

    @property
    def available(self):
        """(n,) bool: True for a thruster that has not failed."""
        mask = np.ones(self.n, dtype=bool)
        mask[list(self.failed)] = False
        return mask

    @property
    def redundancy_groups(self):
        """{group name: tuple of 0-based thruster indices} (a new dict each call)."""
        return {name: tuple(members) for name, members in self.groups}

    @property
    def failure_cases(self):
        """The failure-case vocabulary: ``"intact"``, every group name, ``"worst"`` (the envelope:
        per condition the lowest result over the groups; it is no layout of its own)."""
        return ("intact", *self.redundancy_groups, "worst")

    def without(self, indices):
        """This layout with the thrusters ``indices`` (0-based; those already failed stay failed)
        failed: same thrusters, same weighting (so the allocation solves the same problem with
        the failed thrusters held at zero)."""
        indices = tuple(int(i) for i in indices)
        bad = [i for i in indices if not 0 <= i < self.n]
        if bad:
            raise ValueError(f"thruster indices {bad!r} not in 0..{self.n - 1}")
        return replace(self, failed=tuple(sorted(set(self.failed) | set(indices))))

    def after(self, case):
        """The layout in failure case ``case``: ``"intact"`` (this one) or a group name (that
        group failed). ``"worst"`` is an envelope over the groups, not a layout: refused."""
        if case == "intact":
            return self
        groups = self.redundancy_groups
        if case not in groups:
            raise ValueError(f"failure case {case!r}: not one of {list(self.failure_cases)!r}"
                             + (" ('worst' is the envelope over the groups: take each group)" if case == "worst" else ""))
        after = self.without(groups[case])
        if not after.available.any():
            raise ValueError(f"failure case {case!r} takes every thruster: no post-failure capability")
        return after

    @property
    def failed_mask(self):
        """The failed thrusters as a bit mask (bit i set = thruster i + 1 failed)."""
        return indices_to_mask(self.failed)


#: words of the failure-case vocabulary that are not group names
FAILURE_CASE_WORDS = ("intact", "worst")


def lowest_group(limits):
    """The worst-case single failure: the redundancy group with the lowest value in ``limits``
    (an ordered mapping {failure case: limit}, e.g. the limiting wind speed [m/s] after each
    group's failure; the words ``"intact"`` and ``"worst"`` are skipped, they are no groups).
    Ties go to the first group in the mapping's order (a layout's group order). Values are
    compared as given (numbers, or tuples such as (Beaufort number, wind speed)). Returns None
    when ``limits`` names no group. The one rule of the Level 1 curves' worst case
    (orchestration/analysis/failure.py), the quasi-static envelope and the group the 'worst' mode
    runs (orchestration/analysis/capability.py)."""
    best = None
    for case, value in limits.items():
        if case in FAILURE_CASE_WORDS:
            continue
        if best is None or value < limits[best]:
            best = case
    return best


def indices_to_mask(indices):
    """Bit mask of 0-based thruster indices (bit i set = thruster i + 1 failed)."""
    mask = 0
    for i in indices:
        mask |= 1 << int(i)
    return mask


def mask_to_indices(mask, n):
    """0-based indices of the bits set in ``mask`` (0 <= mask < 2^n)."""
    mask = int(mask)
    if not 0 <= mask < (1 << n):
        raise ValueError(f"failed mask {mask!r} not in 0..{(1 << n) - 1} ({n} thrusters)")
    return tuple(i for i in range(n) if mask >> i & 1)


#: Six 4.5 MW ducted azimuths of the paper's 185 m ship (module docstring), in three redundancy
#: groups of one forward and one aft thruster each (a three-way split switchboard: module
#: docstring, "Failures")
DRILLSHIP = Layout(thrusters=(
    Thruster("bow centre", 72.0, 0.0),
    Thruster("bow port", 62.0, -9.0),
    Thruster("bow starboard", 62.0, 9.0),
    Thruster("stern port", -68.0, -11.0),
    Thruster("stern starboard", -68.0, 11.0),
    Thruster("stern centre", -78.0, 0.0),
), groups=(("port", (1, 3)), ("centre", (0, 5)), ("starboard", (2, 4))))
#: The same thrusters on a two-way split (port / starboard bus, bus-tie open): one failure takes
#: three thrusters (the harsher DP2 arrangement, for comparison)
DRILLSHIP_2SPLIT = replace(DRILLSHIP, groups=(("port", (0, 1, 3)), ("starboard", (2, 4, 5))))
LAYOUTS = {"drillship": DRILLSHIP, "drillship_2split": DRILLSHIP_2SPLIT}


def configuration_matrix(layout):
    """B (3, 2n) of tau = B f, f = [Fx_1, Fy_1, ..., Fx_n, Fy_n] body-frame thruster forces [N].

    A force (Fx, Fy) at (x, y) gives X = Fx, Y = Fy, N = x Fy - y Fx (yaw positive to starboard).
    """
    B = np.zeros((3, 2 * layout.n))
    for i, t in enumerate(layout.thrusters):
        B[:, 2 * i] = (1.0, 0.0, -t.y)
        B[:, 2 * i + 1] = (0.0, 1.0, t.x)
    return B


#: weighted force error (in units of T_ref) below which a command counts as met: the mu term of the
#: allocation leaves an error of order mu |w| ~ 1e-8 on a feasible command
FEASIBLE_TOL = 1e-6
#: fraction of its maximum thrust from which a thruster counts as saturated (Allocator.saturated)
SATURATED_AT = 0.999


# ---- allocation -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Allocation:
    """Result of :meth:`Allocator.allocate`.

    f : (2n,) body-frame thruster forces [N]; tau : (3,) achieved generalized force B f [N, N, N m];
    feasible : the command was met (fast path, or a weighted force error below FEASIBLE_TOL T_ref);
    iterations : Newton iterations (0 on the fast path; with the continuation, all of them);
    converged : the dual's Newton iteration met its tolerance (False only if the continuation's last
    stage also ran out of iterations, never seen: f is then still inside every disc).
    """

    f: np.ndarray
    tau: np.ndarray
    feasible: bool
    iterations: int
    converged: bool = True


class Allocator:
    """Constrained thrust allocation for a :class:`Layout` (module docstring).

    In normalised variables g_i = F_i / T_max,i (|g_i| <= 1) and t = S tau (S = W), the problem

        minimise 1/2 |g|^2 + 1/(2 mu) |A g - t|^2  subject to |g_i| <= 1,   A = S B diag(T_max),

    (mu = ``layout.eps``: the force error dominates; lexicographic up to mu) has the concave dual in
    three variables w (one per force component)

        maximise  D(w) = w.t - mu/2 |w|^2 - sum_i phi(A_i^T w),
        phi(v) = |v|^2 / 2 (|v| <= 1),  |v| - 1/2 (|v| > 1)   (a Huber function),

    with the primal g_i = v_i / max(1, |v_i|), v_i = A_i^T w: a thruster below its limit gives the
    least-norm share, one at its limit gives full thrust in the direction v_i. D is C^1 and
    piecewise C^2; Newton's method on it, with a backtracking line search, converges in a few
    iterations (3 x 3 systems). The fast path: when the least-norm solution A^+ t of A g = t is
    inside every disc it is the optimum (mu -> 0) and is taken as it is.

    Continuation. On an infeasible command whose nearest feasible force leaves one thruster below
    its limit, the dual optimum has |w| ~ |A g - t| / mu ~ 1e6 while that thruster's v_i = A_i^T w
    lies in the unit disc: D is almost a sum of norms |A_i^T w| (homogeneous, curvature only mu
    along w) with a kink of width 1 at 1e6, and Newton can cycle there (2 in 6000 constructed
    worst cases, none in 9000 random or near-boundary commands; e.g. [1.6e5, 3.97e6, -7.5e7]:
    period ~84 iterations, never converging). When Newton at mu has not converged in 100
    iterations, the dual is maximised again for mu_k = 1e-2, 1e-3, ..., mu, each stage from the
    previous optimum times mu_(k-1) / mu_k (the dual optimum scales as 1 / mu): at mu_k = 1e-2 the
    kink is wide against |w| ~ 1 to 10, and each stage starts near its optimum (7 stages, 29
    iterations on that command, at most 71 on 6000 constructed worst cases; 0 on a stage where
    the same thrusters stay saturated in the same directions). It is only a fallback: on commands
    far outside it costs 2.5 x the direct Newton.
    Commands on which Newton converges get the same result as before, bit for bit.

    Parameters
    ----------
    layout : Layout
    capacity_scale : float
        Factor on every thruster's maximum thrust [1] (inf: unlimited, the least-norm allocation).
    """

    def __init__(self, layout=DRILLSHIP, capacity_scale=1.0):
        if not capacity_scale > 0:
            raise ValueError(f"capacity_scale must be > 0, got {capacity_scale!r}")
        self.layout = layout
        self.capacity_scale = float(capacity_scale)
        self.unlimited = math.isinf(self.capacity_scale)
        # failed thrusters (layout.failed) have capacity 0: the problem is the intact one with
        # their forces held at zero, solved over the others (same weighting W, same T_ref)
        avail = layout.available
        self.t_max = np.full(layout.n, math.inf) if self.unlimited else layout.t_max * self.capacity_scale
        self.t_max = np.where(avail, self.t_max, 0.0)
        self.B = configuration_matrix(layout)
        self.t_ref = t_ref = float(np.mean(layout.t_max))
        self._S = np.array([1.0 / t_ref, 1.0 / t_ref, 1.0 / (t_ref * layout.moment_arm)])
        self._active = act = np.flatnonzero(avail)
        self._cols = None if len(act) == layout.n else np.stack([2 * act, 2 * act + 1], axis=1).ravel()
        cap = layout.t_max if self.unlimited else self.t_max
        self._D = np.repeat(cap[act], 2)
        B_act = self.B if self._cols is None else self.B[:, self._cols]
        A = self._S[:, None] * B_act * self._D[None, :]       # A = S B diag(T_max) (class docstring)
        # with fewer than 2 thrusters left (or all on one point) A A^T is singular: the fast path
        # is then off (its least-norm solution need not meet the command) and Newton starts from
        # the pseudo-inverse's dual (mu > 0 keeps its K positive definite)
        self._full_rank = len(act) > 0 and np.linalg.matrix_rank(A) == 3
        if self._full_rank:
            self._Apinv = A.T @ np.linalg.inv(A @ A.T)        # least-norm solution of A g = t
            self._AAinv = np.linalg.inv(A @ A.T)
        else:
            self._Apinv = np.linalg.pinv(A) if len(act) else np.zeros((0, 3))
            self._AAinv = np.linalg.pinv(A @ A.T)
        self._mu = float(layout.eps)
        self._s0, s2 = float(self._S[0]), float(self._S[2])
        self._geom = tuple((float(T), -layout.thrusters[i].y * s2, layout.thrusters[i].x * s2)
                           for T, i in zip(self._D[0::2], act))

    def _full(self, f_active):
        """Forces of every thruster (2n,) from those of the active ones (zeros for the failed)."""
        if self._cols is None:
            return f_active
        f = np.zeros(2 * self.layout.n)
        f[self._cols] = f_active
        return f

    def _newton(self, t, mu, w=None, tol=1e-10, max_iter=100):
        """Maximise the dual D(w) for the weight ``mu`` by Newton's method with backtracking
        (:func:`dual_newton`), from ``w`` (default: the dual of the least-norm solution,
        (A A^T)^-1 t); returns (g (n, 2) ndarray, iterations (the Newton steps taken), converged, w)."""
        t = np.array([float(v) for v in t])
        w = self._AAinv @ t if w is None else np.array([float(v) for v in w])
        if _kernels.ENABLED:                    # the compiled twin, on arrays  # pragma: no mutate block
            arrays = self.__dict__.get("_twin_arrays")
            if arrays is None or arrays[0] is not self._geom:    # (T, ay, ax) as an array, work space
                n = len(self._geom)
                arrays = self.__dict__["_twin_arrays"] = (self._geom, np.array(self._geom, dtype=float).reshape(-1, 3),
                                                          np.empty((n, 2)), np.empty((n, 3)), np.empty((n, 2)),
                                                          np.empty((n, 3)))
            got = _kernels.compiled(dual_newton)(arrays[1], self._s0, t, float(mu), w, float(tol), int(max_iter),
                                                 *arrays[2:])
        else:                                   # Python floats: the same numbers, faster than numpy scalars
            work = [[[0.0] * k for _ in self._geom] for k in (2, 3, 2, 3)]
            got = dual_newton(self._geom, self._s0, t.tolist(), float(mu), w.tolist(), float(tol), int(max_iter), *work)
        g, iterations, converged, w0, w1, w2 = got
        return np.array(g, dtype=float), int(iterations), bool(converged), [float(w0), float(w1), float(w2)]

    def _continuation(self, t, spent):
        """Newton by continuation in mu, for a command on which Newton at mu fails (class docstring):
        maximise the dual for mu_k = 1e-2, 1e-3, ... down to mu, each from the previous optimum
        scaled by mu_(k-1) / mu_k; returns (g, iterations including ``spent``, converged)."""
        mus = [10.0 ** -k for k in range(2, 17) if 10.0 ** -k > self._mu] + [self._mu]
        w, iterations, prev = None, spent, None
        for mu_k in mus:
            if w is not None:
                w = [v * (prev / mu_k) for v in w]       # the dual optimum scales as 1 / mu
            g, it, converged, w = self._newton(t, mu_k, w)
            iterations += it
            prev = mu_k
        return g, iterations, converged

    def allocate(self, tau):
        """Thruster forces for the commanded generalized force ``tau`` [N, N, N m] (an
        :class:`Allocation`)."""
        tau = np.asarray(tau, dtype=float)
        t = self._S * tau
        if len(self._active) == 0:                 # every thruster failed: nothing to deliver
            f = np.zeros(2 * self.layout.n)
            feasible = bool(np.linalg.norm(t) <= FEASIBLE_TOL)
            return Allocation(f, np.zeros(3), feasible, 0)
        g = self._Apinv @ t
        gg = g.reshape(-1, 2)
        if self._full_rank and (self.unlimited or np.max(gg[:, 0] ** 2 + gg[:, 1] ** 2) <= 1.0):
            return Allocation(self._full(self._D * g), tau.copy(), True, 0)
        if self.unlimited:                          # rank-deficient and unlimited: least squares
            f = self._full(self._D * g)
            achieved = self.B @ f
            return Allocation(f, achieved, bool(np.linalg.norm(self._S * (achieved - tau)) <= FEASIBLE_TOL), 0)
        g, iterations, converged, w = self._newton(t, self._mu)
        if not converged:
            g, iterations, converged = self._continuation(t, iterations)
        g = g.ravel()
        f = self._full(self._D * g)
        achieved = self.B @ f
        feasible = bool(np.linalg.norm(self._S * (achieved - tau)) <= FEASIBLE_TOL)
        return Allocation(f, achieved, feasible, iterations, converged)

    def saturate(self, tau):
        """The generalized force the layout delivers for ``tau`` once its set-points are reached:
        ``tau`` itself when feasible, else the nearest feasible force in the W norm (what a
        controller that knows its limits takes as its command)."""
        a = self.allocate(tau)
        return np.asarray(tau, dtype=float).copy() if a.feasible else a.tau

    def saturated(self, allocation):
        """True when ``allocation`` is at the capability: the command was infeasible, or a thruster
        is set to at least SATURATED_AT of its maximum thrust (a command the controller saturated
        itself arrives on the boundary and is met, with thrusters at full thrust)."""
        if not allocation.feasible:
            return True
        T = np.hypot(allocation.f[0::2], allocation.f[1::2])
        if self._cols is not None:                  # failed thrusters (capacity 0) do not count
            if len(self._active) == 0:
                return True
            T, t_max = T[self._active], self.t_max[self._active]
            return bool(np.max(T / t_max) >= SATURATED_AT)
        return bool(np.max(T / self.t_max) >= SATURATED_AT)

    def power(self, thrust):
        """Brake power per thruster [W] for signed thrusts ``thrust`` [N]: P_B (|T| / T_max)^1.5
        (T_max of the layout, whatever the capacity scale)."""
        return self.layout.p_max * (np.abs(thrust) / self.layout.t_max) ** 1.5


# ---- the dual's Newton (Allocator._newton): one source, run as it is or compiled ---------------------
# Written for numba as well as for Python (floats, preallocated arrays, no Python objects):
# dpcosim.kernels.compiled() gives the compiled twin of this very source (same float operations in
# the same order, no fast-math: the same bits). Thruster i: A_i = T_i [[s0, 0], [0, s0], [ay, ax]]
# (ay = -y_i s2, ax = x_i s2, S = diag(s0, s0, s2)), so v_i = A_i^T w and A_i g_i are a few products.
def _dual(geom, s0, w0, w1, w2, t, mu, g, pieces):
    """D(w) for the weight ``mu`` (Allocator class docstring); g_i = v_i / max(1, |v_i|) into ``g``
    (n, 2) and (vx, vy, |v|) per thruster into ``pieces`` (n, 3). ``geom`` (n, 3): (T_i, ay_i, ax_i)
    (rows indexed g[i]: arrays or lists of lists)."""
    D = w0 * t[0] + w1 * t[1] + w2 * t[2] - 0.5 * mu * (w0 * w0 + w1 * w1 + w2 * w2)
    for i in range(len(geom)):
        T, ay, ax = geom[i]
        vx = T * (s0 * w0 + ay * w2)
        vy = T * (s0 * w1 + ax * w2)
        nv = math.sqrt(vx * vx + vy * vy)
        gi, pi = g[i], pieces[i]
        if nv > 1.0:
            D -= nv - 0.5
            gi[0] = vx / nv
            gi[1] = vy / nv
        else:
            D -= 0.5 * nv * nv
            gi[0] = vx
            gi[1] = vy
        pi[0] = vx
        pi[1] = vy
        pi[2] = nv
    return D


def dual_newton(geom, s0, t, mu, w, tol, max_iter, g, pieces, g2, pieces2):
    """Maximise the dual D(w) for the weight ``mu`` by Newton's method with backtracking (Allocator
    class docstring) from ``w`` (3,). Each of at most ``max_iter`` iterations first tests the
    gradient, |t - mu w - sum A_i g_i| <= tol (1 + |t|) (converged, after the steps taken so far),
    then takes one Newton step, backtracking (halving) until the dual rises by at least 1e-4 a r.d
    (Armijo). ``geom`` (n, 3): (T_i, ay_i, ax_i); ``t`` (3,) the weighted command; ``g``, ``g2`` (n,
    2) and ``pieces``, ``pieces2`` (n, 3) work space. Arrays, or (where the reference runs as it is)
    tuples and lists of Python floats: the same numbers, faster in Python. Returns
    (g (n, 2), iterations (the Newton steps taken), converged, w0, w1, w2)."""
    n = len(geom)
    w0, w1, w2 = w[0], w[1], w[2]
    Dw = _dual(geom, s0, w0, w1, w2, t, mu, g, pieces)
    scale = tol * (1.0 + math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]))
    for iteration in range(1, max_iter + 1):
        # gradient t - mu w - sum A_i g_i, and K = mu I + sum A_i H_i A_i^T (the -Hessian),
        # H_i = I below the limit, (I - v^ v^T) / |v| at it
        r0, r1, r2 = t[0] - mu * w0, t[1] - mu * w1, t[2] - mu * w2
        k00 = k11 = k22 = mu
        k01 = k02 = k12 = 0.0
        for i in range(n):
            T, ay, ax = geom[i]
            gx, gy = g[i]
            vx, vy, nv = pieces[i]
            # A_i g = T (s0 gx, s0 gy, ay gx + ax gy)
            r0 -= T * s0 * gx
            r1 -= T * s0 * gy
            r2 -= T * (ay * gx + ax * gy)
            # A_i A_i^T = T^2 [[s0^2, 0, s0 ay], [0, s0^2, s0 ax], [., ., ay^2 + ax^2]]
            c = T * T
            p00, p11, p22 = s0 * s0, s0 * s0, ay * ay + ax * ax
            p01, p02, p12 = 0.0, s0 * ay, s0 * ax
            if nv > 1.0:
                c /= nv
                ux, uy = vx / nv, vy / nv             # q = A_i v^ / T = (s0 ux, s0 uy, ay ux + ax uy)
                q0, q1, q2 = s0 * ux, s0 * uy, ay * ux + ax * uy
                p00 -= q0 * q0
                p11 -= q1 * q1
                p22 -= q2 * q2
                p01 -= q0 * q1
                p02 -= q0 * q2
                p12 -= q1 * q2
            k00 += c * p00
            k11 += c * p11
            k22 += c * p22
            k01 += c * p01
            k02 += c * p02
            k12 += c * p12
        if math.sqrt(r0 * r0 + r1 * r1 + r2 * r2) <= scale:
            return g, iteration - 1, True, w0, w1, w2
        # K dw = r by Cramer's rule (K symmetric positive definite, 3 x 3)
        c00 = k11 * k22 - k12 * k12
        c01 = k02 * k12 - k01 * k22
        c02 = k01 * k12 - k02 * k11
        det = k00 * c00 + k01 * c01 + k02 * c02
        c11 = k00 * k22 - k02 * k02
        c12 = k01 * k02 - k00 * k12
        c22 = k00 * k11 - k01 * k01
        d0 = (c00 * r0 + c01 * r1 + c02 * r2) / det
        d1 = (c01 * r0 + c11 * r1 + c12 * r2) / det
        d2 = (c02 * r0 + c12 * r1 + c22 * r2) / det
        slope = r0 * d0 + r1 * d1 + r2 * d2
        a = 1.0
        while True:
            x0, x1, x2 = w0 + a * d0, w1 + a * d1, w2 + a * d2
            D2 = _dual(geom, s0, x0, x1, x2, t, mu, g2, pieces2)
            if D2 >= Dw + 1e-4 * a * slope or a < 1e-10:
                break
            a *= 0.5
        step = a * math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if a < 1e-10 or step <= 1e-14 * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2):
            return g, iteration, True, w0, w1, w2    # no ascent left at double precision: optimal
        w0, w1, w2, Dw = x0, x1, x2, D2
        g, g2 = g2, g
        pieces, pieces2 = pieces2, pieces
    return g, max_iter, False, w0, w1, w2


_kernels.register(dual_newton, _dual)      # its compiled twin: this source, the same bits (dpcosim/kernels.py)


def axis_capacity(allocator, tol=1e-6):
    """Largest pure surge force, pure sway force and pure yaw moment (the other two components
    zero) the allocator can deliver [N, N, N m], by bisection on feasibility (relative ``tol``)."""
    t_sum = float(np.sum(allocator.t_max))
    arm = float(np.max(np.abs(allocator.layout.positions)))
    out = []
    for axis, hi in ((0, t_sum), (1, t_sum), (2, t_sum * arm)):
        lo, e = 0.0, np.zeros(3)
        while hi - lo > tol * hi:
            mid = 0.5 * (lo + hi)
            e[axis] = mid
            if allocator.allocate(e).feasible:
                lo = mid
            else:
                hi = mid
        out.append(lo)
    return np.array(out)


# ---- dynamics ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Dynamics:
    """First-order thrust lag and rate limits of the thrusters (module docstring).

    Parameters
    ----------
    t_lag : float
        Thrust time constant [s] (0: no lag).
    thrust_rate : float
        Largest |dT/dt| as a fraction of T_max per second [1/s] (inf: none).
    azimuth_rate : float
        Largest |da/dt| [rad/s] (inf: the azimuth takes its set-point at once).
    """

    t_lag: float = 1.0
    thrust_rate: float = 0.1
    azimuth_rate: float = 0.2

    def __post_init__(self):
        for name in ("t_lag", "thrust_rate", "azimuth_rate"):
            v = getattr(self, name)
            if not v >= 0 or (name != "t_lag" and v == 0) or (name == "t_lag" and math.isinf(v)):
                raise ValueError(f"{name} = {v!r}: t_lag must be finite >= 0, rates > 0 (inf: none)")

    @property
    def instantaneous_thrust(self):
        return self.t_lag == 0.0 and math.isinf(self.thrust_rate)

    @property
    def instantaneous_azimuth(self):
        return math.isinf(self.azimuth_rate)


def wrap(a):
    """Angle(s) wrapped to (-pi, pi] (gnc.ssa for arrays)."""
    w = np.mod(np.asarray(a, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    return np.where(w <= -math.pi, w + 2.0 * math.pi, w)


def set_points(f, azimuth):
    """Signed thrust and azimuth set-points (n,) for forces ``f`` (2n,) [N], turning each thruster
    by at most 90 deg from its current ``azimuth`` [rad] (astern thrust instead of a longer turn;
    a thruster with no force to give keeps its azimuth)."""
    fx, fy = f[0::2], f[1::2]
    T = np.hypot(fx, fy)
    a = np.where(T > 0.0, np.arctan2(fy, fx), azimuth)
    turn = wrap(a - azimuth)
    back = np.abs(turn) > 0.5 * math.pi
    a = np.where(back, wrap(a + math.pi), a)
    return np.where(back, -T, T), a


def respond(thrust, azimuth, T_ref, a_ref, dyn):
    """Thruster state at a communication point after its instantaneous part: the set-points are
    taken at once where there is no lag / rate limit, else the state is kept (continuous)."""
    thrust = T_ref.copy() if dyn.instantaneous_thrust else thrust
    azimuth = a_ref.copy() if dyn.instantaneous_azimuth else azimuth
    return thrust, azimuth


def advance(thrust, azimuth, T_ref, a_ref, t_max, dyn, h):
    """Thruster state after ``h`` [s] with the set-points held (exact for these dynamics).

    Thrust: dT/dt = clip((T_ref - T) / t_lag, -R, R), R = thrust_rate T_max (a ramp at the rate
    limit until the lag's own rate falls below it, then the exponential; a pure rate limiter when
    t_lag = 0). Azimuth: turns at azimuth_rate until it reaches its set-point.
    """
    thrust, azimuth = respond(thrust, azimuth, T_ref, a_ref, dyn)
    if not dyn.instantaneous_azimuth:
        turn = wrap(a_ref - azimuth)
        step = np.clip(turn, -dyn.azimuth_rate * h, dyn.azimuth_rate * h)
        azimuth = wrap(azimuth + step)
    if not dyn.instantaneous_thrust:
        R = dyn.thrust_rate * t_max
        e = T_ref - thrust
        sign, mag = np.sign(e), np.abs(e)
        if dyn.t_lag == 0.0:
            mag = np.maximum(mag - R * h, 0.0)
        elif math.isinf(dyn.thrust_rate):         # the lag alone
            mag = mag * math.exp(-h / dyn.t_lag)
        else:
            knee = R * dyn.t_lag                    # |e| below which the lag is slower than R
            # time on the ramp: 0 below the knee; an unlimited thruster (R = knee = inf) has none, and
            # max(., 0) keeps it from computing -inf / inf (a RuntimeWarning at every step)
            t_ramp = np.maximum(mag - knee, 0.0) / np.where(R > 0, R, 1.0)
            ramp_only = t_ramp >= h
            after_ramp = np.minimum(mag, knee) * np.exp(-(h - np.minimum(t_ramp, h)) / dyn.t_lag)
            mag = np.where(ramp_only, mag - R * h, after_ramp)
        thrust = T_ref - sign * mag
    return thrust, azimuth


def delivered(thrust, azimuth, layout):
    """Generalized force [N, N, N m] of signed thrusts at azimuths: B f, f_i = T_i (cos a_i, sin a_i)."""
    f = np.empty(2 * layout.n)
    f[0::2] = thrust * np.cos(azimuth)
    f[1::2] = thrust * np.sin(azimuth)
    return configuration_matrix(layout) @ f
