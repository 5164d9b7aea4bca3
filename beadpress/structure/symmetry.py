"""Global space group with a hard time limit (moyopy in a child process), after folding large cells.

``space_group(box, positions)`` returns the International Tables number or None when the search is not
reliable: too many beads even after folding, no symmetry found within the tolerance, or the child process
exceeded its time limit (it is killed; a symmetry search never hangs the caller).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from scipy.spatial import cKDTree

from ._box import box_matrix, check_positions

#: space groups accepted as "the symmetry of class X": the ideal structure's group and the groups it has
#: under a homogeneous (tetragonal / orthorhombic / trigonal) strain of the cell.
EXPECTED_GROUPS = {
    "sc": {221, 123, 47, 166, 12, 10, 2},  # Pm-3m; P4/mmm, Pmmm, R-3m, C2/m, P2/m, P-1
    "bcc": {229, 139, 71, 166, 12, 2},  # Im-3m; I4/mmm (Bain path), Immm, R-3m, C2/m, P-1
    "fcc": {225, 139, 69, 166, 12, 2},  # Fm-3m; I4/mmm (Bain path), Fmmm, R-3m, C2/m, P-1
    "hcp": {194, 63, 12, 15, 11, 2},  # P6_3/mmc; Cmcm, C2/m, C2/c, P2_1/m, P-1
    "sh": {191, 65, 47, 12, 10, 2},  # P6/mmm; Cmmm, Pmmm, C2/m, P2/m, P-1
    "ci16": {220, 122, 161, 43, 9},  # I-43d; I-42d, R3c, Fdd2, Cc
}


_CHILD = r"""
import json, sys
import moyopy
d = json.load(sys.stdin)
cell = moyopy.Cell(d["lattice"], d["frac"], [1] * len(d["frac"]))
try:
    ds = moyopy.MoyoDataset(cell, symprec=d["symprec"])
    print(json.dumps({"number": int(ds.number)}))
except Exception as e:
    print(json.dumps({"number": None, "error": str(e)}))
"""


def _fold(m: np.ndarray, frac: np.ndarray, tol_frac: np.ndarray, max_n: int = 64):
    """Fold a supercell onto its smallest periodic sub-cell along each cell vector.

    A translation by m_a / n (n dividing the number of beads) is a lattice translation when every bead maps
    onto a bead within ``tol_frac`` (fractional, per axis).  Returns (m_folded, frac_folded).
    """
    for a in range(3):
        k = len(frac)
        tree = cKDTree(np.mod(frac, 1.0), boxsize=1.0 + 1e-12)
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
            d, _ = tree.query(np.mod(frac + t, 1.0), distance_upper_bound=bound)
            if np.isfinite(d).all():
                keep = np.mod(frac[:, a], 1.0) < 1.0 / n - 1e-9
                # shift so that no bead sits on the fold boundary
                sub = frac[keep].copy()
                if len(sub) * n != k:
                    shift = 0.5 / n - np.median(np.mod(frac[:, a], 1.0 / n))
                    fr = frac.copy()
                    fr[:, a] = np.mod(fr[:, a] + shift, 1.0)
                    keep = fr[:, a] < 1.0 / n
                    sub = fr[keep]
                    if len(sub) * n != k:
                        continue
                sub[:, a] *= n
                frac = sub
                m = m.copy()
                m[a] /= n
                break
    return m, frac


def space_group(box, positions, *, symprec: float | None = None, timeout: float = 5.0, max_beads: int = 4096):
    """Space-group number (1-230) of the periodic cell, or None where not reliable (see module docstring).

    box: (3,) or 3x3 (rows = lattice vectors); positions: (K, 3) absolute.  ``symprec`` is an absolute
    length (default 1 % of the median nearest-neighbour distance); ``timeout`` in seconds of wall time.
    """
    return space_group_status(box, positions, symprec=symprec, timeout=timeout, max_beads=max_beads)[0]


def space_group_status(box, positions, *, symprec=None, timeout: float = 5.0, max_beads: int = 4096):
    """(number or None, status): status "ok", "free boundaries", "not periodic on a sub-cell" (more than
    ``max_beads`` beads remain after folding, i.e. the big cell has no translation symmetry within
    ``symprec`` beyond its own vectors -- noise or defects), "timeout" or "failed"."""
    m = box_matrix(box)
    if m is None:
        return None, "free boundaries"
    pos = check_positions(positions)
    frac = np.mod(pos @ np.linalg.inv(m), 1.0)
    if symprec is None:
        d, _ = cKDTree(np.mod(frac, 1.0) @ m).query(np.mod(frac, 1.0) @ m, 2)
        dn = float(np.median(d[:, 1])) if len(pos) > 1 else float(np.min(np.linalg.norm(m, axis=1)))
        symprec = 0.01 * dn
    if len(frac) > max_beads:
        lengths = np.linalg.norm(m, axis=1)
        m, frac = _fold(m, frac, symprec / lengths)
        if len(frac) > max_beads:
            return None, "not periodic on a sub-cell"
    payload = json.dumps({"lattice": m.tolist(), "frac": frac.tolist(), "symprec": float(symprec)})
    try:
        out = subprocess.run(
            [sys.executable, "-c", _CHILD], input=payload, capture_output=True, text=True, timeout=timeout
        )
        res = json.loads(out.stdout.strip().splitlines()[-1])
    except subprocess.TimeoutExpired:
        return None, "timeout"
    except (ValueError, IndexError, OSError):
        return None, "failed"
    n = res.get("number")
    return n, ("ok" if n is not None else "failed")
