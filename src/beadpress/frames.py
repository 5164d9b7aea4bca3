"""Frames: the one record of a snapshot as files store it, and the one bounded reader of particle files.

:class:`Frame` is what the engine's writers write (:mod:`beadpress.engine.io`) and what :func:`read_frames`
gives back for every file a beadpress command reads (``run --from``, ``stability``, ``render``, ``movie``,
``identify``, the structure time series, :func:`beadpress.load`).  One box convention: ``box`` is the (3, 3)
cell matrix, rows = lattice vectors (an orthorhombic cell: ``diag(Lx, Ly, Lz)``, its :attr:`Frame.lengths`),
and positions are in the frame whose origin is the cell's corner (extended XYZ and LAMMPS dumps as written,
[0, L) for beadpress's files; a GSD file's origin-centred positions are shifted by half the cell's diagonal).

Formats: extended XYZ (ASE/OVITO convention, read with ``ase.io``; a single frame of a large file by numpy's
parser), LAMMPS text dump (``ase.io``), HOOMD GSD (``gsd.hoomd``).  Every reader is bounded:
:func:`checked_file` refuses what is not a regular file (a device such as /dev/zero, a FIFO, a socket, a
directory, a symbolic link loop) before anything is opened; every frame's declared atom count is checked
against the bytes the file holds before ASE or ``gsd.hoomd`` allocates or loops over it.  Anything unreadable
raises :class:`StructureFileError` with a one-line, human-readable reason.  This module imports neither the
engine nor the structure package (both import it).
"""

from __future__ import annotations

import errno
import os
import re
import stat
from dataclasses import dataclass, field

import numpy as np

_GSD_MAGIC = (0x65DF65DF65DF65DF).to_bytes(8, "little")
#: the formats :func:`read_frames` reads (:func:`detect_format`)
FORMATS = ("extxyz", "lammps-dump-text", "gsd")


class StructureFileError(Exception):
    """A file that cannot be used: missing, empty, truncated, not a particle file, or without a cell."""


@dataclass
class Frame:
    """One snapshot (SI as beadpress writes it; a file from elsewhere keeps its own length unit).

    box (3, 3) [m]: the cell, rows = lattice vectors (a (3,) is taken as the edges of an orthorhombic cell);
    positions (K, 3) [m] from the cell's corner; velocities (K, 3) [m/s] or None -- in beadpress's files the
    *non-affine* velocity (the bead's velocity minus the cell's homothetic field strain_rate * x; the absolute
    velocity is velocities + strain_rate * positions); forces (K, 3) [N] or None; radius and mass of every
    bead (None: not in the file, or not the same for every bead); step, time [s]; strain_rate (3,) [1/s];
    note (a comment); log (one timeseries row, a GSD frame's ``log/`` quantities); ids (K,) or None; fmt (the
    format read, "" for a frame made here); info (the file's header entries: the extended-XYZ comment line's
    keys, e.g. step, time, strain_rate); arrays (the other per-bead columns, by name)."""

    box: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None = None
    forces: np.ndarray | None = None
    radius: float | None = None
    mass: float | None = None
    step: int | None = 0
    time: float | None = 0.0
    strain_rate: np.ndarray | None = None
    note: str = ""
    log: dict | None = None  # one timeseries row (observables.COLUMNS) of this step: GSD's log/ quantities
    ids: np.ndarray | None = None
    fmt: str = ""
    info: dict = field(default_factory=dict)
    arrays: dict = field(default_factory=dict)

    def __post_init__(self):
        box = np.asarray(self.box, dtype=np.float64)
        self.box = np.diag(box) if box.shape == (3,) else box

    @property
    def orthorhombic(self) -> bool:
        """The cell's off-diagonal entries are 0 (to 1e-12 of its largest edge)."""
        b = self.box
        return b.shape == (3, 3) and bool(np.abs(b - np.diag(np.diag(b))).max() <= 1e-12 * np.abs(np.diag(b)).max())

    @property
    def tilt(self) -> float:
        """The largest off-diagonal entry of the cell matrix (0 for an orthorhombic cell)."""
        b = self.box
        return float(np.abs(b - np.diag(np.diag(b))).max())

    @property
    def lengths(self) -> np.ndarray:
        """(3,) the edges of an orthorhombic cell (the diagonal of :attr:`box`)."""
        return np.diag(self.box).copy()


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


def detect_format(path) -> str:
    """"gsd", "lammps-dump-text" or "extxyz": by the suffix (.gsd; .dump, .lammpstrj) or the first bytes
    (GSD's magic number, a first line "ITEM:"); StructureFileError for an empty or binary file."""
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
    if first.startswith(b"ITEM:") or low.endswith((".dump", ".lammpstrj")):
        return "lammps-dump-text"
    return "extxyz"


#: bytes a GSD file stores per particle at the least (its float32 x 3 position)
_GSD_BYTES_PER_PARTICLE = 12


def read_gsd_frame(path, frame: int = -1):
    """(box (6,) as GSD stores it: Lx Ly Lz xy xz yz, positions (N, 3) float64 centred on the origin) of
    frame ``frame`` (Python index) of a HOOMD GSD file (see :func:`_gsd_frames`)."""
    fr = _gsd_frames(path, int(frame))[0]
    return fr.info["gsd_box"], fr.positions - 0.5 * fr.box.sum(0)


def _gsd_frames(path, index) -> list:
    """The :class:`Frame` s of a HOOMD GSD file (``index``: a Python index or ":").  Every frame's declared
    particle count is checked against the file's size (12 bytes per particle at least) before ``gsd.hoomd``
    allocates anything (a 5 kB file declaring 10**8 particles would ask for gigabytes).  StructureFileError
    otherwise, IndexError for a frame the file does not have."""
    import gsd.fl
    import gsd.hoomd

    size = checked_file(path)
    try:
        with gsd.fl.open(str(path), "r") as f:
            n = f.nframes
            if n == 0:
                raise StructureFileError("GSD file has no frames")
            if index != ":" and not -n <= index < n:
                raise IndexError(f"frame {index} of {n}")
            for i in range(n):  # a frame without particles/N takes frame 0's: every declared count is checked
                if f.chunk_exists(frame=i, name="particles/N"):
                    count = int(np.asarray(f.read_chunk(frame=i, name="particles/N")).reshape(-1)[0])
                    if count * _GSD_BYTES_PER_PARTICLE > size:
                        raise StructureFileError(f"GSD frame {i} declares {count} particles but the file holds "
                                                 f"only {size} bytes (truncated or corrupt)")
            wanted = range(n) if index == ":" else [index % n]
            # a chunk a frame lacks is frame 0's (GSD's rule): a quantity is in the file if frame 0 or it has it
            has = {name: [f.chunk_exists(frame=i, name=name) or f.chunk_exists(frame=0, name=name) for i in wanted]
                   for name in ("particles/velocity", "particles/diameter", "particles/mass")}
        out = []
        with gsd.hoomd.open(str(path), "r") as traj:
            for k, i in enumerate(wanted):
                out.append(_gsd_frame(traj[i], {name: v[k] for name, v in has.items()}))
    except (StructureFileError, IndexError):
        raise
    except Exception as e:
        raise StructureFileError(f"cannot read GSD file ({type(e).__name__}: {' '.join(str(e).split())[:160]})") \
            from None
    return out


def _gsd_frame(snap, has: dict) -> Frame:
    box6 = np.asarray(snap.configuration.box, dtype=np.float64)
    lx, ly, lz, xy, xz, yz = box6
    cell = np.array([[lx, 0.0, 0.0], [xy * ly, ly, 0.0], [xz * lz, yz * lz, lz]])
    pos = np.asarray(snap.particles.position, dtype=np.float64).reshape(-1, 3) + 0.5 * cell.sum(0)
    vel = np.asarray(snap.particles.velocity, dtype=np.float64).reshape(-1, 3) if has["particles/velocity"] else None
    log = {k[len(GSD_LOG):]: np.asarray(v) for k, v in (snap.log or {}).items() if k.startswith(GSD_LOG)}
    info = {"gsd_box": box6, "step": int(snap.configuration.step)}
    if "time" in log:
        info["time"] = float(log["time"].reshape(-1)[0])
    if "strain_rate" in log:
        info["strain_rate"] = np.asarray(log["strain_rate"], dtype=np.float64)
    diam = np.asarray(snap.particles.diameter, dtype=np.float64) if has["particles/diameter"] else None
    mass = np.asarray(snap.particles.mass, dtype=np.float64) if has["particles/mass"] else None
    return Frame(box=cell, positions=pos, velocities=vel, radius=None if diam is None else _same(diam / 2),
                 mass=None if mass is None else _same(mass), step=info["step"], time=info.get("time"),
                 strain_rate=info.get("strain_rate"), fmt="gsd", info=info)


def _same(values) -> float | None:
    """The value every bead has (to 1e-9 relative), None when they differ or are not finite."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(v) and np.all(np.isfinite(v)) and np.ptp(v) <= 1e-9 * abs(float(v[0])):
        return float(v[0])
    return None


#: prefix of beadpress's quantities in a GSD frame's log (read back as ``frame.log["beadpress/<name>"]``)
GSD_LOG = "beadpress/"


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

    fmt = fmt or detect_format(path)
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


_KV = re.compile(r'(\w+)=("[^"]*"|\S+)')


def _read_extxyz_single_frame(path) -> Frame | None:
    """Fast path for the common single-frame extended XYZ (numpy's C parser instead of ASE's, which is
    ~10x slower on 54,000 beads): the :class:`Frame` (positions, cell, velo, radius, the comment line's
    entries) or None to let ASE read the file.

    Used only when the file has exactly N + 2 non-empty lines, a 9-number Lattice, a Properties key with a
    pos:R:3 column and no quoted or complex values in the body or quoted text in the comment but the
    Lattice's, pbc's and numbers'; anything else goes to ASE.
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
    if n <= 0 or len(lines) != n or '"' in body or "'" in body or "'" in comment:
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
    want = {"pos": [cols["pos"][0] + i for i in range(3)]}
    for name, width in (("velo", 3), ("radius", 1), ("masses", 1)):
        c = cols.get(name)
        if c is not None and c[1:] == ("R", width):
            want[name] = [c[0] + i for i in range(width)]
    use = [i for v in want.values() for i in v]
    try:
        data = np.loadtxt(lines, usecols=use, dtype=np.float64, ndmin=2)
    except ValueError:
        return None
    if data.shape != (n, len(use)) or any(len(ln.split()) != col for ln in (lines[0], lines[-1])):
        return None
    cell = lattice.reshape(3, 3)
    with np.errstate(over="ignore", invalid="ignore"):  # a cell of 1e300 m: refused later, by its reader
        degenerate = abs(np.linalg.det(cell)) < 1e-300
    if degenerate:
        return None
    at, got = 0, {}
    for name, idx in want.items():
        got[name] = np.ascontiguousarray(data[:, at:at + len(idx)])
        at += len(idx)
    info = {k: _value(v) for k, v in kv.items() if k not in ("Lattice", "Properties", "pbc")}
    one = {k: got[k][:, 0] for k in ("radius", "masses") if k in got}
    return _frame(cell, got["pos"], got.get("velo"), one.get("radius"), one.get("masses"), info, {}, "extxyz")


def _value(text: str):
    """An extended-XYZ comment value as ASE reads it: an int, a float, an array of numbers, else the text."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    try:
        return np.array(text.split(), dtype=np.float64)
    except ValueError:
        return text


def _frame(cell, pos, vel, radius, mass, info: dict, arrays: dict, fmt: str, forces=None) -> Frame:
    """A read :class:`Frame`: step, time and strain_rate from the header entries ``info``."""
    step = info.get("step")
    rate = info.get("strain_rate")
    return Frame(box=np.asarray(cell, dtype=np.float64), positions=np.asarray(pos, dtype=np.float64),
                 velocities=None if vel is None else np.asarray(vel, dtype=np.float64), forces=forces,
                 radius=None if radius is None else _same(radius), mass=None if mass is None else _same(mass),
                 step=None if step is None else int(step), time=None if "time" not in info else float(info["time"]),
                 strain_rate=None if rate is None else np.asarray(rate, dtype=np.float64).reshape(-1), fmt=fmt,
                 note=str(info.get("note", "")), info=info, arrays=arrays)


def _from_atoms(a, fmt: str) -> Frame:
    """The :class:`Frame` of an ASE ``Atoms`` read from a file: velocities from the ``velo`` column (the
    exact non-affine velocity of beadpress's files), else momenta / masses."""
    arrays = {k: np.asarray(v) for k, v in a.arrays.items() if k not in ("numbers", "positions")}
    vel = arrays.get("velo")
    if vel is None and "momenta" in arrays:
        vel = a.get_velocities()
    forces = arrays.get("forces")
    if forces is None and a.calc is not None and "forces" in getattr(a.calc, "results", {}):
        forces = np.asarray(a.calc.results["forces"], dtype=np.float64)
    return _frame(a.cell.array, a.positions, vel, arrays.get("radius"), arrays.get("masses"), dict(a.info),
                  arrays, fmt, forces)


def _index(index):
    """":" or an int (a Python index; a string of one, as ASE takes it, is converted)."""
    if index == ":":
        return ":"
    if isinstance(index, str) and index.strip().lstrip("-").isdigit():
        return int(index)
    if isinstance(index, (int, np.integer)) and not isinstance(index, bool):
        return int(index)
    raise ValueError(f"frame index {index!r}: an integer or ':'")


def read_frames(path, index=":", fmt: str | None = None) -> list:
    """The :class:`Frame` s of particle file ``path``: all (``index`` ":") or one (a Python index, e.g. -1,
    the last); ``fmt`` None: :func:`detect_format`.  StructureFileError for a file that cannot be read
    (one line), IndexError for a frame it does not have (also StopIteration from ASE)."""
    index = _index(index)
    checked_file(path)
    try:
        fmt = fmt or detect_format(path)
    except OSError as e:
        raise StructureFileError(f"cannot open ({e.strerror})") from None
    if fmt == "gsd":
        return _gsd_frames(path, index)
    if fmt == "extxyz" and index in (":", 0, -1):
        check_counts(path, fmt, index if index != ":" else -1)
        fast = _read_extxyz_single_frame(path)
        if fast is not None:
            return [fast]
    atoms = read_atoms(path, index=index, fmt=fmt)
    out = [_from_atoms(a, fmt) for a in (atoms if isinstance(atoms, list) else [atoms])]
    if fmt == "lammps-dump-text":  # ASE converts velocities from LAMMPS "metal" units and invents masses
        vel = _lammps_velocities(path, index)
        for f, v in zip(out, vel):
            f.velocities, f.mass, f.step = v, None, int(f.info["timestep"]) if "timestep" in f.info else None
    return out


def _lammps_velocities(path, index) -> list:
    """The ``vx vy vz`` columns (as written, None where a frame has none) of the frames ``index`` of a LAMMPS
    text dump, in the order ASE gives the atoms (by ``id`` where the dump has ids)."""
    frames, cols, lines, in_atoms = [], None, [], False
    with _open_regular(path, "r", errors="replace") as fh:
        for line in fh:
            if line.startswith("ITEM:"):
                if in_atoms:
                    frames.append((cols, lines))
                in_atoms = line.startswith("ITEM: ATOMS")
                cols, lines = (line.split()[2:], []) if in_atoms else (cols, lines)
            elif in_atoms and line.strip():
                lines.append(line)
    if in_atoms:
        frames.append((cols, lines))
    out = []
    for cols, lines in (frames if index == ":" else [frames[index]]):
        if not {"vx", "vy", "vz"} <= set(cols):
            out.append(None)
            continue
        use = [cols.index(c) for c in ("vx", "vy", "vz")] + ([cols.index("id")] if "id" in cols else [])
        data = np.loadtxt(lines, usecols=use, dtype=np.float64, ndmin=2)
        v = data[:, :3]
        out.append(np.ascontiguousarray(v[np.argsort(data[:, 3], kind="stable")] if len(use) == 4 else v))
    return out


def read_frame(path, index=-1, fmt: str | None = None) -> Frame:
    """The one :class:`Frame` ``index`` (default the last) of ``path`` (see :func:`read_frames`)."""
    return read_frames(path, _index(index) if index != ":" else -1, fmt)[0]


def check_distinct(pos) -> None:
    """Refuse beads that sit exactly on another bead: not a packing, and a neighbour search cannot split a
    pile of them (10**6 beads at one point kept the k-d tree busy for minutes)."""
    if len(pos) < 2:
        return
    s = pos[np.lexsort(pos.T[::-1])]
    same = int((s[1:] == s[:-1]).all(axis=1).sum())
    if same:
        raise StructureFileError(f"{same} beads sit exactly on another bead (coincident positions: not a packing)")


