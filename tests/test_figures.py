"""Figures, renders, movie and `beadpress reproduce` on a tiny study (serial, no Dask, a few small runs)."""

import json
import subprocess
import sys

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from beadpress.study import figures, movie, outcomes, render

# the module's study fixture runs a whole small reproduce (~40 s): its tests in one xdist worker, so it runs once
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("figures")]

SIZE = '[grid]\n"packing.lattice" = ["sc", "bcc"]\n"packing.cells" = [2, 3]\n"packing.seed" = [0, 1]\n'
STRESS = ('[base.packing]\nlattice = "bcc"\ncells = 2\n[base.output]\nframe_every = 20000\n'
          '[grid]\n"loading.dsigma" = [0.0, 0.3]\n"packing.seed" = [0, 1]\n')
EVOL = ('[base.packing]\nlattice = "bcc"\n[base.output]\nframe_every = 4000\n'
        '[grid]\n"packing.cells" = [2]\n')


def _bp(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "beadpress.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd, check=False)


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
    out, _ = study
    figs = out / "figures"
    for stem in ("size-sweep", "stress-sweep", "evolution", "outcome-map-size", "outcome-map-stress",
                 "evolution-deviatoric"):
        for ext in ("png", "pdf"):
            assert (figs / f"{stem}.{ext}").stat().st_size > 5000, stem
    for f in ("render-class.png", "render-speed.png", "render-class-deviatoric.png", "evolution.mp4"):
        assert (figs / f).stat().st_size > 5000, f
    for png in sorted(figs.glob("*.png")):  # each picture has content: not one flat colour, several colours
        img = plt.imread(png)[..., :3]
        assert img.shape[0] > 200 and img.shape[1] > 200 and img.std() > 0.05, png.name
        rgb = (img * 255).astype(np.uint8).reshape(-1, 3).astype(np.uint32)
        # distinct colours, counted as one 24-bit code per pixel (np.unique(axis=0) sorts rows: ~5 s a picture)
        assert len(np.unique(rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2])) > 20, png.name
    rep = (out / "report.md").read_text()
    assert "defect-free cI16" in rep and "defect-free fcc" in rep  # BCC 2^3: cI16 at 0, FCC at dsigma 0.3
    assert "![size sweep](figures/size-sweep.png)" in rep and "Total wall time" in rep
    # the runs' own core-seconds, summed: every run of this study records them (13 runs)
    import re

    cpu = re.search(r"summed run CPU time (\d+) s \(([0-9.]+) core-hours, of the (\d+) runs", rep)
    assert cpu and int(cpu.group(3)) == 13 and int(cpu.group(1)) >= 1
    assert "![outcome map, size](figures/outcome-map-size.png)" in rep
    assert "| 2 | " in rep and "| 3 | " in rep  # the per-N rows
    assert "defect-free cI16 2/2" in rep  # BCC 2^3, both seeds
    assert "skipped" not in rep.lower()
    # provenance: the report's own and that of the runs (results tables carry prov_* columns)
    from beadpress import __version__

    assert "## Provenance" in rep and f"beadpress {__version__}" in rep and "Runs made by" in rep
    # the published outcomes, point by point, with a probability
    assert "## Comparison with the study's published outcomes" in rep
    row = next(ln for ln in rep.splitlines() if ln.startswith("| BCC 2³ | defect-free cI16"))
    assert "| 2/2 | 1.00 [0.34, 1.00]" in row and row.endswith("| yes |")
    assert "Not run here" in rep and "BCC 30³" in rep
    # every deviatoric run: through cI16 on the way to FCC or not
    assert "through cI16 on the way to FCC" in rep
    for name in ("dsigma=0_seed=0", "dsigma=0.3_seed=1"):
        assert (out / "sweeps" / "stress" / "runs" / name / "structure_timeseries.csv").exists()
    oc = json.loads((out / "outcomes.json").read_text())
    assert set(oc) == {"size", "stress"}
    done = pd.read_parquet(out / "sweeps" / "size" / "results.parquet")
    done = done[done.status == "done"]
    for g in oc["size"]:  # each probability is the frequency of its verdict among the group's runs
        runs = done[(done.lattice == g["group"]["lattice"]) & (done["N"] == g["group"]["N"])]
        assert g["runs"] == 2 == len(runs)
        assert {o["outcome"]: o["p"] for o in g["outcomes"]} == \
            pytest.approx((runs.phase.value_counts() / len(runs)).to_dict())


def test_stress_sweep_outcome_switches_to_fcc_on_the_bain_path(study):
    out, _ = study
    df = pd.read_parquet(out / "sweeps" / "stress" / "results.parquet").sort_values("dsigma")
    assert list(df.phase) == ["defect-free cI16"] * 2 + ["defect-free fcc"] * 2
    fcc = df.iloc[-1]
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
    legends = [lg for ax in fig.axes for lg in [ax.get_legend()] if lg] + list(fig.legends)
    leg = [t.get_text() for lg in legends for t in lg.get_texts()]
    assert "defect-free cI16" in leg and "SC, mean ± sd" in leg and "BCC, mean ± sd" in leg
    assert fig.axes[0].get_ylabel().startswith("$E/E_0$")
    # every verdict has a marker style of its own, up to 36 of them (shape x fill)
    styles = figures.phase_markers([f"verdict {i}" for i in range(36)])
    assert len(set(styles.values())) == 36


def test_render_colourings(study, tmp_path, capsys):
    out, _ = study
    run = next((out / "sweeps" / "evolution" / "runs").iterdir())
    fig = render.render(run / "final.extxyz", colour="class", slab=0)
    ini, fin = fig.axes[0], fig.axes[1]  # initial and final side by side (the run directory gives the initial)
    assert ini.get_title() == "initial: step 0" and fin.get_title().startswith("final: step ")
    assert [t.get_text() for t in ini.get_legend().get_texts()] == ["BCC 100.0 %"]
    assert [t.get_text() for t in fin.get_legend().get_texts()] == ["cI16 100.0 %"]
    for ax in (ini, fin):  # every bead, and the periodic images of those that cross the cell's edge
        ec = ax.collections[0]
        assert sorted(set(ec.beads)) == list(range(16)) and len(ec.get_offsets()) > 16
        assert len(ec.get_offsets()) == len(ec.beads)
    box = np.diag(render.read_frames(run / "final.extxyz", index="-1")[-1][0])
    xy = fin.collections[0].get_offsets()
    r = 0.5 * render.read_frames(run / "final.extxyz", index="-1")[-1][3]
    assert xy[:, 0].min() < r and xy[:, 0].max() > box[0] - r  # rows at both edges drawn
    assert (xy[:, 0] > -r).all() and (xy[:, 0] < box[0] + r).all()  # no image wholly outside the cell
    # the default slab (one bead diameter across the view) draws a subset, and the depth cue pales far beads
    fig = render.render(run, colour="class")
    n = len(fig.axes[1].collections[0].get_offsets())
    assert 0 < n < 16
    fc = fig.axes[1].collections[0].get_facecolors()
    assert len({tuple(np.round(c, 3)) for c in fc}) > 1  # one class, several shades
    p = _bp("render", str(run / "final.extxyz"), "-o", str(tmp_path / "s.png"), "--colour", "speed")
    assert p.returncode == 0 and (tmp_path / "s.png").exists()
    assert render.main([str(run), "-o", str(tmp_path / "d.png"), "--final-only", "--slab", "0"]) == 0
    assert (tmp_path / "d.png").exists()
    p = _bp("render", str(out / "report.md"), "-o", str(tmp_path / "bad.png"))
    assert p.returncode == 2 and "Traceback" not in p.stderr and not (tmp_path / "bad.png").exists()
    assert len(p.stderr.strip().splitlines()) == 1
    capsys.readouterr()
    assert render.main([str(run), "--slab", "-1", "-o", str(tmp_path / "bad.png")]) == 2
    err = capsys.readouterr().err
    assert "--slab" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "bad.png").exists()


def _r2(y, x):
    """Coefficient of determination of the least-squares fit y ~ a + b . x."""
    a = np.c_[np.ones(len(x)), x]
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    res = y - a @ coef
    return 1.0 - float(res @ res) / float(((y - y.mean()) ** 2).sum())


def test_speed_is_non_affine_no_gradient_in_a_converged_state(study):
    out, _ = study
    rd = out / "sweeps" / "size" / "runs" / "lattice=bcc_cells=3_seed=0"
    box, pos, vel, r, info = render.read_frames(rd / "final.extxyz", index="-1")[-1]
    # the files store the non-affine velocity (and the cell's strain rate, the controller's +-0.1/s, apart):
    # |v| carries no affine gradient; the absolute velocity v + rate x would
    rate = np.array([float(w) for w in str(info["strain_rate"]).split()]) if isinstance(info["strain_rate"], str) \
        else np.asarray(info["strain_rate"], float)
    assert np.abs(rate).max() > 1e-3
    absolute = np.linalg.norm(vel + rate * pos, axis=1)
    assert _r2(absolute, pos) > 0.6
    na = np.linalg.norm(render.nonaffine_velocity(pos, vel, info=info), axis=1)
    assert _r2(na, pos) < 0.25 and na.max() < 0.2 * absolute.max()
    # and the rendered colours are those values (all beads drawn: slab 0)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    render.draw(ax, box, pos, r, colour="speed", velocities=vel, slab=0, depth_cue=False, info=info)
    drawn = ax.collections[0].get_array()
    first = np.unique(ax.collections[0].beads, return_index=True)[1]  # each bead once (images repeat it)
    assert sorted(np.round(drawn[first], 12)) == sorted(np.round(na, 12))
    assert np.allclose(drawn, na[ax.collections[0].beads], rtol=0, atol=1e-15)
    plt.close(fig)
    # absolute velocities (another code's file): the fit removes the homogeneous deformation
    na_fit = np.linalg.norm(render.nonaffine_velocity(pos, vel + rate * pos), axis=1)
    assert _r2(na_fit, pos) < 0.25 and na_fit.max() < 0.2 * absolute.max()
    # a synthetic homogeneous deformation with a uniform drift is removed exactly
    rng = np.random.default_rng(0)
    x = rng.random((200, 3))
    v = x * np.array([-0.1, 0.05, 0.02]) + np.array([1e-3, 0, 0])
    assert np.abs(render.nonaffine_velocity(x, v)).max() < 1e-14
    assert np.allclose(render.affine_fit(x, v)[0], [-0.1, 0.05, 0.02])


def test_outcome_map_and_error_bars(study, tmp_path):
    out, _ = study
    assert figures.main(["outcome-map", str(out / "sweeps" / "size"), str(out / "sweeps" / "stress"),
                         "-o", str(tmp_path / "om.png")]) == 0  # several sources are pooled
    assert (tmp_path / "om.png").read_bytes()[:4] == b"\x89PNG"
    assert figures.main(["outcome-map", str(tmp_path), "-o", str(tmp_path / "x.png")]) == 2
    assert figures.main(["size-sweep", str(out / "sweeps" / "size"), str(tmp_path), "-o", str(tmp_path / "x.png")]) \
        == 2 and not (tmp_path / "x.png").exists()
    fig = figures.outcome_map(out / "sweeps" / "size")
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    assert any(t.startswith("BCC") for t in titles) and any(t.startswith("SC") for t in titles)
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        heights = {}
        for patch in ax.patches:  # stacked bars: one segment per outcome, its height the outcome's frequency
            x = round(patch.get_x() + patch.get_width() / 2, 6)
            if patch.get_height() > 0:  # an outcome absent at this N has a zero-height segment
                heights.setdefault(x, []).append(patch.get_height())
        lattice = ax.get_title().split()[0].strip(",;:").lower()
        groups = sorted((g for g in outcomes.table(pd.read_parquet(out / "sweeps" / "size" / "results.parquet"))
                         if g.key["lattice"] == lattice), key=lambda g: g.key["N"])  # one bar per N, in order
        assert len(groups) == len(heights) == 2
        for (_, h), g in zip(sorted(heights.items()), groups):
            assert sorted(h) == pytest.approx(sorted(o.p for o in g.outcomes))
    fig = figures.outcome_map(out / "sweeps" / "stress")
    assert any("Delta" in ax.get_xlabel() for ax in fig.axes)
    # size and stress figures: error bars (mean ± sd over seeds), log strains
    from matplotlib.container import ErrorbarContainer

    fig = figures.size_sweep(out / "sweeps" / "size")
    assert sum(isinstance(c, ErrorbarContainer) for c in fig.axes[0].containers) == 2  # SC and BCC
    fig = figures.stress_sweep(out / "sweeps" / "stress")
    assert "ln" in fig.axes[1].get_ylabel()
    strains = [c for c in fig.axes[1].containers if isinstance(c, ErrorbarContainer)]
    assert len(strains) == 3
    xs = [tuple(np.round(c.lines[0].get_xdata(), 9)) for c in strains]
    assert len(set(xs)) == 3  # drawn apart, none hidden under another


def test_evolution_has_structure_fractions(study):
    out, _ = study
    run = out / "sweeps" / "stress" / "runs" / "dsigma=0.3_seed=0"
    fig = figures.evolution(run)
    ax = fig.axes[4]
    assert ax.get_ylabel().startswith("structure fractions")
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "BCC" in labels and "FCC" in labels
    st = pd.read_csv(run / "structure_timeseries.csv")
    assert st["step"].iloc[0] == 0 and st["dominant"].iloc[0] == "bcc" and st["dominant"].iloc[-1] == "fcc"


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


def test_provenance_section_without_a_git_commit():
    """Installed from a wheel there is no commit (None, NaN in a table): the report still lists the runs."""
    import pandas as pd

    from beadpress.study.reproduce import provenance_lines

    df = pd.DataFrame({"prov_beadpress": ["0.1.0", "0.1.0"], "prov_commit": [None, np.nan],
                       "prov_numba": ["0.68.1", "0.68.1"]})
    lines = provenance_lines({"size": df, "stress": None})
    assert lines[0] == "## Provenance" and "- 0.1.0, -, 0.68.1" in lines


def test_figures_refuse_a_sweep_of_the_wrong_kind(study, capsys):
    out, _ = study
    for kind, src, word in [("size-sweep", "stress", "Δσ0/σ0"), ("stress-sweep", "size", "initial lattice")]:
        assert figures.main([kind, str(out / "sweeps" / src), "-o", str(out / "wrong.png")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0] and "use " in err[0], err
    assert not (out / "wrong.png").exists()


def _legend_colours(fig):
    return {t.get_text(): tuple(np.round(h.get_facecolor()[:3], 6)) for lg in fig.legends
            for h, t in zip(lg.legend_handles, lg.get_texts())}


def test_an_outcome_has_one_colour_in_every_figure(study):
    """The outcome maps of the size and the stress sweep share "defect-free cI16": one colour in both, and
    the same as the per-bead class colour of cI16 in renders and structure panels."""
    from matplotlib.colors import to_rgb

    from beadpress.study import plotting as palette

    out, _ = study
    a = _legend_colours(figures.outcome_map(out / "sweeps" / "size"))
    b = _legend_colours(figures.outcome_map(out / "sweeps" / "stress"))
    common = set(a) & set(b)
    assert "defect-free cI16" in common and all(a[k] == b[k] for k in common)
    assert a["defect-free cI16"] == tuple(np.round(to_rgb(palette.CLASS_COLOURS["ci16"]), 6))
    # a label that names no structure: the same colour whatever else is drawn, in any order
    lab = "ordered crystal tI54 (I-4, 82)"
    assert palette.outcome_colours([lab, "defective cI16"])[lab] == palette.outcome_colours(["amorphous", lab])[lab]
    assert palette.outcome_colour("defective cI16") != palette.outcome_colour("defect-free cI16")


def test_a_render_explains_its_depth_cue(study):
    out, _ = study
    run = next((out / "sweeps" / "evolution" / "runs").iterdir())
    fig = render.render(run, colour="class")
    titles = [lg.get_title().get_text() for lg in fig.legends]
    assert any(t.startswith("depth cue") for t in titles)
    assert fig.axes[1].get_legend().get_title().get_text() == "structure class"  # the colour legend stays


def test_report_reads_as_a_short_paper(study):
    """Findings first (with probabilities), limitations last, figures captioned, one reading per point."""
    out, _ = study
    rep = (out / "report.md").read_text()
    heads = [ln for ln in rep.splitlines() if ln.startswith("## ")]
    assert heads[0] == "## Findings" and heads[-1] == "## Limitations" and "## Method" in heads[:3]
    findings = rep.split("## Findings", 1)[1].split("\n## ", 1)[0]
    assert "P = 1.00 [0.34, 1.00], 2/2" in findings and "reproduced" in findings
    assert "*Figure 1." in rep
    table = rep.split("## Comparison with the study's published outcomes", 1)[1].split("\n## ", 1)[0]
    points = [ln.split("|")[1].strip() for ln in table.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    assert points and len(points) == len(set(points))  # every published point read once
