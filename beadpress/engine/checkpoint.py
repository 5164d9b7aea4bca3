"""Checkpoints: the complete state of a run in one file, ``checkpoint.npz``, written atomically.

A checkpoint holds everything the run loop needs to continue *bit for bit* as if never stopped:

- the :class:`~beadpress.engine.state.State` (scaled positions, fluctuating velocities, cell lengths, reference
  lengths, step, time, the 16 floats of controller memory, NaNs included);
- the Verlet :class:`~beadpress.engine.neighbours.PairList` (i, j, image shifts, cell at build, list radius, drift
  bound, build count).  Forces are summed in pair-list order, so rebuilding the list on resume would change
  the last bits of every force; saving it means checkpointing never changes a run (a run with checkpoints
  equals one without, at any ``checkpoint_every``);
- the samples taken so far (the rows of timeseries.csv, exactly: JSON floats round-trip), the byte length of
  trajectory.extxyz at the checkpoint, the wall time spent so far, the thread count used;
- the fully resolved config, to refuse a checkpoint that does not belong to the run directory.

No generator state needs saving: the seeded perturbation of ``lattice.build`` is drawn once, and the
persistent noise (``packing.noise``) is a counter-based hash of (seed, step, bead id, component).
Arrays are stored raw (``numpy.savez``, no pickles); metadata is one JSON string.  See docs/reliability.md.
"""

from __future__ import annotations

import io as _io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from beadpress import files
from beadpress.engine.config import ConfigError
from beadpress.engine.neighbours import PairList
from beadpress.engine.state import State

FILENAME = "checkpoint.npz"
FORMAT = 2

_ARRAYS = ("scaled", "velocity", "ids", "lengths", "reference", "controller", "pair_i", "pair_j", "pair_shift",
           "pair_lengths", "pair_drift")


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used (unreadable, other format, or another run's)."""


@dataclass
class Checkpoint:
    state: State
    pairs: PairList
    rebuilds: int
    samples: list
    config: dict
    wall_s: float
    threads: int
    trajectory_bytes: int
    version: str = ""
    index_spread: float = 0.0  # the run loop's reference for re-sorting beads (part of the state)
    kicks: int = 0  # kicks along unstable modes so far (loading.on_unstable = "kick")
    hold_until: int = 0  # no convergence accepted before this step (after a kick)

    @property
    def step(self) -> int:
        return int(self.state.step)


def encode(ck: Checkpoint) -> bytes:
    st, pl = ck.state, ck.pairs
    meta = dict(format=FORMAT, step=int(st.step), time=float(st.time), rlist=float(pl.rlist),
                builds=int(pl.builds), rebuilds=int(ck.rebuilds), samples=ck.samples, config=ck.config,
                wall_s=float(ck.wall_s), threads=int(ck.threads), trajectory_bytes=int(ck.trajectory_bytes),
                version=ck.version, index_spread=float(ck.index_spread), kicks=int(ck.kicks),
                hold_until=int(ck.hold_until))
    buf = _io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta, default=files.jsonable)), scaled=st.scaled,
             velocity=st.velocity, ids=st.ids, lengths=st.lengths, reference=st.reference, controller=st.controller,
             pair_i=pl.i, pair_j=pl.j, pair_shift=pl.shift, pair_lengths=pl.lengths, pair_drift=pl.drift)
    return buf.getvalue()


def save(path, ck: Checkpoint) -> None:
    """Write ``ck`` atomically to ``path`` (the previous checkpoint survives any failure: OutputError)."""
    files.atomic_write(path, encode(ck))


def read_meta(path) -> dict:
    """The metadata of a checkpoint (step, config, ...) without loading its arrays."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist") from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
        raise CheckpointError(f"checkpoint {str(path)!r} is unreadable ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else "?"
        raise CheckpointError(f"checkpoint {str(path)!r} has format {got}, this beadpress reads format {FORMAT}")
    return meta


def load(path) -> Checkpoint:
    """Read a checkpoint; CheckpointError (exit 2 on the command line) when it cannot be used."""
    path = Path(path)
    meta = read_meta(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: np.array(z[k]) for k in _ARRAYS}
        K = a["scaled"].shape[0]
        ok = (a["scaled"].shape == (K, 3) and a["velocity"].shape == (K, 3) and a["controller"].ndim == 1
              and a["ids"].shape == (K,)
              and a["lengths"].shape == (3,) and a["reference"].shape == (3,) and a["pair_drift"].shape == (1,)
              and a["pair_i"].shape == a["pair_j"].shape and a["pair_shift"].shape == (a["pair_i"].shape[0], 3))
        if not ok:
            raise ValueError("arrays of inconsistent shapes")
        state = State(scaled=np.ascontiguousarray(a["scaled"]), velocity=np.ascontiguousarray(a["velocity"]),
                      lengths=a["lengths"], reference=a["reference"], step=int(meta["step"]),
                      time=float(meta["time"]), controller=a["controller"], ids=a["ids"])
        pairs = PairList(i=a["pair_i"], j=a["pair_j"], shift=np.ascontiguousarray(a["pair_shift"]),
                         lengths=a["pair_lengths"], rlist=float(meta["rlist"]), drift=a["pair_drift"],
                         builds=int(meta["builds"]))
        return Checkpoint(state=state, pairs=pairs, rebuilds=int(meta["rebuilds"]), samples=list(meta["samples"]),
                          config=meta["config"], wall_s=float(meta["wall_s"]), threads=int(meta["threads"]),
                          trajectory_bytes=int(meta["trajectory_bytes"]), version=str(meta.get("version", "")),
                          index_spread=float(meta["index_spread"]), kicks=int(meta.get("kicks", 0)),
                          hold_until=int(meta.get("hold_until", 0)))
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile, EOFError) as e:
        raise CheckpointError(f"checkpoint {str(path)!r} is unreadable ({type(e).__name__}: {e})") from None
