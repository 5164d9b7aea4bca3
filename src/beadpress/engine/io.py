"""Writing the files of a run directory: frames (extended XYZ, LAMMPS text dump, GSD) and timeseries.csv.

The frames are :class:`beadpress.frames.Frame` s (read back by :func:`beadpress.frames.read_frames`); the
names of the files are :mod:`beadpress.engine.rundir`'s.

Extended XYZ follows the ASE/OVITO convention (``Lattice="..." Properties=species:S:1:pos:R:3:...``).
Whole files (config.toml, checkpoint.npz, final.extxyz, summary.json) are written atomically with
:mod:`beadpress.files`; ``summary.json`` is written last, so its presence means the run is complete.  See
docs/reliability.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from beadpress.files import OutputError, atomic_write, open_nofollow, output_error, sync
from beadpress.frames import GSD_LOG, Frame, StructureFileError, read_frame, read_frames

__all__ = ["Frame", "OutputError", "TimeSeries", "append_text", "extxyz_frame", "gsd_append", "lammps_dump_frame",
           "StructureFileError", "read_frame", "read_frames", "sync"]


def extxyz_frame(fr: Frame) -> str:
    """One extended-XYZ frame of ``fr`` (ASE/OVITO convention).

    Columns: species X, pos, velo (non-affine velocity: OVITO's Velocity), momenta and masses (ASE's
    ``get_velocities()`` = momenta / masses gives the same velocity), forces, radius.  The comment line holds
    step, time and strain_rate (3 values, 1/s): absolute velocity = velo + strain_rate * pos.  Every number
    is written as ``%.17g`` (it reads back to the same double)."""
    K = len(fr.positions)
    props = "species:S:1:pos:R:3"
    cols = [np.asarray(fr.positions)]
    if fr.velocities is not None:
        v = np.asarray(fr.velocities)
        props += ":velo:R:3"
        cols.append(v)
        if fr.mass is not None:
            props += ":momenta:R:3:masses:R:1"
            cols += [fr.mass * v, np.full((K, 1), fr.mass)]
    if fr.forces is not None:
        props += ":forces:R:3"
        cols.append(np.asarray(fr.forces))
    if fr.radius is not None:
        props += ":radius:R:1"
        cols.append(np.full((K, 1), fr.radius))
    lx, ly, lz = fr.lengths
    info = f"step={fr.step} time={fr.time:.17g}"
    if fr.strain_rate is not None:
        info += ' strain_rate="' + " ".join(f"{v:.17g}" for v in fr.strain_rate) + '"'
    if fr.note:
        info += f" note={fr.note!r}"
    head = f'{K}\nLattice="{lx:.17g} 0 0 0 {ly:.17g} 0 0 0 {lz:.17g}" Properties={props} pbc="T T T" {info}\n'
    return head + _rows("X ", np.hstack(cols))


def _rows(prefix: str, data: np.ndarray) -> str:
    """The rows ``prefix`` + the values of each row of ``data`` (K, C) as ``%.17g`` separated by spaces, each
    ending in a newline; no rows: a single newline.  The compiled formatter (:mod:`._kernels.text`, the same
    bytes) where it handles every value, else Python's formatting in one call."""
    from beadpress.engine._kernels import text

    vals = np.ascontiguousarray(data, dtype=np.float64)
    K, C = vals.shape
    if not K:
        return "\n"
    pre = np.frombuffer(prefix.encode("ascii"), dtype=np.uint8)
    out = np.empty(K * (len(pre) + C * text.MAX_CHARS + 1), dtype=np.uint8)
    n = text.rows17(vals, vals.view(np.uint64), pre, text.POW5, out)
    if n >= 0:
        return out[:n].tobytes().decode("ascii")
    row = prefix.replace("%", "%%") + " ".join(["%.17g"] * C) + "\n"
    return (row * K) % tuple(vals.ravel().tolist())


def lammps_dump_frame(fr: Frame) -> str:
    """One LAMMPS text dump frame (``ITEM: ATOMS id type x y z vx vy vz fx fy fz radius``), orthogonal
    periodic box [0, L); velocities non-affine as in :func:`extxyz_frame`."""
    K = len(fr.positions)
    cols = ["id", "type", "x", "y", "z"]
    # id and type as doubles: %.17g writes an integer below 1e17 as its digits
    data = [np.arange(1, K + 1, dtype=np.float64)[:, None], np.ones((K, 1)), np.asarray(fr.positions)]
    if fr.velocities is not None:
        cols += ["vx", "vy", "vz"]
        data.append(np.asarray(fr.velocities))
    if fr.forces is not None:
        cols += ["fx", "fy", "fz"]
        data.append(np.asarray(fr.forces))
    if fr.radius is not None:
        cols.append("radius")
        data.append(np.full((K, 1), fr.radius))
    head = [f"ITEM: TIMESTEP\n{fr.step}", f"ITEM: NUMBER OF ATOMS\n{K}", "ITEM: BOX BOUNDS pp pp pp"]
    head += [f"0 {L:.17g}" for L in fr.lengths]
    head.append("ITEM: ATOMS " + " ".join(cols))
    return "\n".join(head) + "\n" + _rows("", np.hstack(data))


def gsd_log(fr: Frame) -> dict:
    """The ``log/`` quantities of a GSD frame (HOOMD-blue's logged quantities; names under :data:`GSD_LOG`):
    step, time [s] and strain_rate (3,) [1/s] always; with ``fr.log`` (a timeseries row) also stress (6,) [Pa]
    in Voigt order (xx, yy, zz, yz, xz, xy, compression < 0), strain (3,) ln(L/L0), volume [m^3],
    energy_per_bead, enthalpy_per_bead, kinetic_per_bead [J], phi, unbalanced, coordination,
    max_overlap_over_R.  Every value is a float64 (or int64 for step) numpy array, as gsd stores them."""
    out = {GSD_LOG + "step": np.array([int(fr.step)], dtype=np.int64),
           GSD_LOG + "time": np.array([float(fr.time)])}
    if fr.strain_rate is not None:
        out[GSD_LOG + "strain_rate"] = np.asarray(fr.strain_rate, dtype=np.float64)
    r = fr.log
    if r:
        out[GSD_LOG + "stress"] = np.array([r[k] for k in ("sxx", "syy", "szz", "syz", "sxz", "sxy")], dtype=float)
        out[GSD_LOG + "strain"] = np.array([r["ex"], r["ey"], r["ez"]], dtype=float)
        for k in ("volume", "energy_per_bead", "enthalpy_per_bead", "kinetic_per_bead", "phi", "unbalanced",
                  "coordination", "max_overlap_over_R"):
            if k in r:
                out[GSD_LOG + k] = np.array([float(r[k])])
    return out


def gsd_append(path, fr: Frame, mode: str = "a") -> None:
    """Append ``fr`` to the GSD (HOOMD) file ``path`` (``mode`` "w" starts it): particles.position centred in
    the box [-L/2, L/2), velocity (non-affine), diameter; configuration.step; the box; the ``log/`` quantities
    of :func:`gsd_log`."""
    import gsd.hoomd

    f = gsd.hoomd.Frame()
    f.configuration.step = int(fr.step)
    L = fr.lengths
    f.configuration.box = [float(L[0]), float(L[1]), float(L[2]), 0.0, 0.0, 0.0]
    K = len(fr.positions)
    f.particles.N = K
    f.particles.types = ["X"]
    f.particles.typeid = np.zeros(K, dtype=np.uint32)
    f.particles.position = (np.asarray(fr.positions) - 0.5 * L).astype(np.float32)
    if fr.velocities is not None:
        f.particles.velocity = np.asarray(fr.velocities, dtype=np.float32)
    if fr.radius is not None:
        f.particles.diameter = np.full(K, 2.0 * fr.radius, dtype=np.float32)
    if fr.mass is not None:
        f.particles.mass = np.full(K, fr.mass, dtype=np.float32)
    f.log = gsd_log(fr)
    with gsd.hoomd.open(str(path), mode) as t:
        t.append(f)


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
                self._fh = open_nofollow(self.path, "w")  # appended to through the run; never through a link
                self._fh.write(head)
                self._fh.flush()
            else:
                atomic_write(self.path, head + "".join(self._line(r) for r in rows))  # replaces a planted link
                self._fh = open_nofollow(self.path, "a")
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
