"""`beadpress run` end to end, and bad input: exit 2, one line naming the key, no traceback.

The bad-config table runs in-process through ``beadpress.cli.main`` (what the console script calls) and
once more through the config API; a few cases run in a subprocess to see the real process's exit status."""

import json
import subprocess
import sys

import pytest


def _bp(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "beadpress.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def test_run_prints_summary(tmp_path):
    p = _bp("run", "--set", "packing.cells=2", "--out", str(tmp_path / "r"), "--json")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["converged"] and s == json.loads((tmp_path / "r" / "summary.json").read_text())
    assert {"beadpress", "commit", "numba", "numpy", "python", "cpu", "threads", "date"} <= set(s["provenance"])


def test_run_prints_a_human_summary_by_default(tmp_path, capsys):
    from beadpress import cli

    assert cli.main(["run", "--set", "packing.cells=2", "--out", str(tmp_path / "r"), "--quiet"]) == 0
    out = capsys.readouterr().out
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert len(out.splitlines()) <= 15 and "BCC 2x2x2 (16 beads)" in out
    assert f"{s['phi']:.6f}" in out and s["phase"] in out


def test_version_and_fast_help():
    from beadpress import __version__

    p = _bp("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"beadpress {__version__}"
    p = subprocess.run([sys.executable, "-c", "import sys, beadpress.cli as c\ntry:\n    c.main(['--help'])\n"
                        "except SystemExit:\n    pass\nprint('numba' in sys.modules)"], capture_output=True, text=True)
    assert p.stdout.strip().endswith("False"), p.stdout  # --help never loads numba (the slow import)


@pytest.mark.parametrize("args", [["--set", "packing.cells=0"], ["--set", "packing.cellz=2"],
                                  ["--set", "loading.sigma0=2e7"]])
def test_bad_config_answers_before_the_engine_loads(tmp_path, args):
    code = ("import sys, beadpress.cli as c\nrc = c.main(['run', *sys.argv[1:]])\n"
            "print(rc, 'numba' in sys.modules, 'beadpress.engine.simulate' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code, *args, "--out", str(tmp_path / "o")], capture_output=True,
                       text=True)
    assert p.stdout.split() == ["2", "False", "False"], (p.stdout, p.stderr)
    assert len(p.stderr.strip().splitlines()) == 1 and args[1].split("=")[0] in p.stderr
    assert not (tmp_path / "o").exists()


def test_resume_of_no_run_directory_answers_before_the_engine_loads(tmp_path):
    code = ("import sys, beadpress.cli as c\nrc = c.main(['run', '--resume', sys.argv[1]])\n"
            "print(rc, 'numba' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "nothere")], capture_output=True, text=True)
    assert p.stdout.split() == ["2", "False"], (p.stdout, p.stderr)
    assert p.stderr.strip().splitlines() == [f"beadpress: error: {str(tmp_path / 'nothere')!r} is not a run "
                                             "directory (no config.toml there)"]


BAD = [
    (["--set", "packing.lattise='sc'"], "packing.lattise", "did you mean 'lattice'"),
    (["--set", "pakking.lattice='sc'"], "pakking", "did you mean 'packing'"),
    (["--set", "packing.lattice='diamond'"], "packing.lattice", "one of sc, bcc"),
    (["--set", "packing.cells=0"], "packing.cells", ">= 1"),
    (["--set", "packing.cells=[2,2]"], "packing.cells", "three integers"),
    (["--set", "packing.cells='four'"], "packing.cells", "integer"),
    (["--set", "material.radius=-0.01"], "material.radius", "> 0"),
    (["--set", "material.young=0"], "material.young", "> 0"),
    (["--set", "material.poisson=0.5"], "material.poisson", "(-1, 0.5)"),
    (["--set", "material.poisson=-1.2"], "material.poisson", "(-1, 0.5)"),
    (["--set", "material.density=nan"], "material.density", "> 0"),
    (["--set", "loading.sigma0=inf"], "loading.sigma0", "> 0"),
    (["--set", "loading.sigma0=2e7"], "loading.sigma0", "allow_high_stress"),
    (["--set", "loading.dsigma=1.0"], "loading.dsigma", "tension"),
    (["--set", "loading.dt_factor=1.5"], "loading.dt_factor", "unstable"),
    (["--set", "loading.damping=1.0"], "loading.damping", "[0, 1)"),
    (["--set", "loading.max_steps=0"], "loading.max_steps", ">= 1"),
    (["--set", "loading.global_update=2.5"], "loading.global_update", "integer"),
    (["--set", "loading.allow_high_stress=1"], "loading.allow_high_stress", "true or false"),
    (["--set", "output.sample_every=-3"], "output.sample_every", ">= 1"),
    (["--set", "nodot=3"], "nodot", "section.key=value"),
    (["/no/such/config.toml"], "/no/such/config.toml", "does not exist"),
    (["--set", "engine.thread=2"], "engine.thread", "did you mean 'threads'"),
    (["--set", "engine.threads=-1"], "engine.threads", ">= 0"),
    (["--set", "engine.skin=0"], "engine.skin", "(0, 2]"),
    (["--set", "output.checkpoint_every=-5"], "output.checkpoint_every", ">= 0"),
    (["--set", "packing.perturbation=0.7"], "packing.perturbation", "[0, 0.5)"),
    (["--set", "packing.seed=-1"], "packing.seed", ">= 0"),
    (["--set", "loading.sigma0=-1e6"], "loading.sigma0", "> 0"),
    (["--set", "material.radius=0"], "material.radius", "> 0"),
    (["--set", "loading.dt_factor=-inf"], "loading.dt_factor", "(0, "),
    (["--set", "packing.cells=[2,2,1.5]"], "packing.cells", "three integers"),
]


@pytest.mark.parametrize("args,names,allowed", BAD)
def test_bad_input_exit_2(tmp_path, capsys, args, names, allowed):
    from beadpress import cli

    out = tmp_path / "out"
    assert cli.main(["run", *args, "--out", str(out)]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in cap.err and not cap.out
    assert names in lines[0] and allowed in lines[0]
    assert not out.exists()  # nothing misleading left behind


@pytest.mark.parametrize("args,names,allowed", [b for b in BAD if b[0][0] == "--set" and "=" in b[0][1]
                                                 and b[0][1].count(".", 0, b[0][1].index("=")) == 1])
def test_bad_input_through_the_config_api(args, names, allowed):
    from beadpress.engine.config import Config, ConfigError

    with pytest.raises(ConfigError) as ei:
        Config().with_overrides([args[1]])
    assert names in str(ei.value) and allowed in str(ei.value)


@pytest.mark.parametrize("args", [["--set", "packing.cells=0"], ["--set", "loading.sigma0=2e7"]])
def test_bad_input_process_exit_status(tmp_path, args):
    p = _bp("run", *args, "--out", str(tmp_path / "out"))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


def test_bad_toml_file(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[packing]\nlattice = 'sc'\ncells = 2\n[loading]\nsigma0 = 'high'\n")
    p = _bp("run", str(cfg), "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "loading.sigma0 = 'high'" in p.stderr
    cfg.write_text("[packing\nlattice = 'sc'")
    p = _bp("run", str(cfg), "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "not valid TOML" in p.stderr and "Traceback" not in p.stderr


def test_out_dir_holding_another_run_is_refused(tmp_path):
    out = tmp_path / "r"
    # N = 1 ends in a limit cycle (docs/validation.md): cap the steps, the test is about the directory
    assert _bp("run", "--set", "packing.cells=1", "--set", "loading.max_steps=20000", "--out",
               str(out)).returncode == 5  # not converged (its own exit status), summary written
    before = (out / "summary.json").read_text()
    p = _bp("run", "--set", "packing.cells=2", "--out", str(out))
    assert p.returncode == 2 and "different run" in p.stderr
    assert (out / "summary.json").read_text() == before


# Bad inputs that are not config keys: (name, setup(tmp) -> argv, text the one-line message must contain).
# Each: exit 2, one line on stderr naming the problem, no traceback, nothing new or changed left behind.


def _file_as_parent(t):
    (t / "afile").write_text("x")
    return ["run", "--set", "packing.cells=1", "--out", str(t / "afile" / "run")]


def _out_is_a_file(t):
    (t / "afile").write_text("x")
    return ["run", "--set", "packing.cells=1", "--out", str(t / "afile")]


def _resume_empty_dir(t):
    (t / "empty").mkdir()
    return ["run", "--resume", str(t / "empty")]


def _resume_with_set(t):
    (t / "r").mkdir()
    (t / "r" / "config.toml").write_text("")
    return ["run", "--resume", str(t / "r"), "--set", "packing.cells=2"]


def _identify_truncated(t):
    lines = ["4", 'Lattice="1 0 0 0 1 0 0 0 1" Properties=species:S:1:pos:R:3 pbc="T T T"', "X 0 0 0",
             "X 0.5 0.5 0"]
    (t / "cut.extxyz").write_text("\n".join(lines) + "\n")
    return ["identify", str(t / "cut.extxyz")]


def _identify_not_particles(t):
    (t / "notes.xyz").write_text("this is a shopping list\nmilk\n")
    return ["identify", str(t / "notes.xyz")]


def _sweep_empty_list(t):
    pytest.importorskip("beadpress.study.sweep")
    (t / "s.toml").write_text('[base.packing]\nlattice = "sc"\n[grid]\n"packing.cells" = []\n')
    return ["sweep", str(t / "s.toml"), "--out", str(t / "sweep_out"), "--workers", "0", "--quiet"]


BAD_OTHER = [
    ("unwritable output directory", _file_as_parent, "not writable"),
    ("output path is a file", _out_is_a_file, "not a directory"),
    ("--resume on a directory that is not a run", _resume_empty_dir, "not a run directory"),
    ("--resume on a missing directory", lambda t: ["run", "--resume", str(t / "nothere")], "not a run directory"),
    ("--resume with --set", _resume_with_set, "--resume DIR takes no CONFIG"),
    ("identify a missing file", lambda t: ["identify", str(t / "missing.extxyz")], "missing.extxyz"),
    ("identify a truncated file", _identify_truncated, "cut.extxyz"),
    ("identify a non-particle file", _identify_not_particles, "notes.xyz"),
    ("sweep with an empty list", _sweep_empty_list, "packing.cells"),
]


def _tree(t):
    return sorted((str(p.relative_to(t)), p.stat().st_mtime_ns if p.is_file() else 0) for p in t.rglob("*"))


@pytest.mark.parametrize("name,setup,text", BAD_OTHER, ids=[b[0] for b in BAD_OTHER])
def test_bad_input_other_exit_2(tmp_path, name, setup, text):
    argv = setup(tmp_path)
    before = _tree(tmp_path)
    p = _bp(*argv, cwd=tmp_path)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert text in lines[0]
    assert _tree(tmp_path) == before  # no misleading files left behind



def _summary_dict(**kw):
    s = dict(lattice="bcc", cells=[12, 12, 12], beads=3456, dsigma=0.0, seed=3, steps=78971, converged=True,
             unstable=False, kicks=1, status="converged", wall_s=61.2, bead_steps_per_s=4.4e6, threads=2,
             phase="defective cI16 (0.83 cI16, 0.10 bcc)", phi=0.712, coordination=7.9, energy_per_bead=1e-3,
             enthalpy_per_bead=5.8, stress=[-1e6, -1e6, -1e6], stress_offdiag=[5.8e5, -1e3, 2.0],
             strain=[-0.02, -0.02, -0.02], unbalanced=9e-4,
             stability=dict(stable=True, lowest=[12.5, 40.0], relative=[3.5e-6, 1.1e-5], scale=3.6e6,
                            negative_modes=0, negative_modes_complete=True, zero_modes=0, wave_vector=[1, 0, 0],
                            strain_fraction=0.1, goal=[-1e6, -1e6, -1e6], dof=10371, method="sparse (...)"),
             phase_fractions={"ci16": 0.83, "bcc": 0.1, "other": 0.05, "fcc": 0.01, "hcp": 0.005, "sh": 0.005})
    s.update(kw)
    return s


def test_human_summary_fits_one_screen_and_names_kicks_shear_and_certificate():
    from beadpress.cli import human_summary

    text = human_summary(_summary_dict(), "runs/bcc_12", sigma0=1e6)
    lines = text.splitlines()
    assert len(lines) <= 20 and max(map(len, lines)) <= 80, text
    assert "{" not in text and "[" not in text.replace("[Pa]", "")  # no Python dict or list repr
    assert "1 kick" in text and "0.58 sigma0" in text
    cert = next(ln for ln in lines if ln.lstrip().startswith("stability"))
    assert "stable, 0 negative modes" in cert and "1.25e+01 N/m" in cert and "+3.5e-06 k" in cert
    bad = human_summary(_summary_dict(converged=False, unstable=True, kicks=0, stability=dict(
        _summary_dict()["stability"], stable=False, negative_modes=2, lowest=[-7.0], relative=[-2e-6])), None)
    assert "UNSTABLE, 2 negative modes, lowest -7.00e+00 N/m = -2.0e-06 k" in bad and "kick" not in bad


def test_a_run_whose_stderr_is_a_file_writes_thermo_log_lines(tmp_path):
    with open(tmp_path / "log.txt", "w") as err:
        p = subprocess.run([sys.executable, "-m", "beadpress.cli", "run", "--set", "packing.cells=2", "--set",
                            "output.identify=false", "--out", str(tmp_path / "r")], stdout=subprocess.PIPE,
                           stderr=err, text=True, timeout=300)
    assert p.returncode == 0
    log = (tmp_path / "log.txt").read_text().splitlines()
    head = next(i for i, ln in enumerate(log) if ln.split()[:2] == ["Step", "Time"])
    assert log[head].split() == ["Step", "Time", "Sxx", "Syy", "Szz", "Phi", "Unbalanced", "Elapsed"]
    rows = [ln.split() for ln in log[head + 1:] if not ln.startswith("#")]
    steps = [int(r[0]) for r in rows]
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert all(len(r) == 8 for r in rows) and steps[0] == 0 and steps[-1] == s["steps"]
    assert steps[1:-1] == list(range(1000, s["steps"], 1000))  # every 10 samples of 100 steps
    assert float(rows[-1][2]) == pytest.approx(s["stress"][0], rel=1e-5)
    assert any("certifying stability" in ln for ln in log if ln.startswith("#"))
