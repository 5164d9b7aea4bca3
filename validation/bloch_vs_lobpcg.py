"""The certificate of real as-stopped states near their ideal lattice: Bloch's (engine/bloch.py) against the
iterative solver's (LOBPCG), on the same relaxed state, with their costs.

    python validation/bloch_vs_lobpcg.py RUN_DIR [RUN_DIR ...] [--json OUT.json]
    python validation/bloch_vs_lobpcg.py --table OUT.json [--docs DOC NAME]   # the stored rows as a Markdown table

RUN_DIR: a trunk run of a seed-free sweep (its ``branch.npz`` holds the first stop, the state the run
certifies there).  For each: the state relaxed as ``Simulation.certify`` relaxes it (one thread), then
``stability.certify`` with ``lattice=True`` (Bloch where the bound decides) and ``lattice=False`` (LOBPCG), as
the run would call it (the run's eigenvalue count and resolvable floor).  Printed per state: method, verdict,
negative modes (complete or a lower bound), lowest eigenvalue, CPU seconds; and whether the Bloch modes' span
holds the LOBPCG ones (smallest singular value of the overlap; 1 = contained).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def compare(run_dir: Path) -> dict:
    import numba
    from threadpoolctl import threadpool_limits

    from beadpress.engine import checkpoint as bck
    from beadpress.engine import rundir, stability
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import RUN_EIGENVALUES, Simulation

    ck = bck.load(run_dir / rundir.BRANCH)
    cfg = Config.from_dict(ck.config).with_overrides(["engine.threads=1"])
    sim = Simulation.from_config(cfg)
    sim.restore(ck)
    numba.set_num_threads(1)
    m = sim.material
    t = time.process_time()
    box, pos, info = sim.relaxed(target=1e-5, max_steps=cfg.output.stability_relax_steps)
    relax_s = time.process_time() - t
    floor = stability.resolvable_floor(info["unbalanced"])
    out = {"run": run_dir.name, "beads": len(pos), "relaxation": info, "relaxation_cpu_s": relax_s}
    certs = {}
    for name, lattice in (("bloch", True), ("lobpcg", False)):
        t = time.process_time()
        with threadpool_limits(1, "blas"):  # as Simulation.certify: one BLAS thread
            c = stability.certify(box, pos, m.radius, m.k, sim.goal, law=m.law, eigenvalues=RUN_EIGENVALUES,
                                  floor=floor, lattice=lattice)
        certs[name] = c
        out[name] = {"cpu_s": time.process_time() - t, "method": c.method, "stable": c.stable,
                     "negative_modes": c.negative_modes, "complete": c.negative_modes_complete,
                     "lowest_relative": c.relative[0]}
    b, g = certs["bloch"], certs["lobpcg"]
    if b.bloch is not None and g.modes is not None and len(g.modes):
        K = len(pos)
        ell = box * np.sqrt(K / 12.0)
        # the LOBPCG modes projected on the Bloch span: Q (orthonormal columns) from the Bloch modes
        Q = np.stack([np.concatenate([x.ravel(), s * ell]) for x, s in (b.combine(e) for e in np.eye(b.mode_count))],
                     1) if b.mode_count * (3 * K + 3) * 8 < 2e9 else None
        if Q is not None:
            V = np.hstack([g.modes.reshape(len(g.modes), -1), g.modes_strain * ell]).T
            out["lobpcg_in_bloch_span"] = float(np.linalg.svd(Q.T @ V, compute_uv=False).min())
    return out


def table(rows_file: Path) -> str:
    """The stored rows of ``--json`` as the Markdown table of docs/performance.md."""
    import beadpress

    rows = json.loads(Path(rows_file).read_text())
    out = [f"*Rendered by `python validation/bloch_vs_lobpcg.py --table {Path(rows_file).as_posix()}` (certificates of "
           f"beadpress {beadpress.__version__} at the commit that wrote the file; stops of the full study's trunks).*",
           "", "| stop | beads | Bloch CPU s | LOBPCG CPU s | negative modes: Bloch / LOBPCG | lowest (x scale) | "
           "LOBPCG's modes in the Bloch span |", "|---|---:|---:|---:|---|---|---:|"]
    for d in rows:
        b, g = d["bloch"], d["lobpcg"]
        name = d["run"].split("_seed")[0].replace("lattice=", "").replace("_cells=", " ").upper() + "³"
        span = f"{d['lobpcg_in_bloch_span']:.9f}" if "lobpcg_in_bloch_span" in d else "–"
        out.append(f"| {name} | {d['beads']} | {b['cpu_s']:.1f} | {g['cpu_s']:.1f} | {b['negative_modes']}"
                   f"{'' if b['complete'] else '+'} / {g['negative_modes']}{'' if g['complete'] else '+'} | "
                   f"{b['lowest_relative']:.7g} / {g['lowest_relative']:.7g} | {span} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--table", type=Path, help="print the stored rows of this file as a table")
    ap.add_argument("--docs", nargs=2, metavar=("DOC", "NAME"))
    a = ap.parse_args(argv)
    if a.table:
        text = table(a.table)
        if a.docs:
            from beadpress.study.report import replace_block

            replace_block(Path(a.docs[0]), "bloch_vs_lobpcg", a.docs[1], text)
        else:
            print(text)
        return 0
    if not a.runs:
        print("bloch_vs_lobpcg: no RUN_DIR given (a trunk run of a seed-free sweep), and no --table FILE",
              file=sys.stderr)
        return 2
    from beadpress.engine import rundir

    for r in a.runs:
        if not (r / rundir.BRANCH).is_file():
            print(f"bloch_vs_lobpcg: RUN_DIR {str(r)!r}: no {rundir.BRANCH} there (a trunk run of a seed-free "
                  "sweep holds one)", file=sys.stderr)
            return 2
    rows = []
    for r in a.runs:
        d = compare(r)
        rows.append(d)
        print(f"{d['run']}: {d['beads']} beads, relaxation {d['relaxation']['steps']} steps "
              f"({d['relaxation']['ending']}, {d['relaxation_cpu_s']:.1f} s)")
        for k in ("bloch", "lobpcg"):
            x = d[k]
            print(f"  {k:6s} {x['cpu_s']:7.1f} CPU-s  stable={x['stable']}  negative {x['negative_modes']}"
                  f"{'' if x['complete'] else '+'}  lowest {x['lowest_relative']:.6g} x scale  | {x['method'][:90]}")
        if "lobpcg_in_bloch_span" in d:
            print(f"  LOBPCG's modes in the Bloch span: smallest singular value {d['lobpcg_in_bloch_span']:.9f}")
        sys.stdout.flush()
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
