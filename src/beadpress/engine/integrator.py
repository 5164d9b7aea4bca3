"""Time integration: leapfrog with Cundall local damping, as YADE's ``NewtonIntegrator``.

Time step (YADE's ``PWaveTimeStep`` times a factor):  dt = dt_factor * R * sqrt(rho / Y).

Per step and per Cartesian component, with u the fluctuating velocity (velocity minus the affine field):
    a = F / M;   a <- a (1 - lambda sign(a (u + dt a / 2)))   (sign(0) = 0);   u <- u + dt a;
    x <- x + dt (u + edot x)      (in scaled coordinates: s <- s + dt u / L_new).
The compiled implementation is ``beadpress.engine._kernels.engine._kick_drift``.

Deliberate differences from YADE (documented in docs/validation.md): YADE integrates absolute velocities
and adds the convective term dt * prevVelGrad * v and the velocity jump (velGrad - prevVelGrad) x; written
in fluctuating variables these leave O(dt * edot) ~ 1e-6 relative, position-dependent residues that are
artefacts of the first-order splitting (they are not periodic), so beadpress applies the affine motion
exactly instead.  Rotations are not integrated: frictionless contacts exert no torque.
"""

from __future__ import annotations

import math


def time_step(radius: float, young: float, density: float, dt_factor: float = 0.5) -> float:
    """dt = dt_factor * R * sqrt(rho / Y) [s] (YADE ``PWaveTimeStep`` x ``dt_factor``)."""
    return dt_factor * radius * math.sqrt(density / young)


#: Largest dt_factor accepted.  With dt_factor = 1 the highest contact frequency at the largest allowed
#: stress (1e-2 Y) gives omega dt ~ 0.5, far inside leapfrog's limit omega dt < 2; beyond 1 YADE's own
#: advice (PWaveTimeStep is already a critical-step estimate) is exceeded.
MAX_DT_FACTOR = 1.0
