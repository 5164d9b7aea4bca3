"""Symmetry-breaking models: the initial perturbation's representable range, the persistent seeded noise
(counter-based, so chunking, resume and bead re-sorting draw the same numbers) and its config keys."""

import numpy as np
import pytest

from beadpress.cli import main
from beadpress.engine._kernels import engine as _k
from beadpress.engine.config import Config, ConfigError
from beadpress.engine.simulate import Interrupted, Simulation, resume, run


@pytest.mark.parametrize("value, text", [("1e-400", "underflows to 0"), ("1e-17", "lost to round-off"),
                                         ("1e-15", "lost to round-off")])
def test_unrepresentable_perturbations_are_refused_with_one_line(value, text, capsys):
    rc = main(["run", "--set", "packing.cells=4", "--set", f"packing.perturbation={value}"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "packing.perturbation" in err and value in err and text in err and "must be" in err


def test_representable_perturbations_and_noise_are_accepted_and_the_bound_scales_with_the_cell():
    Config().with_overrides(["packing.cells=4", "packing.perturbation=1e-14"])  # BCC 4^3: edge 9.2 R
    with pytest.raises(ConfigError, match="packing.noise"):
        Config().with_overrides(["packing.cells=12", "packing.noise=5e-15"])  # BCC 12^3: edge 27.7 R
    Config().with_overrides(["packing.cells=12", "packing.noise=1e-14"])
    with pytest.raises(ConfigError, match="packing.noise .* must be 0 or"):
        Config().with_overrides(["packing.noise=0.01"])


def test_noise_numbers_are_a_stateless_uniform_hash():
    u = np.array([_k.noise_uniform(7, s, b, c) for s in range(50) for b in range(40) for c in range(3)])
    assert u.min() >= -1 and u.max() < 1 and abs(u.mean()) < 0.05 and abs(u.var() - 1 / 3) < 0.02
    assert _k.noise_uniform(7, 3, 2, 1) == _k.noise_uniform(7, 3, 2, 1) != _k.noise_uniform(8, 3, 2, 1)


NOISY = ["packing.cells=4", "packing.perturbation=0.0", "packing.noise=1e-10", "output.identify=false",
         "output.stability=false", "loading.max_steps=3000"]


def test_noise_breaks_the_exact_lattice_and_is_independent_of_chunking():
    cfg = Config().with_overrides(NOISY)
    a = Simulation.from_config(cfg)
    a.advance(3000)
    b = Simulation.from_config(cfg)
    for n in (1, 17, 500, 1482, 1000):
        b.advance(n)
    assert np.array_equal(b.state.scaled, a.state.scaled) and np.array_equal(b.state.velocity, a.state.velocity)
    exact = Simulation.from_config(Config().with_overrides(NOISY[:2] + NOISY[3:]))
    exact.advance(3000)
    # without noise only round-off moves the exact lattice (seen: 6e-13 m/s); the noise moves it far more
    assert np.abs(a.state.velocity).max() > 100 * np.abs(exact.state.velocity).max()


def test_noise_follows_the_bead_not_its_row():
    """Re-sorted beads (spatial sort) keep their original ids, and the noise is keyed by the id."""
    K = 50
    s = np.zeros((K, 3))
    ids = np.arange(K, dtype=np.int64)
    L = np.array([1.0, 2.0, 4.0])
    _k.add_noise(s.T, ids, 3, 123, 1e-3, L)  # the kernel's component rows (3, K): a transposed view
    perm = np.random.default_rng(0).permutation(K)
    t = np.zeros((K, 3))
    _k.add_noise(t.T, ids[perm].copy(), 3, 123, 1e-3, L)
    assert np.array_equal(t, s[perm])
    assert np.abs(s * L).max() <= 1e-3 and np.abs(s * L).max() > 0.9e-3


def test_noise_run_resumes_bit_for_bit(tmp_path, monkeypatch):
    sets = NOISY[:-1] + ["loading.max_steps=4000", "output.checkpoint_every=1000"]
    ref = run(Config().with_overrides(sets), write=False)
    orig = Simulation.advance
    sent = []

    def advance(self, n):
        out = orig(self, n)
        if self.state.step >= 2100 and not sent:
            sent.append(1)
            raise_signal()
        return out

    import os
    import signal

    def raise_signal():
        os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(Simulation, "advance", advance)
    with pytest.raises(Interrupted):
        run(Config().with_overrides(sets), out=tmp_path / "r")
    monkeypatch.undo()
    res = resume(tmp_path / "r")
    assert np.array_equal(res.state.scaled, ref.state.scaled)
    assert np.array_equal(res.state.velocity, ref.state.velocity)


def test_splitting_residue_is_yades_absolute_velocity_step():
    """Without forces, beadpress's exact step plus add_splitting_residue equals YADE's NewtonIntegrator step
    (homoDeform = 2), written here as YADE writes it, in absolute coordinates (a readable reference)."""
    rng = np.random.default_rng(3)
    K, dt = 64, 1e-3  # a large dt * rate makes the residues visible far above round-off
    s = rng.uniform(0.0, 0.99, (K, 3))
    u = rng.normal(0.0, 1e-3, (K, 3))
    L = np.array([0.09, 0.1, 0.11])
    rp, r = np.array([0.5, -0.3, 0.8]), np.array([0.7, -0.1, 0.2])
    Ln = L * (1 + dt * r)
    # YADE: v <- v + dt Lp v; v <- v + (L - Lp) x; x <- x + dt v; the cell grows by (1 + dt r)
    x = s * L
    v = rp * x + u
    v = v + dt * rp * v
    v = v + (r - rp) * x
    x = x + dt * v
    s_yade, u_yade = x / Ln, v - r * x
    # beadpress: the exact homothetic drift (no force: u unchanged), then YADE's residues
    s_bp, u_bp = s + dt * u / Ln, u.copy()
    _k.add_splitting_residue(s_bp.T, u_bp.T, L, Ln, rp, r, dt, 1.0)  # component rows (3, K): views
    exact_only = np.abs(s + dt * u / Ln - s_yade).max()
    assert exact_only > 1e-8  # the residues are there ...
    assert np.abs(s_bp - s_yade).max() < 1e-6 * exact_only  # ... and are what YADE's splitting leaves
    assert np.abs(u_bp - u_yade).max() < 1e-6 * np.abs(u - u_yade).max()
    s2, u2 = s + dt * u / Ln, u.copy()
    _k.add_splitting_residue(s2.T, u2.T, L, Ln, rp, r, dt, 0.0)
    assert np.array_equal(s2, s + dt * u / Ln) and np.array_equal(u2, u)  # factor 0: the exact step


def test_splitting_keeps_simple_cubic_and_collapses_bcc():
    base = ["packing.perturbation=0.0", "packing.noise_model='splitting'", "packing.noise=1",
            "loading.on_unstable='stop'", "output.identify=false", "loading.max_steps=12000"]
    sc = Simulation.from_config(Config().with_overrides(base + ["packing.lattice='sc'", "packing.cells=3"]))
    sc.advance(12000)
    # every chain stays straight: the beads keep N distinct values of each coordinate, bit for bit
    assert [np.unique(sc.state.scaled[:, c]).size for c in range(3)] == [3, 3, 3]
    assert sc.state.strain[0] < -0.005  # compressed (the residues acted all along)
    r = run(Config().with_overrides(base + ["packing.cells=4", "output.stability=false"]), write=False)
    onset = next(x["step"] for x in r.samples if x["step"] >= 1000 and x["unbalanced"] > 1e-2)
    assert 6000 < onset < 11000  # YADE 2023.02a: 8400 (validation/yade_onset.py); exact arithmetic: none
