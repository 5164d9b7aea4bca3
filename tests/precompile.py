"""Compile the suite's numba kernels once, into numba's on-disk cache, before the pytest-xdist workers start.

Every kernel is ``cache=True``, but on a cold cache each worker (and each ``beadpress`` subprocess a test
starts before the cache is written) compiles the same kernels itself: on two cores the suite paid the
compilation (~1.5 min) twice.  ``conftest.py`` runs ``python tests/precompile.py structure`` and
``... engine`` side by side from the xdist controller (the two sets compile different kernels, so each is
compiled once, on both cores; the one signature both reach, the parallel force pass called from Python, the
structure set makes in its first seconds and the engine set ~a minute later loads from the cache); the
workers then load them from the cache.  It only calls the package's own entry
points on small cells, so it compiles the signatures real runs use (and nothing is asserted here: a
kernel that compiles differently in a test is compiled there, as before).

    python tests/precompile.py structure engine   # either set or both, in this process
"""

import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
SETS = ("structure", "engine")


def structure() -> None:
    """Identification (Classifier, grains, templates, symmetry) of beadpress's own cI16 and hcp end frames
    and of a dense random packing (amorphous: the grains' and PTM's paths on disorder), the descriptors' numpy
    reference and the close-packed fits' wide seed search; first, the engine kernels that take no simulation
    and that the engine set reaches only late (the frame writer's formatter, the bead re-sort, the parallel
    force pass called from Python): ~25 s that balance the two sets (alone ~105 s and ~77 s before, ~82 s each
    side by side now)."""
    sys.path.insert(0, os.path.join(HERE, "structure"))
    import numpy as np
    from structure_helpers import random_dense_packing

    from beadpress.engine import io, neighbours
    from beadpress.engine._kernels import engine as _k

    rows = np.random.default_rng(0).random((4, 3))
    io._rows("X ", rows)
    neighbours.spatial_sort(rows, 0.25)
    # the parallel force pass called from Python (as the sample's primed pass is), on any typed pair list
    pairs = np.array([0], np.uint32), np.array([1], np.uint32), np.zeros((1, 3), np.int8)
    _k.force_sums(rows, np.ones(3), pairs, 0.3, 1.0, 1.0, threads=2, parallel=True)

    from beadpress.structure import _features, _templates, identify
    from beadpress.structure.io import read_structure

    for name in ("bcc4_sigma1e6_final.extxyz", "sc4_sigma1e7_final.extxyz"):
        identify(*read_structure(os.path.join(HERE, "structure", "data", name)))
    box, pos = random_dense_packing(500, seed=7)
    identify(box, pos)
    # kernels the suite reaches by other paths: the numpy reference of the descriptors (Steinhardt q_l and
    # w_l, the centro-symmetry term) and the close-packed fits' wide seed search (any neighbour vectors do)
    dist, _, vec, d_loc, wts = _features.neighbour_data(box, pos)
    _features.features_from(dist, vec, d_loc, wts)
    vec = np.random.default_rng(0).normal(size=(4, _templates.N_CANDIDATES, 3))
    rows = np.arange(4)
    _templates.close_packed_refit(vec, rows, None, _templates.close_packed_fit(vec, rows, screens=True))


def engine() -> None:
    """A small run through the CLI's path (written, no identification: that is the other set), the stability
    certificate on the sparse path, the forces-only pass alone, the law's functions called
    from Python, the parallel pair-list build and the parallel twin of every serial step kernel (same
    signatures; a real parallel run needs >= PARALLEL_MIN_BEADS beads).  The frame formatter, the bead re-sort
    and the Python-called parallel force pass are the structure set's (it makes them first)."""
    from beadpress.engine import simulate
    from beadpress.engine._kernels import engine as _k
    from beadpress.engine._kernels import neighbors as _nb
    from beadpress.engine.config import Config
    from beadpress.engine.contact import HERTZ

    with tempfile.TemporaryDirectory() as out:
        simulate.run(Config().with_overrides(["packing.cells=2", "output.identify=false"]), out=out)
    sim = simulate.Simulation.from_config(Config().with_overrides(['packing.lattice="fcc"', "packing.cells=4"]))
    sim.certify()
    _nb.build_pairs(sim.state.scaled % 1.0, sim.state.lengths, sim.rlist, parallel=True)
    serial, parallel = _k.variants(HERTZ, False), _k.variants(HERTZ, True)
    for name, kern in serial.items():
        for sig in kern.signatures:
            parallel[name].compile(sig)
    # after the twins: the suite runs these serial only
    sim.lean_force_pass()()  # the benchmark's pass alone
    for f in (sim.material.force, sim.material.stiffness, sim.material.energy, sim.material.overlap):
        f(1e-6)  # the law called from Python (the material's methods)
    sim.material.law.pair(1e-6, sim.material.k)


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        if arg not in SETS:
            sys.exit(f"precompile: unknown set {arg!r} (allowed: {', '.join(SETS)})")
        globals()[arg]()
