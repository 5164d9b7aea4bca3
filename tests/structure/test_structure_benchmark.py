"""The acceptance benchmark of structure identification: crystals built independently of beadpress (ASE's
space-group generator, explicit stacking sequences; tests/structure/bench_crystals.py), Gaussian noise 0-6 %,
per-bead truth."""

from __future__ import annotations

import itertools
import os

import bench_crystals as B
import numpy as np
import pytest

from beadpress.structure import identify
from beadpress.structure.io import read_structure

DISPLAY = {"sc": "sc", "bcc": "bcc", "fcc": "fcc", "hcp": "hcp", "sh": "sh", "ci16": "cI16", "ci8": "cI8"}
#: required per-bead accuracy: >= 95 % up to 4 % noise, >= 90 % at 6 % (>= 80 % for cI16, cI8 and SH)
THRESHOLD = {0.02: 0.95, 0.04: 0.95, 0.06: 0.90}
LOOSE = {"ci16", "ci8", "sh"}
ROOT = os.path.join(os.path.dirname(__file__), "..", "..")


@pytest.mark.parametrize("noise", [0.02, 0.04, 0.06])
@pytest.mark.parametrize("name", list(B.BENCH))
def test_noisy_crystals_per_bead_accuracy_and_verdict(name, noise):
    box, pos, truth = B.BENCH[name]()
    v = identify(box, B.noisy(box, pos, noise, seed=21))
    acc = float(np.mean(v.labels == truth))
    need = 0.80 if (noise == 0.06 and name in LOOSE) else THRESHOLD[noise]
    assert acc >= need, (name, noise, acc, v.fractions)
    assert v.phase in (f"defective {DISPLAY[name]}", f"defect-free {DISPLAY[name]}"), v.summary()


@pytest.mark.parametrize("name", list(B.BENCH))
def test_ideal_crystals_are_defect_free(name):
    box, pos, truth = B.BENCH[name]()
    v = identify(box, pos)
    assert np.all(v.labels == truth)
    assert v.phase == f"defect-free {DISPLAY[name]}", v.summary()


@pytest.mark.parametrize("noise", [0.0, 0.02, 0.04])
@pytest.mark.parametrize("name", list(B.SEQUENCES))
def test_faults_twins_and_two_phase_stacks(name, noise):
    box, pos, truth = B.faulted(name)
    v = identify(box, B.noisy(box, pos, noise, seed=5) if noise else pos)
    assert np.mean(v.labels == truth) >= 0.90, v.fractions
    assert v.phase == "mixed fcc + hcp", v.summary()


@pytest.mark.parametrize("name", list(B.SEQUENCES))
def test_faults_at_six_percent_noise_per_bead(name):
    box, pos, truth = B.faulted(name)
    v = identify(box, B.noisy(box, pos, 0.06, seed=5))
    assert np.mean(v.labels == truth) >= 0.90, v.fractions


@pytest.mark.parametrize("perm", list(itertools.permutations(range(3))))
def test_ideal_hcp_in_any_axis_order(perm):
    box, pos, _ = B.hcp((4, 4, 3))
    v = identify(*B.permute_axes(box, pos, perm))
    assert v.phase == "defect-free hcp" and v.space_group == 194, v.summary()


def test_ideal_bcc_22_with_beads_wrapped_just_below_one():
    box, pos, _ = B.bcc(22)
    frac = pos @ np.linalg.inv(box)
    frac = np.where(frac < 1e-9, 1.0 - 1e-16, frac)  # coordinate 0 written as 1 - 1e-16
    assert (frac > 0.999).any()
    v = identify(box, frac @ box)
    assert v.phase == "defect-free bcc" and v.space_group == 229, v.summary()


@pytest.mark.parametrize("kind,phase", [("tP8", "ordered crystal tP8 (P4_2/mnm, 136)"),
                                        ("tI4", "ordered crystal tI4 (I4_1/amd, 141)")])
def test_unknown_ordered_crystals_are_named(kind, phase):
    box, pos, _ = B.ordered_unknown(kind)
    v = identify(box, pos)
    assert v.phase == phase, v.summary()
    assert v.long_range_order


@pytest.mark.parametrize("seed", [0, 1])
def test_random_dense_packing_is_amorphous(seed):
    box, pos, _ = B.random_dense_packing(800, seed=seed)
    v = identify(box, pos)
    assert v.phase == "amorphous", v.summary()
    assert not v.long_range_order
    assert v.fractions["other"] >= 0.95


def test_verdict_reads_no_clock(monkeypatch):
    """The verdict cannot depend on machine load: identify never reads a clock (no time limits)."""
    import time

    def no_clock(*a):
        raise AssertionError("identify read the clock")

    for f in ("time", "perf_counter", "monotonic", "process_time"):
        monkeypatch.setattr(time, f, no_clock)
    box, pos, _ = B.ordered_unknown("tP8")
    assert identify(box, pos).space_group == 136


def test_sc4_collapse_product_is_defect_free_ci8():
    box, pos = read_structure(os.path.join(ROOT, "tests", "structure", "data", "sc4_sigma1e6_final.extxyz"))
    v = identify(box, pos, radius=0.01)
    assert v.phase == "defect-free cI8" and v.space_group == 217, v.summary()
    assert v.coordination == pytest.approx(9.0)


@pytest.mark.parametrize("name,phase", [("bcc_N2_ds0", "defect-free cI16"), ("bcc_N4_ds0", "defect-free cI16"),
                                        ("bcc_N8_ds0", "defect-free cI16"), ("sc_N3_ds0", "defect-free sc"),
                                        ("sc_N4_ds0", "defect-free sc")])
def test_yade_collapse_products(name, phase):
    path = os.path.join(ROOT, "validation", "yade_reference", f"{name}.json.xyz")
    box, pos = read_structure(path)
    v = identify(box, pos)
    assert v.phase == phase, v.summary()
    if "cI16" in phase:
        assert v.ci16_confirmed


PRODUCTS = {  # collapse products of `beadpress run` (configs next to them in validation/structure/data)
    "sc8_sigma1e6_final.extxyz": "defective cI8",
    "bcc10_sigma1e6_final.extxyz": "mixed hcp + fcc",
    # coordination 10, phi 0.7269: locally cI16-like, but its cI16 reflections are a quarter of cI16's
    "bcc12_sigma1e6_final.extxyz": "ordered crystal aP144 (P-1, 2)",
    # coordination 10, phi 0.7264: strong cI16-like reflections, but centrosymmetric C2/m, so not cI16
    "bcc16_sigma1e6_final.extxyz": "ordered crystal mC128 (C2/m, 12)",
    # PTM (cutoff 0.1) too finds fcc 0.10, hcp 0.59: the rest are distorted (other); two HCP grains 55 degrees
    # apart (OVITO's grain segmentation: 3 grains, 94 % of the beads in the same grains as beadpress's 2)
    "bcc12_ds0.03_sigma1e6_final.extxyz": "polycrystalline hcp",
    "bcc12_ds0.05_sigma1e6_final.extxyz": "mixed hcp + fcc",
    "bcc12_ds0.2_sigma1e6_final.extxyz": "mixed fcc + hcp",
    # perturbation 1e-14 R: every bead has 11 contacts, phi 0.7416, certified stable; PTM: 100 % "other"
    "bcc12_ds0.03_p1e-14_sigma1e6_final.extxyz": "ordered crystal tP4 (P4_2/mnm, 136)",
}


@pytest.mark.parametrize("name", list(PRODUCTS))
def test_collapse_products_verdicts_and_fcc_hcp_fractions_near_ptm(name):
    """Verdicts, and fcc/hcp fractions within 0.1 of OVITO PTM's at its default RMSD cutoff 0.1 (recorded by
    validation/structure/validate.py in ptm_products.json) wherever PTM knows the structure."""
    import json

    path = os.path.join(ROOT, "validation", "structure", "data", name)
    with open(os.path.join(ROOT, "validation", "structure", "ptm_products.json")) as f:
        ref = json.load(f)["files"][os.path.join("validation", "structure", "data", name)]
    box, pos = read_structure(path)
    assert len(pos) == ref["beads"]
    v = identify(box, pos)
    assert v.phase == PRODUCTS[name], v.summary()
    assert v.fractions["ci16"] == 0.0 and v.ci16_confirmed is not True
    if sum(ref["ptm"].get(c, 0.0) for c in ("fcc", "hcp", "bcc", "sc")) < 0.5:
        return  # a structure PTM has no template for (cI8: 100 % "other" with the default cutoff)
    for c in ("fcc", "hcp"):
        assert abs(v.fractions[c] - ref["ptm"].get(c, 0.0)) <= 0.1, (c, v.fractions, ref)


def _ptm_reference():
    import json

    with open(os.path.join(ROOT, "validation", "structure", "ptm_products.json")) as f:
        return json.load(f)["files"]


@pytest.mark.parametrize("path", sorted(_ptm_reference()))
def test_every_collapse_product_fcc_hcp_fractions_within_0_1_of_ptm(path):
    """beadpress's and YADE's collapse products: fcc and hcp fractions within 0.1 of OVITO 3.17 PTM's at its
    default RMSD cutoff 0.1.  (YADE's BCC 9^3 is the hardest: 1152 of its beads fit HCP at RMSD 0.0995-0.1003,
    so PTM's own hcp fraction is 0.05 at cutoff 0.0995, 0.40 at 0.1 and 0.79 at 0.1005.)"""
    ref = _ptm_reference()[path]
    box, pos = read_structure(os.path.join(ROOT, path))
    assert len(pos) == ref["beads"]
    v = identify(box, pos)
    for c in ("fcc", "hcp"):
        assert abs(v.fractions[c] - ref["ptm"].get(c, 0.0)) <= 0.1, (c, v.fractions, ref["ptm"])


def test_centrosymmetric_groups_are_those_with_an_inversion():
    """verdict.CENTROSYMMETRIC (used to rule out cI16) against moyopy's operations of all 230 groups."""
    import moyopy

    from beadpress.structure.verdict import CENTROSYMMETRIC

    for n in range(1, 231):
        rot = np.array(moyopy.operations_from_number(n).rotations)
        has_inversion = bool(np.any(np.all(rot.reshape(len(rot), -1) == -np.eye(3).ravel(), axis=1)))
        assert has_inversion == (n in CENTROSYMMETRIC), n


@pytest.mark.parametrize("perm", list(itertools.permutations(range(3))))
def test_sc4_hcp_collapse_product_in_any_axis_order(perm):
    """SC 4^3 at 10 MPa collapses to (monoclinically strained) HCP: the same verdict in every axis order,
    including the left-handed ones."""
    box, pos = read_structure(os.path.join(ROOT, "tests", "structure", "data", "sc4_sigma1e7_final.extxyz"))
    v = identify(*B.permute_axes(box, pos, perm))
    assert v.phase == "defect-free hcp" and v.space_group == 15, v.summary()
