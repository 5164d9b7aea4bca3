"""Where beadpress's time goes in `identify` on the 54,000-bead file: each stage timed on its own (median of 5,
after a warm-up), in the order `identify` runs them.

    PYTHONPATH=src python validation/structure/stages.py [file]
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))

from beadpress.structure import _parallel, identify  # noqa: E402
from beadpress.structure import symmetry as S  # noqa: E402
from beadpress.structure._box import knn  # noqa: E402
from beadpress.structure._features import K_NN, bead_features, coherence, smooth  # noqa: E402
from beadpress.structure._order import structure_factor_peak  # noqa: E402
from beadpress.structure._references import tables  # noqa: E402
from beadpress.structure.classify import Classifier, _nearest  # noqa: E402
from beadpress.structure.io import read_structure  # noqa: E402
from beadpress.structure.verdict import ci16_structure_factor  # noqa: E402

BIG = os.path.join(ROOT, "validation", "yade_reference", "bcc_N30_ds0_speed1000.json.xyz")


def main(path=BIG, reps=5):
    box, pos = read_structure(path)
    identify(box, pos)  # warm-up (cached kernels loaded, thread pool started)
    cls = Classifier().compute(box, pos)
    dist, idx, vec = knn(box, pos, K_NN)
    d_loc, wts, raw, q4, q6 = bead_features(dist, vec)
    t = tables()
    stages = {
        "read (read_structure)": lambda: read_structure(path),
        "20 nearest neighbours (cell list)": lambda: knn(box, pos, K_NN),
        "per-bead descriptors (one compiled pass)": lambda: bead_features(dist, vec),
        "coherence c4, c6 + neighbour averages": lambda: (coherence(q4, idx, wts[0]), coherence(q6, idx, wts[0]),
                                                         smooth(raw, idx, wts)),
        "nearest reference of the smoothed descriptors (387 references)": lambda: _nearest(
            cls._smooth, t["smooth"], t["row_scale_smooth"]),
        "Bragg peak (long-range order)": lambda: structure_factor_peak(box, pos),
        "Classifier.compute (all of the above but reading, + references)": lambda: Classifier().compute(box, pos),
        "grains": lambda: cls.grains_for(cls.codes),
        "space group (fold + moyopy)": lambda: S.symmetry(box, pos, symprec=S.SYMPREC_REL * cls.nn_median),
        "cI16 reflections": lambda: ci16_structure_factor(box, pos),
        "identify (everything but reading)": lambda: identify(box, pos),
    }
    print(f"{len(pos)} beads, {_parallel.n_threads()} threads, load average {os.getloadavg()[0]:.2f}")
    for name, fn in stages.items():
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        print(f"| {name} | {1000 * np.median(ts):.0f} |")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main(*sys.argv[1:2])
