"""The PID of the delayed catalogue systems, FMU-level and in a co-simulation, against eq. 41 (sign
erratum corrected, SPEC section 4) evaluated here by hand with the eq. 43 gains typed from the paper.

These tests hold the whole chain system file -> start values -> controller FMU -> command to the
paper's printed gains, so that a gain mistyped in ``systems/base/pid_eq43.toml`` (or lost on the way
into the FMU) fails at the FMU's output, not only in the file check of tests/test_system_file.py.
Every gain is isolated: KP from a pose error at rest, KD from a velocity at the set-point, KI from
the change of the command over one step at a fixed state (the integral adds h e there).

The laws are written out here (eq. 2 and eq. 41), not taken from dpcosim.pid.
"""

import math
import os
from pathlib import Path

import numpy as np
import pytest

from conftest import R_typed
from orchestration import system as system_mod
from orchestration.build import DEFAULT_OUT
from orchestration.run import run_system

FMU_DIR = Path(os.environ.get("DPCOSIM_FMU_DIR", DEFAULT_OUT))
H = 0.1
STATE = ("x", "y", "psi", "u", "v", "r")
THRUST = ("tau_x", "tau_y", "tau_n")

# eq. 43 (the time-delay case), typed from the paper: [x, y, psi]
KP43 = np.array([4.6e5, 14.2e5, 8.1e8])
KI43 = np.array([10.0, 0.5, 0.4])
KD43 = np.array([3.0e6, 7.4e6, 3.5e9])


def eq41(eta, nu, integral):
    """tau = -R(psi)^T (KP e + KI int e + KD R(psi) nu), e = eta - 0 with the heading wrapped."""
    e = np.array(eta, dtype=float)
    e[2] = (e[2] + math.pi) % (2.0 * math.pi) - math.pi
    R = R_typed(eta[2])
    return -R.T @ (KP43 * e + KI43 * np.asarray(integral) + KD43 * (R @ np.asarray(nu)))


def controller_start(name):
    """The controller's start values of catalogue system ``name``, the predictor off (the law alone)."""
    start = dict(system_mod.load(name).components["controller"].start)
    start["predictor"] = 0
    return start


@pytest.mark.parametrize("name", ["pid_svd_uncompensated", "pid_svd"])
def test_pid_fmu_with_the_systems_start_values_commands_eq41_with_the_eq43_gains(slave, name):
    s = slave("controller_pid", controller_start(name))
    eta0 = np.array([-10.0, -5.0, math.radians(-10.0)])        # section 4's initial pose
    # KP: pose error at rest. At psi = -10 deg every KP mixes into X and Y: check the body command
    # against the law typed here, and, rotated back to the earth frame, against -KP e itself.
    s.set(**dict(zip(STATE, [*eta0, 0.0, 0.0, 0.0])))
    tau = s.get(*THRUST)
    np.testing.assert_allclose(tau, eq41(eta0, np.zeros(3), np.zeros(3)), rtol=1e-13)
    np.testing.assert_allclose(R_typed(eta0[2]) @ tau, -KP43 * eta0, rtol=1e-13)
    # KD: at the set-point, heading north, moving: tau = -KD nu
    nu = np.array([0.3, -0.2, 0.004])
    s.set(**dict(zip(STATE, [0.0, 0.0, 0.0, *nu])))
    np.testing.assert_allclose(s.get(*THRUST), -KD43 * nu, rtol=1e-13)
    # KI: one step at eta0 (the integral becomes h e(eta0)); at the set-point at rest the command
    # is then the integral action alone, -KI h e(eta0) (psi = 0: no rotation)
    s.set(**dict(zip(STATE, [*eta0, 0.0, 0.0, 0.0])))
    s.step(0.0, H)
    s.set(**dict(zip(STATE, [0.0] * 6)))
    np.testing.assert_allclose(s.get(*THRUST), -KI43 * H * eta0, rtol=1e-12)


def test_short_cosimulation_of_the_delayed_pid_system_commands_eq41_with_the_eq43_gains(tmp_path):
    """pid_svd_uncompensated through the master for 3 s (Jacobi): the controller's command of row k
    is eq. 41 at the vessel state of row k with the integral I_k = h sum_{l<k} e_l (the state is
    measured without delay; the 10 ... 15 s thrust delay means the vessel drifts under the SVD load
    alone). The integral action (a few N against 1e6 ... 1e8 N) is checked on its own: the command
    minus the P and D terms typed here."""
    r = run_system("pid_svd_uncompensated", out=tmp_path, stop_time=3.0, algorithm="jacobi",
                   plot=False, fmu_dir=FMU_DIR)
    assert r.ok
    res = r.results
    x = np.column_stack([res[f"vessel.{n}"] for n in STATE])
    tau = np.column_stack([res[f"controller.{n}"] for n in THRUST])
    assert len(x) == 31
    assert np.all(res["vessel.tau_x"] == 0.0)                     # still inside the delay
    E = x[:, :3].copy()
    E[:, 2] = (E[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    integral = H * np.vstack((np.zeros(3), np.cumsum(E[:-1], axis=0)))
    ref = np.array([eq41(x[k, :3], x[k, 3:], integral[k]) for k in range(len(x))])
    scale = np.max(np.abs(ref), axis=0)
    assert np.max(np.abs(tau - ref) / scale) < 1e-12
    # the integral action alone, earth frame: R (tau - tau_PD) = -KI I
    pd = np.array([eq41(x[k, :3], x[k, 3:], np.zeros(3)) for k in range(len(x))])
    ki = np.array([R_typed(x[k, 2]) @ (tau[k] - pd[k]) for k in range(len(x))])
    np.testing.assert_allclose(ki[0], 0.0, atol=1e-6)
    np.testing.assert_allclose(ki[10:], -KI43 * integral[10:], rtol=1e-4)
