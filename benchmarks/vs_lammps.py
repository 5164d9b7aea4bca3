"""beadpress's full run loop vs LAMMPS's plain NVE Hertz loop, same two cores, same invocation.

    python benchmarks/vs_lammps.py [--n 30]        # needs `apt-get install lammps openmpi-bin`

LAMMPS runs benchmarks/lammps/hertz_bcc.in (granular pair style, frictionless Hertz, BCC compressed 1 %,
no cell control, no damping) on 1 core and on 2 MPI ranks; beadpress runs `beadpress bench --sizes N`
(controller, stress/energy, pair-list upkeep and sampling all on).  Bead-steps/s of LAMMPS are taken from its
"Loop time of T on P procs for S steps with A atoms" line of the timed (second) run.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

INPUT = Path(__file__).resolve().parent / "lammps" / "hertz_bcc.in"


def lammps(n: int, ranks: int) -> float:
    lmp = shutil.which("lmp") or shutil.which("lmp_serial")
    cmd = [lmp, "-in", str(INPUT), "-var", "N", str(n), "-log", "none"]
    if ranks > 1:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(ranks)] + cmd
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, timeout=3600, check=True).stdout
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", out)
    t, _, steps, atoms = loops[-1]
    return int(atoms) * int(steps) / float(t)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=30)
    args = ap.parse_args(argv)
    if not (shutil.which("lmp") or shutil.which("lmp_serial")):
        print("LAMMPS is not installed: apt-get install lammps openmpi-bin", file=sys.stderr)
        return 2
    from beadpress.study.bench import bench_size

    l1 = lammps(args.n, 1)
    l2 = lammps(args.n, 2)
    b = bench_size(args.n)
    print(f"BCC N={args.n} ({b['beads']} beads)")
    print(f"  LAMMPS plain NVE, 1 core    {l1:.3e} bead-steps/s")
    print(f"  LAMMPS plain NVE, 2 ranks   {l2:.3e} bead-steps/s")
    print(f"  beadpress full run loop, {b['threads']} threads {b['bead_steps_per_s']:.3e} bead-steps/s "
          f"= {b['bead_steps_per_s'] / l2:.2f}x LAMMPS (2 ranks), {b['bead_steps_per_s'] / l1:.2f}x LAMMPS (1 core)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
