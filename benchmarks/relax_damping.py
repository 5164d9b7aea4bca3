"""Steps the certificate's relaxation (``Simulation.relaxed``: damped steps at fixed cell to an unbalanced force
of RELAX_TARGET, within ``output.stability_relax_steps``) takes from stored end states, against its damping.

    python benchmarks/relax_damping.py run RUN_DIR [RUN_DIR ...] --damping 0.9,0.6,0.3 --json OUT.json
    python benchmarks/relax_damping.py docs OUT.json docs/performance.md NAME   # rewrite that doc's block

Step counts do not depend on the machine's load (the relaxation is deterministic), so no quiet machine is needed.
The block of ``docs`` is the text between ``<!-- relax_damping:NAME -->`` and ``<!-- /relax_damping:NAME -->``.
"""

import argparse
import json
import sys
from pathlib import Path


def measure(run_dirs, dampings) -> dict:
    import beadpress
    from beadpress.engine import simulate
    from beadpress.engine import start as bstart
    from beadpress.engine.config import Config
    from beadpress.engine.rundir import RunDir
    from beadpress.provenance import provenance

    rows = []
    for d in map(Path, run_dirs):
        rd = RunDir(d)
        s = rd.summary()
        cfg = rd.config()
        box, pos = bstart.read(rd.final_file, -1)
        row = dict(run=f"{d.parent.parent.name}/{d.name}", lattice=s.lattice, cells=s.cells, beads=s.beads,
                   phase=s.phase, commit=(s.provenance or {}).get("commit"), relax={})
        for damping in dampings:
            simulate.RELAX_DAMPING = damping
            sim = simulate.Simulation.from_arrays(cfg, box.copy(), pos.copy(), cfg.material,
                                                  cfg.loading.controller())
            _, _, info = sim.relaxed()
            row["relax"][f"{damping:g}"] = info
            print(row["run"], damping, info, flush=True)
        rows.append(row)
    return dict(rows=rows, target=simulate.RELAX_TARGET, budget=Config().output.stability_relax_steps,
                beadpress=beadpress.__version__, commit=provenance().get("commit"))


def render(path: Path) -> str:
    data = json.loads(path.read_text())
    damps = list(data["rows"][0]["relax"])
    lines = [f"*Rendered by `python benchmarks/relax_damping.py docs {path.as_posix()} ...` (relaxation of commit "
             f"{str(data['commit'])[:7]}; end states of the runs' own commits, named).*", "",
             "| end state | beads | structure (run's verdict) | run commit | "
             + " | ".join(f"damping {d}" for d in damps) + " |", "|---|---|---|---|" + "---|" * len(damps)]
    for r in data["rows"]:
        cells = []
        for d in damps:
            i = r["relax"][d]
            end = "" if i["ending"] == "converged" else f" ({i['ending']}, {i['unbalanced']:.1e})"
            cells.append(f"{i['steps']}{end}")
        n = r["cells"][0] if len(set(r["cells"])) == 1 else "x".join(map(str, r["cells"]))
        lines.append(f"| {r['lattice'].upper()} {n}³ | {r['beads']} | {r['phase']} | {str(r['commit'])[:7]} | "
                     + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Steps to an unbalanced force of {data['target']:g} (budget {data['budget']}; in brackets how a "
                 "relaxation that did not get there ended, and where).")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run")
    p.add_argument("runs", nargs="+")
    p.add_argument("--damping", default="0.9,0.6,0.3")
    p.add_argument("--json", type=Path, required=True)
    p = sub.add_parser("docs")
    p.add_argument("json", type=Path)
    p.add_argument("doc", type=Path)
    p.add_argument("name")
    a = ap.parse_args(argv)
    if a.cmd == "run":
        a.json.write_text(json.dumps(measure(a.runs, [float(x) for x in a.damping.split(",")]), indent=1) + "\n")
        print(render(a.json))
        return 0
    from beadpress.study.report import replace_block

    replace_block(a.doc, "relax_damping", a.name, render(a.json))
    return 0


if __name__ == "__main__":
    sys.exit(main())
