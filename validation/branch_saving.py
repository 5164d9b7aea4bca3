"""What seeds sharing their ramp save: one sweep run with branching against the same grid run without it.

    python validation/branch_saving.py store NEW_SWEEP OLD_SWEEP ROWS.json   # keep both sweeps' rows
    python validation/branch_saving.py docs ROWS.json docs/performance.md NAME   # rewrite that doc's block

Bead-steps stepped: a branched run counts only the steps after its branch point (``summary.json``
``branched_from``); the old sweep's runs count all theirs.  The block is the text between
``<!-- branch_saving:NAME -->`` and ``<!-- /branch_saving:NAME -->``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))  # this checkout's package


def _rows(sweep) -> list:
    from beadpress.engine.rundir import RunDir
    from beadpress.study import sweep as bsw

    df = bsw.results_table(sweep, bsw.expand(bsw.load_sweep(Path(sweep) / bsw.SWEEP_FILE)))
    out = []
    for r in df[df.status == "done"].to_dict("records"):
        b = RunDir(bsw.run_dir(sweep, r["name"])).summary().branched_from
        out.append({"name": r["name"], "beads": int(r["beads"]), "steps": int(r["steps"]),
                    "as_stopped_step": int(r["as_stopped_step"]), "branched_from": b, "wall_s": float(r["wall_s"]),
                    "commit": str(r.get("prov_commit") or "")[:7]})
    return out


def render(rows: Path) -> str:
    d = json.loads(rows.read_text())
    new, old = {r["name"]: r for r in d["new"]}, {r["name"]: r for r in d["old"]}
    both = sorted(set(new) & set(old))
    stepped = sum(new[n]["beads"] * (new[n]["steps"] - (new[n]["branched_from"] or {}).get("step", 0)) for n in both)
    full = sum(old[n]["beads"] * old[n]["steps"] for n in both)
    wn, wo = sum(new[n]["wall_s"] for n in both), sum(old[n]["wall_s"] for n in both)
    same_stop = sum(new[n]["as_stopped_step"] == old[n]["as_stopped_step"] for n in both)

    def commits(rs) -> str:
        return ", ".join(sorted({r["commit"] for r in rs if r["commit"]}))

    return (f"*Rendered by `python validation/branch_saving.py` from `{rows.as_posix()}`: {len(both)} runs, "
            f"{sum(1 for n in both if new[n]['branched_from'])} of them branched (commit {commits(d['new'])}) "
            f"against the same grid points run without branching (commit {commits(d['old'])}).  **Bead-steps "
            f"stepped {stepped:.3g} against {full:.3g} ({stepped / full:.2f})**; summed run wall time {wn:.0f} s "
            f"against {wo:.0f} s ({wn / wo:.2f}; timed under different loads, so the bead-step ratio is the figure "
            f"to quote).  As-stopped steps equal in {same_stop}"
            f" of {len(both)} runs; final step counts differ in "
            f"{sum(new[n]['steps'] != old[n]['steps'] for n in both)} (after a kick: the two commits' kicks differ).*")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("store")
    p.add_argument("new")
    p.add_argument("old")
    p.add_argument("rows", type=Path)
    p = sub.add_parser("docs")
    p.add_argument("rows", type=Path)
    p.add_argument("doc", type=Path)
    p.add_argument("name")
    a = ap.parse_args(argv)
    if a.cmd == "store":
        a.rows.write_text(json.dumps({"new": _rows(a.new), "old": _rows(a.old)}, indent=0) + "\n")
        return 0
    from beadpress.study.report import replace_block

    replace_block(a.doc, "branch_saving", a.name, render(a.rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
