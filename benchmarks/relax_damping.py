"""Steps the certificate's relaxation (``Simulation.relaxed``: damped steps at fixed cell to an unbalanced force
of RELAX_TARGET, within ``output.stability_relax_steps``) takes from stored end states, against its damping and
its time step.

    python benchmarks/relax_damping.py run RUN_DIR [RUN_DIR ...] --damping 0.9,0.6,0.3 --json OUT.json
    python benchmarks/relax_damping.py run RUN_DIR ... --damping 0.6 --dt run,1.2 --staged --json OUT.json
    python benchmarks/relax_damping.py docs OUT.json docs/performance.md NAME   # rewrite that doc's block

Step counts do not depend on the machine's load (the relaxation is deterministic), so no quiet machine is needed.
The block of ``docs`` is the text between ``<!-- relax_damping:NAME -->`` and ``<!-- /relax_damping:NAME -->``.
"""

import argparse
import json
import sys
from pathlib import Path


def measure(run_dirs, dampings, dts=(None,), staged=False) -> dict:
    """``dts``: the relaxation's time step, None (the default), "run" (the run's own step, the relaxation before
    ``_relaxation_step``) or a number (RELAX_OMEGA_DT); ``staged``: relax as ``Simulation.certify`` does, to
    RELAX_STAGE and then on to RELAX_TARGET (its ``stage`` is the first part), instead of to RELAX_TARGET at
    once."""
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
            for dt in dts:
                simulate.RELAX_DAMPING = damping
                step, omega = simulate._relaxation_step, simulate.RELAX_OMEGA_DT
                if dt == "run":
                    simulate._relaxation_step = lambda sim: sim.dt
                elif dt is not None:
                    simulate.RELAX_OMEGA_DT = float(dt)
                try:
                    sim = simulate.Simulation.from_arrays(cfg, box.copy(), pos.copy(), cfg.material,
                                                          cfg.loading.controller())
                    if staged:
                        b, p, first = sim.relaxed(target=simulate.RELAX_STAGE)
                        info = dict(first, stage=dict(first))
                        if first["ending"] == "converged" and first["unbalanced"] > simulate.RELAX_TARGET:
                            _, _, more = sim.relaxed(max_steps=cfg.output.stability_relax_steps - first["steps"],
                                                     start=(b, p))
                            info.update(more, steps=first["steps"] + more["steps"])
                    else:
                        _, _, info = sim.relaxed()
                finally:
                    simulate._relaxation_step, simulate.RELAX_OMEGA_DT = step, omega
                key = f"{damping:g}" if dt is None else f"{damping:g}, dt {dt}"
                row["relax"][key] = info
                print(row["run"], key, info, flush=True)
        rows.append(row)
    return dict(rows=rows, target=simulate.RELAX_TARGET, stage=simulate.RELAX_STAGE if staged else None,
                budget=Config().output.stability_relax_steps,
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
            first = f"{i['stage']['steps']} + " if "stage" in i and i["steps"] > i["stage"]["steps"] else ""
            cells.append(f"{first}{i['steps'] - i['stage']['steps'] if first else i['steps']}{end}")
        n = r["cells"][0] if len(set(r["cells"])) == 1 else "x".join(map(str, r["cells"]))
        lines.append(f"| {r['lattice'].upper()} {n}³ | {r['beads']} | {r['phase']} | {str(r['commit'])[:7]} | "
                     + " | ".join(cells) + " |")
    lines.append("")
    stage = (f"; a + b: a steps to {data['stage']:g} (the first stage), then b more from rest" if data.get("stage")
             else "")
    lines.append(f"Steps to an unbalanced force of {data['target']:g} (budget {data['budget']}{stage}; in brackets "
                 "how a relaxation that did not get there ended, and where; dt run: the run's own time step, dt x: "
                 "RELAX_OMEGA_DT = x).")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run")
    p.add_argument("runs", nargs="+")
    p.add_argument("--damping", default="0.9,0.6,0.3")
    p.add_argument("--dt", default=None, help="comma list of 'run' or RELAX_OMEGA_DT values (default: the default)")
    p.add_argument("--staged", action="store_true", help="relax in Simulation.certify's two stages")
    p.add_argument("--json", type=Path, required=True)
    p = sub.add_parser("docs")
    p.add_argument("json", type=Path)
    p.add_argument("doc", type=Path)
    p.add_argument("name")
    a = ap.parse_args(argv)
    if a.cmd == "run":
        dts = [None] if a.dt is None else [x if x == "run" else float(x) for x in a.dt.split(",")]
        data = measure(a.runs, [float(x) for x in a.damping.split(",")], dts, a.staged)
        a.json.write_text(json.dumps(data, indent=1) + "\n")
        print(render(a.json))
        return 0
    from beadpress.study.report import replace_block

    replace_block(a.doc, "relax_damping", a.name, render(a.json))
    return 0


if __name__ == "__main__":
    sys.exit(main())
