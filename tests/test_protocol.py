"""Protocol pieces: the as-stopped record beside the certified end, the seeded random kick within
the unstable subspace, the relaxation before certifying and the resolvable floor."""

import json

import numpy as np
import pytest

from beadpress.engine import stability
from beadpress.engine.config import Config
from beadpress.engine.simulate import Simulation, resume, run

#: ideal BCC 4^3 at a 1/s cap: the controller's test passes at step 1796 on the exact, unstable lattice
SADDLE = ["packing.cells=4", "packing.perturbation=0.0", "loading.max_strain_rate=1.0"]


@pytest.fixture(scope="module")
def saddle():
    sim = Simulation.from_config(Config().with_overrides(SADDLE))
    assert sim.advance(100_000) == 1  # CONVERGED by the controller's test
    return sim


def test_saddle_has_a_degenerate_unstable_subspace_and_the_kick_is_random_within_it(saddle):
    cert = saddle.certify()
    assert not cert.stable and cert.negative_modes >= 2
    assert cert.modes.shape == (cert.negative_modes, saddle.beads, 3)
    lam = np.array(cert.relative[:cert.negative_modes])
    assert np.ptp(lam) < 1e-6 * abs(lam[0])  # the cubic symmetry makes them degenerate
    kicks = []
    for seed in (0, 1):
        cfg = Config().with_overrides(SADDLE + [f"packing.seed={seed}"])
        sim = Simulation.from_arrays(cfg, saddle.state.lengths.copy(), saddle.state.positions, cfg.material,
                                     cfg.loading.controller())
        before, L = sim.state.scaled.copy(), sim.state.lengths.copy()
        sim.kick(cert, 1e-3)
        d = (sim.state.scaled - before) * L  # the beads' own displacement (the cell part moves them all alike)
        kicks.append(d.ravel() / np.linalg.norm(d))
        # the kick lies in the span of the negative modes (bead parts), up to the cell part
        basis, _ = np.linalg.qr(cert.modes.reshape(len(cert.modes), -1).T)
        assert np.linalg.norm(basis.T @ kicks[-1]) > 0.99
    assert abs(kicks[0] @ kicks[1]) < 0.9  # two seeds, two directions (a fixed LAPACK vector would give 1)


def test_two_seeds_go_down_different_branches_of_ideal_bcc():
    ends = []
    for seed in (0, 1):
        r = run(Config().with_overrides(SADDLE + [f"packing.seed={seed}", "output.identify=false"]), write=False)
        assert r.summary["kicks"] >= 1 and r.summary["converged"] and r.summary["stability"]["stable"]
        assert r.summary["as_stopped"]["step"] == 1796
        ends.append(r)
    a, b = ends
    d = a.state.positions[np.argsort(a.state.ids)] - b.state.positions[np.argsort(b.state.ids)]
    d -= np.round(d / a.state.lengths) * a.state.lengths
    assert np.abs(d).max() > 0.05 * a.config.material.radius  # not the same end state
    # same phase: equal enthalpy per bead at the goal pressure, E + sigma0 v / phi, which is stationary in the
    # volume, so the controller's stress tolerance (|sigma / sigma0 - 1| < 1e-3, which moves the energy alone
    # by up to ~(5/3) 1e-3 each way: 1.6e-3 apart for these two seeds) enters only at second order
    assert a.summary["enthalpy_per_bead"] == pytest.approx(b.summary["enthalpy_per_bead"], rel=1e-6)


def test_floor_decides_what_is_negative(saddle):
    box, pos = saddle.state.lengths, saddle.state.positions
    m = saddle.material
    low = stability.certify(box, pos, m.radius, m.k, saddle.goal)
    lam = -low.relative[0]
    assert not low.stable and low.floor == stability.NEGATIVE_TOL
    high = stability.certify(box, pos, m.radius, m.k, saddle.goal, floor=2 * lam)
    assert high.stable and high.negative_modes == 0 and high.floor == 2 * lam
    assert stability.resolvable_floor(1e-3) == 1e-3 and stability.resolvable_floor(1e-12) == stability.NEGATIVE_TOL
    assert stability.resolvable_floor(float("nan")) == 1.0


def test_relaxation_reaches_the_target_on_a_stable_state_and_stops_on_a_runaway(saddle):
    r = run(Config().with_overrides(["packing.cells=2", "output.identify=false"]), write=False)
    sim = Simulation.from_arrays(r.config, r.state.lengths.copy(), r.state.positions, r.config.material,
                                 r.config.loading.controller())
    box, pos, info = sim.relaxed()
    assert info["ending"] == "converged" and info["unbalanced"] < 1e-8 < info["unbalanced_before"]
    assert np.array_equal(box, r.state.lengths)  # at fixed cell
    assert r.summary["stability"]["relaxation"]["ending"] == "converged"
    # a seeded saddle (the exact lattice plus 1e-6 R) runs away at fixed cell: the best state is kept
    cfg = Config().with_overrides(SADDLE[:1] + SADDLE[2:])
    s2 = Simulation.from_config(cfg)
    s2.advance(100_000)
    _, _, info = s2.relaxed(max_steps=20_000)
    assert info["ending"] == "runaway" and info["unbalanced"] <= info["unbalanced_before"]


def test_summary_and_checkpoint_keep_the_as_stopped_state(tmp_path, monkeypatch):
    out = tmp_path / "r"
    cfg = Config().with_overrides(SADDLE + ["output.checkpoint_every=3000"])
    # stop the run right after the first checkpoint past the kick, then resume it
    from beadpress.engine import writers

    real = writers.CheckpointWriter.save
    calls = []

    def save(self, run_, done=False):
        real(self, run_, done)
        calls.append(run_.step)
        if run_.sim.kicks and len(calls) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(writers.CheckpointWriter, "save", save)
    with pytest.raises(KeyboardInterrupt):
        run(cfg, out=out)
    monkeypatch.setattr(writers.CheckpointWriter, "save", real)
    r = resume(out)
    a = json.loads((out / "summary.json").read_text())["as_stopped"]
    assert a["step"] == 1796 and a["phase"] == "defect-free bcc" and r.summary["kicks"] >= 1
    assert a["phi"] == pytest.approx(0.70805, abs=1e-4) and r.summary["phase"] != a["phase"]


def test_sigterm_during_the_certificate_ends_at_once_with_a_checkpoint(tmp_path, monkeypatch):
    """A signal while the converged state is being certified (stepping is over) interrupts the certificate at
    once with a checkpoint that says so; --resume certifies again and finishes without stepping."""
    import os
    import signal
    import time

    from beadpress.engine import simulate
    from beadpress.engine.checkpoint import load

    out = tmp_path / "r"
    cfg = Config().with_overrides(["packing.cells=2", "output.checkpoint_every=0", "output.identify=false"])
    real = simulate.Simulation.certify
    t = {}

    def slow_certify(self):
        t["sent"] = time.perf_counter()
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(300):  # a certificate that would take 30 s
            time.sleep(0.1)
        return real(self)

    monkeypatch.setattr(simulate.Simulation, "certify", slow_certify)
    with pytest.raises(simulate.Interrupted) as e:
        run(cfg, out=out)
    assert time.perf_counter() - t["sent"] < 5 and e.value.signum == signal.SIGTERM
    ck = load(out / "checkpoint.npz")
    assert ck.pending_certificate and ck.as_stopped["step"] == ck.step and not (out / "summary.json").exists()
    monkeypatch.setattr(simulate.Simulation, "certify", real)
    r = resume(out)
    assert r.summary["steps"] == ck.step and r.summary["stability"]["stable"]
    ref = run(cfg, write=False)  # the same as never interrupted
    assert ref.summary["steps"] == ck.step and np.array_equal(ref.state.scaled, r.state.scaled)


def test_wall_time_checkpoints(tmp_path, monkeypatch):
    """output.checkpoint_wall_s: a checkpoint whenever that much wall time has passed (at a sample), beside the
    step-based ones; 0: none but the one written when stepping ends."""
    from beadpress.engine import writers

    real = writers.CheckpointWriter.save
    for wall_s, many in ((1e-6, True), (0.0, False)):
        steps = []

        def save(self, run_, done=False, steps=steps):
            steps.append((run_.step, done))
            real(self, run_, done)

        monkeypatch.setattr(writers.CheckpointWriter, "save", save)
        cfg = Config().with_overrides(["packing.cells=2", "output.checkpoint_every=0", "output.identify=false",
                                       "output.stability=false", f"output.checkpoint_wall_s={wall_s}"])
        r = run(cfg, out=tmp_path / f"r{wall_s}")
        timed = [s for s, done in steps if not done]
        assert (len(timed) > 10) == many and all(s % cfg.output.sample_every == 0 for s in timed)
        assert (r.summary["steps"], True) in steps  # the checkpoint of the end of stepping


def test_a_decisive_certificate_is_kept_at_the_first_stage_and_an_undecided_one_relaxed_on(saddle, monkeypatch):
    from beadpress.engine import simulate

    # stable end state of BCC 2^3: certified at the first stage, and the same verdict and negative count as the
    # certificate of the fully relaxed copy, with the lowest eigenvalue to within the floor
    r = run(Config().with_overrides(["packing.cells=2", "output.identify=false"]), write=False)
    sim = Simulation.from_arrays(r.config, r.state.lengths.copy(), r.state.positions, r.config.material,
                                 r.config.loading.controller())
    staged = sim.certify()
    box, pos, info = sim.relaxed()
    m = sim.material
    full = stability.certify(box, pos, m.radius, m.k, sim.goal, floor=stability.resolvable_floor(info["unbalanced"]))
    assert staged.relaxation["unbalanced"] <= simulate.RELAX_STAGE
    assert (staged.stable, staged.negative_modes) == (full.stable, full.negative_modes)
    assert abs(staged.relative[0] - full.relative[0]) <= staged.floor
    if staged.relaxation["unbalanced"] > simulate.RELAX_TARGET:
        assert simulate._decisive(staged) and staged.relaxation["steps"] < info["steps"]
    # with a margin no certificate meets, the relaxation goes on to the target within the same budget
    monkeypatch.setattr(simulate, "RELAX_MARGIN", 1e300)
    again = sim.certify()
    assert again.relaxation["unbalanced"] <= simulate.RELAX_TARGET or again.relaxation["ending"] != "converged"
    assert again.relaxation["steps"] == info["steps"] and (again.stable, again.negative_modes) == (
        full.stable, full.negative_modes)


def test_decisive_means_no_eigenvalue_near_zero_but_exact_zero_modes():
    from beadpress.engine.simulate import _decisive

    def cert(rel, floor=1e-5):
        neg = int((np.asarray(rel) < -floor).sum())
        return stability.Certificate(stable=neg == 0, lowest=list(rel), relative=list(rel), scale=1.0,
                                     negative_modes=neg, negative_modes_complete=True, zero_modes=0,
                                     wave_vector=[0, 0, 0], wave_vector_per_m=[0.0] * 3, strain_fraction=0.0,
                                     strain_direction=[0.0] * 3, goal=[-1.0] * 3, dof=9, method="", floor=floor)

    assert _decisive(cert([2e-4, 3e-4, 1e-3]))  # clearly stable
    assert _decisive(cert([-2e-3, 1e-12, 5e-4]))  # clearly one negative mode, an exact zero mode
    assert not _decisive(cert([5e-5, 3e-4]))  # within 10 x the floor: might change sign on relaxing
    assert not _decisive(cert([-5e-5, 3e-4]))
    assert not _decisive(cert([-1e-3, -1e-3]))  # every reported one negative: the rest are not seen
