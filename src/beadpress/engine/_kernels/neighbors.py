"""Verlet pair list in scaled coordinates, valid for any cell size (no minimum-image assumption).

A pair entry is (i, j, n): bead j seen through the periodic image shifted by the integer vector n, with
branch vector d = (s_j + n - s_i) * L.  For i == j only n in one half-space is kept (a bead's contact with
its own image at +n is the same contact as the one at -n).  Cells at least three list radii wide on every
axis use a cell list (O(K)); smaller cells use all pairs and every image within reach (O(K^2), only ever
used for cells of a few hundred beads).
"""

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _half_space(n0, n1, n2):
    # lexicographic n > 0: keeps one of each (n, -n) for self-image pairs
    if n0 != 0:
        return n0 > 0
    if n1 != 0:
        return n1 > 0
    return n2 > 0


@njit(cache=True, inline="always")
def _record(fill, pi, pj, ps, c, i, j, n0, n1, n2):
    """Store pair c = (i, j, n) when ``fill`` (the first pass only counts); returns c + 1."""
    if fill:
        pi[c] = i
        pj[c] = j
        ps[c, 0] = n0
        ps[c, 1] = n1
        ps[c, 2] = n2
    return c + 1


@njit(cache=True)
def _brute(s, L, rlist, fill, pi, pj, ps):
    K = s.shape[0]
    r2 = rlist * rlist
    m0 = int(math.ceil(rlist / L[0])) + 1
    m1 = int(math.ceil(rlist / L[1])) + 1
    m2 = int(math.ceil(rlist / L[2])) + 1
    c = 0
    for i in range(K):
        for j in range(i, K):
            b0 = s[j, 0] - s[i, 0]
            b1 = s[j, 1] - s[i, 1]
            b2 = s[j, 2] - s[i, 2]
            for n0 in range(-m0, m0 + 1):
                d0 = (b0 + n0) * L[0]
                if abs(d0) >= rlist:
                    continue
                for n1 in range(-m1, m1 + 1):
                    d1 = (b1 + n1) * L[1]
                    if abs(d1) >= rlist:
                        continue
                    for n2 in range(-m2, m2 + 1):
                        d2 = (b2 + n2) * L[2]
                        if d0 * d0 + d1 * d1 + d2 * d2 >= r2:
                            continue
                        if i == j and not _half_space(n0, n1, n2):
                            continue
                        c = _record(fill, pi, pj, ps, c, i, j, n0, n1, n2)
    return c


@njit(cache=True, inline="always")
def _wrap_bin(c, n):
    """(bin index wrapped into [0, n), image shift -1, 0 or 1) of a neighbouring bin index c in [-1, n]."""
    if c < 0:
        return c + n, -1
    if c >= n:
        return c - n, 1
    return c, 0


@njit(cache=True)
def _binned(s, L, rlist, nb, fill, pi, pj, ps, start, order):
    K = s.shape[0]
    r2 = rlist * rlist
    c = 0
    for i in range(K):
        bi0 = min(int(s[i, 0] * nb[0]), nb[0] - 1)
        bi1 = min(int(s[i, 1] * nb[1]), nb[1] - 1)
        bi2 = min(int(s[i, 2] * nb[2]), nb[2] - 1)
        for o0 in range(-1, 2):
            c0, n0 = _wrap_bin(bi0 + o0, nb[0])
            for o1 in range(-1, 2):
                c1, n1 = _wrap_bin(bi1 + o1, nb[1])
                for o2 in range(-1, 2):
                    c2, n2 = _wrap_bin(bi2 + o2, nb[2])
                    b = (c0 * nb[1] + c1) * nb[2] + c2
                    for q in range(start[b], start[b + 1]):
                        j = order[q]
                        if j <= i:
                            continue
                        d0 = (s[j, 0] + n0 - s[i, 0]) * L[0]
                        d1 = (s[j, 1] + n1 - s[i, 1]) * L[1]
                        d2 = (s[j, 2] + n2 - s[i, 2]) * L[2]
                        if d0 * d0 + d1 * d1 + d2 * d2 < r2:
                            c = _record(fill, pi, pj, ps, c, i, j, n0, n1, n2)
    return c


@njit(cache=True)
def build_pairs(s, L, rlist):
    """All (i, j, n) with |(s_j + n - s_i) * L| < rlist.  ``s`` (K, 3) must lie in [0, 1).

    Returns ``(pi uint32 (P,), pj uint32 (P,), shift int8 (P, 3))``, sorted by i (unsigned: no negative-index
    wraparound code in the hot loops).
    """
    K = s.shape[0]
    nb = np.empty(3, np.int64)
    for a in range(3):
        nb[a] = int(L[a] / rlist)
    pi0 = np.empty(0, np.uint32)
    ps0 = np.empty((0, 3), np.int8)
    if nb.min() < 3:
        n = _brute(s, L, rlist, False, pi0, pi0, ps0)
        pi = np.empty(n, np.uint32)
        pj = np.empty(n, np.uint32)
        ps = np.empty((n, 3), np.int8)
        _brute(s, L, rlist, True, pi, pj, ps)
        return pi, pj, ps
    nbin = nb[0] * nb[1] * nb[2]
    binof = np.empty(K, np.int64)
    count = np.zeros(nbin + 1, np.int64)
    for i in range(K):
        b0 = min(int(s[i, 0] * nb[0]), nb[0] - 1)
        b1 = min(int(s[i, 1] * nb[1]), nb[1] - 1)
        b2 = min(int(s[i, 2] * nb[2]), nb[2] - 1)
        b = (b0 * nb[1] + b1) * nb[2] + b2
        binof[i] = b
        count[b + 1] += 1
    start = np.cumsum(count)
    fillp = start[:-1].copy()
    order = np.empty(K, np.int64)
    for i in range(K):
        b = binof[i]
        order[fillp[b]] = i
        fillp[b] += 1
    n = _binned(s, L, rlist, nb, False, pi0, pi0, ps0, start, order)
    pi = np.empty(n, np.uint32)
    pj = np.empty(n, np.uint32)
    ps = np.empty((n, 3), np.int8)
    _binned(s, L, rlist, nb, True, pi, pj, ps, start, order)
    return pi, pj, ps


@njit(cache=True)
def spatial_order(s, nb):
    """Permutation of beads sorted by bin of an nb^3 grid (cache locality after a sort), shape (K,)."""
    K = s.shape[0]
    key = np.empty(K, np.int64)
    for i in range(K):
        b0 = min(int(s[i, 0] * nb), nb - 1)
        b1 = min(int(s[i, 1] * nb), nb - 1)
        b2 = min(int(s[i, 2] * nb), nb - 1)
        key[i] = (b0 * nb + b1) * nb + b2
    return np.argsort(key, kind="mergesort")


@njit(cache=True)
def pair_runs(pi, pj, K, minlen, maxlen):
    """Split a pair list (i, j) with j > i into constant-offset runs and the rest.

    A run (i0, j0, n) stands for the n pairs (i0 + t, j0 + t), t = 0 .. n-1: beads numbered along a crystal
    pair with the same index offset j - i over long stretches, so a run's gather and scatter touch contiguous
    memory (vectorised loads and stores in the force pass, no conflicts within a run).  Maximal runs of at
    least ``minlen`` pairs are taken, each cut into near-equal pieces of at most ``maxlen``.

    Returns ``(runs uint32 (M, 3) rows (i0, j0, n), rest int64 (P - sum n,))``: the indices into the list of
    the pairs in no run, in list order (so the rest keeps the list's sort by i).  Runs are ordered by i0, then
    j0: a deterministic function of the set of pairs.
    """
    P = pi.shape[0]
    # two stable counting sorts (by i, then by the offset D = j - i): i ascends within each offset
    cnt = np.zeros(K + 1, np.int64)
    for p in range(P):
        cnt[np.int64(pi[p]) + 1] += 1
    for q in range(K):
        cnt[q + 1] += cnt[q]
    by_i = np.empty(P, np.int64)
    for p in range(P):
        q = np.int64(pi[p])
        by_i[cnt[q]] = p
        cnt[q] += 1
    cnt[:] = 0
    for p in range(P):
        cnt[np.int64(pj[p]) - np.int64(pi[p]) + 1] += 1
    for q in range(K):
        cnt[q + 1] += cnt[q]
    order = np.empty(P, np.int64)
    for x in range(P):
        p = by_i[x]
        q = np.int64(pj[p]) - np.int64(pi[p])
        order[cnt[q]] = p
        cnt[q] += 1
    inrun = np.zeros(P, np.bool_)
    runs = np.empty((P // max(minlen, 1) + 1, 3), np.uint32)
    M = 0
    a = 0
    while a < P:
        p = order[a]
        D = np.int64(pj[p]) - np.int64(pi[p])
        b = a + 1
        while b < P:
            q = order[b]
            if np.int64(pj[q]) - np.int64(pi[q]) != D or np.int64(pi[q]) != np.int64(pi[order[b - 1]]) + 1:
                break
            b += 1
        n = b - a
        if n >= minlen:
            pieces = (n + maxlen - 1) // maxlen
            off = 0
            for c in range(pieces):
                m = (n * (c + 1)) // pieces - (n * c) // pieces
                runs[M, 0] = pi[order[a + off]]
                runs[M, 1] = pj[order[a + off]]
                runs[M, 2] = m
                M += 1
                off += m
            for x in range(a, b):
                inrun[order[x]] = True
        a = b
    runs = runs[:M]
    # runs in the order of their first bead (not by offset): the pass then works through the beads once, in a
    # window of a few hundred that stays in cache, instead of sweeping all of s and f once per offset
    key = np.empty(M, np.int64)
    for r in range(M):
        key[r] = np.int64(runs[r, 0]) * K + np.int64(runs[r, 1])
    runs = runs[np.argsort(key)]
    nrest = 0
    for p in range(P):
        if not inrun[p]:
            nrest += 1
    rest = np.empty(nrest, np.int64)
    c = 0
    for p in range(P):
        if not inrun[p]:
            rest[c] = p
            c += 1
    return runs, rest
