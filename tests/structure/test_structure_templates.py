"""FCC/HCP template matching (``_templates``): PTM's RMSD against a readable NumPy reference, the rotation kernel
against NumPy's SVD, invariances, and PTM's cutoff in the classifier."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from beadpress.structure import Classifier
from beadpress.structure._templates import FCC, HCP, _ptm_rmsd, _rotation, close_packed_fit


def ptm_rmsd_reference(shell: np.ndarray, template: np.ndarray) -> float:
    """PTM's RMSD (Larsen, Schmidt & Schiotz 2016) of 12 neighbour vectors ``shell`` matched in order to the
    12 unit vectors ``template``: the centre bead and its neighbours, centred on their barycentre and scaled to
    unit mean norm, against the centre and the template; optimal proper rotation (SVD) and scale."""
    p = np.vstack([np.zeros(3), shell])
    p = p - p.mean(axis=0)
    p = p / np.linalg.norm(p, axis=1).mean()
    q = np.vstack([np.zeros(3), template])
    u, _, vt = np.linalg.svd(q.T @ p)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d]) @ vt  # maps p onto q
    rp = p @ rot.T
    s = np.sum(rp * q) / np.sum(rp * rp)
    return float(np.sqrt(np.mean(np.sum((s * rp - q) ** 2, axis=1))))


def _shell(template, noise, seed, scale=0.7):
    rng = np.random.default_rng(seed)
    rot = Rotation.random(random_state=seed).as_matrix()
    perm = rng.permutation(12)
    v = (template @ rot.T + rng.normal(0.0, noise, (12, 3))) * scale
    return v[perm], np.argsort(perm)  # shell[inv[j]] is the image of template[j]


@pytest.mark.parametrize("template", [FCC, HCP], ids=["fcc", "hcp"])
@pytest.mark.parametrize("noise", [0.0, 0.02, 0.06, 0.15])
def test_ptm_rmsd_kernel_equals_the_numpy_reference(template, noise):
    for seed in range(5):
        shell, inv = _shell(template, noise, seed)
        got = _ptm_rmsd(shell, template, inv.astype(np.int64))
        assert got == pytest.approx(ptm_rmsd_reference(shell[inv], template), abs=1e-12)


def test_rotation_kernel_equals_svd_kabsch():
    rng = np.random.default_rng(3)
    for k in range(200):
        h = rng.normal(size=(3, 3))
        if k % 2:
            h = Rotation.random(random_state=k).as_matrix() @ np.diag(rng.uniform(0.5, 2.0, 3))  # det > 0
        r, trace = _rotation(h.copy())
        u, sv, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(u @ vt))
        ref = u @ np.diag([1.0, 1.0, d]) @ vt
        assert np.allclose(r, ref, atol=1e-10)
        assert trace == pytest.approx(sv[0] + sv[1] + d * sv[2], abs=1e-10)
        assert np.linalg.det(r) == pytest.approx(1.0)


def _vec(shell):
    """(1, 14, 3) neighbour array: the 12 shell vectors sorted by length, then two far ones."""
    far = np.array([[0.0, 0.0, 1.5], [0.0, 1.5, 0.0]]) * np.linalg.norm(shell, axis=1).mean()
    v = np.vstack([shell[np.argsort(np.linalg.norm(shell, axis=1))], far])
    return v[None]


@pytest.mark.parametrize("col,template", [(0, FCC), (1, HCP)], ids=["fcc", "hcp"])
def test_close_packed_fit_finds_the_optimal_correspondence(col, template):
    """The search over correspondences finds PTM's RMSD of the true correspondence (or a lower one), whatever
    the rotation, scale and order of the neighbours; the other template fits far worse."""
    for seed in range(20):
        shell, inv = _shell(template, 0.03, seed, scale=0.3 + seed)
        _, ptm = close_packed_fit(_vec(shell), np.array([0]))
        ref = ptm_rmsd_reference(shell[inv], template)
        assert ptm[0, col] <= ref + 1e-12
        assert ptm[0, col] == pytest.approx(ref, abs=1e-9)
        assert ptm[0, 1 - col] > 0.1


def test_ideal_shells_fit_exactly():
    for col, t in ((0, FCC), (1, HCP)):
        _, ptm = close_packed_fit(_vec(t * 2.5), np.array([0]))
        assert ptm[0, col] < 1e-12


def test_quenched_product_gets_ptm_cutoff_and_noisy_crystal_its_noise_floor(tmp_path):
    import os

    import bench_crystals as B

    from beadpress.structure.io import read_structure

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    box, pos = read_structure(os.path.join(root, "validation", "structure", "data", "bcc10_sigma1e6_final.extxyz"))
    c = Classifier().compute(box, pos)
    assert c.rmsd_cutoff == 0.1
    assert np.nanmax(c.rmsd) <= 0.1
    box, pos, truth = B.BENCH["fcc"]()
    for noise, raised in ((0.02, False), (0.06, True)):
        c = Classifier().compute(box, B.noisy(box, pos, noise, 1))
        assert (c.rmsd_cutoff > 0.1) == raised
        assert np.mean(c.labels == truth) >= 0.95


def _wide_reference(v, hint, s_f, s_h, out, out_ptm):
    """The wide seed search over all SEED_A x SEED_B seeds (the kernel skips the 2 the first search used)."""
    from beadpress.structure import _templates as T

    lens = np.sqrt((v * v).sum(1))
    mean = 0.0
    for x in lens[:12]:  # summed in order, as the kernel does (numpy's mean adds in pairs)
        mean += x
    vs, u = v / (mean / 12), v / lens[:, None]
    seeds = T._seed_frames(vs, u, T.SEED_A, T.SEED_B)
    s_f2, rot_f2, s_h2, rot_h2 = T._search_both(vs, seeds, T.FCC, T.FCC_FRAMES, T.HCP, T.HCP_FRAMES, hint, s_f, s_h)
    out, out_ptm = out.copy(), out_ptm.copy()
    new_f, new_h, s_f, s_h = s_f2 < s_f, s_h2 < s_h, min(s_f, s_f2), min(s_h, s_h2)
    cases = [(T.FCC, new_f, rot_f2, s_f, s_h), (T.HCP, new_h, rot_h2, s_h, s_f)]
    for c, (t, new, rot, mine, other) in enumerate(cases):
        if mine <= T.AMBIGUOUS * other + T.AMBIGUOUS_SLACK:
            if new:
                out[c], out_ptm[c] = T._refine(v, vs, t, rot)
        else:
            out[c] = out_ptm[c] = np.inf
    return out, out_ptm


def test_the_wide_search_from_the_first_fits_equals_the_whole_search():
    """close_packed_refit (the wide search from the first fits, without its first 2 seeds) gives the numbers
    of the whole wide search from scratch, and of the reference over all seeds, on distorted shells where the
    wide search changes fits."""
    from beadpress.structure._templates import close_packed_refit

    vec = []
    for k in range(120):
        shell, _ = _shell(FCC if k % 2 else HCP, 0.08 + 0.001 * k, k)
        vec.append(_vec(shell)[0])
    vec = np.array(vec)
    rows = np.arange(len(vec))
    hint = rows % 2 == 0
    first = close_packed_fit(vec, rows, hint, retry=(np.inf, np.inf), screens=True)
    whole = close_packed_fit(vec, rows, hint, retry=(-np.inf, np.inf))
    again = close_packed_refit(vec, rows, hint, first)
    assert np.array_equal(again[0], whole[0]) and np.array_equal(again[1], whole[1])
    assert not np.array_equal(first[1], whole[1])  # the wide search matters on these shells
    for q in rows:
        ref = _wide_reference(vec[q], hint[q], first[2][q, 0], first[2][q, 1], first[0][q], first[1][q])
        assert np.array_equal(ref[0], whole[0][q]) and np.array_equal(ref[1], whole[1][q])
