"""The enthalpy Hessian's spectrum of an ideal Bravais lattice by Bloch's theorem, and how far a nearby state's is.

At the ideal simple-cubic or body-centred-cubic N^3 supercell of the (orthorhombic) cell every bead sits on a site
R_i of one Bravais lattice and has the same contacts d (the same pair blocks K_d of
:func:`beadpress.engine.stability.hessian`), so plane waves u_i = e exp(i q . R_i) are eigenvectors of the bead
part, with the 3x3 dynamical matrix

    D(q) = sum_{contacts d of a bead} K_d (1 - cos(q . d)),      q = 2 pi n / L (n integer, one per class),

(Born & Huang, Dynamical Theory of Crystal Lattices, Oxford 1954, ch. V; Ashcroft & Mermin, Solid State Physics,
ch. 22), K distinct q modulo the reciprocal lattice (SC: n in [0, N)^3; BCC: n and n + (N, 0, 0) for n in
[0, N)^3, the reciprocal lattice of BCC being FCC).  Every bead's strain coupling sum_d +-C_d vanishes by inversion
symmetry (C_-d = -C_d), so the three cell coordinates are a 3x3 block E of their own.  The spectrum is therefore
{eig D(q), q != 0} (each twice for q != -q: the cos and sin waves) with eig E, all n - 3 eigenvalues but the
translations (q = 0), in O(K) work instead of an eigensolver's -- at the unstable ideal SC lattice (its transverse
waves with a zero component, 3 (N^2 - 1) or more negative modes) the iterative solver's cost grew with that count.

A real state is only near its ideal lattice (sites fitted by a uniform translation; beads within
:data:`LATTICE_TOL` x R).  By Weyl's inequality (Horn & Johnson, Matrix Analysis, 2nd ed., Thm. 4.3.1) every
eigenvalue of its Hessian H lies within b = ||H - H0||_2 of the ideal one's, the k-th lowest to the k-th lowest,
and b is bounded here from the pair blocks of both: ||[[A, B], [B^T, E]]||_2 <= max(||A||_2, ||E||_2) + ||B||_2
with ||A||_2 <= the block Gershgorin row sum max_i (||Delta D_i|| + sum_p ||Delta K_p||) (A symmetric), ||B||_2
exact (3 columns).  So the negative modes of H0 below -(floor + b) are negative in H (each is a direction of
negative curvature of H: v^T H v <= lambda_0 + b), and H0 above floor + b is positive in H: when neither test
decides, :func:`spectrum` says so and the iterative solver is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: A bead farther than this x R from its fitted ideal site: the state is not read as its lattice.
LATTICE_TOL = 1e-2
#: The Bravais lattices recognised: name -> sites per conventional cube.
LATTICES = {"sc": 1, "bcc": 2}


@dataclass
class Lattice:
    """A state read as an ideal Bravais lattice: ``name`` (sc / bcc), ``cells`` N, ``sites`` (K, 3) [m] the ideal
    site of every bead relative to bead 0's, ``offset`` (K, 3) [m] each bead's position minus its ideal site's
    (the fit's uniform translation removed), ``half`` (K, 3) int the sites as 2 R_i / a (a = L / N)."""

    name: str
    cells: int
    sites: np.ndarray
    offset: np.ndarray
    half: np.ndarray  # (K, 3) int: 2 sites / a (a = L / cells)


def ideal_lattice(box, positions, radius: float, tol: float = LATTICE_TOL) -> Lattice | None:
    """The SC or BCC N^3 supercell of the orthorhombic ``box`` (3,) [m] whose sites ``positions`` (K, 3) [m]
    occupy one bead each within ``tol`` x ``radius`` (after the best uniform translation), or None."""
    box = np.asarray(box, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    K = len(pos)
    for name, per in LATTICES.items():
        N = int(round((K / per) ** (1.0 / 3.0))) if K else 0
        if N < 1 or per * N**3 != K:
            continue
        f = (pos - pos[0]) / box * N  # in conventional cubes from bead 0 (any image: the q's are commensurate)
        half = np.rint(2.0 * f)  # sites at integer (SC) or all-integer / all-half-integer (BCC) cube coordinates
        par = np.mod(half, 2.0)
        if name == "sc" and par.any():
            continue
        if name == "bcc" and not (par == par[:, :1]).all():
            continue
        off = (f - 0.5 * half) * (box / N)
        off -= off.mean(0)
        if not float(np.abs(off).max(initial=0.0)) <= tol * radius:
            continue
        idx = np.mod(half.astype(np.int64), 2 * N)
        key = (idx[:, 0] * (2 * N) + idx[:, 1]) * (2 * N) + idx[:, 2]
        if len(np.unique(key)) != K:
            continue
        return Lattice(name, N, 0.5 * half * (box / N), off, half.astype(np.int64))
    return None


def _wave_numbers(lat: Lattice) -> np.ndarray:
    """The integer n (K, 3) of the K distinct plane waves q = 2 pi n / L on the lattice's sites, in a fixed order
    (SC: [0, N)^3 lexicographic; BCC: then the same + (N, 0, 0))."""
    N = lat.cells
    g = np.arange(N)
    n = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    if lat.name == "bcc":
        n = np.vstack([n, n + np.array([N, 0, 0])])
    return n


def _conjugate(lat: Lattice, n: np.ndarray) -> np.ndarray:
    """Index (in :func:`_wave_numbers`'s order) of the class of -n for every row of n."""
    N = lat.cells
    m = np.mod(-n, N)
    idx = (m[:, 0] * N + m[:, 1]) * N + m[:, 2]
    if lat.name == "bcc":  # -n = m + N h: the class of m + (N, 0, 0) when sum(h) is odd
        h = (-n - m) // N
        idx = idx + (np.mod(h.sum(1), 2) * N**3)
    return idx


@dataclass
class Modes:
    """Real negative modes of the ideal lattice, unit norm in the certificate's coordinates (u [m]; eta = eps x
    ell): bead part of mode k = weight_k pol_k (cos if kind_k == 0 else sin)(2 pi n_k . R_i / L), R_i the site of
    bead i (``half`` (K, 3): 2 R_i / a, integers, relative to bead 0's; a = L / cells); then ``strain`` (c, 3)
    the log-strains of the c negative cell modes (bead part zero).  Held this way, not as (count, K, 3) arrays:
    the ideal SC 30^3 lattice has 6 147 negative modes of 27 000 beads (4 GB as vectors)."""

    half: np.ndarray  # (K, 3) int
    cells: np.ndarray  # () int: N
    n: np.ndarray  # (M, 3) int, in _wave_numbers' range
    pol: np.ndarray  # (M, 3)
    kind: np.ndarray  # (M,) 0 cos, 1 sin
    weight: np.ndarray  # (M,)
    strain: np.ndarray  # (c, 3)

    @property
    def count(self) -> int:
        return len(self.n) + len(self.strain)

    def combine(self, g) -> tuple[np.ndarray, np.ndarray]:
        """sum_k g_k mode_k: (bead part (K, 3) [m], log-strains (3,)) for weights g (count,), by an inverse FFT
        on each sublattice's N^3 grid of sites (:meth:`combine_reference`: the same sum written out)."""
        g = np.asarray(g, dtype=np.float64)
        N, M = int(self.cells), len(self.n)
        half = np.asarray(self.half, dtype=np.int64)
        t = np.mod(half[:, 0], 2)  # sublattice: 0 corner sites, 1 body centres (BCC)
        m = np.mod((half - t[:, None]) // 2, N)
        n = np.asarray(self.n, dtype=np.int64)
        second = n[:, 0] >= N  # BCC's waves n + (N, 0, 0): -1 on the body centres
        nn = np.mod(n, N)
        idx = (nn[:, 0] * N + nn[:, 1]) * N + nn[:, 2]
        coef = (g[:M] * self.weight)[:, None] * self.pol * np.where(self.kind == 0, 1.0, -1j)[:, None]
        A = [np.zeros((N**3, 3), complex) for _ in range(2)]
        np.add.at(A[0], idx[~second], coef[~second])
        np.add.at(A[1], idx[second], coef[second])
        bead = np.zeros((len(half), 3))
        for sub in (0, 1):
            on = t == sub
            if not on.any():
                continue
            B = A[0] + A[1] if sub == 0 else A[0] - A[1]
            if sub == 1:  # exp(i 2 pi n . (1/2, 1/2, 1/2) / N) of the body centres' offset
                g3 = np.arange(N)
                s3 = (g3[:, None, None] + g3[None, :, None] + g3[None, None, :]).reshape(-1)
                B = B * np.exp(1j * np.pi * s3 / N)[:, None]
            u = np.fft.ifftn(B.reshape(N, N, N, 3), axes=(0, 1, 2)).real * N**3
            mi = m[on]
            bead[on] = u[mi[:, 0], mi[:, 1], mi[:, 2]]
        strain = g[M:] @ self.strain if len(self.strain) else np.zeros(3)
        return bead, np.asarray(strain, dtype=np.float64)

    def combine_reference(self, g) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`combine` as the plain sum over the modes (slow: K x count phases): its readable reference."""
        g = np.asarray(g, dtype=np.float64)
        M = len(self.n)
        ph = 2.0 * np.pi * (0.5 * np.asarray(self.half, dtype=np.float64)) @ (np.asarray(self.n).T / int(self.cells))
        T = np.where(np.asarray(self.kind)[None, :] == 0, np.cos(ph), np.sin(ph))
        bead = T @ ((g[:M] * self.weight)[:, None] * self.pol)
        strain = g[M:] @ self.strain if len(self.strain) else np.zeros(3)
        return bead, np.asarray(strain, dtype=np.float64)

    def arrays(self) -> dict:
        return {"half": self.half, "cells": self.cells, "n": self.n, "pol": self.pol, "kind": self.kind,
                "weight": self.weight, "strain": self.strain}


def _norm2(blocks: np.ndarray) -> np.ndarray:
    """Spectral norms of symmetric 3x3 blocks (P, 3, 3)."""
    if not len(blocks):
        return np.zeros(0)
    return np.abs(np.linalg.eigvalsh(0.5 * (blocks + np.transpose(blocks, (0, 2, 1))))).max(1)


@dataclass
class Spectrum:
    """What :func:`spectrum` found: ``values`` (n - 3,) ascending [N/m], the ideal lattice's spectrum without the
    translations; ``bound`` b [N/m] (|lambda_k(H) - values_k| <= b); ``scale`` [N/m] the state's mean diagonal
    bead stiffness; ``lattice``; ``modes`` (:class:`Modes`) the ideal lattice's modes below -(floor x scale + b)
    in the order kicks draw them (q classes in :func:`_wave_numbers`'s order, cos then sin, polarisations
    ascending; then the cell's); ``lowest`` (bead part (K, 3), log-strains (3,), strain fraction) the softest
    mode."""

    values: np.ndarray
    bound: float
    scale: float
    lattice: Lattice
    modes: Modes
    lowest: tuple


def spectrum(box, positions, radius: float, k: float, goal, floor: float, cell: bool = True, law=None, blocks=None):
    """The Bloch spectrum of the ideal lattice nearest the state (:func:`ideal_lattice`) with the Weyl bound to the
    state's own (module docstring), or None when the state is no such lattice or its contacts are not the
    lattice's.  ``floor``: the certificate's resolvable floor relative to the scale (the negative modes returned are
    those below -(floor x scale + b)).  Units and arguments as :func:`beadpress.engine.stability.hessian`;
    ``blocks``: the per-pair Hessian terms (``stability._pair_blocks``, which the certificate passes: that module
    owns the formula and calls this one)."""
    from beadpress.engine._kernels import neighbors as _nb
    from beadpress.engine._kernels.hessian import bead_blocks
    from beadpress.engine.contact import HERTZ

    law = HERTZ if law is None else law
    if blocks is None:
        raise TypeError("spectrum: blocks (the Hessian's per-pair terms) is required")

    box = np.asarray(box, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    lat = ideal_lattice(box, pos, radius)
    if lat is None:
        return None
    K = len(pos)
    reach = 2.0 * radius + 2.0 * float(np.abs(lat.offset).max(initial=0.0)) * math.sqrt(3.0)
    s = np.ascontiguousarray(np.mod(pos / box, 1.0))
    pi, pj, sh = _nb.build_pairs(s, box, reach * (1.0 + 1e-9))
    i, j = pi.astype(np.int64), pj.astype(np.int64)
    d = (s[j] + sh - s[i]) * box
    d0 = d - (lat.offset[j] - lat.offset[i])  # the same pair at the ideal sites
    terms = [blocks(dd, radius, k, box, K, goal, cell, law) for dd in (d, d0)]
    (Kp, C, E, ell), (Kp0, _, E0, _) = terms
    other = i != j  # a bead's contact with its own image adds nothing to H (its four blocks cancel)
    i, j, Kp, Kp0, d0 = i[other], j[other], Kp[other], Kp0[other], d0[other]
    if cell:
        C = C[other]
    live0 = np.abs(Kp0).reshape(len(Kp0), -1).max(1, initial=0.0) > 0
    Z = np.bincount(i[live0], minlength=K) + np.bincount(j[live0], minlength=K)
    if not len(Z) or Z.min() != Z.max() or Z[0] == 0:
        return None  # not every site has the same contacts: not the ideal lattice's
    # the state's scale: mean |diagonal| of its bead blocks
    D = bead_blocks(i, j, Kp, K)
    scale = float(np.abs(np.diagonal(D, axis1=1, axis2=2)).mean())
    scale = scale if scale > 0 else 1.0
    # the bound b on ||H - H0||_2
    dK = Kp - Kp0
    dD = bead_blocks(i, j, dK, K)
    w = _norm2(dK)
    rows = _norm2(dD) + np.bincount(i, w, minlength=K) + np.bincount(j, w, minlength=K)
    bound = float(rows.max(initial=0.0))
    cell_values = np.zeros(0)
    cell_vectors = np.zeros((3, 0))
    if cell:
        # the state's coupling H[u_r, eta_c] (+C at j, -C at i) is all of the difference: the ideal lattice's is
        # zero (inversion symmetry of a Bravais lattice), which the spectrum below assumes
        dC = C
        B = np.zeros((K, 3, 3))
        for c in range(9):
            a, b = divmod(c, 3)
            B[:, a, b] = (np.bincount(j, dC[:, a, b], minlength=K) - np.bincount(i, dC[:, a, b], minlength=K))
        B = B.reshape(3 * K, 3)
        dE = 0.5 * ((E - E0) + (E - E0).T)
        bound = max(bound, float(np.abs(np.linalg.eigvalsh(dE)).max())) + float(
            math.sqrt(max(float(np.linalg.eigvalsh(B.T @ B).max()), 0.0)))
        cell_values, cell_vectors = np.linalg.eigh(0.5 * (E0 + E0.T))
    # the dynamical matrices of the ideal lattice from bead 0's contacts
    at0 = live0 & ((i == 0) | (j == 0))
    dv = np.where((i[at0] == 0)[:, None], d0[at0], -d0[at0])  # from bead 0 to its partner
    K0 = Kp0[at0]
    n = _wave_numbers(lat)
    q = 2.0 * math.pi * n / box
    Dq = np.einsum("qp,pab->qab", 1.0 - np.cos(q @ dv.T), K0)
    lam, vec = np.linalg.eigh(0.5 * (Dq + np.transpose(Dq, (0, 2, 1))))
    values = np.sort(np.concatenate([lam[1:].ravel(), cell_values]))
    # translations are q = 0 (class 0); its three zeros are not in values
    thr = floor * scale + bound
    conj = _conjugate(lat, n)
    sel_n, sel_pol, sel_kind, sel_w = [], [], [], []
    for c in np.flatnonzero((lam < -thr).any(1)):
        cc = conj[c]
        if cc < c or c == 0:
            continue  # the pair {q, -q} is listed once, at its first class
        for p in np.flatnonzero(lam[c] < -thr):
            e = vec[c][:, p]
            e = e if e[np.argmax(np.abs(e))] > 0 else -e  # a sign of its own, not LAPACK's
            for kind in ((0,) if cc == c else (0, 1)):
                sel_n.append(n[c])
                sel_pol.append(e)
                sel_kind.append(kind)
                sel_w.append(math.sqrt((1.0 if cc == c else 2.0) / K))
    strain = np.zeros((0, 3))
    if cell:
        neg = cell_values < -thr
        strain = (cell_vectors[:, neg] / ell[:, None]).T
    modes = Modes(lat.half, np.array(lat.cells), np.array(sel_n, dtype=np.int64).reshape(-1, 3),
                  np.array(sel_pol).reshape(-1, 3), np.array(sel_kind, dtype=np.int64),
                  np.array(sel_w, dtype=np.float64), strain)
    # the softest mode: the lowest of the waves (its first class in order) or of the cell
    cq = np.argmin(np.where(np.arange(len(lam)) == 0, np.inf, lam[:, 0]))
    if cell and len(cell_values) and cell_values[0] < lam[cq, 0]:
        lowest = (np.zeros((K, 3)), cell_vectors[:, 0] / ell, 1.0)
    else:
        e = vec[cq][:, 0]
        e = e if e[np.argmax(np.abs(e))] > 0 else -e
        cc = conj[cq]
        one = Modes(lat.half, np.array(lat.cells), n[cq][None], e[None], np.zeros(1, dtype=np.int64),
                    np.array([math.sqrt((1.0 if cc == cq else 2.0) / K)]), np.zeros((0, 3)))
        lowest = (one.combine(np.ones(1))[0], np.zeros(3), 0.0)
    return Spectrum(values, bound, scale, lat, modes, lowest)
