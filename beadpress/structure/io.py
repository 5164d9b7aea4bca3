"""Reading particle files (extended XYZ with a Lattice, LAMMPS text dump, HOOMD GSD) and writing classes.

Every reader returns ``(box, positions)`` of the *last* frame: box a 3x3 matrix, rows = lattice vectors,
positions (K, 3), both in the file's length unit.  Anything unreadable raises :class:`StructureFileError`
with a one-line, human-readable reason.
"""

from __future__ import annotations

import os
import re
import tempfile

import numpy as np

_GSD_MAGIC = (0x65DF65DF65DF65DF).to_bytes(8, "little")


class StructureFileError(Exception):
    """A file that cannot be used: missing, empty, truncated, not a particle file, or without a cell."""


def _detect(path: str) -> str:
    low = path.lower()
    if low.endswith(".gsd"):
        return "gsd"
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if not head.strip():
        raise StructureFileError("empty file")
    if head[:8] == _GSD_MAGIC:
        return "gsd"
    if b"\x00" in head:
        raise StructureFileError("not a particle file (binary data of unknown format)")
    first = head.lstrip().split(b"\n", 1)[0]
    if first.startswith(b"ITEM:"):
        return "lammps-dump-text"
    return "extxyz"


def _read_gsd(path: str):
    import gsd.hoomd

    try:
        with gsd.hoomd.open(path, "r") as traj:
            n = len(traj)
            if n == 0:
                raise StructureFileError("GSD file has no frames")
            frame = traj[n - 1]
            pos = np.asarray(frame.particles.position, dtype=np.float64)
            box = np.asarray(frame.configuration.box, dtype=np.float64)
    except StructureFileError:
        raise
    except Exception as e:
        raise StructureFileError(f"cannot read GSD file ({type(e).__name__}: {e})") from None
    if pos.size == 0:
        raise StructureFileError("GSD frame has no particles")
    lx, ly, lz, xy, xz, yz = box
    if lz == 0:
        raise StructureFileError("GSD box is two-dimensional (Lz = 0)")
    m = np.array([[lx, 0.0, 0.0], [xy * ly, ly, 0.0], [xz * lz, yz * lz, lz]])
    return m, pos.reshape(-1, 3)  # GSD positions are centred on the origin; periodic wrapping is harmless


def _check_lammps_dump(path: str) -> None:
    """ASE silently returns a short last frame of a truncated dump: count its atom lines ourselves."""
    n_atoms = None
    n_lines = 0
    in_atoms = False
    expect_n = False
    with open(path, errors="replace") as fh:
        for line in fh:
            if line.startswith("ITEM:"):
                expect_n = line.startswith("ITEM: NUMBER OF ATOMS")
                if line.startswith("ITEM: ATOMS"):
                    in_atoms, n_lines = True, 0
                elif line.startswith("ITEM: TIMESTEP"):
                    in_atoms = False
                continue
            if expect_n:
                try:
                    n_atoms = int(line.split()[0])
                except (ValueError, IndexError):
                    raise StructureFileError("malformed LAMMPS dump (bad NUMBER OF ATOMS)") from None
                expect_n = False
            elif in_atoms and line.strip():
                n_lines += 1
    if n_atoms is None or not in_atoms:
        raise StructureFileError("malformed LAMMPS dump (no NUMBER OF ATOMS / ATOMS section)")
    if n_lines < n_atoms:
        raise StructureFileError(f"truncated LAMMPS dump (last frame has {n_lines} of {n_atoms} atoms)")


def _check_extxyz_counts(path: str) -> None:
    """Every frame's atom count must fit in the bytes left in the file (ASE spins on a header claiming 10**17
    atoms); the walk reads each line at most once, so it ends with the file."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        while True:
            line = fh.readline()
            if not line:
                return
            if not line.strip():
                continue
            try:
                n = int(line.split()[0])
            except (ValueError, IndexError):
                raise StructureFileError("not a particle file (an extended XYZ frame starts with its atom count)") \
                    from None
            left = size - fh.tell()
            if n < 0 or n > left // 2:  # an atom line is at least "X\n"
                raise StructureFileError(f"extended XYZ header claims {n} atoms but only {left} bytes follow "
                                         "(truncated or corrupt)")
            fh.readline()  # the comment line (Lattice=..., Properties=...)
            for _ in range(n):
                if not fh.readline():
                    raise StructureFileError(f"truncated extended XYZ (a frame has fewer than its {n} atom lines)")


def _read_ase(path: str, fmt: str):
    import ase.io

    if fmt == "lammps-dump-text":
        _check_lammps_dump(path)
    elif fmt == "extxyz":
        _check_extxyz_counts(path)
        fast = _read_extxyz_single_frame(path)
        if fast is not None:
            return fast

    try:
        atoms = ase.io.read(path, index=-1, format=fmt)
    except Exception as e:
        kind = "extended XYZ" if fmt == "extxyz" else "LAMMPS dump"
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise StructureFileError(f"cannot read as {kind} (truncated or not a particle file: {msg})") from None
    cell = np.asarray(atoms.cell.array, dtype=np.float64)
    if len(atoms) == 0:
        raise StructureFileError("no particles in the last frame")
    if atoms.cell.rank < 3 or abs(np.linalg.det(cell)) < 1e-300:
        raise StructureFileError("no periodic cell (extended XYZ needs a Lattice=\"...\" in the header)")
    radius = None
    r = atoms.arrays.get("radius")
    if r is not None and len(r) and np.all(np.isfinite(r)) and np.ptp(r) <= 1e-9 * abs(float(r[0])):
        radius = float(r[0])
    return cell, np.asarray(atoms.positions, dtype=np.float64), radius


_KV = re.compile(r'(\w+)=("[^"]*"|\S+)')


def _read_extxyz_single_frame(path: str):
    """Fast path for the common single-frame extended XYZ (numpy's C parser instead of ASE's, which is
    ~10x slower on 54,000 beads): returns (cell, positions, radius) or None to let ASE read the file.

    Used only when the file has exactly N + 2 non-empty lines, a 9-number Lattice, a Properties key with a
    pos:R:3 column and no quoted or complex values in the body; anything else goes to ASE.
    """
    try:
        with open(path) as fh:
            first = fh.readline()
            comment = fh.readline()
            n = int(first.split()[0])
            body = fh.read()
    except (OSError, ValueError, IndexError, UnicodeDecodeError):
        return None
    lines = body.split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    if n <= 0 or len(lines) != n or '"' in body or "'" in body:
        return None
    kv = {k: v.strip('"') for k, v in _KV.findall(comment)}
    try:
        lattice = np.array(kv["Lattice"].split(), dtype=np.float64)
        props = kv.get("Properties", "species:S:1:pos:R:3").split(":")
    except (KeyError, ValueError):
        return None
    if lattice.shape != (9,) or len(props) % 3:
        return None
    col, cols = 0, {}
    for name, kind, width in zip(props[0::3], props[1::3], props[2::3]):
        if kind not in ("S", "R", "I", "L") or not width.isdigit():
            return None
        cols[name] = (col, kind, int(width))
        col += int(width)
    if cols.get("pos", (0, "", 0))[1:] != ("R", 3):
        return None
    want = [cols["pos"][0] + i for i in range(3)]
    rad = cols.get("radius")
    if rad is not None and rad[1:] == ("R", 1):
        want.append(rad[0])
    try:
        data = np.loadtxt(lines, usecols=want, dtype=np.float64, ndmin=2)
    except ValueError:
        return None
    if data.shape != (n, len(want)) or any(len(ln.split()) != col for ln in (lines[0], lines[-1])):
        return None
    radius = None
    if len(want) == 4:
        r = data[:, 3]
        if np.all(np.isfinite(r)) and np.ptp(r) <= 1e-9 * abs(float(r[0])):
            radius = float(r[0])
    cell = lattice.reshape(3, 3)
    if abs(np.linalg.det(cell)) < 1e-300:
        return None
    return cell, np.ascontiguousarray(data[:, :3]), radius


def read_structure(path: str):
    """(box (3, 3), positions (K, 3)) of the last frame of ``path``; raises StructureFileError."""
    box, pos, _ = read_structure_and_radius(path)
    return box, pos


def read_structure_and_radius(path: str):
    """(box (3, 3), positions (K, 3), radius or None) of the last frame of ``path``.

    radius: the bead radius from an extended-XYZ ``radius`` column when every bead has the same one, else
    None (GSD and LAMMPS dumps: None).  Raises StructureFileError.
    """
    if not os.path.exists(path):
        raise StructureFileError("no such file")
    if os.path.isdir(path):
        raise StructureFileError("is a directory")
    try:
        fmt = _detect(path)
    except OSError as e:
        raise StructureFileError(f"cannot open ({e.strerror})") from None
    box, pos, radius = (*_read_gsd(path), None) if fmt == "gsd" else _read_ase(path, fmt)
    if not np.isfinite(pos).all() or not np.isfinite(box).all():
        raise StructureFileError("positions or cell contain NaN or inf")
    _check_distinct(pos)
    return box, pos, radius


def _check_distinct(pos) -> None:
    """Refuse beads that sit exactly on another bead: not a packing, and a neighbour search cannot split a
    pile of them (10**6 beads at one point kept the k-d tree busy for minutes)."""
    if len(pos) < 2:
        return
    s = pos[np.lexsort(pos.T[::-1])]
    same = int((s[1:] == s[:-1]).all(axis=1).sum())
    if same:
        raise StructureFileError(f"{same} beads sit exactly on another bead (coincident positions: not a packing)")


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
    if source is not None and _detect(source) != "gsd":
        try:
            atoms = ase.io.read(source, index=-1, format=_detect(source))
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
