"""OVITO reference labels (validation only; OVITO is not a beadpress dependency).

``ptm(box, pos)`` runs OVITO's PolyhedralTemplateMatchingModifier (default RMSD cutoff 0.1, SC, FCC, HCP,
BCC, ICO enabled) on a periodic cell (box: (3, 3) rows = cell vectors, or (3,) lengths) and returns per-bead
labels "sc", "bcc", "fcc", "hcp", "ico" or "other".  ``acna(box, pos)`` does the same with adaptive CNA.
"""

from __future__ import annotations

import numpy as np

PTM_NAMES = {0: "other", 1: "fcc", 2: "hcp", 3: "bcc", 4: "ico", 5: "sc"}


def _data(box, pos):
    from ovito.data import DataCollection, Particles, SimulationCell

    m = np.asarray(box, float)
    if m.shape == (3,):
        m = np.diag(m)
    dc = DataCollection()
    cell = np.zeros((3, 4))
    cell[:, :3] = m.T  # OVITO: columns = cell vectors
    dc.objects.append(SimulationCell(matrix=cell, pbc=(True, True, True)))
    p = Particles()
    p.create_property("Position", data=np.asarray(pos, float))
    dc.objects.append(p)
    return dc


def ptm(box, pos, rmsd_cutoff: float = 0.1):
    from ovito.modifiers import PolyhedralTemplateMatchingModifier as P
    from ovito.pipeline import Pipeline, StaticSource

    mod = P(rmsd_cutoff=rmsd_cutoff)
    mod.structures[P.Type.SC].enabled = True
    pipe = Pipeline(source=StaticSource(data=_data(box, pos)))
    pipe.modifiers.append(mod)
    out = pipe.compute()
    st = np.asarray(out.particles["Structure Type"])
    return np.array([PTM_NAMES.get(int(s), "other") for s in st])


def acna(box, pos):
    from ovito.modifiers import CommonNeighborAnalysisModifier as C
    from ovito.pipeline import Pipeline, StaticSource

    names = {0: "other", 1: "fcc", 2: "hcp", 3: "bcc", 4: "ico"}
    pipe = Pipeline(source=StaticSource(data=_data(box, pos)))
    pipe.modifiers.append(C(mode=C.Mode.AdaptiveCutoff))
    st = np.asarray(pipe.compute().particles["Structure Type"])
    return np.array([names.get(int(s), "other") for s in st])
