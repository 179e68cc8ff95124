"""Fuzzy basis of eq. 19-24: Gaussian memberships, product inference, centre-of-gravity.

Inputs ``x = [x, y, psi, u, v, r]`` (eq. 19) are scaled to the universe [-3, 3] from the domains of
section 4 (position [-30, 30] m, speed [-10, 10] m/s, heading [-pi/2, pi/2], yaw rate [-1, 1] rad/s),
saturated at its edges. Each input has ``n_sets`` Gaussian sets mu(s) = exp(-((s - a) / b)^2)
(eq. 21) with equally spaced centres a on [-3, 3] and width b = the spacing.

The paper's rule count is garbled ("N = 6^l_i", l_i = 1..5); we read it as 5 sets on each of the
6 inputs on a full grid: N = 5^6 = 15625 rules. Because the rule firing strength is a product over
inputs and the rule base is the full grid, the normalised basis of eq. 24 is separable:

    xi(x) = kron_j ( mu_j(x_j) / sum_k mu_jk(x_j) ),

computed as a Kronecker product (never by looping over rules); it sums to 1 to rounding. The
products are taken from the last input backwards, xi = m_0 (x) (m_1 (x) (... (x) m_5)), so that
every numpy product runs over a long contiguous block (5 outer rows of a growing vector) instead of
thousands of 5-element rows.
"""

from dataclasses import dataclass
import math

import numpy as np

from . import kernels as _kernels

UNIVERSE = 3.0
# Half-widths of the physical domains of section 4, in the order of eq. 19.
DOMAIN = np.array([30.0, 30.0, math.pi / 2, 10.0, 10.0, 1.0])


@dataclass(frozen=True)
class FuzzyBasis:
    """Separable Gaussian fuzzy basis on the 6 inputs of eq. 19.

    Parameters
    ----------
    n_sets : int
        Gaussian sets per input (5 gives the paper's reading N = 5^6 = 15625).
    domain : (6,) ndarray
        Half-width of each input's physical domain [m, m, rad, m/s, m/s, rad/s].
    """

    n_sets: int = 5
    domain: tuple = tuple(DOMAIN)

    def __post_init__(self):
        if self.n_sets < 2:
            raise ValueError(f"n_sets must be >= 2, got {self.n_sets!r}")
        centres = np.linspace(-UNIVERSE, UNIVERSE, self.n_sets)
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "width", centres[1] - centres[0])
        object.__setattr__(self, "_scale", UNIVERSE / np.asarray(self.domain, dtype=float))

    @property
    def size(self):
        """Number of rules N."""
        return self.n_sets ** len(self.domain)

    def scaled(self, x):
        """Inputs mapped to the universe [-3, 3] and saturated there."""
        return np.minimum(np.maximum(np.asarray(x, dtype=float) * self._scale, -UNIVERSE), UNIVERSE)

    def memberships(self, x):
        """Normalised memberships, shape (6, n_sets); each row sums to 1."""
        s = self.scaled(x)
        mu = np.exp(-(((s[:, None] - self.centres[None, :]) / self.width) ** 2))   # eq. 21
        return mu / mu.sum(axis=1, keepdims=True)

    def xi(self, x):
        """Fuzzy basis vector xi(x) of eq. 22/24, shape (N,), as a Kronecker product."""
        if _kernels.ENABLED:                    # compiled (dpcosim/kernels.py); this code is the reference  # pragma: no mutate
            return _kernels.xi(self, x)
        m = self.memberships(x)
        out = m[-1]
        for row in m[-2::-1]:
            out = np.multiply.outer(row, out).ravel()
        return out
