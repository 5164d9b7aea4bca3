"""Outcome-by-outcome comparison of beadpress with YADE 2023.02a (docs/validation.md).

    python validation/yade_outcomes.py run OUT.jsonl [--protocol examples/protocols/yade.toml] [--seeds 0,1,2]
                                       [--set KEY=VALUE ...] CASE ...   # CASE = lattice:N[:dsigma], e.g. bcc:12
    python validation/yade_outcomes.py table OUT.jsonl [--yade DIR] [--docs DOC NAME]   # markdown table vs YADE

``run`` appends one JSON line per (case, seed) (beadpress API, write=False, one thread; ``--set``: more
config settings on top of the protocol, e.g. ``packing.perturbation=1e-14`` for round-off-sized variants of
a deterministic protocol, stored in the row as ``overrides``; each row names the commit it ran at); ``table`` names
YADE's final frames (``<lattice>_N<N>_ds<d>.json.xyz``) with the same structure verdict
(:func:`beadpress.structure.phase_summary`) and prints, per case, YADE's outcome, beadpress's outcomes per
seed, whether the most frequent one equals YADE's (verdict equal and phi within 1e-3 relative) and the
largest strain difference (axes sorted: a collapse picks its axes at random) of its closest seed.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
YADE_DIRS = [HERE / "yade_reference"]  # more with --yade DIR (e.g. a scratch directory of fresh YADE runs)


def _rel(path) -> str | None:
    """The protocol file as stored in a row: relative to the repository root when inside it (no machine paths)."""
    if not path:
        return None
    p = Path(path).resolve()
    try:
        return str(p.relative_to(HERE.parent))
    except ValueError:
        return p.name


def _case(text):
    parts = text.split(":")
    return parts[0], int(parts[1]), float(parts[2]) if len(parts) > 2 else 0.0


def run_cases(out, protocol, seeds, cases, overrides=()) -> None:
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import run
    from beadpress.provenance import provenance

    commit = provenance()["commit"]

    base = Config.from_toml(protocol) if protocol else Config()
    for text in cases:
        lat, n, ds = _case(text)
        for seed in seeds:
            cfg = base.with_overrides([f'packing.lattice="{lat}"', f"packing.cells={n}", f"packing.seed={seed}",
                                       f"loading.dsigma={ds}", "engine.threads=1", *overrides])
            t = time.time()
            s = run(cfg, write=False).summary
            st = s.get("stability", {})
            row = dict(lattice=lat, cells=n, dsigma=ds, seed=seed, protocol=_rel(protocol),
                       **({"overrides": list(overrides)} if overrides else {}), steps=s["steps"],
                       status=s["status"].split(" (")[0], kicks=s.get("kicks"), phase=s.get("phase"),
                       phi=s["phi"], strain=[float(x) for x in s["strain"]], coordination=s["coordination"],
                       stable=st.get("stable"), lowest_relative=(st.get("relative") or [None])[0],
                       wall_s=round(time.time() - t, 1), commit=commit)
            with open(out, "a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)


def yade_outcome(lat, n, ds, dirs):
    import numpy as np

    from beadpress.structure import phase_summary

    for d in dirs:
        js = Path(d) / f"{lat}_N{n}_ds{ds:g}.json"
        xyz = Path(str(js) + ".xyz")
        if js.exists() and xyz.exists():
            import ase.io

            y = json.loads(js.read_text())
            a = ase.io.read(str(xyz))
            phase, _ = phase_summary(np.diag(a.cell[:]), a.get_positions())
            return dict(phase=phase, phi=y["phi"], strain=y["strain"], steps=y["steps"], source=str(js))
    return None


def _label(phase, phi):
    return f"{phase} (φ {phi:.5f})"


def table(out, dirs) -> str:
    rows = [json.loads(line) for line in Path(out).read_text().splitlines() if line.strip()]
    by = collections.defaultdict(list)
    for r in rows:
        by[(r["lattice"], r["cells"], r["dsigma"], tuple(r.get("overrides", ())))].append(r)
    lines = ["| case | YADE: verdict (φ), mean strain | beadpress per seed: verdict (φ) [status] "
             "| most frequent = YADE? | strain Δ |", "|---|---|---|---|---|"]
    agree = total = 0
    for (lat, n, ds, sets) in sorted(by, key=lambda k: (k[0], k[2], k[1], k[3])):
        rs = sorted(by[(lat, n, ds, sets)], key=lambda r: r["seed"])
        y = yade_outcome(lat, n, ds, dirs)
        cnt = collections.Counter(r["phase"] for r in rs)
        top, k = cnt.most_common(1)[0]
        per = "; ".join(f"s{r['seed']}: {_label(r['phase'], r['phi'])}"
                        + ("" if r["status"] == "converged" else f" [{r['status']}]") for r in rs)
        dstrain = "–"
        if y is None:
            ycell, verdict = "(no YADE run)", "–"
        else:
            # largest |strain difference| over the axes (sorted: a collapse picks its axes at random), for the
            # seed of the most frequent verdict closest to YADE
            ys = sorted(y["strain"])
            dd = [max(abs(a - b) for a, b in zip(sorted(r["strain"]), ys)) for r in rs if r["phase"] == top]
            dstrain = f"{min(dd):.1e}"
            ycell = f"{_label(y['phase'], y['phi'])}, ε = {sum(y['strain']) / 3:.5f}"
            phis = [r["phi"] for r in rs if r["phase"] == top]
            same = top == y["phase"] and abs(sorted(phis)[len(phis) // 2] / y["phi"] - 1) < 1e-3
            verdict = f"{'yes' if same else 'no'} ({k}/{len(rs)} {top})"
            agree += same
            total += 1
        case = f"{lat.upper()} {n}³" + (f" dσ={ds:g}" if ds else "") + "".join(f", {s}" for s in sets)
        lines.append(f"| {case} | {ycell} | {per} | {verdict} | {dstrain} |")
    lines.append("")
    lines.append(f"Most frequent outcome equals YADE's in {agree} of {total} cases.")
    commits = sorted({str(r["commit"])[:7] for r in rows if r.get("commit")})
    if commits:  # rows from before the commit was stored name none
        lines.append(f"(rendered by `python validation/yade_outcomes.py table {_rel(out)}`; rows of commit "
                     f"{', '.join(commits)}, verdicts by that commit's classifier)")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("out")
    r.add_argument("cases", nargs="+")
    r.add_argument("--protocol", default=str(HERE.parent / "examples" / "protocols" / "yade.toml"))
    r.add_argument("--seeds", default="0,1,2")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config setting on top of the protocol (repeatable)")
    t = sub.add_parser("table")
    t.add_argument("out")
    t.add_argument("--yade", action="append", default=None)
    t.add_argument("--docs", nargs=2, metavar=("DOC", "NAME"), help="write the table into DOC's block "
                   "yade_outcomes:NAME instead of printing it")
    a = ap.parse_args(argv)
    if a.cmd == "run":
        run_cases(a.out, a.protocol if a.protocol != "none" else None, [int(s) for s in a.seeds.split(",")], a.cases,
                  a.set)
    else:
        from beadpress.study.report import emit

        emit(table(a.out, a.yade or YADE_DIRS), a.docs, "yade_outcomes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
