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
