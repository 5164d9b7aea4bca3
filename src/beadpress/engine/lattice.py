"""Crystal builders: periodic supercells of identical spheres, beads just touching.

Every builder returns ``(box, positions)``:

* ``box`` -- float64 array, shape (3,), the orthorhombic cell edge lengths (Lx, Ly, Lz) in m;
* ``positions`` -- float64 array, shape (K, 3), bead centres in m, wrapped into ``[0, L)``.

Lattice constants are chosen so that the nearest-neighbour distance is exactly ``2 * radius`` (contact, no
overlap).  Conventional (orthorhombic) unit cells are used throughout so that every crystal fits the
orthorhombic periodic cell of the engine:

========  =========================  =====  =====================================================
name      conventional cell          beads  nearest-neighbour distance
========  =========================  =====  =====================================================
``sc``    a x a x a                  1      a
``bcc``   a x a x a                  2      a*sqrt(3)/2
``fcc``   a x a x a                  4      a/sqrt(2)
``hcp``   a x a*sqrt(3) x c          4      a   (ideal c = a*sqrt(8/3), ABAB stacking along z)
``sh``    a x a*sqrt(3) x c          2      a   (c/a = 1 by default: 6 in-plane + 2 axial neighbours)
``ci16``  A x A x A                  16     set by x (space group I-43d, No. 220, Wyckoff 16c)
========  =========================  =====  =====================================================

cI16 (the high-pressure phase of Li and Na, Hanfland et al., Nature 408, 174 (2000)): 16c sites (x, x, x) of
I-43d.  At x = 0 it is a 2x2x2 supercell of BCC; for x > 0 every bead moves by x*A along one of the four
tetrahedral <111> directions.
"""

from __future__ import annotations

import math

import numpy as np

# The crystal geometry (the one supercell builder, the cI16 orbit) is the structure package's; it is imported
# where it is used, so that loading the engine does not load the structure package.

LATTICES = ("sc", "bcc", "fcc", "hcp", "sh", "ci16")


def unit_cell(lattice: str, radius: float = 0.01, *, c_over_a: float | None = None, x: float = 0.05):
    """Conventional unit cell of ``lattice`` with touching beads of ``radius`` (m).

    Returns ``(edges, fractional)``: edges, shape (3,), in m; fractional coordinates, shape (n, 3), in [0, 1).
    ``c_over_a`` applies to ``hcp`` (default ideal sqrt(8/3)) and ``sh`` (default 1); ``x`` to ``ci16``.
    """
    d = 2.0 * radius  # contact distance
    if lattice == "sc":
        return np.full(3, d), np.zeros((1, 3))
    if lattice == "bcc":
        a = d * 2.0 / math.sqrt(3.0)
        return np.full(3, a), np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    if lattice == "fcc":
        a = d * math.sqrt(2.0)
        frac = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]], dtype=float)
        return np.full(3, a), frac
    if lattice == "hcp":
        q = math.sqrt(8.0 / 3.0) if c_over_a is None else float(c_over_a)
        a = d
        edges = np.array([a, a * math.sqrt(3.0), q * a])
        # A layer at z=0: (0,0), (1/2,1/2); B layer at z=1/2 shifted by (1/2, 1/6) in (x, y) fractions.
        frac = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 1.0 / 6.0, 0.5], [0.0, 2.0 / 3.0, 0.5]])
        if q * a < d * (1 - 1e-12):
            raise ValueError(f"hcp c/a={q} puts axial neighbours closer than contact")
        return edges, frac
    if lattice == "sh":
        q = 1.0 if c_over_a is None else float(c_over_a)
        if q < 1.0:
            raise ValueError(f"sh c/a={q} must be >= 1 for touching, non-overlapping beads")
        a = d
        edges = np.array([a, a * math.sqrt(3.0), q * a])
        frac = np.array([[0, 0, 0], [0.5, 0.5, 0]])
        return edges, frac
    if lattice == "ci16":
        from beadpress.structure.reference import ci16_fractional, nn_distance

        frac = ci16_fractional(x)
        dmin = nn_distance(np.ones(3), frac)
        a = d / dmin
        return np.full(3, a), frac
    raise ValueError(f"unknown lattice {lattice!r}; allowed: {', '.join(LATTICES)}")


def beads_per_cell(lattice: str) -> int:
    """Beads in one conventional cell of ``lattice`` (the rows of :func:`unit_cell`'s fractional coordinates:
    sc 1, bcc 2, fcc 4, hcp 4, sh 2, ci16 16).  ValueError for an unknown lattice."""
    return int(unit_cell(lattice)[1].shape[0])


def build(
    lattice: str,
    cells=4,
    radius: float = 0.01,
    *,
    perturbation: float = 0.0,
    seed: int = 0,
    c_over_a: float | None = None,
    x: float = 0.05,
):
    """Supercell of ``cells`` conventional cells (int N for N x N x N, or (nx, ny, nz)).

    ``perturbation``: amplitude, in units of ``radius``, of a seeded uniform random displacement in
    [-amp*R, amp*R] of every Cartesian component of every bead (numpy ``default_rng(seed)``), applied after
    the lattice is built, to break its symmetry reproducibly.

    Returns ``(box, positions)`` as described in the module docstring.
    """
    n = np.array([cells] * 3 if np.isscalar(cells) else list(cells), dtype=int)
    if n.shape != (3,) or (n < 1).any():
        raise ValueError(f"cells must be an int >= 1 or three ints >= 1, got {cells!r}")
    from beadpress.structure.reference import supercell

    edges, frac = unit_cell(lattice, radius, c_over_a=c_over_a, x=x)
    box, pos = supercell(edges, frac, n)
    if perturbation:
        rng = np.random.default_rng(seed)
        pos = pos + rng.uniform(-1.0, 1.0, size=pos.shape) * perturbation * radius
    pos = np.mod(pos, box)
    return box.astype(np.float64), np.ascontiguousarray(pos, dtype=np.float64)
