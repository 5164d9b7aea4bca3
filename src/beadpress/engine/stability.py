"""Stability certificate of a packing: the lowest eigenvalues of the Hessian of its enthalpy at the goal stress.

Degrees of freedom (what the engine can follow): the bead displacements u_i (m, 3 per bead, at the present
cell) and the three diagonal log-strains eps_a of the orthorhombic cell, L_a = L_a' exp(eps_a) (L' the present
cell).  Positions move with the cell: x_i = (s_i + u_i / L') * L, so a pair's branch vector is

    d_a = exp(eps_a) (d'_a + u_ja - u_ia),        d' the present branch vector.

Enthalpy (SI, J):

    H(u, eps) = U(u, eps) + p V(eps) - V' sum_a (sigma_a - (-p)) eps_a,      p = -mean(sigma_goal) > 0,

U the Hertz energy sum_pairs 2/5 k (2R - r)^(5/2), V = V' exp(sum eps).  The hydrostatic part is the exact
enthalpy U + pV; the deviatoric part of the goal (dsigma) is a dead load at the present volume.  Its
gradient, dH/deps_a = V sigma_a^LW - V' sigma_goal_a at eps = 0 (sigma^LW the Love-Weber stress W_aa / V,
since dU/deps_a = W_aa), vanishes exactly where the engine's controller stops, so the stationary points of H
are the states the engine converges to; the Cauchy-stress goal itself has no potential when it is not
hydrostatic, and the two differ only at second order in the deviatoric strain.

Hessian, per pair with r = |d|, n = d / r, phi'(r) = -F, phi''(r) = kn = dF/d(delta), F and kn taken from the
contact law the run is compiled with (:data:`beadpress.engine.contact.HERTZ`: F = k delta^(3/2),
kn = 3/2 k sqrt(delta); :func:`beadpress.engine._kernels.hessian.pair_law`):

    K_ab        = kn n_a n_b - (F / r) (delta_ab - n_a n_b)                (d^2 phi / dd_a dd_b)
    H[u_j, u_j] = H[u_i, u_i] = K,   H[u_i, u_j] = -K
    H[u_j,b, eps_c] = -H[u_i,b, eps_c] = K_bc d_c - F n_b delta_bc
    H[eps_a, eps_b] += d_a K_ab d_b - delta_ab F n_a d_a,       and  + p V 1 1^T from pV.

The cell coordinates are scaled to lengths, eta_a = eps_a L_a sqrt(K / 12) (the root-sum-square bead
displacement of a homogeneous strain eps_a), so every eigenvalue is a stiffness in N/m (the bead part equals
M omega^2 of the undamped vibration at fixed cell).  The three rigid translations, exact zero modes, are
removed: up to :data:`DENSE_MAX` unknowns the matrix is assembled (scipy.sparse, ~9 (Z + 1) entries per bead
row), the translations moved to the top of the spectrum (H + c T T^T) and the whole spectrum taken
(``numpy.linalg.eigh``; every negative mode is counted).  Above that H is a compiled block-sparse operator
(:class:`HessianOperator`) and the lowest eigenpairs, in the complement of the translations, come from LOBPCG
(:func:`_lobpcg`) with a two-grid V-cycle preconditioner (:func:`_two_level`); cost and memory
linear in the beads (docs/performance.md).  A state near its ideal SC or BCC lattice is certified there by
that lattice's whole spectrum (Bloch's theorem) and Weyl's bound to its own (:mod:`beadpress.engine.bloch`),
when the bound decides the verdict: the unstable ideal lattice has thousands of negative modes, which the
iterative solver could neither converge cheaply nor hold.

The packing is *stable* when no eigenvalue is below -:data:`NEGATIVE_TOL` x the mean diagonal stiffness
(zero modes of beads without contacts are counted as zero, not negative).  The softest mode is described by
its dominant wave vector (largest Fourier amplitude of its bead part over the wave vectors 2 pi n / L of
the cell, n integers, the smallest such |n|) and by the fraction of it that is cell strain.

Sources: the enthalpy Hessian with cell degrees of freedom as in Parrinello & Rahman, J. Appl. Phys. 52,
7182 (1981); pair Hessians of pre-stressed contacts as in the jamming literature (e.g. Wyart et al.,
Phys. Rev. E 72, 051306 (2005)): the -F/r transverse term is what makes compressed chains buckle.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, fields

import numpy as np

from beadpress.engine.contact import HERTZ

#: Up to this many unknowns the full spectrum is computed densely (faster than Lanczos there).
DENSE_MAX = 400
#: An eigenvalue below -NEGATIVE_TOL x (mean diagonal stiffness of the bead part) is a negative mode.
NEGATIVE_TOL = 1e-7
#: Eigenvalues reported (lowest first).
REPORTED = 6

ENTHALPY = ("H = U + p V - V' sum_a (sigma_goal_a + p) eps_a, p = -mean(sigma_goal); DOFs: bead displacements "
            "and the 3 diagonal log-strains (as lengths eps_a L_a sqrt(K/12)); translations removed")


@dataclass
class Certificate:
    """Result of :func:`certify`; ``to_dict`` is what ``summary.json`` holds as ``stability``.

    stable: no negative mode.  lowest: lowest eigenvalues [N/m] (translations excluded), ascending.
    relative: lowest / scale.  scale: mean diagonal bead stiffness [N/m].  negative_modes: eigenvalues below
    -NEGATIVE_TOL*scale among those computed (``negative_modes_complete`` False: all computed ones were
    negative, so there may be more).  zero_modes: |eigenvalue| <= NEGATIVE_TOL*scale among those computed.
    wave_vector: n (3 integers) of the softest mode's dominant wave vector 2 pi n_a / L_a;
    wave_vector_per_m: that vector [1/m]; strain_fraction: share of the mode's squared norm in the cell
    coordinates; strain_direction: the unit (eps_x, eps_y, eps_z) of the mode's cell part (zeros if none).
    """

    stable: bool
    lowest: list
    relative: list
    scale: float
    negative_modes: int
    negative_modes_complete: bool
    zero_modes: int
    wave_vector: list
    wave_vector_per_m: list
    strain_fraction: float
    strain_direction: list
    goal: list
    dof: int
    method: str
    enthalpy: str = ENTHALPY
    relaxation: dict | None = None  # how the certified copy was relaxed (Simulation.relaxed), if it was
    floor: float = NEGATIVE_TOL  # resolvable floor, relative to scale: eigenvalues above -floor are not negative
    mode: np.ndarray | None = None  # softest mode: bead part (K, 3) [m, unit norm overall]; not in to_dict
    mode_strain: np.ndarray | None = None  # its cell part as log-strains (3,) (same normalisation); not in to_dict
    modes: np.ndarray | None = None  # every computed negative mode, bead parts (negative_modes, K, 3); not in to_dict
    modes_strain: np.ndarray | None = None  # their cell parts as log-strains (negative_modes, 3); not in to_dict
    bloch: object | None = None  # or, at an ideal lattice, its negative modes (beadpress.engine.bloch.Modes)

    def to_dict(self) -> dict:
        return {f.name: copy.deepcopy(getattr(self, f.name)) for f in fields(self)
                if f.name not in _VECTORS + _OBJECTS}

    @property
    def mode_count(self) -> int:
        """How many negative modes the kick combines (``modes``, or the ideal lattice's ``bloch`` modes)."""
        return self.bloch.count if self.bloch is not None else len(self.modes)

    def combine(self, g) -> tuple[np.ndarray, np.ndarray]:
        """sum_k g_k (mode_k bead part (K, 3) [m], mode_k log-strains (3,)) over the negative modes, g (mode_count,)."""
        if self.bloch is not None:
            return self.bloch.combine(g)
        return np.tensordot(g, self.modes, axes=1), g @ self.modes_strain


#: The Certificate's vector fields (not serialised) ...
_VECTORS = ("mode", "mode_strain", "modes", "modes_strain")
#: ... and its objects of vectors (checkpoint.save_certificate stores their arrays()).
_OBJECTS = ("bloch",)


def _pairs(box, s, radius):
    from beadpress.engine._kernels import neighbors as _nb

    s = np.ascontiguousarray(np.mod(s, 1.0), dtype=np.float64)
    i, j, n = _nb.build_pairs(s, np.asarray(box, dtype=np.float64), 2.0 * radius * (1.0 + 1e-9))
    d = (s[j] + n - s[i]) * box
    r = np.sqrt((d * d).sum(1))
    keep = r < 2.0 * radius
    return i[keep].astype(np.int64), j[keep].astype(np.int64), d[keep], r[keep]


def _pair_terms(box, pos, radius: float, k: float, goal, cell: bool, law=HERTZ):
    """The per-pair terms of the module docstring's Hessian: (i, j, Kp (P, 3, 3), C (P, 3, 3) bead component x
    strain coordinate, already divided by ell, or None; E (3, 3) cell-cell block in eta, or None; ell (3,)).
    F and kn of every contact are the contact ``law``'s (a :class:`beadpress.engine.contact.ScalarLaw`)."""
    K = pos.shape[0]
    i, j, d, r = _pairs(box, pos / box, radius)
    Kp, C, E, ell = _pair_blocks(d, radius, k, box, K, goal, cell, law, r=r)
    return i, j, Kp, C, E, ell


def _pair_blocks(d, radius: float, k: float, box, K: int, goal, cell: bool, law=HERTZ, r=None):
    """Kp (P, 3, 3), C (P, 3, 3) or None, E (3, 3) or None, ell (3,) of :func:`_pair_terms` for branch vectors
    ``d`` (P, 3) [m] of K beads in ``box``; a pair out of contact (|d| >= 2R) has zero blocks."""
    from beadpress.engine._kernels import hessian as _kh

    if r is None:
        r = np.sqrt((d * d).sum(1))
    touch = r < 2.0 * radius
    if not touch.all():  # blocks of the contacts only, zeros for the rest
        Kt, Ct, Et, ell = _pair_blocks(d[touch], radius, k, box, K, goal, cell, law, r=r[touch])
        Kp = np.zeros((len(d), 3, 3))
        Kp[touch] = Kt
        C = None
        if cell:
            C = np.zeros((len(d), 3, 3))
            C[touch] = Ct
        return Kp, C, Et, ell
    delta = 2.0 * radius - r
    F = np.empty_like(delta)
    kn = np.empty_like(delta)
    _kh.pair_law(law)(delta, k, F, kn)
    nv = d / r[:, None]
    nn = nv[:, :, None] * nv[:, None, :]
    eye = np.eye(3)[None]
    Kp = kn[:, None, None] * nn - (F / r)[:, None, None] * (eye - nn)  # (P, 3, 3)
    ell = box * math.sqrt(K / 12.0)
    C = E = None
    if cell:
        goal = np.asarray(goal, dtype=np.float64)
        p = -float(goal.mean())
        V = float(np.prod(box))
        C = Kp * d[:, None, :] - (F[:, None, None] * eye) * nv[:, :, None]  # (P, 3 bead comp, 3 strain)
        C = C / ell[None, None, :]
        E = (d[:, :, None] * Kp * d[:, None, :]).sum(0) - np.diag((F[:, None] * nv * d).sum(0))
        E = (E + p * V) / np.outer(ell, ell)
    return Kp, C, E, ell


def largest_eigenvalue_bound(box, positions, radius: float, k: float, law=HERTZ) -> float:
    """An upper bound [N/m] on the largest eigenvalue of the bead Hessian (cell fixed) by the block Gershgorin
    theorem (Feingold & Varga, Pacific J. Math. 12, 1241 (1962)): max_i [lambda_max(D_i) + sum_{contacts p of i}
    ||K_p||_2], with D_i = sum_p K_p the diagonal block of bead i and -K_p its off-diagonal blocks (the pair
    Hessian of :func:`_pair_terms`).  A contact of a bead with its own image adds nothing (its K_p cancel).
    0 without contacts.  Used for the relaxation's time step (BCC 30^3 end state: 2.0x the true largest)."""
    K = positions.shape[0]
    i, j, Kp, _, _, _ = _pair_terms(box, positions, radius, k, None, cell=False, law=law)
    other = i != j
    i, j, Kp = i[other], j[other], Kp[other]
    if not len(i):
        return 0.0
    from beadpress.engine._kernels.hessian import bead_blocks

    D = bead_blocks(i, j, Kp, K)
    w = np.abs(np.linalg.eigvalsh(Kp)).max(1)  # ||K_p||_2 of the symmetric pair block
    return float((np.linalg.eigvalsh(D)[:, -1] + np.bincount(i, w, minlength=K) + np.bincount(j, w, minlength=K)).max())


def hessian(box, positions, radius: float, k: float, goal, cell: bool = True, law=HERTZ):
    """Sparse enthalpy Hessian (csr, (3K [+3]) square, N/m) of beads at ``positions`` (K, 3) [m] in the
    orthorhombic cell ``box`` (3,) [m], law constant ``k`` [N m^-1.5], goal stress ``goal`` (3,) [Pa,
    compression < 0]; ``cell``: include the three strain coordinates (as lengths, see the module docstring);
    ``law``: the contact law (:data:`beadpress.engine.contact.HERTZ`).
    Returns ``(H, ell)``, ell (3,) the lengths [m] the strains are scaled by (dH/deta = dH/deps / ell).
    The readable reference of :class:`HessianOperator` (the large systems' compiled form)."""
    import scipy.sparse as sp

    box = np.asarray(box, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    K = pos.shape[0]
    i, j, Kp, C, E, ell = _pair_terms(box, pos, radius, k, goal, cell, law)
    rows, cols, vals = [], [], []
    bi = 3 * i[:, None] + np.arange(3)[None]
    bj = 3 * j[:, None] + np.arange(3)[None]

    def put(ra, ca, block):
        rows.append(np.broadcast_to(ra[:, :, None], block.shape).ravel())
        cols.append(np.broadcast_to(ca[:, None, :], block.shape).ravel())
        vals.append(block.ravel())

    put(bi, bi, Kp)
    put(bj, bj, Kp)
    put(bi, bj, -Kp)
    put(bj, bi, -Kp)
    n = 3 * K
    if cell:
        n += 3
        ce = 3 * K + np.arange(3)
        cidx = np.broadcast_to(ce[None], (len(i), 3))
        put(bj, cidx, C)
        put(bi, cidx, -C)
        put(cidx, bj, np.transpose(C, (0, 2, 1)))
        put(cidx, bi, -np.transpose(C, (0, 2, 1)))
        put(ce[None], ce[None], E[None])
    H = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    return ((H + H.T) * 0.5).tocsr(), ell  # exactly symmetric (duplicate entries are summed in any order)


class HessianOperator:
    """The enthalpy Hessian of :func:`hessian` as a compiled block-sparse operator (the sparse path's form:
    ~(Z + 1) 3x3 blocks per bead and a (K, 3, 3) bead-cell coupling, no scipy.sparse assembly).

    ``matmat(X)``: H X for X (n, m) [N/m], n = 3K (+3 with the cell).  ``diag_blocks``: (K, 3, 3) the beads'
    diagonal blocks; ``cell_block``: (3, 3) the cell-cell block (None without the cell); ``ell`` (3,) [m]."""

    def __init__(self, box, positions, radius: float, k: float, goal, cell: bool = True, law=HERTZ):
        from beadpress.engine._kernels import hessian as _kh

        box = np.asarray(box, dtype=np.float64)
        pos = np.asarray(positions, dtype=np.float64)
        self.K = K = pos.shape[0]
        i, j, Kp, C, E, self.ell = _pair_terms(box, pos, radius, k, goal, cell, law)
        Cz = C if cell else np.zeros_like(Kp)
        self.indptr, self.indices, self.blocks, coupling = _kh.assemble(K, i, j, Kp, Cz)
        self.pair_blocks = (i, j, Kp)  # for the coarse matrix of the preconditioner
        self.scaled = np.ascontiguousarray(np.mod(pos / box, 1.0))
        self.coupling = coupling.reshape(3 * K, 3) if cell else None  # H[u, eta] (3K, 3)
        self.cell_block = 0.5 * (E + E.T) if cell else None
        self.n = 3 * K + (3 if cell else 0)
        self._coupling = coupling  # (K, 3, 3), zeros without the cell: the kernel's form
        self._cast = {np.dtype(np.float64): (self.blocks, coupling, self.cell_block)}

    @property
    def diag_blocks(self) -> np.ndarray:
        return self.blocks[self.indptr[:-1]]

    def matmat(self, X: np.ndarray, dtype=np.float64) -> np.ndarray:
        """H X for X (n, m), in ``dtype`` (float64, or float32 for the preconditioner: the blocks are rounded to
        it once and kept)."""
        from beadpress.engine._kernels import hessian as _kh

        dt = np.dtype(dtype)
        if dt not in self._cast:
            self._cast[dt] = tuple(None if a is None else a.astype(dt) for a in self._cast[np.dtype(np.float64)])
        blocks, coupling, cell_block = self._cast[dt]
        K = self.K
        X = np.ascontiguousarray(X, dtype=dt).reshape(self.n, -1)
        m = X.shape[1]
        Y = np.empty_like(X)
        Xc = X[3 * K:] if cell_block is not None else np.zeros((3, m), dt)
        Yc = np.empty((-(-K // _kh._ROWS_PER_TASK), 3, m), dt)
        _kh.block_matmat(self.indptr, self.indices, blocks, coupling, X[:3 * K].reshape(K, 3, m), Xc,
                         Y[:3 * K].reshape(K, 3, m), Yc)
        if cell_block is not None:
            Y[3 * K:] = Yc.sum(0) + cell_block @ Xc
        return Y


#: Block size of the iterative solver beyond the eigenvalues reported (guard vectors: faster convergence).
GUARD = 2
#: Convergence of the iterative solver: residual norm |H x - lambda x| of each reported pair, in units of the
#: scale (the eigenvalue error is about residual^2 / gap, far below NEGATIVE_TOL for gaps above 1e-5).
RESIDUAL_TOL = 1e-6
#: ... or the reported Ritz values moved less than this (units of the scale) over the last STALL_ITERS
#: iterations (a near-degenerate cluster cut by the block's edge, where residuals stall at the cluster's width).
STALL_TOL = 3e-9
STALL_ITERS = 5
#: Iteration cap of the iterative solver (reached: the method string says so).
MAX_ITER = 2000
#: Memory for the iterative solver's blocks, bytes (caps how far the block grows over a negative cluster).
BLOCK_BYTES = 300e6


def _svqb(Z, drop=1e-8):
    """Orthonormal basis of the columns of Z (singular value QR, Stathopoulos & Wu, SIAM J. Sci. Comput. 23, 2165
    (2002)); columns of negligible norm and directions with relative squared norm below ``drop`` are dropped.
    Returns (Q, T), Q = Z T (n, r), r <= the columns of Z."""
    G = Z.T @ Z
    d = np.sqrt(np.maximum(np.diag(G), 0.0))
    live = np.flatnonzero(d > 1e-12 * max(float(d.max(initial=0.0)), 1e-300))
    if not len(live):
        return Z[:, :0], np.zeros((Z.shape[1], 0))
    dl = d[live]
    w, V = np.linalg.eigh(G[np.ix_(live, live)] / np.outer(dl, dl))
    keep = w > drop * float(w.max())
    T = np.zeros((Z.shape[1], int(keep.sum())))
    T[live] = (V[:, keep] / np.sqrt(w[keep])) / dl[:, None]
    _svqb.conditioning = float(w[keep].min() / w.max())  # lost orthogonality ~ eps / this
    return Z @ T, T


def _lobpcg(matmat, prec, proj, X, nev: int, maxiter: int = MAX_ITER):
    """Lowest eigenpairs of the symmetric operator ``matmat`` (scaled to ~1) in the complement of the
    constraints removed by ``proj``: locally optimal block preconditioned conjugate gradient (Knyazev, SIAM J. Sci.
    Comput. 23, 517 (2001)) with an orthonormal basis [X, P, W] every iteration, P made orthonormal and
    orthogonal to X in the coefficients of the Rayleigh-Ritz step (Hetmaniuk & Lehoucq, J. Comput. Phys. 218, 324
    (2006)).  ``prec``: the (SPD) preconditioner; X (n, m) start block.  Converged: the first ``nev`` residuals
    below RESIDUAL_TOL, or their Ritz values still by STALL_TOL over STALL_ITERS iterations.  Returns
    (theta (m,) ascending, X (n, m), iterations, converged, max residual of the first nev).

    The basis lives in one (n, 3m) array [X | P | W] (and [AX | AP | AW]): its Gram matrix and the next X and P
    are one matrix product each over all its columns, several times faster than block by block (n >> m)."""
    X, _ = _svqb(proj(X))
    AX = matmat(X)
    theta, C = np.linalg.eigh(0.5 * (X.T @ AX + AX.T @ X))
    n, m = X.shape
    bufs = [(np.empty((n, 3 * m)), np.empty((n, 3 * m))) for _ in range(2)]  # the basis and the next one
    S, AS = bufs[0]
    np.matmul(X, C, out=S[:, :m])
    np.matmul(AX, C, out=AS[:, :m])
    X, AX = S[:, :m], AS[:, :m]
    mp = 0  # columns of P
    Rbuf = np.empty((n, m))
    hist = []
    converged = False
    it = 0
    res = np.inf
    for it in range(1, maxiter + 1):  # noqa: B007 -- the count is returned
        R = np.matmul(X, np.diag(-theta), out=Rbuf)  # AX - X theta, in a buffer kept over the iterations
        R += AX
        rn = np.sqrt(np.einsum("ij,ij->j", R, R))
        res = float(rn[:nev].max())
        hist.append(theta[:nev].copy())
        if res <= RESIDUAL_TOL or (len(hist) > STALL_ITERS
                                   and np.abs(hist[-1] - hist[-1 - STALL_ITERS]).max() <= STALL_TOL):
            converged = True
            break
        active = rn > 0.1 * RESIDUAL_TOL  # converged columns are locked softly: no new directions from them
        W = proj(prec(R[:, active]))  # a new array: projected in place
        Q = S[:, :m + mp]  # [X, P]
        for _ in range(2):  # twice is enough (orthogonality to round-off); once when W was well conditioned
            W -= Q @ (Q.T @ W)
            W, _ = _svqb(W)
            if not W.shape[1] or _svqb.conditioning > 1e-3:
                break
        if not W.shape[1]:
            converged = True
            break
        k = m + mp + W.shape[1]
        S[:, m + mp:k] = W
        AS[:, m + mp:k] = matmat(W)
        del W
        B, AB = S[:, :k], AS[:, :k]
        G = B.T @ AB
        w, Cs = np.linalg.eigh(0.5 * (G + G.T))
        Cx = Cs[:, :m]
        theta = w[:m]
        Y = Cx.copy()
        Y[:m] = 0.0  # the step beyond the old X, made orthonormal and orthogonal to the new X in coefficients
        for _ in range(2):
            Y -= Cx @ (Cx.T @ Y)
            Y, _ = _svqb(Y)
        mp = Y.shape[1]
        CY = np.hstack([Cx, Y])
        S2, AS2 = bufs[1]
        np.matmul(B, CY, out=S2[:, :m + mp])
        np.matmul(AB, CY, out=AS2[:, :m + mp])
        bufs.reverse()
        S, AS = S2, AS2
        X, AX = S[:, :m], AS[:, :m]
    return theta, np.ascontiguousarray(X), it, converged, res


def _block_jacobi(op: HessianOperator, scale: float, dtype=np.float64):
    """Preconditioner: the inverse of every bead's 3x3 diagonal block (and of the cell block), made positive
    definite (|eigenvalues|, floored at 1e-2 x scale: beads without contacts, planar contacts); applied to
    arrays of ``dtype`` (n, m)."""
    w, U = np.linalg.eigh(op.diag_blocks)
    w = np.maximum(np.abs(w), 1e-2 * scale)
    Binv = np.einsum("kab,kb,kcb->kac", U, 1.0 / w, U).astype(dtype)
    Cinv = None
    if op.cell_block is not None:
        wc, Uc = np.linalg.eigh(op.cell_block)
        Cinv = ((Uc / np.maximum(np.abs(wc), 1e-2 * scale)) @ Uc.T).astype(dtype)
    K = op.K
    from beadpress.engine._kernels import hessian as _kh

    def apply(R):
        R = np.ascontiguousarray(R)
        m = R.shape[1]
        Y = np.empty_like(R)
        _kh.block_diag_apply(Binv, R[:3 * K].reshape(K, 3, m), Y[:3 * K].reshape(K, 3, m))
        if Cinv is not None:
            Y[3 * K:] = Cinv @ R[3 * K:]
        return Y

    return apply


#: The preconditioner's coarse grid: G^3 nodes, G = (beads / COARSE_BEADS)^(1/3) within [2, COARSE_MAX].
COARSE_BEADS = 32
COARSE_MAX = 8
#: Damped block-Jacobi sweeps before and after the coarse-grid correction (the V-cycle of :func:`_two_level`).
SMOOTH = 3
#: Jacobi damping omega = SMOOTH_WEIGHT / rho, rho the spectral radius of D^-1 H from POWER_ITERS power
#: iterations (an estimate from below; the sweeps contract while omega rho < 2: rho ~ 2 for a packing).
SMOOTH_WEIGHT = 1.5
POWER_ITERS = 12


def _two_level(op: HessianOperator, scale: float, threads: int = 1):
    """Preconditioner: a symmetric two-grid V-cycle on H in float32 -- SMOOTH damped block-Jacobi sweeps
    (:func:`_block_jacobi`, omega D^-1), the coarse-grid correction P A_c^-1 P^T of the residual, SMOOTH sweeps
    again (the multiplicative two-level Schwarz method; Toselli & Widlund, Domain Decomposition Methods,
    Springer 2005, ch. 2; smoothing as in Briggs, Henson & McCormick, A Multigrid Tutorial, SIAM 2000).  P
    interpolates bead displacements trilinearly from a periodic G^3 grid of nodes (3 components each; the cell
    strains are coarse unknowns of their own), A_c = P^T H P, inverted through its Cholesky factor (shifted
    until positive definite: the grid's translations are exact zero modes).  The soft modes of a packing are
    long waves, which Jacobi alone resolves in O(N) iterations and the coarse grid in O(1); the sweeps take the
    waves between the grid's and the beads' scales.  float32 throughout (a preconditioner need not be exact:
    half the memory traffic and twice the SIMD width of float64); returns float64.  ``threads``: the
    restriction's split (:func:`beadpress.engine._kernels.hessian.restrict`; the same numbers for any)."""
    import scipy.linalg as sl

    from beadpress.engine._kernels import hessian as _kh

    f32 = np.float32
    K = op.K
    jac = _block_jacobi(op, scale, f32)
    cell = op.cell_block is not None

    def mm(Z):  # H Z [N/m] in float32
        return op.matmat(Z, f32)

    G = int(min(COARSE_MAX, round((K / COARSE_BEADS) ** (1.0 / 3.0))))
    coarse = None
    if G >= 2:
        nodes = G**3
        nc = 3 * nodes
        idx, w = _kh.coarse_weights(op.scaled, G)
        i, j, Kp = op.pair_blocks
        A = _kh.coarse_matrix(i, j, Kp, idx, w, nodes)
        if cell:
            PC = _kh.restrict(idx, w, op.coupling.reshape(K, 3, 3), nodes).reshape(nc, 3)
            A = np.block([[A, PC], [PC.T, op.cell_block]])
        A = 0.5 * (A + A.T)
        shift = 1e-6 * float(np.abs(np.diag(A)).mean())
        while True:
            try:
                cf = sl.cho_factor(A + shift * np.eye(len(A)), check_finite=False)
                break
            except np.linalg.LinAlgError:
                shift *= 10.0
        del A
        # the explicit inverse (from the factor, LAPACK potri): a product with it is a GEMM, several times faster
        # than the two triangular solves with a few right-hand sides; float32 like the rest of the cycle
        Ac_inv, _ = sl.lapack.dpotri(cf[0], lower=cf[1])
        Ac_inv = np.triu(Ac_inv) if not cf[1] else np.tril(Ac_inv)
        Ac_inv = (Ac_inv + Ac_inv.T - np.diag(np.diag(Ac_inv))).astype(f32)
        del cf

        def coarse(R):  # P A_c^-1 P^T R
            m = R.shape[1]
            rc = _kh.restrict(idx, w, R[:3 * K].reshape(K, 3, m), nodes, threads).reshape(nc, m)
            if cell:
                rc = np.vstack([rc, R[3 * K:]])
            zc = Ac_inv @ rc.astype(f32)
            Y = np.zeros_like(R)
            _kh.prolong(idx, w, np.ascontiguousarray(zc[:nc]).reshape(nodes, 3, m), Y[:3 * K].reshape(K, 3, m))
            if cell:
                Y[3 * K:] = zc[nc:]
            return Y

    x = np.random.default_rng(1).standard_normal((op.n, 1)).astype(f32)
    rho = 1.0
    for _ in range(POWER_ITERS):  # spectral radius of D^-1 H
        y = jac(mm(x))
        rho = float(np.linalg.norm(y))
        if not rho > 0:  # no contacts at all
            rho = 1.0
            break
        x = y / rho
    omega = f32(SMOOTH_WEIGHT / rho)

    def apply(R):
        R = np.ascontiguousarray(R, dtype=f32)
        Z = omega * jac(R)
        for _ in range(SMOOTH - 1):
            Z += omega * jac(R - mm(Z))
        if coarse is not None:
            Z += coarse(R - mm(Z))
        for _ in range(SMOOTH):
            Z += omega * jac(R - mm(Z))
        return Z.astype(np.float64)

    return apply


def _sparse_lowest(op: HessianOperator, scale: float, nev: int, guess=None, threads: int = 1):
    """Lowest eigenpairs of the operator without the three translations (constraints): (w (c,) [N/m]
    ascending, v (n, c) orthonormal, note), the c >= nev converged ones (a block of c + GUARD).  While every
    converged eigenvalue is negative, c doubles (the block is capped by BLOCK_BYTES), so that a degenerate
    negative cluster is held whole where it fits: its eigenvectors span it, and a count below c is complete."""
    K, n = op.K, op.n
    rng = np.random.default_rng(0)  # fixed random start: the certificate is deterministic

    def proj(Z):  # remove the translations (uniform bead displacements), in place
        Z = np.ascontiguousarray(Z, dtype=np.float64)
        Zb = Z[:3 * K].reshape(K, 3, -1)
        Zb -= Zb.sum(0) / K
        return Z

    def matmat(Z):
        return op.matmat(Z) / scale

    prec = _two_level(op, scale, threads)
    cap = max(nev + GUARD, min(n - 3, int(BLOCK_BYTES / (12 * 8 * n))))
    want = max(1, min(nev, cap - GUARD, n - 3))  # eigenpairs to converge
    m = min(want + GUARD, n - 3)
    # start: the previous certificate's modes (warm start) and random vectors.  No plane waves or pure strains:
    # in an ideal lattice they are exact eigenvectors, and a block of exact eigenvectors passes the convergence
    # test without the lower modes ever being searched for.
    X = rng.standard_normal((n, m))
    if guess is not None:
        g = np.asarray(guess, dtype=np.float64).reshape(n, -1)[:, :m]
        X[:, :g.shape[1]] = g / np.sqrt((g * g).sum(0) + 1e-300) * math.sqrt(n) + 1e-3 * X[:, :g.shape[1]]
    iters = 0
    while True:
        theta, X, it, converged, res = _lobpcg(matmat, prec, proj, X, want)
        iters += it
        if theta[want - 1] >= 0 or m >= min(cap, n - 3):
            break
        # every converged eigenvalue is negative: converge more, to hold a degenerate negative cluster whole
        want = min(2 * want, cap - GUARD, n - 3 - GUARD)
        grow = min(want + GUARD, n - 3) - m
        m += grow
        X = np.hstack([X, proj(rng.standard_normal((n, grow)))])
    note = f"{iters} iterations, {want} converged of a block of {m}"
    note += "" if converged else f", NOT converged (residual {res:.1e} x scale)"
    return theta[:want] * scale, X[:, :want], note


def certify(box, positions, radius: float, k: float, goal, *, cell: bool = True, eigenvalues: int = REPORTED,
            dense_max: int = DENSE_MAX, warm=None, floor: float = 0.0, law=HERTZ, lattice: bool = True,
            threads: int = 1) -> Certificate:
    """The stability certificate of a packing (see the module docstring for H, the DOFs and the test).

    ``box`` (3,) m, ``positions`` (K, 3) m, ``radius`` m, ``k`` the law's constant, ``goal`` (3,) Pa, ``law``
    the contact law (:class:`beadpress.engine.contact.ScalarLaw`, Hertz by default).  ``floor``:
    the resolvable floor relative to the scale (:func:`resolvable_floor`); an eigenvalue is negative only below
    -max(floor, NEGATIVE_TOL) x scale.  ``warm``:
    start vectors for the iterative solver, ``(modes (g, K, 3), modes_strain (g, 3))`` as a previous
    certificate's ``modes``/``modes_strain`` (same bead order), or None.  ``lattice``: above ``dense_max``, a
    state near its ideal SC or BCC lattice is certified by that lattice's Bloch spectrum with the Weyl bound to
    its own (:mod:`beadpress.engine.bloch`) when that bound decides the verdict; the negative modes are then the
    ideal lattice's below -(floor + bound) (``bloch``; ``modes`` None), every one of them a direction of negative
    curvature of the state's Hessian.  ``threads``: Python threads for the softest mode's wave-vector search
    (:func:`dominant_wave_vector`) and the preconditioner's restriction's split (the same numbers for any); the
    compiled products use numba's thread count of the moment."""
    box = np.asarray(box, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    K = pos.shape[0]
    n = 3 * K + (3 if cell else 0)
    nev = max(1, min(eigenvalues, n - 4))
    floor = max(float(floor), NEGATIVE_TOL)
    if n > dense_max and lattice:
        c = _lattice_certificate(box, pos, radius, k, goal, cell, law, floor, nev, n, threads)
        if c is not None:
            return c
    if n <= dense_max:
        H, ell = hessian(box, pos, radius, k, goal, cell=cell, law=law)
        diag = H.diagonal()[:3 * K]
        scale = float(np.abs(diag).mean()) if K else 1.0
        scale = scale if scale > 0 else 1.0
        # move the translations (uniform u, zero strain) to the top: H + c T T^T
        T = np.zeros((n, 3))
        for c in range(3):
            T[c:3 * K:3, c] = 1.0 / math.sqrt(K)
        top = 4.0 * float(np.abs(H).sum(1).max()) + scale
        A = H.toarray() + top * (T @ T.T)
        w, v = np.linalg.eigh(A)
        w = w[:n - 3]  # the whole spectrum but the translations: the negative modes are all counted
        method = "dense (numpy.linalg.eigh)"
    else:
        op = HessianOperator(box, pos, radius, k, goal, cell=cell, law=law)
        ell = op.ell
        scale = float(np.abs(np.diagonal(op.diag_blocks, axis1=1, axis2=2)).mean()) if K else 1.0
        scale = scale if scale > 0 else 1.0
        guess = None
        if warm is not None and np.shape(warm[0])[1:] == (K, 3) and len(warm[0]):
            g = np.asarray(warm[0], dtype=np.float64)
            guess = g.reshape(len(g), 3 * K).T
            if cell:
                guess = np.vstack([guess, (np.asarray(warm[1], dtype=np.float64) * ell[None]).T])
        w, v, note = _sparse_lowest(op, scale, nev, guess, threads)
        method = f"sparse (LOBPCG, two-grid V-cycle preconditioner, translations as constraints; {note})"
    tol = floor * scale
    neg = int((w < -tol).sum())
    zero = int((np.abs(w) <= tol).sum())
    complete = neg < len(w)
    mode = v[:, 0]
    w = w[:nev]
    bead = mode[:3 * K].reshape(K, 3)
    strain = mode[3 * K:] / ell if cell else np.zeros(3)
    sfrac = float((mode[3 * K:] ** 2).sum()) if cell else 0.0
    snorm = float(np.linalg.norm(strain)) if sfrac > 1e-9 else 0.0
    nvec = dominant_wave_vector(box, pos, bead, radius, threads=threads)
    return Certificate(stable=neg == 0, lowest=[float(x) for x in w], relative=[float(x / scale) for x in w],
                       scale=scale, negative_modes=neg, negative_modes_complete=complete, zero_modes=zero,
                       wave_vector=[int(x) for x in nvec], wave_vector_per_m=(2 * np.pi * nvec / box).tolist(),
                       strain_fraction=sfrac,
                       strain_direction=(strain / snorm).tolist() if snorm > 0 else [0.0, 0.0, 0.0],
                       goal=[float(x) for x in np.asarray(goal, dtype=float)], dof=int(n), method=method,
                       floor=floor, mode=bead, mode_strain=np.asarray(strain, dtype=np.float64),
                       modes=np.ascontiguousarray(v[:3 * K, :neg].T).reshape(neg, K, 3),
                       modes_strain=(v[3 * K:, :neg] / ell[:, None]).T if cell else np.zeros((neg, 3)))


def _lattice_certificate(box, pos, radius, k, goal, cell, law, floor, nev, n, threads=1):
    """:func:`certify` of a state near its ideal SC / BCC lattice (:func:`beadpress.engine.bloch.spectrum`), or None
    when it is no such lattice or the Weyl bound leaves the verdict open (then the iterative solver decides)."""
    from beadpress.engine import bloch

    sp = bloch.spectrum(box, pos, radius, k, goal, floor, cell=cell, law=law, blocks=_pair_blocks)
    if sp is None:
        return None
    scale, b, vals = sp.scale, sp.bound, sp.values
    tol = floor * scale
    sure = int((vals < -tol - b).sum())  # negative in H too (Weyl)
    maybe = int((vals < -tol + b).sum())
    if not (sure > 0 or vals[0] > tol + b):
        return None
    bead, strain, sfrac = sp.lowest
    snorm = float(np.linalg.norm(strain)) if sfrac > 1e-9 else 0.0
    nvec = dominant_wave_vector(box, pos, bead, radius, threads=threads)
    w = vals[:nev]
    lat = sp.lattice
    method = (f"Bloch (the ideal {lat.name} {lat.cells}^3 lattice, beads within "
              f"{float(np.abs(lat.offset).max(initial=0.0)) / radius:.1e} R of its sites; its eigenvalues, "
              f"the state's within {b / scale:.1e} x scale: Weyl bound)")
    return Certificate(stable=sure == 0, lowest=[float(x) for x in w], relative=[float(x / scale) for x in w],
                       scale=scale, negative_modes=sure, negative_modes_complete=sure == maybe,
                       zero_modes=int((np.abs(vals) <= tol - b).sum()) if tol > b else 0,
                       wave_vector=[int(x) for x in nvec], wave_vector_per_m=(2 * np.pi * nvec / box).tolist(),
                       strain_fraction=float(sfrac),
                       strain_direction=(strain / snorm).tolist() if snorm > 0 else [0.0, 0.0, 0.0],
                       goal=[float(x) for x in np.asarray(goal, dtype=float)], dof=int(n), method=method,
                       floor=floor, mode=bead, mode_strain=np.asarray(strain, dtype=np.float64),
                       modes=None if sure else np.zeros((0, len(pos), 3)),
                       modes_strain=None if sure else np.zeros((0, 3)), bloch=sp.modes if sure else None)


def resolvable_floor(unbalanced: float) -> float:
    """The resolvable eigenvalue floor (relative to the mean diagonal stiffness) of a state whose unbalanced
    force (mean |net force| / mean contact force) is ``unbalanced``: max(NEGATIVE_TOL, unbalanced).

    Why: a state off its stationary point by a residual force of relative size u has contact forces, and so
    contact stiffnesses kn = 3/2 k sqrt(delta), wrong by O(u); its eigenvalues are resolved only to O(u) x scale
    (first-order perturbation of H).  A cell stress within rel_stress_tol of the goal changes every contact
    alike, which rescales the spectrum without changing its signs (the F/r terms move by
    rel_stress_tol x delta/(3R), far below u), so only the force residual sets the floor."""
    u = float(unbalanced)
    return max(NEGATIVE_TOL, u) if math.isfinite(u) else 1.0


def dominant_wave_vector(box, positions, field, radius: float, max_n: int = 16, threads: int = 1) -> np.ndarray:
    """Integer n (3,) maximising |sum_i field_i exp(-2 pi i n . s_i)|^2 over |n_a| <= min(L_a / (2R), max_n)
    (s = x / L scaled positions; field (K, 3)); among (near-)equal maxima (within 1e-6), the smallest |n|.
    ``threads`` > 1: the sum over beads split over that many Python threads (the same terms added in another
    order: the power differs in round-off, far inside the 1e-6 of a tie)."""
    box = np.asarray(box, dtype=np.float64)
    s = np.mod(np.asarray(positions, dtype=np.float64) / box, 1.0)
    M = [int(min(math.ceil(box[a] / (2.0 * radius)), max_n)) for a in range(3)]
    ns = [np.arange(-m, m + 1) for m in M]
    # the field is real, so P(-n) = P(n): only n0 >= 0 is computed, the rest mirrored
    n0 = np.arange(0, M[0] + 1)

    def part(first):  # the sum over chunks first, first + threads, ... of 2048 beads (E01 of all is ~1 GB at 54 000)
        A = 0.0
        for c in range(first * 2048, len(s), threads * 2048):
            sc, fc = s[c:c + 2048], field[c:c + 2048]
            E = [np.exp(-2j * np.pi * sc[:, a:a + 1] * (n0 if a == 0 else ns[a])[None, :]) for a in range(3)]
            E01 = (E[0][:, :, None] * E[1][:, None, :]).reshape(len(sc), -1)  # (k, n0*n1)
            B = E[2][:, :, None] * fc[:, None, :]  # (k, n2, 3)
            A = A + E01.T @ B.reshape(len(sc), -1)  # (n0*n1, n2*3)
        return A

    if threads <= 1 or len(s) <= 2048:
        A = part(0)
    else:  # numpy's exp and GEMM release the GIL: the chunks' sums on threads, added in a fixed order
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(threads) as ex:
            A = sum(ex.map(part, range(threads)))
    half = (np.abs(A) ** 2).reshape(len(n0), len(ns[1]), len(ns[2]), 3).sum(-1)
    P = np.concatenate([half[:0:-1, ::-1, ::-1], half], axis=0)  # n0 = -M0 .. M0
    best = P.max()
    cand = np.argwhere(best * (1 - 1e-6) <= P)
    vecs = np.stack([ns[a][cand[:, a]] for a in range(3)], 1)
    norm = (vecs ** 2).sum(1)
    pick = vecs[norm == norm.min()]
    pick = pick[np.lexsort(-pick.T[::-1])]  # deterministic: prefer non-negative components
    return pick[0]


def certify_state(state, material, goal, **kw) -> Certificate:
    """:func:`certify` of an engine :class:`~beadpress.engine.state.State` with a ``material`` (its law)."""
    return certify(state.lengths, state.positions, material.radius, material.k, goal, law=material.law, **kw)


def goal_of(config) -> np.ndarray:
    """The goal stress (3,) [Pa] of a run's config (``config.loading.goal``,
    :func:`beadpress.engine.controller.triaxial_goal`)."""
    return config.loading.goal

