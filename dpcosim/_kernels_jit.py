"""numba implementations of the hot kernels, on plain arrays and floats (issue 16).

Loaded only through :mod:`dpcosim.kernels` (never import this module directly): that loader copies
this file to a content-addressed cache folder and imports it from there, so that numba's on-disk
cache (``cache=True``, keyed on the source file's path and stamp) hits whichever temporary folder an
FMU was extracted to. The file therefore imports nothing of dpcosim: math, numpy and numba only.

Every kernel computes an equation whose reference is the numpy code named in its docstring; the
tests (tests/test_kernels.py) hold each kernel to that reference. The kernels repeat the
reference's float arithmetic in its order (numba compiles without fast-math: no reassociation, no
fused multiply-add) and, where the reference calls numpy's vectorised exp, its BLAS or its pairwise
summation, they call the same routines (numpy's exp loop and cblas_dgemv / ddot / dgemm, by the
addresses in ``fp``) or replicate the order (:func:`pairwise_sum`, and :func:`horizon_lanes`, the
BLAS's dgemv lanes replayed on the horizon's non-zero part): the same bits. The exception is
:func:`end_state_fast`, the opt-in fast mode's horizon over more than one step (an O(m) recursion
where the reference uses a dense O(m^2) product; equal to rounding); :func:`end_state` is the
reference's.

Why a second copy at all (issue 25 item 3): a reference that numba can compile as it is is written
once in its physics module and compiled from there (dpcosim.kernels.register / compiled: the
observer's RK4, the allocation's Newton, the vessel's RK4 ``vessel.rk4``; dpcosim.kernels.link where
a composition here calls it: the law's non-fuzzy part ``bcfaa.law_terms``, :func:`bcfaa_terms`
below is its placeholder). The kernels here stay where the reference's bits are those of numpy's
own vectorised routines, which numba's ``np.exp``, ``np.sum`` and ``@`` (libm's exp, other
summation orders, scipy's BLAS) would not give: the fuzzy basis (numpy's exp loop and pairwise
sums), the predictor (numpy's dgemv / ddot / dgemm calls, and the horizon's dgemv replayed lane by
lane), the SVD loads (numpy.interp's formula).
"""

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

UNIVERSE = 3.0
TWO_PI = 2.0 * math.pi
RAD2DEG = 180.0 / math.pi      # CPython's math.degrees multiplies by this constant


# ---- numpy's own routines, called from the kernels (so that they round as the reference does) ---------
# ``fp`` (int64 array, dpcosim.kernels.numpy_routines) holds the addresses, found at run time in this
# process: [numpy's float64 exp inner loop, its data pointer, cblas_dgemv, cblas_ddot, cblas_dgemm] of
# the BLAS numpy is linked with; 0 where not found (the kernels then use their own loops: equal to
# rounding only). The addresses are arguments, never constants, so numba's cache stays valid.
@intrinsic
def _call_loop(typingctx, fn, args, dims, steps, data):
    """A numpy ufunc inner loop: fn(char **args, npy_intp *dims, npy_intp *steps, void *data)."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, a):
        p = ir.IntType(8).as_pointer()
        f = builder.inttoptr(a[0], ir.FunctionType(ir.VoidType(), [p, p, p, p]).as_pointer())
        builder.call(f, [builder.inttoptr(v, p) for v in a[1:]])
        return context.get_dummy_value()
    return sig, codegen


@intrinsic
def _call_dgemv(typingctx, fn, order, trans, M, N, alpha, A, lda, X, incx, beta, Y, incy):
    """cblas_dgemv (64-bit integers): enum order, enum trans, M, N, alpha, A, lda, X, incx, beta, Y, incy."""
    i64, f64 = types.int64, types.float64
    sig = types.void(i64, i64, i64, i64, i64, f64, i64, i64, i64, i64, f64, i64, i64)

    def codegen(context, builder, signature, a):
        I32, I64, D = ir.IntType(32), ir.IntType(64), ir.DoubleType()
        dp = D.as_pointer()
        fty = ir.FunctionType(ir.VoidType(), [I32, I32, I64, I64, D, dp, I64, dp, I64, D, dp, I64])
        f = builder.inttoptr(a[0], fty.as_pointer())
        builder.call(f, [builder.trunc(a[1], I32), builder.trunc(a[2], I32), a[3], a[4], a[5],
                         builder.inttoptr(a[6], dp), a[7], builder.inttoptr(a[8], dp), a[9], a[10],
                         builder.inttoptr(a[11], dp), a[12]])
        return context.get_dummy_value()
    return sig, codegen


@intrinsic
def _call_dgemm(typingctx, fn, order, ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc):
    """cblas_dgemm (64-bit integers)."""
    i64, f64 = types.int64, types.float64
    sig = types.void(i64, i64, i64, i64, i64, i64, i64, f64, i64, i64, i64, i64, f64, i64, i64)

    def codegen(context, builder, signature, a):
        I32, I64, D = ir.IntType(32), ir.IntType(64), ir.DoubleType()
        dp = D.as_pointer()
        fty = ir.FunctionType(ir.VoidType(), [I32, I32, I32, I64, I64, I64, D, dp, I64, dp, I64, D, dp, I64])
        f = builder.inttoptr(a[0], fty.as_pointer())
        builder.call(f, [builder.trunc(a[1], I32), builder.trunc(a[2], I32), builder.trunc(a[3], I32),
                         a[4], a[5], a[6], a[7], builder.inttoptr(a[8], dp), a[9], builder.inttoptr(a[10], dp),
                         a[11], a[12], builder.inttoptr(a[13], dp), a[14]])
        return context.get_dummy_value()
    return sig, codegen


@intrinsic
def _call_ddot(typingctx, fn, n, X, incx, Y, incy):
    """cblas_ddot (64-bit integers) -> double."""
    i64 = types.int64
    sig = types.float64(i64, i64, i64, i64, i64, i64)

    def codegen(context, builder, signature, a):
        I64, D = ir.IntType(64), ir.DoubleType()
        dp = D.as_pointer()
        f = builder.inttoptr(a[0], ir.FunctionType(D, [I64, dp, I64, dp, I64]).as_pointer())
        return builder.call(f, [a[1], builder.inttoptr(a[2], dp), a[3], builder.inttoptr(a[4], dp), a[5]])
    return sig, codegen


@intrinsic
def _fma(typingctx, a, b, c):
    """a b + c rounded once (llvm.fma: a fused multiply-add whatever the CPU)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        D = ir.DoubleType()
        f = cgutils.get_or_insert_function(builder.module, ir.FunctionType(D, [D, D, D]), "llvm.fma.f64")
        return builder.call(f, args)
    return sig, codegen


@intrinsic
def _fma_lanes(typingctx, acc, a, stride, x, nb):
    """The 16 doubles at address ``acc`` (row q's 4 lanes at 4 q, q = 0..3) continued by nb groups of
    4 elements: acc[4 q + c] = fma(a[q stride + 4 i + c], x[4 i + c], acc[4 q + c]) for i = 0, 1, ..
    nb - 1 in order (4-wide fused multiply-adds, llvm.fma.v4f64)."""
    i64 = types.int64
    sig = types.void(i64, i64, i64, i64, i64)

    def codegen(context, builder, signature, args):
        I64, D = ir.IntType(64), ir.DoubleType()
        V = ir.VectorType(D, 4)
        VP, DP = V.as_pointer(), D.as_pointer()
        f = cgutils.get_or_insert_function(builder.module, ir.FunctionType(V, [V, V, V]), "llvm.fma.v4f64")
        accp = builder.inttoptr(args[0], DP)
        ap = builder.inttoptr(args[1], DP)
        xp = builder.inttoptr(args[3], DP)
        slots = []
        for q in range(4):
            slot = cgutils.alloca_once(builder, V)
            builder.store(builder.load(builder.bitcast(builder.gep(accp, [ir.Constant(I64, 4 * q)]), VP), align=8), slot)
            slots.append(slot)
        with cgutils.for_range(builder, args[4]) as loop:
            off = builder.mul(loop.index, ir.Constant(I64, 4))
            xv = builder.load(builder.bitcast(builder.gep(xp, [off]), VP), align=8)
            for q in range(4):
                o = builder.add(off, builder.mul(args[2], ir.Constant(I64, q)))
                av = builder.load(builder.bitcast(builder.gep(ap, [o]), VP), align=8)
                builder.store(builder.call(f, [av, xv, builder.load(slots[q])]), slots[q])
        for q in range(4):
            builder.store(builder.load(slots[q]), builder.bitcast(builder.gep(accp, [ir.Constant(I64, 4 * q)]), VP),
                          align=8)
        return context.get_dummy_value()
    return sig, codegen


@njit(cache=True)
def _addr(a):
    return np.int64(a.ctypes.data)


@njit(cache=True)
def np_exp(fp, x, out, iw):
    """out = numpy.exp(x) (contiguous float64, n = x.size) with numpy's own inner loop (its SIMD exp
    rounds differently from libm's); ``iw`` an int64 scratch of 5. libm's exp without ``fp``."""
    n = x.size
    if fp[0] == 0:
        xf = x.ravel()
        of = out.ravel()
        for i in range(n):
            of[i] = math.exp(xf[i])
        return
    iw[0] = _addr(x)
    iw[1] = _addr(out)
    iw[2] = n
    iw[3] = 8
    iw[4] = 8
    _call_loop(fp[0], _addr(iw), _addr(iw) + 16, _addr(iw) + 24, fp[1])


@njit(cache=True)
def gemv_rows(fp, A, off, lda, rows, cols, x, y):
    """y[:rows] = A[:rows, :cols] @ x for a C-ordered block of row stride ``lda`` starting at element
    ``off`` of A's buffer, as numpy's matmul calls BLAS for it: cblas_dgemv(ColMajor, Trans, cols,
    rows, 1, A, lda, x, 1, 0, y, 1). Without BLAS: a plain loop."""
    if fp[2] == 0:
        Af = A.ravel()
        for i in range(rows):
            acc = 0.0
            for k in range(cols):
                acc += Af[off + i * lda + k] * x[k]
            y[i] = acc
        return
    _call_dgemv(fp[2], 102, 112, cols, rows, 1.0, _addr(A) + 8 * off, lda, _addr(x), 1, 0.0, _addr(y), 1)


@njit(cache=True)
def ddot(fp, n, a, b):
    """numpy.dot of two contiguous float64 vectors of length n (cblas_ddot), or a plain loop."""
    if fp[3] == 0:
        s = 0.0
        for i in range(n):
            s += a[i] * b[i]
        return s
    return 0.0 + _call_ddot(fp[3], n, _addr(a), 1, _addr(b), 1)


@njit(cache=True)
def _pairwise_block(a, off, n):
    """numpy's pairwise summation below 129 elements: a plain loop below 8, else 8 accumulators."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[off + i]
        return res
    r0, r1, r2, r3 = a[off], a[off + 1], a[off + 2], a[off + 3]
    r4, r5, r6, r7 = a[off + 4], a[off + 5], a[off + 6], a[off + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[off + i]
        r1 += a[off + i + 1]
        r2 += a[off + i + 2]
        r3 += a[off + i + 3]
        r4 += a[off + i + 4]
        r5 += a[off + i + 5]
        r6 += a[off + i + 6]
        r7 += a[off + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[off + i]
        i += 1
    return res


@njit(cache=True)
def pairwise_sum(a, off, n):
    """numpy's pairwise summation of a[off:off + n] (contiguous), as np.add.reduce does it: blocks of
    up to 128 (_pairwise_block), longer runs split in halves at a multiple of 8 and the two sums
    added. The recursion of the reference as an explicit stack (numba's cache does not keep
    recursive functions)."""
    if n <= 128:
        return _pairwise_block(a, off, n)
    so = np.empty(64, np.int64)
    sn = np.empty(64, np.int64)
    st = np.zeros(64, np.int64)
    vals = np.empty(64)
    nv = 0
    top = 0
    so[0], sn[0], st[0] = off, n, 0
    while top >= 0:
        o, k = so[top], sn[top]
        if k <= 128:
            vals[nv] = _pairwise_block(a, o, k)
            nv += 1
            top -= 1
            continue
        n2 = k // 2
        n2 -= n2 % 8
        if st[top] == 0:                 # the first half
            st[top] = 1
            top += 1
            so[top], sn[top], st[top] = o, n2, 0
        elif st[top] == 1:               # the second half
            st[top] = 2
            top += 1
            so[top], sn[top], st[top] = o + n2, k - n2, 0
        else:                            # both done: first + second
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
    return vals[0]


@njit(cache=True)
def warm():
    """Nothing: its first call initialises numba's CPU target (kernels._start_numba)."""
    return 0


# ---- fuzzy basis, eq. 21-24 (reference: fuzzy.FuzzyBasis.xi) ---------------------------------------
@njit(cache=True)
def basis(x, scale, centres, width, out, fp, iw):
    """xi(x) of eq. 24 into ``out`` (n_sets^d,): normalised Gaussian memberships (eq. 21) of the
    inputs scaled to [-3, 3] and saturated, and their Kronecker product, taken from the last input
    backwards (element = m_0 (m_1 (... (m_{d-2} m_{d-1})))), as the reference does: exp by numpy's
    own loop, each row's sum by numpy's pairwise summation, so the same bits."""
    d = scale.shape[0]
    ns = centres.shape[0]
    e = np.empty((d, ns))
    m = np.empty((d, ns))
    for i in range(d):
        s = min(max(x[i] * scale[i], -UNIVERSE), UNIVERSE)
        for k in range(ns):
            a = (s - centres[k]) / width
            e[i, k] = -(a * a)
    np_exp(fp, e, m, iw)                                         # eq. 21
    mf = m.ravel()
    for i in range(d):
        tot = pairwise_sum(mf, i * ns, ns)
        for k in range(ns):
            m[i, k] = m[i, k] / tot                              # eq. 24's normalisation
    size = out.shape[0]
    # levels from the last input backwards in two scratch buffers (no aliasing: vectorisable),
    # the last level straight into ``out``
    A = np.empty(max(size // ns, ns))
    B = np.empty(max(size // ns, ns))
    for k in range(ns):
        A[k] = m[d - 1, k]
    cur = ns
    for lev in range(d - 2, 0, -1):
        for i in range(ns):
            a = m[lev, i]
            o = i * cur
            for j in range(cur):
                B[o + j] = a * A[j]
        A, B = B, A
        cur *= ns
    if d == 1:
        for k in range(ns):
            out[k] = A[k]
        return out
    for i in range(ns):
        a = m[0, i]
        o = i * cur
        for j in range(cur):
            out[o + j] = a * A[j]
    return out


# ---- eq. 30 (reference: bcfaa.theta_step_inplace, predictor.bcfaa_theta_step) ---------------------
@njit(cache=True)
def theta_step(thetaT, xi0, xi1, xi2, c0, c1, c2, h):
    """theta[:, j] <- theta[:, j] - (xi_j c_j) h in place, c_j = gamma_j z2_j: explicit Euler of
    eq. 30, the reference's operations (xi c, then * h, then subtracted) element by element.
    ``thetaT`` is theta.T: theta is column-major, so its transpose is a C-contiguous (3, N)."""
    n = thetaT.shape[1]
    t0 = thetaT[0]
    t1 = thetaT[1]
    t2 = thetaT[2]
    for i in range(n):
        t0[i] = t0[i] - (xi0[i] * c0) * h
    for i in range(n):
        t1[i] = t1[i] - (xi1[i] * c1) * h
    for i in range(n):
        t2[i] = t2[i] - (xi2[i] * c2) * h
    return thetaT


# ---- SVD loads, eq. 32-40 (reference: environment.svd_load) ------------------------------------------
@njit(cache=True)
def _mod(a, b):
    """numpy's float mod (sign of the divisor), as gnc.ssa uses it."""
    m = np.fmod(a, b)
    if m != 0.0:
        if (b < 0.0) != (m < 0.0):
            m += b
    else:
        m = math.copysign(0.0, b)
    return m


@njit(cache=True)
def _ssa(a):
    """gnc.ssa on a float: wrap to (-pi, pi]."""
    w = _mod(a + math.pi, TWO_PI) - math.pi
    if w <= -math.pi:
        w = w + TWO_PI
    return w


@njit(cache=True)
def _interp(x, xp, fp):
    """numpy.interp at one point (numpy's formula: slope (x - xp_j) + fp_j, its edge rules)."""
    n = xp.shape[0]
    if x < xp[0]:
        return fp[0]
    if x > xp[n - 1]:
        return fp[n - 1]
    if x == xp[n - 1]:
        return fp[n - 1]
    lo = 0
    hi = n - 1
    while hi - lo > 1:                  # xp[lo] <= x < xp[hi]
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo])
    r = slope * (x - xp[lo]) + fp[lo]
    if math.isnan(r):
        r = slope * (x - xp[lo + 1]) + fp[lo + 1]
        if math.isnan(r) and fp[lo] == fp[lo + 1]:
            r = fp[lo]
    return r


@njit(cache=True)
def svd_load(eta, nu, c, gtab, cxt, cyt, cnt):
    """b = tau_wind + tau_wave + tau_current (eq. 32) in the body frame, the reference's float
    arithmetic. ``c`` holds the parameter-only numbers the wrapper computes with the reference's
    own expressions (kernels._svd_constants); ``gtab``, ``cxt``, ``cyt``, ``cnt`` the Isherwood table."""
    psi = eta[2]
    # wind, eq. 33-35: the air velocity relative to the moving ship, from angle gamma
    vn, ve, half_rho_air, A_T, A_L, L = c[0], c[1], c[2], c[3], c[4], c[5]
    co, si = math.cos(psi), math.sin(psi)
    uw, vw = co * vn + si * ve, -si * vn + co * ve
    urw, vrw = nu[0] - uw, nu[1] - vw
    VR2 = urw * urw + vrw * vrw
    wx = 0.0
    wy = 0.0
    wn = 0.0
    if VR2 != 0.0:
        gamma = math.atan2(vrw, urw)
        a = abs(gamma * RAD2DEG)
        sign = 1.0 if gamma >= 0 else -1.0
        cx = _interp(a, gtab, cxt)
        cy = -sign * _interp(a, gtab, cyt)
        cn = -sign * _interp(a, gtab, cnt)
        q = half_rho_air * VR2
        wx, wy, wn = q * cx * A_T, q * cy * A_L, q * cn * A_L * L
    # waves, eq. 36-37: chi from the direction the waves travel to
    wave_dir, qx, qy, qn = c[6], c[7], c[8], c[9]
    chi = _ssa(wave_dir - psi) + math.pi
    vx, vy, vn_ = qx * math.cos(chi), qy * math.sin(chi), qn * math.sin(chi)
    # current, eq. 40
    cur_dir, px, py, pn = c[10], c[11], c[12], c[13]
    g = _ssa(cur_dir - psi)
    cu, cv, cr = px * math.cos(g), py * math.sin(g), pn * math.sin(2.0 * g)
    out = np.empty(3)
    out[0] = (wx + vx) + cu
    out[1] = (wy + vy) + cv
    out[2] = (wn + vn_) + cr
    return out


# ---- predictor horizon (reference: predictor.Predictor._end_state) ---------------------------------------
@njit(cache=True)
def gemm_nt(fp, A, lda, B, ldb, M, N, K, C):
    """C (M, N) = A (M, K; row stride lda) @ B.T, B (N, K; row stride ldb), both C-ordered, as numpy's
    matmul calls BLAS for ``A @ B.T``: cblas_dgemm(RowMajor, NoTrans, Trans, M, N, K, 1, A, lda, B,
    ldb, 0, C, N). Without BLAS: a plain loop."""
    if fp[4] == 0:
        Af = A.ravel()
        Bf = B.ravel()
        Cf = C.ravel()
        for i in range(M):
            for j in range(N):
                acc = 0.0
                for k in range(K):
                    acc += Af[i * lda + k] * Bf[j * ldb + k]
                Cf[i * N + j] = acc
        return
    _call_dgemm(fp[4], 101, 111, 112, M, N, K, 1.0, _addr(A), lda, _addr(B), ldb, 0.0, _addr(C), N)


#: z_l blocks per BLAS call in :func:`horizon_product` (4 G outputs; each call's length covers the
#: last block's non-zero columns)
HORIZON_GROUP = 8


@njit(cache=True)
def horizon_product(fp, big, lda, m, vec, Z, group):
    """Z = big[:4 (m + 1), :7 + 3 m] @ vec, the horizon's dense product [Phi^m | K_w | K] [z0, w, U],
    with numpy's bits and about half its work: row block l (z_l, 4 rows) is non-zero in its first
    7 + 3 l columns only (K[l, j] = 0 for j >= l). numpy calls cblas_dgemv(ColMajor, Trans, cols,
    rows, ...) (:func:`gemv_rows`); OpenBLAS's dgemv_t computes each group of 4 outputs by one
    kernel over the first cols - cols % 4 columns, then adds the last cols % 4 columns' products.
    A zero product added to a partial sum leaves it unchanged, so blocks l .. l + group - 1 are
    computed by one dgemv over their leading columns, their count rounded up to a multiple of 4
    (the whole row when that passes cols - cols % 4): the same kernel calls on the same non-zero
    products. Measured bit-identical to the full product (tests/test_kernels.py, every m of the
    catalogue's predictors, random and co-simulation vectors); ``group`` <= 0, a non-finite
    element of vec (0 * inf is NaN, not 0) or no BLAS: the full product."""
    rows, cols = (m + 1) * 4, 7 + 3 * m
    ok = group > 0 and fp[2] != 0
    if ok:
        for i in range(cols):
            if not math.isfinite(vec[i]):
                ok = False
                break
    if not ok:
        gemv_rows(fp, big, 0, lda, rows, cols, vec, Z)
        return
    kb = cols - (cols & 3)
    l = 0
    while l <= m:
        l1 = min(l + group, m + 1)                   # blocks l .. l1 - 1
        n_cols = (7 + 3 * (l1 - 1) + 3) & ~3         # the last block's non-zero columns, to 4
        if n_cols > kb:
            n_cols = cols
        gemv_rows(fp, big, 4 * l * lda, lda, 4 * (l1 - l), n_cols, vec, Z[4 * l:])
        l = l1


@njit(cache=True)
def horizon_lanes(fp, big, P8, R, lda, m, vec, Z):
    """:func:`horizon_product` (numpy's bits) reading O(m) numbers instead of the matrix: OpenBLAS's
    dgemv_t kernel here computes each output as 4 lanes (measured: this replay matches it bit for bit),
    lane c a chain of fused multiply-adds from +0 over the columns k = c mod 4 in order, added as
    (lane 0 + lane 2) + (lane 1 + lane 3); the last cols % 4 columns' products are added after.
    Row block l's columns 7.. are the block-Toeplitz K[l, j] = G[l - 1 - j] (zero for j >= l), so
    rows q of all blocks are read from one reversed copy ``R`` (4, 3 N + 8) (row q, element k >= 7
    of block l at R[q, 3 (N - l) - 7 + k]) and the first 7 columns from ``P8`` (rows, 8); these
    chains are replayed for every block whose non-zero columns end before the tail, the rest by
    BLAS. kernels._check_routines verifies this replay against the BLAS at load (``fp[5]``, else
    0: :func:`horizon_product`, itself verified at load (``fp[6]``, else 0: the full product));
    ``R`` empty (a matrix without that structure) likewise."""
    if fp[5] == 0 or R.shape[0] != 4:
        # the trimmed product where it was verified at load (fp[6]), else numpy's full product
        horizon_product(fp, big, lda, m, vec, Z, HORIZON_GROUP if fp[6] != 0 else 0)
        return
    rows, cols = (m + 1) * 4, 7 + 3 * m
    for i in range(cols):
        if not math.isfinite(vec[i]):
            gemv_rows(fp, big, 0, lda, rows, cols, vec, Z)
            return
    N = (R.shape[1] - 8) // 3
    kb = cols - (cols & 3)
    rs = R.shape[1]
    Rf = R.ravel()
    acc = np.empty(16)
    l = 0
    while l <= m:
        n_l = 7 + 3 * l                       # block l's non-zero columns
        if ((n_l + 3) & ~3) > kb:             # they reach the tail: BLAS from here
            break
        r0 = 3 * (N - l) - 7
        for q in range(4):
            r = 4 * l + q
            for c in range(4):
                acc[4 * q + c] = _fma(P8[r, c], vec[c], 0.0)
            for c in range(3):
                acc[4 * q + c] = _fma(P8[r, 4 + c], vec[4 + c], acc[4 * q + c])
            if n_l > 7:
                acc[4 * q + 3] = _fma(Rf[r0 + q * rs + 7], vec[7], acc[4 * q + 3])
        nb = (n_l - 8) // 4 if n_l > 8 else 0
        if nb > 0:
            _fma_lanes(_addr(acc), _addr(Rf) + 8 * (r0 + 8), rs, _addr(vec) + 64, nb)
        k = 8 + 4 * nb
        while k < n_l:
            for q in range(4):
                acc[4 * q + (k & 3)] = _fma(Rf[r0 + q * rs + k], vec[k], acc[4 * q + (k & 3)])
            k += 1
        for q in range(4):
            Z[4 * l + q] = 0.0 + ((acc[4 * q] + acc[4 * q + 2]) + (acc[4 * q + 1] + acc[4 * q + 3]))
        l += 1
    if l <= m:
        gemv_rows(fp, big, 4 * l * lda, lda, rows - 4 * l, cols, vec, Z[4 * l:])


@njit(cache=True)
def end_state(fp, big, P8, R, PhiC, GammaC, gw, h, eta, nu, w, U):
    """State at the end of a horizon of m = U.shape[0] steps, Predictor._end_state's arithmetic in
    its order, with numpy's BLAS calls made the same way: z_0..z_m = [Phi^m | K_w | K] [z0, w, U]
    (one dgemv on the leading block of ``big``), z at the Gauss nodes of each step (PhiC z_l +
    GammaC (U_l + w): two dgemm, or dgemv for one step, as numpy's matmul chooses), x and y by
    3-point Gauss-Legendre quadrature of R(psi) [u, v] (numpy's pairwise sums over the steps, the
    weights by ddot). Returns (eta_end, nu_end). A second copy of the reference on purpose: its
    bits are those of numpy's BLAS calls (and of the dgemv kernel's lanes, :func:`horizon_lanes`),
    which a numba compilation of the numpy code would not make (numba's ``@`` calls scipy's BLAS
    its own way, its ``sum`` adds in another order)."""
    m = U.shape[0]
    lda = big.shape[1]
    rows, cols = (m + 1) * 4, 7 + 3 * m
    vec = np.empty(cols)
    vec[0] = eta[2]
    for i in range(3):
        vec[1 + i] = nu[i]
        vec[4 + i] = w[i]
    for l in range(m):
        for j in range(3):
            vec[7 + 3 * l + j] = U[l, j]
    Z = np.empty(rows)
    horizon_lanes(fp, big, P8, R, lda, m, vec, Z)
    sx = np.empty(3)
    sy = np.empty(3)
    if m == 0:
        for c in range(3):
            sx[c] = 0.0
            sy[c] = 0.0
    else:
        UW = np.empty((m, 3))
        for l in range(m):
            for j in range(3):
                UW[l, j] = U[l, j] + w[j]
        A = np.empty((9, m))
        B = np.empty((9, m))
        if m == 1:
            gemv_rows(fp, PhiC, 0, 4, 9, 4, Z, A.ravel())
            gemv_rows(fp, GammaC, 0, 3, 9, 3, UW.ravel(), B.ravel())
        else:
            gemm_nt(fp, PhiC, 4, Z, 4, 9, m, 4, A)
            gemm_nt(fp, GammaC, 3, UW, 3, 9, m, 3, B)
        X = np.empty(m)
        Y = np.empty(m)
        for c in range(3):
            for l in range(m):
                p = A[c, l] + B[c, l]
                uu = A[3 + c, l] + B[3 + c, l]
                vv = A[6 + c, l] + B[6 + c, l]
                co, si = math.cos(p), math.sin(p)
                X[l] = co * uu - si * vv
                Y[l] = si * uu + co * vv
            sx[c] = pairwise_sum(X, 0, m)
            sy[c] = pairwise_sum(Y, 0, m)
    dx = ddot(fp, 3, gw, sx)
    dy = ddot(fp, 3, gw, sy)
    eta_end = np.empty(3)
    nu_end = np.empty(3)
    eta_end[0] = eta[0] + h * dx
    eta_end[1] = eta[1] + h * dy
    eta_end[2] = Z[4 * m]
    nu_end[0], nu_end[1], nu_end[2] = Z[4 * m + 1], Z[4 * m + 2], Z[4 * m + 3]
    return eta_end, nu_end


@njit(cache=True)
def end_state_fast(Phi, Gamma, PhiC, GammaC, gw, h, eta, nu, w, U):
    """State at the end of a horizon of U.shape[0] steps: z = [psi, u, v, r] by the exact ZOH
    recursion z_{l+1} = Phi z_l + Gamma (U_l + w), z at the three Gauss nodes of each step
    (row 3 q + c of PhiC / GammaC: variable q of (psi, u, v) at node c), and x, y by 3-point
    Gauss-Legendre quadrature of R(psi) [u, v]: O(m) work, where the reference (and
    :func:`end_state`) evaluates the same samples from the dense kernel [Phi^m | K_w | K], O(m^2),
    70 % zeros; equal to rounding only (the opt-in fast mode). Returns (eta_end, nu_end)."""
    m = U.shape[0]
    z = np.empty(4)
    zn = np.empty(4)
    v = np.empty(3)
    z[0], z[1], z[2], z[3] = eta[2], nu[0], nu[1], nu[2]
    sx = np.zeros(3)
    sy = np.zeros(3)
    for l in range(m):
        for j in range(3):
            v[j] = U[l, j] + w[j]
        for c in range(3):
            p = 0.0
            uu = 0.0
            vv = 0.0
            for a in range(4):
                p += PhiC[c, a] * z[a]
                uu += PhiC[3 + c, a] * z[a]
                vv += PhiC[6 + c, a] * z[a]
            for a in range(3):
                p += GammaC[c, a] * v[a]
                uu += GammaC[3 + c, a] * v[a]
                vv += GammaC[6 + c, a] * v[a]
            co, si = math.cos(p), math.sin(p)
            sx[c] += co * uu - si * vv
            sy[c] += si * uu + co * vv
        for i in range(4):
            acc = 0.0
            for a in range(4):
                acc += Phi[i, a] * z[a]
            for a in range(3):
                acc += Gamma[i, a] * v[a]
            zn[i] = acc
        for i in range(4):
            z[i] = zn[i]
    dx = gw[0] * sx[0] + gw[1] * sx[1] + gw[2] * sx[2]
    dy = gw[0] * sy[0] + gw[1] * sy[1] + gw[2] * sy[2]
    eta_end = np.empty(3)
    nu_end = np.empty(3)
    eta_end[0] = eta[0] + h * dx
    eta_end[1] = eta[1] + h * dy
    eta_end[2] = z[0]
    nu_end[0], nu_end[1], nu_end[2] = z[1], z[2], z[3]
    return eta_end, nu_end


@njit(cache=True)
def inputs_range(history, head, lag, current):
    """Rows of Predictor._inputs_range: u_i[k - lag] from the ring buffer (slot head - lag + 1,
    mod L) where lag >= 1, else the current command of channel i."""
    L = history.shape[0]
    m = lag.shape[0]
    U = np.empty((m, 3))
    for r in range(m):
        for i in range(3):
            g = lag[r, i]
            if g <= 0:
                U[r, i] = current[i]
            else:
                U[r, i] = history[(head - g + 1) % L, i]
    return U


# ---- predictor update (reference: predictor.Predictor.update, observe) --------------------------------
@njit(cache=True)
def one_step_nu(fp, Phi, Gamma, nu, delivered, w):
    """nu predicted one step ahead: Phi[1:, 1:] nu + Gamma[1:, :] (delivered + w), the two 3 x 3
    products by BLAS as numpy calls it (``Phi``, ``Gamma``: the C-ordered 4 x 4 and 4 x 3)."""
    a = np.empty(3)
    b = np.empty(3)
    dw = np.empty(3)
    for k in range(3):
        dw[k] = delivered[k] + w[k]
    gemv_rows(fp, Phi, 5, 4, 3, 3, nu, a)
    gemv_rows(fp, Gamma, 3, 3, 3, 3, dw, b)
    out = np.empty(3)
    for i in range(3):
        out[i] = a[i] + b[i]
    return out


# ---- the compensated BCFAA command (reference: predictor.bcfaa_compensated with future="hold") -------
def bcfaa_terms(eta, nu, K1, K2, eta_d, M, D):
    """The non-fuzzy part of eq. 16/27 at (eta, nu): bcfaa.law_terms itself, linked in at load.

    A placeholder, never compiled: :func:`bcfaa_command` runs in the copy of this module that
    dpcosim.kernels.linked() imports, whose source is this file's with
    ``from <the twin of bcfaa.law_terms> import law_terms as bcfaa_terms`` appended (one source:
    the reference's own text, compiled; the twin's content address is part of that copy's, so
    numba's cache follows any change of either)."""
    raise NotImplementedError("bcfaa_terms is linked at load: call bcfaa_command from dpcosim.kernels.linked()")


@njit(cache=True)
def bcfaa_command(fp, iw, exact, history, head, lag, n, levels, Phi, Gamma, big, P8, R, PhiC, GammaC, gw, h, eta, nu, w,
                  thetaT, ff, K1, K2, eta_d, M, D, scale, centres, width, tau, eta_p, nu_p, xi_p, z2_p):
    """Compensated BCFAA command at t_k (Predictor.command with BCFAALaw, future "hold"): the
    distinct delays ``levels`` in ascending order; for each, the horizon continued from the previous
    level (inputs from the history ring buffer or the commands just computed, end_state), then the
    law of eq. 16/27 at the predicted state for the channels of that delay. Fills ``tau`` (3,),
    ``eta_p``, ``nu_p`` (3, 3) (row j: channel j's predicted state), ``xi_p`` (3, N) (row j: the
    basis there) and ``z2_p`` (3, 3) (row j: z2 there), what eq. 30 needs next."""
    e = eta.copy()
    v = nu.copy()
    n_prev = 0
    x6 = np.empty(6)
    for i in range(3):
        tau[i] = 0.0
    for li in range(levels.shape[0]):
        nl = levels[li]
        if nl > n_prev:
            U = inputs_range(history, head, lag[n_prev:nl], tau)
            if exact or nl - n_prev <= 1:
                e, v = end_state(fp, big, P8, R, PhiC, GammaC, gw, h, e, v, w, U)
            else:
                e, v = end_state_fast(Phi, Gamma, PhiC, GammaC, gw, h, e, v, w, U)
            n_prev = nl
        known, rtz1, k2z2, z2 = bcfaa_terms(e, v, K1, K2, eta_d, M, D)
        first = -1
        for j in range(3):
            if n[j] != nl:
                continue
            if first < 0:
                for i in range(3):
                    x6[i] = e[i]
                    x6[3 + i] = v[i]
                basis(x6, scale, centres, width, xi_p[j], fp, iw)
                first = j
            else:
                xi_p[j, :] = xi_p[first, :]
            fz = ddot(fp, xi_p.shape[1], thetaT[j], xi_p[j])
            tau[j] = known[j] + fz - rtz1[j] - k2z2[j] - ff[j]
            for i in range(3):
                eta_p[j, i] = e[i]
                nu_p[j, i] = v[i]
                z2_p[j, i] = z2[i]
    return tau


# ---- the predictor's observer and robustness filter (reference: Predictor.observe, filter_step) ----------
@njit(cache=True)
def observe(fp, w_hat, nu_pred, primed, alpha, Ginv, nu, out):
    """Predictor.observe into ``out``: w_hat + alpha Gamma_nu^-1 (nu - nu_pred) once primed (and
    alpha != 0), else w_hat itself; the 3 x 3 product by BLAS as numpy calls it."""
    if not primed or alpha == 0.0:
        for i in range(3):
            out[i] = w_hat[i]
        return out
    r = np.empty(3)
    g = np.empty(3)
    for i in range(3):
        r[i] = nu[i] - nu_pred[i]
    gemv_rows(fp, Ginv, 0, 3, 3, 3, r, g)
    for i in range(3):
        out[i] = w_hat[i] + alpha * g[i]
    return out


@njit(cache=True)
def filter_state(x_hat, eta, nu, beta, eta_f, nu_f):
    """predictor.filter_step into ``eta_f``, ``nu_f``: x_hat + beta (measurement - x_hat), the
    heading difference wrapped to [-pi, pi) with numpy's float mod, as the reference."""
    g = 1.0 - beta
    d0 = eta[0] - x_hat[0]
    d1 = eta[1] - x_hat[1]
    d2 = _mod((eta[2] - x_hat[2]) + math.pi, 2.0 * math.pi) - math.pi
    eta_f[0] = eta[0] - g * d0
    eta_f[1] = eta[1] - g * d1
    eta_f[2] = eta[2] - g * d2
    for i in range(3):
        nu_f[i] = nu[i] - g * (nu[i] - x_hat[3 + i])


@njit(cache=True)
def start_state(fp, w_hat, nu_pred, primed, alpha, Ginv, x_hat, beta, eta, nu, load, use_load, w, eta_f, nu_f):
    """What Predictor.command starts from: the known load w (observer, plus the measured load when
    used: Predictor._known_load) and the filtered state (Predictor.filtered)."""
    observe(fp, w_hat, nu_pred, primed, alpha, Ginv, nu, w)
    if use_load:
        for i in range(3):
            w[i] = w[i] + load[i]
    if beta == 1.0 or not primed:
        for i in range(3):
            eta_f[i] = eta[i]
            nu_f[i] = nu[i]
    else:
        filter_state(x_hat, eta, nu, beta, eta_f, nu_f)


@njit(cache=True)
def predictor_update(fp, history, head, n, alpha, Ginv, w_hat, nu_pred, primed, x_hat, beta, eta, nu, u_now,
                     load, use_load, Phi, Gamma, big, P8, R, PhiC, GammaC, gw, h):
    """Predictor.update: the observer, the delivered input u_i[k - n_i], the one-step prediction of
    nu, the robustness filter's one-step prediction x_hat (when the filter is on), and the history
    with u_now pushed (a new array: the state is immutable). Returns (history, head, w_hat,
    nu_pred, x_hat)."""
    L = history.shape[0]
    w_new = np.empty(3)
    observe(fp, w_hat, nu_pred, primed, alpha, Ginv, nu, w_new)
    w = np.empty(3)
    for i in range(3):
        w[i] = w_new[i] + (load[i] if use_load else 0.0)
    delivered = np.empty((1, 3))
    for i in range(3):
        if n[i] == 0:
            delivered[0, i] = u_now[i]
        else:
            delivered[0, i] = history[(head - n[i] + 1) % L, i]
    nu_next = one_step_nu(fp, Phi, Gamma, nu, delivered[0], w)
    if beta == 1.0:
        x_next = x_hat.copy()
    else:
        eta_f = np.empty(3)
        nu_f = np.empty(3)
        if primed:
            filter_state(x_hat, eta, nu, beta, eta_f, nu_f)
        else:
            for i in range(3):
                eta_f[i] = eta[i]
                nu_f[i] = nu[i]
        e1, v1 = end_state(fp, big, P8, R, PhiC, GammaC, gw, h, eta_f, nu_f, w, delivered)
        x_next = np.empty(6)
        for i in range(3):
            x_next[i] = e1[i]
            x_next[3 + i] = v1[i]
    head_next = (head + 1) % L
    hist = history.copy()
    for i in range(3):
        hist[head_next, i] = u_now[i]
    return hist, head_next, w_new, nu_next, x_next


@njit(cache=True)
def bcfaa_compensated(fp, iw, exact, w_hat, nu_pred, primed, alpha, Ginv, x_hat, beta, load, use_load,
                      history, head, lag, n, levels, Phi, Gamma, big, P8, R, PhiC, GammaC, gw, h, eta, nu,
                      thetaT, ff, K1, K2, eta_d, M, D, scale, centres, width, small, xi_p):
    """predictor.bcfaa_compensated (future "hold") in one call: :func:`start_state` (known load,
    filtered start state), then :func:`bcfaa_command`. ``small`` (13, 3) receives tau (row 0),
    eta_p (rows 1-3), nu_p (rows 4-6) and z2_p (rows 7-9); rows 10-12 are scratch."""
    w = small[10]
    eta_f = small[11]
    nu_f = small[12]
    start_state(fp, w_hat, nu_pred, primed, alpha, Ginv, x_hat, beta, eta, nu, load, use_load, w, eta_f, nu_f)
    bcfaa_command(fp, iw, exact, history, head, lag, n, levels, Phi, Gamma, big, P8, R, PhiC, GammaC, gw, h,
                  eta_f, nu_f, w, thetaT, ff, K1, K2, eta_d, M, D, scale, centres, width,
                  small[0], small[1:4], small[4:7], xi_p, small[7:10])
