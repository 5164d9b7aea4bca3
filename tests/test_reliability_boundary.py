"""The error boundary of every command -- a config refused in one
line with exit 2 and no run directory left, a full disk in one line with exit 4 and no partial output.
The full disk is a 256 kB tmpfs filled up where one can be mounted (root), and an ENOSPC-raising write
everywhere.  See docs/reliability.md."""

import errno
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from beadpress import cli, files
from beadpress.engine.config import Config, ConfigError
from beadpress.engine.simulate import run

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
QUICK = ["--set", "loading.max_steps=200", "--set", "output.identify=false", "--set", "output.stability=false"]


@pytest.mark.parametrize("sets,word", [
    (["packing.seed=18446744073709551616"], "packing.seed"),
    (["loading.global_update=18446744073709551616"], "loading.global_update"),
    (["engine.threads=18446744073709551616"], "engine.threads"),
    (["engine.threads=100000"], "engine.threads"),
    (["loading.max_steps=-18446744073709551616"], "loading.max_steps"),
    (["material.radius=1e-300"], "material.radius"),
    (["material.radius=1e300"], "material.radius"),
    (["packing.seed=" + "[" * 3000 + "]" * 3000], "packing.seed"),
])
def test_config_out_of_range_is_one_line_and_leaves_no_run_directory(tmp_path, capsys, sets, word):
    d = tmp_path / "run"
    rc = cli.main(["run", *[a for s in sets for a in ("--set", s)], "--out", str(d), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and word in err[0], err
    assert not d.exists()


def test_a_4300_digit_integer_in_a_config_file_and_in_set(tmp_path, capsys):
    import sys as _sys

    f = tmp_path / "c.toml"
    f.write_text("[packing]\nseed = " + "9" * 5000 + "\n")
    d = tmp_path / "run"
    assert cli.main(["run", str(f), "--out", str(d), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "c.toml" in err[0], err
    old = _sys.get_int_max_str_digits()
    _sys.set_int_max_str_digits(0)
    try:
        big = str(9 * 10**4400)
    finally:
        _sys.set_int_max_str_digits(old)
    assert cli.main(["run", "--set", f"packing.seed={big}", "--out", str(d), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "packing.seed" in err[0] and "4300 digits" in err[0], err
    assert not d.exists()
    with pytest.raises(ConfigError, match="about 5000 digits"):
        Config.from_dict({"packing": {"seed": 10**5000 - 1}})


@pytest.mark.parametrize("edge", ["1e-300", "1e300"])
def test_start_cell_of_absurd_size_is_refused(tmp_path, capsys, edge):
    f = tmp_path / "s.extxyz"
    e = float(edge)
    f.write_text(f'2\nLattice="{e} 0 0 0 {e} 0 0 0 {e}" Properties=species:S:1:pos:R:3\nX 0 0 0\nX {e / 2} {e / 2} '
                 f'{e / 2}\n')
    d = tmp_path / "run"
    for argv in (["run", "--from", str(f), "--out", str(d), "--quiet"], ["stability", str(f)]):
        rc = cli.main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        # refused for its size in bead radii (or, where the units check comes first, for its units)
        assert rc == 2 and len(err) == 1 and ("bead radii" in err[0] or "radius" in err[0]), err
    assert not d.exists()


def test_coincident_beads_in_stability_are_one_line(tmp_path, capsys):
    f = tmp_path / "s.extxyz"
    f.write_text('3\nLattice="0.1 0 0 0 0.1 0 0 0 0.1" Properties=species:S:1:pos:R:3\nX 0 0 0\nX 0 0 0\n'
                 'X 0.05 0.05 0.05\n')
    assert cli.main(["stability", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "coincident" in err[0], err


@pytest.mark.parametrize("argv", [["run", "--out", "{L}/x"], ["run", "--resume", "{L}"], ["run", "--from", "{L}"],
                                  ["stability", "{L}"], ["render", "{L}"], ["status", "{L}"], ["outcomes", "{L}"],
                                  ["figure", "evolution", "{L}"]])
def test_a_path_component_over_255_characters_is_one_line(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    long = "a" * 300
    rc = cli.main([a.replace("{L}", long) for a in argv] + (["--quiet"] if argv[0] == "run" else []))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert list(tmp_path.iterdir()) == []


def test_exit_status_of_an_exception_raised_while_cleaning_up_after_enospc():
    import zlib

    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError:
            raise zlib.error("Error -2 while flushing: inconsistent stream state") from None
    except zlib.error as e:
        err = e
    err.__context__ = OSError(errno.ENOSPC, "No space left on device")
    assert cli.exit_status(err) == 4
    assert cli.exit_status(OSError(errno.ENAMETOOLONG, "File name too long")) == 2
    assert cli.exit_status(KeyError("a bug")) is None  # a bug keeps its traceback


# ------------------------------------------------------------------------------------------------ full disk
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    d = tmp_path_factory.mktemp("fin") / "run"
    run(Config().with_overrides(["packing.cells=3", "output.frame_every=1000", "loading.max_steps=3000",
                                 "output.stability=false"]), out=d)
    return d


@pytest.fixture
def full_disk(tmp_path):
    """A directory on a full 256 kB tmpfs (root only; skipped elsewhere)."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {p.stderr.decode().strip()}")
    try:
        fd = os.open(mnt / "fill", os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(fd, b"\0" * 4096)
        except OSError:
            pass
        finally:
            os.close(fd)
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


SWEEP = """[base.packing]
lattice = "sc"
cells = 2
[base.output]
identify = false
stability = false
[base.loading]
max_steps = 200
[grid]
"packing.seed" = [0]
"""


@pytest.mark.parametrize("cmd", ["render-png", "render-pdf", "figure", "movie-mp4", "movie-gif", "sweep", "run",
                                 "identify"])
def test_full_disk_is_exit_4_one_line_and_no_partial_output(tmp_path, full_disk, finished, cmd, capsys):
    sw = tmp_path / "s.toml"
    sw.write_text(SWEEP)
    argv = {"render-png": ["render", str(finished), "-o", str(full_disk / "a.png")],
            "render-pdf": ["render", str(finished), "-o", str(full_disk / "a.pdf")],
            "figure": ["figure", "evolution", str(finished), "-o", str(full_disk / "e.png")],
            "movie-mp4": ["movie", str(finished), "-o", str(full_disk / "m.mp4")],
            "movie-gif": ["movie", str(finished), "-o", str(full_disk / "m.gif")],
            "sweep": ["sweep", str(sw), "--out", str(full_disk / "sw"), "--workers", "0", "--quiet"],
            "run": ["run", "--out", str(full_disk / "run"), "--quiet", *QUICK],
            "identify": ["identify", str(finished / "final.extxyz"), "--write", str(full_disk / "c.extxyz")]}[cmd]
    capsys.readouterr()
    rc = cli.main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == (2 if cmd == "identify" else 4) and len(lines) == 1, err
    assert "No space left on device" in lines[0] or "cannot write" in lines[0], lines
    assert sorted(q.name for q in full_disk.iterdir()) == ["fill"]


class _ENOSPC:
    """Raise ENOSPC from every write of the patched function (a full disk without a tmpfs)."""

    def __init__(self, name):
        self.name = name

    def __call__(self, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.name)


def test_full_disk_on_the_results_table_is_exit_4(tmp_path, capsys, monkeypatch):
    from beadpress.study import sweep as bsw

    sw = tmp_path / "s.toml"
    sw.write_text(SWEEP)
    real = files.atomic_path

    def atomic_path(path, *a, **k):
        if Path(path).name.startswith("results."):
            raise files.output_error(path, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
        return real(path, *a, **k)

    monkeypatch.setattr(files, "atomic_path", atomic_path)
    rc = cli.main(["sweep", str(sw), "--out", str(tmp_path / "sw"), "--workers", "0", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 4 and len(err) == 1 and "results.parquet" in err[0] and "No space" in err[0], err
    assert not (tmp_path / "sw" / bsw.RESULTS_PARQUET).exists()


def test_full_disk_in_savefig_is_exit_4_and_no_file(tmp_path, capsys, monkeypatch, finished):
    import matplotlib.figure

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", _ENOSPC("savefig"))
    out = tmp_path / "a.png"
    assert cli.main(["render", str(finished), "-o", str(out)]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_a_movie_that_is_not_all_there_never_gets_the_final_name(tmp_path, monkeypatch, finished, capsys):
    from beadpress.study import movie

    real = movie._verify
    monkeypatch.setattr(movie, "_verify", lambda path, n: real(path, n + 1))  # the file holds one frame too few
    out = tmp_path / "m.mp4"
    assert cli.main(["movie", str(finished), "-o", str(out)]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "frames" in err[0], err
    assert not out.exists() and not list(tmp_path.glob(".m.tmp*"))
    monkeypatch.undo()
    assert cli.main(["movie", str(finished), "-o", str(out)]) == 0 and out.stat().st_size > 1000


def test_outcomes_of_an_empty_table_is_exit_2(tmp_path, capsys):
    (tmp_path / "results.csv").write_text("name,status,phase,lattice\n")
    assert cli.main(["outcomes", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no runs" in err[0], err
