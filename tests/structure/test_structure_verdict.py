"""Whole-cell verdicts, grains, global symmetry and the cI16 structure-factor signal."""

from __future__ import annotations

import numpy as np
import pytest
from structure_helpers import D, add_noise, crystal, fcc_bcc_slab

from beadpress.engine import lattice
from beadpress.structure import EXPECTED_GROUPS, identify, phase_summary, space_group
from beadpress.structure import reference as R

PHASE_NAME = {"sc": "sc", "bcc": "bcc", "fcc": "fcc", "hcp": "hcp", "sh": "sh", "ci16": "cI16"}
IDEAL_GROUP = {"sc": 221, "bcc": 229, "fcc": 225, "hcp": 194, "sh": 191, "ci16": 220}


@pytest.mark.parametrize("name,cells", [("sc", 3), ("bcc", 3), ("fcc", 2), ("hcp", 2), ("sh", 2), ("ci16", 1),
                                        ("ci16", 2)])
def test_ideal_cells_are_defect_free_with_their_space_group(name, cells):
    box, pos, _ = crystal(name, cells)
    v = identify(box, pos)
    assert v.phase == f"defect-free {PHASE_NAME[name]}"
    assert v.space_group == IDEAL_GROUP[name]
    assert v.fractions[name] == 1.0
    assert v.grains[name] == [len(pos)]
    want = f"defect-free {PHASE_NAME[name]} (100.0 % {PHASE_NAME[name]}, 1 grain, space group {IDEAL_GROUP[name]})"
    assert v.summary() == want


@pytest.mark.parametrize("x", [0.02, 0.0366, 0.05])
def test_ci16_cells(x):
    box, pos, _ = crystal("ci16", 2, x=x)
    v = identify(box * 0.98, pos * 0.98)
    assert v.phase == "defect-free cI16"
    assert v.space_group == 220


def test_mixed_fcc_bcc():
    box, pos, _ = fcc_bcc_slab()
    v = identify(box, pos)
    assert v.phase in ("mixed fcc + bcc", "mixed bcc + fcc"), v.summary()
    assert v.fractions["fcc"] > 0.3 and v.fractions["bcc"] > 0.3
    assert len(v.grains["fcc"]) == 1 and len(v.grains["bcc"]) == 1


def test_random_dense_packing_is_amorphous(amorphous):
    v = identify(*amorphous)
    assert v.phase == "amorphous"
    assert v.space_group in (None, 1)


def test_ci16_with_a_few_displaced_beads_is_defective():
    box, pos, _ = crystal("ci16", 3)
    rng = np.random.default_rng(4)
    pos = pos.copy()
    idx = rng.choice(len(pos), 3, replace=False)
    pos[idx] += rng.normal(0.0, 0.15 * D, (3, 3))
    v = identify(box, pos)
    assert v.phase == "defective cI16", v.summary()


def test_ci16_with_one_slightly_displaced_bead_is_defective_by_symmetry():
    box, pos, _ = crystal("ci16", 2)
    pos = pos.copy()
    pos[7] += np.array([0.05, 0.0, 0.0]) * D  # too small to change the bead's class
    v = identify(box, pos)
    assert v.fractions["ci16"] == 1.0
    assert v.space_group not in EXPECTED_GROUPS["ci16"]
    assert v.phase == "defective cI16"


def test_noisy_crystal_is_defective_not_defect_free():
    box, pos, _ = crystal("bcc", 4)
    v = identify(box, add_noise(box, pos, 0.02, 1))
    assert v.phase == "defective bcc"
    assert v.fractions["bcc"] == 1.0
    # the same for a cell too big for the symmetry search: it does not fold, so it is not defect-free
    v = identify(box, add_noise(box, pos, 0.02, 1), max_symmetry_beads=64)
    assert v.phase == "defective bcc" and v.space_group is None
    box, pos, _ = crystal("bcc", 6)
    v = identify(box, pos, max_symmetry_beads=64)  # 432 beads fold onto 2
    assert v.phase == "defect-free bcc" and v.space_group == 229


def test_uniformly_compressed_bcc_runs_are_bcc():
    """Final frames of hydrostatic compression of BCC 2x2x2 and 4x4x4 stay BCC when the lattice stays ideal."""
    for cells in (2, 4):
        box, pos = lattice.build("bcc", cells, 0.01)
        for strain in (0.01, 0.03):
            v = identify(box * (1 - strain), pos * (1 - strain))
            assert v.phase == "defect-free bcc" and v.space_group == 229


def test_ci16_signal_separates_ci16_from_bcc():
    b1, p1, _ = crystal("ci16", 2, x=0.05)
    b2, p2, _ = crystal("bcc", 4)
    b3, p3, _ = crystal("ci16", 2, x=0.02)
    s_ci16 = identify(b1, p1, symmetry=False).ci16_signal
    s_bcc = identify(b2, p2, symmetry=False).ci16_signal
    s_small = identify(b3, p3, symmetry=False).ci16_signal
    assert s_bcc < 1e-12
    assert s_ci16 > 0.1
    assert s_small > 0.03
    noisy = identify(b2, add_noise(b2, p2, 0.02, 2), symmetry=False).ci16_signal
    assert noisy < 0.01


def test_space_group_of_strained_and_big_cells():
    box, pos = R.bct(3, 1.1)
    assert space_group(box, pos) == 139
    box, pos = lattice.build("bcc", 20, 0.01)  # 16,000 beads: folded onto the unit cell first
    assert space_group(box, pos) == 229


def test_symmetry_search_runs_in_process_and_ignores_a_moyopy_py_in_the_working_directory(tmp_path, monkeypatch):
    """No child process: a stray moyopy.py in the working directory is never imported or executed."""
    import subprocess

    (tmp_path / "moyopy.py").write_text("raise SystemExit('the working directory was imported')\n")
    monkeypatch.chdir(tmp_path)

    def no_child(*a, **k):
        raise AssertionError("a child process was started")

    monkeypatch.setattr(subprocess, "run", no_child)
    monkeypatch.setattr(subprocess, "Popen", no_child)
    box, pos, _ = crystal("ci16", 2)
    assert space_group(box, pos) == 220


def test_space_group_free_cluster_is_none():
    _, pos, _ = crystal("fcc", 2)
    assert space_group(None, pos) is None


def test_phase_summary():
    box, pos, _ = crystal("ci16", 1)
    phase, fr = phase_summary(box, pos)
    assert phase == "defect-free cI16"
    assert fr["ci16"] == 1.0 and set(fr) == {"sc", "bcc", "fcc", "hcp", "sh", "ci16", "ci8", "other"}
    assert all(isinstance(v, float) for v in fr.values())


def test_verdict_to_dict_is_json_ready():
    import json

    box, pos, _ = crystal("hcp", 2)
    d = identify(box, pos).to_dict()
    json.dumps(d)
    assert d["phase"] == "defect-free hcp" and d["space_group"] == 194 and d["grains"]["hcp"] == [len(pos)]


def _rotated_ci16(noise, seed=0, n=2, x=0.04):
    """cI16 in a cell with vectors n [110], n [-110], n [001] (cubic units), the whole cell rotated at random:
    its cubic axes lie along no cell vector."""
    from scipy.spatial.transform import Rotation

    from beadpress.structure import reference as R

    box, pos = R.ci16(1, x)
    a = box[0]
    cell = np.array([[n, n, 0], [-n, n, 0], [0, 0, n]], float) * a
    block = np.concatenate([pos + np.array([i, j, k]) * a for i in range(-2 * n, 2 * n + 1)
                            for j in range(-2 * n, 2 * n + 1) for k in range(n)])
    f = block @ np.linalg.inv(cell)
    pts = block[np.all((f >= -1e-9) & (f < 1 - 1e-9), axis=1)]
    rot = Rotation.random(random_state=seed).as_matrix()
    rng = np.random.default_rng(seed)
    return cell @ rot.T, pts @ rot.T + rng.normal(0.0, noise * 0.02, pts.shape)


@pytest.mark.parametrize("noise", [0.02, 0.04])
def test_ci16_reflections_found_whatever_the_cubic_axes(noise):
    """A noisy cI16 whose cubic axes are rotated against the cell: no space group within the 1 % tolerance, so
    only its reflections can confirm it; they are looked for along the axes found from its {220} peaks."""
    box, pos = _rotated_ci16(noise)
    assert len(pos) == 256
    v = identify(box, pos)
    assert v.ci16_confirmed and v.phase == "defective cI16", v.summary()
    assert v.ci16_signal > 0.1


def test_unconfirmed_ci16_beads_of_a_noisy_bcc_crystal_are_bcc():
    """At 6 % noise a few beads of a small BCC cell look locally like cI16 (a distorted BCC); without cI16's
    long-range order they are BCC beads, not "other" (BCC 3^3, 20 seeds)."""
    import bench_crystals as B

    box, pos, truth = B.bcc(3)
    acc = [np.mean(identify(box, B.noisy(box, pos, 0.06, seed)).labels == truth) for seed in range(20)]
    assert min(acc) >= 0.95, sorted(acc)[:3]
