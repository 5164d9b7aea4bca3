"""OVITO reads a beadpress frame's velocities as its Velocity property: no affine gradient across the cell.

    pip install ovito; python validation/ovito_velocity.py RUN_DIR

Prints the speed change across the cell along each axis (least-squares slope times the cell edge) beside the
mean speed, and the kinetic energy per bead from OVITO's velocities beside summary.json's.
"""

import json
import sys
from pathlib import Path

import numpy as np
from ovito.io import import_file


def main(run: Path) -> int:
    d = import_file(str(run / "final.extxyz")).compute()
    v = np.asarray(d.particles["Velocity"])
    x = np.asarray(d.particles.positions)
    L = np.diag(np.asarray(d.cell[:3, :3]))
    s = json.loads((run / "summary.json").read_text())
    import ase.io

    info = ase.io.read(run / "final.extxyz").info
    rate = info["strain_rate"]
    rate = np.array([float(w) for w in rate.split()]) if isinstance(rate, str) else np.asarray(rate, float)
    speed = np.linalg.norm(v, axis=1)
    for a in range(3):
        print(f"axis {'xyz'[a]}: speed change across the cell {np.polyfit(x[:, a], speed, 1)[0] * L[a]:.3g} m/s "
              f"(mean speed {speed.mean():.3g} m/s; with the cell's homothetic motion it would be "
              f"|strain rate| L = {abs(rate[a]) * L[a]:.3g} m/s)")
    rho, R = 2600.0, float(d.particles["Radius"][0]) if "Radius" in d.particles else 0.01
    ke = 0.5 * rho * 4 / 3 * np.pi * R**3 * (v**2).sum() / len(v)
    print(f"kinetic energy per bead: OVITO {ke:.6g} J, summary.json {s['kinetic_per_bead']:.6g} J")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1])))
