"""Staged against direct loading (docs/reproduction.md, "Staged loading").

    python validation/staged.py OUT.jsonl [--protocol examples/protocols/yade-roundoff.toml] N:DSIGMA:SEED ...

Direct: the lattice compressed at once to the goal (-sigma0 (1 - dsigma), -sigma0, -sigma0).  Staged: first
hydrostatic (dsigma = 0) to convergence, then, from that final state (``run(..., start=...)``, strains
measured from the first stage's cell), the deviatoric goal.  One JSON line per case and path."""

import json
import sys
import time

from beadpress.engine.config import Config
from beadpress.engine.simulate import run


def main(argv):
    out = argv[0]
    proto = "examples/protocols/yade-roundoff.toml"
    if argv[1:2] == ["--protocol"]:
        proto, argv = argv[2], argv[:1] + argv[3:]
    base = Config.from_toml(proto)
    for case in argv[1:]:
        n, ds, seed = case.split(":")
        sets = [f"packing.cells={n}", f"packing.seed={seed}", "engine.threads=1"]
        rows = []
        t = time.time()
        direct = run(base.with_overrides(sets + [f"loading.dsigma={ds}"]), write=False)
        rows.append(("direct", direct.summary, time.time() - t))
        t = time.time()
        first = run(base.with_overrides(sets + ["loading.dsigma=0"]), write=False)
        st = first.state
        second = run(base.with_overrides(sets + [f"loading.dsigma={ds}"]), write=False,
                     start=(st.lengths.copy(), st.positions))
        rows.append(("staged", second.summary, time.time() - t))
        for path, s, wall in rows:
            row = dict(cells=int(n), dsigma=float(ds), seed=int(seed), path=path, protocol=proto,
                       first_phase=first.summary.get("phase") if path == "staged" else None,
                       phase=s.get("phase"), phi=s["phi"], status=s["status"].split(" (")[0], steps=s["steps"],
                       strain=[float(x) for x in s["strain"]], stress=[float(x) for x in s["stress"]],
                       enthalpy_per_bead=s["enthalpy_per_bead"], wall_s=round(wall, 1))
            with open(out, "a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
