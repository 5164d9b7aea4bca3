"""The cap window where the as-stopped verdict of BCC N^3 depends on N (docs/reproduction.md).

    python validation/cap_crossover.py run 0.40,0.41,0.42,0.425,0.43,0.435,0.44 3,4,5,6,7,8,9,10,11,12
    python validation/cap_crossover.py table        # the markdown table of docs/reproduction.md

Under examples/protocols/yade.toml (YADE's splitting residues, deterministic), for each strain-rate cap and
cell: where the controller's test first passed -- "BCC" (the ideal, unstable lattice, phi < 0.72), "cI16"
(phi > 0.734), the phi of another collapse product, or none (no pass within 60 000 steps) -- and its step.
``run`` stores the rows in validation/cap_crossover.json with the engine's version and commit.
"""

import json
import sys
from pathlib import Path

OUT = Path(__file__).with_name("cap_crossover.json")


def run(rates, cells):
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import run as brun
    from beadpress.provenance import provenance

    rows = []
    for rate in rates:
        for n in cells:
            cfg = Config.from_toml(Path(__file__).parents[1] / "examples" / "protocols" / "yade.toml").with_overrides(
                [f"packing.cells={n}", f"loading.max_strain_rate={rate}", "output.stability=false",
                 "loading.max_steps=60000"])
            a = brun(cfg, write=False).summary["as_stopped"]
            rows.append(dict(rate=rate, N=n, step=a and a["step"], phi=a and a["phi"]))
            print(json.dumps(rows[-1]), flush=True)
    OUT.write_text(json.dumps(dict(provenance=provenance(1), rows=rows), indent=1) + "\n")


def _what(r) -> str:
    if r["phi"] is None:
        return f"{r['N']} (no pass)"
    return str(r["N"]) if r["phi"] > 0.734 else f"{r['N']} (φ {r['phi']:.3f})"


def table() -> str:
    data = json.loads(OUT.read_text())
    prov = data["provenance"]
    lines = ["| cap [1/s] | stop on ideal BCC | collapse before the test passes (cI16 unless φ given) |",
             "|---|---|---|"]
    for rate in sorted({r["rate"] for r in data["rows"]}):
        rs = [r for r in data["rows"] if r["rate"] == rate]
        bcc = [str(r["N"]) for r in rs if r["phi"] is not None and r["phi"] < 0.72]
        rest = [_what(r) for r in rs if r["phi"] is None or r["phi"] >= 0.72]
        lines.append(f"| {rate:g} | {', '.join(bcc) or '–'} | {', '.join(rest) or '–'} |")
    lines.append(f"\n(beadpress {prov.get('beadpress')}, commit {str(prov.get('commit'))[:7]}, {prov.get('date')})")
    return "\n".join(lines)


if __name__ == "__main__":
    if sys.argv[1:2] == ["run"]:
        run([float(x) for x in sys.argv[2].split(",")], [int(x) for x in sys.argv[3].split(",")])
    else:
        print(table())
