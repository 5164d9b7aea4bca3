"""Grains (orientation-connected regions), local lattice orientations, per-grain cI16 and the verdict words
(polycrystalline, dhcp, amorphous with local order); small cells, so the whole file runs in well under a
minute (the >= 10,000-bead comparison with OVITO is validation/structure/grains.py)."""

import math

import numpy as np
import pytest
from bench_crystals import noisy, stacking
from polycrystals import ci16_bcc_bicrystal, voronoi
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation
from structure_helpers import add_noise, crystal

from beadpress.structure import CLASSES, Classifier, _orient, identify
from beadpress.structure import reference as R
from beadpress.structure.grains import segment


def _matched(found, truth):
    t = np.zeros((found.max() + 1, truth.max() + 1))
    ok = found >= 0
    np.add.at(t, (found[ok], truth[ok]), 1)
    r, c = linear_sum_assignment(-t)
    return t[r, c].sum() / len(found)


def test_misorientation_angles():
    q = lambda rot: _orient.quat_from_matrix(rot.as_matrix())
    z90 = Rotation.from_euler("z", 90, degrees=True)
    z45 = Rotation.from_euler("z", 45, degrees=True)
    z60 = Rotation.from_euler("z", 60, degrees=True)
    one = Rotation.identity()
    assert _orient.misorientation(q(one), q(z90), 0) == pytest.approx(0, abs=1e-6)  # cubic: 90 deg is nothing
    assert _orient.misorientation(q(one), q(z45), 0) == pytest.approx(45, abs=1e-6)
    assert _orient.misorientation(q(one), q(z60), 1) == pytest.approx(0, abs=1e-6)  # hexagonal about c
    assert _orient.misorientation(q(one), q(z90), 1) == pytest.approx(30, abs=1e-6)
    # the largest cubic misorientation is 62.8 degrees: nothing above it
    rots = Rotation.random(200, random_state=3)
    ang = [_orient.misorientation(q(one), q(r), 0) for r in rots]
    assert max(ang) < 62.81


@pytest.mark.parametrize("name,cells,x", [("bcc", 4, None), ("fcc", 3, None), ("sc", 5, None), ("hcp", (4, 3, 3), None),
                                          ("sh", (4, 3, 4), None), ("ci16", 2, 0.04), ("ci16", 2, 0.07),
                                          ("ci8", 3, 0.31)])
def test_orientation_recovers_the_rotation(name, cells, x):
    if name == "ci16":
        box, pos = R.ci16(cells, x)
    elif name == "ci8":
        box, pos = R.ci8(cells, x)
    else:
        box, pos, _ = crystal(name, cells)
    rot = Rotation.from_euler("xyz", [20, -35, 50], degrees=True)
    p = add_noise(box, pos, 0.01, seed=1)
    m, p = np.diag(box) @ rot.as_matrix().T, p @ rot.as_matrix().T  # the noisy crystal in a rotated cell
    cls = Classifier().compute(m, p)
    code = CLASSES.index(name)
    quat, rms = _orient.orientations(cls._vec, np.full(len(p), code), cls.parameter)
    # the fit takes the sample onto the lattice frame: R_fit = rot^-1, up to the lattice's rotations
    want = _orient.quat_from_matrix(rot.as_matrix().T)
    ang = np.array([_orient.misorientation(want, qq, _orient.GROUP_OF[code]) for qq in quat])
    assert np.mean(ang < 3.0) >= 0.97, (np.median(ang), np.mean(ang < 3))


def test_polycrystal_grains_match_the_true_grains():
    box, pos, truth, rots = voronoi("bcc", 3, 3000, seed=7, rotations=True)
    v = identify(box, pos)
    assert v.phase == "polycrystalline bcc", v.summary()
    assert len(v.grain_table) == 3
    assert _matched(v.grain_ids, truth) >= 0.9
    # mean orientations: each grain's is its true rotation (sample -> lattice: rot^-1), within 2 degrees
    for g in v.grain_table:
        t = np.bincount(truth[v.grain_ids == g.id]).argmax()
        want = _orient.quat_from_matrix(rots[t].as_matrix().T)
        assert _orient.misorientation(want, g.quaternion, 0) < 2.0
        for h, ang in g.neighbours.items():  # and the misorientation to a neighbour is the true one
            th = np.bincount(truth[v.grain_ids == h]).argmax()
            true = _orient.misorientation(want, _orient.quat_from_matrix(rots[th].as_matrix().T), 0)
            assert ang == pytest.approx(true, abs=2.0)
    assert v.long_range_order and v.to_dict()["grain_table"][0]["class"] == "bcc"


def test_threshold_in_degrees_merges_grains_misoriented_less():
    """Two BCC grains 5 degrees apart are one grain at a 8-degree threshold and two at 3 degrees."""
    box, pos = R.bcc(12)
    rot = Rotation.from_euler("z", 5, degrees=True).as_matrix()
    half = pos[:, 0] < box[0] / 2
    centre = box / 2
    p = pos.copy()
    p[half] = (pos[half] - centre) @ rot.T + centre  # a 5-degree twist of one half (boundaries disordered)
    cls = Classifier().compute(None, p)
    codes = cls.codes
    q, _ = cls.orientations_for(codes)
    n1 = len(segment(codes, q, cls._idx, cls._wts[-1], threshold=8.0, min_size=100)[1])
    n2 = len(segment(codes, q, cls._idx, cls._wts[-1], threshold=3.0, min_size=100)[1])
    assert n1 == 1 and n2 == 2, (n1, n2)


def test_ci16_bcc_bicrystal_is_mixed():
    box, pos, half = ci16_bcc_bicrystal(cells=(5, 5, 6))
    v = identify(box, pos)
    assert v.phase in ("mixed bcc + cI16", "mixed cI16 + bcc"), v.summary()
    assert np.mean(v.labels[half == 0] == "ci16") >= 0.8
    assert np.mean(v.labels[half == 1] == "bcc") >= 0.8
    assert v.fractions["ci16"] >= 0.4 and v.fractions["bcc"] >= 0.4
    assert v.ci16_confirmed
    classes = sorted(g.cls for g in v.grain_table)
    assert classes == ["bcc", "ci16"]
    # coherent: the two grains have one orientation
    assert v.grain_table[0].neighbours[1] < 3.0


def test_noisy_bcc_is_not_cI16_per_grain():
    """BCC with 6 % noise has cI16-like beads; no grain of them has cI16's reflections."""
    box, pos, _ = crystal("bcc", 8)
    v = identify(box, add_noise(box, pos, 0.06, seed=2))
    assert v.phase == "defective bcc", v.summary()
    assert v.fractions["ci16"] < 0.01


@pytest.mark.parametrize("noise", [0.0, 0.02])
def test_abac_stacking_is_dhcp(noise):
    box, pos, _ = stacking("ABAC" * 3)
    p = noisy(box, pos, noise, 1) if noise else pos
    v = identify(box, p)
    assert v.phase == ("defect-free dhcp" if noise == 0 else "defective dhcp"), v.summary()
    assert v.fractions["fcc"] == pytest.approx(0.5, abs=0.02) and v.fractions["hcp"] == pytest.approx(0.5, abs=0.02)
    if noise == 0:
        assert v.space_group == 194 and v.pearson == "hP4"


def test_fcc_hcp_halves_are_not_dhcp():
    box, pos, _ = stacking("ABCABCABCABC" + "ABABABABABAB")
    assert identify(box, pos).phase == "mixed fcc + hcp"


def test_verdicts_agree_with_the_long_range_order_flag(amorphous):
    cases = [amorphous, crystal("fcc", 3)[:2], R.ci16(2, 0.04), voronoi("fcc", 3, 3000, seed=1)[:2]]
    for box, pos in cases:
        v = identify(box, pos)
        assert v.phase.startswith("amorphous") != v.long_range_order, (v.phase, v.long_range_order)


def test_disordered_cell_with_local_motifs_says_amorphous():
    """Beads with random orientations: each bead's own shell is a (noisy) BCC motif, but no two beads agree:
    no grain, no Bragg peak: 'amorphous (local bcc-like order ..)', never 'defective bcc'."""
    from beadpress.structure.verdict import _phase

    fr = {c: 0.0 for c in CLASSES}
    fr["bcc"], fr["other"] = 0.8, 0.2
    phase = _phase(fr, {c: [] for c in CLASSES[:-1]}, None, False, n=1000, table=[])
    assert phase == "amorphous (local bcc-like order 80 %)"


def test_grain_column_and_render(tmp_path):
    from beadpress.study import grainmap

    box, pos, truth = voronoi("fcc", 3, 2000, seed=4)
    rgba, ids, table = grainmap.grain_colours(box, pos)
    assert len(table) == 3 and rgba.shape == (len(pos), 4)
    # one colour per grain
    for g in table:
        assert len(np.unique(rgba[ids == g.id], axis=0)) == 1
    assert math.isclose(_matched(ids, truth), 1.0, abs_tol=0.1)
    # identify --write: the grain column is the verdict's grain ids; render --colour grain draws them
    from ase.io import read

    from beadpress.structure.cli import main as identify_main
    from beadpress.structure.io import write_classes
    from beadpress.study import render

    src = tmp_path / "poly.extxyz"
    write_classes(str(src), box, pos, np.array(["fcc"] * len(pos)))
    out = tmp_path / "classes.extxyz"
    assert identify_main([str(src), "--write", str(out), "--no-symmetry"]) == 0
    assert np.array_equal(read(str(out)).arrays["grain"], ids)
    png = tmp_path / "grains.png"
    assert render.main([str(src), "-o", str(png), "--colour", "grain", "--final-only", "--radius", "0.01"]) == 0
    assert png.stat().st_size > 10000


def test_sc5_collapse_product_is_amorphous_with_local_ci8_order():
    """SC 5^3 collapsed (beadpress run, validation/structure/data): no Bragg peak, space group 1, no grain: the
    verdict says amorphous and names its local motif (it used to be "defective cI8")."""
    import os

    from beadpress.structure.io import read_structure

    root = os.path.join(os.path.dirname(__file__), "..", "..")
    box, pos = read_structure(os.path.join(root, "validation", "structure", "data", "sc5_sigma1e6_final.extxyz"))
    v = identify(box, pos)
    assert v.phase == "amorphous (local cI8-like order 100 %)", v.summary()
    assert not v.long_range_order and v.space_group == 1
