"""Benchmark crystals built independently of beadpress's own builders, with per-bead truth.

Nothing here imports ``beadpress``: the Bravais lattices, SH, cI16 and cI8 come from ASE's space-group
generator (``ase.spacegroup.crystal``: International Tables number + Wyckoff position), the stacking-faulted,
twinned and two-phase close-packed crystals from explicit stacking sequences of triangular layers.

Lengths are in units of the nearest-neighbour distance ``D`` = 1 unless noted; every builder returns
``(box (3, 3) rows = cell vectors, positions (K, 3), truth (K,) str)``.  Noise: Gaussian, standard deviation
``sigma * D`` per Cartesian component (:func:`noisy`).
"""

from __future__ import annotations

import math

import numpy as np

D = 1.0


def _nn(atoms) -> float:
    """Nearest-neighbour distance of a (conventional) cell, from ASE's neighbour list."""
    from ase.neighborlist import neighbor_list

    d = neighbor_list("d", atoms, 1.5 * (atoms.get_volume() / len(atoms)) ** (1 / 3))
    return float(d.min())


def _spacegroup(sg: int, basis, cellpar, reps, label: str, scale_to_nn: bool = True):
    from ase.spacegroup import crystal

    at = crystal("Cu", basis=basis, spacegroup=sg, cellpar=cellpar,
                 primitive_cell=False)
    s = D / _nn(at) if scale_to_nn else 1.0
    at = at.repeat(reps)
    box = np.array(at.cell) * s
    pos = at.get_positions() * s
    return box, pos, np.full(len(pos), label, dtype=object).astype(str)


def fcc(reps=4):
    return _spacegroup(225, [(0, 0, 0)], [1, 1, 1, 90, 90, 90], _r(reps), "fcc")


def bcc(reps=5):
    return _spacegroup(229, [(0, 0, 0)], [1, 1, 1, 90, 90, 90], _r(reps), "bcc")


def sc(reps=6):
    return _spacegroup(221, [(0, 0, 0)], [1, 1, 1, 90, 90, 90], _r(reps), "sc")


IDEAL_HCP_CA = math.sqrt(8 / 3)


def hcp(reps=(5, 5, 4), c_over_a=IDEAL_HCP_CA):
    return _spacegroup(194, [(1 / 3, 2 / 3, 1 / 4)], [1, 1, c_over_a, 90, 90, 120], _r(reps), "hcp")


def sh(reps=(6, 6, 6), c_over_a=1.0):
    return _spacegroup(191, [(0, 0, 0)], [1, 1, c_over_a, 90, 90, 120], _r(reps), "sh")


def ci16(reps=3, x=0.04):
    """cI16: I-43d (No. 220), Wyckoff 16c (x, x, x)."""
    return _spacegroup(220, [(x, x, x)], [1, 1, 1, 90, 90, 90], _r(reps), "ci16")


def ci8(reps=3, x=0.31):
    """cI8: I-43m (No. 217), Wyckoff 8c (x, x, x); x = 1/4 is SC, x > 1/4 gives 6 + 3 neighbours."""
    return _spacegroup(217, [(x, x, x)], [1, 1, 1, 90, 90, 90], _r(reps), "ci8")


def _r(reps):
    return (reps,) * 3 if np.isscalar(reps) else tuple(reps)


# --- close-packed stacking sequences -------------------------------------------------------------------

_SHIFT = {"A": (0.0, 0.0), "B": (0.5, 1.0 / 6.0), "C": (0.0, 1.0 / 3.0)}  # fractions of (a, a sqrt 3)


def stacking_truth(seq: str) -> list:
    """Per layer: "fcc" if its two neighbouring layers differ (c), "hcp" if they are the same (h); periodic."""
    n = len(seq)
    for i in range(n):
        if seq[i] == seq[(i + 1) % n]:
            raise ValueError(f"layers {i} and {i + 1} of {seq!r} coincide")
    return ["hcp" if seq[i - 1] == seq[(i + 1) % n] else "fcc" for i in range(n)]


def stacking(seq: str, nx: int = 6, ny: int = 4):
    """Close-packed layers stacked along z in the order ``seq`` (letters A, B, C), periodic in z.

    In-plane cell a x a sqrt 3 (2 beads per layer per cell), nx x ny cells, layer spacing sqrt(2/3) a, a = D.
    """
    a = D
    h = math.sqrt(2.0 / 3.0) * a
    truth_layer = stacking_truth(seq)
    base = np.array([[0.0, 0.0], [0.5, 0.5]])  # in units of (a, a sqrt 3)
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel()], 1)
    pts, truth = [], []
    for k, (letter, lab) in enumerate(zip(seq, truth_layer)):
        xy = (grid[:, None, :] + base[None] + np.array(_SHIFT[letter])).reshape(-1, 2)
        xy = xy * np.array([a, a * math.sqrt(3.0)])
        pts.append(np.column_stack([xy, np.full(len(xy), k * h)]))
        truth += [lab] * len(xy)
    box = np.diag([nx * a, ny * a * math.sqrt(3.0), len(seq) * h])
    pos = np.concatenate(pts)
    return box, np.mod(pos, np.diag(box)), np.array(truth)


#: periodic stacking sequences with intrinsic stacking faults, twin planes, and an FCC/HCP two-phase stack
SEQUENCES = {
    "fcc_stacking_faults": "ABCABCABCAB" * 2,  # two intrinsic faults (a C missing): 4 of 22 layers hcp
    "fcc_twins": "ABCACBAC" * 2,  # twin planes (mirror layers A|C) every 4 layers: 4 of 16 layers hcp
    "fcc_hcp_two_phase": "ABCABCABCABC" + "ABABABABABAB",  # 12 fcc + 12 hcp layers
}


def faulted(name: str, nx: int = 6, ny: int = 4):
    return stacking(SEQUENCES[name], nx, ny)


def noisy(box, pos, sigma: float, seed: int = 0):
    """Gaussian noise, standard deviation ``sigma * D`` per Cartesian component (wrapped into the cell)."""
    rng = np.random.default_rng(seed)
    p = pos + rng.normal(0.0, sigma * D, pos.shape)
    f = p @ np.linalg.inv(box)
    return (f - np.floor(f)) @ box


def permute_axes(box, pos, perm):
    """The same crystal with its Cartesian axes (and cell vectors) permuted by ``perm``."""
    perm = list(perm)
    return box[perm][:, perm], pos[:, perm]


def random_dense_packing(n: int = 800, phi: float = 0.64, seed: int = 0, steps: int = 400):
    """Disordered jammed packing of n spheres of diameter D (structure_helpers' relaxation), all "other"."""
    from structure_helpers import random_dense_packing as relaxed

    box, x = relaxed(n, phi, seed, steps, d=D)
    return np.diag(box), x, np.full(n, "other")


BENCH = {
    "fcc": lambda: fcc(4),
    "hcp": lambda: hcp((5, 5, 4)),
    "bcc": lambda: bcc(5),
    "sc": lambda: sc(6),
    "sh": lambda: sh((6, 6, 6)),
    "ci16": lambda: ci16(3, 0.04),
    "ci8": lambda: ci8(3, 0.31),
}


def ordered_unknown(kind: str = "tP8"):
    """Ordered crystals outside the classes: tP8 (P4_2/mnm, 136, Wyckoff 8j (0.17, 0.17, 0.3), c/a 0.8) and
    tI4 (beta-Sn type, I4_1/amd, 141, 4a, c/a 0.55)."""
    if kind == "tP8":
        return _spacegroup(136, [(0.17, 0.17, 0.3)], [1, 1, 0.8, 90, 90, 90], (3, 3, 4), "other")
    return _spacegroup(141, [(0, 0, 0)], [1, 1, 0.55, 90, 90, 90], (3, 3, 5), "other")
