"""The step kernel: fused force/energy/virial pass, Cundall-damped leapfrog, PeriTriaxController.

Everything runs many steps per call; the Python run loop (``beadpress.engine.simulate``) only rebuilds pair
lists, samples and writes files between calls.  Work is split over ``T`` thread chunks (``prange``): the pair
pass accumulates forces into per-thread buffers ``fbuf[t]`` (no races), which the bead pass then sums.

Units: SI.  Arrays: s (K, 3) scaled positions; u (K, 3) fluctuating velocities [m/s]; L (3,) cell [m].  Inside
a chunk the kernel steps them as structure of arrays, component rows (3, K) (``Work.s``, ``Work.u``; force
buffers (T, 3, K)), so that constant-offset pair runs and the kick are unit-stride packed loops
(docs/performance.md, "Structure of arrays").
"""

import math
import os

import numba
import numpy as np
from numba import njit, prange

from beadpress.engine._kernels.intrinsics import fma
from beadpress.engine._kernels.layout import Control, Pairs, System, Work
from beadpress.engine._kernels.specialise import NoAlias, clone, law_suffix
from beadpress.engine.contact import HERTZ

# OpenMP layer, with passive waiting unless the user chose otherwise: a step has two parallel regions, and
# spinning (OpenMP's default, and TBB's) turns into a 10x slow-down as soon as another process wants the
# cores, while passive waiting costs little on an idle machine (measured: docs/performance.md).  Must be set
# before the OpenMP runtime loads, i.e. before the first parallel call.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

# status codes returned by run_chunk
CHUNK_DONE = 0
CONVERGED = 1
REBUILD = 2
FAIL_NAN = 3
FAIL_OVERLAP = 4
FAIL_CELL = 5

# layout of the per-thread scalar accumulator acc[t, :]
A_ENERGY = 0
A_NCONT = 1
A_SUMFC = 2
A_MAXOV = 3
A_VIR = 4  # 6 entries: xx yy zz yz xz xy
A_STIFF = 10  # 3 entries
A_SUMFI = 13
A_KIN = 14
A_DISP = 15
A_BAD = 16
A_OVER = 17  # 1 when some pair's overlap exceeds the pass's limit (force_pass's ``lim``), else 0
NACC = 18

#: Pairs per block of the force pass: gather branch vectors, evaluate the law on contiguous arrays (SIMD),
#: scatter forces.  Small enough to stay in L1.
BLOCK = 256

#: Floating-point freedoms of the hot loops: reassociation lets LLVM vectorise the sums (energy, virial,
#: stiffness) and contraction allows FMA.  NaN/inf semantics are kept (failure detection relies on them).
FASTMATH = {"reassoc", "contract", "nsz"}


def _pair_law_py(d0, d1, d2, twoR, k):
    """(r, delta, F, U, kn) of a pair with branch vector d, r as a lean pass rounds it (:func:`_distance_lean`);
    delta = 0 (law gives zeros) when apart."""
    r = _distance_lean(d0, d1, d2)
    delta = max(twoR - r, 0.0)
    f, e, kn = contact_law(delta, k)  # noqa: F821 (bound by _compile)
    return r, delta, f, e, kn


@njit(cache=True, inline="always")
def _branch(b0a, b1a, b2a, q, L0, L1, L2, mic):
    """Branch vector [m] of block entry q from its scaled difference (nearest image when ``mic``)."""
    x = b0a[q]
    y = b1a[q]
    z = b2a[q]
    if mic:
        x -= np.rint(x)
        y -= np.rint(y)
        z -= np.rint(z)
    return x * L0, y * L1, z * L2


@njit(cache=True, inline="always")
def _max_bits(m, a, n):
    """max(m, bits of a[0:n]) for an int64 view ``a`` of non-negative doubles (their bit patterns order as the
    numbers do): an integer max reduction, which LLVM vectorises (a float max without ``nnan`` it does not)."""
    for q in range(n):
        m = max(m, a[q])
    return m


#: Whether runs take the fused loops (_run_gather_py + _run_lean_py, _run_scatter_py); False compiles the staged
#: loops alone
#: (``variants(..., fuse=False)``: the tests' check that both give the same numbers).
FUSE = True

#: Shortest chunk of a run the fused loops take (:func:`_chunk_start`); runs whose i- and j-ranges are closer
#: (SC's x neighbours, offset 1) take the staged loops.
FUSE_MIN = 8


@njit(cache=True, inline="always")
def _chunk_start(h, nch, c, up):
    """First pair of the h-th chunk (of ``nch``, c pairs each) of a run to evaluate, h = 0, 1, ...

    A run's pairs are (ia + q, ja + q); with offset |ja - ia| = c < n its i- and j-ranges overlap, but chunks of
    c pairs do not.  The staged loops scatter the whole run's i-side, then its j-side, so a bead reached from
    both sides (ia + q1 = ja + q2) gets its i-side term first; that term's chunk is the later one when
    ja > ia (``up``: q1 = q2 + c), the earlier one otherwise.  Taking the chunks last-first when ``up``, and
    first-first otherwise, keeps that order for every bead: the fused loops add the same terms in the same order
    as the staged ones, hence the same forces bit for bit."""
    return (nch - 1 - h) * c if up else h * c


@njit(cache=True, inline="always")
def _scatter_pair(gi0, gi1, gi2, gj0, gj1, gj2, ia, ja, q, f0, f1, f2):
    """Pair q of a run: F = (f0, f1, f2) subtracted from f_i (rows ``gi*`` at ia + q), added to f_j (``gj*``)."""
    gi0[ia + q] -= f0
    gi1[ia + q] -= f1
    gi2[ia + q] -= f2
    gj0[ja + q] += f0
    gj1[ja + q] += f1
    gj2[ja + q] += f2


@njit(cache=True, inline="always")
def _distance_lean(d0, d1, d2):
    """|d| [m] of a branch vector as a lean pass rounds it: sqrt(fma(d2, d2, fma(d1, d1, d0 d0))), the form
    LLVM gave d0^2 + d1^2 + d2^2 in the lean loops, written out (``_kernels/intrinsics.fma``) so that no change
    of a loop around it can move it (tests/test_forces.py, ``test_pair_forces_round_as_pinned``)."""
    return math.sqrt(fma(d2, d2, fma(d1, d1, d0 * d0)))


@njit(cache=True, inline="always")
def _distance_full(d0, d1, d2):
    """|d| [m] of a branch vector rounded as the full pass's sums loop always has: sqrt(fma(d1, d1, fma(d0, d0,
    d2 d2))).  That loop computed |d| in its own body, where LLVM contracted d0^2 + d1^2 + d2^2 into this
    form (not :func:`_distance_lean`'s); written out with an explicit FMA, the distances can be gathered in a
    loop of their own and the full pass keeps its numbers bit for bit (docs/performance.md, "The full pass's
    distances in a loop of their own")."""
    return math.sqrt(fma(d1, d1, fma(d0, d0, d2 * d2)))


def _run_gather_py(s0, s1, s2, b0a, b1a, b2a, ra, ia, ja, nb, L0, L1, L2):
    """Branch vectors and distances of one constant-offset run, into L1 buffers.

    The pairs (ia + q, ja + q), q < nb (nearest images), as in :func:`force_pass_py`: d = (b - rint(b)) L with
    b = s_j - s_i into ``b*a[q]``, r = |d| into ``ra[q]`` by ``_distance``: compiled twice (``_compile``), as
    ``_run_gather`` with :func:`_distance_lean` for a lean step's runs, which :func:`_run_lean_py` then
    evaluates and scatters, and as ``_run_gather_full`` with :func:`_distance_full` for a full step's, which
    the sums' loop reads.  Reads the position rows only, so the run needs no cutting into chunks here.  Two
    loops rather than one: the square root of r here and the law's square root and division there are three
    divider operations per pair, and in one loop their latency chains leave the divider idle part of the time
    (docs/performance.md, "Lean steps in two loops").  ``noalias``; ``ia``, ``ja``, ``nb`` unsigned: see
    :func:`_run_lean_py`."""
    for q in range(nb):
        x = s0[ja + q] - s0[ia + q]
        y = s1[ja + q] - s1[ia + q]
        z = s2[ja + q] - s2[ia + q]
        x -= np.rint(x)
        y -= np.rint(y)
        z -= np.rint(z)
        d0 = x * L0
        d1 = y * L1
        d2 = z * L2
        b0a[q] = d0
        b1a[q] = d1
        b2a[q] = d2
        ra[q] = _distance(d0, d1, d2)  # noqa: F821 (bound by _compile)


def _run_lean_py(b0a, b1a, b2a, ra, gi0, gi1, gi2, gj0, gj1, gj2, dl, ia, ja, nb, twoR, k, lim):
    """Forces of one constant-offset run (chunk) on a lean step from its gathered branch vectors and
    distances (:func:`_run_gather_py`), evaluated and scattered in one loop; returns the number of its pairs
    whose overlap exceeds ``lim`` [m].

    As in :func:`force_pass_py`: delta = max(2R - r, 0), the law, F d / r subtracted from f_i (rows ``gi*``
    at ia + q) and added to f_j (rows ``gj*`` at ja + q); the overlap of pair q into ``dl[q]``.  The same
    operations, in the same order per bead, as force_pass's staged gather / law / scatter loops, so the same
    numbers bit for bit.  The count replaces a maximum of the overlaps on the steps that only need to know
    whether one is too large (a float max does not vectorise without ``nnan``; a count does).

    Compiled with every array argument ``noalias`` (:class:`~beadpress.engine._kernels.specialise.NoAlias`),
    which is what lets LLVM vectorise the one loop: without it the six read-modify-write rows would need more
    run-time alias checks than it will emit, and it keeps the loop scalar.  The caller passes the same force
    rows as ``gi*`` and ``gj*``, which is sound only because the two ranges it touches, [ia, ia + nb) and
    [ja, ja + nb), are disjoint (nb <= |ja - ia|: the caller cuts a run into such chunks, :func:`_chunk_start`):
    no element is reached through both names.
    ``ia``, ``ja``, ``nb`` are unsigned, so that numba adds no negative-index wrap-around, which would hide the
    unit stride from the vectoriser.
    """
    over = 0.0
    for q in range(nb):
        r = ra[q]
        delta = max(twoR - r, 0.0)
        f, e, kn = contact_law(delta, k)  # noqa: F821 (bound by _compile)
        fr = f / r
        f0 = fr * b0a[q]
        f1 = fr * b1a[q]
        f2 = fr * b2a[q]
        dl[q] = delta
        over += 1.0 if delta > lim else 0.0
        _scatter_pair(gi0, gi1, gi2, gj0, gj1, gj2, ia, ja, q, f0, f1, f2)
    return over


def _run_scatter_py(b0a, b1a, b2a, fra, gi0, gi1, gi2, gj0, gj1, gj2, ia, ja, nb):
    """Scatter of one run on a full step: F = fra[q] * (b0a, b1a, b2a)[q] (F / r times the branch vector, as
    staged by force_pass's law loop) subtracted from f_i and added to f_j, in one loop; the same numbers as the
    staged product and scatter loops.  ``noalias``, with the same force rows as ``gi*`` and ``gj*`` over
    disjoint ranges, and unsigned ``ia``, ``ja``, ``nb``: see :func:`_run_lean_py`."""
    for q in range(nb):
        fr = fra[q]
        f0 = fr * b0a[q]
        f1 = fr * b1a[q]
        f2 = fr * b2a[q]
        _scatter_pair(gi0, gi1, gi2, gj0, gj1, gj2, ia, ja, q, f0, f1, f2)


def force_pass_py(s, L, pi, pj, ps, runs, R, k, kso, fbuf, acc, full, mic, lim, track):
    """Forces added into fbuf[t] (zero on entry), energy/virial/stiffness sums into acc[t], T = fbuf.shape[0].

    Structure of arrays: ``s`` (3, K) scaled positions, one contiguous row per component; ``fbuf`` (T, 3, K).

    Pair d = (s_j + n - s_i) * L, r = |d|, delta = 2R - r; for delta > 0 the law gives F, U, kn and
    j receives +F d/r, i receives -F d/r.  Virial W = -sum F/r d (x) d, so that the Love-Weber stress
    sigma = W / V is negative in compression (YADE's convention, Shop::getStress).  Pairs of the list that
    do not touch get delta = 0, for which the law returns zeros (branch-free, so the law vectorises).
    ``full``: also the sums (energy, contacts, virial, stiffness); otherwise only forces and the largest
    overlap (the controller needs the sums only every ``global_update`` steps; YADE computes them as rarely).
    ``mic``: the listed image of every pair is its nearest one (true while every cell edge exceeds twice any
    listed pair's span, see PairList.minimum_image), so d = (b - rint(b)) L with b = s_j - s_i, computed in
    the vectorised law loop, replaces the image-shift loads of the gather; otherwise n = ps[p] is used.
    ``lim`` [m]: acc[t, A_OVER] = 1 when some pair's overlap exceeds it, else 0 (the blow-up check).  The largest
    overlap acc[t, A_MAXOV] is of every pair on full passes and when ``track``; otherwise of the pairs in no
    run only (a lean step needs the check, not the value).

    The pairs are ``runs`` (M, 3) uint32 rows (i0, j0, n), each the n pairs (i0 + t, j0 + t) (nearest images,
    n <= BLOCK; see neighbors.pair_runs), and the list (pi, pj, ps) of the other pairs, sorted by i.  A run's
    gather and scatter are unit-stride loops over the component rows (one row per loop, so LLVM's alias checks
    stay few and every loop is packed); the rest is gathered and scattered pair by pair.
    """
    T = fbuf.shape[0]
    P = pi.shape[0]
    M = runs.shape[0]
    twoR = 2.0 * R
    L0 = L[0]
    L1 = L[1]
    L2 = L[2]
    s0 = s[0]
    s1 = s[1]
    s2 = s[2]
    for t in prange(T):
        g0 = fbuf[t, 0]
        g1 = fbuf[t, 1]
        g2 = fbuf[t, 2]
        b0a = np.empty(BLOCK)
        b1a = np.empty(BLOCK)
        b2a = np.empty(BLOCK)
        dla = np.empty(BLOCK)
        dlb = dla.view(np.int64)
        fra = np.empty(BLOCK)
        ra = np.empty(BLOCK)
        mb = np.zeros(1, np.int64)
        maxbits = np.int64(0)
        over = 0.0
        energy = 0.0
        ncont = 0.0
        sumfc = 0.0
        wxx = 0.0
        wyy = 0.0
        wzz = 0.0
        wyz = 0.0
        wxz = 0.0
        wxy = 0.0
        k0 = 0.0
        k1 = 0.0
        k2 = 0.0
        m0 = (M * t) // T
        m1 = (M * (t + 1)) // T
        p0 = (P * t) // T
        p1 = (P * (t + 1)) // T
        nrun = m1 - m0
        nblk = nrun + (p1 - p0 + BLOCK - 1) // BLOCK
        for blk in range(nblk):
            run = blk < nrun
            if run:
                # a run: pairs (i0 + q, j0 + q), unit stride in every component row
                ia = np.int64(runs[m0 + blk, 0])
                ja = np.int64(runs[m0 + blk, 1])
                nb = np.int64(runs[m0 + blk, 2])
                # the fused loops take chunks of c pairs whose i- and j-ranges are disjoint (_chunks)
                c = min(nb, abs(ja - ia))
                fuse = FUSE and c >= min(nb, FUSE_MIN)
                if fuse and not full:
                    nch = (nb + c - 1) // c
                    for h in range(nch):
                        q0 = _chunk_start(h, nch, c, ja > ia)
                        n = min(c, nb - q0)
                        iu = np.uint64(ia + q0)
                        ju = np.uint64(ja + q0)
                        nu = np.uint64(n)
                        _run_gather(s0, s1, s2, b0a, b1a, b2a, ra, iu, ju, nu,  # noqa: F821 (bound by _compile)
                                    L0, L1, L2)
                        over += _run_lean(b0a, b1a, b2a, ra, g0, g1, g2, g0, g1, g2,  # noqa: F821 (_compile)
                                          dla, iu, ju, nu, twoR, k, lim)
                        if track:
                            maxbits = _max_bits(maxbits, dlb, n)
                    continue
                if fuse:
                    # a full pass over a run: branch vectors and distances first (reads only, so the whole run
                    # at once), so that the square root's latency does not hold up the sums' loop
                    _run_gather_full(s0, s1, s2, b0a, b1a, b2a, ra, np.uint64(ia), np.uint64(ja),  # noqa: F821
                                     np.uint64(nb), L0, L1, L2)
                else:
                    for q in range(nb):
                        b0a[q] = s0[ja + q] - s0[ia + q]
                    for q in range(nb):
                        b1a[q] = s1[ja + q] - s1[ia + q]
                    for q in range(nb):
                        b2a[q] = s2[ja + q] - s2[ia + q]
                start = 0
                mi = True
            else:
                ia = 0
                ja = 0
                c = 0
                fuse = False
                start = p0 + (blk - nrun) * BLOCK
                nb = min(BLOCK, p1 - start)
                mi = mic
            # gather; with the minimum image s_i is loaded for every pair (an L1 hit) rather than only when i
            # changes: no branch in the loop (5 % faster A/B at N = 30), and the same numbers
            if run:
                pass  # gathered above
            elif mic:
                for q in range(nb):
                    p = start + q
                    i = pi[p]
                    j = pj[p]
                    b0a[q] = s0[j] - s0[i]
                    b1a[q] = s1[j] - s1[i]
                    b2a[q] = s2[j] - s2[i]
            else:
                # the same with the listed image shift n, s_i reloaded only when i changes: a loop of its own,
                # since one loop with the test inside was slower, and s_i kept in registers, since under
                # fastmath (s_j + n) - s_i rounds differently with s_i loaded per pair
                i = pi[start]
                si0, si1, si2 = s0[i], s1[i], s2[i]
                for q in range(nb):
                    p = start + q
                    if pi[p] != i:
                        i = pi[p]
                        si0, si1, si2 = s0[i], s1[i], s2[i]
                    j = pj[p]
                    b0a[q] = s0[j] + ps[p, 0] - si0
                    b1a[q] = s1[j] + ps[p, 1] - si1
                    b2a[q] = s2[j] + ps[p, 2] - si2
            # the law, on contiguous arrays; the force F d / r on j replaces the scaled difference in b*a
            if full:
                if not fuse:
                    # branch vectors (stored back into b*a) and distances first, in a loop of their own, as
                    # _run_gather_full does for a run
                    for q in range(nb):
                        d0, d1, d2 = _branch(b0a, b1a, b2a, q, L0, L1, L2, mi)
                        b0a[q] = d0
                        b1a[q] = d1
                        b2a[q] = d2
                        ra[q] = _distance_full(d0, d1, d2)
                for q in range(nb):  # with the energy, virial and stiffness sums
                    d0 = b0a[q]
                    d1 = b1a[q]
                    d2 = b2a[q]
                    r = ra[q]
                    delta = max(twoR - r, 0.0)
                    # F / r staged: the products in a loop of their own (in this one, under reassociation, they
                    # would round differently from the lean pass's)
                    f, e, kn = contact_law(delta, k)  # noqa: F821 (bound by _compile)
                    ks = kso * math.sqrt(delta)
                    ir = 1.0 / r
                    fr = f * ir
                    fra[q] = fr
                    dla[q] = delta
                    energy += e
                    ncont += 1.0 if delta > 0.0 else 0.0
                    sumfc += f
                    wxx -= fr * d0 * d0
                    wyy -= fr * d1 * d1
                    wzz -= fr * d2 * d2
                    wyz -= fr * d1 * d2
                    wxz -= fr * d0 * d2
                    wxy -= fr * d0 * d1
                    # YADE PeriTriaxController stiffness: |n_i| kn + (1 - |n_i|) ks per contact
                    dk = (kn - ks) * ir
                    k0 += ks + abs(d0) * dk
                    k1 += ks + abs(d1) * dk
                    k2 += ks + abs(d2) * dk
                if fuse:  # a run (fuse is False for the other pairs)
                    maxbits = _max_bits(maxbits, dlb, nb)
                    nch = (nb + c - 1) // c
                    for h in range(nch):
                        q0 = _chunk_start(h, nch, c, ja > ia)
                        q1 = min(q0 + c, nb)
                        _run_scatter(b0a[q0:q1], b1a[q0:q1], b2a[q0:q1], fra[q0:q1],  # noqa: F821 (by _compile)
                                     g0, g1, g2, g0, g1, g2, np.uint64(ia + q0), np.uint64(ja + q0),
                                     np.uint64(q1 - q0))
                    continue
                for q in range(nb):
                    fr = fra[q]
                    b0a[q] = fr * b0a[q]
                    b1a[q] = fr * b1a[q]
                    b2a[q] = fr * b2a[q]
            else:
                for q in range(nb):  # forces only (steps where the controller predicts the stress)
                    d0, d1, d2 = _branch(b0a, b1a, b2a, q, L0, L1, L2, mi)
                    r, delta, f, e, kn = _pair_law(d0, d1, d2, twoR, k)  # noqa: F821 (bound by _compile)
                    fr = f / r
                    b0a[q] = fr * d0
                    b1a[q] = fr * d1
                    b2a[q] = fr * d2
                    dla[q] = delta
            # delta >= 0: the largest overlap as an integer max of its bits (vectorised)
            maxbits = _max_bits(maxbits, dlb, nb)
            if run:
                # scatter of a run: subtracted from the contiguous f_i, added to the contiguous f_j, one
                # component row per loop (conflict-free for |j0 - i0| >= the vector width; LLVM checks that at
                # run time and otherwise takes its scalar loop)
                for q in range(nb):
                    g0[ia + q] -= b0a[q]
                for q in range(nb):
                    g0[ja + q] += b0a[q]
                for q in range(nb):
                    g1[ia + q] -= b1a[q]
                for q in range(nb):
                    g1[ja + q] += b1a[q]
                for q in range(nb):
                    g2[ia + q] -= b2a[q]
                for q in range(nb):
                    g2[ja + q] += b2a[q]
                continue
            # scatter; pairs are sorted by i, so f_i is accumulated in registers and written when i changes
            ic = pi[start]
            fi0 = 0.0
            fi1 = 0.0
            fi2 = 0.0
            for q in range(nb):
                p = start + q
                i = pi[p]
                if i != ic:
                    g0[ic] -= fi0
                    g1[ic] -= fi1
                    g2[ic] -= fi2
                    ic = i
                    fi0 = 0.0
                    fi1 = 0.0
                    fi2 = 0.0
                j = pj[p]
                f0 = b0a[q]
                f1 = b1a[q]
                f2 = b2a[q]
                g0[j] += f0
                g1[j] += f1
                g2[j] += f2
                fi0 += f0
                fi1 += f1
                fi2 += f2
            g0[ic] -= fi0
            g1[ic] -= fi1
            g2[ic] -= fi2
        mb[0] = maxbits
        maxov = mb.view(np.float64)[0]
        a = acc[t]
        for q in range(NACC):
            a[q] = 0.0
        a[A_OVER] = 1.0 if over > 0.0 or maxov > lim else 0.0
        a[A_ENERGY] = energy
        a[A_NCONT] = ncont
        a[A_SUMFC] = sumfc
        a[A_MAXOV] = maxov
        a[A_VIR + 0] = wxx
        a[A_VIR + 1] = wyy
        a[A_VIR + 2] = wzz
        a[A_VIR + 3] = wyz
        a[A_VIR + 4] = wxz
        a[A_VIR + 5] = wxy
        a[A_STIFF + 0] = k0
        a[A_STIFF + 1] = k1
        a[A_STIFF + 2] = k2


@njit(cache=True)
def reduce_acc(acc, out):
    """Sum the per-thread accumulators acc (T, NACC) into out (NACC,) (max for the max-type entries)."""
    for q in range(NACC):
        out[q] = 0.0
    for t in range(acc.shape[0]):
        for q in range(NACC):
            if q == A_MAXOV or q == A_DISP:
                out[q] = max(out[q], acc[t, q])
            else:
                out[q] += acc[t, q]


@njit(cache=True, inline="always")
def _bead_force(fbuf, i):
    """(fx, fy, fz) of bead i: the sum over the per-thread force buffers fbuf (T, 3, K)."""
    x = 0.0
    y = 0.0
    z = 0.0
    for t in range(fbuf.shape[0]):
        x += fbuf[t, 0, i]
        y += fbuf[t, 1, i]
        z += fbuf[t, 2, i]
    return x, y, z


def sum_forces_py(fbuf, f):
    """f = sum_t fbuf[t] (the per-thread force buffers (T, 3, K) of the pair pass), f (K, 3)."""
    T = fbuf.shape[0]
    K = f.shape[0]
    for t in prange(T):
        b0 = (K * t) // T
        b1 = (K * (t + 1)) // T
        for i in range(b0, b1):
            f[i, 0], f[i, 1], f[i, 2] = _bead_force(fbuf, i)


@njit(cache=True, fastmath={"reassoc"})
def net_force_sum(fbuf):
    """sum_i |f_i| [N] over the beads, with f_i = sum_t fbuf[t, :, i] (fbuf (T, 3, K))."""
    total = 0.0
    for i in range(fbuf.shape[2]):
        x, y, z = _bead_force(fbuf, i)
        total += math.sqrt(x * x + y * y + z * z)
    return total


@njit(cache=True, inline="always")
def _kick(uc, sc_, i, f, inv_m, dt, hdt, damping, sc):
    """Entry i of a velocity row uc and position row sc_: Cundall-damped kick under force f [N], then drift
    (sc = dt / L_new[c]) (see kick_drift)."""
    a = f * inv_m
    x = a * (uc[i] + hdt * a)
    # sign(x) in {-1, 0, 1} as float selects (bool arithmetic would stop vectorisation)
    a *= 1.0 - damping * (1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0))
    v = uc[i] + dt * a
    uc[i] = v
    sc_[i] += sc * v


#: Beads per block of the kick: |u|^2 of a block's beads is staged in a buffer this long (L1).
KICK_BLOCK = 1024


@njit(cache=True, inline="always")
def _mark(own, b, t):
    """Bead b is touched by thread t's pairs: own[b] = t if it was untouched (-1), -2 if another thread's."""
    if own[b] == -1:
        own[b] = t
    elif own[b] != t:
        own[b] = -2


@njit(cache=True)
def even_spans(T, K):
    """The beads split into T equal contiguous chunks, as kick spans (see kick_spans), all marked shared."""
    spans = np.empty((T, 3), np.int64)
    for t in range(T):
        spans[t, 0] = (K * t) // T
        spans[t, 1] = (K * (t + 1)) // T
        spans[t, 2] = 1
    sp0 = np.arange(T + 1).astype(np.int64)
    return spans, sp0


@njit(cache=True)
def kick_spans(runs, pi, pj, K, T):
    """Which beads each of T threads kicks: ``(spans (S, 3) rows [lo, hi, shared], sp0 (T + 1,))``, thread t's
    spans being rows sp0[t] to sp0[t + 1].

    A bead goes to the thread whose share of the force pass (force_pass's split of the runs and of the other
    pairs over T threads) touches it; beads touched by two threads or none go with the bead before; spans
    shorter than KICK_MIN are merged into the one before.  So a thread mostly kicks beads whose positions and
    forces its own core has just written.  Each thread's spans are cut into blocks of KICK_BLOCK beads, and
    ``shared`` = 0 marks a span (of such blocks) whose beads only its thread's pairs touch, or none: their
    forces are all in that thread's buffer, the others hold zeros there, so the kick reads one buffer.  Falls
    back to even chunks, all shared, when a thread would get more than 1.25 K / T beads."""
    if T == 1:
        return even_spans(T, K)
    own = np.full(K, -1, np.int64)
    M = runs.shape[0]
    P = pi.shape[0]
    for t in range(T):
        for m in range((M * t) // T, (M * (t + 1)) // T):
            i0 = np.int64(runs[m, 0])
            j0 = np.int64(runs[m, 1])
            for q in range(np.int64(runs[m, 2])):
                _mark(own, i0 + q, t)
                _mark(own, j0 + q, t)
        for p in range((P * t) // T, (P * (t + 1)) // T):
            _mark(own, np.int64(pi[p]), t)
            _mark(own, np.int64(pj[p]), t)
    orig = own.copy()
    prev = 0
    for b in range(K):
        if own[b] < 0:
            own[b] = prev
        prev = own[b]
    # spans of equal owner, short ones merged into the one before
    lo = np.empty(K + 1, np.int64)
    th = np.empty(K + 1, np.int64)
    S = 0
    b = 0
    while b < K:
        e = b
        while e < K and own[e] == own[b]:
            e += 1
        if S == 0 or not (e - b < KICK_MIN or th[S - 1] == own[b]):
            lo[S] = b
            th[S] = own[b]
            S += 1
        b = e
    lo[S] = K
    # each owner span cut into blocks of KICK_BLOCK beads, shared where a bead of the block is touched by
    # another thread's pairs; neighbouring blocks of the same kind joined
    lo2 = np.empty(K + 1, np.int64)
    th2 = np.empty(K + 1, np.int64)
    xs2 = np.empty(K + 1, np.int64)
    S2 = 0
    for q in range(S):
        for b0 in range(lo[q], lo[q + 1], KICK_BLOCK):
            b1 = min(b0 + KICK_BLOCK, lo[q + 1])
            x = 0
            for b in range(b0, b1):
                if orig[b] != -1 and orig[b] != th[q]:
                    x = 1
            if S2 > 0 and b0 != lo[q] and xs2[S2 - 1] == x:
                continue  # joins the block before
            lo2[S2] = b0
            th2[S2] = th[q]
            xs2[S2] = x
            S2 += 1
    lo2[S2] = K
    lo = lo2
    th = th2
    xs = xs2
    S = S2
    count = np.zeros(T, np.int64)
    for q in range(S):
        count[th[q]] += lo[q + 1] - lo[q]
    if count.max() * T > 1.25 * K:
        return even_spans(T, K)
    sp0 = np.zeros(T + 1, np.int64)
    for q in range(S):
        sp0[th[q] + 1] += 1
    for q in range(T):
        sp0[q + 1] += sp0[q]
    spans = np.empty((S, 3), np.int64)
    fill = sp0[:T].copy()
    for q in range(S):
        spans[fill[th[q]], 0] = lo[q]
        spans[fill[th[q]], 1] = lo[q + 1]
        spans[fill[th[q]], 2] = xs[q]
        fill[th[q]] += 1
    return spans, sp0


#: Shortest span of beads kicked by one thread (kick_spans).
KICK_MIN = 256


def kick_drift_py(s, u, fbuf, Ln, inv_m, dt, damping, mass, acc, spans, sp0):
    """Damped leapfrog for one step, consuming (and zeroing) the force buffers fbuf (T, 3, K); s, u (3, K).

    Cundall local damping exactly as YADE's ``NewtonIntegrator::cundallDamp2nd``, per component:
        a_i <- a_i * (1 - lambda * sign(a_i * (u_i + dt/2 * a_i))),  sign(0) = 0,
    with u the fluctuating velocity and a = sum_t fbuf[t] / M; then u <- u + dt a and s <- s + dt u / L_new,
    so the beads move with the cell homothetically (affine part) plus their own displacement.
    Per thread chunk: kinetic energy 1/2 M |u|^2, max |u| (for the pair-list displacement bound) and a
    NaN flag.  Blocks of KICK_BLOCK beads, one component row per loop (unit stride: packed).
    """
    T = acc.shape[0]
    TB = fbuf.shape[0]
    hdt = 0.5 * dt
    for t in prange(T):
        w = np.empty(KICK_BLOCK)
        wb = w.view(np.int64)
        mb = np.zeros(1, np.int64)
        kin = 0.0
        maxbits = np.int64(0)
        for sp in range(sp0[t], sp0[t + 1]):
            b0 = spans[sp, 0]
            b1 = spans[sp, 1]
            # a span only this thread's pairs touch: its forces are all in this thread's buffer
            own_only = TB == T and spans[sp, 2] == 0
            for lo in range(b0, b1, KICK_BLOCK):
                hi = min(lo + KICK_BLOCK, b1)
                nb = hi - lo
                for c in range(3):
                    sc = dt / Ln[c]
                    # one component row per loop, as views of the block indexed from 0 (indices LLVM can prove
                    # non-negative: affine accesses, so it vectorises with a few run-time alias checks)
                    fa = fbuf[0, c, lo:hi]
                    fz = fbuf[TB - 1, c, lo:hi]
                    uc = u[c, lo:hi]
                    sr = s[c, lo:hi]
                    # one and two buffers in loops of their own: with one, fa and fz are the same array, and a
                    # loop that names both fails LLVM's run-time alias check and runs its scalar fallback
                    if TB == 1 or own_only:
                        if own_only:
                            fa = fbuf[t, c, lo:hi]
                        for q in range(nb):
                            f = fa[q]
                            fa[q] = 0.0  # consumed: the next force pass adds into zeroed buffers
                            _kick(uc, sr, q, f, inv_m, dt, hdt, damping, sc)
                    elif TB == 2:
                        for q in range(nb):
                            f = fa[q] + fz[q]
                            fa[q] = 0.0
                            fz[q] = 0.0
                            _kick(uc, sr, q, f, inv_m, dt, hdt, damping, sc)
                    else:
                        for q in range(nb):
                            f = 0.0
                            for tb in range(TB):
                                f += fbuf[tb, c, lo + q]
                                fbuf[tb, c, lo + q] = 0.0
                            _kick(uc, sr, q, f, inv_m, dt, hdt, damping, sc)
                u0 = u[0, lo:hi]
                u1 = u[1, lo:hi]
                u2 = u[2, lo:hi]
                for q in range(nb):  # |u|^2 of the block's beads (in L1 now)
                    w[q] = u0[q] * u0[q] + u1[q] * u1[q] + u2[q] * u2[q]
                for q in range(nb):
                    kin += w[q]
                # |u|^2 >= 0: the largest as an integer max of its bits (vectorised; NaN is caught by kin)
                maxbits = _max_bits(maxbits, wb, nb)
        mb[0] = maxbits
        acc[t, A_KIN] = 0.5 * mass * kin
        acc[t, A_DISP] = math.sqrt(mb.view(np.float64)[0])
        # NaN/inf anywhere in u makes the kinetic sum NaN/inf
        acc[t, A_BAD] = 0.0 if kin < 1e300 else 1.0


@njit(cache=True)
def needs_sums(step, ctl):
    """Whether the controller reads this step's stress/stiffness sums (YADE's doUpdate condition)."""
    st = ctl.memory.stiffness
    return (step % ctl.global_update) == 0 or min(st[0], min(st[1], st[2])) <= 0.0


@njit(cache=True)
def controller_update(step, ctl, L, Lref, tot, dt, fbuf):
    """One call of YADE's ``PeriTriaxController::action`` (pkg/dem/PeriIsoCompressor.cpp), diagonal cell.

    Followed line by line: every ``global_update`` steps (or while a stiffness is <= 0) the stress is the
    Love-Weber tensor and the stiffness the mean over contacts of |n_i| kn + (1-|n_i|) ks; otherwise both
    are YADE's predictions.  Stress-controlled axis:  rate = (goal - stress) * A_i / (stiff_i * dt);
    strain-controlled: rate = (exp(goal - strain) - 1) / dt;  then rate <- (1-grow_damping) rate +
    0.8 prev_rate, capped at +-max_rate; predicted stress += (rate dt / L_i) * stiff_i / A_i.  Convergence:
    every stress-controlled axis within rel_tol (and abs_tol) of its goal and the unbalanced force
    (mean |net force| / mean |contact force|) below max_unbalanced.
    Deliberate difference: YADE also caps the shrinking rate so that no cell edge falls below 2.1 bead
    spans (a limit of its periodic collider, pkg/dem/PeriIsoCompressor.cpp); beadpress's pair list has no
    such limit, so the cap is left out (it never binds in the study's runs, whose edges are >= 2 spans).
    Writes the new strain rates into ``ctl.memory.rate``; returns True when converged.
    """
    area0 = L[1] * L[2]
    area1 = L[0] * L[2]
    area2 = L[0] * L[1]
    V = L[0] * L[1] * L[2]
    mem = ctl.memory
    do_update = (step % ctl.global_update) == 0
    ncont = tot[A_NCONT]
    if needs_sums(step, ctl):
        for a in range(3):
            mem.strain[a] = math.log(L[a] / Lref[a])
            mem.stress[a] = tot[A_VIR + a] / V
            mem.stiffness[a] = tot[A_STIFF + a] / ncont if ncont > 0 else 0.0
    allok = True
    for a in range(3):
        area = area0 if a == 0 else (area1 if a == 1 else area2)
        goal = ctl.goal[a]
        if ctl.mask[a] != 0.0:
            st = mem.stiffness[a]
            rate = (goal - mem.stress[a]) * area / (st if st > 0.0 else 1.0) / dt
        else:
            rate = (math.exp(goal - mem.strain[a]) - 1.0) / dt
        rate = (1.0 - ctl.grow_damping) * rate + 0.8 * mem.prev_rate[a]
        mr = ctl.max_rate[a]
        if abs(rate) > mr:
            rate = mr if rate > 0 else -mr
        mem.strain[a] += rate * dt
        if ctl.mask[a] != 0.0:
            cur = mem.stress[a]
            if (goal != 0.0 and abs((cur - goal) / goal) > ctl.rel_tol) or abs(cur - goal) > ctl.abs_tol:
                allok = False
        else:
            cur = mem.strain[a]
            if (goal != 0.0 and abs((cur - goal) / goal) > 1e-6) or abs(cur - goal) > 1e-6:
                allok = False
        mem.rate[a] = rate
    for a in range(3):
        area = area0 if a == 0 else (area1 if a == 1 else area2)
        if mem.stiffness[a] > 0.0:
            mem.stress[a] += (mem.rate[a] * dt / L[a]) * (mem.stiffness[a] / area)
        mem.prev_rate[a] = mem.rate[a]
    converged = False
    if allok:
        if do_update or mem.unbalanced[0] < 0.0:
            tot[A_SUMFI] = net_force_sum(fbuf)
            mem.unbalanced[0] = unbalanced(tot, fbuf.shape[2])
        if mem.unbalanced[0] < ctl.max_unbalanced:
            converged = True
    # As in YADE, currUnbalanced starts as NaN and is recomputed only on refresh steps with allOk (the
    # "< 0" branch never fires after that), so a non-refresh step may use a stale value.
    return converged


@njit(cache=True)
def unbalanced(tot, K):
    """YADE's Shop::unbalancedForce(useMaxForce=False): mean |net force| / mean |contact force|."""
    if tot[A_NCONT] <= 0.0 or tot[A_SUMFC] <= 0.0:
        return np.inf
    return (tot[A_SUMFI] / K) / (tot[A_SUMFC] / tot[A_NCONT])


_U64 = np.uint64


@njit(cache=True, inline="always")
def _mix64(z):
    """SplitMix64 finaliser (Steele, Lea, Flood, OOPSLA 2014): a bijective 64-bit mix of a uint64."""
    z = (z ^ (z >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> _U64(27))) * _U64(0x94D049BB133111EB)
    return z ^ (z >> _U64(31))


@njit(cache=True)
def noise_uniform(seed, step, bead, comp):
    """Counter-based uniform number in [-1, 1) of (seed, step, bead, component): no generator state, so a
    resumed run and any thread count draw the same numbers.  u = 2 (h >> 11) 2^-53 - 1 with
    h = mix(mix(mix(seed + G) + step + G) + 3 bead + comp + G), mix = SplitMix64, G = 0x9E3779B97F4A7C15."""
    g = _U64(0x9E3779B97F4A7C15)
    h = _mix64(_U64(seed) + g)
    h = _mix64(h + _U64(step) + g)
    h = _mix64(h + _U64(3) * _U64(bead) + _U64(comp) + g)
    return 2.0 * float(h >> _U64(11)) * (1.0 / 9007199254740992.0) - 1.0


@njit(cache=True)
def add_noise(s, ids, seed, step, amplitude, L):
    """s[c, i] += amplitude * noise_uniform(seed, step, ids[i], c) / L[c]: the persistent random displacement
    [m] of one step (a round-off-like kick of the positions, as YADE's absolute coordinates get from every
    update), in scaled coordinates of the new cell L (3,); s (3, K).  Returns the largest displacement,
    sqrt(3) amplitude, for the pair-list drift bound."""
    for i in range(s.shape[1]):
        b = ids[i]
        for c in range(3):
            s[c, i] += amplitude * noise_uniform(seed, step, b, c) / L[c]
    return math.sqrt(3.0) * amplitude


@njit(cache=True, inline="always")
def _bits(x, buf, bits):
    """The bit pattern (uint64) of the double x, -0 taken as +0 (``buf``/``bits``: a float64 scratch cell and
    its uint64 view)."""
    buf[0] = x + 0.0
    return bits[0]


@njit(cache=True, inline="always")
def _net_force(fbuf, i, c):
    """Bead i's net force component c, sum_t fbuf[t, c, i] (the thread buffers in their fixed order)."""
    f = 0.0
    for t in range(fbuf.shape[0]):
        f += fbuf[t, c, i]
    return f


@njit(cache=True)
def add_roundoff_noise(s, fbuf, seed, step, amplitude, L):
    """The round-off-like model: s[c, i] += amplitude * noise_uniform(seed, step, key, c) / L[c] with key the
    bit pattern of bead i's net force component f_ic = sum_t fbuf[t, c, i] (-0 taken as +0); s (3, K), fbuf
    (T, 3, K).  Beads whose forces are bitwise equal -- identical environments, as in an exact lattice's
    symmetric planes -- get the same displacement, as floating-point round-off gives the same result for the
    same operations on the same numbers; so exact symmetries of the packing are kept and any broken one is
    fed.  Returns the largest displacement, sqrt(3) amplitude."""
    buf = np.empty(1)
    bits = buf.view(np.uint64)
    for i in range(s.shape[1]):
        for c in range(3):
            key = _bits(_net_force(fbuf, i, c), buf, bits)
            s[c, i] += amplitude * noise_uniform(seed, step, key, c) / L[c]
    return math.sqrt(3.0) * amplitude


@njit(cache=True)
def ulp(x):
    """The unit in the last place of the double x (the spacing of doubles at |x|): 2^(e - 53) for
    x = m 2^e, 0.5 <= |m| < 1; 0 for x = 0 (below the normal range it is the smallest normal's, 2^-1074)."""
    if x == 0.0:
        return 0.0
    m, e = math.frexp(x)
    return math.ldexp(1.0, max(e - 53, -1074))


@njit(cache=True)
def add_ulp_noise(s, fbuf, seed, step, ulps, L):
    """YADE-strength round-off: s[c, i] += ulps * ulp(x_ic) * noise_uniform(seed, step, key, c) / L[c], with
    x_ic = s[c, i] L[c] the bead's absolute coordinate in the cell (origin at its corner, as YADE's positions)
    and key a mix of the bit patterns of x_ic and of the bead's net force component f_ic (-0 taken as +0).
    YADE stores absolute coordinates and rounds every update of them to the nearest double, an error of up
    to half an ulp of |x| per operation and step, the same for the same operands: beads that share a
    coordinate value and a force component (a plane of a crystal, in bitwise identical environments) move
    alike along that axis, others independently.  So the symmetries YADE keeps are kept (a straight chain of
    simple cubic stays straight) and the ones its arithmetic breaks are broken, by an amount that grows with
    the cell; relative to the tiny overlaps of the first steps it is what seeds a collapse.  ``ulps`` is the
    number of ulps; s (3, K), fbuf (T, 3, K).  Returns the largest displacement, sqrt(3) ulps ulp(max L)."""
    buf = np.empty(1)
    bits = buf.view(np.uint64)
    for i in range(s.shape[1]):
        for c in range(3):
            x = s[c, i] * L[c]
            key = _bits(_net_force(fbuf, i, c), buf, bits) ^ _mix64(_bits(x, buf, bits))
            s[c, i] += ulps * ulp(x) * noise_uniform(seed, step, key, c) / L[c]
    return math.sqrt(3.0) * ulps * ulp(max(L[0], max(L[1], L[2])))


@njit(cache=True)
def add_splitting_residue(s, u, L, Ln, rp, r, dt, factor):
    """YADE's first-order splitting of the homothetic motion, as residues added to beadpress's exact step.

    YADE (NewtonIntegrator, homoDeform = 2; yade_algorithm.md section 5) integrates absolute velocities:
    v <- v + dt (a + Lp v), v <- v + (L - Lp) x, x <- x + dt v, with Lp the previous velocity gradient (here
    diagonal, rates rp (3,)) and L the new one (rates r (3,)), while the cell grows by (1 + dt r).  Written in
    beadpress's variables (u the fluctuating velocity, s = x / L_cell) and to second order in dt, YADE's step
    is beadpress's plus, per component,

        s <- s + dt^2 (rp u + rp^2 x) / Ln,
        u <- u + dt (rp - r) u + dt (rp^2 - r^2) x - dt^2 r (rp u + rp^2 x),

    (the dropped terms are dt^2 r times the force's own velocity change).  Both are proportional to the
    absolute coordinate x, which is not periodic: they drift the beads against the cell and make a seam at
    the cell's faces, YADE's own symmetry breaking (by far larger than its round-off; see docs/validation.md).
    x is measured as YADE's unwrapped positions are, from the cell's corner, with s >= 1 - w taken as s - 1
    (w = 1e-3: a bead that left through the bottom face stays near it, as in YADE, which never wraps).
    ``factor`` scales the residues (1: YADE's); s, u (3, K).  ``u`` is the velocity after the kick (u + dt a)."""
    w = 1e-3
    for i in range(s.shape[1]):
        for c in range(3):
            ui = u[c, i]
            sc = s[c, i] - dt * ui / Ln[c]  # before this step's drift (the residue's x is the step's start)
            if sc >= 1.0 - w:
                sc -= 1.0
            x = sc * L[c]
            q = rp[c] * ui + rp[c] * rp[c] * x
            s[c, i] += factor * dt * dt * q / Ln[c]
            u[c, i] += factor * (dt * (rp[c] - r[c]) * ui + dt * (rp[c] * rp[c] - r[c] * r[c]) * x - dt * dt * r[c] * q)


@njit(cache=True)
def to_rows(a, out):
    """out (3, K) = a (K, 3) transposed: the beads' (K, 3) state in the kernel's component rows."""
    for i in range(a.shape[0]):
        for c in range(3):
            out[c, i] = a[i, c]


@njit(cache=True)
def from_rows(a, out):
    """out (K, 3) = a (3, K) transposed (the inverse of to_rows)."""
    for c in range(3):
        for i in range(a.shape[1]):
            out[i, c] = a[c, i]


def run_chunk_py(sy: System, pr: Pairs, ctl: Control, wk: Work, step0, nsteps):
    """Advance up to ``nsteps`` steps from step number ``step0`` (see chunk_steps).

    The kernel steps the beads as structure of arrays: ``sy.s`` and ``sy.u`` (K, 3) are copied into the
    component rows ``wk.s``, ``wk.u`` (3, K) on entry and back on return (exact copies, so a resumed run goes
    on bit for bit); a chunk is many steps, so the two transpositions cost about one step's memory traffic.
    """
    to_rows(sy.s, wk.s)
    to_rows(sy.u, wk.u)
    status, done = chunk_steps(sy, pr, ctl, wk, step0, nsteps)  # noqa: F821 (bound by _compile)
    from_rows(wk.s, sy.s)
    from_rows(wk.u, sy.u)
    return status, done


@njit(cache=True)
def _consumed(fbuf):
    """Zero the force buffers (T, 3, K) that a step's kick has not consumed (a return between force pass and
    kick), so that the next call's force pass adds into zeros, as after a kick."""
    for q in range(fbuf.shape[0]):
        fbuf[q, :, :] = 0.0


def chunk_steps_py(sy: System, pr: Pairs, ctl: Control, wk: Work, step0, nsteps):
    """Advance up to ``nsteps`` steps from step number ``step0``, on the component rows ``wk.s``, ``wk.u``.

    Returns ``(status, steps_done)``.  A step is: forces at (s, L); controller sets strain rates; damped
    leapfrog, with the persistent random displacement ``sy.noise`` [m] (``sy.noise_model`` 0: add_noise,
    after the drift; 1: add_roundoff_noise, 2: add_ulp_noise (``sy.noise`` in ulps), before the kick, which
    consumes the forces they are keyed by); cell
    L <- L (1 + dt rate) (YADE's Cell::integrateAndUpdate, which YADE runs at the start of
    the next step).  Stops early on CONVERGED (right after the controller's check, leaving the beads where
    convergence was verified; the step counts as done, as YADE counts the doneHook's step), REBUILD, FAIL_NAN,
    FAIL_OVERLAP (delta > sy.max_overlap) or FAIL_CELL (an edge below ``sy.min_cell``).  ``wk.tot`` holds the
    sums of the last force pass; ``pr.minimum_image``: see force_pass.  ``wk.primed[0]`` = 1: ``wk.fbuf`` and
    ``wk.acc`` already hold the full pass of the rows ``wk.s`` (made by ``Simulation.sample`` with the same
    variant and arguments, so the same numbers): a first step that needs the sums takes it instead of passing
    again; any other clears the buffers first.  Cleared on entry.

    Pair-list validity: ``pr.drift[0]`` accumulates sum over steps of max_i |u_i| dt, a bound on every bead's
    displacement relative to the cell since the list was built; the list (built with radius rlist at cell
    Lb) still holds every contact while lambda rlist - 2 drift (max L/Lb) / lambda > 2R, lambda = min(L/Lb).
    """
    s = wk.s
    u = wk.u
    L = sy.L
    Lref = sy.Lref
    R = sy.radius
    k = sy.k
    kso = sy.kso
    mass = sy.mass
    dt = sy.dt
    damping = sy.damping
    pi = pr.i
    pj = pr.j
    ps = pr.shift
    runs = pr.runs
    drift = pr.drift
    Lb = pr.lengths
    rlist = pr.rlist
    mic = pr.minimum_image
    fbuf = wk.fbuf
    acc = wk.acc
    tot = wk.tot
    rate = ctl.memory.rate
    Ln = np.empty(3)
    rp = np.empty(3)
    twoR = 2.0 * R
    inv_m = 1.0 / mass
    # the force pass adds into zeroed buffers: the kick leaves them so, and every return before it zeroes them
    # (_consumed); the kick spans are the list's, made once per build (PairList.kick_spans)
    spans = pr.spans
    sp0 = pr.sp0
    # the first step's full pass may be done already: Simulation.sample's, of these rows, into these buffers
    primed = wk.primed[0] != 0 and needs_sums(step0, ctl)
    if wk.primed[0] != 0 and not primed:
        _consumed(fbuf)  # a lean step comes first: its pass adds into zeroed buffers
    wk.primed[0] = 0
    for n in range(nsteps):
        step = step0 + n
        full = needs_sums(step, ctl)
        if not (n == 0 and primed):
            force_pass(s, L, pi, pj, ps, runs, R, k, kso, fbuf, acc, full, mic, sy.max_overlap, False)
        reduce_acc(acc, tot)
        if not (tot[A_ENERGY] < 1e300):
            _consumed(fbuf)
            return FAIL_NAN, n
        if tot[A_OVER] > 0.0:  # an overlap above sy.max_overlap
            _consumed(fbuf)
            return FAIL_OVERLAP, n
        for a in range(3):
            rp[a] = rate[a]  # the previous velocity gradient (YADE's prevVelGrad), for the splitting residue
        conv = controller_update(step, ctl, L, Lref, tot, dt, fbuf)
        if conv:
            # Stop at the state where convergence was verified (its force pass is the one YADE reports;
            # YADE's doneHook lets Newton move the beads once more, which changes nothing it records).
            _consumed(fbuf)
            return CONVERGED, n + 1
        for a in range(3):
            Ln[a] = L[a] * (1.0 + dt * rate[a])
        if sy.noise != 0.0 and sy.noise_model == 1:
            drift[0] += add_roundoff_noise(s, fbuf, sy.seed, step, sy.noise, Ln)
        elif sy.noise != 0.0 and sy.noise_model == 2:
            drift[0] += add_ulp_noise(s, fbuf, sy.seed, step, sy.noise, Ln)
        kick_drift(s, u, fbuf, Ln, inv_m, dt, damping, mass, acc, spans, sp0)  # noqa: F821 (bound by _compile)
        bad = 0.0
        umax = 0.0
        tot[A_KIN] = 0.0
        for t in range(acc.shape[0]):
            bad = max(bad, acc[t, A_BAD])
            umax = max(umax, acc[t, A_DISP])
            tot[A_KIN] += acc[t, A_KIN]
        drift[0] += umax * dt
        if sy.noise != 0.0 and sy.noise_model == 3:
            add_splitting_residue(s, u, L, Ln, rp, rate, dt, sy.noise)
            rmax = max(abs(rp[0]), max(abs(rp[1]), abs(rp[2])))
            drift[0] += sy.noise * dt * dt * rmax * (umax + rmax * max(Ln[0], max(Ln[1], Ln[2])))
        if sy.noise != 0.0 and sy.noise_model == 0:
            drift[0] += add_noise(s, sy.ids, sy.seed, step, sy.noise, Ln)
        lam = 1e300
        big = 0.0
        for a in range(3):
            L[a] = Ln[a]
            lam = min(lam, L[a] / Lb[a])
            big = max(big, L[a] / Lb[a])
        if bad != 0.0:
            return FAIL_NAN, n + 1
        if min(L[0], min(L[1], L[2])) < sy.min_cell:
            return FAIL_CELL, n + 1
        if lam * rlist - 2.0 * drift[0] * big / lam <= twoR:
            return REBUILD, n + 1
    return CHUNK_DONE, nsteps


@njit(cache=True)
def same_rows(rows, a):
    """Whether the component rows ``rows`` (3, K) hold exactly the array ``a`` (K, 3) (bit for bit: -0 and 0
    differ, and a NaN never matches)."""
    K = a.shape[0]
    for c in range(3):
        for i in range(K):
            x = rows[c, i]
            y = a[i, c]
            if not (x == y and math.copysign(1.0, x) == math.copysign(1.0, y)):
                return False
    return True


def lean_pass_py(sy: System, pr: Pairs, wk: Work):
    """One forces-only pass (as on the controller's prediction steps) of the variant at the component rows
    ``wk.s`` (to be filled by the caller, ``to_rows``), into ``wk.fbuf``."""
    force_pass(wk.s, sy.L, pr.i, pr.j, pr.shift, pr.runs, sy.radius, sy.k, sy.kso, wk.fbuf, wk.acc, False,
               pr.minimum_image, sy.max_overlap, False)


def _compile(parallel: bool, law, fuse: bool = True) -> dict:
    """Compile the templates ``*_py`` into serial or parallel (prange) variants, for the contact law ``law``.

    ``law`` is a :class:`beadpress.engine.contact.ScalarLaw` (e.g. :data:`~beadpress.engine.contact.HERTZ`);
    its fused ``pair(delta, k) -> (force, energy, kn)`` is inlined into the pair loop.  Each variant is a
    clone of the template (:func:`beadpress.engine._kernels.specialise.clone`) with its own name (so numba's
    on-disk cache keeps every variant) and its own globals, in which ``contact_law`` is ``law.pair`` and the
    names ``_pair_law``, ``force_pass``, ``sum_forces``, ``kick_drift`` resolve to the same variant.  Serial
    variants avoid the fixed cost of launching parallel regions (~100 us per step), which dominates below a
    few thousand beads.
    """
    ns = dict(globals())
    ns["contact_law"] = law.pair
    ns["FUSE"] = fuse
    suffix = ("_parallel" if parallel else "_serial") + law_suffix(law) + ("" if fuse else "_staged")
    out = {}
    ns["_pair_law"] = njit(cache=True, inline="always")(clone(_pair_law_py, ns, "_pair_law" + suffix))
    ns["_run_scatter"] = njit(cache=True, fastmath=FASTMATH, error_model="numpy", pipeline_class=NoAlias)(
        clone(_run_scatter_py, ns, "_run_scatter" + suffix))
    for name, distance in (("_run_gather", _distance_lean), ("_run_gather_full", _distance_full)):
        ns[name] = njit(cache=True, fastmath=FASTMATH, error_model="numpy", pipeline_class=NoAlias)(
            clone(_run_gather_py, dict(ns, _distance=distance), name + suffix))
    ns["_run_lean"] = njit(cache=True, fastmath=FASTMATH, error_model="numpy", pipeline_class=NoAlias)(
        clone(_run_lean_py, ns, "_run_lean" + suffix))
    # sum_forces: evaluate(); chunk_steps before run_chunk, which calls it
    for name in ("force_pass", "sum_forces", "kick_drift", "chunk_steps", "run_chunk", "lean_pass"):
        fm = FASTMATH if name in ("force_pass", "kick_drift") else set()
        # error_model="numpy": x / 0 gives inf (caught as a failure) instead of a Python exception check,
        # which would stop LLVM from vectorising the law
        par = parallel and name not in ("run_chunk", "chunk_steps")
        out[name] = ns[name] = njit(cache=True, parallel=par, fastmath=fm,
                                    error_model="numpy")(clone(globals()[name + "_py"], ns, name + suffix))
    return out


_VARIANTS: dict = {}


def variants(law=HERTZ, parallel: bool = False, fuse: bool = True) -> dict:
    """The compiled kernels {force_pass, sum_forces, kick_drift, run_chunk} for ``law``, serial or parallel
    (compiled once per process, cached on disk); ``fuse=False``: runs in the staged loops only (:data:`FUSE`)."""
    key = (law, parallel, fuse)
    if key not in _VARIANTS:
        _VARIANTS[key] = _compile(parallel, law, fuse)
    return _VARIANTS[key]


SERIAL = variants(HERTZ, False)
PARALLEL = variants(HERTZ, True)
force_pass = SERIAL["force_pass"]
sum_forces = SERIAL["sum_forces"]


#: An empty run table (force_pass over a plain pair list).
NO_RUNS = np.zeros((0, 3), np.uint32)


def new_work(threads: int, beads: int) -> Work:
    """Zeroed scratch for ``threads`` force buffers and ``beads`` beads."""
    return Work(np.zeros((threads, 3, beads)), np.zeros((threads, NACC)), np.zeros(NACC), np.zeros((3, beads)),
                np.zeros((3, beads)), np.zeros(1, np.int64))


def force_sums(s, box, pairs, radius, k, kso, *, law=HERTZ, threads: int = 1, full: bool = True,
               mic: bool = False, parallel: bool = False, runs=None, overlap_limit: float = math.inf) -> dict:
    """One force pass at scaled positions ``s`` (K, 3) in the cell ``box`` (3,) over ``pairs`` = (i, j, shift)
    and, when given, the constant-offset ``runs`` (M, 3) (then ``pairs`` are the pairs in no run; see
    force_pass and PairList.runs).

    Returns ``forces`` (K, 3) [N], ``energy`` [J, total], ``virial`` (6,) xx yy zz yz xz xy [N m],
    ``contacts``, ``max_overlap`` [m], ``stiffness`` (3,) [N/m], ``sum_contact_force`` and
    ``sum_net_force`` [N] (the sums only when ``full``; forces and max_overlap always), and ``over_limit``:
    whether some pair's overlap exceeds ``overlap_limit`` [m] (the run loop's blow-up check).
    """
    pi, pj, ps = pairs
    if runs is None:
        runs = NO_RUNS
    s = np.ascontiguousarray(np.asarray(s, dtype=np.float64).T)  # the kernel's component rows (3, K)
    kern = variants(law, parallel)
    # only the buffers a pass needs (new_work's component rows of s and u would be 2 x 3K zeros for nothing);
    # f is written whole by sum_forces
    fbuf = np.zeros((threads, 3, s.shape[1]))
    acc = np.zeros((threads, NACC))
    f = np.empty((s.shape[1], 3))
    kern["force_pass"](s, box, pi, pj, ps, runs, radius, k, kso, fbuf, acc, full, mic, overlap_limit, True)
    return _sums(kern, fbuf, acc, f)


def _sums(kern, fbuf, acc, f) -> dict:
    """force_sums's dict from a pass's buffers: forces summed into ``f`` (K, 3), the accumulators reduced."""
    tot = np.zeros(NACC)
    kern["sum_forces"](fbuf, f)
    reduce_acc(acc, tot)
    return dict(forces=f, energy=float(tot[A_ENERGY]), virial=tot[A_VIR:A_VIR + 6].copy(),
                contacts=int(tot[A_NCONT]), max_overlap=float(tot[A_MAXOV]),
                stiffness=tot[A_STIFF:A_STIFF + 3].copy(), sum_contact_force=float(tot[A_SUMFC]),
                sum_net_force=float(net_force_sum(fbuf)), over_limit=bool(tot[A_OVER] > 0.0))


def primed_full_pass(sy: System, pr: Pairs, wk: Work, law=HERTZ) -> dict:
    """The full pass of the state ``sy`` as the step kernel's parallel variant makes it on a step that needs the
    sums, made into ``wk`` and left there (``wk.primed[0]`` = 1) for the next ``run_chunk`` to take as its first
    step's pass (chunk_steps) instead of making it again.  Returns force_sums's dict of it (the same numbers as
    ``force_sums(..., runs=pr.runs, mic=pr.minimum_image, threads=T, parallel=True)``: the same variant,
    arguments and buffer count; only ``over_limit`` is of ``sy.max_overlap``).  The caller keeps ``wk.s``,
    ``sy.L`` and the pair list as they are until that call, or clears the buffers (``wk.fbuf[:] = 0``,
    ``wk.primed[0] = 0``)."""
    kern = variants(law, True)
    if wk.primed[0] != 0:
        wk.fbuf[:] = 0.0
    to_rows(sy.s, wk.s)
    kern["force_pass"](wk.s, sy.L, pr.i, pr.j, pr.shift, pr.runs, sy.radius, sy.k, sy.kso, wk.fbuf, wk.acc, True,
                       pr.minimum_image, sy.max_overlap, False)
    wk.primed[0] = 1
    return _sums(kern, wk.fbuf, wk.acc, np.empty((wk.s.shape[1], 3)))
