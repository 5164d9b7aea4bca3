"""The compiled force pass equals the NumPy reference (tests/reference.py) on random packings."""

import functools
import itertools

import numpy as np
import pytest
from reference import forces_energy_virial

from beadpress.engine._kernels import engine as _k
from beadpress.engine._kernels import neighbors as _nb
from beadpress.engine.contact import Hertz
from beadpress.engine.lattice import build
from beadpress.engine.neighbours import PairList
from beadpress.engine.observables import evaluate

M = Hertz()
R = M.radius


def _random_packing(lattice, cells, squeeze, noise, seed):
    box, x = build(lattice, cells, R)
    box = box * (1 - squeeze)
    x = x * (1 - squeeze)
    rng = np.random.default_rng(seed)
    x = x + rng.normal(scale=noise * R, size=x.shape)
    return box, x


CASES = [
    ("sc", 1, 0.03, 0.02),   # a bead touching its own images
    ("sc", 2, 0.02, 0.03),   # SC N=2: the same neighbour through two images
    ("bcc", 1, 0.02, 0.02),
    ("bcc", 2, 0.02, 0.03),
    ("fcc", 2, 0.01, 0.02),
    ("hcp", 2, 0.01, 0.02),
    ("sh", (2, 1, 3), 0.02, 0.02),
    ("bcc", 4, 0.02, 0.05),  # binned (cell-list) path
    ("sc", 5, 0.03, 0.05),
]


@pytest.mark.parametrize("lattice,cells,squeeze,noise", CASES)
def test_kernel_matches_reference(lattice, cells, squeeze, noise):
    box, x = _random_packing(lattice, cells, squeeze, noise, seed=hash((lattice, str(cells))) % 1000)
    f_ref, e_ref, w_ref, n_ref = forces_energy_virial(box, x, R, M.k)
    assert n_ref > 0
    fp = evaluate(box, x / box, R, M.k, M.kso)
    assert fp.contacts == n_ref
    scale = np.abs(f_ref).max()
    np.testing.assert_allclose(fp.forces, f_ref, atol=1e-10 * scale)
    assert fp.energy == pytest.approx(e_ref, rel=1e-11)
    np.testing.assert_allclose(fp.virial, w_ref, atol=1e-11 * np.abs(w_ref).max())


def _pass(parallel, T, s, box, pi, pj, ps, full, mic):
    """(forces (K, 3), sums) of one force pass of a compiled variant with T thread buffers."""
    r = _k.force_sums(s, box, (pi, pj, ps), R, M.k, M.kso, threads=T, full=full, mic=mic, parallel=parallel)
    return r["forces"], r


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_parallel_variant_matches_serial(threads):
    box, x = _random_packing("bcc", 6, 0.02, 0.05, seed=3)
    s = np.mod(x / box, 1.0)
    pi, pj, ps = _nb.build_pairs(s, box, 2.2 * R)
    out = [_pass(parallel, T, s, box, pi, pj, ps, True, False)
           for parallel, T in ((False, 1), (True, threads))]
    np.testing.assert_allclose(out[0][0], out[1][0], atol=1e-9 * np.abs(out[0][0]).max())
    for key in ("energy", "virial", "contacts", "max_overlap", "stiffness", "sum_contact_force"):
        np.testing.assert_allclose(out[0][1][key], out[1][1][key], rtol=1e-12)


@pytest.mark.parametrize("full", [True, False])
@pytest.mark.parametrize("parallel,T", [(False, 1), (True, 2)])
def test_minimum_image_pass_matches_reference_and_shift_pass(parallel, T, full):
    box, x = _random_packing("bcc", 6, 0.02, 0.05, seed=5)
    s = np.mod(x / box, 1.0)
    rl = 2.2 * R
    pl = PairList.build(s, box, rl)
    assert pl.minimum_image  # 6 BCC cells: every edge > 3 rlist
    f_ref, e_ref, w_ref, n_ref = forces_energy_virial(box, s * box, R, M.k)
    f_sh, t_sh = _pass(parallel, T, s, box, pl.i, pl.j, pl.shift, full, False)
    # unwrapped positions (beads moved by whole cells): the minimum image does not care, shifts would
    rng = np.random.default_rng(0)
    s_unw = s + rng.integers(-2, 3, size=s.shape)
    f_mi, t_mi = _pass(parallel, T, s_unw, box, pl.i, pl.j, pl.shift, full, True)
    scale = np.abs(f_ref).max()
    np.testing.assert_allclose(f_mi, f_ref, atol=1e-9 * scale)
    np.testing.assert_allclose(f_mi, f_sh, atol=1e-9 * scale)
    assert t_mi["max_overlap"] == pytest.approx(t_sh["max_overlap"], rel=1e-6)
    if full:
        assert t_mi["contacts"] == n_ref
        assert t_mi["energy"] == pytest.approx(e_ref, rel=1e-9)
        assert t_mi["virial"][0] == pytest.approx(w_ref[0, 0], rel=1e-9)


def test_minimum_image_only_for_large_cells():
    for cells, want in ((2, False), (6, True)):
        box, x = _random_packing("bcc", cells, 0.0, 0.0, seed=1)
        pl = PairList.build(np.mod(x / box, 1.0), box, 2.2 * R)
        assert pl.minimum_image is want


def test_pair_list_has_every_pair_within_range_once():
    box, x = _random_packing("bcc", 2, 0.0, 0.1, seed=1)  # small cell: brute-force path with images
    s = np.mod(x / box, 1.0)
    rl = 2.3 * R
    pi, pj, ps = _nb.build_pairs(s, box, rl)
    got = sorted((int(i), int(j), tuple(int(v) for v in n)) for i, j, n in zip(pi, pj, ps))
    assert len(got) == len(set(got))
    d = (s[pj] + ps - s[pi]) * box
    assert (np.linalg.norm(d, axis=1) < rl).all()
    # count by brute force
    want = 0
    for i in range(len(s)):
        for j in range(i, len(s)):
            for n in np.ndindex(5, 5, 5):
                n = np.array(n) - 2
                if i == j and tuple(n) <= (0, 0, 0):
                    continue
                if np.linalg.norm((s[j] + n - s[i]) * box) < rl:
                    want += 1
    assert len(got) == want


def _site_major(x, sites):
    """Beads of a lattice (cell by cell) renumbered site by site, as the engine steps a lattice start."""
    K = len(x)
    ids = np.arange(K)
    return x[np.argsort((ids % sites) * (K // sites) + ids // sites, kind="stable")]


@pytest.mark.parametrize("noise", [0.0, 0.05, 0.3])
def test_runs_and_rest_are_the_pair_list(noise):
    box, x = _random_packing("bcc", 6, 0.02, noise, seed=7)
    s = np.mod(_site_major(x, 2) / box, 1.0)
    pl = PairList.build(s, box, 2.2 * R)
    assert pl.minimum_image
    got = [(int(i), int(j)) for i, j in zip(pl.rest_i, pl.rest_j)]
    for i0, j0, n in pl.runs.astype(np.int64):
        assert 1 <= n <= _k.BLOCK
        got += [(i0 + t, j0 + t) for t in range(n)]
    assert sorted(got) == sorted(zip(pl.i.tolist(), pl.j.tolist()))  # every pair once, in a run or the rest
    assert (np.diff(pl.rest_i.astype(np.int64)) >= 0).all()  # the rest stays sorted by i
    if noise == 0.0:
        assert pl.in_runs > 0.5  # an ideal lattice site by site: mostly runs
    assert pl.in_runs == pytest.approx(pl.runs[:, 2].sum() / len(pl))


@functools.lru_cache(maxsize=1)
def _site_major_case():
    """A perturbed BCC 6^3 site by site, its pair list and the NumPy reference (computed once: ~1.5 s)."""
    box, x = _random_packing("bcc", 6, 0.02, 0.03, seed=11)
    s = np.mod(_site_major(x, 2) / box, 1.0)
    pl = PairList.build(s, box, 2.2 * R)
    return box, s, pl, forces_energy_virial(box, s * box, R, M.k)


@pytest.mark.parametrize("full", [True, False])
@pytest.mark.parametrize("parallel,T", [(False, 1), (True, 2), (True, 3)])
def test_run_pass_matches_reference(parallel, T, full):
    box, s, pl, (f_ref, e_ref, w_ref, n_ref) = _site_major_case()
    assert 0.3 < pl.in_runs < 1.0  # both paths of the pass are exercised
    r = _k.force_sums(s, box, (pl.rest_i, pl.rest_j, pl.rest_shift), R, M.k, M.kso, threads=T, full=full,
                      mic=True, parallel=parallel, runs=pl.runs)
    plain = _k.force_sums(s, box, (pl.i, pl.j, pl.shift), R, M.k, M.kso, threads=T, full=full, mic=True,
                          parallel=parallel)
    scale = np.abs(f_ref).max()
    np.testing.assert_allclose(r["forces"], f_ref, atol=1e-10 * scale)
    assert r["max_overlap"] == plain["max_overlap"]
    # the run loop's blow-up check: some overlap above the limit, on the runs' lean loops as on the plain list
    for lim in (0.5 * plain["max_overlap"], 2.0 * plain["max_overlap"]):
        flag = _k.force_sums(s, box, (pl.rest_i, pl.rest_j, pl.rest_shift), R, M.k, M.kso, threads=T, full=full,
                             mic=True, parallel=parallel, runs=pl.runs, overlap_limit=lim)["over_limit"]
        assert flag == (lim < plain["max_overlap"])
    if full:
        assert r["contacts"] == n_ref
        assert r["energy"] == pytest.approx(e_ref, rel=1e-11)
        np.testing.assert_allclose(r["virial"], [w_ref[0, 0], w_ref[1, 1], w_ref[2, 2], w_ref[1, 2], w_ref[0, 2],
                                                 w_ref[0, 1]], atol=1e-11 * np.abs(w_ref).max())
        np.testing.assert_allclose(r["stiffness"], plain["stiffness"], rtol=1e-12)


@pytest.mark.parametrize("nb,off", [(30, 27000), (254, 26999), (29, 30), (256, 30), (255, 8), (200, 57), (9, 8),
                                    (100, 1000)])
@pytest.mark.parametrize("sign", [1, -1])
def test_fused_run_chunks_keep_every_beads_order(nb, off, sign):
    """The chunks the fused loops cut a run into cover it once, each with disjoint i- and j-ranges, and a bead
    reached from both sides gets its i-side term before its j-side one, as in the staged loops."""
    ia = 60000
    ja = ia + sign * off
    c = min(nb, off)
    nch = (nb + c - 1) // c
    seen = []  # (bead, side) in the order the chunks add them
    for h in range(nch):
        q0 = _k._chunk_start(h, nch, c, ja > ia)
        n = min(c, nb - q0)
        assert n >= 1
        i_side, j_side = set(range(ia + q0, ia + q0 + n)), set(range(ja + q0, ja + q0 + n))
        assert not i_side & j_side
        seen += [(ia + q0 + q, "i") for q in range(n)] + [(ja + q0 + q, "j") for q in range(n)]
    assert sorted(b for b, side in seen if side == "i") == list(range(ia, ia + nb))
    order = {}
    for b, side in seen:
        order.setdefault(b, []).append(side)
    assert all(sides == ["i", "j"] for sides in order.values() if len(sides) == 2)


@functools.cache
def _lattice_case(lattice, cells, sites):
    box, x = _random_packing(lattice, cells, 0.02, 0.01, seed=3)
    s = np.mod(_site_major(x, sites) / box, 1.0)
    return box, s, PairList.build(s, box, 2.2 * R)


#: The tests that compile the staged variants (variants(..., fuse=False): test-only, ~15 s of compiling each on
#: two threads) share one worker, so that they are compiled once per suite.
STAGED = pytest.mark.xdist_group("staged-variants")


@STAGED
@pytest.mark.parametrize("lattice,cells,sites", [("bcc", 8, 2), ("sc", 12, 1), ("hcp", 6, 2)])
@pytest.mark.parametrize("parallel,T", [(False, 1), (True, 2)])
def test_fused_runs_give_the_staged_numbers(lattice, cells, sites, parallel, T):
    """Runs through the fused loops (_run_gather_py + _run_lean_py, _run_scatter_py, in chunks where a run's
    ranges overlap) give the staged loops' forces, sums and largest overlap bit for bit, on lean and full
    passes, and the same blow-up flag (A_OVER) for a limit below and above the largest overlap, whether the
    lean pass tracks the largest overlap or only counts; SC and HCP site by site have runs of every kind
    (disjoint, chunked, and offsets below FUSE_MIN)."""
    box, s, pl = _lattice_case(lattice, cells, sites)
    off = np.abs(pl.runs[:, 1].astype(np.int64) - pl.runs[:, 0].astype(np.int64))
    assert (off >= pl.runs[:, 2]).any()
    if lattice != "bcc":
        assert ((off < pl.runs[:, 2]) & (off >= _k.FUSE_MIN)).any()  # chunked
    rows = np.ascontiguousarray(s.T)
    biggest = _k.force_sums(s, box, (pl.i, pl.j, pl.shift), R, M.k, M.kso, mic=True)["max_overlap"]
    assert biggest > 0
    for full, track, lim in itertools.product((False, True), (False, True), (0.5 * biggest, 2.0 * biggest)):
        got = []
        for fuse in (True, False):
            kern = _k.variants(M.law, parallel, fuse=fuse)
            wk = _k.new_work(T, len(s))
            kern["force_pass"](rows, box, pl.rest_i, pl.rest_j, pl.rest_shift, pl.runs, R, M.k, M.kso, wk.fbuf,
                               wk.acc, full, True, lim, track)
            got.append((wk.fbuf.copy(), wk.acc.copy()))
        assert np.array_equal(got[0][0], got[1][0])
        assert got[0][1][:, _k.A_OVER].any() == (lim < biggest) == got[1][1][:, _k.A_OVER].any()
        if full or track:
            assert np.array_equal(got[0][1], got[1][1])
            assert got[0][1][:, _k.A_MAXOV].max() == biggest
        assert np.abs(got[0][0]).max() > 0


@functools.cache
def _fma():
    """``intrinsics.fma`` callable from Python (compiled on first use)."""
    from numba import njit

    from beadpress.engine._kernels.intrinsics import fma

    return njit(lambda a, b, c: fma(a, b, c))


def test_fma_rounds_once():
    """``intrinsics.fma(a, b, c)`` is a b + c rounded once (the exact value, by fractions, rounded to the
    nearest double), which the twice-rounded a * b + c is not for some of the same inputs."""
    from fractions import Fraction

    one = _fma()
    rng = np.random.default_rng(7)
    a, b, c = rng.standard_normal((3, 400)) * np.exp(rng.uniform(-20, 20, (3, 400)))
    twice = 0
    for x, y, z in zip(a, b, c, strict=True):
        exact = float(Fraction(x) * Fraction(y) + Fraction(z))
        assert one(x, y, z) == exact
        twice += x * y + z != exact
    assert twice > 0


@STAGED
@pytest.mark.parametrize("parallel,T", [(False, 1), (True, 2)])
def test_pair_forces_round_as_pinned(parallel, T):
    """Every pair force of a run, on lean and on full passes, fused and staged, is bit for bit the written-out
    formula the kernel has always rounded to (the YADE agreement of BCC 12^3 under examples/protocols/yade.toml
    turns on it, docs/validation.md): d = (b - rint b) L, kd = k delta, F d / r with
    full passes:  r = sqrt(fma(d1, d1, fma(d0, d0, d2^2))),  F / r = ((kd) sqrt(delta)) * (1 / r);
    lean passes:  r = sqrt(fma(d2, d2, fma(d1, d1, d0^2))),  F / r = ((kd) sqrt(delta)) / r.
    Runs taken one at a time with their i- and j-ranges disjoint, so each j bead holds exactly its pair's force."""
    import math

    box, s, pl = _lattice_case("bcc", 8, 2)
    s = np.mod(s + np.random.default_rng(11).normal(scale=0.01 * R / box.max(), size=s.shape), 1.0)
    runs = [r for r in pl.runs if abs(int(r[1]) - int(r[0])) >= int(r[2])][:60]
    assert len(runs) >= 20
    no = (pl.rest_i[:0], pl.rest_j[:0], pl.rest_shift[:0])  # no other pairs, typed as a list's (no extra compile)
    compiled_fma = _fma()
    checked = 0
    for full, fuse in itertools.product((False, True), (True, False)):
        kern = _k.variants(M.law, parallel, fuse=fuse)
        for ia, ja, n in (tuple(int(v) for v in r) for r in runs):
            wk = _k.new_work(T, len(s))
            kern["force_pass"](np.ascontiguousarray(s.T), box, *no, np.array([[ia, ja, n]], np.uint32), R, M.k,
                               M.kso, wk.fbuf, wk.acc, full, True, math.inf, False)
            got = wk.fbuf.sum(0)[:, ja:ja + n]
            for q in range(n):
                b = s[ja + q] - s[ia + q]
                d = (b - np.rint(b)) * box
                if full:
                    r = math.sqrt(compiled_fma(d[1], d[1], compiled_fma(d[0], d[0], d[2] * d[2])))
                else:
                    r = math.sqrt(compiled_fma(d[2], d[2], compiled_fma(d[1], d[1], d[0] * d[0])))
                delta = max(2.0 * R - r, 0.0)
                f = (M.k * delta) * math.sqrt(delta)
                fr = f * (1.0 / r) if full else f / r
                assert np.array_equal(got[:, q], fr * d), (full, fuse, ia, ja, q)
                checked += delta > 0
    assert checked > 1000
