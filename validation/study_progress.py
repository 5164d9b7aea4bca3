"""Tables of a size sweep (in progress or done) for docs/reproduction.md, rendered from stored rows.

    python validation/study_progress.py store SWEEP_DIR ROWS.json       # the sweep's finished runs -> ROWS.json
    python validation/study_progress.py table ROWS.json [--verdict certified|as-stopped]   # print the tables
    python validation/study_progress.py docs ROWS.json NAME docs/reproduction.md    # rewrite that doc's block
    python validation/study_progress.py totals ROWS.json ... [--docs NAME docs/reproduction.md]   # cost per part
    python validation/study_progress.py compare BEFORE.json AFTER.json [--docs NAME docs/reproduction.md]

``store`` keeps every finished run's row of the results table (``results_table``: verdicts, phi, steps,
as-stopped state, stability, provenance columns) so the tables can be rendered again without the sweep.
``table`` prints a summary line (runs, summed run wall time, core-hours, bead-steps, the commits that made
the runs), the point-by-point comparison with the published outcomes (``report.published_table``: k/n,
Wilson interval, under the current classifier's labels as stored) and one row per run.  ``docs`` replaces
the text between ``<!-- study_progress:NAME -->`` and ``<!-- /study_progress:NAME -->`` in the doc.
``totals`` takes the stored rows of several sweeps (the parts of one study, any sweep ``store`` can read) and
prints, or writes into the doc's block, one row per part and their sum: finished runs of the grid, summed run
CPU time (core-seconds and core-hours: the runs' own ``cpu_s``), summed run wall time, bead-steps (a seed that
continued another's run counted from its branch point) and bead-steps per core-second.  ``compare`` takes two
stored rows files of one sweep (two invocations, e.g. two commits) and sums the runs' CPU time in both over the
runs finished in both, by lattice and band of N, with the share of runs whose certified verdict is the same.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))  # this checkout's package


def store(sweep: str, rows: Path) -> None:
    from beadpress.study import sweep as bsw

    # the runs as they are now (a results table on disk may be that of an earlier, stopped invocation)
    df = bsw.results_table(sweep, bsw.expand(bsw.load_sweep(Path(sweep) / bsw.SWEEP_FILE)))
    done = df[df.status == "done"]
    done = done.sort_values([c for c in ("lattice", "N", "packing.seed", "loading.dsigma") if c in done])
    from beadpress.engine.rundir import RunDir

    recs = []
    for r in done.to_dict("records"):
        rec = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
        b = RunDir(bsw.run_dir(sweep, r["name"])).summary().branched_from  # a seed that continued another's run
        rec["stepped"] = int(r["steps"]) - (int(b["step"]) if b else 0)  # the steps this run made itself
        recs.append(rec)
    rows.write_text(json.dumps({"sweep": Path(sweep).name, "grid_points": len(df), "runs": recs}, indent=0,
                               default=str) + "\n")


def render(rows: Path, verdict: str = "certified") -> str:
    import pandas as pd

    from beadpress.study import outcomes as bo
    from beadpress.study import report

    data = json.loads(rows.read_text())
    df = pd.DataFrame(data["runs"])
    commits = sorted({str(c)[:7] for c in df.get("prov_commit", pd.Series(dtype=str)).dropna()})
    bead_steps = float((df["stepped"] * df["beads"]).sum())  # a branched seed's shared ramp counted once
    table, _ = report.published_table({"size": bo.as_verdict(df, verdict)})
    agree = [ln.split("|")[1].strip() for ln in table.splitlines() if ln.rstrip().endswith("| yes |")]
    points = sum(1 for ln in table.splitlines()[2:] if ln.startswith("| "))
    cpu = ""
    if "cpu_s" in df and df["cpu_s"].notna().any():  # the runs' own CPU time, where they record it
        c = df["cpu_s"].dropna()
        cpu = (f"; summed run CPU time {c.sum():.0f} s ({c.sum() / 3600:.2f} core-hours) of the {len(c)} runs "
               "that record it")
    out = [f"*Rendered by `python validation/study_progress.py` from `{rows.as_posix()}`: {len(df)} of "
           f"{data['grid_points']} grid points finished; summed run wall time {df['wall_s'].sum():.0f} s "
           f"({df['wall_s'].sum() / 3600:.2f} core-hours, one thread per run){cpu}, {bead_steps:.3g} bead-steps; runs "
           f"made by commit {', '.join(commits) or '–'} (engine and classifier of that commit).  Verdict: {verdict}; "
           f"{len(agree)} of the {points} published points reached agree (P ≥ 0.5): {', '.join(agree) or 'none'}.*",
           "", table, "",
           "| lattice | N | seed | certified verdict | as-stopped verdict | φ | steps (as-stopped) | wall [s] |",
           "|---|---|---|---|---|---|---|---|"]
    for r in df.to_dict("records"):
        out.append(f"| {r['lattice'].upper()} | {r['N']} | {r['packing.seed']} | {r['phase']} | "
                   f"{r['as_stopped_phase']} | {r['phi']:.4f} | {r['steps']} ({r['as_stopped_step']}) | "
                   f"{r['wall_s']:.0f} |")
    return "\n".join(out)


def totals(rows_list: list) -> str:
    """Cost per part of a study (one stored rows file per sweep) and the sum, as a Markdown block."""
    out = ["| part | runs finished / grid | run CPU time [s] | core-hours | run wall time [s] | bead-steps | "
           "bead-steps per core-s | commits |", "|---|---|---|---|---|---|---|---|"]
    tot = {"n": 0, "grid": 0, "cpu": 0.0, "wall": 0.0, "bs": 0.0, "missing": 0}
    commits_all: set = set()
    for rows in rows_list:
        data = json.loads(Path(rows).read_text())
        runs = data["runs"]
        cpu = sum(r.get("cpu_s") or 0.0 for r in runs)
        missing = sum(1 for r in runs if r.get("cpu_s") is None)
        wall = sum(r.get("wall_s") or 0.0 for r in runs)
        bs = float(sum(int(r["stepped"]) * int(r["beads"]) for r in runs))
        commits = sorted({str(r["prov_commit"])[:7] for r in runs if r.get("prov_commit")})
        commits_all.update(commits)
        note = f" ({missing} without CPU time)" if missing else ""
        out.append(f"| `{data['sweep']}` | {len(runs)} / {data['grid_points']}{note} | {cpu:.0f} | {cpu / 3600:.2f} | "
                   f"{wall:.0f} | {bs:.3g} | {bs / cpu if cpu else float('nan'):.3g} | {', '.join(commits) or '–'} |")
        for k, v in (("n", len(runs)), ("grid", data["grid_points"]), ("cpu", cpu), ("wall", wall), ("bs", bs),
                     ("missing", missing)):
            tot[k] += v
    c = tot["cpu"]
    note = f" ({tot['missing']} without CPU time)" if tot["missing"] else ""
    rate = tot["bs"] / c if c else float("nan")
    out.append(f"| **all** | {tot['n']} / {tot['grid']}{note} | {c:.0f} | **{c / 3600:.2f}** | {tot['wall']:.0f} | "
               f"{tot['bs']:.3g} | {rate:.3g} | {', '.join(sorted(commits_all)) or '–'} |")
    head = (f"*Rendered by `python validation/study_progress.py totals` from "
            f"{', '.join(f'`{Path(r).as_posix()}`' for r in rows_list)}: "
            f"{'every run of the grid' if tot['n'] == tot['grid'] else 'the runs finished so far'}, each run's own "
            "CPU time (one thread per run).*")
    return "\n".join([head, "", *out])


def compare(before: Path, after: Path) -> str:
    """The runs finished in both stored rows files: CPU time before and after by lattice and N band."""
    a = {r["name"]: r for r in json.loads(Path(before).read_text())["runs"]}
    b = {r["name"]: r for r in json.loads(Path(after).read_text())["runs"]}
    both = sorted(set(a) & set(b))
    bands = ((2, 9), (10, 19), (20, 30))
    out = ["| lattice | N | runs in both | CPU s before | CPU s after | after / before | same certified verdict |",
           "|---|---|---|---|---|---|---|"]
    rows = []
    for lat in sorted({a[n]["lattice"] for n in both}):
        for lo, hi in bands:
            ns = [n for n in both if a[n]["lattice"] == lat and lo <= int(a[n]["N"]) <= hi]
            if ns:
                rows.append((lat, f"{lo}–{hi}", ns))
    rows.append(("**all**", "", both))
    for lat, band, ns in rows:
        cb = sum(a[n].get("cpu_s") or 0.0 for n in ns)
        ca = sum(b[n].get("cpu_s") or 0.0 for n in ns)
        same = sum(1 for n in ns if a[n].get("phase") == b[n].get("phase"))
        out.append(f"| {lat} | {band} | {len(ns)} | {cb:.0f} | {ca:.0f} | {ca / cb if cb else float('nan'):.2f} | "
                   f"{same} / {len(ns)} |")
    head = (f"*Rendered by `python validation/study_progress.py compare {Path(before).as_posix()} "
            f"{Path(after).as_posix()}`: each run's own CPU time, the runs finished in both.*")
    return "\n".join([head, "", *out])


def docs(rows: Path, name: str, doc: Path) -> None:
    from beadpress.study.report import replace_block

    replace_block(doc, "study_progress", name, render(rows))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("store")
    p.add_argument("sweep")
    p.add_argument("rows", type=Path)
    p = sub.add_parser("table")
    p.add_argument("rows", type=Path)
    p.add_argument("--verdict", choices=("certified", "as-stopped"), default="certified")
    p = sub.add_parser("docs")
    p.add_argument("rows", type=Path)
    p.add_argument("name")
    p.add_argument("doc", type=Path)
    p = sub.add_parser("compare")
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--docs", nargs=2, metavar=("NAME", "DOC"))
    p = sub.add_parser("totals")
    p.add_argument("rows", type=Path, nargs="+")
    p.add_argument("--docs", nargs=2, metavar=("NAME", "DOC"))
    a = ap.parse_args(argv)
    if a.cmd == "store":
        store(a.sweep, a.rows)
    elif a.cmd == "table":
        print(render(a.rows, a.verdict))
    elif a.cmd in ("totals", "compare"):
        text = totals(a.rows) if a.cmd == "totals" else compare(a.before, a.after)
        if a.docs:
            from beadpress.study.report import replace_block

            replace_block(Path(a.docs[1]), "study_progress", a.docs[0], text)
        else:
            print(text)
    else:
        docs(a.rows, a.name, a.doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
