"""The figures' common ground: the matplotlib set-up, :func:`save`, and the one colour table of the project.

Every figure, render and movie of the study draws through here (:func:`pyplot`: the Agg backend unless a
file backend is chosen, one style) and writes through :func:`save` (PNG at 200 dpi or PDF by the suffix,
atomically; :class:`FigureError` for an unusable name).

Colours: a structure has the same colour wherever it appears (cI16 orange, FCC green, HCP purple, BCC red,
SC blue, SH brown, cI8 cyan) and an outcome label has the same colour in every figure and every run,
whatever else the figure shows:

* :data:`CLASS_COLOURS` -- the per-bead classes of :class:`beadpress.structure.Classifier` (and the
  lattices of :data:`LATTICE_COLOURS`, the same colours); :func:`class_colour` for any class name;
* :func:`outcome_colour` -- an outcome label (a verdict such as "defective cI16", "mixed fcc + hcp",
  "ordered crystal tI54 (I-4, 82)", with " / unstable" or " (not converged)" appended): the colour of
  the first structure it names, lighter for "defective", darker for "mixed", paler still when not
  converged; a label that names no structure gets a colour of :data:`EXTRA` chosen by a hash of the label
  (CRC-32), never by its place in a figure.

Colours are matplotlib's tab10 where a class has one (the colours most readers already know).  This module
imports no other module of the study, so figures, renders and movies can all use it without importing
one another.
"""

from __future__ import annotations

import re
import zlib
from pathlib import Path

from beadpress.errors import BeadpressError


class FigureError(BeadpressError, ValueError):
    """Unusable input for a figure (one-line message)."""


def pyplot():
    """matplotlib.pyplot, on the Agg backend unless a file backend (agg, pdf, svg) is set, with the study's style."""
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 10, "axes.grid": True, "grid.alpha": 0.3, "legend.fontsize": 8})
    return plt


def save(fig, out) -> Path:
    """Write ``fig`` to ``out`` (.png at 200 dpi or .pdf, atomically); returns the path."""
    out = Path(out)
    if out.suffix.lower() not in (".png", ".pdf"):
        raise FigureError(f"-o {str(out)!r}: the file must end in .png or .pdf")
    out.parent.mkdir(parents=True, exist_ok=True)
    from beadpress import files

    try:
        with files.atomic_path(out, keep_suffix=True) as tmp:
            fig.savefig(tmp, dpi=200, bbox_inches="tight")
    except files.OutputError:
        raise
    except Exception as e:  # e.g. zlib's "inconsistent stream state" after the PDF backend hit a full disk
        cause = files.write_failure(e)
        if cause is None:
            raise
        raise files.output_error(out, cause) from None
    return out


#: per-bead structure class -> colour (hex)
CLASS_COLOURS = {"sc": "#1f77b4", "bcc": "#d62728", "fcc": "#2ca02c", "hcp": "#9467bd", "sh": "#8c564b",
                 "ci16": "#ff7f0e", "ci8": "#17becf", "other": "#b0b0b0"}
#: per-bead structure class -> its name in legends
CLASS_NAMES = {"sc": "SC", "bcc": "BCC", "fcc": "FCC", "hcp": "HCP", "sh": "SH", "ci16": "cI16", "ci8": "cI8",
               "other": "other"}
#: initial lattice -> colour: the colour of the structure of the same name
LATTICE_COLOURS = {k: CLASS_COLOURS[k] for k in ("sc", "bcc", "fcc", "hcp", "sh", "ci16")}
#: outcome words that are no structure, with their colours
OTHER_OUTCOMES = {"amorphous": "#7f7f7f", "other crystal": "#000000", "not identified": "#d9d9d9"}
#: colours for outcome labels that name no structure (picked by a hash of the label)
EXTRA = ["#bcbd22", "#e377c2", "#8dd3c7", "#fb8072", "#80b1d3", "#fdb462", "#b3de69", "#bc80bd", "#ccebc5",
         "#ffed6f", "#6a3d9a", "#b15928", "#01665e", "#8c510a", "#762a83", "#1b7837"]
#: colours for classes a classifier reports beyond CLASS_COLOURS (picked by a hash of the name)
_BASE = {**{k: v for k, v in CLASS_COLOURS.items() if k != "other"}, **OTHER_OUTCOMES}


def _rgb(colour) -> tuple:
    import matplotlib.colors as mc

    return tuple(float(x) for x in mc.to_rgb(colour))


def _hashed(text: str, table=EXTRA) -> str:
    return table[zlib.crc32(text.encode("utf-8")) % len(table)]


def class_colour(name: str) -> str:
    """The colour of a per-bead class (any other name: a colour of :data:`EXTRA` by its hash)."""
    return CLASS_COLOURS.get(str(name)) or _hashed(str(name))


def outcome_colour(label: str) -> tuple:
    """(r, g, b) of an outcome label (see the module docstring); the same label, the same colour, always."""
    low = str(label).lower()
    hits = sorted((m.start(), key) for key in _BASE for m in [re.search(rf"\b{re.escape(key)}\b", low)] if m)
    if not hits:
        return _rgb(_hashed(low.split(" (not converged)")[0]))
    rgb = _rgb(_BASE[hits[0][1]])
    if "defective" in low:
        rgb = tuple(c + 0.45 * (1.0 - c) for c in rgb)
    elif "mixed" in low:
        rgb = tuple(0.6 * c for c in rgb)
    if "not converged" in low or "unstable" in low:
        rgb = tuple(c + 0.25 * (1.0 - c) for c in rgb)
    return rgb


def outcome_colours(labels) -> dict:
    """{label: (r, g, b)} by :func:`outcome_colour` (figures draw a hatch where two share a colour)."""
    return {lab: outcome_colour(lab) for lab in labels}
