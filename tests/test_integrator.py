"""Leapfrog: energy conservation without damping in a fixed cell; exact homothety without contacts."""

import json
from pathlib import Path

import numpy as np
import pytest

from beadpress.engine.config import Config
from beadpress.engine.contact import Hertz
from beadpress.engine.controller import PeriTriax
from beadpress.engine.integrator import time_step
from beadpress.engine.lattice import build
from beadpress.engine.simulate import Simulation


def _sim(box, x, controller, damping=0.0, dt_factor=0.2, overrides=()):
    cfg = Config().with_overrides([f"loading.damping={damping}", f"loading.dt_factor={dt_factor}", *overrides])
    return Simulation.from_arrays(cfg, box, x, Hertz(), controller)


def test_dt_is_yades_pwave_times_factor():
    # YADE 2023.02a's own time step for these beads (PWaveTimeStep() x 0.5), stored with its BCC 4^3 run
    yade = json.loads((Path(__file__).parents[1] / "validation" / "yade_reference" / "bcc_N4_ds0.json").read_text())
    assert time_step(0.01, 1e9, 2600.0, 0.5) == pytest.approx(yade["dt"], rel=1e-14)


def test_energy_conserved_without_damping_in_fixed_cell():
    box, x = build("fcc", 2, 0.01)  # FCC: stable under compression (BCC would collapse and heat up)
    box, x = box * 0.98, x * 0.98
    rng = np.random.default_rng(0)
    x = x + rng.normal(scale=2e-4, size=x.shape)  # out of equilibrium: beads oscillate
    sim = _sim(box, x, PeriTriax.fixed_cell())
    m = sim.material.mass
    energies = []
    for _ in range(40):
        sim.advance(49)
        fp = sim.forces()
        # leapfrog velocities are at half steps: the full-step velocity is the mean of the two around it
        u_before = sim.state.velocity.copy()
        sim.advance(1)
        u = 0.5 * (u_before + sim.state.velocity)
        energies.append(fp.energy + 0.5 * m * (u**2).sum())
    e = np.array(energies)
    assert sim.state.lengths.tolist() == (box).tolist()
    kin = 0.5 * m * (sim.state.velocity**2).sum()
    assert kin > 1e-3 * e.mean()  # there is real motion
    assert (e.max() - e.min()) / e.mean() < 5e-3
    # and damping removes it
    sim_d = _sim(box, x, PeriTriax.fixed_cell(), damping=0.9)
    sim_d.advance(2000)
    assert 0.5 * m * (sim_d.state.velocity**2).sum() < 1e-3 * kin


def test_homothetic_cell_motion_keeps_unstressed_lattice_exact():
    box, x = build("fcc", 2, 0.01)
    box, x = box * 1.5, x * 1.5  # no contacts
    ctrl = PeriTriax(goal=(-0.05, 0.02, -0.01), mask=(False, False, False), max_strain_rate=1.0,
                     max_unbalanced=-1.0)
    sim = _sim(box, x, ctrl)
    s0 = sim.state.scaled.copy()
    sim.advance(3000)
    assert not sim.state.velocity.any()
    np.testing.assert_array_equal(sim.state.scaled, s0)
    eps = sim.state.strain
    assert eps[0] < -1e-3 and eps[1] > 1e-3  # the cell did deform
    pos = sim.state.positions
    np.testing.assert_allclose(pos, np.mod(s0, 1.0) * sim.state.lengths, rtol=0, atol=1e-15)


def _kick_reference(s, u, f, Ln, inv_m, dt, damping, mass):
    """The damped leapfrog of one step written out in NumPy (rows (3, K)): Cundall's damping per component,
    a <- a (1 - lambda sign(a (u + dt/2 a))), then u <- u + dt a, s <- s + dt u / L_new."""
    a = f * inv_m
    a = a * (1.0 - damping * np.sign(a * (u + 0.5 * dt * a)))
    v = u + dt * a
    return s + dt * v / Ln[:, None], v, 0.5 * mass * (v**2).sum(), np.sqrt((v**2).sum(axis=0).max())


@pytest.mark.parametrize("parallel,T", [(False, 1), (True, 2), (True, 3)])
def test_kick_drift_matches_reference(parallel, T):
    """The compiled kick (component rows, blocks of KICK_BLOCK beads, one/two/more force buffers) equals the
    NumPy reference, consumes the buffers, and reports the kinetic energy, the largest |u| and a NaN."""
    from beadpress.engine._kernels import engine as _k

    rng = np.random.default_rng(4)
    K = 2 * _k.KICK_BLOCK + 37  # several blocks per thread chunk, a ragged last one
    s, u = rng.random((3, K)), rng.normal(0.0, 1e-3, (3, K))
    fbuf = rng.normal(0.0, 1e-2, (T, 3, K))
    fbuf[:, :, :5] = 0.0  # sign(0) = 0: no damping
    Ln = np.array([0.09, 0.1, 0.11])
    inv_m, dt, damping, mass = 1.0 / 0.0109, 8e-6, 0.9, 0.0109
    want = _kick_reference(s, u, fbuf.sum(axis=0), Ln, inv_m, dt, damping, mass)
    acc = np.zeros((T, _k.NACC))
    _k.variants(parallel=parallel)["kick_drift"](s, u, fbuf, Ln, inv_m, dt, damping, mass, acc, *_k.even_spans(T, K))
    np.testing.assert_allclose(s, want[0], rtol=1e-15, atol=0)
    np.testing.assert_allclose(u, want[1], rtol=1e-13, atol=1e-13 * np.abs(want[1]).max())
    assert not fbuf.any()
    assert acc[:, _k.A_KIN].sum() == pytest.approx(want[2], rel=1e-12)
    assert acc[:, _k.A_DISP].max() == pytest.approx(want[3], rel=1e-14)
    assert not acc[:, _k.A_BAD].any()
    u[1, K - 1] = np.nan  # a NaN in the last thread's chunk is flagged
    _k.variants(parallel=parallel)["kick_drift"](s, u, fbuf, Ln, inv_m, dt, damping, mass, acc, *_k.even_spans(T, K))
    assert acc[T - 1, _k.A_BAD] == 1.0


@pytest.mark.parametrize("T", [1, 2, 3])
def test_kick_spans_cover_every_bead_once(T):
    """The beads each thread kicks (spans where its share of the force pass writes) cover every bead once;
    a lattice stepped site by site splits into a few long spans, about evenly."""
    from beadpress.engine._kernels import engine as _k

    sim = Simulation.from_config(Config().with_overrides(["packing.cells=16", "engine.threads=1"]))
    pl, K = sim.pairs, sim.beads
    assert pl.in_runs > 0.5  # (runs break at the periodic seam: short rows in a small cell)
    spans, sp0 = _k.kick_spans(pl.runs, pl.rest_i, pl.rest_j, K, T)
    assert sp0[0] == 0 and sp0[-1] == len(spans) and (np.diff(sp0) >= 1).all()
    covered = np.zeros(K, int)
    for lo, hi, _ in spans:
        covered[lo:hi] += 1
    assert (covered == 1).all()
    counts = [sum(hi - lo for lo, hi, _ in spans[sp0[t]:sp0[t + 1]]) for t in range(T)]
    assert max(counts) <= 1.25 * K / T
    # a span marked unshared holds only beads that no other thread's share of the force pass touches
    M, P = len(pl.runs), len(pl.rest_i)
    touched = np.zeros((T, K), bool)
    for t in range(T):
        for i0, j0, n in pl.runs[M * t // T:M * (t + 1) // T].astype(np.int64):
            touched[t, i0:i0 + n] = touched[t, j0:j0 + n] = True
        touched[t, pl.rest_i[P * t // T:P * (t + 1) // T]] = True
        touched[t, pl.rest_j[P * t // T:P * (t + 1) // T]] = True
    for t in range(T):
        for lo, hi, shared in spans[sp0[t]:sp0[t + 1]]:
            if not shared:
                assert not np.delete(touched, t, axis=0)[:, lo:hi].any()
    if T > 1:
        assert sum(hi - lo for lo, hi, shared in spans if not shared) > 0.5 * K


def test_pair_list_keeps_its_kick_spans_until_rebuilt():
    """The kick spans are the pair list's, made once per build (and thread and bead count): the same as the
    kernel's function gives, returned again unchanged, and made afresh after a rebuild."""
    from beadpress.engine._kernels import engine as _k

    sim = Simulation.from_config(Config().with_overrides(["packing.cells=16", "engine.threads=1"]))
    pl, K = sim.pairs, sim.beads
    spans, sp0 = pl.kick_spans(2, K)
    ref, ref0 = _k.kick_spans(pl.runs, pl.rest_i, pl.rest_j, K, 2)
    assert np.array_equal(spans, ref) and np.array_equal(sp0, ref0)
    assert pl.kick_spans(2, K)[0] is spans
    assert len(pl.kick_spans(1, K)[0]) == 1  # one thread: one span
    pl.rebuild(sim.state.scaled, sim.state.lengths)
    again = pl.kick_spans(2, K)[0]
    assert again is not spans and np.array_equal(again, _k.kick_spans(pl.runs, pl.rest_i, pl.rest_j, K, 2)[0])


def test_force_buffers_are_zero_after_a_stop_before_the_kick():
    """The kernel's force buffers are zero between calls, also after it stops between a force pass and the
    kick (convergence): the next call adds into them without zeroing them first."""
    sim = Simulation.from_config(Config().with_overrides(["packing.cells=3", "engine.threads=1"]))
    from beadpress.engine._kernels import engine as _k

    assert sim.advance(200_000) == _k.CONVERGED
    assert not sim._work.fbuf.any()
    assert sim.forces().max_overlap > 0.0  # the stop has contacts: the pass left forces there to clear


def test_kick_of_unshared_spans_reads_the_own_buffer():
    """Two threads, spans marked unshared: each thread's beads take their forces from its own buffer alone
    (the other holds zeros there), as the reference with both buffers summed."""
    from beadpress.engine._kernels import engine as _k

    rng = np.random.default_rng(5)
    K = 3000
    s, u = rng.random((3, K)), rng.normal(0.0, 1e-3, (3, K))
    fbuf = np.zeros((2, 3, K))
    fbuf[0, :, 1000:2000] = rng.normal(0.0, 1e-2, (3, 1000))  # thread 0 kicks [1000, 2000) alone
    fbuf[1, :, :1000] = rng.normal(0.0, 1e-2, (3, 1000))  # thread 1 kicks [0, 1000) and [2000, 3000), shared
    fbuf[:, :, 2000:] = rng.normal(0.0, 1e-2, (2, 3, 1000))
    spans = np.array([[1000, 2000, 0], [0, 1000, 0], [2000, 3000, 1]], np.int64)
    sp0 = np.array([0, 1, 3], np.int64)
    Ln = np.array([0.09, 0.1, 0.11])
    args = (1.0 / 0.0109, 8e-6, 0.9, 0.0109)
    want = _kick_reference(s, u, fbuf.sum(axis=0), Ln, *args)
    acc = np.zeros((2, _k.NACC))
    _k.variants(parallel=True)["kick_drift"](s, u, fbuf, Ln, *args, acc, spans, sp0)
    np.testing.assert_allclose(s, want[0], rtol=1e-15, atol=0)
    np.testing.assert_allclose(u, want[1], rtol=1e-13, atol=1e-13 * np.abs(want[1]).max())
    assert not fbuf.any()
