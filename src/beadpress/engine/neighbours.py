"""Verlet pair list with a skin, kept in scaled coordinates (Python side of ``_kernels.neighbors``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from beadpress.engine._kernels import neighbors as _nb


@dataclass
class PairList:
    """Pairs (i, j, image shift n) within ``rlist`` of each other when built.

    i, j: uint32 (P,); shift: int8 (P, 3) integer image vectors; lengths: cell edges at build (3,), m;
    rlist: list radius, m; drift: (1,) bound on any bead's displacement since the build (m), kept by the
    kernel.
    """

    i: np.ndarray
    j: np.ndarray
    shift: np.ndarray
    lengths: np.ndarray
    rlist: float
    drift: np.ndarray = field(default_factory=lambda: np.zeros(1))
    builds: int = 0

    @classmethod
    def build(cls, scaled: np.ndarray, lengths: np.ndarray, rlist: float) -> PairList:
        """Wraps ``scaled`` into [0, 1) in place and lists every pair within ``rlist`` (m)."""
        np.subtract(scaled, np.floor(scaled), out=scaled)
        scaled[scaled >= 1.0] = 0.0  # floor rounding at 1 - ulp
        pi, pj, ps = _nb.build_pairs(scaled, lengths, rlist)
        return cls(pi, pj, ps, lengths.copy(), float(rlist))

    def rebuild(self, scaled: np.ndarray, lengths: np.ndarray) -> None:
        new = PairList.build(scaled, lengths, self.rlist)
        self.i, self.j, self.shift, self.lengths = new.i, new.j, new.shift, new.lengths
        self.drift[0] = 0.0
        self.builds += 1

    @property
    def minimum_image(self) -> bool:
        """Whether every listed pair uses its nearest image, so that kernels may take the minimum image
        instead of loading the shifts: true when each cell edge at build is at least 3 list radii (the
        binned build).  It stays true until the next rebuild, which the kernel calls by the time the cell
        has shrunk by 2R/rlist (> 0.9): an edge then still exceeds 2.7 rlist, more than twice any listed
        pair's span (at most rlist L/Lb plus twice the drift bound)."""
        return bool(self.lengths.min() >= 3.0 * self.rlist)

    def __len__(self) -> int:
        return int(self.i.shape[0])


def spatial_sort(scaled: np.ndarray, rlist_scaled: float) -> np.ndarray:
    """Permutation that orders beads by spatial bin (cache locality), shape (K,)."""
    nb = max(1, int(1.0 / max(rlist_scaled, 1e-12)))
    return _nb.spatial_order(np.mod(scaled, 1.0), min(nb, 1024))
