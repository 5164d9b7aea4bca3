"""Start structures: a run can start from any packing instead of a built lattice (``packing.start``).

:func:`read` returns ``(box, positions)`` -- box (3,) orthorhombic cell edges [m], positions (K, 3) [m] --
from, by what ``source`` is:

* a run directory: its ``final.extxyz`` (the state a finished run ended in);
* an extended-XYZ file (``.xyz``/``.extxyz``, e.g. a run's ``final.extxyz``, ``trajectory.extxyz``,
  ``last_good.extxyz``, or YADE's ``*.xyz`` of ``validation/yade_reference``);
* a LAMMPS text dump (``.dump``, ``.lammpstrj``, or a file starting with ``ITEM:``);
* a GSD file (``.gsd``, HOOMD-blue; its box is centred on the origin: positions are shifted by L/2);
* an ``ase.Atoms`` object, or a ``(box, positions)`` pair.

Files are read by :func:`beadpress.frames.read_frames`.  ``frame``: which frame of a multi-frame file (Python
index, default -1 = the last).  The cell must be orthorhombic (the engine's cell); a tilted cell is refused.
Units are taken as they are (SI, m, like the engine's own files); :func:`check_scale` refuses a structure
whose beads do not touch at ``material.radius`` (Angstrom read as metres).  Errors are
:class:`~beadpress.engine.config.ConfigError` with a one-line message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from beadpress.engine import rundir
from beadpress.engine.config import ConfigError

#: file written into a run directory when the start structure is given as an object (ASE Atoms, arrays)
START_FILE = rundir.START


def read(source, frame: int = -1):
    """(box (3,), positions (K, 3)) of ``source`` (see the module docstring)."""
    if isinstance(source, tuple) and len(source) == 2:
        return _check(np.asarray(source[0], dtype=np.float64), np.asarray(source[1], dtype=np.float64), "arrays")
    if hasattr(source, "get_positions") and hasattr(source, "cell"):
        return _orthorhombic(np.asarray(source.cell[:], dtype=np.float64), source.get_positions(), "ASE Atoms")
    from beadpress import frames as bfr

    path = Path(source)
    try:
        if path.is_dir():
            final = rundir.RunDir(path).final_file
            if not final.exists():
                raise ConfigError(f"start {str(path)!r} is a directory without {rundir.FINAL} (not a finished run)")
            path = final
        if not path.exists() and not path.is_symlink():
            raise ConfigError(f"start structure {str(path)!r} does not exist")
        fr = bfr.read_frame(path, frame)  # the one bounded reader: declared counts checked against the file size
    except ConfigError:
        raise
    except bfr.StructureFileError as e:
        raise ConfigError(f"start structure {str(path)!r}: {e}") from None
    except OSError as e:
        raise ConfigError(f"start structure {str(path)!r} cannot be read ({e.strerror or e})") from None
    except (IndexError, KeyError, StopIteration) as e:
        raise ConfigError(f"start structure {str(path)!r}: no frame {frame} ({type(e).__name__}: {e})") from None
    return _orthorhombic(fr.box, fr.positions, str(path))


def _orthorhombic(cell, positions, what: str):
    """(edges, positions) of a structure whose cell matrix ``cell`` must be orthorhombic (the engine's)."""
    if cell.shape != (3, 3) or not np.all(np.isfinite(cell)):
        raise ConfigError(f"start structure {what}: no periodic cell")
    off = cell - np.diag(np.diag(cell))
    if np.abs(off).max() > 1e-12 * np.abs(np.diag(cell)).max():
        raise ConfigError(f"start structure {what}: the cell is not orthorhombic (tilt {np.abs(off).max():.3g}); "
                          "the engine's cell is")
    return _check(np.diag(cell).copy(), np.asarray(positions, dtype=np.float64), what)


def _check(box, pos, what: str):
    if box.shape != (3,) or not np.all(box > 0) or pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0:
        raise ConfigError(f"start structure {what}: needs a cell (3 edges > 0) and positions (K, 3); got "
                          f"{box.tolist()} and {pos.shape}")
    if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(box)):
        raise ConfigError(f"start structure {what}: positions or cell edges are not finite")
    from beadpress.frames import StructureFileError, check_distinct

    pos = np.mod(pos, box)
    try:
        check_distinct(pos)
    except StructureFileError as e:
        raise ConfigError(f"start structure {what}: {e}") from None
    return box, pos


#: The range of a start cell's edges in bead radii: a smaller cell cannot hold a bead, a larger one holds more
#: beads than any run (and 1e-300 or 1e300 m underflow or overflow the kernels' arithmetic).
CELL_OVER_R = (1e-2, 1e8)


def check_cell(box, radius: float, what: str = "start structure") -> None:
    """ConfigError unless every cell edge of a start structure is within :data:`CELL_OVER_R` bead radii."""
    lo, hi = CELL_OVER_R
    edges = np.asarray(box, dtype=np.float64).reshape(-1)[:3] / radius
    if not (np.all(np.isfinite(edges)) and np.all(edges >= lo) and np.all(edges <= hi)):
        raise ConfigError(f"{what}: cell edges {np.asarray(box).reshape(-1)[:3].tolist()} m are outside "
                          f"[{lo:g}, {hi:g}] bead radii (material.radius = {radius:g} m; beadpress is SI: metres)")


#: A start structure whose closest two beads are farther apart than 2 R (1 + LOOSE) is refused: no two beads
#: touch, so nothing holds the cell (the controller would squeeze a gas at its strain-rate cap for ever).
LOOSE = 0.01
#: ... and one whose closest two beads overlap by more than this x R (the run loop's blow-up threshold,
#: simulate.MAX_OVERLAP_OVER_R): it would fail at its first step.
DEEP = 0.2


def check_scale(box, positions, radius: float, what: str = "start structure") -> float:
    """The smallest centre distance [m] of a start structure (periodic cell ``box`` (3,) [m], ``positions``
    (K, 3) [m]); ConfigError, naming units, when no two beads of ``radius`` [m] touch (nearest distance >
    2 R (1 + :data:`LOOSE`)) or two overlap by more than :data:`DEEP` R: the usual cause is a length unit other
    than the metre (ASE and most atomistic files use Angstrom, 1e-10 m).  A single bead is not checked."""
    from scipy.spatial import cKDTree

    box = np.asarray(box, dtype=np.float64)
    pos = np.asarray(positions, dtype=np.float64)
    if len(pos) < 2 and 2.0 * radius <= box.min():
        return float("inf")
    s = np.mod(pos, box)
    s[s >= box] = 0.0  # np.mod can round up to L itself
    tree = cKDTree(s, boxsize=box)
    d = float(tree.query(s, k=2)[0][:, 1].min()) if len(pos) > 1 else float(box.min())
    R = float(radius)
    hint = ("beadpress is SI: lengths in metres (an ASE or LAMMPS structure in Angstrom must be multiplied by "
            "1e-10); set material.radius to the beads' radius in m")
    if d > 2.0 * R * (1.0 + LOOSE):
        raise ConfigError(f"{what}: no two beads touch (closest centres {d:.3g} m apart = {d / R:.3g} R, with "
                          f"material.radius R = {R:g} m); {hint}")
    if d < (2.0 - DEEP) * R:
        raise ConfigError(f"{what}: beads overlap by {(2 * R - d) / R:.3g} R (closest centres {d:.3g} m apart, "
                          f"material.radius R = {R:g} m; at most {DEEP:g} R is allowed); {hint}")
    return d


def write(path, box, positions, radius: float) -> None:
    """Save a start structure given as an object into a file :func:`read` reads back exactly."""
    from beadpress import files
    from beadpress.engine import io as bio

    frame = bio.Frame(box=np.asarray(box, float), positions=np.asarray(positions, float), radius=radius,
                      note="start structure")
    files.atomic_write(path, bio.extxyz_frame(frame))
