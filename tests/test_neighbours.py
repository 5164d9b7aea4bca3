"""The pair-list build: the parallel cell-list scan gives the serial list bit for bit (order included), the
list is every pair within range once in its documented order, and the run split and index spread of the
rebuild equal their plain NumPy definitions."""

import numba
import numpy as np
import pytest

from beadpress.engine._kernels import neighbors as _nb
from beadpress.engine._kernels.engine import BLOCK
from beadpress.engine.contact import Hertz
from beadpress.engine.lattice import build
from beadpress.engine.neighbours import RUN_MIN, PairList
from beadpress.engine.simulate import _index_spread

R = Hertz().radius
RL = 2.15 * R  # the default list radius (skin 0.15 R)


def _site_major(x, sites):
    K = len(x)
    ids = np.arange(K)
    return x[np.argsort((ids % sites) * (K // sites) + ids // sites, kind="stable")]


def _lattice(cells=12):
    """BCC cells^3, squeezed 2 %, site by site (as the engine steps a lattice start)."""
    box, x = build("bcc", cells, R)
    return box * 0.98, np.mod(_site_major(x * 0.98, 2) / (box * 0.98), 1.0)


def _disordered(cells=12, seed=0):
    """A collapse-like packing: BCC with 0.4 R of noise, cell sheared out of cubic, beads in random order."""
    box, x = build("bcc", cells, R)
    rng = np.random.default_rng(seed)
    box = box * np.array([0.97, 0.93, 1.01])
    x = x * np.array([0.97, 0.93, 1.01]) + rng.normal(scale=0.4 * R, size=x.shape)
    return box, np.mod(x[rng.permutation(len(x))] / box, 1.0)


def _clustered(cells=12, seed=1):
    """Half the beads packed into one octant (4x the mean density there): ranges of beads overflow their
    scratch room and are scanned twice."""
    box, s = _disordered(cells, seed)
    s = s.copy()
    s[: len(s) // 2] *= 0.5
    return box, s


def _threads():
    return sorted({1, 2, min(3, numba.config.NUMBA_NUM_THREADS)})


def _same(a, b):
    for u, v in zip(a, b):
        assert u.dtype == v.dtype and u.shape == v.shape
        np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize("case", [_lattice, _disordered, _clustered])
def test_parallel_build_is_the_serial_list_bit_for_bit(case):
    box, s = case()
    assert (box / RL >= 3).all()  # the cell-list path
    ref = _nb.build_pairs(s, box, RL)
    assert len(ref[0]) > 3 * len(s)
    was = numba.get_num_threads()
    try:
        for T in _threads():
            numba.set_num_threads(T)
            _same(_nb.build_pairs(s, box, RL, parallel=True), ref)
    finally:
        numba.set_num_threads(was)
    # any number of bead ranges, with the scratch room generous, tight (some ranges scanned twice) or none
    for nchunks in (1, 3, 8, 17):
        for room in (0.0, 0.3, 2.0, 10.0):
            _same(_nb._build(s, box, RL, nchunks, room), ref)


def test_parallel_build_of_a_small_cell_is_the_brute_list():
    box, x = build("sc", (1, 2, 3), R)  # 2 R along x: each bead touches its own images
    s = np.mod((x + np.random.default_rng(2).normal(scale=0.02 * R, size=x.shape)) / box, 1.0)
    assert (box / RL < 3).any()  # all pairs and images
    ref = _nb.build_pairs(s, box, RL)
    assert len(ref[0]) > 0 and (ref[0] == ref[1]).any()  # bead-to-own-image pairs too
    _same(_nb.build_pairs(s, box, RL, parallel=True), ref)


@pytest.mark.parametrize("case", [_lattice, _disordered])
def test_binned_list_is_every_pair_once_in_its_order(case):
    box, s = case(8)  # 1024 beads
    pi, pj, ps = _nb.build_pairs(s, box, RL, parallel=True)
    i, j, n = pi.astype(np.int64), pj.astype(np.int64), ps.astype(np.int64)
    # all pairs by NumPy, minimum image (cell > 2 rlist)
    d = s[None, :, :] - s[:, None, :]
    d -= np.rint(d)
    r = np.linalg.norm(d * box, axis=2)
    wi, wj = np.nonzero(np.triu(r < RL, k=1))
    assert sorted(zip(i.tolist(), j.tolist())) == sorted(zip(wi.tolist(), wj.tolist()))
    np.testing.assert_array_equal(n, -np.rint(s[j] - s[i]).astype(np.int64))  # the nearest image
    np.testing.assert_allclose(np.linalg.norm((s[j] + n - s[i]) * box, axis=1), r[i, j], rtol=1e-12)
    # order: by i, then by the neighbouring bin of j (o0, o1, o2 each -1, 0, 1), then by j
    nb = (box / RL).astype(np.int64)
    bi = np.minimum((s * nb).astype(np.int64), nb - 1)
    o = bi[j] + n * nb - bi[i] + 1
    assert ((o >= 0) & (o <= 2)).all()
    key = (o[:, 0] * 3 + o[:, 1]) * 3 + o[:, 2]
    np.testing.assert_array_equal(np.lexsort((j, key, i)), np.arange(len(i)))


def test_pair_runs_of_an_unsorted_list_are_those_of_the_sorted_list_and_the_rest_is_taken():
    box, s = _lattice(8)
    pi, pj, _ = _nb.build_pairs(s, box, RL)
    K = len(s)
    runs, rest = _nb.pair_runs(pi, pj, K, RUN_MIN, BLOCK)
    assert len(runs) > 0 and len(rest) > 0
    perm = np.random.default_rng(3).permutation(len(pi))
    runs2, rest2 = _nb.pair_runs(pi[perm], pj[perm], K, RUN_MIN, BLOCK)
    np.testing.assert_array_equal(runs2, runs)
    assert sorted(perm[rest2].tolist()) == rest.tolist()  # the same pairs left over
    ps = np.random.default_rng(4).integers(-1, 2, size=(len(pi), 3)).astype(np.int8)
    _same(_nb.take_pairs(pi, pj, ps, rest), (pi[rest], pj[rest], ps[rest]))


@pytest.mark.parametrize("period", [0, 1, 7, 256])
def test_index_spread_is_numpys_mean(period):
    box, s = _disordered(8)
    pl = PairList.build(s, box, RL)
    d = np.abs(pl.i.astype(np.int64) - pl.j.astype(np.int64))
    if period > 0:
        d = np.minimum(d % period, period - d % period)
    assert _index_spread(pl, period) == float(d.mean())  # the same float, not only close
    assert _index_spread(PairList.build(s[:0], box, RL), period) == 0.0
