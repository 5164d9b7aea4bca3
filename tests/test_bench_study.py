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


def test_bench_state_steps_a_finished_runs_end_state_in_its_stepping_order(tmp_path):
    from beadpress.engine.config import Config
    from beadpress.engine.neighbours import PairList
    from beadpress.engine.simulate import load, run
    from beadpress.engine.state import State
    from beadpress.study.bench import bench_size, bench_state

    cfg = Config().with_overrides(["packing.lattice='bcc'", "packing.cells=4", "packing.perturbation=1e-6",
                                   "output.stability=false"])
    res = run(cfg, out=tmp_path / "r", force=True)
    assert res.summary["status"] == "converged"
    end = bench_state(tmp_path / "r", steps=300, threads=1)
    assert end["beads"] == 128 and end["cells"] == 4 and end["steps"] == 300 and end["bead_steps_per_s"] > 0
    # it steps the end state itself: the pair list of final.extxyz's packing (not the start lattice's 4 per bead)
    fin = load(tmp_path / "r").state
    rlist = (2.0 + cfg.engine.skin) * cfg.material.radius
    as_filed = PairList.build(State.from_positions(fin.lengths, fin.positions).scaled, fin.lengths, rlist)
    assert end["pairs_per_bead"] == len(as_filed) / 128
    assert bench_size(4, steps=300, threads=1, overrides=["packing.lattice='bcc'"])["pairs_per_bead"] == 4.0
    # in the order the run stepped the beads (site by site), more of them fall into constant-offset runs than
    # in the file's cell-by-cell order
    assert end["in_runs"] > as_filed.in_runs
