"""The run loop: builds the packing from a config and drives the compiled step kernel in chunks.

Python only orchestrates: between kernel calls it rebuilds the pair list, records samples and frames, and
updates the progress bar.  ``run(config, out=None) -> Result`` is the API behind ``beadpress run``.
"""

from __future__ import annotations

import os
import sys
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
from beadpress.neighbor import PairList, spatial_sort
from beadpress.observables import COLUMNS, evaluate, sample
from beadpress.state import State

#: Below this many beads one thread chunk is used (the parallel split costs more than it gains).
PARALLEL_MIN_BEADS = 4000
#: From this many beads on, beads are re-sorted by spatial bin at a pair-list rebuild once the mean index
#: distance of paired beads has doubled since the order was last good (measured: a random order makes the
#: pair pass 1.6x slower, re-sorting recovers most of it; the initial lattice order is better than bin order,
#: so it is kept until the beads have wandered).
SORT_MIN_BEADS = 4000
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
        self._spread = _index_spread(self.pairs)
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
                MAX_OVERLAP_OVER_R * m.radius, self.min_cell, pl.minimum_image)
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

    def _sort_beads(self) -> None:
        """Reorder beads by spatial bin (cache locality of the pair pass); ``state.ids`` keeps who is who."""
        st = self.state
        perm = spatial_sort(st.scaled, self.rlist / float(st.lengths.min()))
        st.scaled[:] = st.scaled[perm]
        st.velocity[:] = st.velocity[perm]
        st.ids[:] = st.ids[perm]

    def snapshot(self):
        """(State copy, (i, j, shift)) of now: the last good state kept while a chunk runs."""
        pl = self.pairs
        return self.state.copy(), (pl.i, pl.j, pl.shift)  # rebuilds replace, never mutate, i/j/shift

    def restore(self, ck) -> None:
        """Continue from a :class:`beadpress.checkpoint.Checkpoint` (state, pair list, rebuild count)."""
        from beadpress.checkpoint import CheckpointError

        if ck.state.scaled.shape != self.state.scaled.shape or ck.pairs.rlist != self.rlist:
            raise CheckpointError("checkpoint does not match the run's packing (bead count or pair-list radius)")
        self.state = ck.state
        self.pairs = ck.pairs
        self.rebuilds = ck.rebuilds
        self._spread = ck.index_spread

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


def default_outdir(config: Config) -> Path:
    p = config.packing
    nx, ny, nz = p.cells
    return Path("runs") / f"{p.lattice}_{nx}x{ny}x{nz}_ds{config.loading.dsigma:g}_seed{p.seed}"


#: Files a fresh run removes from its directory (a resume rewrites or removes them itself).
_RUN_FILES = ("summary.json", "timeseries.csv", "final.extxyz", "trajectory.extxyz", "checkpoint.npz",
              "error.txt", "last_good.extxyz")


def _probe_writable(out: Path, created: bool) -> None:
    try:
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        if created:
            try:
                out.rmdir()
            except OSError:
                pass
        raise ConfigError(f"output directory {str(out)!r} is not writable: {e.strerror}") from None


def prepare_outdir(out: Path, config: Config) -> None:
    """Create ``out``; refuse (ConfigError) a directory that holds a different run or cannot be written.

    A directory holding the same config is reused: a fresh run starts from step 0 and removes the old
    outputs and checkpoint (``resume`` continues from the checkpoint instead)."""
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
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"output directory {str(out)!r} is not writable: {e.strerror}") from None
    _probe_writable(out, created)
    for name in _RUN_FILES:
        (out / name).unlink(missing_ok=True)
        (out / f".{name}.tmp").unlink(missing_ok=True)


class AlreadyComplete(ConfigError):
    """``resume`` on a run directory whose summary.json exists (nothing to do)."""


class Interrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM stopped the run after writing a checkpoint; ``beadpress run --resume DIR`` continues."""

    def __init__(self, signum: int, step: int, outdir: Path):
        import signal as _signal

        self.signum, self.step, self.outdir = signum, step, outdir
        name = _signal.Signals(signum).name
        super().__init__(f"stopped by {name} at step {step}; checkpoint written to {outdir / 'checkpoint.npz'}; "
                         f"continue with: beadpress run --resume {outdir}")

    def __str__(self) -> str:
        return str(self.args[0])


def _load_run_config(outdir: Path) -> Config:
    cfgfile = outdir / "config.toml"
    if not outdir.is_dir() or not cfgfile.is_file():
        raise ConfigError(f"--resume {str(outdir)!r}: not a run directory (no config.toml there)")
    return Config.from_toml(cfgfile)


def run(config: Config | None = None, out=None, progress: bool = False, write: bool = True) -> Result:
    """Run one compression to convergence (or ``loading.max_steps``).

    ``out``: run directory (default :func:`default_outdir`); ``write=False`` keeps everything in memory.
    Returns a :class:`Result`; raises ConfigError on bad input, SimulationError on blow-up, OutputError
    (an OSError) when a file cannot be written and :class:`Interrupted` after SIGINT/SIGTERM (checkpoint
    written).  Writes ``checkpoint.npz`` every ``output.checkpoint_every`` steps (docs/reliability.md).
    """
    config = config or Config()
    outdir = Path(out) if out is not None else default_outdir(config)
    if write:
        prepare_outdir(outdir, config)
        bio.write_toml(outdir / "config.toml", config.to_dict())
    sim = Simulation.from_config(config)
    return _drive(sim, outdir, progress, write, None)


def resume(out, progress: bool = False) -> Result:
    """Continue the run in directory ``out`` from its checkpoint (from step 0 if it has none yet).

    The final state equals, bit for bit, that of the same run never stopped (same ``engine.threads``
    above :data:`PARALLEL_MIN_BEADS` beads).  ConfigError when ``out`` is not a run directory or its
    checkpoint is unusable; :class:`AlreadyComplete` when its summary.json exists."""
    from beadpress import checkpoint as bck

    outdir = Path(out)
    config = _load_run_config(outdir)
    if (outdir / "summary.json").exists():
        raise AlreadyComplete(f"run {str(outdir)!r} is already complete (summary.json exists); nothing to resume")
    _probe_writable(outdir, False)
    ckpath = outdir / bck.FILENAME
    sim = Simulation.from_config(config)
    ck = None
    if ckpath.exists():
        ck = bck.load(ckpath)
        if ck.config != config.to_dict():
            raise bck.CheckpointError(f"checkpoint {str(ckpath)!r} belongs to another config than "
                                      f"{str(outdir / 'config.toml')!r}; remove it to restart the run")
        sim.restore(ck)
    return _drive(sim, outdir, progress, True, ck)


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


def _drive(sim: Simulation, outdir: Path, progress: bool, write: bool, ck) -> Result:
    """The run loop shared by :func:`run` and :func:`resume` (``ck``: the checkpoint resumed from)."""
    from beadpress import checkpoint as bck

    config = sim.config
    ld, o = config.loading, config.output
    samples = list(ck.samples) if ck else []
    wall_before = ck.wall_s if ck else 0.0
    ts = traj = bar = None
    trajpath = outdir / "trajectory.extxyz"
    ckpath = outdir / bck.FILENAME
    if write:
        if ck is not None:
            for name in ("final.extxyz", "error.txt", "last_good.extxyz"):
                (outdir / name).unlink(missing_ok=True)
            if ck.threads != sim.threads:
                print(f"beadpress: warning: checkpoint written with {ck.threads} threads, resuming with "
                      f"{sim.threads}: the result will not be bit-identical (set engine.threads)", file=sys.stderr)
        ts = bio.TimeSeries(outdir / "timeseries.csv", COLUMNS, rows=samples if ck else None)
        if o.frame_every:
            traj = _open_trajectory(trajpath, ck.trajectory_bytes if ck else None)
    last_ck = [ck.step if ck else None]

    def record():
        row = sim.sample()
        samples.append(row)
        if ts:
            ts.write(row)
        if bar:
            bar.update(row)
        return row

    def checkpoint(wall_now: float):
        if last_ck[0] == sim.state.step:
            return
        try:
            ts.sync()  # the rows and frames a checkpoint counts are on disk before it is
            nbytes = 0
            if traj:
                bio.sync(traj)
                nbytes = os.fstat(traj.fileno()).st_size
            data = bck.Checkpoint(state=sim.state, pairs=sim.pairs, rebuilds=sim.rebuilds, samples=samples,
                                  index_spread=sim._spread,
                                  config=config.to_dict(), wall_s=wall_now, threads=sim.threads,
                                  trajectory_bytes=nbytes, version=_version())
            bck.save(ckpath, data)
        except bio.OutputError as e:
            prev = f"the previous checkpoint (step {last_ck[0]}) is intact" if last_ck[0] is not None else \
                "no earlier checkpoint exists"
            raise bio.OutputError(e.errno, f"{e}: checkpoint at step {sim.state.step} not written; {prev}; "
                                  f"free space, then: beadpress run --resume {outdir}") from None
        last_ck[0] = sim.state.step

    stop: list = []
    old_handlers = _install_signal_handlers(stop) if write else {}
    wall0 = time.perf_counter()
    status = _k.CHUNK_DONE
    ce = o.checkpoint_every if write else 0
    try:
        if bar is None and progress:
            bar = _Progress(ld.max_steps, sim.beads)
        if not samples:
            record()
        elif bar:
            bar.update(samples[-1])
        while sim.state.step < ld.max_steps and status != _k.CONVERGED:
            if stop:
                checkpoint(wall_before + time.perf_counter() - wall0)
                raise Interrupted(stop[0], sim.state.step, outdir)
            step = sim.state.step
            nxt = min(ld.max_steps, (step // o.sample_every + 1) * o.sample_every)
            if o.frame_every:
                nxt = min(nxt, (step // o.frame_every + 1) * o.frame_every)
            if ce:
                nxt = min(nxt, (step // ce + 1) * ce)
            good = sim.snapshot()
            try:
                status = sim.advance(nxt - step)
            except SimulationError as e:
                raise _failed(sim, e, good, outdir if write else None) from None
            step = sim.state.step
            if step % o.sample_every == 0 and status != _k.CONVERGED:
                record()
            if traj and step % o.frame_every == 0:
                bio.append_text(traj, _frame(sim))
            if ce and step % ce == 0 and status != _k.CONVERGED and step < ld.max_steps:
                checkpoint(wall_before + time.perf_counter() - wall0)
        wall = wall_before + time.perf_counter() - wall0
        final = samples[-1] if samples[-1]["step"] == sim.state.step else record()
    finally:
        _restore_signal_handlers(old_handlers)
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
        bio.write_json(outdir / "summary.json", summary)  # last: its presence means "complete"
        ckpath.unlink(missing_ok=True)
    return Result(summary=summary, samples=samples, state=sim.state, config=config,
                  outdir=outdir if write else None)


def _open_trajectory(path: Path, nbytes):
    """trajectory.extxyz for appending; on resume cut back to its length at the checkpoint."""
    try:
        if nbytes is None:
            return open(path, "w")
        size = path.stat().st_size if path.exists() else -1
        if size < nbytes:
            print(f"beadpress: warning: {path} is shorter than at the checkpoint ({max(size, 0)} < {nbytes} "
                  "bytes): frames before the checkpoint are missing", file=sys.stderr)
        else:
            os.truncate(path, nbytes)
        return open(path, "a")
    except OSError as e:
        raise bio.OutputError(e.errno, f"cannot write {str(path)!r}: {e.strerror}") from None


def _failed(sim: Simulation, err: SimulationError, good, outdir):
    """Numerical failure: attach (and, with a run directory, save) the last good state; error.txt."""
    state, pairs = good
    err.last_good = state
    msg = str(err)
    if outdir is not None:
        path = outdir / "last_good.extxyz"
        try:
            bio.atomic_write(path, _frame_of(sim, state, pairs, comment=f"last good state before: {msg}"))
            msg += f" Last good state (step {state.step}) saved to {path}."
        except OSError as e:
            msg += f" The last good state could not be saved ({e})."
        try:
            bio.atomic_write(outdir / "error.txt", msg + "\n")
        except OSError:
            pass
    new = SimulationError(msg)
    new.last_good = state
    new.step = sim.state.step
    return new


def _frame(sim: Simulation) -> str:
    pl = sim.pairs
    return _frame_of(sim, sim.state, (pl.i, pl.j, pl.shift))


def _frame_of(sim: Simulation, st: State, pairs, comment: str = "") -> str:
    """Extended-XYZ frame of ``st``, beads in their original order (``st.ids``), absolute velocities."""
    m = sim.material
    fp = evaluate(st.lengths, st.scaled, m.radius, m.k, m.kso, pairs=pairs)
    o = np.argsort(st.ids, kind="stable")
    pos = st.positions[o]
    vel = st.velocity[o] + st.strain_rate * pos
    head = f"step={st.step} time={st.time:.17g}" + (f" note={comment!r}" if comment else "")
    return bio.extxyz_frame(st.lengths, pos, vel, fp.forces[o], m.radius, comment=head)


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
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.beads = beads
        self.t0 = time.perf_counter()
        # on stderr: stdout carries the summary JSON and is often redirected
        self.p = Progress(TextColumn("step {task.completed}"), BarColumn(), TextColumn("{task.fields[info]}"),
                          TimeElapsedColumn(), transient=False, console=Console(stderr=True))
        self.p.start()
        self.task = self.p.add_task("run", total=total, info="")

    def update(self, row: dict) -> None:
        el = max(time.perf_counter() - self.t0, 1e-9)
        info = (f"phi={row['phi']:.5f} s=({row['sxx']:.3g},{row['syy']:.3g},{row['szz']:.3g}) Pa "
                f"unb={row['unbalanced']:.2g} {self.beads * row['step'] / el:.3g} bead-steps/s")
        self.p.update(self.task, completed=row["step"], info=info)

    def close(self) -> None:
        self.p.stop()
