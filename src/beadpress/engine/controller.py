"""The cell controller: YADE's ``PeriTriaxController`` as a method acting on the box.

Stress set-points are a vector ``goal`` (3,) with a ``mask`` (3,) of booleans: True = the axis is
stress-controlled (goal in Pa, compression negative), False = strain-controlled (goal = ln(L/L0)).  The
algorithm itself (compiled) is ``beadpress.engine._kernels.engine.controller_update``; its docstring states the
equations and where it follows YADE (pkg/dem/PeriIsoCompressor.cpp, 2023.02a) and where it differs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from beadpress.engine._kernels import layout


def triaxial_goal(sigma0: float, dsigma: float = 0.0) -> np.ndarray:
    """The study's goal stress (3,) [Pa, compression < 0]: (-sigma0 + dsigma sigma0, -sigma0, -sigma0), the x
    compression reduced by the fraction ``dsigma`` (the Bain path to FCC for dsigma > 0).  The one place
    the formula is written: the controller, the certificate, the progress line and the reference phases
    all take it from here."""
    return np.array([-sigma0 + dsigma * sigma0, -sigma0, -sigma0], dtype=np.float64)  # as YADE's script writes it


@dataclass(frozen=True)
class PeriTriax:
    """Controller parameters (SI).  Defaults are the beadpress/YADE-script defaults.

    goal: (3,) target stresses (Pa, negative = compression) or strains per axis; mask: (3,) stress-controlled.
    max_strain_rate: cap on |edot| (1/s).  rel_stress_tol / abs_stress_tol: stress tolerance (relative, Pa).
    max_unbalanced: unbalanced-force tolerance.  grow_damping: YADE's growDamping.  global_update: steps
    between exact stress/stiffness evaluations (YADE's globUpdate).
    """

    goal: tuple = (-1e6, -1e6, -1e6)
    mask: tuple = (True, True, True)
    max_strain_rate: float = 0.1
    rel_stress_tol: float = 1e-3
    abs_stress_tol: float = 1e3
    max_unbalanced: float = 1e-3
    grow_damping: float = 0.25
    global_update: int = 5

    @classmethod
    def triaxial(cls, sigma0: float, dsigma: float = 0.0, **kw) -> PeriTriax:
        """Goal (-sigma0 + dsigma sigma0, -sigma0, -sigma0): dsigma > 0 reduces the x compression."""
        return cls(goal=tuple(float(g) for g in triaxial_goal(sigma0, dsigma)), mask=(True, True, True), **kw)

    @classmethod
    def fixed_cell(cls) -> PeriTriax:
        """All axes strain-controlled at their current strain: the cell never moves."""
        return cls(goal=(0.0, 0.0, 0.0), mask=(False, False, False), max_unbalanced=-1.0)

    def kernel_control(self, memory: np.ndarray) -> layout.Control:
        """The kernel's view of this controller acting on the flat memory ``memory`` (State.controller)."""
        return layout.control(self.goal, self.mask, self.max_strain_rate, self.rel_stress_tol,
                              self.abs_stress_tol, self.max_unbalanced, self.grow_damping, self.global_update,
                              memory)
