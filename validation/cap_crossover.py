"""The cap window where the as-stopped verdict of BCC N^3 depends on N (docs/reproduction.md).

    python validation/cap_crossover.py 0.41,0.42,0.425,0.43,0.435,0.44 3,4,5,6,7,8,9,10

Under examples/protocols/yade.toml (YADE's splitting residues, deterministic), for each strain-rate cap and
cell: where the controller's test first passed -- "BCC" (the ideal, unstable lattice, phi < 0.72), "cI16"
(phi > 0.734), the phi of another collapse product, or "None" (no pass within 60 000 steps) -- and its step.
"""

import sys

from beadpress.engine.config import Config
from beadpress.engine.simulate import run


def main(argv):
    rates = [float(x) for x in argv[0].split(",")]
    cells = [int(x) for x in argv[1].split(",")]
    for rate in rates:
        out = []
        for n in cells:
            cfg = Config.from_toml("examples/protocols/yade.toml").with_overrides(
                [f"packing.cells={n}", f"loading.max_strain_rate={rate}", "output.stability=false",
                 "loading.max_steps=60000"])
            a = run(cfg, write=False).summary["as_stopped"]
            what = "None" if a is None else ("BCC" if a["phi"] < 0.72 else "cI16" if a["phi"] > 0.734
                                             else f"{a['phi']:.4f}")
            out.append(f"{n}:{what}@{a and a['step']}")
        print(rate, " ".join(out), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
