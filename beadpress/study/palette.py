"""The one palette of the project: a colour per structure class, per lattice and per outcome label.

Every figure, render and movie takes its colours from here, so a structure has the same colour wherever it
appears (cI16 orange, FCC green, HCP purple, BCC red, SC blue, SH brown, cI8 cyan) and an outcome label
has the same colour in every figure and every run, whatever else the figure shows:

* :data:`CLASS_COLOURS` -- the per-bead classes of :class:`beadpress.structure.Classifier` (and the
  lattices of :data:`LATTICE_COLOURS`, the same colours);
* :func:`outcome_colour` -- an outcome label (a verdict such as "defective cI16", "mixed fcc + hcp",
  "ordered crystal tI54 (I-4, 82)", with " / unstable" or " (not converged)" appended): the colour of
  the first structure it names, lighter for "defective", darker for "mixed", paler still when not
  converged; a label that names no structure gets a colour of :data:`EXTRA` chosen by a hash of the label
  (CRC-32), never by its place in a figure.

Colours are matplotlib's tab10 where a class has one (the colours most readers already know).
"""

from __future__ import annotations

import re
import zlib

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
