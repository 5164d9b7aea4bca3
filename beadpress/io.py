"""Files of a run directory: config.toml, timeseries.csv, final.extxyz, trajectory.extxyz, summary.json.

Extended XYZ follows the ASE/OVITO convention (``Lattice="..." Properties=species:S:1:pos:R:3:...``).
``summary.json`` is written atomically (temporary file, fsync, rename) and last, so its presence means the
run is complete.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import tomli_w


def atomic_write(path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same directory, fsync and rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    mode = "wb" if isinstance(data, bytes) else "w"
    with open(tmp, mode) as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json(path, obj) -> None:
    atomic_write(path, json.dumps(obj, indent=2, default=_jsonable) + "\n")


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(type(o))


def write_toml(path, data: dict) -> None:
    atomic_write(path, tomli_w.dumps(data))


def extxyz_frame(box, positions, velocities=None, forces=None, radius=None, comment: str = "") -> str:
    """One extended-XYZ frame: box (3,) [m], positions/velocities/forces (K, 3), radius scalar [m]."""
    K = len(positions)
    props = "species:S:1:pos:R:3"
    cols = [np.asarray(positions)]
    if velocities is not None:
        props += ":velo:R:3"
        cols.append(np.asarray(velocities))
    if forces is not None:
        props += ":forces:R:3"
        cols.append(np.asarray(forces))
    if radius is not None:
        props += ":radius:R:1"
        cols.append(np.full((K, 1), radius))
    data = np.hstack(cols)
    lx, ly, lz = box
    head = (f'{K}\nLattice="{lx:.17g} 0 0 0 {ly:.17g} 0 0 0 {lz:.17g}" Properties={props} pbc="T T T"'
            + (f" {comment}" if comment else "") + "\n")
    body = "\n".join("X " + " ".join(f"{v:.17g}" for v in row) for row in data)
    return head + body + "\n"


class TimeSeries:
    """timeseries.csv: a header naming the columns, then one row per sample (flushed as written)."""

    def __init__(self, path, columns):
        self.path = Path(path)
        self.columns = tuple(columns)
        self._fh = open(self.path, "w")
        self._fh.write(",".join(self.columns) + "\n")
        self._fh.flush()

    def write(self, row: dict) -> None:
        self._fh.write(",".join(_fmt(row[c]) for c in self.columns) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.17g}"
