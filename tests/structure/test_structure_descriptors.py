"""The descriptor building blocks: Steinhardt parameters (checked against freud), neighbours, invariance."""

from __future__ import annotations

import numpy as np
import pytest
from structure_helpers import crystal, rotated_periodic

from beadpress.structure._box import knn
from beadpress.structure._features import features
from beadpress.structure._steinhardt import ql_wl, qlm

# literature values (Steinhardt 1983; Lechner & Dellago 2008), first shell
KNOWN = {("fcc", 12): (0.19094, 0.57452, -0.15932, -0.01316), ("hcp", 12): (0.09722, 0.48476, 0.13410, -0.01244),
         ("bcc", 14): (0.03637, 0.51069, 0.15932, 0.01316), ("sc", 6): (0.76376, 0.35355, 0.15932, 0.01316)}


@pytest.mark.parametrize("name,k", list(KNOWN))
def test_steinhardt_known_values(name, k):
    box, pos, _ = crystal(name, 2)
    d, _, v = knn(box, pos, k)
    u = v / d[..., None]
    w = np.ones(d.shape)
    q4, w4 = ql_wl(qlm(u, w, 4), 4)
    q6, w6 = ql_wl(qlm(u, w, 6), 6)
    np.testing.assert_allclose([q4.mean(), q6.mean(), w4.mean(), w6.mean()], KNOWN[(name, k)], atol=2e-4)


def test_steinhardt_matches_freud_on_a_noisy_crystal():
    freud = pytest.importorskip("freud")
    box, pos, _ = crystal("fcc", 3)
    pos = np.mod(pos + np.random.default_rng(0).normal(0, 0.001, pos.shape), box)
    k = 12
    d, _, v = knn(box, pos, k)
    u = v / d[..., None]
    q6, w6 = ql_wl(qlm(u, np.ones(d.shape), 6), 6)
    fbox = freud.box.Box.from_box(box)
    st = freud.order.Steinhardt(6, wl=True, wl_normalize=True)
    st.compute((fbox, pos - box / 2), neighbors={"num_neighbors": k, "exclude_ii": True})
    st_q = freud.order.Steinhardt(6)
    st_q.compute((fbox, pos - box / 2), neighbors={"num_neighbors": k, "exclude_ii": True})
    np.testing.assert_allclose(q6, st_q.particle_order, atol=1e-6)
    np.testing.assert_allclose(w6, st.particle_order, atol=1e-6)


def test_knn_small_cell_uses_images():
    box, pos, _ = crystal("bcc", 1)  # 2 beads: all 20 neighbours are periodic images
    d, i, _ = knn(box, pos, 20)
    np.testing.assert_allclose(d[:, :8], 0.02)
    np.testing.assert_allclose(d[:, 8:14], 0.02 * 2 / np.sqrt(3))
    assert set(np.unique(i)) <= {0, 1}


def test_descriptors_invariant_to_rotation_and_scale():
    box, pos, _ = crystal("ci16", 1)
    f, fs = features(box, pos)
    m, p = rotated_periodic(box, pos, seed=3)
    g, gs = features(m * 0.97, p * 0.97)
    np.testing.assert_allclose(f, g, atol=1e-9)
    np.testing.assert_allclose(fs, gs, atol=1e-9)


@pytest.mark.parametrize("name,cells", [("hcp", 6), ("ci16", 3), ("bcc", 13)])
def test_compiled_features_match_the_numpy_steps(name, cells):
    """The one-pass compiled kernel (and the cell-list neighbours, on threads from 4096 beads on) gives the
    numbers of the step-by-step numpy path (k-d tree, neighbour_data, features_from, qlm, ql_wl)."""
    from scipy.spatial import cKDTree

    from beadpress.structure._features import bead_features, features_from, neighbour_data

    box, pos, _ = crystal(name, cells)
    pos = np.mod(pos + np.random.default_rng(1).normal(0, 0.03 * 0.02, pos.shape), box)
    dist, idx, vec, d_loc, wts = neighbour_data(box, pos)
    tree = cKDTree(pos, boxsize=box)
    d_ref, i_ref = tree.query(pos, 21)
    np.testing.assert_array_equal(idx, i_ref[:, 1:])
    np.testing.assert_allclose(dist, d_ref[:, 1:], rtol=1e-14)
    ref, qs = features_from(dist, vec, d_loc, wts)
    d2, w2, raw, q4, q6 = bead_features(dist, vec)
    np.testing.assert_allclose(d2, d_loc, rtol=1e-14)
    np.testing.assert_allclose(w2, wts, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(raw[:, : ref.shape[1]], ref, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(q4, qs[4][0], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(q6, qs[6][0], rtol=1e-10, atol=1e-14)


def test_threaded_kernels_work_in_a_forked_child():
    """The thread pool of the kernels is remade in a forked child (which inherits the pool but not its threads)."""
    import multiprocessing

    from beadpress.structure._features import features

    box, pos, _ = crystal("bcc", 13)  # 4394 beads: on threads
    f, _ = features(box, pos)
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(1) as pool:
        g = pool.apply_async(features, (box, pos)).get(timeout=120)[0]
    np.testing.assert_array_equal(f, g)
