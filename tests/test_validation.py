"""Long validations (``python -m pytest -m validate``): beadpress against the stored YADE 2023.02a runs."""

import sys
from pathlib import Path

import pytest

VALIDATION = Path(__file__).resolve().parents[1] / "validation"


@pytest.mark.validate
def test_yade_agreement_on_the_reference_cells(capsys):
    """BCC 2^3, 4^3 and SC 3^3, 4^3: phi, energy and strains equal YADE's to 1e-4 (validation/yade_reference)."""
    sys.path.insert(0, str(VALIDATION))
    try:
        import compare_yade
    finally:
        sys.path.remove(str(VALIDATION))
    assert compare_yade.main(["bcc:2", "bcc:4", "sc:3", "sc:4", "--tol", "1e-4"]) == 0, capsys.readouterr().out
