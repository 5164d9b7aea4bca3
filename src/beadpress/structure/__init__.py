"""Structure identification for crystals of beads: SC, BCC, FCC, HCP, SH, cI16, cI8 or "other" per bead; for the
cell a verdict that also names unknown ordered crystals by space group and Pearson symbol.

Takes a periodic box and bead positions (it never imports the simulation engine)::

    from beadpress.structure import Classifier, identify
    cls = Classifier().compute(box, positions)
    cls.labels, cls.fractions, cls.grains
    v = identify(box, positions)        # Verdict: v.phase == "defect-free cI16", v.fractions, v.grains, ...

See ``docs/structure.md`` for how each class is decided.
"""

#: the public names and their modules, imported on first use: ``beadpress identify`` reads (and checks) its
#: files before it loads the classifier (numba kernels, scipy: ~1 s), so bad input is answered at once
_LAZY = {"BAIN_SWITCH": "._references", "CI16_X_MIN": "._references", "CLASSES": "._references",
         "CRYSTAL_CLASSES": "._references", "Classifier": ".classify", "EXPECTED_GROUPS": ".symmetry",
         "space_group": ".symmetry", "Verdict": ".verdict", "ci16_structure_factor": ".verdict",
         "identify": ".verdict", "phase_summary": ".verdict"}

__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module 'beadpress.structure' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
