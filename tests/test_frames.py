"""One frame reader: :func:`beadpress.frames.read_frames` gives the same :class:`~beadpress.frames.Frame` for
the same state whichever format holds it, and it is what every reader of the package uses."""

import ast
import pathlib

import numpy as np
import pytest

import beadpress
from beadpress import frames as bfr
from beadpress.engine import io as bio
from beadpress.engine import start as bstart
from beadpress.engine.config import Config
from beadpress.engine.simulate import Simulation, load, run

PKG = pathlib.Path(beadpress.__file__).parent


@pytest.fixture(scope="module")
def state():
    """A perturbed 2x2x2 BCC packing's frame (beads in id order, non-affine velocities of a few steps)."""
    sim = Simulation.from_config(Config().with_overrides(["packing.cells=2", "packing.perturbation=0.01"]))
    sim.advance(50)
    return sim.frame_data()


def _write_all(tmp_path, fr):
    xyz, dump, gsd = tmp_path / "a.extxyz", tmp_path / "a.dump", tmp_path / "a.gsd"
    xyz.write_text(bio.extxyz_frame(fr))
    dump.write_text(bio.lammps_dump_frame(fr))
    bio.gsd_append(gsd, fr, "w")
    return xyz, dump, gsd


def test_extxyz_dump_and_gsd_give_the_same_frame(tmp_path, state):
    xyz, dump, gsd = _write_all(tmp_path, state)
    a, b, c = (bfr.read_frame(p) for p in (xyz, dump, gsd))
    assert (a.fmt, b.fmt, c.fmt) == ("extxyz", "lammps-dump-text", "gsd")
    L = state.lengths
    for f in (a, b):  # text at 17 digits: exact
        np.testing.assert_array_equal(f.box, np.diag(L))
        np.testing.assert_array_equal(f.positions, state.positions)
        np.testing.assert_array_equal(f.velocities, state.velocities)
    # GSD stores float32, and positions centred on the origin: the same corner frame to float32 precision
    np.testing.assert_allclose(c.box, np.diag(L), rtol=1e-7)
    np.testing.assert_allclose(c.positions, state.positions, rtol=0, atol=1e-6 * L.max())
    np.testing.assert_allclose(c.velocities, state.velocities, rtol=1e-6, atol=1e-7 * np.abs(state.velocities).max())
    assert a.step == c.step == state.step and a.time == state.time and c.time == state.time
    np.testing.assert_array_equal(a.strain_rate, state.strain_rate)
    assert a.radius == state.radius and c.radius == pytest.approx(state.radius, rel=1e-7)
    # the engine's start reader and the structure reader see the same cell and beads in each
    for p in (xyz, dump, gsd):
        box, pos = bstart.read(p)
        np.testing.assert_allclose(box, L, rtol=1e-7)
        np.testing.assert_allclose(pos, state.positions, rtol=0, atol=1e-6 * L.max())


def test_the_fast_single_frame_path_equals_the_multi_frame_reader(tmp_path, state):
    one, two = tmp_path / "one.extxyz", tmp_path / "two.extxyz"
    one.write_text(bio.extxyz_frame(state))
    two.write_text(bio.extxyz_frame(state) * 2)  # two frames: read by ASE
    fast, slow = bfr.read_frame(one), bfr.read_frames(two)[1]
    assert bfr._read_extxyz_single_frame(one) is not None and bfr._read_extxyz_single_frame(two) is None
    for k in ("box", "positions", "velocities", "strain_rate"):
        np.testing.assert_array_equal(getattr(fast, k), getattr(slow, k))
    assert (fast.step, fast.time, fast.radius, fast.mass) == (slow.step, slow.time, slow.radius, slow.mass)


def test_frames_are_picked_by_index_and_missing_ones_refused(tmp_path, state):
    p = tmp_path / "t.extxyz"
    later = bio.Frame(box=state.lengths, positions=state.positions, step=7)
    p.write_text(bio.extxyz_frame(state) + bio.extxyz_frame(later))
    assert [f.step for f in bfr.read_frames(p)] == [state.step, 7]
    assert bfr.read_frame(p, 0).step == state.step and bfr.read_frame(p, "-1").step == 7
    with pytest.raises((IndexError, StopIteration)):
        bfr.read_frame(p, 5)
    g = tmp_path / "t.gsd"
    bio.gsd_append(g, state, "w")
    bio.gsd_append(g, later)
    assert [f.step for f in bfr.read_frames(g)] == [state.step, 7]
    with pytest.raises(IndexError):
        bfr.read_frame(g, 2)


def test_a_tilted_cell_keeps_its_matrix(tmp_path):
    m = np.array([[4.0, 0, 0], [1.0, 4.0, 0], [0, 0, 4.0]])
    f = bfr.Frame(box=m, positions=np.array([[0.5, 0.5, 0.5], [2.5, 2.5, 2.5]]))
    assert not f.orthorhombic and f.tilt == 1.0
    assert bfr.Frame(box=[1.0, 2.0, 3.0], positions=np.zeros((1, 3))).orthorhombic


def test_load_gives_the_runs_exact_velocities(tmp_path):
    """The final state's velocities come back bit for bit (the ``velo`` column, not momenta / masses)."""
    res = run(Config().with_overrides(["packing.cells=2", "output.identify=false", "loading.max_steps=400",
                                       "packing.perturbation=0.01"]), out=tmp_path / "r")
    back = load(tmp_path / "r")
    o = np.argsort(res.state.ids, kind="stable")
    np.testing.assert_array_equal(back.state.velocity, res.state.velocity[o])
    np.testing.assert_array_equal(back.state.lengths, res.state.lengths)


def test_the_reader_module_imports_neither_engine_nor_structure():
    tree = ast.parse((PKG / "frames.py").read_text())
    names = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    names += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not [m for m in names if m.startswith(("beadpress.engine", "beadpress.structure", "beadpress.study"))]


def test_no_other_module_parses_particle_files():
    """ASE's and gsd's readers are called only in src/beadpress/frames.py (writers that copy a file through, and
    ``write_classes`` keeping a source's columns, use its bounded ``read_atoms``)."""
    bad = []
    for p in PKG.rglob("*.py"):
        if p.name == "frames.py":
            continue
        text = p.read_text()
        for call in ("ase.io.read(", "ase.io.iread(", "np.loadtxt(", ".read_chunk("):
            if call in text:
                bad.append((p.name, call))
    assert not bad


def _reference_text(fr, fmt):
    """The text writers value by value (the readable reference of the one-call row formatting)."""
    K = len(fr.positions)
    g = lambda v: f"{v:.17g}"
    rows = []
    for k in range(K):
        vals = list(fr.positions[k])
        if fmt == "extxyz":
            if fr.velocities is not None:
                vals += list(fr.velocities[k])
                if fr.mass is not None:
                    vals += list(fr.mass * fr.velocities[k]) + [fr.mass]
            vals += list(fr.forces[k]) if fr.forces is not None else []
            vals += [fr.radius] if fr.radius is not None else []
            rows.append("X " + " ".join(map(g, vals)))
        else:
            vals += list(fr.velocities[k]) if fr.velocities is not None else []
            vals += list(fr.forces[k]) if fr.forces is not None else []
            vals += [fr.radius] if fr.radius is not None else []
            rows.append(f"{k + 1} 1 " + " ".join(map(g, vals)))
    text = bio.extxyz_frame(fr) if fmt == "extxyz" else bio.lammps_dump_frame(fr)
    head = text.split("\n", 2 if fmt == "extxyz" else 9)
    return "\n".join(head[:-1]) + "\n" + "\n".join(rows) + "\n", text


@pytest.mark.parametrize("fmt", ["extxyz", "lammps-dump"])
@pytest.mark.parametrize("parts", ["all", "positions", "no-mass"])
def test_text_frames_write_every_value_as_17_digits(state, fmt, parts):
    """The row formatting writes each value as f"{v:.17g}" would, in place, awkward values included."""
    import dataclasses

    fr = dataclasses.replace(state, positions=state.positions.copy())
    fr.positions[0] = (-0.0, 5e-324, 1.7976931348623157e308)
    if fr.velocities is not None:
        fr.velocities = fr.velocities.copy()
        fr.velocities[1] = (np.nan, np.inf, -np.inf)
    if parts == "positions":
        fr = dataclasses.replace(fr, velocities=None, forces=None, radius=None, mass=None)
    elif parts == "no-mass":
        fr = dataclasses.replace(fr, mass=None, radius=0.1 + 0.2)
    want, got = _reference_text(fr, fmt)
    assert got == want
    empty = dataclasses.replace(fr, positions=np.zeros((0, 3)), velocities=None, forces=None)
    want, got = _reference_text(empty, fmt)
    assert got == want


def _awkward_doubles():
    """Doubles whose 17-digit rounding is easy to get wrong: random magnitudes over the compiled formatter's
    range, the neighbours of powers of ten (the decimal exponent guessed from log10 misses by one; 17 nines
    round up to the next power), exact ties at the 17th digit (o / 2^(k+1)), integers, signed zeros."""
    rng = np.random.default_rng(7)
    e = rng.uniform(-38.5, 16.9, 40000)
    x = [rng.choice([-1.0, 1.0], e.size) * 10.0**e]
    p = 10.0 ** np.arange(-38, 17)
    x += [p, np.nextafter(p, 0), np.nextafter(p, np.inf), -p, p * (1 - 1e-17), 9.9999999999999999e-5 + 0 * p]
    for k in range(1, 12):  # exact ties: m 5^k / 2 with m odd
        o = rng.integers(2**50, 2**53, 200) | 1
        x.append(o / 2.0 ** (k + 1))
    x += [np.arange(1, 5000, dtype=float), np.array([0.0, -0.0, 0.1 + 0.2, 1 / 3, 2.0**-60, 1e16, 9.999e16])]
    return np.concatenate(x)


def test_compiled_rows_equal_python_formatting():
    """The compiled row formatter writes every value exactly as "%.17g" % v; values outside its range make it
    decline (-1), and the rows are then formatted by Python, with the same bytes."""
    from beadpress.engine._kernels import text

    x = _awkward_doubles()
    x = x[: x.size // 7 * 7].reshape(-1, 7)
    want = "".join("X " + " ".join(f"{v:.17g}" for v in row) + "\n" for row in x.tolist())
    assert bio._rows("X ", x) == want
    out = np.empty(x.size * text.MAX_CHARS + 3 * len(x), dtype=np.uint8)
    assert text.rows17(x, x.view(np.uint64), np.frombuffer(b"X ", np.uint8), text.POW5, out) == len(want)
    for odd in (np.nan, np.inf, -np.inf, 5e-324, 1e-300, 1e17, -3e20):
        y = np.array([[1.5, odd, -2.0]])
        assert text.rows17(y, y.view(np.uint64), np.frombuffer(b"", np.uint8), text.POW5, out) == -1
        assert bio._rows("", y) == " ".join(f"{v:.17g}" for v in y[0]) + "\n"
