"""Pictures of a packing: ``beadpress render RUN|FILE -o OUT.png [--colour class|speed|grain] [--view y] [--slab 2]``.

The initial and the final state side by side (as the study's Fig. 1): a side projection of the periodic cell
(viewed along ``--view``, default y: x to the right, z up), every bead a disc of 50 % of its radius, drawn
back to front, with their periodic images on every side where they cross the cell's edge.  Only the beads of a
thin slab across the view are drawn (``--slab W``: |depth - L/2| < W R / 2,
default W = 2, one bead diameter: about two lattice planes of BCC, which do not overlap in projection;
``--slab 0`` draws every bead), with a depth cue: the farther a bead, the paler it is (a legend below the
panel says so).  Colouring:

* ``class`` (default) -- the per-bead structure class of :class:`beadpress.structure.Classifier`
  (sc, bcc, fcc, hcp, sh, cI16, other), with a legend giving each class's fraction (of all beads, not only
  the slab's);
* ``speed`` -- the *non-affine* speed |v - (e' x + c)| [m/s]: the files' velocities (``velo``) hold the
  cell's homogeneous deformation, v = e' x on every axis (the strain rate e' is +-0.1/s while the controller
  works, so |v| alone is a corner-to-corner gradient); e' and c are fitted per axis by least squares of
  v_a against x_a over all beads of the frame (:func:`affine_fit`), which is the strain rate of the run
  (``timeseries.csv``) where the beads follow the cell, and any uniform drift c.  A converged state renders
  without a gradient across the cell.

RUN: a run directory (initial state: the step-0 frame of ``trajectory.extxyz``, else rebuilt from its
``config.toml``; final state: ``final.extxyz``, else the last trajectory frame).  FILE: an extended XYZ
(``final.extxyz`` -- its run directory gives the initial state --, or a trajectory: first and last frame), a
LAMMPS text dump or HOOMD GSD file as read by ``beadpress identify`` (one state).  ``--final-only`` draws one
panel.  The bead radius comes from the file's ``radius`` column, else ``--radius``, else half the smallest
bead distance.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from beadpress.errors import BeadpressError
from beadpress.study.plotting import CLASS_COLOURS, CLASS_NAMES, class_colour

_AXES = {"x": (1, 2, 0), "y": (0, 2, 1), "z": (0, 1, 2)}  # view axis -> (horizontal, vertical, depth)
_AXNAME = "xyz"


class RenderError(BeadpressError, ValueError):
    """Unusable input for a render (one-line message)."""


def read_frames(path, index=":"):
    """[(box (3, 3), positions (K, 3), velocities (K, 3) or None, radius or None, info dict)] of a file, read
    by :func:`beadpress.frames.read_frames` (an extended XYZ: frames ``index``; a LAMMPS dump or GSD: the last)."""
    from beadpress import frames as bfr

    p = Path(path)
    if not p.exists():
        raise RenderError(f"{str(path)!r}: no such file")
    if p.is_dir():
        from beadpress.engine.rundir import FINAL

        raise RenderError(f"{str(path)!r} is a directory (give a file, e.g. {str(p / FINAL)!r})")
    ext = p.suffix in (".extxyz", ".xyz")
    try:
        frames = bfr.read_frames(p, index if ext else -1, "extxyz" if ext else None)
        if not ext:
            bfr.check_distinct(frames[0].positions)
    except bfr.StructureFileError as e:
        raise RenderError(f"{str(path)!r}: {e}") from None
    except Exception as e:
        msg = " ".join(str(e).split())[:120] or type(e).__name__
        raise RenderError(f"{str(path)!r}: cannot read as {'extended XYZ' if ext else 'a particle file'} ({msg})") \
            from None
    out = []
    for f in frames:
        cell, pos, v = f.box, f.positions, f.velocities
        if len(pos) == 0 or int(np.any(cell != 0, axis=1).sum()) < 3:
            raise RenderError(f"{str(path)!r}: a frame has no beads or no periodic cell (Lattice=...)")
        if not (np.isfinite(pos).all() and np.isfinite(cell).all()) or (v is not None and not np.isfinite(v).all()):
            raise RenderError(f"{str(path)!r}: a frame has NaN or inf positions, velocities or cell")
        out.append((cell, pos, v, f.radius, f.info))
    if not out:
        raise RenderError(f"{str(path)!r}: no frames")
    return out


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


def affine_fit(positions, velocities):
    """(rate, offset): per axis a, the least-squares fit v_a = rate_a x_a + offset_a over all beads; rate is
    the cell's strain rate [1/s] where the beads follow the cell, offset a uniform drift [m/s]."""
    x = np.asarray(positions, dtype=float)
    v = np.asarray(velocities, dtype=float)
    rate, off = np.zeros(3), np.zeros(3)
    for a in range(3):
        xa = x[:, a] - x[:, a].mean()
        den = float(xa @ xa)
        rate[a] = float(xa @ (v[:, a] - v[:, a].mean())) / den if den > 0 else 0.0
        off[a] = v[:, a].mean() - rate[a] * x[:, a].mean()
    return rate, off


def nonaffine_velocity(positions, velocities, rate=None, offset=None, info=None):
    """v - (rate x + offset), the velocity relative to the cell's homogeneous deformation (fitted by
    :func:`affine_fit` unless ``rate`` is given; ``offset`` 0 when ``rate`` is given without it).

    A beadpress frame (its ``info`` has ``strain_rate``) already stores the non-affine velocity: it is
    returned as it is; the fit is for files from other codes that store absolute velocities."""
    x = np.asarray(positions, dtype=float)
    v = np.asarray(velocities, dtype=float)
    if info is not None and "strain_rate" in info:
        return v
    if rate is None:
        rate, offset = affine_fit(x, v)
    off = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
    return v - (x * np.asarray(rate, dtype=float) + off)


def _depth_cue(rgba, depth01, strength=0.55):
    """Blend colours towards white by depth (0 nearest, 1 farthest)."""
    rgba = np.array(rgba, dtype=float)
    k = (strength * np.clip(depth01, 0, 1))[:, None]
    rgba[:, :3] = rgba[:, :3] * (1 - k) + k
    return rgba


def slab_mask(box, pos, radius, view="y", slab=2.0):
    """Beads whose depth (along ``view``) is within slab * radius / 2 of the cell's middle; all if slab <= 0."""
    m = np.asarray(box, dtype=float)
    if m.shape == (3,):
        m = np.diag(m)
    d = _AXES[view][2]
    frac = np.mod(np.asarray(pos, dtype=float) @ np.linalg.inv(m), 1.0)
    if not slab or slab <= 0:
        return np.ones(len(frac), bool)
    depth = (frac @ m)[:, d]
    mid = 0.5 * float(np.linalg.norm(m[d]))
    return np.abs(depth - mid) < 0.5 * slab * radius


def periodic_images(order, xy, dep, a, b, reach):
    """The discs to draw with their periodic images on every side: a disc of radius ``reach`` at ``xy`` (n, 2)
    that crosses an edge of the projected cell (in-plane edge vectors ``a``, ``b`` (2,)) is drawn again one
    cell over (left/right, up/down, diagonally), so no row at a cell edge is cut or missing.  Returns
    (order, xy, dep) extended by the images (``order`` indexes the same beads as before, with repeats), still
    back to front."""
    basis = np.array([a, b], dtype=float).T  # columns a, b
    f = np.linalg.solve(basis, np.asarray(xy, dtype=float).T).T  # in-plane fractional coordinates
    mf = reach / np.array([np.linalg.norm(a), np.linalg.norm(b)])
    src, off = [np.arange(len(xy))], [np.zeros((len(xy), 2))]
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            if i == 0 and j == 0:
                continue
            g = f + (i, j)
            hit = np.flatnonzero(((g > -mf) & (g < 1 + mf)).all(axis=1))
            src.append(hit)
            off.append(np.tile(i * np.asarray(a, float) + j * np.asarray(b, float), (len(hit), 1)))
    src = np.concatenate(src)
    xy2 = np.asarray(xy, dtype=float)[src] + np.concatenate(off)
    dep2 = np.asarray(dep, dtype=float)[src]
    back = np.argsort(-dep2, kind="stable")  # far beads first, images among them
    return np.asarray(order)[src][back], xy2[back], dep2[back]


def depth_legend(fig, view, half=None, strength=0.55):
    """A legend explaining the depth cue, once per figure: a bead at the front of the slab and one at its back
    (paler by ``strength``), ``half`` the slab's half-width [m] if any, below the panels; only in a figure
    with a constrained layout (a hand-laid figure, as the movie's, places its own).  ``ax.get_legend()``
    stays the colour legend."""
    from matplotlib.lines import Line2D

    if getattr(fig, "_depth_legend", None) is not None:
        return fig._depth_legend
    grey = np.array([[0.35, 0.35, 0.35, 1.0]])
    far = _depth_cue(grey, np.array([1.0]), strength)[0]
    span = f", slab ±{half:.3g} m" if half else ""
    handles = [Line2D([], [], ls="", marker="o", mfc=grey[0], mec="k", ms=8, label=f"nearest along {view}"),
               Line2D([], [], ls="", marker="o", mfc=far, mec="k", ms=8, label=f"farthest{span}")]
    if type(fig.get_layout_engine()).__name__ != "ConstrainedLayoutEngine":
        return None
    fig._depth_legend = fig.legend(handles=handles, loc="outside lower center",
                                   ncols=2, title="depth cue: the farther a bead, the paler", fontsize=8,
                                   title_fontsize=8, frameon=False)
    return fig._depth_legend


def draw(ax, box, pos, radius, *, colour="class", velocities=None, labels=None, fractions=None, view="y",
         vmax=None, legend=True, colorbar_to=None, slab=2.0, depth_cue=True, info=None):
    """Draw one frame on ``ax`` (the beads of a slab of ``slab`` radii across the view, all if 0; paler with
    depth).  Returns the mappable (speed) or None."""
    import matplotlib as mpl
    from matplotlib.collections import EllipseCollection
    from matplotlib.lines import Line2D

    m = np.asarray(box, dtype=float)
    if m.shape == (3,):
        m = np.diag(m)
    h, v, d = _AXES[view]
    pos = np.asarray(pos, dtype=float)
    if colour == "class" and labels is None:
        labels, fractions = classify(box, pos)
    speed = None
    if colour == "speed":
        if velocities is None:
            raise RenderError("the file has no velocities (velo column); use --colour class")
        speed = np.linalg.norm(nonaffine_velocity(pos, velocities, info=info), axis=1)
    keep = slab_mask(m, pos, radius, view, slab)
    if not keep.any():  # a slab thinner than the gaps between planes: the nearest plane to the middle
        frac = np.mod(pos @ np.linalg.inv(m), 1.0)
        dep = (frac @ m)[:, d]
        keep = np.abs(dep - dep[np.argmin(np.abs(dep - 0.5 * np.linalg.norm(m[d])))]) < 0.25 * radius
    frac = np.mod(pos[keep] @ np.linalg.inv(m), 1.0)
    xyz = frac @ m
    order = np.argsort(-xyz[:, d])  # viewer on the -depth side: far beads first
    xy = xyz[order][:, [h, v]]
    dep = xyz[order][:, d]
    order, xy, dep = periodic_images(order, xy, dep, m[h][[h, v]], m[v][[h, v]], 0.5 * radius)
    span = float(dep.max() - dep.min())
    depth01 = (dep - dep.min()) / span if (depth_cue and span > 0.25 * radius) else np.zeros(len(dep))
    size = np.full(len(xy), radius)  # 50 % of R: discs of diameter R
    mappable = None
    if colour == "class":
        cols = [class_colour(lab) for lab in np.asarray(labels)[keep][order]]
        rgba = _depth_cue(mpl.colors.to_rgba_array(cols), depth01)
        ec = EllipseCollection(size, size, np.zeros(len(xy)), units="xy", offsets=xy, offset_transform=ax.transData,
                               facecolors=rgba, edgecolors="k", linewidths=0.3)
        ax.add_collection(ec)
        if legend:
            present = [c for c in CLASS_COLOURS if (fractions or {}).get(c, 0) > 0] or \
                sorted(set(map(str, labels)))
            handles = [Line2D([], [], ls="", marker="o", mfc=CLASS_COLOURS[c], mec="k", ms=8,
                              label=f"{CLASS_NAMES.get(c, c)} {100 * fractions.get(c, 0):.1f} %" if fractions
                              else CLASS_NAMES.get(c, c)) for c in present]
            ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="structure class",
                      borderaxespad=0)
        ec.labels = np.asarray(labels)[keep][order]
    elif colour == "speed":
        sp = speed[keep][order]
        top = float(speed.max())
        norm = mpl.colors.Normalize(0.0, vmax if vmax else (top if top > 0 else 1.0))
        ec = EllipseCollection(size, size, np.zeros(len(xy)), units="xy", offsets=xy, offset_transform=ax.transData,
                               array=sp, cmap="viridis", norm=norm, edgecolors="k", linewidths=0.3)
        ax.add_collection(ec)
        if depth_cue and depth01.any():  # pale with depth on top of the colour map
            ec.set_facecolors(_depth_cue(ec.cmap(norm(sp)), depth01))
            ec.set_array(None)
            mappable = mpl.cm.ScalarMappable(norm=norm, cmap="viridis")
        else:
            mappable = ec
        if legend:
            ax.figure.colorbar(mappable, ax=colorbar_to or ax, shrink=0.8, label="non-affine speed |v − ε̇x| [m/s]"
                               + ("" if top > 0 or vmax else " (all beads at rest)"))
        ec.speed = sp  # the values drawn (for tests and callers)
    elif colour == "grain":
        from .grainmap import draw_grains

        ec = draw_grains(ax, box, pos, keep, order, xy, size, depth01, legend=legend, depth_cue=_depth_cue)
    else:
        raise RenderError(f"--colour {colour!r}: must be class, speed or grain")
    ec.beads = np.flatnonzero(keep)[order]  # the bead each disc draws (periodic images repeat it)
    if depth_cue and depth01.any():
        depth_legend(ax.figure, view, 0.5 * slab * radius if slab and slab > 0 else None)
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


def _initial_from_config(rundir: Path):
    """The step-0 frame of a run directory, rebuilt from its config.toml (the engine's own construction)."""
    import tempfile

    from beadpress.engine.config import Config, ConfigError
    from beadpress.engine.rundir import CONFIG
    from beadpress.engine.simulate import Simulation

    try:
        cfg = Config.from_toml(rundir / CONFIG)
    except ConfigError as e:
        raise RenderError(f"{str(rundir)!r}: cannot rebuild the initial state ({e})") from None
    text = Simulation.from_config(cfg).frame()
    with tempfile.NamedTemporaryFile("w", suffix=".extxyz", delete=False) as fh:
        fh.write(text)
    try:
        return read_frames(fh.name, index="0")[0]
    finally:
        Path(fh.name).unlink(missing_ok=True)


def states(path):
    """(initial frame or None, final frame) of a run directory or a file (see the module docstring)."""
    from beadpress.engine.rundir import CONFIG, FINAL, TRAJECTORY

    p = Path(path)
    if p.is_dir():
        final_f, traj = p / FINAL, p / TRAJECTORY
        if not final_f.exists() and not traj.exists():
            raise RenderError(f"{str(path)!r} has no final.extxyz or trajectory.extxyz (not a finished run?)")
        final = read_frames(final_f if final_f.exists() else traj, index="-1")[-1]
        rundir = p
    else:
        frames = read_frames(p, index=":") if p.suffix in (".extxyz", ".xyz") else read_frames(p)
        final = frames[-1]
        if len(frames) > 1:
            return frames[0], final
        rundir = p.parent if (p.parent / CONFIG).exists() else None
        if rundir is None:
            return None, final
        traj = rundir / TRAJECTORY
    if traj.exists():
        first = read_frames(traj, index="0")[0]
        if int(first[4].get("step", -1)) == 0:
            return first, final
    if (rundir / CONFIG).exists():
        return _initial_from_config(rundir), final
    return None, final


def render(path, *, colour="class", view="y", radius=None, title=None, slab=2.0, initial=True):
    """Figure of the initial (left, where known and ``initial``) and final state of ``path``."""
    from beadpress.engine.rundir import FINAL
    from beadpress.study.plotting import pyplot

    plt = pyplot()
    first, last = states(path) if initial else (None, read_frames(path if not Path(path).is_dir() else
                                                                  Path(path) / FINAL, index="-1")[-1])
    panels = [("initial", first), ("final", last)] if first is not None else [("final", last)]
    radius = radius or last[3] or _guess_radius(last[0], last[1])
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels) + 1.5, 5.6), constrained_layout=True,
                             squeeze=False)
    for ax, (what, (box, pos, vel, _, info)) in zip(axes[0], panels):
        draw(ax, box, pos, radius, colour=colour, velocities=vel, view=view, slab=slab, info=info)
        t = f"{what}: step {info['step']}" if "step" in info else what
        ax.set_title(t, fontsize=10)
    name = Path(path).resolve().name if Path(path).is_dir() else Path(path).name
    sl = f"slab |{view} − L{view}/2| < {0.5 * slab:g} R" if slab and slab > 0 else "all beads, paler with depth"
    fig.suptitle(title if title is not None else
                 f"{name}: {len(last[1])} beads, view along {view}, beads at 50 % radius, {sl}", fontsize=10)
    return fig


def main(argv=None) -> int:
    from beadpress.study.plotting import FigureError, save
    from beadpress.subcommand import OneLineParser, parse

    argv = list(sys.argv[1:] if argv is None else argv)
    p = OneLineParser(prog="beadpress render", description="Initial and final state side by side, beads at 50 % "
                                                           "radius in a thin slab, coloured by structure class, "
                                                           "non-affine speed or grain.")
    p.add_argument("file", help="run directory, or extxyz (final.extxyz, trajectory.extxyz: first and last frame), "
                                "LAMMPS dump or GSD file")
    p.add_argument("-o", "--out", action="append", help="output .png or .pdf (repeatable; default FILE stem + .png)")
    p.add_argument("--colour", "--color", dest="colour", default="class", choices=["class", "speed", "grain"])
    p.add_argument("--view", default="y", choices=["x", "y", "z"], help="projection axis (default y)")
    p.add_argument("--radius", type=float, help="bead radius [m] if the file has none")
    p.add_argument("--slab", type=float, default=2.0, help="draw the beads within W/2 bead radii of the cell's "
                                                           "middle plane across the view (default 2; 0: all)")
    p.add_argument("--final-only", action="store_true", help="only the final state")
    args, rc = parse(p, argv)
    if args is None:
        return rc
    outs = args.out or [str(Path(args.file).with_suffix(".png").name) if not Path(args.file).is_dir()
                        else f"{Path(args.file).resolve().name}.png"]
    try:
        for o in outs:
            if Path(o).suffix.lower() not in (".png", ".pdf"):
                raise RenderError(f"-o {o!r}: the file must end in .png or .pdf")
        if args.radius is not None and not args.radius > 0:
            raise RenderError(f"--radius {args.radius!r}: must be > 0")
        if args.slab < 0:
            raise RenderError(f"--slab {args.slab!r}: must be >= 0")
        fig = render(args.file, colour=args.colour, view=args.view, radius=args.radius, slab=args.slab,
                     initial=not args.final_only)
        for o in outs:
            save(fig, o)
            print(f"wrote {o}", file=sys.stderr)
    except (RenderError, FigureError) as e:
        print(f"beadpress render: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
