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

import functools
import math

import numba
import numpy as np

from . import _parallel
from ._box import knn
from ._numeric import cabs, fma, pairwise_sum
from ._steinhardt import _wigner3j_table, ql_wl, qlm

K_NN = 20
WINDOWS = (1.09, 1.30)
DELTA = 0.03
W_MIN = 1e-3
NAMES = tuple(f"{n}@{rho}" for rho in WINDOWS for n in ("n", "q4", "q6", "w4", "w6", "m", "csp")) + (
    f"c4@{WINDOWS[0]}", f"c6@{WINDOWS[0]}")


def neighbour_data(box, positions, k: int = K_NN):
    dist, idx, vec = knn(box, positions, k)
    d_loc = dist[:, :6].mean(axis=1)
    d_loc = np.where(d_loc > 0, d_loc, 1.0)
    rel = dist / d_loc[:, None]
    wts = np.stack([1.0 / (1.0 + np.exp(np.clip((rel - rho) / DELTA, -60, 60))) for rho in WINDOWS])
    wts[wts < W_MIN] = 0.0  # neighbours beyond the 20 listed would only carry weights below W_MIN
    return dist, idx, vec, d_loc, wts


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ylm_add46(x, y, z, norm4, norm6, pmm, wts_k, qp):
    """qp[li, w, m] += wts_k[w] Y_lm(x, y, z), m = 0..l, for l = 4 (li 0) and l = 6 (li 1), by the recursion of
    _steinhardt._qlm_kernel; for both l at once: (x + i y)^m and the recursion in l are shared (the l = 4 values are
    the same steps of the same recursion, so the same bits)."""
    nw = wts_k.shape[0]
    xy = complex(x, y)
    pw = complex(1.0, 0.0)
    for m in range(7):
        p4 = 0.0
        if m == 6:
            p6 = pmm[6]
        else:
            p_prev = pmm[m]
            p_cur = (2 * m + 1) * z * pmm[m]
            if m == 4:
                p4 = pmm[4]
            elif m == 3:
                p4 = p_cur
            for ll in range(m + 2, 7):
                nxt = ((2 * ll - 1) * z * p_cur - (ll + m - 1) * p_prev) / (ll - m)
                p_prev = p_cur
                p_cur = nxt
                if ll == 4:
                    p4 = p_cur
            p6 = p_cur
        if m <= 4:
            r = norm4[m] * p4
            yr = r * pw.real
            yi = r * pw.imag
            for w in range(nw):
                qp[0, w, m] += complex(wts_k[w] * yr, wts_k[w] * yi)
        r = norm6[m] * p6
        yr = r * pw.real
        yi = r * pw.imag
        for w in range(nw):
            qp[1, w, m] += complex(wts_k[w] * yr, wts_k[w] * yi)
        pw = pw * xy


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ql_wl_one(qp, li, w, wsum, l, i1, i2, i3, c, qf, sq):
    """From the accumulated qp[li, w] (m = 0..l) and the weight sum: the full q_lm (m = -l..l) into qf[li], and
    (q_l, w^_l) as _steinhardt.ql_wl."""
    qfull = qf[li]
    ws = wsum if wsum > 0 else 1.0
    scl = 1.0 / ws  # numpy's complex / real: times the reciprocal
    for m in range(l + 1):
        qfull[l + m] = complex(qp[li, w, m].real * scl, qp[li, w, m].imag * scl)
    for m in range(1, l + 1):
        sgn = -1.0 if m % 2 else 1.0
        qfull[l - m] = complex(sgn * qfull[l + m].real, -(sgn * qfull[l + m].imag))
    for m in range(2 * l + 1):
        a = cabs(qfull[m])
        sq[m] = a * a
    p = pairwise_sum(sq, 2 * l + 1)
    ql = np.sqrt(4.0 * np.pi / (2 * l + 1) * p)
    acc = 0.0
    for t in range(c.shape[0]):
        a12 = qfull[i1[t]] * qfull[i2[t]]
        b3 = qfull[i3[t]]
        acc += c[t] * (a12.real * b3.real - a12.imag * b3.imag)
    wl = acc / max(p, 1e-30) ** 1.5 if p > 1e-30 else 0.0
    return ql, wl


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _bead_features(lo, hi, dist, vec, rhos, delta, w_min, norm4, norm6, pmm6, a4, b4, e4, c4, a6, b6, e6,
                   c6, d_loc, wts, raw, q4_out, q6_out):
    """Everything per bead for beads lo..hi-1: d_i, the window weights, and the 14 descriptors n/12, q4, q6, w4,
    w6, m, csp per window (raw[:, 7 w + ...]); the full q_4m and q_6m of window 1.  The same arithmetic as
    the numpy steps it replaces (neighbour_data, features_from), bead by bead."""
    nw = rhos.shape[0]
    k = dist.shape[1]
    e_cut = np.log(1.0 / w_min - 1.0) + 0.5  # beyond: 1 / (1 + exp(e)) < w_min with room to spare
    unit = np.empty((k, 3))
    wk = np.empty(nw)
    wrow = np.empty(k)
    qp = np.empty((2, nw, 7), dtype=np.complex128)  # [l = 4, 6][window][m = 0..l]
    qf = np.empty((2, 13), dtype=np.complex128)  # [l = 4, 6][m = -l..l]
    sq = np.empty(13)
    best = np.empty(k)
    for i in range(lo, hi):
        s6 = 0.0
        for j in range(6):
            s6 += dist[i, j]
        dl = s6 / 6.0
        if not dl > 0:
            dl = 1.0
        d_loc[i] = dl
        for w in range(nw):
            for j in range(k):
                e = (dist[i, j] / dl - rhos[w]) / delta
                if e > e_cut:  # the weight would be below w_min anyway: no exp needed
                    wts[w, i, j] = 0.0
                    continue
                e = min(max(e, -60.0), 60.0)
                v = 1.0 / (1.0 + np.exp(e))
                wts[w, i, j] = v if v >= w_min else 0.0
        for j in range(k):
            if dist[i, j] > 0:
                unit[j, 0] = vec[i, j, 0] / dist[i, j]
                unit[j, 1] = vec[i, j, 1] / dist[i, j]
                unit[j, 2] = vec[i, j, 2] / dist[i, j]
            else:
                unit[j, 0] = 0.0
                unit[j, 1] = 0.0
                unit[j, 2] = 1.0
        for w in range(nw):
            for m in range(7):
                qp[0, w, m] = 0.0
                qp[1, w, m] = 0.0
        for j in range(k):
            wany = False
            for w in range(nw):
                wk[w] = wts[w, i, j]
                if wk[w] != 0.0:
                    wany = True
            if not wany:
                continue
            _ylm_add46(unit[j, 0], unit[j, 1], unit[j, 2], norm4, norm6, pmm6, wk, qp)
        # centro-symmetry: best[j] = min_{kk != j} |r_ij + r_ik|^2 / d_i^2 (as _m_csp)
        for j in range(k):
            best[j] = 1e300
        for j in range(k):  # each pair once (|r_j + r_k|^2 is symmetric, bit for bit)
            for kk in range(j + 1, k):
                dx = vec[i, j, 0] + vec[i, kk, 0]
                dy = vec[i, j, 1] + vec[i, kk, 1]
                dz = vec[i, j, 2] + vec[i, kk, 2]
                b = dx * dx + dy * dy + dz * dz
                best[j] = min(best[j], b)
                best[kk] = min(best[kk], b)
        for j in range(k):
            best[j] = best[j] / dl ** 2
        for w in range(nw):
            for j in range(k):
                wrow[j] = wts[w, i, j]
            wsum = pairwise_sum(wrow, k)
            q4 = w4 = q6 = w6 = 0.0
            for li in range(2):  # one call site: compiled (and inlined) once
                if li == 0:
                    l, ta, tb, te, tc = 4, a4, b4, e4, c4
                else:
                    l, ta, tb, te, tc = 6, a6, b6, e6, c6
                ql, wl = _ql_wl_one(qp, li, w, wsum, l, ta, tb, te, tc, qf, sq)
                if li == 0:
                    q4, w4 = ql, wl
                else:
                    q6, w6 = ql, wl
            if w == 0:
                for m in range(13):
                    if m < 9:
                        q4_out[i, m] = qf[0, m]
                    q6_out[i, m] = qf[1, m]
            sx = 0.0
            sy = 0.0
            sz = 0.0
            ws = 0.0
            cs = 0.0
            for j in range(k):
                wt = wrow[j]
                sx += wt * vec[i, j, 0]
                sy += wt * vec[i, j, 1]
                sz += wt * vec[i, j, 2]
                ws += wt
                cs += wt * best[j]
            ws = max(ws, 1e-12)
            c0 = 7 * w
            raw[i, c0] = wsum / 12.0
            raw[i, c0 + 1] = q4
            raw[i, c0 + 2] = q6
            raw[i, c0 + 3] = w4
            raw[i, c0 + 4] = w6
            raw[i, c0 + 5] = np.sqrt(sx * sx + sy * sy + sz * sz) / ws / dl
            raw[i, c0 + 6] = cs / ws


@functools.cache
def _ylm_tables(l: int):
    norm = np.array([math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - m) / math.factorial(l + m))
                     for m in range(l + 1)])
    pmm = np.array([(-1) ** m * float(np.prod(np.arange(1, 2 * m, 2))) if m else 1.0 for m in range(l + 1)])
    i1, i2, i3, c = _wigner3j_table(l)
    # (l l l; m1 m2 m3) and q_m1 q_m2 q_m3 are symmetric in (m1, m2, m3) (l even), and the real part of the term
    # is the same for (-m1, -m2, -m3) (q_l,-m = (-1)^m conj(q_lm), the symbol is even): one term per class, its
    # coefficient the sum over the class in the table
    red = {}
    for a, b, e, v in zip(i1, i2, i3, c):
        t = tuple(sorted((int(a), int(b), int(e))))
        key = min(t, tuple(sorted(2 * l - x for x in t)))
        red[key] = red.get(key, 0.0) + float(v)
    keys = sorted(red)
    i1 = np.array([t[0] for t in keys])
    i2 = np.array([t[1] for t in keys])
    i3 = np.array([t[2] for t in keys])
    c = np.array([red[t] for t in keys])
    return tuple(np.ascontiguousarray(a) for a in (norm, pmm, i1.astype(np.int64), i2.astype(np.int64),
                                                   i3.astype(np.int64), c.astype(np.float64)))


def bead_features(dist, vec):
    """(d_loc (K,), wts (2, K, k), raw (K, 16) with the 14 per-window columns filled, q4 (K, 9), q6 (K, 13)) in
    one compiled pass over the beads (split over threads)."""
    dist = np.ascontiguousarray(dist, dtype=np.float64)
    vec = np.ascontiguousarray(vec, dtype=np.float64)
    n, k = dist.shape
    d_loc = np.empty(n)
    wts = np.empty((len(WINDOWS), n, k))
    raw = np.empty((n, len(NAMES)))
    q4 = np.empty((n, 9), dtype=np.complex128)
    q6 = np.empty((n, 13), dtype=np.complex128)
    n4, p4, *t4 = _ylm_tables(4)
    n6, p6, *t6 = _ylm_tables(6)
    _parallel.run(_bead_features, n, dist, vec, np.array(WINDOWS, dtype=np.float64), DELTA, W_MIN,
                  n4, n6, p6, *t4, *t6, d_loc, wts, raw, q4, q6)
    return d_loc, wts, raw, q4, q6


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
    _parallel.run(_smooth_rows, len(f), np.ascontiguousarray(f, dtype=np.float64),
                  np.ascontiguousarray(idx, dtype=np.int64), np.ascontiguousarray(wts[-1], dtype=np.float64), out)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def neighbour_sum_rows(lo, hi, q, idx, w, out):
    """out_i = q_i + sum_k w_ik q_(idx_ik) for rows lo..hi-1 of q (K, M) (float or complex), neighbours idx
    (K, k), weights w (K, k); zero weights are skipped."""
    for i in range(lo, hi):
        for m in range(q.shape[1]):
            out[i, m] = q[i, m]
        for kk in range(idx.shape[1]):
            wt = w[i, kk]
            if wt == 0.0:
                continue
            j = idx[i, kk]
            for m in range(q.shape[1]):
                out[i, m] += wt * q[j, m]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _smooth_rows(lo, hi, f, idx, w, out):
    """The weighted neighbourhood mean (f_i + sum_k w_ik f_j) / (1 + sum_k w_ik), rows lo..hi-1."""
    neighbour_sum_rows(lo, hi, f, idx, w, out)
    for i in range(lo, hi):
        ws = 1.0
        for k in range(idx.shape[1]):
            if w[i, k] != 0.0:
                ws += w[i, k]
        for c in range(f.shape[1]):
            out[i, c] /= ws


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _coherence_rows(lo, hi, qh, idx, w, out):
    for i in range(lo, hi):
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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _normalise_rows(lo, hi, q, out):
    """out_i = q_i / max(|q_i|, 1e-300) for rows lo..hi-1 of complex q (K, M), with numpy's bits (as
    ``q / np.maximum(np.linalg.norm(q, axis=1), 1e-300)[:, None]``: |z|^2 = fma(re, re, im^2), pairwise sum,
    and division by a real as a product with its reciprocal)."""
    sq = np.empty(q.shape[1])
    for i in range(lo, hi):
        for m in range(q.shape[1]):
            sq[m] = fma(q[i, m].real, q[i, m].real, q[i, m].imag * q[i, m].imag)
        scl = 1.0 / max(np.sqrt(pairwise_sum(sq, q.shape[1])), 1e-300)
        for m in range(q.shape[1]):
            out[i, m] = complex(q[i, m].real * scl, q[i, m].imag * scl)


def coherence(q: np.ndarray, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
    """c_i = sum_j w_ij Re(qhat_i . conj(qhat_j)) / sum_j w_ij for q (K, 2l+1) complex, idx/w (K, k)."""
    q = np.ascontiguousarray(q, dtype=np.complex128)
    qh = np.empty_like(q)
    _parallel.run(_normalise_rows, len(q), q, qh)
    out = np.empty(len(q))
    _parallel.run(_coherence_rows, len(q), qh, np.ascontiguousarray(idx, dtype=np.int64),
                  np.ascontiguousarray(w, dtype=np.float64), out)
    return out


def all_features(box, positions):
    """Every descriptor of every bead: returns (raw (K, F), smoothed (K, F), neighbour data, q4 window 1 (K, 9)).

    neighbour data = (dist, idx, vec, d_loc, wts) as from :func:`neighbour_data`; the per-bead descriptors come
    from one compiled pass (:func:`bead_features`, the same numbers as :func:`features_from`).
    """
    dist, idx, vec = knn(box, positions, K_NN)
    d_loc, wts, raw, q4, q6 = bead_features(dist, vec)
    nbase = len(NAMES) - 2
    raw[:, nbase] = coherence(q4, idx, wts[0])
    raw[:, nbase + 1] = coherence(q6, idx, wts[0])
    return raw, smooth(raw, idx, wts), (dist, idx, vec, d_loc, wts), q4


def features(box, positions):
    """(raw (K, F), smoothed (K, F)) descriptors of every bead."""
    raw, smo, _, _ = all_features(box, positions)
    return raw, smo
