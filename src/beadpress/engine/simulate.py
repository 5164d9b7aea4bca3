"""The run loop: builds the packing from a config and drives the compiled step kernel in chunks.

Python only orchestrates: between kernel calls it rebuilds the pair list, records samples and frames, and
updates the progress bar.  ``run(config, out=None) -> Result`` is the API behind ``beadpress run``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from beadpress import files
from beadpress.engine import io as bio
from beadpress.engine import lattice as blat
from beadpress.engine import limits, rundir, updaters
from beadpress.engine import start as bstart
from beadpress.engine._kernels import engine as _k
from beadpress.engine._kernels import layout as _layout
from beadpress.engine._kernels import neighbors as _nb
from beadpress.engine.config import COUNTED_NOISE, MIN_PERTURBATION_OVER_CELL, NOISE_MODELS, Config, ConfigError
from beadpress.engine.contact import Hertz
from beadpress.engine.controller import PeriTriax
from beadpress.engine.integrator import time_step
from beadpress.engine.neighbours import PairList, spatial_sort
from beadpress.engine.observables import evaluate, from_sums, sample
from beadpress.engine.state import State
from beadpress.engine.writers import Periodic, Run, default_writers, progress_writers
from beadpress.errors import BeadpressError, SimulationError  # noqa: F401 (SimulationError: the API)
from beadpress.provenance import provenance

#: Below this many beads one thread chunk is used (the parallel split costs more than it gains).
PARALLEL_MIN_BEADS = 4000
#: From this many beads on, beads are re-sorted by spatial bin at a pair-list rebuild once the mean index
#: distance of paired beads has doubled since the order was last good (measured: a random order makes the
#: pair pass 1.6x slower, re-sorting recovers most of it; the initial lattice order is better than bin order,
#: so it is kept until the beads have wandered).
SORT_MIN_BEADS = 4000
#: The certificate's relaxation (Simulation.relaxed) stops below this unbalanced force (far below the
#: resolvable floor's NEGATIVE_TOL, so the floor is NEGATIVE_TOL there) ...
RELAX_TARGET = 1e-8
#: ... checking every this many damped steps at fixed cell.
RELAX_CHUNK = 250
#: The certificate is first taken where the relaxation has reached this unbalanced force, and kept when it is
#: decisive there (no computed eigenvalue within RELAX_MARGIN x the resolvable floor of zero but exact zero
#: modes, see Simulation.certify); otherwise the relaxation goes on to RELAX_TARGET and it is taken again.
RELAX_STAGE = 1e-5
RELAX_MARGIN = 10.0
#: Cundall damping of the relaxation: it is a minimiser at fixed cell, not the run's dynamics (which keep
#: loading.damping); 0.6 reached 1e-8 in fewer steps than 0.9 on each of five stored end states of the N = 30
#: study, and 0.3 was no better overall (docs/performance.md, "The relaxation before the certificate").
RELAX_DAMPING = 0.6
#: Time step of the relaxation: RELAX_OMEGA_DT / omega_bound (:func:`_relaxation_step`, omega_bound >= the fastest
#: mode's angular frequency), at most RELAX_DT_MAX x the run's.  Leapfrog with Cundall's local damping lambda is
#: stable while omega dt < 2 / sqrt(1 + lambda) (1.58 at 0.6: a force against the velocity is amplified by
#: 1 + lambda); the steps to a given unbalanced force go as 1 / dt.  Measured on a BCC 30^3 end state (run dt:
#: omega_max dt = 0.24): 4x the run's step relaxed to 1e-5 in 2 000 steps instead of 7 500, 6x (omega dt 1.43)
#: still converged, 8x (1.9) ran away (docs/performance.md, "The certificate at 10 % of a run").
RELAX_OMEGA_DT = 1.2
RELAX_DT_MAX = 8.0
#: Eigenvalues a run's certificate converges (and reports): the lowest, which decides the verdict, the stage and
#: every table; the negative ones are all converged whatever this is (the solver's block grows while every
#: converged one is negative, so the kick's subspace is whole).  The next five cost the iterative solver twice
#: as much at 54 000 beads (LOBPCG to 6: 75 iterations of a block of 8; to 1: 44 of a block of 3;
#: docs/performance.md, "The certificate at 10 % of a run"); ``beadpress stability`` still reports
#: :data:`beadpress.engine.stability.REPORTED`.
RUN_EIGENVALUES = 1
#: stream key of the kick directions' generator (numpy SeedSequence entropy beside the seed and kick number)
KICK_STREAM = 0x6B1C4
#: Numerical-failure thresholds: overlap above this fraction of R is a blow-up.
MAX_OVERLAP_OVER_R = 0.2


def _relaxation_step(sim) -> float:
    """The relaxation's time step [s] for the packing of ``sim``: RELAX_OMEGA_DT / omega_bound, at most
    RELAX_DT_MAX x ``sim.dt``, omega_bound^2 = lambda_bound / M (M the bead mass, lambda_bound >= the largest
    eigenvalue of the bead Hessian: :func:`beadpress.engine.stability.largest_eigenvalue_bound`).  So every mode
    has omega dt <= RELAX_OMEGA_DT."""
    from beadpress.engine import stability

    st, m = sim.state, sim.material
    lam = stability.largest_eigenvalue_bound(st.lengths, st.positions, m.radius, m.k, law=m.law)
    top = RELAX_DT_MAX * sim.dt
    return min(top, RELAX_OMEGA_DT * math.sqrt(m.mass / lam)) if lam > 0 else top


def _decisive(cert) -> bool:
    """Whether certificate ``cert``'s verdict and count of negative modes are settled at its floor: every
    computed eigenvalue (the reported ones; all of them when some are not negative) is an exact zero mode or
    beyond RELAX_MARGIN x the floor from zero."""
    from beadpress.engine.stability import NEGATIVE_TOL

    rel = np.asarray(cert.relative, dtype=np.float64)
    if cert.negative_modes >= len(rel):  # every reported one is negative: the next ones are not seen
        return False
    band = (np.abs(rel) > NEGATIVE_TOL) & (np.abs(rel) < RELAX_MARGIN * cert.floor)
    return not bool(band.any())


@dataclass
class Result:
    """Outcome of a run: ``summary`` (the summary.json dict), ``samples`` (list of timeseries rows),
    ``state`` (final State), ``config``, ``outdir`` (Path or None), ``reused`` (an earlier run's result)."""

    summary: dict
    samples: list
    state: State
    config: Config
    outdir: Path | None = None
    reused: bool = False  # True: ``run`` found this run finished in ``outdir`` and returned it without running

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
    as_stopped: dict | None = None  # the state where the controller's test first passed (stopped_record)
    pending_certificate: bool = False  # the controller's test passed, its certificate is not finished
    branched_from: dict | None = None  # {"run", "step"}: continued from another seed's branch point (branch)
    shared_certificate: Path | None = None  # a branch point's stored certificate (certify uses it for that state)
    timers: dict = field(default_factory=lambda: {"rebuild": 0.0, "steps": 0.0, "sample": 0.0, "certify": 0.0,
                                                  "identify": 0.0})
    sites: int = 1  # a lattice start stepped site by site (see from_arrays); the period of the bead order

    @classmethod
    def from_config(cls, config: Config, start=None) -> Simulation:
        """The simulation of ``config``: its lattice, or the structure ``packing.start`` (or ``start``, a
        ``(box, positions)`` pair, which takes precedence; see :mod:`beadpress.engine.start`).  A start
        structure is taken as it is (no perturbation); strains are measured from its cell."""
        p, m, ld = config.packing, config.material, config.loading
        if start is None and p.start:
            start = bstart.read(p.start, p.start_frame)
            bstart.check_scale(*start, m.radius, f"packing.start {p.start}")
        if start is not None:
            box, pos = start
            bstart.check_cell(box, m.radius)
            low = MIN_PERTURBATION_OVER_CELL * float(np.max(box)) / m.radius
            if 0 < p.noise < low:
                raise ConfigError(f"packing.noise = {p.noise!r}: must be 0 or in [{low:.2g}, 1e-3] for this cell "
                                  "(units of R; smaller displacements are lost to round-off in scaled coordinates)")
        else:
            limits.check(config)  # a size the machine cannot hold is refused before the lattice is built
            box, pos = blat.build(p.lattice, p.cells, m.radius, perturbation=p.perturbation, seed=p.seed,
                                  x=p.ci16_x)
            sites = blat.unit_cell(p.lattice, m.radius, x=p.ci16_x)[1].shape[0]
            return cls.from_arrays(config, box, pos, m, ld.controller(), sites=sites)
        return cls.from_arrays(config, box, pos, m, ld.controller())

    @classmethod
    def from_arrays(cls, config: Config, box, positions, material: Hertz, controller: PeriTriax,
                    sites: int = 1) -> Simulation:
        """``sites`` > 1: ``positions`` are a lattice of that many sites per cell, numbered cell by cell (as
        lattice.build gives them); in a cell of at least 3 list radii on every edge the engine then steps them
        site by site (bead ``c + n_cells * b`` is site b of cell c; ``state.ids`` keeps the original numbering,
        in which files are written), the order in which the pair list falls into long constant-offset runs
        (``PairList.runs``: the vectorised part of the force pass; BCC 30^3: 99 % of the pairs, against 25 % cell
        by cell)."""
        state = State.from_positions(box, positions)
        K = state.scaled.shape[0]
        rlist = 2.0 * material.radius + config.engine.skin * material.radius  # as _alloc
        # only where the pair list will have runs (the minimum image, PairList.minimum_image); smaller cells keep
        # their order
        if sites > 1 and K % sites == 0 and float(np.min(box)) >= 3.0 * rlist:
            ids = np.arange(K, dtype=np.int64)
            perm = np.argsort((ids % sites) * (K // sites) + ids // sites, kind="stable")
            state.scaled[:] = state.scaled[perm]
            state.ids[:] = perm
        else:
            sites = 1
        dt = time_step(material.radius, material.young, material.density, config.loading.dt_factor)
        want = config.engine.threads or numba.config.NUMBA_NUM_THREADS
        want = min(want, numba.config.NUMBA_NUM_THREADS)
        threads = want if K >= PARALLEL_MIN_BEADS else 1
        numba.set_num_threads(max(1, want))
        sim = cls(config=config, state=state, material=material, controller=controller, dt=dt, threads=threads,
                  sites=sites)
        sim._alloc()
        return sim

    def _alloc(self) -> None:
        K = self.state.scaled.shape[0]
        T = self.threads
        self._work = _k.new_work(T, K)
        self._primed = None  # _primed_key of the pass a sample left in _work (sample, _unprime_if_stale)
        R = self.material.radius
        self.rlist = 2.0 * R + self.config.engine.skin * R
        t0 = time.perf_counter()
        self.pairs = PairList.build(self.state.scaled, self.state.lengths, self.rlist, self.threads > 1)
        self._spread = _index_spread(self.pairs, self._period)
        self.timers["rebuild"] += time.perf_counter() - t0

    @property
    def _period(self) -> int:
        """The bead order's period (beads per site block) of a lattice stepped site by site, else 0."""
        return self.beads // self.sites if self.sites > 1 else 0

    @property
    def beads(self) -> int:
        return int(self.state.scaled.shape[0])

    def forces(self):
        """Force pass at the current state (ForcePass: forces, energy, virial, ...).  On one thread the serial
        pass over the whole pair list; on more (large cells) the step kernel's parallel pass over its runs and
        the rest (a sample every 100 steps was ~7 % of a two-thread BCC 30^3 run serially), whose sums differ
        from the serial ones in round-off only (as the run's own trajectory on two threads does)."""
        pl, m, st = self.pairs, self.material, self.state
        if self.threads > 1:
            kw = dict(pairs=(pl.rest_i, pl.rest_j, pl.rest_shift), runs=pl.runs, mic=pl.minimum_image,
                      threads=self.threads, parallel=True)
        else:
            kw = dict(pairs=(pl.i, pl.j, pl.shift))
        return evaluate(st.lengths, st.scaled, m.radius, m.k, m.kso, law=m.law, **kw)

    def sample(self) -> dict:
        """The observables of now (one timeseries row).  On more than one thread its full pass is the step
        kernel's own (:meth:`forces`' numbers), made into the kernel's buffers and left there: a sample falls
        on a step that needs the sums (``output.sample_every`` is a multiple of ``global_update`` by default),
        and the next :meth:`advance` takes that pass as its first step's instead of making it again, while the
        state, cell and pair list are as they were (:meth:`_primed_key`)."""
        t0 = time.perf_counter()
        if self.threads > 1:
            sy, pr, _, wk = self._kernel_args()
            fp = from_sums(_k.primed_full_pass(sy, pr, wk, self.material.law))
            self._primed = self._primed_key()
        else:
            fp = self.forces()
        row = sample(self.state, fp, self.material.radius, self.config.loading.sigma0, self.material.mass)
        self.timers["sample"] += time.perf_counter() - t0
        return row

    def _primed_key(self) -> tuple:
        """What a primed pass (:meth:`sample`) depends on beside the positions: step, cell, pair list."""
        st, pl = self.state, self.pairs
        return st.step, st.lengths.tobytes(), id(pl), pl.builds, id(self._work)

    def _unprime_if_stale(self) -> None:
        """Clear the kernel's buffers of a sample's pass that is no longer of the present state."""
        wk = self._work
        if wk.primed[0] and not (self._primed == self._primed_key() and _k.same_rows(wk.s, self.state.scaled)):
            wk.fbuf[:] = 0.0
            wk.primed[0] = 0

    def advance(self, nsteps: int) -> int:
        """Run up to ``nsteps`` steps (rebuilding the pair list as needed).  Returns the status code
        (CHUNK_DONE or CONVERGED); raises SimulationError on numerical failure."""
        st = self.state
        left = nsteps
        self._unprime_if_stale()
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
                pl.rebuild(st.scaled, st.lengths, self.threads > 1)
                if self.beads >= SORT_MIN_BEADS and _index_spread(pl, self._period) > 2.0 * self._spread:
                    # beads have wandered far from a cache-friendly order: re-sort them spatially
                    self._sort_beads()
                    pl.rebuild(st.scaled, st.lengths, self.threads > 1)
                    self._spread = _index_spread(pl, self._period)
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
        pairs = _layout.Pairs(pl.rest_i, pl.rest_j, pl.rest_shift, pl.runs, pl.drift, pl.lengths, pl.rlist,
                              pl.minimum_image, *pl.kick_spans(self._work.fbuf.shape[0], self.beads))
        ctl = self.controller
        if st.step < self.hold_until:  # after a kick: no convergence test (it would stop every step unmoved)
            ctl = dataclasses.replace(ctl, max_unbalanced=-1.0)
        return system, pairs, ctl.kernel_control(st.controller), self._work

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
        _k.to_rows(system.s, work.s)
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
        self.as_stopped = ck.as_stopped
        self.pending_certificate = ck.pending_certificate
        self.branched_from = ck.branched_from

    @property
    def goal(self) -> np.ndarray:
        """Goal stress (3,) [Pa] of the controller (compression < 0)."""
        return np.asarray(self.controller.goal, dtype=np.float64)

    def relaxed(self, target: float = RELAX_TARGET, max_steps: int | None = None, start=None):
        """A copy of the present packing relaxed by damped steps at fixed cell (no noise, damping
        :data:`RELAX_DAMPING`, time step :func:`_relaxation_step`), for the certificate.

        The controller stops at an unbalanced force of 1e-3, where eigenvalues are resolved only to ~1e-3 x
        the stiffness scale (:func:`beadpress.engine.stability.resolvable_floor`); relaxing the forces first
        makes the counted negative modes real.  Chunks of :data:`RELAX_CHUNK` steps until the unbalanced force
        is below ``target``, or it grows past 10 x the best seen (the state runs away from a saddle: the
        instability is real, and the best state is kept), or ``max_steps`` (``output.stability_relax_steps``).
        ``start``: ``(box, positions)`` to relax instead of the present packing (an earlier return value, to
        relax further).  Returns ``(box (3,), positions (K, 3) in this simulation's bead order, info)``, info:
        steps, unbalanced_before, unbalanced (of the returned state), ending (converged / runaway / budget)."""
        import dataclasses

        st, m = self.state, self.material
        box0, pos0 = (st.lengths.copy(), st.positions) if start is None else (np.array(start[0]), start[1])
        max_steps = self.config.output.stability_relax_steps if max_steps is None else max_steps
        cfg = self.config
        quiet = dataclasses.replace(cfg, packing=dataclasses.replace(cfg.packing, noise=0.0),
                                    loading=dataclasses.replace(cfg.loading, damping=RELAX_DAMPING))
        relax = Simulation.from_arrays(quiet, box0, pos0, m, PeriTriax.fixed_cell())
        relax.dt = _relaxation_step(relax)  # a minimiser: the largest step that is safely stable
        u0 = float(relax.sample()["unbalanced"])
        best = (u0, relax.state.positions)
        ending = "converged" if u0 < target else "budget"
        while ending == "budget" and relax.state.step < max_steps:
            relax.advance(min(RELAX_CHUNK, max_steps - relax.state.step))
            u = float(relax.sample()["unbalanced"])
            if u < best[0]:
                best = (u, relax.state.positions)
            if u < target:
                ending = "converged"
            elif not u < 10.0 * best[0]:
                ending = "runaway"
        numba.set_num_threads(max(1, self.threads))
        pos = np.empty_like(best[1])
        pos[relax.state.ids] = best[1]  # undo any spatial re-sort of the copy
        return relax.state.lengths.copy(), pos, dict(steps=int(relax.state.step), unbalanced_before=u0,
                                                     unbalanced=best[0], ending=ending)

    def state_key(self) -> str:
        """A fingerprint of the present state as the certificate sees it (SHA-256 of step, cell, scaled
        positions, bead order and goal stress): the certificate of a state with this key is that of this one
        (:meth:`certify` depends on nothing else but the config, which a branch shares with its trunk)."""
        import hashlib

        st = self.state
        h = hashlib.sha256(np.int64(st.step).tobytes())
        for a in (st.lengths, st.scaled, st.ids, self.goal):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def certify(self):
        """Stability certificate of the present state at the goal stress
        (:func:`beadpress.engine.stability.certify`), taken on the :meth:`relaxed` copy (the run's own state is
        not changed) with the floor that copy's residual force resolves; ``certificate.relaxation`` says how
        the relaxation ended.  No warm start from an earlier certificate: its basis of a degenerate negative
        subspace would depend on the run's history, which a checkpoint does not hold, and the random kick is
        drawn in that basis (a resumed run must kick as the uninterrupted one).

        Only the lowest eigenvalue is converged (and every negative one: :data:`RUN_EIGENVALUES`).  In two
        stages, because relaxing cost more than the eigensolver at large N (BCC 30^3: 20 000 damped steps at
        the run's time step against ~15 CPU-s of LOBPCG): relaxed to :data:`RELAX_STAGE` and certified; if
        that certificate is not decisive (:func:`_decisive`), relaxed on to :data:`RELAX_TARGET` (within the
        same step budget) and certified again.  A decisive certificate has every computed eigenvalue either an
        exact zero mode (|lambda| <= NEGATIVE_TOL x scale: beads without contacts) or beyond RELAX_MARGIN x its
        floor, so its signs and its count of negative modes are those of the fully relaxed state (eigenvalues
        move by O(u) with the residual u, :func:`beadpress.engine.stability.resolvable_floor`).

        A branch (:func:`branch`) takes its first stop's certificate from the trunk's file
        (``shared_certificate``, :data:`beadpress.engine.rundir.BRANCH_CERTIFICATE`) when its
        :meth:`state_key` is this state's: the same state and config give the same certificate, bit for bit
        (at a state off its lattice the iterative solver's can cost more than the run's steps; at a near-ideal
        SC / BCC lattice it is Bloch's, :mod:`beadpress.engine.bloch`, a second at 54 000 beads)."""
        from threadpoolctl import threadpool_limits

        from beadpress.engine import stability

        t0 = time.perf_counter()
        if self.shared_certificate is not None:  # this state's certificate, made by the trunk (branch)
            from beadpress.engine import checkpoint as bck

            # the branch point's state comes once: later certificates do not look at the file again
            cert = bck.load_certificate(self.shared_certificate, self.state_key())
            self.shared_certificate = None
            if cert is not None:
                self.timers["certify"] = self.timers.get("certify", 0.0) + time.perf_counter() - t0
                return cert
        m = self.material
        budget = self.config.output.stability_relax_steps

        def certify(box, pos, info):
            with threadpool_limits(1, "blas"):  # BLAS threads only contend with the numba ones (and a sweep's)
                return stability.certify(box, pos, m.radius, m.k, self.goal, law=m.law, eigenvalues=RUN_EIGENVALUES,
                                         floor=stability.resolvable_floor(info["unbalanced"]), threads=self.threads)

        box, pos, info = self.relaxed(target=RELAX_STAGE, max_steps=budget)
        cert = certify(box, pos, info)
        if info["unbalanced"] > RELAX_TARGET and info["ending"] == "converged" and not _decisive(cert):
            box, pos, more = self.relaxed(max_steps=budget - info["steps"], start=(box, pos))
            info = dict(more, steps=info["steps"] + more["steps"], unbalanced_before=info["unbalanced_before"])
            cert = certify(box, pos, info)
        cert.relaxation = info
        self.timers["certify"] = self.timers.get("certify", 0.0) + time.perf_counter() - t0
        return cert

    def kick(self, cert, amplitude: float) -> None:
        """Move the packing down from the saddle ``cert`` (an unstable :class:`~beadpress.engine.stability.
        Certificate`): along a direction drawn at random within the subspace of its negative modes (Gaussian
        weights, so uniform on the unit sphere of that subspace, either sign), seeded by (packing.seed, kick
        number) so a resumed run draws the same; beads and cell strains of that combination scaled so that the
        largest displacement (a bead's own, or half a cell edge's change) is ``amplitude`` x R
        (loading.kick).  The pair-list drift bound grows by the bead displacement; the cell change is checked
        by the step kernel's rebuild test; convergence is tested afresh (see below)."""
        rng = np.random.default_rng([int(self.config.packing.seed), int(self.kicks), KICK_STREAM])
        g = rng.standard_normal(cert.mode_count)
        mode, strain = cert.combine(g)
        st, R = self.state, self.material.radius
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

    def stopped_record(self) -> dict:
        """The as-stopped record of now (the controller's test has just passed for the first time): step,
        phi, energy_per_bead, enthalpy_per_bead, strain, stress, unbalanced; ``phase`` filled in later."""
        row = self.sample()
        return dict(step=int(self.state.step), phi=row["phi"], energy_per_bead=row["energy_per_bead"],
                    enthalpy_per_bead=row["enthalpy_per_bead"], strain=[row["ex"], row["ey"], row["ez"]],
                    stress=[row["sxx"], row["syy"], row["szz"]], unbalanced=row["unbalanced"], phase=None)

    @property
    def noise_amplitude(self) -> float:
        """Amplitude [m] of the persistent random displacement, ``packing.noise`` x R, per bead, component and
        step (uniform in [-1, 1) times this); 0 = none.  For the "ulp" and "splitting" models the number itself
        (ulps, which the kernel scales by each coordinate's ulp; the factor of YADE's splitting residues)."""
        p = self.config.packing
        return float(p.noise if p.noise_model in COUNTED_NOISE else p.noise * self.material.radius)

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


def _index_spread(pl: PairList, period: int = 0) -> float:
    """Mean |i - j| over the pair list: how far apart in memory paired beads are.  With a ``period`` C > 0
    (beads in blocks of C, a lattice stepped site by site, Simulation.from_arrays), |i - j| folded into
    [0, C / 2], the distance of the cell indices: a bead and its neighbour on another site sit about C apart
    but are read as two streams walking together.  Compiled (``_kernels.neighbors.index_spread``: an exact
    integer sum over the count, the same float as NumPy's mean of d)."""
    return float(_nb.index_spread(pl.i, pl.j, int(period)))


def load(run_dir) -> Result:
    """The :class:`Result` of a finished run directory (summary.json, timeseries.csv, final.extxyz).

    The state is rebuilt from final.extxyz (:func:`beadpress.frames.read_frame`: positions, non-affine
    velocities, cell; the reference cell from the summary's strain); bead order is the file's.  ConfigError
    when ``run_dir`` is not a finished run."""
    d = Path(run_dir)
    rd = rundir.RunDir(d)
    config = rd.config()
    try:
        summary = rundir.Summary.read(rd.summary_file).to_dict()
    except FileNotFoundError:
        raise ConfigError(f"{str(d)!r} is not a finished run (no {rundir.SUMMARY})") from None
    except rundir.SummaryError as e:
        raise ConfigError(f"{str(d)!r}: {rundir.SUMMARY} unreadable ({e.cause or e})") from None
    samples = rd.timeseries()
    try:
        fr = bio.read_frame(rd.final_file)
    except (bio.StructureFileError, IndexError, StopIteration) as e:
        raise ConfigError(f"{str(d)!r}: {rundir.FINAL} unreadable ({e})") from None
    box = fr.lengths
    state = State.from_positions(box, fr.positions)
    state.velocity[:] = fr.velocities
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
                         f"continue with beadpress.resume({str(outdir)!r}) or: beadpress run --resume {outdir}")

    def __str__(self) -> str:
        return str(self.args[0])


def run(config: Config | None = None, out=None, progress: bool = False, write: bool = True,
        writers: list | None = None, force: bool = False, start=None, frame: int = -1,
        branch_point: bool = False) -> Result:
    """Run one compression to convergence (or ``loading.max_steps``).

    ``out``: run directory (default :func:`beadpress.engine.rundir.default_outdir`); ``progress``: True (or "bar") a
    progress line on stderr for a terminal, "log" thermo-style log lines on stderr for a batch job
    (:func:`beadpress.engine.writers.progress_writers`); ``write=False`` runs with no writers (everything stays in
    memory); ``writers`` replaces the default writers (:func:`beadpress.engine.writers.default_writers`).
    ``start``: a structure to start from instead of the config's lattice -- a file or run directory (frame
    ``frame``), ASE Atoms or a ``(box, positions)`` pair (:mod:`beadpress.engine.start`); the run directory keeps a
    copy (``start.extxyz``) that ``packing.start`` then names, so it resumes.  ``branch_point``: keep the state of
    the controller's first stop in ``branch.npz``, from which :func:`branch` continues the same run with other
    seeds.  Returns a :class:`Result`; raises ConfigError on bad input (a run too large for the memory available:
    ``limits.SizeError``; a directory in use by another process: ``rundir.Locked``), SimulationError on blow-up,
    OutputError (an OSError) when a file cannot be written and :class:`Interrupted` after SIGINT/SIGTERM (checkpoint
    written).

    A run already finished in ``out`` (its summary.json exists, same config) is not run again: its
    :class:`Result` is returned (:func:`load`, with ``reused`` True) and a line on stderr says so, so a notebook
    cell can be re-run.  ``force=True`` discards it and runs afresh.
    """
    import dataclasses

    config = config or Config()
    source = None
    if start is None and config.packing.start:
        start, frame = config.packing.start, config.packing.start_frame
    if start is not None:
        import os

        source = dict(source=os.path.realpath(start) if isinstance(start, (str, Path)) else type(start).__name__,
                      frame=int(frame))
        start = bstart.read(start, frame)  # read before the run directory is prepared (it may be the source)
        bstart.check_scale(*start, config.material.radius, f"start structure {source['source']}")
    else:
        limits.check(config)  # before anything is allocated or written
    outdir = Path(out) if out is not None else rundir.default_outdir(config)
    if not write:
        sim = Simulation.from_config(config, start=start)
        sim.start_source = source
        return _drive(sim, None, _writers(sim, outdir, progress, write, writers), None)
    if start is not None:  # the run directory keeps a copy of the start, which its config names (for resume)
        copy = (outdir / rundir.START).resolve()
        config = dataclasses.replace(config, packing=dataclasses.replace(config.packing, start=str(copy),
                                                                         start_frame=-1))
    try:
        held = rundir.prepare(outdir, config, force=force)
    except AlreadyComplete as e:  # a notebook re-running its cell: the finished run's result, not an error
        print(f"beadpress: {e}; returning its result (beadpress.load)", file=sys.stderr)
        res = load(outdir)
        res.reused = True
        return res
    with held, _ResumeHint(outdir):
        # built before anything is written: a packing refused here leaves no half-made run directory
        sim = Simulation.from_config(config, start=start)
        sim.start_source = source
        if start is not None:
            bstart.write(copy, *start, config.material.radius)
        files.write_toml(outdir / rundir.CONFIG, config.to_dict())
        return _drive(sim, outdir, _writers(sim, outdir, progress, write, writers, branch_point), None)


def resume(out, progress: bool = False, branch_point: bool = False) -> Result:
    """Continue the run in directory ``out`` from its checkpoint (from step 0 if it has none yet);
    ``branch_point`` as in :func:`run` (written if the run has not yet stopped).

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
        rundir.remove_stale_temps(outdir)
        return _resume_locked(outdir, config, progress, branch_point)


def seed_free(config: Config) -> bool:
    """True when the protocol draws nothing from ``packing.seed`` before a kick (no initial perturbation; no
    noise, or YADE's deterministic splitting residues): runs that differ only in the seed are then one
    trajectory up to the controller's first stop, and :func:`branch` can continue them from there."""
    p = config.packing
    return p.perturbation == 0 and (p.noise == 0 or p.noise_model == "splitting") and not p.start


def unseeded(config: dict) -> dict:
    """A config table (``Config.to_dict()``) without ``packing.seed``: what runs that may branch share."""
    return {sec: {k: v for k, v in kv.items() if (sec, k) != ("packing", "seed")} if isinstance(kv, dict) else kv
            for sec, kv in config.items()}


def branch(trunk, config: Config, out, progress: bool = False) -> Result:
    """Run ``config`` in ``out`` from the branch point of the run in ``trunk`` (its ``branch.npz``, written by
    ``run(..., branch_point=True)``): the same run with another ``packing.seed``, from the controller's first
    stop on, instead of from step 0.  The result equals, bit for bit, that of ``run(config)`` (the seed only
    acts from the first kick on, :func:`seed_free`); its summary says ``branched_from`` (run, step) and its
    ``wall_s`` counts only the work done here.  ConfigError when the trunk's config differs in anything but
    the seed, the protocol is not seed-free, the branch point is missing or unusable, or ``out`` holds a
    finished run (:class:`AlreadyComplete`)."""
    import shutil

    from beadpress.engine import checkpoint as bck

    trunk, outdir = Path(trunk), Path(out)
    if not seed_free(config):
        raise ConfigError("branch: the protocol draws from packing.seed before a kick (packing.perturbation "
                          "> 0, or a seeded noise model); run it from step 0")
    ck = bck.load(trunk / rundir.BRANCH)
    mine = config.to_dict()
    if unseeded(ck.config) != unseeded(mine):
        raise ConfigError(f"branch: the run in {str(trunk)!r} has another config than this one (not only "
                          "packing.seed)")
    first_stop = ck.pending_certificate and ck.as_stopped is not None
    never_stopped = ck.done and ck.as_stopped is None  # ran out of steps before any stop: nothing seeded acted
    if ck.kicks or not (first_stop or never_stopped):
        raise bck.CheckpointError(f"{str(trunk / rundir.BRANCH)!r} is not a branch point (a first stop before "
                                  "its certificate, or the end of a run that never stopped)")
    limits.check(config)
    held = rundir.prepare(outdir, config)
    with held, _ResumeHint(outdir):
        files.write_toml(outdir / rundir.CONFIG, mine)
        for name in rundir.TRAJECTORY_FILES.values():  # frames before the branch
            if (trunk / name).is_file():  # (the resume cuts the copy back to the branch point)
                shutil.copyfile(trunk / name, outdir / name)
        bck.save(outdir / rundir.CHECKPOINT, dataclasses.replace(
            ck, config=mine, wall_s=0.0, cpu_s=0.0, branched_from={"run": trunk.name, "step": ck.step}))
        if (trunk / rundir.BRANCH_CERTIFICATE).is_file():  # the branch point's certificate: not made again
            shutil.copyfile(trunk / rundir.BRANCH_CERTIFICATE, outdir / rundir.BRANCH_CERTIFICATE)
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


def _resume_locked(outdir: Path, config: Config, progress: bool, branch_point: bool = False) -> Result:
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
    shared = outdir / rundir.BRANCH_CERTIFICATE
    if sim.branched_from is not None and shared.is_file():
        sim.shared_certificate = shared
    res = _drive(sim, outdir, _writers(sim, outdir, progress, True, None, branch_point), ck)
    if sim.branched_from is not None:
        shared.unlink(missing_ok=True)  # the branch's copy of its trunk's file (the trunk keeps its own)
    return res


def _writers(sim: Simulation, outdir: Path, progress: bool, write: bool, writers, branch_point=False) -> list:
    if writers is not None:
        return list(writers)
    if write:
        return default_writers(sim.config, outdir, sim.beads, progress, branch_point)
    return progress_writers(sim.config, sim.beads, progress)


#: the stop flags of the runs going on in other threads of this process (a Dask worker's), which
#: :func:`request_stop` sets; (the flag list, the thread) pairs
_RUNNING: list = []
#: set by :func:`request_stop` (a sweep stopping): a run starting afterwards in this process stops at once
STOPPING: list = []


def request_stop(signum: int) -> int:
    """Ask every run going on in a non-main thread of this process to stop as SIGINT/SIGTERM would (a
    checkpoint, then :class:`Interrupted`), and runs started later to stop at their first chunk: how a
    stopping sweep reaches the runs of its Dask workers, which receive no signals.  Returns how many runs
    were told."""
    STOPPING.append(signum)
    for stop in list(_RUNNING):
        if not stop:
            stop.append(signum)
    return len(_RUNNING)


def _install_signal_handlers(stop: list, armed: list):
    """SIGINT/SIGTERM set a flag the run loop checks between chunks (a second signal interrupts at once, and
    so does the first once ``armed`` is non-empty: stepping is over and its checkpoint on disk, so the
    certificate and the identification that follow are cut short, not waited for).
    Only in the main thread (Dask workers and other threads keep the process's handlers; there
    :func:`request_stop` sets the flag)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        _RUNNING.append(stop)
        if STOPPING:
            stop.append(STOPPING[0])
        return {"running": stop}

    def handler(signum, frame):
        first = not stop
        stop.append(signum)
        if not first or armed:
            raise KeyboardInterrupt

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):
            pass
    return old


def _restore_signal_handlers(old: dict) -> None:
    import signal

    if "running" in old:
        stop = old["running"]
        _RUNNING[:] = [s for s in _RUNNING if s is not stop]
        return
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
               wall_before=ck.wall_s if ck else 0.0, cpu_before=ck.cpu_s if ck else 0.0)
    triggered = [w for w in writers if w.trigger is not None]

    def fire(status) -> None:
        step = sim.state.step
        if sampling.fires(step) and status != _k.CONVERGED and (not run_.samples or run_.samples[-1]["step"] != step):
            run_.samples.append(sim.sample())
        for w in triggered:
            if w.trigger.fires(step):
                w.write(run_)

    stop: list = []
    armed: list = []  # non-empty while a signal interrupts at once (a checkpoint holds what the run would lose)
    old_handlers = _install_signal_handlers(stop, armed) if outdir is not None else {}
    # a checkpoint written after the last step (before the final files): only the final files are left to write
    status = _k.CONVERGED if ck is not None and ck.done and ck.converged else _k.CHUNK_DONE
    stability = updaters.Stability(sim, run_, armed)  # the controller's stop: certificate, kick

    try:
        for w in writers:
            w.start(run_)
        fire(status)
        if ck is not None and ck.pending_certificate:
            status = stability.at_stop(_k.CONVERGED)  # interrupted while certifying: certify again, go on
        while sim.state.step < ld.max_steps and status != _k.CONVERGED:
            if stop:
                for w in writers:
                    w.interrupted(run_)
                raise Interrupted(stop[0], sim.state.step, outdir)
            step = sim.state.step
            hold = stability.next_after(step)
            nxt = min([ld.max_steps, sampling.next_after(step)] + [w.trigger.next_after(step) for w in triggered]
                      + ([hold] if hold is not None else []))
            good = sim.snapshot()
            try:
                status = sim.advance(nxt - step)
            except SimulationError as e:
                extra = "".join(w.failed(run_, e, good) for w in writers)
                raise _failed(sim, e, good, extra) from None
            stability.after_chunk()
            status = stability.at_stop(status)
            run_.done = status == _k.CONVERGED or sim.state.step >= ld.max_steps
            fire(status)
        wall = run_.wall()
        if run_.samples[-1]["step"] != sim.state.step:
            run_.samples.append(sim.sample())
        # stepping is over: from here a checkpoint holds it (a signal now ends the run at once, losing nothing)
        run_.converged = status == _k.CONVERGED
        for w in writers:
            w.stepped(run_)
        armed.append(True)
        if stop:  # a signal came while the last chunk or its certificate ran: the checkpoint is on disk now
            raise KeyboardInterrupt
        certificate = stability.final()
        unstable = status == _k.CONVERGED and certificate is not None and not certificate.stable
        run_.converged = status == _k.CONVERGED and not unstable
        summary = _summary(sim, run_.samples[-1], run_.converged, wall, unstable, cpu=run_.cpu())
        if certificate is not None:
            summary.stability = certificate.to_dict()
        if o.identify:
            run_.phase("identifying the structure")
            summary.phase, summary.phase_fractions = updaters.identify(sim)
        summary.as_stopped = _as_stopped(sim, summary)
        if sim.branched_from is not None:
            summary.branched_from = dict(sim.branched_from)
        run_.summary = summary.to_dict()
        for w in writers:
            w.finish(run_)
    except KeyboardInterrupt as e:
        if not armed or isinstance(e, Interrupted) or outdir is None:
            raise
        for w in writers:
            w.interrupted(run_)
        raise Interrupted(stop[0] if stop else 2, sim.state.step, outdir) from None
    finally:
        _restore_signal_handlers(old_handlers)
        for w in writers:
            w.close()
    return Result(summary=run_.summary, samples=run_.samples, state=sim.state, config=config, outdir=outdir)


def _as_stopped(sim: Simulation, summary: rundir.Summary) -> dict | None:
    """summary.json ``as_stopped``: the state where the controller's test first passed (None if it never
    did); its phase is the final one when the run ended there (no kick since)."""
    a = sim.as_stopped
    if a is None:
        return None
    a = dict(a)
    if a["phase"] is None and a["step"] == summary.steps:
        a["phase"] = summary.phase
    return a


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


def _summary(sim: Simulation, final: dict, converged: bool, wall: float, unstable: bool = False,
             cpu: float | None = None) -> rundir.Summary:
    """The :class:`~beadpress.engine.rundir.Summary` of the run as it ends (``final``: its last sample);
    stability, phase and as_stopped are filled in by the run loop."""
    c = sim.config
    st = sim.state
    steps = st.step
    return rundir.Summary(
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
        kinetic_per_bead=final["kinetic_per_bead"], dt=sim.dt, time=st.time, wall_s=wall, cpu_s=cpu,
        bead_steps_per_s=sim.beads * steps / wall if wall > 0 else 0.0, threads=sim.threads,
        pair_list_builds=sim.rebuilds + 1, version=_version(), provenance=provenance(sim.threads),
        start=(sim.start_source or {"source": c.packing.start, "frame": c.packing.start_frame})
        if (sim.start_source or c.packing.start) else None,
    )


def _version() -> str:
    from beadpress import __version__
    return __version__
