"""The study profile (``beadpress bench --study --json F``) as a markdown table, for docs/performance.md.

    python benchmarks/study_profile_table.py benchmarks/results/study_profile-COMMIT.json
    python benchmarks/study_profile_table.py F --docs docs/performance.md NAME   # rewrite that doc's block

The block of ``--docs`` is the text between ``<!-- study_profile:NAME -->`` and ``<!-- /study_profile:NAME -->``;
the commit is the one the file's name gives (``study_profile-<commit>.json``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

PARTS = ("kernel", "certificate", "identification", "io", "rest")


def table(path: Path) -> str:
    out = json.loads(path.read_text())
    commit = path.stem.split("-", 1)[-1]
    end = "efficiency_end" in out["total"]  # profiles from 2026-12-17 on: also against the end state's kernel
    lines = [f"*Rendered by `python benchmarks/study_profile_table.py {path.as_posix()}` (runs of commit {commit}).*",
             "", "| run | beads | thr | bead-steps | wall s | " + " | ".join(PARTS) + " | eff |"
             + (" eff at end |" if end else ""),
             "|---|---|---|---|---|" + "---|" * len(PARTS) + "---|" + ("---|" if end else "")]
    for r in out["runs"] + [dict(out["total"], name="**total**", beads="", threads="")]:
        core = sum(r["core_s"].values())
        lines.append(f"| {r['name']} | {r['beads']} | {r['threads']} | {r['bead_steps']:.3g} | {r['wall_s']:.1f} | "
                     + " | ".join(f"{100 * r['core_s'][p] / core:.1f} %" for p in PARTS)
                     + f" | {r['efficiency']:.2f} |" + (f" {r['efficiency_end']:.2f} |" if end else ""))
    return "\n".join(lines)


def main(argv=None) -> int:
    from beadpress.study.report import table_main

    return table_main(argv, __doc__.splitlines()[0], "json", "study_profile", table)


if __name__ == "__main__":
    sys.exit(main())
