import numpy as np
import pytest

from beadpress.engine.config import Config
from beadpress.engine.lattice import LATTICES, build, unit_cell


def _distances(box, x):
    d = x[None, :, :] - x[:, None, :]
    d -= np.round(d / box) * box
    r = np.linalg.norm(d, axis=-1)
    return r[~np.eye(len(x), dtype=bool)].reshape(len(x), -1)


@pytest.mark.parametrize("lattice,per_cell,z", [("sc", 1, 6), ("bcc", 2, 8), ("fcc", 4, 12), ("hcp", 4, 12),
                                                ("sh", 2, 8), ("ci16", 16, 3)])
def test_beads_just_touch(lattice, per_cell, z):
    R = 0.01
    box, x = build(lattice, 3, R)
    assert len(x) == per_cell * 27
    r = _distances(box, x)
    assert r.min() == pytest.approx(2 * R, rel=1e-12)
    contacts = (r < 2 * R * (1 + 1e-9)).sum(axis=1)
    assert (contacts == z).all()


def test_ci16_shells_3_2_6():
    box, x = build("ci16", 2, 0.01, x=0.05)
    r = np.sort(_distances(box, x), axis=1)
    d0 = r[:, 0:1]
    np.testing.assert_allclose(r[:, :3], np.repeat(d0, 3, 1), rtol=1e-9)
    assert (r[:, 3] > d0[:, 0] * 1.01).all()
    np.testing.assert_allclose(r[:, 3:5], np.repeat(r[:, 3:4], 2, 1), rtol=1e-9)
    np.testing.assert_allclose(r[:, 5:11], np.repeat(r[:, 5:6], 6, 1), rtol=1e-9)
    assert (r[:, 11] > r[:, 10] * 1.01).all()


def test_ci16_x0_is_bcc_supercell():
    e16, f16 = unit_cell("ci16", 0.01, x=0.0)
    e2, _ = unit_cell("bcc", 0.01)
    np.testing.assert_allclose(e16, 2 * e2, rtol=1e-12)
    box, x = build("ci16", 1, 0.01, x=0.0)
    assert (np.sum(_distances(box, x) < 0.02 * (1 + 1e-9), axis=1) == 8).all()


def test_perturbation_is_seeded_and_bounded():
    a = build("bcc", 3, 0.01, perturbation=1e-3, seed=5)[1]
    b = build("bcc", 3, 0.01, perturbation=1e-3, seed=5)[1]
    c = build("bcc", 3, 0.01, perturbation=1e-3, seed=6)[1]
    box, ideal = build("bcc", 3, 0.01)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    d = a - ideal
    d -= np.round(d / box) * box
    assert np.abs(d).max() <= 1e-5 * (1 + 1e-9) and np.abs(d).max() > 0


def test_anisotropic_cells_and_errors():
    box, x = build("sc", (2, 3, 4), 0.01)
    assert len(x) == 24 and np.allclose(box, [0.04, 0.06, 0.08])
    with pytest.raises(ValueError, match="unknown lattice"):
        build("diamond", 2)
    with pytest.raises(ValueError, match="cells"):
        build("sc", 0)
    for name in LATTICES:  # every listed lattice builds touching beads and the config accepts it
        box, x = build(name, 1, 0.01)
        assert Config.from_dict({"packing": {"lattice": name}}).packing.lattice == name
        d = x[None, :, :] - x[:, None, :]
        d -= np.rint(d / box) * box
        r = np.linalg.norm(d, axis=2)[~np.eye(len(x), dtype=bool)] if len(x) > 1 else np.array([box.min()])
        assert r.min() == pytest.approx(0.02, rel=1e-9) or box.min() == pytest.approx(0.02, rel=1e-9)


@pytest.mark.parametrize("lattice", LATTICES)
def test_beads_per_cell_counts_what_build_makes(lattice):
    """One owner of beads per cell: the size limits and the sweep grid count the beads a build makes."""
    from beadpress.engine.lattice import beads_per_cell
    from beadpress.engine.limits import beads
    from beadpress.study.sweep import Point

    cells = (2, 3, 1)
    built = len(build(lattice, cells, 0.01)[1])
    assert beads_per_cell(lattice) * 6 == built
    cfg = Config.from_dict({"packing": {"lattice": lattice, "cells": list(cells)}})
    assert beads(cfg) == built
    assert Point({}, "p", {"packing": {"lattice": lattice, "cells": list(cells)}}).beads == built
