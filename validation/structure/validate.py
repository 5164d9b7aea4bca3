"""Validation of beadpress.structure against OVITO 3.17 (PTM, a-CNA) and per-bead truth.

Run from the repository root (OVITO is needed here only; it is not a beadpress dependency)::

    PYTHONPATH=src python validation/structure/validate.py            # everything, writes results.{md,json}
    PYTHONPATH=src python validation/structure/validate.py --only timing

Sections:
  bench    crystals built by ASE / stacking sequences (tests/structure/bench_crystals.py), noise 0-6 % of the
           neighbour distance per component, 3 seeds: per-bead accuracy of beadpress, of PTM (default RMSD
           cutoff 0.1, and without cutoff), beadpress verdicts; fcc/hcp fractions for the stacks.
  products real collapse products (tests/structure/data, validation/yade_reference, validation/structure/data):
           beadpress verdict and class fractions next to PTM's.
  load     the same verdicts with the machine idle and with two busy-looping child processes (both cores).
  timing   read + identify of the 54,000-bead BCC file and of 54,000-bead FCC and HCP cells against OVITO's
           import + PTM, alternated in one invocation.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "tests", "structure"))
sys.path.insert(0, HERE)

import bench_crystals as B
import ovito_ref

from beadpress.structure import identify
from beadpress.structure.io import read_structure

NOISES = (0.0, 0.02, 0.04, 0.06)
SEEDS = (1, 2, 3)
PTM_CLASSES = {"fcc", "hcp", "bcc", "sc"}


def bench():
    rows = []
    cases = [(k, f) for k, f in B.BENCH.items()] + [(k, (lambda k=k: B.faulted(k))) for k in B.SEQUENCES]
    cases.append(("random_packing", lambda: B.random_dense_packing(800, seed=0)))
    for name, build in cases:
        box, pos, truth = build()
        for noise in NOISES:
            acc_bp, acc_ptm, acc_ptm0, verdicts, fr = [], [], [], set(), []
            for seed in SEEDS:
                p = B.noisy(box, pos, noise, seed) if noise else pos
                v = identify(box, p)
                lp = ovito_ref.ptm(box, p)
                lp0 = ovito_ref.ptm(box, p, rmsd_cutoff=0.0)
                acc_bp.append(float(np.mean(v.labels == truth)))
                acc_ptm.append(float(np.mean(lp == truth)))
                acc_ptm0.append(float(np.mean(lp0 == truth)))
                verdicts.add(v.phase)
                fr.append({"bp_fcc": v.fractions["fcc"], "bp_hcp": v.fractions["hcp"],
                           "ptm_fcc": float(np.mean(lp == "fcc")), "ptm_hcp": float(np.mean(lp == "hcp")),
                           "bp_other": v.fractions["other"], "ptm_other": float(np.mean(lp == "other"))})
                if noise == 0:
                    break
            row = {"case": name, "beads": len(pos), "noise": noise, "bp_acc_mean": float(np.mean(acc_bp)),
                   "bp_acc_min": float(np.min(acc_bp)), "ptm_acc_mean": float(np.mean(acc_ptm)),
                   "ptm_nocut_acc_mean": float(np.mean(acc_ptm0)), "verdicts": sorted(verdicts),
                   "truth_fcc": float(np.mean(truth == "fcc")), "truth_hcp": float(np.mean(truth == "hcp"))}
            row.update({k: float(np.mean([f[k] for f in fr])) for k in fr[0]})
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def product_files():
    files = sorted(glob.glob(os.path.join(ROOT, "tests", "structure", "data", "*.extxyz")))
    files += sorted(glob.glob(os.path.join(ROOT, "validation", "yade_reference", "*.xyz")))
    files += sorted(glob.glob(os.path.join(HERE, "data", "*.extxyz")))
    return files


def products():
    rows = []
    for f in product_files():
        box, pos = read_structure(f)
        if len(pos) > 20000:
            continue
        v = identify(box, pos)
        lp = ovito_ref.ptm(box, pos)
        lp0 = ovito_ref.ptm(box, pos, rmsd_cutoff=0.0)
        row = {"file": os.path.relpath(f, ROOT), "beads": len(pos), "verdict": v.phase, "space_group": v.space_group,
               "bp": {k: round(x, 4) for k, x in v.fractions.items() if x > 0},
               "ptm": {k: round(float(np.mean(lp == k)), 4) for k in ("fcc", "hcp", "bcc", "sc", "ico", "other")
                       if np.mean(lp == k) > 0},
               "ptm_nocut": {k: round(float(np.mean(lp0 == k)), 4) for k in ("fcc", "hcp", "bcc", "sc", "ico", "other")
                             if np.mean(lp0 == k) > 0}}
        row["d_fcc"] = abs(v.fractions["fcc"] - float(np.mean(lp == "fcc")))
        row["d_hcp"] = abs(v.fractions["hcp"] - float(np.mean(lp == "hcp")))
        rows.append(row)
        print(json.dumps(row), flush=True)
    ref = {r["file"]: {"beads": r["beads"], "ptm": r["ptm"], "ptm_nocut": r["ptm_nocut"]} for r in rows}
    with open(os.path.join(HERE, "ptm_products.json"), "w") as f:
        json.dump({"generated_by": "validation/structure/validate.py --only products",
                   "ovito": ".".join(map(str, __import__("ovito").version)), "files": ref}, f, indent=1)
    return rows


def _verdicts():
    out = {}
    for f in product_files():
        box, pos = read_structure(f)
        if len(pos) <= 20000:
            out[os.path.relpath(f, ROOT)] = identify(box, pos).phase
    for name in ("hcp", "ci8", "ci16"):
        box, pos, _ = B.BENCH[name]()
        out[name] = identify(box, pos).phase
    box, pos, _ = B.ordered_unknown("tP8")
    out["tP8"] = identify(box, pos).phase
    return out


def load():
    idle = _verdicts()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        time.sleep(1.0)
        busy = _verdicts()
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    rows = [{"case": k, "idle": idle[k], "busy": busy[k], "same": idle[k] == busy[k]} for k in idle]
    for r in rows:
        print(json.dumps(r), flush=True)
    return rows


BIG = os.path.join(ROOT, "validation", "yade_reference", "bcc_N30_ds0_speed1000.json.xyz")


def _close_packed_files(tmp):
    """54,000-bead FCC (30^3 cubic cells) and 55,080-bead HCP cells with 1 % noise (seed 0), written as
    extended XYZ like the engine's frames, for the close-packed timing (the template fits run on every bead)."""
    from beadpress.structure import reference as R

    rng = np.random.default_rng(0)
    out = []
    for name, (box, pos) in (("fcc30_noise1", R.fcc(30)), ("hcp_30x17x27_noise1", R.hcp((30, 17, 27)))):
        pos = pos + rng.normal(0.0, 0.01 * 0.02, pos.shape)
        path = os.path.join(tmp, name + ".extxyz")
        with open(path, "w") as f:
            f.write(f"{len(pos)}\n")
            lx, ly, lz = (float(b) for b in box)
            f.write(f'Lattice="{lx!r} 0 0 0 {ly!r} 0 0 0 {lz!r}" '
                    'Properties=species:S:1:pos:R:3:radius:R:1 pbc="T T T"\n')
            for x, y, z in pos.tolist():
                f.write(f"X {x!r} {y!r} {z!r} 0.01\n")
        out.append(path)
    return out


def timing(paths=None, reps=5):
    """read + identify against OVITO's import + PTM, alternating, on the 54,000-bead BCC file and on
    54,000-bead FCC and HCP cells (1 % noise)."""
    import tempfile

    from ovito.io import import_file
    from ovito.modifiers import PolyhedralTemplateMatchingModifier as PTM

    tmp = tempfile.mkdtemp()
    paths = paths or [BIG, *_close_packed_files(tmp)]
    # warm-up of both on a small file of the same format (numba loads its cached kernels, OVITO its plugins)
    small = os.path.join(ROOT, "validation", "yade_reference", "bcc_N8_ds0.json.xyz")
    identify(*read_structure(small))
    identify(*read_structure(os.path.join(HERE, "data", "bcc10_sigma1e6_final.extxyz")))
    pipe = import_file(small)
    pipe.modifiers.append(PTM())
    pipe.compute()
    rows = []
    names = {1: "fcc", 2: "hcp", 3: "bcc"}
    for path in paths:
        for rep in range(reps):
            for who in (("beadpress", "ovito") if rep % 2 == 0 else ("ovito", "beadpress")):
                t0 = time.perf_counter()
                if who == "beadpress":
                    box, pos = read_structure(path)
                    v = identify(box, pos)
                    what = v.phase
                else:
                    pipe = import_file(path)
                    pipe.modifiers.append(PTM())
                    d = pipe.compute()
                    st = np.asarray(d.particles["Structure Type"])
                    top = int(np.bincount(st).argmax())
                    what = f"PTM {names.get(top, top)} {np.mean(st == top):.4f}"
                dt = time.perf_counter() - t0
                rows.append({"file": os.path.basename(path), "rep": rep, "tool": who, "seconds": dt, "result": what,
                             "load": os.getloadavg()[0]})
                print(json.dumps(rows[-1]), flush=True)
    return rows


def markdown(res) -> str:
    out = []
    if "bench" in res:
        out.append("| case | beads | noise | beadpress per-bead (mean / min of 3 seeds) | PTM (cutoff 0.1) | PTM "
                   "(no cutoff) | beadpress verdicts |")
        out.append("|---|---|---|---|---|---|---|")
        for r in res["bench"]:
            ptm = "n/a (no template)" if r["case"] in ("sh", "ci16", "ci8") else f"{r['ptm_acc_mean']:.3f}"
            ptm0 = "n/a" if r["case"] in ("sh", "ci16", "ci8") else f"{r['ptm_nocut_acc_mean']:.3f}"
            out.append(f"| {r['case']} | {r['beads']} | {100 * r['noise']:.0f} % | {r['bp_acc_mean']:.3f} / "
                       f"{r['bp_acc_min']:.3f} | {ptm} | {ptm0} | {', '.join(r['verdicts'])} |")
        out.append("")
        out.append("| stack | noise | truth fcc / hcp | beadpress fcc / hcp | PTM fcc / hcp |")
        out.append("|---|---|---|---|---|")
        for r in res["bench"]:
            if r["case"] in B.SEQUENCES:
                out.append(f"| {r['case']} | {100 * r['noise']:.0f} % | {r['truth_fcc']:.3f} / {r['truth_hcp']:.3f} | "
                           f"{r['bp_fcc']:.3f} / {r['bp_hcp']:.3f} | {r['ptm_fcc']:.3f} / {r['ptm_hcp']:.3f} |")
        out.append("")
    if "products" in res:
        out.append("| file | beads | beadpress verdict | beadpress fractions | PTM fractions (cutoff 0.1) | PTM "
                   "(no cutoff) | abs diff fcc / hcp to PTM 0.1 |")
        out.append("|---|---|---|---|---|---|---|")
        for r in res["products"]:
            out.append(f"| {r['file']} | {r['beads']} | {r['verdict']} | {r['bp']} | {r['ptm']} | {r['ptm_nocut']} | "
                       f"{r['d_fcc']:.3f} / {r['d_hcp']:.3f} |")
        out.append("")
    if "load" in res:
        out.append("| case | idle | both cores busy | same |")
        out.append("|---|---|---|---|")
        for r in res["load"]:
            out.append(f"| {r['case']} | {r['idle']} | {r['busy']} | {r['same']} |")
        out.append("")
    if "timing" in res:
        out.append("| file | rep | tool | seconds (read + analyse) | result | load average |")
        out.append("|---|---|---|---|---|---|")
        for r in res["timing"]:
            out.append(f"| {r.get('file', '')} | {r['rep']} | {r['tool']} | {r['seconds']:.2f} | {r['result']} "
                       f"| {r['load']:.1f} |")
        out.append("")
        out.append("| file | beadpress median s | OVITO median s | ratio |")
        out.append("|---|---|---|---|")
        for f in dict.fromkeys(r.get("file", "") for r in res["timing"]):
            med = {t: float(np.median([r["seconds"] for r in res["timing"] if r.get("file", "") == f
                                       and r["tool"] == t])) for t in ("beadpress", "ovito")}
            out.append(f"| {f} | {med['beadpress']:.3f} | {med['ovito']:.3f} | {med['beadpress'] / med['ovito']:.2f} |")
        out.append("")
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", default=["bench", "products", "load", "timing"])
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    a = ap.parse_args()
    res = {}
    for sec in a.only:
        res[sec] = globals()[sec]()
    with open(a.out + ".json", "w") as f:
        json.dump(res, f, indent=1)
    with open(a.out + ".md", "w") as f:
        f.write(f"Generated by validation/structure/validate.py on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
                f", OVITO {'.'.join(map(str, __import__('ovito').version))}.\n\n")
        f.write(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
