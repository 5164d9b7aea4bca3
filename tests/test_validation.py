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


@pytest.mark.validate
@pytest.mark.parametrize("n, rate", [(4, 0.1), (6, 0.1), (8, 0.1), (10, 0.1), (12, 0.1), (4, 0.3), (6, 0.3),
                                     (8, 0.3), (4, 0.5), (6, 0.5), (8, 0.5), (4, 1.0), (6, 1.0), (8, 1.0)])
def test_yade_protocol_gives_yades_onset_and_as_stopped_state(n, rate):
    """Under examples/protocols/yade.toml (YADE's splitting residues) the as-stopped state of BCC n^3 is
    YADE's (cI16 at 0.1 and 0.3/s, ideal BCC at 0.5 and 1/s; phi to 1e-4) and the collapse onset (first
    sample from step 1000 on with unbalanced > 1e-2) within 30 % of YADE's step."""
    sys.path.insert(0, str(VALIDATION))
    try:
        import yade_onset
    finally:
        sys.path.remove(str(VALIDATION))
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import run

    ref = yade_onset.yade(n, rate)
    assert ref is not None, f"no YADE reference for BCC {n}^3 at {rate}/s"
    cfg = Config.from_toml(VALIDATION.parent / "examples" / "protocols" / "yade.toml").with_overrides(
        [f"packing.cells={n}", f"loading.max_strain_rate={rate}"])
    r = run(cfg, write=False)
    a = r.summary["as_stopped"]
    assert a["phi"] == pytest.approx(ref["phi"], rel=1e-4)
    assert ("cI16" in a["phase"]) == (ref["phi"] > 0.72) and ("bcc" in a["phase"]) == (ref["phi"] < 0.72)
    onset = yade_onset.onset([{k: str(v) for k, v in s.items()} for s in r.samples])
    if ref["onset"] is None:
        assert onset is None or onset > a["step"]
    else:
        assert onset is not None and abs(onset - ref["onset"]) <= 0.3 * ref["onset"]
