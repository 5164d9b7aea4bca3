"""The run directory: its file names, preparing it for a run, and reading what state it is in.

A run directory holds ``config.toml`` (the fully resolved config), ``timeseries.csv``, ``trajectory.extxyz``
(if frames are written), ``checkpoint.npz`` (while running), ``final.extxyz`` and, written last and
atomically, ``summary.json``: its presence means the run is complete.  After a numerical failure it holds
``error.txt`` (one line) and ``last_good.extxyz``.  See docs/reliability.md.
"""

from __future__ import annotations

import json
from pathlib import Path

from beadpress.engine.config import Config, ConfigError

CONFIG = "config.toml"
SUMMARY = "summary.json"
TIMESERIES = "timeseries.csv"
FINAL = "final.extxyz"
TRAJECTORY = "trajectory.extxyz"
CHECKPOINT = "checkpoint.npz"
ERROR = "error.txt"
LAST_GOOD = "last_good.extxyz"

#: Files a fresh run removes from its directory (a resume rewrites or removes them itself).
RUN_FILES = (SUMMARY, TIMESERIES, FINAL, TRAJECTORY, CHECKPOINT, ERROR, LAST_GOOD)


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


def prepare(out, config: Config) -> None:
    """Create ``out``; refuse (ConfigError) a directory that holds a different run or cannot be written.

    A directory holding the same config is reused: a fresh run starts from step 0 and removes the old
    outputs and checkpoint (``resume`` continues from the checkpoint instead)."""
    out = Path(out)
    cfgfile = out / CONFIG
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
    probe_writable(out, created)
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
        (out / f".{name}.tmp").unlink(missing_ok=True)


def load_config(outdir: Path) -> Config:
    """The config of run directory ``outdir`` (ConfigError when it is not one)."""
    cfgfile = Path(outdir) / CONFIG
    if not Path(outdir).is_dir() or not cfgfile.is_file():
        raise ConfigError(f"--resume {str(outdir)!r}: not a run directory (no config.toml there)")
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
