"""Grain map colours for ``beadpress render FILE --colour grain`` (the paper's Fig. 3 view).

Every bead is coloured by its grain (:func:`beadpress.structure.identify`: orientation-connected regions of one
class, ``Verdict.grain_ids``), beads in no grain light grey; the legend names the largest grains by class and
size.
"""

from __future__ import annotations

import numpy as np

#: beads in no grain
NO_GRAIN = "#d0d0d0"
#: the legend lists at most this many grains (largest first)
LEGEND_MAX = 12


def grain_colours(box, pos):
    """(rgba (K, 4), grain ids (K,), grain table): a colour per bead from its grain (tab20, cycled)."""
    import matplotlib as mpl

    from beadpress.structure import identify

    v = identify(box, pos, symmetry=False)
    ids = np.asarray(v.grain_ids)
    cmap = mpl.colormaps["tab20"]
    rgba = np.array(mpl.colors.to_rgba_array([NO_GRAIN] * len(ids)))
    has = ids >= 0
    # tab20's strong colours first (0, 2, ..., 18), then its pale ones, so neighbouring ids differ in hue
    k = (2 * ids[has]) % 20 + (ids[has] // 10) % 2
    rgba[has] = cmap((k + 0.5) / 20.0)
    return rgba, ids, v.grain_table


def draw_grains(ax, box, pos, keep, order, xy, size, depth01, *, legend=True, depth_cue=None):
    """Draw the beads ``keep`` (in drawing ``order``, at ``xy``) coloured by grain on ``ax``; returns the
    collection (with ``.grain_ids``, the ids drawn)."""
    import matplotlib as mpl
    from matplotlib.collections import EllipseCollection
    from matplotlib.lines import Line2D

    rgba, ids, table = grain_colours(box, pos)
    cols = rgba[keep][order]
    if depth_cue is not None:
        cols = depth_cue(cols, depth01)
    ec = EllipseCollection(size, size, np.zeros(len(xy)), units="xy", offsets=xy, offset_transform=ax.transData,
                           facecolors=cols, edgecolors="k", linewidths=0.3)
    ax.add_collection(ec)
    if legend:
        from beadpress.structure.verdict import DISPLAY

        handles = [Line2D([], [], ls="", marker="o", mfc=mpl.colors.to_hex(rgba[ids == g.id][0]), mec="k", ms=8,
                          label=f"{g.id}: {DISPLAY[g.cls]}, {g.size} beads") for g in table[:LEGEND_MAX]]
        if (ids < 0).any():
            handles.append(Line2D([], [], ls="", marker="o", mfc=NO_GRAIN, mec="k", ms=8,
                                  label=f"no grain {100 * np.mean(ids < 0):.1f} %"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  title=f"{len(table)} grain" + ("" if len(table) == 1 else "s"), borderaxespad=0)
    ec.grain_ids = ids[keep][order]
    return ec
