"""The cubic axes of a body-centred crystal in a periodic cell, in any orientation, from its Bragg peaks.

A cI16 crystal (and BCC, its parent) has its strongest reflections in the 12 {220} vectors of its cubic cell
(edge A; the BCC {110}).  They are found among the reciprocal vectors of the periodic cell, q = 2 pi inv(m)^T n
(n integer), whose length lies within ``SHELL_TOL`` (2 %, several times a collapsed cell's strain) of 2 pi sqrt(8) / A:

1. every such q (one of each +-q pair) is scored with S(q)/N = |sum_j exp(i q.r_j)|^2 / N^2 over a fixed,
   evenly strided subsample of at most ``SUBSAMPLE`` beads (the peaks stand out at ~1 against ~1/M);
2. the best ``KEEP`` are scored again with every bead;
3. g1 is the strongest, g2 the strongest at right angles to it (|cos| < 0.1) with at least a quarter of its
   intensity: (2, 2, 0) and (2, -2, 0) in cubic indices, so g1 + g2 and g1 - g2 lie along two cubic axes
   and their cross product along the third.

Deterministic (no random numbers, no clocks); ``None`` where the cell has no such pair of peaks.  Used only
where the reflections along the cell vectors do not confirm cI16 (a cell whose cubic axes are rotated).
"""

from __future__ import annotations

import itertools

import numpy as np

SHELL_TOL = 0.02
SUBSAMPLE = 256
KEEP = 64


def _intensity(pos: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """S(q)/N = |sum_j exp(i q.r_j)|^2 / N^2 for every row of qs (M, 3) [1/m] over the beads pos (N, 3) [m]."""
    out = np.empty(len(qs))
    for a in range(0, len(qs), 256):
        ph = pos @ qs[a:a + 256].T
        out[a:a + 256] = (np.cos(ph).sum(0) ** 2 + np.sin(ph).sum(0) ** 2) / len(pos) ** 2
    return out


def cubic_axes(m: np.ndarray, pos: np.ndarray, a_cubic: float) -> np.ndarray | None:
    """(3, 3) rows: unit vectors along the cubic axes of the body-centred crystal filling the cell with row
    vectors m (3, 3) [m] and beads pos (K, 3) [m], cubic edge a_cubic [m]; None if no {220} pair is found."""
    inv_t = np.linalg.inv(m).T
    q0 = 2 * np.pi * np.sqrt(8.0) / a_cubic
    hmax = np.floor(q0 * (1 + SHELL_TOL) * np.linalg.norm(m, axis=1) / (2 * np.pi)).astype(int)
    grids = np.meshgrid(*(np.arange(-h, h + 1) for h in hmax), indexing="ij")
    nvec = np.stack([g.ravel() for g in grids], 1)
    # one of each +-q pair: the first non-zero index positive
    first = np.where(nvec[:, 0] != 0, nvec[:, 0], np.where(nvec[:, 1] != 0, nvec[:, 1], nvec[:, 2]))
    nvec = nvec[first > 0]
    qs = 2 * np.pi * nvec @ inv_t
    qn = np.linalg.norm(qs, axis=1)
    qs = qs[np.abs(qn / q0 - 1) <= SHELL_TOL]
    if len(qs) < 2:
        return None
    sub = pos[:: max(1, len(pos) // SUBSAMPLE)]
    s_sub = _intensity(sub, qs)
    best = qs[np.argsort(-s_sub, kind="stable")[:KEEP]]
    s = _intensity(pos, best)
    order = np.argsort(-s, kind="stable")
    best, s = best[order], s[order]
    g1 = best[0]
    for g2, s2 in zip(best[1:], s[1:]):
        if s2 < 0.25 * s[0]:
            break
        c = abs(g1 @ g2) / (np.linalg.norm(g1) * np.linalg.norm(g2))
        if c < 0.1:
            x = g1 + g2
            y = g1 - g2
            x /= np.linalg.norm(x)
            y -= (y @ x) * x
            y /= np.linalg.norm(y)
            return np.array([x, y, np.cross(x, y)])
    return None


def family_vectors(fam: str) -> np.ndarray:
    """(M, 3) float: every permutation and sign choice of the cubic indices of ``fam`` (e.g. "310"), sorted."""
    hkl = [int(c) for c in fam]
    return np.array(sorted({tuple(np.array(p) * sg) for p in itertools.permutations(hkl)
                            for sg in itertools.product((1, -1), repeat=3)}), dtype=float)


def reflections(m: np.ndarray, pos: np.ndarray, a_cubic: float, axes: np.ndarray, families) -> dict:
    """{family: largest S(q)/N over the family} for cubic families such as "310" (every permutation and sign),
    q = (2 pi / a_cubic) (h e_1 + k e_2 + l e_3) with e = rows of ``axes``, each taken to the nearest reciprocal
    vector of the cell (q . m_a = 2 pi n_a, n_a integer)."""
    out = {}
    for fam in families:
        q = 2 * np.pi / a_cubic * family_vectors(fam) @ axes
        nvec = np.round(q @ m.T / (2 * np.pi))
        nvec = nvec[np.any(nvec != 0, axis=1)]
        out[fam] = float(_intensity(pos, 2 * np.pi * nvec @ np.linalg.inv(m).T).max()) if len(nvec) else 0.0
    return out
