"""Cost of the thrust allocation (dpcosim.thrusters.Allocator.allocate): ``python benchmarks/thrusters.py``.

Prints the median cost per call [us] of the fast path (a feasible command whose least-norm
allocation is inside every disc) and of the Newton path (commands outside the capability, and
feasible ones beyond the least-norm solution), the Newton iterations, and the ratio to the ~650 us
a bcfaa_svd co-simulation step costs (README, Performance). A step with thrusters and known limits
allocates twice (the controller's saturation and the thrusters FMU).
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import orchestration  # noqa: E402,F401  (single-threaded BLAS, as in a co-simulation)
import numpy as np  # noqa: E402

from dpcosim import thrusters as th  # noqa: E402

STEP_US = 650.0


def median_us(fn, args, repeat=5):
    best = []
    for _ in range(repeat):
        t = time.perf_counter()
        for a in args:
            fn(a)
        best.append((time.perf_counter() - t) / len(args) * 1e6)
    return float(np.median(best))


def main():
    al = th.Allocator()
    rng = np.random.default_rng(0)
    cmds = rng.normal(size=(4000, 3)) * np.array([3e6, 3e6, 2e8])
    kinds = {"fast": [], "newton": []}
    iters = []
    for c in cmds:
        a = al.allocate(c)
        kinds["fast" if a.iterations == 0 else "newton"].append(c)
        if a.iterations:
            iters.append(a.iterations)
    far = [np.array([1.5e8, 1.2e8, -3e9]) * s for s in rng.uniform(0.1, 1.0, 300)]
    print(f"commands: {len(kinds['fast'])} fast path, {len(kinds['newton'])} Newton "
          f"(iterations median {np.median(iters):.0f}, max {max(iters)})")
    for label, args in (("fast path (feasible)", kinds["fast"][:1000]), ("Newton (random)", kinds["newton"][:300]),
                        ("Newton (BCFAA-size commands, far outside)", far)):
        us = median_us(al.allocate, args)
        print(f"{label:<44} {us:8.1f} us per allocation, {us / STEP_US:5.2f} x a 650 us step")


if __name__ == "__main__":
    main()
