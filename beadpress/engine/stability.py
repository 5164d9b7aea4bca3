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

Hessian, per pair with r = |d|, n = d / r, phi'(r) = -F, phi''(r) = kn = 3/2 k sqrt(delta):

    K_ab        = kn n_a n_b - (F / r) (delta_ab - n_a n_b)                (d^2 phi / dd_a dd_b)
    H[u_j, u_j] = H[u_i, u_i] = K,   H[u_i, u_j] = -K
    H[u_j,b, eps_c] = -H[u_i,b, eps_c] = K_bc d_c - F n_b delta_bc
    H[eps_a, eps_b] += d_a K_ab d_b - delta_ab F n_a d_a,       and  + p V 1 1^T from pV.

The cell coordinates are scaled to lengths, eta_a = eps_a L_a sqrt(K / 12) (the root-sum-square bead
displacement of a homogeneous strain eps_a), so every eigenvalue is a stiffness in N/m (the bead part equals
M omega^2 of the undamped vibration at fixed cell).  The three rigid translations, exact zero modes, are
moved to the top of the spectrum (H + c T T^T).  The matrix is sparse (scipy.sparse, ~9 (Z + 1) entries per
bead row); up to :data:`DENSE_MAX` unknowns its whole spectrum is taken (``numpy.linalg.eigh``; every
negative mode is counted),
above that the lowest eigenvalues come from ``scipy.sparse.linalg.eigsh`` in shift-invert mode about
:data:`SHIFT` x scale (a sparse LU factorisation of H - sigma I, then Lanczos; the factorisation of a 3-d
contact network grows a little faster than linearly with the beads).

The packing is *stable* when no eigenvalue is below -:data:`NEGATIVE_TOL` x the mean diagonal stiffness
(zero modes of beads without contacts are counted as zero, not negative).  The softest mode is described by
its dominant wave vector (largest Fourier amplitude of its bead part over the wave vectors 2 pi n / L of
the cell, n integers, the smallest such |n|) and by the fraction of it that is cell strain.

Sources: the enthalpy Hessian with cell degrees of freedom as in Parrinello & Rahman, J. Appl. Phys. 52,
7182 (1981); pair Hessians of pre-stressed contacts as in the jamming literature (e.g. Wyart et al.,
Phys. Rev. E 72, 051306 (2005)): the -F/r transverse term is what makes compressed chains buckle.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

#: Up to this many unknowns the full spectrum is computed densely (faster than Lanczos there).
DENSE_MAX = 400
#: An eigenvalue below -NEGATIVE_TOL x (mean diagonal stiffness of the bead part) is a negative mode.
NEGATIVE_TOL = 1e-7
#: Eigenvalues reported (lowest first).
REPORTED = 6
#: Shift of the sparse solver's shift-invert mode, in units of the mean diagonal stiffness (below every
#: negative eigenvalue seen in compressed crystals, -0.08 at most, and close to the lowest positive ones).
SHIFT = -0.05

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
    modes: np.ndarray | None = None  # every computed negative mode's bead part (m, K, 3); not in to_dict
    modes_strain: np.ndarray | None = None  # their cell parts as log-strains (m, 3); not in to_dict

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("mode", "mode_strain", "modes", "modes_strain"):
            d.pop(k)
        return d


def _pairs(box, s, radius):
    from beadpress.engine._kernels import neighbors as _nb

    s = np.ascontiguousarray(np.mod(s, 1.0), dtype=np.float64)
    i, j, n = _nb.build_pairs(s, np.asarray(box, dtype=np.float64), 2.0 * radius * (1.0 + 1e-9))
    d = (s[j] + n - s[i]) * box
    r = np.sqrt((d * d).sum(1))
    keep = r < 2.0 * radius
    return i[keep].astype(np.int64), j[keep].astype(np.int64), d[keep], r[keep]


def hessian(box, positions, radius: float, k: float, goal, cell: bool = True):
    """Sparse enthalpy Hessian (csr, (3K [+3]) square, N/m) of beads at ``positions`` (K, 3) [m] in the
    orthorhombic cell ``box`` (3,) [m], Hertz constant ``k`` [N m^-1.5], goal stress ``goal`` (3,) [Pa,
    compression < 0]; ``cell``: include the three strain coordinates (as lengths, see the module docstring).
    Returns ``(H, ell)``, ell (3,) the lengths [m] the strains are scaled by (dH/deta = dH/deps / ell)."""
    import scipy.sparse as sp

    box = np.asarray(box, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    K = pos.shape[0]
    i, j, d, r = _pairs(box, pos / box, radius)
    delta = 2.0 * radius - r
    F = k * delta**1.5
    kn = 1.5 * k * np.sqrt(delta)
    nv = d / r[:, None]
    nn = nv[:, :, None] * nv[:, None, :]
    eye = np.eye(3)[None]
    Kp = kn[:, None, None] * nn - (F / r)[:, None, None] * (eye - nn)  # (P, 3, 3)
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
    ell = box * math.sqrt(K / 12.0)
    if cell:
        n += 3
        goal = np.asarray(goal, dtype=np.float64)
        p = -float(goal.mean())
        V = float(np.prod(box))
        C = Kp * d[:, None, :] - (F[:, None, None] * eye) * nv[:, :, None]  # (P, 3 bead comp, 3 strain)
        C = C / ell[None, None, :]
        ce = 3 * K + np.arange(3)
        cidx = np.broadcast_to(ce[None], (len(i), 3))
        put(bj, cidx, C)
        put(bi, cidx, -C)
        put(cidx, bj, np.transpose(C, (0, 2, 1)))
        put(cidx, bi, -np.transpose(C, (0, 2, 1)))
        E = (d[:, :, None] * Kp * d[:, None, :]).sum(0) - np.diag((F[:, None] * nv * d).sum(0))
        E = (E + p * V) / np.outer(ell, ell)
        put(ce[None], ce[None], E[None])
    H = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    return ((H + H.T) * 0.5).tocsr(), ell  # exactly symmetric (duplicate entries are summed in any order)


def certify(box, positions, radius: float, k: float, goal, *, cell: bool = True, eigenvalues: int = REPORTED,
            dense_max: int = DENSE_MAX, floor: float = 0.0) -> Certificate:
    """The stability certificate of a packing (see the module docstring for H, the DOFs and the test).

    ``box`` (3,) m, ``positions`` (K, 3) m, ``radius`` m, ``k`` Hertz constant, ``goal`` (3,) Pa.  ``floor``:
    the resolvable floor relative to the scale (:func:`resolvable_floor`); an eigenvalue is negative only below
    -max(floor, NEGATIVE_TOL) x scale."""
    box = np.asarray(box, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    K = pos.shape[0]
    H, ell = hessian(box, pos, radius, k, goal, cell=cell)
    n = H.shape[0]
    diag = H.diagonal()[:3 * K]
    scale = float(np.abs(diag).mean()) if K else 1.0
    scale = scale if scale > 0 else 1.0
    # move the translations (uniform u, zero strain) to the top: H + c T T^T
    T = np.zeros((n, 3))
    for c in range(3):
        T[c:3 * K:3, c] = 1.0 / math.sqrt(K)
    top = 4.0 * float(np.abs(H).sum(1).max()) + scale
    nev = max(1, min(eigenvalues, n - 4))
    if n <= dense_max:
        A = H.toarray() + top * (T @ T.T)
        w, v = np.linalg.eigh(A)
        w = w[:n - 3]  # the whole spectrum but the translations: the negative modes are all counted
        method = "dense (numpy.linalg.eigh)"
    else:
        from scipy.sparse.linalg import eigsh

        # shift-invert Lanczos about sigma = SHIFT * scale, below the eigenvalues wanted: the ones nearest to it
        # are the lowest (the translations, exact zeros, among them: removed below by their overlap with T)
        rng = np.random.default_rng(0)  # fixed start vector: the certificate is deterministic
        k = min(nev + 3, n - 2)
        import scipy.sparse as sp
        from scipy.sparse.linalg import LinearOperator, splu

        lu = splu((H - SHIFT * scale * sp.identity(n)).tocsc())  # our own factorisation: eigsh's is far slower
        op = LinearOperator((n, n), matvec=lu.solve, dtype=np.float64)
        w, v = eigsh(H, k=k, sigma=SHIFT * scale, which="LM", OPinv=op, v0=rng.standard_normal(n), tol=1e-10,
                     ncv=min(n - 1, max(2 * k + 1, 40)))
        overlap = np.sqrt(((T.T @ v) ** 2).sum(0))
        keep = np.sort(np.argsort(overlap)[:k - 3])
        w, v = w[keep], v[:, keep]
        order = np.argsort(w)
        w, v = w[order], v[:, order]
        method = "sparse (scipy.sparse.linalg.eigsh, shift-invert Lanczos about -0.05 x scale)"
    floor = max(float(floor), NEGATIVE_TOL)
    tol = floor * scale
    neg = int((w < -tol).sum())
    zero = int((np.abs(w) <= tol).sum())
    complete = neg < len(w)
    mode = v[:, 0]
    negs = v[:, :neg]
    w = w[:nev]
    bead = mode[:3 * K].reshape(K, 3)
    strain = mode[3 * K:] / ell if cell else np.zeros(3)
    sfrac = float((mode[3 * K:] ** 2).sum()) if cell else 0.0
    snorm = float(np.linalg.norm(strain)) if sfrac > 1e-9 else 0.0
    nvec = dominant_wave_vector(box, pos, bead, radius)
    return Certificate(stable=neg == 0, lowest=[float(x) for x in w], relative=[float(x / scale) for x in w],
                       scale=scale, negative_modes=neg, negative_modes_complete=complete, zero_modes=zero,
                       wave_vector=[int(x) for x in nvec], wave_vector_per_m=(2 * np.pi * nvec / box).tolist(),
                       strain_fraction=sfrac,
                       strain_direction=(strain / snorm).tolist() if snorm > 0 else [0.0, 0.0, 0.0],
                       goal=[float(x) for x in np.asarray(goal, dtype=float)], dof=int(n), method=method,
                       floor=floor, mode=bead, mode_strain=np.asarray(strain, dtype=np.float64),
                       modes=negs[:3 * K].T.reshape(neg, K, 3).copy(),
                       modes_strain=(negs[3 * K:].T / ell[None, :]) if cell else np.zeros((neg, 3)))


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


def dominant_wave_vector(box, positions, field, radius: float, max_n: int = 16) -> np.ndarray:
    """Integer n (3,) maximising |sum_i field_i exp(-2 pi i n . s_i)|^2 over |n_a| <= min(L_a / (2R), max_n)
    (s = x / L scaled positions; field (K, 3)); among (near-)equal maxima, the smallest |n|."""
    box = np.asarray(box, dtype=np.float64)
    s = np.mod(np.asarray(positions, dtype=np.float64) / box, 1.0)
    M = [int(min(math.ceil(box[a] / (2.0 * radius)), max_n)) for a in range(3)]
    ns = [np.arange(-m, m + 1) for m in M]
    E = [np.exp(-2j * np.pi * s[:, a:a + 1] * ns[a][None, :]) for a in range(3)]  # (K, 2M+1)
    E01 = (E[0][:, :, None] * E[1][:, None, :]).reshape(len(s), -1)  # (K, n0*n1)
    B = E[2][:, :, None] * field[:, None, :]  # (K, n2, 3)
    A = E01.T @ B.reshape(len(s), -1)  # (n0*n1, n2*3)
    P = (np.abs(A) ** 2).reshape(len(ns[0]), len(ns[1]), len(ns[2]), 3).sum(-1)
    best = P.max()
    cand = np.argwhere(best * (1 - 1e-6) <= P)
    vecs = np.stack([ns[a][cand[:, a]] for a in range(3)], 1)
    norm = (vecs ** 2).sum(1)
    pick = vecs[norm == norm.min()]
    pick = pick[np.lexsort(-pick.T[::-1])]  # deterministic: prefer non-negative components
    return pick[0]


def certify_state(state, material, goal, **kw) -> Certificate:
    """:func:`certify` of an engine :class:`~beadpress.engine.state.State` with a Hertz ``material``."""
    return certify(state.lengths, state.positions, material.radius, material.k, goal, **kw)


def goal_of(config) -> np.ndarray:
    """The goal stress (3,) [Pa] of a run's config: (-sigma0 (1 - dsigma), -sigma0, -sigma0)."""
    ld = config.loading
    return np.array([-ld.sigma0 * (1.0 - ld.dsigma), -ld.sigma0, -ld.sigma0])


def main(argv=None) -> int:
    """``beadpress stability``: see :func:`beadpress.engine.stability_cli.main` (text; ``--json`` for JSON)."""
    from beadpress.engine.stability_cli import main as cli_main

    return cli_main(argv)
