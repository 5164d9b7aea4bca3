"""Local lattice orientation of every bead: a template fit per class, as quaternions, and misorientations.

For a bead of class c, the template t (n unit-scale vectors of the ideal first shell, below) is matched to n of
its n + 4 nearest neighbour vectors v (scaled by the mean length of the n nearest) as in polyhedral template
matching (Larsen, Schmidt & Schiotz, Modelling Simul. Mater. Sci. Eng. 24, 055007 (2016)): a seed pair of
neighbours (the nearest and its partners nearest to the template's seed angle) is mapped onto one template pair
per orbit of the template's rotation group, the candidate whose template vectors lie closest to neighbours is
assigned one-to-one, and Kabsch's rotation R minimising

    sum_j |R v_pi(j) - t_j|^2

is refined twice.  R takes the bead's neighbours onto the template (sample -> lattice frame); the lattice axes in
the sample frame are the rows of R.  Orientation = the unit quaternion of R.

Templates and their proper rotation groups (orientations g R, g in the group, are the same lattice):

* sc, cI8 (a displaced 2x2x2 SC supercell): the 6 <100> vectors; cubic group O (24);
* bcc, cI16 (a displaced 2x2x2 BCC supercell): 8 <111>/sqrt 3 and 6 <100> x 2/sqrt 3 (14); O;
* fcc: the cuboctahedron, 12 <110>/sqrt 2; O;
* hcp: the anticuboctahedron (c along z); the hexagonal group D6 (12): the 6_3 screw's 60-degree rotation is
  included, so the two HCP sites (A and B layers) have one orientation;
* sh: 6 in-plane vectors and +-z (c/a = 1); D6.

Misorientation of two orientations q_a, q_b of one group G: theta = 2 acos(max_g |g . (q_a q_b^*)|) (the
smallest rotation angle among the equivalent relative rotations).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from . import _parallel
from ._references import CLASSES
from ._templates import FCC, HCP, _rotation, _screen, _triad


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _sc_template():
    return np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def _bcc_template():
    first = np.array([[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], float) / math.sqrt(3.0)
    return np.vstack([first, _sc_template() * 2.0 / math.sqrt(3.0)])


def _sh_template():
    ring = [[math.cos(k * math.pi / 3), math.sin(k * math.pi / 3), 0.0] for k in range(6)]
    return np.array(ring + [[0, 0, 1.0], [0, 0, -1.0]])


def _cubic_group():
    """The 24 proper rotations of the cube (signed permutation matrices with det +1)."""
    out = []
    for perm in ((0, 1, 2), (1, 2, 0), (2, 0, 1), (0, 2, 1), (2, 1, 0), (1, 0, 2)):
        for signs in ((1, 1, 1), (1, 1, -1), (1, -1, 1), (1, -1, -1), (-1, 1, 1), (-1, 1, -1), (-1, -1, 1),
                      (-1, -1, -1)):
            m = np.zeros((3, 3))
            for i in range(3):
                m[i, perm[i]] = signs[i]
            if np.linalg.det(m) > 0:
                out.append(m)
    return np.array(out)


def _hex_group():
    """The 12 proper rotations of D6 (c along z): 6 about z by k 60 degrees, 6 half turns about in-plane axes."""
    out = []
    for k in range(6):
        a = k * math.pi / 3
        out.append(np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]))
    for k in range(6):
        a = k * math.pi / 6
        u = np.array([math.cos(a), math.sin(a), 0.0])
        out.append(2.0 * np.outer(u, u) - np.eye(3))
    return np.array(out)


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (3, 3) (numpy version of :func:`_quat`)."""
    out = np.empty(4)
    _quat(np.ascontiguousarray(m, dtype=np.float64), out)
    return out


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@numba.njit(cache=True)
def _quat(m, out):
    """Unit quaternion of the rotation matrix m (Shepperd's method), w >= 0."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    out[0], out[1], out[2], out[3] = w / n, x / n, y / n, z / n


def _group_quats(group):
    return np.array([quat_from_matrix(g) for g in group])


def _pair_orbits(t, shells, cos_seed, group):
    """One ordered pair (i, j) of template vectors, i in shell shells[0] and j in shells[1] (0: the nearest
    vectors, 1: the rest) at the seed angle, per orbit of ``group``, as the orthonormal frames (P, 3, 3) of the
    pairs (the seeds that stand for distinct orientations)."""
    u = _unit(t)
    shell = (np.linalg.norm(t, axis=1) > np.linalg.norm(t, axis=1).min() + 1e-9).astype(int)
    pairs = [(i, j) for i in range(len(t)) for j in range(len(t))
             if i != j and shell[i] == shells[0] and shell[j] == shells[1] and abs(u[i] @ u[j] - cos_seed) < 1e-9]
    reps, seen = [], set()
    for i, j in pairs:
        if (i, j) in seen:
            continue
        reps.append((i, j))
        for g in group:
            img = t[[i, j]] @ g.T
            seen.add(tuple(int(np.argmin(np.abs(t - x).max(1))) for x in img))

    def frame(a, b):
        e1 = a / np.linalg.norm(a)
        e3 = np.cross(a, b)
        e3 /= np.linalg.norm(e3)
        return np.array([e1, np.cross(e3, e1), e3])

    return np.array([frame(t[i], t[j]) for i, j in reps])


CUBIC = _cubic_group()
HEXAGONAL = _hex_group()
CUBIC_Q = _group_quats(CUBIC)
HEX_Q = _group_quats(HEXAGONAL)

_BCC_SEEDS = ((0, 0, 1.0 / 3.0), (1, 0, 1.0 / math.sqrt(3.0)), (1, 1, 0.0))
#: per class: (template (n, 3), seed types ((shell of a, shell of b, cos angle(a, b)), ...), group index 0 cubic /
#: 1 hexagonal); the first seed type is tried first, all of them where the first fit is poor
_SPEC = {
    "sc": (_sc_template(), ((0, 0, 0.0),), 0),
    "bcc": (_bcc_template(), _BCC_SEEDS, 0),
    "fcc": (FCC, ((0, 0, 0.5),), 0),
    "hcp": (HCP, ((0, 0, 0.5),), 1),
    "sh": (_sh_template(), ((0, 0, 0.0),), 1),
    "ci16": (_bcc_template(), _BCC_SEEDS, 0),
    "ci8": (_sc_template(), ((0, 0, 0.0),), 0),
}
#: the symmetry group (index into GROUPS) of every class in CLASSES; -1 for "other"
GROUP_OF = np.array([_SPEC[c][2] if c in _SPEC else -1 for c in CLASSES], dtype=np.int64)
#: (2, 24, 4) the groups' quaternions (the hexagonal one padded by repeating its identity)
GROUPS = np.stack([CUBIC_Q, np.vstack([HEX_Q, np.repeat(HEX_Q[:1], 12, axis=0)])])
GROUP_SIZE = np.array([24, 12], dtype=np.int64)
#: extra neighbours offered to the assignment beyond the template's (a noisy or displaced shell, cI16, cI8)
EXTRA = 4
#: a first fit worse than this (RMS residual per template vector, units of the mean neighbour distance) is
#: searched again from more seeds (cI16 and cI8 fit their Bravais template at about 0.24 and 0.36 by their
#: displacements: no retry there)
RETRY_RMS = {"sc": 0.15, "bcc": 0.15, "fcc": 0.15, "hcp": 0.15, "sh": 0.15, "ci16": np.inf, "ci8": np.inf}
RETRY = np.array([RETRY_RMS.get(c, np.inf) for c in CLASSES])


def _self_group(t):
    """The proper rotations (of the cube's and D6) that map the template t onto itself."""
    out = []
    for g in np.vstack([CUBIC, HEXAGONAL]):
        img = t @ g.T
        if np.abs(img[:, None, :] - t[None, :, :]).max(-1).min(1).max() < 1e-9:
            out.append(g)
    return np.array(out)


def _pack():
    n_max = max(len(sp[0]) for sp in _SPEC.values())
    s_max = max(len(sp[1]) for sp in _SPEC.values())
    packed = {}
    p_max = 0
    for c, (t, seeds, _) in _SPEC.items():
        t = t / np.linalg.norm(t, axis=1).mean()
        fr = [_pair_orbits(t, (si, sj), cs, _self_group(t)) for si, sj, cs in seeds]
        packed[c] = (t, fr, [cs for _, _, cs in seeds])
        p_max = max(p_max, *(len(f) for f in fr))
    nc = len(CLASSES)
    tpl = np.zeros((nc, n_max, 3))
    n_t = np.zeros(nc, dtype=np.int64)
    frm = np.zeros((nc, s_max, p_max, 3, 3))
    n_f = np.zeros((nc, s_max), dtype=np.int64)
    cos_seed = np.zeros((nc, s_max))
    for c, (t, fr, cs) in packed.items():
        k = CLASSES.index(c)
        tpl[k, :len(t)] = t
        n_t[k] = len(t)
        for q, f in enumerate(fr):
            frm[k, q, :len(f)] = f
            n_f[k, q] = len(f)
            cos_seed[k, q] = cs[q]
    return tpl, n_t, frm, n_f, cos_seed


TEMPLATES, N_TEMPLATE, FRAMES, N_FRAMES, COS_SEED = _pack()


@numba.njit(cache=True)
def _fit(vs, u, m, t, frames, n_f, cos_seeds, n_types, seed_a, seed_b, rot, best_rot, h):
    """Sum of squared residuals of the fit of template t (m, 3) to the neighbours vs (k, 3); the rotation in
    best_rot.  Seeds: each of the seed_a nearest neighbours with its seed_b partners (among the m nearest)
    whose angle to it is nearest the seed angle, mapped onto every template seed frame; the candidate that
    screens best is refined by two rounds of nearest-neighbour correspondence and Kabsch's rotation."""
    k = vs.shape[0]
    best = np.inf
    fs = np.empty((3, 3))
    for ia in range(seed_a * n_types):
        st = ia // seed_a
        cos_seed = cos_seeds[st]
        ia = ia % seed_a
        last = -1.0
        for _ib in range(seed_b):  # the partner with the next-smallest deviation from the seed angle
            bd = np.inf
            bk = -1
            for kk in range(m):
                if kk == ia:
                    continue
                dv = abs(u[kk, 0] * u[ia, 0] + u[kk, 1] * u[ia, 1] + u[kk, 2] * u[ia, 2] - cos_seed)
                if (dv > last or (dv == last and kk > bk)) and dv < bd:
                    bd = dv
                    bk = kk
            if bk < 0:
                break
            last = bd
            fs[:] = _triad(vs[ia], vs[bk])
            for p in range(n_f[st]):
                ft = frames[st, p]
                for r0 in range(3):
                    for r1 in range(3):
                        rot[r0, r1] = ft[0, r0] * fs[0, r1] + ft[1, r0] * fs[1, r1] + ft[2, r0] * fs[2, r1]
                r = _screen(vs, t, rot, best)
                if r < best:
                    best = r
                    best_rot[:] = rot
    return _polish(vs, t, m, k, h, best_rot, best)


@numba.njit(cache=True, nogil=True)
def _normalise_shell(vec, i, k, m, u, vs):
    """Bead i's first k neighbour vectors as unit vectors ``u`` and scaled to the mean length of the first m
    (its shell) ``vs`` (both (>= k, 3) scratch, filled in place)."""
    mean = 0.0
    for kk in range(k):
        ln = math.sqrt(vec[i, kk, 0] ** 2 + vec[i, kk, 1] ** 2 + vec[i, kk, 2] ** 2)
        for a in range(3):
            u[kk, a] = vec[i, kk, a] / ln
        if kk < m:
            mean += ln
    mean /= m
    for kk in range(k):
        for a in range(3):
            vs[kk, a] = vec[i, kk, a] / mean


@numba.njit(cache=True, nogil=True)
def _polish(vs, t, m, k, h, best_rot, best):
    """Two rounds of nearest-neighbour re-assignment and Kabsch rotation of the template ``t`` (m, 3) onto the
    shell ``vs`` (k, 3), from ``best_rot`` (updated in place; ``h`` a 3x3 scratch); returns the residual."""
    res = best
    for _ in range(2):
        h[:] = 0.0
        res = 0.0
        for j in range(m):
            y0 = best_rot[0, 0] * t[j, 0] + best_rot[1, 0] * t[j, 1] + best_rot[2, 0] * t[j, 2]
            y1 = best_rot[0, 1] * t[j, 0] + best_rot[1, 1] * t[j, 1] + best_rot[2, 1] * t[j, 2]
            y2 = best_rot[0, 2] * t[j, 0] + best_rot[1, 2] * t[j, 1] + best_rot[2, 2] * t[j, 2]
            bd = np.inf
            bk = 0
            for kk in range(k):
                dd = (vs[kk, 0] - y0) ** 2 + (vs[kk, 1] - y1) ** 2 + (vs[kk, 2] - y2) ** 2
                if dd < bd:
                    bd = dd
                    bk = kk
            res += bd
            for a in range(3):
                for b in range(3):
                    h[a, b] += t[j, a] * vs[bk, b]
        best_rot[:] = _rotation(h)[0]
    return res


@numba.njit(cache=True, nogil=True)
def _orient_all(lo, hi, vec, codes, tpl, n_t, frm, n_f, cos_seed, retry, quat, rms):
    kmax = vec.shape[1]
    vs = np.empty((kmax, 3))
    u = np.empty((kmax, 3))
    rot = np.empty((3, 3))
    best_rot = np.empty((3, 3))
    rot2 = np.empty((3, 3))
    h = np.empty((3, 3))
    for i in range(lo, hi):
        c = codes[i]
        m = n_t[c] if c < n_t.shape[0] else 0
        if m == 0:
            quat[i, 0] = np.nan
            rms[i] = np.nan
            continue
        k = min(m + EXTRA, kmax)
        _normalise_shell(vec, i, k, m, u, vs)
        t = tpl[c, :m]
        n_types = 0
        while n_types < n_f.shape[1] and n_f[c, n_types] > 0:
            n_types += 1
        res = _fit(vs[:k], u[:k], m, t, frm[c], n_f[c], cos_seed[c], 1, 1, 2, rot, best_rot, h)
        if math.sqrt(res / m) > retry[c]:
            rot2[:] = best_rot
            res2 = _fit(vs[:k], u[:k], m, t, frm[c], n_f[c], cos_seed[c], n_types, 4, 4, rot, best_rot, h)
            if res2 < res:
                res = res2
            else:
                best_rot[:] = rot2
        _quat(best_rot, quat[i])
        rms[i] = math.sqrt(res / m)


def orientations(vec: np.ndarray, codes: np.ndarray, param: np.ndarray | None = None):
    """(quat (K, 4), rms (K,)): every bead's lattice orientation (unit quaternion of R, R v ~ t, w >= 0) from
    the template of its class ``codes`` (indices into CLASSES), and the RMS residual of the fit per template
    vector (units of the mean neighbour distance).  NaN for "other".  cI16 and cI8 beads are refined on
    their exact environments at their fitted x (``param``, (K,), e.g. ``Classifier.parameter``).
    vec: (K, >= 18, 3) neighbour vectors sorted by distance."""
    codes = np.ascontiguousarray(codes, dtype=np.int64)
    vec = np.ascontiguousarray(vec, dtype=np.float64)
    quat = np.full((len(codes), 4), np.nan)
    rms = np.full(len(codes), np.nan)
    if len(codes):
        _parallel.run(_orient_all, len(codes), vec, codes, TEMPLATES, N_TEMPLATE, FRAMES, N_FRAMES, COS_SEED,
                      RETRY, quat, rms, min_n=2048)
        refine_displaced(vec, codes, param, quat, rms)
    return quat, rms


@numba.njit(cache=True)
def qmul(a, b, out):
    """out = a b (Hamilton product, (w, x, y, z))."""
    w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    out[0], out[1], out[2], out[3] = w, x, y, z


@numba.njit(cache=True)
def best_cos(qa, qb, group, n_group):
    """max over g of |g . (qa qb^*)| (the cosine of half the misorientation angle) and the index of that g."""
    d0 = qa[0] * qb[0] + qa[1] * qb[1] + qa[2] * qb[2] + qa[3] * qb[3]
    d1 = -qa[0] * qb[1] + qa[1] * qb[0] - qa[2] * qb[3] + qa[3] * qb[2]
    d2 = -qa[0] * qb[2] + qa[1] * qb[3] + qa[2] * qb[0] - qa[3] * qb[1]
    d3 = -qa[0] * qb[3] - qa[1] * qb[2] + qa[2] * qb[1] + qa[3] * qb[0]
    best = -1.0
    bg = 0
    for g in range(n_group):
        c = abs(group[g, 0] * d0 + group[g, 1] * d1 + group[g, 2] * d2 + group[g, 3] * d3)
        if c > best:
            best = c
            bg = g
    return min(best, 1.0), bg


def _fcc_to_hex():
    """Rotation M taking the FCC template frame onto the HCP one: [111] -> z, [1-10]/sqrt 2 -> x (then the
    cuboctahedron's (111) hexagon is the HCP template's in-plane hexagon)."""
    z = np.array([1.0, 1.0, 1.0]) / math.sqrt(3.0)
    x = np.array([1.0, -1.0, 0.0]) / math.sqrt(2.0)
    return np.array([x, np.cross(z, x), z])


#: (24, 4): q_M g for every g of the cube's group: an FCC orientation q_f seen as a hexagonal one is q_M g q_f
FCC_AS_HEX = np.array([quat_from_matrix(_fcc_to_hex() @ g) for g in CUBIC])


@numba.njit(cache=True)
def fcc_hcp_cos(q_fcc, q_hcp):
    """cos of half the smallest misorientation between an FCC and an HCP orientation when the FCC's (111)
    planes are taken as close-packed planes (a coherent FCC/HCP interface, a stacking fault: 0 degrees)."""
    best = -1.0
    t = np.empty(4)
    for k in range(FCC_AS_HEX.shape[0]):
        qmul(FCC_AS_HEX[k], q_fcc, t)
        c, _ = best_cos(t, q_hcp, GROUPS[1], 12)
        best = max(best, c)
    return best


def misorientation(qa, qb, group: int = 0) -> float:
    """Misorientation angle in degrees of two orientations (w, x, y, z) of group 0 (cubic) or 1 (hexagonal)."""
    a = np.asarray(qa, float) / np.linalg.norm(qa)
    b = np.asarray(qb, float) / np.linalg.norm(qb)
    c, _ = best_cos(a, b, GROUPS[group], GROUP_SIZE[group])
    return float(np.degrees(2.0 * math.acos(c)))


# ---- cI16 and cI8: the exact site environments as templates -------------------------------------------------
# The BCC (SC) template fits a cI16 (cI8) shell only for small displacements: from x ~ 0.05 on a rotation by about
# 60 degrees about <111> fits some sites better.  So the fit of those beads is refined against the ideal
# environments of the crystal itself at the bead's fitted x: the distinct site environments (8 of cI16's 16c
# sites, 4 of cI8's 8c sites; the others are their translates by the I-centring), in the cubic frame, so the
# fitted rotation is the lattice orientation directly.

#: x grids of the environment templates; a bead uses the nearest to its fitted x
CI16_X = np.round(np.arange(0.015, 0.0951, 0.005), 4)
CI8_X = np.round(np.arange(0.265, 0.3301, 0.005), 4)
#: environment size (neighbours) and seed vectors (the nearest ones of the environment, paired among themselves)
CI16_M, CI16_SEED = 14, 3
CI8_M, CI8_SEED = 9, 6
#: the sample's seed pairs (ranks of the neighbours by distance): noise reorders the nearly equal nearest ones
ENV_SEEDS = np.array([(0, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 3)], dtype=np.int64)


def _environments(builder, xs, m):
    """(len(xs), V, m, 3): the distinct site environments (m nearest vectors, scaled to mean norm 1, nearest
    first) of the ideal crystal at every x, in its cubic frame."""
    out = []
    for x in xs:
        box, pos = builder(1, float(x), 1.0)
        sh = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], float) * box
        envs = []
        frac = pos / box
        for a, p in enumerate(pos):
            # a site and its translate by the I-centring (1/2, 1/2, 1/2) have the same environment: one of them
            mate = np.mod(frac[a] + 0.5, 1.0)
            b = int(np.argmin(np.abs(np.mod(frac - mate + 0.5, 1.0) - 0.5).sum(1)))
            if b < a:
                continue
            v = (pos[:, None, :] + sh[None] - p).reshape(-1, 3)
            d = np.linalg.norm(v, axis=1)
            o = np.argsort(d, kind="stable")[1:m + 1]
            envs.append((None, v[o] / d[o].mean()))
        out.append(np.array([e for _, e in envs]))
    return np.array(out)


def _seed_frames(envs, n_seed):
    """(X, V, P, 3, 3) frames and (X, V, P) cosines of the ordered pairs among each environment's n_seed
    nearest vectors."""
    nx, nv = envs.shape[:2]
    pairs = [(i, j) for i in range(n_seed) for j in range(n_seed) if i != j]
    fr = np.zeros((nx, nv, len(pairs), 3, 3))
    cs = np.zeros((nx, nv, len(pairs)))
    for a in range(nx):
        for b in range(nv):
            for p, (i, j) in enumerate(pairs):
                u, w = envs[a, b, i], envs[a, b, j]
                e1 = u / np.linalg.norm(u)
                e3 = np.cross(u, w)
                if np.linalg.norm(e3) < 0.1 * np.linalg.norm(u) * np.linalg.norm(w):  # (anti)parallel: no frame
                    fr[a, b, p] = np.eye(3)
                    cs[a, b, p] = np.nan
                    continue
                e3 /= np.linalg.norm(e3)
                fr[a, b, p] = [e1, np.cross(e3, e1), e3]
                cs[a, b, p] = u @ w / np.linalg.norm(u) / np.linalg.norm(w)
    return fr, cs


def _displaced_tables():
    from . import reference as R

    e16 = _environments(R.ci16, CI16_X, CI16_M)
    e8 = _environments(R.ci8, CI8_X, CI8_M)
    return (e16, *_seed_frames(e16, CI16_SEED)), (e8, *_seed_frames(e8, CI8_SEED))


@numba.njit(cache=True)
def _fit_env(vs, u, envs, frames, cosines, rot0, rot, best_rot, h):
    """Best fit of the environments envs (V, m, 3) to the neighbours vs: candidates the given rotation rot0 and
    the seed pairs ENV_SEEDS among the 4 nearest mapped onto every environment's seed pairs of a similar
    angle; refined by two rounds of nearest correspondence + Kabsch.  Returns the residual; rotation in best_rot."""
    nv = envs.shape[0]
    m = envs.shape[1]
    best = np.inf
    bv = 0
    for v in range(nv):
        r = _screen(vs, envs[v], rot0, best)
        if r < best:
            best = r
            bv = v
            best_rot[:] = rot0
    fs = np.empty((3, 3))
    for ab in range(ENV_SEEDS.shape[0]):
        a, b = ENV_SEEDS[ab, 0], ENV_SEEDS[ab, 1]
        fs[:] = _triad(vs[a], vs[b])
        c = u[a, 0] * u[b, 0] + u[a, 1] * u[b, 1] + u[a, 2] * u[b, 2]
        for v in range(nv):
            for p in range(frames.shape[1]):
                if not abs(cosines[v, p] - c) <= 0.12:
                    continue
                ft = frames[v, p]
                for r0 in range(3):
                    for r1 in range(3):
                        rot[r0, r1] = ft[0, r0] * fs[0, r1] + ft[1, r0] * fs[1, r1] + ft[2, r0] * fs[2, r1]
                r = _screen(vs, envs[v], rot, best)
                if r < best:
                    best = r
                    bv = v
                    best_rot[:] = rot
    t = envs[bv]
    k = vs.shape[0]
    return _polish(vs, t, m, k, h, best_rot, best)


@numba.njit(cache=True, nogil=True)
def _refine_displaced(lo, hi, rows, vec, xi, envs, frames, cosines, quat, rms):
    m = envs.shape[2]
    kmax = min(m + EXTRA, vec.shape[1])
    vs = np.empty((kmax, 3))
    u = np.empty((kmax, 3))
    rot0 = np.empty((3, 3))
    rot = np.empty((3, 3))
    best_rot = np.empty((3, 3))
    h = np.empty((3, 3))
    for q in range(lo, hi):
        i = rows[q]
        _normalise_shell(vec, i, kmax, m, u, vs)
        w, x, y, z = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        rot0[0, 0], rot0[0, 1], rot0[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        rot0[1, 0], rot0[1, 1], rot0[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        rot0[2, 0], rot0[2, 1], rot0[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        g = xi[q]
        res = _fit_env(vs, u, envs[g], frames[g], cosines[g], rot0, rot, best_rot, h)
        _quat(best_rot, quat[i])
        rms[i] = math.sqrt(res / m)


_DISPLACED = None


def refine_displaced(vec, codes, param, quat, rms):
    """Refit the cI16 and cI8 beads (in place) against the exact environments at their fitted x (``param``;
    0.04 and 0.31 where it is NaN)."""
    global _DISPLACED
    if _DISPLACED is None:
        _DISPLACED = _displaced_tables()
    for name, (envs, frames, cosines), xs, x0 in (("ci16", _DISPLACED[0], CI16_X, 0.04),
                                                 ("ci8", _DISPLACED[1], CI8_X, 0.31)):
        rows = np.nonzero(codes == CLASSES.index(name))[0]
        if not len(rows):
            continue
        x = np.asarray(param, float)[rows] if param is not None else np.full(len(rows), x0)
        x = np.where(np.isfinite(x), x, x0)
        xi = np.abs(x[:, None] - xs[None, :]).argmin(1).astype(np.int64)
        _parallel.run(_refine_displaced, len(rows), rows, vec, xi, envs, frames, cosines, quat, rms, min_n=2048)
