"""Reading particle files (extended XYZ with a Lattice, LAMMPS text dump, HOOMD GSD) and writing classes.

Every reader returns ``(box, positions)`` of the *last* frame: box a 3x3 matrix, rows = lattice vectors,
positions (K, 3), both in the file's length unit.  Anything unreadable raises :class:`StructureFileError`
with a one-line, human-readable reason.

This module is the one bounded reader of every structure file the package opens (``run --from``,
``stability``, ``render``, ``movie``, ``identify``, the structure time series): :func:`checked_file` refuses
what is not a regular file (a device such as /dev/zero, a FIFO, a socket, a directory, a symbolic link loop)
before anything is opened; :func:`read_atoms` checks every frame's declared atom count against the bytes
the file holds before ASE allocates or loops over it; :func:`read_gsd_frame` checks a GSD frame's declared
particle count against the file's size before ``gsd.hoomd`` allocates its arrays.
"""

from __future__ import annotations

import errno
import os
import re
import stat
import tempfile

import numpy as np

_GSD_MAGIC = (0x65DF65DF65DF65DF).to_bytes(8, "little")


class StructureFileError(Exception):
    """A file that cannot be used: missing, empty, truncated, not a particle file, or without a cell."""


def checked_file(path) -> int:
    """The size in bytes of ``path``, a regular file (symbolic links followed); StructureFileError for a
    missing file, a directory, a device, FIFO or socket, a link loop, a name too long, no permission."""
    try:
        st = os.stat(path)
    except OSError as e:
        why = {errno.ENOENT: "no such file", errno.ELOOP: "a loop of symbolic links",
               errno.ENAMETOOLONG: "a file name too long", errno.ENOTDIR: "no such file (a parent is not a directory)"}
        raise StructureFileError(why.get(e.errno, f"cannot open ({e.strerror})")) from None
    if stat.S_ISDIR(st.st_mode):
        raise StructureFileError("is a directory")
    if not stat.S_ISREG(st.st_mode):
        raise StructureFileError("not a regular file (a device, FIFO or socket; give a particle file)")
    return st.st_size


def _open_regular(path, mode: str = "rb", **kw):
    """``open(path, mode)`` after :func:`checked_file` (a FIFO swapped in meanwhile is refused, not waited on)."""
    checked_file(path)
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise StructureFileError("not a regular file (a device, FIFO or socket; give a particle file)")
        os.set_blocking(fd, True)
        return os.fdopen(fd, mode, **kw)
    except BaseException:
        os.close(fd)
        raise


def _detect(path: str) -> str:
    low = str(path).lower()
    if low.endswith(".gsd"):
        return "gsd"
    with _open_regular(path, "rb") as fh:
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


#: bytes a GSD file stores per particle at the least (its float32 x 3 position)
_GSD_BYTES_PER_PARTICLE = 12


def read_gsd_frame(path, frame: int = -1):
    """(box (6,) as GSD stores it: Lx Ly Lz xy xz yz, positions (N, 3) float64 centred on the origin) of
    frame ``frame`` (Python index) of a HOOMD GSD file.  Every frame's declared particle count is checked
    against the file's size (12 bytes per particle at least) before ``gsd.hoomd`` allocates anything
    (a 5 kB file declaring 10**8 particles would ask for gigabytes).  StructureFileError otherwise."""
    import gsd.fl
    import gsd.hoomd

    size = checked_file(path)
    try:
        with gsd.fl.open(str(path), "r") as f:
            n = f.nframes
            if n == 0:
                raise StructureFileError("GSD file has no frames")
            if not -n <= frame < n:
                raise IndexError(f"frame {frame} of {n}")
            for i in range(n):  # a frame without particles/N takes frame 0's: every declared count is checked
                if f.chunk_exists(frame=i, name="particles/N"):
                    count = int(np.asarray(f.read_chunk(frame=i, name="particles/N")).reshape(-1)[0])
                    if count * _GSD_BYTES_PER_PARTICLE > size:
                        raise StructureFileError(f"GSD frame {i} declares {count} particles but the file holds "
                                                 f"only {size} bytes (truncated or corrupt)")
        with gsd.hoomd.open(str(path), "r") as traj:
            snap = traj[frame]
            pos = np.asarray(snap.particles.position, dtype=np.float64)
            box = np.asarray(snap.configuration.box, dtype=np.float64)
    except (StructureFileError, IndexError):
        raise
    except Exception as e:
        raise StructureFileError(f"cannot read GSD file ({type(e).__name__}: {' '.join(str(e).split())[:160]})") \
            from None
    return box, pos.reshape(-1, 3)


def _read_gsd(path: str):
    box, pos = read_gsd_frame(path, -1)
    if pos.size == 0:
        raise StructureFileError("GSD frame has no particles")
    lx, ly, lz, xy, xz, yz = box
    if lz == 0:
        raise StructureFileError("GSD box is two-dimensional (Lz = 0)")
    m = np.array([[lx, 0.0, 0.0], [xy * ly, ly, 0.0], [xz * lz, yz * lz, lz]])
    return m, pos  # GSD positions are centred on the origin; periodic wrapping is harmless


def _check_lammps_dump(path: str) -> None:
    """Every frame of a LAMMPS text dump must hold the atom lines its NUMBER OF ATOMS declares (ASE silently
    returns a short last frame of a truncated dump, and sizes its arrays by the declared count)."""
    size = checked_file(path)
    n_atoms = None
    n_lines = 0
    in_atoms = False
    expect_n = False
    frames = 0

    def close_frame():
        if in_atoms and n_atoms is not None and n_lines < n_atoms:
            raise StructureFileError(f"truncated LAMMPS dump (frame {frames} has {n_lines} of {n_atoms} atoms)")

    with _open_regular(path, "r", errors="replace") as fh:
        for line in fh:
            if line.startswith("ITEM:"):
                expect_n = line.startswith("ITEM: NUMBER OF ATOMS")
                if line.startswith("ITEM: ATOMS"):
                    in_atoms, n_lines = True, 0
                elif line.startswith("ITEM: TIMESTEP"):
                    close_frame()
                    frames += 1
                    in_atoms = False
                continue
            if expect_n:
                try:
                    n_atoms = int(line.split()[0])
                except (ValueError, IndexError):
                    raise StructureFileError("malformed LAMMPS dump (bad NUMBER OF ATOMS)") from None
                if n_atoms < 0 or n_atoms > size // 2:  # an atom line is at least "1\n"
                    raise StructureFileError(f"LAMMPS dump declares {n_atoms} atoms but the file holds only {size} "
                                             "bytes (truncated or corrupt)")
                expect_n = False
            elif in_atoms and line.strip():
                n_lines += 1
    if n_atoms is None or not in_atoms:
        raise StructureFileError("malformed LAMMPS dump (no NUMBER OF ATOMS / ATOMS section)")
    close_frame()


def _check_extxyz_counts(path: str, frames: int | None = None) -> None:
    """Every frame's atom count must fit in the bytes left in the file (ASE spins on a header claiming 10**17
    atoms); the walk reads each line at most once, so it ends with the file (or after ``frames`` frames)."""
    size = checked_file(path)
    with _open_regular(path, "rb") as fh:
        while frames is None or frames > 0:
            if frames is not None:
                frames -= 1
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


def check_counts(path, fmt: str, index=-1) -> None:
    """StructureFileError unless ``path`` is a regular file whose frames (up to frame ``index`` where it is a
    non-negative integer) each hold the atoms they declare (``fmt``: "extxyz" or "lammps-dump-text")."""
    if fmt == "lammps-dump-text":
        _check_lammps_dump(path)
    else:
        k = _nonnegative_index(index)
        _check_extxyz_counts(path, None if k is None else k + 1)


def _nonnegative_index(index):
    if isinstance(index, str) and index.strip().isdigit():
        return int(index)
    if isinstance(index, int) and not isinstance(index, bool) and index >= 0:
        return index
    return None


def read_atoms(path, index=-1, fmt: str | None = None):
    """``ase.io.read(path, index, format=fmt)`` (an Atoms, or a list for a slice such as ":") of an extended XYZ
    or LAMMPS text dump, after :func:`check_counts`; ``fmt`` None: detected from the contents.  Every ASE
    failure becomes a one-line StructureFileError."""
    import warnings

    import ase.io

    fmt = fmt or _detect(path)
    if fmt == "gsd":
        raise StructureFileError("a GSD file (read it with read_gsd_frame)")
    check_counts(path, fmt, index)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ASE's warnings would precede the one-line error
            return ase.io.read(str(path), index=index, format=fmt)
    except (IndexError, StopIteration):
        raise
    except Exception as e:
        kind = "extended XYZ" if fmt == "extxyz" else "LAMMPS dump"
        msg = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise StructureFileError(f"cannot read as {kind} (truncated or not a particle file: {msg})") from None


def _read_ase(path: str, fmt: str):
    if fmt == "extxyz":
        check_counts(path, fmt)
        fast = _read_extxyz_single_frame(path)
        if fast is not None:
            return fast
    try:
        atoms = read_atoms(path, -1, fmt)
    except (IndexError, StopIteration):
        raise StructureFileError("no frames") from None
    cell = np.asarray(atoms.cell.array, dtype=np.float64)
    if len(atoms) == 0:
        raise StructureFileError("no particles in the last frame")
    if atoms.cell.rank < 3 or abs(np.linalg.det(cell)) < 1e-300:
        raise StructureFileError("no periodic cell (a zero or degenerate box; extended XYZ needs a Lattice=\"...\" "
                                 "in the header, a LAMMPS dump BOX BOUNDS of nonzero length)")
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
        with _open_regular(path, "r") as fh:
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
    checked_file(path)
    try:
        fmt = _detect(path)
    except OSError as e:
        raise StructureFileError(f"cannot open ({e.strerror})") from None
    box, pos, radius = (*_read_gsd(path), None) if fmt == "gsd" else _read_ase(path, fmt)
    if not np.isfinite(pos).all() or not np.isfinite(box).all():
        raise StructureFileError("positions or cell contain NaN or inf")
    check_distinct(pos)
    return box, pos, radius


def check_distinct(pos) -> None:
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
