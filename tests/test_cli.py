"""`beadpress run` end to end in a subprocess, and bad input: exit 2, one line naming the key, no traceback."""

import json
import subprocess
import sys

import pytest


def _bp(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "beadpress.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def test_run_prints_summary(tmp_path):
    p = _bp("run", "--set", "packing.cells=2", "--out", str(tmp_path / "r"))
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["converged"] and (tmp_path / "r" / "summary.json").exists()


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
]


@pytest.mark.parametrize("args,names,allowed", BAD)
def test_bad_input_exit_2(tmp_path, args, names, allowed):
    out = tmp_path / "out"
    p = _bp("run", *args, "--out", str(out))
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert names in lines[0] and allowed in lines[0]
    assert not out.exists()  # nothing misleading left behind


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
    assert _bp("run", "--set", "packing.cells=1", "--out", str(out)).returncode == 0
    before = (out / "summary.json").read_text()
    p = _bp("run", "--set", "packing.cells=2", "--out", str(out))
    assert p.returncode == 2 and "different run" in p.stderr
    assert (out / "summary.json").read_text() == before
