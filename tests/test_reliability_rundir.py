"""Run directories: size refused before allocation, the lock, finished runs never lost or redone without
--force, the final checkpoint, exit status 5 for "not converged".  See docs/reliability.md."""

import errno
import json
import os
import subprocess
import sys
import time

import pytest

from beadpress import cli, files
from beadpress.engine import checkpoint as bck
from beadpress.engine import lattice as blat
from beadpress.engine import limits, rundir
from beadpress.engine import writers as bw
from beadpress.engine.config import Config
from beadpress.engine.simulate import resume, run

SMALL = ["packing.cells=2", "output.identify=false", "loading.max_steps=3000"]
VOLATILE = {"wall_s", "cpu_s", "bead_steps_per_s", "provenance"}  # provenance holds the date


def _bp(*args, **kw):
    return subprocess.run([sys.executable, "-m", "beadpress.cli", *args], capture_output=True, text=True,
                          timeout=kw.pop("timeout", 120), **kw)


def _sets(sets):
    return [a for s in sets for a in ("--set", s)]


def _numbers(d):
    return {k: v for k, v in json.loads((d / "summary.json").read_text()).items() if k not in VOLATILE}


def _tree(d):
    return {p.name: p.read_bytes() for p in d.iterdir()} if d.exists() else None


@pytest.fixture(scope="module")
def small_ref(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref") / "run"
    run(Config().with_overrides(SMALL), out=d)
    return d


# ----------------------------------------------------------------------------------------- size
@pytest.mark.parametrize("cells", ["400", "10000", "[1, 1, 4611686018427387904]", "[1000, 1000, 1000]"])
def test_too_large_is_refused_before_allocating_or_writing(tmp_path, monkeypatch, capsys, cells):
    def no_build(*a, **k):
        raise AssertionError("the lattice was built")

    monkeypatch.setattr(blat, "build", no_build)
    out = tmp_path / "o"
    assert cli.main(["run", "--set", f"packing.cells={cells}", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "packing.cells" in err[0] and "beads" in err[0], err
    assert not out.exists()


def test_cells_400_in_a_real_process(tmp_path):
    """A case that once allocated 4 GB in 50 s and kept growing: refused at once (exit 2)."""
    out = tmp_path / "o"
    t0 = time.monotonic()
    p = _bp("run", "--set", "packing.cells=400", "--out", str(out), "--quiet", timeout=60)
    took = time.monotonic() - t0
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "engine.memory_check = false" in lines[0], p.stderr
    assert not out.exists()
    print(f"refused in {took:.2f} s (interpreter start included)")


def test_memory_check_override(tmp_path, monkeypatch):
    monkeypatch.setattr(limits, "available", lambda: 1000)  # 1 kB free
    cfg = Config().with_overrides(SMALL)
    with pytest.raises(limits.SizeError, match="only 1e-06 GB is available"):
        run(cfg, out=tmp_path / "a")
    assert not (tmp_path / "a").exists()
    res = run(cfg.with_overrides(["engine.memory_check=false"]), out=tmp_path / "b")
    assert res.summary["steps"] > 0
    with pytest.raises(limits.SizeError, match="32-bit"):  # the engine's own limit holds even then
        limits.check(cfg.with_overrides(["engine.memory_check=false", "packing.cells=[1, 1, 4294967296]"]))


def test_estimate_is_in_the_measured_range():
    cfg = Config().with_overrides(["packing.cells=30", "engine.threads=1", "output.identify=false"])
    assert limits.beads(cfg) == 54000
    assert 50e6 < limits.estimate(cfg) < 80e6  # measured peak: ~1.0 kB per bead (docs/reliability.md)


# ----------------------------------------------------------------------------------------- lock
def test_locked_directory_is_refused_naming_the_holder(tmp_path, capsys, small_ref):
    d = tmp_path / "run"
    cfg = Config().with_overrides(SMALL)
    d.mkdir()
    files.write_toml(d / "config.toml", cfg.to_dict())
    (d / "timeseries.csv").write_text("from the holder\n")
    before = _tree(d)
    with rundir.lock(d):
        assert (d / ".lock").read_text().strip() == str(os.getpid())
        for argv in (["run", "--resume", str(d)], ["run", *_sets(SMALL), "--out", str(d)]):
            assert cli.main([*argv, "--quiet"]) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and f"in use by process {os.getpid()}" in err[0], err
            assert {k: v for k, v in _tree(d).items() if k != ".lock"} == before
    assert not (d / ".lock").exists()  # released and removed
    resume(d)
    assert _numbers(d) == _numbers(small_ref)


def test_stale_lock_of_a_dead_process_is_taken_over(tmp_path, capsys, small_ref):
    dead = subprocess.Popen(["true"])
    dead.wait()
    d = tmp_path / "run"
    d.mkdir()
    (d / ".lock").write_text(f"{dead.pid}\n")  # left by a process killed with -9
    run(Config().with_overrides(SMALL), out=d)
    assert f"taking over the lock of process {dead.pid}" in capsys.readouterr().err
    assert not (d / ".lock").exists() and _numbers(d) == _numbers(small_ref)


@pytest.mark.slow
def test_two_concurrent_runs_on_one_directory(tmp_path):
    """A real second process (fresh, or --resume) exits 2 at once naming the first; the first is undisturbed
    (stopped with SIGTERM, its checkpoint, rows and frames agree)."""
    import signal

    sets = ["packing.cells=10", "output.identify=false", "output.frame_every=1000", "output.checkpoint_every=0"]
    d = tmp_path / "run"
    first = subprocess.Popen([sys.executable, "-m", "beadpress.cli", "run", *_sets(sets), "--out", str(d),
                              "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        while not (d / "timeseries.csv").exists():  # the first run holds the lock once it writes rows
            assert first.poll() is None, first.stderr.read()
            time.sleep(0.01)
        first.send_signal(signal.SIGSTOP)  # frozen, alive, holding the lock: the collision cannot race its end
        for argv in (["run", *_sets(sets), "--out", str(d)], ["run", "--resume", str(d)]):
            p = _bp(*argv, "--quiet")
            lines = p.stderr.strip().splitlines()
            assert p.returncode == 2 and len(lines) == 1 and f"in use by process {first.pid}" in lines[0], p.stderr
        assert first.poll() is None
        first.send_signal(signal.SIGTERM)  # delivered when it continues
        first.send_signal(signal.SIGCONT)
        assert first.wait(timeout=120) == 128 + signal.SIGTERM, first.stderr.read()
    finally:
        first.kill()
        first.wait()
    ck = bck.load(d / "checkpoint.npz")
    rows = (d / "timeseries.csv").read_text().splitlines()[1:]
    steps = [int(r.split(",")[0]) for r in rows]
    assert steps == list(range(0, ck.step + 1, 100))  # every row once, in order, up to the checkpoint
    frames = (d / "trajectory.extxyz").read_text().count("Lattice=")
    assert frames == ck.step // 1000 + 1 and ck.trajectory_bytes == (d / "trajectory.extxyz").stat().st_size
    assert not (d / ".lock").exists() and not (d / "summary.json").exists()


# ------------------------------------------------------------------------------ finished runs and final writes
def test_rerunning_a_finished_directory_does_nothing_without_force(tmp_path, capsys):
    d = tmp_path / "run"
    argv = ["run", *_sets(SMALL), "--out", str(d), "--quiet", "--json"]
    assert cli.main(argv) == 5
    capsys.readouterr()
    before = _tree(d)
    mtimes = {p.name: p.stat().st_mtime_ns for p in d.iterdir()}
    assert cli.main(argv) == 0
    out, err = capsys.readouterr()
    assert "already complete" in err and "--force" in err and json.loads(out) == json.loads(before["summary.json"])
    assert _tree(d) == before and {p.name: p.stat().st_mtime_ns for p in d.iterdir()} == mtimes
    assert cli.main([*argv, "--force"]) == 5  # redone on request
    assert json.loads((d / "summary.json").read_text())["steps"] == 3000


def test_corrupt_summary_is_an_error_not_already_complete(tmp_path, capsys):
    d = tmp_path / "run"
    run(Config().with_overrides(SMALL), out=d)
    (d / "summary.json").write_text('{"phase": "bcc", "steps')  # truncated by hand or by a broken disk
    before = _tree(d)
    for argv in (["run", "--resume", str(d)], ["run", *_sets(SMALL), "--out", str(d)]):
        assert cli.main([*argv, "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "corrupt summary.json" in err[0] and "--force" in err[0], err
        assert _tree(d) == before
    assert cli.main(["run", *_sets(SMALL), "--out", str(d), "--quiet", "--force"]) == 5
    assert json.loads((d / "summary.json").read_text())["steps"] == 3000


@pytest.mark.parametrize("every", [0, 100_000])
def test_failed_final_write_leaves_a_resumable_run(tmp_path, monkeypatch, small_ref, every):
    """No periodic checkpoint (checkpoint_every = 0, or longer than the run): the final checkpoint keeps it."""
    d = tmp_path / "run"
    cfg = Config().with_overrides([*SMALL, f"output.checkpoint_every={every}"])

    def too_large(self, run_):
        raise files.OutputError(errno.EFBIG, f"cannot write {str(self.path)!r}: File too large")

    monkeypatch.setattr(bw.FinalFrameWriter, "finish", too_large)
    with pytest.raises(files.OutputError) as ei:
        run(cfg, out=d)
    msg = str(ei.value)
    assert "File too large" in msg and "checkpoint at step 3000 is intact" in msg and f"--resume {d}" in msg
    assert not (d / "summary.json").exists()
    meta = bck.read_meta(d / "checkpoint.npz")
    assert meta["step"] == 3000 and meta["done"] is True
    assert rundir.status(d) == {"state": "incomplete", "checkpoint_step": 3000}
    monkeypatch.undo()
    res = resume(d)
    assert res.summary["steps"] == 3000 and not (d / "checkpoint.npz").exists()
    ref_cfg = {k: v for k, v in _numbers(small_ref).items()}
    assert _numbers(d) == ref_cfg
    for name in ("final.extxyz", "timeseries.csv"):
        assert (d / name).read_bytes() == (small_ref / name).read_bytes(), name


def test_converged_run_resumed_from_its_final_checkpoint_takes_no_step(tmp_path, monkeypatch):
    d = tmp_path / "run"
    cfg = Config().with_overrides(["packing.cells=2", "output.identify=false", "output.checkpoint_every=0"])
    ref = run(cfg, write=False)
    assert ref.converged

    def fail(self, run_):
        raise files.OutputError(errno.ENOSPC, "cannot write 'summary.json': No space left on device")

    monkeypatch.setattr(bw.SummaryWriter, "finish", fail)
    with pytest.raises(files.OutputError):
        run(cfg, out=d)
    monkeypatch.undo()
    assert bck.load(d / "checkpoint.npz").converged
    res = resume(d)
    assert res.converged and res.summary["steps"] == ref.summary["steps"]
    assert {k: v for k, v in res.summary.items() if k not in VOLATILE} == \
        {k: v for k, v in ref.summary.items() if k not in VOLATILE}


def test_final_write_under_ulimit_f_in_a_real_process(tmp_path):
    """final.extxyz (~39 kB for 128 beads) over a 32 kB file-size limit that the checkpoint (~24 kB) fits under:
    exit 4, one line, then --resume."""
    d = tmp_path / "run"
    sets = ["packing.cells=4", "output.identify=false", "loading.max_steps=600", "output.checkpoint_every=0",
            "output.sample_every=1000"]
    cmd = " ".join([sys.executable, "-m", "beadpress.cli", "run", *_sets(sets), "--out", str(d), "--quiet"])
    p = subprocess.run(["bash", "-c", f"ulimit -f 32; exec {cmd}"], capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 4 and len(lines) == 1, p.stderr
    assert "final.extxyz" in lines[0] and "File too large" in lines[0] and "--resume" in lines[0]
    assert not (d / "summary.json").exists() and not list(d.glob(".final.extxyz.tmp*"))
    assert rundir.status(d) == {"state": "incomplete", "checkpoint_step": 600}
    assert cli.main(["run", "--resume", str(d), "--quiet"]) == 5 and (d / "summary.json").exists()
    assert json.loads((d / "summary.json").read_text())["steps"] == 600


def test_trajectory_over_ulimit_f_in_a_real_process(tmp_path):
    """Frames of ~40 kB every 200 steps past a 200 kB file-size limit: exit 4, one line naming the intact
    checkpoint (it was a traceback from closing the half-written file), then --resume completes."""
    import re

    d = tmp_path / "run"
    sets = ["packing.cells=4", "output.identify=false", "loading.max_steps=3000", "output.frame_every=200",
            "output.checkpoint_every=400"]
    cmd = " ".join([sys.executable, "-m", "beadpress.cli", "run", *_sets(sets), "--out", str(d), "--quiet"])
    p = subprocess.run(["bash", "-c", f"ulimit -f 200; exec {cmd}"], capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 4 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    m = re.search(r"the checkpoint at step (\d+) is intact", lines[0])
    assert "trajectory.extxyz" in lines[0] and "File too large" in lines[0] and m and int(m[1]) > 0, lines[0]
    assert cli.main(["run", "--resume", str(d), "--quiet"]) == 5
    assert (d / "trajectory.extxyz").read_text().count("Lattice=") == 3000 // 200 + 1


def test_failed_trajectory_append_says_which_checkpoint_is_intact(tmp_path, monkeypatch):
    d = tmp_path / "run"
    cfg = Config().with_overrides([*SMALL, "output.frame_every=500", "output.checkpoint_every=1000"])
    real = bw.bio.append_text
    calls = []

    def append(fh, text):
        calls.append(1)
        if len(calls) == 4:  # the frame at step 1500
            raise files.OutputError(errno.EFBIG, f"cannot write {fh.name!r}: File too large")
        real(fh, text)

    monkeypatch.setattr(bw.bio, "append_text", append)
    with pytest.raises(files.OutputError) as ei:
        run(cfg, out=d)
    assert "File too large" in str(ei.value) and "checkpoint at step 1000 is intact" in str(ei.value)
    assert f"--resume {d}" in str(ei.value)
    monkeypatch.undo()
    assert resume(d).summary["steps"] == 3000


# ----------------------------------------------------------------------------------------- not converged
def test_not_converged_has_its_own_exit_status_and_one_line(tmp_path, capsys):
    d = tmp_path / "run"
    p = _bp("run", *_sets(SMALL), "--out", str(d), "--quiet", "--json")
    nc = [ln for ln in p.stderr.splitlines() if "not converged" in ln]
    assert p.returncode == 5 and p.stderr.strip().splitlines() == nc and "loading.max_steps = 3000" in nc[0], \
        p.stderr
    assert json.loads(p.stdout)["converged"] is False and (d / "summary.json").exists()
    capsys.readouterr()
    assert cli.main(["run", "--set", "packing.cells=2", "--set", "output.identify=false", "--out",
                     str(tmp_path / "c"), "--quiet"]) == 0
    assert "not converged" not in capsys.readouterr().err


def test_lock_file_that_is_a_symlink_is_not_followed(tmp_path, capsys):
    d = tmp_path / "run"
    d.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    (d / ".lock").symlink_to(victim)
    assert cli.main(["run", *_sets(SMALL), "--out", str(d), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lock file" in err[0], err
    assert victim.read_text() == "keep me\n"


def test_resume_of_a_directory_whose_config_is_too_large(tmp_path, capsys):
    d = tmp_path / "run"
    d.mkdir()
    files.write_toml(d / "config.toml", Config().with_overrides(["packing.cells=400"]).to_dict())
    assert cli.main(["run", "--resume", str(d), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "memory" in err[0], err
    assert sorted(p.name for p in d.iterdir()) == ["config.toml"]
