"""The certificate of a state near its ideal SC / BCC lattice (beadpress.engine.bloch): the Bloch spectrum against
the dense eigensolver of the whole Hessian, Weyl's bound against a perturbed lattice's true spectrum, the
negative modes (orthonormal, of negative curvature, spanning the negative subspace), their FFT combination
against the plain sum, and the run's kick and branch file with such a certificate."""

import numpy as np
import pytest

from beadpress.engine import bloch
from beadpress.engine import lattice as blat
from beadpress.engine.contact import Hertz
from beadpress.engine.stability import _pair_blocks, certify, hessian
from beadpress.study.phases import reference

M = Hertz()
P = np.array([-1e6, -1e6, -1e6])


def _ideal(lattice, cells, stretch=(1.0, 1.0, 1.0)):
    ref = reference(lattice, 1e6)
    box, pos = blat.build(lattice, cells, M.radius)
    sc = np.array(ref.scale) * np.array(stretch)
    return box * sc, pos * sc


def _dense(box, pos, goal):
    """The whole spectrum of H without the translations (ascending), and H (dense)."""
    H, _ = hessian(box, pos, M.radius, M.k, goal)
    H = H.toarray()
    K = len(pos)
    T = np.zeros((len(H), 3))
    for c in range(3):
        T[c:3 * K:3, c] = 1 / np.sqrt(K)
    w = np.linalg.eigvalsh(H + 1e3 * np.abs(H).max() * (T @ T.T))
    return w[:-3], H


CASES = [("sc", 4, (1, 1, 1), P), ("sc", 5, (1.0, 0.999, 1.001), np.array([-1.02e6, -1e6, -0.98e6])),
         ("bcc", 3, (1, 1, 1), P), ("bcc", 4, (0.9995, 1.0, 1.0005), np.array([-0.99e6, -1e6, -1.01e6]))]


@pytest.mark.parametrize("lattice, cells, stretch, goal", CASES)
def test_bloch_spectrum_is_the_whole_dense_spectrum_of_the_ideal_lattice(lattice, cells, stretch, goal):
    box, pos = _ideal(lattice, cells, stretch)
    pos = np.roll(pos, 5, axis=0) + 0.3 * M.radius  # bead 0 anywhere, the lattice translated
    sp = bloch.spectrum(box, pos, M.radius, M.k, goal, floor=1e-7, blocks=_pair_blocks)
    dense, _ = _dense(box, pos, goal)
    assert sp is not None and sp.lattice.name == lattice and sp.lattice.cells == cells
    assert sp.bound < 1e-10 * sp.scale
    assert len(sp.values) == len(dense)
    np.testing.assert_allclose(sp.values, dense, rtol=0, atol=1e-9 * sp.scale)
    assert (dense < -1e-7 * sp.scale).sum() == sp.modes.count  # every negative mode, none more


@pytest.mark.parametrize("lattice, cells", [("sc", 4), ("bcc", 3)])
def test_weyl_bound_holds_for_a_perturbed_lattice_and_its_modes_curve_down(lattice, cells):
    box, pos = _ideal(lattice, cells)
    pos = pos + np.random.default_rng(7).normal(0, 2e-6 * M.radius, pos.shape)
    sp = bloch.spectrum(box, pos, M.radius, M.k, P, floor=1e-7, blocks=_pair_blocks)
    dense, H = _dense(box, pos, P)
    gap = np.abs(dense - sp.values).max()
    assert 0 < gap <= sp.bound < 1e-2 * sp.scale  # seen: gap 3e-5, bound 2.3e-4 and 2.6e-4 x scale (7-9x)
    c = certify(box, pos, M.radius, M.k, P, dense_max=0)
    assert c.method.startswith("Bloch") and not c.stable and c.negative_modes == sp.modes.count
    K = len(pos)
    ell = box * np.sqrt(K / 12.0)
    V = np.stack([np.concatenate([b.ravel(), s * ell]) for b, s in
                  (c.combine(e) for e in np.eye(c.mode_count))], 1)
    np.testing.assert_allclose(V.T @ V, np.eye(c.mode_count), atol=1e-12)
    curv = np.linalg.eigvalsh(V.T @ H @ V)
    assert curv.max() < -c.floor * c.scale  # every combination is a direction of negative curvature of H
    d = certify(box, pos, M.radius, M.k, P, dense_max=10**6)
    assert d.negative_modes >= c.negative_modes and not d.stable


def test_modes_span_the_negative_subspace_and_the_fft_is_the_plain_sum():
    box, pos = _ideal("bcc", 4)
    c = certify(box, pos, M.radius, M.k, P, dense_max=0)
    d = certify(box, pos, M.radius, M.k, P, dense_max=10**6)
    assert c.method.startswith("Bloch") and c.negative_modes == d.negative_modes == c.mode_count
    assert c.negative_modes_complete and len(c.bloch.strain) == 2  # the Bain strains are among them
    K = len(pos)
    ell = box * np.sqrt(K / 12.0)
    V = np.stack([np.concatenate([b.ravel(), s * ell]) for b, s in (c.combine(e) for e in np.eye(c.mode_count))], 1)
    Vd = np.hstack([d.modes.reshape(len(d.modes), -1), d.modes_strain * ell]).T
    assert np.linalg.svd(Vd.T @ V, compute_uv=False).min() > 1 - 1e-9
    np.testing.assert_allclose(c.relative, d.relative[:len(c.relative)], atol=1e-10)
    g = np.random.default_rng(3).standard_normal(c.mode_count)
    fast, slow = c.bloch.combine(g), c.bloch.combine_reference(g)
    np.testing.assert_allclose(fast[0], slow[0], rtol=0, atol=1e-12 * np.abs(slow[0]).max())
    np.testing.assert_array_equal(fast[1], slow[1])


def test_states_that_are_not_the_ideal_lattice_go_to_the_iterative_solver():
    box, pos = _ideal("sc", 5)
    assert bloch.ideal_lattice(box, pos[1:], M.radius) is None  # a vacancy
    moved = pos.copy()
    moved[3] += 0.1 * M.radius
    assert bloch.ideal_lattice(box, moved, M.radius) is None  # a bead off its site
    fcc_box, fcc = blat.build("fcc", 3, M.radius)
    assert bloch.ideal_lattice(fcc_box, fcc, M.radius) is None  # 108 beads: neither SC nor BCC
    loose = pos + np.random.default_rng(1).normal(0, 1e-3 * M.radius, pos.shape)
    c = certify(box, loose, M.radius, M.k, P, dense_max=0)  # the bound cannot decide: LOBPCG does
    assert c.method.startswith("sparse") and c.bloch is None


def test_stable_lattice_is_certified_by_its_spectrum():
    # BCC 1^3 at a fixed cell: its only wave besides the translations is the H point's, 2 pi / a (1, 0, 0), where
    # every contact is stretched in phase (1 - cos = 2): stable, unlike the N point's of BCC 2^3
    box, pos = _ideal("bcc", 1)
    c = certify(box, pos, M.radius, M.k, P, dense_max=0, cell=False)
    d = certify(box, pos, M.radius, M.k, P, dense_max=10**6, cell=False)
    assert c.method.startswith("Bloch") and c.stable and d.stable and c.bloch is None
    np.testing.assert_allclose(c.relative, d.relative[:len(c.relative)], atol=1e-10)


def test_branch_file_keeps_the_bloch_modes(tmp_path):
    from beadpress.engine import checkpoint

    box, pos = _ideal("sc", 4)
    c = certify(box, pos, M.radius, M.k, P, dense_max=0)
    checkpoint.save_certificate(tmp_path / "c.npz", c, "key")
    back = checkpoint.load_certificate(tmp_path / "c.npz", "key")
    assert back.to_dict() == c.to_dict() and back.mode_count == c.mode_count
    g = np.random.default_rng(0).standard_normal(c.mode_count)
    for a, b in zip(back.combine(g), c.combine(g)):
        np.testing.assert_array_equal(a, b)


def test_a_run_kicks_an_ideal_sc_lattice_with_the_bloch_modes_and_resumes_the_same(tmp_path):
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import run

    base = ["packing.lattice='sc'", "packing.cells=6", "packing.perturbation=0.0", "output.identify=false"]
    stop = run(Config().with_overrides(base + ["loading.on_unstable='stop'"]), write=False).summary
    st = stop["stability"]
    assert st["method"].startswith("Bloch") and not st["stable"]
    assert st["negative_modes"] >= 3 * (6**2 - 1)  # the transverse waves with a zero component at least
    s = run(Config().with_overrides(base + ["loading.max_kicks=1"]), write=False).summary
    assert s["kicks"] == 1 and s["steps"] > stop["steps"]


def test_a_branch_from_a_bloch_certified_stop_is_the_run_from_step_zero(tmp_path):
    """SC 6^3 (above DENSE_MAX: the stop's certificate is Bloch's) under YADE's splitting residues: a seed
    continued from the trunk's first stop, taking the trunk's stored Bloch certificate, ends as the run of that
    seed from step 0, bit for bit."""
    import dataclasses

    from beadpress.engine import simulate as S
    from beadpress.engine.config import Config

    base = Config.from_dict({"packing": {"lattice": "sc", "cells": 6, "perturbation": 0.0, "noise_model": "splitting",
                                         "noise": 1.0}, "loading": {"max_strain_rate": 1.0, "kick": 0.0},
                             "output": {"identify": False}})

    def cfg(seed):
        return dataclasses.replace(base, packing=dataclasses.replace(base.packing, seed=seed))

    trunk = S.run(cfg(0), out=tmp_path / "s0", branch_point=True)
    assert trunk.summary["kicks"] >= 1 and (tmp_path / "s0" / "branch-certificate.npz").exists()
    with np.load(tmp_path / "s0" / "branch-certificate.npz") as z:
        assert "bloch_n" in z.files and "modes" not in z.files  # the stop's certificate was Bloch's
    alone = S.run(cfg(1), out=tmp_path / "s1")
    branched = S.branch(tmp_path / "s0", cfg(1), tmp_path / "b1")
    for f in ("scaled", "velocity", "lengths", "controller", "ids"):
        assert getattr(alone.state, f).tobytes() == getattr(branched.state, f).tobytes(), f
    assert alone.summary["kicks"] == branched.summary["kicks"] >= 1
    assert trunk.state.scaled.tobytes() != alone.state.scaled.tobytes()  # another kick
