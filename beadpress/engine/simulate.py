"""The run loop: builds the packing from a config and drives the compiled step kernel in chunks.

Python only orchestrates: between kernel calls it rebuilds the pair list, records samples and frames, and
updates the progress bar.  ``run(config, out=None) -> Result`` is the API behind ``beadpress run``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from beadpress import files
from beadpress.engine import io as bio
from beadpress.engine import lattice as blat
from beadpress.engine import limits, rundir
from beadpress.engine import start as bstart
from beadpress.engine._kernels import engine as _k
from beadpress.engine._kernels import layout as _layout
from beadpress.engine.config import MIN_PERTURBATION_OVER_CELL, NOISE_MODELS, Config, ConfigError
from beadpress.engine.contact import Hertz
from beadpress.engine.controller import PeriTriax
from beadpress.engine.integrator import time_step
from beadpress.engine.neighbours import PairList, spatial_sort
from beadpress.engine.observables import evaluate, sample
from beadpress.engine.state import State
from beadpress.engine.writers import Periodic, ProgressWriter, Run, default_writers
from beadpress.errors import BeadpressError
from beadpress.provenance import provenance

#: Below this many beads one thread chunk is used (the parallel split costs more than it gains).
PARALLEL_MIN_BEADS = 4000
#: From this many beads on, beads are re-sorted by spatial bin at a pair-list rebuild once the mean index
#: distance of paired beads has doubled since the order was last good (measured: a random order makes the
#: pair pass 1.6x slower, re-sorting recovers most of it; the initial lattice order is better than bin order,
#: so it is kept until the beads have wandered).
SORT_MIN_BEADS = 4000
#: Numerical-failure thresholds: overlap above this fraction of R is a blow-up.
MAX_OVERLAP_OVER_R = 0.2


class SimulationError(BeadpressError, RuntimeError):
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

    @property
    def timeseries(self):
        """The samples as a pandas DataFrame, one row per sample, columns as timeseries.csv."""
        import pandas as pd

        from beadpress.engine.observables import COLUMNS

        return pd.DataFrame(self.samples, columns=list(COLUMNS))

    def atoms(self):
        """The final state as ASE ``Atoms``: positions [m] in the periodic cell, non-affine velocities (as
        momenta with the bead mass), ``info`` with step, time and strain_rate, per-bead radius array."""
        import ase

        m = self.config.material
        st = self.state
        o = np.argsort(st.ids, kind="stable")
        a = ase.Atoms(symbols=["X"] * len(o), positions=st.positions[o], cell=np.diag(st.lengths), pbc=True)
        a.set_masses(np.full(len(o), m.mass))
        a.set_velocities(st.velocity[o])
        a.new_array("radius", np.full(len(o), m.radius))
        a.info.update(step=st.step, time=st.time, strain_rate=st.strain_rate.tolist())
        return a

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
    kicks: int = 0
    hold_until: int = 0  # no convergence is accepted before this step (set after a kick)
    start_source: dict | None = None  # where a start structure came from (summary.json "start")
    timers: dict = field(default_factory=lambda: {"rebuild": 0.0, "steps": 0.0, "sample": 0.0, "certify": 0.0,
                                                  "identify": 0.0})

    @classmethod
    def from_config(cls, config: Config, start=None) -> Simulation:
        """The simulation of ``config``: its lattice, or the structure ``packing.start`` (or ``start``, a
        ``(box, positions)`` pair, which takes precedence; see :mod:`beadpress.engine.start`).  A start
        structure is taken as it is (no perturbation); strains are measured from its cell."""
        p, m, ld = config.packing, config.material, config.loading
        if start is None and p.start:
            start = bstart.read(p.start, p.start_frame)
        if start is not None:
            box, pos = start
            low = MIN_PERTURBATION_OVER_CELL * float(np.max(box)) / m.radius
            if 0 < p.noise < low:
                raise ConfigError(f"packing.noise = {p.noise!r}: must be 0 or in [{low:.2g}, 1e-3] for this cell "
                                  "(units of R; smaller displacements are lost to round-off in scaled coordinates)")
        else:
            limits.check(config)  # a size the machine cannot hold is refused before the lattice is built
            box, pos = blat.build(p.lattice, p.cells, m.radius, perturbation=p.perturbation, seed=p.seed,
                                  x=p.ci16_x)
        return cls.from_arrays(config, box, pos, m, ld.controller())

    @classmethod
    def from_arrays(cls, config: Config, box, positions, material: Hertz, controller: PeriTriax) -> Simulation:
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
        self._work = _k.new_work(T, K)
        R = self.material.radius
        self.rlist = 2.0 * R + self.config.engine.skin * R
        t0 = time.perf_counter()
        self.pairs = PairList.build(self.state.scaled, self.state.lengths, self.rlist)
        self._spread = _index_spread(self.pairs)
        self.timers["rebuild"] += time.perf_counter() - t0

    @property
    def beads(self) -> int:
        return int(self.state.scaled.shape[0])

    def forces(self):
        """Force pass at the current state (ForcePass: forces, energy, virial, ...)."""
        pl = self.pairs
        m = self.material
        return evaluate(self.state.lengths, self.state.scaled, m.radius, m.k, m.kso, pairs=(pl.i, pl.j, pl.shift),
                        law=m.law)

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
        left = nsteps
        while left > 0:
            pl = self.pairs
            t0 = time.perf_counter()
            status, done = self._kernel(*self._kernel_args(), st.step, left)
            self.timers["steps"] += time.perf_counter() - t0
            st.step += int(done)
            st.time += int(done) * self.dt
            left -= int(done)
            if status == _k.REBUILD:
                t0 = time.perf_counter()
                pl.rebuild(st.scaled, st.lengths)
                if self.beads >= SORT_MIN_BEADS and _index_spread(pl) > 2.0 * self._spread:
                    # beads have wandered far from a cache-friendly order: re-sort them spatially
                    self._sort_beads()
                    pl.rebuild(st.scaled, st.lengths)
                    self._spread = _index_spread(pl)
                self.rebuilds += 1
                self.timers["rebuild"] += time.perf_counter() - t0
                continue
            if status in (_k.FAIL_NAN, _k.FAIL_OVERLAP, _k.FAIL_CELL):
                raise SimulationError(self._failure_message(status))
            return int(status)
        return _k.CHUNK_DONE

    @property
    def _kernel(self):
        return _k.variants(self.material.law, self.threads > 1)["run_chunk"]

    def _kernel_args(self) -> tuple:
        """(System, Pairs, Control, Work) of now: the one place the kernel's arguments are put together
        (rebuilds and restores replace arrays, so they are gathered afresh for every call)."""
        st, m, pl = self.state, self.material, self.pairs
        system = _layout.System(st.scaled, st.velocity, st.lengths, st.reference, m.radius, m.k, m.kso, m.mass,
                                self.dt, self.config.loading.damping, MAX_OVERLAP_OVER_R * m.radius,
                                self.min_cell, st.ids, self.noise_amplitude,
                                NOISE_MODELS.index(self.config.packing.noise_model), int(self.config.packing.seed))
        pairs = _layout.Pairs(pl.i, pl.j, pl.shift, pl.drift, pl.lengths, pl.rlist, pl.minimum_image)
        return system, pairs, self.controller.kernel_control(st.controller), self._work

    @property
    def work_arrays(self) -> tuple:
        """The kernel's scratch arrays (for memory accounting)."""
        return tuple(self._work)

    def lean_force_pass(self):
        """A function that runs one forces-only pass of the step kernel's variant at the current state into
        scratch buffers (no state change): the benchmark's way to split the step's time."""
        kern = _k.variants(self.material.law, self.threads > 1)["lean_pass"]
        system, pairs, _, _ = self._kernel_args()
        work = _k.new_work(self.threads, self.beads)  # forces pile up in scratch buffers: only the time matters
        return lambda: kern(system, pairs, work)

    def _sort_beads(self) -> None:
        """Reorder beads by spatial bin (cache locality of the pair pass); ``state.ids`` keeps who is who."""
        st = self.state
        perm = spatial_sort(st.scaled, self.rlist / float(st.lengths.min()))
        st.scaled[:] = st.scaled[perm]
        st.velocity[:] = st.velocity[perm]
        st.ids[:] = st.ids[perm]

    @property
    def index_spread(self) -> float:
        """Mean |i - j| of the pair list when the bead order was last good (decides re-sorting; checkpointed)."""
        return self._spread

    def frame_data(self, state: State | None = None, pairs=None, note: str = "") -> bio.Frame:
        """The :class:`~beadpress.engine.io.Frame` of ``state`` (default: now) with pair list ``pairs`` =
        (i, j, shift): beads in their original order (``state.ids``), non-affine velocities, forces."""
        st = self.state if state is None else state
        if pairs is None:
            pl = self.pairs
            pairs = (pl.i, pl.j, pl.shift)
        m = self.material
        fp = evaluate(st.lengths, st.scaled, m.radius, m.k, m.kso, pairs=pairs, law=m.law)
        o = np.argsort(st.ids, kind="stable")
        return bio.Frame(box=st.lengths.copy(), positions=st.positions[o], velocities=st.velocity[o],
                         forces=fp.forces[o], radius=m.radius, mass=m.mass, step=st.step, time=st.time,
                         strain_rate=st.strain_rate, note=note)

    def frame(self, state: State | None = None, pairs=None, comment: str = "") -> str:
        """Extended-XYZ text of :meth:`frame_data`."""
        return bio.extxyz_frame(self.frame_data(state, pairs, comment))

    def snapshot(self):
        """(State copy, (i, j, shift)) of now: the last good state kept while a chunk runs."""
        pl = self.pairs
        return self.state.copy(), (pl.i, pl.j, pl.shift)  # rebuilds replace, never mutate, i/j/shift

    def restore(self, ck) -> None:
        """Continue from a :class:`beadpress.engine.checkpoint.Checkpoint` (state, pair list, rebuild count)."""
        from beadpress.engine.checkpoint import CheckpointError

        if ck.state.scaled.shape != self.state.scaled.shape or ck.pairs.rlist != self.rlist:
            raise CheckpointError("checkpoint does not match the run's packing (bead count or pair-list radius)")
        self.state = ck.state
        self.pairs = ck.pairs
        self.rebuilds = ck.rebuilds
        self._spread = ck.index_spread
        self.kicks = ck.kicks
        self.hold_until = ck.hold_until

    @property
    def goal(self) -> np.ndarray:
        """Goal stress (3,) [Pa] of the controller (compression < 0)."""
        return np.asarray(self.controller.goal, dtype=np.float64)

    def certify(self):
        """Stability certificate of the present state at the goal stress
        (:func:`beadpress.engine.stability.certify`)."""
        from threadpoolctl import threadpool_limits

        from beadpress.engine import stability

        t0 = time.perf_counter()
        warm, last = None, getattr(self, "_last_certificate", None)
        if last is not None and getattr(last[1], "modes", None) is not None and len(last[1].modes):
            # warm start from the last certificate's negative modes (beads may have been re-sorted since)
            ids, c = last
            row = np.empty_like(ids)
            row[ids] = np.arange(len(ids))
            warm = (c.modes[:, row[self.state.ids]], c.modes_strain)
        with threadpool_limits(1, "blas"):  # BLAS threads only contend with the numba ones (and a sweep's runs)
            cert = stability.certify_state(self.state, self.material, self.goal, **({"warm": warm} if warm else {}))
        self._last_certificate = (self.state.ids.copy(), cert)
        self.timers["certify"] = self.timers.get("certify", 0.0) + time.perf_counter() - t0
        return cert

    def kick(self, mode, amplitude: float, strain=None) -> None:
        """Move the packing along an unstable mode: beads by ``mode`` (K, 3) [m] and the cell by the log-strains
        ``strain`` (3,) of the same mode, scaled so that the largest displacement (a bead's own, or half a cell
        edge's change) is ``amplitude`` x R (the run loop's response to an unstable converged state,
        loading.kick).  The pair-list drift bound grows by the bead displacement; the cell change is checked
        by the step kernel's rebuild test; convergence is tested afresh (see below)."""
        st, R = self.state, self.material.radius
        mode = np.asarray(mode, dtype=np.float64)
        strain = np.zeros(3) if strain is None else np.asarray(strain, dtype=np.float64)
        big = max(float(np.sqrt((mode**2).sum(1)).max()), float((np.abs(strain) * st.lengths).max()) / 2)
        if big == 0.0:
            return
        c = amplitude * R / big
        st.scaled += mode * c / st.lengths
        st.lengths[:] = st.lengths * np.exp(c * strain)
        self.pairs.drift[0] += amplitude * R
        # the controller's unbalanced force is stale now: NaN until its next exact evaluation (as at the start),
        # so the run cannot be called converged again before the kicked state has been measured
        st.memory.unbalanced[0] = np.nan
        self.kicks += 1

    @property
    def noise_amplitude(self) -> float:
        """Amplitude [m] of the persistent random displacement, ``packing.noise`` x R, per bead, component and
        step (uniform in [-1, 1) times this); 0 = none."""
        return float(self.config.packing.noise * self.material.radius)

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


def _index_spread(pl: PairList) -> float:
    """Mean |i - j| over the pair list: how far apart in memory paired beads are."""
    if len(pl) == 0:
        return 0.0
    return float(np.abs(pl.i.astype(np.int64) - pl.j.astype(np.int64)).mean())


def load(run_dir) -> Result:
    """The :class:`Result` of a finished run directory (summary.json, timeseries.csv, final.extxyz).

    The state is rebuilt from final.extxyz (positions, non-affine velocities, cell; the reference cell from
    the summary's strain); bead order is the file's.  ConfigError when ``run_dir`` is not a finished run."""
    import json

    import ase.io

    d = Path(run_dir)
    config = rundir.load_config(d)
    try:
        summary = json.loads((d / rundir.SUMMARY).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{str(d)!r} is not a finished run (no summary.json)") from None
    except (OSError, ValueError) as e:
        raise ConfigError(f"{str(d)!r}: summary.json unreadable ({e})") from None
    samples = []
    with open(d / rundir.TIMESERIES) as fh:
        cols = fh.readline().strip().split(",")
        for line in fh:
            vals = line.strip().split(",")
            if len(vals) == len(cols):
                samples.append({c: (int(v) if c == "step" else float(v)) for c, v in zip(cols, vals)})
    a = ase.io.read(d / rundir.FINAL)
    box = a.cell.lengths()
    state = State.from_positions(box, a.get_positions())
    state.velocity[:] = a.get_velocities()
    state.reference = box / np.exp(np.asarray(summary["strain"]))
    state.step, state.time = int(summary["steps"]), float(summary["time"])
    return Result(summary=summary, samples=samples, state=state, config=config, outdir=d)


#: ``resume`` (or ``run`` without ``force``) on a run directory whose summary.json exists (nothing to do).
AlreadyComplete = rundir.AlreadyComplete


class Interrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM stopped the run after writing a checkpoint; ``beadpress run --resume DIR`` continues."""

    def __init__(self, signum: int, step: int, outdir: Path):
        import signal as _signal

        self.signum, self.step, self.outdir = signum, step, outdir
        name = _signal.Signals(signum).name
        super().__init__(f"stopped by {name} at step {step}; checkpoint written to {outdir / rundir.CHECKPOINT}; "
                         f"continue with: beadpress run --resume {outdir}")

    def __str__(self) -> str:
        return str(self.args[0])


def run(config: Config | None = None, out=None, progress: bool = False, write: bool = True,
        writers: list | None = None, force: bool = False, start=None, frame: int = -1) -> Result:
    """Run one compression to convergence (or ``loading.max_steps``).

    ``out``: run directory (default :func:`beadpress.engine.rundir.default_outdir`); ``write=False`` runs
    with no writers (everything stays in memory); ``writers`` replaces the default writers
    (:func:`beadpress.engine.writers.default_writers`).  ``start``: a structure to start from instead of the
    config's lattice -- a file or run directory (frame ``frame``), ASE Atoms or a ``(box, positions)``
    pair (:mod:`beadpress.engine.start`); the run directory keeps a copy (``start.extxyz``) that
    ``packing.start`` then names, so it resumes.  Returns a :class:`Result`; raises ConfigError on bad
    input (a run too large for the memory available: ``limits.SizeError``; a directory in use by another
    process: ``rundir.Locked``; a finished run in ``out``: :class:`AlreadyComplete`, unless ``force``),
    SimulationError on blow-up, OutputError (an OSError) when a file cannot be written and
    :class:`Interrupted` after SIGINT/SIGTERM (checkpoint written).
    """
    import dataclasses

    config = config or Config()
    source = None
    if start is None and config.packing.start:
        start, frame = config.packing.start, config.packing.start_frame
    if start is not None:
        source = dict(source=str(Path(start).resolve()) if isinstance(start, (str, Path)) else type(start).__name__,
                      frame=int(frame))
        start = bstart.read(start, frame)  # read before the run directory is prepared (it may be the source)
    else:
        limits.check(config)  # before anything is allocated or written
    outdir = Path(out) if out is not None else rundir.default_outdir(config)
    if not write:
        sim = Simulation.from_config(config, start=start)
        sim.start_source = source
        return _drive(sim, None, _writers(sim, outdir, progress, write, writers), None)
    if start is not None:  # the run directory keeps a copy of the start, which its config names (for resume)
        copy = (outdir / bstart.START_FILE).resolve()
        config = dataclasses.replace(config, packing=dataclasses.replace(config.packing, start=str(copy),
                                                                         start_frame=-1))
    with rundir.prepare(outdir, config, force=force), _ResumeHint(outdir):
        if start is not None:
            bstart.write(copy, *start, config.material.radius)
        files.write_toml(outdir / rundir.CONFIG, config.to_dict())
        sim = Simulation.from_config(config, start=start)
        sim.start_source = source
        return _drive(sim, outdir, _writers(sim, outdir, progress, write, writers), None)


def resume(out, progress: bool = False) -> Result:
    """Continue the run in directory ``out`` from its checkpoint (from step 0 if it has none yet).

    The final state equals, bit for bit, that of the same run never stopped (same ``engine.threads``
    above :data:`PARALLEL_MIN_BEADS` beads).  ConfigError when ``out`` is not a run directory, its
    checkpoint is unusable, its summary.json is corrupt or another process holds it; :class:`AlreadyComplete`
    when its summary.json exists."""
    outdir = Path(out)
    config = rundir.load_config(outdir)
    if rundir.read_summary(outdir) is not None:
        raise AlreadyComplete(f"run {str(outdir)!r} is already complete (summary.json exists); nothing to resume")
    limits.check(config)
    rundir.probe_writable(outdir, False)
    with rundir.lock(outdir), _ResumeHint(outdir):
        if rundir.read_summary(outdir) is not None:  # finished while we waited for the lock
            raise AlreadyComplete(f"run {str(outdir)!r} is already complete (summary.json exists); nothing to "
                                  "resume")
        return _resume_locked(outdir, config, progress)


class _ResumeHint:
    """Context: an OutputError leaving the run says which checkpoint is intact and how to resume."""

    def __init__(self, outdir: Path):
        self.outdir = outdir

    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        if isinstance(err, files.OutputError) and "--resume" not in str(err):
            raise files.OutputError(err.errno, f"{err}; {rundir.resume_hint(self.outdir)}") from None
        return False


def _resume_locked(outdir: Path, config: Config, progress: bool) -> Result:
    from beadpress.engine import checkpoint as bck

    ckpath = outdir / rundir.CHECKPOINT
    ck = None
    if ckpath.exists():
        ck = bck.load(ckpath)  # every field validated before anything is built from it
        if ck.config != config.to_dict():
            raise bck.CheckpointError(f"checkpoint {str(ckpath)!r} belongs to another config than "
                                      f"{str(outdir / rundir.CONFIG)!r}; remove it to restart the run")
    sim = Simulation.from_config(config)
    if ck is not None:
        sim.restore(ck)
        if ck.threads != sim.threads:
            print(f"beadpress: warning: checkpoint written with {ck.threads} threads, resuming with "
                  f"{sim.threads}: the result will not be bit-identical (set engine.threads)", file=sys.stderr)
    return _drive(sim, outdir, _writers(sim, outdir, progress, True, None), ck)


def _writers(sim: Simulation, outdir: Path, progress: bool, write: bool, writers) -> list:
    if writers is not None:
        return list(writers)
    if write:
        return default_writers(sim.config, outdir, sim.beads, progress)
    o = sim.config.output
    return [ProgressWriter(o.sample_every, sim.config, sim.beads)] if progress else []


def _install_signal_handlers(stop: list):
    """SIGINT/SIGTERM set a flag the run loop checks between chunks (a second signal interrupts at once).
    Only in the main thread (Dask workers and other threads keep the process's handlers)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum, frame):
        if stop:
            raise KeyboardInterrupt
        stop.append(signum)

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):
            pass
    return old


def _restore_signal_handlers(old: dict) -> None:
    import signal

    for sig, h in old.items():
        signal.signal(sig, h)


def _drive(sim: Simulation, outdir: Path | None, writers: list, ck) -> Result:
    """The run loop shared by :func:`run` and :func:`resume` (``ck``: the checkpoint resumed from).

    Advances to the next step at which the sampling trigger or a writer's trigger fires (or max_steps),
    samples when sampling fires, calls the writers whose trigger fires; at the end builds the summary and
    lets every writer finish, in order.  No output is written here: that is the writers' work."""
    config = sim.config
    ld, o = config.loading, config.output
    sampling = Periodic(o.sample_every)
    run_ = Run(sim=sim, outdir=outdir, samples=list(ck.samples) if ck else [], resumed=ck, writers=writers,
               wall_before=ck.wall_s if ck else 0.0)
    triggered = [w for w in writers if w.trigger is not None]

    def fire(status) -> None:
        step = sim.state.step
        if sampling.fires(step) and status != _k.CONVERGED and (not run_.samples or run_.samples[-1]["step"] != step):
            run_.samples.append(sim.sample())
        for w in triggered:
            if w.trigger.fires(step):
                w.write(run_)

    stop: list = []
    old_handlers = _install_signal_handlers(stop) if outdir is not None else {}
    # a checkpoint written after the last step (before the final files): only the final files are left to write
    status = _k.CONVERGED if ck is not None and ck.done and ck.converged else _k.CHUNK_DONE
    certificate = None  # the stability certificate of the final state (output.stability)
    try:
        for w in writers:
            w.start(run_)
        fire(status)
        while sim.state.step < ld.max_steps and status != _k.CONVERGED:
            if stop:
                for w in writers:
                    w.interrupted(run_)
                raise Interrupted(stop[0], sim.state.step, outdir)
            step = sim.state.step
            nxt = min([ld.max_steps, sampling.next_after(step)] + [w.trigger.next_after(step) for w in triggered])
            good = sim.snapshot()
            try:
                status = sim.advance(nxt - step)
            except SimulationError as e:
                extra = "".join(w.failed(run_, e, good) for w in writers)
                raise _failed(sim, e, good, extra) from None
            if status == _k.CONVERGED and sim.state.step < sim.hold_until:
                status = _k.CHUNK_DONE  # a kicked mode is still being given time to grow
            elif status == _k.CONVERGED and o.stability:
                cert = sim.certify()
                if not cert.stable and ld.on_unstable == "kick" and sim.kicks < ld.max_kicks:
                    # an instability in progress: push the packing along it and keep running
                    sim.kick(cert.mode, ld.kick, cert.mode_strain)
                    sim.hold_until = sim.state.step + ld.kick_steps
                    status = _k.CHUNK_DONE
                else:
                    certificate = cert
            run_.done = status == _k.CONVERGED or sim.state.step >= ld.max_steps
            fire(status)
        wall = run_.wall()
        if run_.samples[-1]["step"] != sim.state.step:
            run_.samples.append(sim.sample())
        if o.stability and certificate is None:
            certificate = sim.certify()
        unstable = status == _k.CONVERGED and certificate is not None and not certificate.stable
        run_.converged = status == _k.CONVERGED and not unstable
        run_.summary = _summary(sim, run_.samples[-1], run_.converged, wall, unstable)
        if certificate is not None:
            run_.summary["stability"] = certificate.to_dict()
        if o.identify:
            from beadpress.structure import phase_summary

            t_id = time.perf_counter()
            run_.summary["phase"], run_.summary["phase_fractions"] = phase_summary(sim.state.lengths,
                                                                                   sim.state.positions)
            sim.timers["identify"] = sim.timers.get("identify", 0.0) + time.perf_counter() - t_id
        for w in writers:
            w.finish(run_)
    finally:
        _restore_signal_handlers(old_handlers)
        for w in writers:
            w.close()
    return Result(summary=run_.summary, samples=run_.samples, state=sim.state, config=config, outdir=outdir)


def _failed(sim: Simulation, err: SimulationError, good, extra: str) -> SimulationError:
    """The failure to raise: the message plus what the writers saved, with the last good state attached."""
    state, _ = good
    new = SimulationError(f"{err}{extra}")
    new.last_good = state
    new.step = sim.state.step
    return new


#: summary.json ``status`` of each way a run ends
STATUS = {"converged": "converged", "max_steps": "not converged (max_steps reached)",
          "unstable": "unstable (converged by the controller's test, but the stability certificate has negative "
                      "modes; see summary.stability)"}


def _summary(sim: Simulation, final: dict, converged: bool, wall: float, unstable: bool = False) -> dict:
    c = sim.config
    st = sim.state
    steps = st.step
    return dict(
        lattice=c.packing.lattice, cells=list(c.packing.cells), beads=sim.beads, dsigma=c.loading.dsigma,
        seed=c.packing.seed, steps=steps, converged=converged,
        status=STATUS["converged" if converged else ("unstable" if unstable else "max_steps")],
        unstable=unstable, kicks=sim.kicks,
        phi=final["phi"], energy_per_bead=final["energy_per_bead"],
        enthalpy_per_bead=final["enthalpy_per_bead"],
        stress=[final["sxx"], final["syy"], final["szz"]],
        stress_offdiag=[final["syz"], final["sxz"], final["sxy"]],
        strain=[final["ex"], final["ey"], final["ez"]], unbalanced=final["unbalanced"],
        coordination=final["coordination"], max_overlap_over_R=final["max_overlap_over_R"],
        kinetic_per_bead=final["kinetic_per_bead"], dt=sim.dt, time=st.time, wall_s=wall,
        bead_steps_per_s=sim.beads * steps / wall if wall > 0 else 0.0, threads=sim.threads,
        pair_list_builds=sim.rebuilds + 1, version=_version(), provenance=provenance(sim.threads),
        **({"start": sim.start_source or {"source": c.packing.start, "frame": c.packing.start_frame}}
           if (sim.start_source or c.packing.start) else {}),
    )


def _version() -> str:
    from beadpress import __version__
    return __version__
