"""Stability certificates of YADE's final frames (docs/validation.md): python validation/certify_yade.py [DIR]

For every ``<lattice>_N<N>_ds<d>.json.xyz`` in DIR (default validation/yade_reference): the structure verdict
(beadpress.structure.phase_summary) and beadpress.engine.stability.certify at YADE's goal (R = 0.01 m,
Y = 1 GPa, nu = 0.3, sigma0 = 1 MPa, the file's dsigma), as a markdown table."""

import re
import sys
from pathlib import Path

import ase.io
import numpy as np

from beadpress.engine.contact import Hertz
from beadpress.engine.stability import certify
from beadpress.structure import phase_summary

d = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "yade_reference"
M = Hertz()
print("| YADE run | verdict | stable | lowest λ/scale | negative modes | softest n | strain share |")
print("|---|---|---|---|---|---|---|")
files = sorted([p for p in d.glob("*_N*_ds*.json.xyz") if re.fullmatch(r"(sc|bcc)_N\d+_ds[0-9.]+\.json\.xyz", p.name)],
               key=lambda p: (p.name.split("_")[0], float(re.search(r"ds([0-9.]+)\.json",
               p.name).group(1)), int(re.search(r"_N(\d+)_", p.name).group(1))))
for f in files:
    ds = float(re.search(r"ds([0-9.]+)\.json", f.name).group(1))
    a = ase.io.read(str(f))
    box, pos = np.diag(a.cell[:]).copy(), a.get_positions()
    c = certify(box, pos, M.radius, M.k, np.array([-1e6 * (1 - ds), -1e6, -1e6]))
    phase, _ = phase_summary(box, pos)
    neg = f"{c.negative_modes}" + ("" if c.negative_modes_complete else "+")
    print(f"| {f.name.replace('.json.xyz', '')} | {phase} | {c.stable} | {c.relative[0]:+.2e} | {neg} | "
          f"{tuple(c.wave_vector)} | {c.strain_fraction:.2f} |", flush=True)
