"""Reference descriptor families (ideal and noisy crystals) and per-class noise scales of the classifier.

The table is computed by :func:`compute_tables` (a few seconds) and shipped as ``_reference_data.npz``;
``tests/structure`` checks that the shipped file equals a fresh computation.  Regenerate it with
``python -c "from beadpress.structure._references import write_tables; write_tables()"``.
"""

from __future__ import annotations

import functools
import os

import numpy as np

from . import reference as R
from ._features import NAMES, features

CLASSES = ("sc", "bcc", "fcc", "hcp", "sh", "ci16", "ci8", "other")
CRYSTAL_CLASSES = CLASSES[:-1]

#: Bain path (body-centred tetragonal, c/a from 1 = BCC to sqrt 2 = FCC): beads are called "bcc" for
#: c/a < BAIN_SWITCH and "fcc" from there on (the geometric mean of the two end points, 2**0.25 = 1.189).
BAIN_SWITCH = 2.0**0.25
#: cI16 16c parameter x below which the structure is called "bcc" (cI16 -> BCC continuously as x -> 0;
#: below this x the cI16 distortion is smaller than the 2 % noise the classifier must tolerate).
CI16_X_MIN = 0.015
#: cI8 (I-43m, 8c (x, x, x)) parameter x below which the structure is called "sc" (x = 1/4 is SC; the same
#: bead displacement, 0.015 * sqrt 3 cubic edges, as CI16_X_MIN)
CI8_X_MIN = 0.265

#: Parameters of the reference families: BCT c/a, HCP c/a, SH c/a, cI16 x.
FAMILIES = {
    "bct": np.round(np.arange(0.90, 1.60 + 1e-9, 0.01), 4),
    "hcp": np.round(np.arange(1.50, 1.78 + 1e-9, 0.01), 4),
    "sh": np.round(np.arange(0.85, 1.20 + 1e-9, 0.01), 4),
    "ci16": np.round(np.arange(0.003, 0.09 + 1e-9, 0.001), 4),
    "ci8": np.round(np.arange(0.252, 0.33 + 1e-9, 0.002), 4),
}

#: Noise model used to set the scales and the noisy references: every Cartesian component of every bead
#: displaced by a Gaussian of standard deviation NOISE times the nearest-neighbour distance.
NOISE = 0.02
NOISY_REFERENCE_LEVELS = (0.01, 0.02, 0.03)
#: further noisy references, each with the descriptor spread measured at its own noise level (so that a
#: crystal with up to 6 % noise is near a reference of its class, and a bead far from every one is "other")
HIGH_NOISE_LEVELS = (0.04, 0.05, 0.06)
_SEED = 12345
_DATA = os.path.join(os.path.dirname(__file__), "_reference_data.npz")
VERSION = 6  # bump when descriptors or families change

#: reference families; within one family the scales are shared, so that the label switch inside a family
#: (Bain path: bcc/fcc at BAIN_SWITCH; cI16 -> bcc at CI16_X_MIN) lies exactly at the parameter threshold
FAMILY_NAMES = ("sc", "bct", "hcp", "sh", "ci16", "ci8")
CLASS_FAMILY = {"sc": "sc", "bcc": "bct", "fcc": "bct", "hcp": "hcp", "sh": "sh", "ci16": "ci16", "ci8": "ci8"}


def _bain_params():
    ca = set(FAMILIES["bct"].tolist())
    ca |= {BAIN_SWITCH - 1e-4, BAIN_SWITCH + 1e-4}
    return sorted(ca)


def _representatives():
    return {
        "sc": [R.sc(6)],
        "bcc": [R.bcc(5), R.bct(5, 1.05), R.bct(5, 1.1), R.bct(5, 1.15)],
        "fcc": [R.fcc(5), R.bct(5, 1.23), R.bct(5, 1.3)],
        "hcp": [R.hcp((5, 3, 3)), R.hcp((5, 3, 3), 1.55), R.hcp((5, 3, 3), 1.72)],
        "sh": [R.sh((5, 3, 5)), R.sh((5, 3, 5), 0.9), R.sh((5, 3, 5), 1.1)],
        "ci16": [R.ci16(2, 0.02), R.ci16(2, 0.035), R.ci16(2, 0.05)],
        "ci8": [R.ci8(3, 0.28), R.ci8(3, 0.295), R.ci8(3, 0.31)],
    }


def compute_tables():
    """Compute the reference table from scratch (deterministic).

    Returns a dict with ``labels`` (M,) class names, ``params`` (M,) family parameter (NaN for noisy
    references), ``noise`` (M,) noise level of the reference (0 = ideal), ``raw`` and ``smooth`` (M, F) mean
    descriptors, ``family`` (M,) index into FAMILY_NAMES, and ``row_scale_raw``/``row_scale_smooth`` (M, F) the
    spread (standard deviation) used for every reference: the family's spread under the NOISE model for the
    ideal references and those up to 3 % noise, the family's spread at the reference's own noise level for
    HIGH_NOISE_LEVELS.
    """
    labels, params, noise, raw, smo, fam, srow_raw, srow_smo = [], [], [], [], [], [], [], []

    def add(label, param, sigma, box, pos, family=None, scale=None):
        f, fs = features(box, pos)
        fam.append(family or CLASS_FAMILY[label])
        labels.append(label)
        params.append(param)
        noise.append(sigma)
        raw.append(f.mean(axis=0))
        smo.append(fs.mean(axis=0))
        srow_raw.append(None if scale is None else scale[0])
        srow_smo.append(None if scale is None else scale[1])
        return f, fs

    add("sc", 1.0, 0.0, *R.sc(1))
    for ca in _bain_params():
        add("bcc" if ca < BAIN_SWITCH else "fcc", ca, 0.0, *R.bct(1, ca))
    for ca in FAMILIES["hcp"]:
        add("hcp", ca, 0.0, *R.hcp(1, ca))
    for ca in FAMILIES["sh"]:
        add("sh", ca, 0.0, *R.sh(1, ca))
    for x in FAMILIES["ci16"]:
        add("ci16" if x >= CI16_X_MIN else "bcc", x, 0.0, *R.ci16(1, x), family="ci16")
    for x in FAMILIES["ci8"]:
        add("ci8" if x >= CI8_X_MIN else "sc", x, 0.0, *R.ci8(1, x), family="ci8")

    rng = np.random.default_rng(_SEED)
    d = 0.02  # nearest-neighbour distance of the reference builders
    s_raw, s_smo = [], []
    for family in FAMILY_NAMES:
        r_raw, r_smo = [], []
        members = [c for c in CRYSTAL_CLASSES if CLASS_FAMILY[c] == family]
        for cls, (box, pos) in [(c, bp) for c in members for bp in _representatives()[c]]:
            for sigma in NOISY_REFERENCE_LEVELS:
                p = np.mod(pos + rng.normal(0.0, sigma * d, pos.shape), box)
                f, fs = add(cls, np.nan, sigma, box, p)
                if sigma == NOISE:
                    r_raw.append(f.std(axis=0))
                    r_smo.append(fs.std(axis=0))
        s_raw.append(np.sqrt(np.mean(np.square(r_raw), axis=0)))
        s_smo.append(np.sqrt(np.mean(np.square(r_smo), axis=0)))
    for family in FAMILY_NAMES:
        members = [c for c in CRYSTAL_CLASSES if CLASS_FAMILY[c] == family]
        for sigma in HIGH_NOISE_LEVELS:
            rows = []
            for cls, (box, pos) in [(c, bp) for c in members for bp in _representatives()[c]]:
                p = np.mod(pos + rng.normal(0.0, sigma * d, pos.shape), box)
                f, fs = features(box, p)
                rows.append((cls, f, fs))
            sc_raw = np.sqrt(np.mean([np.square(f.std(axis=0)) for _, f, _ in rows], axis=0))
            sc_smo = np.sqrt(np.mean([np.square(fs.std(axis=0)) for _, _, fs in rows], axis=0))
            for cls, f, fs in rows:
                fam.append(family)
                labels.append(cls)
                params.append(np.nan)
                noise.append(sigma)
                raw.append(f.mean(axis=0))
                smo.append(fs.mean(axis=0))
                srow_raw.append(np.maximum(sc_raw, 0.003))
                srow_smo.append(np.maximum(sc_smo, 0.002))
    scale_raw = np.maximum(np.array(s_raw), 0.003)
    scale_smooth = np.maximum(np.array(s_smo), 0.002)
    fam_idx = np.array([FAMILY_NAMES.index(f) for f in fam])
    row_raw = np.array([scale_raw[fi] if s is None else s for fi, s in zip(fam_idx, srow_raw)])
    row_smo = np.array([scale_smooth[fi] if s is None else s for fi, s in zip(fam_idx, srow_smo)])
    return {
        "version": np.array(VERSION),
        "names": np.array(NAMES),
        "labels": np.array(labels),
        "family": fam_idx,
        "params": np.array(params, dtype=float),
        "noise": np.array(noise, dtype=float),
        "raw": np.array(raw),
        "smooth": np.array(smo),
        "scale_raw": scale_raw,
        "scale_smooth": scale_smooth,
        "row_scale_raw": row_raw,
        "row_scale_smooth": row_smo,
    }


def write_tables(path: str = _DATA) -> None:
    np.savez_compressed(path, **compute_tables())


@functools.lru_cache(maxsize=1)
def tables():
    """The shipped reference table (recomputed, not written, if missing or stale)."""
    try:
        with np.load(_DATA) as z:
            t = {k: z[k] for k in z.files}
        if int(t["version"]) == VERSION and tuple(t["names"]) == NAMES:
            return t
    except (OSError, KeyError, ValueError):
        pass
    return compute_tables()
