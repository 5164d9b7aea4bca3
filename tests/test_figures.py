"""Figures, renders, movie and `beadpress reproduce` on a tiny study (serial, no Dask, a few small runs)."""

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from beadpress.study import figures, movie, render

SIZE = '[grid]\n"packing.lattice" = ["sc", "bcc"]\n"packing.cells" = [2]\n'
STRESS = '[base.packing]\nlattice = "bcc"\ncells = 2\n[grid]\n"loading.dsigma" = [0.0, 0.3]\n'
EVOL = ('[base.packing]\nlattice = "bcc"\n[base.output]\nframe_every = 4000\n'
        '[grid]\n"packing.cells" = [2]\n')


def _bp(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "beadpress.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from beadpress.study.reproduce import reproduce

    root = tmp_path_factory.mktemp("study")
    sw = root / "sweeps-in"
    sw.mkdir()
    (sw / "size.toml").write_text(SIZE)
    (sw / "stress.toml").write_text(STRESS)
    (sw / "evolution.toml").write_text(EVOL)
    r = reproduce(root / "out", sweeps=sw, workers=0, log=lambda m: None)
    return root / "out", r


def test_reproduce_writes_figures_renders_movie_report(study):
    out, r = study
    figs = out / "figures"
    for stem in ("size-sweep", "stress-sweep", "evolution"):
        for ext in ("png", "pdf"):
            assert (figs / f"{stem}.{ext}").stat().st_size > 5000, stem
    for f in ("render-class.png", "render-speed.png", "evolution.mp4"):
        assert (figs / f).stat().st_size > 5000, f
    rep = (out / "report.md").read_text()
    assert "defect-free cI16" in rep and "defect-free fcc" in rep  # BCC 2^3: cI16 at 0, FCC at dsigma 0.3
    assert "![size sweep](figures/size-sweep.png)" in rep and "Total wall time" in rep
    assert "| 2 | " in rep  # the per-N row
    assert "skipped" not in rep.lower()


def test_stress_sweep_outcome_switches_to_fcc_on_the_bain_path(study):
    out, _ = study
    df = pd.read_parquet(out / "sweeps" / "stress" / "results.parquet").sort_values("dsigma")
    assert list(df.phase) == ["defect-free cI16", "defect-free fcc"]
    fcc = df.iloc[1]
    # engineering strains near the rigid Bain path (beads compressed by ~1.3 % on top)
    assert np.expm1(fcc.ex) == pytest.approx(figures.BAIN_ALONG, abs=0.02)
    assert np.expm1(fcc.ey) == pytest.approx(figures.BAIN_ACROSS, abs=0.02)


def test_figure_cli_png_pdf_and_errors(study, tmp_path):
    out, _ = study
    p = _bp("figure", "size-sweep", str(out / "sweeps" / "size" / "results.csv"), "-o", str(tmp_path / "a.pdf"))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "a.pdf").read_bytes()[:4] == b"%PDF"
    run = next((out / "sweeps" / "evolution" / "runs").iterdir())
    p = _bp("figure", "evolution", str(run), "-o", str(tmp_path / "e.png"))
    assert p.returncode == 0 and (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"
    for args, word in [(["evolution", str(tmp_path / "nope"), "-o", str(tmp_path / "x.png")], "does not exist"),
                       (["size-sweep", str(out / "sweeps" / "size"), "-o", str(tmp_path / "x.jpg")], ".png or .pdf"),
                       (["stress-sweep", str(tmp_path), "-o", str(tmp_path / "x.png")], "results"),
                       (["histogram", str(tmp_path)], "invalid choice")]:
        p = _bp("figure", *args)
        assert p.returncode == 2 and word in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "x.jpg").exists()


def test_size_sweep_figure_markers_by_phase(study):
    out, _ = study
    fig = figures.size_sweep(out / "sweeps" / "size")
    leg = [t.get_text() for ax in fig.axes for lg in [ax.get_legend()] if lg for t in lg.get_texts()]
    assert "defect-free cI16" in leg and "SC" in leg and "BCC" in leg
    assert fig.axes[0].get_ylabel().startswith("$E/E_0$")


def test_render_colourings(study, tmp_path):
    out, _ = study
    run = next((out / "sweeps" / "evolution" / "runs").iterdir())
    fig = render.render(run / "final.extxyz", colour="class")
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert texts == ["cI16 100.0 %"]
    ec = fig.axes[0].collections[0]
    assert len(ec.get_offsets()) == 16
    p = _bp("render", str(run / "final.extxyz"), "-o", str(tmp_path / "s.png"), "--colour", "speed")
    assert p.returncode == 0 and (tmp_path / "s.png").exists()
    p = _bp("render", str(out / "report.md"), "-o", str(tmp_path / "bad.png"))
    assert p.returncode == 2 and "Traceback" not in p.stderr and not (tmp_path / "bad.png").exists()


def test_movie_frames_and_errors(study, tmp_path):
    import imageio.v2 as imageio

    out, _ = study
    run = next((out / "sweeps" / "evolution" / "runs").iterdir())
    frames = movie.load_frames(run)
    n = movie.make_movie(run, tmp_path / "m.mp4", colour="speed", max_frames=5)
    assert n == min(5, len(frames))
    with imageio.get_reader(str(tmp_path / "m.mp4")) as rd:
        got = [f for f in rd]
    assert len(got) == n and got[0].shape[2] == 3
    size_run = next((out / "sweeps" / "size" / "runs").iterdir())
    p = _bp("movie", str(size_run), "-o", str(tmp_path / "no.mp4"))
    assert p.returncode == 2 and "frame_every" in p.stderr and not (tmp_path / "no.mp4").exists()


def test_reproduce_bad_sweeps_dir(tmp_path):
    p = _bp("reproduce", "--sweeps", str(tmp_path), "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "size.toml" in p.stderr and not (tmp_path / "o").exists()
