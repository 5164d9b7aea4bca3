"""Start structures (beadpress.engine.start): `beadpress run --from FILE [--frame K]`, run(config, start=...),
strains measured from the starting cell, staged loading."""

import json

import numpy as np
import pytest

from beadpress.cli import main
from beadpress.engine import lattice as blat
from beadpress.engine import start as bstart
from beadpress.engine.config import Config, ConfigError
from beadpress.engine.simulate import resume, run

FAST = ["packing.cells=2", "output.identify=false"]


@pytest.fixture(scope="module")
def first_stage(tmp_path_factory):
    """BCC 2^3 compressed hydrostatically (it collapses to cI16): a finished run directory."""
    d = tmp_path_factory.mktemp("stage1") / "run"
    r = run(Config().with_overrides(FAST), out=d)
    assert r.converged
    return d, r


def test_from_final_frame_with_deviatoric_load_runs_and_converges(first_stage, tmp_path, capsys):
    d, r1 = first_stage
    out = tmp_path / "stage2"
    rc = main(["run", "--from", str(d / "final.extxyz"), "--set", "loading.dsigma=0.15", "--set",
               "output.identify=false", "--out", str(out), "--quiet", "--json"])
    s = json.loads(capsys.readouterr().out)
    assert rc == 0 and s["converged"] and s["stability"]["stable"]
    assert s["start"]["source"] == str((d / "final.extxyz").resolve()) and s["beads"] == 16
    np.testing.assert_allclose(s["stress"], [-0.85e6, -1e6, -1e6], rtol=2e-3)
    # strains are measured from the starting cell (the first stage's final one), not from the lattice
    assert abs(s["strain"][1] - s["strain"][2]) < 1e-3 and s["strain"][0] > 0
    cfg = Config.from_toml(out / "config.toml")
    assert cfg.packing.start == str((out / bstart.START_FILE).resolve())
    # the same command again finds the run finished (not "a different run"), and redoes nothing
    before = (out / "summary.json").read_bytes()
    rc = main(["run", "--from", str(d / "final.extxyz"), "--set", "loading.dsigma=0.15", "--set",
               "output.identify=false", "--out", str(out), "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0 and "already complete" in cap.err and (out / "summary.json").read_bytes() == before
    assert cap.out.startswith(f"start structure {(d / 'final.extxyz').resolve()} (16 beads)")


def test_start_is_read_exactly_and_the_api_takes_atoms(first_stage):
    import ase.io

    d, r1 = first_stage
    box, pos = bstart.read(d)  # a run directory means its final.extxyz
    np.testing.assert_array_equal(box, r1.state.lengths)
    atoms = ase.io.read(str(d / "final.extxyz"))
    # the same load: the start is already converged (and certified stable) at the first step
    r = run(Config().with_overrides(FAST), write=False, start=atoms)
    assert r.state.step == 1 and r.converged and r.summary["start"]["source"] == "Atoms"
    np.testing.assert_array_equal(r.state.reference, box)


def test_a_run_from_a_start_resumes(first_stage, tmp_path):
    d, _ = first_stage
    cfg = Config().with_overrides(FAST + ["loading.max_steps=3000", "output.checkpoint_every=1000"])
    ref = run(cfg, write=False, start=d)
    out = tmp_path / "r"
    run(cfg.with_overrides(["loading.max_steps=2000"]), out=out, start=d)
    (out / "summary.json").unlink()  # pretend it stopped at its last checkpoint
    import dataclasses

    from beadpress import files
    c2 = Config.from_toml(out / "config.toml")
    files.write_toml(out / "config.toml", dataclasses.replace(
        c2, loading=dataclasses.replace(c2.loading, max_steps=3000)).to_dict())
    (out / "checkpoint.npz").unlink(missing_ok=True)
    res = resume(out)  # no checkpoint: restarts from the saved start structure
    assert np.array_equal(res.state.scaled, ref.state.scaled)


def test_bad_start_structures_are_refused(tmp_path, capsys):
    with pytest.raises(ConfigError, match="does not exist"):
        bstart.read(tmp_path / "nope.extxyz")
    with pytest.raises(ConfigError, match="without final.extxyz"):
        bstart.read(tmp_path)
    from ase import Atoms

    tilted = Atoms("X2", positions=[[0, 0, 0], [0.01, 0.01, 0.01]], cell=[[0.1, 0, 0], [0.02, 0.1, 0], [0, 0, 0.1]],
                   pbc=True)
    with pytest.raises(ConfigError, match="not orthorhombic"):
        bstart.read(tilted)
    rc = main(["run", "--from", str(tmp_path / "nope.xyz"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err


def test_lammps_dump_and_gsd_starts(tmp_path):
    box, pos = blat.build("fcc", 2, 0.01)
    dump = tmp_path / "a.dump"
    lines = ["ITEM: TIMESTEP", "0", "ITEM: NUMBER OF ATOMS", str(len(pos)), "ITEM: BOX BOUNDS pp pp pp"]
    lines += [f"0 {float(L)!r}" for L in box] + ["ITEM: ATOMS id type x y z"]
    lines += [f"{i + 1} 1 {float(x)!r} {float(y)!r} {float(z)!r}" for i, (x, y, z) in enumerate(pos)]
    dump.write_text("\n".join(lines) + "\n")
    b, p = bstart.read(dump)
    np.testing.assert_allclose(b, box, rtol=1e-15)
    np.testing.assert_allclose(np.sort(p, 0), np.sort(pos, 0), atol=1e-15)
    gsd = pytest.importorskip("gsd.hoomd")
    f = gsd.Frame()
    f.particles.N = len(pos)
    f.particles.position = (pos - box / 2).astype(np.float32)
    f.configuration.box = [*box, 0, 0, 0]
    with gsd.open(str(tmp_path / "a.gsd"), "w") as t:
        t.append(f)
    b, p = bstart.read(tmp_path / "a.gsd")
    np.testing.assert_allclose(p, pos, atol=1e-7)


def test_stability_command_certifies_a_file(first_stage, capsys):
    d, _ = first_stage
    rc = main(["stability", str(d), "--json"])
    c = json.loads(capsys.readouterr().out)
    assert rc == 0 and c["stable"] and c["negative_modes"] == 0


@pytest.mark.parametrize("scale,what", [(1e10, "no two beads touch"), (1e-10 / 0.01, "overlap")])
def test_a_start_in_other_units_is_refused_at_once_naming_metres(tmp_path, scale, what):
    """ASE's Angstrom read as metres (beads hundreds of radii apart), or a structure shrunk to 1e-10 of its
    size: refused before a run directory exists, with a message about units."""
    ase = pytest.importorskip("ase")
    box, pos = blat.build("bcc", 2, 0.005)
    atoms = ase.Atoms("X" * len(pos), positions=pos * scale, cell=np.diag(box * scale), pbc=True)
    with pytest.raises(ConfigError) as ei:
        run(Config().with_overrides(FAST), out=tmp_path / "r", start=atoms)
    msg = str(ei.value)
    assert what in msg and "metres" in msg and "material.radius" in msg and "1e-10" in msg
    assert not (tmp_path / "r").exists()


def test_a_start_at_contact_passes_the_units_check():
    box, pos = blat.build("bcc", 2, 0.005, perturbation=0.01, seed=1)
    assert 1.9 * 0.005 < bstart.check_scale(box, pos, 0.005) <= 2.0 * 0.005


def test_running_a_finished_config_again_returns_its_result(first_stage, capsys):
    d, r1 = first_stage
    r2 = run(Config().with_overrides(FAST), out=d)
    assert r2.reused and not r1.reused and r2.summary == json.loads((d / "summary.json").read_text())
    assert r2.state.positions.shape == r1.state.positions.shape and "already complete" in capsys.readouterr().err
