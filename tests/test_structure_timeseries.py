"""Structure along the trajectory: afterwards from trajectory.extxyz, and during the run by the writer."""

import json

import pandas as pd
import pytest

from beadpress.study import structure_timeseries as sts
from beadpress.study.structure_writer import StructureFractionsWriter, add_to


@pytest.fixture(scope="module")
def run_with_writer(tmp_path_factory):
    """BCC 2^3 at dsigma 0.3 (collapses to FCC), frames and structure rows every 20000 steps."""
    import beadpress
    from beadpress.engine.config import Config
    from beadpress.engine.writers import SummaryWriter, default_writers

    out = tmp_path_factory.mktemp("run") / "bcc2_ds03"
    cfg = Config().with_overrides(["packing.lattice=bcc", "packing.cells=2", "loading.dsigma=0.3",
                                   "output.frame_every=20000"])
    w = StructureFractionsWriter(out, period=20000)
    ws = add_to(default_writers(cfg, out, 16, progress=False), w)
    assert ws.index(w) == next(i for i, x in enumerate(ws) if isinstance(x, SummaryWriter)) - 1
    beadpress.run(cfg, out=out, writers=ws)
    return out


def test_writer_rows_match_the_trajectory_afterwards(run_with_writer, tmp_path):
    out = run_with_writer
    during = pd.read_csv(out / sts.FILE)
    summary = json.loads((out / "summary.json").read_text())
    after = sts.structure_timeseries(out, out=tmp_path / "after.csv")
    assert (tmp_path / "after.csv").exists()
    # a row per trajectory frame (step 0 included) and one for the final state
    assert during["step"].tolist() == after["step"].tolist()
    assert during["step"].iloc[0] == 0 and during["step"].iloc[-1] == summary["steps"]
    assert len(during) >= 3
    fr = [c for c in during.columns if c.startswith("frac_")]
    assert set(fr) == {f"frac_{c}" for c in sts.classes()}
    assert (during[fr].sum(axis=1) - 1).abs().max() < 1e-9
    assert (during[fr] - after[fr]).abs().max().max() < 1e-6  # files written with 10 significant digits
    assert during["dominant"].iloc[0] == "bcc" and during["frac_bcc"].iloc[0] == 1.0
    assert summary["phase"].endswith("fcc") and during["dominant"].iloc[-1] == "fcc"
    assert during["time"].is_monotonic_increasing


def test_load_computes_when_missing_and_passage(run_with_writer, tmp_path):
    import shutil

    rd = tmp_path / "copy"
    shutil.copytree(run_with_writer, rd)
    (rd / sts.FILE).unlink()
    df = sts.load(rd)
    assert (rd / sts.FILE).exists() and df["step"].iloc[0] == 0
    p = sts.passage(df, via="ci16", to="fcc")
    assert p["ends_in_to"] and p["final_dominant"] == "fcc"
    assert p["passed"] == (p["max_via"] >= sts.PASSAGE_THRESHOLD)
    # a made-up series that does pass through cI16 (and one that does not reach FCC)
    s = pd.DataFrame({"step": [0, 1, 2, 3], "time": [0.0, 1.0, 2.0, 3.0], "frac_bcc": [1, 0.2, 0, 0],
                      "frac_ci16": [0, 0.8, 0.3, 0], "frac_fcc": [0, 0, 0.7, 1.0], "frac_hcp": [0, 0, 0, 0],
                      "dominant": ["bcc", "ci16", "fcc", "fcc"]})
    p = sts.passage(s)
    assert p["passed"] and p["max_via"] == 0.8 and p["step_max_via"] == 1
    s.loc[3, ["frac_fcc", "frac_ci16", "dominant"]] = [0.0, 1.0, "ci16"]
    assert not sts.passage(s)["passed"]


def test_errors(tmp_path):
    with pytest.raises(sts.StructureSeriesError, match="does not exist"):
        sts.structure_timeseries(tmp_path / "nope")
    with pytest.raises(sts.StructureSeriesError, match="frame_every"):
        sts.structure_timeseries(tmp_path)
    (tmp_path / "trajectory.extxyz").write_text("garbage\n")
    with pytest.raises(sts.StructureSeriesError, match="extended XYZ"):
        sts.structure_timeseries(tmp_path)
    with pytest.raises(ValueError):
        StructureFractionsWriter(tmp_path, 0)
