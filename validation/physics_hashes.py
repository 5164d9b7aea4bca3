"""Physics fingerprints: SHA-256 of the end states of a few cheap runs, to show a refactor keeps every number.

Each case is run through the public API (``beadpress.run`` into a temporary directory) and hashed over what the
physics decides -- the final positions, cell and velocities (bit patterns of the float64 arrays), the step
counts, the kicks, the as-stopped and certified verdicts, phi, energy, stress and the certificate's eigenvalues
-- and not over what it does not (wall times, commits, paths).  The cases cover the code paths a refactor can
touch: the hydrostatic ramp and convergence, a deviatoric goal, the seeded kick from an unstable stop and its
hold, the YADE-like splitting noise, the certificate and the end-state identification.

    python validation/physics_hashes.py              # print one line per case: name, steps, hash
    python validation/physics_hashes.py --write F    # also store them as JSON in F
    python validation/physics_hashes.py --check F    # exit 1 unless every case hashes as stored in F

``validation/physics_hashes.json`` holds the fingerprints of main when it was last written (commit inside): per case
one hash of the trajectory (``state``: end state, steps, kicks, verdicts, energies), one of the certificate's
eigenvalues (``certificate``) and one of both (``sha256``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

# fingerprint the checkout this script lives in, not whichever beadpress is installed (a script's own folder,
# not the working directory, heads sys.path, so a worktree would otherwise hash the editable install's code)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

CASES = {
    # name: (lattice, cells, overrides)
    "bcc4-default": ("bcc", 4, {}),
    "sc4-default": ("sc", 4, {}),
    "bcc4-dsigma0.1": ("bcc", 4, {"loading": {"dsigma": 0.1}}),
    "bcc4-kick-rate1": ("bcc", 4, {"loading": {"max_strain_rate": 1.0, "kick": 0.0},
                                   "packing": {"perturbation": 0.0, "noise_model": "splitting", "noise": 1.0}}),
    "bcc6-splitting": ("bcc", 6, {"loading": {"kick": 0.0},
                                  "packing": {"perturbation": 0.0, "noise_model": "splitting", "noise": 1.0}}),
    "sc3-pert1e-2": ("sc", 3, {"packing": {"perturbation": 1e-2}}),
}

# summary keys that physics decides (wall times, paths, versions are left out)
KEYS = ("status", "steps", "converged", "phase", "phase_fractions", "phi", "energy_per_bead", "enthalpy_per_bead",
        "coordination", "kicks", "as_stopped", "stability", "stress", "strain", "unbalanced", "time")


def _digest(obj, h) -> None:
    if isinstance(obj, dict):
        for k in sorted(obj):
            h.update(str(k).encode())
            _digest(obj[k], h)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            _digest(v, h)
    elif isinstance(obj, float):
        h.update(np.float64(obj).tobytes())
    elif isinstance(obj, np.ndarray):
        h.update(np.ascontiguousarray(obj).tobytes())
    else:
        h.update(repr(obj).encode())


def fingerprint(name: str) -> dict:
    import beadpress
    from beadpress.engine import config as bcfg

    lattice, cells, over = CASES[name]
    sections = {"packing": {"lattice": lattice, "cells": cells}}
    for sec, kv in over.items():
        sections.setdefault(sec, {}).update(kv)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = bcfg.Config.from_dict(sections)
        res = beadpress.run(cfg, out=Path(tmp) / name)
        s = res.summary
        st = res.state
        h, hs, hc = hashlib.sha256(), hashlib.sha256(), hashlib.sha256()
        picked = {k: s.get(k) for k in KEYS if k in s and k != "stability"}
        stab = s.get("stability")
        cert = {k: v for k, v in stab.items() if k in ("stable", "lowest", "scale", "floor", "negative_modes",
                                                       "zero_modes")} if isinstance(stab, dict) else stab
        _digest(picked, hs)  # the trajectory: what the run loop decides
        for f in ("scaled", "velocity", "lengths", "reference", "controller", "ids", "step", "time"):
            hs.update(f.encode())
            _digest(getattr(st, f), hs)
        _digest(cert, hc)  # the end state's certificate (eigenvalues to the last bit; solver details left out)
        h.update(hs.digest() + hc.digest())
        return {"steps": s.get("steps"), "phase": s.get("phase"), "sha256": h.hexdigest(),
                "state": hs.hexdigest(), "certificate": hc.hexdigest()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", type=Path)
    ap.add_argument("--check", type=Path)
    ap.add_argument("--only", nargs="*", default=None)
    a = ap.parse_args(argv)
    names = a.only or list(CASES)
    import beadpress

    print(f"package: {Path(beadpress.__file__).parent}", file=sys.stderr)
    got = {}
    for n in names:
        got[n] = fingerprint(n)
        print(f"{n:18s} steps {got[n]['steps']!s:>7s} {got[n]['phase']!s:28s} {got[n]['sha256'][:16]}", flush=True)
    if a.write:
        from beadpress.provenance import provenance

        a.write.write_text(json.dumps({"commit": provenance().get("commit"), "cases": got}, indent=1) + "\n")
    if a.check:
        ref = json.loads(a.check.read_text())["cases"]
        bad = [n for n in names if ref.get(n, {}).get("sha256") != got[n]["sha256"]]
        if bad:
            what = {n: [k for k in ("state", "certificate") if k in ref.get(n, {}) and ref[n][k] != got[n][k]]
                    for n in bad}
            print("CHANGED: " + ", ".join(f"{n} ({' and '.join(w) or 'all'})" for n, w in what.items()),
                  file=sys.stderr)
            return 1
        print("all cases hash as stored")
    return 0


if __name__ == "__main__":
    sys.exit(main())
