"""Per-bead rotation- and scale-invariant descriptors used by the classifier.

For bead i with its K_NN = 20 nearest neighbours at distances r_ij (sorted) the local length scale is

    d_i = mean of the 6 smallest r_ij

and every neighbour gets, for each window rho in WINDOWS, a Fermi weight

    w_ij(rho) = 1 / (1 + exp((r_ij / d_i - rho) / DELTA)),   DELTA = 0.03,

set to 0 where below W_MIN = 1e-3.

Window 1 (rho = 1.09) holds the first shell (SC 6, BCC 8, SH 8, FCC/HCP 12); window 2 (rho = 1.30) adds
the second BCC shell (BCC 8+6 = 14, cI16 3+2+6+3 = 14).  For each window the descriptors are

    n      = sum_j w_ij                      (smooth coordination number)
    q4, q6, w^4, w^6                          (weighted Steinhardt parameters, see _steinhardt)
    m      = |sum_j w_ij r_ij| / (W_i d_i)   (off-centre mean neighbour vector; 0 in every
                                              centrosymmetric lattice and in HCP, > 0 in cI16)
    csp    = sum_j w_ij min_k |r_ij + r_ik|^2 / (W_i d_i^2)   (weighted centro-symmetry parameter;
                                              k runs over all 20 listed neighbours, k != j; 0 in
                                              every Bravais lattice, > 0 in HCP and cI16)

giving 14 numbers per bead, plus two measures of how coherent the bead's orientation is with its neighbours'
(ten Wolde, Ruiz-Montero & Frenkel, J. Chem. Phys. 104, 9932 (1996), "solid bonds"):

    c_l    = sum_j w_ij Re(qhat_l(i) . conj(qhat_l(j))) / W_i,   l = 4, 6, window 1,

with qhat_l(i) the normalised (2l+1)-vector q_lm(i).  c_l = 1 in every Bravais lattice and in HCP, stays high
in a noisy crystal (neighbours share the orientation) and is low in a glass or liquid, where the local
environments are as distorted as in a strongly noisy crystal but not aligned.  16 numbers per bead.
Everything is invariant to rotation and to uniform scaling (compression).
"""

from __future__ import annotations

import numba
import numpy as np

from ._box import knn
from ._steinhardt import ql_wl, qlm

K_NN = 20
WINDOWS = (1.09, 1.30)
DELTA = 0.03
W_MIN = 1e-3
NAMES = tuple(f"{n}@{rho}" for rho in WINDOWS for n in ("n", "q4", "q6", "w4", "w6", "m", "csp")) + (
    f"c4@{WINDOWS[0]}", f"c6@{WINDOWS[0]}")
_CHUNK = 32768


def neighbour_data(box, positions, k: int = K_NN):
    dist, idx, vec = knn(box, positions, k)
    d_loc = dist[:, :6].mean(axis=1)
    d_loc = np.where(d_loc > 0, d_loc, 1.0)
    rel = dist / d_loc[:, None]
    wts = np.stack([1.0 / (1.0 + np.exp(np.clip((rel - rho) / DELTA, -60, 60))) for rho in WINDOWS])
    wts[wts < W_MIN] = 0.0  # neighbours beyond the 20 listed would only carry weights below W_MIN
    return dist, idx, vec, d_loc, wts


@numba.njit(cache=True)
def _m_csp(vec, wts, d_loc, m_out, csp_out):
    """m = |sum_j w_ij r_ij| / (W_i d_i) and csp = sum_j w_ij min_{k != j} |r_ij + r_ik|^2 / (W_i d_i^2)."""
    nw = wts.shape[0]
    n, k, _ = vec.shape
    best = np.empty(k)
    for i in range(n):
        for j in range(k):
            b = 1e300
            for kk in range(k):
                if kk == j:
                    continue
                dx = vec[i, j, 0] + vec[i, kk, 0]
                dy = vec[i, j, 1] + vec[i, kk, 1]
                dz = vec[i, j, 2] + vec[i, kk, 2]
                d = dx * dx + dy * dy + dz * dz
                b = min(b, d)
            best[j] = b / d_loc[i] ** 2
        for w in range(nw):
            sx = 0.0
            sy = 0.0
            sz = 0.0
            ws = 0.0
            cs = 0.0
            for j in range(k):
                wt = wts[w, i, j]
                sx += wt * vec[i, j, 0]
                sy += wt * vec[i, j, 1]
                sz += wt * vec[i, j, 2]
                ws += wt
                cs += wt * best[j]
            ws = max(ws, 1e-12)
            m_out[w, i] = np.sqrt(sx * sx + sy * sy + sz * sz) / ws / d_loc[i]
            csp_out[w, i] = cs / ws


def features_from(dist, vec, d_loc, wts) -> np.ndarray:
    """Descriptor matrix (K, 12) from neighbour data (see module docstring)."""
    safe = np.where(dist > 0, dist, 1.0)
    unit = vec / safe[..., None]
    unit[dist <= 0] = (0.0, 0.0, 1.0)
    cols = {}
    qs = {}
    for l in (4, 6):
        q = qlm(unit, wts, l)  # (n_windows, K, 2l+1)
        qs[l] = q
        cols[f"q{l}"], cols[f"w{l}"] = ql_wl(q, l)
    n = wts.sum(-1)  # (n_windows, K)
    m = np.empty_like(n)
    csp = np.empty_like(n)
    _m_csp(np.ascontiguousarray(vec, dtype=np.float64), np.ascontiguousarray(wts, dtype=np.float64),
           np.ascontiguousarray(d_loc, dtype=np.float64), m, csp)
    out = []
    for w in range(len(WINDOWS)):
        out += [n[w] / 12.0, cols["q4"][w], cols["q6"][w], cols["w4"][w], cols["w6"][w], m[w], csp[w]]
    return np.stack(out, axis=1), qs


def smooth(f: np.ndarray, idx: np.ndarray, wts: np.ndarray) -> np.ndarray:
    """Neighbour-averaged descriptors (K, F): f_bar_i = (f_i + sum_j w_ij f_j) / (1 + sum_j w_ij),

    with the window-2 weights w_ij (the 14-neighbour shell of BCC), in the spirit of Lechner & Dellago,
    J. Chem. Phys. 129, 114707 (2008).  It halves the noise of every descriptor.
    """
    out = np.empty_like(f, dtype=np.float64)
    _smooth(np.ascontiguousarray(f, dtype=np.float64), np.ascontiguousarray(idx, dtype=np.int64),
            np.ascontiguousarray(wts[-1], dtype=np.float64), out)
    return out


@numba.njit(cache=True)
def neighbour_sum(q, idx, w, out):
    """out_i = q_i + sum_k w_ik q_(idx_ik) for q (K, M) (float or complex), neighbours idx (K, k), weights w
    (K, k); zero weights are skipped."""
    for i in range(idx.shape[0]):
        for m in range(q.shape[1]):
            out[i, m] = q[i, m]
        for kk in range(idx.shape[1]):
            wt = w[i, kk]
            if wt == 0.0:
                continue
            j = idx[i, kk]
            for m in range(q.shape[1]):
                out[i, m] += wt * q[j, m]


@numba.njit(cache=True)
def _smooth(f, idx, w, out):
    """The weighted neighbourhood mean (f_i + sum_k w_ik f_j) / (1 + sum_k w_ik)."""
    neighbour_sum(f, idx, w, out)
    for i in range(f.shape[0]):
        ws = 1.0
        for k in range(idx.shape[1]):
            if w[i, k] != 0.0:
                ws += w[i, k]
        for c in range(f.shape[1]):
            out[i, c] /= ws


@numba.njit(cache=True)
def _coherence(qh, idx, w, out):
    for i in range(idx.shape[0]):
        acc = 0.0
        ws = 0.0
        for k in range(idx.shape[1]):
            if w[i, k] == 0.0:
                continue
            j = idx[i, k]
            d = 0.0
            for m in range(qh.shape[1]):
                d += (qh[i, m] * np.conj(qh[j, m])).real
            acc += w[i, k] * d
            ws += w[i, k]
        out[i] = acc / max(ws, 1e-12)


def coherence(q: np.ndarray, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
    """c_i = sum_j w_ij Re(qhat_i . conj(qhat_j)) / sum_j w_ij for q (K, 2l+1) complex, idx/w (K, k)."""
    qh = np.ascontiguousarray(q / np.maximum(np.linalg.norm(q, axis=1), 1e-300)[:, None])
    out = np.empty(len(q))
    _coherence(qh, np.ascontiguousarray(idx, dtype=np.int64), np.ascontiguousarray(w, dtype=np.float64), out)
    return out


def all_features(box, positions):
    """Every descriptor of every bead: returns (raw (K, F), smoothed (K, F), neighbour data, q4 window 1 (K, 9)).

    neighbour data = (dist, idx, vec, d_loc, wts) of :func:`neighbour_data`.  Memory is bounded by working
    in chunks of 32768 beads for the per-bead part.
    """
    nd = neighbour_data(box, positions)
    dist, idx, vec, d_loc, wts = nd
    k = len(dist)
    raw = np.empty((k, len(NAMES)))
    q4 = np.empty((k, 9), dtype=np.complex128)
    q6 = np.empty((k, 13), dtype=np.complex128)
    nbase = len(NAMES) - 2
    for a in range(0, k, _CHUNK):
        sl = slice(a, a + _CHUNK)
        raw[sl, :nbase], qs = features_from(dist[sl], vec[sl], d_loc[sl], wts[:, sl])
        q4[sl] = qs[4][0]
        q6[sl] = qs[6][0]
    raw[:, nbase] = coherence(q4, idx, wts[0])
    raw[:, nbase + 1] = coherence(q6, idx, wts[0])
    return raw, smooth(raw, idx, wts), nd, q4


def features(box, positions):
    """(raw (K, F), smoothed (K, F)) descriptors of every bead."""
    raw, smo, _, _ = all_features(box, positions)
    return raw, smo
