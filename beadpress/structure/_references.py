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

CLASSES = ("sc", "bcc", "fcc", "hcp", "sh", "ci16", "other")
CRYSTAL_CLASSES = CLASSES[:-1]

#: Bain path (body-centred tetragonal, c/a from 1 = BCC to sqrt 2 = FCC): beads are called "bcc" for
#: c/a < BAIN_SWITCH and "fcc" from there on (the geometric mean of the two end points, 2**0.25 = 1.189).
BAIN_SWITCH = 2.0**0.25
#: cI16 16c parameter x below which the structure is called "bcc" (cI16 -> BCC continuously as x -> 0;
#: below this x the cI16 distortion is smaller than the 2 % noise the classifier must tolerate).
CI16_X_MIN = 0.015

#: Parameters of the reference families: BCT c/a, HCP c/a, SH c/a, cI16 x.
FAMILIES = {
    "bct": np.round(np.arange(0.90, 1.60 + 1e-9, 0.01), 4),
    "hcp": np.round(np.arange(1.50, 1.78 + 1e-9, 0.01), 4),
    "sh": np.round(np.arange(0.85, 1.20 + 1e-9, 0.01), 4),
    "ci16": np.round(np.arange(0.003, 0.09 + 1e-9, 0.001), 4),
}

#: Noise model used to set the scales and the noisy references: every Cartesian component of every bead
#: displaced by a Gaussian of standard deviation NOISE times the nearest-neighbour distance.
NOISE = 0.02
NOISY_REFERENCE_LEVELS = (0.01, 0.02, 0.03)
_SEED = 12345
_DATA = os.path.join(os.path.dirname(__file__), "_reference_data.npz")
VERSION = 4  # bump when descriptors or families change

#: reference families; within one family the scales are shared, so that the label switch inside a family
#: (Bain path: bcc/fcc at BAIN_SWITCH; cI16 -> bcc at CI16_X_MIN) lies exactly at the parameter threshold
FAMILY_NAMES = ("sc", "bct", "hcp", "sh", "ci16")
CLASS_FAMILY = {"sc": "sc", "bcc": "bct", "fcc": "bct", "hcp": "hcp", "sh": "sh", "ci16": "ci16"}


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
    }


def compute_tables():
    """Compute the reference table from scratch (deterministic).

    Returns a dict with ``labels`` (M,) class names, ``params`` (M,) family parameter, ``noise`` (M,) noise
    level of the reference (0 = ideal), ``raw`` and ``smooth`` (M, F) mean descriptors, and
    ``family`` (M,) index into FAMILY_NAMES, ``scale_raw``/``scale_smooth`` (5, F) standard deviations of the
    descriptors per family under the NOISE model.
    """
    labels, params, noise, raw, smo, fam = [], [], [], [], [], []

    def add(label, param, sigma, box, pos, family=None):
        f, fs = features(box, pos)
        fam.append(family or CLASS_FAMILY[label])
        labels.append(label)
        params.append(param)
        noise.append(sigma)
        raw.append(f.mean(axis=0))
        smo.append(fs.mean(axis=0))

    add("sc", 1.0, 0.0, *R.sc(1))
    for ca in _bain_params():
        add("bcc" if ca < BAIN_SWITCH else "fcc", ca, 0.0, *R.bct(1, ca))
    for ca in FAMILIES["hcp"]:
        add("hcp", ca, 0.0, *R.hcp(1, ca))
    for ca in FAMILIES["sh"]:
        add("sh", ca, 0.0, *R.sh(1, ca))
    for x in FAMILIES["ci16"]:
        add("ci16" if x >= CI16_X_MIN else "bcc", x, 0.0, *R.ci16(1, x), family="ci16")

    rng = np.random.default_rng(_SEED)
    d = 0.02  # nearest-neighbour distance of the reference builders
    s_raw, s_smo = [], []
    for family in FAMILY_NAMES:
        r_raw, r_smo = [], []
        members = [c for c in CRYSTAL_CLASSES if CLASS_FAMILY[c] == family]
        for cls, (box, pos) in [(c, bp) for c in members for bp in _representatives()[c]]:
            for sigma in NOISY_REFERENCE_LEVELS:
                p = np.mod(pos + rng.normal(0.0, sigma * d, pos.shape), box)
                add(cls, np.nan, sigma, box, p)
                if sigma == NOISE:
                    f, fs = features(box, p)
                    r_raw.append(f.std(axis=0))
                    r_smo.append(fs.std(axis=0))
        s_raw.append(np.sqrt(np.mean(np.square(r_raw), axis=0)))
        s_smo.append(np.sqrt(np.mean(np.square(r_smo), axis=0)))
    return {
        "version": np.array(VERSION),
        "names": np.array(NAMES),
        "labels": np.array(labels),
        "family": np.array([FAMILY_NAMES.index(f) for f in fam]),
        "params": np.array(params, dtype=float),
        "noise": np.array(noise, dtype=float),
        "raw": np.array(raw),
        "smooth": np.array(smo),
        "scale_raw": np.maximum(np.array(s_raw), 0.003),
        "scale_smooth": np.maximum(np.array(s_smo), 0.002),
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
