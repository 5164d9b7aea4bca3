"""Per-bead classification: accuracy on ideal, noisy and rotated crystals, and on amorphous packings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from structure_helpers import (
    D,
    add_noise,
    bain,
    crystal,
    rotated_cluster,
    rotated_periodic,
)

from beadpress.structure import BAIN_SWITCH, CLASSES, Classifier

IDEAL = [
    ("sc", 3), ("sc", 5),
    ("bcc", 2), ("bcc", 3), ("bcc", 5),
    ("fcc", 2), ("fcc", 4),
    ("hcp", 2), ("hcp", (4, 2, 3)),
    ("sh", 2), ("sh", (3, 2, 4)),
]
CI16_X = (0.02, 0.0366, 0.05)


def _frac_correct(box, pos, expected):
    cls = Classifier().compute(box, pos)
    return float(np.mean(cls.labels == expected)), cls


@pytest.mark.parametrize("name,cells", IDEAL)
@pytest.mark.parametrize("compression", [0.0, 0.01, 0.03])
def test_ideal_and_compressed_crystals_are_100_percent(name, cells, compression):
    box, pos, expected = crystal(name, cells)
    s = 1.0 - compression  # uniform compression: every length shrinks by `compression`
    frac, cls = _frac_correct(box * s, pos * s, expected)
    assert frac == 1.0, cls.fractions


@pytest.mark.parametrize("x", CI16_X)
@pytest.mark.parametrize("cells", [1, 2])
@pytest.mark.parametrize("compression", [0.0, 0.03])
def test_ideal_ci16_is_100_percent(x, cells, compression):
    box, pos, _ = crystal("ci16", cells, x=x)
    s = 1.0 - compression
    frac, cls = _frac_correct(box * s, pos * s, "ci16")
    assert frac == 1.0, cls.fractions


@pytest.mark.parametrize("c_over_a", np.round(np.linspace(1.0, math.sqrt(2.0), 13), 4).tolist() + [1.18, 1.20])
def test_bain_path_is_100_percent(c_over_a):
    """BCC (c/a = 1) -> FCC (c/a = sqrt 2): "bcc" below c/a = 2**0.25 = 1.189, "fcc" from there on."""
    expected = "bcc" if c_over_a < BAIN_SWITCH else "fcc"
    box, pos = bain(3, c_over_a)
    frac, cls = _frac_correct(box, pos, expected)
    assert frac == 1.0, (c_over_a, cls.fractions)


def test_bain_switch_is_sharp():
    for ca, expected in ((BAIN_SWITCH - 0.002, "bcc"), (BAIN_SWITCH + 0.002, "fcc")):
        frac, cls = _frac_correct(*bain(2, ca), expected)
        assert frac == 1.0, (ca, cls.fractions)


@pytest.mark.parametrize("name", ["sc", "bcc", "fcc", "hcp", "sh", "ci16"])
def test_random_rotation_free_cluster(name):
    """A randomly rotated ball cut from the crystal, free boundaries: every interior bead correct."""
    cells = {"sc": 6, "bcc": 5, "fcc": 4, "hcp": (6, 4, 4), "sh": (6, 4, 6), "ci16": 3}[name]
    box, pos, expected = crystal(name, cells)
    for seed in (1, 2):
        ball, interior = rotated_cluster(box, pos, seed)
        assert interior.sum() > 50
        cls = Classifier().compute(None, ball)
        assert np.all(cls.labels[interior] == expected), cls.fractions


@pytest.mark.parametrize("name", ["sc", "bcc", "fcc", "hcp", "sh", "ci16"])
def test_random_rotation_triclinic_cell(name):
    """The periodic crystal in a randomly rotated cell (a general 3x3 box): 100 %."""
    box, pos, expected = crystal(name, 2)
    m, p = rotated_periodic(box, pos, seed=5)
    frac, cls = _frac_correct(m, p, expected)
    assert frac == 1.0, cls.fractions


@pytest.mark.parametrize(
    "name,cells",
    [("sc", 6), ("bcc", 5), ("fcc", 4), ("hcp", (5, 3, 3)), ("sh", (5, 3, 5))] + [("ci16", 3)],
)
def test_noise_two_percent_at_least_95_percent(name, cells):
    """Gaussian noise, standard deviation 2 % of the nearest-neighbour distance per Cartesian component."""
    xs = CI16_X if name == "ci16" else (None,)
    for x in xs:
        box, pos, expected = crystal(name, cells, x=x or 0.05)
        for seed in (11, 12):
            frac, cls = _frac_correct(box, add_noise(box, pos, 0.02, seed), expected)
            assert frac >= 0.95, (name, x, cls.fractions)


@pytest.mark.parametrize("c_over_a", [1.05, 1.1, 1.3])
def test_noise_on_bain_path(c_over_a):
    expected = "bcc" if c_over_a < BAIN_SWITCH else "fcc"
    box, pos = bain(4, c_over_a)
    frac, cls = _frac_correct(box, add_noise(box, pos, 0.02, 3), expected)
    assert frac >= 0.95, cls.fractions


def test_amorphous_beads_are_other(amorphous):
    cls = Classifier().compute(*amorphous)
    assert cls.fractions["other"] >= 0.95, cls.fractions


def test_labels_codes_fractions_consistent():
    box, pos, _ = crystal("fcc", 2)
    cls = Classifier().compute(box, pos)
    assert cls.labels.shape == (len(pos),)
    assert np.all(np.array(CLASSES)[cls.codes] == cls.labels)
    assert set(cls.fractions) == set(CLASSES)
    assert abs(sum(cls.fractions.values()) - 1.0) < 1e-12
    assert cls.descriptors.shape == (len(pos), len(cls.descriptor_names))


def test_classifier_requires_compute():
    with pytest.raises(RuntimeError):
        _ = Classifier().labels


def test_bad_inputs_raise_valueerror():
    with pytest.raises(ValueError):
        Classifier().compute(np.ones(3), np.zeros((4, 2)))
    with pytest.raises(ValueError):
        Classifier().compute(np.ones(2), np.zeros((4, 3)))
    with pytest.raises(ValueError):
        Classifier().compute(np.ones(3), np.full((4, 3), np.nan))


def test_displaced_bead_is_other():
    box, pos, _ = crystal("fcc", 4)
    pos = pos.copy()
    pos[10] += np.array([0.3, 0.2, 0.1]) * D
    cls = Classifier().compute(box, pos)
    assert cls.labels[10] == "other"
    assert cls.fractions["fcc"] > 0.9


def test_grains_single_crystal_and_bicrystal():
    box, pos, _ = crystal("fcc", 3)
    cls = Classifier().compute(box, pos)
    assert cls.grains["fcc"] == [len(pos)]
    assert np.all(cls.grain_ids == 0)
    # two FCC blocks, the second rotated by 35 degrees about x, side by side (free boundaries)
    from scipy.spatial.transform import Rotation

    b, p, _ = crystal("fcc", 8)
    p = p - b / 2
    a = p[np.all(np.abs(p) < 5 * D, axis=1) & (p[:, 0] < 0)]
    rot = Rotation.from_euler("x", 35, degrees=True)
    bb = rot.apply(p)
    bb = bb[np.all(np.abs(bb) < 5 * D, axis=1)]
    bb = bb[bb[:, 0] >= 0] + np.array([0.95 * D, 0, 0])
    cls = Classifier().compute(None, np.concatenate([a, bb]))
    big = [g for g in cls.grains["fcc"] if g >= 30]
    assert len(big) == 2, cls.grains
