"""Where one step of a collapsed BCC 30^3 packing goes, on one thread (as the study's sweeps run every run).

    python benchmarks/collapsed_step.py [--state FILE.pkl] [--steps 1500] [--save FILE.pkl]

The state is the default BCC 30^3 run (``packing.perturbation=1e-6``, ``loading.sigma0=1e6``) at step 33 000,
long after its collapse (~5.6 listed pairs a bead, four fifths of them in constant-offset runs); without
``--state`` it is made first (33 000 steps, a few minutes) and, with ``--save``, kept for the next call.
Prints, in CPU time of the timing thread (``time.thread_time``, the best of 15 x 5 calls): the forces-only
pass over all pairs, over the runs alone and over the rest alone, the full pass (energy, virial and
stiffness sums, every ``global_update`` steps), then ``Simulation.advance`` over ``--steps`` steps (process
CPU time per step, of which the kernel's steps and the pair-list rebuilds, wall).  Compare numbers of one
invocation only: this host's speed moves by a third between minutes.
"""

from __future__ import annotations

import argparse
import pickle
import time

import numpy as np
from roofline import _best  # this folder's script (python benchmarks/collapsed_step.py)

from beadpress.engine._kernels import engine as _k
from beadpress.engine.config import Config
from beadpress.engine.contact import HERTZ
from beadpress.engine.simulate import Simulation

OVERRIDES = ["packing.perturbation=1e-6", "loading.sigma0=1e6", "packing.cells=30", "engine.threads=1"]
STEP = 33_000


def _best_ms(f, reps: int = 15, inner: int = 5) -> float:
    """Best CPU time of ``inner`` calls of f() over ``reps`` repetitions, per call, ms (roofline's timer)."""
    return _best(lambda: [f() for _ in range(inner)], reps) / inner * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--state", help="a pickled (state, pairs, rebuilds, spread) of the run at step 33 000")
    ap.add_argument("--save", help="where to keep the state made when --state is not given")
    ap.add_argument("--steps", type=int, default=1500)
    args = ap.parse_args(argv)
    sim = Simulation.from_config(Config().with_overrides(OVERRIDES))
    if args.state:
        with open(args.state, "rb") as f:
            sim.state, sim.pairs, _, sim._spread = pickle.load(f)
    else:
        while sim.state.step < STEP:
            sim.advance(min(5000, STEP - sim.state.step))
        if args.save:
            with open(args.save, "wb") as f:
                pickle.dump((sim.state, sim.pairs, sim.rebuilds, sim._spread), f)
    sy, pr, _, wk = sim._kernel_args()
    fp = _k.variants(HERTZ, False)["force_pass"]
    _k.to_rows(sy.s, wk.s)
    no_i = np.zeros(0, np.uint32)
    no_s = np.zeros((0, 3), np.int8)

    def passes(i, j, shift, runs, full):
        return lambda: fp(wk.s, sy.L, i, j, shift, runs, sy.radius, sy.k, sy.kso, wk.fbuf, wk.acc, full,
                          pr.minimum_image, sy.max_overlap, False)

    n_run, n_rest = int(pr.runs[:, 2].sum()), len(pr.i)
    rows = [("forces-only pass, all pairs", _best_ms(passes(pr.i, pr.j, pr.shift, pr.runs, False)), n_run + n_rest),
            ("forces-only pass, runs only", _best_ms(passes(no_i, no_i, no_s, pr.runs, False)), n_run),
            ("forces-only pass, rest only", _best_ms(passes(pr.i, pr.j, pr.shift, _k.NO_RUNS, False)), n_rest),
            ("full pass, all pairs", _best_ms(passes(pr.i, pr.j, pr.shift, pr.runs, True)), n_run + n_rest)]
    wk.fbuf[:] = 0.0  # the passes above piled forces into the step's buffers
    print(f"BCC 30^3 at step {sim.state.step}: {sim.beads} beads, {n_run} pairs in {len(pr.runs)} runs "
          f"(mean {n_run / max(1, len(pr.runs)):.1f}), {n_rest} rest pairs; one thread")
    for name, ms, n in rows:
        print(f"  {name:30s} {ms:7.3f} ms  {ms * 1e6 / n:5.2f} ns a pair")
    t_s, t_r, r0, s0 = sim.timers["steps"], sim.timers["rebuild"], sim.rebuilds, sim.state.step
    c0 = time.process_time()
    sim.advance(args.steps)
    n = sim.state.step - s0
    cpu = (time.process_time() - c0) / n * 1e3
    print(f"  advance, {n} steps: {cpu:.3f} ms CPU a step ({sim.beads / cpu * 1e3:.3g} bead-steps per core-s); "
          f"kernel steps {(sim.timers['steps'] - t_s) / n * 1e3:.3f} ms, rebuilds "
          f"{(sim.timers['rebuild'] - t_r) / n * 1e3:.3f} ms ({sim.rebuilds - r0} rebuilds), wall")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
