"""Box handling and periodic k-nearest-neighbour queries (orthorhombic, triclinic or free boundaries)."""

from __future__ import annotations

import itertools

import numba
import numpy as np
from scipy.spatial import cKDTree

from . import _parallel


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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _bin(x, lengths, nc):
    """Counting sort of the beads into nc[0] x nc[1] x nc[2] cells: (cell of every bead (K, 3), start (C + 1,),
    beads ordered by cell (K,))."""
    n = x.shape[0]
    cell = np.empty((n, 3), dtype=np.int64)
    ncell = nc[0] * nc[1] * nc[2]
    count = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(n):
        for a in range(3):
            c = int(x[i, a] / lengths[a] * nc[a])
            cell[i, a] = min(max(c, 0), nc[a] - 1)
        count[(cell[i, 0] * nc[1] + cell[i, 1]) * nc[2] + cell[i, 2] + 1] += 1
    for c in range(ncell):
        count[c + 1] += count[c]
    fill = count[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = (cell[i, 0] * nc[1] + cell[i, 1]) * nc[2] + cell[i, 2]
        order[fill[c]] = i
        fill[c] += 1
    return cell, count, order


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cell_knn(lo, hi, x, xs, lengths, nc, offsets, cell, start, order, dist, idx, vec, ok):
    """k nearest neighbours (minimum image, self excluded) of the beads order[lo:hi] from the cells at
    ``offsets`` (M, 3) (a cube of 2 R + 1 cells per edge around the bead's own, nearest first); ok[i] is False
    where the k-th neighbour is not certainly inside that cube (or fewer than k beads are in it).  Ties in
    distance are broken by index.  xs = x[order]; vectors as :func:`_min_image`."""
    k = dist.shape[1]
    r = 0
    for t in range(offsets.shape[0]):
        r = max(r, offsets[t, 0])
    bd = np.empty(k)
    bj = np.empty(k, dtype=np.int64)
    w = np.empty(3)
    glo = np.empty(3)
    ghi = np.empty(3)
    for a in range(3):
        w[a] = lengths[a] / nc[a]
    prev = 0.0
    nfound = 0
    for oi in range(lo, hi):
        i = order[oi]
        x0 = x[i, 0]
        x1 = x[i, 1]
        x2 = x[i, 2]
        # every bead closer than the nearest face of the cube is in it
        reach = np.inf
        for a in range(3):
            glo[a] = x[i, a] - cell[i, a] * w[a]
            ghi[a] = (cell[i, a] + 1) * w[a] - x[i, a]
            reach = min(reach, glo[a] + r * w[a], ghi[a] + r * w[a])
        reach *= 1.0 - 1e-9
        # first try within a little more than the previous bead's k-th distance (neighbouring beads have similar
        # ones): fewer candidates to sort in; the whole block if that does not hold k beads
        for attempt in range(2):
            bound = reach
            if attempt == 0:
                if oi == lo:
                    continue
                bound = min(reach, 1.02 * prev)
            nfound = _cell_scan(i, oi, x0, x1, x2, bound * bound, xs, lengths, nc, offsets, cell, start, order, w,
                                glo, ghi, bd, bj)
            if nfound >= k:
                break
        ok[i] = nfound >= k
        if not ok[i]:
            prev = reach
            continue
        prev = np.sqrt(bd[k - 1])
        for t in range(k):
            j = bj[t]
            dist[i, t] = np.sqrt(bd[t])
            idx[i, t] = j
            for a in range(3):
                d = x[j, a] - x[i, a]
                # = d - round(d / L) L of _min_image (|d| < L: round is -1, 0 or 1; |d| is far from L / 2 for a
                # neighbour closer than L / 3), in a form that compiles faster
                if d > 0.5 * lengths[a]:
                    d -= lengths[a]
                elif d < -0.5 * lengths[a]:
                    d += lengths[a]
                vec[i, t, a] = d


@numba.njit(cache=True, inline="always")
def _wrap_cell(c, n, length):
    """(cell index c wrapped into [0, n), the image shift in m that goes with it) for one axis."""
    if c < 0:
        return c + n, -length
    if c >= n:
        return c - n, length
    return c, 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cell_scan(i, oi, x0, x1, x2, bound2, xs, lengths, nc, offsets, cell, start, order, w, glo, ghi, bd, bj):
    """The k nearest of bead i (at sorted position oi) within squared distance bound2 into bd/bj (ties by
    index); returns how many were sorted in (>= k: bd/bj hold the k nearest)."""
    k = bd.shape[0]
    n = order.shape[0]
    nfound = 0
    for t in range(k):
        bd[t] = bound2
        bj[t] = n
    for t in range(offsets.shape[0]):
        dxyz0 = offsets[t, 0]
        dxyz1 = offsets[t, 1]
        dxyz2 = offsets[t, 2]
        # smallest distance from the bead to that cell
        g = 0.0
        if dxyz0 > 0:
            g += (ghi[0] + (dxyz0 - 1) * w[0]) ** 2
        elif dxyz0 < 0:
            g += (glo[0] + (-dxyz0 - 1) * w[0]) ** 2
        if dxyz1 > 0:
            g += (ghi[1] + (dxyz1 - 1) * w[1]) ** 2
        elif dxyz1 < 0:
            g += (glo[1] + (-dxyz1 - 1) * w[1]) ** 2
        if dxyz2 > 0:
            g += (ghi[2] + (dxyz2 - 1) * w[2]) ** 2
        elif dxyz2 < 0:
            g += (glo[2] + (-dxyz2 - 1) * w[2]) ** 2
        if g > bd[k - 1]:
            continue
        cx, s0 = _wrap_cell(cell[i, 0] + dxyz0, nc[0], lengths[0])
        cy, s1 = _wrap_cell(cell[i, 1] + dxyz1, nc[1], lengths[1])
        cz, s2 = _wrap_cell(cell[i, 2] + dxyz2, nc[2], lengths[2])
        c = (cx * nc[1] + cy) * nc[2] + cz
        for s in range(start[c], start[c + 1]):
            d0 = (xs[s, 0] - x0) + s0
            d1 = (xs[s, 1] - x1) + s1
            d2 = (xs[s, 2] - x2) + s2
            r2 = d0 * d0 + d1 * d1 + d2 * d2
            if r2 > bd[k - 1] or s == oi:
                continue
            j = order[s]
            if r2 == bd[k - 1] and j > bj[k - 1]:
                continue
            nfound += 1
            q = k - 1
            while q > 0 and (bd[q - 1] > r2 or (bd[q - 1] == r2 and bj[q - 1] > j)):
                bd[q] = bd[q - 1]
                bj[q] = bj[q - 1]
                q -= 1
            bd[q] = r2
            bj[q] = j
    return nfound


def _offsets(r: int) -> np.ndarray:
    """Cell offsets of the cube |d_a| <= r, nearest first."""
    o = np.array(list(itertools.product(range(-r, r + 1), repeat=3)), dtype=np.int64)
    key = (np.maximum(np.abs(o) - 1, 0) ** 2).sum(1) * 100 + (o != 0).sum(1)
    return np.ascontiguousarray(o[np.argsort(key, kind="stable")])


_CELL_R = 1


def _knn_cells(wrapped, lengths, k):
    """Cell-list k nearest neighbours in an orthorhombic cell, or None where the cells would be too few (fewer
    than 3 along an axis); beads whose k-th neighbour may lie outside their 3 x 3 x 3 block are redone with a
    periodic k-d tree."""
    n = len(wrapped)
    rho = n / float(np.prod(lengths))
    # a cube of 2 R + 1 cells per edge with R cells ~ the radius of a sphere holding 1.5 k beads on average: the
    # k-th neighbour is inside it
    edge = (1.5 * k / (4.0 / 3.0 * np.pi * rho)) ** (1.0 / 3.0) / _CELL_R
    nc = np.floor(lengths / edge).astype(np.int64)
    if np.any(nc < 2 * _CELL_R + 1) or n <= k:
        return None
    cell, start, order = _bin(wrapped, lengths, nc)
    dist = np.empty((n, k))
    idx = np.empty((n, k), dtype=np.int64)
    vec = np.empty((n, k, 3))
    ok = np.empty(n, dtype=np.bool_)
    xs = np.ascontiguousarray(wrapped[order])
    _parallel.run(_cell_knn, n, wrapped, xs, lengths, nc, _offsets(_CELL_R), cell, start, order, dist, idx, vec, ok)
    bad = np.nonzero(~ok)[0]
    if len(bad):
        tree = cKDTree(wrapped, boxsize=lengths)
        d, i = tree.query(wrapped[bad], k + 1)
        if not (np.isfinite(d).all() and d[:, -1].max() < 0.5 * lengths.min() * (1 - 1e-9)):
            return None
        d, i = np.ascontiguousarray(d[:, 1:]), np.ascontiguousarray(i[:, 1:])
        v = wrapped[i] - wrapped[bad][:, None, :]
        v -= np.round(v / lengths) * lengths  # as _min_image
        dist[bad], idx[bad], vec[bad] = d, i, v
    return dist, idx, vec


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
        res = _knn_cells(wrapped, lengths, k)
        if res is not None:
            return res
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
