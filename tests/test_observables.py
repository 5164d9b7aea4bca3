"""Love-Weber stress and energy of ideal compressed lattices equal their analytic values."""

import numpy as np
import pytest

from beadpress.engine.contact import Hertz
from beadpress.engine.lattice import build
from beadpress.engine.observables import evaluate, sample
from beadpress.engine.state import State

M = Hertz()
R = M.radius


@pytest.mark.parametrize("lattice,z", [("sc", 6), ("bcc", 8), ("fcc", 12)])
@pytest.mark.parametrize("c", [0.005, 0.02])
def test_ideal_lattice_stress_and_energy(lattice, z, c):
    box, x = build(lattice, 3, R)
    box, x = box * (1 - c), x * (1 - c)
    K = len(x)
    V = box.prod()
    r = 2 * R * (1 - c)
    delta = 2 * R - r
    F = M.k * delta**1.5
    fp = evaluate(box, x / box, R, M.k, M.kso)
    assert fp.contacts == K * z // 2
    sigma = -(K * z / 2) * F * r / (3 * V)  # isotropic: tr(sum f (x) l) / 3
    np.testing.assert_allclose(np.diag(fp.virial / V), sigma, rtol=1e-12)
    off = fp.virial / V - np.diag(np.diag(fp.virial / V))
    assert np.abs(off).max() < 1e-10 * abs(sigma)
    assert fp.energy / K == pytest.approx(z / 2 * 0.4 * M.k * delta**2.5, rel=1e-12)
    assert np.abs(fp.forces).max() < 1e-9 * F
    st = State.from_positions(box, x)
    row = sample(st, fp, R, 1e6, M.mass)
    assert row["phi"] == pytest.approx(K * 4 / 3 * np.pi * R**3 / V, rel=1e-14)
    assert row["coordination"] == z
    assert row["enthalpy_per_bead"] == pytest.approx(row["energy_per_bead"] + 1e6 * V / K, rel=1e-14)
    assert row["max_overlap_over_R"] == pytest.approx(2 * c, rel=1e-9)


def test_enthalpy_is_energy_plus_pressure_times_volume_per_bead():
    """H = E + sigma0 V_c / K from the ideal crystal's own cell (not from phi and V_p) for the reference of
    ``beadpress phases``, as for a run's sample (test_ideal_lattice_stress_and_energy)."""
    from beadpress.study.phases import reference

    sigma0 = 1e6
    ref = reference("fcc", sigma0)
    box0, pos = build("fcc", 2, M.radius)  # the reference's cell (phases._CELLS)
    V = float(np.prod(box0 * np.asarray(ref.scale)))
    assert ref.enthalpy_per_bead == pytest.approx(ref.energy_per_bead + sigma0 * V / len(pos), rel=1e-12)


def test_a_large_simulation_samples_with_the_parallel_pass_equal_to_the_serial_one():
    """Simulation.forces on two threads (the step kernel's runs and rest, in parallel) against the serial pass
    over the whole pair list: the same forces and sums to round-off, on a perturbed, collapsing BCC 14^3."""
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import Simulation

    sim = Simulation.from_config(Config().with_overrides(["packing.cells=14", "packing.perturbation=1e-2",
                                                          "engine.threads=2"]))
    assert sim.threads == 2 and sim.beads >= 4000 and len(sim.pairs.runs)
    sim.advance(300)
    pl = sim.pairs
    fast = sim.forces()
    slow = evaluate(sim.state.lengths, sim.state.scaled, R, M.k, M.kso, pairs=(pl.i, pl.j, pl.shift))
    scale = np.abs(slow.forces).max()
    assert np.abs(fast.forces - slow.forces).max() < 1e-12 * scale
    assert fast.contacts == slow.contacts and fast.max_overlap == slow.max_overlap
    np.testing.assert_allclose(fast.virial, slow.virial, rtol=1e-12)
    for a in ("energy", "sum_contact_force", "sum_net_force"):
        assert getattr(fast, a) == pytest.approx(getattr(slow, a), rel=1e-9), a


def _state_bits(sim):
    st = sim.state
    return st.step, st.scaled.tobytes(), st.velocity.tobytes(), st.lengths.tobytes(), st.controller.tobytes()


def test_a_sample_primes_the_next_step_without_changing_a_number():
    """On two threads a sample's full pass is the kernel's, left in its buffers for the next step: the row is
    Simulation.forces' to the bit, the run goes on bit for bit as one that never samples, and a pass that is
    stale (a lean step next, beads moved after the sample) is thrown away, not used."""
    from beadpress.engine.config import Config
    from beadpress.engine.observables import sample
    from beadpress.engine.simulate import Simulation

    cfg = Config().with_overrides(["packing.cells=13", "packing.perturbation=1e-2", "engine.threads=2"])
    a, b = Simulation.from_config(cfg), Simulation.from_config(cfg)
    assert a.threads == 2 and a.controller.global_update == 5
    for n in (100, 100, 3, 97, 50):  # a sample at step 203: a lean step comes next
        a.advance(n)
        b.advance(n)
        row = a.sample()
        assert a._work.primed[0] == 1
        assert row == sample(a.state, a.forces(), R, cfg.loading.sigma0, a.material.mass)
        assert _state_bits(a) == _state_bits(b)
    a.advance(20)
    b.advance(20)
    assert _state_bits(a) == _state_bits(b) and a._work.primed[0] == 0
    # beads moved after the sample (as a kick does): the primed pass is stale
    a.sample()
    for sim in (a, b):
        sim.state.scaled[7, 1] += 1e-9
    a.advance(30)
    b.advance(30)
    assert _state_bits(a) == _state_bits(b)
