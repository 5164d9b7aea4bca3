"""Distance-weighted Steinhardt bond-orientational order parameters q_l and normalised w_l.

For bead i with neighbour vectors r_ij and weights w_ij (sum W_i = sum_j w_ij):

    q_lm(i) = (1/W_i) sum_j w_ij Y_lm(r_ij / |r_ij|)
    q_l(i)  = sqrt(4 pi / (2l+1) sum_m |q_lm(i)|^2)
    w^_l(i) = sum_{m1+m2+m3=0} (l l l; m1 m2 m3) q_lm1 q_lm2 q_lm3 / (sum_m |q_lm|^2)^(3/2)

(Steinhardt, Nelson & Ronchetti, PRB 28, 784 (1983)); with all weights 1 this is the usual definition.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np


@functools.cache
def _wigner3j_table(l: int):
    """All non-zero (l l l; m1 m2 -m1-m2) as arrays (m1, m2, value), by the Racah formula."""
    f = math.factorial
    rows = []
    for m1 in range(-l, l + 1):
        for m2 in range(-l, l + 1):
            m3 = -m1 - m2
            if abs(m3) > l:
                continue
            j1 = j2 = j3 = l
            pre = f(j1 + j2 - j3) * f(j1 - j2 + j3) * f(-j1 + j2 + j3) / f(j1 + j2 + j3 + 1)
            pre *= f(j1 + m1) * f(j1 - m1) * f(j2 + m2) * f(j2 - m2) * f(j3 + m3) * f(j3 - m3)
            s = 0.0
            for t in range(3 * l + 1):
                a = [t, j3 - j2 + t + m1, j3 - j1 + t - m2, j1 + j2 - j3 - t, j1 - t - m1, j2 - t + m2]
                if min(a) < 0:
                    continue
                s += (-1) ** t / (f(a[0]) * f(a[1]) * f(a[2]) * f(a[3]) * f(a[4]) * f(a[5]))
            val = (-1) ** (j1 - j2 - m3) * math.sqrt(pre) * s
            if abs(val) > 1e-14:
                rows.append((m1 + l, m2 + l, m3 + l, val))
    a = np.array(rows)
    return a[:, 0].astype(int), a[:, 1].astype(int), a[:, 2].astype(int), a[:, 3]


def _ylm_nonneg(unit: np.ndarray, l: int) -> np.ndarray:
    """Y_lm(unit) for m = 0..l (Condon-Shortley phase), shape (l+1, ...), from the Cartesian form

    Y_lm = sqrt((2l+1)/(4 pi) (l-m)!/(l+m)!) Ptilde_l^m(z) (x + i y)^m,  Ptilde_l^m = P_l^m / sin^m(theta),
    with Ptilde_m^m = (-1)^m (2m-1)!!, Ptilde_{m+1}^m = (2m+1) z Ptilde_m^m and
    (l-m) Ptilde_l^m = (2l-1) z Ptilde_{l-1}^m - (l+m-1) Ptilde_{l-2}^m.
    """
    x, y, z = unit[..., 0], unit[..., 1], unit[..., 2]
    xy = x + 1j * y
    out = np.empty((l + 1,) + z.shape, dtype=np.complex128)
    pw = np.ones_like(xy)
    for m in range(l + 1):
        pmm = (-1) ** m * float(np.prod(np.arange(1, 2 * m, 2))) if m else 1.0
        p_prev = np.full_like(z, pmm)
        if l == m:
            p_l = p_prev
        else:
            p_cur = (2 * m + 1) * z * pmm
            for ll in range(m + 2, l + 1):
                p_prev, p_cur = p_cur, ((2 * ll - 1) * z * p_cur - (ll + m - 1) * p_prev) / (ll - m)
            p_l = p_cur
        norm = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - m) / math.factorial(l + m))
        out[m] = norm * p_l * pw
        pw = pw * xy
    return out


@numba.njit(cache=True)
def _qlm_kernel(unit, weights, l, norm, pmm, out):
    """out[w, i, m] = sum_k weights[w, i, k] Y_lm(unit[i, k]) for m = 0..l (same recursion as _ylm_nonneg)."""
    nw, n, k = weights.shape
    p = np.empty(l + 1)
    for i in range(n):
        for kk in range(k):
            wany = False
            for w in range(nw):
                if weights[w, i, kk] != 0.0:
                    wany = True
            if not wany:
                continue
            x = unit[i, kk, 0]
            y = unit[i, kk, 1]
            z = unit[i, kk, 2]
            xy = complex(x, y)
            pw = complex(1.0, 0.0)
            for m in range(l + 1):
                if l == m:
                    pl = pmm[m]
                else:
                    p_prev = pmm[m]
                    p_cur = (2 * m + 1) * z * pmm[m]
                    for ll in range(m + 2, l + 1):
                        nxt = ((2 * ll - 1) * z * p_cur - (ll + m - 1) * p_prev) / (ll - m)
                        p_prev = p_cur
                        p_cur = nxt
                    pl = p_cur
                ylm = norm[m] * pl * pw
                for w in range(nw):
                    out[w, i, m] += weights[w, i, kk] * ylm
                pw = pw * xy
    return p


def qlm(unit: np.ndarray, weights: np.ndarray, l: int) -> np.ndarray:
    """Weighted mean of Y_lm over neighbours: (..., K, 2l+1) complex, m = -l..l.

    unit: (K, k, 3) unit bond vectors; weights: (..., K, k) (extra leading axes allowed, e.g. windows).
    Y_lm as in :func:`_ylm_nonneg` (compiled with numba; the same recursion).
    """
    wts = np.asarray(weights, dtype=np.float64)
    lead = wts.shape[:-2]
    w3 = np.ascontiguousarray(wts.reshape((-1,) + wts.shape[-2:]))
    norm = np.array([math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - m) / math.factorial(l + m))
                     for m in range(l + 1)])
    pmm = np.array([(-1) ** m * float(np.prod(np.arange(1, 2 * m, 2))) if m else 1.0 for m in range(l + 1)])
    qp = np.zeros(w3.shape[:2] + (l + 1,), dtype=np.complex128)
    _qlm_kernel(np.ascontiguousarray(unit, dtype=np.float64), w3, l, norm, pmm, qp)
    wsum = w3.sum(-1)
    wsum = np.where(wsum > 0, wsum, 1.0)
    qp = (qp / wsum[..., None]).reshape(lead + qp.shape[1:])
    sign = (-1.0) ** np.arange(l, 0, -1)
    qn = sign * np.conj(qp[..., :0:-1])  # m = -l..-1: q_{l,-m} = (-1)^m conj(q_lm) (real weights)
    return np.concatenate([qn, qp], axis=-1)


@numba.njit(cache=True)
def _wsum(q, i1, i2, i3, c, out):
    for r in range(q.shape[0]):
        acc = 0.0
        for t in range(c.shape[0]):
            acc += c[t] * (q[r, i1[t]] * q[r, i2[t]] * q[r, i3[t]]).real
        out[r] = acc


def ql_wl(q: np.ndarray, l: int):
    """q_l and normalised w^_l from q_lm (..., 2l+1)."""
    p = (np.abs(q) ** 2).sum(-1)
    ql = np.sqrt(4.0 * np.pi / (2 * l + 1) * p)
    i1, i2, i3, c = _wigner3j_table(l)
    flat = np.ascontiguousarray(q.reshape(-1, q.shape[-1]), dtype=np.complex128)
    w = np.empty(len(flat))
    _wsum(flat, np.asarray(i1, np.int64), np.asarray(i2, np.int64), np.asarray(i3, np.int64),
          np.asarray(c, np.float64), w)
    w = w.reshape(p.shape)
    wl = np.where(p > 1e-30, w / np.maximum(p, 1e-30) ** 1.5, 0.0)
    return ql, wl
