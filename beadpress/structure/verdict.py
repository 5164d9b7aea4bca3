"""Whole-cell verdict: "defect-free X", "defective X", "mixed X + Y", or "amorphous".

Rules (fractions f_c from :class:`~beadpress.structure.classify.Classifier`, X the most frequent crystal
class):

* ``amorphous``        -- all crystal classes together hold less than AMORPHOUS_MAX (30 %) of the beads
  and the cell has no space-group symmetry beyond P1 / P-1 (or it could not be determined);
* ``other crystal``    -- as amorphous, but the whole cell has a space group >= 3: an ordered structure
  outside the six classes (e.g. the cI8, I-43m, 8c (x, x, x) distortion of SC found in compressed SC);
* ``mixed X + Y [+ Z]`` -- at least one more crystal class with f >= MIXED_MIN (0.15), listed by
  decreasing fraction;
* ``defect-free X``    -- f_X >= DEFECT_FREE_MIN (0.999), at most one grain of X, and the global space
  group (where it could be determined, see :mod:`.symmetry`) is one of ``EXPECTED_GROUPS[X]``; a cell too
  big for the search that does not fold onto a sub-cell (noise, defects) is not defect-free either;
* ``defective X``      -- otherwise.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from ._box import box_matrix, check_positions
from ._references import CLASSES, CRYSTAL_CLASSES
from .classify import Classifier
from .symmetry import EXPECTED_GROUPS, space_group_status

AMORPHOUS_MAX = 0.30
MIXED_MIN = 0.15
DEFECT_FREE_MIN = 0.999

DISPLAY = {"sc": "sc", "bcc": "bcc", "fcc": "fcc", "hcp": "hcp", "sh": "sh", "ci16": "cI16", "other": "other"}

#: cubic cI16 reflection families, forbidden in BCC (h + k + l odd or not all-even in BCC units)
CI16_FAMILIES = ("310", "211", "332")


@dataclasses.dataclass
class Verdict:
    """What structure a cell is.

    phase: e.g. "defect-free cI16", "defective bcc", "mixed fcc + bcc", "amorphous", "other crystal".
    fractions: {class: fraction of beads} for all 7 classes.
    grains: {class: [grain sizes in beads, largest first]} for the 6 crystal classes.
    space_group: International Tables number of the whole periodic cell, or None if not determined.
    ci16_signal: mean over the {310}, {211}, {332} families of the largest normalised structure factor
        S(q)/N = |sum_j exp(i q.r_j)|^2 / N^2 in the family (0 for BCC, ~0.1-0.3 for cI16, ~1/N for noise).
    ci16_reflections: {family: that largest S(q)/N}.
    n_beads: number of beads K.
    labels, codes, grain_ids: (K,) per-bead class names, class indices into CLASSES, grain indices (-1: none)
        (not part of ``to_dict``).
    """

    phase: str
    fractions: dict
    grains: dict
    space_group: int | None
    ci16_signal: float
    ci16_reflections: dict
    n_beads: int
    labels: np.ndarray = dataclasses.field(repr=False, default=None)
    codes: np.ndarray = dataclasses.field(repr=False, default=None)
    grain_ids: np.ndarray = dataclasses.field(repr=False, default=None)

    @property
    def dominant(self) -> str:
        return max(CRYSTAL_CLASSES, key=lambda c: self.fractions[c])

    def to_dict(self) -> dict:
        return {
            "phase": self.phase,
            "fractions": {k: round(float(v), 6) for k, v in self.fractions.items()},
            "grains": {k: list(v) for k, v in self.grains.items()},
            "space_group": self.space_group,
            "ci16_signal": round(float(self.ci16_signal), 6),
            "ci16_reflections": {k: round(float(v), 6) for k, v in self.ci16_reflections.items()},
            "n_beads": self.n_beads,
        }

    def summary(self) -> str:
        """One-line human summary, e.g. "defect-free cI16 (100.0 % cI16, 1 grain)"."""
        if self.phase in ("amorphous", "other crystal"):
            parts = [f"{100 * self.fractions['other']:.1f} % other"]
            ng = sum(len(v) for v in self.grains.values())
        else:
            shown = [c for c in sorted(CRYSTAL_CLASSES, key=lambda c: -self.fractions[c]) if self.fractions[c] >= MIXED_MIN]
            shown = shown or [self.dominant]
            parts = [f"{100 * self.fractions[c]:.1f} % {DISPLAY[c]}" for c in shown]
            ng = sum(len(self.grains[c]) for c in shown)
        parts.append(f"{ng} grain" + ("" if ng == 1 else "s"))
        if self.space_group is not None:
            parts.append(f"space group {self.space_group}")
        return f"{self.phase} ({', '.join(parts)})"


def ci16_structure_factor(box, positions) -> dict:
    """Normalised structure factor S(q)/N = |sum_j exp(i q.r_j)|^2 / N^2 at the cubic cI16 reflections.

    The cubic cell is assumed aligned with the box axes (as for a cell compressed from a box-aligned BCC
    crystal) with edge A = (16 V / N)^(1/3) (16 beads per cubic cell of volume A^3).  For every permutation
    and sign choice of (h, k, l) in the families {310}, {211}, {332}, q = 2 pi (h, k, l) / A is rounded to
    the nearest reciprocal vector of the periodic box.  Returns {family: largest S/N over the family}.
    O(N) per reflection.
    """
    m = box_matrix(box)
    pos = check_positions(positions)
    if m is None:
        return {f: 0.0 for f in CI16_FAMILIES}
    n = len(pos)
    vol = abs(np.linalg.det(m))
    a = (16.0 * vol / n) ** (1.0 / 3.0)
    out = {}
    for fam in CI16_FAMILIES:
        hkl = np.array([int(c) for c in fam], dtype=float)
        qs = set()
        for perm in set(itertools.permutations(hkl)):
            for signs in itertools.product((1, -1), repeat=3):
                qs.add(tuple(np.array(perm) * signs))
        qs = np.array(sorted(qs))
        # integer reciprocal coordinates in the box basis: q = 2 pi inv(m) @ nvec  <=>  nvec = m @ q / (2 pi)
        nvec = np.round((qs / a) @ m.T)
        qv = 2.0 * np.pi * nvec @ np.linalg.inv(m).T
        best = 0.0
        for q in qv:
            if not np.any(q):
                continue
            phase = pos @ q
            s = (np.cos(phase).sum() ** 2 + np.sin(phase).sum() ** 2) / n**2
            best = max(best, float(s))
        out[fam] = best
    return out


def _phase(fr: dict, grains: dict, sg, broken: bool = False) -> str:
    order = sorted(CRYSTAL_CLASSES, key=lambda c: -fr[c])
    x = order[0]
    if sum(fr[c] for c in CRYSTAL_CLASSES) < AMORPHOUS_MAX:
        return "other crystal" if (sg is not None and sg >= 3) else "amorphous"
    others = [c for c in order[1:] if fr[c] >= MIXED_MIN]
    if others:
        return "mixed " + " + ".join(DISPLAY[c] for c in [x, *others])
    sym_ok = (sg in EXPECTED_GROUPS[x]) if sg is not None else not broken
    if fr[x] >= DEFECT_FREE_MIN and len(grains[x]) <= 1 and sym_ok:
        return f"defect-free {DISPLAY[x]}"
    return f"defective {DISPLAY[x]}"


def identify(
    box,
    positions,
    *,
    symmetry: bool = True,
    symmetry_timeout: float = 5.0,
    max_symmetry_beads: int = 4096,
    classifier: Classifier | None = None,
) -> Verdict:
    """Classify every bead and give the verdict for the whole cell (see module docstring).

    box: None (free cluster), (3,) orthorhombic lengths or 3x3 matrix (rows = lattice vectors);
    positions: (K, 3) absolute coordinates, same length unit.  The space group is searched (moyopy, in a
    child process killed after ``symmetry_timeout`` s) only when a crystal class holds >= 99.9 % of the beads
    or when the cell looks amorphous (to tell an unknown crystal from a glass), and the cell has at most
    ``max_symmetry_beads`` beads after folding.
    """
    cls = classifier or Classifier()
    cls.compute(box, positions)
    fr = cls.fractions
    grains = cls.grains
    x = max(CRYSTAL_CLASSES, key=lambda c: fr[c])
    sg, status = None, "not searched"
    disordered = sum(fr[c] for c in CRYSTAL_CLASSES) < AMORPHOUS_MAX
    if symmetry and box is not None and (fr[x] >= DEFECT_FREE_MIN or disordered):
        sg, status = space_group_status(box, positions, timeout=symmetry_timeout, max_beads=max_symmetry_beads)
    refl = ci16_structure_factor(box, positions)
    return Verdict(
        phase=_phase(fr, grains, sg, status == "not periodic on a sub-cell"),
        fractions=fr,
        grains=grains,
        space_group=sg,
        ci16_signal=float(np.mean(list(refl.values()))),
        ci16_reflections=refl,
        n_beads=len(cls.labels),
        labels=cls.labels,
        codes=cls.codes,
        grain_ids=cls.grain_ids,
    )


def phase_summary(box, positions) -> tuple:
    """(phase, fractions) for ``summary.json``: phase as in :func:`identify`, fractions {class: float}."""
    v = identify(box, positions)
    return v.phase, {k: float(v.fractions[k]) for k in CLASSES}
