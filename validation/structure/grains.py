"""Grains and coexisting phases against OVITO 3.17's grain segmentation.

Run from the repository root (OVITO only here; it is not a beadpress dependency)::

    PYTHONPATH=src nice python validation/structure/grains.py        # writes grains_results.{json,md}

Sections:
  poly      periodic Voronoi polycrystals (tests/structure/polycrystals.py: 3-8 grains, random orientations,
            >= 10,000 beads, 2 % Gaussian noise per component) of FCC, BCC, HCP and cI16 (x = 0.04): number of
            grains found and the fraction of the crystalline beads (as PTM counts them: OVITO's PTM at its default
            RMSD cutoff 0.1; for cI16, which PTM has no template for, PTM without a cutoff) that lie in the found
            grain matched to their true grain (one-to-one matching of found to true grains maximising the
            overlap, scipy's linear_sum_assignment), for beadpress (``identify``) and for OVITO
            (PolyhedralTemplateMatchingModifier with orientations + GrainSegmentationModifier, defaults:
            GraphClusteringAuto, min_grain_size 100, orphan adoption).
  bicrystal the coherent cI16 | BCC bicrystal: verdict, the fraction of each half called by its own class.
  dhcp      ABAC stacking: verdict.
  files     every shipped and validation file: verdict against its long-range-order flag.
"""

from __future__ import annotations

import glob
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "tests", "structure"))
sys.path.insert(0, HERE)

import bench_crystals as B  # noqa: E402
import ovito_ref  # noqa: E402
import polycrystals as P  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402

from beadpress.structure import identify  # noqa: E402
from beadpress.structure.io import read_structure  # noqa: E402

POLY = [  # (name, class, grains, beads, seed)
    ("fcc_4", "fcc", 4, 12000, 1),
    ("fcc_8", "fcc", 8, 24000, 2),
    ("bcc_4", "bcc", 4, 12000, 1),
    ("bcc_6", "bcc", 6, 16000, 3),
    ("hcp_3", "hcp", 3, 12000, 1),
    ("hcp_5", "hcp", 5, 16000, 4),
    ("ci16_4", "ci16", 4, 12000, 1),
    ("ci16_6", "ci16", 6, 16000, 5),
]


def ovito_grains(box, pos, rmsd_cutoff=0.1):
    """(PTM labels (K,), grain ids (K,), -1 = none) from OVITO's PTM + GrainSegmentationModifier (defaults)."""
    from ovito.modifiers import GrainSegmentationModifier, PolyhedralTemplateMatchingModifier
    from ovito.pipeline import Pipeline, StaticSource

    ptm = PolyhedralTemplateMatchingModifier(rmsd_cutoff=rmsd_cutoff, output_orientation=True)
    pipe = Pipeline(source=StaticSource(data=ovito_ref._data(box, pos)))
    pipe.modifiers.append(ptm)
    pipe.modifiers.append(GrainSegmentationModifier())
    out = pipe.compute()
    st = np.asarray(out.particles["Structure Type"])
    labels = np.array([ovito_ref.PTM_NAMES.get(int(s), "other") for s in st])
    return labels, np.asarray(out.particles["Grain"]).astype(int)


def matched_fraction(found, truth, mask) -> float:
    """Fraction of the beads ``mask`` in the found grain matched one-to-one to their true grain."""
    f, t = found[mask], truth[mask]
    nf = f.max() + 1 if (f >= 0).any() else 0
    nt = t.max() + 1
    if nf == 0 or not mask.any():
        return 0.0
    table = np.zeros((nf, nt))
    ok = f >= 0
    np.add.at(table, (f[ok], t[ok]), 1)
    r, c = linear_sum_assignment(-table)
    return float(table[r, c].sum() / mask.sum())


def poly():
    rows = []
    for name, kind, ng, nb, seed in POLY:
        box, pos, truth = P.voronoi(kind, ng, nb, seed=seed)
        t0 = time.perf_counter()
        v = identify(box, pos)
        t_bp = time.perf_counter() - t0
        ptm_lab, og = ovito_grains(box, pos, 0.1)
        ref_lab = ptm_lab
        row = {"case": name, "class": kind, "beads": len(pos), "true_grains": ng, "verdict": v.phase,
               "bp_grains": len(v.grain_table), "seconds_beadpress": round(t_bp, 2)}
        if kind == "ci16":  # no PTM template: PTM without a cutoff (bcc) counts the crystalline beads
            ref_lab, og0 = ovito_grains(box, pos, 0.0)
            row["ovito_grains_nocut"] = int(og0.max() + 1)
        mask = ref_lab != "other"
        row["ptm_crystalline"] = round(float(mask.mean()), 4)
        row["bp_matched"] = round(matched_fraction(v.grain_ids, truth, mask), 4)
        row["ovito_grains"] = int(og.max() + 1)
        row["ovito_matched"] = round(matched_fraction(og, truth, mask), 4)
        if kind == "ci16":
            row["ovito_matched_nocut"] = round(matched_fraction(og0, truth, mask), 4)
        row["bp_fraction"] = round(float(v.fractions[kind]), 4)
        row["grain_table"] = [g.to_dict() for g in v.grain_table]
        print(row["case"], row["verdict"], row["bp_grains"], row["bp_matched"], row["ovito_grains"],
              row["ovito_matched"], flush=True)
        rows.append(row)
    return rows


def bicrystal():
    box, pos, half = P.ci16_bcc_bicrystal()
    v = identify(box, pos)
    lab = v.labels
    out = {"beads": len(pos), "verdict": v.phase, "summary": v.summary(),
           "ci16_half_as_ci16": round(float(np.mean(lab[half == 0] == "ci16")), 4),
           "bcc_half_as_bcc": round(float(np.mean(lab[half == 1] == "bcc")), 4),
           "fractions": {k: round(x, 4) for k, x in v.fractions.items() if x},
           "grains": [g.to_dict() for g in v.grain_table]}
    print(out["summary"], flush=True)
    return out


def dhcp():
    out = []
    for noise in (0.0, 0.02, 0.04):
        box, pos, _ = B.stacking("ABAC" * 4)
        p = B.noisy(box, pos, noise, 1) if noise else pos
        v = identify(box, p)
        out.append({"noise": noise, "beads": len(pos), "verdict": v.phase, "space_group": v.space_group,
                    "pearson": v.pearson})
        print("ABAC", noise, v.summary(), flush=True)
    return out


def files():
    paths = sorted(glob.glob(os.path.join(ROOT, "tests/structure/data/*.extxyz"))
                   + glob.glob(os.path.join(ROOT, "validation/yade_reference/*.xyz"))
                   + glob.glob(os.path.join(ROOT, "validation/structure/data/*.extxyz")))
    out = []
    for path in paths:
        box, pos = read_structure(path)
        v = identify(box, pos)
        amorph = v.phase.startswith("amorphous")
        out.append({"file": os.path.relpath(path, ROOT), "beads": len(pos), "verdict": v.phase,
                    "long_range_order": v.long_range_order, "bragg_order": v.bragg_order,
                    "grains": len(v.grain_table), "consistent": bool(amorph != v.long_range_order)})
        print(out[-1], flush=True)
    return out


def markdown(res) -> str:
    lines = ["| case | beads | true grains | beadpress verdict | beadpress grains | OVITO grains | PTM crystalline | "
             "beadpress matched | OVITO matched |", "|---|---|---|---|---|---|---|---|---|"]
    for r in res["poly"]:
        og, om = str(r["ovito_grains"]), f"{r['ovito_matched']:.3f}"
        if "ovito_grains_nocut" in r:
            og += f" ({r['ovito_grains_nocut']} without PTM cutoff)"
            om += f" ({r['ovito_matched_nocut']:.3f})"
        lines.append(f"| {r['case']} | {r['beads']} | {r['true_grains']} | {r['verdict']} | {r['bp_grains']} | "
                     f"{og} | {r['ptm_crystalline']:.3f} | {r['bp_matched']:.3f} | {om} |")
    b = res["bicrystal"]
    lines += ["", f"cI16 | BCC bicrystal ({b['beads']} beads): {b['summary']}; cI16 half called cI16: "
              f"{b['ci16_half_as_ci16']:.3f}, BCC half called bcc: {b['bcc_half_as_bcc']:.3f}.", ""]
    lines += ["| ABAC stack noise | beads | verdict | space group | Pearson |", "|---|---|---|---|---|"]
    for r in res["dhcp"]:
        lines.append(f"| {100 * r['noise']:.0f} % | {r['beads']} | {r['verdict']} | {r['space_group']} | "
                     f"{r['pearson']} |")
    lines += ["", "| file | beads | verdict | long_range_order | Bragg order | grains | consistent |",
              "|---|---|---|---|---|---|---|"]
    for r in res["files"]:
        lines.append(f"| {r['file']} | {r['beads']} | {r['verdict']} | {r['long_range_order']} | "
                     f"{r['bragg_order']} | {r['grains']} | {r['consistent']} |")
    return "\n".join(lines) + "\n"


def main():
    only = sys.argv[1:] or ["poly", "bicrystal", "dhcp", "files"]
    res = {}
    out = os.path.join(HERE, "grains_results.json")
    if os.path.exists(out):
        res = json.load(open(out))
    for sec in only:
        res[sec] = globals()[sec]()
    import ovito

    res["ovito"] = ".".join(map(str, ovito.version))
    res["generated"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    with open(out, "w") as f:
        json.dump(res, f, indent=1)
    if all(k in res for k in ("poly", "bicrystal", "dhcp", "files")):
        with open(os.path.join(HERE, "grains_results.md"), "w") as f:
            f.write(markdown(res))


if __name__ == "__main__":
    main()
