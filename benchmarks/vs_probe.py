"""beadpress's run loop against the bare probe (../shared/peers/limit/hertz_roofline.py), alternating rounds.

    python benchmarks/vs_probe.py [--probe PATH] [--cells 30] [--rounds 5] [--threads 0]

Each round runs, as separate processes, ``beadpress bench --sizes N --skip-cold-start`` (the real run loop,
its own timed window) and ``python PATH N`` (the probe: force + damped Verlet over a fixed full neighbour
list, 200 steps), in alternating order (A B, B A, ...), and reads the bead-steps/s each prints.  Prints every
round, the per-round ratio beadpress / probe and its median: on a shared machine load slows either at random,
and alternating exposes both to the same conditions.  ``--threads`` sets both codes' thread count
(``NUMBA_NUM_THREADS``; 0 = all cores).  A warm-up of each (numba cache) runs first and is not counted.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT.parent / "shared" / "peers" / "limit" / "hertz_roofline.py"


def _run(cmd, env) -> str:
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=3600)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({p.returncode}): {p.stderr.strip()[-500:]}")
    return p.stdout


def beadpress_rate(cells: int, env) -> float:
    out = _run([sys.executable, "-m", "beadpress.cli", "bench", "--sizes", str(cells), "--skip-cold-start"], env)
    row = [line.split() for line in out.splitlines() if line.split()[:1] == [str(cells)]][-1]
    return float(row[4])


def probe_rate(path: Path, cells: int, env) -> float:
    out = _run([sys.executable, str(path), str(cells)], env)
    return float(re.search(r"particle-steps/s=([0-9.eE+-]+)", out).group(1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--probe", type=Path, default=PROBE)
    ap.add_argument("--cells", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args(argv)
    if not args.probe.is_file():
        print(f"vs_probe: --probe {str(args.probe)!r}: no such file", file=sys.stderr)
        return 2
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if args.threads:
        env["NUMBA_NUM_THREADS"] = str(args.threads)
    beadpress_rate(args.cells, env)  # warm-ups: numba caches
    probe_rate(args.probe, args.cells, env)
    ratios = []
    print(f"{'round':>5} {'beadpress bead-steps/s':>23} {'probe bead-steps/s':>19} {'ratio':>6}")
    for r in range(args.rounds):
        if r % 2 == 0:
            a = beadpress_rate(args.cells, env)
            b = probe_rate(args.probe, args.cells, env)
        else:
            b = probe_rate(args.probe, args.cells, env)
            a = beadpress_rate(args.cells, env)
        ratios.append(a / b)
        print(f"{r + 1:>5} {a:>23.3e} {b:>19.3e} {a / b:>6.2f}", flush=True)
    print(f"median ratio beadpress / probe: {statistics.median(ratios):.2f} over {args.rounds} rounds")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
