"""Stability certificates of the ideal crystals at the goal pressure (docs/validation.md, "Stability").

    python validation/stability_table.py      # prints a markdown table (seconds on one core)

Each crystal is built by beadpress.engine.lattice.build and scaled to the goal pressure sigma0 = 1 MPa
(beadpress.study.phases.reference: exact, ideal, cI16 with its relaxed x); then
beadpress.engine.stability.certify, with the cell strains and with the cell fixed."""

import numpy as np

from beadpress.engine import lattice as blat
from beadpress.engine.contact import Hertz
from beadpress.engine.stability import certify
from beadpress.study.phases import reference

M = Hertz()
GOAL = np.array([-1e6, -1e6, -1e6])
CASES = [("fcc", 4), ("hcp", 2), ("hcp", 4), ("ci16", 1), ("ci16", 2), ("ci16", 3), ("sc", 3), ("sc", 4)] + \
    [("bcc", n) for n in range(1, 13)]


def main():
    print("| crystal | beads | lowest λ/scale (with cell) | negative modes | softest mode: n (q = 2π n / L) | "
          "strain share | lowest λ/scale, fixed cell |")
    print("|---|---|---|---|---|---|---|")
    refs = {}
    for lat, n in CASES:
        if lat not in refs:
            refs[lat] = reference(lat, 1e6)
        ref = refs[lat]
        box, pos = blat.build(lat, n, M.radius, x=ref.ci16_x if ref.ci16_x is not None else 0.05)
        sc = np.array(ref.scale)
        c = certify(box * sc, pos * sc, M.radius, M.k, GOAL)
        f = certify(box * sc, pos * sc, M.radius, M.k, GOAL, cell=False) if len(pos) > 2 else None
        neg = f"{c.negative_modes}" + ("" if c.negative_modes_complete else "+")
        print(f"| {lat.upper()} {n}³ | {len(pos)} | {c.relative[0]:+.5f} | {neg} | {tuple(c.wave_vector)} | "
              f"{c.strain_fraction:.2f} | " + (f"{f.relative[0]:+.5f}" if f else "–") + " |", flush=True)


if __name__ == "__main__":
    main()
