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
The branch point's stability certificate, ``branch-certificate.npz`` (:func:`save_certificate`), is stored the
same way.
"""

from __future__ import annotations

import io as _io
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from beadpress import files
from beadpress.engine._kernels import layout
from beadpress.engine._kernels.layout import MEMORY_SIZE
from beadpress.engine.config import ConfigError
from beadpress.engine.neighbours import PairList
from beadpress.engine.observables import COLUMNS
from beadpress.engine.state import State
from beadpress.errors import clip, short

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
    done: bool = False  # written after the last step, before final.extxyz and summary.json
    converged: bool = False  # (with done) the run converged; a resume then only writes the final files
    kicks: int = 0  # kicks along unstable modes so far (loading.on_unstable = "kick")
    hold_until: int = 0  # no convergence accepted before this step (after a kick)
    as_stopped: dict | None = None  # where the controller's test first passed (Simulation.stopped_record)
    pending_certificate: bool = False  # interrupted while certifying a converged state: certify it first
    branched_from: dict | None = None  # {"run": name, "step": k}: continued from another seed's branch point
    cpu_s: float = 0.0  # CPU time of the run so far (0 in a checkpoint of a version before it was kept)

    @property
    def step(self) -> int:
        return int(self.state.step)


def encode(ck: Checkpoint) -> bytes:
    st, pl = ck.state, ck.pairs
    meta = dict(format=FORMAT, step=int(st.step), time=float(st.time), rlist=float(pl.rlist),
                builds=int(pl.builds), rebuilds=int(ck.rebuilds), samples=ck.samples, config=ck.config,
                wall_s=float(ck.wall_s), threads=int(ck.threads), trajectory_bytes=int(ck.trajectory_bytes),
                version=ck.version, index_spread=float(ck.index_spread), done=bool(ck.done),
                converged=bool(ck.converged), kicks=int(ck.kicks), hold_until=int(ck.hold_until),
                as_stopped=ck.as_stopped, pending_certificate=bool(ck.pending_certificate),
                branched_from=ck.branched_from, cpu_s=float(ck.cpu_s))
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
        _check_sizes(path)
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist") from None
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, TypeError, MemoryError, RecursionError, zipfile.BadZipFile,
            EOFError) as e:
        raise CheckpointError(f"checkpoint {str(path)!r} is unreadable ({type(e).__name__}: "
                              f"{clip(e, 200)})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = short(meta.get("format")) if isinstance(meta, dict) else "?"
        raise CheckpointError(f"checkpoint {str(path)!r} has format {got}, this beadpress reads format {FORMAT}")
    return meta


def load(path) -> Checkpoint:
    """Read a checkpoint; CheckpointError (exit 2 on the command line) when it cannot be used.

    Every field is checked (:func:`validate`: dtypes, shapes, ranges, index bounds, ids a permutation) before
    anything is built from it, so a corrupted or crafted file never reaches a kernel."""
    path = Path(path)
    meta = read_meta(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _ARRAYS if k not in z.files]
            if missing:
                raise CheckpointError(f"checkpoint {str(path)!r} is invalid: array {missing[0]!r} is missing")
            a = {k: np.array(z[k]) for k in _ARRAYS}
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, TypeError, MemoryError, zipfile.BadZipFile, EOFError) as e:
        raise CheckpointError(f"checkpoint {str(path)!r} is unreadable ({type(e).__name__}: "
                              f"{clip(e, 200)})") from None
    problem = validate(meta, a)
    if problem:
        raise CheckpointError(f"checkpoint {str(path)!r} is invalid: {problem}; remove it to restart the run "
                              "from step 0")
    state = State(scaled=np.ascontiguousarray(a["scaled"]), velocity=np.ascontiguousarray(a["velocity"]),
                  lengths=a["lengths"], reference=a["reference"], step=int(meta["step"]),
                  time=float(meta["time"]), controller=np.ascontiguousarray(a["controller"]), ids=a["ids"])
    pairs = PairList(i=np.ascontiguousarray(a["pair_i"]), j=np.ascontiguousarray(a["pair_j"]),
                     shift=np.ascontiguousarray(a["pair_shift"]), lengths=a["pair_lengths"],
                     rlist=float(meta["rlist"]), drift=a["pair_drift"], builds=int(meta["builds"]))
    return Checkpoint(state=state, pairs=pairs, rebuilds=int(meta["rebuilds"]), samples=list(meta["samples"]),
                      config=meta["config"], wall_s=float(meta["wall_s"]), threads=int(meta["threads"]),
                      trajectory_bytes=int(meta["trajectory_bytes"]), version=str(meta.get("version", "")),
                      index_spread=float(meta["index_spread"]), done=bool(meta.get("done", False)),
                      converged=bool(meta.get("converged", False)), kicks=int(meta.get("kicks", 0)),
                      hold_until=int(meta.get("hold_until", 0)), as_stopped=meta.get("as_stopped"),
                      pending_certificate=bool(meta.get("pending_certificate", False)),
                      branched_from=meta.get("branched_from"), cpu_s=float(meta.get("cpu_s", 0.0)))


def _check_sizes(path) -> None:
    """CheckpointError unless every member is stored uncompressed and its array header claims no more bytes
    than the member holds (so no header can make the reader allocate more than the file's size)."""
    size = Path(path).stat().st_size
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            if info.compress_type != zipfile.ZIP_STORED or info.file_size > size:
                raise CheckpointError(f"checkpoint {str(path)!r} is invalid: member {clip(info.filename)!r} is "
                                      "compressed or larger than the file")
            if not info.filename.endswith(".npy"):
                continue
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                    np.lib.format.read_array_header_2_0
                shape, _, dtype = read(fh)
            if dtype.hasobject or math.prod(shape) * dtype.itemsize > info.file_size:
                raise CheckpointError(f"checkpoint {str(path)!r} is invalid: array {clip(info.filename)!r} "
                                      f"claims shape {clip(shape)} of {dtype}, more than the file holds")


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _fin(v) -> bool:
    return _num(v) and math.isfinite(v)


#: dtype and shape of each array; K: bead count, P: pair count
_SPEC = {"scaled": ("float64", ("K", 3)), "velocity": ("float64", ("K", 3)), "ids": ("int64", ("K",)),
         "lengths": ("float64", (3,)), "reference": ("float64", (3,)), "controller": ("float64", (MEMORY_SIZE,)),
         "pair_i": ("uint32", ("P",)), "pair_j": ("uint32", ("P",)), "pair_shift": ("int8", ("P", 3)),
         "pair_lengths": ("float64", (3,)), "pair_drift": ("float64", (1,))}


def validate(meta: dict, a: dict) -> str:
    """What is wrong with a checkpoint's metadata ``meta`` and arrays ``a`` (one phrase), or "" if nothing."""
    for key, ok, allowed in (("step", _int, "an integer"), ("time", _fin, "a finite number"),
                             ("rlist", _fin, "a finite number"), ("builds", _int, "an integer"),
                             ("rebuilds", _int, "an integer"), ("wall_s", _fin, "a finite number"),
                             ("threads", _int, "an integer"), ("trajectory_bytes", _int, "an integer"),
                             ("index_spread", _fin, "a finite number"), ("samples", lambda v: isinstance(v, list),
                                                                          "a list"),
                             ("config", lambda v: isinstance(v, dict), "a table")):
        if key not in meta:
            return f"metadata {key!r} is missing"
        if not ok(meta[key]):
            return f"metadata {key} = {short(meta[key])} is not {allowed}"
    for key, lo in (("step", 0), ("time", 0), ("builds", 0), ("rebuilds", 0), ("wall_s", 0), ("threads", 1),
                    ("trajectory_bytes", 0), ("index_spread", 0)):
        if meta[key] < lo:
            return f"metadata {key} = {short(meta[key])} is below {lo}"
    if meta["rlist"] <= 0:
        return f"metadata rlist = {short(meta['rlist'])} is not > 0"
    if "cpu_s" in meta and not (_fin(meta["cpu_s"]) and meta["cpu_s"] >= 0):  # optional: older checkpoints lack it
        return f"metadata cpu_s = {short(meta['cpu_s'])} is not a finite number >= 0"
    K = a["scaled"].shape[0] if a["scaled"].ndim == 2 else -1
    P = a["pair_i"].shape[0] if a["pair_i"].ndim == 1 else -1
    for key, (dtype, shape) in _SPEC.items():
        want = tuple(K if d == "K" else P if d == "P" else d for d in shape)
        if a[key].dtype != np.dtype(dtype):
            return f"{key} has dtype {a[key].dtype}, not {dtype}"
        if a[key].shape != want:
            return f"{key} has shape {a[key].shape}, not {want}"
    if K < 1:
        return "it holds no beads"
    for key in ("scaled", "velocity", "lengths", "reference", "pair_lengths", "pair_drift"):
        if not np.isfinite(a[key]).all():
            return f"{key} holds NaN or inf"
    for key in ("lengths", "reference", "pair_lengths"):
        if not (a[key] > 0).all():
            return f"{key} = {a[key].tolist()} is not > 0"
    if a["pair_drift"][0] < 0:
        return "pair_drift is negative"
    if np.abs(a["scaled"] - 0.5).max() > 1.5:
        return "scaled positions lie outside [-1, 2]"
    ctrl = a["controller"]
    fresh = np.isnan(layout.new_memory())
    if np.isinf(ctrl).any() or np.isnan(ctrl[~fresh]).any():
        return "controller memory holds inf, or NaN outside its unset slots"
    ids = a["ids"]
    if (ids < 0).any() or (ids >= K).any() or np.unique(ids).shape[0] != K:
        return f"ids are not a permutation of 0..{K - 1}"
    if P and (int(a["pair_i"].max()) >= K or int(a["pair_j"].max()) >= K):
        bad = max(int(a["pair_i"].max()), int(a["pair_j"].max()))
        return f"pair index {bad} is out of range for {K} beads"
    a_s = meta.get("as_stopped")
    if a_s is not None and not (isinstance(a_s, dict) and _int(a_s.get("step")) and 0 <= a_s["step"] <= meta["step"]
                                and all(_num(a_s.get(c)) for c in ("phi", "energy_per_bead", "enthalpy_per_bead"))
                                and isinstance(a_s.get("phase"), (str, type(None)))):
        return f"metadata as_stopped = {short(a_s)} is not an as-stopped record"
    b_f = meta.get("branched_from")
    if b_f is not None and not (isinstance(b_f, dict) and isinstance(b_f.get("run"), str) and _int(b_f.get("step"))
                                and 0 <= b_f["step"] <= meta["step"]):
        return f"metadata branched_from = {short(b_f)} is not a branch record"
    for n, row in enumerate(meta["samples"]):
        if not isinstance(row, dict) or any(not _num(row.get(c)) for c in COLUMNS):
            return f"sample {n} is not a row of {', '.join(COLUMNS[:3])}, ..."
        if not _int(row["step"]) or not 0 <= row["step"] <= meta["step"]:
            return f"sample {n} has step {short(row['step'])}, outside 0..{meta['step']}"
    return ""


def save_certificate(path, cert, key: str) -> None:
    """Write ``cert`` (a :class:`beadpress.engine.stability.Certificate`: its fields and vectors, exactly)
    atomically to ``path`` (npz: the fields as one JSON string, the vectors raw) as the certificate of the
    state whose :meth:`beadpress.engine.simulate.Simulation.state_key` is ``key``: the branch point's
    certificate, which every seed continued from that state would otherwise compute again
    (:data:`beadpress.engine.rundir.BRANCH_CERTIFICATE`)."""
    from beadpress.engine.stability import _VECTORS

    arrays = {f: np.asarray(getattr(cert, f), dtype=np.float64) for f in _VECTORS if getattr(cert, f) is not None}
    if cert.bloch is not None:  # an ideal lattice's negative modes (beadpress.engine.bloch.Modes), as arrays
        arrays.update({"bloch_" + name: a for name, a in cert.bloch.arrays().items()})
    buf = _io.BytesIO()
    np.savez(buf, key=np.array(key), fields=np.array(json.dumps(cert.to_dict(), default=files.jsonable)), **arrays)
    files.atomic_write(path, buf.getvalue())


def load_certificate(path, key: str):
    """The certificate :func:`save_certificate` wrote to ``path``, if it is the certificate of the state with
    ``key``; None when the file is absent, unreadable or of another state (then it is computed afresh)."""
    from beadpress.engine.stability import _VECTORS, Certificate

    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"][()]) != key:
                return None
            d = json.loads(str(z["fields"][()]))
            vec = {f: np.array(z[f]) for f in _VECTORS if f in z.files}
            lat = {f[6:]: np.array(z[f]) for f in z.files if f.startswith("bloch_")}
        if lat:
            from beadpress.engine.bloch import Modes

            vec["bloch"] = Modes(**lat)
        return Certificate(**d, **vec)
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile, EOFError):
        return None
