"""Global space group of a periodic cell: fold onto the smallest periodic sub-cell, then moyopy in-process.

``space_group(box, positions)`` returns the International Tables number or None where the search is not made:
free boundaries, or more than ``max_beads`` beads left after folding (the big cell has no translation symmetry
within the tolerance beyond its own cell vectors: noise or defects) -- except a cell of at most
MAX_SUPERCELL_BEADS beads that has another lattice translation (a centred supercell), which moyopy gets whole.
The work is bounded by size, never by
time: folding is O(N log N) per trial divisor, and moyopy only ever sees at most ``max_beads`` beads, so the
answer is the same on an idle and on a loaded machine.  moyopy is called in this process (no child process,
nothing read from the working directory).

``symmetry(box, positions)`` gives the whole description: number, Hermann-Mauguin symbol, Pearson symbol
(lattice system + centring + beads in the conventional cell, from moyopy), beads per primitive cell.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys

import numpy as np
from scipy.spatial import cKDTree

from . import _parallel
from ._box import box_matrix, check_positions

#: space groups accepted as "the symmetry of class X": the ideal structure's group and the groups it has
#: under a homogeneous (tetragonal / orthorhombic / trigonal / monoclinic) strain of the cell.
EXPECTED_GROUPS = {
    "sc": {221, 123, 47, 166, 12, 10, 2},  # Pm-3m; P4/mmm, Pmmm, R-3m, C2/m, P2/m, P-1
    "bcc": {229, 139, 71, 166, 12, 2},  # Im-3m; I4/mmm (Bain path), Immm, R-3m, C2/m, P-1
    "fcc": {225, 139, 69, 166, 12, 2},  # Fm-3m; I4/mmm (Bain path), Fmmm, R-3m, C2/m, P-1
    "hcp": {194, 63, 12, 15, 11, 2},  # P6_3/mmc; Cmcm, C2/m, C2/c, P2_1/m, P-1
    "sh": {191, 65, 47, 12, 10, 2},  # P6/mmm; Cmmm, Pmmm, C2/m, P2/m, P-1
    "ci16": {220, 122, 161, 43, 9},  # I-43d; I-42d, R3c, Fdd2, Cc
    "ci8": {217, 121, 160, 44, 8},  # I-43m; I-42m, R3m, Imm2, Cm
}

#: largest cell (after folding) handed to moyopy: its cost grows about quadratically (0.2 s for 864 beads,
#: 1 s for 2048, 3 s for 4000 on this machine), so this bounds the work of a verdict by size
MAX_BEADS = 2048
#: a cell of up to this many beads that does not fold along its cell vectors but has some other lattice
#: translation (a centred supercell) is still handed to moyopy whole
MAX_SUPERCELL_BEADS = 4096
#: default tolerance of the symmetry search and of the folding: this fraction of the median nearest-neighbour
#: distance (an absolute length, the same for every run)
SYMPREC_REL = 0.01


@dataclasses.dataclass(frozen=True)
class Symmetry:
    """Space group of a periodic cell (see module docstring).

    number: International Tables number (1-230) or None; symbol: short Hermann-Mauguin symbol without
    spaces, e.g. "P4_2/mnm"; pearson: e.g. "tP8"; beads_primitive: beads per primitive cell; status: "ok",
    "free boundaries", "not periodic on a sub-cell" or "failed"; beads_searched: beads in the folded cell.
    """

    number: int | None
    symbol: str | None
    pearson: str | None
    beads_primitive: int | None
    status: str
    beads_searched: int = 0


def _boundary_shift(x: np.ndarray, period: float) -> float:
    """Shift that puts the slab boundary in the middle of the widest empty gap of x mod period."""
    r = np.sort(np.mod(x, period))
    if len(r) < 2:
        return 0.0
    gaps = np.diff(np.concatenate([r, [r[0] + period]]))
    k = int(np.argmax(gaps))
    mid = r[k] + gaps[k] / 2.0
    return float(period - np.mod(mid, period))  # mid -> 0 (mod period)


def _fold(m: np.ndarray, frac: np.ndarray, tol_frac: np.ndarray, max_n: int = 64):
    """Fold a supercell onto its smallest periodic sub-cell along each cell vector.

    A translation by m_a / n (n dividing the number of beads) is a lattice translation when every bead maps
    onto a bead within ``tol_frac`` (fractional, per axis).  The beads are first shifted along a so that the
    sub-cell boundary lies in the widest empty gap of the coordinates (modulo 1/n): a bead wrapped just below 1
    (= just below 0) is then counted in the right slab.  Returns (m_folded, frac_folded).
    """
    frac = np.mod(frac, 1.0)
    workers = _parallel.n_threads()
    for a in range(3):
        k = len(frac)
        # (the tree's layout changes how fast it is built and searched, never the distances found)
        tree = cKDTree(frac, boxsize=1.0 + 1e-12, balanced_tree=False, compact_nodes=False)
        bound = float(np.max(tol_frac)) * 3
        probe = frac[:: max(1, k // 64)]
        for n in range(max_n, 1, -1):
            if k % n:
                continue
            t = np.zeros(3)
            t[a] = 1.0 / n
            d, _ = tree.query(np.mod(probe + t, 1.0), distance_upper_bound=bound)
            if not np.isfinite(d).all():
                continue
            d, _ = tree.query(np.mod(frac + t, 1.0), distance_upper_bound=bound, workers=workers)
            if not np.isfinite(d).all():
                continue
            fr = frac.copy()
            fr[:, a] = np.mod(fr[:, a] + _boundary_shift(fr[:, a], 1.0 / n), 1.0)
            keep = fr[:, a] < 1.0 / n
            if keep.sum() * n != k:
                continue
            sub = fr[keep]
            sub[:, a] = np.mod(sub[:, a] * n, 1.0)
            frac = sub
            m = m.copy()
            m[a] /= n
            break
    return m, frac


@contextlib.contextmanager
def _quiet_stderr():
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # no real stderr (e.g. captured): nothing to silence
        yield
        return
    sys.stderr.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def _has_translation(frac: np.ndarray, tol_frac: np.ndarray) -> bool:
    """Whether some translation r_j - r_0 (j != 0) maps every bead onto a bead within ``tol_frac``.

    O(N * 64) probe queries first (64 beads), the full check only for the candidates that survive.
    """
    k = len(frac)
    if k < 2:
        return False
    tree = cKDTree(frac, boxsize=1.0 + 1e-12)
    bound = float(np.max(tol_frac)) * 3
    probe = frac[:: max(1, k // 64)]
    cand = np.mod(frac[1:] - frac[0], 1.0)
    q = np.mod(probe[None, :, :] + cand[:, None, :], 1.0).reshape(-1, 3)
    d, _ = tree.query(q, distance_upper_bound=bound)
    ok = np.isfinite(d.reshape(len(cand), len(probe))).all(axis=1)
    for t in cand[ok]:
        d, _ = tree.query(np.mod(frac + t, 1.0), distance_upper_bound=bound)
        if np.isfinite(d).all():
            return True
    return False


def _nn_median(m: np.ndarray, frac: np.ndarray) -> float:
    from ._box import knn

    d, _, _ = knn(m, frac @ m, 1)
    return float(np.median(d[:, 0]))


def symmetry(box, positions, *, symprec: float | None = None, max_beads: int = MAX_BEADS) -> Symmetry:
    """Space group, symbol, Pearson symbol and beads per primitive cell of a periodic cell.

    box: (3,) or 3x3 (rows = lattice vectors, either handedness); positions: (K, 3) absolute, same unit.
    ``symprec``: absolute length (default SYMPREC_REL times the median nearest-neighbour distance).
    """
    import moyopy

    m = box_matrix(box)
    if m is None:
        return Symmetry(None, None, None, None, "free boundaries")
    pos = check_positions(positions)
    if np.linalg.det(m) < 0:  # left-handed cell (e.g. axes permuted): the same lattice, right-handed
        m = -m
    frac = np.mod(pos @ np.linalg.inv(m), 1.0)
    if symprec is None:
        symprec = SYMPREC_REL * _nn_median(m, frac) if len(pos) > 1 else SYMPREC_REL * float(
            np.min(np.linalg.norm(m, axis=1)))
    if len(frac) > max_beads:
        tol = symprec / np.linalg.norm(m, axis=1)
        m, frac = _fold(m, frac, tol)
        tol = symprec / np.linalg.norm(m, axis=1)
        if len(frac) > max_beads and not (len(frac) <= MAX_SUPERCELL_BEADS and _has_translation(frac, tol)):
            return Symmetry(None, None, None, None, "not periodic on a sub-cell", len(frac))
    try:
        cell = moyopy.Cell(m.tolist(), frac.tolist(), [1] * len(frac))
        with _quiet_stderr():  # moyopy's Rust core prints notes on supercells straight to stderr
            ds = moyopy.MoyoDataset(cell, symprec=float(symprec))
        number = int(ds.number)
        symbol = moyopy.SpaceGroupType(number).hm_short.replace(" ", "")
        pearson = str(ds.pearson_symbol)
        n_prim = len(ds.prim_std_cell.numbers)
    except Exception:
        return Symmetry(None, None, None, None, "failed", len(frac))
    return Symmetry(number, symbol, pearson, n_prim, "ok", len(frac))


def space_group(box, positions, *, symprec: float | None = None, max_beads: int = MAX_BEADS):
    """Space-group number (1-230) of the periodic cell, or None where not determined (see module docstring).

    box: (3,) or 3x3 (rows = lattice vectors); positions: (K, 3) absolute.  ``symprec`` is an absolute
    length (default 1 % of the median nearest-neighbour distance).
    """
    return symmetry(box, positions, symprec=symprec, max_beads=max_beads).number


def space_group_status(box, positions, *, symprec=None, max_beads: int = MAX_BEADS):
    """(number or None, status): status "ok", "free boundaries", "not periodic on a sub-cell" (more than
    ``max_beads`` beads remain after folding) or "failed"."""
    s = symmetry(box, positions, symprec=symprec, max_beads=max_beads)
    return s.number, s.status
