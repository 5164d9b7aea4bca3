"""The run loop: builds the packing from a config and drives the compiled step kernel in chunks.

Python only orchestrates: between kernel calls it rebuilds the pair list, records samples and frames, and
updates the progress bar.  ``run(config, out=None) -> Result`` is the API behind ``beadpress run``.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from beadpress import io as bio
from beadpress import lattice as blat
from beadpress._kernels import engine as _k
from beadpress.config import Config, ConfigError
from beadpress.contact import Hertz
from beadpress.controller import PeriTriax
from beadpress.integrator import time_step
from beadpress.neighbor import PairList
from beadpress.observables import COLUMNS, evaluate, sample
from beadpress.state import State

#: Below this many beads one thread chunk is used (the parallel split costs more than it gains).
PARALLEL_MIN_BEADS = 4000
#: Numerical-failure thresholds: overlap above this fraction of R is a blow-up.
MAX_OVERLAP_OVER_R = 0.2


class SimulationError(RuntimeError):
    """The run blew up (NaN, overlap > 0.2 R, collapsed cell); the message says how to fix it."""


@dataclass
class Result:
    """Outcome of a run: ``summary`` (the summary.json dict), ``samples`` (list of timeseries rows),
    ``state`` (final State), ``config``, ``outdir`` (Path or None)."""

    summary: dict
    samples: list
    state: State
    config: Config
    outdir: Path | None = None

    @property
    def converged(self) -> bool:
        return bool(self.summary["converged"])

    def __getitem__(self, key):
        return self.summary[key]


@dataclass
class Simulation:
    """A packing, its material, controller and time step, advanced by :meth:`advance`."""

    config: Config
    state: State
    material: Hertz
    controller: PeriTriax
    dt: float
    threads: int = 1
    pairs: PairList | None = None
    rebuilds: int = 0
    timers: dict = field(default_factory=lambda: {"rebuild": 0.0, "steps": 0.0, "sample": 0.0})

    @classmethod
    def from_config(cls, config: Config) -> "Simulation":
        p, m, ld = config.packing, config.material, config.loading
        box, pos = blat.build(p.lattice, p.cells, m.radius, perturbation=p.perturbation, seed=p.seed, x=p.ci16_x)
        mat = Hertz(m.radius, m.young, m.poisson, m.density)
        ctrl = PeriTriax.triaxial(ld.sigma0, ld.dsigma, max_strain_rate=ld.max_strain_rate,
                                  rel_stress_tol=ld.rel_stress_tol, abs_stress_tol=ld.abs_stress_tol,
                                  max_unbalanced=ld.max_unbalanced, grow_damping=ld.grow_damping,
                                  global_update=ld.global_update)
        return cls.from_arrays(config, box, pos, mat, ctrl)

    @classmethod
    def from_arrays(cls, config: Config, box, positions, material: Hertz, controller: PeriTriax) -> "Simulation":
        state = State.from_positions(box, positions)
        dt = time_step(material.radius, material.young, material.density, config.loading.dt_factor)
        K = state.scaled.shape[0]
        want = config.engine.threads or numba.config.NUMBA_NUM_THREADS
        want = min(want, numba.config.NUMBA_NUM_THREADS)
        threads = want if K >= PARALLEL_MIN_BEADS else 1
        numba.set_num_threads(max(1, want))
        sim = cls(config=config, state=state, material=material, controller=controller, dt=dt, threads=threads)
        sim._alloc()
        return sim

    def _alloc(self) -> None:
        K = self.state.scaled.shape[0]
        T = self.threads
        self._fbuf = np.zeros((T, K, 3))
        self._acc = np.zeros((T, _k.NACC))
        self._tot = np.zeros(_k.NACC)
        self._cpar = self.controller.parameters()
        R = self.material.radius
        self.rlist = 2.0 * R + self.config.engine.skin * R
        t0 = time.perf_counter()
        self.pairs = PairList.build(self.state.scaled, self.state.lengths, self.rlist)
        self.timers["rebuild"] += time.perf_counter() - t0

    @property
    def beads(self) -> int:
        return int(self.state.scaled.shape[0])

    def forces(self):
        """Force pass at the current state (ForcePass: forces, energy, virial, ...)."""
        pl = self.pairs
        m = self.material
        return evaluate(self.state.lengths, self.state.scaled, m.radius, m.k, m.kso, pairs=(pl.i, pl.j, pl.shift))

    def sample(self) -> dict:
        t0 = time.perf_counter()
        row = sample(self.state, self.forces(), self.material.radius, self.config.loading.sigma0,
                     self.material.mass)
        self.timers["sample"] += time.perf_counter() - t0
        return row

    def advance(self, nsteps: int) -> int:
        """Run up to ``nsteps`` steps (rebuilding the pair list as needed).  Returns the status code
        (CHUNK_DONE or CONVERGED); raises SimulationError on numerical failure."""
        st = self.state
        m = self.material
        left = nsteps
        while left > 0:
            pl = self.pairs
            t0 = time.perf_counter()
            kernel = (_k.PARALLEL if self.threads > 1 else _k.SERIAL)["run_chunk"]
            status, done = kernel(
                st.scaled, st.velocity, self._fbuf, self._acc, self._tot, pl.drift, pl.i, pl.j, pl.shift, st.lengths, st.reference, pl.lengths, pl.rlist, m.radius, m.k, m.kso, m.mass, self.dt,
                self.config.loading.damping, self._cpar, st.controller, st.step, left,
                MAX_OVERLAP_OVER_R * m.radius, self.min_cell)
            self.timers["steps"] += time.perf_counter() - t0
            st.step += int(done)
            st.time += int(done) * self.dt
            left -= int(done)
            if status == _k.REBUILD:
                t0 = time.perf_counter()
                pl.rebuild(st.scaled, st.lengths)
                self.rebuilds += 1
                self.timers["rebuild"] += time.perf_counter() - t0
                continue
            if status in (_k.FAIL_NAN, _k.FAIL_OVERLAP, _k.FAIL_CELL):
                raise SimulationError(self._failure_message(status))
            return int(status)
        return _k.CHUNK_DONE

    @property
    def min_cell(self) -> float:
        """Smallest cell edge accepted: half the initial smallest edge (strains of -70 % mean a blow-up)."""
        return 0.5 * float(self.state.reference.min())

    def _failure_message(self, status: int) -> str:
        what = {_k.FAIL_NAN: "a position or velocity became NaN/inf",
                _k.FAIL_OVERLAP: f"an overlap exceeded {MAX_OVERLAP_OVER_R:g} R",
                _k.FAIL_CELL: "the cell collapsed to under half its initial size"}[status]
        return (f"numerical failure at step {self.state.step}: {what}. Likely cause: the time step is too "
                f"large for the contact stiffness (dt_factor = {self.config.loading.dt_factor:g}) or the "
                "stress is too high; fix: lower loading.dt_factor (e.g. 0.25) or loading.max_strain_rate.")


def default_outdir(config: Config) -> Path:
    p = config.packing
    nx, ny, nz = p.cells
    return Path("runs") / f"{p.lattice}_{nx}x{ny}x{nz}_ds{config.loading.dsigma:g}_seed{p.seed}"


def prepare_outdir(out: Path, config: Config) -> None:
    """Create ``out``; refuse (ConfigError) a directory that holds a different run or cannot be written."""
    out = Path(out)
    cfgfile = out / "config.toml"
    if cfgfile.exists():
        try:
            old = Config.from_toml(cfgfile).to_dict()
        except ConfigError:
            old = None
        if old != config.to_dict():
            raise ConfigError(f"output directory {str(out)!r} already holds a different run "
                              "(its config.toml differs); choose another --out or remove it")
    elif out.exists() and not out.is_dir():
        raise ConfigError(f"output directory {str(out)!r} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"output directory {str(out)!r} is not writable: {e.strerror}") from None
    for name in ("summary.json", "timeseries.csv", "final.extxyz", "trajectory.extxyz"):
        (out / name).unlink(missing_ok=True)


def run(config: Config | None = None, out=None, progress: bool = False, write: bool = True) -> Result:
    """Run one compression to convergence (or ``loading.max_steps``).

    ``out``: run directory (default :func:`default_outdir`); ``write=False`` keeps everything in memory.
    Returns a :class:`Result`; raises ConfigError on bad input and SimulationError on blow-up.
    """
    config = config or Config()
    outdir = Path(out) if out is not None else default_outdir(config)
    if write:
        prepare_outdir(outdir, config)
        bio.write_toml(outdir / "config.toml", config.to_dict())
    sim = Simulation.from_config(config)
    ld, o = config.loading, config.output
    samples = []
    ts = bio.TimeSeries(outdir / "timeseries.csv", COLUMNS) if write else None
    traj = open(outdir / "trajectory.extxyz", "w") if (write and o.frame_every) else None
    bar = _Progress(ld.max_steps, sim.beads) if progress else None

    def record():
        row = sim.sample()
        samples.append(row)
        if ts:
            ts.write(row)
        if bar:
            bar.update(row)
        return row

    wall0 = time.perf_counter()
    status = _k.CHUNK_DONE
    try:
        record()
        while sim.state.step < ld.max_steps and status != _k.CONVERGED:
            step = sim.state.step
            nxt = min(ld.max_steps, (step // o.sample_every + 1) * o.sample_every)
            if o.frame_every:
                nxt = min(nxt, (step // o.frame_every + 1) * o.frame_every)
            status = sim.advance(nxt - step)
            if sim.state.step % o.sample_every == 0 and status != _k.CONVERGED:
                record()
            if traj and sim.state.step % o.frame_every == 0:
                traj.write(_frame(sim))
                traj.flush()
        wall = time.perf_counter() - wall0
        final = samples[-1] if samples[-1]["step"] == sim.state.step else record()
    finally:
        if bar:
            bar.close()
        if ts:
            ts.close()
        if traj:
            traj.close()
    converged = status == _k.CONVERGED
    summary = _summary(sim, final, converged, wall)
    if o.identify:
        from beadpress.structure import phase_summary

        summary["phase"], summary["phase_fractions"] = phase_summary(sim.state.lengths, sim.state.positions)
    if write:
        bio.atomic_write(outdir / "final.extxyz", _frame(sim))
        bio.write_json(outdir / "summary.json", summary)
    return Result(summary=summary, samples=samples, state=sim.state, config=config,
                  outdir=outdir if write else None)


def _frame(sim: Simulation) -> str:
    st = sim.state
    fp = sim.forces()
    affine = st.strain_rate * st.positions
    return bio.extxyz_frame(st.lengths, st.positions, st.velocity + affine, fp.forces, sim.material.radius,
                            comment=f"step={st.step} time={st.time:.17g}")


def _summary(sim: Simulation, final: dict, converged: bool, wall: float) -> dict:
    c = sim.config
    st = sim.state
    steps = st.step
    return dict(
        lattice=c.packing.lattice, cells=list(c.packing.cells), beads=sim.beads, dsigma=c.loading.dsigma,
        seed=c.packing.seed, steps=steps, converged=converged,
        status="converged" if converged else "not converged (max_steps reached)",
        phi=final["phi"], energy_per_bead=final["energy_per_bead"],
        enthalpy_per_bead=final["enthalpy_per_bead"],
        stress=[final["sxx"], final["syy"], final["szz"]],
        stress_offdiag=[final["syz"], final["sxz"], final["sxy"]],
        strain=[final["ex"], final["ey"], final["ez"]], unbalanced=final["unbalanced"],
        coordination=final["coordination"], max_overlap_over_R=final["max_overlap_over_R"],
        kinetic_per_bead=final["kinetic_per_bead"], dt=sim.dt, time=st.time, wall_s=wall,
        bead_steps_per_s=sim.beads * steps / wall if wall > 0 else 0.0, threads=sim.threads,
        pair_list_builds=sim.rebuilds + 1, version=_version(),
    )


def _version() -> str:
    from beadpress import __version__
    return __version__


class _Progress:
    """Rich progress bar on a terminal: steps, phi, stresses, unbalanced force, bead-steps/s."""

    def __init__(self, total: int, beads: int):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.beads = beads
        self.t0 = time.perf_counter()
        self.p = Progress(TextColumn("step {task.completed}"), BarColumn(), TextColumn("{task.fields[info]}"),
                          TimeElapsedColumn(), transient=False)
        self.p.start()
        self.task = self.p.add_task("run", total=total, info="")

    def update(self, row: dict) -> None:
        el = max(time.perf_counter() - self.t0, 1e-9)
        info = (f"phi={row['phi']:.5f} s=({row['sxx']:.3g},{row['syy']:.3g},{row['szz']:.3g}) Pa "
                f"unb={row['unbalanced']:.2g} {self.beads * row['step'] / el:.3g} bead-steps/s")
        self.p.update(self.task, completed=row["step"], info=info)

    def close(self) -> None:
        self.p.stop()
