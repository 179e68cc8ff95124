"""The robust compensation (dpcosim.predictor.ROBUST) in the pure closed loop, nonlinear vessel with
the mismatch of systems/base/mismatch.toml and the stronger corners, at the edges of the must-show
grid of issue 11: true delay 0.8 T and 1.2 T on every channel, 0.5 s of measurement latency, both
set on the plant side only (closed_loop.simulate's true_delays / latency_steps; the predictor keeps
T = 15, 10, 12 s). Settled = final |e| < 0.5 m and < 1 deg after 600 s (the issue's criterion).

The first predictor (``UNFILTERED``) fails the same case: the test can fail.
"""

import math

import numpy as np
import pytest

from dpcosim import closed_loop as cl
from dpcosim import predictor as P
from dpcosim import vessel

T = np.array([15.0, 10.0, 12.0])
MISMATCH = cl.MISMATCH_DEMO
#: the stronger mismatch, both corners (mass and damping scaled; quadratic damping and bias kept)
HEAVY = dict(MISMATCH, mass_scale=1.2, damping_scale=0.7)
LIGHT = dict(MISMATCH, mass_scale=0.8, damping_scale=1.3)


def _run(ctrl, mm, c, lat, opts, disturbance="svd"):
    vp = vessel.VesselParams(max_substep=0.1, **mm)
    return cl.simulate(ctrl, disturbance, T, compensate=True, vessel_params=vp, stop_time=600.0,
                       feedforward=isinstance(ctrl, cl.BCFAAController), predictor_options=opts,
                       true_delays=np.round(c * T, 1), latency_steps=lat)


def _settled(run):
    e = run["e"][-1]
    return (not run["diverged"]) and abs(e[0]) < 0.5 and abs(e[1]) < 0.5 and abs(math.degrees(e[2])) < 1.0


@pytest.mark.parametrize("mm, c", [(HEAVY, 0.8), (LIGHT, 1.2), (MISMATCH, 1.2)], ids=["heavy-0.8", "light-1.2", "mismatch-1.2"])
def test_robust_pid_settles_at_the_grid_edges(mm, c):
    run = _run(cl.PIDController.paper("delay"), mm, c, 5, P.ROBUST)
    e = run["e"][-1]
    print(f"PID robust c={c} L=0.5 s: final {e[0]:+.4f} m {e[1]:+.4f} m {math.degrees(e[2]):+.4f} deg, "
          f"IAE {np.round(cl.iae(run), 1)}")
    assert _settled(run)


def test_first_predictor_pid_fails_where_the_robust_one_settles():
    """PID eq. 43 + the first predictor, light corner, 1.2 T, 0.5 s: linearised growth 0.018 1/s
    (tests/test_compensated_analysis.py); after 600 s it has not settled."""
    run = _run(cl.PIDController.paper("delay"), LIGHT, 1.2, 5, P.UNFILTERED)
    e = run["e"][-1]
    print(f"PID unfiltered: final {e} diverged={run['diverged']}")
    assert not _settled(run)


def test_robust_bcfaa_settles_at_the_worst_corner():
    """BCFAA (adaptive, feedforward) + the robust predictor on the light corner (the narrowest
    linearised range, 0.751 ... 1.271 T), 1.2 T, 0.5 s latency, SVD."""
    run = _run(cl.BCFAAController(), LIGHT, 1.2, 5, P.ROBUST)
    e = run["e"][-1]
    print(f"BCFAA robust light 1.2 T 0.5 s: final {e[0]:+.4f} m {e[1]:+.4f} m {math.degrees(e[2]):+.4f} deg")
    assert _settled(run)
