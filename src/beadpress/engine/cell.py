"""The periodic orthorhombic cell (box) and its homothetic deformation.

The cell is three edge lengths L = (Lx, Ly, Lz) [m].  Beads are stored in scaled coordinates
s = x / L (componentwise), so a change of the cell moves every bead homothetically (the affine velocity
field v_aff = edot * x of YADE's ``Cell.velGrad``) without touching s; the beads' own (fluctuating) motion
changes s.  The cell evolves as YADE's ``Cell::integrateAndUpdate``: L <- L * (1 + dt * edot) each step, so
the logarithmic strain is eps = ln(L / L0) (negative in compression).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Cell:
    """Orthorhombic periodic cell.

    lengths: current edge lengths, shape (3,), m.  reference: edge lengths at strain 0, shape (3,), m.
    """

    lengths: np.ndarray
    reference: np.ndarray

    @classmethod
    def from_lengths(cls, lengths) -> Cell:
        L = np.asarray(lengths, dtype=np.float64).copy()
        return cls(lengths=L, reference=L.copy())

    @property
    def volume(self) -> float:
        """V_c = Lx Ly Lz [m^3]."""
        return float(np.prod(self.lengths))

    @property
    def face_areas(self) -> np.ndarray:
        """A_i = L_j L_k, the area of the face normal to axis i, shape (3,) [m^2]."""
        L = self.lengths
        return np.array([L[1] * L[2], L[0] * L[2], L[0] * L[1]])

    @property
    def strain(self) -> np.ndarray:
        """Logarithmic strain eps_i = ln(L_i / L0_i), shape (3,) (negative in compression)."""
        return np.log(self.lengths / self.reference)

    def wrap(self, positions: np.ndarray) -> np.ndarray:
        """Positions (K, 3) [m] mapped into [0, L)."""
        return np.mod(positions, self.lengths)
