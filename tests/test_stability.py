"""The stability certificate (beadpress.engine.stability): the analytic enthalpy Hessian against finite
differences of the kernel's forces and stresses, stable ideal crystals, unstable compressed BCC, and the run
loop's refusal to call an unstable state converged."""

import numpy as np
import pytest

from beadpress.engine import lattice as blat
from beadpress.engine.config import Config
from beadpress.engine.contact import Hertz
from beadpress.engine.observables import evaluate
from beadpress.engine.stability import certify, hessian
from beadpress.study.phases import reference

M = Hertz()
P = np.array([-1e6, -1e6, -1e6])


def _gradient(box, pos, goal, ell, q):
    """dH/dq of the module docstring's enthalpy from the kernel's force pass (the readable reference):
    dH/du_i = -F_i exp(eps) (x = (s + u / L') L), dH/deps_a = W_aa + p V - V' (goal_a + p)."""
    K = len(pos)
    u, eps = q[:3 * K].reshape(K, 3), q[3 * K:] / ell
    L = box * np.exp(eps)
    fp = evaluate(L, (pos + u) / box, M.radius, M.k)
    p = -goal.mean()
    g_eps = np.diag(fp.virial) + p * np.prod(L) - np.prod(box) * (goal + p)
    return np.concatenate([(-fp.forces * np.exp(eps)).ravel(), g_eps / ell])


def test_hessian_matches_finite_differences_of_the_kernel_forces():
    box, pos = blat.build("bcc", 2, M.radius, perturbation=0.02, seed=1)
    box, pos = box * 0.985, pos * 0.985  # compressed, disordered: every term of the Hessian is exercised
    goal = np.array([-1.05e6, -1e6, -0.95e6])
    H, ell = hessian(box, pos, M.radius, M.k, goal)
    H = H.toarray()
    q0 = np.zeros(H.shape[0])
    h = 1e-9
    num = np.empty_like(H)
    for a in range(len(q0)):
        e = np.zeros_like(q0)
        e[a] = h
        num[:, a] = (_gradient(box, pos, goal, ell, q0 + e) - _gradient(box, pos, goal, ell, q0 - e)) / (2 * h)
    scale = np.abs(H).max()
    assert np.abs(H - num).max() < 1e-6 * scale  # seen: 2.5e-9
    assert np.abs(H[-3:] - num[-3:]).max() < 1e-6 * np.abs(H[-3:]).max()  # the cell rows on their own
    assert np.abs(H - H.T).max() == 0.0


def _ideal(lattice, cells, **kw):
    ref = reference(lattice, 1e6, **kw)
    box, pos = blat.build(lattice, cells, M.radius, x=ref.ci16_x if ref.ci16_x is not None else 0.05)
    sc = np.array(ref.scale)
    return box * sc, pos * sc


@pytest.mark.parametrize("lattice, cells", [("fcc", 4), ("hcp", 2), ("ci16", 1), ("ci16", 2)])
def test_ideal_close_packed_and_ci16_are_certified_stable(lattice, cells):
    box, pos = _ideal(lattice, cells)
    c = certify(box, pos, M.radius, M.k, P)
    assert c.stable and c.negative_modes == 0 and c.negative_modes_complete
    assert c.relative[0] > 1e-4  # seen: fcc 4^3 0.045, hcp 0.21, ci16 > 0.01
    assert c.to_dict()["lowest"] == c.lowest and "mode" not in c.to_dict()


def test_compressed_bcc_is_unstable_and_its_modes_are_named():
    # N = 1: only the cell can move, and the tetragonal (Bain) strain is unstable at the goal pressure
    box, pos = _ideal("bcc", 1)
    c = certify(box, pos, M.radius, M.k, P)
    assert not c.stable and c.strain_fraction > 0.99
    assert abs(sum(c.strain_direction)) < 1e-6  # volume-preserving (tetragonal) strain
    # N = 2: the zone-boundary N-point phonon, wave vector 2 pi / L (1, 1, 0) = (pi / a)(1, 1, 0), fits
    box, pos = _ideal("bcc", 2)
    c = certify(box, pos, M.radius, M.k, P)
    assert not c.stable and c.negative_modes > 6 and c.negative_modes_complete
    assert sorted(np.abs(c.wave_vector)) == [0, 1, 1]
    assert c.relative[0] == pytest.approx(-0.02746, abs=2e-4)


def test_sparse_path_agrees_with_the_dense_one():
    box, pos = _ideal("bcc", 4)
    d = certify(box, pos, M.radius, M.k, P, dense_max=10**6)
    s = certify(box, pos, M.radius, M.k, P, dense_max=0, lattice=False)  # the iterative solver, not Bloch's
    assert s.method.startswith("sparse") and d.method.startswith("dense")
    np.testing.assert_allclose(s.lowest[:3], d.lowest[:3], rtol=1e-6)


def test_run_does_not_call_an_unstable_state_converged():
    from beadpress.engine.simulate import run

    # the exact BCC lattice keeps its symmetry up to the goal stress, where it is unstable
    base = ["packing.cells=2", "packing.perturbation=0.0", "output.identify=false"]
    s = run(Config().with_overrides(base + ["loading.on_unstable='stop'"]), write=False).summary
    assert s["status"].startswith("unstable") and not s["converged"]
    assert s["stability"]["negative_modes"] > 0 and s["coordination"] == 8
    # default: kick along the softest mode and keep running; it collapses to a stable state
    s = run(Config().with_overrides(base), write=False).summary
    assert s["converged"] and s["stability"]["stable"] and s["kicks"] >= 1
    assert s["coordination"] > 8


def test_unstable_end_exits_6_with_one_line(tmp_path, capsys):
    from beadpress.cli import main

    rc = main(["run", "--set", "packing.cells=2", "--set", "packing.perturbation=0.0", "--set",
               "loading.on_unstable='stop'", "--set", "output.identify=false", "--out", str(tmp_path / "r"),
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 6 and "unstable mode(s)" in err and (tmp_path / "r" / "summary.json").exists()
    assert main(["stability", str(tmp_path / "r")]) == 6


def test_stability_command_prints_text_by_default_and_json_on_request(tmp_path, capsys):
    import json

    from beadpress.cli import main

    d = tmp_path / "r"
    assert main(["run", "--set", "packing.cells=2", "--set", "output.identify=false", "--out", str(d),
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["stability", str(d)]) == 0
    text = capsys.readouterr().out
    assert "verdict      stable: 0 negative modes" in text
    assert "N/m" in text and "{" not in text and len(text.splitlines()) <= 12
    assert main(["stability", str(d), "--json"]) == 0
    c = json.loads(capsys.readouterr().out)
    assert c["stable"] and c["negative_modes"] == 0 and "N/m" not in json.dumps(c)


@pytest.mark.parametrize("cells, cell", [(2, True), (3, True), (3, False)])
def test_compiled_operator_matches_the_readable_hessian(cells, cell):
    from beadpress.engine.stability import HessianOperator

    # BCC 2^3: partners met through two images; perturbed and compressed: every term of the Hessian is exercised
    box, pos = blat.build("bcc", cells, M.radius, perturbation=0.02, seed=3)
    box, pos = box * 0.985, pos * 0.985
    goal = np.array([-1.05e6, -1e6, -0.95e6])
    H, _ = hessian(box, pos, M.radius, M.k, goal, cell=cell)
    op = HessianOperator(box, pos, M.radius, M.k, goal, cell=cell)
    X = np.random.default_rng(0).standard_normal((H.shape[0], 4))
    assert op.n == H.shape[0]
    np.testing.assert_allclose(op.matmat(X), H @ X, rtol=0, atol=1e-12 * np.abs(H @ X).max())
    np.testing.assert_allclose(op.diag_blocks[:, 0, 0], H.diagonal()[:3 * len(pos):3], rtol=1e-13)


def _full(c, box, K):
    """The certificate's negative modes as (n, m) vectors in the solver's coordinates (eta = strain x ell)."""
    ell = box * np.sqrt(K / 12.0)
    return np.hstack([c.modes.reshape(len(c.modes), -1), c.modes_strain * ell]).T


@pytest.mark.parametrize("case", ["fcc", "ci16", "bcc-perturbed", "bcc-ideal"])
def test_iterative_solver_agrees_with_dense_eigh(case):
    lat, cells = {"fcc": ("fcc", 4), "ci16": ("ci16", 2), "bcc-perturbed": ("bcc", 3), "bcc-ideal": ("bcc", 4)}[case]
    box, pos = _ideal(lat, cells)
    if case == "bcc-perturbed":  # splits the degenerate negative cluster of the ideal lattice
        pos = pos + np.random.default_rng(2).normal(0, 1e-3 * M.radius, pos.shape)
    d = certify(box, pos, M.radius, M.k, P, dense_max=10**6)
    s = certify(box, pos, M.radius, M.k, P, dense_max=0, lattice=False)  # the iterative solver, not Bloch's
    assert s.method.startswith("sparse") and "NOT converged" not in s.method
    np.testing.assert_allclose(s.relative, d.relative, rtol=0, atol=1e-8)
    assert s.stable == d.stable
    if s.negative_modes_complete:
        assert s.negative_modes == d.negative_modes
    assert s.modes.shape == (s.negative_modes, len(pos), 3) and s.modes_strain.shape == (s.negative_modes, 3)
    if case == "bcc-ideal":
        # 20 degenerate negative modes: all found, and their vectors span the dense solver's negative subspace
        assert d.negative_modes == s.negative_modes == 20 and s.negative_modes_complete
        sv = np.linalg.svd(_full(d, box, len(pos)).T @ _full(s, box, len(pos)), compute_uv=False)
        assert sv.min() > 1 - 1e-6


def test_warm_start_from_the_last_certificate_gives_the_same_certificate():
    box, pos = _ideal("bcc", 3)
    pos = pos + np.random.default_rng(4).normal(0, 1e-3 * M.radius, pos.shape)
    cold = certify(box, pos, M.radius, M.k, P, dense_max=0)
    warm = certify(box, pos, M.radius, M.k, P, dense_max=0, warm=(cold.modes, cold.modes_strain))
    np.testing.assert_allclose(warm.relative, cold.relative, rtol=0, atol=1e-8)
    assert warm.negative_modes == cold.negative_modes
    it = [int(c.method.split("; ")[1].split()[0]) for c in (cold, warm)]
    assert it[1] < it[0]  # the warm start is closer


def _two_beads(delta, direction=(1.0, 2.0, -0.5)):
    box = np.full(3, 10 * M.radius)
    n = np.asarray(direction) / np.linalg.norm(direction)
    pos = np.array([[0.3, 0.4, 0.5], [0.3, 0.4, 0.5]]) * box
    pos[1] += (2 * M.radius - delta) * n
    return box, pos, n


@pytest.mark.parametrize("delta_over_R", [1e-4, 1e-2])
def test_hessian_pair_block_is_the_laws_stiffness_and_tension(delta_over_R):
    """Two beads: the bead block along the contact normal is dF/d(delta), a central difference of the law's
    force, and across it -F/r (the pre-stress term)."""
    from beadpress.engine.contact import HERTZ

    delta = delta_over_R * M.radius
    box, pos, n = _two_beads(delta)
    H, _ = hessian(box, pos, M.radius, M.k, P, cell=False)
    Kp = H.toarray()[3:6, 3:6]  # bead 1's diagonal block = K_p
    h = delta * 1e-4
    slope = (HERTZ.force(delta + h, M.k) - HERTZ.force(delta - h, M.k)) / (2 * h)
    assert n @ Kp @ n == pytest.approx(slope, rel=1e-7)
    t = np.cross(n, [0.0, 0.0, 1.0])
    t /= np.linalg.norm(t)
    # rel 1e-9: delta is recomputed from positions of ~0.03 m
    assert t @ Kp @ t == pytest.approx(-HERTZ.force(delta, M.k) / (2 * M.radius - delta), rel=1e-9)


def test_hessian_takes_force_and_stiffness_from_the_law_it_is_given():
    """A linear spring (F = k delta) handed to the Hessian changes its pair blocks to that law's: the certificate
    does not restate Hertz."""
    from numba import njit

    from beadpress.engine.contact import ScalarLaw

    @njit(inline="always")
    def force(delta, k):
        return k * delta

    @njit(inline="always")
    def stiffness(delta, k):
        return k + 0.0 * delta

    @njit(inline="always")
    def energy(delta, k):
        return 0.5 * k * delta * delta

    @njit(inline="always")
    def overlap(f, k):
        return f / k

    @njit(inline="always")
    def pair(delta, k):
        return force(delta, k), energy(delta, k), stiffness(delta, k)

    spring = ScalarLaw("linear_spring_test", force, stiffness, energy, overlap, pair)
    delta = 1e-3 * M.radius
    box, pos, n = _two_beads(delta)
    k = 1e5
    Kp = hessian(box, pos, M.radius, k, P, cell=False, law=spring)[0].toarray()[3:6, 3:6]
    assert n @ Kp @ n == pytest.approx(k, rel=1e-12)
    assert np.trace(Kp) - n @ Kp @ n == pytest.approx(-2 * k * delta / (2 * M.radius - delta), rel=1e-9)


def _interpolation(scaled, G):
    """The coarse grid's trilinear interpolation P (3K x 3 G^3, dense) written out from its definition."""
    K = len(scaled)
    P = np.zeros((3 * K, 3 * G**3))
    for r, s in enumerate(scaled):
        x = s * G
        base, t = np.floor(x).astype(int), x - np.floor(x)
        for c in np.ndindex(2, 2, 2):
            n = (base + c) % G
            wgt = np.prod(np.where(np.array(c) == 1, t, 1 - t))
            for a in range(3):
                P[3 * r + a, 3 * ((n[0] * G + n[1]) * G + n[2]) + a] += wgt
    return P


def test_coarse_matrix_is_the_galerkin_product_of_the_interpolation():
    from beadpress.engine._kernels import hessian as kh
    from beadpress.engine.stability import HessianOperator

    box, pos = blat.build("bcc", 3, M.radius, perturbation=0.02, seed=5)
    box, pos = box * 0.985, pos * 0.985
    op = HessianOperator(box, pos, M.radius, M.k, P, cell=False)
    H, _ = hessian(box, pos, M.radius, M.k, P, cell=False)
    G = 2  # 2 nodes per axis: a bead's 8 nodes and its partner's coincide, the merged case
    idx, w = kh.coarse_weights(op.scaled, G)
    i, j, Kp = op.pair_blocks
    A = kh.coarse_matrix(i, j, Kp, idx, w, G**3)
    Pm = _interpolation(op.scaled, G)
    ref = Pm.T @ H.toarray() @ Pm
    np.testing.assert_allclose(A, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    G = 3
    idx, w = kh.coarse_weights(op.scaled, G)
    Pm = _interpolation(op.scaled, G)
    ref = Pm.T @ H.toarray() @ Pm
    np.testing.assert_allclose(kh.coarse_matrix(i, j, Kp, idx, w, G**3), ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_restriction_is_the_transposed_interpolation_for_any_split():
    """P^T R of the compiled restriction against the dense interpolation, and the same numbers bit for bit
    whatever the split of its components over threads (each entry summed over beads in one order)."""
    from beadpress.engine._kernels import hessian as kh

    box, pos = blat.build("bcc", 3, M.radius, perturbation=0.02, seed=5)
    scaled = np.ascontiguousarray(np.mod(pos / box, 1.0))
    G = 3
    idx, w = kh.coarse_weights(scaled, G)
    Pm = _interpolation(scaled, G)
    K = len(pos)
    for m in (1, 3):
        R = np.random.default_rng(m).standard_normal((K, 3, m)).astype(np.float32)
        one = kh.restrict(idx, w, R, G**3, 1)
        ref = (Pm.T @ R.reshape(3 * K, m).astype(np.float64)).reshape(G**3, 3, m)
        np.testing.assert_allclose(one, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        for parts in (2, 5, 64):
            assert np.array_equal(kh.restrict(idx, w, R, G**3, parts), one)


def test_two_grid_preconditioner_is_symmetric_positive_definite():
    """The V-cycle (damped Jacobi sweeps around the coarse correction) is a fixed SPD operator on a stable packing:
    what LOBPCG needs; a damping past 2 / rho (rho the spectral radius of D^-1 H) would make it indefinite."""
    from beadpress.engine import stability as st

    box, pos = _ideal("fcc", 4)  # 256 beads: a 2^3 coarse grid
    pos = pos + np.random.default_rng(6).normal(0, 1e-3 * M.radius, pos.shape)
    op = st.HessianOperator(box, pos, M.radius, M.k, P)
    scale = float(np.abs(np.diagonal(op.diag_blocks, axis1=1, axis2=2)).mean())
    Mi = st._two_level(op, scale)(np.eye(op.n))
    assert np.abs(Mi - Mi.T).max() < 1e-5 * np.abs(Mi).max()  # float32 round-off
    w = np.linalg.eigvalsh(0.5 * (Mi + Mi.T))
    assert w.min() > 0
    # and it preconditions: the spread of M^-1 H (on the complement of the translations) far below that of H
    H = op.matmat(np.eye(op.n))
    T = np.zeros((op.n, 3))
    for c in range(3):
        T[c:3 * len(pos):3, c] = 1 / np.sqrt(len(pos))
    Q = np.linalg.qr(np.hstack([T, np.random.default_rng(0).standard_normal((op.n, op.n - 3))]))[0][:, 3:]
    L = np.linalg.cholesky(Q.T @ (0.5 * (Mi + Mi.T)) @ Q)
    kappa = np.linalg.eigvalsh(L.T @ Q.T @ H @ Q @ L)
    h = np.linalg.eigvalsh(Q.T @ H @ Q)
    assert kappa.max() / kappa.min() < 0.1 * h.max() / h.min()


def test_relaxation_step_keeps_the_fastest_mode_stable_and_beats_the_runs():
    from beadpress.engine.controller import PeriTriax
    from beadpress.engine.simulate import RELAX_OMEGA_DT, Simulation, _relaxation_step

    # a perturbed FCC 3^3 at the goal scale: the step's bound against the dense bead Hessian's largest eigenvalue
    box, pos = _ideal("fcc", 3)
    pos = pos + 1e-2 * M.radius * np.random.default_rng(3).standard_normal(pos.shape)
    cfg = Config()
    sim = Simulation.from_arrays(cfg, box, pos, cfg.material, PeriTriax.fixed_cell())
    H, _ = hessian(box, pos, M.radius, M.k, P, cell=False)
    omega_dt = np.sqrt(np.linalg.eigvalsh(H.toarray()).max() / cfg.material.mass) * _relaxation_step(sim)
    assert 0.4 * RELAX_OMEGA_DT < omega_dt <= RELAX_OMEGA_DT  # a bound, not loose by more than 2.5x
    assert _relaxation_step(sim) > 2 * sim.dt  # the run's own step is far from leapfrog's limit


def test_wave_vector_search_on_threads_finds_the_same_vector():
    from beadpress.engine.stability import dominant_wave_vector

    box, pos = blat.build("bcc", 20, M.radius, perturbation=0.05, seed=2)  # 16 000 beads: 8 chunks
    rng = np.random.default_rng(5)
    plane = np.cos(2 * np.pi * (3 * pos[:, 0] / box[0] - 2 * pos[:, 2] / box[2]))[:, None] * np.ones((1, 3))
    for f in (plane, rng.standard_normal(pos.shape), rng.standard_normal(pos.shape)):
        one = dominant_wave_vector(box, pos, f, M.radius)
        np.testing.assert_array_equal(dominant_wave_vector(box, pos, f, M.radius, threads=2), one)
        np.testing.assert_array_equal(dominant_wave_vector(box, pos, f, M.radius, threads=3), one)
    assert sorted(np.abs(dominant_wave_vector(box, pos, plane, M.radius))) == [0, 2, 3]
