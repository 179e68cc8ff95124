"""The one-source twins against the hand-written copies they replaced (issue 25 item 3), in one process:
``python benchmarks/one_source_ab.py --before OLD/dpcosim/_kernels_jit.py``.

``--before`` is the ``_kernels_jit.py`` of a tree that still has ``vessel_step`` and ``bcfaa_terms``
(main at 34137c9); it is loaded through dpcosim.kernels' content-addressed loader next to this
tree's kernels. On the same arguments, the old ``vessel_step`` (10 RK4 substeps) against the twin
of ``vessel.rk4``, and the old ``bcfaa_compensated`` (with its copy of the law's non-fuzzy part)
against the linked copy's (the twin of ``bcfaa.law_terms``), both checked to give the same bits;
then ``--reps`` interleaved blocks (alternating which goes first), percentiles of the time per call:
the lower percentiles are the robust figures on a shared machine.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from dpcosim import bcfaa, closed_loop, kernels, predictor, vessel  # noqa: E402


def block(f, n):
    t = time.perf_counter_ns()
    for _ in range(n):
        f()
    return (time.perf_counter_ns() - t) / n / 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="an older dpcosim/_kernels_jit.py (with vessel_step, bcfaa_terms)")
    ap.add_argument("--reps", type=int, default=3000)
    args = ap.parse_args(argv)
    if not kernels.ENABLED:
        raise SystemExit(f"no compiled kernels: {kernels.REASON}")
    old = kernels._load(Path(args.before).read_bytes())
    new = kernels.linked()
    rng = np.random.default_rng(1)
    vp = vessel.VesselParams(**closed_loop.MISMATCH_DEMO)
    x = rng.normal(size=6) * [10, 10, 1, 1, 1, 0.05]
    u = np.concatenate((rng.normal(size=3) * [1e6, 1e6, 1e8], rng.normal(size=3) * [1e5, 1e5, 1e7]))
    Minv, D, q, b = kernels._vessel_arrays(vp)
    twin = kernels.compiled(vessel.rk4)
    v_old = lambda: old.vessel_step(x, u, 10, 0.01, Minv, D, q, b)   # noqa: E731
    v_new = lambda: twin(x, u, 10, 0.01, Minv, D, q, b)               # noqa: E731
    assert v_old().tobytes() == v_new().tobytes()
    pred = predictor.Predictor((15.0, 10.0, 12.0), 0.1)
    law = bcfaa.BCFAAParams()
    state = predictor.PredictorState(history=rng.normal(size=(pred.L, 3)) * [1e6, 1e6, 1e8], head=3,
                                     w_hat=rng.normal(size=3) * 1e4, nu_pred=rng.normal(size=3) * 0.1, primed=True,
                                     x_hat=rng.normal(size=6) * [10, 10, 1, 1, 1, 0.1])
    theta = np.asfortranarray(rng.normal(size=(law.basis.size, 3)) * 1e6)
    eta, nu, ff = np.array([-10.0, -5.0, -0.17]), np.array([0.3, -0.2, 0.01]), np.array([2e4, -1e4, 3e5])
    real_linked = kernels.linked

    def command(mod):
        def f():
            kernels.linked = lambda: mod
            try:
                return kernels.bcfaa_compensated(pred, state, eta, nu, theta, ff, law)
            finally:
                kernels.linked = real_linked
        return f
    c_old, c_new = command(old), command(new)
    assert all(np.array_equal(p, r) for p, r in zip(c_old()[:3], c_new()[:3]))
    for name, a, bb, n in (("vessel RK4, 10 substeps", v_old, v_new, 200), ("compensated command", c_old, c_new, 5)):
        A, B = [], []
        for i in range(args.reps):
            if i % 2:
                A.append(block(a, n))
                B.append(block(bb, n))
            else:
                B.append(block(bb, n))
                A.append(block(a, n))
        qa, qb = np.percentile(A, [5, 10, 25, 50]), np.percentile(B, [5, 10, 25, 50])
        print(f"{name}: copy p5/p10/p25/p50 {np.round(qa, 2)} us; one source {np.round(qb, 2)} us; "
              f"ratio {np.round(qb / qa, 3)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
