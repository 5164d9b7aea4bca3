"""Polycrystals with known grains, for the grain tests and validation/structure/grains.py.

* :func:`voronoi` -- periodic Voronoi grains of one crystal (fcc, bcc, hcp, sh, cI16, cI8 from
  ``beadpress.structure.reference``), each with a uniformly random orientation (scipy ``Rotation.random``) and a
  random lattice offset: every lattice point of grain g (one coherent piece about seed g) that is nearer to
  seed g than to any other seed or periodic image is kept, wrapped into the cell; of two beads of different
  grains closer than ``overlap`` x the neighbour distance, the one of the higher grain is removed.  Gaussian
  noise ``noise`` x d per component.
* :func:`ci16_bcc_bicrystal` -- a coherent cI16 | BCC bicrystal: cI16 (x) in the lower half of the cell along
  z, its x = 0 limit (BCC, the same 2x2x2 supercell, same density and axes) in the upper half.

Each returns (box (3,), positions (K, 3), grain (K,) int: the true grain of every bead).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from beadpress.structure import reference as R

D = 0.02  # neighbour distance [m]


def unit_cell(kind: str, x: float = 0.04):
    """(edges (3,), fractional sites (n, 3)) of a periodic cell of ``kind`` with nearest neighbours at D."""
    if kind == "fcc":
        box, pos = R.fcc(1, D)
    elif kind == "bcc":
        box, pos = R.bcc(1, D)
    elif kind == "hcp":
        box, pos = R.hcp(1, d=D)
    elif kind == "sh":
        box, pos = R.sh(1, 1.0, D)
    elif kind == "ci16":
        box, pos = R.ci16(1, x, D)
    elif kind == "ci8":
        box, pos = R.ci8(1, 0.31, D)
    elif kind == "sc":
        box, pos = R.sc(1, D)
    else:
        raise ValueError(kind)
    return np.asarray(box, float), np.asarray(pos, float) / box


def voronoi(kind: str, n_grains: int, n_beads: int, seed: int = 0, noise: float = 0.02, overlap: float = 0.75,
            rotations: bool = False):
    """(box, positions, grain) (and the grains' scipy Rotations, applied to the lattice, if ``rotations``)."""
    rng = np.random.default_rng(seed)
    edges, frac = unit_cell(kind)
    rho = len(frac) / np.prod(edges)
    L = (n_beads / rho) ** (1.0 / 3.0)
    box = np.full(3, L)
    seeds = rng.uniform(0, L, (n_grains, 3))
    rots = Rotation.random(n_grains, random_state=int(rng.integers(1 << 31)))
    # lattice points covering a sphere of radius sqrt(3)/2 L + margin about the cell centre, in lattice coords
    reach = 0.9 * L
    nmax = np.ceil(reach / edges).astype(int) + 1
    grid = np.stack(np.meshgrid(*(np.arange(-m, m + 1) for m in nmax), indexing="ij"), -1).reshape(-1, 3)
    lat = ((grid[:, None, :] + frac[None]) * edges).reshape(-1, 3)
    lat = lat[np.linalg.norm(lat, axis=1) <= reach]
    pos, gr = [], []
    for g in range(n_grains):
        # one coherent piece of lattice about seed g (wrapped into the cell only at the end): a point belongs to
        # grain g when no other seed, and no other image of seed g, is nearer
        p = seeds[g] + rots[g].apply(lat + rng.uniform(0, 1, 3) * edges)
        own = np.linalg.norm(p - seeds[g], axis=1)
        d = p[:, None, :] - seeds[None]
        d -= L * np.round(d / L)
        nearest = np.sqrt((d * d).sum(-1)).min(axis=1)
        p = p[own <= nearest + 1e-12]
        pos.append(p)
        gr.append(np.full(len(p), g))
    pos = np.concatenate(pos)
    gr = np.concatenate(gr)
    tree = cKDTree(np.mod(pos, L), boxsize=L)
    pairs = tree.query_pairs(overlap * D, output_type="ndarray")
    drop = np.zeros(len(pos), bool)
    for i, j in pairs:  # the bead of the higher grain goes (in pair order: deterministic)
        if drop[i] or drop[j]:
            continue
        drop[j if gr[j] >= gr[i] else i] = True
    pos, gr = pos[~drop], gr[~drop]
    pos = pos + rng.normal(0.0, noise * D, pos.shape)
    return (box, np.mod(pos, L), gr, rots) if rotations else (box, np.mod(pos, L), gr)


def ci16_bcc_bicrystal(cells=(10, 10, 8), x: float = 0.04, seed: int = 0, noise: float = 0.02):
    """cI16 in cubic cells z < nz/2, BCC (cI16's x = 0 sites) above; cells = cubic cI16 cells (16 beads each)."""
    rng = np.random.default_rng(seed)
    frac = R.ci16_fractional(x)
    a = D / R.nn_distance(np.ones(3), frac)
    box, p16 = R.supercell(np.full(3, a), frac, cells)
    # the BCC site of every cI16 site (x -> 0): the nearest site of the BCC lattice with edge 1/2 (cubic units)
    c0 = np.round(frac * 2) / 2
    c1 = np.round((frac - 0.25) * 2) / 2 + 0.25
    near0 = np.linalg.norm(frac - c0, axis=1) <= np.linalg.norm(frac - c1, axis=1)
    site0 = np.mod(np.where(near0[:, None], c0, c1), 1.0)
    assert len(np.unique(np.round(site0, 6), axis=0)) == len(frac)
    _, p0 = R.supercell(np.full(3, a), site0, cells)
    upper = p16[:, 2] >= box[2] / 2
    pos = np.where(upper[:, None], p0, p16)
    pos = pos + rng.normal(0.0, noise * D, pos.shape)
    return box, np.mod(pos, box), upper.astype(int)
