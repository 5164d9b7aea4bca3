"""The protocol map's answer, stored and rendered: which protocol gives which published point.

    python validation/protocol_map_answer.py collect OUT --json validation/protocol_map/full.json
    python validation/protocol_map_answer.py docs validation/protocol_map/full.json docs/reproduction.md

``collect`` reads a protocol-map directory (``beadpress reproduce --protocols --out OUT``, finished or not),
computes the agreement of every protocol with every published point under both verdicts
(:func:`beadpress.study.protocol_map.agreement`) and stores it with the run counts, the commits and the
summed run time per sweep: a small file that keeps the numbers after the run directories are gone.
``docs`` renders it into the blocks ``<!-- protocol_map:NAME-scores -->`` (per protocol and verdict, the
published points it reproduces) and ``<!-- protocol_map:NAME-points -->`` (per published point, the
protocols that give it, and what the others give) of a markdown file.  A point "is given" by a protocol
when P >= 0.5 over its seeds (:data:`beadpress.study.report.AGREES`), as in the heat map.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def collect(out) -> dict:
    """The map of ``out`` as a JSON-able dict: rows (the agreement table, both verdicts), runs per sweep
    (finished, failed, missing, summed run wall time in s), commits."""
    import pandas as pd

    from beadpress.study import protocol_map as pm

    tables = pm.tables_of(out)
    agree = pd.concat([pm.agreement(tables, v) for v in ("as-stopped", "certified")], ignore_index=True)
    runs = {}
    for name, df in tables.items():
        st = df["status"].value_counts().to_dict()
        wall = pd.to_numeric(df.get("wall_s"), errors="coerce")
        runs[name] = {"points": int(len(df)), "done": int(st.get("done", 0)), "failed": int(st.get("failed", 0)),
                      "missing": int(st.get("missing", 0)), "run_wall_s": float(wall.sum())}
    commits = sorted({str(c)[:7] for df in tables.values() for c in df.get("prov_commit", []) if c == c and c})
    rows = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
            for r in agree.to_dict("records")]
    return {"out": str(out), "commits": commits, "runs": runs, "rows": rows}


def _given(rows, agrees):
    return [r for r in rows if r["n"] and r["p"] is not None and r["p"] >= agrees]


def scores_md(data) -> str:
    """Per protocol and verdict: the published points with P >= 0.5, of those it has runs for."""
    from beadpress.study.report import AGREES

    by = {}
    for r in data["rows"]:
        d = by.setdefault((r["protocol"], r["verdict"]), {"n": 0, "k": 0, "points": []})
        if r["n"]:
            d["n"] += 1
            if r["p"] >= AGREES:
                d["k"] += 1
                d["points"].append(f"{r['point']} {r['published']}")
    lines = ["| protocol | verdict | published points given (P ≥ 0.5) | which |", "|---|---|---|---|"]
    order = sorted(by.items(), key=lambda kv: (kv[0][1], -kv[1]["k"] / max(kv[1]["n"], 1), kv[0][0]))
    for (prot, verdict), d in order:
        lines.append(f"| {prot} | {verdict} | {d['k']}/{d['n']} | {'; '.join(d['points']) or '–'} |")
    return "\n".join(lines)


def points_md(data) -> str:
    """Per published point and verdict: the protocols that give it, or "none", and the most frequent outcome
    of the protocols that do not."""
    from beadpress.study.report import AGREES

    pts = {}
    for r in data["rows"]:
        pts.setdefault((r["point"], r["published"]), {}).setdefault(r["verdict"], []).append(r)
    lines = ["| point | published | verdict | protocols that give it (P ≥ 0.5; P) | what the others give most "
             "(protocols) |", "|---|---|---|---|---|"]
    for (point, pub), verdicts in pts.items():
        for verdict in ("as-stopped", "certified"):
            rows = [r for r in verdicts.get(verdict, []) if r["n"]]
            if not rows:
                lines.append(f"| {point} | {pub} | {verdict} | no runs | |")
                continue
            give = _given(rows, AGREES)
            gtxt = "; ".join(f"{r['protocol']} ({r['p']:.2f})" for r in give) or "**none**"
            others = {}
            for r in rows:
                if r not in give and r["most"]:
                    others.setdefault(r["most"].rsplit(" (", 1)[0], []).append(r["protocol"])
            ranked = sorted(others.items(), key=lambda kv: -len(kv[1]))
            otxt = "; ".join(f"{o} ({len(p)} protocol{'s' if len(p) > 1 else ''})" for o, p in ranked)
            lines.append(f"| {point} | {pub} | {verdict} | {gtxt} | {otxt or '–'} |")
    return "\n".join(lines)


def render(data, doc, name: str) -> None:
    from beadpress.study.report import replace_block

    runs = data["runs"]
    done = sum(r["done"] for r in runs.values())
    total = sum(r["points"] for r in runs.values())
    failed = sum(r["failed"] for r in runs.values())
    wall = sum(r["run_wall_s"] for r in runs.values())
    src = data.get("json", "the stored map")
    head = (f"*Rendered by `python validation/protocol_map_answer.py docs` from `{src}`: "
            f"{done} of {total} runs finished and {failed} failed, summed run wall time {wall / 3600:.2f} h "
            f"(one thread per run); runs made by commit {', '.join(data['commits'])}.  Per sweep: "
            + ", ".join(f"{k} {v['done']}/{v['points']}" for k, v in runs.items()) + ".*\n\n")
    replace_block(doc, "protocol_map", f"{name}-scores", head + scores_md(data))
    replace_block(doc, "protocol_map", f"{name}-points", points_md(data))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="store the map of a protocol-map directory")
    c.add_argument("out")
    c.add_argument("--json", required=True)
    d = sub.add_parser("docs", help="render a stored map into a markdown file's blocks")
    d.add_argument("json")
    d.add_argument("doc")
    d.add_argument("--name", default="full")
    a = ap.parse_args(argv)
    if a.cmd == "collect":
        data = collect(a.out)
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n")
        print(f"wrote {a.json}: {len(data['rows'])} rows")
    else:
        data = json.loads(Path(a.json).read_text())
        data["json"] = a.json
        render(data, a.doc, a.name)
        print(f"rendered {a.json} into {a.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
