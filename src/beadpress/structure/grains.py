"""Grain segmentation: orientation-connected regions of one crystal class, with a misorientation threshold.

FCC and HCP beads join across a coherent close-packed interface (a stacking fault, a twin plane, an FCC/HCP
boundary: the FCC's (111) planes are the HCP's basal planes, as OVITO's ``handle_stacking_faults``); such a grain
takes the class of its first (largest) part.

Every crystalline bead has a lattice orientation from its template fit (:mod:`._orient`: sc, bcc, fcc, hcp, sh;
cI16 and cI8 on their exact site environments).  Bonds join neighbours (window-2 weight > 0.5, r/d < 1.30) of one
class.  The bonds are taken in order of increasing misorientation (Kruskal's order, as OVITO's minimum-spanning-
tree grain segmentation) and a bond merges its two clusters when the misorientation between the clusters' **mean**
orientations is below ``threshold`` degrees (so a grain cannot creep across a boundary through a chain of small
steps).  The mean orientation of a cluster is the normalised sum of its beads' quaternions, each brought to the
cluster's frame by the symmetry operation nearest to it.  Clusters of at least ``min_size`` beads are grains,
numbered by decreasing size; then beads in no grain (boundary beads, "other", small clusters) are adopted for
``adopt_rounds`` rounds (OVITO's orphan adoption): a bead with an orientation by the neighbouring grain of its
class nearest to it in orientation (within the threshold; an hcp bead beside an FCC grain, or an fcc bead beside
an HCP grain, by the coherent close-packed relation: FCC (111) = HCP basal plane), any other by the grain of
most of its neighbours (nearer ones counting more).

Per grain: class (that of its frame: the class of its largest part in the merges), size (beads with its id,
adopted ones included), ``core`` (beads joined by bonds, before adoption), mean orientation (unit quaternion
(w, x, y, z) of the rotation R taking the sample onto the lattice frame: the lattice axes in the sample frame are
the rows of R), and the misorientation in degrees to every neighbouring grain (grains with a bond between them;
see :func:`grain_misorientation`).
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from . import _orient, _parallel
from ._references import CLASSES

OTHER = CLASSES.index("other")
FCC = CLASSES.index("fcc")
HCP = CLASSES.index("hcp")
#: an FCC and an HCP cluster join across a coherent interface only when the smaller has at least this many
#: beads (a stacking fault is a plane of them; a lone bead at a boundary fits some grain's planes by chance)
CROSS_MIN = 3


@dataclasses.dataclass
class Grain:
    """One grain: ``id`` (index in the per-bead grain ids), ``cls`` (class name), ``size`` (beads),
    ``core`` (beads of its class), ``quaternion`` (w, x, y, z), ``neighbours`` {grain id: misorientation in
    degrees}."""

    id: int
    cls: str
    size: int
    core: int
    quaternion: tuple
    neighbours: dict

    def to_dict(self) -> dict:
        return {"id": self.id, "class": self.cls, "size": self.size, "core": self.core,
                "quaternion": [round(float(x), 6) for x in self.quaternion],
                "neighbours": {str(k): round(float(v), 3) for k, v in self.neighbours.items()}}


@numba.njit(cache=True, nogil=True)
def _bonds(lo, hi, codes, idx, w, wmin, quat, group_of, groups, gsize, cos_min, out):
    """out[i, kk]: cos of half the misorientation of bead i and its neighbour idx[i, kk] where they are bonded
    (one crystal class, or fcc with hcp by the coherent relation; weight > wmin; each pair once: from the lower
    bead, or from i if i is not among j's bonded neighbours) and it is at least cos_min; else -1."""
    for i in range(lo, hi):
        ci = codes[i]
        for kk in range(idx.shape[1]):
            out[i, kk] = -1.0
        if ci == OTHER or quat[i, 0] != quat[i, 0]:
            continue
        for kk in range(idx.shape[1]):
            j = idx[i, kk]
            cp = (ci == FCC and codes[j] == HCP) or (ci == HCP and codes[j] == FCC)  # a stacking fault
            if j == i or w[i, kk] <= wmin or (codes[j] != ci and not cp) or quat[j, 0] != quat[j, 0]:
                continue
            if j < i:  # counted from j's side, unless i is not among j's bonded neighbours
                seen = False
                for ll in range(idx.shape[1]):
                    if idx[j, ll] == i and w[j, ll] > wmin:
                        seen = True
                        break
                if seen:
                    continue
            if cp:
                c = _orient.fcc_hcp_cos(quat[i], quat[j]) if ci == FCC else _orient.fcc_hcp_cos(quat[j], quat[i])
            else:
                g = group_of[ci]
                c, _ = _orient.best_cos(quat[i], quat[j], groups[g], gsize[g])
            if c >= cos_min:
                out[i, kk] = c


@numba.njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True)
def _roots(parent):
    out = np.empty(len(parent), dtype=np.int64)
    for i in range(len(parent)):
        out[i] = _find(parent, i)
    return out


@numba.njit(cache=True)
def _cross_frame(qa, qb, a_is_fcc, hexgroup, out):
    """cos of half the coherent FCC/HCP misorientation of the means qa, qb (a FCC if a_is_fcc, else HCP; b the
    other), and in ``out`` b's orientation expressed in a's frame (aligned to qa)."""
    best = -1.0
    u = np.empty(4)
    t = np.empty(4)
    for k in range(_orient.FCC_AS_HEX.shape[0]):
        if a_is_fcc:  # a seen as hexagonal, b aligned to it, then back into a's cubic frame
            _orient.qmul(_orient.FCC_AS_HEX[k], qa, u)
            c, h = _orient.best_cos(u, qb, hexgroup, 12)
            if c > best:
                best = c
                _orient.qmul(hexgroup[h], qb, t)
                m = _orient.FCC_AS_HEX[k]
                conj = np.array([m[0], -m[1], -m[2], -m[3]])
                _orient.qmul(conj, t, out)
        else:  # b (FCC) seen as hexagonal, aligned to a
            _orient.qmul(_orient.FCC_AS_HEX[k], qb, u)
            c, h = _orient.best_cos(qa, u, hexgroup, 12)
            if c > best:
                best = c
                _orient.qmul(hexgroup[h], u, out)
    return best


@numba.njit(cache=True)
def _merge(bi, bj, order, codes, quat, group_of, groups, gsize, cos_min, parent, qsum, size):
    """Kruskal-ordered merging on the clusters' mean orientations (see module docstring)."""
    k = len(codes)
    for i in range(k):
        parent[i] = i
        size[i] = 1
        for c in range(4):
            qsum[i, c] = quat[i, c]
    qa = np.empty(4)
    qb = np.empty(4)
    hq = np.empty(4)
    for e in order:
        a = _find(parent, bi[e])
        b = _find(parent, bj[e])
        if a == b:
            continue
        if size[a] < size[b] or (size[a] == size[b] and b < a):
            a, b = b, a
        na = math.sqrt(qsum[a, 0] ** 2 + qsum[a, 1] ** 2 + qsum[a, 2] ** 2 + qsum[a, 3] ** 2)
        nb = math.sqrt(qsum[b, 0] ** 2 + qsum[b, 1] ** 2 + qsum[b, 2] ** 2 + qsum[b, 3] ** 2)
        for c in range(4):
            qa[c] = qsum[a, c] / na
            qb[c] = qsum[b, c] / nb
        if codes[a] == codes[b]:
            g = group_of[codes[a]]
            cos, h = _orient.best_cos(qa, qb, groups[g], gsize[g])
            if cos < cos_min:
                continue
            _orient.qmul(groups[g, h], qb, hq)  # b's mean in a's frame
        else:  # FCC and HCP across a coherent close-packed interface: b's mean in a's frame
            if size[b] < CROSS_MIN:  # a lone hcp (fcc) bead at a boundary is adopted by vote, not joined
                continue
            cos = _cross_frame(qa, qb, codes[a] == FCC, groups[1], hq)
            if cos < cos_min:
                continue
        s = 1.0 if hq[0] * qa[0] + hq[1] * qa[1] + hq[2] * qa[2] + hq[3] * qa[3] >= 0.0 else -1.0
        for c in range(4):
            qsum[a, c] += s * nb * hq[c]
        parent[b] = a
        size[a] += size[b]


@numba.njit(cache=True)
def _adopt(gid, idx, w, wmin, rounds, n_grains, quat, codes, means, gcode, group_of, groups, gsize, cos_min):
    """Beads with gid -1 join a neighbouring grain (bonded neighbours, w > wmin): a bead with an orientation the
    neighbouring grain of its class nearest to it in orientation, if within the threshold (cos_min) and holding
    at least half the vote of the best-voted grain; otherwise the grain with the largest sum of
    w / (1 + 0.1 rank) over its neighbours (rank by distance: nearer neighbours count more; ties: the lower id).
    ``rounds`` synchronous rounds."""
    votes = np.zeros(n_grains)
    for _ in range(rounds):
        new = gid.copy()
        changed = False
        for i in range(len(gid)):
            if gid[i] >= 0:
                continue
            best = -1
            oriented = codes[i] != OTHER and quat[i, 0] == quat[i, 0]
            bc = cos_min
            for kk in range(idx.shape[1]):
                j = idx[i, kk]
                if w[i, kk] > wmin and gid[j] >= 0:
                    g = gid[j]
                    votes[g] += w[i, kk] / (1.0 + 0.1 * kk)  # nearer neighbours (lower rank) count more
                    if oriented and (gcode[g] == codes[i] or (gcode[g] == FCC and codes[i] == HCP)
                                     or (gcode[g] == HCP and codes[i] == FCC)):
                        if gcode[g] == codes[i]:
                            gr = group_of[codes[i]]
                            c, _ = _orient.best_cos(quat[i], means[g], groups[gr], gsize[gr])
                        elif codes[i] == HCP:  # a stacking-fault bead beside an FCC grain (coherent)
                            c = _orient.fcc_hcp_cos(means[g], quat[i])
                        else:
                            c = _orient.fcc_hcp_cos(quat[i], means[g])
                        if c > bc:
                            bc = c
                            best = g
            by_vote = -1
            bv = 0.0
            for kk in range(idx.shape[1]):
                j = idx[i, kk]
                if w[i, kk] > wmin and gid[j] >= 0:
                    g = gid[j]
                    if votes[g] > bv or (votes[g] == bv and g < by_vote):
                        bv = votes[g]
                        by_vote = g
            if best < 0 or votes[best] < 0.5 * bv:  # orientation decides among the grains around the bead only
                best = by_vote
            for kk in range(idx.shape[1]):
                j = idx[i, kk]
                if gid[j] >= 0:
                    votes[gid[j]] = 0
            if best >= 0:
                new[i] = best
                changed = True
        gid[:] = new
        if not changed:
            break


@numba.njit(cache=True)
def _grain_pairs(gid, idx, w, wmin, n_grains):
    """(n_grains, n_grains) bool: grains with a bond between their beads."""
    adj = np.zeros((n_grains, n_grains), dtype=np.bool_)
    for i in range(len(gid)):
        a = gid[i]
        if a < 0:
            continue
        for kk in range(idx.shape[1]):
            b = gid[idx[i, kk]]
            if b >= 0 and b != a and w[i, kk] > wmin:
                adj[a, b] = True
                adj[b, a] = True
    return adj


def segment(codes, quat, idx, w, *, threshold: float = 8.0, min_size: int = 100, adopt_rounds: int = 3,
            wmin: float = 0.5):
    """(grain_ids (K,), [Grain, ...]) -- see the module docstring.

    codes: (K,) class indices into CLASSES; quat: (K, 4) bead orientations (NaN where none); idx, w: (K, k)
    neighbour indices and their window-2 weights; threshold: misorientation in degrees; min_size: smallest grain
    (beads before adoption; the whole cell when it has fewer beads)."""
    codes = np.ascontiguousarray(codes, dtype=np.int64)
    quat = np.ascontiguousarray(quat, dtype=np.float64)
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    w = np.ascontiguousarray(w, dtype=np.float64)
    k = len(codes)
    cos_min = math.cos(math.radians(threshold) / 2.0)
    cosines = np.empty(idx.shape)
    _parallel.run(_bonds, k, codes, idx, w, wmin, quat, _orient.GROUP_OF, _orient.GROUPS, _orient.GROUP_SIZE, cos_min,
                  cosines)
    bi, kk = np.nonzero(cosines >= 0.0)  # in bead order
    bj = idx[bi, kk]
    bc = cosines[bi, kk]
    # smallest misorientation first, ties in bead order (stable: deterministic); the FCC/HCP bonds across a
    # coherent interface after all the others, so a stacking-fault plane is one cluster before it joins
    cross = codes[bi] != codes[bj]
    order = np.argsort(np.where(cross, 2.0, 0.0) - bc, kind="stable")
    parent = np.empty(k, dtype=np.int64)
    size = np.empty(k, dtype=np.int64)
    qsum = np.empty((k, 4))
    _merge(bi, bj, order, codes, quat, _orient.GROUP_OF, _orient.GROUPS, _orient.GROUP_SIZE, cos_min, parent,
           qsum, size)
    roots = _roots(parent)
    cand = np.nonzero((roots == np.arange(k)) & (codes != OTHER) & (size >= min(min_size, k)))[0]
    cand = cand[np.lexsort((cand, -size[cand]))]
    gid_of_root = np.full(k, -1, dtype=np.int64)
    gid_of_root[cand] = np.arange(len(cand))
    gid = gid_of_root[roots] if k else np.zeros(0, np.int64)
    core = np.bincount(gid[gid >= 0], minlength=len(cand))
    means = qsum[cand] / np.linalg.norm(qsum[cand], axis=1, keepdims=True) if len(cand) else np.zeros((0, 4))
    if len(cand) and adopt_rounds > 0:
        _adopt(gid, idx, w, wmin, int(adopt_rounds), len(cand), quat, codes, np.ascontiguousarray(means),
               codes[cand], _orient.GROUP_OF, _orient.GROUPS, _orient.GROUP_SIZE, cos_min)
    sizes = np.bincount(gid[gid >= 0], minlength=len(cand))
    adj = _grain_pairs(gid, idx, w, wmin, len(cand)) if len(cand) else np.zeros((0, 0), bool)
    grains = []
    for g, r in enumerate(cand):
        q = means[g] * (1.0 if means[g][0] >= 0 else -1.0)
        grains.append(Grain(g, CLASSES[codes[r]], int(sizes[g]), int(core[g]), tuple(float(x) for x in q), {}))
    for a in range(len(cand)):
        for b in np.nonzero(adj[a])[0]:
            grains[a].neighbours[int(b)] = grain_misorientation(grains[a], grains[int(b)])
    return gid, grains


def grain_misorientation(a: Grain, b: Grain) -> float:
    """Misorientation in degrees between two grains' mean orientations; an FCC and an HCP grain by the
    coherent close-packed relation (FCC (111) = HCP basal plane: 0 at a stacking fault); other pairs of
    different symmetry the smaller of the angles over both classes' groups."""
    if {a.cls, b.cls} == {"fcc", "hcp"}:
        qf, qh = (a.quaternion, b.quaternion) if a.cls == "fcc" else (b.quaternion, a.quaternion)
        c = _orient.fcc_hcp_cos(np.asarray(qf, float), np.asarray(qh, float))
        return float(np.degrees(2.0 * math.acos(min(1.0, c))))
    ga = _orient.GROUP_OF[CLASSES.index(a.cls)]
    gb = _orient.GROUP_OF[CLASSES.index(b.cls)]
    return min(_orient.misorientation(a.quaternion, b.quaternion, ga),
               _orient.misorientation(a.quaternion, b.quaternion, gb))


def single_grain(cls_name: str, quat: np.ndarray, n: int):
    """(grain_ids (n,) zeros, [Grain]) for a cell that is one crystal (its space group says so): the mean of the
    orientations ``quat`` (a sample of its beads, (m, 4)), each brought to the first's frame."""
    g = _orient.GROUP_OF[CLASSES.index(cls_name)]
    quat = np.asarray(quat, float)
    quat = quat[np.isfinite(quat[:, 0])]
    total = np.zeros(4)
    hq = np.empty(4)
    if len(quat):
        ref = quat[0]
        for q in quat:
            _, h = _orient.best_cos(ref, q, _orient.GROUPS[g], _orient.GROUP_SIZE[g])
            _orient.qmul(_orient.GROUPS[g, h], q, hq)
            total += hq if hq @ ref >= 0 else -hq
        total /= np.linalg.norm(total)
        total *= 1.0 if total[0] >= 0 else -1.0
    else:
        total[0] = 1.0
    return np.zeros(n, dtype=np.int64), [Grain(0, cls_name, int(n), int(n), tuple(float(x) for x in total), {})]
