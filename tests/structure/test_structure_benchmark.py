"""Issue 14's acceptance benchmark: crystals built independently of beadpress (ASE's space-group generator,
explicit stacking sequences; tests/structure/bench_crystals.py), Gaussian noise 0-6 %, per-bead truth."""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest

import bench_crystals as B
from beadpress.structure import identify
from beadpress.structure.io import read_structure

DISPLAY = {"sc": "sc", "bcc": "bcc", "fcc": "fcc", "hcp": "hcp", "sh": "sh", "ci16": "cI16", "ci8": "cI8"}
#: issue 14: >= 95 % up to 4 % noise, >= 90 % at 6 % (>= 80 % for cI16, cI8 and SH)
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
