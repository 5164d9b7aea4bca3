"""The cell controller's limit cycle: continue a run's final state step by step and print what the
controller sees.

    python validation/controller_cycle.py RUN_DIR [STEPS]

Starts from ``RUN_DIR/final.extxyz`` with ``RUN_DIR/config.toml`` (fresh controller memory) and advances one
step at a time, printing, on every step where the controller reads the exact stress (every
``loading.global_update`` steps), that stress, the strain rates it then sets and the cell.  A run that
never converged at a fast cap (e.g. BCC 12³ at 1/s after its collapse) shows a cycle: the rates sit at the
cap, alternating in sign every few reads, and the exact stress jumps between values farther apart than the
stop band (twice ``loading.rel_stress_tol`` times the goal), so the test can pass only where one of them
happens to fall inside the band.
"""

from __future__ import annotations

import sys

import numpy as np

from beadpress.engine import start as bstart
from beadpress.engine._kernels import layout
from beadpress.engine.config import Config
from beadpress.engine.simulate import Simulation


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    run = argv[0]
    steps = int(argv[1]) if len(argv) > 1 else 2000
    cfg = Config.from_toml(f"{run}/config.toml")
    sim = Simulation.from_config(cfg, start=bstart.read(f"{run}/final.extxyz"))
    every = sim.controller.global_update
    goal = sim.goal
    tol = sim.controller.rel_stress_tol
    print(f"dt {sim.dt:.4g} s, cap {sim.controller.max_strain_rate:g}/s, goal {goal.tolist()} Pa, stop band "
          f"+-{tol * abs(goal[1]):.0f} Pa, exact stress every {every} steps")
    print("step  stress read (Pa)  rates set (1/s)  cell (m)")
    for _ in range(steps):
        if sim.state.step % every == 0:  # a step on which the controller reads the exact stress
            row = sim.sample()
            step = sim.state.step
            sim.advance(1)
            rates = np.round(layout.memory(sim.state.controller).rate, 3).tolist()
            print(step, [round(row[c]) for c in ("sxx", "syy", "szz")], rates, np.round(sim.state.lengths, 7).tolist())
        else:
            sim.advance(1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
