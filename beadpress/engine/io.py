"""Files of a run directory: config.toml, timeseries.csv, final.extxyz, trajectory.extxyz, summary.json,
checkpoint.npz (while running), error.txt and last_good.extxyz (after a numerical failure).

Extended XYZ follows the ASE/OVITO convention (``Lattice="..." Properties=species:S:1:pos:R:3:...``).
Whole files (config.toml, checkpoint.npz, final.extxyz, summary.json) are written atomically with
:mod:`beadpress.files`; ``summary.json`` is written last, so its presence means the run is complete.  See
docs/reliability.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from beadpress.files import OutputError, atomic_write, output_error, sync

__all__ = ["OutputError", "TimeSeries", "append_text", "extxyz_frame", "sync"]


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
    """timeseries.csv: a header naming the columns, then one row per sample (flushed as written).

    ``rows``: samples already taken (a resumed run): the file is first rewritten atomically with the header
    and exactly these rows (dropping whatever a killed run appended after its checkpoint), then appended to.
    """

    def __init__(self, path, columns, rows=None):
        self.path = Path(path)
        self.columns = tuple(columns)
        head = ",".join(self.columns) + "\n"
        try:
            if rows is None:
                self._fh = open(self.path, "w")  # noqa: SIM115 (appended to through the run)
                self._fh.write(head)
                self._fh.flush()
            else:
                atomic_write(self.path, head + "".join(self._line(r) for r in rows))
                self._fh = open(self.path, "a")  # noqa: SIM115
        except OutputError:
            raise
        except OSError as e:
            raise output_error(self.path, e) from None

    def _line(self, row: dict) -> str:
        return ",".join(_fmt(row[c]) for c in self.columns) + "\n"

    def write(self, row: dict) -> None:
        try:
            self._fh.write(self._line(row))
            self._fh.flush()
        except OSError as e:
            raise output_error(self.path, e) from None

    def sync(self) -> None:
        sync(self._fh)

    def close(self) -> None:
        try:
            self._fh.close()
        except OSError:
            pass


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.17g}"


def append_text(fh, text: str) -> None:
    """Append ``text`` to an open log file (trajectory frames) and flush; OSError becomes OutputError."""
    try:
        fh.write(text)
        fh.flush()
    except OSError as e:
        raise output_error(getattr(fh, "name", "?"), e) from None
