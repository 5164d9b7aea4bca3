"""Outputs of a run, applied by the run loop on triggers (as HOOMD-blue's writers, YADE's PyRunner).

The loop in :mod:`beadpress.engine.simulate` knows nothing about files: it advances the simulation to the
next step at which a trigger fires, takes a sample when the sampling trigger fires, and calls every writer
whose trigger fires.  A new output is a new :class:`Writer`; ``write=False`` means a run with no writers.

Hooks of a writer (all optional):

* ``start(run)``      before the first step (a resumed run: ``run.resumed`` is the checkpoint);
* ``write(run)``      at every step where ``trigger`` fires (after that step's sample, if any);
* ``sync(run)``       before a checkpoint: flush to disk, return metadata the checkpoint keeps;
* ``interrupted(run)`` SIGINT/SIGTERM arrived (between chunks);
* ``failed(run, err, good)`` a numerical failure (``good``: the last good state); returns a sentence
  to append to the error message, or "";
* ``branch_point(run)`` the controller's test has passed for the first time, before the certificate: the
  state that no seed has acted on yet where the protocol draws nothing before a kick (:class:`BranchPointWriter`);
* ``branch_certified(run, cert, key)`` that state's certificate is made (``key``: the state's
  ``Simulation.state_key``), before any kick: the branches continued from the state can take it;
* ``phase(run, name)`` the run loop enters a phase between steps that takes time of its own ("certifying
  stability", "kick 1 of 3", "identifying the structure"): a display says so;
* ``finish(run)``     after the last step, in list order (``run.summary`` is complete);
* ``close()``         always, last.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from beadpress import files
from beadpress.engine import io as bio
from beadpress.engine import rundir


@dataclass(frozen=True)
class Periodic:
    """Fires at every step that is a multiple of ``period`` (> 0)."""

    period: int

    def fires(self, step: int) -> bool:
        return step % self.period == 0

    def next_after(self, step: int) -> int:
        return (step // self.period + 1) * self.period


class Snapshot:
    """What the writers of one step read, computed once on first use (a compute, as HOOMD-blue's): the
    :class:`~beadpress.engine.io.Frame` of the state (beads in their original order, non-affine velocities, forces),
    its extended-XYZ text, the sample row and the structure row (class fractions).  ``state``/``pairs``: another
    state than the present one (the last good state of a failure)."""

    def __init__(self, sim, run=None, state=None, pairs=None, note: str = ""):
        self.sim, self._run, self._state, self._pairs, self._note = sim, run, state, pairs, note
        self.step = int((state if state is not None else sim.state).step)
        self._frame = self._text = self._sample = self._structure = None

    @property
    def frame(self):
        if self._frame is None:
            self._frame = self.sim.frame_data(self._state, self._pairs, self._note)
        return self._frame

    @property
    def extxyz(self) -> str:
        if self._text is None:
            self._text = bio.extxyz_frame(self.frame)
        return self._text

    @property
    def structure(self) -> dict:
        """The structure row of this step (:func:`structure_row`: class fractions, dominant class)."""
        if self._structure is None:
            st = self._state if self._state is not None else self.sim.state
            self._structure = structure_row(st.step, st.time, st.lengths, st.positions)
        return self._structure

    @property
    def sample(self) -> dict:
        """The sample row of this step: the run's own when it took one here, else computed."""
        if self._sample is None:
            last = self._run.samples[-1] if self._run is not None and self._run.samples else None
            self._sample = last if last is not None and last["step"] == self.step else self.sim.sample()
        return self._sample


@dataclass
class Run:
    """What writers see: the simulation, the samples so far, the directory, the checkpoint resumed from,
    the :attr:`snapshot` of the present step, and, at the end, whether it converged and the summary."""

    sim: object  # beadpress.engine.simulate.Simulation
    outdir: Path | None
    samples: list
    resumed: object = None  # beadpress.engine.checkpoint.Checkpoint or None
    writers: list = field(default_factory=list)
    wall_before: float = 0.0
    cpu_before: float = 0.0
    t0: float = field(default_factory=time.perf_counter)
    c0: float = field(default_factory=time.process_time)
    done: bool = False
    converged: bool = False
    summary: dict | None = None
    _snapshot: Snapshot | None = field(default=None, repr=False)

    @property
    def step(self) -> int:
        return int(self.sim.state.step)

    @property
    def snapshot(self) -> Snapshot:
        """The :class:`Snapshot` of the present step (one per step: every writer reads the same one).  A
        writer that changed the state (none of the default ones does) must not use an older one."""
        if self._snapshot is None or self._snapshot.step != self.step or self._snapshot.sim is not self.sim:
            self._snapshot = Snapshot(self.sim, self)
        return self._snapshot

    def wall(self) -> float:
        """Wall time of the run so far, s (including the time before a resume)."""
        return self.wall_before + time.perf_counter() - self.t0

    def cpu(self) -> float:
        """CPU time of the run so far, s: this process's, all its threads (numba's included), since the run
        (or its resume) began, plus the time before a resume -- its core-seconds, which on a shared machine
        are what it cost, where its wall time also counts the other processes' turns."""
        return self.cpu_before + time.process_time() - self.c0

    def phase(self, name: str) -> None:
        """Tell every writer that the run loop now does ``name`` (one line in the loop per phase)."""
        for w in self.writers:
            w.phase(self, name)


class Writer:
    """Base class: every hook does nothing; ``trigger`` None means the writer acts only at start/end."""

    trigger: Periodic | None = None

    def start(self, run: Run) -> None:
        pass

    def write(self, run: Run) -> None:
        pass

    def sync(self, run: Run) -> dict:
        return {}

    def interrupted(self, run: Run) -> None:
        pass

    def stepped(self, run: Run) -> None:
        """Stepping is over (before the certificate, the identification and the final files)."""

    def failed(self, run: Run, err: Exception, good) -> str:
        return ""

    def branch_point(self, run: Run) -> None:
        pass

    def branch_certified(self, run: Run, cert, key: str) -> None:
        pass

    def phase(self, run: Run, name: str) -> None:
        pass

    def finish(self, run: Run) -> None:
        pass

    def close(self) -> None:
        pass


class TimeSeriesWriter(Writer):
    """timeseries.csv: one row per sample (every sample, written when the trigger fires and at the end)."""

    def __init__(self, path: Path, columns, period: int):
        self.path, self.columns, self.trigger = Path(path), tuple(columns), Periodic(period)
        self._ts = None
        self._n = 0

    def start(self, run: Run) -> None:
        rows = run.samples if run.resumed is not None else None
        self._ts = bio.TimeSeries(self.path, self.columns, rows=rows)
        self._n = len(run.samples) if rows is not None else 0

    def write(self, run: Run) -> None:
        for row in run.samples[self._n:]:
            self._ts.write(row)
        self._n = len(run.samples)

    def sync(self, run: Run) -> dict:
        self.write(run)
        self._ts.sync()  # the rows a checkpoint counts are on disk before it is
        return {}

    finish = write

    def close(self) -> None:
        if self._ts:
            self._ts.close()


class TrajectoryWriter(Writer):
    """The trajectory: a frame every ``period`` steps, the first at the start of a fresh run, in ``fmt``:

    * ``extxyz`` (ASE/OVITO) and ``lammps-dump`` (LAMMPS text dump): appended text; on resume the file is cut
      back to its length at the checkpoint;
    * ``gsd`` (HOOMD-blue, OVITO, freud): appended frames, each with its ``log/`` quantities (step, time,
      stress, strain, energy, phi, ...: :func:`beadpress.engine.io.gsd_log`); on resume the frames after the
      checkpoint are dropped (the checkpoint keeps the frame count in ``trajectory_bytes``).

    The last frame is the final state: after the last step a frame is added unless one was just written.
    """

    def __init__(self, path: Path, period: int, fmt: str = "extxyz"):
        self.path, self.trigger, self.fmt = Path(path), Periodic(period), fmt
        self._fh = None
        self._last = None
        self._frames = 0

    def start(self, run: Run) -> None:
        mark = run.resumed.trajectory_bytes if run.resumed is not None else None
        if mark is not None:
            self._last = run.step  # that frame is in the file already
        if self.fmt == "gsd":
            self._start_gsd(mark)
            return
        try:
            if mark is None:
                self._fh = files.open_nofollow(self.path, "w")  # appended to through the run
            else:
                refuse_link(self.path)
                size = self.path.stat().st_size if self.path.exists() else 0
                end = whole_frames_end(self.path, self.fmt, min(size, mark))
                if end < mark:  # cut back to the last whole frame: a resumed trajectory never holds half a frame
                    _warn_short(self.path, f"{size} < {mark} bytes; cut back to its last whole frame, at byte {end}")
                self._fh = files.open_nofollow(self.path, "a", truncate=end)
        except OSError as e:
            raise files.output_error(self.path, e) from None

    def _start_gsd(self, mark) -> None:
        import gsd.hoomd

        if mark is None:
            self.path.unlink(missing_ok=True)
            return
        refuse_link(self.path)
        try:
            with gsd.hoomd.open(str(self.path), "r") as t:
                keep = [t[i] for i in range(min(len(t), mark))]
        except (OSError, RuntimeError, ValueError):
            keep = []
        if len(keep) < mark:
            _warn_short(self.path, f"{len(keep)} < {mark} frames")
        with files.atomic_path(self.path, keep_suffix=True) as tmp, gsd.hoomd.open(str(tmp), "w") as t:
            for f in keep:
                t.append(f)
        self._frames = len(keep)

    def write(self, run: Run) -> None:
        if self._last == run.step:
            return
        fr = run.snapshot.frame
        if self.fmt == "gsd":
            fr = dataclasses.replace(fr, log=run.snapshot.sample)  # the shared frame stays as it was
            try:
                bio.gsd_append(self.path, fr)
            except OSError as e:
                raise files.output_error(self.path, e) from None
            self._frames += 1
        else:
            text = bio.lammps_dump_frame(fr) if self.fmt == "lammps-dump" else bio.extxyz_frame(fr)
            bio.append_text(self._fh, text)
        self._last = run.step

    def sync(self, run: Run) -> dict:
        if self.fmt == "gsd":
            return {"trajectory_bytes": self._frames}  # gsd_append closes (and flushes) the file each frame
        files.sync(self._fh)
        return {"trajectory_bytes": os.fstat(self._fh.fileno()).st_size}

    finish = write  # the final state (the run's last step is rarely a multiple of the period)

    def close(self) -> None:
        if self._fh:
            try:
                self._fh.close()
            except OSError:  # the rest of a frame that failed to write (the failure was reported already)
                pass


def refuse_link(path: Path) -> None:
    """ConfigError (exit 2) when ``path``, a file of a run directory about to be appended to, is a symbolic link
    (a planted link is never written through)."""
    if files.is_link(path):
        from beadpress.engine.config import ConfigError

        raise ConfigError(f"{str(path)!r} is a symbolic link; a run never writes through one (replace it by the "
                          "file itself, or remove it, then resume)")


def whole_frames_end(path: Path, fmt: str, limit: int) -> int:
    """The byte offset, at most ``limit``, at which the last whole frame of the text trajectory ``path``
    (``fmt`` "extxyz" or "lammps-dump") ends: ``limit`` itself when a frame ends there (the usual case: the
    checkpoint's byte count), else the end of the last frame that lies wholly before it."""
    if limit <= 0:
        return 0
    with open(path, "rb") as fh:
        fh.seek(limit - 1)
        if fh.read(1) == b"\n":
            nxt = fh.readline()
            head = b"ITEM: TIMESTEP" if fmt == "lammps-dump" else None
            if not nxt or (head is not None and nxt.startswith(head)) or (head is None and nxt.strip().isdigit()):
                return limit
        fh.seek(0)
        end = 0
        while True:  # walk whole frames; stop at the first one that does not end by ``limit``
            start = fh.tell()
            first = fh.readline()
            if not first:
                return end
            try:
                if fmt == "lammps-dump":
                    lines = [first] + [fh.readline() for _ in range(3)]
                    n = int(lines[3].split()[0])
                    extra = 5 + n  # BOX BOUNDS + 3 lines + ATOMS header, then n atom lines
                else:
                    n = int(first.split()[0])
                    extra = 1 + n  # comment line, then n atom lines
            except (ValueError, IndexError):
                return end
            if n < 0 or n > limit:
                return end
            for _ in range(extra):
                if not fh.readline().endswith(b"\n"):
                    return end
            if fh.tell() > limit:
                return end
            end = fh.tell()
            if end == start:
                return end


def _warn_short(path: Path, what: str) -> None:
    print(f"beadpress: warning: {path} is shorter than at the checkpoint ({what}): frames before the checkpoint "
          "are missing", file=sys.stderr)


#: trajectory formats: output.trajectory_format -> file suffix (the names: ``rundir.TRAJECTORY_FILES``)
TRAJECTORY_FORMATS = {fmt: Path(name).suffix for fmt, name in rundir.TRAJECTORY_FILES.items()}


class CheckpointWriter(Writer):
    """checkpoint.npz every ``period`` steps (not at the last step) and on SIGINT/SIGTERM; removed once the
    summary is written (place it after :class:`SummaryWriter`)."""

    def __init__(self, path: Path, period: int | None):
        self.path = Path(path)
        self.trigger = Periodic(period) if period else None
        self._last = None

    def start(self, run: Run) -> None:
        self._last = run.resumed.step if run.resumed is not None else None

    def write(self, run: Run) -> None:
        if not run.done and run.step > 0:
            self.save(run)

    def save(self, run: Run, done: bool = False) -> None:
        from beadpress.engine import checkpoint as bck

        if self._last == run.step:
            return
        sim = run.sim
        try:
            meta = {"trajectory_bytes": 0}
            for w in run.writers:
                if w is not self:
                    meta.update(w.sync(run))
            data = bck.Checkpoint(state=sim.state, pairs=sim.pairs, rebuilds=sim.rebuilds, samples=run.samples,
                                  index_spread=sim.index_spread, config=sim.config.to_dict(), wall_s=run.wall(),
                                  cpu_s=run.cpu(), threads=sim.threads, trajectory_bytes=meta["trajectory_bytes"],
                                  version=_version(), done=done, converged=done and run.converged,
                                  kicks=sim.kicks, hold_until=sim.hold_until, as_stopped=sim.as_stopped,
                                  pending_certificate=sim.pending_certificate, branched_from=sim.branched_from)
            bck.save(self.path, data)
        except files.OutputError as e:
            prev = f"the previous checkpoint (step {self._last}) is intact" if self._last is not None else \
                "no earlier checkpoint exists"
            raise files.OutputError(e.errno, f"{e}: checkpoint at step {run.step} not written; {prev}; "
                                  f"free space, then: beadpress run --resume {run.outdir}") from None
        self._last = run.step

    interrupted = save

    def finish(self, run: Run) -> None:
        self.path.unlink(missing_ok=True)


class BranchPointWriter(Writer):
    """branch.npz: a checkpoint of the state where the controller's test first passed, before its certificate
    (and any kick) -- or of the end of stepping when the test never passed -- kept after the run, so that runs
    of the same config with other ``packing.seed`` values continue from it
    (:func:`beadpress.engine.simulate.branch`) instead of repeating the ramp; and beside it
    branch-certificate.npz, that state's certificate, which they take instead of computing it again."""

    def __init__(self, path: Path):
        self._ck = CheckpointWriter(path, None)
        self._cert = Path(path).parent / rundir.BRANCH_CERTIFICATE

    def branch_point(self, run: Run) -> None:
        self._ck.save(run)

    def branch_certified(self, run: Run, cert, key: str) -> None:
        from beadpress.engine import checkpoint as bck

        try:
            bck.save_certificate(self._cert, cert, key)  # the branches take it instead of computing it
        except files.OutputError as e:  # not the run's own output: its branches compute the certificate
            print(f"beadpress: warning: {e}; the seeds branched from this run certify its first stop themselves",
                  file=sys.stderr)

    def stepped(self, run: Run) -> None:
        if run.sim.as_stopped is None:  # stepping ended without a stop: no seed acted, the whole run is shared
            self._ck.save(run, done=True)


class FinalCheckpointWriter(Writer):
    """A checkpoint as soon as stepping is over, before the certificate, the identification, final.extxyz and
    summary.json (place it before :class:`FinalFrameWriter`; the :class:`CheckpointWriter` after
    :class:`SummaryWriter` removes it): a signal or a failed final write after the last step leaves a run that
    ``--resume`` finishes without stepping again, even with ``checkpoint_every = 0`` or a run shorter than it.
    ``converged`` in it is the controller's verdict; the certificate is taken afresh on resume."""

    def __init__(self, checkpoints: CheckpointWriter):
        self.checkpoints = checkpoints

    def stepped(self, run: Run) -> None:
        self.checkpoints.save(run, done=True)

    finish = stepped


class TimedCheckpointWriter(Writer):
    """A checkpoint whenever ``seconds`` of wall time have passed since the last one (output.checkpoint_wall_s),
    checked at every sample: a long run is never more than that much work from its last checkpoint, whatever
    checkpoint_every says (SIGKILL after a pre-emption's SIGTERM loses at most that)."""

    def __init__(self, checkpoints: CheckpointWriter, seconds: float, period: int):
        self.checkpoints, self.seconds = checkpoints, float(seconds)
        self.trigger = Periodic(period)
        self._t = time.perf_counter()

    def start(self, run: Run) -> None:
        self._t = time.perf_counter()

    def write(self, run: Run) -> None:
        if not run.done and run.step > 0 and time.perf_counter() - self._t >= self.seconds:
            self.checkpoints.save(run)
            self._t = time.perf_counter()


class FinalFrameWriter(Writer):
    """final.extxyz, written atomically after the last step."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def start(self, run: Run) -> None:
        self.path.unlink(missing_ok=True)

    def finish(self, run: Run) -> None:
        files.atomic_write(self.path, run.snapshot.extxyz)


class SummaryWriter(Writer):
    """summary.json, written last and atomically: its presence means the run is complete."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def finish(self, run: Run) -> None:
        rundir.Summary.from_dict(run.summary).write(self.path)


class FailureWriter(Writer):
    """After a numerical failure: last_good.extxyz (the state before the failing chunk) and error.txt."""

    def __init__(self, outdir: Path):
        self.outdir = Path(outdir)

    def start(self, run: Run) -> None:
        for name in (rundir.ERROR, rundir.LAST_GOOD):
            (self.outdir / name).unlink(missing_ok=True)

    def failed(self, run: Run, err: Exception, good) -> str:
        state, pairs = good
        path = self.outdir / rundir.LAST_GOOD
        try:
            good_frame = Snapshot(run.sim, state=state, pairs=pairs, note=f"last good state before: {err}")
            files.atomic_write(path, good_frame.extxyz)
            extra = f" Last good state (step {state.step}) saved to {path}."
        except OSError as e:
            extra = f" The last good state could not be saved ({e})."
        try:
            files.atomic_write(self.outdir / rundir.ERROR, f"{err}{extra}\n")
        except OSError:
            pass
        return extra


def stress_error(row: dict, goal, sigma0: float) -> float:
    """The controller's distance to its goal in a sample: max_a |sigma_a - goal_a| / sigma0."""
    return max(abs(row[k] - g) for k, g in zip(("sxx", "syy", "szz"), goal)) / sigma0


def _goal(config) -> tuple:
    return tuple(float(g) for g in config.loading.goal)


class Eta:
    """Wall time left, from the controller's distance to its goal.

    The stress error e = max_a |sigma_a - goal_a| / sigma0 of the last ``window`` samples gives its rate of
    fall per step (a straight line through the oldest and the newest); the steps left are (e - tol) / rate,
    at most those to ``max_steps``, and the seconds are those steps times the wall time per step over the same
    samples.  None -- unknown -- before two samples, while e does not fall (a collapse raises the stress
    error again) and once e is within its tolerance: what is left then, the decay of the unbalanced force
    while the beads settle, has no rate that predicts its end."""

    def __init__(self, tol: float, max_steps: int, window: int = 10):
        from collections import deque

        self.tol, self.max_steps = float(tol), int(max_steps)
        self._hist = deque(maxlen=max(2, int(window)))

    def update(self, step: int, wall: float, err: float) -> float | None:
        """Record a sample (step, wall time [s], stress error) and return the seconds left, or None."""
        if self._hist and step <= self._hist[-1][0]:
            self._hist.clear()  # a step back (resume): start over
        self._hist.append((int(step), float(wall), float(err)))
        if len(self._hist) < 2 or not _finite(err) or err <= self.tol:
            return None
        (s0, w0, e0), (s1, w1, e1) = self._hist[0], self._hist[-1]
        rate = (e0 - e1) / (s1 - s0)
        if not rate > 0 or not w1 > w0:
            return None
        steps = min((e1 - self.tol) / rate, max(self.max_steps - s1, 0))
        return steps * (w1 - w0) / (s1 - s0)


def _clock(seconds) -> str:
    """h:mm:ss of a number of seconds; "–" for None (unknown)."""
    if seconds is None or not _finite(seconds):
        return "–"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class ProgressWriter(Writer):
    """A rich progress line on stderr (stdout carries the summary), updated at every sample; fits 80 columns:

    ``step 58,900 ━━━━━━━━ elapsed 0:00:12 ETA 0:01:03 Δσ/σ0 1.2e-02 unbal 3.4e-02``

    with the tolerances stated once above it.  The bar is the progress towards convergence: for each criterion
    the fraction log(e0 / e) / log(e0 / tol) of the way, in orders of magnitude, from its first value e0 to its
    tolerance (the smaller of the two).  The ETA is :class:`Eta`'s (from the stress error; "–" when it cannot
    be known).  While the run loop certifies, kicks or identifies (:meth:`phase`) the line names that phase;
    after a kick it says how many steps the kicked mode is still given.
    """

    def __init__(self, period: int, config, beads: int):
        self.trigger = Periodic(period)
        ld = config.loading
        self.goal = _goal(config)
        self.sigma0, self.stol, self.utol = ld.sigma0, ld.rel_stress_tol, ld.max_unbalanced
        self.max_steps = ld.max_steps
        self.beads = beads
        self._p = None
        self._e0 = None
        self.eta = Eta(self.stol, ld.max_steps)

    def start(self, run: Run) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        console = Console(stderr=True)
        console.print(f"goal: |Δσ|/σ0 < {self.stol:.0e}, unbalanced < {self.utol:.0e}, at most {self.max_steps:,} "
                      "steps", highlight=False)
        self._p = Progress(TextColumn("step {task.fields[step]:>9}"), BarColumn(bar_width=8),
                           TextColumn("elapsed"), TimeElapsedColumn(), TextColumn("ETA {task.fields[eta]:>7}"),
                           TextColumn("{task.fields[info]}"), transient=False, console=console)
        self._p.start()
        self.task = self._p.add_task("run", total=1000, step="", eta="–", info="")
        if run.samples:
            self._show(run, run.samples[-1])

    def errors(self, row: dict) -> tuple:
        """(stress error / sigma0, unbalanced force) of a sample."""
        es = stress_error(row, self.goal, self.sigma0)
        eu = row["unbalanced"]
        return es, (eu if eu == eu else float("inf"))  # NaN (not yet computed) counts as far away

    def progress(self, row: dict) -> float:
        """Fraction of the way to convergence, in [0, 1] (see the class docstring)."""
        es, eu = self.errors(row)
        if self._e0 is None or not all(map(_finite, self._e0)):
            self._e0 = (max(es, 10 * self.stol), max(eu, 10 * self.utol) if _finite(eu) else eu)

        def frac(e, e0, tol):
            if not _finite(e) or not _finite(e0):
                return 0.0
            import math

            return min(1.0, max(0.0, math.log(e0 / max(e, 1e-300)) / math.log(e0 / tol)))
        return min(frac(es, self._e0[0], self.stol), frac(eu, self._e0[1], self.utol))

    def _show(self, run: Run, row: dict) -> None:
        es, eu = self.errors(row)
        eta = self.eta.update(row["step"], run.wall(), es)
        info = f"Δσ/σ0 {es:.1e} unbal {eu:.1e}"
        sim = run.sim
        if row["step"] < getattr(sim, "hold_until", 0):
            info = f"kick {sim.kicks}: mode grows, {sim.hold_until - row['step']:,} steps"
        # below 1000 until the end: rich stops a finished task's elapsed clock (it would freeze while certifying)
        self._p.update(self.task, completed=min(999.0, 1000 * self.progress(row)), step=f"{row['step']:,}",
                       eta=_clock(eta), info=info)

    def write(self, run: Run) -> None:
        if run.samples:
            self._show(run, run.samples[-1])

    def phase(self, run: Run, name: str) -> None:
        if self._p is not None:
            self._p.update(self.task, step=f"{run.step:,}", eta="–", info=f"{name}...")
            self._p.refresh()

    def finish(self, run: Run) -> None:
        self.write(run)
        if run.converged:
            self._p.update(self.task, completed=1000)

    def close(self) -> None:
        if self._p:
            self._p.stop()


class LogWriter(Writer):
    """Log lines on a stream (default stderr) every ``period`` steps, in LAMMPS's thermo style: a header once,
    then one line per sample with step, time [s], the three normal stresses [Pa], phi, the unbalanced force and
    the elapsed wall time [s]; a ``#`` line for every phase (certifying, kick, identifying) and for the end.
    What ``beadpress run`` writes when stderr is not a terminal (a batch job's log)."""

    HEAD = ("Step", "Time", "Sxx", "Syy", "Szz", "Phi", "Unbalanced", "Elapsed")
    WIDTHS = (10, 12, 13, 13, 13, 9, 11, 9)

    def __init__(self, period: int, config, beads: int, stream=None):
        self.trigger = Periodic(int(period))
        self.config, self.beads = config, beads
        self.stream = stream
        self._last = None

    def _out(self, text: str) -> None:
        fh = self.stream or sys.stderr
        try:
            fh.write(text + "\n")
            fh.flush()
        except (OSError, ValueError):  # a closed or full log must not stop the run
            pass

    def start(self, run: Run) -> None:
        c = self.config
        ld, p = c.loading, c.packing
        what = f"{p.lattice.upper()} {'x'.join(map(str, p.cells))}" if not p.start else f"start {p.start}"
        self._out(f"# beadpress: {what} ({self.beads} beads), goal ({', '.join(f'{g:.4g}' for g in _goal(c))}) Pa, "
                  f"tolerances |Δσ|/σ0 {ld.rel_stress_tol:g}, unbalanced {ld.max_unbalanced:g}, max_steps "
                  f"{ld.max_steps}" + (f"; resumed at step {run.step}" if run.resumed is not None else ""))
        self._out(" ".join(f"{h:>{w}}" for h, w in zip(self.HEAD, self.WIDTHS)))

    def _line(self, run: Run) -> None:
        if not run.samples or run.samples[-1]["step"] != run.step or self._last == run.step:
            return
        r = run.samples[-1]
        vals = (f"{r['step']}", f"{r['time']:.5e}", f"{r['sxx']:.5e}", f"{r['syy']:.5e}", f"{r['szz']:.5e}",
                f"{r['phi']:.6f}", f"{r['unbalanced']:.3e}", f"{run.wall():.1f}")
        self._out(" ".join(f"{v:>{w}}" for v, w in zip(vals, self.WIDTHS)))
        self._last = run.step

    write = _line

    def phase(self, run: Run, name: str) -> None:
        self._out(f"# step {run.step}: {name} (elapsed {run.wall():.1f} s)")

    def finish(self, run: Run) -> None:
        self._line(run)
        s = run.summary or {}
        self._out(f"# step {run.step}: {s.get('status', 'done')} (elapsed {run.wall():.1f} s)")


def _finite(x) -> bool:
    return x == x and x not in (float("inf"), float("-inf"))


#: structure fractions along the run (see :class:`StructureFractionsWriter`)
STRUCTURE_TIMESERIES = rundir.STRUCTURE_TIMESERIES


def structure_row(step, time, box, positions) -> dict:
    """One row of structure_timeseries.csv: step, time, frac_<class> for every class of
    ``beadpress.structure.CLASSES`` (and any other the classifier reports), dominant class."""
    from beadpress.structure import CLASSES, Classifier

    fr = dict(Classifier().compute(box, positions).fractions)
    names = list(CLASSES) + [c for c in fr if c not in CLASSES]
    out = {"step": int(step), "time": float(time)}
    for c in names:
        out[f"frac_{c}"] = float(fr.get(c, 0.0))
    out["dominant"] = max(names, key=lambda c: fr.get(c, 0.0))
    return out


class StructureFractionsWriter(Writer):
    """structure_timeseries.csv: the structure class fractions (``beadpress.structure.Classifier``) every
    ``period`` steps from step 0 and after the last step; flushed at every checkpoint; on resume cut back to the
    rows up to the checkpoint's step.  In the default writers of every run that writes frames with
    ``output.identify`` on."""

    def __init__(self, outdir, period: int):
        if int(period) <= 0:
            raise ValueError(f"period {period!r}: must be > 0")
        self.path = Path(outdir) / STRUCTURE_TIMESERIES
        self.trigger = Periodic(int(period))
        self._fh = None
        self._columns = None
        self._last = None

    def _header(self, r: dict) -> None:
        self._columns = list(r)
        self._fh.write(",".join(self._columns) + "\n")

    def start(self, run: Run) -> None:
        keep = []
        if run.resumed is not None:
            refuse_link(self.path)
        if run.resumed is not None and self.path.exists():
            lines = self.path.read_text().splitlines()
            if lines:
                keep = [lines[0]] + [ln for ln in lines[1:] if ln and _step_of(ln) <= run.step]
        try:
            self._fh = files.open_nofollow(self.path, "w")  # appended to through the run
        except OSError as e:
            raise files.output_error(self.path, e) from None
        if keep:
            self._fh.write("\n".join(keep) + "\n")
            self._columns = keep[0].split(",")
            self._last = int(keep[-1].split(",", 1)[0]) if len(keep) > 1 else None

    def _row(self, run: Run) -> None:
        if self._last == run.step:
            return
        r = run.snapshot.structure
        if self._columns is None:
            self._header(r)
        self._fh.write(",".join(_fmt_cell(r.get(c, 0.0)) for c in self._columns) + "\n")
        self._fh.flush()
        self._last = run.step

    def write(self, run: Run) -> None:
        self._row(run)

    def finish(self, run: Run) -> None:
        self._row(run)

    def sync(self, run: Run) -> dict:
        files.sync(self._fh)
        return {}

    def close(self) -> None:
        if self._fh:
            self._fh.close()


def _step_of(line: str) -> float:
    """The step of a structure_timeseries.csv row (a row cut by a crash counts as past the checkpoint)."""
    try:
        return int(line.split(",", 1)[0])
    except ValueError:
        return float("inf")


def _fmt_cell(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, int):
        return str(v)
    return f"{float(v):.10g}"


#: log lines every this many samples (:class:`LogWriter`, ``progress="log"``)
LOG_EVERY_SAMPLES = 10


def progress_writers(config, beads: int, progress) -> list:
    """What shows a run's progress: ``progress`` True or "bar" -- a :class:`ProgressWriter` (a terminal);
    "log" -- a :class:`LogWriter` every :data:`LOG_EVERY_SAMPLES` samples (a file or pipe); False -- none."""
    o = config.output
    if progress == "log":
        return [LogWriter(LOG_EVERY_SAMPLES * o.sample_every, config, beads)]
    return [ProgressWriter(o.sample_every, config, beads)] if progress else []


def default_writers(config, outdir: Path, beads: int, progress, branch_point: bool = False) -> list:
    """The writers of ``beadpress run``, in the order their ``finish`` must run (``progress``: see
    :func:`progress_writers`; ``branch_point``: keep the state of the first stop, :class:`BranchPointWriter`)."""
    from beadpress.engine.observables import COLUMNS

    o, outdir = config.output, Path(outdir)
    ws: list = [TimeSeriesWriter(outdir / rundir.TIMESERIES, COLUMNS, o.sample_every)]
    ws += progress_writers(config, beads, progress)
    if o.frame_every:
        fmt = o.trajectory_format
        ws.append(TrajectoryWriter(outdir / rundir.TRAJECTORY_FILES[fmt], o.frame_every, fmt))
        if o.identify:  # the structure of every frame, as the run writes it
            ws.append(StructureFractionsWriter(outdir, o.frame_every))
    ck = CheckpointWriter(outdir / rundir.CHECKPOINT, o.checkpoint_every)
    if o.checkpoint_wall_s:
        ws.append(TimedCheckpointWriter(ck, o.checkpoint_wall_s, o.sample_every))
    if branch_point:
        ws.append(BranchPointWriter(outdir / rundir.BRANCH))
    ws += [FailureWriter(outdir), FinalCheckpointWriter(ck), FinalFrameWriter(outdir / rundir.FINAL),
           SummaryWriter(outdir / rundir.SUMMARY), ck]
    return ws


def _version() -> str:
    from beadpress import __version__
    return __version__
