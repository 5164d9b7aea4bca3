"""Contact law: frictionless Hertz (normal force only), as YADE's Hertz-Mindlin with zero friction.

For two identical spheres of radius R, Young's modulus Y and Poisson ratio nu (YADE
``Ip2_FrictMat_FrictMat_MindlinPhys``):

    Y* = Y / (2 (1 - nu^2))          effective modulus                      [Pa]
    R* = R / 2                       effective radius                       [m]
    k  = 4/3 * Y* * sqrt(R*)         Hertz constant (YADE's ``kno``)        [N m^-3/2]
    F(delta) = k * delta^(3/2)       normal force for overlap delta = 2R - r > 0      [N]
    U(delta) = 2/5 * k * delta^(5/2) elastic energy, so that F = dU/d(delta)          [J]
    kn(delta) = 3/2 * k * sqrt(delta)   tangent normal stiffness dF/d(delta)          [N/m]
    ks(delta) = kso * sqrt(delta)    shear stiffness of Mindlin, kso = 2 sqrt(4 R*) G / (2 - nu),
                                     G = Y / (2 (1 + nu)).  No shear *force* is applied (friction 0), but
                                     YADE's PeriTriaxController averages ks into its stiffness estimate,
                                     so the controller needs it.

Source: K. L. Johnson, *Contact Mechanics* (1985), ch. 4; YADE ``pkg/dem/HertzMindlin.cpp``.

The law is a small scalar function (:func:`hertz`) that the generic neighbour loop in
``beadpress.engine._kernels.engine`` is compiled with (``variants(law)``) and calls for every pair; a new law
is a new numba function of the same signature ``law(delta, k) -> (force, energy, kn)`` and a material
whose ``law`` property returns it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numba import njit


@njit(cache=True, inline="always")
def hertz(delta, k):
    """Hertz normal force, energy and tangent stiffness for overlap ``delta`` (m) > 0 and constant ``k``.

    Returns ``(F [N], U [J], kn [N/m])`` with F = k delta^1.5, U = 0.4 k delta^2.5, kn = 1.5 k delta^0.5.
    """
    sd = math.sqrt(delta)
    f = k * delta * sd
    return f, 0.4 * f * delta, 1.5 * k * sd


@dataclass(frozen=True)
class Hertz:
    """Material constants of identical beads and the derived Hertz constants (SI units)."""

    radius: float = 0.01
    young: float = 1e9
    poisson: float = 0.3
    density: float = 2600.0

    @property
    def law(self):
        """The scalar contact law the step kernel is compiled with: :func:`hertz`."""
        return hertz

    @property
    def effective_modulus(self) -> float:
        """Y* = Y / (2 (1 - nu^2)) [Pa]."""
        return self.young / (2.0 * (1.0 - self.poisson**2))

    @property
    def effective_radius(self) -> float:
        """R* = R / 2 [m]."""
        return self.radius / 2.0

    @property
    def k(self) -> float:
        """Hertz constant k = 4/3 Y* sqrt(R*) [N m^-1.5]."""
        return 4.0 / 3.0 * self.effective_modulus * math.sqrt(self.effective_radius)

    @property
    def kso(self) -> float:
        """Mindlin shear-stiffness constant 2 sqrt(4 R*) G / (2 - nu) [N m^-1.5] (YADE's ``kso``)."""
        g = self.young / (2.0 * (1.0 + self.poisson))
        return 2.0 * math.sqrt(4.0 * self.effective_radius) * g / (2.0 - self.poisson)

    @property
    def mass(self) -> float:
        """Bead mass M = rho 4/3 pi R^3 [kg]."""
        return self.density * 4.0 / 3.0 * math.pi * self.radius**3

    @property
    def volume(self) -> float:
        """Bead volume V_p = 4/3 pi R^3 [m^3]."""
        return 4.0 / 3.0 * math.pi * self.radius**3

    def force(self, delta: float) -> float:
        """F = k delta^1.5 [N] (0 for delta <= 0)."""
        return self.k * delta**1.5 if delta > 0 else 0.0

    def energy(self, delta: float) -> float:
        """U = 2/5 k delta^2.5 [J] (0 for delta <= 0)."""
        return 0.4 * self.k * delta**2.5 if delta > 0 else 0.0

    def overlap(self, force: float) -> float:
        """Inverse of :meth:`force`: delta = (F / k)^(2/3) [m]."""
        return (force / self.k) ** (2.0 / 3.0)
