"""Grids of runs on Dask: ``beadpress sweep SWEEP.toml [--out DIR] [--workers N] [--scheduler ADDRESS]``.

A sweep file holds a ``[base]`` run config (``[base.packing]``, ``[base.loading]``, ... as in a
``beadpress run`` config) and a ``[grid]`` table of dotted config keys -> lists, whose product is run::

    [base.loading]
    sigma0 = 1e6
    [grid]
    "packing.lattice" = ["sc", "bcc"]
    "packing.cells" = [2, 3, 4]
    "packing.seed" = [0, 1]

An optional ``[sweep]`` table may give ``name`` (default: the file's stem, used for the default output
directory ``sweeps/<name>``).

Sweep directory (``beadpress status DIR`` reads it; keep it stable)::

    SWEEP_DIR/sweep.toml            copy of the sweep file
    SWEEP_DIR/runs/<name>/          one run directory per grid point, <name> from the grid parameters,
                                    e.g. lattice=bcc_cells=4_dsigma=0_seed=0
    SWEEP_DIR/runs/<name>/summary.json   a finished run (written last, atomically, by beadpress.run)
    SWEEP_DIR/runs/<name>/error.txt      a failed run (one line: the error), no summary.json
    SWEEP_DIR/results.parquet, results.csv   one row per grid point (see :func:`results_table`)

A rerun skips every run whose summary.json exists (so a killed sweep resumes), retries failed and
incomplete ones and rewrites the table, with each run exactly once.

Execution: every run is one Dask task calling :func:`beadpress.run` in a worker process with
``engine.threads = 1`` (unless the sweep sets it), on a ``distributed.LocalCluster(n_workers=N,
threads_per_worker=1, processes=True)`` by default or on the cluster at ``--scheduler ADDRESS``.  Larger runs
(more beads) are submitted first.  numba's compiled kernels are cached on disk, so only the first run in each
worker pays the (cached-load) start-up of a few seconds.  ``--workers 0`` runs serially in this process.

Seeds that change nothing before a kick: where the protocol draws nothing from ``packing.seed`` before the
controller's first stop (no initial perturbation; no noise or YADE's splitting residues,
:func:`beadpress.engine.simulate.seed_free`), the points that differ only in the seed are one trajectory up to
that stop.  The lowest seed's run (the trunk) keeps that state (``branch.npz``) and the others continue from it
(:func:`beadpress.engine.simulate.branch`): the same results bit for bit, without repeating the ramp.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from beadpress.errors import BeadpressError

# The file names of a sweep directory (its runs' files: beadpress.engine.rundir)
SWEEP_FILE = "sweep.toml"
RUNS = "runs"
RESULTS_PARQUET = "results.parquet"
RESULTS_CSV = "results.csv"


def run_dir(out, name: str) -> Path:
    """The run directory of grid point ``name`` in sweep directory ``out``: ``out/runs/<name>``."""
    return Path(out) / RUNS / str(name)


class SweepError(BeadpressError, ValueError):
    """Bad sweep input (one-line message)."""


@dataclass
class Point:
    """One grid point: its parameters (dotted key -> value), run name and resolved config dict."""

    params: dict
    name: str
    config: dict

    @property
    def beads(self) -> int:
        from beadpress.engine.lattice import LATTICES, beads_per_cell

        p = self.config["packing"]
        return (beads_per_cell(p["lattice"]) if p["lattice"] in LATTICES else 1) * math.prod(p["cells"])


def _fmt_value(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (list, tuple)):
        return "x".join(_fmt_value(x) for x in v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def run_name(params: dict) -> str:
    """``key=value`` parts joined by ``_``, key the last part of the dotted key (the full dotted key where
    two grid keys share a last part), e.g. ``lattice=bcc_cells=4_dsigma=0_seed=0``."""
    shorts = [k.split(".")[-1] for k in params]
    parts = []
    for k, short in zip(params, shorts):
        label = short if shorts.count(short) == 1 else k
        parts.append(f"{label}={_fmt_value(params[k])}")
    return safe_name("_".join(parts) or "run")


def safe_name(name: str) -> str:
    """``name`` as one plain directory name: path separators, shell-special and control characters become
    ``-``, and a name of dots only (``.``, ``..``) becomes dashes, so it never leaves its parent directory."""
    name = "".join("-" if c in '/\\:*?"<>| ' or ord(c) < 32 or ord(c) == 127 else c for c in str(name))
    return "-" * len(name) if set(name) <= {"."} else name


#: A grid with more points than this is refused unless ``[sweep] max_points`` allows it.
MAX_POINTS = 10_000
#: How long (s) ``--scheduler ADDRESS`` is tried, and its first answer waited for, before the sweep gives up
#: (nothing is made before it connects); ``--timeout`` sets it.
CONNECT_TIMEOUT = 20.0


def grid_size(data: dict):
    """The number of points of a parsed sweep file's [grid] (None when [grid] is malformed)."""
    grid = data.get("grid", {})
    if not isinstance(grid, dict) or not all(isinstance(v, list) for v in grid.values()):
        return None
    return math.prod(len(v) for v in grid.values())


def sweep_options(data: dict) -> dict:
    """The validated ``[sweep]`` table: {"name": a safe directory name, "max_points": int}."""
    from beadpress.errors import short

    meta = data.get("sweep", {})
    if not isinstance(meta, dict):
        raise SweepError(f"[sweep] must be a table, got {short(meta)}")
    unknown = set(meta) - {"name", "max_points"}
    if unknown:
        raise SweepError(f"unknown key [sweep] {short(sorted(unknown)[0])}; allowed: name, max_points")
    name = meta.get("name", data.get("_stem", "sweep"))
    if not isinstance(name, str) or not name.strip() or len(name) > 200:
        raise SweepError(f"[sweep] name = {short(name)}: must be a non-empty string of at most 200 characters")
    limit = meta.get("max_points", MAX_POINTS)
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        raise SweepError(f"[sweep] max_points = {short(limit)}: must be an integer >= 1")
    return {"name": safe_name(name.strip()), "max_points": limit}


def load_sweep(path) -> dict:
    from beadpress.engine.config import read_toml

    p = Path(path)
    text, data = read_toml(p, "sweep file", SweepError)
    data["_text"] = text
    data["_stem"] = p.stem
    return data


def _config(data: dict, where: str):
    """``Config.from_dict(data)``; a ConfigError becomes a SweepError that says where in the sweep file."""
    from beadpress.engine.config import Config, ConfigError

    try:
        return Config.from_dict(data)
    except ConfigError as e:
        raise SweepError(f"{where}: {e}") from None


def expand(data: dict) -> list:
    """Validated grid points of a parsed sweep file (all configs checked before anything runs)."""
    from beadpress.engine.config import SECTIONS
    from beadpress.errors import short

    unknown = set(data) - {"base", "grid", "sweep", "_text", "_stem"}
    if unknown:
        raise SweepError(f"unknown table [{short(sorted(unknown)[0])[1:-1]}] in the sweep file; allowed: [base], "
                         "[grid], [sweep]")
    base = data.get("base", {})
    grid = data.get("grid", {})
    if not isinstance(base, dict) or not isinstance(grid, dict):
        raise SweepError("[base] and [grid] must be tables")
    base_cfg = _config(base, "[base]")
    keys = list(grid)
    for k in keys:
        if k.count(".") != 1:
            raise SweepError(f"[grid] key {short(k)}: must be a dotted config key section.key, e.g. \"packing.cells\"")
        sec, key = k.split(".")
        if sec not in SECTIONS or key not in getattr(base_cfg, sec).__dataclass_fields__:
            raise SweepError(f"[grid] key {short(k)}: no such config key")
        vals = grid[k]
        if not isinstance(vals, list) or not vals:
            raise SweepError(f"[grid] {short(k)} = {short(vals)}: must be a non-empty list of values")
    count = math.prod(len(grid[k]) for k in keys)
    limit = sweep_options(data)["max_points"]
    if count > limit:
        raise SweepError(f"[grid] has {count} points, more than the limit of {limit}; set [sweep] max_points = "
                         f"{count} to run them all")
    threads_set = "threads" in base.get("engine", {}) or "engine.threads" in grid
    points = []
    seen = set()
    for combo in itertools.product(*(grid[k] for k in keys)):
        params = dict(zip(keys, combo))
        d = base_cfg.to_dict()
        if not threads_set:
            d["engine"]["threads"] = 1
        for k, v in params.items():
            sec, key = k.split(".")
            d[sec][key] = v
        cfg = _config(d, f"[grid] point {run_name(params)}")
        name = run_name(params)
        if name in seen:
            raise SweepError(f"[grid]: two grid points are both named {name!r}; remove duplicate values")
        seen.add(name)
        points.append(Point(params=params, name=name, config=cfg.to_dict()))
    return points


# ----------------------------------------------------------------------------------------------- worker
def run_point(config: dict, rundir: str, trunk: str | None = None, branch_point: bool = False,
              after=None) -> dict:
    """Dask task: one run into ``rundir``.  Returns {"name", "ok", "error", "wall_s"} (and "skipped",
    "resumed", "branched", "busy": another process holds the run, "interrupted": stopped by a signal with a
    checkpoint written); never raises (a second Ctrl-C in a serial sweep excepted).  ``branch_point``: keep
    the state of the first stop (this run is a trunk); ``trunk``: the run directory to branch from when its
    ``branch.npz`` exists (else the run starts at step 0); ``after``: the trunk's result (a Dask dependency).

    The run directory is locked before anything in it is looked at or touched, so two sweeps on one
    directory never remove each other's files: the second finds the run busy and leaves it alone."""
    from beadpress.engine import rundir as brd
    from beadpress.engine import simulate

    t0 = time.perf_counter()
    rd = Path(rundir)
    out = {"name": rd.name, "ok": False, "error": "", "wall_s": 0.0}
    if simulate.STOPPING:  # the sweep is stopping: a run not started yet is left untouched
        out.update(interrupted=True, not_started=True, error="not started (the sweep was stopped)")
        return out
    try:
        rd.mkdir(parents=True, exist_ok=True)
        lk = brd.lock(rd, reentrant=True)  # beadpress.run below takes it again
    except brd.Locked as e:
        out.update(busy=True, error=f"Locked: {' '.join(str(e).split())}")
        return out
    except (OSError, BeadpressError) as e:
        out["error"] = f"{type(e).__name__}: {' '.join(str(e).split())}"
        return out
    rdir = brd.RunDir(rd)
    with lk:
        try:
            if rdir.summary_file.exists():
                out.update(ok=True, skipped=True)
                return out
            rdir.error_file.unlink(missing_ok=True)
            from beadpress.engine.checkpoint import CheckpointError
            from beadpress.engine.config import Config
            from beadpress.engine.simulate import resume, run

            cfg = Config.from_dict(config)
            resumed = False
            if rdir.config_file.exists() and rdir.checkpoint_file.exists():
                try:  # an interrupted earlier attempt: continue it from its last checkpoint
                    if Config.from_toml(rdir.config_file) == cfg:
                        resume(rd, progress=False, branch_point=branch_point)
                        resumed = True
                except CheckpointError:
                    resumed = False
            if not resumed:
                try:  # an incomplete attempt of another config (none else: run() reuses the directory afresh)
                    if rdir.config_file.exists() and Config.from_toml(rdir.config_file) != cfg:
                        rdir.config_file.unlink()
                except BeadpressError:
                    rdir.config_file.unlink(missing_ok=True)
                if trunk is not None and (Path(trunk) / brd.BRANCH).exists():
                    simulate.branch(trunk, cfg, rd, progress=False)
                    out["branched"] = True
                else:
                    run(cfg, out=rd, progress=False, branch_point=branch_point)
            out.update(ok=True, resumed=resumed)
        except BaseException as e:
            from beadpress.engine.simulate import Interrupted
            from beadpress.errors import one_line

            if isinstance(e, Interrupted):  # a checkpoint is written: the run resumes with the sweep
                out.update(interrupted=True, signum=int(e.signum), error=str(e), wall_s=time.perf_counter() - t0)
                return out
            if isinstance(e, brd.Locked):  # another process holds it after all: its files are not ours
                out.update(busy=True, error=f"Locked: {' '.join(str(e).split())}")
                return out
            msg = one_line(e, 500) or type(e).__name__
            out["error"] = f"{type(e).__name__}: {msg}"
            try:
                rdir.summary_file.unlink(missing_ok=True)
                rdir.write_error(out["error"])
            except OSError:
                pass
            if isinstance(e, KeyboardInterrupt):
                raise
    out["wall_s"] = time.perf_counter() - t0
    return out


def mark_failed(rd: Path, error: str) -> None:
    """Write ``error.txt`` into run directory ``rd`` (a run whose worker died), unless the run finished or
    another process holds it."""
    from beadpress.engine import rundir as brd

    try:
        with brd.lock(rd):
            if not brd.RunDir(rd).summary_file.exists():
                brd.RunDir(rd).write_error(error)
    except (OSError, BeadpressError):
        pass


# ----------------------------------------------------------------------------------------------- driver
def prepare_dir(out: Path, points: list, text: str) -> list:
    """Create the sweep directory, copy the sweep file, and return the points still to run.

    Refuses (SweepError) a directory whose finished runs used a different config than this sweep file
    gives them (mixing them would make a misleading table)."""
    from beadpress.engine.config import Config, ConfigError
    from beadpress.engine.rundir import RunDir

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SweepError(f"output directory {str(out)!r} exists and is not a directory")
    todo = []
    for pt in points:
        rd = RunDir(run_dir(out, pt.name))
        if rd.summary_file.exists():
            try:
                old = Config.from_toml(rd.config_file).to_dict()
            except ConfigError:
                old = None
            if old != pt.config:
                raise SweepError(f"{str(rd.path)!r} holds a finished run with a different config than this sweep "
                                 "file gives it; use another --out or remove that run")
            continue
        todo.append(pt)
    _check_bound(out, points)
    try:
        (out / RUNS).mkdir(parents=True, exist_ok=True)
        old = out / SWEEP_FILE
        if not old.exists() or old.read_text() != text:
            from beadpress import files

            files.atomic_write(old, text)
    except OSError as e:
        from beadpress.files import WRITE_ERRNOS, OutputError

        if isinstance(e, OutputError) or e.errno in WRITE_ERRNOS:  # a full disk: exit 4
            raise OutputError(e.errno, f"sweep directory {str(out)!r}: {e}") from None
        raise SweepError(f"output directory {str(out)!r} is not writable: {e.strerror}") from None
    return todo


def _check_bound(out: Path, points: list) -> None:
    """SweepError unless the sweep directory ``out`` is new or holds this sweep: every grid point of its
    ``sweep.toml`` must be a point of this sweep with the same config (a sweep may grow, e.g. by seeds, but
    a different sweep never takes over another's directory)."""
    f = Path(out) / SWEEP_FILE
    if not f.exists() and not f.is_symlink():
        return
    where = f"{str(out)!r} holds another sweep"
    try:
        if f.is_symlink():
            raise SweepError("sweep.toml is a symbolic link")
        old = {pt.name: pt.config for pt in expand(load_sweep(f))}
    except SweepError as e:
        raise SweepError(f"{where} (its sweep.toml cannot be used: {e}); use another --out") from None
    new = {pt.name: pt.config for pt in points}
    lost = [n for n in old if n not in new]
    changed = [n for n in old if n in new and new[n] != old[n]]
    if lost or changed:
        what = f"{len(lost)} of its {len(old)} runs are not in this sweep file" if lost else \
            f"{len(changed)} of its runs have another config in this sweep file (e.g. {changed[0]})"
        raise SweepError(f"{where}: {what}; use another --out (or the sweep file of that directory)")


class _Bar:
    def __init__(self, total: int, done: int, enabled: bool):
        self.enabled = enabled
        self.total, self.done, self.failed = total, done, 0
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self.p = Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                              TimeElapsedColumn())
            self.p.start()
            self.task = self.p.add_task("sweep", total=total, completed=done, info=self._info())

    def _info(self) -> str:
        return f"done {self.done - self.failed}  failed {self.failed}  remaining {self.total - self.done}"

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        if self.enabled:
            self.p.update(self.task, completed=self.done, info=self._info())

    def close(self) -> None:
        if self.enabled:
            self.p.stop()


class SweepInterrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM stopped a sweep: every run in flight wrote a checkpoint, the results table holds what
    finished; rerunning the same command resumes it."""

    def __init__(self, signum: int, message: str):
        self.signum = signum
        super().__init__(message)

    def __str__(self) -> str:
        return str(self.args[0])


#: How often (s) the sweep looks for finished runs and signals while runs are in flight.
POLL_S = 0.5

#: How long (s) a stopping sweep waits for its in-flight runs to write their checkpoints.
STOP_WAIT = 120.0


class _Signals:
    """SIGINT/SIGTERM while a sweep runs: the first sets ``signum`` (the driver then stops every run in flight,
    each writing its checkpoint); a second one interrupts at once.  Main thread only."""

    def __init__(self):
        self.signum = None
        self.old = {}

    def __enter__(self):
        self.install()
        return self

    def install(self) -> None:
        """(Re)install the handlers (distributed's LocalCluster installs its own when it starts)."""
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    old = signal.signal(sig, self._handler)
                    self.old.setdefault(sig, old)
                except (ValueError, OSError):
                    pass

    def _handler(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __exit__(self, *exc):
        import signal

        for sig, h in self.old.items():
            signal.signal(sig, h)
        return False


def _worker_signals(dask_worker=None) -> bool:
    """On a Dask worker process (its main thread): SIGINT and SIGTERM no longer kill it but make its runs
    checkpoint and stop (a Ctrl-C in the terminal reaches every worker of a LocalCluster, a batch system's
    SIGTERM every process of the job); the driver collects their results."""
    import signal
    import threading

    from beadpress.engine.simulate import request_stop

    if threading.current_thread() is not threading.main_thread():
        return False

    def handler(signum, frame):
        request_stop(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return True


def _stop_worker_runs(signum: int) -> int:
    """On a Dask worker: tell its runs to checkpoint and stop (:func:`beadpress.engine.simulate.request_stop`)."""
    from beadpress.engine.simulate import request_stop

    return request_stop(signum)


def trunks(points: list) -> dict:
    """{point name: trunk point} for the points that can branch from another seed's run (module docstring):
    among the points whose configs differ only in ``packing.seed`` and whose protocol is seed-free, the
    lowest seed is the trunk of the others (a trunk maps to itself)."""
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import seed_free, unseeded

    groups: dict = {}
    for pt in points:
        key = json.dumps(unseeded(pt.config), sort_keys=True)
        groups.setdefault(key, []).append((pt.config["packing"].get("seed", 0), pt))
    out = {}
    for members in groups.values():
        if len(members) < 2 or not seed_free(Config.from_dict(members[0][1].config)):
            continue
        members.sort(key=lambda m: m[0])
        for _, pt in members:
            out[pt.name] = members[0][1]
    return out


def _execute(todo: list, out: Path, workers: int, scheduler: str | None, bar: _Bar, log, timeout=None,
             signals: _Signals | None = None, points: list | None = None) -> list:
    """Run the points of ``todo`` (of the sweep's ``points``); the list of :func:`run_point` results.  When
    ``signals`` records a signal, no further run is started and every run in flight checkpoints and stops
    (``"interrupted"`` results).  A point with a trunk (:func:`trunks`) runs after it and branches from it."""
    seeds = {pt.name: pt.config["packing"].get("seed", 0) for pt in todo}
    todo = sorted(todo, key=lambda pt: (-pt.beads, seeds[pt.name]))  # larger runs first; a trunk before its seeds
    trunk_of = trunks(points if points is not None else todo)

    def args(pt):
        t, rd = trunk_of.get(pt.name), str(run_dir(out, pt.name).resolve())
        if t is None:
            return pt.config, rd
        if t.name == pt.name:
            return pt.config, rd, None, True
        return pt.config, rd, str(run_dir(out, t.name).resolve())
    signals = signals or _Signals()
    results = []
    if not todo:
        return results
    if workers == 0 and not scheduler:
        for pt in todo:
            if signals.signum is not None:
                break
            r = run_point(*args(pt))  # run() has the signal handlers meanwhile
            results.append(r)
            _log_result(r, log)
            bar.update(r["ok"])
            if r.get("interrupted"):  # the run's own handlers caught the signal (and wrote its checkpoint)
                signals.signum = signals.signum or r.get("signum") or 2
                break
        return results
    from distributed import as_completed

    with dask_client(workers, scheduler, timeout) as client:
        signals.install()
        if not scheduler:  # our own workers: a signal makes them checkpoint, not die (see _worker_signals)
            client.register_worker_callbacks(_worker_signals)
        futs, by_name = [], {}
        for i, pt in enumerate(todo):
            # priority keeps the larger-first order on the scheduler too; a branch waits for its trunk's run
            t = trunk_of.get(pt.name)
            after = by_name.get(t.name) if t is not None and t.name != pt.name else None
            fut = client.submit(run_point, *args(pt), after=after, key=f"beadpress-run-{pt.name}-{os.getpid()}-{i}",
                                priority=len(todo) - i, pure=False)
            futs.append(fut)
            by_name[pt.name] = fut
        # as_completed hooks each future once; polling it costs nothing.  (distributed.wait over the pending
        # futures every 0.5 s built a waiter per future each time: ~5 % of a core in the client's event loop
        # with ~300 runs queued, for the hours of a study.)
        finished, left, deadline = as_completed(futs), len(futs), None
        while left:
            if signals.signum is not None and deadline is None:
                log(f"stopping: every run in flight writes its checkpoint (up to {STOP_WAIT:g} s) ...")
                client.run(_stop_worker_runs, int(signals.signum))
                deadline = time.monotonic() + STOP_WAIT
            if deadline is not None and time.monotonic() > deadline:
                break
            done = finished.next_batch(block=False)
            if not done:
                time.sleep(POLL_S)
                continue
            left -= len(done)
            for fut in done:
                try:
                    r = fut.result()
                except Exception as e:
                    name = fut.key.split("beadpress-run-", 1)[-1].rsplit("-", 2)[0]
                    r = {"name": name, "ok": False, "error": f"{type(e).__name__}: {' '.join(str(e).split())}"}
                    mark_failed(run_dir(out, name), r["error"])
                results.append(r)
                if not r.get("not_started"):
                    _log_result(r, log)
                bar.update(r["ok"])
    return results


def _log_result(r: dict, log) -> None:
    if r.get("busy"):
        log(f"run {r['name']} is in use by another process; left to it")
    elif r.get("interrupted"):
        log(f"run {r['name']} interrupted; its checkpoint is written")
    elif not r["ok"]:
        log(f"run {r['name']} failed: {r['error']}")


def _probe(scheduler: str, timeout: float = 20.0) -> None:
    """SweepError at once when nothing listens at a ``tcp://HOST:PORT`` (or ``tls://``) scheduler address
    (distributed would retry a refused connection for the whole timeout), and, for ``tcp://``, when what
    listens there does not send its handshake within ``timeout`` seconds (a Dask scheduler sends it as soon as
    it accepts; a socket that accepts and never answers would hang the client forever).  Other addresses are
    left to distributed."""
    import socket
    from urllib.parse import urlsplit

    try:
        u = urlsplit(scheduler if "://" in scheduler else f"tcp://{scheduler}")
        host, port = u.hostname, u.port
    except ValueError:
        return
    if u.scheme not in ("tcp", "tls") or not host or not port:
        return
    try:
        sock = socket.create_connection((host, port), timeout=min(timeout, 5.0))
    except OSError as e:
        why = e.strerror or type(e).__name__ if not isinstance(e, TimeoutError) else f"no answer in {timeout:g} s"
        raise SweepError(f"--scheduler {scheduler!r}: cannot connect ({why}); is the scheduler running?") from None
    try:
        if u.scheme != "tcp":  # TLS: the client speaks first; reachability is all that can be probed here
            return
        sock.settimeout(timeout)
        try:
            first = sock.recv(1)
        except TimeoutError:
            raise SweepError(f"--scheduler {scheduler!r}: it accepted the connection but sent nothing in {timeout:g} s "
                             "(not a Dask scheduler, or a hung one; --timeout sets the wait)") from None
        except OSError as e:
            raise SweepError(f"--scheduler {scheduler!r}: the connection failed ({e.strerror or e})") from None
        if not first:
            raise SweepError(f"--scheduler {scheduler!r}: it closed the connection at once (not a Dask scheduler?)")
    finally:
        sock.close()


#: Dask settings of the local cluster (its nannies hand them to the worker processes).  worker-ttl off: see
#: :func:`dask_client`.  The rest is housekeeping that served nobody here and cost ~5 % of a core in every
#: worker process (counted in its runs' ``cpu_s``) and ~5 % in the driver, for the hours of a study
#: (docs/performance.md, "The sweep's own cost"): the statistical profiler sampling the running task every
#: 10 ms (the dashboard's profile page), the event-loop tick every 20 ms (it only warns of a blocked loop),
#: the system monitor every 0.5 s and the nanny's memory check every 0.1 s (it still stops a worker over
#: its memory limit, within 1 s).
LOCAL_CLUSTER_CONFIG = {
    "distributed.scheduler.worker-ttl": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None = None, timeout: float | None = None):
    """A ``distributed.Client``: connected to ``scheduler`` (an address) if given, else to a new
    ``LocalCluster`` of ``workers`` single-threaded worker processes on this machine; both closed on exit.
    SweepError (one line) when the scheduler cannot be reached or does not answer within ``timeout`` seconds.

    The local cluster's scheduler keeps a worker that has sent no heartbeat for a while (``worker-ttl`` off;
    Dask's default drops it after 5 minutes): on one machine a silent worker is a paused machine (a laptop's
    sleep, a stopped job, a busy host), not a lost one, and dropping it restarted every run in flight from
    its last checkpoint (up to ``output.checkpoint_wall_s`` of each run's work lost).  A worker that dies is
    still noticed at once (its connection closes) and its run rescheduled.  The local cluster also runs with
    :data:`LOCAL_CLUSTER_CONFIG`'s slower housekeeping (a run's ``cpu_s`` counts its worker's)."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    cluster = None
    timeout = float(CONNECT_TIMEOUT if timeout is None else timeout)
    if scheduler:
        _probe(scheduler, timeout)
        try:
            client = Client(scheduler, timeout=f"{timeout:g}s")
        except (OSError, TimeoutError, ValueError, TypeError) as e:  # TypeError: tls:// without a security setup
            raise SweepError(f"--scheduler {scheduler!r}: cannot connect ({type(e).__name__}: "
                             f"{' '.join(str(e).split())[:200]})") from None
    else:
        with dask.config.set(LOCAL_CLUSTER_CONFIG):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_sweep(sweep_file, out=None, workers: int | None = None, scheduler: str | None = None,
              progress: bool = False, log=None, timeout: float | None = None) -> dict:
    """Run (or resume) a sweep; returns {"out", "points", "ran", "failed", "busy", "wall_s", "table"}.
    ``timeout``: seconds to wait for ``scheduler`` to connect and answer (default :data:`CONNECT_TIMEOUT`)."""
    log = log or (lambda msg: None)
    data = load_sweep(sweep_file)
    opts = sweep_options(data)
    name = opts["name"]
    if workers is not None and workers < 0:
        raise SweepError(f"--workers {workers}: must be >= 0")
    if timeout is not None and not 0 < timeout <= 86400:
        raise SweepError(f"--timeout {timeout!r}: must be a number of seconds in (0, 86400]")
    count = grid_size(data)
    if count is not None and 1000 <= count <= opts["max_points"]:
        log(f"checking the configs of {count} grid points ...")
    points = expand(data)
    out = Path(out) if out is not None else Path("sweeps") / name
    if workers is None:
        workers = max(1, min(os.cpu_count() or 1, len(points)))
    made = _missing_ancestor(out)
    try:
        todo = prepare_dir(out, points, data["_text"])
    except BaseException:
        if made is not None:
            _unmake(out, made)  # a full disk: leave no half-made sweep directory
        raise
    t0 = time.perf_counter()
    bar = _Bar(len(points), len(points) - len(todo), progress)
    with _Signals() as signals:
        try:
            res = _execute(todo, out, workers, scheduler, bar, log, timeout, signals, points)
        except BaseException:
            if made is not None:
                _unmake(out, made)  # e.g. --scheduler unreachable: leave no half-made sweep directory
            raise
        finally:
            bar.close()
        wall = time.perf_counter() - t0
        df = results_table(out, points)
        write_table(out, df)  # also when stopped: the table of what finished
    if signals.signum is not None:
        import signal as _signal

        stopped = [r["name"] for r in res if r.get("interrupted") and not r.get("not_started")]
        done = int((df["status"] == "done").sum())
        raise SweepInterrupted(signals.signum, f"stopped by {_signal.Signals(signals.signum).name}: {len(stopped)} "
                                               f"run(s) in flight checkpointed, {done}/{len(points)} done (table "
                                               f"{out / RESULTS_PARQUET}); rerun the same command to resume")
    failed = [r["name"] for r in res if not r["ok"] and not r.get("busy") and not r.get("interrupted")]
    busy = [r["name"] for r in res if r.get("busy")]
    return {"out": out, "points": len(points), "ran": len(todo), "failed": failed, "busy": busy, "wall_s": wall,
            "table": df}


def _missing_ancestor(out: Path):
    """The outermost of ``out`` and its parents that does not exist yet (None if ``out`` exists)."""
    out = Path(out).absolute()
    if out.exists():
        return None
    top = out
    while not top.parent.exists():
        top = top.parent
    return top


def _unmake(out: Path, top: Path) -> None:
    """Remove what this sweep made (``sweep.toml``, an empty ``runs/``, empty directories up to ``top``),
    only if no run directory was started in it."""
    out = Path(out).absolute()
    runs = out / RUNS
    try:
        if runs.exists() and any(runs.iterdir()):
            return
        if runs.exists():
            runs.rmdir()
        (out / SWEEP_FILE).unlink(missing_ok=True)
        d = out
        while True:
            d.rmdir()
            if d == top:
                break
            d = d.parent
    except OSError:
        pass


# ----------------------------------------------------------------------------------------------- table
_REF_CACHE: dict = {}


def _reference(cfg: dict):
    from beadpress.engine.contact import Hertz
    from beadpress.study.phases import reference

    m, ld, p = cfg["material"], cfg["loading"], cfg["packing"]
    key = (p["lattice"], ld["sigma0"], ld["dsigma"], m["radius"], m["young"], m["poisson"], m["density"],
           p["ci16_x"] if p["lattice"] == "ci16" else None)
    if key not in _REF_CACHE:
        try:
            _REF_CACHE[key] = reference(p["lattice"], ld["sigma0"], ld["dsigma"],
                                        Hertz(m["radius"], m["young"], m["poisson"], m["density"]))
        except Exception:
            _REF_CACHE[key] = None
    return _REF_CACHE[key]


#: summary.json keys copied into the results table when a run's summary has them (the stability certificate
#: and noise model of newer engines); a dict value gives its "verdict" / "status" / "name" entry
EXTRA_SUMMARY_KEYS = ("stability", "certificate", "certified", "stable", "noise", "noise_model", "noise_amplitude")


def _scalar(v):
    if isinstance(v, dict):
        if isinstance(v.get("stable"), bool):  # the engine's stability certificate
            return "stable" if v["stable"] else "unstable"
        for k in ("verdict", "status", "name", "label"):
            if k in v:
                return _scalar(v[k])
        return json.dumps(v, sort_keys=True)
    if isinstance(v, (list, tuple)):
        return json.dumps(v)
    return v


def _grid_column(values):
    if any(isinstance(v, (list, tuple)) for v in values):
        return [_fmt_value(v) for v in values]
    return list(values)


def results_table(out, points: list | None = None):
    """pandas DataFrame, one row per grid point, in grid order.

    Columns: the grid keys (dotted), ``name``, ``status`` (done / failed / missing), ``error``, ``lattice``,
    ``N`` (cells per edge when cubic), ``beads``, ``steps``, ``converged``, ``phi``, ``E``, ``H`` (J/bead),
    ``phi0``, ``E0``, ``H0`` (exact ideal reference, :mod:`beadpress.study.phases`), ``E/E0``, ``H/H0``,
    ``phi/phi0``, ``ex ey ez`` (log strains), ``sxx syy szz`` (Pa), ``unbalanced``, ``coordination``,
    ``phase`` and ``frac_<class>`` (structure identification), the as-stopped state (where the controller's
    test first passed: ``as_stopped_step`` (-1: never), ``as_stopped_phase``, ``as_stopped_phi``,
    ``as_stopped_E``, ``as_stopped_H``, ``as_stopped_E/E0``, ``as_stopped_H/H0``, ``as_stopped_ex/ey/ez``),
    ``wall_s``, ``cpu_s`` (the run's core-seconds; empty for a run of a version that did not keep it),
    ``bead_steps_per_s``, and the :data:`EXTRA_SUMMARY_KEYS` (stability certificate, noise model)
    where a run's summary has them.
    """
    import numpy as np
    import pandas as pd

    out = Path(out)
    if points is None:
        points = expand(load_sweep(out / SWEEP_FILE))
    from beadpress.engine.config import ConfigError
    from beadpress.engine.rundir import RunDir
    from beadpress.structure import CLASSES

    rows = []
    for pt in points:
        rd = RunDir(run_dir(out, pt.name))
        row = dict(pt.params)
        row["name"] = pt.name
        cfg = pt.config
        cells = cfg["packing"]["cells"]
        row.update(lattice=cfg["packing"]["lattice"], N=cells[0] if len(set(cells)) == 1 else np.nan,
                   beads=pt.beads, sigma0=cfg["loading"]["sigma0"], dsigma=cfg["loading"]["dsigma"])
        try:
            s = rd.summary()
        except ConfigError:  # a corrupt summary.json: no result
            s = None
        error = rd.error()
        if s is not None:
            s = s.to_dict()
            row.update(status="done", error="")
        elif error is not None:
            row.update(status="failed", error=error)
        else:
            row.update(status="missing", error="")
        ref = _reference(cfg)
        row.update(phi0=ref.phi if ref else np.nan, E0=ref.energy_per_bead if ref else np.nan,
                   H0=ref.enthalpy_per_bead if ref else np.nan)
        g = (lambda k, d=np.nan, s=s: s.get(k, d)) if s else (lambda k, d=np.nan: d)
        stress = g("stress", [np.nan] * 3)
        strain = g("strain", [np.nan] * 3)
        row.update(steps=g("steps", -1), converged=bool(g("converged", False)), phi=g("phi"),
                   E=g("energy_per_bead"), H=g("enthalpy_per_bead"))
        row["E/E0"] = row["E"] / row["E0"]
        row["H/H0"] = row["H"] / row["H0"]
        row["phi/phi0"] = row["phi"] / row["phi0"]
        row.update(ex=strain[0], ey=strain[1], ez=strain[2], sxx=stress[0], syy=stress[1], szz=stress[2],
                   unbalanced=g("unbalanced"), coordination=g("coordination"), phase=g("phase", "") or "")
        fr = g("phase_fractions", {}) or {}
        for c in CLASSES:
            row[f"frac_{c}"] = float(fr.get(c, np.nan))
        a_s = g("as_stopped", None) or {}  # where the controller's test first passed (what YADE reports)
        a_strain = a_s.get("strain") or [np.nan] * 3
        row.update(as_stopped_step=a_s.get("step", -1), as_stopped_phase=a_s.get("phase") or "",
                   as_stopped_phi=a_s.get("phi", np.nan), as_stopped_E=a_s.get("energy_per_bead", np.nan),
                   as_stopped_H=a_s.get("enthalpy_per_bead", np.nan), as_stopped_ex=a_strain[0],
                   as_stopped_ey=a_strain[1], as_stopped_ez=a_strain[2])
        row["as_stopped_E/E0"] = row["as_stopped_E"] / row["E0"]
        row["as_stopped_H/H0"] = row["as_stopped_H"] / row["H0"]
        row.update(wall_s=g("wall_s"), cpu_s=g("cpu_s"), bead_steps_per_s=g("bead_steps_per_s"))
        prov = g("provenance", {}) or {}
        for k in ("beadpress", "commit", "python", "numpy", "numba", "cpu", "date"):  # what made this run
            row[f"prov_{k}"] = prov.get(k) or ""  # commit is None outside a git checkout
        for k in EXTRA_SUMMARY_KEYS:  # e.g. the engine's stability certificate, when its summary has one
            if s and k in s:
                row[k] = _scalar(s[k])
        rows.append(row)
    df = pd.DataFrame(rows)
    for k in (points[0].params if points else {}):
        df[k] = _grid_column(df[k].tolist())
    for c in ("steps", "beads", "as_stopped_step"):
        if c in df:
            df[c] = df[c].astype("int64")
    return df


def write_table(out, df) -> None:
    """results.parquet and results.csv, each written to a temporary name and renamed."""
    out = Path(out)
    from beadpress import files

    with files.atomic_path(out / RESULTS_PARQUET) as tmp:
        df.to_parquet(tmp, index=False)
    with files.atomic_path(out / RESULTS_CSV) as tmp:
        df.to_csv(tmp, index=False)


def read_results(path):
    """DataFrame of a sweep directory or of its results.parquet / results.csv file."""
    p = Path(path)
    if p.is_dir():
        table = next((p / f for f in (RESULTS_PARQUET, RESULTS_CSV) if (p / f).exists()), None)
        if (p / SWEEP_FILE).is_file() and (table is None or _newer_runs(p, table.stat().st_mtime)):
            # a sweep still running, stopped before its table, or grown since its table was written (another
            # invocation, or one that was stopped): the runs are the truth
            return results_table(p)
        if table is not None:
            p = table
        else:
            raise SweepError(f"{str(path)!r} has no {RESULTS_PARQUET} or {RESULTS_CSV} nor sweep.toml (not a sweep "
                             "directory?)")
    if not p.exists():
        raise SweepError(f"results {str(path)!r} do not exist")
    import pandas as pd  # after the checks: a missing file answers without loading pandas

    try:
        return pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)
    except Exception as e:
        raise SweepError(f"{str(p)!r} is not a results table ({' '.join(str(e).split())[:120]})") from None


def _newer_runs(out: Path, mtime: float) -> bool:
    """Whether any run of sweep directory ``out`` wrote its summary after ``mtime`` (seconds since the epoch)."""
    from beadpress.engine.rundir import SUMMARY

    return any(f.stat().st_mtime > mtime for f in (out / RUNS).glob(f"*/{SUMMARY}"))


def unfinished_note(df) -> str:
    """"" when every run of results table ``df`` is done, else one phrase saying how many are not
    (failed, missing or in progress): what ``outcomes`` and the figures say about a partial sweep."""
    if df is None or "status" not in df or len(df) == 0:
        return ""
    n = len(df)
    done = int((df["status"] == "done").sum())
    if done == n:
        return ""
    failed = int((df["status"] == "failed").sum())
    return (f"{n - done} of {n} runs are not finished ({failed} failed, {n - done - failed} missing or in progress); "
            "only the finished ones are counted")


# ----------------------------------------------------------------------------------------------- CLI
def _names(names: list, limit: int = 5) -> str:
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from beadpress.subcommand import OneLineParser, guarded, parse

    p = OneLineParser(prog="beadpress sweep",
                                description="Run the product of a [grid] of config values on Dask; resumes.")
    p.add_argument("sweep", help="sweep file (TOML with [base] and [grid])")
    p.add_argument("--out", type=Path, help="sweep directory (default sweeps/<name>)")
    p.add_argument("--workers", type=int, help="local worker processes (default: cores; 0: serial, no Dask)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use the Dask cluster at ADDRESS (e.g. tcp://host:8786)")
    p.add_argument("--timeout", type=float, metavar="SECONDS",
                   help=f"wait at most this long for --scheduler to connect and answer (default {CONNECT_TIMEOUT:g})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args, rc = parse(p, argv)
    if args is None:
        return rc

    def log(msg):
        print(f"beadpress sweep: {msg}", file=sys.stderr)

    def sweep() -> int:
        r = run_sweep(args.sweep, out=args.out, workers=args.workers, scheduler=args.scheduler,
                      progress=sys.stderr.isatty() and not args.quiet, log=log, timeout=args.timeout)
        done = int((r["table"]["status"] == "done").sum())
        print(f"{r['out']}: {done}/{r['points']} runs done ({r['ran']} run now, {len(r['failed'])} failed) "
              f"in {r['wall_s']:.1f} s; table {r['out'] / RESULTS_PARQUET}")
        if r["failed"]:
            log(f"{len(r['failed'])} run(s) failed: {_names(r['failed'])} (each run's error.txt says why); "
                "rerun the same command to retry them")
        if r["busy"]:
            log(f"{len(r['busy'])} run(s) in use by another process, left to it: {_names(r['busy'])}; rerun "
                "the same command when it ends to collect them")
        return 1 if r["failed"] or r["busy"] else 0

    def stoppable() -> int:
        try:
            return sweep()
        except SweepInterrupted as e:  # the in-flight runs are checkpointed and the table written
            print(f"beadpress sweep: {e}", file=sys.stderr)
            return 128 + int(e.signum)

    return guarded("beadpress sweep", stoppable, {SweepError: (2, "error: ")},
                   interrupted="interrupted; rerun the same command to resume")


if __name__ == "__main__":
    raise SystemExit(main())
