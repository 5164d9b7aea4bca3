"""Final frames of beadpress's own runs (``beadpress run``, BCC under hydrostatic compression).

Both files were written by ``beadpress.engine.simulate.run`` with the default configuration (sigma0 = 1 MPa,
E = 1 GPa, R = 1 cm, perturbation 1e-6 R) for BCC 2x2x2 and 4x4x4; both runs converged at a volumetric
strain of about -2.6 % per axis.  A crystallographer's verdict: the perturbed BCC has relaxed into cI16
(I-43d, x = 0.031) -- the Li/Na high-pressure phase the study reports.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from beadpress.structure import Classifier, identify
from beadpress.structure.cli import main
from beadpress.structure.io import read_structure

DATA = os.path.join(os.path.dirname(__file__), "data")


@pytest.mark.parametrize("name,n", [("bcc2_sigma1e6_final.extxyz", 16), ("bcc4_sigma1e6_final.extxyz", 128)])
def test_compressed_bcc_runs_are_defect_free_ci16(name, n):
    box, pos = read_structure(os.path.join(DATA, name))
    assert len(pos) == n
    v = identify(box, pos)
    assert v.phase == "defect-free cI16"
    assert v.space_group == 220
    assert v.ci16_signal > 0.05
    cls = Classifier().compute(box, pos)
    assert np.allclose(cls.parameter, 0.031, atol=0.002)  # fitted 16c x


def test_cli_on_run_frame(capsys):
    f = os.path.join(DATA, "bcc4_sigma1e6_final.extxyz")
    assert main([f]) == 0
    out = capsys.readouterr().out.strip()
    # the file's radius column (R = 1 cm) gives the contacts per bead and the packing fraction
    assert out.startswith(f"{f}: defect-free cI16 (100.0 % cI16, 1 grain, space group 220, Z = 11.00, phi = 0.735")


def test_compressed_sc_runs():
    """SC 4x4x4 (same defaults): at 1 MPa it becomes cI8 (I-43m, 8c, coordination 6 + 3: SC with tetrahedral
    <111> displacements) -- "defect-free cI8"; at 10 MPa a monoclinically strained HCP (C2/c, one orbit) --
    "defect-free hcp"."""
    box, pos = read_structure(os.path.join(DATA, "sc4_sigma1e6_final.extxyz"))
    v = identify(box, pos)
    assert v.phase == "defect-free cI8" and v.space_group == 217 and v.pearson == "cI8"
    assert v.fractions["ci8"] == 1.0
    box, pos = read_structure(os.path.join(DATA, "sc4_sigma1e7_final.extxyz"))
    v = identify(box, pos)
    assert v.phase == "defect-free hcp" and v.space_group == 15
