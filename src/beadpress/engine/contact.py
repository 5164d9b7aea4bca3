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

The law is one object, :data:`HERTZ` (a :class:`ScalarLaw`): three scalar numba functions of the overlap --
force, stiffness (dF/d delta), energy -- each formula written once, here, and a fused ``pair`` that the
generic neighbour loop of ``beadpress.engine._kernels.engine`` inlines for every pair (``variants(law)``
compiles the loop with it).  The certificate's Hessian (``beadpress.engine.stability``) takes F and kn from
the same functions, compiled the same way (``beadpress.engine._kernels.hessian.pair_law``).  A new law is a
new :class:`ScalarLaw` of functions of the same signatures, and a material whose ``law`` property returns it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass


def hertz_force(delta, k):
    """Hertz normal force F = k delta^(3/2) [N] for overlap ``delta`` >= 0 [m] and constant ``k`` [N m^-1.5]."""
    return k * delta * math.sqrt(delta)


def hertz_stiffness(delta, k):
    """Tangent normal stiffness kn = dF/d(delta) = 3/2 k delta^(1/2) [N/m]."""
    return 1.5 * k * math.sqrt(delta)


def hertz_energy(delta, k):
    """Elastic energy U = 2/5 k delta^(5/2) = 2/5 F delta [J], so that F = dU/d(delta)."""
    return 0.4 * hertz_force(delta, k) * delta


def hertz_overlap(force, k):
    """Inverse of :func:`hertz_force`: delta = (F / k)^(2/3) [m] for a force F >= 0 [N]."""
    return (force / k) ** (2.0 / 3.0)


def hertz(delta, k):
    """``(F [N], U [J], kn [N/m])`` of overlap ``delta`` [m] >= 0 (zeros at 0): the fused law the pair loop
    inlines (after inlining, the square root is computed once)."""
    return hertz_force(delta, k), hertz_energy(delta, k), hertz_stiffness(delta, k)


@dataclass(frozen=True)
class ScalarLaw:
    """A normal contact law of the overlap delta [m] and one constant k, as compiled numba functions.

    ``force(delta, k)`` [N], ``stiffness(delta, k)`` = dF/d(delta) [N/m], ``energy(delta, k)`` [J] with
    F = dU/d(delta), ``overlap(F, k)`` the inverse of ``force``, and ``pair(delta, k) -> (F, U, kn)`` the
    three at once (what the pair loop calls).  Every function is valid for delta >= 0 and gives zeros at
    delta = 0 (the loop calls it branch-free on pairs that do not touch).  ``name`` tells the compiled
    variants apart (numba's on-disk cache)."""

    name: str
    force: object
    stiffness: object
    energy: object
    overlap: object
    pair: object


#: The law's functions, compiled (numba, ``inline="always"``) by :func:`hertz_law` on first use.
_LAW_FUNCTIONS = ("hertz_force", "hertz_stiffness", "hertz_energy", "hertz_overlap", "hertz")


@functools.cache
def hertz_law() -> ScalarLaw:
    """:data:`HERTZ`, frictionless Hertz (the module docstring): YADE's Hertz-Mindlin with zero friction.

    numba is imported here, when a kernel first needs the law, not with this module: the configuration
    (:mod:`beadpress.engine.config`) subclasses :class:`Hertz`, and a command that rejects its input should
    not wait for numba (0.8 s).  The module's functions are replaced by their compiled dispatchers, so that
    ``hertz`` calls the compiled ``hertz_force``, ... and the kernels inline them."""
    from numba import njit

    g = globals()
    for name in _LAW_FUNCTIONS:
        g[name] = njit(cache=True, inline="always")(g[name])
    return ScalarLaw("hertz", hertz_force, hertz_stiffness, hertz_energy, hertz_overlap, hertz)


def __getattr__(name: str):
    """``HERTZ``: :func:`hertz_law` (compiled on first access, PEP 562)."""
    if name == "HERTZ":
        return hertz_law()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Hertz:
    """Material constants of identical beads and the derived Hertz constants (SI units)."""

    radius: float = 0.01
    young: float = 1e9
    poisson: float = 0.3
    density: float = 2600.0

    @property
    def law(self):
        """The scalar contact law the step kernel and the Hessian are compiled with: :data:`HERTZ`."""
        return hertz_law()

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
        """The law's force at overlap ``delta`` [m] of these beads [N] (0 for delta <= 0)."""
        return float(self.law.force(delta, self.k)) if delta > 0 else 0.0

    def stiffness(self, delta: float) -> float:
        """The law's tangent stiffness dF/d(delta) at overlap ``delta`` [N/m] (0 for delta <= 0)."""
        return float(self.law.stiffness(delta, self.k)) if delta > 0 else 0.0

    def energy(self, delta: float) -> float:
        """The law's elastic energy at overlap ``delta`` [J] (0 for delta <= 0)."""
        return float(self.law.energy(delta, self.k)) if delta > 0 else 0.0

    def overlap(self, force: float) -> float:
        """The overlap [m] at which the law's force is ``force`` [N] (inverse of :meth:`force`)."""
        return float(self.law.overlap(force, self.k))
