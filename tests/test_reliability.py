"""Reliability: checkpoints and bit-exact resume (kill -9, SIGTERM, SIGINT), a full disk, numerical failure
saving the last good state, determinism.  See docs/reliability.md."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from beadpress import files
from beadpress.engine import checkpoint as bck
from beadpress.engine.config import Config
from beadpress.engine.simulate import Interrupted, Simulation, SimulationError, resume, run

# ~1.5 s of stepping, ~32000 steps: long enough to be killed mid-run
KILL_SETS = ["packing.cells=6", "output.frame_every=5000", "output.identify=false", "output.checkpoint_every=2000"]
VOLATILE = {"wall_s", "cpu_s", "bead_steps_per_s", "provenance"}


def _bp(*args):
    return [sys.executable, "-m", "beadpress.cli", *args]


def _sets(sets):
    return [a for s in sets for a in ("--set", s)]


def _numbers(summary_path):
    s = json.loads(summary_path.read_text())
    return {k: v for k, v in s.items() if k not in VOLATILE}


def _assert_same_run(a, b):
    """Two run directories hold the same result, bit for bit (summary numbers, every file but wall times)."""
    assert _numbers(a / "summary.json") == _numbers(b / "summary.json")
    for name in ("final.extxyz", "timeseries.csv", "trajectory.extxyz", "config.toml"):
        if (a / name).exists() or (b / name).exists():
            assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert not (a / "checkpoint.npz").exists() and not (b / "checkpoint.npz").exists()


def _wait(pred, proc, timeout=60.0):
    t0 = time.monotonic()
    while not pred():
        assert proc.poll() is None, "the run ended before it could be interrupted"
        assert time.monotonic() - t0 < timeout
        time.sleep(0.01)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run of KILL_SETS (a real subprocess)."""
    d = tmp_path_factory.mktemp("ref") / "run"
    p = subprocess.run(_bp("run", *_sets(KILL_SETS), "--out", str(d), "--quiet"), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    return d


@pytest.mark.xdist_group("reliability-reference")  # one worker makes the reference run
def test_kill9_then_resume_is_bit_identical(tmp_path, reference):
    d = tmp_path / "run"
    proc = subprocess.Popen(_bp("run", *_sets(KILL_SETS), "--out", str(d), "--quiet"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        _wait(lambda: (d / "checkpoint.npz").exists(), proc)
        time.sleep(0.2)  # let it append rows and frames past the checkpoint
    finally:
        proc.kill()  # SIGKILL: no handler runs
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (d / "summary.json").exists()
    step = bck.read_meta(d / "checkpoint.npz")["step"]
    assert step > 0 and step % 2000 == 0
    st = subprocess.run(_bp("status", str(d)), capture_output=True, text=True, timeout=60)
    assert st.returncode == 0 and f"incomplete: resumable from the checkpoint at step {step}" in st.stdout
    p = subprocess.run(_bp("run", "--resume", str(d), "--quiet", "--json"), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["steps"] == json.loads((reference / "summary.json").read_text())["steps"]
    _assert_same_run(d, reference)  # no duplicate timeseries rows or trajectory frames either


@pytest.mark.xdist_group("reliability-reference")  # one worker makes the reference run
def test_sigterm_writes_a_checkpoint_and_resume_is_bit_identical(tmp_path, reference):
    # checkpoint_every = 0: only the signal writes a checkpoint, at whatever step the run has reached
    d = tmp_path / "run"
    sets = KILL_SETS[:-1] + ["output.checkpoint_every=0"]
    proc = subprocess.Popen(_bp("run", *_sets(sets), "--out", str(d), "--quiet"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    ts = d / "timeseries.csv"
    _wait(lambda: ts.exists() and ts.read_text().count("\n") > 30, proc)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "SIGTERM" in err and "--resume" in err and "Traceback" not in err
    step = bck.read_meta(d / "checkpoint.npz")["step"]
    assert step >= 2900
    # the resumed run takes config.toml as it is: set checkpoint_every back to compare with the reference
    assert not (d / "summary.json").exists()
    p = subprocess.run(_bp("run", "--resume", str(d), "--quiet", "--json"), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    a, b = _numbers(d / "summary.json"), _numbers(reference / "summary.json")
    assert a == b
    for name in ("final.extxyz", "timeseries.csv", "trajectory.extxyz"):
        assert (d / name).read_bytes() == (reference / name).read_bytes(), name


SMALL = ["packing.cells=3", "output.identify=false", "output.checkpoint_every=1000", "output.frame_every=3000"]


@pytest.fixture(scope="module")
def small_reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("small") / "run"
    res = run(Config().with_overrides(SMALL), out=d)
    return d, res


def test_checkpointing_does_not_change_the_run(small_reference):
    d, res = small_reference
    mem = run(Config().with_overrides(SMALL[:2] + ["output.checkpoint_every=0"]), write=False)
    assert mem.state.step == res.state.step
    assert np.array_equal(mem.state.scaled, res.state.scaled) and np.array_equal(mem.state.velocity, res.state.velocity)
    assert np.array_equal(mem.state.controller, res.state.controller, equal_nan=True)


def _interrupt_at(monkeypatch, at_step, sig=signal.SIGINT):
    """Deliver ``sig`` to this process once the run passes ``at_step`` (the run loop's handler catches it)."""
    orig = Simulation.advance
    sent = []

    def advance(self, n):
        out = orig(self, n)
        if self.state.step >= at_step and not sent:
            sent.append(1)
            os.kill(os.getpid(), sig)
        return out

    monkeypatch.setattr(Simulation, "advance", advance)


def test_sigint_in_process_then_resume(tmp_path, monkeypatch, small_reference):
    ref, res = small_reference
    d = tmp_path / "run"
    _interrupt_at(monkeypatch, 4550)
    with pytest.raises(Interrupted) as ei:
        run(Config().with_overrides(SMALL), out=d)
    monkeypatch.undo()
    assert ei.value.step == 4600 and "--resume" in str(ei.value)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored
    assert bck.read_meta(d / "checkpoint.npz")["step"] == 4600
    r2 = resume(d)
    assert r2.samples == res.samples
    _assert_same_run(d, ref)


def test_full_disk_keeps_the_previous_checkpoint(tmp_path, monkeypatch, small_reference):
    ref, _ = small_reference
    d = tmp_path / "run"
    real_open = open
    calls = []

    class FullDisk:
        """A file that takes 100 bytes and then reports ENOSPC."""

        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            self.fh.write(data[:100])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.fh.close()

    def fake_open(path, mode="r", *a, **k):
        fh = real_open(path, mode, *a, **k)
        if Path(path).name.startswith(".checkpoint.npz.tmp"):
            calls.append(path)
            if len(calls) == 3:
                return FullDisk(fh)
        return fh

    monkeypatch.setattr(files, "open", fake_open, raising=False)
    with pytest.raises(files.OutputError) as ei:
        run(Config().with_overrides(SMALL), out=d)
    monkeypatch.undo()
    msg = str(ei.value)
    assert "No space left on device" in msg and "previous checkpoint (step 2000) is intact" in msg
    assert "\n" not in msg and "--resume" in msg
    assert not list(d.glob(".checkpoint.npz.tmp*"))
    ck = bck.load(d / "checkpoint.npz")
    assert ck.step == 2000 and len(ck.samples) == 21
    assert not (d / "summary.json").exists()
    resume(d)  # the disk has room again
    _assert_same_run(d, ref)


def test_full_disk_on_the_command_line_exits_4(tmp_path, monkeypatch, capsys):
    from beadpress import cli

    def no_space(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files.os, "fsync", no_space)
    d = tmp_path / "run"
    rc = cli.main(["run", "--set", "packing.cells=1", "--set", "output.checkpoint_every=500", "--out", str(d),
                   "--quiet"])
    monkeypatch.undo()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 4 and len(err) == 1 and "No space left on device" in err[0]
    assert not (d / "summary.json").exists()


def _inject_nan(monkeypatch, at_step):
    orig = Simulation.advance

    def advance(self, n):
        if self.state.step >= at_step:
            self.state.velocity[-1, 0] = np.nan
        return orig(self, n)

    monkeypatch.setattr(Simulation, "advance", advance)


def test_nan_is_caught_and_the_last_good_state_saved(tmp_path, monkeypatch):
    d = tmp_path / "run"
    _inject_nan(monkeypatch, 1500)
    with pytest.raises(SimulationError, match="NaN.*dt_factor.*last_good.extxyz") as ei:
        run(Config().with_overrides(["packing.cells=2", "output.checkpoint_every=1000"]), out=d)
    good = ei.value.last_good
    assert good.step == 1500 and np.isfinite(good.scaled).all() and np.isfinite(good.velocity).all()
    assert ei.value.step == 1501
    err = (d / "error.txt").read_text().splitlines()
    assert len(err) == 1 and "NaN" in err[0]
    assert not (d / "summary.json").exists()
    import ase.io

    frame = ase.io.read(d / "last_good.extxyz")
    assert len(frame) == 16 and np.isfinite(frame.positions).all()
    assert np.allclose(frame.get_scaled_positions(), np.mod(good.scaled, 1.0), atol=1e-12)
    from beadpress.study.status import run_status

    assert run_status(d)["state"] == "failed"


def test_nan_on_the_command_line_exits_3(tmp_path, monkeypatch, capsys):
    from beadpress import cli

    _inject_nan(monkeypatch, 300)
    rc = cli.main(["run", "--set", "packing.cells=1", "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and len(err) == 1 and "dt_factor" in err[0] and "last_good.extxyz" in err[0]


def test_collapsing_cell_is_caught():
    sim = Simulation.from_config(Config().with_overrides(["packing.lattice='sc'", "packing.cells=2"]))
    sim.state.reference *= 2.1  # the cell is "already" below half its reference size
    with pytest.raises(SimulationError, match="cell collapsed"):
        sim.advance(10)


def test_sc_n2_starting_at_two_diameters_is_no_failure():
    # the SC N = 2 cell starts at exactly two bead diameters and shrinks under load: that must not be a failure
    s = run(Config().with_overrides(["packing.lattice='sc'", "packing.cells=2", "output.identify=false"]),
            write=False).summary
    assert s["converged"] and s["strain"][0] < 0


def test_same_config_same_files(tmp_path):
    cfg = Config().with_overrides(["packing.cells=2", "packing.perturbation=1e-3", "packing.seed=3"])
    run(cfg, out=tmp_path / "a")
    run(cfg, out=tmp_path / "b")
    _assert_same_run(tmp_path / "a", tmp_path / "b")


def test_fresh_run_in_an_old_directory_clears_stale_state(tmp_path, monkeypatch):
    d = tmp_path / "run"
    cfg = Config().with_overrides(["packing.cells=2", "output.checkpoint_every=500"])
    _inject_nan(monkeypatch, 700)
    with pytest.raises(SimulationError):
        run(cfg, out=d)
    monkeypatch.undo()
    assert (d / "error.txt").exists() and (d / "checkpoint.npz").exists()
    run(cfg, out=d)
    assert sorted(p.name for p in d.iterdir()) == ["config.toml", "final.extxyz", "summary.json", "timeseries.csv"]


def _resume_cli(d):
    return subprocess.run(_bp("run", "--resume", str(d), "--quiet", "--json"), capture_output=True, text=True,
                          timeout=120)


def test_resume_refuses_unusable_checkpoints(tmp_path):
    d = tmp_path / "run"
    sim = Simulation.from_config(Config().with_overrides(["packing.cells=1"]))
    d.mkdir()
    files.write_toml(d / "config.toml", Config().with_overrides(["packing.cells=1"]).to_dict())
    ck = bck.Checkpoint(state=sim.state, pairs=sim.pairs, rebuilds=0, samples=[],
                        config=Config().with_overrides(["packing.cells=2"]).to_dict(), wall_s=0.0, threads=1,
                        trajectory_bytes=0)
    bck.save(d / "checkpoint.npz", ck)
    with pytest.raises(bck.CheckpointError, match="another config"):
        resume(d)
    data = (d / "checkpoint.npz").read_bytes()
    (d / "checkpoint.npz").write_bytes(data[: len(data) // 2])  # truncated (a disk that lied)
    before = sorted(p.name for p in d.iterdir())
    p = _resume_cli(d)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "checkpoint" in lines[0] and "unreadable" in lines[0]
    assert "Traceback" not in p.stderr and sorted(q.name for q in d.iterdir()) == before


def test_resume_without_checkpoint_restarts_and_completed_run_is_left_alone(tmp_path):
    d = tmp_path / "run"
    cfg = Config().with_overrides(["packing.cells=2", "output.identify=false"])
    d.mkdir()
    files.write_toml(d / "config.toml", cfg.to_dict())  # killed before its first checkpoint
    res = resume(d)
    mem = run(cfg, write=False)
    assert {k: v for k, v in res.summary.items() if k not in VOLATILE} == \
        {k: v for k, v in mem.summary.items() if k not in VOLATILE}
    before = (d / "summary.json").read_bytes()
    p = _resume_cli(d)
    assert p.returncode == 0 and "already complete" in p.stderr
    assert json.loads(p.stdout) == json.loads(before) and (d / "summary.json").read_bytes() == before
