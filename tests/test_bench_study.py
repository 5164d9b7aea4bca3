"""The study profile (beadpress bench --study): every part of a run's wall time is accounted for once."""

import pytest

from beadpress.study.bench import PARTS, study_profile


def test_study_profile_splits_the_wall_time_of_every_run():
    slice_ = [("bcc 2^3 frames", ["packing.lattice='bcc'", "packing.cells=2", "packing.perturbation=0.0",
                                  "output.frame_every=500"])]
    out = study_profile(slice_=slice_, reference_steps=200, log=lambda line: None)
    (r,) = out["runs"]
    assert r["bead_steps"] == r["beads"] * r["steps"] > 0
    assert set(r["parts_s"]) == set(PARTS) == set(r["core_s"])
    # the parts are disjoint: none negative, and together the wall time (rest is what no timer saw)
    assert min(r["parts_s"].values()) >= -1e-3 * r["wall_s"]
    assert sum(r["parts_s"].values()) == pytest.approx(r["wall_s"], rel=1e-9)
    # the exact BCC 2^3 is unstable at the goal: certified (and kicked) in the run; its frames are identified
    assert r["kicks"] >= 1 and r["parts_s"]["certificate"] > 0 and r["parts_s"]["identification"] > 0
    assert r["parts_s"]["kernel"] > 0 and r["parts_s"]["io"] > 0
    assert r["core_s"]["kernel"] == pytest.approx(r["parts_s"]["kernel"] * r["threads"])
    t = out["total"]
    assert t["bead_steps"] == r["bead_steps"] and 0 < t["efficiency"] == pytest.approx(r["efficiency"])
    assert r["kernel_bead_steps_per_core_s"] > 0
