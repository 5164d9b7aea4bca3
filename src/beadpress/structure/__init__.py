"""Structure identification for crystals of beads: SC, BCC, FCC, HCP, SH, cI16, cI8 or "other" per bead; for the
cell a verdict that also names unknown ordered crystals by space group and Pearson symbol.

Takes a periodic box and bead positions (it never imports the simulation engine)::

    from beadpress.structure import Classifier, identify
    cls = Classifier().compute(box, positions)
    cls.labels, cls.fractions, cls.grains
    v = identify(box, positions)        # Verdict: v.phase == "defect-free cI16", v.fractions, v.grains, ...

See ``docs/structure.md`` for how each class is decided.
"""

from ._references import BAIN_SWITCH, CI16_X_MIN, CLASSES, CRYSTAL_CLASSES
from .classify import Classifier
from .symmetry import EXPECTED_GROUPS, space_group
from .verdict import Verdict, ci16_structure_factor, identify, phase_summary

__all__ = [
    "BAIN_SWITCH",
    "CI16_X_MIN",
    "CLASSES",
    "CRYSTAL_CLASSES",
    "EXPECTED_GROUPS",
    "Classifier",
    "Verdict",
    "ci16_structure_factor",
    "identify",
    "phase_summary",
    "space_group",
]
