"""Verlet pair list in scaled coordinates, valid for any cell size (no minimum-image assumption).

A pair entry is (i, j, n): bead j seen through the periodic image shifted by the integer vector n, with
branch vector d = (s_j + n - s_i) * L.  For i == j only n in one half-space is kept (a bead's contact with
its own image at +n is the same contact as the one at -n).  Cells at least three list radii wide on every
axis use a cell list (O(K)); smaller cells use all pairs and every image within reach (O(K^2), only ever
used for cells of a few hundred beads).
"""

import math

import numba
import numpy as np
from numba import njit, prange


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


@njit(cache=True, inline="always")
def _scan_range(ss, order, L, r2, q0, q1, i, si0, si1, si2, n0, n1, n2, pi, pj, ps, base, cap, c):
    """The candidates q0 .. q1-1 (bin order) of bead i seen through image shift n: see _scan."""
    for q in range(q0, q1):
        j = order[q]
        if j <= i:
            continue
        d0 = (ss[q, 0] + n0 - si0) * L[0]
        d1 = (ss[q, 1] + n1 - si1) * L[1]
        d2 = (ss[q, 2] + n2 - si2) * L[2]
        if d0 * d0 + d1 * d1 + d2 * d2 < r2:
            if c < cap:
                pi[base + c] = i
                pj[base + c] = j
                ps[base + c, 0] = n0
                ps[base + c, 1] = n1
                ps[base + c, 2] = n2
            c += 1
    return c


@njit(cache=True)
def _scan(s, ss, order, L, rlist, nb, start, lo, hi, pi, pj, ps, base, cap):
    """The pairs (i, j > i, n) of beads i = lo .. hi-1 in the list's order (i, then neighbouring bin
    (o0, o1, o2), then bead in bin), stored from pi[base], pj[base], ps[base] on while there is room (the
    first ``cap``).  Returns how many there are: more than ``cap`` when they did not fit (the caller then
    scans again with room for all).

    ``ss`` (K, 3) are the positions in bin order (ss[q] = s[order[q]]), so that a bin's candidates are read
    from contiguous memory; the branch vector is the same expression of the same numbers as from s.  Away
    from the cell's faces on axis 2 the bins o2 = -1, 0, 1 are consecutive: one range of candidates (the
    same ones in the same order; a third of the short loops)."""
    r2 = rlist * rlist
    c = 0
    for i in range(lo, hi):
        si0 = s[i, 0]
        si1 = s[i, 1]
        si2 = s[i, 2]
        bi0 = min(int(si0 * nb[0]), nb[0] - 1)
        bi1 = min(int(si1 * nb[1]), nb[1] - 1)
        bi2 = min(int(si2 * nb[2]), nb[2] - 1)
        inner = bi2 >= 1 and bi2 <= nb[2] - 2
        for o0 in range(-1, 2):
            c0, n0 = _wrap_bin(bi0 + o0, nb[0])
            for o1 in range(-1, 2):
                c1, n1 = _wrap_bin(bi1 + o1, nb[1])
                row = (c0 * nb[1] + c1) * nb[2]
                if inner:
                    c = _scan_range(ss, order, L, r2, start[row + bi2 - 1], start[row + bi2 + 2], i, si0, si1,
                                    si2, n0, n1, 0, pi, pj, ps, base, cap, c)
                else:
                    for o2 in range(-1, 2):
                        c2, n2 = _wrap_bin(bi2 + o2, nb[2])
                        c = _scan_range(ss, order, L, r2, start[row + c2], start[row + c2 + 1], i, si0, si1,
                                        si2, n0, n1, n2, pi, pj, ps, base, cap, c)
    return c


@njit(cache=True, parallel=True)
def _binned(s, L, rlist, nb, nchunks, room):
    """Cell-list build over ``nchunks`` contiguous ranges of beads: each range is scanned once into its own
    slot of a scratch list sized from the mean density (``room`` x (the expected pairs per bead + 2)), then
    copied to its offset in the result; a range whose pairs did not fit its slot is scanned again, straight
    into the result (its count is known by then).  The ranges' loops are ``prange``; the list is the same,
    order included, for any ``nchunks`` and any number of threads (one compiled variant serves the serial
    build too, with ``nchunks`` = 1: a second, serial copy cost ~9 s of compilation on a cold cache)."""
    K = s.shape[0]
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
    ss = np.empty((K, 3))
    for i in range(K):
        b = binof[i]
        q = fillp[b]
        order[q] = i
        ss[q, 0] = s[i, 0]
        ss[q, 1] = s[i, 1]
        ss[q, 2] = s[i, 2]
        fillp[b] += 1
    # expected pairs j > i per bead: half the beads within rlist at the mean density
    per = 0.5 * K * (4.0 / 3.0) * math.pi * rlist ** 3 / (L[0] * L[1] * L[2])
    lo = np.empty(nchunks + 1, np.int64)
    cap = np.empty(nchunks, np.int64)
    slot = np.zeros(nchunks + 1, np.int64)
    for c in range(nchunks + 1):
        lo[c] = (K * c) // nchunks
    for c in range(nchunks):
        cap[c] = int(room * (per + 2.0) * (lo[c + 1] - lo[c]))
        slot[c + 1] = slot[c] + cap[c]
    ti = np.empty(slot[nchunks], np.uint32)
    tj = np.empty(slot[nchunks], np.uint32)
    ts = np.empty((slot[nchunks], 3), np.int8)
    got = np.empty(nchunks, np.int64)
    for c in prange(nchunks):
        got[c] = _scan(s, ss, order, L, rlist, nb, start, lo[c], lo[c + 1], ti, tj, ts, slot[c], cap[c])
    at = np.zeros(nchunks + 1, np.int64)
    for c in range(nchunks):
        at[c + 1] = at[c] + got[c]
    n = at[nchunks]
    pi = np.empty(n, np.uint32)
    pj = np.empty(n, np.uint32)
    ps = np.empty((n, 3), np.int8)
    for c in prange(nchunks):
        m = got[c]
        if m > cap[c]:
            _scan(s, ss, order, L, rlist, nb, start, lo[c], lo[c + 1], pi, pj, ps, at[c], m)
        else:
            a = slot[c]
            o = at[c]
            for t in range(m):
                pi[o + t] = ti[a + t]
                pj[o + t] = tj[a + t]
                ps[o + t, 0] = ts[a + t, 0]
                ps[o + t, 1] = ts[a + t, 1]
                ps[o + t, 2] = ts[a + t, 2]
    return pi, pj, ps


#: Scratch room per range of beads in the cell-list build, in units of (expected pairs per bead + 2): a range
#: denser than twice the mean is scanned a second time (same list, more time).
ROOM = 2.0


@njit(cache=True)
def _build(s, L, rlist, nchunks, room):
    nb = np.empty(3, np.int64)
    for a in range(3):
        nb[a] = int(L[a] / rlist)
    if nb.min() < 3:
        pi0 = np.empty(0, np.uint32)
        ps0 = np.empty((0, 3), np.int8)
        n = _brute(s, L, rlist, False, pi0, pi0, ps0)
        pi = np.empty(n, np.uint32)
        pj = np.empty(n, np.uint32)
        ps = np.empty((n, 3), np.int8)
        _brute(s, L, rlist, True, pi, pj, ps)
        return pi, pj, ps
    # ranges of at least ~1000 beads (a range costs a slot and a prange share)
    return _binned(s, L, rlist, nb, max(1, min(nchunks, s.shape[0] // 1000)), room)


def build_pairs(s, L, rlist, parallel: bool = False):
    """All (i, j, n) with |(s_j + n - s_i) * L| < rlist.  ``s`` (K, 3) must lie in [0, 1).

    Returns ``(pi uint32 (P,), pj uint32 (P,), shift int8 (P, 3))``, sorted by i (unsigned: no negative-index
    wraparound code in the hot loops).  ``parallel``: the cell-list scan split over numba's thread count of
    the moment (``numba.set_num_threads``), 4 ranges of beads per thread; the same arrays, bit for bit and in
    the same order, as the serial build (one range of beads: one thread scans it).
    """
    return _build(s, L, rlist, 4 * numba.get_num_threads() if parallel else 1, ROOM)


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
    # two stable counting sorts (by i, then by the offset D = j - i): i ascends within each offset.  A list
    # already sorted by i (build_pairs's) is its own sort by i, so the first is skipped for it.
    cnt = np.zeros(K + 1, np.int64)
    by_i = np.empty(0, np.int64)
    ordered = True
    for p in range(1, P):
        if pi[p] < pi[p - 1]:
            ordered = False
            break
    if not ordered:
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
        p = x if ordered else by_i[x]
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


@njit(cache=True)
def index_spread(pi, pj, period):
    """Mean over the list of |i - j|, folded into [0, C / 2] (min(d mod C, C - d mod C)) when ``period``
    C > 0 (the formula: ``beadpress.engine.simulate._index_spread``); 0.0 for an empty list.

    The sum is an exact integer, so the result is the same float as NumPy's mean of the same integers
    (float64 pairwise sums of integers, exact while they stay below 2^53: P * K < 2^53 here, e.g.
    3e5 * 5.4e4 ~ 1.6e10) divided by the count."""
    P = pi.shape[0]
    if P == 0:
        return 0.0
    tot = np.int64(0)
    for p in range(P):
        d = abs(np.int64(pi[p]) - np.int64(pj[p]))
        if period > 0:
            d = d % period
            d = min(d, period - d)
        tot += d
    return np.float64(tot) / np.float64(P)


@njit(cache=True)
def take_pairs(pi, pj, ps, rest):
    """(pi[rest], pj[rest], ps[rest]): the pairs at the indices ``rest`` (pair_runs's), as new arrays."""
    n = rest.shape[0]
    ri = np.empty(n, pi.dtype)
    rj = np.empty(n, pj.dtype)
    rs = np.empty((n, 3), ps.dtype)
    for c in range(n):
        p = rest[c]
        ri[c] = pi[p]
        rj[c] = pj[p]
        rs[c, 0] = ps[p, 0]
        rs[c, 1] = ps[p, 1]
        rs[c, 2] = ps[p, 2]
    return ri, rj, rs
