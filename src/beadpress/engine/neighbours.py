"""Verlet pair list with a skin, kept in scaled coordinates (Python side of ``_kernels.neighbors``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from beadpress.engine._kernels import neighbors as _nb
from beadpress.engine._kernels.engine import BLOCK
from beadpress.engine._kernels.engine import kick_spans as _kick_spans

#: Shortest constant-offset run of pairs the force pass takes as a run (shorter ones go to the rest list):
#: a run costs a few loop set-ups, so very short runs are cheaper as scalar pairs.
RUN_MIN = 8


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
    #: the force pass's view of the list (derived from i, j, shift; see :meth:`_split`): constant-offset runs
    #: (M, 3) uint32 rows (i0, j0, n) and the pairs in no run (rest_i, rest_j, rest_shift), sorted by i
    runs: np.ndarray = field(init=False, repr=False)
    rest_i: np.ndarray = field(init=False, repr=False)
    rest_j: np.ndarray = field(init=False, repr=False)
    rest_shift: np.ndarray = field(init=False, repr=False)
    #: kick spans per thread count, made on first use after each build (see :meth:`kick_spans`)
    _spans: dict = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        self._split()

    def _split(self) -> None:
        """Runs of pairs (i0 + t, j0 + t) with one offset, for the vectorised part of the force pass, and the
        rest.  Only under the minimum image (a run's pairs need no image shifts); otherwise all pairs are rest."""
        if self.minimum_image and len(self) > 0:
            K = int(self.j.max()) + 1
            self.runs, rest = _nb.pair_runs(self.i, self.j, K, RUN_MIN, BLOCK)
            self.rest_i, self.rest_j, self.rest_shift = _nb.take_pairs(self.i, self.j, self.shift, rest)
        else:
            self.runs = np.zeros((0, 3), np.uint32)
            self.rest_i, self.rest_j, self.rest_shift = self.i, self.j, self.shift

    @classmethod
    def build(cls, scaled: np.ndarray, lengths: np.ndarray, rlist: float, parallel: bool = False) -> PairList:
        """Wraps ``scaled`` into [0, 1) in place and lists every pair within ``rlist`` (m).  ``parallel``: the
        cell-list scan on numba's threads (the same list, bit for bit: ``_kernels.neighbors.build_pairs``)."""
        np.subtract(scaled, np.floor(scaled), out=scaled)
        scaled[scaled >= 1.0] = 0.0  # floor rounding at 1 - ulp
        pi, pj, ps = _nb.build_pairs(scaled, lengths, rlist, parallel)
        return cls(pi, pj, ps, lengths.copy(), float(rlist))

    def rebuild(self, scaled: np.ndarray, lengths: np.ndarray, parallel: bool = False) -> None:
        new = PairList.build(scaled, lengths, self.rlist, parallel)
        self.i, self.j, self.shift, self.lengths = new.i, new.j, new.shift, new.lengths
        self.runs, self.rest_i, self.rest_j, self.rest_shift = new.runs, new.rest_i, new.rest_j, new.rest_shift
        self._spans = {}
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

    def kick_spans(self, threads: int, beads: int) -> tuple:
        """``(spans, sp0)``: which of the ``beads`` beads each of ``threads`` threads kicks, for this list's split
        of the force pass (``_kernels.engine.kick_spans``).  Made once per build, thread count and bead count,
        not per kernel call: it walks every pair (0.7 ms at BCC 30^3, about one step)."""
        key = (int(threads), int(beads))
        if key not in self._spans:
            self._spans[key] = _kick_spans(self.runs, self.rest_i, self.rest_j, key[1], key[0])
        return self._spans[key]

    def __len__(self) -> int:
        return int(self.i.shape[0])

    @property
    def in_runs(self) -> float:
        """Fraction of the listed pairs that the force pass takes in runs."""
        return float(self.runs[:, 2].sum()) / len(self) if len(self) else 0.0


def spatial_sort(scaled: np.ndarray, rlist_scaled: float) -> np.ndarray:
    """Permutation that orders beads by spatial bin (cache locality), shape (K,)."""
    nb = max(1, int(1.0 / max(rlist_scaled, 1e-12)))
    return _nb.spatial_order(np.mod(scaled, 1.0), min(nb, 1024))
