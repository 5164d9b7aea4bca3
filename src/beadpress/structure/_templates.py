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

from . import _parallel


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
#: seeds of the correspondence search: the nearest neighbour with its 2 partners nearest to 60 degrees; where
#: the better fit of the two templates is no better than SEED_RETRY (PTM RMSD), again from each of the SEED_A
#: nearest neighbours with each of its SEED_B partners nearest to 60 degrees (in a strongly distorted shell
#: the nearest pair is not always a template edge)
SEED_RETRY = 0.07
#: ... and only up to RETRY_REACH above the cell's cutoff (on the collapse products the wide search brought
#: first fits of up to 0.203 below 0.1; none from further away)
RETRY_REACH = 0.2
#: a candidate screening below this (sum of squared distances in units of the mean neighbour distance: a
#: shell within ~0.05 of the template) ends the search over further seeds
SCREEN_GOOD = 12 * 0.05**2
#: the worse template is refined too only when its best candidate's screen residual is within
#: AMBIGUOUS x the better one's + AMBIGUOUS_SLACK (a clear FCC shell screens ~1 against HCP, 0-0.15 against FCC)
AMBIGUOUS = 3.0
AMBIGUOUS_SLACK = 0.05
SEED_A = 4
SEED_B = 4
FCC = _fcc_template()
#: out-of-plane vectors first: where HCP and FCC differ, so a wrong candidate screens out early
HCP = _hcp_template()[[6, 7, 8, 9, 10, 11, 0, 1, 2, 3, 4, 5]]


def _frame_np(a, b):
    """:func:`_triad` in numpy, for the module's constant template frames (no compile at import)."""
    e1 = a / np.linalg.norm(a)
    e3 = np.cross(a, b)
    e3 /= np.linalg.norm(e3)
    return np.array([e1, np.cross(e3, e1), e3])


def _pairs(t):
    """One ordered 60-degree pair (i, j) of template vectors per orbit of the template's proper rotation group:
    the seeds that stand for distinct orientations (mapping a seed onto two pairs of one orbit gives the same
    fit)."""
    pairs = [(i, j) for i in range(len(t)) for j in range(len(t)) if i != j and abs(t[i] @ t[j] - 0.5) < 1e-9]
    group = []
    for i, j in pairs:  # every proper rotation that maps the template onto itself takes (t0, t_k) to some pair
        rot = _frame_np(t[i], t[j]).T @ _frame_np(t[pairs[0][0]], t[pairs[0][1]])
        img = t @ rot.T
        if np.abs(img[:, None, :] - t[None, :, :]).max(-1).min(1).max() < 1e-9:
            group.append(rot)
    reps, seen = [], set()
    for i, j in pairs:
        if (i, j) in seen:
            continue
        reps.append((i, j))
        for rot in group:
            img = t[[i, j]] @ rot.T
            seen.add(tuple(int(np.argmin(np.abs(t - x).max(1))) for x in img))
    return np.array(reps, dtype=np.int64)


FCC_PAIRS = _pairs(FCC)  # 2 orbits (the rotation group O, 24 elements, on 48 ordered pairs)
HCP_PAIRS = _pairs(HCP)  # 8 orbits (D3, 6 elements, on 48 ordered pairs)
#: (P, 3, 3): the orthonormal frame (rows) of every template seed pair
FCC_FRAMES = np.array([_frame_np(FCC[a], FCC[b]) for a, b in FCC_PAIRS])
HCP_FRAMES = np.array([_frame_np(HCP[a], HCP[b]) for a, b in HCP_PAIRS])


@numba.njit(cache=True)
def _triad(a, b):
    """Orthonormal frame (rows e1, e2, e3): e1 along a, e3 along a x b."""
    m = np.empty((3, 3))
    na = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    c0 = a[1] * b[2] - a[2] * b[1]
    c1 = a[2] * b[0] - a[0] * b[2]
    c2 = a[0] * b[1] - a[1] * b[0]
    nc = max(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), 1e-300)
    m[0, 0], m[0, 1], m[0, 2] = a[0] / na, a[1] / na, a[2] / na
    m[2, 0], m[2, 1], m[2, 2] = c0 / nc, c1 / nc, c2 / nc
    m[1, 0] = m[2, 1] * m[0, 2] - m[2, 2] * m[0, 1]
    m[1, 1] = m[2, 2] * m[0, 0] - m[2, 0] * m[0, 2]
    m[1, 2] = m[2, 0] * m[0, 1] - m[2, 1] * m[0, 0]
    return m


@numba.njit(cache=True)
def _assign(v, t, rot, perm):
    """Assign every template vector t[j] to a distinct neighbour perm[j] among the rows of v (rotated by rot);
    returns the sum of squared distances.  Nearest neighbour first; if two template vectors pick the same
    neighbour, a greedy one-to-one assignment (closest remaining pair first) is used instead."""
    n = v.shape[0]
    m = t.shape[0]
    d = np.empty((m, n))
    used = np.zeros(n, dtype=np.bool_)
    res = 0.0
    ok = True
    for j in range(m):
        # the template vector in the sample frame (R^T t_j) against every neighbour
        y0 = rot[0, 0] * t[j, 0] + rot[1, 0] * t[j, 1] + rot[2, 0] * t[j, 2]
        y1 = rot[0, 1] * t[j, 0] + rot[1, 1] * t[j, 1] + rot[2, 1] * t[j, 2]
        y2 = rot[0, 2] * t[j, 0] + rot[1, 2] * t[j, 1] + rot[2, 2] * t[j, 2]
        bk = 0
        for k in range(n):
            d[j, k] = (v[k, 0] - y0) ** 2 + (v[k, 1] - y1) ** 2 + (v[k, 2] - y2) ** 2
            if d[j, k] < d[j, bk]:
                bk = k
        if used[bk]:
            ok = False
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
def _screen(v, t, rot, bound):
    """Sum over template vectors of the squared distance to the nearest rotated neighbour (not one-to-one);
    stops early (returning a value >= bound) once the partial sum reaches ``bound``."""
    # the template vector taken into the sample frame (R^T t_j), one at a time, so an early stop is cheap
    res = 0.0
    for j in range(t.shape[0]):
        y0 = rot[0, 0] * t[j, 0] + rot[1, 0] * t[j, 1] + rot[2, 0] * t[j, 2]
        y1 = rot[0, 1] * t[j, 0] + rot[1, 1] * t[j, 1] + rot[2, 1] * t[j, 2]
        y2 = rot[0, 2] * t[j, 0] + rot[1, 2] * t[j, 1] + rot[2, 2] * t[j, 2]
        best = 1e300
        for k in range(v.shape[0]):
            d0 = v[k, 0] - y0
            d1 = v[k, 1] - y1
            d2 = v[k, 2] - y2
            best = min(best, d0 * d0 + d1 * d1 + d2 * d2)
        res += best
        if res >= bound:
            return res
    return res


@numba.njit(cache=True)
def _det3(m):
    return (m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]) - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
            + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))


@numba.njit(cache=True)
def _rotation(h):
    """The proper rotation R maximising trace(R^T h) (the orthogonal polar factor of h, made proper), and
    that maximum (sum of the singular values of h, the smallest with the sign of det h).

    Newton's iteration for the polar factor, R <- (R + R^-T) / 2, converges quadratically when det h > 0
    (the usual case: a shell near its template); otherwise, or if it does not converge, the SVD."""
    hmax = 1e-300
    for a in range(3):
        for b in range(3):
            hmax = max(hmax, abs(h[a, b]))
    if _det3(h) > 1e-12 * hmax ** 3:
        r = np.empty((3, 3))
        for a in range(3):
            for b in range(3):
                r[a, b] = h[a, b] / hmax
        for _ in range(30):
            d = _det3(r)
            # R <- (R + R^-T) / 2, R^-T = cofactor(R) / det R
            n00 = 0.5 * (r[0, 0] + (r[1, 1] * r[2, 2] - r[1, 2] * r[2, 1]) / d)
            n01 = 0.5 * (r[0, 1] + (r[1, 2] * r[2, 0] - r[1, 0] * r[2, 2]) / d)
            n02 = 0.5 * (r[0, 2] + (r[1, 0] * r[2, 1] - r[1, 1] * r[2, 0]) / d)
            n10 = 0.5 * (r[1, 0] + (r[0, 2] * r[2, 1] - r[0, 1] * r[2, 2]) / d)
            n11 = 0.5 * (r[1, 1] + (r[0, 0] * r[2, 2] - r[0, 2] * r[2, 0]) / d)
            n12 = 0.5 * (r[1, 2] + (r[0, 1] * r[2, 0] - r[0, 0] * r[2, 1]) / d)
            n20 = 0.5 * (r[2, 0] + (r[0, 1] * r[1, 2] - r[0, 2] * r[1, 1]) / d)
            n21 = 0.5 * (r[2, 1] + (r[0, 2] * r[1, 0] - r[0, 0] * r[1, 2]) / d)
            n22 = 0.5 * (r[2, 2] + (r[0, 0] * r[1, 1] - r[0, 1] * r[1, 0]) / d)
            change = max(abs(n00 - r[0, 0]), abs(n01 - r[0, 1]), abs(n02 - r[0, 2]), abs(n10 - r[1, 0]),
                         abs(n11 - r[1, 1]), abs(n12 - r[1, 2]), abs(n20 - r[2, 0]), abs(n21 - r[2, 1]),
                         abs(n22 - r[2, 2]))
            r[0, 0], r[0, 1], r[0, 2] = n00, n01, n02
            r[1, 0], r[1, 1], r[1, 2] = n10, n11, n12
            r[2, 0], r[2, 1], r[2, 2] = n20, n21, n22
            if change < 1e-15:
                tr = 0.0
                for a in range(3):
                    for b in range(3):
                        tr += r[a, b] * h[a, b]
                return r, tr
    u, sv, vt = np.linalg.svd(h)
    flip = np.linalg.det(u) * np.linalg.det(vt) < 0
    if flip:
        for a in range(3):
            u[a, 2] = -u[a, 2]
    return u @ vt, sv[0] + sv[1] + (-sv[2] if flip else sv[2])


@numba.njit(cache=True)
def _kabsch(v, t, perm):
    """The proper rotation R minimising sum_j |R v_perm(j) - t_j|^2 (Kabsch)."""
    h = np.zeros((3, 3))
    for j in range(t.shape[0]):
        k = perm[j]
        for a in range(3):
            for b in range(3):
                h[a, b] += t[j, a] * v[k, b]
    return _rotation(h)[0]


@numba.njit(cache=True)
def _seed_frames(vs, u, seed_a, seed_b):
    """(seed_a * seed_b, 3, 3): the orthonormal frames of the seed pairs of the sample (each of the seed_a
    nearest neighbours with each of its seed_b partners nearest to 60 degrees), shared by both templates."""
    m = 12
    out = np.empty((seed_a * seed_b, 3, 3))
    dev = np.empty(m)
    for ia in range(seed_a):
        for k in range(m):
            dev[k] = abs(u[k, 0] * u[ia, 0] + u[k, 1] * u[ia, 1] + u[k, 2] * u[ia, 2] - 0.5)
        dev[ia] = 1e300
        order = np.argsort(dev)
        for ib in range(seed_b):
            out[ia * seed_b + ib] = _triad(vs[ia], vs[order[ib]])
    return out


@numba.njit(cache=True)
def _search(vs, t, frames, seeds, bound):
    """(screen residual, rotation) of the best candidate -- every sample seed frame mapped onto every template
    seed frame (P, 3, 3) -- for the scaled neighbour vectors vs (N_CANDIDATES, 3) and template t (12, 3);
    (inf, identity) when no candidate screens below ``bound``."""
    best = bound
    best_rot = np.eye(3)
    rot = np.empty((3, 3))
    for q in range(seeds.shape[0]):
        if best < SCREEN_GOOD:  # a clean fit from an earlier seed: the other seeds find the same orientation
            break
        fs = seeds[q]
        for p in range(frames.shape[0]):
            ft = frames[p]
            for r0 in range(3):  # rot = ft.T @ fs: maps the sample frame onto the template frame
                for r1 in range(3):
                    rot[r0, r1] = ft[0, r0] * fs[0, r1] + ft[1, r0] * fs[1, r1] + ft[2, r0] * fs[2, r1]
            r = _screen(vs, t, rot, best)
            if r < best:
                best = r
                best_rot[:] = rot
    return (best, best_rot) if best < bound else (np.inf, best_rot)


@numba.njit(cache=True)
def _refine(v, vs, t, rot):
    """(own RMSD, PTM RMSD) from the candidate rotation: one-to-one assignment, then up to two rounds of
    Kabsch rotation and re-assignment (stopping when the assignment no longer changes)."""
    m = t.shape[0]
    perm = np.empty(m, dtype=np.int64)
    best_perm = np.empty(m, dtype=np.int64)
    best = _assign(vs, t, rot, best_perm)
    if best < SCREEN_GOOD:  # a clean shell: the Kabsch rotation cannot change the assignment, only the residual
        rot = _kabsch(vs, t, best_perm)
        r = 0.0
        for j in range(m):
            k = best_perm[j]
            for a in range(3):
                d = rot[a, 0] * vs[k, 0] + rot[a, 1] * vs[k, 1] + rot[a, 2] * vs[k, 2] - t[j, a]
                r += d * d
        return math.sqrt(min(best, r) / m), _ptm_rmsd(v, t, best_perm)
    for _ in range(2):
        r = _assign(vs, t, _kabsch(vs, t, best_perm), perm)
        same = True
        for j in range(m):
            if perm[j] != best_perm[j]:
                same = False
        if r < best:
            best_perm[:] = perm
            best = r
        if same:
            break
    return math.sqrt(best / m), _ptm_rmsd(v, t, best_perm)


@numba.njit(cache=True)
def _search_both(vs, seeds, t_fcc, f_fcc, t_hcp, f_hcp, hcp_first, b_f, b_h):
    """(s_f, rot_f, s_h, rot_h): the best FCC and HCP candidates strictly below the bounds b_f, b_h (inf and
    identity where none).  The likelier template first; the other's candidates that cannot come within
    AMBIGUOUS of its fit (the better of b and the new one) are dropped at once: they would not be refined."""
    if hcp_first:
        s_h, rot_h = _search(vs, t_hcp, f_hcp, seeds, b_h)
        s_f, rot_f = _search(vs, t_fcc, f_fcc, seeds, min(b_f, AMBIGUOUS * min(s_h, b_h) + AMBIGUOUS_SLACK))
    else:
        s_f, rot_f = _search(vs, t_fcc, f_fcc, seeds, b_f)
        s_h, rot_h = _search(vs, t_hcp, f_hcp, seeds, min(b_h, AMBIGUOUS * min(s_f, b_f) + AMBIGUOUS_SLACK))
    return s_f, rot_f, s_h, rot_h


@numba.njit(cache=True)
def _match_one(v, t_fcc, f_fcc, t_hcp, f_hcp, hcp_first, retry_from, retry_to, out, out_ptm, screens):
    """Own and PTM RMSD (out[0], out_ptm[0]: FCC; [1]: HCP) of the neighbour vectors v (N_CANDIDATES, 3).
    A template whose best candidate screens far worse than the other's (AMBIGUOUS) is not refined: inf.
    screens[0], screens[1]: the first seeds' best FCC and HCP screen residuals (where :func:`_match_wide`
    goes on from).

    Seeds: the nearest neighbour with its 2 partners nearest to 60 degrees; where the better PTM RMSD lies in
    [retry_from, retry_to), also every SEED_A x SEED_B seed (:func:`_match_wide`)."""
    m = t_fcc.shape[0]
    lens = np.sqrt((v * v).sum(1))
    vs = v / lens[:m].mean()
    u = v / lens.reshape(-1, 1)
    s_f, rot_f, s_h, rot_h = _search_both(vs, _seed_frames(vs, u, 1, 2), t_fcc, f_fcc, t_hcp, f_hcp, hcp_first,
                                          np.inf, np.inf)
    screens[0] = s_f
    screens[1] = s_h
    out[0] = out[1] = out_ptm[0] = out_ptm[1] = np.inf
    if s_f <= AMBIGUOUS * s_h + AMBIGUOUS_SLACK:
        out[0], out_ptm[0] = _refine(v, vs, t_fcc, rot_f)
    if s_h <= AMBIGUOUS * s_f + AMBIGUOUS_SLACK:
        out[1], out_ptm[1] = _refine(v, vs, t_hcp, rot_h)
    best = min(out_ptm[0], out_ptm[1])
    if best < retry_from or best >= retry_to:
        return
    _match_wide(v, vs, u, t_fcc, f_fcc, t_hcp, f_hcp, hcp_first, s_f, s_h, out, out_ptm)


@numba.njit(cache=True)
def _match_wide(v, vs, u, t_fcc, f_fcc, t_hcp, f_hcp, hcp_first, s_f, s_h, out, out_ptm):
    """The wide search after the first seeds (screens s_f, s_h; fits out, out_ptm): every SEED_A x SEED_B seed,
    keeping only candidates that screen strictly better than the first ones (so the result is that of the
    whole wide search, at the cost of early-stopped screens where nothing better exists).  Its first 2 seeds
    are the first search's (the same nearest neighbour, the same 2 partners): none of their candidates
    screens below the bounds they set, so they are skipped."""
    seeds = _seed_frames(vs, u, SEED_A, SEED_B)[2:]
    s_f2, rot_f2, s_h2, rot_h2 = _search_both(vs, seeds, t_fcc, f_fcc, t_hcp, f_hcp, hcp_first, s_f, s_h)
    new_f = s_f2 < s_f
    new_h = s_h2 < s_h
    s_f = min(s_f, s_f2)
    s_h = min(s_h, s_h2)
    # a template not improved keeps its fit (refined with the same candidate) while it stays in doubt
    if s_f <= AMBIGUOUS * s_h + AMBIGUOUS_SLACK:
        if new_f:
            out[0], out_ptm[0] = _refine(v, vs, t_fcc, rot_f2)
    else:
        out[0] = out_ptm[0] = np.inf
    if s_h <= AMBIGUOUS * s_f + AMBIGUOUS_SLACK:
        if new_h:
            out[1], out_ptm[1] = _refine(v, vs, t_hcp, rot_h2)
    else:
        out[1] = out_ptm[1] = np.inf


@numba.njit(cache=True)
def _ptm_rmsd(v, t, perm):
    """PTM's RMSD for the correspondence perm: the centre bead and its 12 neighbours, normalised
    (barycentre, unit mean norm), against the centre and the 12 unit template vectors (PTM's templates are
    not rescaled), with the optimal rotation R and scale s of the sample,

        rmsd = min_{s, R} sqrt( (1/13) sum_i |s R p_i - q_i|^2 ),

    R the proper rotation maximising k0 = sum_i q_i . R p_i (:func:`_rotation`), s = k0 / sum_i |p_i|^2.
    Larsen, Schmidt & Schiotz, Modelling Simul. Mater. Sci. Eng. 24, 055007 (2016), eqs. 2-4; equal to
    OVITO 3.17's per-atom RMSD to 1e-14 where both use the same correspondence."""
    m = t.shape[0]
    n = m + 1
    # barycentre (the centre bead at the origin counts) and mean norm of the sample
    c0 = c1 = c2 = 0.0
    for j in range(m):
        k = perm[j]
        c0 += v[k, 0]
        c1 += v[k, 1]
        c2 += v[k, 2]
    c0 /= n
    c1 /= n
    c2 /= n
    mean_norm = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)  # the centre bead, shifted
    for j in range(m):
        k = perm[j]
        mean_norm += math.sqrt((v[k, 0] - c0) ** 2 + (v[k, 1] - c1) ** 2 + (v[k, 2] - c2) ** 2)
    sc = 1.0 / max(mean_norm / n, 1e-300)
    # h = sum_i q_i p_i^T; the template's centre is at the origin, so the centre bead adds nothing to h
    h = np.zeros((3, 3))
    g_p = (c0 * c0 + c1 * c1 + c2 * c2) * sc * sc
    for j in range(m):
        k = perm[j]
        p0 = (v[k, 0] - c0) * sc
        p1 = (v[k, 1] - c1) * sc
        p2 = (v[k, 2] - c2) * sc
        g_p += p0 * p0 + p1 * p1 + p2 * p2
        for a in range(3):
            h[a, 0] += t[j, a] * p0
            h[a, 1] += t[j, a] * p1
            h[a, 2] += t[j, a] * p2
    rot, k0 = _rotation(h)
    # the residual summed directly (g_q - k0^2 / g_p cancels badly for a near-perfect fit)
    s = k0 / g_p
    res = 0.0
    for j in range(-1, m):
        if j < 0:  # the centre bead against the template's centre (the origin)
            p0, p1, p2 = -c0 * sc, -c1 * sc, -c2 * sc
            t0 = t1 = t2 = 0.0
        else:
            k = perm[j]
            p0, p1, p2 = (v[k, 0] - c0) * sc, (v[k, 1] - c1) * sc, (v[k, 2] - c2) * sc
            t0, t1, t2 = t[j, 0], t[j, 1], t[j, 2]
        for a in range(3):
            d = s * (rot[a, 0] * p0 + rot[a, 1] * p1 + rot[a, 2] * p2) - (t0, t1, t2)[a]
            res += d * d
    return math.sqrt(res / n)


@numba.njit(cache=True, nogil=True)
def _match_all(lo, hi, vec, rows, hcp_first, retry_from, retry_to, t_fcc, f_fcc, t_hcp, f_hcp, out, out_ptm,
               screens):
    for q in range(lo, hi):
        _match_one(vec[rows[q]], t_fcc, f_fcc, t_hcp, f_hcp, hcp_first[q], retry_from, retry_to, out[q], out_ptm[q],
                   screens[q])


@numba.njit(cache=True, nogil=True)
def _wide_all(lo, hi, vec, hcp_first, t_fcc, f_fcc, t_hcp, f_hcp, out, out_ptm, screens):
    m = t_fcc.shape[0]
    for q in range(lo, hi):
        v = vec[q]
        lens = np.sqrt((v * v).sum(1))
        vs = v / lens[:m].mean()
        u = v / lens.reshape(-1, 1)
        _match_wide(v, vs, u, t_fcc, f_fcc, t_hcp, f_hcp, hcp_first[q], screens[q, 0], screens[q, 1], out[q],
                    out_ptm[q])


def close_packed_fit(vec: np.ndarray, rows: np.ndarray, hcp_first: np.ndarray | None = None,
                     retry: tuple = (None, np.inf), screens: bool = False):
    """(own, ptm): two (len(rows), 2) arrays, columns FCC and HCP.  ``own`` is the own-shell RMSD above;
    ``ptm`` is PTM's RMSD of the same correspondence (centre included, both point sets normalised, optimal
    scale; :func:`_ptm_rmsd`), the number OVITO's PolyhedralTemplateMatchingModifier reports and cuts at
    its RMSD cutoff.

    vec: (K, k >= 12, 3) neighbour vectors sorted by distance (any length unit); rows: bead indices;
    hcp_first: (len(rows),) bool, optional: where HCP is the likelier template (a hint for speed only);
    retry: (from, to): the PTM RMSDs of the first fit for which the wide seed search is tried (from: None =
    SEED_RETRY; a noisy cell raises it to its noise floor, where a poor fit is noise, not a missed
    correspondence); screens: also return the first seeds' screen residuals (len(rows), 2), for
    :func:`close_packed_refit`.
    """
    rows = np.asarray(rows, dtype=np.int64)
    first = np.zeros(len(rows), np.bool_) if hcp_first is None else np.ascontiguousarray(hcp_first, np.bool_)
    v = np.ascontiguousarray(vec[rows, :N_CANDIDATES], dtype=np.float64)  # only the beads fitted
    out = np.empty((len(rows), 2))
    out_ptm = np.empty((len(rows), 2))
    scr = np.empty((len(rows), 2))
    if len(rows):
        lo = SEED_RETRY if retry[0] is None else float(retry[0])
        _parallel.run(_match_all, len(rows), v, np.arange(len(rows)), first, lo, float(retry[1]), FCC, FCC_FRAMES,
                      HCP, HCP_FRAMES, out, out_ptm, scr, min_n=512)
    return (out, out_ptm, scr) if screens else (out, out_ptm)


def close_packed_refit(vec: np.ndarray, rows: np.ndarray, hcp_first: np.ndarray | None, fits: tuple):
    """(own, ptm) of ``rows`` with the wide seed search, from their first fits ``fits`` = (own, ptm, screens)
    of :func:`close_packed_fit` (with ``screens=True``, the same rows and hint): the same numbers as
    ``close_packed_fit(vec, rows, hcp_first, retry=(-inf, inf))``, without fitting the first seeds again."""
    rows = np.asarray(rows, dtype=np.int64)
    first = np.zeros(len(rows), np.bool_) if hcp_first is None else np.ascontiguousarray(hcp_first, np.bool_)
    v = np.ascontiguousarray(vec[rows, :N_CANDIDATES], dtype=np.float64)
    out = np.array(fits[0], dtype=np.float64, copy=True)
    out_ptm = np.array(fits[1], dtype=np.float64, copy=True)
    if len(rows):
        _parallel.run(_wide_all, len(rows), v, first, FCC, FCC_FRAMES, HCP, HCP_FRAMES, out, out_ptm,
                      np.ascontiguousarray(fits[2], dtype=np.float64), min_n=512)
    return out, out_ptm
