"""Own-shell template matching of the 12 nearest neighbours against ideal FCC and HCP (PTM-style).

For bead i take its 14 nearest neighbour vectors v_k, scaled by the mean length of the 12 nearest, and an ideal
template t (12 unit vectors: the cuboctahedron of FCC or the anticuboctahedron of HCP).  The residual is

    rmsd_t(i) = min_{R in SO(3), pi} sqrt( (1/12) sum_j |R v_pi(j) - t_j|^2 ),

pi an injective map of the 12 template vectors onto the 14 neighbours

(the template-matching RMSD of Larsen, Schmidt & Schiotz, Modelling Simul. Mater. Sci. Eng. 24, 055007
(2016), here without the centre bead and without rescaling the template).  The correspondence pi is found
from seeds: the nearest neighbour a, with each of the two neighbours b closest to 60 degrees from it, is
mapped onto every 60-degree pair of template vectors that represents a distinct orientation (4 for FCC, 8 for
HCP); the candidate rotation whose template vectors lie closest to neighbours is kept, every template
vector is assigned to a distinct neighbour, and the fit is refined by Kabsch's least-squares rotation and
re-assigned twice (nearest template vector, or a greedy
one-to-one assignment where two neighbours pick the same one).  Deterministic; no thresholds inside.

Only the FCC/HCP decision uses it (``Classifier``): it is exact at stacking faults, twin planes and FCC/HCP
interfaces, where neighbour-averaged descriptors mix the two.
"""

from __future__ import annotations

import math

import numba
import numpy as np


def _fcc_template():
    v = []
    for i in range(3):
        for s1 in (1, -1):
            for s2 in (1, -1):
                e = np.zeros(3)
                e[i] = s1
                e[(i + 1) % 3] = s2
                v.append(e / math.sqrt(2))
    return np.array(v)


def _hcp_template():
    v = [[math.cos(k * math.pi / 3), math.sin(k * math.pi / 3), 0.0] for k in range(6)]
    r = 1 / math.sqrt(3)
    z = math.sqrt(2.0 / 3.0)
    for sz in (z, -z):  # eclipsed triangles above and below (mirror plane): HCP
        for k in range(3):
            ang = math.pi / 6 + k * 2 * math.pi / 3
            v.append([r * math.cos(ang), r * math.sin(ang), sz])
    return np.array(v)


#: an own shell fits FCC or HCP when its RMSD is below this (units of the mean neighbour distance): at 6 %
#: noise 90 % of the beads of FCC and HCP lie below 0.18; in a random dense packing 90 % lie above 0.22
CP_RMSD_MAX = 0.2
#: the 12 template vectors are matched to 12 of the 14 nearest neighbours (at 6 % noise the first and second
#: FCC shells, at 1 and sqrt 2, overlap for a few per cent of the beads)
N_CANDIDATES = 14
FCC = _fcc_template()
HCP = _hcp_template()


def _pairs(t, reps):
    out = []
    for i in reps:
        for j in range(len(t)):
            if j != i and abs(np.dot(t[i], t[j]) - 0.5) < 1e-9:
                out.append((i, j))
    return np.array(out, dtype=np.int64)


FCC_PAIRS = _pairs(FCC, [0])
HCP_PAIRS = _pairs(HCP, [0, 6])  # in-plane and out-of-plane orbit: 8 distinct orientations


@numba.njit(cache=True)
def _triad(a, b):
    e1 = a / np.sqrt(np.sum(a * a))
    c = np.cross(a, b)
    e3 = c / max(np.sqrt(np.sum(c * c)), 1e-300)
    e2 = np.cross(e3, e1)
    m = np.empty((3, 3))
    m[0] = e1
    m[1] = e2
    m[2] = e3
    return m  # rows: orthonormal frame


@numba.njit(cache=True)
def _assign(v, t, rot, perm):
    """Assign every template vector t[j] to a distinct neighbour perm[j] among the rows of v (rotated by rot);
    returns the sum of squared distances.  Nearest neighbour first; if two template vectors pick the same
    neighbour, a greedy one-to-one assignment (closest remaining pair first) is used instead."""
    n = v.shape[0]
    m = t.shape[0]
    x = (rot @ v.T).T
    d = np.empty((m, n))
    for j in range(m):
        for k in range(n):
            d[j, k] = (x[k, 0] - t[j, 0]) ** 2 + (x[k, 1] - t[j, 1]) ** 2 + (x[k, 2] - t[j, 2]) ** 2
    used = np.zeros(n, dtype=np.bool_)
    res = 0.0
    ok = True
    for j in range(m):
        bk = np.argmin(d[j])
        if used[bk]:
            ok = False
            break
        used[bk] = True
        perm[j] = bk
        res += d[j, bk]
    if ok:
        return res
    used[:] = False
    done = np.zeros(m, dtype=np.bool_)
    res = 0.0
    for _ in range(m):
        best, bj, bk = 1e300, -1, -1
        for j in range(m):
            if done[j]:
                continue
            for k in range(n):
                if not used[k] and d[j, k] < best:
                    best, bj, bk = d[j, k], j, k
        done[bj] = True
        used[bk] = True
        perm[bj] = bk
        res += best
    return res


@numba.njit(cache=True)
def _screen(v, t, rot):
    """Sum over template vectors of the squared distance to the nearest rotated neighbour (not one-to-one)."""
    res = 0.0
    for j in range(t.shape[0]):
        best = 1e300
        for k in range(v.shape[0]):
            x0 = rot[0, 0] * v[k, 0] + rot[0, 1] * v[k, 1] + rot[0, 2] * v[k, 2] - t[j, 0]
            x1 = rot[1, 0] * v[k, 0] + rot[1, 1] * v[k, 1] + rot[1, 2] * v[k, 2] - t[j, 1]
            x2 = rot[2, 0] * v[k, 0] + rot[2, 1] * v[k, 1] + rot[2, 2] * v[k, 2] - t[j, 2]
            d = x0 * x0 + x1 * x1 + x2 * x2
            best = min(best, d)
        res += best
    return res


@numba.njit(cache=True)
def _kabsch(v, t, perm):
    h = np.zeros((3, 3))
    for j in range(t.shape[0]):
        h += np.outer(t[j], v[perm[j]])
    u, _, vt = np.linalg.svd(h)
    d = np.linalg.det(u @ vt)
    dm = np.eye(3)
    dm[2, 2] = 1.0 if d > 0 else -1.0
    return u @ dm @ vt


@numba.njit(cache=True)
def _match_one(v, t, pairs):
    m = t.shape[0]
    lens = np.sqrt((v * v).sum(1))
    scale = lens[:m].mean()
    vs = v / scale
    u = v / lens.reshape(-1, 1)
    perm = np.empty(m, dtype=np.int64)
    best_perm = np.empty(m, dtype=np.int64)
    best = np.inf
    best_rot = np.eye(3)
    for ia in range(1):  # seeds: the nearest neighbour, with its two partners nearest to 60 degrees
        dev = np.abs(u[:m] @ u[ia] - 0.5)
        dev[ia] = 1e300
        order = np.argsort(dev)
        for ib in range(2):
            fs = _triad(vs[ia], vs[order[ib]])
            for p in range(pairs.shape[0]):
                ft = _triad(t[pairs[p, 0]], t[pairs[p, 1]])
                rot = ft.T @ fs  # maps the sample frame onto the template frame
                r = _screen(vs, t, rot)
                if r < best:
                    best = r
                    best_rot = rot
    best = _assign(vs, t, best_rot, best_perm)
    for _ in range(2):
        rot = _kabsch(vs, t, best_perm)
        r = _assign(vs, t, rot, perm)
        if r < best:
            best_perm[:] = perm
            best = r
    return math.sqrt(best / m)


@numba.njit(cache=True)
def _match_all(vec, rows, t, pairs, out):
    for q in range(rows.shape[0]):
        i = rows[q]
        out[q] = _match_one(vec[i], t, pairs)


def close_packed_rmsd(vec: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(len(rows), 2) own-shell RMSD to FCC (column 0) and HCP (column 1), in units of the mean distance.

    vec: (K, k >= 12, 3) neighbour vectors sorted by distance (any length unit); rows: bead indices.
    """
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    v = np.ascontiguousarray(vec[:, :N_CANDIDATES], dtype=np.float64)
    out = np.empty((len(rows), 2))
    for col, (t, pairs) in enumerate(((FCC, FCC_PAIRS), (HCP, HCP_PAIRS))):
        tmp = np.empty(len(rows))
        if len(rows):
            _match_all(v, rows, t, pairs, tmp)
        out[:, col] = tmp
    return out
