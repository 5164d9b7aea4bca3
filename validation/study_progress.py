"""Tables of a size sweep in progress, for docs/reproduction.md: the published points it reaches and its runs.

    python validation/study_progress.py SWEEP_DIR [--verdict certified|as-stopped]

Reads the finished runs of ``SWEEP_DIR`` (a sweep still running is read run by run) and prints (1) the
point-by-point comparison with the published outcomes (``report.published_table``: k/n, Wilson interval) and
(2) one row per finished run: lattice, N, seed, the certified and the as-stopped verdict, phi, steps (and the
as-stopped step), kicks, run wall time and the commit it was made with.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))  # this checkout's package


def main(argv=None) -> int:
    from beadpress.engine.rundir import RunDir
    from beadpress.study import outcomes as bo
    from beadpress.study import report
    from beadpress.study import sweep as bsw

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep")
    ap.add_argument("--verdict", choices=bo.VERDICTS, default="certified")
    a = ap.parse_args(argv)
    df = bsw.read_results(a.sweep)
    done = df[df.status == "done"].sort_values(["lattice", "N", "packing.seed"])
    print(f"{len(done)} of {len(df)} runs finished; summed run wall time {done.wall_s.sum():.0f} s\n")
    table, _ = report.published_table({"size": bo.as_verdict(df, a.verdict)})
    print(table + "\n")
    print("| lattice | N | seed | certified verdict | as-stopped verdict | φ | steps (as-stopped) | kicks | wall [s] |"
          " commit |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in done.to_dict("records"):
        s = RunDir(bsw.run_dir(a.sweep, r["name"])).summary()
        prov = (s.provenance or {}).get("commit") or "–"
        print(f"| {r['lattice'].upper()} | {r['N']} | {r['packing.seed']} | {r['phase']} | {r['as_stopped_phase']} | "
              f"{r['phi']:.4f} | {r['steps']} ({r['as_stopped_step']}) | {s.kicks} | {r['wall_s']:.0f} | {prov[:7]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
