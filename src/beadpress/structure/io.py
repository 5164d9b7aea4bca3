"""Reading particle files (extended XYZ with a Lattice, LAMMPS text dump, HOOMD GSD) and writing classes.

Every reader returns ``(box, positions)`` of the *last* frame: box a 3x3 matrix, rows = lattice vectors,
positions (K, 3), both in the file's length unit.  Anything unreadable raises :class:`StructureFileError`
with a one-line, human-readable reason.

The files are read by :func:`beadpress.frames.read_frames`, the package's one bounded reader of every
structure file it opens (``run --from``, ``stability``, ``render``, ``movie``, ``identify``, the structure
time series); its checks (:func:`checked_file`, :func:`check_counts`, :func:`read_atoms`,
:func:`read_gsd_frame`) are importable from here as well.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from beadpress.frames import (  # noqa: F401  (the bounded reader's checks, importable from here)
    StructureFileError,
    _open_regular,
    _read_extxyz_single_frame,
    check_counts,
    check_distinct,
    checked_file,
    detect_format,
    read_atoms,
    read_frame,
    read_gsd_frame,
)


def read_structure(path: str):
    """(box (3, 3), positions (K, 3)) of the last frame of ``path``; raises StructureFileError."""
    box, pos, _ = read_structure_and_radius(path)
    return box, pos


def read_structure_and_radius(path: str):
    """(box (3, 3), positions (K, 3), radius or None) of the last frame of ``path``.

    radius: the bead radius from an extended-XYZ ``radius`` column when every bead has the same one, else
    None (GSD: None).  Raises StructureFileError.
    """
    try:
        fr = read_frame(path, -1)
    except (IndexError, StopIteration):
        raise StructureFileError("no frames") from None
    box, pos = fr.box, fr.positions
    if fr.fmt == "gsd":
        if pos.size == 0:
            raise StructureFileError("GSD frame has no particles")
        if box[2, 2] == 0:
            raise StructureFileError("GSD box is two-dimensional (Lz = 0)")
    else:
        if len(pos) == 0:
            raise StructureFileError("no particles in the last frame")
        if int(np.any(box != 0, axis=1).sum()) < 3 or abs(np.linalg.det(box)) < 1e-300:
            raise StructureFileError("no periodic cell (a zero or degenerate box; extended XYZ needs a "
                                     "Lattice=\"...\" in the header, a LAMMPS dump BOX BOUNDS of nonzero length)")
    if not np.isfinite(pos).all() or not np.isfinite(box).all():
        raise StructureFileError("positions or cell contain NaN or inf")
    check_distinct(pos)
    return box, pos, fr.radius if fr.fmt != "gsd" else None


def _extxyz_text(atoms) -> str:
    """Extended XYZ of ``atoms`` with every per-atom array (and calculator forces) at full precision (%.17g;
    ASE's own writer keeps 8 decimals)."""
    cols = [("species", "S", np.asarray(atoms.get_chemical_symbols(), dtype=object)[:, None]),
            ("pos", "R", atoms.positions)]
    arrays = dict(atoms.arrays)
    if atoms.calc is not None and "forces" in getattr(atoms.calc, "results", {}):
        arrays.setdefault("forces", atoms.calc.results["forces"])
    for name, a in arrays.items():
        if name in ("numbers", "positions"):
            continue
        a = np.asarray(a)
        kind = "R" if a.dtype.kind == "f" else "I" if a.dtype.kind in "iu" else "L" if a.dtype.kind == "b" else "S"
        cols.append((name, kind, a.reshape(len(atoms), -1)))
    props = ":".join(f"{n}:{k}:{a.shape[1]}" for n, k, a in cols)
    cell = " ".join(f"{v:.17g}" for v in atoms.cell.array.reshape(-1))
    info = " ".join(f"{k}={v}" if not isinstance(v, str) or " " not in v else f'{k}="{v}"'
                    for k, v in atoms.info.items() if isinstance(v, (int, float, str)))

    def fmt(kind, v):
        return f"{v:.17g}" if kind == "R" else ("T" if v else "F") if kind == "L" else str(v)
    lines = [str(len(atoms)), f'Lattice="{cell}" Properties={props} pbc="T T T"' + (f" {info}" if info else "")]
    for i in range(len(atoms)):
        lines.append(" ".join(fmt(k, v) for _, k, a in cols for v in a[i]))
    return "\n".join(lines) + "\n"


def write_classes(path: str, box, positions, labels, codes=None, grain_ids=None, source=None) -> None:
    """Write an extended XYZ file with per-bead columns ``structure`` (str), ``structure_id`` (int:
    sc 0, bcc 1, fcc 2, hcp 3, sh 4, ci16 5, ci8 6, other 7) and ``grain`` (int, -1 = none).

    ``source``: the file the positions were read from; its last frame's columns (velocities, forces, radius,
    masses, ...) and header entries are kept beside the new ones (extended XYZ and LAMMPS dumps; a GSD
    source gives positions only).

    The file is written to a temporary name in the same folder and renamed, so a failure never leaves a
    partial file behind.
    """
    import ase
    import ase.io

    from ._box import box_matrix

    m = box_matrix(box)
    atoms = None
    if source is not None and detect_format(source) != "gsd":
        try:
            atoms = read_atoms(source, -1)
        except Exception:  # keep what can be kept; the classes are written regardless
            atoms = None
        if atoms is not None and len(atoms) != len(positions):
            atoms = None
    if atoms is None:
        atoms = ase.Atoms(numbers=np.zeros(len(positions), dtype=int), positions=positions, cell=m, pbc=True)
    for name in ("structure", "structure_id", "grain"):
        if name in atoms.arrays:
            del atoms.arrays[name]
    atoms.new_array("structure", np.asarray(labels).astype("U5"))
    if codes is not None:
        atoms.new_array("structure_id", np.asarray(codes, dtype=int))
    if grain_ids is not None:
        atoms.new_array("grain", np.asarray(grain_ids, dtype=int))
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".extxyz", dir=folder)
    os.close(fd)
    try:
        with open(tmp, "w") as fh:
            fh.write(_extxyz_text(atoms))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
