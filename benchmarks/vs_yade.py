"""beadpress vs YADE 2023.02a, same configuration, same invocation (needs `apt-get install yade`).

    python benchmarks/vs_yade.py [--speed-n 16] [--speed-steps 3000] [--repeat 1] [--full-n 8]

1. Speed: BCC N x N x N (default 16) under the default hydrostatic loading for a fixed number of steps, in
   YADE (one thread, validation/yade/collapse.py with MAX_STEPS) and in beadpress (one thread, and all
   cores); prints bead-steps/s and the ratio.  ``--repeat R`` alternates R rounds (YADE, beadpress 1 thread,
   beadpress all cores) and prints every round, the ratio of the best of each code and the median of the
   per-round ratios: on a shared machine a neighbour's load slows either code at random, and alternating
   rounds exposes both to the same conditions.
2. Full runs at BCC N = --full-n (default 8) to convergence in both: final phi and E and their difference.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "validation" / "yade" / "collapse.py"


def yade(lattice, n, max_steps=None):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.json"
        cmd = ["yade", "-j1", "-n", "-x", str(SCRIPT), lattice, str(n), "0.0", str(out)]
        if max_steps:
            cmd.append(str(max_steps))
        subprocess.run(cmd, check=True, capture_output=True, cwd=tmp, timeout=7200)
        return json.loads(out.read_text())


def beadpress(lattice, n, max_steps=None, threads=1):
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import run

    ov = [f"packing.lattice='{lattice}'", f"packing.cells={n}", f"engine.threads={threads}", "output.identify=false"]
    if max_steps:
        ov.append(f"loading.max_steps={max_steps}")
    cfg = Config().with_overrides(ov)
    run(Config().with_overrides([f"packing.lattice='{lattice}'", "packing.cells=2", "output.identify=false"]),
        write=False)  # warm-up: numba compilation excluded from the timing
    return run(cfg, write=False).summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speed-n", type=int, default=16)
    ap.add_argument("--speed-steps", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=1, help="alternating speed rounds (best of each is compared)")
    ap.add_argument("--full-n", type=int, default=8)
    ap.add_argument("--speed-only", action="store_true", help="skip the full runs")
    args = ap.parse_args(argv)
    if shutil.which("yade") is None:
        print("yade is not installed: apt-get install yade", file=sys.stderr)
        return 2
    rounds = []
    for r in range(max(1, args.repeat)):
        y = yade("bcc", args.speed_n, args.speed_steps)
        b1 = beadpress("bcc", args.speed_n, args.speed_steps, threads=1)
        b2 = beadpress("bcc", args.speed_n, args.speed_steps, threads=0)
        rounds.append((y, b1, b2))
        print(f"round {r + 1}: YADE {y['bead_steps_per_s']:.3e}, beadpress 1 thread {b1['bead_steps_per_s']:.3e} "
              f"({b1['bead_steps_per_s'] / y['bead_steps_per_s']:.1f}x), {b2['threads']} threads "
              f"{b2['bead_steps_per_s']:.3e} ({b2['bead_steps_per_s'] / y['bead_steps_per_s']:.1f}x)", flush=True)
    y = max((r[0] for r in rounds), key=lambda v: v["bead_steps_per_s"])
    b1 = max((r[1] for r in rounds), key=lambda v: v["bead_steps_per_s"])
    b2 = max((r[2] for r in rounds), key=lambda v: v["bead_steps_per_s"])
    best = "best of each code over the rounds" if len(rounds) > 1 else "one round"
    print(f"speed, BCC N={args.speed_n} ({y['beads']} beads, {args.speed_steps} steps; {best}):")
    print(f"  YADE (1 thread)       {y['bead_steps_per_s']:.3e} bead-steps/s  wall {y['wall_s']:.2f} s")
    print(f"  beadpress (1 thread)  {b1['bead_steps_per_s']:.3e} bead-steps/s  wall {b1['wall_s']:.2f} s  "
          f"ratio {b1['bead_steps_per_s'] / y['bead_steps_per_s']:.1f}x")
    print(f"  beadpress ({b2['threads']} threads) {b2['bead_steps_per_s']:.3e} bead-steps/s  "
          f"wall {b2['wall_s']:.2f} s  "
          f"ratio {b2['bead_steps_per_s'] / y['bead_steps_per_s']:.1f}x")
    if len(rounds) > 1:
        med = statistics.median(r[1]["bead_steps_per_s"] / r[0]["bead_steps_per_s"] for r in rounds)
        print(f"  median of the per-round 1-thread ratios: {med:.1f}x")
    if args.speed_only:
        return 0
    t0 = time.perf_counter()
    yf = yade("bcc", args.full_n)
    ty = time.perf_counter() - t0
    bf = beadpress("bcc", args.full_n, threads=0)
    print(f"full run, BCC N={args.full_n}: YADE {yf['steps']} steps {ty:.1f} s, beadpress {bf['steps']} steps "
          f"{bf['wall_s']:.1f} s")
    for key in ("phi", "energy_per_bead"):
        print(f"  {key:16s} YADE {yf[key]:.7f}  beadpress {bf[key]:.7f}  rel. diff {abs(bf[key] / yf[key] - 1):.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
