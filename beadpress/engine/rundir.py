"""The run directory: its file names, preparing it for a run, and reading what state it is in.

A run directory holds ``config.toml`` (the fully resolved config), ``timeseries.csv``, ``trajectory.extxyz``
(if frames are written), ``checkpoint.npz`` (while running), ``final.extxyz`` and, written last and
atomically, ``summary.json``: its presence means the run is complete.  After a numerical failure it holds
``error.txt`` (one line) and ``last_good.extxyz``.  See docs/reliability.md.
"""

from __future__ import annotations

import errno
import json
import os
import sys
import threading
from pathlib import Path

from beadpress.engine.config import Config, ConfigError
from beadpress.errors import clip

CONFIG = "config.toml"
SUMMARY = "summary.json"
TIMESERIES = "timeseries.csv"
FINAL = "final.extxyz"
TRAJECTORY = "trajectory.extxyz"
CHECKPOINT = "checkpoint.npz"
BRANCH = "branch.npz"  # the state at the controller's first stop, before any seed acted (simulate.branch)
ERROR = "error.txt"
LAST_GOOD = "last_good.extxyz"
LOCK = ".lock"

#: Files a fresh run removes from its directory (a resume rewrites or removes them itself).
RUN_FILES = (SUMMARY, TIMESERIES, FINAL, TRAJECTORY, "trajectory.gsd", "trajectory.dump", "structure_timeseries.csv",
             CHECKPOINT, BRANCH, ERROR, LAST_GOOD)


def default_outdir(config: Config) -> Path:
    """``runs/<lattice>_<nx>x<ny>x<nz>_ds<dsigma>_seed<seed>`` under the working directory, or, for a run
    from a start structure, ``runs/from-<name>_ds<dsigma>_seed<seed>`` (name: the run directory or file)."""
    p = config.packing
    tail = f"_ds{config.loading.dsigma:g}_seed{p.seed}"
    if p.start:
        src = Path(p.start)
        name = src.parent.name if src.name in ("final.extxyz", "start.extxyz") else src.stem
        return Path("runs") / f"from-{name}{tail}"
    nx, ny, nz = p.cells
    return Path("runs") / f"{p.lattice}_{nx}x{ny}x{nz}{tail}"


def probe_writable(out: Path, created: bool) -> None:
    """ConfigError unless a file can be created in ``out`` (``created``: remove ``out`` again on failure)."""
    from beadpress.files import temp_name

    try:
        probe = temp_name(out / ".write-test")  # a fresh name, created exclusively: no planted link is followed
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


def read_summary(d):
    """The summary.json of run directory ``d`` as a dict, None when there is none; ConfigError when it is
    corrupt (unreadable, not JSON, not a table)."""
    sf = Path(d) / SUMMARY
    if not sf.exists():
        return None
    try:
        s = json.loads(sf.read_text())
    except (OSError, ValueError, RecursionError) as e:
        s, why = None, f"{type(e).__name__}: {clip(e, 120)}"
    else:
        why = "not a JSON table"
    if not isinstance(s, dict):
        raise ConfigError(f"run directory {str(d)!r} holds a corrupt summary.json ({why}); its result is lost: "
                          f"redo the run (force=True; on the command line --force)")
    return s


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

    for name in RUN_FILES + (CONFIG, "start.extxyz"):
        for p in stale_temps(Path(out) / name):
            try:
                p.unlink()
            except OSError:
                pass


def load_config(outdir: Path) -> Config:
    """The config of run directory ``outdir`` (ConfigError when it is not one)."""
    cfgfile = Path(outdir) / CONFIG
    if not Path(outdir).is_dir() or not cfgfile.is_file():
        raise ConfigError(f"{str(outdir)!r} is not a run directory (no config.toml there)")
    return Config.from_toml(cfgfile)


def status(d) -> dict:
    """State of one run directory: {"state": done|failed|incomplete|corrupt|not a run, ...details}.

    done: summary.json exists (written last); failed: error.txt and no summary.json; incomplete: neither,
    resumable from checkpoint.npz (its step is given) or, without one, restarted from step 0."""
    d = Path(d)
    if not (d / CONFIG).is_file():
        return {"state": "not a run"}
    sf = d / SUMMARY
    if sf.exists():
        try:
            s = json.loads(sf.read_text())
        except (OSError, ValueError) as e:
            return {"state": "corrupt", "error": f"summary.json unreadable ({e})"}
        return {"state": "done", "phase": s.get("phase"), "steps": s.get("steps"), "converged": s.get("converged")}
    ef = d / ERROR
    if ef.exists():
        try:
            lines = ef.read_text().strip().splitlines()
        except OSError as e:
            lines = [f"error.txt unreadable ({e.strerror})"]
        return {"state": "failed", "error": lines[0] if lines else "(empty error.txt)"}
    ck = d / CHECKPOINT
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
