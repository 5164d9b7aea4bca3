"""``beadpress identify`` (beadpress.structure.cli.main): formats, output, errors."""

from __future__ import annotations

import json
import os

import ase
import ase.io
import gsd.hoomd
import numpy as np
import pytest
from structure_helpers import crystal

from beadpress.structure.cli import main


def _write_extxyz(path, box, pos, lattice=True):
    atoms = ase.Atoms(numbers=np.zeros(len(pos), int), positions=pos, cell=np.diag(box) if lattice else None,
                      pbc=lattice)
    ase.io.write(path, atoms, format="extxyz" if lattice else "xyz")


def _write_dump(path, box, pos, frames=1):
    with open(path, "w") as f:
        for t in range(frames):
            f.write(f"ITEM: TIMESTEP\n{t}\nITEM: NUMBER OF ATOMS\n{len(pos)}\nITEM: BOX BOUNDS pp pp pp\n")
            f.writelines(f"0 {L}\n" for L in box)
            f.write("ITEM: ATOMS id type x y z\n")
            f.writelines(f"{i + 1} 1 {q[0]:.12g} {q[1]:.12g} {q[2]:.12g}\n" for i, q in enumerate(pos))


def _write_gsd(path, box, pos):
    fr = gsd.hoomd.Frame()
    fr.particles.N = len(pos)
    fr.particles.position = (pos - box / 2).astype(np.float32)
    fr.configuration.box = [*box, 0, 0, 0]
    with gsd.hoomd.open(str(path), "w") as t:
        t.append(fr)


@pytest.fixture()
def files(tmp_path):
    out = {}
    b, p, _ = crystal("ci16", 2)
    out["ci16"] = tmp_path / "ci16.extxyz"
    _write_extxyz(out["ci16"], b, p)
    b, p, _ = crystal("bcc", 3)
    out["bcc"] = tmp_path / "bcc.dump"
    _write_dump(out["bcc"], b, p, frames=2)
    b, p, _ = crystal("fcc", 3)
    out["fcc"] = tmp_path / "fcc.gsd"
    _write_gsd(out["fcc"], b, p)
    return out


def test_human_output_one_line_per_file(files, capsys):
    rc = main([str(files["ci16"]), str(files["bcc"]), str(files["fcc"])])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0
    assert out[0] == f"{files['ci16']}: defect-free cI16 (100.0 % cI16, 1 grain, space group 220)"
    assert out[1].startswith(f"{files['bcc']}: defect-free bcc (100.0 % bcc, 1 grain")
    assert out[2].startswith(f"{files['fcc']}: defect-free fcc (100.0 % fcc, 1 grain")
    assert len(out) == 3


def test_gsd_detected_by_content(files, tmp_path, capsys):
    f = tmp_path / "frame_without_extension"
    f.write_bytes(files["fcc"].read_bytes())
    assert main([str(f)]) == 0
    assert "defect-free fcc" in capsys.readouterr().out


def test_json_output(files, capsys):
    rc = main([str(files["ci16"]), "--json"])
    d = json.loads(capsys.readouterr().out)
    v = d[str(files["ci16"])]
    assert rc == 0
    assert v["phase"] == "defect-free cI16"
    assert v["fractions"]["ci16"] == 1.0
    assert v["grains"]["ci16"] == [128]
    assert v["space_group"] == 220
    assert v["ci16_signal"] > 0.1


def test_write_classes_column(files, tmp_path, capsys):
    out = tmp_path / "classes.extxyz"
    assert main([str(files["bcc"]), "--write", str(out)]) == 0
    atoms = ase.io.read(out, format="extxyz")
    assert len(atoms) == 54
    assert set(atoms.arrays["structure"]) == {"bcc"}
    assert set(atoms.arrays["structure_id"]) == {1}
    # the written file is itself a valid input
    assert main([str(out)]) == 0
    assert "defect-free bcc" in capsys.readouterr().out


def _expect_error(capsys, argv, *words):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    assert rc == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert "Traceback" not in cap.err
    for w in words:
        assert w in lines[0]
    return cap


def test_missing_file(tmp_path, capsys):
    _expect_error(capsys, [tmp_path / "nope.xyz"], "nope.xyz", "no such file")


def test_xyz_without_lattice(tmp_path, capsys):
    b, p, _ = crystal("fcc", 2)
    f = tmp_path / "plain.xyz"
    _write_extxyz(f, b, p, lattice=False)
    _expect_error(capsys, [f], "plain.xyz", "Lattice")


def test_truncated_files(tmp_path, files, capsys):
    text = files["ci16"].read_text().splitlines()
    t1 = tmp_path / "t.extxyz"
    t1.write_text("\n".join(text[:60]) + "\n")
    _expect_error(capsys, [t1], "t.extxyz", "truncated")
    text = files["bcc"].read_text().splitlines()
    t2 = tmp_path / "t.dump"
    t2.write_text("\n".join(text[: len(text) - 5]) + "\n")
    _expect_error(capsys, [t2], "t.dump", "truncated")
    data = files["fcc"].read_bytes()
    t3 = tmp_path / "t.gsd"
    t3.write_bytes(data[: len(data) // 2])
    _expect_error(capsys, [t3], "t.gsd", "GSD")


def test_not_a_particle_file(tmp_path, capsys):
    f = tmp_path / "notes.txt"
    f.write_text("hello\nthis is not a particle file\n")
    _expect_error(capsys, [f], "notes.txt", "not a particle file")
    e = tmp_path / "empty.xyz"
    e.write_text("")
    _expect_error(capsys, [e], "empty.xyz", "empty")
    bin_ = tmp_path / "blob.bin"
    bin_.write_bytes(bytes(range(256)) * 4)
    _expect_error(capsys, [bin_], "blob.bin", "not a particle file")


def test_bad_input_writes_no_output_file(tmp_path, capsys):
    out = tmp_path / "classes.extxyz"
    _expect_error(capsys, [tmp_path / "missing.gsd", "--write", out], "missing.gsd")
    assert not out.exists()
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".tmp-")]


def test_one_bad_file_among_good_ones(files, tmp_path, capsys):
    rc = main([str(files["ci16"]), str(tmp_path / "missing.xyz")])
    cap = capsys.readouterr()
    assert rc == 2
    assert cap.out.count("\n") == 1 and "defect-free cI16" in cap.out
    assert "missing.xyz" in cap.err


def test_write_needs_one_file(files, tmp_path, capsys):
    _expect_error(capsys, [files["ci16"], files["bcc"], "--write", tmp_path / "o.extxyz"], "--write")


def test_usage_error_returns_2(capsys):
    assert main([]) == 2


def test_triclinic_extxyz_and_tilted_gsd(tmp_path, capsys):
    from structure_helpers import rotated_periodic

    b, p, _ = crystal("hcp", 2)
    m, q = rotated_periodic(b, p, seed=9)
    f = tmp_path / "tri.extxyz"
    ase.io.write(f, ase.Atoms(numbers=np.zeros(len(q), int), positions=q, cell=m, pbc=True), format="extxyz")
    assert main([str(f)]) == 0
    assert "defect-free hcp" in capsys.readouterr().out
    # SC 4x4x4 in a cell tilted by exactly one lattice spacing (xy = 1/4): still a perfect SC crystal,
    # but only if the GSD tilt factors are converted correctly
    b, p, _ = crystal("sc", 4)
    L = b[0]
    fr = gsd.hoomd.Frame()
    fr.particles.N = len(p)
    fr.particles.position = (p - L / 2).astype(np.float32)
    fr.configuration.box = [L, L, L, 0.25, 0.0, 0.0]
    g = tmp_path / "tilt.gsd"
    with gsd.hoomd.open(str(g), "w") as t:
        t.append(fr)
    assert main([str(g)]) == 0
    assert "defect-free sc" in capsys.readouterr().out
    fr.configuration.box = [L, L, L, 0.125, 0.0, 0.0]  # half a spacing: an SC with a planar fault
    with gsd.hoomd.open(str(g), "w") as t:
        t.append(fr)
    assert main([str(g)]) == 0
    assert "defect-free" not in capsys.readouterr().out


@pytest.mark.parametrize("name", ["bcc4_sigma1e6_final.extxyz", "sc4_sigma1e7_final.extxyz"])
def test_fast_extxyz_reader_equals_ase(name):
    """The single-frame extended-XYZ fast path gives ASE's cell, positions, velocities, radius and step."""
    from beadpress.frames import _read_extxyz_single_frame

    path = os.path.join(os.path.dirname(__file__), "data", name)
    fast = _read_extxyz_single_frame(path)
    assert fast is not None
    atoms = ase.io.read(path, format="extxyz")
    np.testing.assert_array_equal(fast.box, atoms.cell.array)
    np.testing.assert_array_equal(fast.positions, atoms.positions)
    assert fast.radius == float(atoms.arrays["radius"][0])
    if "velo" in atoms.arrays:
        np.testing.assert_array_equal(fast.velocities, atoms.arrays["velo"])
    assert fast.step == atoms.info.get("step")


def test_multi_frame_extxyz_uses_the_last_frame(tmp_path):
    b, p, _ = crystal("bcc", 2)
    path = tmp_path / "two.extxyz"
    a1 = ase.Atoms(numbers=np.zeros(len(p), int), positions=p, cell=np.diag(b), pbc=True)
    a2 = a1.copy()
    a2.positions = p * 0.99
    ase.io.write(path, [a1, a2], format="extxyz")
    from beadpress.structure.io import read_structure

    _, pos = read_structure(str(path))
    np.testing.assert_allclose(pos, p * 0.99, atol=1e-7)  # written with 8 decimals


def test_write_keeps_every_input_column(tmp_path, capsys):
    """--write adds the class columns to the input's own (velocities, forces, radius, ... are kept)."""
    import ase.io

    src = os.path.join(os.path.dirname(__file__), "data", "bcc2_sigma1e6_final.extxyz")
    out = tmp_path / "classes.extxyz"
    assert main([src, "--write", str(out)]) == 0
    a, b = ase.io.read(src), ase.io.read(out)
    kept = set(a.arrays) | ({"forces"} if a.calc is not None and "forces" in a.calc.results else set())
    got = set(b.arrays) | ({"forces"} if b.calc is not None and "forces" in b.calc.results else set())
    assert kept <= got and {"structure", "structure_id", "grain"} <= got
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k])
    assert set(b.arrays["structure"]) == {"ci16"}
