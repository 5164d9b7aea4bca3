"""The run directory: its layout (every file name, once), the schema of its summary, preparing it for a
run, and reading what state it is in.

A run directory holds ``config.toml`` (the fully resolved config), ``timeseries.csv``, a trajectory
(``trajectory.extxyz``, ``.gsd`` or ``.dump``, if frames are written) and ``structure_timeseries.csv`` (its
class fractions), ``checkpoint.npz`` (while running), ``final.extxyz`` and, written last and atomically,
``summary.json``: its presence means the run is complete.  A run from a start structure given as an object
keeps it as ``start.extxyz``.  After a numerical failure it holds ``error.txt`` (one line) and
``last_good.extxyz``; ``.lock`` while a process works in it.  :class:`RunDir` names these paths and reads
them; :class:`Summary` is the schema of ``summary.json`` (written and read only through it).  See
docs/reliability.md.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

from beadpress.engine.config import Config, ConfigError
from beadpress.errors import clip

# The file names of a run directory: each written here once, used everywhere through these names.
CONFIG = "config.toml"
SUMMARY = "summary.json"
TIMESERIES = "timeseries.csv"
FINAL = "final.extxyz"
START = "start.extxyz"
#: output.trajectory_format -> the trajectory's file name
TRAJECTORY_FILES = {"extxyz": "trajectory.extxyz", "gsd": "trajectory.gsd", "lammps-dump": "trajectory.dump"}
TRAJECTORY = TRAJECTORY_FILES["extxyz"]
STRUCTURE_TIMESERIES = "structure_timeseries.csv"
CHECKPOINT = "checkpoint.npz"
BRANCH = "branch.npz"  # the state at the controller's first stop, before any seed acted (simulate.branch)
BRANCH_CERTIFICATE = "branch-certificate.npz"  # that state's certificate, shared with the branches (stability)
ERROR = "error.txt"
LAST_GOOD = "last_good.extxyz"
LOCK = ".lock"
WRITE_PROBE = ".write-test"

#: Files a fresh run removes from its directory (a resume rewrites or removes them itself).
RUN_FILES = (SUMMARY, TIMESERIES, FINAL, *TRAJECTORY_FILES.values(), STRUCTURE_TIMESERIES, CHECKPOINT, BRANCH,
             BRANCH_CERTIFICATE, ERROR, LAST_GOOD)


@dataclass
class Summary:
    """The schema of ``summary.json``: what a finished run reports (SI units; stresses in Pa, compression < 0).

    lattice, cells, beads, dsigma [Pa], seed: the run; steps, converged, status (a phrase, see
    ``simulate.STATUS``), unstable, kicks: how it ended; phi, energy_per_bead, enthalpy_per_bead [J], stress (3,)
    [Pa] (xx, yy, zz), stress_offdiag (3,) [Pa] (yz, xz, xy), strain (3,) ln(L/L0), unbalanced, coordination,
    max_overlap_over_R, kinetic_per_bead [J]: the last sample; dt, time [s], wall_s, cpu_s (the run process's
    CPU time, all threads: its core-seconds), bead_steps_per_s,
    threads, pair_list_builds, version, provenance: how it ran.  Optional: start (a run from a start
    structure), stability (``output.stability``: the certificate), phase and phase_fractions
    (``output.identify``), as_stopped (the state where the controller's test first passed; null if never),
    branched_from ({run, step}: continued from another seed's branch point, ``simulate.branch``).

    Keys this version does not know (a file of another version) are kept in :attr:`extra`; a file read
    (:meth:`from_dict`) is written back with its own keys in its own order, so reading and writing never
    change one.  A summary built here writes its keys in the order of the fields, leaving out the optional
    ones that are None (as_stopped excepted: null says the test never passed)."""

    lattice: str | None = None
    cells: list | None = None
    beads: int | None = None
    dsigma: float | None = None
    seed: int | None = None
    steps: int | None = None
    converged: bool | None = None
    status: str | None = None
    unstable: bool | None = None
    kicks: int | None = None
    phi: float | None = None
    energy_per_bead: float | None = None
    enthalpy_per_bead: float | None = None
    stress: list | None = None
    stress_offdiag: list | None = None
    strain: list | None = None
    unbalanced: float | None = None
    coordination: float | None = None
    max_overlap_over_R: float | None = None
    kinetic_per_bead: float | None = None
    dt: float | None = None
    time: float | None = None
    wall_s: float | None = None
    cpu_s: float | None = None
    bead_steps_per_s: float | None = None
    threads: int | None = None
    pair_list_builds: int | None = None
    version: str | None = None
    provenance: dict | None = None
    start: dict | None = None
    stability: dict | None = None
    phase: str | None = None
    phase_fractions: dict | None = None
    as_stopped: dict | None = None
    branched_from: dict | None = None
    extra: dict = field(default_factory=dict)
    #: the keys of the file this summary was read from, in its order (None: built here)
    source_keys: tuple | None = field(default=None, repr=False, compare=False)

    #: fields left out of a summary built here while they are None
    OPTIONAL = ("start", "stability", "phase", "phase_fractions", "branched_from")

    @classmethod
    def fields(cls) -> tuple:
        """The names of the schema's keys, in the order a summary built here writes them."""
        return tuple(f.name for f in dataclasses.fields(cls) if f.name not in ("extra", "source_keys"))

    @classmethod
    def from_dict(cls, d: dict) -> Summary:
        """The summary of a ``summary.json`` table (every key kept; unknown ones in :attr:`extra`)."""
        if not isinstance(d, dict):
            raise TypeError(f"a summary is a JSON table, not {type(d).__name__}")
        known = set(cls.fields())
        s = cls(**{k: v for k, v in d.items() if k in known}, extra={k: v for k, v in d.items() if k not in known})
        s.source_keys = tuple(d)
        return s

    def to_dict(self) -> dict:
        """The ``summary.json`` table (see the class docstring for which keys, in which order)."""
        values = {k: getattr(self, k) for k in self.fields()}
        if self.source_keys is None:
            out = {k: v for k, v in values.items() if not (v is None and k in self.OPTIONAL)}
        else:
            out = {k: values[k] if k in values else self.extra[k] for k in self.source_keys
                   if k in values or k in self.extra}
            out.update((k, v) for k, v in values.items() if k not in out and v is not None)  # set since read
        out.update((k, v) for k, v in self.extra.items() if k not in out)
        return out

    def get(self, key: str, default=None):
        """The value of ``key`` in the table, ``default`` when the table has no such key."""
        return self.to_dict().get(key, default)

    def to_json(self) -> str:
        """The bytes of ``summary.json`` (2-space indented JSON and a newline; numpy values as numbers)."""
        from beadpress.files import jsonable

        return json.dumps(self.to_dict(), indent=2, default=jsonable) + "\n"

    def write(self, path) -> None:
        """Write ``path`` atomically (:func:`beadpress.files.atomic_write`)."""
        from beadpress.files import atomic_write

        atomic_write(path, self.to_json())

    @classmethod
    def read(cls, path) -> Summary:
        """The summary in file ``path``; :class:`SummaryError` (saying why) when it is unreadable, not JSON or
        not a table, FileNotFoundError when there is no such file."""
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except FileNotFoundError:
            raise
        except TypeError:
            raise SummaryError("not a JSON table") from None
        except (OSError, ValueError, RecursionError) as e:
            raise SummaryError(f"{type(e).__name__}: {clip(e, 120)}", e) from None


class SummaryError(ValueError):
    """A summary.json that cannot be read (the message says why, in a few words; ``cause``: the error of the
    reading or parsing, None for a file that is JSON but not a table)."""

    def __init__(self, why: str, cause: BaseException | None = None):
        super().__init__(why)
        self.cause = cause


def default_outdir(config: Config) -> Path:
    """``runs/<lattice>_<nx>x<ny>x<nz>_ds<dsigma>_seed<seed>`` under the working directory, or, for a run
    from a start structure, ``runs/from-<name>_ds<dsigma>_seed<seed>`` (name: the run directory or file)."""
    p = config.packing
    tail = f"_ds{config.loading.dsigma:g}_seed{p.seed}"
    if p.start:
        src = Path(p.start)
        name = src.parent.name if src.name in (FINAL, START) else src.stem
        return Path("runs") / f"from-{name}{tail}"
    nx, ny, nz = p.cells
    return Path("runs") / f"{p.lattice}_{nx}x{ny}x{nz}{tail}"


def probe_writable(out: Path, created: bool) -> None:
    """ConfigError unless a file can be created in ``out`` (``created``: remove ``out`` again on failure)."""
    from beadpress.files import temp_name

    try:
        probe = temp_name(out / WRITE_PROBE)  # a fresh name, created exclusively: no planted link is followed
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644))
        probe.unlink()
    except OSError as e:
        if created:
            try:
                out.rmdir()
            except OSError:
                pass
        raise ConfigError(f"output directory {str(out)!r} is not writable: {e.strerror}") from None


class AlreadyComplete(ConfigError):
    """A run directory whose summary.json exists: nothing to do (``force=True``, ``--force``, redoes a fresh
    run; :func:`beadpress.engine.simulate.run` returns the finished result instead of raising this)."""


class Locked(ConfigError):
    """The run directory is in use by another live process (its pid is in ``DIR/.lock``)."""


#: locks this process holds: (real path of the directory, thread id) -> RunLock
_HELD: dict = {}


class RunLock:
    """An advisory lock on a run directory: ``DIR/.lock`` holds the holder's pid and an exclusive ``flock``.

    The kernel drops the flock when the holder dies (even by ``kill -9``), so a lock file left by a dead
    process is taken over.  Released (and the file removed) by :meth:`release` or on ``with`` exit.  A lock
    taken with ``reentrant=True`` (a sweep locks a run directory before it looks inside, then calls
    :func:`beadpress.run`) may be taken again by the thread that holds it: a no-op handle that leaves the
    outer lock in place.  Any other lock refuses every second taker, in this process too."""

    def __init__(self, directory, reentrant: bool = False):
        self.path = Path(directory) / LOCK
        self.fd = None
        self.created = False  # set by prepare(): release() then removes the directory if nothing is in it
        self._key = (os.path.realpath(directory), threading.get_ident())
        self.nested = self._key in _HELD
        if self.nested:
            return
        for _ in range(10):  # another process may remove the file between our open and our flock: retry
            fd = self._try()
            if fd is not None:
                self.fd = fd
                if reentrant:
                    _HELD[self._key] = self
                return
        raise Locked(f"run directory {str(self.path.parent)!r} could not be locked (its lock file keeps "
                     "changing); try again")

    def _try(self):
        import fcntl

        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as e:
            raise ConfigError(f"run directory {str(self.path.parent)!r}: cannot create its lock file "
                              f"({e.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = _read_pid(fd)
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                who = f"process {holder}" if holder else "another process"
                raise Locked(f"run directory {str(self.path.parent)!r} is in use by {who} (lock file "
                             f"{str(self.path)!r}); wait for that run to end") from None
            if holder and holder != os.getpid() and _alive(holder):  # no flock here (e.g. NFS): the pid decides
                raise Locked(f"run directory {str(self.path.parent)!r} is in use by process {holder} (lock "
                             f"file {str(self.path)!r}); wait for that run to end") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
        except OSError:
            same = False
        if not same:  # the holder released and removed it between our open and our flock
            os.close(fd)
            return None
        old = _read_pid(fd)
        if old and old != os.getpid():
            print(f"beadpress: warning: taking over the lock of process {old}, which no longer runs "
                  f"({str(self.path)!r})", file=sys.stderr)
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as e:  # a full disk: nothing of this run may stay behind
            try:
                self.path.unlink()
            except OSError:
                pass
            os.close(fd)
            from beadpress.files import output_error

            raise output_error(self.path, e) from None
        return fd

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # while still holding it: nobody can have locked this file
        except OSError:
            pass
        if self.created:  # a run refused before it wrote anything leaves no directory behind
            try:
                self.path.parent.rmdir()
            except OSError:
                pass
        os.close(self.fd)
        self.fd = None
        _HELD.pop(self._key, None)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _read_pid(fd) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except (OSError, ValueError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def lock(directory, reentrant: bool = False) -> RunLock:
    """Lock run directory ``directory`` (which must exist): :class:`Locked` (exit 2) when another live
    process holds it (see :class:`RunLock` for ``reentrant``)."""
    return RunLock(directory, reentrant)


def read_summary(d) -> dict | None:
    """The summary.json of run directory ``d`` as a dict (:meth:`RunDir.summary`), None when there is none;
    ConfigError when it is corrupt (unreadable, not JSON, not a table)."""
    s = RunDir(d).summary()
    return None if s is None else s.to_dict()


def prepare(out, config: Config, force: bool = False) -> RunLock:
    """Create ``out`` and lock it; refuse (ConfigError) a directory that holds a different run, is in use by
    another process (:class:`Locked`) or cannot be written, and (:class:`AlreadyComplete`) one that holds this
    run finished, unless ``force``.  Returns the lock, to release when the run ends (a directory created here
    and still empty then is removed).

    A directory holding the same config, unfinished, is reused: a fresh run starts from step 0 and removes the
    old outputs and checkpoint (``resume`` continues from the checkpoint instead).  The lock is taken before
    anything in the directory is read or touched."""
    out = Path(out)
    cfgfile = out / CONFIG
    if out.exists() and not out.is_dir():
        raise ConfigError(f"output directory {str(out)!r} exists and is not a directory")
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"output directory {str(out)!r} is not writable: {e.strerror}") from None
    try:
        lk = lock(out)
    except BaseException:
        if created:
            try:
                out.rmdir()
            except OSError:
                pass
        raise
    lk.created = created and not lk.nested
    try:
        probe_writable(out, False)
        if cfgfile.exists() or cfgfile.is_symlink():
            try:
                old = Config.from_toml(cfgfile).to_dict() if not cfgfile.is_symlink() else None
            except ConfigError:
                old = None
            if old != config.to_dict():
                raise ConfigError(f"output directory {str(out)!r} already holds a different run "
                                  "(its config.toml differs); choose another output directory or remove it")
        if not force and cfgfile.exists() and (out / SUMMARY).exists():
            read_summary(out)  # a corrupt one: ConfigError
            raise AlreadyComplete(f"run {str(out)!r} is already complete (summary.json exists); nothing done "
                                  "(force=True, on the command line --force, redoes it)")
        for name in RUN_FILES:
            (out / name).unlink(missing_ok=True)
        remove_stale_temps(out)
    except BaseException:
        lk.release()
        raise
    return lk


def remove_stale_temps(out) -> None:
    """Remove the temporary files a killed run left in run directory ``out`` (under its lock)."""
    from beadpress.files import stale_temps

    for name in RUN_FILES + (CONFIG, START):
        for p in stale_temps(Path(out) / name):
            try:
                p.unlink()
            except OSError:
                pass


def load_config(outdir: Path) -> Config:
    """The config of run directory ``outdir`` (ConfigError when it is not one)."""
    return RunDir(outdir).config()


def status(d) -> dict:
    """State of one run directory (:meth:`RunDir.status`)."""
    return RunDir(d).status()


class RunDir:
    """A run directory ``path``: the paths of its files and the readers of what they hold.

    Every file of a run directory is named by this module's constants (:data:`CONFIG`, :data:`SUMMARY`, ...);
    the properties give their paths here, the methods read them (``summary()``, ``config()``, ``status()``,
    ``timeseries()``, ``error()``)."""

    def __init__(self, path):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __truediv__(self, name) -> Path:
        return self.path / name

    config_file = property(lambda self: self.path / CONFIG, doc="config.toml: the fully resolved config")
    summary_file = property(lambda self: self.path / SUMMARY, doc="summary.json: written last (complete)")
    timeseries_file = property(lambda self: self.path / TIMESERIES, doc="timeseries.csv: one row per sample")
    final_file = property(lambda self: self.path / FINAL, doc="final.extxyz: the final state")
    start_file = property(lambda self: self.path / START, doc="start.extxyz: a start structure's copy")
    structure_timeseries_file = property(lambda self: self.path / STRUCTURE_TIMESERIES,
                                         doc="structure_timeseries.csv: class fractions along the trajectory")
    checkpoint_file = property(lambda self: self.path / CHECKPOINT, doc="checkpoint.npz: while running")
    branch_file = property(lambda self: self.path / BRANCH, doc="branch.npz: the first stop of a seed-free run")
    error_file = property(lambda self: self.path / ERROR, doc="error.txt: a failed run's one-line error")
    last_good_file = property(lambda self: self.path / LAST_GOOD, doc="last_good.extxyz: after a failure")
    lock_file = property(lambda self: self.path / LOCK, doc=".lock: the pid of the process working here")

    def trajectory_file(self, fmt: str = "extxyz") -> Path:
        """The trajectory of ``output.trajectory_format`` ``fmt`` (extxyz, gsd, lammps-dump)."""
        return self.path / TRAJECTORY_FILES[fmt]

    def summary(self) -> Summary | None:
        """The :class:`Summary` (None when the run is not finished); ConfigError when it is corrupt
        (unreadable, not JSON, not a table)."""
        sf = self.summary_file
        if not sf.exists():
            return None
        try:
            return Summary.read(sf)
        except FileNotFoundError:
            return None
        except SummaryError as e:
            raise ConfigError(f"run directory {str(self.path)!r} holds a corrupt {SUMMARY} ({e}); its result is "
                              "lost: redo the run (force=True; on the command line --force)") from None

    def write_summary(self, summary: Summary | dict) -> None:
        """Write summary.json atomically (a dict is taken as a summary table)."""
        if not isinstance(summary, Summary):
            summary = Summary.from_dict(summary)
        summary.write(self.summary_file)

    def config(self) -> Config:
        """The config (ConfigError when this is not a run directory)."""
        if not self.path.is_dir() or not self.config_file.is_file():
            raise ConfigError(f"{str(self.path)!r} is not a run directory (no config.toml there)")
        return Config.from_toml(self.config_file)

    def error(self) -> str | None:
        """The first line of error.txt ("" when it is empty), None when there is none."""
        ef = self.error_file
        if not ef.exists():
            return None
        lines = ef.read_text(errors="replace").strip().splitlines()
        return lines[0] if lines else ""

    def write_error(self, text: str) -> None:
        """Write error.txt (one line) atomically."""
        from beadpress.files import atomic_write

        atomic_write(self.error_file, text + "\n")

    def timeseries(self) -> list:
        """The rows of timeseries.csv as dicts (step an int, every other column a float); a row cut short
        (a crash mid-line) is left out."""
        rows = []
        with open(self.timeseries_file) as fh:
            cols = fh.readline().strip().split(",")
            for line in fh:
                vals = line.strip().split(",")
                if len(vals) == len(cols):
                    rows.append({c: (int(v) if c == "step" else float(v)) for c, v in zip(cols, vals)})
        return rows

    def status(self) -> dict:
        """{"state": done|failed|incomplete|corrupt|not a run, ...details}.

        done: summary.json exists (written last); failed: error.txt and no summary.json; incomplete: neither,
        resumable from checkpoint.npz (its step is given) or, without one, restarted from step 0."""
        if not self.config_file.is_file():
            return {"state": "not a run"}
        sf = self.summary_file
        if sf.exists():
            try:
                s = Summary.read(sf)
            except FileNotFoundError as e:
                return {"state": "corrupt", "error": f"{SUMMARY} unreadable ({e})"}
            except SummaryError as e:
                return {"state": "corrupt", "error": f"{SUMMARY} unreadable ({e.cause or e})"}
            return {"state": "done", "phase": s.phase, "steps": s.steps, "converged": s.converged}
        if self.error_file.exists():
            try:
                err = self.error()
            except OSError as e:
                err = f"{ERROR} unreadable ({e.strerror})"
            return {"state": "failed", "error": err or f"(empty {ERROR})"}
        ck = self.checkpoint_file
        if ck.exists():
            from beadpress.engine.checkpoint import CheckpointError, read_meta

            try:
                step = int(read_meta(ck)["step"])
            except (CheckpointError, KeyError, TypeError, ValueError) as e:
                return {"state": "incomplete", "checkpoint_step": None, "error": str(e)}
            return {"state": "incomplete", "checkpoint_step": step}
        return {"state": "incomplete", "checkpoint_step": None}


def resume_hint(outdir) -> str:
    """What is left after an output failure in run directory ``outdir``, and how to continue (one phrase)."""
    st = status(outdir)
    step = st.get("checkpoint_step")
    if step is not None:
        return (f"the checkpoint at step {step} is intact; free space (or raise the file-size limit), then: "
                f"beadpress run --resume {outdir}")
    return f"no checkpoint was written; beadpress run --resume {outdir} restarts the run from step 0"
