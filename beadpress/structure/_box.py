"""Box handling and periodic k-nearest-neighbour queries (orthorhombic, triclinic or free boundaries)."""

from __future__ import annotations

import itertools

import numba
import numpy as np
from scipy.spatial import cKDTree


def box_matrix(box) -> np.ndarray | None:
    """Return the 3x3 cell matrix (rows = lattice vectors, m) of ``box``, or None for free boundaries.

    ``box`` may be None (no periodicity), a (3,) array of orthorhombic edge lengths, or a 3x3 matrix whose
    rows are the lattice vectors a1, a2, a3.
    """
    if box is None:
        return None
    b = np.asarray(box, dtype=np.float64)
    if b.shape == (3,):
        m = np.diag(b)
    elif b.shape == (3, 3):
        m = b.copy()
    else:
        raise ValueError(f"box must have shape (3,) or (3, 3), got {b.shape}")
    vol = np.linalg.det(m)
    if not np.isfinite(vol) or abs(vol) < 1e-300:
        raise ValueError("box is degenerate (zero or non-finite volume)")
    return m


def check_positions(positions) -> np.ndarray:
    p = np.ascontiguousarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must have shape (K, 3), got {p.shape}")
    if len(p) < 1:
        raise ValueError("no beads")
    if not np.isfinite(p).all():
        raise ValueError("positions contain NaN or inf")
    return p


def widths(m: np.ndarray) -> np.ndarray:
    """Perpendicular widths (distance between opposite faces) of the cell with row vectors ``m``."""
    vol = abs(np.linalg.det(m))
    return np.array([vol / np.linalg.norm(np.cross(m[(i + 1) % 3], m[(i + 2) % 3])) for i in range(3)])


@numba.njit(cache=True)
def _min_image(x, idx, lengths, out):
    """out[i, k] = x[idx[i, k]] - x[i], wrapped to the nearest image of the orthorhombic cell."""
    for i in range(idx.shape[0]):
        for kk in range(idx.shape[1]):
            j = idx[i, kk]
            for a in range(3):
                d = x[j, a] - x[i, a]
                d -= np.round(d / lengths[a]) * lengths[a]
                out[i, kk, a] = d


def knn(box, positions, k: int):
    """The ``k`` nearest neighbours of every bead (periodic images included, the bead itself excluded).

    Returns ``(dist, idx, vec)``: distances (K, k) in m sorted ascending, neighbour indices (K, k) into
    ``positions``, and separation vectors r_j - r_i (K, k, 3) in m (minimum image / actual image used).
    For free boundaries (``box`` None) the query is not periodic and needs K > k.
    Cells too small for ``k`` neighbours inside half a box are handled by adding periodic images.
    """
    pos = check_positions(positions)
    m = box_matrix(box)
    n = len(pos)
    if m is None:
        if n <= k:
            raise ValueError(f"free-boundary cluster needs more than {k} beads")
        tree = cKDTree(pos)
        d, i = tree.query(pos, k + 1, workers=-1)
        d, i = d[:, 1:], i[:, 1:]
        vec = pos[i] - pos[:, None, :]
        return d, i, vec
    inv = np.linalg.inv(m)
    frac = pos @ inv
    frac -= np.floor(frac)
    base = frac @ m
    if np.allclose(m, np.diag(np.diag(m)), rtol=0, atol=1e-12 * np.abs(m).max()) and np.all(np.diag(m) > 0):
        # orthorhombic: periodic k-d tree, minimum-image vectors (valid while the k-th neighbour is closer
        # than half the smallest edge; otherwise the general path below)
        lengths = np.diag(m).copy()
        wrapped = np.minimum(np.mod(base, lengths), np.nextafter(lengths, 0))
        tree = cKDTree(wrapped, boxsize=lengths)
        if n > k:
            d, i = tree.query(wrapped, k + 1, workers=-1)
            if np.isfinite(d).all() and d[:, -1].max() < 0.5 * lengths.min() * (1 - 1e-9):
                d, i = np.ascontiguousarray(d[:, 1:]), np.ascontiguousarray(i[:, 1:])
                vec = np.empty(i.shape + (3,))
                _min_image(wrapped, i, lengths, vec)
                return d, i, vec
    vol = abs(np.linalg.det(m))
    d_est = (vol / n) ** (1.0 / 3.0)
    r_cut = 2.6 * d_est * (k / 18.0) ** (1.0 / 3.0)
    for _attempt in range(12):
        w = widths(m)
        margin = r_cut / w  # in fractional units per axis
        reach = np.ceil(margin).astype(int)
        shifts = np.array(list(itertools.product(*(range(-r, r + 1) for r in reach))), dtype=float)
        shifts = shifts[np.any(shifts != 0, axis=1)]
        ext = [base]
        ext_idx = [np.arange(n)]
        for s in shifts:
            f = frac + s
            keep = np.all((f > -margin) & (f < 1.0 + margin), axis=1)
            if keep.any():
                ext.append(f[keep] @ m)
                ext_idx.append(np.nonzero(keep)[0])
        ext = np.concatenate(ext)
        ext_idx = np.concatenate(ext_idx)
        if len(ext) <= k:
            r_cut *= 1.5
            continue
        tree = cKDTree(ext)
        d, i = tree.query(base, k + 1, workers=-1)
        if np.isfinite(d).all() and d[:, -1].max() < r_cut:
            break
        r_cut *= 1.5
    else:
        raise ValueError("could not find the neighbours of every bead (degenerate cell?)")
    d, i = d[:, 1:], i[:, 1:]
    vec = ext[i] - base[:, None, :]
    return d, ext_idx[i], vec
