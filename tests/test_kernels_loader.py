"""The loader of the compiled kernels (dpcosim/kernels.py), in process and fast (issue 17).

tests/test_kernels.py holds each compiled kernel to its numpy reference, bit for bit. This file
holds the loading code around them to what docs/performance.md and the module's docstring promise:

* the kernel source is copied once to ``<root>/dpcosim-kernels/<sha256[:16]>/`` with a fixed
  modification time (2000-01-01), ``<root>`` being ``$NUMBA_CACHE_DIR``, else ``$XDG_CACHE_HOME`` or
  ``~/.cache``, else the temporary folder; an unwritable root is skipped, none writable is an
  OSError naming the cause;
* the switch ``DPCOSIM_NUMBA`` (0 / false / no / off: numpy; fast: the fast horizons);
* numpy's own routines are found at load (its float64 exp loop, the dgemv / ddot / dgemm of the
  OpenBLAS its wheel bundles: checked here by calling them through ctypes against numpy), each kept
  only if it reproduces numpy, else 0;
* the exact mode's horizon: the lanes replay (ROUTINES[5]) if it passes its check at load, else the
  trimmed product (ROUTINES[6]) if that passes, else numpy's full product; every path numpy's bits
  (forced here by monkeypatching the checks);
* ``status()`` names what runs, ``set_enabled`` switches every copy of the module in the process.

No test compiles anything (the kernels come from numba's cache, loaded once with the module).
"""

import ctypes
import datetime
import glob
import hashlib
import math
import os
import sys
import tempfile
import types
from pathlib import Path

import numpy as np
import pytest

from dpcosim import bcfaa, environment, kernels, predictor, vessel
from kernel_paths import describe, expected_paths, openblas_core

compiled = pytest.mark.skipif(kernels._jit is None, reason=f"no compiled kernels: {kernels.REASON}")
WHEEL_BLAS = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas64_*"))
JIT = kernels._jit                   # the loaded kernels (tests below may swap kernels._jit)
JIT_ROUTINES = kernels.ROUTINES.copy()   # what the load kept on this BLAS kernel
blas = pytest.mark.skipif(not WHEEL_BLAS, reason="numpy is not a wheel with its bundled OpenBLAS")

# 2000-01-01 00:00 UTC, the fixed stamp of the kernel copy (docs/performance.md: "a fixed modification time")
Y2000 = datetime.datetime(2000, 1, 1, tzinfo=datetime.timezone.utc).timestamp()


def bits(a):
    return np.ascontiguousarray(a).tobytes()


# ---- where the kernel source is copied -----------------------------------------------------------------
def test_cache_roots_in_documented_order(monkeypatch, tmp_path):
    tmp = Path(tempfile.gettempdir())
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    roots = kernels.cache_roots()
    assert roots[:2] == [tmp_path / "numba", tmp_path / "xdg"]
    assert len(roots) == 3 and roots[2].parent == tmp
    assert roots[2].name.startswith("dpcosim-") and roots[2].name.endswith(str(os.getuid()))
    # without NUMBA_CACHE_DIR (unset or empty) and XDG_CACHE_HOME (unset or empty): ~/.cache, then tmp
    for value in (None, ""):
        if value is None:
            monkeypatch.delenv("NUMBA_CACHE_DIR")
            monkeypatch.delenv("XDG_CACHE_HOME")
        else:
            monkeypatch.setenv("NUMBA_CACHE_DIR", value)
            monkeypatch.setenv("XDG_CACHE_HOME", value)
        assert kernels.cache_roots() == [Path.home() / ".cache", roots[2]]
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert kernels.cache_roots() == [tmp_path / "xdg", roots[2]]
    # a platform without os.getuid (Windows): still a folder of its own in the temporary folder
    monkeypatch.delattr(os, "getuid")
    last = kernels.cache_roots()[-1]
    assert last.parent == tmp and last.name.startswith("dpcosim-") and last != roots[2]


def test_install_copies_once_to_a_content_addressed_folder_with_a_fixed_stamp(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    source = b"X = 1\n"
    digest = hashlib.sha256(source).hexdigest()[:16]
    path, name = kernels._install(source)
    assert name == f"dpcosim_kernels_{digest}"
    assert path == tmp_path / "dpcosim-kernels" / digest / f"{name}.py"
    assert path.read_bytes() == source
    assert os.stat(path).st_mtime == Y2000
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]        # no temporary file left
    # found again: not rewritten (a new write would set the fixed stamp again)
    os.utime(path, (Y2000 + 60, Y2000 + 60))
    assert kernels._install(source) == (path, name)
    assert os.stat(path).st_mtime == Y2000 + 60
    # a damaged copy (same name, other content) is replaced
    path.write_bytes(b"X = 2\n")
    assert kernels._install(source) == (path, name)
    assert path.read_bytes() == source and os.stat(path).st_mtime == Y2000
    # another source: another folder
    other, other_name = kernels._install(b"X = 3\n")
    assert other.parent != path.parent and other_name != name and path.read_bytes() == source


def test_install_skips_an_unwritable_root_and_refuses_when_none_is_writable(monkeypatch, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker))              # mkdir below a file: OSError
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    path, _ = kernels._install(b"Y = 1\n")
    assert path.is_relative_to(tmp_path / "xdg" / "dpcosim-kernels")
    monkeypatch.setattr(kernels, "cache_roots", lambda: [blocker, blocker / "deeper"])
    with pytest.raises(OSError, match=r"^no writable folder for the kernel cache \(.*a_file") as err:
        kernels._install(b"Y = 1\n")
    assert "None" not in str(err.value)


def test_load_imports_the_copy_once_and_forgets_a_failed_import(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    src = tmp_path / "src.py"
    src.write_text("import itertools\nCOUNT = next(itertools.count(7))\n")
    monkeypatch.setattr(kernels, "_SOURCE", src)
    name = f"dpcosim_kernels_{hashlib.sha256(src.read_bytes()).hexdigest()[:16]}"
    try:
        mod = kernels._load()
        assert mod.__name__ == name and sys.modules[name] is mod and mod.COUNT == 7
        assert Path(mod.__file__).is_relative_to(tmp_path / "dpcosim-kernels")
        mod.COUNT = 8
        assert kernels._load() is mod and mod.COUNT == 8      # not executed again
    finally:
        sys.modules.pop(name, None)
    src.write_text("raise RuntimeError('broken kernel source')\n")
    bad = f"dpcosim_kernels_{hashlib.sha256(src.read_bytes()).hexdigest()[:16]}"
    with pytest.raises(RuntimeError, match="broken kernel source"):
        kernels._load()
    assert bad not in sys.modules
    # not only an Exception: whatever stops the import (here SystemExit) leaves no half module
    src.write_text("raise SystemExit(3)\n")
    stopped = f"dpcosim_kernels_{hashlib.sha256(src.read_bytes()).hexdigest()[:16]}"
    with pytest.raises(SystemExit):
        kernels._load()
    assert stopped not in sys.modules


# ---- numba's start without scipy's BLAS probe -------------------------------------------------------
def test_start_numba_hides_scipy_blas_only_during_the_first_call(monkeypatch):
    numba = pytest.importorskip("numba")
    import numba.np.arraymath as arraymath

    key = "scipy.linalg.cython_blas"
    seen = []

    def warm():
        seen.append(key in sys.modules and sys.modules[key] is None)

    monkeypatch.delitem(sys.modules, key, raising=False)
    monkeypatch.setattr(arraymath, "_HAVE_BLAS", None)
    kernels._start_numba(types.SimpleNamespace(warm=warm))
    assert seen == [True] and key not in sys.modules
    # the probe's flag: what it would have found (scipy is installed with the test extra)
    assert arraymath._HAVE_BLAS is True
    # already imported: left alone
    sentinel = types.ModuleType(key)
    monkeypatch.setitem(sys.modules, key, sentinel)
    seen.clear()
    kernels._start_numba(types.SimpleNamespace(warm=lambda: seen.append(sys.modules[key])))
    assert seen == [sentinel] and sys.modules[key] is sentinel
    # the first call put a real module in the entry's place: kept
    monkeypatch.delitem(sys.modules, key)
    kernels._start_numba(types.SimpleNamespace(warm=lambda: sys.modules.__setitem__(key, sentinel)))
    assert sys.modules[key] is sentinel
    # the first call removed the entry itself: nothing to restore, no error
    monkeypatch.delitem(sys.modules, key)
    kernels._start_numba(types.SimpleNamespace(warm=lambda: sys.modules.pop(key)))
    assert key not in sys.modules
    # a failing first call does not leave the module hidden
    monkeypatch.delitem(sys.modules, key, raising=False)

    def broken():
        raise RuntimeError("no CPU target")

    with pytest.raises(RuntimeError, match="no CPU target"):
        kernels._start_numba(types.SimpleNamespace(warm=broken))
    assert key not in sys.modules
    del numba


def test_start_numba_without_the_flag_is_harmless(monkeypatch):
    pytest.importorskip("numba")
    import numba.np.arraymath as arraymath

    monkeypatch.delattr(arraymath, "_HAVE_BLAS", raising=False)
    monkeypatch.setitem(sys.modules, "numba.np.arraymath", None)      # "a numba without that module"
    kernels._start_numba(types.SimpleNamespace(warm=lambda: None))


# ---- the switch ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("value, wanted, exact", [
    (None, True, True), ("1", True, True), ("exact", True, True), ("fast", True, False), (" Fast ", True, False),
    ("0", False, True), ("false", False, True), ("no", False, True), ("off", False, True), (" OFF ", False, True),
    ("False", False, True), ("yes", True, True)])
def test_switch_values(monkeypatch, value, wanted, exact):
    if value is None:
        monkeypatch.delenv("DPCOSIM_NUMBA", raising=False)
    else:
        monkeypatch.setenv("DPCOSIM_NUMBA", value)
    assert kernels._wanted() is wanted
    assert kernels._exact_wanted() is exact


# ---- numpy's routines, found and checked at load -------------------------------------------------------
# In a fresh process: the load runs there as it does for every user (and a wrong address read there
# fails this test instead of crashing the test process).
PROBE = r"""
import ctypes, glob, json, os, sys, types
import numpy as np
import dpcosim.kernels as k

out = {"enabled": k.ENABLED, "exact": k.EXACT, "reason": k.REASON, "routines": [int(a) for a in k.ROUTINES],
       "file": k._jit.__file__ if k._jit is not None else "", "status": k.status()}
fp = k._find_routines()
out["found"] = [int(a) for a in fp]
ranges = []
with open("/proc/self/maps") as f:
    for line in f:
        parts = line.split()
        if len(parts) >= 6 and "x" in parts[1] and "_multiarray_umath" in parts[5]:
            ranges.append([int(v, 16) for v in parts[0].split("-")])
out["exp_in_numpy"] = any(lo <= fp[0] < hi for lo, hi in ranges)
if out["exp_in_numpy"]:           # called only once known to be numpy's code
    loop = ctypes.CFUNCTYPE(None, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_ssize_t),
                            ctypes.POINTER(ctypes.c_ssize_t), ctypes.c_void_p)(int(fp[0]))
    x = -np.linspace(0.0, 9.0, 37) ** 1.5
    y = np.empty_like(x)
    loop((ctypes.c_void_p * 2)(x.ctypes.data, y.ctypes.data), (ctypes.c_ssize_t * 1)(x.size),
         (ctypes.c_ssize_t * 2)(8, 8), ctypes.c_void_p(int(fp[1]) or None))
    out["exp_bits"] = y.tobytes() == np.exp(x).tobytes()
libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas64_*"))
out["symbols"] = []
if libs:
    lib = ctypes.CDLL(libs[0])
    out["symbols"] = [ctypes.cast(getattr(lib, s), ctypes.c_void_p).value
                      for s in ("scipy_cblas_dgemv64_", "scipy_cblas_ddot64_", "scipy_cblas_dgemm64_")]
real = glob.glob
glob.glob = lambda pattern: []                          # no bundled OpenBLAS
out["no_blas"] = [int(a) for a in k._find_routines()]
glob.glob = lambda pattern: [sys.argv[1]]               # a file that is no library
out["bad_blas"] = [int(a) for a in k._find_routines()]
glob.glob = real
print(json.dumps(out))
"""


@compiled
@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="no /proc/self/maps")
def test_a_fresh_process_finds_and_keeps_numpys_routines(monkeypatch):
    import json
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "DPCOSIM_NUMBA"}
    r = subprocess.run([sys.executable, "-c", PROBE, __file__], capture_output=True, text=True,
                       cwd=str(Path(__file__).resolve().parent.parent), env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["enabled"] is True and out["exact"] is True and out["reason"] == ""
    assert Path(out["file"]).parent.parent.name == "dpcosim-kernels"
    fp = out["found"]
    assert len(fp) == 7
    # the exp loop: code of numpy's _multiarray_umath computing numpy's exp bits; no data (NULL)
    assert out["exp_in_numpy"] and out["exp_bits"] and fp[1] == 0
    if WHEEL_BLAS:
        # the bundled OpenBLAS's cblas_dgemv, cblas_ddot, cblas_dgemm; the two horizon paths to check
        assert fp[2:5] == out["symbols"] and all(out["symbols"]) and fp[5:] == [1, 1]
        # the BLAS kept by the checks at load (it is numpy's on any kernel); the horizon paths kept
        # where this kernel must keep them (tests/kernel_paths.py), the status naming what was kept
        path = f"OpenBLAS core {openblas_core()}: {out['status']}"
        assert out["routines"][:5] == fp[:5], path
        for got, want in zip(out["routines"][5:], expected_paths()):
            assert want is None or got == int(want), path
        kept = "".join(name for name, flag in zip((", dgemv replayed on the horizon",
                                                   ", dgemv on the horizon's trimmed columns"), out["routines"][5:])
                       if flag)
        assert out["status"].startswith("compiled kernels (exact mode: numpy's bits; numpy routines: numpy exp loop, "
                                        f"dgemv, ddot, dgemm{kept}; numba "), path
    else:
        assert fp[2:] == [0] * 5
    # without the wheel's BLAS, or with a file that is no library: no BLAS, the exp loop kept
    assert out["no_blas"] == fp[:2] + [0] * 5 and out["bad_blas"] == fp[:2] + [0] * 5
    # in this process too, without touching memory: an object that is no ufunc, no BLAS: nothing
    monkeypatch.setattr(glob, "glob", lambda pattern: [])
    fake_np = types.SimpleNamespace(zeros=np.zeros, int64=np.int64, __file__=np.__file__,
                                    exp=types.SimpleNamespace(nin=1, nout=1, nargs=2, types=["d->d"]))
    monkeypatch.setattr(kernels, "np", fake_np)
    assert not kernels._find_routines().any()


@compiled
@blas
def test_find_routines_without_a_readable_exp_ufunc_keeps_the_blas(monkeypatch):
    fake_np = types.SimpleNamespace(**{n: getattr(np, n) for n in ("zeros", "int64", "__file__")})
    # an object whose header does not read as a ufunc with nin = 1, nout = 1, nargs = 2
    fake_np.exp = types.SimpleNamespace(nin=1, nout=1, nargs=2, types=["d->d"])
    monkeypatch.setattr(kernels, "np", fake_np)
    fp = kernels._find_routines()
    assert fp.dtype == np.int64 and fp.shape == (7,)
    assert fp[0] == 0 and fp[1] == 0 and (fp[2:5] == kernels.ROUTINES[2:5]).all() and fp[5] == fp[6] == 1
    fake_np.exp = object()                                   # no .nin at all: the exception path
    fp = kernels._find_routines()
    assert fp[0] == 0 and fp[1] == 0 and (fp[2:5] == kernels.ROUTINES[2:5]).all() and fp[5] == fp[6] == 1


# ---- the checks at load and the exact mode's fallback order ---------------------------------------
def _contract(name, check):
    real = getattr(JIT, name)

    def call(*args):
        assert check(*args), f"{name} called outside its contract"
        return real(*args)
    return call


def _contracts():
    """The kernels the load-time checks call, each checking first that it is called within its
    documented contract (the argument shapes, types and extents of its docstring in _kernels_jit):
    a kernel called outside it reads or writes memory it does not own. An AssertionError raised
    here is caught by _check_routines like any failing check (all routines 0)."""
    f64 = lambda *a: all(x.dtype == np.float64 and x.flags.c_contiguous for x in a)
    return {
        # out = exp(x), contiguous float64 of one shape; iw an int64 scratch of 5
        "np_exp": _contract("np_exp", lambda fp, x, out, iw: f64(x, out) and x.shape == out.shape
                            and iw.dtype == np.int64 and iw.size >= 5),
        # y[:rows] = A[:rows, :cols] @ x, A C-ordered with row stride lda from element off
        "gemv_rows": _contract("gemv_rows", lambda fp, A, off, lda, rows, cols, x, y: f64(A, x, y)
                               and 0 < cols <= lda and off + (rows - 1) * lda + cols <= A.size
                               and x.size >= cols and y.size >= rows),
        # C (M, N) = A (M, K; row stride lda) @ B.T, B (N, K; row stride ldb)
        "gemm_nt": _contract("gemm_nt", lambda fp, A, lda, B, ldb, M, N, K, C: f64(A, B, C) and K <= lda
                             and K <= ldb and (M - 1) * lda + K <= A.size and (N - 1) * ldb + K <= B.size
                             and C.shape == (M, N)),
        # numpy.dot of two contiguous float64 vectors of length n
        "ddot": _contract("ddot", lambda fp, n, a, b: f64(a, b) and n <= a.size and n <= b.size),
        # Z = big[:4 (m + 1), :7 + 3 m] @ vec, lda the row stride of big
        "horizon_product": _contract("horizon_product", lambda fp, big, lda, m, vec, Z, group: f64(big, vec, Z)
                                     and _horizon_fits(big, lda, m, vec, Z)),
        "horizon_lanes": _contract("horizon_lanes", lambda fp, big, P8, R, lda, m, vec, Z: f64(big, P8, R, vec, Z)
                                   and _horizon_fits(big, lda, m, vec, Z) and P8.shape[0] in (0, big.shape[0])),
    }


def _horizon_fits(big, lda, m, vec, Z):
    return (lda == big.shape[1] and big.shape[0] >= 4 * (m + 1) and big.shape[1] >= 7 + 3 * m
            and vec.size >= 7 + 3 * m and Z.size >= 4 * (m + 1))


def _jit_with(**overrides):
    """kernels._jit with some kernels replaced (a namespace: the real module is left alone), those
    the checks call wrapped in their contracts (_contracts)."""
    ns = types.SimpleNamespace(**{k: v for k, v in vars(JIT).items() if not k.startswith("__")})
    for k, v in {**_contracts(), **overrides}.items():
        setattr(ns, k, v)
    return ns


@compiled
@blas
def test_check_routines_keeps_every_routine_that_reproduces_numpy(monkeypatch):
    path = describe(kernels)
    monkeypatch.setattr(kernels, "_jit", _jit_with())
    fp = kernels.ROUTINES.copy()
    fp[5] = fp[6] = 1
    got = kernels._check_routines(fp)
    assert got is fp                      # in place, returned
    assert (got[:5] == kernels.ROUTINES[:5]).all(), path
    # the horizon paths: what this BLAS kernel must keep (tests/kernel_paths.py), else what the
    # load kept (the same check on other random data)
    for k, want in zip((5, 6), expected_paths()):
        assert got[k] == (kernels.ROUTINES[k] if want is None else int(want)), path


@compiled
@blas
@pytest.mark.parametrize("lanes, trimmed", [(True, True), (False, True), (True, False), (False, False)])
def test_exact_mode_fallback_order(monkeypatch, lanes, trimmed):
    """lanes replay -> trimmed product -> numpy's full product (docs/performance.md): each check
    failing drops its path only, and whatever path remains gives numpy's bits on the predictor
    where that path reproduces this BLAS kernel (its check at load kept it: ROUTINES[5] / [6]; the
    full product always); a path forced here that the load dropped (the lanes replay on
    Sandybridge's kernel, which has no FMA) agrees to the rounding bound of a dot product of
    ``cols`` terms, gamma_cols * (|A| |x|) (Higham, Accuracy and Stability, eq. 3.5)."""
    path0 = describe(kernels)
    monkeypatch.setattr(kernels, "_lanes_replay_ok", lambda fp, rng: lanes)
    monkeypatch.setattr(kernels, "_trimmed_product_ok", lambda fp, rng: trimmed)
    monkeypatch.setattr(kernels, "_jit", _jit_with())
    fp = kernels.ROUTINES.copy()
    fp[5] = fp[6] = 1
    fp = kernels._check_routines(fp)
    monkeypatch.setattr(kernels, "_jit", JIT)
    assert (fp[:5] == kernels.ROUTINES[:5]).all()
    assert (fp[5], fp[6]) == (int(lanes), int(trimmed))
    monkeypatch.setattr(kernels, "ROUTINES", fp)
    monkeypatch.setattr(kernels, "ENABLED", True)
    monkeypatch.setattr(kernels, "EXACT", True)
    s = kernels.status()
    assert ("dgemv replayed on the horizon" in s) is lanes
    assert ("dgemv on the horizon's trimmed columns" in s) is trimmed
    # the paths themselves: numpy's bits for every horizon length of the catalogue's predictor
    pred = predictor.Predictor((15.0, 10.0, 12.0), 0.1)
    big, lda = pred._big, pred._big.shape[1]
    P8, R = kernels._predictor_arrays(pred)[12:14]
    guaranteed = bool(JIT_ROUTINES[5]) if lanes else (bool(JIT_ROUTINES[6]) if trimmed else True)
    path = f"{path0}; forced lanes={lanes}, trimmed={trimmed}: numpy's bits {guaranteed}"
    print(path)
    rng = np.random.default_rng(3)
    for m in range(1, pred.N + 1, 7):
        cols = 7 + 3 * m
        vec = rng.normal(size=cols) * 10.0 ** rng.uniform(-4, 4, cols)
        got = np.empty(4 * (m + 1))
        kernels._jit.horizon_lanes(fp, big, P8, R, lda, m, vec, got)
        ref = big[:4 * (m + 1), :cols] @ vec
        if guaranteed:
            assert bits(got) == bits(ref), (m, path)
        else:
            u = 2.0 ** -53
            bound = cols * u / (1 - cols * u) * (np.abs(big[:4 * (m + 1), :cols]) @ np.abs(vec))
            assert np.all(np.abs(got - ref) <= bound), (m, path)
    # and through the predictor's end state, against the numpy reference
    state_rng = np.random.default_rng(4)
    U = state_rng.normal(size=(pred.N, 3)) * 1e6
    eta, nu, w = np.array([-10.0, -5.0, -0.17]), np.array([0.3, -0.2, 0.01]), state_rng.normal(size=3) * 1e5
    got = kernels.end_state(pred, eta, nu, U, w)
    monkeypatch.setattr(kernels, "ENABLED", False)
    ref = pred._end_state(eta, nu, U, w)
    if guaranteed:
        assert bits(got[0]) == bits(ref[0]) and bits(got[1]) == bits(ref[1]), path
    else:   # the horizons' rounding carried through the end state (well conditioned: 1e-12)
        for g, r in zip(got[:2], ref[:2]):
            assert np.max(np.abs(g - r)) <= 1e-12 * np.max(np.abs(r)), path


def _wrong_by_one_ulp(fn, which):
    """A kernel that calls the real one and then moves element ``which`` of its output by one ulp."""
    def wrapped(*args):
        out = fn(*args)
        arr = args[which]
        flat = arr.reshape(-1)
        flat[-1] = np.nextafter(flat[-1], np.inf)
        return out
    return wrapped


@compiled
@blas
def test_a_wrong_exp_loop_is_dropped_alone(monkeypatch):
    monkeypatch.setattr(kernels, "_jit", _jit_with(np_exp=_wrong_by_one_ulp(_contracts()["np_exp"], 2)))
    fp = kernels._check_routines(kernels.ROUTINES.copy())
    assert fp[0] == 0 and fp[1] == 0 and (fp[2:] == kernels.ROUTINES[2:]).all()


@compiled
@blas
@pytest.mark.parametrize("kernel", ["gemv_rows", "gemm_nt", "ddot"])
def test_a_wrong_blas_routine_drops_the_blas_and_the_horizon_paths(monkeypatch, kernel):
    real = _contracts()[kernel]
    if kernel == "ddot":
        wrong = lambda *a: np.nextafter(real(*a), np.inf)
    else:
        wrong = _wrong_by_one_ulp(real, {"gemv_rows": 7, "gemm_nt": 8}[kernel])
    monkeypatch.setattr(kernels, "_jit", _jit_with(**{kernel: wrong}))
    fp = kernels._check_routines(kernels.ROUTINES.copy())
    assert fp[0] == kernels.ROUTINES[0] and not fp[2:].any()


@compiled
@pytest.mark.parametrize("missing", [2, 3, 4])
def test_an_incomplete_blas_is_not_used(monkeypatch, missing):
    """One of dgemv, ddot, dgemm not found: none of the BLAS is used, even where the kernels' own
    loops would pass the checks (here they are made to give numpy's bits)."""
    def own(name, numpy_result):
        real = _contracts()[name]

        def call(fp, *args):
            if fp[{"gemv_rows": 2, "ddot": 3, "gemm_nt": 4}[name]] == 0:
                return numpy_result(*args)
            return real(fp, *args)
        return call

    def gemv(A, off, lda, rows, cols, x, y):
        y[:rows] = A.ravel()[off: off + rows * lda].reshape(rows, lda)[:, :cols] @ x[:cols]

    def gemm(A, lda, B, ldb, M, N, K, C):
        C[:, :] = A.reshape(-1, lda)[:M, :K] @ B.reshape(-1, ldb)[:N, :K].T

    monkeypatch.setattr(kernels, "_jit", _jit_with(gemv_rows=own("gemv_rows", gemv), gemm_nt=own("gemm_nt", gemm),
                                                   ddot=own("ddot", lambda n, a, b: float(np.dot(a[:n], b[:n])))))
    fp = kernels.ROUTINES.copy()
    fp[5] = fp[6] = 1
    fp[missing] = 0
    fp = kernels._check_routines(fp)
    assert fp[0] == kernels.ROUTINES[0] and not fp[2:].any()


@compiled
def test_without_the_exp_loop_the_blas_is_still_checked(monkeypatch):
    monkeypatch.setattr(kernels, "_jit", _jit_with())
    fp = kernels.ROUTINES.copy()
    fp[0] = fp[1] = 0
    fp = kernels._check_routines(fp)
    assert fp[0] == 0 and (fp[2:] == kernels.ROUTINES[2:]).all()


@compiled
def test_a_failing_check_disables_every_routine(monkeypatch):
    def broken(*a):
        raise ValueError("kernel failed")

    monkeypatch.setattr(kernels, "_jit", _jit_with(gemm_nt=broken))
    fp = kernels._check_routines(kernels.ROUTINES.copy())
    assert not fp.any()


@compiled
@blas
def test_lanes_and_trimmed_checks_detect_a_wrong_horizon_path(monkeypatch):
    rng = np.random.default_rng(1)
    fp = kernels.ROUTINES.copy()
    monkeypatch.setattr(kernels, "_jit", _jit_with())
    assert kernels._lanes_replay_ok(fp, rng) and kernels._trimmed_product_ok(fp, rng)
    # one ulp on the last row, only for the longest horizon / only for a zero vector / only for -0
    for bad in (lambda m, v: m == 41, lambda m, v: not v.any() and not np.signbit(v).any(),
                lambda m, v: np.signbit(v).all()):
        def lanes(fp_, big, P8, R, lda, m, vec, Z, bad=bad):
            _contracts()["horizon_lanes"](fp_, big, P8, R, lda, m, vec, Z)
            if bad(m, vec):
                Z[-1] = np.nextafter(Z[-1], np.inf)

        def product(fp_, big, lda, m, vec, Z, group, bad=bad):
            _contracts()["horizon_product"](fp_, big, lda, m, vec, Z, group)
            if bad(m, vec):
                Z[-1] = np.nextafter(Z[-1], np.inf)

        monkeypatch.setattr(kernels, "_jit", _jit_with(horizon_lanes=lanes, horizon_product=product))
        assert not kernels._lanes_replay_ok(fp, rng)
        assert not kernels._trimmed_product_ok(fp, rng)


@compiled
@blas
def test_a_horizon_without_the_lanes_structure_is_not_declared_replayable(monkeypatch):
    monkeypatch.setattr(kernels, "_lanes_arrays", lambda big: (np.zeros((0, 8)), np.zeros((0, 8))))
    assert kernels._lanes_replay_ok(kernels.ROUTINES.copy(), np.random.default_rng(1)) is False


# log10 |x| of x = N(0, 1) 10^U(a, b), the sum of log10 |N| and U(a, b): mean E[log10 |N|] + (a + b) / 2,
# variance Var[log10 |N|] + (b - a)^2 / 12, fourth cumulant k4[log10 |N|] - (b - a)^4 / 120, with
# E[ln |N|] = -(gamma + ln 2) / 2, Var[ln |N|] = pi^2 / 8, k4[ln |N|] = pi^4 / 16 (polygamma at 1/2)
LN10 = math.log(10.0)
LOG_N = (-(0.5772156649015329 + math.log(2.0)) / 2.0 / LN10, math.pi ** 2 / 8.0 / LN10 ** 2, math.pi ** 4 / 16.0 / LN10 ** 4)


def _assert_log_uniform_normal(values, a, b, what):
    """The sample's mean and standard deviation of log10 |x| within 5 standard errors of theirs;
    the standard error of a sample's standard deviation is sd sqrt((kurtosis - 1) / (4 n))."""
    logs = np.log10(np.abs(values))
    n = logs.size
    var = LOG_N[1] + (b - a) ** 2 / 12.0
    kurtosis = 3.0 + (LOG_N[2] - (b - a) ** 4 / 120.0) / var ** 2
    sd = math.sqrt(var)
    assert abs(logs.mean() - (LOG_N[0] + (a + b) / 2.0)) < 5 * sd / math.sqrt(n), (what, logs.mean())
    assert abs(logs.std() - sd) < 5 * sd * math.sqrt((kurtosis - 1.0) / (4 * n)), (what, logs.std(), sd)


@compiled
@blas
def test_the_checks_run_their_documented_samples(monkeypatch):
    """Every horizon length 1..41 of the random matrix, random vectors over 8 decades, zero and
    negative-zero vectors; the trimmed product with the kernel's group of blocks."""
    calls = {"lanes": [], "product": []}

    def lanes(fp_, big, P8, R, lda, m, vec, Z):
        calls["lanes"].append((big.shape, lda, m, vec.copy(), P8.shape, R.shape))
        _contracts()["horizon_lanes"](fp_, big, P8, R, lda, m, vec, Z)

    def product(fp_, big, lda, m, vec, Z, group):
        calls["product"].append((big.shape, lda, m, vec.copy(), group))
        _contracts()["horizon_product"](fp_, big, lda, m, vec, Z, group)

    monkeypatch.setattr(kernels, "_jit", _jit_with(horizon_lanes=lanes, horizon_product=product))
    fp = kernels.ROUTINES.copy()
    assert kernels._lanes_replay_ok(fp, np.random.default_rng(2))
    assert kernels._trimmed_product_ok(fp, np.random.default_rng(2))
    N = 41
    for key, per_m in (("lanes", 4), ("product", 3)):
        got = calls[key]
        calls[key] = []
        assert [c[2] for c in got] == [m for m in range(1, N + 1) for _ in range(per_m)], key
        assert all(c[0] == (4 * (N + 1), 7 + 3 * N) and c[1] == 7 + 3 * N and c[3].shape == (7 + 3 * c[2],)
                   for c in got)
        vecs = [c[3] for c in got]
        zeros = [v for v in vecs if not v.any()]
        assert sum(not np.signbit(v).any() for v in zeros) == N and sum(np.signbit(v).all() for v in zeros) == N
        wide = [v for v in vecs if v.any() and np.ptp(np.log10(np.abs(v))) > 6]
        assert len(wide) >= N - 3                      # one random vector over ~8 decades per length
        assert max(np.abs(v).max() for v in vecs) < 10.0 ** 4.7  # N(0, 1) 10^U(-4, 4)
        # the random vectors (the first of each length): N(0, 1) 10^U(-4, 4), of both signs
        first = [got[i][3] for i in range(0, len(got), per_m)]
        assert all((v > 0).any() and (v < 0).any() for v in first), key
    # their distribution, over the checks' samples of five generators
    for seed in range(3, 8):
        kernels._lanes_replay_ok(fp, np.random.default_rng(seed))
        kernels._trimmed_product_ok(fp, np.random.default_rng(seed))
    for key, per_m in (("lanes", 4), ("product", 3)):
        got = calls[key]
        _assert_log_uniform_normal(np.concatenate([got[i][3] for i in range(0, len(got), per_m)]), -4.0, 4.0, key)
    # and the lanes' second vector of each length: N(0, 1)
    got = calls["lanes"]
    _assert_log_uniform_normal(np.concatenate([got[i][3] for i in range(1, len(got), 4)]), 0.0, 0.0, "N(0, 1)")
    assert all(c[4] == JIT.HORIZON_GROUP for c in calls["product"])
    assert all(c[4] == (4 * (N + 1), 8) and c[5] == (4, 3 * N + 8) for c in calls["lanes"])


# ---- the horizon's structure -------------------------------------------------------------------------
def _toeplitz(N, rng):
    G = rng.normal(size=(N, 4, 3))
    big = np.zeros((4 * (N + 1), 7 + 3 * N))
    big[:, :7] = rng.normal(size=(4 * (N + 1), 7))
    for l in range(1, N + 1):
        for j in range(l):
            big[4 * l: 4 * l + 4, 7 + 3 * j: 10 + 3 * j] = G[l - 1 - j]
    return big, G


def test_lanes_arrays_of_a_block_toeplitz_matrix():
    N = 4
    big, G = _toeplitz(N, np.random.default_rng(5))
    P8, R = kernels._lanes_arrays(big)
    assert P8.shape == (4 * (N + 1), 8) and bits(P8[:, :7]) == bits(big[:, :7]) and not P8[:, 7].any()
    assert R.shape == (4, 3 * N + 8)
    for i in range(N):
        for q in range(4):
            for c in range(3):
                assert R[q, 3 * (N - 1 - i) + c] == G[i][q, c]
    assert not R[:, 3 * N:].any()
    # the replay reads block l's element k >= 7 at R[q, 3 (N - l) - 7 + k] (_kernels_jit.horizon_lanes)
    for l in range(N + 1):
        for k in range(7, 7 + 3 * l):
            assert (R[:, 3 * (N - l) - 7 + k] == big[4 * l: 4 * l + 4, k]).all()
    # more rows than the horizon's blocks: still its structure
    P8, R2 = kernels._lanes_arrays(np.vstack((big, np.zeros((4, big.shape[1])))))
    assert bits(R2) == bits(R)


def test_lanes_arrays_refuse_a_matrix_without_the_structure():
    N = 4
    big, G = _toeplitz(N, np.random.default_rng(6))
    cases = {}
    b = big.copy(); b[8, 7 + 3 * 2] = 1.0; cases["non-zero right of block 2"] = b
    b = big.copy(); b[12 + 1, 7 + 3 * 1] += 1e-9; cases["block 3 differs from block 2"] = b
    cases["identical copy (control)"] = big.copy()
    cases["a column too many"] = np.hstack((big, np.zeros((big.shape[0], 1))))
    cases["a block too few"] = big[:-4]
    cases["one row too few"] = big[:-1]
    for what, b in cases.items():
        P8, R = kernels._lanes_arrays(b)
        if what.startswith("identical"):
            assert R.shape == (4, 3 * N + 8), what
        else:
            assert P8.shape == (0, 8) and R.shape == (0, 8), what


def test_lanes_arrays_compare_bits_not_values():
    # a negative zero where the other blocks have +0: equal as floats, not the same bits
    N = 3
    big, G = _toeplitz(N, np.random.default_rng(7))
    big[4 * 1: 4 * 2, 7: 10][0, 0] = 0.0                    # G[0][0, 0] = +0 in block 1 (R's source)
    for l in range(2, N + 1):
        big[4 * l, 7 + 3 * (l - 1)] = 0.0                     # ... and in blocks 2, 3
    P8, R = kernels._lanes_arrays(big)
    assert R.shape == (4, 3 * N + 8)
    big[4 * 3, 7 + 3 * 2] = -0.0
    P8, R = kernels._lanes_arrays(big)
    assert R.shape == (0, 8)


def test_random_horizon_matrix_has_the_horizons_shape_and_structure():
    big, N = kernels._random_horizon_matrix(np.random.default_rng(8))
    assert N == 41 and big.shape == (4 * (N + 1), 7 + 3 * N)
    assert np.all(big[:, :7] != 0.0)
    for l in range(N + 1):
        blk = big[4 * l: 4 * l + 4]
        assert np.all(blk[:, 7: 7 + 3 * l] != 0.0) and not blk[:, 7 + 3 * l:].any()
        if l < N:                        # block-Toeplitz: block l + 1 is block l shifted by one input
            assert bits(big[4 * (l + 1): 4 * (l + 2), 10: 10 + 3 * l]) == bits(blk[:, 7: 7 + 3 * l])
    # the Toeplitz blocks G (row block l + 1's first 3 columns: G[l]) over 6 decades, N(0, 1) 10^U(-3, 3),
    # of both signs; the first 7 columns N(0, 1); over 10 matrices
    Gs, P = [], []
    for seed in range(30):
        b, _ = kernels._random_horizon_matrix(np.random.default_rng(100 + seed))
        Gs.append(np.concatenate([b[4 * (l + 1): 4 * (l + 2), 7:10].ravel() for l in range(N)]))
        P.append(b[:, :7].ravel())
    for G in Gs:
        assert (G > 0).any() and (G < 0).any()
    _assert_log_uniform_normal(np.concatenate(Gs), -3.0, 3.0, "G")
    _assert_log_uniform_normal(np.concatenate(P), 0.0, 0.0, "first 7 columns")
    small, n = kernels._random_horizon_matrix(np.random.default_rng(8), N=3)
    assert n == 3 and small.shape == (16, 16)


# ---- status and set_enabled --------------------------------------------------------------------------
@compiled
def test_status_names_what_runs(monkeypatch):
    import numba

    monkeypatch.setattr(kernels, "ENABLED", True)
    monkeypatch.setattr(kernels, "EXACT", True)
    monkeypatch.setattr(kernels, "ROUTINES", np.array([5, 0, 7, 8, 9, 1, 1], dtype=np.int64))
    s = kernels.status()
    assert s == (f"compiled kernels (exact mode: numpy's bits; numpy routines: numpy exp loop, dgemv, ddot, dgemm, "
                 f"dgemv replayed on the horizon, dgemv on the horizon's trimmed columns; numba {numba.__version__}, "
                 f"{kernels._jit.__file__})")
    monkeypatch.setattr(kernels, "EXACT", False)
    monkeypatch.setattr(kernels, "ROUTINES", np.array([0, 3, 7, 0, 0, 0, 1], dtype=np.int64))
    s = kernels.status()
    assert s.startswith("compiled kernels (fast horizons; numpy routines: dgemv, dgemv on the horizon's trimmed columns; ")
    monkeypatch.setattr(kernels, "ROUTINES", np.zeros(7, dtype=np.int64))
    assert "; numpy routines: none; numba " in kernels.status()
    monkeypatch.setattr(kernels, "ENABLED", False)
    monkeypatch.setattr(kernels, "REASON", "some reason")
    assert kernels.status() == "numpy (some reason)"


def test_set_enabled_switches_every_copy_of_the_module(monkeypatch):
    def fake(jit):
        return types.SimpleNamespace(_jit=jit, ENABLED=False, EXACT=True)

    fmu = fake(object())                         # an FMU's private copy, kernels loaded
    broken = fake(None)                          # a copy whose kernels could not be loaded
    unrelated = fake(object())                   # another module with the same attributes
    unrelated2 = fake(object())
    monkeypatch.setitem(sys.modules, "dp_vessel_lib.dpcosim.kernels", fmu)
    monkeypatch.setitem(sys.modules, "dp_controller_lib.dpcosim.kernels", broken)
    monkeypatch.setitem(sys.modules, "someone.kernels", unrelated)
    monkeypatch.setitem(sys.modules, "dpcosim.kernels_extra", unrelated2)
    monkeypatch.setitem(sys.modules, "other_lib.dpcosim.kernels_without_jit", types.SimpleNamespace(ENABLED=7))
    monkeypatch.setattr(kernels, "ENABLED", False)
    monkeypatch.setattr(kernels, "EXACT", True)
    real_jit = kernels._jit
    monkeypatch.setattr(kernels, "_jit", real_jit if real_jit is not None else object())
    assert kernels.set_enabled(1, exact=0) is False
    assert kernels.ENABLED is True and kernels.EXACT is False
    assert fmu.ENABLED is True and fmu.EXACT is False
    assert broken.ENABLED is False and broken.EXACT is False
    assert unrelated.ENABLED is False and unrelated.EXACT is True
    assert unrelated2.ENABLED is False and unrelated2.EXACT is True
    assert kernels.set_enabled(0) is True                       # the previous state; exact unchanged
    assert kernels.ENABLED is False and fmu.ENABLED is False and fmu.EXACT is False
    kernels.set_enabled(True)
    assert kernels.ENABLED is True and kernels.EXACT is False
    kernels.set_enabled(True, exact=True)
    assert fmu.EXACT is True and kernels.EXACT is True


# ---- the wrappers' memos -----------------------------------------------------------------------------
@compiled
def test_svd_constants_memo_is_bounded(monkeypatch):
    monkeypatch.setattr(kernels, "_SVD", {})
    eta, nu = np.array([1.0, 2.0, 0.3]), np.array([0.5, -0.2, 0.01])
    first = environment.EnvironmentParams(wind_speed=4.0)
    memo = kernels._svd_constants(first, environment._kernel_inputs)
    assert kernels._svd_constants(first, environment._kernel_inputs) is memo            # found again, not recomputed
    sizes = []
    for i in range(200):
        p = environment.EnvironmentParams(wind_speed=5.0 + i)
        got = kernels.svd_load(eta, nu, p, environment._kernel_inputs)
        with_numpy = kernels.ENABLED
        monkeypatch.setattr(kernels, "ENABLED", False)
        assert bits(got) == bits(environment.svd_load(eta, nu, p))
        monkeypatch.setattr(kernels, "ENABLED", with_numpy)
        sizes.append(len(kernels._SVD))
    assert max(sizes) < 100 and min(sizes[100:]) >= 1


@compiled
def test_unhashable_environment_parameters_are_computed_not_memoised(monkeypatch):
    import dataclasses

    @dataclasses.dataclass(frozen=True, eq=False)
    class Unhashable(environment.EnvironmentParams):
        __hash__ = None

    monkeypatch.setattr(kernels, "_SVD", {})
    p = Unhashable(wind_speed=17.0, wave_direction_deg=40.0, wave_drift_g=1.0)
    with pytest.raises(TypeError):
        hash(p)
    eta, nu = np.array([3.0, -2.0, 0.4]), np.array([0.2, 0.1, -0.02])
    got = kernels.svd_load(eta, nu, p, environment._kernel_inputs)
    assert kernels._SVD == {}
    monkeypatch.setattr(kernels, "ENABLED", False)
    assert bits(got) == bits(environment.svd_load(eta, nu, p))


@compiled
def test_parameter_arrays_are_built_once_per_parameter_object():
    """The wrappers turn a parameter object into the kernels' plain arrays once and keep them on the
    object (frozen dataclasses: the arrays of a parameter object never change)."""
    vp = vessel.VesselParams()
    first = kernels._vessel_arrays(vp)
    assert kernels._vessel_arrays(vp) is first and vp.__dict__["_kernel_arrays"] is first
    assert kernels._vessel_arrays(vessel.VesselParams()) is not first
    assert all(a.dtype == np.float64 and a.flags.c_contiguous for a in first)
    lp = bcfaa.BCFAAParams()
    law = kernels._law_arrays(lp)
    assert kernels._law_arrays(lp) is law and lp.__dict__["_kernel_arrays"] is law
    assert all(a.dtype == np.float64 and a.flags.c_contiguous for a in law[:7]) and isinstance(law[7], float)
    pred = predictor.Predictor((15.0, 10.0, 12.0), 0.1)
    arrays = kernels._predictor_arrays(pred)
    assert kernels._predictor_arrays(pred) is arrays and pred.__dict__["_kernel_arrays"] is arrays
    assert [a.dtype for a in arrays[7:10]] == [np.int64] * 3
    assert all(a.flags.c_contiguous for a in arrays if isinstance(a, np.ndarray))


@compiled
def test_fast_mode_uses_the_recursion_from_two_steps_on(monkeypatch):
    """docs/performance.md: the fast mode computes every horizon of more than one step by the ZOH
    recursion (measured: all 300 random horizons of 2-150 steps differ from numpy's product in
    their last bits); one step: numpy's bits in both modes."""
    pred = predictor.Predictor((15.0, 10.0, 12.0), 0.1)
    rng = np.random.default_rng(9)
    monkeypatch.setattr(kernels, "EXACT", False)
    differ = 0
    for _ in range(20):
        for m in (1, 2):
            U = rng.normal(size=(m, 3)) * [1e6, 1e6, 1e8]
            eta, nu, w = rng.normal(size=3) * [10, 10, 1], rng.normal(size=3), rng.normal(size=3) * 1e5
            got = kernels.end_state(pred, eta, nu, U, w)
            monkeypatch.setattr(kernels, "ENABLED", False)
            ref = pred._end_state(eta, nu, U, w)
            monkeypatch.setattr(kernels, "ENABLED", True)
            same = bits(got[0]) == bits(ref[0]) and bits(got[1]) == bits(ref[1])
            if m == 1:
                assert same
            else:
                differ += not same
                assert np.allclose(got[0], ref[0], rtol=1e-13, atol=1e-13 * 10) and np.allclose(got[1], ref[1], rtol=1e-13, atol=1e-15)
    assert differ > 0


@compiled
def test_integer_inputs_reach_the_kernels_as_float64_and_give_numpys_bits(monkeypatch):
    """The wrappers hand the kernels float64 arrays whatever the caller passes (integer arrays,
    lists, an integer step): the same results as the numpy code, and no kernel specialised for
    another type at run time (numba would compile it then: a stall of seconds in a time step)."""
    dispatchers = {n: d for n, d in vars(JIT).items() if hasattr(d, "signatures") and hasattr(d, "py_func")}
    dispatchers.update({"linked." + n: d for n, d in vars(kernels.linked()).items()
                        if hasattr(d, "signatures") and hasattr(d, "py_func")})
    dispatchers.update({"twin." + f.__name__: kernels.compiled(f) for f in (vessel.rk4, bcfaa.law_terms)})

    def compiled_signatures():
        return {n: len(d.signatures) for n, d in dispatchers.items()}

    monkeypatch.setattr(kernels, "_SVD", {})                # the constants computed here, not found
    pred = predictor.Predictor((0.3, 0.2, 0.4), 0.1)
    rng = np.random.default_rng(11)
    # integer damping (and an integer scale): the parameter arrays handed over as float64 too
    vp_int = vessel.VesselParams(D=np.rint(vessel.VesselParams().D).astype(np.int64), damping_scale=1)
    state = predictor.PredictorState(history=rng.normal(size=(pred.L, 3)) * 1e5, head=1,
                                     w_hat=rng.normal(size=3) * 1e3, nu_pred=rng.normal(size=3) * 0.1, primed=True,
                                     x_hat=rng.normal(size=6))
    law = bcfaa.BCFAAParams(eta_d=np.array([1.0, -2.0, 0.0]))
    law_int = bcfaa.BCFAAParams(eta_d=np.array([1, -2, 0]))       # an integer set-point, as a user may give it
    theta = np.asfortranarray(rng.normal(size=(law.basis.size, 3)) * 1e5)
    xi = law.basis.xi(np.ones(6))
    cases = {
        "xi": lambda i: law.basis.xi(np.array([1, 0, -1, 0, 1, 0]) if i else [1.0, 0.0, -1.0, 0.0, 1.0, 0.0]),
        "vessel": lambda i: vessel.step([1, 2, 0, 1, 0, 0] if i else [1.0, 2.0, 0.0, 1.0, 0.0, 0.0],
                                        np.array([100000, 0, 0, 0, 0, 0]) if i else np.array([1e5, 0, 0, 0, 0, 0.0]),
                                        0.1, vessel.VesselParams()),
        "vessel_int_params": lambda i: vessel.step([1.0, 2.0, 0.0, 1.0, 0.0, 0.0], np.array([1e5, 0, 0, 0, 0, 0.0]),
                                                   0.1, vp_int if i else vessel.VesselParams()),
        "svd": lambda i: environment.svd_load(np.array([3, -2, 0]) if i else np.array([3.0, -2.0, 0.0]),
                                              [0, 1, 0] if i else [0.0, 1.0, 0.0], environment.EnvironmentParams()),
        "theta": lambda i: bcfaa.theta_step_inplace(theta.copy(order="F"), xi, law, (0.1, -0.2, 0.3), 1 if i else 1.0),
        "end": lambda i: pred._end_state(np.array([1, 2, 0]) if i else np.array([1.0, 2.0, 0.0]),
                                         np.array([0, 1, 0]) if i else np.array([0.0, 1.0, 0.0]),
                                         np.array([[1000, 0, 0], [0, 1000, 0]]) if i else np.array([[1e3, 0, 0], [0, 1e3, 0.0]]),
                                         np.array([10, 0, 0]) if i else np.array([10.0, 0.0, 0.0])),
        "inputs": lambda i: pred._inputs_range(state, np.array([1000, 0, 5]) if i else np.array([1e3, 0, 5.0]), 0, pred.N),
        "update": lambda i: pred.update(state, np.array([1, 2, 0]) if i else np.array([1.0, 2.0, 0.0]),
                                        np.array([0, 1, 0]) if i else np.array([0.0, 1.0, 0.0]),
                                        np.array([1000, 0, 5]) if i else np.array([1e3, 0, 5.0]),
                                        load=np.array([10, 0, 0]) if i else np.array([10.0, 0.0, 0.0])),
        "command": lambda i: predictor.bcfaa_compensated(
            pred, state, np.array([1, 2, 0]) if i else np.array([1.0, 2.0, 0.0]),
            np.array([0, 1, 0]) if i else np.array([0.0, 1.0, 0.0]), theta,
            np.array([1000, 0, 5]) if i else np.array([1e3, 0, 5.0]), law_int if i else law),
        "update_without_load": lambda i: pred.update(state, np.array([1, 2, 0]) if i else np.array([1.0, 2.0, 0.0]),
                                                     np.array([0, 1, 0]) if i else np.array([0.0, 1.0, 0.0]),
                                                     np.array([1000, 0, 5]) if i else np.array([1e3, 0, 5.0])),
    }
    # a row-major theta (bcfaa.initial_theta makes it column-major): copied to the kernel's layout,
    # equal to the reference to rounding (the reference's np.dot then runs on strided columns)
    theta_c = np.ascontiguousarray(theta)
    c_order = lambda i: predictor.bcfaa_compensated(pred, state, np.array([1.0, 2.0, 0.0]), np.array([0.0, 1.0, 0.0]),
                                                    theta_c if i else theta, np.array([1e3, 0, 5.0]), law)

    def flat(result):
        if isinstance(result, predictor.PredictorState):
            result = [getattr(result, f) for f in predictor.PredictorState.FIELDS]
        if isinstance(result, dict):
            result = [result[k] for k in sorted(result)]
        if isinstance(result, (tuple, list)):
            return b"".join(flat(r) for r in result)
        return bits(np.asarray(result, dtype=float))

    monkeypatch.setattr(kernels, "ENABLED", True)
    for exact in (True, False):
        monkeypatch.setattr(kernels, "EXACT", exact)
        for name, f in cases.items():
            f(False)                                        # float inputs: the kernels' own signatures
        c_order(False)
        before = compiled_signatures()
        got = c_order(True)
        assert compiled_signatures() == before, "row-major theta"
        monkeypatch.setattr(kernels, "ENABLED", False)
        ref = c_order(True)
        monkeypatch.setattr(kernels, "ENABLED", True)
        g, r = np.frombuffer(flat(got)), np.frombuffer(flat(ref))
        assert np.allclose(g, r, rtol=1e-12, atol=1e-12 * np.abs(r).max()), "row-major theta"
        for name, f in cases.items():
            got = f(True)
            assert compiled_signatures() == before, name
            monkeypatch.setattr(kernels, "ENABLED", False)
            ref = f(True)
            monkeypatch.setattr(kernels, "ENABLED", True)
            if exact or name not in ("end", "command", "command_c_order"):
                assert flat(got) == flat(ref), (name, exact)
            else:                       # the fast mode's horizons of more than one step: to rounding
                g, r = np.frombuffer(flat(got)), np.frombuffer(flat(ref))
                assert np.allclose(g, r, rtol=1e-12, atol=1e-12 * np.abs(r).max()), name
    # and no kernel of this process was ever handed a 0-d array (an absent input, e.g. no load, is
    # never sent as np.asarray(None)) or an array of another element type
    import numba

    for name, d in dispatchers.items():
        for sig in d.signatures:
            for t in sig:
                if isinstance(t, numba.types.Array):
                    assert t.ndim > 0 and t.dtype in (numba.types.float64, numba.types.int64), (name, sig)


@compiled
def test_compensated_command_with_a_measured_load(monkeypatch):
    """predictor.bcfaa_compensated with ``use_measured_load``: the known load is the observer's
    plus ``load`` (default: the feedforward ``ff``); numpy's bits for a load that differs from ff,
    for the default, and for an integer load (handed over as float64, no run-time specialisation)."""
    pred = predictor.Predictor((15.0, 10.0, 12.0), 0.1, use_measured_load=True)
    law = bcfaa.BCFAAParams()
    rng = np.random.default_rng(12)
    state = predictor.PredictorState(history=rng.normal(size=(pred.L, 3)) * [1e6, 1e6, 1e8], head=3,
                                     w_hat=rng.normal(size=3) * 1e4, nu_pred=rng.normal(size=3) * 0.1, primed=True,
                                     x_hat=rng.normal(size=6) * [10, 10, 1, 1, 1, 0.1])
    theta = np.asfortranarray(rng.normal(size=(law.basis.size, 3)) * 1e6)
    eta, nu, ff = np.array([-10.0, -5.0, -0.17]), np.array([0.3, -0.2, 0.01]), np.array([2e4, -1e4, 3e5])
    dispatchers = [d for m in (JIT, kernels.linked()) for d in vars(m).values()
                   if hasattr(d, "signatures") and hasattr(d, "py_func")]
    monkeypatch.setattr(kernels, "ENABLED", True)
    monkeypatch.setattr(kernels, "EXACT", True)
    results = {}
    for name, load in (("float", np.array([5e4, 2e4, -1e6])), ("default", None), ("int", np.array([50000, 20000, -1000000]))):
        if name == "float":                    # the kernels' own signatures loaded first
            predictor.bcfaa_compensated(pred, state, eta, nu, theta, ff, law, load)
            pred.update(state, eta, nu, ff, load=load)
            before = [len(d.signatures) for d in dispatchers]
        got = predictor.bcfaa_compensated(pred, state, eta, nu, theta, ff, law, load)
        assert [len(d.signatures) for d in dispatchers] == before, name
        monkeypatch.setattr(kernels, "ENABLED", False)
        ref = predictor.bcfaa_compensated(pred, state, eta, nu, theta, ff, law, load)
        monkeypatch.setattr(kernels, "ENABLED", True)
        for a, b in zip(got[:3], ref[:3]):
            assert bits(a) == bits(b), name
        results[name] = got[0]
        # the predictor's update with the same measured load
        got = pred.update(state, eta, nu, ff, load=load)
        assert [len(d.signatures) for d in dispatchers] == before, name
        monkeypatch.setattr(kernels, "ENABLED", False)
        ref = pred.update(state, eta, nu, ff, load=load)
        monkeypatch.setattr(kernels, "ENABLED", True)
        for f in predictor.PredictorState.FIELDS:
            assert bits(getattr(got, f)) == bits(getattr(ref, f)), (name, f)
        results[name + " update"] = got.w_hat
    # the load is used: the commands differ (same load in float and integer: the same command)
    assert bits(results["float"]) != bits(results["default"]) and bits(results["float"]) == bits(results["int"])
    assert bits(results["float update"]) == bits(results["int update"])


@compiled
@blas
@pytest.mark.parametrize("null, missing", [("scipy_cblas_dgemv64_", None), (None, "scipy_cblas_ddot64_")])
def test_find_routines_with_a_partial_blas(monkeypatch, null, missing):
    """A BLAS library whose dgemv resolves to NULL, or without ddot: no address reported for what
    is not there, and the horizon paths (which call dgemv) not offered without dgemv."""
    import ctypes as ct

    real = ct.CDLL(WHEEL_BLAS[0])
    names = ("scipy_cblas_dgemv64_", "scipy_cblas_ddot64_", "scipy_cblas_dgemm64_")
    lib = types.SimpleNamespace(**{n: (ct.c_void_p(None) if n == null else getattr(real, n)) for n in names if n != missing})
    address = {n: ct.cast(getattr(real, n), ct.c_void_p).value for n in names}
    monkeypatch.setattr(glob, "glob", lambda pattern: ["libscipy_openblas64_fake.so"])
    monkeypatch.setattr(ct, "CDLL", lambda path: lib)
    fake_np = types.SimpleNamespace(zeros=np.zeros, int64=np.int64, __file__=np.__file__, exp=object())
    monkeypatch.setattr(kernels, "np", fake_np)       # the exp part fails harmlessly (exp is no ufunc)
    fp = kernels._find_routines()
    if missing:                                       # a symbol missing: no BLAS at all
        assert not fp.any()
    else:                                             # dgemv NULL: 0, the others found, no horizon path
        assert list(fp) == [0, 0, 0, address["scipy_cblas_ddot64_"], address["scipy_cblas_dgemm64_"], 0, 0]


@compiled
def test_set_enabled_of_a_private_copy_switches_the_main_module_too(monkeypatch, tmp_path):
    """An FMU's private copy of dpcosim (``dp_<fmu>_lib.dpcosim.kernels``) switches this
    process's dpcosim.kernels as well, and the other copies."""
    import importlib.util

    name = "dp_test_lib.dpcosim.kernels"
    spec = importlib.util.spec_from_file_location(name, kernels.__file__)
    copy = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, copy)
    spec.loader.exec_module(copy)
    assert copy.__name__ == name and copy._jit is not None
    other = types.SimpleNamespace(_jit=object(), ENABLED=False, EXACT=True)
    monkeypatch.setitem(sys.modules, "dp_other_lib.dpcosim.kernels", other)
    monkeypatch.setattr(kernels, "ENABLED", False)
    monkeypatch.setattr(kernels, "EXACT", True)
    copy.set_enabled(True, exact=False)
    assert copy.ENABLED is True and kernels.ENABLED is True and other.ENABLED is True
    assert copy.EXACT is False and kernels.EXACT is False and other.EXACT is False
    copy.set_enabled(False)
    assert copy.ENABLED is False and kernels.ENABLED is False and other.ENABLED is False


# ---- no import cycle (issue 25 item 3) -----------------------------------------------------------------
ROOT = Path(__file__).resolve().parent.parent
PHYSICS = sorted(p.stem for p in (ROOT / "dpcosim").glob("*.py") if p.stem not in ("__init__", "kernels", "_kernels_jit"))


def test_kernels_module_imports_no_physics_module():
    """dpcosim/kernels.py imports the standard library, numpy and numba only: no import statement
    of it (at module level or inside a function) is relative or names dpcosim; the physics modules
    import it (their hooks) and pass what it needs as arguments."""
    import ast

    tree = ast.parse((ROOT / "dpcosim" / "kernels.py").read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"relative import at line {node.lineno}: from {'.' * node.level}{node.module or ''}"
            names.append(node.module)
        elif isinstance(node, ast.Import):
            names.extend(a.name for a in node.names)
    # a mutation run's copy of kernels.py imports mutmut's trampoline (tests/mutation/run.py): not ours
    tops = {n.split(".")[0] for n in names} - {"mutmut"}
    assert "dpcosim" not in tops and not tops & set(PHYSICS), sorted(tops)
    assert tops <= {"ctypes", "glob", "hashlib", "importlib", "inspect", "math", "os", "sys", "tempfile",
                    "textwrap", "pathlib", "numpy", "numba"}, sorted(tops)
    assert len(PHYSICS) >= 10 and "thrusters" in PHYSICS and "observer" in PHYSICS


@pytest.mark.parametrize("switch", ["1", "0"])
def test_importing_kernels_loads_no_physics_module(switch):
    """A fresh process that imports dpcosim.kernels (compiled or not) and calls its status has no
    other dpcosim module loaded; importing a physics module then loads it (its hook imports the
    kernels, not the reverse)."""
    import subprocess

    code = ("import sys, dpcosim.kernels as k; k.status(); a = sorted(m for m in sys.modules if m.split('.')[0] == 'dpcosim'); "
            "import dpcosim.thrusters; b = sorted(m for m in sys.modules if m.split('.')[0] == 'dpcosim'); print(a, '|', b)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT),
                         env={**os.environ, "DPCOSIM_NUMBA": switch}, check=True).stdout
    before, after = (eval(s) for s in out.split("|"))
    assert before == ["dpcosim", "dpcosim.kernels"]
    assert "dpcosim.thrusters" in after


@compiled
def test_twins_are_compiled_from_a_content_addressed_copy_of_their_own_source():
    """kernels.register / compiled (one source): the twin of observer.observer_rk4 and of
    thrusters.dual_newton is imported from ``dpcosim-kernels/<sha256[:16]>/`` (the digest of the
    gathered source, the fixed stamp), whose module imports math, numpy and numba only and holds the
    reference's functions, each as it is written in its physics module, under ``@njit(cache=True)``."""
    import ast
    import inspect
    import textwrap

    from dpcosim import gnc, observer, thrusters
    expected = {thrusters.dual_newton: [thrusters._dual, thrusters.dual_newton],
                observer.observer_rk4: [observer._mv, observer._mv_t, gnc.ssa_float, observer.observer_rhs,
                                        observer.observer_rk4],
                vessel.rk4: [vessel.rk4],
                bcfaa.law_terms: [bcfaa._ssa, bcfaa._known_row, bcfaa.law_terms]}
    for f, parts in expected.items():
        twin = kernels.compiled(f)
        source = kernels._SOURCES[f]
        path = Path(twin.py_func.__code__.co_filename)
        assert path.parent.name == hashlib.sha256(source).hexdigest()[:16] and path.parent.parent.name == "dpcosim-kernels"
        assert path.read_bytes() == source and os.stat(path).st_mtime == Y2000
        tree = ast.parse(source)
        imported = {a.name for n in tree.body if isinstance(n, ast.Import) for a in n.names}
        imported |= {n.module for n in tree.body if isinstance(n, ast.ImportFrom)}
        assert imported == {"math", "numpy", "numba"}
        defs = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
        assert [d.name for d in defs] == [p.__name__ for p in parts]
        for d, p in zip(defs, parts):
            assert [ast.unparse(x) for x in d.decorator_list] == ["njit(cache=True)"]
            assert ast.get_source_segment(source.decode(), d).split("\n", 1)[1] == \
                textwrap.dedent(inspect.getsource(p)).split("\n", 1)[1].rstrip("\n")
        assert kernels.compiled(f) is twin                  # imported once


@compiled
def test_linked_copy_imports_each_linked_twin_under_the_name_its_composition_calls():
    """kernels.link / linked (one source where a composition of _kernels_jit.py calls a reference):
    the linked copy is _kernels_jit.py's text as read at load plus one import line per link, from
    the twin's content-addressed module; its own address covers that line (a changed reference
    gives another copy, so numba's cache never serves a stale composition); in the copy imported at
    load the name is a placeholder that refuses to run (never compiled)."""
    mod = kernels.linked()
    source = Path(mod.__file__).read_bytes()
    assert Path(mod.__file__).parent.name == hashlib.sha256(source).hexdigest()[:16]
    assert source.startswith(kernels._JIT_SOURCE) and source.startswith(kernels._SOURCE.read_bytes())
    twin = kernels.compiled(bcfaa.law_terms)
    tail = source[len(kernels._JIT_SOURCE):].decode()
    assert f"from {twin.py_func.__module__} import law_terms as bcfaa_terms\n" in tail
    assert mod.bcfaa_terms is twin and kernels._LINKS == {"bcfaa_terms": bcfaa.law_terms}
    assert kernels.linked() is mod                                  # imported once
    with pytest.raises(NotImplementedError, match="linked at load"):
        JIT.bcfaa_terms(np.zeros(3), np.zeros(3), np.ones(3), np.ones(3), np.zeros(3), np.eye(3), np.eye(3))
    assert not hasattr(JIT.bcfaa_terms, "signatures")               # plain Python: nothing compiled it


def test_a_link_without_source_text_switches_the_kernels_off(monkeypatch):
    """A linked function whose source cannot be read: a composition cannot call the Python function,
    so this copy runs numpy, saying why."""
    namespace = {}
    exec("def g(x):\n    return x + 1\n", namespace)
    g = namespace["g"]
    monkeypatch.setattr(kernels, "_jit", kernels._jit or types.SimpleNamespace())
    monkeypatch.setattr(kernels, "_SOURCES", {})
    monkeypatch.setattr(kernels, "_LINKS", {})
    monkeypatch.setattr(kernels, "ENABLED", True)
    monkeypatch.setattr(kernels, "REASON", "")
    kernels.link("g_kernel", g)
    assert kernels.ENABLED is False and "no source text of" in kernels.REASON and ".g " in kernels.REASON
    assert kernels._LINKS == {}


def test_a_function_without_source_text_runs_as_it_is(monkeypatch):
    """A registered function whose source cannot be read (a .pyc-only install): compiled() gives the
    function itself, so the reference runs."""
    namespace = {}
    exec("def f(x):\n    return x + 1\n", namespace)
    f = namespace["f"]
    monkeypatch.setattr(kernels, "_jit", kernels._jit or types.SimpleNamespace())
    monkeypatch.setattr(kernels, "_SOURCES", {})
    monkeypatch.setattr(kernels, "_TWINS", {})
    kernels.register(f)
    assert kernels._SOURCES == {f: None}
    assert kernels.compiled(f) is f and f(1) == 2
