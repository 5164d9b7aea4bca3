"""``beadpress identify FILE [FILE ...] [--json] [--write OUT.extxyz]``.

Human output: one line per file, ``FILE: defect-free cI16 (100.0 % cI16, 1 grain, space group 220)``, or
``FILE: ordered crystal tP8 (P4_2/mnm, 136) (100.0 % other, 0 grains, space group 136, 8 beads per primitive
cell)``; with ``, Z = 11.00, phi = 0.7416`` (contacts per bead, packing fraction) where the file gives one
bead radius (extended XYZ ``radius`` column).
``--json``: one JSON object {FILE: verdict} (phase, fractions, grains, space_group, ci16_signal, ...).
``--write OUT.extxyz``: per-bead classes as columns (one input FILE only).
Exit status: 0 when every file was identified, 2 when any could not be read (a one-line message naming the
file goes to stderr; no output file is written).
"""

from __future__ import annotations

import argparse
import json
import sys

from .io import StructureFileError, read_structure_and_radius, write_classes


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="beadpress identify",
        description="Identify the crystal structure (sc, bcc, fcc, hcp, sh, cI16, cI8, other ordered crystals by "
        "space group and Pearson symbol, amorphous) of particle files "
        "(extended XYZ with Lattice, LAMMPS text dump, HOOMD GSD; last frame).",
    )
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument("--json", action="store_true", help="print verdicts as JSON")
    p.add_argument("--write", metavar="OUT.extxyz", help="write per-bead classes (one FILE only)")
    p.add_argument("--no-symmetry", action="store_true", help="skip the global space-group search")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse already printed its message
        return int(e.code) if isinstance(e.code, int) else 2
    if args.write and len(args.files) != 1:
        print("beadpress identify: --write needs exactly one FILE", file=sys.stderr)
        return 2
    status = 0
    results = {}
    for path in args.files:
        try:
            box, pos, radius = read_structure_and_radius(path)
            from .verdict import identify  # after the read: a file that cannot be read is answered at once

            v = identify(box, pos, symmetry=not args.no_symmetry, radius=radius)
        except StructureFileError as e:
            print(f"{path}: error: {e}", file=sys.stderr)
            status = 2
            continue
        except (ValueError, MemoryError) as e:
            print(f"{path}: error: cannot analyse ({e})", file=sys.stderr)
            status = 2
            continue
        results[path] = v
        if args.write:
            try:
                write_classes(args.write, box, pos, v.labels, v.codes, v.grain_ids, source=path)
            except OSError as e:
                print(f"{args.write}: error: cannot write ({e.strerror or e})", file=sys.stderr)
                status = 2
        if not args.json:
            print(f"{path}: {v.summary()}")
    if args.json:
        print(json.dumps({p: v.to_dict() for p, v in results.items()}, indent=2))
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
