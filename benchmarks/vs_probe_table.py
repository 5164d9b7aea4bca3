"""The stored output of ``benchmarks/vs_probe.py`` windows as a markdown table, for docs/performance.md.

    python benchmarks/vs_probe_table.py benchmarks/results/vs_probe-DATE-SESSION.log
    python benchmarks/vs_probe_table.py LOG --docs docs/performance.md NAME   # rewrite that doc's block

A log is the windows' raw output, each window headed by a line ``== ... HH:MM:SS ... commit`` (the UTC time and
the commit's short hash, in any order) and followed by vs_probe's round table.  The block of ``--docs`` is the
text between ``<!-- vs_probe:NAME -->`` and ``<!-- /vs_probe:NAME -->``.
"""

from __future__ import annotations

import re
import statistics
import sys
from pathlib import Path


def windows(path: Path) -> list[dict]:
    """[{time, commit, rounds: [(beadpress, probe, ratio)]}] in the order of the log."""
    out = []
    for line in path.read_text().splitlines():
        if line.startswith("=="):
            t = re.search(r"\b(\d\d:\d\d:\d\d)\b", line)
            c = re.search(r"\b(?:commit )?([0-9a-f]{7,40})\b", line.replace(t.group(1), "") if t else line)
            if t:
                out.append({"time": t.group(1), "commit": c.group(1) if c else "?", "rounds": []})
            continue
        m = re.match(r"\s+\d+\s+([\d.e+]+)\s+([\d.e+]+)\s+([\d.]+)\s*$", line)
        if m and out:
            out[-1]["rounds"].append(tuple(float(x) for x in m.groups()))
    return [w for w in out if w["rounds"]]


def table(path: Path) -> str:
    ws = windows(path)
    lines = [f"*Rendered by `python benchmarks/vs_probe_table.py {path.as_posix()}` from the windows' raw output.*", "",
             "| window (UTC) | commit | ratios per round | median | beadpress, 10⁷ bead-steps/s | probe, 10⁷ |",
             "|---|---|---|---:|---|---|"]
    for w in ws:
        b, p, r = zip(*w["rounds"])
        lines.append(f"| {w['time'][:5]} | {w['commit']} | {', '.join(f'{x:.2f}' for x in r)} | "
                     f"{statistics.median(r):.2f} | {min(b) / 1e7:.2f}–{max(b) / 1e7:.2f} | "
                     f"{min(p) / 1e7:.2f}–{max(p) / 1e7:.2f} |")
    meds = [statistics.median(list(zip(*w["rounds"]))[2]) for w in ws]
    lines += ["", f"{len(ws)} windows: medians {min(meds):.2f}–{max(meds):.2f}, their median "
                  f"{statistics.median(meds):.2f}."]
    return "\n".join(lines)


def main(argv=None) -> int:
    from beadpress.study.report import table_main

    return table_main(argv, __doc__.splitlines()[0], "log", "vs_probe", table)


if __name__ == "__main__":
    sys.exit(main())
