"""Compare beadpress with YADE 2023.02a on the collapse study's configurations.

    python validation/compare_yade.py                 # against the stored YADE runs (validation/yade_reference)
    python validation/compare_yade.py --rerun         # run YADE now too (needs `apt-get install yade`)
    python validation/compare_yade.py bcc:2 bcc:4 sc:4 bcc:8

Set-up: the same defaults on both sides (validation/yade/collapse.py, a copy of the study's reference
script).  YADE starts from the exact
lattice and breaks the BCC symmetry by round-off of its absolute coordinates; beadpress keeps scaled
coordinates in which an exact lattice stays exact, so beadpress runs BCC with its default 1e-6 R
perturbation and SC (which YADE keeps affine) with none.  YADE does not test the stability of the state it
converges to; the exact SC lattice at the goal is unstable (beadpress's stability certificate has negative
modes), so beadpress runs SC with ``loading.on_unstable = "stop"`` (it ends as "unstable" in the same state
YADE calls converged).  Prints relative differences of phi, E, strains.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REF = HERE / "yade_reference"
SCRIPT = HERE / "yade" / "collapse.py"


def yade_result(lattice: str, n: int, dsigma: float, rerun: bool) -> dict | None:
    stored = REF / f"{lattice}_N{n}_ds{dsigma:g}.json"
    if not rerun and stored.exists():
        return json.loads(stored.read_text())
    if shutil.which("yade") is None:
        print(f"  (no stored YADE run for {lattice} {n} and yade is not installed)", file=sys.stderr)
        return None
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.json"
        subprocess.run(["yade", "-j1", "-n", "-x", str(SCRIPT), lattice, str(n), str(dsigma), str(out)],
                       check=True, capture_output=True, cwd=tmp, timeout=7200)
        return json.loads(out.read_text())


def beadpress_result(lattice: str, n: int, dsigma: float) -> dict:
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import run

    pert = 1e-6 if lattice == "bcc" else 0.0
    cfg = Config().with_overrides([f"packing.lattice='{lattice}'", f"packing.cells={n}",
                                   f"packing.perturbation={pert}", f"loading.dsigma={dsigma}",
                                   "loading.on_unstable='stop'"])
    return run(cfg, write=False).summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cases", nargs="*", default=["bcc:2", "bcc:4", "sc:4"], help="LATTICE:N[:DSIGMA]")
    ap.add_argument("--rerun", action="store_true", help="run YADE now instead of using stored results")
    ap.add_argument("--tol", type=float, default=1e-3, help="relative tolerance on phi, E and strains")
    args = ap.parse_args(argv)
    ok = True
    print(f"{'case':10s} {'steps Y/b':>15s} {'phi YADE':>11s} {'phi bp':>11s} {'dphi':>9s} "
          f"{'E YADE':>11s} {'E bp':>11s} {'dE':>9s} {'max deps':>9s}")
    for case in args.cases:
        parts = case.split(":")
        lattice, n = parts[0], int(parts[1])
        ds = float(parts[2]) if len(parts) > 2 else 0.0
        y = yade_result(lattice, n, ds, args.rerun)
        b = beadpress_result(lattice, n, ds)
        if y is None:
            ok = False
            continue
        dphi = abs(b["phi"] / y["phi"] - 1)
        de = abs(b["energy_per_bead"] / y["energy_per_bead"] - 1)
        deps = max(abs(bb / yy - 1) for bb, yy in zip(b["strain"], y["strain"]))
        good = max(dphi, de, deps) <= args.tol
        ok &= good
        print(f"{case:10s} {y['steps']:>7d}/{b['steps']:<7d} {y['phi']:11.7f} {b['phi']:11.7f} {dphi:9.2e} "
              f"{y['energy_per_bead']:11.7f} {b['energy_per_bead']:11.7f} {de:9.2e} {deps:9.2e} "
              f"{'ok' if good else 'DIFFERS'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
