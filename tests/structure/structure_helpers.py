"""Shared helpers for the structure tests: crystals, noise, rotations, random dense packings."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from beadpress.engine import lattice
from beadpress.structure import reference as R

RADIUS = 0.01
D = 2 * RADIUS  # contact distance of beadpress.engine.lattice crystals


def crystal(name: str, cells, x: float = 0.05):
    """(box, positions, expected class).  cI16 comes from beadpress.structure.reference, built independently of
    beadpress.engine.lattice from moyopy's operations of I-43d (test_lattice_ci16_* checks that the two agree)."""
    if name == "ci16":
        box, pos = R.ci16(cells, x=x, d=D)
        return box, pos, "ci16"
    box, pos = lattice.build(name, cells, RADIUS)
    return box, pos, name


def add_noise(box, pos, sigma_rel: float, seed: int = 0, d: float = D):
    """Gaussian displacement, standard deviation sigma_rel * d in every Cartesian component."""
    rng = np.random.default_rng(seed)
    return np.mod(pos + rng.normal(0.0, sigma_rel * d, pos.shape), box)


def bain(cells: int, c_over_a: float):
    """BCC conventional cells stretched along z at constant volume: body-centred tetragonal with c/a."""
    box, pos = lattice.build("bcc", cells, RADIUS)
    s = np.array([c_over_a ** (-1 / 3), c_over_a ** (-1 / 3), c_over_a ** (2 / 3)])
    return box * s, pos * s


def rotated_cluster(box, pos, seed: int):
    """Replicate a periodic crystal to a ball, rotate it randomly; returns (positions, interior mask)."""
    reps = [np.arange(-1, 2)] * 3
    shifts = np.stack(np.meshgrid(*reps, indexing="ij"), -1).reshape(-1, 3) * box
    big = (pos[None] + shifts[:, None]).reshape(-1, 3)
    centre = box / 2 + 1e-3 * D
    rad = 1.2 * box.min()
    r = np.linalg.norm(big - centre, axis=1)
    ball = big[r < rad] - centre
    rot = Rotation.random(random_state=seed)
    ball = rot.apply(ball)
    # descriptors reach 1.73 d, their neighbour average another 1.3 d: beads deeper than 3.2 d see no surface
    interior = np.linalg.norm(ball, axis=1) < rad - 3.2 * D
    return ball, interior


def rotated_periodic(box, pos, seed: int):
    """The same periodic crystal in a rotated (general triclinic) cell: box matrix rows = rotated vectors."""
    rot = Rotation.random(random_state=seed).as_matrix()
    m = np.diag(box) @ rot.T
    return m, pos @ rot.T


def random_dense_packing(n: int = 500, phi: float = 0.66, seed: int = 0, steps: int = 300, d: float = D):
    """Disordered jammed packing of spheres of diameter ``d``: random points relaxed under a harmonic
    soft-sphere repulsion.  Returns (box (3,), positions (n, 3))."""
    rng = np.random.default_rng(seed)
    sigma = d
    L = (n * math.pi * sigma**3 / 6 / phi) ** (1 / 3)
    box = np.full(3, L)
    x = rng.uniform(0, L, (n, 3))
    for _ in range(steps):
        pairs = cKDTree(x, boxsize=box).query_pairs(sigma, output_type="ndarray")
        d = x[pairs[:, 1]] - x[pairs[:, 0]]
        d -= np.round(d / box) * box
        r = np.linalg.norm(d, axis=1)
        f = ((1 - r / sigma) / np.maximum(r, 1e-12))[:, None] * d
        g = np.zeros_like(x)
        np.add.at(g, pairs[:, 0], -f)
        np.add.at(g, pairs[:, 1], f)
        x = np.mod(x + 0.3 * g, box)
    return box, x


def fcc_bcc_slab():
    """Half FCC (4x4x6 cells) on half BCC (5x5x8 cells, strained 2 % in x, y to fit), stacked along z."""
    bf, pf = lattice.build("fcc", (4, 4, 6), RADIUS)
    bb, pb = lattice.build("bcc", (5, 5, 8), RADIUS)
    pb = pb * np.array([bf[0] / bb[0], bf[1] / bb[1], 1.0])
    gap = 0.9 * D
    pb = pb + np.array([0.0, 0.0, bf[2] + gap - D / 2])
    box = np.array([bf[0], bf[1], bf[2] + bb[2] + 2 * gap - D])
    pos = np.concatenate([pf, pb])
    return box, np.mod(pos, box), len(pf)
