"""Simulation state: a plain dataclass of arrays (everything needed to continue a run exactly)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from beadpress.engine._kernels import layout
from beadpress.engine.cell import Cell


@dataclass
class State:
    """State of a periodic packing.

    scaled: bead positions in units of the cell edges, shape (K, 3) (x = scaled * lengths).
    velocity: fluctuating velocities (velocity minus the affine field edot * x), shape (K, 3), m/s.
    lengths: cell edges (3,), m.  reference: cell edges at zero strain (3,), m.
    step: steps done.  time: simulated time, s.
    controller: controller memory (YADE PeriTriaxController's stress, stiff, prevGrow, strain,
        currUnbalanced and the current strain rates), flat float64 (16,); named views: :attr:`memory`.
    ids: original index of the bead in each row, int64 (K,) (the engine re-sorts beads spatially; files
        are written in the original order).
    """

    scaled: np.ndarray
    velocity: np.ndarray
    lengths: np.ndarray
    reference: np.ndarray
    step: int = 0
    time: float = 0.0
    controller: np.ndarray = field(default_factory=layout.new_memory)
    ids: np.ndarray | None = None

    def __post_init__(self):
        if self.ids is None:
            self.ids = np.arange(self.scaled.shape[0], dtype=np.int64)

    @classmethod
    def from_positions(cls, box, positions) -> State:
        box = np.asarray(box, dtype=np.float64)
        s = np.mod(np.asarray(positions, dtype=np.float64) / box, 1.0)
        return cls(scaled=np.ascontiguousarray(s), velocity=np.zeros_like(s), lengths=box.copy(),
                   reference=box.copy())

    @property
    def positions(self) -> np.ndarray:
        """Positions wrapped into the cell, (K, 3), m."""
        return self.cell.wrap(self.scaled * self.lengths)

    @property
    def cell(self) -> Cell:
        """The periodic cell (a view on ``lengths`` and ``reference``)."""
        return Cell(lengths=self.lengths, reference=self.reference)

    @property
    def strain(self) -> np.ndarray:
        """ln(L / L0), shape (3,)."""
        return self.cell.strain

    @property
    def strain_rate(self) -> np.ndarray:
        """Current strain rates (diagonal of the velocity gradient), 1/s, shape (3,)."""
        return self.memory.rate.copy()

    @property
    def memory(self) -> layout.Memory:
        """Named views (stress, stiffness, prev_rate, strain, unbalanced, rate) into ``controller``."""
        return layout.memory(self.controller)

    def copy(self) -> State:
        return State(self.scaled.copy(), self.velocity.copy(), self.lengths.copy(), self.reference.copy(),
                     self.step, self.time, self.controller.copy(), self.ids.copy())

