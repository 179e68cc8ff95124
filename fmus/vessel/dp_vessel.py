"""Vessel FMU: thin pythonfmu wrapper of dpcosim.vessel (eq. 1-3, M and D of eq. 44-45).

Inputs are the thrust as delivered to the hull (after the connection delay) and the environment
load; outputs are the pose and velocities. Mismatch parameters default to the nominal model.
"""

import math

import numpy as np
from pythonfmu import Fmi2Causality

from dp_vessel_lib.dpcosim import vessel
from dp_vessel_lib.dpcosim.variables import ENV_LOAD, STATE, THRUST
from dp_vessel_lib.fmu_base import DPSlave


#: range of the mismatch factors on M and D (both must be > 0, eq. 44-45; a
#: vessel outside a factor 100 of the paper's is not this model any more)
SCALE_RANGE = (0.01, 100.0)
#: range of the RK4 substep [s]: the smallest bounds the work of a step (h / 1e-4 substeps)
SUBSTEP_RANGE = (1e-4, 10.0)


class DPVessel(DPSlave):
    description = ("DP ship, 3-DOF low-frequency model of Xia, Xue & Jiao (2017) eq. 1-3 with M, D of "
                   "eq. 44-45; optional mismatch Delta against the nominal model (default none)")
    internal_state = ("_x",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.inputs(*THRUST, *ENV_LOAD)
        self.outputs(*STATE)
        eta0 = vessel.ETA0_PAPER
        for name, start, unit in (("x0", eta0[0], "m"), ("y0", eta0[1], "m"), ("psi0", eta0[2], "rad"),
                                  ("u0", 0.0, "m/s"), ("v0", 0.0, "m/s"), ("r0", 0.0, "rad/s")):
            self.parameter(name, start, unit, f"Initial value of {name[:-1]}")
        lo, hi = SCALE_RANGE
        self.parameter("mass_scale", 1.0, "1", "Mismatch: true mass matrix = mass_scale * M (eq. 44)",
                       min=lo, max=hi)
        self.parameter("damping_scale", 1.0, "1", "Mismatch: true damping = damping_scale * D (eq. 45)",
                       min=lo, max=hi)
        for dof, unit in (("x", "N.s2/m2"), ("y", "N.s2/m2"), ("n", "N.m.s2/rad2")):
            self.parameter(f"d_quad_{dof}", 0.0, unit, f"Mismatch: quadratic damping, {dof} channel",
                           min=0.0)     # dissipative: a negative coefficient feeds energy in
        for dof, unit in (("x", "N"), ("y", "N"), ("n", "N.m")):
            self.parameter(f"bias_{dof}", 0.0, unit, f"Mismatch: constant unmodelled load, {dof} channel")
        self.parameter("max_substep", 0.01, "s", "Largest internal RK4 step", min=SUBSTEP_RANGE[0],
                       max=SUBSTEP_RANGE[1])
        self._x = np.zeros(6)

    def initialize(self):
        self._params = vessel.VesselParams(
            mass_scale=self.mass_scale, damping_scale=self.damping_scale,
            d_quad=np.array([self.d_quad_x, self.d_quad_y, self.d_quad_n]),
            bias=np.array([self.bias_x, self.bias_y, self.bias_n]),
            max_substep=self.max_substep)
        if not self._initialized:
            self._x = np.array([self.x0, self.y0, self.psi0, self.u0, self.v0, self.r0], dtype=float)

    def compute_outputs(self):
        return dict(zip(STATE, self._x.tolist()))

    def advance(self, t, h):
        u = np.array([getattr(self, n) for n in THRUST + ENV_LOAD])
        x = vessel.step(self._x, u, h, self._params)
        if not np.all(np.isfinite(x)):
            raise ArithmeticError("the vessel state became non-finite")
        self._x = x
