"""The BCFAA controller FMU, stepped by fmpy, against eq. 14/27, eq. 30 and the fuzzy basis of
eq. 24 typed in the tests (tests/bcfaa_typed.py), not against the FMU's bundled dpcosim.

The FMU runs on its own copy of the model package; the reference here is the paper's law typed
again with the fuzzy sets of section 4 (centres -3, -1.5, 0, 1.5, 3, width 1.5, docs/notes.md), so a
wrong basis, gain or adaptive law inside the FMU shows up as a wrong thrust once theta has moved.
"""

import numpy as np

from bcfaa_typed import bcfaa_typed, xi_typed

STATE = ("x", "y", "psi", "u", "v", "r")
THRUST = ("tau_x", "tau_y", "tau_n")
ENV = ("tau_env_x", "tau_env_y", "tau_env_n")


def test_bcfaa_fmu_with_adaptation_equals_eq_27_30_typed(slave, paper):
    h, n = 0.1, 30
    t = np.arange(n) * h
    # a vessel-like state signal inside the domains of section 4 (every input moves)
    X = np.stack([-10 + 4 * np.sin(0.3 * t), -5 + 3 * np.cos(0.2 * t), -0.17 + 0.1 * np.sin(0.4 * t),
                  0.6 * np.sin(0.5 * t), -0.4 * np.cos(0.3 * t), 0.02 * np.sin(0.6 * t)], axis=1)
    ff = np.stack([1e5 * np.sin(0.2 * t), -2e5 * np.cos(0.1 * t), 1e7 * np.sin(0.3 * t)], axis=1)
    gamma = np.array([1e9, 1e9, 1e11])          # the FMU's default gains (the paper gives none)
    s = slave("controller_bcfaa")
    np.testing.assert_array_equal(s.get("K1_x", "K1_y", "K1_psi"), paper.K1)
    np.testing.assert_array_equal(s.get("K2_u", "K2_v", "K2_r"), paper.K2)
    theta = np.zeros((15625, 3))
    for k in range(n):
        eta, nu = X[k, :3], X[k, 3:]
        s.set(**dict(zip(STATE, X[k])), **dict(zip(ENV, ff[k])))
        tau, theta_dot = bcfaa_typed(eta, nu, theta, ff[k], gamma)
        np.testing.assert_allclose(s.get(*THRUST), tau, rtol=1e-10, atol=1e-4, err_msg=f"step {k}")
        s.step(t[k], h)
        theta = theta + h * theta_dot               # explicit Euler over [t_k, t_k + h)
    # theta moved the thrust far beyond the tolerance in every channel
    fuzzy = theta.T @ xi_typed(X[-1])
    assert np.all(np.abs(fuzzy) > np.array([1e4, 1e4, 1e6])), fuzzy
