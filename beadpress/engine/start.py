"""Start structures: a run can start from any packing instead of a built lattice (``packing.start``).

:func:`read` returns ``(box, positions)`` -- box (3,) orthorhombic cell edges [m], positions (K, 3) [m] --
from, by what ``source`` is:

* a run directory: its ``final.extxyz`` (the state a finished run ended in);
* an extended-XYZ file (``.xyz``/``.extxyz``, e.g. a run's ``final.extxyz``, ``trajectory.extxyz``,
  ``last_good.extxyz``, or YADE's ``*.xyz`` of ``validation/yade_reference``), read with ``ase.io``;
* a LAMMPS text dump (``.dump``, ``.lammpstrj``, or a file starting with ``ITEM: TIMESTEP``), via ``ase.io``;
* a GSD file (``.gsd``, HOOMD-blue), via ``gsd.hoomd`` (its box is centred on the origin: positions are
  shifted by L/2);
* an ``ase.Atoms`` object, or a ``(box, positions)`` pair.

``frame``: which frame of a multi-frame file (Python index, default -1 = the last).  The cell must be
orthorhombic (the engine's cell); a tilted cell is refused.  Units are taken as they are (SI, m, like the
engine's own files); :func:`check_scale` refuses a structure whose beads do not touch at ``material.radius``
(Angstrom read as metres).  Errors are :class:`~beadpress.engine.config.ConfigError` with a one-line message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from beadpress.engine.config import ConfigError

#: file written into a run directory when the start structure is given as an object (ASE Atoms, arrays)
START_FILE = "start.extxyz"


def read(source, frame: int = -1):
    """(box (3,), positions (K, 3)) of ``source`` (see the module docstring)."""
    if isinstance(source, tuple) and len(source) == 2:
        return _check(np.asarray(source[0], dtype=np.float64), np.asarray(source[1], dtype=np.float64), "arrays")
    if hasattr(source, "get_positions") and hasattr(source, "cell"):
        return _from_atoms(source, "ASE Atoms")
    path = Path(source)
    if path.is_dir():
        final = path / "final.extxyz"
        if not final.exists():
            raise ConfigError(f"start {str(path)!r} is a directory without final.extxyz (not a finished run)")
        path = final
    if not path.exists():
        raise ConfigError(f"start structure {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    try:
        if suffix == ".gsd":
            return _from_gsd(path, frame)
        import ase.io

        fmt = "extxyz"
        if suffix in (".dump", ".lammpstrj") or _head(path).startswith("ITEM: TIMESTEP"):
            fmt = "lammps-dump-text"
        atoms = ase.io.read(str(path), index=frame, format=fmt)
    except ConfigError:
        raise
    except (IndexError, KeyError) as e:
        raise ConfigError(f"start structure {str(path)!r}: no frame {frame} ({type(e).__name__}: {e})") from None
    except Exception as e:  # ase raises many kinds; the message says what it found
        raise ConfigError(f"start structure {str(path)!r} cannot be read ({type(e).__name__}: {e})") from None
    return _from_atoms(atoms, str(path))


def _head(path: Path) -> str:
    try:
        with open(path, errors="replace") as fh:
            return fh.read(64)
    except OSError as e:
        raise ConfigError(f"start structure {str(path)!r} cannot be read: {e}") from None


def _from_atoms(atoms, what: str):
    cell = np.asarray(atoms.cell[:], dtype=np.float64)
    if cell.shape != (3, 3) or not np.all(np.isfinite(cell)):
        raise ConfigError(f"start structure {what}: no periodic cell")
    off = cell - np.diag(np.diag(cell))
    if np.abs(off).max() > 1e-12 * np.abs(np.diag(cell)).max():
        raise ConfigError(f"start structure {what}: the cell is not orthorhombic (tilt {np.abs(off).max():.3g}); "
                          "the engine's cell is")
    return _check(np.diag(cell).copy(), np.asarray(atoms.get_positions(), dtype=np.float64), what)


def _from_gsd(path: Path, frame: int):
    import gsd.hoomd

    with gsd.hoomd.open(str(path), "r") as traj:
        snap = traj[frame]
    box = np.asarray(snap.configuration.box, dtype=np.float64)
    if np.abs(box[3:]).max() > 0:
        raise ConfigError(f"start structure {str(path)!r}: the GSD box is tilted {box[3:].tolist()}; the engine's "
                          "cell is orthorhombic")
    L = box[:3]
    return _check(L, np.asarray(snap.particles.position, dtype=np.float64) + 0.5 * L, str(path))


def _check(box, pos, what: str):
    if box.shape != (3,) or not np.all(box > 0) or pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0:
        raise ConfigError(f"start structure {what}: needs a cell (3 edges > 0) and positions (K, 3); got "
                          f"{box.tolist()} and {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise ConfigError(f"start structure {what}: positions are not finite")
    return box, np.mod(pos, box)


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
