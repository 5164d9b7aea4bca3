"""The run loop: outputs, determinism, every cell size, failure detection."""

import json

import numpy as np
import pytest

import beadpress
from beadpress.engine.config import Config
from beadpress.engine.contact import Hertz
from beadpress.engine.simulate import Simulation, SimulationError, run
from beadpress.engine.writers import Periodic, Writer

SUMMARY_KEYS = {"lattice", "cells", "beads", "steps", "converged", "phi", "energy_per_bead", "enthalpy_per_bead",
                "stress", "strain", "unbalanced", "wall_s", "cpu_s", "bead_steps_per_s"}


def test_default_run_writes_a_complete_directory(tmp_path):
    cfg = Config().with_overrides(["packing.cells=2", "output.frame_every=5000"])
    res = beadpress.run(cfg, out=tmp_path / "r")
    d = tmp_path / "r"
    summary = json.loads((d / "summary.json").read_text())
    assert set(summary) >= SUMMARY_KEYS
    assert summary["converged"] and summary["beads"] == 16
    assert summary["phase"] == "defect-free cI16"  # BCC N=2 at 1e-3 Y collapses to cI16 (as in YADE)
    assert summary["phase_fractions"]["ci16"] > 0.99
    assert Config.from_toml(d / "config.toml") == cfg
    import ase.io

    final = ase.io.read(d / "final.extxyz")
    assert len(final) == 16 and np.allclose(final.cell.lengths(), np.exp(summary["strain"]) * 4 * 0.02 / 3**0.5)
    assert {"velo", "forces", "radius"} <= set(final.arrays) | set(final.calc.results if final.calc else {})
    frames = ase.io.read(d / "trajectory.extxyz", index=":")
    # a frame at step 0, then every 5000 steps, and the final state
    assert len(frames) == summary["steps"] // 5000 + 1 + (summary["steps"] % 5000 != 0)
    assert frames[0].info["step"] == 0 and frames[-1].info["step"] == summary["steps"]
    lines = (d / "timeseries.csv").read_text().splitlines()
    header = lines[0].split(",")
    for col in ("step", "sxx", "syy", "szz", "ex", "volume", "energy_per_bead", "phi", "enthalpy_per_bead",
                "unbalanced", "coordination", "max_overlap_over_R", "kinetic_per_bead"):
        assert col in header
    last = dict(zip(header, map(float, lines[-1].split(","))))
    assert last["step"] == summary["steps"] and last["phi"] == summary["phi"]
    assert res.summary == summary


def test_same_seed_same_result_other_seed_differs():
    cfg = Config().with_overrides(["packing.cells=2", "packing.perturbation=1e-3", "packing.seed=4"])
    a = run(cfg, write=False).summary
    b = run(cfg, write=False).summary
    c = run(cfg.with_overrides(["packing.seed=5"]), write=False).summary
    drop = {"wall_s", "cpu_s", "bead_steps_per_s", "provenance"}  # provenance holds the date
    assert {k: v for k, v in a.items() if k not in drop} == {k: v for k, v in b.items() if k not in drop}
    assert a["energy_per_bead"] != c["energy_per_bead"]


@pytest.mark.parametrize("lattice", ["sc", "bcc"])
def test_smallest_cells_run(lattice):
    # N = 2: the same neighbour through several images (YADE refuses SC N = 2)
    s = run(Config().with_overrides([f"packing.lattice='{lattice}'", "packing.cells=2"]), write=False).summary
    assert s["converged"]
    np.testing.assert_allclose(s["stress"], -1e6, rtol=1.1e-3)
    # N = 1: a bead touches its own images.  YADE's controller gain scales with the cell size and at N = 1
    # it ends in a limit cycle within ~2 % of the goal instead of converging (docs/validation.md)
    s = run(Config().with_overrides([f"packing.lattice='{lattice}'", "packing.cells=1",
                                     "loading.max_steps=100000"]), write=False).summary
    assert s["coordination"] == {"sc": 6, "bcc": 8}[lattice]
    np.testing.assert_allclose(s["stress"], -1e6, rtol=0.03)  # seen: within 0.3 % (sc), 1.7 % (bcc)


def test_sc_exact_lattice_stays_affine_and_matches_hertz():
    # the exact SC lattice keeps its symmetry to the goal (as in YADE), but it is unstable there: with
    # on_unstable = "stop" the run ends as "unstable" rather than "converged" (the default kicks it)
    s = run(Config().with_overrides(["packing.lattice='sc'", "packing.cells=3", "packing.perturbation=0.0",
                                     "loading.on_unstable='stop'"]), write=False).summary
    assert s["status"].startswith("unstable") and not s["converged"] and s["unstable"]
    assert s["stability"]["negative_modes"] > 0
    m = beadpress.engine.contact.Hertz()
    a = 2 * m.radius * np.exp(s["strain"][0])
    delta = 2 * m.radius - a
    assert s["energy_per_bead"] == pytest.approx(3 * m.energy(delta), rel=1e-9)
    assert s["stress"][0] == pytest.approx(-m.force(delta) * a / a**3, rel=1e-9)
    assert s["coordination"] == 6


def test_blow_up_is_caught_with_a_clear_message():
    sim = Simulation.from_config(Config().with_overrides(["packing.cells=2"]))
    sim.state.velocity[3, 0] = np.nan
    with pytest.raises(SimulationError, match="NaN.*dt_factor"):
        sim.advance(10)
    from beadpress.engine.contact import Hertz
    from beadpress.engine.controller import PeriTriax
    from beadpress.engine.lattice import build

    box, x = build("bcc", 2, 0.01)
    x[1] = x[0] + 0.005  # two beads almost on top of each other
    sim = Simulation.from_arrays(Config(), box, x, Hertz(), PeriTriax.triaxial(1e6))
    with pytest.raises(SimulationError, match="overlap exceeded 0.2 R"):
        sim.advance(10)


def test_spatial_sort_keeps_identities_and_physics():
    from beadpress.engine.simulate import SORT_MIN_BEADS

    cfg = Config().with_overrides(["packing.cells=13", "packing.perturbation=1e-2", "output.identify=false"])
    sim = Simulation.from_config(cfg)
    assert sim.beads >= SORT_MIN_BEADS
    x0 = sim.state.positions[np.argsort(sim.state.ids)]  # by original index (a lattice is stepped site by site)
    e0 = sim.forces().energy
    frame0 = sim.frame()
    sim.state.scaled[:] = sim.state.scaled[::-1]  # scramble, as if beads had wandered
    sim.state.velocity[:] = sim.state.velocity[::-1]
    sim.state.ids[:] = sim.state.ids[::-1]
    sim._sort_beads()
    sim.pairs.rebuild(sim.state.scaled, sim.state.lengths)
    ids = sim.state.ids
    assert sorted(ids.tolist()) == list(range(sim.beads)) and not np.array_equal(ids, np.arange(sim.beads)[::-1])
    np.testing.assert_array_equal(sim.state.positions, x0[ids])
    assert sim.forces().energy == pytest.approx(e0, rel=1e-12)
    # files are written in the original bead order (forces equal up to the changed summation order)
    rows0 = [ln.split() for ln in frame0.splitlines()[2:]]
    rows1 = [ln.split() for ln in sim.frame().splitlines()[2:]]
    assert [r[:7] for r in rows0] == [r[:7] for r in rows1]
    f0 = np.array([r[7:10] for r in rows0], float)
    np.testing.assert_allclose(np.array([r[7:10] for r in rows1], float), f0, atol=1e-9 * np.abs(f0).max())
    sim.advance(200)  # and the engine runs on the re-sorted arrays


def test_files_hold_non_affine_velocities_that_ase_reads(tmp_path):
    """final.extxyz: ASE's velocities (momenta / masses) give summary.json's kinetic energy, and carry no
    affine gradient across the cell (the cell's homothetic motion is in the header's strain_rate)."""
    import ase.io

    s = run(Config().with_overrides(["packing.cells=2", "output.identify=false"]), out=tmp_path / "r").summary
    a = ase.io.read(tmp_path / "r" / "final.extxyz")
    v, m = a.get_velocities(), a.get_masses()
    assert np.allclose(m, Hertz().mass)
    ke = 0.5 * (m[:, None] * v**2).sum() / len(a)
    assert ke == pytest.approx(s["kinetic_per_bead"], rel=0.01)
    x = a.get_positions()
    rate = np.array([float(w) for w in str(a.info["strain_rate"]).split()]) if isinstance(a.info["strain_rate"], str) \
        else np.asarray(a.info["strain_rate"], float)
    L = a.cell.lengths()
    for ax in range(3):
        slope = np.polyfit(x[:, ax], v[:, ax], 1)[0]
        affine = abs(rate[ax]) * L[ax]  # what an absolute velocity would change by across the cell
        assert abs(slope) * L[ax] < max(0.1 * affine, 10 * np.abs(v[:, ax]).max())
        assert affine > 100 * np.abs(v).max()  # so the test can tell the two apart


def test_python_api_result_dataframe_atoms_and_load(tmp_path):
    from beadpress.engine.config import Loading, Packing

    res = beadpress.run(beadpress.Config(packing=Packing(cells=2), loading=Loading(max_steps=40000)),
                        out=tmp_path / "r")
    df = res.timeseries
    assert list(df["step"]) == [r["step"] for r in res.samples] and df["phi"].iloc[-1] == res["phi"]
    a = res.atoms()
    assert len(a) == 16 and np.allclose(a.cell.lengths(), res.state.lengths)
    back = beadpress.load(tmp_path / "r")
    assert back.summary == res.summary and len(back.samples) == len(res.samples)
    assert back.timeseries["sxx"].tolist() == df["sxx"].tolist()
    np.testing.assert_allclose(np.sort(back.state.positions, axis=0), np.sort(res.state.positions, axis=0),
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(back.state.strain, res.state.strain, atol=1e-12)
    with pytest.raises(beadpress.ConfigError):
        beadpress.load(tmp_path)


class _SigintAt(Writer):
    """A writer that sends this process SIGINT once, at ``step`` (the run then checkpoints and stops)."""

    def __init__(self, step):
        self.trigger, self.step_at = Periodic(step), step

    def write(self, run):
        import signal

        if run.step == self.step_at:
            signal.raise_signal(signal.SIGINT)


@pytest.mark.parametrize("fmt", ["gsd", "lammps-dump", "extxyz"])
def test_trajectory_formats_and_their_resume(tmp_path, fmt):
    import gsd.hoomd

    from beadpress.engine.simulate import Interrupted, resume
    from beadpress.engine.writers import TRAJECTORY_FORMATS, default_writers

    cfg = Config().with_overrides(["packing.cells=2", "output.frame_every=3000", f"output.trajectory_format='{fmt}'",
                                   "output.identify=false"])
    name = "trajectory" + TRAJECTORY_FORMATS[fmt]

    def frames(path):
        if fmt == "gsd":
            with gsd.hoomd.open(str(path), "r") as t:
                return [(int(f.configuration.step), f.particles.position.tobytes()) for f in t]
        text = path.read_text()
        key = "ITEM: TIMESTEP\n" if fmt == "lammps-dump" else "step="
        return [blk.split()[0] for blk in text.split(key)[1:]], text

    ref = run(cfg, out=tmp_path / "ref").summary
    want = frames(tmp_path / "ref" / name)
    n = len(want) if fmt == "gsd" else len(want[0])
    assert n == ref["steps"] // 3000 + 1 + (ref["steps"] % 3000 != 0)  # ... and the final state
    assert (want[-1][0] if fmt == "gsd" else int(want[0][-1])) == ref["steps"]
    if fmt == "gsd":  # HOOMD's log/ quantities of every frame; the last one's are the summary's
        with gsd.hoomd.open(str(tmp_path / "ref" / name), "r") as t:
            log = t[-1].log
            assert [int(f.log["beadpress/step"][0]) for f in t] == [s for s, _ in want]
        assert np.allclose(log["beadpress/stress"][:3], ref["stress"], rtol=1e-12)
        assert np.allclose(log["beadpress/stress"][3:], ref["stress_offdiag"], rtol=1e-12, atol=1e-9)
        assert log["beadpress/energy_per_bead"][0] == ref["energy_per_bead"] and log["beadpress/phi"][0] == ref["phi"]
    d = tmp_path / "cut"
    w = default_writers(cfg, d, 16, False)
    w.insert(0, _SigintAt(9000))
    with pytest.raises(Interrupted):
        run(cfg, out=d, writers=w)
    resume(d)
    assert frames(d / name) == want


def test_eta_extrapolates_the_stress_error_and_is_unknown_when_it_cannot_be():
    from beadpress.engine.writers import Eta

    eta = Eta(tol=1e-3, max_steps=10_000)
    assert eta.update(0, 0.0, 0.5) is None  # one sample: no rate yet
    # the error falls by 0.1 per 1000 steps, at 1 s per 1000 steps: (0.4 - 1e-3) / 1e-4 steps = 3.99 s
    assert eta.update(1000, 1.0, 0.4) == pytest.approx(3.99)
    # oldest to newest: 0.05 per 2000 steps; (0.45 - 1e-3) / 2.5e-5 = 17 960 steps, capped at the 8000 left: 8 s
    assert eta.update(2000, 2.0, 0.45) == pytest.approx(8.0)
    assert Eta(1e-3, 2500).update(0, 0.0, 0.5) is None
    capped = Eta(1e-3, 2500)
    capped.update(0, 0.0, 0.5)
    assert capped.update(1000, 1.0, 0.4) == pytest.approx(1.5)  # at most the 1500 steps to max_steps
    rising = Eta(1e-3, 10_000)
    rising.update(0, 0.0, 0.1)
    assert rising.update(1000, 1.0, 0.2) is None  # a collapse: the error grows
    done = Eta(1e-3, 10_000)
    done.update(0, 0.0, 0.1)
    assert done.update(1000, 1.0, 5e-4) is None  # within tolerance: the unbalanced force's decay is unknown


def test_writers_are_told_each_phase_of_the_run_loop(tmp_path):
    class Phases(Writer):
        def __init__(self):
            self.seen = []

        def phase(self, run, name):
            self.seen.append((run.step, name))

    w = Phases()
    res = run(Config().with_overrides(["packing.cells=2"]), writers=[w], out=tmp_path / "r")
    steps = {s for s, _ in w.seen}
    assert [n for _, n in w.seen][-2:] == ["certifying stability", "identifying the structure"]
    assert steps == {res.summary["steps"]} or any(n.startswith("unstable") for _, n in w.seen)


def test_a_kick_is_a_phase_writers_see():
    class Phases(Writer):
        seen: list = []

        def phase(self, run, name):
            self.seen.append(name)

    w = Phases()
    cfg = Config().with_overrides(["packing.cells=2", "packing.perturbation=0.0", "output.identify=false"])
    s = run(cfg, write=False, writers=[w]).summary
    kicks = [n for n in w.seen if "kick" in n]
    assert s["kicks"] >= 1 and len(kicks) == s["kicks"] and kicks[0].endswith(f"kick 1/{cfg.loading.max_kicks}")


def test_library_errors_name_no_command_line_flags(tmp_path):
    from beadpress.engine.config import ConfigError
    from beadpress.engine.simulate import resume

    for call in (lambda: beadpress.load(tmp_path / "nothere"), lambda: resume(tmp_path / "nothere")):
        with pytest.raises(ConfigError) as ei:
            call()
        assert "not a run directory" in str(ei.value) and "--" not in str(ei.value)


def test_lattice_start_is_stepped_site_by_site():
    """A BCC start is renumbered site by site (corners, then centres): the pair list then falls into long
    constant-offset runs, and the files keep the original numbering."""
    from beadpress.engine.lattice import build

    cfg = Config().with_overrides(["packing.cells=6", "packing.perturbation=0", "output.identify=false"])
    sim = Simulation.from_config(cfg)
    K = sim.beads
    ids = sim.state.ids
    np.testing.assert_array_equal(ids[: K // 2] % 2, 0)  # the corner sites first ...
    np.testing.assert_array_equal(ids[K // 2:] % 2, 1)  # ... then the centres, each block cell by cell
    assert (np.diff(ids[: K // 2]) > 0).all() and (np.diff(ids[K // 2:]) > 0).all()
    box, x = build("bcc", 6, sim.material.radius)
    np.testing.assert_allclose(sim.state.positions, np.mod(x, box)[ids], atol=1e-15)
    assert sim.pairs.in_runs > 0.7
    rows = [ln.split() for ln in sim.frame().splitlines()[2:]]
    np.testing.assert_allclose(np.array([r[1:4] for r in rows], float), np.mod(x, box), atol=1e-12)
