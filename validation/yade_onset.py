"""Collapse onset and as-stopped outcome of BCC N^3 from the exact lattice: beadpress under a round-off model
against YADE 2023.02a (validation/yade_reference: rates 0.1/s in the top folder, 0.3/0.5/1 in rates/).

    python validation/yade_onset.py [--model splitting] [--noise 1] [--out validation/yade_onset_MODEL.json]
    python validation/yade_onset.py --table [--out ...]    # the markdown table of docs/validation.md
    python validation/yade_onset.py --docs docs/validation.md [--out ...]   # rewrite that doc's block

Onset: the first sample from step 1000 on with unbalanced force > 1e-2.  YADE's runs
are deterministic (no perturbation), so one run per case; so is beadpress's splitting model (the ulp and
round-off models are seeded: seed 0).
"""

import argparse
import csv
import json
from pathlib import Path

from beadpress.engine.config import Config
from beadpress.engine.simulate import run

REF = Path(__file__).parent / "yade_reference"


def onset(rows):
    for r in rows:
        if int(float(r["step"])) >= 1000 and float(r["unbalanced"]) > 1e-2:
            return int(float(r["step"]))
    return None


def yade(n, rate):
    f = REF / (f"bcc_N{n}_ds0.json" if rate == 0.1 else f"rates/bcc_N{n}_rate{rate}.json")
    if not f.exists():
        return None
    s = json.loads(f.read_text())
    rows = list(csv.DictReader(Path(str(f) + ".csv").read_text().splitlines()))
    return dict(steps=s["steps"], phi=s["phi"], onset=onset(rows))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="splitting")
    ap.add_argument("--noise", type=float, default=1.0)
    ap.add_argument("--out")
    ap.add_argument("--table", action="store_true", help="print the stored rows as a markdown table")
    ap.add_argument("--docs", metavar="DOC", help="write that table into DOC's yade_onset block")
    a = ap.parse_args()
    a.out = a.out or str(Path(__file__).parent / f"yade_onset_{a.model}.json")
    if a.table or a.docs:
        text = table(json.loads(Path(a.out).read_text()))
        if a.docs:
            from beadpress.study.report import replace_block

            replace_block(a.docs, "yade_onset", a.model, text)
        else:
            print(text)
        return
    cases = [(n, 0.1) for n in range(4, 13)] + [(n, r) for r in (0.3, 0.5, 1.0) for n in (4, 6, 8)]
    out = []
    for n, rate in cases:
        cfg = Config().with_overrides([f"packing.cells={n}", "packing.perturbation=0.0",
                                       f"packing.noise_model='{a.model}'", f"packing.noise={a.noise}",
                                       f"loading.max_strain_rate={rate}", "loading.on_unstable='stop'",
                                       "output.stability=false"])
        r = run(cfg, write=False)
        rows = [{k: str(v) for k, v in s.items()} for s in r.samples]
        st = r.summary["as_stopped"] or {}
        rec = dict(N=n, rate=rate, model=a.model, noise=a.noise, onset=onset(rows), steps=r.summary["steps"],
                   as_stopped_phase=st.get("phase"), as_stopped_phi=st.get("phi"), yade=yade(n, rate))
        print(json.dumps(rec), flush=True)
        out.append(rec)
    from beadpress.provenance import provenance

    Path(a.out).write_text(json.dumps(dict(provenance=provenance(1), rows=out), indent=1) + "\n")


def table(data) -> str:
    """Markdown: per case YADE's and beadpress's onset, their difference and the as-stopped states."""
    lines = ["| BCC N³ | cap [1/s] | YADE onset | beadpress onset | Δ | YADE stop: step, φ | "
             "beadpress as-stopped: step, verdict, φ |", "|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        y = r["yade"] or {}
        on, yo = r["onset"], y.get("onset")
        delta = f"{(on - yo) / yo * 100:+.1f} %" if on and yo else "–"
        lines.append(f"| {r['N']} | {r['rate']:g} | {yo or '–'} | {on or '–'} | {delta} | {y.get('steps')}, "
                     f"{y.get('phi', float('nan')):.5f} | {r['steps']}, {r['as_stopped_phase']}, "
                     f"{r['as_stopped_phi']:.5f} |")
    p = data["provenance"]
    lines.append(f"\n(beadpress {p.get('beadpress')}, commit {str(p.get('commit'))[:7]}, classifier of that "
                 f"commit, {p.get('date')})")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
