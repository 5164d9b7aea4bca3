"""Hostile inputs: no traceback, no hang, no echo of a huge value, no code run from the working directory.
See docs/reliability.md, "Bad input"."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from beadpress import cli
from beadpress.engine.config import Config, ConfigError
from beadpress.structure import io as sio
from beadpress.study import bench, figures, render

HEAD = 'Lattice="10 0 0 0 10 0 0 0 10" Properties=species:S:1:pos:R:3 pbc="T T T"\n'


def _bp(*args, cwd=None, timeout=120):
    exe = shutil.which("beadpress")
    cmd = [exe] if exe else [sys.executable, "-P", "-m", "beadpress.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd)


# ----------------------------------------------------------------------------------------- readers
@pytest.mark.parametrize("text,word", [
    (f"100000000000000000\n{HEAD}X 0 0 0\n", "claims 100000000000000000 atoms"),
    (f"2\n{HEAD}X 0 0 0\nX 1 1 1\n100000000000000000\n{HEAD}X 0 0 0\n", "claims 100000000000000000 atoms"),
    (f"-3\n{HEAD}X 0 0 0\n", "claims -3 atoms"),
    (f"5\n{HEAD}X 0 0 0\nX 1 1 1\nX 2 2 2\n", "truncated"),
    (f"two\n{HEAD}X 0 0 0\n", "not a particle file"),
])
def test_extxyz_header_is_bounded_by_the_file(tmp_path, text, word):
    f = tmp_path / "x.extxyz"
    f.write_text(text)
    with pytest.raises(sio.StructureFileError, match=word):
        sio.read_structure(str(f))


def test_header_claiming_1e17_atoms_on_the_command_line(tmp_path):
    f = tmp_path / "x.extxyz"
    f.write_text(f"100000000000000000\n{HEAD}X 0 0 0\n")
    p = _bp("identify", str(f), timeout=60)  # it spun forever; the timeout only guards the test
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "claims" in lines[0], p.stderr


def test_a_million_beads_at_one_point_is_refused(tmp_path):
    """The neighbour search spun for > 200 s on this file; the reader refuses coincident beads."""
    f = tmp_path / "pile.extxyz"
    n = 10**6
    f.write_text(f"{n}\n{HEAD}" + "X 1 1 1\n" * n)
    p = _bp("identify", str(f), timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and f"{n - 1} beads sit exactly on another bead" in lines[0], \
        p.stderr


def test_two_coincident_beads_are_refused_distinct_ones_pass(tmp_path):
    f = tmp_path / "two.extxyz"
    f.write_text(f"3\n{HEAD}X 1 1 1\nX 2 2 2\nX 1 1 1\n")
    with pytest.raises(sio.StructureFileError, match="1 beads sit exactly"):
        sio.read_structure(str(f))
    f.write_text(f"3\n{HEAD}X 1 1 1\nX 2 2 2\nX 1 1 1.000001\n")
    assert sio.read_structure(str(f))[1].shape == (3, 3)


# ----------------------------------------------------------------------------------------- figures, render
@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    from beadpress.engine.simulate import run

    d = tmp_path_factory.mktemp("fig") / "run"
    run(Config().with_overrides(["packing.cells=2", "output.identify=false"]), out=d)
    return d


def test_figure_evolution_on_any_truncation_of_timeseries(tmp_path, finished_run):
    import matplotlib.pyplot as plt

    full = (finished_run / "timeseries.csv").read_bytes()
    d = tmp_path / "run"
    shutil.copytree(finished_run, d)
    head = full.index(b"\n") + 1
    cuts = sorted(set(range(0, head + 400, 23)) | set(np.linspace(head, len(full), 20).astype(int).tolist()))
    outcome = {"ok": 0, "refused": 0}
    for n in cuts:
        (d / "timeseries.csv").write_bytes(full[:n])
        try:
            figures.evolution(d)
            outcome["ok"] += 1
        except figures.FigureError as e:
            assert "\n" not in str(e)
            outcome["refused"] += 1
        finally:
            plt.close("all")
    assert outcome["ok"] > 0 and outcome["refused"] > 0  # both kinds of cut were tried


def test_figure_evolution_cli_on_a_cut_number(tmp_path, finished_run, capsys):
    d = tmp_path / "run"
    shutil.copytree(finished_run, d)
    full = (d / "timeseries.csv").read_text()
    (d / "timeseries.csv").write_text(full.splitlines()[0] + "\n" + full.splitlines()[1][:9])  # "0,0,-3.6e"
    assert cli.main(["figure", "evolution", str(d), "-o", str(tmp_path / "e.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no complete row" in err[0], err


def test_render_of_a_nan_position_is_one_line(tmp_path, finished_run, capsys):
    lines = (finished_run / "final.extxyz").read_text().splitlines()
    cols = lines[2].split()
    cols[1] = "nan"
    lines[2] = " ".join(cols)
    f = tmp_path / "nan.extxyz"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(render.RenderError, match="NaN"):
        render.read_frames(f)
    assert cli.main(["render", str(f), "-o", str(tmp_path / "n.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "NaN" in err[0] and not (tmp_path / "n.png").exists(), err


# ----------------------------------------------------------------------------------------- huge values
BIG = "x" * 2_000_000


@pytest.mark.parametrize("argv", [
    ["run", "--set", f"packing.lattice='{BIG}'"],
    ["run", "--set", f"loading.sigma0='{BIG}'"],
    ["run", "--set", f"packing.{BIG}=1"],
    ["run", "--set", f"{BIG}"],
    ["run", "--set", f"output.identify=[{', '.join(['1'] * 300_000)}]"],
])
def test_a_2mb_value_is_never_echoed_in_full(tmp_path, capsys, argv):
    assert cli.main([*argv, "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and len(err) < 1000, len(err)
    assert not (tmp_path / "o").exists()


def test_a_2mb_value_in_a_config_file(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(f'[packing]\nlattice = "{BIG}"\n')
    with pytest.raises(ConfigError) as ei:
        Config.from_toml(f)
    assert len(str(ei.value)) < 300 and "2000000 long" in str(ei.value)


# ----------------------------------------------------------------------------------------- working directory
def _trap(d: Path) -> Path:
    """numpy.py, scipy.py and moyopy.py in ``d`` that leave a mark if they are ever imported."""
    mark = d / "EXECUTED"
    for mod in ("numpy", "scipy", "moyopy"):
        (d / f"{mod}.py").write_text(f"open({str(mark)!r}, 'a').write('{mod}\\n')\nraise SystemExit(99)\n")
    return mark


def test_bench_cold_start_child_ignores_the_working_directory(tmp_path, monkeypatch):
    mark = _trap(tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(bench, "_COLD", "import numpy, scipy\nprint(0.25)\n")
    assert bench.cold_start_seconds() == 0.25
    assert not mark.exists()


def test_run_and_identify_never_import_from_the_working_directory(tmp_path, finished_run):
    mark = _trap(tmp_path)
    p = _bp("identify", str(finished_run / "final.extxyz"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    p = _bp("run", "--set", "packing.cells=1", "--set", "loading.max_steps=300", "--out", str(tmp_path / "r"),
            "--quiet", cwd=tmp_path)
    assert p.returncode == 5, p.stderr
    assert not mark.exists(), mark.read_text()


def test_figure_stress_sweep_with_damaged_run_timeseries(tmp_path):
    import matplotlib.pyplot as plt

    from beadpress.study import sweep as bsw

    f = tmp_path / "s.toml"
    f.write_text('[base.packing]\ncells = 1\n[base.output]\nidentify = false\n[base.loading]\nmax_steps = 300\n'
                 '[grid]\n"loading.dsigma" = [0.0, 0.1, 0.2]\n')
    out = tmp_path / "sw"
    bsw.run_sweep(f, out=out, workers=0)
    runs = sorted((out / "runs").iterdir())
    (runs[0] / "timeseries.csv").write_text("")
    (runs[1] / "timeseries.csv").write_text("step,time,ph")
    figures.stress_sweep(out)
    plt.close("all")
