"""Planted links are never written through, a resumed trajectory
never holds half a frame, temporary files get fresh exclusive names, and the one bounded structure reader
refuses lying headers, devices, FIFOs and link loops at once.  See docs/reliability.md."""

import errno
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from beadpress import cli, files
from beadpress.engine import rundir
from beadpress.engine import writers as bw
from beadpress.engine.config import Config, ConfigError
from beadpress.engine.simulate import resume, run
from beadpress.structure import io as sio

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["packing.cells=2", "output.identify=false", "output.stability=false", "loading.max_steps=3000",
         "output.frame_every=500", "output.checkpoint_every=1000"]


def _resumable(d, monkeypatch):
    """A run directory stopped by a full disk at the frame of step 1500: checkpoint at step 1000."""
    real = bw.bio.append_text
    calls = []

    def append(fh, text):
        calls.append(1)
        if len(calls) == 4:
            raise files.OutputError(errno.ENOSPC, f"cannot write {fh.name!r}: No space left on device")
        real(fh, text)

    monkeypatch.setattr(bw.bio, "append_text", append)
    with pytest.raises(files.OutputError):
        run(Config().with_overrides(SMALL), out=d)
    monkeypatch.undo()
    assert rundir.status(d) == {"state": "incomplete", "checkpoint_step": 1000}
    return d


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    d = tmp_path_factory.mktemp("fin") / "run"
    run(Config().with_overrides(SMALL), out=d)
    return d


def test_planted_temp_links_are_not_followed_on_resume(tmp_path, monkeypatch, finished):
    d = _resumable(tmp_path / "run", monkeypatch)
    outside = tmp_path / "outside"
    outside.mkdir()
    targets = {}
    for name in (".checkpoint.npz.tmp", ".final.extxyz.tmp", ".summary.json.tmp", ".timeseries.csv.tmp",
                 ".write-test"):
        t = outside / name.strip(".")
        t.write_text("precious\n")
        (d / name).symlink_to(t)
        targets[name] = t
    resume(d)
    for t in targets.values():
        assert t.read_text() == "precious\n"
    for name in ("final.extxyz", "summary.json", "timeseries.csv", "config.toml"):
        assert not (d / name).is_symlink() and (d / name).is_file()
    assert (d / "summary.json").read_text() and "precious" not in (d / "final.extxyz").read_text()
    for name in ("final.extxyz", "timeseries.csv", "trajectory.extxyz"):
        assert (d / name).read_bytes() == (finished / name).read_bytes(), name


@pytest.mark.parametrize("name", ["trajectory.extxyz", "structure_timeseries.csv"])
def test_planted_trajectory_link_is_refused_and_its_target_untouched(tmp_path, monkeypatch, capsys, name):
    sets = SMALL if name == "trajectory.extxyz" else [s.replace("identify=false", "identify=true") for s in SMALL]
    d = tmp_path / "run"
    if name == "trajectory.extxyz":
        _resumable(d, monkeypatch)
    else:
        real = bw.bio.append_text
        calls = []

        def append(fh, text):
            calls.append(1)
            if len(calls) == 4:
                raise files.OutputError(errno.ENOSPC, "cannot write: No space left on device")
            real(fh, text)

        monkeypatch.setattr(bw.bio, "append_text", append)
        with pytest.raises(files.OutputError):
            run(Config().with_overrides(sets), out=d)
        monkeypatch.undo()
    target = tmp_path / "outside.txt"
    target.write_bytes((d / name).read_bytes() + b"precious\n")
    before = target.read_bytes()
    (d / name).unlink()
    (d / name).symlink_to(target)
    assert cli.main(["run", "--resume", str(d), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "symbolic link" in err[0] and name in err[0], err
    assert target.read_bytes() == before
    assert not (d / "summary.json").exists()


def test_open_nofollow_refuses_a_link(tmp_path):
    t = tmp_path / "t"
    t.write_text("x")
    (tmp_path / "l").symlink_to(t)
    with pytest.raises(OSError) as ei:
        files.open_nofollow(tmp_path / "l", "a")
    assert ei.value.errno == errno.ELOOP and t.read_text() == "x"


def test_atomic_temp_names_are_fresh_and_exclusive(tmp_path):
    target = tmp_path / "outside"
    target.write_text("precious")
    (tmp_path / ".f.txt.tmp").symlink_to(target)
    names = set()
    for i in range(3):
        with files.atomic_path(tmp_path / "f.txt") as tmp:
            assert tmp.exists() and not tmp.is_symlink() and tmp.name.startswith(".f.txt.tmp-")
            names.add(tmp.name)
            tmp.write_text(str(i))
    assert len(names) == 3 and (tmp_path / "f.txt").read_text() == "2" and target.read_text() == "precious"
    (tmp_path / "g.txt").symlink_to(target)  # a link planted under the final name is replaced, not followed
    files.atomic_write(tmp_path / "g.txt", "new")
    assert not (tmp_path / "g.txt").is_symlink() and target.read_text() == "precious"


@pytest.mark.parametrize("cut", [1, 700, "half"])
def test_trajectory_shorter_than_the_checkpoint_is_cut_to_whole_frames(tmp_path, monkeypatch, capsys, cut):
    from ase.io import read

    d = _resumable(tmp_path / "run", monkeypatch)
    traj = d / "trajectory.extxyz"
    data = traj.read_bytes()
    frame = len(data) // 3  # frames at steps 0, 500, 1000, all of one length
    n = {1: len(data) - 1, 700: len(data) - 700, "half": frame + frame // 2}[cut]
    traj.write_bytes(data[:n])
    capsys.readouterr()
    r = resume(d)
    assert "cut back to its last whole frame" in capsys.readouterr().err
    frames = read(traj, index=":")  # every frame whole: ASE reads them all
    steps = [a.info["step"] for a in frames]
    assert steps == sorted(set(steps)) and steps[0] == 0 and steps[-1] == r.summary["steps"]
    assert (500 in steps) == (cut != "half") and 1000 not in steps  # the cut frame is gone, never half of it


def test_whole_frames_end_at_a_boundary_is_the_limit(tmp_path):
    text = "".join(f"1\nLattice=\"1 0 0 0 1 0 0 0 1\" step={i}\nX 0 0 0\n" for i in range(3))
    p = tmp_path / "t.extxyz"
    p.write_text(text)
    one = len(text) // 3
    assert bw.whole_frames_end(p, "extxyz", len(text)) == len(text)
    assert bw.whole_frames_end(p, "extxyz", 2 * one) == 2 * one
    assert bw.whole_frames_end(p, "extxyz", 2 * one - 5) == one
    assert bw.whole_frames_end(p, "extxyz", 3) == 0


# ----------------------------------------------------------------------------------------- bounded reader
HEADER_1E9 = '1000000000\nLattice="1 0 0 0 1 0 0 0 1" Properties=species:S:1:pos:R:3\n'


def _craft(tmp_path):
    ext = tmp_path / "big.extxyz"
    ext.write_text((HEADER_1E9 + "X 0 0 0\n" * 40)[:300])
    import gsd.fl

    g = tmp_path / "big.gsd"
    with gsd.fl.open(str(g), "w", application="t", schema="hoomd", schema_version=[1, 4]) as f:
        f.write_chunk("configuration/box", np.array([1, 1, 1, 0, 0, 0], np.float32))
        f.write_chunk("particles/N", np.array([100_000_000], np.uint32))
        f.write_chunk("particles/position", np.zeros((100, 3), np.float32))
        f.end_frame()
    dump = tmp_path / "big.dump"
    dump.write_text("ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n1000000000\nITEM: BOX BOUNDS pp pp pp\n0 1\n0 1\n0 1\n"
                    "ITEM: ATOMS id type x y z\n1 1 0 0 0\n")
    return ext, g, dump


def test_lying_headers_are_refused_by_every_reader(tmp_path):
    ext, g, dump = _craft(tmp_path)
    assert ext.stat().st_size == 300 and g.stat().st_size < 10_000
    for path, word in ((ext, "claims 1000000000 atoms"), (g, "declares 100000000 particles"),
                       (dump, "declares 1000000000 atoms")):
        with pytest.raises(sio.StructureFileError, match=word):
            sio.read_structure(str(path))
    from beadpress.engine import start
    from beadpress.study.render import RenderError, read_frames

    for path in (ext, g, dump):
        with pytest.raises(ConfigError, match="claims|declares"):
            start.read(path)
        with pytest.raises(RenderError, match="claims|declares"):
            read_frames(path)


def _child_rss(args, cwd, timeout=60):
    """(returncode, stderr, max RSS in bytes) of a beadpress command in a fresh process."""
    code = ("import resource, subprocess, sys; p = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
            "sys.stderr.write(p.stderr); print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); "
            "sys.exit(p.returncode)")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}  # this checkout's beadpress, whatever the working directory
    p = subprocess.run([sys.executable, "-c", code, sys.executable, "-m", "beadpress.cli", *args], cwd=cwd,
                       capture_output=True, text=True, timeout=timeout, env=env)
    return p.returncode, p.stderr, int(p.stdout.strip().splitlines()[-1]) * 1024


@pytest.mark.parametrize("which,argv", [
    ("ext", ["run", "--from", "{}", "--out", "r", "--quiet"]), ("ext", ["stability", "{}"]),
    ("ext", ["render", "{}", "-o", "x.png"]), ("ext", ["identify", "{}"]), ("gsd", ["identify", "{}"])])
def test_lying_headers_on_the_command_line_exit_2_small(tmp_path, which, argv):
    ext, g, _ = _craft(tmp_path)
    path = {"ext": ext, "gsd": g}[which]
    rc, err, rss = _child_rss([a.replace("{}", str(path)) for a in argv], tmp_path)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and ("claims" in lines[0] or "declares" in lines[0]), err
    assert rss < 1 << 30, rss
    assert not (tmp_path / "r").exists() and not (tmp_path / "x.png").exists()


def test_devices_fifos_and_link_loops_are_refused(tmp_path):
    (tmp_path / "zero.extxyz").symlink_to("/dev/zero")
    os.mkfifo(tmp_path / "fifo.extxyz")
    (tmp_path / "a.xyz").symlink_to(tmp_path / "b.xyz")
    (tmp_path / "b.xyz").symlink_to(tmp_path / "a.xyz")
    from beadpress.engine import start

    for name, word in (("zero.extxyz", "not a regular file"), ("fifo.extxyz", "not a regular file"),
                       ("a.xyz", "loop of symbolic links")):
        with pytest.raises(sio.StructureFileError, match=word):
            sio.read_structure(str(tmp_path / name))
        with pytest.raises(ConfigError, match=word):
            start.read(tmp_path / name)


def test_coincident_start_beads_are_refused():
    from beadpress.engine import start

    with pytest.raises(ConfigError, match="coincident"):
        start.read((np.ones(3), np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3], [0.5, 0.5, 0.5]])))


def test_memory_of_the_child_probe_is_measured():
    """The RSS probe of the command-line tests sees a real allocation (so it can fail)."""
    code = "import numpy as np; a = np.ones(40_000_000); print(a.sum())"
    p = subprocess.run([sys.executable, "-c", "import resource, subprocess, sys; subprocess.run(sys.argv[1:]); "
                        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)", sys.executable, "-c", code],
                       capture_output=True, text=True, timeout=60)
    assert int(p.stdout.split()[-1]) * 1024 > 300e6
    assert resource.RUSAGE_CHILDREN is not None
