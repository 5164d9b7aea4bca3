"""Pictures of a packing: ``beadpress render FILE -o OUT.png [--colour class|speed] [--view y]``.

A side projection of the periodic cell (viewed along ``--view``, default y: x to the right, z up), every bead
a disc of 50 % of its radius so that the inner layers show through, drawn back to front.  Colouring:

* ``class`` (default) -- the per-bead structure class of :class:`beadpress.structure.Classifier`
  (sc, bcc, fcc, hcp, sh, cI16, other), with a legend giving each class's fraction;
* ``speed`` -- the velocity magnitude |v| [m/s] (the ``velo`` column of a run's extended XYZ), with a
  colour bar.

FILE: an extended XYZ (a run's final.extxyz, or a frame of trajectory.extxyz: the last one), LAMMPS text dump
or HOOMD GSD file, as read by ``beadpress identify``.  The bead radius comes from the file's ``radius``
column, else ``--radius``, else half the smallest bead distance.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from beadpress.errors import BeadpressError

CLASS_COLOURS = {"sc": "#1f77b4", "bcc": "#d62728", "fcc": "#2ca02c", "hcp": "#9467bd", "sh": "#8c564b",
                 "ci16": "#ff7f0e", "other": "#b0b0b0"}
CLASS_NAMES = {"sc": "SC", "bcc": "BCC", "fcc": "FCC", "hcp": "HCP", "sh": "SH", "ci16": "cI16", "other": "other"}
_AXES = {"x": (1, 2, 0), "y": (0, 2, 1), "z": (0, 1, 2)}  # view axis -> (horizontal, vertical, depth)
_AXNAME = "xyz"


class RenderError(BeadpressError, ValueError):
    """Unusable input for a render (one-line message)."""


def read_frames(path, index=":"):
    """[(box (3, 3), positions (K, 3), velocities (K, 3) or None, radius or None, info dict)] of a file."""
    p = Path(path)
    if not p.exists():
        raise RenderError(f"{str(path)!r}: no such file")
    if p.is_dir():
        raise RenderError(f"{str(path)!r} is a directory (give a file, e.g. {str(p / 'final.extxyz')!r})")
    if p.suffix in (".extxyz", ".xyz"):
        import ase.io

        try:
            frames = ase.io.read(str(p), index=index, format="extxyz")
        except Exception as e:
            msg = " ".join(str(e).split())[:120] or type(e).__name__
            raise RenderError(f"{str(path)!r}: cannot read as extended XYZ ({msg})") from None
        if not isinstance(frames, list):
            frames = [frames]
        out = []
        for a in frames:
            cell = np.asarray(a.cell.array, dtype=float)
            if len(a) == 0 or a.cell.rank < 3:
                raise RenderError(f"{str(path)!r}: a frame has no beads or no periodic cell (Lattice=...)")
            v = np.asarray(a.arrays["velo"], dtype=float) if "velo" in a.arrays else None
            if v is None and a.has("momenta"):
                v = a.get_velocities()
            r = float(a.arrays["radius"][0]) if "radius" in a.arrays else None
            out.append((cell, np.asarray(a.positions, dtype=float), v, r, dict(a.info)))
        if not out:
            raise RenderError(f"{str(path)!r}: no frames")
        return out
    from beadpress.structure.io import StructureFileError, read_structure

    try:
        box, pos = read_structure(str(p))
    except StructureFileError as e:
        raise RenderError(f"{str(path)!r}: {e}") from None
    return [(np.asarray(box, dtype=float), pos, None, None, {})]


def _guess_radius(box, pos) -> float:
    from scipy.spatial import cKDTree

    m = np.asarray(box, dtype=float)
    if m.shape == (3,):
        m = np.diag(m)
    diag = np.diag(m)
    if np.allclose(m, np.diag(diag)):
        t = cKDTree(np.mod(pos, diag), boxsize=diag)
        d, _ = t.query(np.mod(pos, diag), k=2)
        return 0.5 * float(d[:, 1].min())
    t = cKDTree(pos)
    d, _ = t.query(pos, k=2)
    return 0.5 * float(d[:, 1].min())


def classify(box, pos):
    from beadpress.structure import Classifier

    c = Classifier().compute(box, pos)
    return np.asarray(c.labels), c.fractions


def draw(ax, box, pos, radius, *, colour="class", velocities=None, labels=None, fractions=None, view="y",
         vmax=None, legend=True, colorbar_to=None):
    """Draw one frame on ``ax``.  Returns the mappable (speed) or None."""
    from matplotlib.collections import EllipseCollection
    from matplotlib.lines import Line2D

    m = np.asarray(box, dtype=float)
    if m.shape == (3,):
        m = np.diag(m)
    h, v, d = _AXES[view]
    frac = np.mod(pos @ np.linalg.inv(m), 1.0)
    xyz = frac @ m
    order = np.argsort(-xyz[:, d])  # viewer on the -depth side: far beads first
    xy = xyz[order][:, [h, v]]
    size = np.full(len(xy), radius)  # 50 % of R: discs of diameter R
    mappable = None
    if colour == "class":
        if labels is None:
            labels, fractions = classify(box, pos)
        cols = np.array([CLASS_COLOURS.get(str(lab), "#000000") for lab in labels])[order]
        ec = EllipseCollection(size, size, np.zeros(len(xy)), units="xy", offsets=xy, offset_transform=ax.transData,
                               facecolors=cols, edgecolors="k", linewidths=0.3)
        ax.add_collection(ec)
        if legend:
            present = [c for c in CLASS_COLOURS if (fractions or {}).get(c, 0) > 0] or \
                sorted(set(map(str, labels)))
            handles = [Line2D([], [], ls="", marker="o", mfc=CLASS_COLOURS[c], mec="k", ms=8,
                              label=f"{CLASS_NAMES.get(c, c)} {100 * fractions.get(c, 0):.1f} %" if fractions
                              else CLASS_NAMES.get(c, c)) for c in present]
            ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="structure class",
                      borderaxespad=0)
    elif colour == "speed":
        if velocities is None:
            raise RenderError("the file has no velocities (velo column); use --colour class")
        sp = np.linalg.norm(velocities, axis=1)[order]
        import matplotlib as mpl

        norm = mpl.colors.Normalize(0.0, vmax if vmax else max(float(sp.max()), 1e-300))
        ec = EllipseCollection(size, size, np.zeros(len(xy)), units="xy", offsets=xy, offset_transform=ax.transData,
                               array=sp, cmap="inferno", norm=norm, edgecolors="k", linewidths=0.3)
        ax.add_collection(ec)
        mappable = ec
        if legend:
            ax.figure.colorbar(ec, ax=colorbar_to or ax, label="speed |v| [m/s]", shrink=0.8)
    else:
        raise RenderError(f"--colour {colour!r}: must be class or speed")
    # cell outline (the projected parallelogram of the two in-plane edges)
    a, b = m[h][[h, v]], m[v][[h, v]]
    poly = np.array([[0, 0], a, a + b, b, [0, 0]])
    ax.plot(poly[:, 0], poly[:, 1], "-", color="0.4", lw=0.8)
    pad = radius
    ax.set_xlim(min(poly[:, 0].min(), xy[:, 0].min()) - pad, max(poly[:, 0].max(), xy[:, 0].max()) + pad)
    ax.set_ylim(min(poly[:, 1].min(), xy[:, 1].min()) - pad, max(poly[:, 1].max(), xy[:, 1].max()) + pad)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{_AXNAME[h]} [m]")
    ax.set_ylabel(f"{_AXNAME[v]} [m]")
    ax.grid(False)
    return mappable


def render(path, *, colour="class", view="y", radius=None, title=None):
    """Figure of the last frame of ``path``."""
    from beadpress.study.figures import _plt

    plt = _plt()
    box, pos, vel, r, info = read_frames(path, index="-1")[-1]
    radius = radius or r or _guess_radius(box, pos)
    fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
    draw(ax, box, pos, radius, colour=colour, velocities=vel, view=view)
    t = title if title is not None else f"{Path(path).name}: {len(pos)} beads, view along {view}"
    if "step" in info:
        t += f", step {info['step']}"
    ax.set_title(t, fontsize=10)
    return fig


def main(argv=None) -> int:
    from beadpress.cli import OneLineParser, parse
    from beadpress.study.figures import FigureError, save

    argv = list(sys.argv[1:] if argv is None else argv)
    p = OneLineParser(prog="beadpress render", description="Side projection of a packing, beads at 50 % radius, "
                                                           "coloured by structure class or speed.")
    p.add_argument("file", help="extxyz (final.extxyz, trajectory.extxyz: last frame), LAMMPS dump or GSD file")
    p.add_argument("-o", "--out", action="append", help="output .png or .pdf (repeatable; default FILE stem + .png)")
    p.add_argument("--colour", "--color", dest="colour", default="class", choices=["class", "speed"])
    p.add_argument("--view", default="y", choices=["x", "y", "z"], help="projection axis (default y)")
    p.add_argument("--radius", type=float, help="bead radius [m] if the file has none")
    args, rc = parse(p, argv)
    if args is None:
        return rc
    outs = args.out or [str(Path(args.file).with_suffix(".png").name)]
    try:
        for o in outs:
            if Path(o).suffix.lower() not in (".png", ".pdf"):
                raise RenderError(f"-o {o!r}: the file must end in .png or .pdf")
        if args.radius is not None and not args.radius > 0:
            raise RenderError(f"--radius {args.radius!r}: must be > 0")
        fig = render(args.file, colour=args.colour, view=args.view, radius=args.radius)
        for o in outs:
            save(fig, o)
            print(f"wrote {o}", file=sys.stderr)
    except (RenderError, FigureError) as e:
        print(f"beadpress render: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
