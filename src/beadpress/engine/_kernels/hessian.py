"""The stability certificate's enthalpy Hessian as a block-sparse operator (:mod:`beadpress.engine.stability`).

The bead part is stored as block rows (one per bead, 3x3 blocks, ``indptr``/``indices``/``blocks`` as in a
block-CSR matrix): row r holds its diagonal block first, then -K_p for every contact p with a partner bead.
A pair of a bead with its own periodic image adds nothing to the bead part (K_p + K_p - K_p - K_p = 0) and is
skipped; the same partner reached through two images keeps two blocks (a product sums them).  The readable
reference is :func:`beadpress.engine.stability.hessian` (scipy.sparse, the same entries).

The pair terms' force and stiffness come from the contact law the step kernel is compiled with
(:func:`pair_law`, a clone of :func:`pair_law_py` bound to one :class:`beadpress.engine.contact.ScalarLaw`).
"""

import math

import numpy as np
from numba import njit, prange

from beadpress.engine._kernels.specialise import clone, law_suffix
from beadpress.engine.contact import HERTZ


def bead_blocks(i, j, blocks, K: int) -> np.ndarray:
    """The diagonal blocks (K, 3, 3) of the bead part: for each bead the sum of the pair blocks K_p ``blocks``
    (P, 3, 3) of its pairs (i, j) at either end (NumPy; the certificate's Gershgorin bound and Bloch's)."""
    flat = blocks.reshape(-1, 9)
    return np.stack([np.bincount(i, flat[:, c], minlength=K) + np.bincount(j, flat[:, c], minlength=K)
                     for c in range(9)], 1).reshape(K, 3, 3)


def pair_law_py(delta, k, F, kn):
    """F[p] = force(delta[p], k) [N] and kn[p] = stiffness(delta[p], k) = dF/d(delta) [N/m] of the law bound as
    ``contact_force`` / ``contact_stiffness`` (by :func:`pair_law`), for overlaps delta (P,) >= 0 [m]."""
    for p in range(delta.shape[0]):
        F[p] = contact_force(delta[p], k)  # noqa: F821 (bound by pair_law)
        kn[p] = contact_stiffness(delta[p], k)  # noqa: F821 (bound by pair_law)


_PAIR_LAW: dict = {}


def pair_law(law=HERTZ):
    """:func:`pair_law_py` compiled for ``law`` (once per process, cached on disk): ``(delta, k, F, kn)``."""
    if law not in _PAIR_LAW:
        ns = dict(globals())
        ns["contact_force"] = law.force
        ns["contact_stiffness"] = law.stiffness
        _PAIR_LAW[law] = njit(cache=True)(clone(pair_law_py, ns, "pair_law" + law_suffix(law)))
    return _PAIR_LAW[law]


@njit(cache=True)
def assemble(K, i, j, Kp, C):
    """Block rows of the bead part and the bead-cell coupling from per-pair blocks.

    i, j (P,) int64 bead indices; Kp (P, 3, 3) the pair Hessians d^2 phi / dd dd; C (P, 3, 3) the coupling
    dF/deta (bead component, strain coordinate), entering +C at bead j and -C at bead i.  Returns
    (indptr (K+1,), indices (nb,), blocks (nb, 3, 3), coupling (K, 3, 3)): coupling[r, a, c] = H[u_r,a, eta_c]."""
    P = i.shape[0]
    deg = np.ones(K, dtype=np.int64)
    for p in range(P):
        if i[p] != j[p]:
            deg[i[p]] += 1
            deg[j[p]] += 1
    indptr = np.zeros(K + 1, dtype=np.int64)
    for r in range(K):
        indptr[r + 1] = indptr[r] + deg[r]
    nb = indptr[K]
    indices = np.empty(nb, dtype=np.int64)
    blocks = np.zeros((nb, 3, 3))
    fill = indptr[:K].copy() + 1  # slot 0 of every row: its diagonal block
    for r in range(K):
        indices[indptr[r]] = r
    coupling = np.zeros((K, 3, 3))
    for p in range(P):
        a_, b_ = i[p], j[p]
        for x in range(3):
            for y in range(3):
                coupling[b_, x, y] += C[p, x, y]
                coupling[a_, x, y] -= C[p, x, y]
        if a_ == b_:
            continue
        da, db = indptr[a_], indptr[b_]
        sa, sb = fill[a_], fill[b_]
        fill[a_] += 1
        fill[b_] += 1
        indices[sa] = b_
        indices[sb] = a_
        for x in range(3):
            for y in range(3):
                v = Kp[p, x, y]
                blocks[da, x, y] += v
                blocks[db, x, y] += v
                blocks[sa, x, y] = -v
                blocks[sb, x, y] = -v
    return indptr, indices, blocks, coupling


#: Rows of :func:`block_matmat` per task (a task accumulates in one scratch row, allocated once).
_ROWS_PER_TASK = 256


def block_matmat_py(indptr, indices, blocks, coupling, X, Xc, Y, Yc):
    """The operator's product in one pass: Y[r] = sum_b blocks[b] @ X[indices[b]] + coupling[r] @ Xc over the
    blocks b of row r, and the cell rows Yc[t] = sum_r coupling[r]^T @ X[r] over the rows r of task t (the
    caller sums the tasks and adds the cell-cell block).  X, Y (K, 3, m) and Xc (3, m), float64 or float32;
    coupling (K, 3, 3) H[u_r, eta] (zeros without the cell); Yc (tasks, 3, m), tasks = ceil(K /
    _ROWS_PER_TASK).  A task sums each row in a scratch (3, m) row; the inner loops run over the m columns
    (contiguous: SIMD).  The template of :func:`block_matmat`'s clones: ``COLUMNS`` (bound per clone) > 0 is m
    as a compile-time constant (the column loops unrolled), 0 reads m from X."""
    K = X.shape[0]
    m = COLUMNS if COLUMNS > 0 else X.shape[2]  # noqa: F821 (bound by the clone)
    tasks = (K + _ROWS_PER_TASK - 1) // _ROWS_PER_TASK
    for t in prange(tasks):
        acc = np.empty((3, m), dtype=Y.dtype)
        for a in range(3):
            for q in range(m):
                Yc[t, a, q] = 0.0
        for r in range(t * _ROWS_PER_TASK, min(K, (t + 1) * _ROWS_PER_TASK)):
            c00, c01, c02 = coupling[r, 0, 0], coupling[r, 0, 1], coupling[r, 0, 2]
            c10, c11, c12 = coupling[r, 1, 0], coupling[r, 1, 1], coupling[r, 1, 2]
            c20, c21, c22 = coupling[r, 2, 0], coupling[r, 2, 1], coupling[r, 2, 2]
            for q in range(m):
                x0, x1, x2 = Xc[0, q], Xc[1, q], Xc[2, q]
                acc[0, q] = c00 * x0 + c01 * x1 + c02 * x2
                acc[1, q] = c10 * x0 + c11 * x1 + c12 * x2
                acc[2, q] = c20 * x0 + c21 * x1 + c22 * x2
                y0, y1, y2 = X[r, 0, q], X[r, 1, q], X[r, 2, q]
                Yc[t, 0, q] += c00 * y0 + c10 * y1 + c20 * y2
                Yc[t, 1, q] += c01 * y0 + c11 * y1 + c21 * y2
                Yc[t, 2, q] += c02 * y0 + c12 * y1 + c22 * y2
            for b in range(indptr[r], indptr[r + 1]):
                c = indices[b]
                b00, b01, b02 = blocks[b, 0, 0], blocks[b, 0, 1], blocks[b, 0, 2]
                b10, b11, b12 = blocks[b, 1, 0], blocks[b, 1, 1], blocks[b, 1, 2]
                b20, b21, b22 = blocks[b, 2, 0], blocks[b, 2, 1], blocks[b, 2, 2]
                for q in range(m):
                    x0, x1, x2 = X[c, 0, q], X[c, 1, q], X[c, 2, q]
                    acc[0, q] += b00 * x0 + b01 * x1 + b02 * x2
                    acc[1, q] += b10 * x0 + b11 * x1 + b12 * x2
                    acc[2, q] += b20 * x0 + b21 * x1 + b22 * x2
            for a in range(3):
                for q in range(m):
                    Y[r, a, q] = acc[a, q]


#: Block widths m with a clone of their own (the LOBPCG block of a run's certificate is 3 columns, and its
#: residuals and preconditioner take 1-3): the same sums in the same order as the generic clone, bit for bit,
#: 17-45 % faster on BCC 30^3 (docs/performance.md, "The certificate's product with fixed block widths").
FIXED_COLUMNS = (1, 2, 3, 4)
_BLOCK_MATMAT = {m: njit(cache=True, parallel=True)(clone(block_matmat_py, dict(globals(), COLUMNS=m),
                                                          f"block_matmat_{m}")) for m in (0,) + FIXED_COLUMNS}


def block_matmat(indptr, indices, blocks, coupling, X, Xc, Y, Yc):
    """:func:`block_matmat_py` compiled, for m = X.shape[2] in :data:`FIXED_COLUMNS` by a clone with m fixed."""
    m = X.shape[2]
    return _BLOCK_MATMAT[m if m in FIXED_COLUMNS else 0](indptr, indices, blocks, coupling, X, Xc, Y, Yc)


@njit(cache=True)
def coarse_weights(s, G):
    """Trilinear interpolation from a periodic G^3 grid of nodes: for scaled positions s (K, 3) in [0, 1), the 8
    node indices (K, 8) and weights (K, 8) of every bead (weights >= 0, summing to 1)."""
    K = s.shape[0]
    idx = np.empty((K, 8), dtype=np.int64)
    w = np.empty((K, 8))
    for r in range(K):
        base = np.empty(3, dtype=np.int64)
        t = np.empty(3)
        for a in range(3):
            x = s[r, a] * G
            f = math.floor(x)
            base[a] = int(f) % G
            t[a] = x - f
        q = 0
        for c0 in range(2):
            for c1 in range(2):
                for c2 in range(2):
                    n0 = (base[0] + c0) % G
                    n1 = (base[1] + c1) % G
                    n2 = (base[2] + c2) % G
                    idx[r, q] = (n0 * G + n1) * G + n2
                    w[r, q] = ((t[0] if c0 else 1.0 - t[0]) * (t[1] if c1 else 1.0 - t[1])
                               * (t[2] if c2 else 1.0 - t[2]))
                    q += 1
    return idx, w


@njit(cache=True)
def coarse_matrix(i, j, Kp, idx, w, nodes):
    """The bead part of the Galerkin coarse matrix P^T H P (3 nodes x 3 nodes, dense) for the interpolation P
    of :func:`coarse_weights`: every pair adds (P_j - P_i)^T K_p (P_j - P_i), 16 node weights x 3x3."""
    A = np.zeros((3 * nodes, 3 * nodes))
    nd = np.empty(16, dtype=np.int64)
    wt = np.empty(16)
    for p in range(i.shape[0]):
        a_, b_ = i[p], j[p]
        if a_ == b_:
            continue
        u_ = 0  # the 16 node weights of P_j - P_i, a node shared by both beads merged (fewer scattered updates)
        for q in range(16):
            g = idx[b_, q] if q < 8 else idx[a_, q - 8]
            c = w[b_, q] if q < 8 else -w[a_, q - 8]
            for e in range(u_):
                if nd[e] == g:
                    wt[e] += c
                    break
            else:
                nd[u_] = g
                wt[u_] = c
                u_ += 1
        for u in range(u_):
            for v in range(u_):
                c = wt[u] * wt[v]
                ru, rv = 3 * nd[u], 3 * nd[v]
                for x in range(3):
                    for y in range(3):
                        A[ru + x, rv + y] += c * Kp[p, x, y]
    return A


@njit(cache=True, parallel=True)
def restrict(idx, w, R, nodes, parts=1):
    """P^T R: R (K, 3, m) bead vectors (C-contiguous) -> (nodes, 3, m).

    The 3m components of a node's vector split into ``parts`` (threads), each running over every bead for its
    own: an entry is the same sum, over beads in order, whatever the split (the same numbers as one part; a
    split over beads would add partial sums and round differently)."""
    K, m = R.shape[0], R.shape[2]
    cols = 3 * m
    Rf = R.reshape(K, cols)
    out = np.zeros((nodes, cols))
    T = max(1, min(parts, cols))
    for t in prange(T):
        c0 = (cols * t) // T
        c1 = (cols * (t + 1)) // T
        for r in range(K):
            for q in range(8):
                g, c = idx[r, q], w[r, q]
                for e in range(c0, c1):
                    out[g, e] += c * Rf[r, e]
    return out.reshape(nodes, 3, m)


@njit(cache=True, parallel=True)
def prolong(idx, w, Zc, out):
    """out += P Zc: Zc (nodes, 3, m) -> bead vectors out (K, 3, m)."""
    K, m = out.shape[0], out.shape[2]
    for r in prange(K):
        for q in range(8):
            g, c = idx[r, q], w[r, q]
            for a in range(3):
                for e in range(m):
                    out[r, a, e] += c * Zc[g, a, e]


@njit(cache=True, parallel=True)
def block_diag_apply(Binv, R, Y):
    """Y[r] = Binv[r] @ R[r] for R, Y (K, 3, m), Binv (K, 3, 3): the block-Jacobi preconditioner."""
    K, m = R.shape[0], R.shape[2]
    for r in prange(K):
        for a in range(3):
            for q in range(m):
                Y[r, a, q] = Binv[r, a, 0] * R[r, 0, q] + Binv[r, a, 1] * R[r, 1, q] + Binv[r, a, 2] * R[r, 2, q]
