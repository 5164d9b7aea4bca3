"""Ideal reference crystals used to calibrate the classifier (and handy for tests).

All builders return ``(box, positions)`` like :func:`beadpress.engine.lattice.build`: box (3,) orthorhombic edge
lengths in m, positions (K, 3) in m wrapped into [0, L), nearest-neighbour distance ``d`` (m) unless noted.

* :func:`ci16` -- cI16 (space group I-43d, No. 220, Wyckoff 16c (x, x, x)).  The 16c orbit is generated from
  the symmetry operations of No. 220 in the standard setting (moyopy), so it is exact for any x.
* :func:`ci8` -- cI8 (space group I-43m, No. 217, Wyckoff 8c (x, x, x)), the same way.
* :func:`bct` -- body-centred tetragonal cells of the Bain path: BCC (c/a = 1) -> FCC (c/a = sqrt 2), c/a
  measured in the BCT cell (a = basal edge, c = axis along z); volume per bead kept equal to BCC's.
* :func:`sh` -- simple hexagonal with any c/a > 0 (also c/a < 1).
"""

from __future__ import annotations

import functools
import math

import numpy as np


@functools.cache
def _ops(number: int):
    import moyopy

    ops = moyopy.operations_from_number(number)
    return np.array(ops.rotations, dtype=float), np.array(ops.translations, dtype=float)


def _orbit(number: int, x: float, size: int) -> np.ndarray:
    rot, tr = _ops(number)
    p = np.array([x, x, x], dtype=float)
    pts = np.mod(rot @ p + tr, 1.0)
    pts = np.round(pts, 10) % 1.0
    uniq = np.unique(pts, axis=0)
    if len(uniq) != size:  # special values of x have fewer images
        raise ValueError(f"x={x} is a special value of (x, x, x) in group {number} (orbit of {len(uniq)} sites)")
    return uniq


def ci16_fractional(x: float) -> np.ndarray:
    """Fractional coordinates (16, 3) of Wyckoff 16c (x, x, x) of I-43d (No. 220), sorted."""
    return _orbit(220, x, 16)


def ci8_fractional(x: float) -> np.ndarray:
    """Fractional coordinates (8, 3) of Wyckoff 8c (x, x, x) of I-43m (No. 217), sorted (x = 1/4: SC)."""
    if abs(x - 0.25) < 1e-12:
        g = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float) / 2 + 0.25
        return np.unique(np.mod(g, 1.0), axis=0)
    return _orbit(217, x, 8)


def supercell(edges, frac, cells):
    """(box (3,), positions (K, 3) wrapped into [0, L)) of ``cells`` (N or (nx, ny, nz)) copies of the cell
    ``edges`` (3,) [m] with fractional sites ``frac`` (n, 3); K = n nx ny nz, cell-major order.  The one
    supercell builder of beadpress (the engine's starting lattices use it too)."""
    n = np.array([cells] * 3 if np.isscalar(cells) else list(cells), dtype=int)
    grid = np.stack(np.meshgrid(*(np.arange(k) for k in n), indexing="ij"), -1).reshape(-1, 3)
    scaled = (grid[:, None, :] + frac[None, :, :]).reshape(-1, 3) / n
    box = np.asarray(edges, dtype=float) * n
    return box, np.ascontiguousarray(np.mod(scaled * box, box))


def nn_distance(edges, frac) -> float:
    """Smallest distance [m] between distinct sites (any periodic image) of a small cell."""
    shifts = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], float)
    best = math.inf
    for f in frac:
        r = np.linalg.norm((frac[None] - f + shifts[:, None]) * edges, axis=-1)
        r[r < 1e-12] = math.inf
        best = min(best, float(r.min()))
    return best


def ci16(cells=1, x: float = 0.05, d: float = 0.02):
    """cI16 supercell of ``cells`` conventional cubic cells (16 beads each), nearest neighbours at ``d``."""
    frac = ci16_fractional(x)
    a = d / nn_distance(np.ones(3), frac)
    return supercell(np.full(3, a), frac, cells)


def ci8(cells=1, x: float = 0.31, d: float = 0.02):
    """cI8 supercell of ``cells`` conventional cubic cells (8 beads each), nearest neighbours at ``d``.

    x = 1/4 is SC (cubic edge 2 d); 1/4 < x < 5/16 gives 6 + 3 neighbours (the 3 extra at 1.018 d for x = 0.31).
    """
    frac = ci8_fractional(x)
    a = d / nn_distance(np.ones(3), frac)
    return supercell(np.full(3, a), frac, cells)


def bct(cells=1, c_over_a: float = 1.0, d: float = 0.02):
    """Body-centred tetragonal supercell (2 beads per cell, axis z); nearest neighbours at ``d``."""
    edges = np.array([1.0, 1.0, c_over_a])
    frac = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    edges = edges * d / nn_distance(edges, frac)
    return supercell(edges, frac, cells)


def sh(cells=1, c_over_a: float = 1.0, d: float = 0.02):
    """Simple hexagonal supercell in an orthorhombic a x a*sqrt(3) x c cell (2 beads per cell)."""
    edges = np.array([1.0, math.sqrt(3.0), c_over_a])
    frac = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0]])
    edges = edges * d / nn_distance(edges, frac)
    return supercell(edges, frac, cells)


def hcp(cells=1, c_over_a: float = math.sqrt(8.0 / 3.0), d: float = 0.02):
    """Hexagonal close packed (ABAB along z) in an a x a*sqrt(3) x c cell (4 beads per cell)."""
    edges = np.array([1.0, math.sqrt(3.0), c_over_a])
    frac = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 1.0 / 6.0, 0.5], [0.0, 2.0 / 3.0, 0.5]])
    edges = edges * d / nn_distance(edges, frac)
    return supercell(edges, frac, cells)


def sc(cells=1, d: float = 0.02):
    return supercell(np.full(3, d), np.zeros((1, 3)), cells)


def fcc(cells=1, d: float = 0.02):
    return bct(cells, math.sqrt(2.0), d)  # FCC is BCT with c/a = sqrt 2 (rotated by 45 degrees about z)


def bcc(cells=1, d: float = 0.02):
    return bct(cells, 1.0, d)
