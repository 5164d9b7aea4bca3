"""Per-bead structure classification: SC, BCC, FCC, HCP, SH, cI16, cI8 or "other".

Method (details and measured accuracies in ``docs/structure.md``):

1. Neighbours: the 20 nearest neighbours of every bead (periodic images included, any triclinic cell, or
   free boundaries when ``box`` is None).
2. Descriptors (``_features``): smooth coordination numbers, weighted Steinhardt q4, q6, w^4, w^6, the
   off-centre mean neighbour vector and a weighted centro-symmetry parameter, in two distance windows
   (r/d < 1.09 and r/d < 1.30, d = mean of the 6 nearest distances), and the orientational coherence c4, c6
   with the neighbours -- 16 numbers, invariant to rotation and uniform compression; plus their neighbour
   averages (``smooth``).
3. Nearest reference: every bead is compared with the descriptors of ideal and noisy reference crystals
   -- SC; the whole Bain path BCC -> FCC (body-centred tetragonal c/a = 0.90 ... 1.60, "bcc" below
   c/a = 2**0.25, "fcc" above); HCP c/a 1.50 ... 1.78; SH c/a 0.85 ... 1.20; cI16 x = 0.003 ... 0.09 ("bcc"
   below x = 0.015); cI8 x = 0.252 ... 0.33 ("sc" below x = 0.265).  The class c minimising the Gaussian score
       S_c = min_r sum_f [(fbar_f - r_f) / s_rf]^2 + 2 sum_f ln s_rf
   over the references r of class c (s_rf: the spread of descriptor f for reference r: its family's spread
   under 2 % noise for ideal references and those up to 3 % noise, the spread at its own noise level for the
   4-6 % references) is chosen, using the smoothed descriptors fbar.  The 4-6 % references are used only in
   a periodic cell with long-range order (largest Bragg peak, ``_order``) or of fewer than 200 beads.
4. FCC or HCP (``_templates``): decided by the bead's own 12-neighbour shell, the lower PTM RMSD
   (Larsen, Schmidt & Schiotz 2016; equal to OVITO's) to the FCC or HCP template; also for "other"/cI16 beads
   whose own descriptors are nearest to FCC/HCP, when their shell fits within CP_RMSD_MAX.  PTM's cutoff:
   an fcc/hcp bead whose PTM RMSD exceeds ``rmsd_cutoff`` (0.1, raised to the noise floor of a noisy
   close-packed cell) is "other", and an "other" bead fitting within 0.1 is fcc/hcp (``close_packed``).
5. "other": a bead is "other" when the root-mean-square z-score of its smoothed descriptors to the chosen
   reference exceeds ``max_smooth_z`` or that of its own (raw) descriptors exceeds ``max_raw_z`` (unless its
   own shell fits FCC/HCP, step 4).
"""

from __future__ import annotations

import numba
import numpy as np

from . import _parallel
from ._features import NAMES, all_features
from ._order import has_long_range_order, structure_factor_peak
from ._orient import orientations
from ._references import CLASSES, CRYSTAL_CLASSES, NOISY_REFERENCE_LEVELS, tables
from ._templates import CP_RMSD_MAX, RETRY_REACH, SEED_RETRY, close_packed_fit, close_packed_refit
from .grains import segment

#: grains holding at least this fraction of the beads count as order where the cell has no Bragg peak (a
#: polycrystal): the strongly noisy references are then used as in a crystal
GRAIN_ORDER_MIN = 0.5

__all__ = ["CLASSES", "Classifier"]

_CLASS_INDEX = {c: i for i, c in enumerate(CLASSES)}


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _nearest_kernel(lo, hi, f, refs, inv, logterm, best, rmsz):
    """best[i] = the reference j of lowest score z2_ij + logterm_j (the first of equal ones), rmsz[i] its RMS
    z-score.  The previous bead's best is scored first, so that most references are out after a few features
    (the answer does not depend on it)."""
    n_f = f.shape[1]
    for i in range(lo, hi):
        b_score = np.inf
        b_j = refs.shape[0]
        b_z2 = 0.0
        if i > lo:
            j = best[i - 1]
            z2 = 0.0
            for c in range(n_f):
                d = (f[i, c] - refs[j, c]) * inv[j, c]
                z2 += d * d
            if z2 + logterm[j] < np.inf:  # (not for NaN or infinite scores: then as without it)
                b_score = z2 + logterm[j]
                b_j = j
                b_z2 = z2
        for j in range(refs.shape[0]):
            z2 = 0.0
            lt = logterm[j]
            for c in range(n_f):
                d = (f[i, c] - refs[j, c]) * inv[j, c]
                z2 += d * d
                if z2 + lt > b_score:  # cannot win any more
                    break
            if z2 + lt < b_score or (z2 + lt == b_score and b_score < np.inf and j < b_j):
                b_score = z2 + lt
                b_j = j
                b_z2 = z2
        if b_j == refs.shape[0]:  # no finite score (NaN descriptors): the first reference, as before
            b_j = 0
        best[i] = b_j
        rmsz[i] = np.sqrt(b_z2 / n_f)


def _nearest(f: np.ndarray, refs: np.ndarray, scale_ref: np.ndarray):
    """For rows of ``f`` (K, F): index of the best reference (Gaussian score) and its RMS z-score.

    score_r = sum_f ((f - r_f) / s_rf)^2 + 2 sum_f ln s_rf; the RMS z-score is sqrt(sum_f z_f^2 / F) of the best.
    """
    f = np.ascontiguousarray(f, dtype=np.float64)
    best = np.empty(len(f), dtype=np.int64)
    rmsz = np.empty(len(f))
    if len(f):
        _parallel.run(_nearest_kernel, len(f), f, np.ascontiguousarray(refs, dtype=np.float64),
                      np.ascontiguousarray(1.0 / scale_ref, dtype=np.float64),
                      np.ascontiguousarray(2.0 * np.log(scale_ref).sum(1)), best, rmsz)
    return best, rmsz


class Classifier:
    """Per-bead structure classifier.

    Usage::

        cls = Classifier()
        cls.compute(box, positions)
        cls.labels      # (K,) str class of every bead ("sc", "bcc", "fcc", "hcp", "sh", "ci16", "ci8", "other")
        cls.fractions   # {class: fraction of beads}, all 8 classes, sums to 1

    Parameters
    ----------
    max_smooth_z : float
        largest RMS z-score (in units of the descriptor spread under 2 % noise) of the neighbour-averaged
        descriptors to the nearest reference for a crystalline label; beyond it the bead is "other".
    max_raw_z : float
        the same for the bead's own descriptors (catches isolated defects that averaging would hide).
    ptm_rmsd_max : float
        PTM's RMSD cutoff for the fcc/hcp beads (OVITO's default 0.1; the RMSD is PTM's, see
        ``_templates._ptm_rmsd``): a close-packed bead fitting its template worse is "other".
    noise_floor_factor : float
        the cutoff actually used (``rmsd_cutoff`` after ``compute``) is
        ``max(ptm_rmsd_max, noise_floor_factor * p25)``, p25 the 25th percentile of the fcc/hcp beads' RMSD:
        in a crystal with Gaussian noise the RMSD distribution is narrow (99th percentile 1.4 x p25), so
        the cutoff follows the noise of a noisy cell (above about 4.7 % of the neighbour distance) while a
        quenched collapse product, whose best beads fit to ~0.01, gets PTM's own cutoff.
    """

    def __init__(self, max_smooth_z: float = 6.0, max_raw_z: float = 5.0, ptm_rmsd_max: float = 0.1,
                 noise_floor_factor: float = 1.6):
        self.max_smooth_z = float(max_smooth_z)
        self.max_raw_z = float(max_raw_z)
        self.ptm_rmsd_max = float(ptm_rmsd_max)
        self.noise_floor_factor = float(noise_floor_factor)
        self.rmsd_cutoff = None
        self._labels = None
        self.long_range_order = None

    #: cells with fewer beads are not tested for long-range order (too few for a structure-factor peak to
    #: stand out); they are treated as crystals
    lro_min_beads = 200

    def compute(self, box, positions):
        """Classify every bead.

        box: None (free boundaries), (3,) orthorhombic edge lengths or 3x3 matrix with the lattice vectors as
        rows, in any length unit; positions: (K, 3) absolute coordinates in the same unit.  Returns self.
        """
        t = tables()
        raw, smo, (dist, idx, vec, d_loc, wts), q4 = all_features(box, positions)
        self.nn_median = float(np.median(dist[:, 0]))
        ref_cls = np.array([CRYSTAL_CLASSES.index(c) for c in t["labels"]])
        # high-noise references (4-6 % noise) only in a periodic cell with long-range order (or one too small
        # to tell): locally, a glass looks like a strongly noisy crystal
        n = len(raw)
        self.long_range_order = None
        self.bragg_peak = None
        if box is not None and n >= self.lro_min_beads:
            self.bragg_peak = structure_factor_peak(box, positions)
            self.long_range_order = has_long_range_order(box, positions, self.bragg_peak)
        self.grain_order = False
        self._assign(box, raw, smo, dist, idx, vec, d_loc, wts, ref_cls, n, t)
        if self.long_range_order is False and self._grains_hold(GRAIN_ORDER_MIN):
            # no cell-wide Bragg peak, but orientation-connected grains hold most of the cell: a polycrystal
            # (its grains are too small for the cell's peak) has long-range order within its grains
            self.long_range_order = True
            self.grain_order = True
            self._assign(box, raw, smo, dist, idx, vec, d_loc, wts, ref_cls, n, t)
        return self

    def _grains_hold(self, fraction: float) -> bool:
        """The grains of the current classes hold at least ``fraction`` of the beads."""
        ids, _ = self.grains_for(self._codes)
        return bool(np.mean(ids >= 0) >= fraction)

    def _assign(self, box, raw, smo, dist, idx, vec, d_loc, wts, ref_cls, n, t):
        """Stages 3-5 (nearest reference, FCC/HCP shells, PTM's cutoff) from the descriptors."""
        use = np.ones(len(ref_cls), dtype=bool)
        if box is None or self.long_range_order is False:
            use = t["noise"] <= max(NOISY_REFERENCE_LEVELS) + 1e-12
        cols_all = np.nonzero(use)[0]
        self._use = use
        j_s, z_s = _nearest(smo, t["smooth"][cols_all], t["row_scale_smooth"][cols_all])
        j_s = cols_all[j_s]
        cls = ref_cls[j_s]
        # raw check against the references of the chosen class only
        z_r = np.empty(n)
        for c in np.unique(cls):
            rows = np.nonzero(cls == c)[0]
            cols = np.nonzero((ref_cls == c) & use)[0]
            _, z_r[rows] = _nearest(raw[rows], t["raw"][cols], t["row_scale_raw"][cols])
        other = (z_s > self.max_smooth_z) | (z_r > self.max_raw_z)
        # FCC or HCP: decided by the bead's own 12-neighbour shell (exact at faults, twins and interfaces); a bead
        # whose neighbour-averaged descriptors are out of range ("other": next to a fault, mixed averages) but
        # whose own shell fits FCC or HCP within CP_RMSD_MAX keeps the close-packed class
        close = (cls == _CLASS_INDEX["fcc"]) | (cls == _CLASS_INDEX["hcp"])
        # beads ("other" or cI16) whose own (raw) descriptors are nearest to FCC or HCP while their neighbour
        # averages are not (an HCP plane between FCC layers: the averages of the two look like noisy cI16)
        rest = np.nonzero(~close & (other | (cls == _CLASS_INDEX["ci16"])))[0]
        if len(rest):
            j_raw, _ = _nearest(raw[rest], t["raw"][cols_all], t["row_scale_raw"][cols_all])
            c_raw = ref_cls[cols_all[j_raw]]
            close[rest] = (c_raw == _CLASS_INDEX["fcc"]) | (c_raw == _CLASS_INDEX["hcp"])
        cp = np.nonzero(close)[0]
        self._rmsd_cp = np.full((n, 2), np.nan)  # own-shell RMSD to FCC, HCP
        self._rmsd_ptm2 = np.full((n, 2), np.nan)  # PTM's RMSD to FCC, HCP (same correspondence)
        self._vec = vec
        cls_before = cls.copy()
        if len(cp):
            hint = cls[cp] == _CLASS_INDEX["hcp"]
            r, r_ptm, scr = close_packed_fit(vec, cp, hint, retry=(np.inf, np.inf), screens=True)  # first fits
            # the wide correspondence search only where a first fit may have missed the right correspondence
            # and the better one could matter: from SEED_RETRY (a noisy cell: its noise floor, where a poor fit
            # is noise) to RETRY_REACH beyond the cutoff
            was = (cls[cp] == _CLASS_INDEX["fcc"]) | (cls[cp] == _CLASS_INDEX["hcp"])
            cut = self._cutoff_of(np.nanmin(r_ptm[was], axis=1)) if was.any() else self.ptm_rmsd_max
            window = (None if cut <= self.ptm_rmsd_max else cut, cut + RETRY_REACH)
            first = r_ptm.min(axis=1)
            redo = (first >= (window[0] or SEED_RETRY)) & (first < window[1])
            if redo.any():
                r[redo], r_ptm[redo] = close_packed_refit(vec, cp[redo], hint[redo], (r[redo], r_ptm[redo], scr[redo]))
            self._rmsd_cp[cp] = r
            self._rmsd_ptm2[cp] = r_ptm
            cls = cls.copy()
            cls[cp] = np.where(r_ptm[:, 1] < r_ptm[:, 0], _CLASS_INDEX["hcp"], _CLASS_INDEX["fcc"])
            fits = r.min(axis=1) < CP_RMSD_MAX
            was_cp = (cls_before[cp] == _CLASS_INDEX["fcc"]) | (cls_before[cp] == _CLASS_INDEX["hcp"])
            keep = was_cp | fits  # a bead moved here by its raw descriptors must fit the template
            cls[cp[~keep]] = cls_before[cp[~keep]]
            other = other.copy()
            other[cp[keep]] &= ~fits[keep]
        code = np.where(other, _CLASS_INDEX["other"], cls)
        self._codes_cp = code  # before PTM's cutoff: what the descriptors and shells call close-packed
        self.rmsd_cutoff = self._noise_cutoff(code)
        code = self.close_packed(code)
        self._codes = code.astype(np.int8)
        self._z_smooth = z_s
        self._z_raw = z_r
        self._ref_index = j_s
        self._param = np.where(code == _CLASS_INDEX["other"], np.nan, t["params"][j_s])
        self._raw = raw
        self._smooth = smo
        self._idx = idx
        self._wts = wts
        self._d_loc = d_loc
        self._quat = None
        self._grain_ids = None
        self._labels = np.array(CLASSES, dtype=object)[code].astype(str)

    #: the cell's noise floor (``noise_floor_factor``) is estimated from its fcc/hcp beads when they are at least
    #: this many
    noise_floor_min_beads = 8

    def _noise_cutoff(self, code) -> float:
        """PTM's cutoff ``ptm_rmsd_max``, raised to ``noise_floor_factor`` x the 25th percentile of the fcc/hcp
        beads' PTM RMSD where that is higher (a noisy crystal)."""
        cp = (code == _CLASS_INDEX["fcc"]) | (code == _CLASS_INDEX["hcp"])
        return self._cutoff_of(np.nanmin(self._rmsd_ptm2[cp], axis=1))

    def _cutoff_of(self, rmsd: np.ndarray) -> float:
        """max(ptm_rmsd_max, noise_floor_factor x the 25th percentile of the close-packed beads' RMSD)."""
        if len(rmsd) < self.noise_floor_min_beads:
            return self.ptm_rmsd_max
        return max(self.ptm_rmsd_max, self.noise_floor_factor * float(np.percentile(rmsd, 25)))

    def close_packed(self, codes: np.ndarray) -> np.ndarray:
        """PTM's rule for FCC and HCP applied to per-bead class indices ``codes`` (K,): an fcc/hcp bead whose
        PTM RMSD to its template exceeds ``rmsd_cutoff`` becomes "other"; an "other" bead whose better fit
        (FCC or HCP) lies within it becomes fcc or hcp.  Returns the new codes; the verdict applies it again
        after its own corrections, so a bead it takes away from cI16 is still found by its shell.
        """
        self._need_fit()
        codes = np.asarray(codes).copy()
        fcc, hcp, other = _CLASS_INDEX["fcc"], _CLASS_INDEX["hcp"], _CLASS_INDEX["other"]
        todo = np.nonzero((codes == other) & np.isnan(self._rmsd_ptm2[:, 0]))[0]
        if self.long_range_order is False:  # a glass: PTM finds ~0.1 % close-packed beads there; not looked for
            todo = todo[:0]
        if len(todo):
            r, r_ptm = close_packed_fit(self._vec, todo, retry=(None, self.ptm_rmsd_max + RETRY_REACH))
            self._rmsd_cp[todo] = r
            self._rmsd_ptm2[todo] = r_ptm
        best = np.nanargmin(np.where(np.isnan(self._rmsd_ptm2), np.inf, self._rmsd_ptm2), axis=1)
        fit = np.where(best == 1, self._rmsd_ptm2[:, 1], self._rmsd_ptm2[:, 0])
        cp = (codes == fcc) | (codes == hcp)
        codes[cp & ~(fit <= self.rmsd_cutoff)] = other
        # a bead the descriptors do not call close-packed is taken at PTM's own cutoff, and at the noise floor
        # only in a cell that is mostly close-packed (else a few distorted close-packed beads in an unknown
        # crystal would raise the floor and take the whole cell)
        mostly_cp = np.mean((self._codes_cp == fcc) | (self._codes_cp == hcp)) >= 0.5
        rescue = (codes == other) & (fit <= (self.rmsd_cutoff if mostly_cp else min(self.rmsd_cutoff,
                                                                                      self.ptm_rmsd_max)))
        codes[rescue] = np.where(best[rescue] == 1, hcp, fcc)
        return codes

    def fits_class(self, rows: np.ndarray, name: str) -> np.ndarray:
        """(len(rows),) bool: the beads ``rows`` pass the "other" tests (smoothed and raw RMS z-scores) against
        the references of class ``name`` alone, as if it had been their nearest class."""
        self._need()
        t = tables()
        ref_cls = np.array([CRYSTAL_CLASSES.index(c) for c in t["labels"]])
        cols = np.nonzero((ref_cls == _CLASS_INDEX[name]) & self._use)[0]
        rows = np.asarray(rows, dtype=np.int64)
        if not len(rows) or not len(cols):
            return np.zeros(len(rows), dtype=bool)
        _, z_s = _nearest(self._smooth[rows], t["smooth"][cols], t["row_scale_smooth"][cols])
        _, z_r = _nearest(self._raw[rows], t["raw"][cols], t["row_scale_raw"][cols])
        return (z_s <= self.max_smooth_z) & (z_r <= self.max_raw_z)

    def _need_fit(self):
        if getattr(self, "_rmsd_ptm2", None) is None:
            raise RuntimeError("call compute(box, positions) first")

    def _need(self):
        if self._labels is None:
            raise RuntimeError("call compute(box, positions) first")

    @property
    def labels(self) -> np.ndarray:
        """(K,) str: class of every bead."""
        self._need()
        return self._labels

    @property
    def codes(self) -> np.ndarray:
        """(K,) int8: index of every bead's class in ``CLASSES`` (sc 0, bcc 1, fcc 2, hcp 3, sh 4, ci16 5, ci8 6,
        other 7)."""
        self._need()
        return self._codes

    @property
    def fractions(self) -> dict:
        """{class: fraction of beads in it} for all eight classes (floats summing to 1)."""
        self._need()
        counts = np.bincount(self._codes, minlength=len(CLASSES))
        return {c: float(counts[i]) / len(self._codes) for i, c in enumerate(CLASSES)}

    @property
    def parameter(self) -> np.ndarray:
        """(K,) float: family parameter of the matched reference (c/a for bcc/fcc (BCT), hcp, sh; x for cI16;
        1 for sc; NaN for "other" and for matches to noisy references)."""
        self._need()
        return self._param

    @property
    def rmsd(self) -> np.ndarray:
        """(K,) float: PTM's RMSD of every fcc/hcp bead to its template (NaN for the other classes)."""
        self._need()
        best = np.where(self._codes == _CLASS_INDEX["hcp"], self._rmsd_ptm2[:, 1], self._rmsd_ptm2[:, 0])
        return np.where((self._codes == _CLASS_INDEX["fcc"]) | (self._codes == _CLASS_INDEX["hcp"]), best, np.nan)

    @property
    def scores(self) -> tuple:
        """(z_smooth (K,), z_raw (K,)): RMS z-scores to the matched reference (see class docstring)."""
        self._need()
        return self._z_smooth, self._z_raw

    @property
    def descriptors(self) -> np.ndarray:
        """(K, 16) raw descriptors, columns named by ``descriptor_names``."""
        self._need()
        return self._raw

    descriptor_names = NAMES

    #: grains (:mod:`.grains`): misorientation threshold in degrees between the mean orientations of two
    #: clusters that a bond may join (OVITO's grain segmentation threshold)
    grain_threshold = 8.0
    #: smallest cluster counted as a grain (OVITO's default minimum grain size; the whole cell if it has fewer
    #: beads)
    grain_min_size = 100

    def _compute_grains(self):
        self._grain_ids, self._grains = self.grains_for(self._codes)

    def orientations_for(self, codes: np.ndarray):
        """(quat (K, 4), rms (K,)): every bead's lattice orientation for the classes ``codes`` (see
        :func:`._orient.orientations`); beads whose class is unchanged since the last call are not refitted."""
        self._need()
        codes = np.ascontiguousarray(codes, dtype=np.int64)
        if getattr(self, "_quat", None) is None:
            self._quat, self._quat_rms = orientations(self._vec, codes, self._param)
            self._quat_codes = codes.copy()
        else:
            redo = np.nonzero(codes != self._quat_codes)[0]
            if len(redo):
                q, r = orientations(self._vec[redo], codes[redo], self._param[redo])
                self._quat[redo], self._quat_rms[redo] = q, r
                self._quat_codes[redo] = codes[redo]
        return self._quat, self._quat_rms

    def grains_for(self, codes: np.ndarray, full: bool = False):
        """(grain_ids (K,), {class: [sizes]}) for per-bead class indices ``codes`` (K,) instead of the
        classifier's own (the verdict uses it after its corrections); with ``full`` also the list of
        :class:`.grains.Grain` (class, size, mean orientation, misorientation to the neighbouring grains)."""
        self._need()
        codes = np.ascontiguousarray(codes, dtype=np.int64)
        quat, _ = self.orientations_for(codes)
        ids, table = segment(codes, quat, self._idx, self._wts[-1], threshold=self.grain_threshold,
                             min_size=self.grain_min_size)
        grains = {c: [] for c in CRYSTAL_CLASSES}
        for g in table:
            grains[g.cls].append(g.size)
        for c in grains:
            grains[c].sort(reverse=True)
        return (ids, grains, table) if full else (ids, grains)

    @property
    def grain_ids(self) -> np.ndarray:
        """(K,) int: grain index of every bead (grains numbered by decreasing size), -1 if in none.

        A grain (:mod:`.grains`) is an orientation-connected cluster of beads of one class: neighbours in
        window 2 (r/d < 1.30) joined in order of increasing misorientation while the mean orientations of their
        clusters differ by less than ``grain_threshold`` degrees, with at least ``grain_min_size`` beads;
        boundary beads are adopted by the grain of most of their neighbours.
        """
        self._need()
        if self._grain_ids is None:
            self._compute_grains()
        return self._grain_ids

    @property
    def grains(self) -> dict:
        """{class: [sizes of its grains, largest first]} for the seven crystal classes."""
        self._need()
        if self._grain_ids is None:
            self._compute_grains()
        return self._grains
