"""Whole-cell verdict: "defect-free X", "defective X", "polycrystalline X", "mixed X + Y", "defect-free dhcp",
"ordered crystal ...", "other crystal", "amorphous" or "amorphous (local X-like order NN %)".

Rules (fractions f_c from :class:`~beadpress.structure.classify.Classifier`, X the most frequent crystal
class; long-range order and the space group from :mod:`._order` and :mod:`.symmetry`; grains from
:mod:`.grains`):

* cI16 is claimed only where the long-range order agrees: the cell's space group is one of
  ``EXPECTED_GROUPS["ci16"]``, or its cI16 reflections ({310}, {211}, {332}) reach CI16_CONFIRM (half) of
  those of ideal cI16 with the same x and the cell is not an ordered one with an inversion centre (I-43d and
  its subgroups have none).  Where the cell as a whole does not confirm it (it is not one cI16 crystal), every
  cI16 grain of at least CI16_GRAIN_MIN cI16 beads is tested on its own: its beads' reflections along the
  grain's own cubic axes (its mean orientation), against the same half of ideal cI16's.  cI16 beads not
  confirmed count as "other", or as bcc in a cell that is at least half BCC where they pass the tests
  against the BCC references.
* In an ordered cell (space group >= 3, or fewer beads per primitive cell than in the cell: an ordered crystal
  without noise beyond the 1 % tolerance), beads matched
  only to the strongly noisy references (4-6 % noise) count as "other", unless they are FCC/HCP beads whose
  own 12-neighbour shell fits the template within CP_RMSD_MAX (beads next to a stacking fault).
* Order: the cell's largest Bragg peak S/N above max(0.05, 60/N) (``bragg_order``), or a space group that shows
  order (number >= 3, or a supercell of a smaller primitive cell), or grains holding GRAIN_ORDER_MIN (half)
  of the beads (a polycrystal: its grains are too small for a cell-wide peak).  ``long_range_order`` is any of
  the three; a verdict other than "amorphous ..." always has it.
* ``amorphous``        -- the crystal classes together hold less than AMORPHOUS_MAX (30 %) of the beads and
  there is neither a Bragg peak nor an ordered space group;
* ``ordered crystal tP8 (P4_2/mnm, 136)`` -- as amorphous, but ordered by its space group: an ordered
  structure outside the seven crystal classes, named by its Pearson symbol, Hermann-Mauguin symbol and number;
* ``other crystal``    -- as amorphous, but with a Bragg peak and no space group (noise or defects);
* ``amorphous (local X-like order NN %)`` -- at least 30 % crystal beads, but no order (no Bragg peak, no
  ordered space group, grains holding less than half the cell, no grain of X holding DOMINANT_MIN of it): a
  disordered packing whose beads have X-like neighbourhoods (NN = f_X);
* ``defect-free dhcp`` / ``defective dhcp`` -- fcc and hcp each >= DHCP_MIN of the beads and most close-packed
  beads between layers of the other kind (ABAC stacking; defect-free as for X below, space group of hcp's);
* ``mixed X + Y [+ Z]`` -- at least one more crystal class with f >= MIXED_MIN (0.15), listed by
  decreasing fraction;
* ``polycrystalline X`` -- at least two grains of X each holding POLY_MIN (5 %) of the beads, with distinct
  orientations (misorientation above the grain threshold; grains of one orientation separated by faults are
  one);
* ``defect-free X``    -- f_X >= DEFECT_FREE_MIN (0.999), at most one grain of X, and the global space
  group (where it could be determined, see :mod:`.symmetry`) is one of ``EXPECTED_GROUPS[X]``; a cell too
  big for the search that does not fold onto a sub-cell (noise, defects) is not defect-free either;
* ``defective X``      -- otherwise, with a Bragg peak, an ordered space group or a dominant grain of X
  (DOMINANT_MIN of the beads); without them "amorphous (local X-like order NN %)".
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import _axes, _parallel
from . import reference as R
from . import symmetry as _sym
from ._box import box_matrix, check_positions
from ._order import has_long_range_order, structure_factor_peak
from ._orient import orientations
from ._references import CLASSES, CRYSTAL_CLASSES, NOISY_REFERENCE_LEVELS, tables
from ._templates import CP_RMSD_MAX
from .classify import Classifier
from .grains import single_grain
from .symmetry import EXPECTED_GROUPS, Symmetry

AMORPHOUS_MAX = 0.30
MIXED_MIN = 0.15
DEFECT_FREE_MIN = 0.999
#: cI16 is confirmed by its reflections when their mean reaches this fraction of ideal cI16's (same x)
CI16_CONFIRM = 0.5
#: the centrosymmetric space groups (International Tables numbers)
CENTROSYMMETRIC = frozenset([2, *range(10, 16), *range(47, 75), *range(83, 89), *range(123, 143), 147, 148,
                             *range(162, 168), 175, 176, *range(191, 195), *range(200, 207), *range(221, 231)])

DISPLAY = {"sc": "sc", "bcc": "bcc", "fcc": "fcc", "hcp": "hcp", "sh": "sh", "ci16": "cI16", "ci8": "cI8",
           "other": "other"}

#: the cubic axes are looked for (``_axes``, a cell whose cubic axes are not its cell vectors) only where at
#: least this fraction of the beads is cI16 (below it, a few cI16-like beads in another crystal)
CI16_AXES_MIN = 0.05
#: cubic cI16 reflection families, forbidden in BCC (h + k + l odd or not all-even in BCC units)
CI16_FAMILIES = ("310", "211", "332")
#: a cI16 grain is confirmed on its own reflections (where the cell as a whole is not) from this many cI16 beads
CI16_GRAIN_MIN = 64
#: a grain holding at least this fraction of the beads is "dominant": the crystal is one grain with defects
DOMINANT_MIN = 0.5
#: polycrystalline: at least two grains of the class, each holding at least this fraction of the beads
POLY_MIN = 0.05
#: grains (of at least the classifier's grain_min_size beads) holding together at least this fraction of the
#: beads are long-range order too (a polycrystal has no cell-wide Bragg peak)
GRAIN_ORDER_MIN = 0.5
#: dhcp (ABAC): fcc and hcp beads each at least DHCP_MIN of the beads, and at least DHCP_ALTERNATE of the
#: close-packed beads with 5-7 of their 12 nearest neighbours of the other close-packed class (the neighbouring
#: layers are of the other kind: ...chch...)
DHCP_MIN = 0.35
DHCP_ALTERNATE = 0.8
#: a cell that its space group shows to be one crystal of X is one grain; its orientation from this many beads
SINGLE_GRAIN_SAMPLE = 256


@dataclasses.dataclass
class Verdict:
    """What structure a cell is.

    phase: e.g. "defect-free cI16", "defective bcc", "mixed fcc + bcc", "amorphous", "other crystal".
    fractions: {class: fraction of beads} for all 8 classes.
    grains: {class: [grain sizes in beads, largest first]} for the 7 crystal classes.
    space_group: International Tables number of the whole periodic cell, or None if not determined.
    ci16_signal: mean over the {310}, {211}, {332} families of the largest normalised structure factor
        S(q)/N = |sum_j exp(i q.r_j)|^2 / N^2 in the family (0 for BCC, ~0.1-0.3 for cI16, ~1/N for noise).
    ci16_reflections: {family: that largest S(q)/N}.
    n_beads: number of beads K.
    space_group_symbol, pearson, beads_primitive: Hermann-Mauguin symbol ("P4_2/mnm"), Pearson symbol ("tP8")
        and beads per primitive cell where the space group was found, else None.
    bragg_peak: largest S(q)/N over 0 < |q| d <= 8 (:mod:`._order`); bragg_order: bragg_peak above
        max(0.05, 60/N); long_range_order: bragg_order, or an ordered space group, or grains (orientation-
        connected regions of at least ``Classifier.grain_min_size`` beads) holding GRAIN_ORDER_MIN of the beads.
    grain_table: the grains (:class:`.grains.Grain`: class, size, mean orientation quaternion, misorientation to
        the neighbouring grains).
    ci16_confirmed: whether the long-range order confirms the cI16 beads (None: no cI16 beads).
    coordination: mean number of contacts (centre distance < 2 radius), phi: packing fraction N 4/3 pi R^3 / V;
        None unless ``radius`` was given.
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
    space_group_symbol: str | None = None
    pearson: str | None = None
    beads_primitive: int | None = None
    bragg_peak: float = 0.0
    long_range_order: bool = False
    ci16_confirmed: bool | None = None
    coordination: float | None = None
    phi: float | None = None
    bragg_order: bool = False
    grain_table: list = dataclasses.field(repr=False, default_factory=list)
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
            "space_group_symbol": self.space_group_symbol,
            "pearson": self.pearson,
            "beads_primitive": self.beads_primitive,
            "bragg_peak": round(float(self.bragg_peak), 6),
            "long_range_order": bool(self.long_range_order),
            "bragg_order": bool(self.bragg_order),
            "grain_table": [g.to_dict() for g in self.grain_table],
            "ci16_confirmed": self.ci16_confirmed,
            "coordination": None if self.coordination is None else round(float(self.coordination), 4),
            "phi": None if self.phi is None else round(float(self.phi), 6),
        }

    def summary(self) -> str:
        """One-line human summary, e.g. "defect-free cI16 (100.0 % cI16, 1 grain)"."""
        if self.phase in ("amorphous", "other crystal") or self.phase.startswith("ordered crystal"):
            parts = [f"{100 * self.fractions['other']:.1f} % other"]
            ng = sum(len(v) for v in self.grains.values())
        else:
            shown = [c for c in sorted(CRYSTAL_CLASSES, key=lambda c: -self.fractions[c])
                     if self.fractions[c] >= MIXED_MIN]
            shown = shown or [self.dominant]
            parts = [f"{100 * self.fractions[c]:.1f} % {DISPLAY[c]}" for c in shown]
            ng = sum(len(self.grains[c]) for c in shown)
        parts.append(f"{ng} grain" + ("" if ng == 1 else "s"))
        if self.space_group is not None:
            parts.append(f"space group {self.space_group}")
        if self.phase.startswith("ordered crystal") and self.beads_primitive:
            parts.append(f"{self.beads_primitive} beads per primitive cell")
        if self.coordination is not None:
            parts.append(f"Z = {self.coordination:.2f}")
        if self.phi is not None:
            parts.append(f"phi = {self.phi:.4f}")
        return f"{self.phase} ({', '.join(parts)})"


def ci16_structure_factor(box, positions) -> dict:
    """Normalised structure factor S(q)/N = |sum_j exp(i q.r_j)|^2 / N^2 at the cubic cI16 reflections.

    The cubic cell is assumed to have its axes along the cell vectors m_a (any rotation of the whole cell),
    with edge A = (16 V / N)^(1/3) (16 beads per cubic cell of volume A^3), so that m_a holds n_a = |m_a| / A
    cubic cells.  For every permutation and sign choice of (h, k, l) in the families {310}, {211}, {332} the
    reflection is the reciprocal vector with integer indices round(h n_1, k n_2, l n_3) in the cell basis.
    Returns {family: largest S/N over the family}.  O(N) per reflection.
    """
    m = box_matrix(box)
    pos = check_positions(positions)
    if m is None:
        return {f: 0.0 for f in CI16_FAMILIES}
    n = len(pos)
    vol = abs(np.linalg.det(m))
    a = (16.0 * vol / n) ** (1.0 / 3.0)
    todo = []  # (family, q): one of every pair q, -q (S(-q) = S(q) for real positions)
    for fam in CI16_FAMILIES:
        qs = _axes.family_vectors(fam)
        # integer reciprocal coordinates in the cell basis (q = 2 pi inv(m) @ nvec)
        nvec = np.round(qs * (np.linalg.norm(m, axis=1) / a)[None, :])
        qv = 2.0 * np.pi * nvec @ np.linalg.inv(m).T
        seen = set()
        for nv, q in zip(nvec, qv):
            key = tuple(nv)
            if not np.any(q) or key in seen:
                continue
            seen.add(key)
            seen.add(tuple(-nv))
            todo.append((fam, q))
    out = {fam: 0.0 for fam in CI16_FAMILIES}
    if n >= _parallel.MIN_PARALLEL:
        values = _parallel.map_threads(lambda t: _s_over_n(pos, t[1]), todo)
    else:
        values = [_s_over_n(pos, q) for _, q in todo]
    for (fam, _), s in zip(todo, values):
        out[fam] = max(out[fam], s)
    return out


def _s_over_n(pos: np.ndarray, q: np.ndarray) -> float:
    """S(q)/N = |sum_j exp(i q.r_j)|^2 / N^2 (numpy, which releases the GIL: run on threads)."""
    phase = pos @ q
    return float((np.cos(phase).sum() ** 2 + np.sin(phase).sum() ** 2) / len(pos) ** 2)


def _rotated_ci16_reflections(box, positions, refl: dict, signal: float):
    """(reflections, mean) along the cubic axes found from the cell's {220} Bragg peaks (:mod:`._axes`),
    where they exceed those along the cell vectors; otherwise the given ones."""
    m = box_matrix(box)
    pos = check_positions(positions)
    a = (16.0 * abs(np.linalg.det(m)) / len(pos)) ** (1.0 / 3.0)
    axes = _axes.cubic_axes(m, pos, a)
    if axes is None:
        return refl, signal
    rot = _axes.reflections(m, pos, a, axes, CI16_FAMILIES)
    s = float(np.mean(list(rot.values())))
    return (rot, s) if s > signal else (refl, signal)


def _ci16_ideal_signal(x: float) -> float:
    x = float(np.clip(x, 0.005, 0.12))
    box, pos = R.ci16(1, x)
    return float(np.mean(list(ci16_structure_factor(box, pos).values())))


def _ordered(sym: Symmetry | None, n: int) -> bool:
    """The space group shows order: a group beyond P1/P-1, or a cell that is a supercell of a smaller
    periodic one (fewer beads per primitive cell than in the cell; a glass or a noisy cell has neither)."""
    if sym is None or sym.number is None:
        return False
    return sym.number >= 3 or (sym.beads_primitive is not None and sym.beads_primitive < n)


def _families(grains, threshold: float) -> int:
    """Number of distinct orientations among ``grains`` (one class): grains within ``threshold`` degrees of a
    family's first grain belong to it (grains of one orientation separated by stacking faults are one)."""
    from .grains import grain_misorientation

    firsts = []
    for g in grains:
        if not any(grain_misorientation(g, f) < threshold for f in firsts):
            firsts.append(g)
    return len(firsts)


def _phase(fr: dict, grains: dict, sym: Symmetry | None, lro: bool, broken: bool = False, n: int = 0,
           table: list | None = None, dhcp: bool = False, threshold: float = 8.0) -> str:
    """The verdict's phase name; criteria in the module docstring (and docs/structure.md)."""
    sg = sym.number if sym is not None else None
    order = sorted(CRYSTAL_CLASSES, key=lambda c: -fr[c])
    x = order[0]
    table = table or []
    ordered_sym = _ordered(sym, n)
    if sum(fr[c] for c in CRYSTAL_CLASSES) < AMORPHOUS_MAX:
        if ordered_sym:
            return f"ordered crystal {sym.pearson} ({sym.symbol}, {sg})"
        return "other crystal" if lro else "amorphous"
    grain_order = sum(g.size for g in table) >= GRAIN_ORDER_MIN * n
    if not (lro or ordered_sym or grain_order):
        return f"amorphous (local {DISPLAY[x]}-like order {100 * fr[x]:.0f} %)"
    others = [c for c in order[1:] if fr[c] >= MIXED_MIN]
    if dhcp:
        sym_ok = (sg in EXPECTED_GROUPS["hcp"]) if sg is not None else not broken
        return ("defect-free dhcp" if fr["fcc"] + fr["hcp"] >= DEFECT_FREE_MIN and sym_ok and lro
                else "defective dhcp")
    if others:
        return "mixed " + " + ".join(DISPLAY[c] for c in [x, *others])
    big = [g for g in table if g.cls == x and g.size >= POLY_MIN * n]
    if len(big) >= 2 and _families(big, threshold) >= 2:
        return f"polycrystalline {DISPLAY[x]}"
    dominant = any(g.cls == x and g.size >= DOMINANT_MIN * n for g in table)
    if not (lro or ordered_sym or dominant):
        return f"amorphous (local {DISPLAY[x]}-like order {100 * fr[x]:.0f} %)"
    sym_ok = (sg in EXPECTED_GROUPS[x]) if sg is not None else not broken
    if fr[x] >= DEFECT_FREE_MIN and len(grains[x]) <= 1 and sym_ok:
        return f"defect-free {DISPLAY[x]}"
    return f"defective {DISPLAY[x]}"


def _is_dhcp(codes, idx, fr) -> bool:
    """fcc and hcp beads each >= DHCP_MIN, and >= DHCP_ALTERNATE of the close-packed beads with 5-7 of their
    12 nearest neighbours of the other close-packed class (ABAC: every layer between two of the other kind)."""
    if fr["fcc"] < DHCP_MIN or fr["hcp"] < DHCP_MIN:
        return False
    fcc, hcp = CLASSES.index("fcc"), CLASSES.index("hcp")
    cp = np.nonzero((codes == fcc) | (codes == hcp))[0]
    nb = codes[idx[cp, :12]]
    other = np.where(codes[cp] == fcc, hcp, fcc)
    n_other = (nb == other[:, None]).sum(1)
    return bool(np.mean((n_other >= 5) & (n_other <= 7)) >= DHCP_ALTERNATE)


def _confirmed_ci16_grains(cls, box, positions, codes) -> np.ndarray:
    """(K,) bool: the cI16 beads of the cI16 grains (at least CI16_GRAIN_MIN of them) whose own reflections, along
    the grain's cubic axes, reach CI16_CONFIRM of ideal cI16's at the grain's x."""
    ci16 = CLASSES.index("ci16")
    n = len(codes)
    kept = np.zeros(n, dtype=bool)
    gid, _, table = cls.grains_for(codes, full=True)
    a16 = (16.0 * abs(np.linalg.det(box_matrix(box))) / n) ** (1.0 / 3.0)
    pos = check_positions(positions)
    for g in table:
        members = (gid == g.id) & (codes == ci16)
        if g.cls != "ci16" or members.sum() < CI16_GRAIN_MIN:
            continue
        xg = cls.parameter[members]
        xg = float(np.nanmedian(xg)) if np.isfinite(xg).any() else 0.04
        if grain_ci16_signal(box, pos[members], g.quaternion, a16) >= CI16_CONFIRM * _ci16_ideal_signal(xg):
            kept |= members
    return kept


def grain_ci16_signal(box, positions, quaternion, a: float) -> float:
    """Mean over {310}, {211}, {332} of the largest S(q)/N_g of the beads ``positions`` (one grain, N_g beads)
    at the cI16 reflections of its own cubic axes (rows of the rotation of ``quaternion``), cubic edge ``a``.

    Two evaluations, the larger kept per reflection: q itself with the beads unwrapped about their first bead
    (minimum image: a grain smaller than half the cell), scanned over a (1 + e), e = -1 ... +1 % (the grain's
    density differs a little from the cell's); and q rounded to the nearest reciprocal vector of the cell, with
    the beads as they are (a grain spanning the cell is commensurate with it)."""
    from ._orient import matrix_from_quat

    m = box_matrix(box)
    pos = check_positions(positions)
    axes = matrix_from_quat(quaternion)
    inv = np.linalg.inv(m)
    rel = pos - pos[0]
    rel = rel - np.round(rel @ inv) @ m
    out = []
    for fam in CI16_FAMILIES:
        best = 0.0
        for hkl in _axes.family_vectors(fam):
            q = 2.0 * np.pi / a * (hkl @ axes)
            for e in (-0.01, -0.005, 0.0, 0.005, 0.01):
                best = max(best, _s_over_n(rel, q / (1.0 + e)))
            nv = np.round(q @ m.T / (2.0 * np.pi))
            best = max(best, _s_over_n(pos, 2.0 * np.pi * nv @ inv.T))
        out.append(best)
    return float(np.mean(out))


def identify(
    box,
    positions,
    *,
    symmetry: bool = True,
    max_symmetry_beads: int = _sym.MAX_BEADS,
    classifier: Classifier | None = None,
    radius: float | None = None,
) -> Verdict:
    """Classify every bead and give the verdict for the whole cell (see module docstring).

    box: None (free cluster), (3,) orthorhombic lengths or 3x3 matrix (rows = lattice vectors);
    positions: (K, 3) absolute coordinates, same length unit; radius: bead radius (same unit), optional, for
    the coordination (contacts) and the packing fraction.  The space group is searched in-process (moyopy,
    :mod:`.symmetry`) on the cell folded onto its smallest periodic sub-cell, when that has at most
    ``max_symmetry_beads`` beads; nothing depends on time.  ``symmetry=False`` skips it.
    """
    cls = classifier or Classifier()
    cls.compute(box, positions)
    n = len(cls.labels)
    codes = cls.codes.copy()
    other = CLASSES.index("other")
    sym = None
    broken = False
    if symmetry and box is not None:
        sym = _symmetry(box, positions, max_symmetry_beads, _sym.SYMPREC_REL * cls.nn_median)
        broken = sym.status == "not periodic on a sub-cell"
    if box is None:
        peak = 0.0
    elif getattr(cls, "bragg_peak", None) is not None:
        peak = cls.bragg_peak
    else:
        peak = structure_factor_peak(box, positions)
    lro = bool(box is not None and has_long_range_order(box, positions, peak))
    if _ordered(sym, n):
        noisy_only = tables()["noise"][cls._ref_index] > max(NOISY_REFERENCE_LEVELS) + 1e-12
        with np.errstate(invalid="ignore"):
            own_shell = np.nanmin(np.where(np.isnan(cls._rmsd_cp), np.inf, cls._rmsd_cp), axis=1) < CP_RMSD_MAX
        codes[noisy_only & ~own_shell] = other
    refl = ci16_structure_factor(box, positions)
    signal = float(np.mean(list(refl.values())))
    ci16 = CLASSES.index("ci16")
    confirmed = None
    if np.any(codes == ci16):
        xs = cls.parameter[codes == ci16]
        x = float(np.nanmedian(xs)) if np.isfinite(xs).any() else 0.04
        by_group = sym is not None and sym.number in EXPECTED_GROUPS["ci16"]
        # an ordered cell with an inversion centre cannot be (distorted) cI16: I-43d and all its subgroups
        # are non-centrosymmetric
        excluded = _ordered(sym, n) and sym.number in CENTROSYMMETRIC
        need = CI16_CONFIRM * _ci16_ideal_signal(x)
        if (not (by_group or excluded or signal >= need) and box is not None
                and np.mean(codes == ci16) >= CI16_AXES_MIN):
            # the cubic axes may not lie along the cell vectors: find them from the {220} peaks
            refl, signal = _rotated_ci16_reflections(box, positions, refl, signal)
        confirmed = bool(by_group or (not excluded and signal >= need))
        kept = np.zeros(n, dtype=bool)  # cI16 beads of grains confirmed on their own reflections
        if not confirmed and not excluded and box is not None:
            # not one cI16 crystal: each cI16 grain on its own reflections (a cI16 grain beside BCC or HCP)
            kept = _confirmed_ci16_grains(cls, box, positions, codes)
            confirmed = bool(kept.any())
        lost = np.nonzero((codes == ci16) & ~kept)[0] if confirmed is False or kept.any() else np.zeros(0, int)
        if len(lost):
            codes[lost] = other
            # in a BCC crystal, a bead whose local distortion looks like cI16's without cI16's long-range order
            # is a distorted (noisy) BCC bead, where it passes the tests against the BCC references
            bcc = CLASSES.index("bcc")
            if np.mean(cls.codes == bcc) >= 0.5:
                codes[lost[cls.fits_class(lost, "bcc")]] = bcc
    if not np.array_equal(codes, cls.codes):
        codes = cls.close_packed(codes)  # a bead taken away from a class may still fit FCC or HCP (PTM's rule)
    counts = np.bincount(codes, minlength=len(CLASSES))
    fr = {c: float(counts[i]) / n for i, c in enumerate(CLASSES)}
    x = max(CRYSTAL_CLASSES, key=lambda c: fr[c])
    if (sym is not None and sym.number in EXPECTED_GROUPS[x] and _ordered(sym, n) and fr[x] >= DEFECT_FREE_MIN
            and n > SINGLE_GRAIN_SAMPLE):
        # one crystal by its space group (within 1 %): one grain, its orientation from a sample of its beads
        rows = np.arange(0, n, max(1, n // SINGLE_GRAIN_SAMPLE))[:SINGLE_GRAIN_SAMPLE]
        quat, _ = orientations(cls._vec[rows], codes[rows], cls.parameter[rows])
        grain_ids, table = single_grain(x, quat, n)
        grains = {c: ([n] if c == x else []) for c in CRYSTAL_CLASSES}
    else:
        grain_ids, grains, table = cls.grains_for(codes, full=True)  # grains of the final classes
    coordination = phi = None
    if radius is not None:
        from ._box import knn

        k = min(24, n - 1) if box is None else 24
        dist, _, _ = knn(box, positions, k)
        coordination = float((dist < 2.0 * radius).sum(1).mean())
        if box is not None:
            from ._box import box_matrix

            vol = abs(np.linalg.det(box_matrix(box)))
            phi = float(n * 4.0 / 3.0 * np.pi * radius**3 / vol)
    ok = sym is not None and sym.number is not None
    dhcp = _is_dhcp(codes, cls._idx, fr)
    grain_order = sum(g.size for g in table) >= GRAIN_ORDER_MIN * n
    return Verdict(
        phase=_phase(fr, grains, sym, lro, broken, n, table=table, dhcp=dhcp, threshold=cls.grain_threshold),
        fractions=fr,
        grains=grains,
        space_group=sym.number if ok else None,
        ci16_signal=signal,
        ci16_reflections=refl,
        n_beads=n,
        space_group_symbol=sym.symbol if ok else None,
        pearson=sym.pearson if ok else None,
        beads_primitive=sym.beads_primitive if ok else None,
        bragg_peak=peak,
        long_range_order=bool(lro or _ordered(sym, n) or grain_order),
        bragg_order=lro,
        grain_table=table,
        ci16_confirmed=confirmed,
        coordination=coordination,
        phi=phi,
        labels=np.array(CLASSES, dtype=object)[codes].astype(str),
        codes=codes.astype(np.int8),
        grain_ids=grain_ids,
    )


def _symmetry(box, positions, max_beads, symprec):
    return _sym.symmetry(box, positions, max_beads=max_beads, symprec=symprec)


def phase_summary(box, positions, radius: float | None = None) -> tuple:
    """(phase, fractions) for ``summary.json``: phase as in :func:`identify`, fractions {class: float}."""
    v = identify(box, positions, radius=radius)
    return v.phase, {k: float(v.fractions[k]) for k in CLASSES}
