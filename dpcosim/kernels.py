"""Compiled (numba) kernels for the hot loops, with the numpy code as reference and fallback (issue 16).

The numpy functions of dpcosim (fuzzy.FuzzyBasis.xi, bcfaa.theta_step_inplace,
predictor.Predictor._end_state / _inputs_range / update, predictor.bcfaa_theta_step and
bcfaa_compensated, vessel.step, environment.svd_load) are the reference. Each starts with a
two-line hook::

    if _kernels.ENABLED:
        return _kernels.<name>(...)

that hands the same arguments to a wrapper here, which calls the compiled kernel of
``_kernels_jit.py`` on plain arrays. With the kernels off, the numpy code runs as before.
tests/test_kernels.py holds every kernel to its reference (and the closed loops of the catalogue
systems compiled against numpy).

This module imports no physics module (issue 25 item 3; the standard library, numpy, numba and the
compiled module only, tests/test_kernels_loader.py): the physics modules import it, and whatever a
wrapper needs of theirs comes in as an argument (environment._kernel_inputs, the predictor's
``gauss_weights``, the predictor state's own class).

One source (issue 25 item 3). Where the reference can itself be numba's input (floats and numpy
arrays, ``math`` and ``np`` only), it is written once in its physics module, registered at import
(:func:`register`) and compiled as it is (:func:`compiled`): observer.observer_rk4,
thrusters.dual_newton and vessel.rk4. Where a composition of _kernels_jit.py calls such a reference
(the compensated command calls bcfaa.law_terms), the physics module links it under the name the
composition calls (:func:`link`), and the composition runs from :func:`linked`, the copy of
_kernels_jit.py that imports the reference's twin under that name. Their source goes through the
same content-addressed cache as _kernels_jit.py (below), so an FMU's fresh extraction folder costs
no compilation. The kernels of
_kernels_jit.py remain where the reference's bits are those of numpy's vectorised exp, pairwise
sums or BLAS, which numba's own exp, sum and ``@`` do not reproduce (docs/performance.md, "One
source per kernel", lists every kernel, its reference and its copies).

The kernels give the reference's bits: they repeat its float arithmetic in its order and call
numpy's own routines where it does (its float64 exp loop and the dgemv / ddot / dgemm of its BLAS,
found by :func:`_find_routines`). This includes the predictor's horizons: the reference multiplies
by a dense O(m^2) kernel (70 % zeros); the default, exact mode replays the BLAS kernel's own
fused multiply-add lanes on that kernel's non-zero, block-Toeplitz part (_jit.horizon_lanes,
verified against the BLAS at load), so it reads O(m) numbers and gives numpy's bits. The opt-in
fast mode computes the horizons by an O(m) recursion instead (equal to rounding only; slightly
faster; docs/performance.md).

Switches
--------
``DPCOSIM_NUMBA=0`` (also ``false``, ``no``, ``off``) in the environment before dpcosim is imported:
numpy only. Otherwise compiled, in exact mode (``EXACT``; ``DPCOSIM_NUMBA=exact`` says so
explicitly); ``DPCOSIM_NUMBA=fast``: compiled, fast horizons. Without numba installed (it is the optional extra ``pip install -e ".[fast]"``) the
numpy code runs too. ``ENABLED`` says which; ``REASON`` why not. ``ENABLED`` is read on every call,
so a test may switch it at run time.

Start-up and numba's on-disk cache
----------------------------------
numba compiles a kernel on its first call (~1-2 s each, several seconds in all) and caches the
machine code on disk, keyed on the source file's *path* and modification time. An FMU's copy of
dpcosim lives wherever the host extracted the FMU (FMPy: a new temporary folder per instance), so
a cache next to it would never be found again. This loader therefore copies ``_kernels_jit.py``
once to a content-addressed folder, ``<root>/dpcosim-kernels/<sha256[:16]>/``, with a fixed
modification time, and imports it from there: every FMU, every host and every process with the
same kernel source finds the same compiled code. ``<root>`` is ``$NUMBA_CACHE_DIR`` when set (numba
then also keeps its cache files there), else ``$XDG_CACHE_HOME`` or ``~/.cache``, else the temporary
folder. All FMUs of one process share the one imported module (same content, same name).
"""

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ENABLED = False
#: exact mode (the default; ``DPCOSIM_NUMBA=fast`` turns it off): the predictor's horizons with
#: numpy's bits too (the BLAS kernel's lanes replayed), else the fast recursion
EXACT = True
REASON = ""
_jit = None
ROUTINES = np.zeros(7, dtype=np.int64)
_IW = np.zeros(5, dtype=np.int64)
_SOURCE = Path(__file__).with_name("_kernels_jit.py")
_JIT_SOURCE = b""           # its text, read once at load (linked() builds on it)
_STAMP = 946684800          # 2000-01-01: a fixed mtime, so every copy has numba's same source stamp


def cache_roots():
    """Candidate folders for the kernel copy, in order of preference."""
    roots = []
    if os.environ.get("NUMBA_CACHE_DIR"):
        roots.append(Path(os.environ["NUMBA_CACHE_DIR"]))
    roots.append(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"))
    roots.append(Path(tempfile.gettempdir()) / f"dpcosim-{os.getuid() if hasattr(os, 'getuid') else 'user'}")
    return roots


def _install(source):
    """Path of the content-addressed copy of the kernel source (written once, atomically)."""
    digest = hashlib.sha256(source).hexdigest()[:16]
    last = None
    for root in cache_roots():
        folder = root / "dpcosim-kernels" / digest
        path = folder / f"dpcosim_kernels_{digest}.py"
        try:
            if not (path.is_file() and path.read_bytes() == source):
                folder.mkdir(parents=True, exist_ok=True)
                tmp = folder / f".{os.getpid()}.tmp"
                tmp.write_bytes(source)
                os.utime(tmp, (_STAMP, _STAMP))
                os.replace(tmp, path)
            return path, f"dpcosim_kernels_{digest}"
        except OSError as exc:
            last = exc
    raise OSError(f"no writable folder for the kernel cache ({last})")


def _load(source=None):
    """Import the content-addressed copy of ``source`` (bytes; default: _kernels_jit.py's)."""
    source = _SOURCE.read_bytes() if source is None else source
    path, name = _install(source)
    mod = sys.modules.get(name)
    if mod is None:
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[name]
            raise
    return mod


def _start_numba(mod):
    """Initialise numba's CPU target now (a first call of a trivial cached kernel), without letting
    it import scipy.linalg.

    On its first compilation or cache load in a process numba imports its numpy implementations,
    and one of them (numba.np.arraymath) probes for BLAS by importing scipy.linalg.cython_blas:
    0.3-0.4 s of the ~1 s a cached start costs, for a BLAS that no kernel here uses. With the
    module name mapped to None the probe fails at once (Python does not import the parents of a
    module whose entry is None); the probe's flag is then set to what it would have found, and
    numba's linear algebra still imports scipy when some other code of the process needs it.
    """
    key = "scipy.linalg.cython_blas"
    if key in sys.modules:              # already imported: nothing to save
        mod.warm()
        return
    sys.modules[key] = None
    try:
        mod.warm()
    finally:
        if sys.modules.get(key, 0) is None:
            del sys.modules[key]
    try:
        import numba.np.arraymath as arraymath
        arraymath._HAVE_BLAS = importlib.util.find_spec("scipy") is not None
    except Exception:                   # a numba without that flag: nothing to restore
        pass


def _wanted():
    return os.environ.get("DPCOSIM_NUMBA", "1").strip().lower() not in ("0", "false", "no", "off")


def _exact_wanted():
    return os.environ.get("DPCOSIM_NUMBA", "1").strip().lower() != "fast"


def _find_routines():
    """Addresses of numpy's own float64 exp inner loop and of the BLAS numpy calls (cblas_dgemv,
    cblas_ddot, cblas_dgemm of its OpenBLAS), as an int64 array for the kernels (_kernels_jit,
    "numpy's own routines"); 0 for what is not found, where the kernels then use their own loops.

    The exp loop is the one numpy's float64 exp dispatches to (the ufunc's registered loop for
    "d->d"; PyUFuncObject's ``functions``, ``data``, ``ntypes`` and ``types`` fields); the BLAS is
    the library numpy's wheel bundles (``numpy.libs/libscipy_openblas*``, 64-bit integers), the
    one its matmul and dot call. Each is checked against numpy on sample data before use."""
    import ctypes
    import glob

    fp = np.zeros(7, dtype=np.int64)
    try:
        u = np.exp
        base = id(u)
        # PyUFuncObject: PyObject_HEAD (16 bytes), int nin, nout, nargs, identity, then the
        # functions and data arrays and int ntypes; read only when nin, nout and ntypes agree
        nin, nout, nargs = (ctypes.c_int * 3).from_address(base + 16)
        ntypes = ctypes.c_int.from_address(base + 48).value
        if (nin, nout, nargs) == (u.nin, u.nout, u.nargs) == (1, 1, 2) and ntypes == len(u.types):
            i = u.types.index("d->d")          # the loop numpy's float64 exp dispatches to
            functions = ctypes.c_void_p.from_address(base + 32).value
            data = ctypes.c_void_p.from_address(base + 40).value
            if functions:
                fp[0] = ctypes.c_void_p.from_address(functions + 8 * i).value or 0
                fp[1] = (ctypes.c_void_p.from_address(data + 8 * i).value or 0) if data else 0
    except Exception:
        fp[0] = fp[1] = 0
    try:
        libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas64_*"))
        if libs:
            lib = ctypes.CDLL(libs[0])
            for k, name in ((2, "scipy_cblas_dgemv64_"), (3, "scipy_cblas_ddot64_"), (4, "scipy_cblas_dgemm64_")):
                fp[k] = ctypes.cast(getattr(lib, name), ctypes.c_void_p).value or 0
            fp[5] = 1 if fp[2] else 0        # the horizon's dgemv replayed (_jit.horizon_lanes), checked below
            fp[6] = 1 if fp[2] else 0        # the horizon's dgemv on trimmed columns (_jit.horizon_product), checked below
    except Exception:
        fp[2:] = 0
    return fp


def _lanes_arrays(big):
    """What _jit.horizon_lanes reads instead of the horizon matrix ``big`` (Predictor._big,
    [Phi^l | K_w[l] | K[l, :]] in row block l): its first 7 columns (padded to 8) and one reversed
    copy R (4, 3 N + 8) of the block-Toeplitz part, R[q, 3 (N - 1 - i) + c] = G[i][q, c]. Every
    entry is checked bit for bit against ``big`` (and the zeros right of each block's K[l, :l]);
    a matrix without that structure gets empty arrays (horizon_lanes then takes the BLAS path)."""
    rows, cols = big.shape
    N = (cols - 7) // 3
    none = (np.zeros((0, 8)), np.zeros((0, 8)))
    if cols != 7 + 3 * N or rows < 4 * (N + 1):
        return none
    P8 = np.zeros((rows, 8))
    P8[:, :7] = big[:, :7]
    R = np.zeros((4, 3 * N + 8))
    for i in range(N):
        R[:, 3 * (N - 1 - i): 3 * (N - i)] = big[4 * (i + 1): 4 * (i + 2), 7:10]
    bits = lambda a: np.ascontiguousarray(a).view(np.int64)
    for l in range(N + 1):
        blk = big[4 * l: 4 * l + 4]
        if not (np.array_equal(bits(blk[:, 7: 7 + 3 * l]), bits(R[:, 3 * (N - l): 3 * N]))
                and not np.any(blk[:, 7 + 3 * l:])):
            return none
    return P8, R


def _lanes_replay_ok(fp, rng):
    """_jit.horizon_lanes against the BLAS's own product on a random block-Toeplitz matrix of the
    horizon's shape, every horizon length, random (8 decades), zero and negative-zero vectors."""
    big, N = _random_horizon_matrix(rng)
    P8, R = _lanes_arrays(big)
    if R.shape[0] != 4:
        return False
    for m in range(1, N + 1):
        rows, cols = 4 * (m + 1), 7 + 3 * m
        for vec in (rng.normal(size=cols) * 10.0 ** rng.uniform(-4, 4, cols), rng.normal(size=cols),
                    np.zeros(cols), -np.zeros(cols)):
            ref = np.empty(rows)
            got = np.empty(rows)
            _jit.gemv_rows(fp, big, 0, big.shape[1], rows, cols, vec, ref)
            _jit.horizon_lanes(fp, big, P8, R, big.shape[1], m, vec, got)
            if not np.array_equal(ref.view(np.int64), got.view(np.int64)):
                return False
    return True


def _random_horizon_matrix(rng, N=41):
    """A random matrix of the horizon's shape and structure, [Phi^m | K_w | K] with K block-Toeplitz
    (row block l non-zero in its first 7 + 3 l columns), entries over 6 decades; returns (big, N)."""
    G = rng.normal(size=(N, 4, 3)) * 10.0 ** rng.uniform(-3, 3, (N, 4, 3))
    big = np.zeros((4 * (N + 1), 7 + 3 * N))
    big[:, :7] = rng.normal(size=(4 * (N + 1), 7))
    for l in range(1, N + 1):
        for j in range(l):
            big[4 * l: 4 * l + 4, 7 + 3 * j: 10 + 3 * j] = G[l - 1 - j]
    return big, N


def _trimmed_product_ok(fp, rng):
    """_jit.horizon_product (the BLAS on each group of blocks' leading columns) against the BLAS's
    full product, every horizon length of a random block-Toeplitz matrix: the fallback of the lanes
    replay keeps numpy's bits only where the BLAS kernel's blocking is the one measured here; where
    it is not, the exact mode takes the full product (fp[6] = 0)."""
    big, N = _random_horizon_matrix(rng)
    for m in range(1, N + 1):
        rows, cols = 4 * (m + 1), 7 + 3 * m
        for vec in (rng.normal(size=cols) * 10.0 ** rng.uniform(-4, 4, cols), np.zeros(cols), -np.zeros(cols)):
            ref = np.empty(rows)
            got = np.empty(rows)
            _jit.gemv_rows(fp, big, 0, big.shape[1], rows, cols, vec, ref)
            _jit.horizon_product(fp, big, big.shape[1], m, vec, got, _jit.HORIZON_GROUP)
            if not np.array_equal(ref.view(np.int64), got.view(np.int64)):
                return False
    return True


def _check_routines(fp):
    """Keep only the routines that reproduce numpy on sample data (else 0: the kernels' own loops)."""
    rng = np.random.default_rng(16)
    iw = np.zeros(5, dtype=np.int64)
    try:
        x = -rng.uniform(0.0, 3.0, (6, 5)) ** 2
        out = np.empty((6, 5))
        if fp[0]:
            _jit.np_exp(fp, x, out, iw)
            if not np.array_equal(out, np.exp(x)):
                fp[0] = fp[1] = 0
        if fp[2] and fp[3] and fp[4]:
            A = rng.normal(size=(40, 37))
            v = rng.normal(size=37)
            y = np.empty(40)
            _jit.gemv_rows(fp, A, 0, 37, 40, 37, v, y)
            B = rng.normal(size=(9, 4))
            Zt = rng.normal(size=(20, 4))
            C = np.empty((9, 20))
            _jit.gemm_nt(fp, B, 4, Zt, 4, 9, 20, 4, C)
            if not (np.array_equal(y, A @ v) and np.array_equal(C, B @ Zt.T)
                    and _jit.ddot(fp, 37, v, A[0]) == float(np.dot(v, A[0]))):
                fp[2:] = 0
            else:
                if fp[6] and not _trimmed_product_ok(fp, rng):
                    fp[6] = 0
                if fp[5] and not _lanes_replay_ok(fp, rng):
                    fp[5] = 0
        else:
            fp[2:] = 0
    except Exception:
        fp[:] = 0
    return fp


def set_enabled(flag, exact=None):
    """Switch the compiled kernels on or off at run time in this copy of dpcosim *and* in every
    FMU's private copy loaded in this process (``dp_<fmu>_lib.dpcosim.kernels``); a copy whose
    kernels could not be loaded stays off. ``exact`` (True / False; None: unchanged) switches the
    exact mode the same way. Returns the previous state of this copy. Used by the tests and
    benchmarks/run.py to run the implementations side by side in one process."""
    previous = ENABLED
    for name, mod in list(sys.modules.items()):
        if name == __name__ or name == "dpcosim.kernels" or name.endswith(".dpcosim.kernels"):
            if hasattr(mod, "_jit"):
                mod.ENABLED = bool(flag) and mod._jit is not None
                if exact is not None:
                    mod.EXACT = bool(exact)
    return previous


def status():
    """One line saying which implementation runs (for logs and benchmarks)."""
    if ENABLED:
        import numba
        mode = "exact mode: numpy's bits" if EXACT else "fast horizons"
        found = ", ".join(n for n, a in zip(("numpy exp loop", "", "dgemv", "ddot", "dgemm", "dgemv replayed on the horizon",
                                                  "dgemv on the horizon's trimmed columns"), ROUTINES) if n and a)
        return f"compiled kernels ({mode}; numpy routines: {found or 'none'}; numba {numba.__version__}, {_jit.__file__})"
    return f"numpy ({REASON})"


# ---- one source: a reference written for numba, compiled as it is -----------------------------------
_TWINS = {}
_SOURCES = {}
_LINKS = {}
_LINKED = None
_TWIN_HEADER = (b'"""Compiled twins of dpcosim references (written by dpcosim.kernels.compiled: do not edit)."""\n'
                b"import math\n\nimport numpy as np\nfrom numba import njit\n")


def twin_source(*functions):
    """The module source :func:`compiled` imports: each function's own source text (decorators
    dropped), ``@njit(cache=True)`` on each, after ``import math`` and ``import numpy as np``."""
    import inspect
    import textwrap

    parts = [_TWIN_HEADER]
    for f in functions:
        text = textwrap.dedent(inspect.getsource(f))
        lines = text.splitlines(keepends=True)
        while lines and lines[0].lstrip().startswith("@"):
            lines.pop(0)
        parts.append(b"\n\n@njit(cache=True)\n" + "".join(lines).encode())
    return b"".join(parts)


def register(function, *helpers):
    """Keep the source of ``function``, a reference written once in a physics module in the subset
    of Python that numba compiles (floats, ints, numpy arrays; no objects), which may call
    ``helpers`` (likewise) by name and use ``math`` and ``np`` (numpy) only; :func:`compiled` gives
    its compiled twin. Called by the physics module at import (its source files may be gone later:
    an FMU host may delete the folder it extracted the FMU to), and only then when the kernels are
    loaded."""
    if _jit is None:
        return
    try:
        _SOURCES[function] = twin_source(*helpers, function)
    except (OSError, TypeError):         # no source text (a .pyc-only install): the reference runs
        _SOURCES[function] = None


def link(name, function, *helpers):
    """Make ``function`` (a reference written once in its physics module, as for :func:`register`,
    with its ``helpers``) the kernel ``name`` that the compositions of _kernels_jit.py call (a
    placeholder of that name there says so): :func:`linked` gives the copy of _kernels_jit.py in
    which ``name`` is the compiled twin of ``function``. Called by the physics module at import;
    where the source cannot be read (a .pyc-only install) the compiled kernels are switched off in
    this copy (a composition cannot call the Python reference), with the reason."""
    global ENABLED, REASON
    if _jit is None:
        return
    register(function, *helpers)
    if _SOURCES.get(function) is None:
        ENABLED = False
        REASON = f"no source text of {function.__module__}.{function.__name__} for the compiled kernels: numpy fallback"
        return
    _LINKS[name] = function


def linked():
    """_kernels_jit.py with its links (:func:`link`): the source read at load with one line per link
    appended, ``from <the twin's module> import <function> as <name>``, written to the
    content-addressed cache and imported once per process like the twins (:func:`_load`). The twin's
    module name is its content address, so this copy's address changes with the reference's source
    and numba's cache never serves a composition compiled against another reference. Call it only
    when :data:`ENABLED`; the compositions that call a linked kernel run from here."""
    global _LINKED
    if _LINKED is None:
        lines = [_JIT_SOURCE, b"\n\n# ---- linked at load (dpcosim.kernels.link): references written once, compiled ----\n"]
        for name in sorted(_LINKS):
            function = _LINKS[name]
            lines.append(f"from {_load(_SOURCES[function]).__name__} import {function.__name__} as {name}\n".encode())
        _LINKED = _load(b"".join(lines))
    return _LINKED


def compiled(function):
    """The compiled twin of a :func:`register`-ed ``function``: its source and its helpers' in one
    module, written to the content-addressed kernel cache like _kernels_jit.py (:func:`_install`:
    every FMU's extracted copy finds the same numba cache) and imported once per process; numba
    compiles it without fast-math, so the twin makes the reference's float operations in its
    order: the same bits. ``function`` itself where no source was kept. Call it only when
    :data:`ENABLED`."""
    got = _TWINS.get(function)
    if got is None:
        source = _SOURCES.get(function)
        got = function if source is None else getattr(_load(source), function.__name__)
        _TWINS[function] = got
    return got


# ---- wrappers: the reference's arguments in, the kernel's plain arrays out ------------------------
def xi(basis, x):
    """fuzzy.FuzzyBasis.xi."""
    out = np.empty(basis.size)
    _jit.basis(np.asarray(x, dtype=float), basis._scale, basis.centres, float(basis.width), out, ROUTINES, _IW)
    return out


def theta_step(theta, xis, coefs, h):
    """eq. 30 in place: theta[:, j] -= (xis[j] coefs[j]) h, coefs[j] = gamma_j z2_j (floats)."""
    # theta is column-major (bcfaa.initial_theta): theta.T is the C-contiguous (3, N) the kernel wants
    _jit.theta_step(theta.T, xis[0], xis[1], xis[2], coefs[0], coefs[1], coefs[2], float(h))
    return theta


def _vessel_arrays(params):
    got = params.__dict__.get("_kernel_arrays")
    if got is None:
        got = (np.ascontiguousarray(params._Minv, dtype=float), np.ascontiguousarray(params._D, dtype=float),
               np.array(params._d_quad_list), np.array(params._bias_list))
        object.__setattr__(params, "_kernel_arrays", got)
    return got


def vessel_step(x, u, n, dt, params, rk4):
    """vessel.step's RK4 (n substeps of dt): the compiled twin of ``rk4`` (vessel.rk4, one source) on
    float64 arrays (so that one compiled signature serves every caller)."""
    Minv, D, q, b = _vessel_arrays(params)
    return compiled(rk4)(np.asarray(x, dtype=float), np.asarray(u, dtype=float), int(n), float(dt), Minv, D, q, b)


_SVD = {}


def _svd_constants(p, inputs):
    """The parameter-only numbers of environment.wind_load / wave_load / current_load, each computed
    by the reference's own expression (same operations, same order), and the Isherwood table;
    ``inputs(p)`` gives what they take from environment.py (environment._kernel_inputs)."""
    try:
        got = _SVD.get(p)
        hashable = True
    except TypeError:
        got, hashable = None, False
    if got is not None:
        return got
    (cxw, cyw, cnw), G, gamma_deg, (cx_tab, cy_tab, cn_tab) = inputs(p)
    beta = math.radians(p.wind_direction_deg)
    vn, ve = -p.wind_speed * math.cos(beta), -p.wind_speed * math.sin(beta)
    qw = 0.5 * p.rho_water * p.L * p.wave_amplitude**2
    qwn = qw
    if p.wave_drift_g:                     # the dimensional eq. 36, as environment.wave_load does it
        qw = qw * G
        qwn = qw * p.L
    qc = 0.5 * p.rho_water * p.current_speed**2
    A_Tc, A_S = p.B * p.draft, p.L * p.draft
    c = np.array([
        vn, ve, 0.5 * p.rho_air, p.A_T, p.A_L, p.L,
        math.radians(p.wave_direction_deg), qw * cxw, qw * cyw, qwn * cnw,
        math.radians(p.current_direction_deg),
        -qc * A_Tc * p.current_cx, -qc * A_S * p.current_cy, -qc * A_Tc * p.L * p.current_cn,
    ])
    got = (c, np.ascontiguousarray(gamma_deg, dtype=float), np.ascontiguousarray(cx_tab),
           np.ascontiguousarray(cy_tab), np.ascontiguousarray(cn_tab))
    if hashable:
        if len(_SVD) > 64:
            _SVD.clear()
        _SVD[p] = got
    return got


def svd_load(eta, nu, p, inputs):
    """environment.svd_load; ``inputs`` as for :func:`_svd_constants`."""
    c, g, cx, cy, cn = _svd_constants(p, inputs)
    return _jit.svd_load(np.asarray(eta, dtype=float), np.asarray(nu, dtype=float), c, g, cx, cy, cn)


def _predictor_arrays(pred):
    got = pred.__dict__.get("_kernel_arrays")
    if got is None:
        got = (np.ascontiguousarray(pred.Phi), np.ascontiguousarray(pred.Gamma),
               np.ascontiguousarray(pred._PhiC), np.ascontiguousarray(pred._GammaC),
               np.ascontiguousarray(pred.gauss_weights, dtype=float),
               np.ascontiguousarray(pred.Phi[1:, 1:]), np.ascontiguousarray(pred.Gamma[1:, :]),
               np.ascontiguousarray(pred.lag, dtype=np.int64), np.ascontiguousarray(pred.n, dtype=np.int64),
               np.ascontiguousarray(pred.levels, dtype=np.int64), np.ascontiguousarray(pred.Gamma_nu_inv),
               pred._big) + _lanes_arrays(pred._big)
        pred.__dict__["_kernel_arrays"] = got
    return got


def end_state(pred, eta, nu, U, w):
    """Predictor._end_state: numpy's bits in exact mode (the default) and for one step, else (fast
    mode) the recursion (equal to rounding)."""
    arrays = _predictor_arrays(pred)
    if not EXACT and U.shape[0] > 1:
        Phi, Gamma, PhiC, GammaC, gw = arrays[:5]
        return _jit.end_state_fast(Phi, Gamma, PhiC, GammaC, gw, pred.h, np.asarray(eta, dtype=float),
                                   np.asarray(nu, dtype=float), np.asarray(w, dtype=float),
                                   np.ascontiguousarray(U, dtype=float))
    return _jit.end_state(ROUTINES, arrays[11], arrays[12], arrays[13], arrays[2], arrays[3], arrays[4], pred.h, np.asarray(eta, dtype=float),
                          np.asarray(nu, dtype=float), np.asarray(w, dtype=float),
                          np.ascontiguousarray(U, dtype=float))


def inputs_range(pred, state, current, m0, m1):
    """Predictor._inputs_range."""
    lag = _predictor_arrays(pred)[7][m0:m1]
    return _jit.inputs_range(state.history, int(state.head), lag, np.asarray(current, dtype=float))


def _law_arrays(params):
    got = params.__dict__.get("_kernel_arrays")
    if got is None:
        f = lambda a: np.ascontiguousarray(a, dtype=float)
        b = params.basis
        got = (f(params.K1), f(params.K2), f(params.eta_d), f(params.M), f(params.D),
               f(b._scale), f(b.centres), float(b.width))
        object.__setattr__(params, "_kernel_arrays", got)
    return got


def bcfaa_compensated(pred, state, eta, nu, theta, ff, params, load=None):
    """predictor.bcfaa_compensated for ``future="hold"``: the same ``(tau, eta_p, nu_p, aux)``, in one
    kernel call (the known load w from the observer and the measured load, the filtered start
    state, the horizons, the basis and the law)."""
    arrays = _predictor_arrays(pred)
    K1, K2, eta_d, M, D, scale, centres, width = _law_arrays(params)
    ff = np.ascontiguousarray(ff, dtype=float)
    small = np.empty((13, 3))
    xi_p = np.empty((3, params.basis.size))
    # theta is column-major (bcfaa.initial_theta): its columns, the reference's np.dot operands, are
    # the contiguous rows of theta.T (a row-major theta is copied: the sums are then those of
    # contiguous vectors, equal to the reference's strided ddot to rounding)
    thetaT = theta.T if theta.flags.f_contiguous else np.ascontiguousarray(theta.T)
    linked().bcfaa_compensated(ROUTINES, _IW, EXACT, state.w_hat, state.nu_pred, bool(state.primed), pred.alpha,
                           arrays[10], state.x_hat, pred.beta, ff if load is None else np.ascontiguousarray(load, dtype=float),
                           pred.use_measured_load, state.history, int(state.head), arrays[7], arrays[8], arrays[9],
                           arrays[0], arrays[1], arrays[11], arrays[12], arrays[13], arrays[2], arrays[3], arrays[4], pred.h,
                           np.ascontiguousarray(eta, dtype=float), np.ascontiguousarray(nu, dtype=float), thetaT, ff,
                           K1, K2, eta_d, M, D, scale, centres, width, small, xi_p)
    z2 = small[7:10].tolist()
    aux = {"xi": [xi_p[0], xi_p[1], xi_p[2]], "z2": [tuple(r) for r in z2]}
    return small[0], small[1:4], small[4:7], aux


def predictor_update(pred, state, eta, nu, u_now, load=None):
    """Predictor.update: the same new PredictorState (of ``state``'s class)."""
    arrays = _predictor_arrays(pred)
    use = pred.use_measured_load and load is not None
    nu = np.ascontiguousarray(nu, dtype=float)
    load = np.ascontiguousarray(load, dtype=float) if use else nu
    history, head, w_hat, nu_pred, x_hat = _jit.predictor_update(
        ROUTINES, state.history, int(state.head), arrays[8], pred.alpha, arrays[10], state.w_hat, state.nu_pred,
        bool(state.primed), state.x_hat, pred.beta, np.ascontiguousarray(eta, dtype=float), nu,
        np.ascontiguousarray(u_now, dtype=float), load, use, arrays[0], arrays[1], arrays[11], arrays[12], arrays[13],
        arrays[2], arrays[3], arrays[4], pred.h)
    return type(state)(history=history, head=int(head), w_hat=w_hat, nu_pred=nu_pred, primed=True, x_hat=x_hat)


# ---- load (at the end: the routine checks above need the wrappers' helpers) ------------------------------
if _wanted():
    try:
        _JIT_SOURCE = _SOURCE.read_bytes()
        _jit = _load(_JIT_SOURCE)
        _start_numba(_jit)
        #: numpy's own exp loop and BLAS routines for the kernels (see _find_routines)
        ROUTINES = _check_routines(_find_routines())
        _IW = np.zeros(5, dtype=np.int64)
        ENABLED = True
        EXACT = _exact_wanted()
    except ImportError as exc:
        REASON = f"numba is not importable ({exc}): numpy fallback"
    except Exception as exc:       # an unusable cache folder, a broken numba: never fatal
        REASON = f"compiled kernels unavailable ({type(exc).__name__}: {exc}): numpy fallback"
else:
    REASON = "disabled by DPCOSIM_NUMBA"
