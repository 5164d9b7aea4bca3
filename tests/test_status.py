"""`beadpress status DIR`: a run directory (done / failed / incomplete) and a sweep directory (counts)."""

import json
import subprocess
import sys

import pytest

from beadpress import files
from beadpress.engine import checkpoint as bck
from beadpress.engine import rundir
from beadpress.engine.config import Config
from beadpress.engine.simulate import Simulation
from beadpress.study.status import main, run_status, sweep_status


def _run_dir(d, state, step=None):
    """A run directory in the given state, built by hand (the files the run loop writes)."""
    d.mkdir(parents=True)
    cfg = Config().with_overrides(["packing.cells=1"])
    files.write_toml(d / "config.toml", cfg.to_dict())
    if state == "done":
        files.write_json(d / "summary.json", {"phase": "defect-free cI16", "steps": 32311, "converged": True})
    elif state == "failed":
        (d / "error.txt").write_text("numerical failure at step 7: a position or velocity became NaN/inf.\n")
    elif state == "incomplete" and step is not None:
        sim = Simulation.from_config(cfg)
        sim.state.step = step
        bck.save(d / rundir.CHECKPOINT, bck.Checkpoint(state=sim.state, pairs=sim.pairs, rebuilds=0, samples=[],
                                                  config=cfg.to_dict(), wall_s=0.0, threads=1,
                                                  trajectory_bytes=0))
    return d


@pytest.mark.parametrize("state,step,expect", [
    ("done", None, "done: defect-free cI16, 32311 steps, converged"),
    ("failed", None, "failed: numerical failure at step 7"),
    ("incomplete", 4000, "incomplete: resumable from the checkpoint at step 4000"),
    ("incomplete", None, "incomplete: no checkpoint yet"),
])
def test_run_directory(tmp_path, capsys, state, step, expect):
    d = _run_dir(tmp_path / "r", state, step)
    assert main([str(d)]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and expect in out
    assert ("--resume" in out) == (state == "incomplete")
    assert main([str(d), "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["kind"] == "run" and js["state"] == state
    if step:
        assert js["checkpoint_step"] == step


def test_summary_wins_over_error_and_checkpoint(tmp_path):
    d = _run_dir(tmp_path / "r", "incomplete", 100)
    (d / "error.txt").write_text("old failure\n")
    assert run_status(d)["state"] == "failed"
    files.write_json(d / "summary.json", {"steps": 5, "converged": False})
    assert run_status(d) == {"state": "done", "phase": None, "steps": 5, "converged": False}


SWEEP = """
[base.packing]
lattice = "bcc"

[grid]
"packing.cells" = [1, 2, 3]
"loading.dsigma" = [0.0, 0.03]
"""


def test_sweep_directory(tmp_path, capsys):
    sw = tmp_path / "sweep"
    sw.mkdir()
    (sw / "sweep.toml").write_text(SWEEP)
    _run_dir(sw / "runs" / "a", "done")
    _run_dir(sw / "runs" / "b", "failed")
    _run_dir(sw / "runs" / "c", "incomplete", 2000)
    _run_dir(sw / "runs" / "d", "incomplete")
    s = sweep_status(sw)
    assert s["grid_points"] == 6
    assert s["counts"] == {"done": 1, "failed": 1, "incomplete": 2, "corrupt": 0, "not started": 2}
    assert main([str(sw)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{sw}: sweep of 6 runs: 1 done, 1 failed, 2 incomplete, 2 not started"
    assert len(out) == 5 and out[1].strip().startswith("a: done") and "failed: numerical failure" in out[2]
    assert "step 2000" in out[3]
    # through the real command line as well
    p = subprocess.run([sys.executable, "-m", "beadpress.cli", "status", str(sw), "--json"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    js = json.loads(p.stdout)
    assert js["kind"] == "sweep" and js["counts"]["not started"] == 2 and js["runs"]["c"]["checkpoint_step"] == 2000


def test_sweep_without_runs_yet(tmp_path):
    (tmp_path / "sweep.toml").write_text(SWEEP)
    assert sweep_status(tmp_path)["counts"]["not started"] == 6


@pytest.mark.parametrize("setup,msg", [
    (lambda d: None, "not a run directory"),
    (lambda d: (d / "sweep.toml").write_text("[grid\n"), "not valid TOML"),
])
def test_not_a_run_exits_2(tmp_path, capsys, setup, msg):
    setup(tmp_path)
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0]
    assert main([str(tmp_path / "missing")]) == 2
    assert "is not a directory" in capsys.readouterr().err
