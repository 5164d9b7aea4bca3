"""The protocol map: which loading protocol gives which of the study's published outcomes.

    beadpress reproduce --protocols [--quick] [--out DIR] [--only cap,cap-sc,...] [--workers N] [--no-run]

The published table (:data:`beadpress.study.published.PUBLISHED`) was made with one protocol the paper does
not state (strain-rate cap, symmetry breaking, sigma0 / Y, stop rule).  The sweeps of
``beadpress/study/paper/protocols/`` vary those axes one plane at a time (``cap``: the cap under YADE's own
symmetry breaking; ``seed``: the amplitude of a seeded initial perturbation at two caps; ``stiffness``:
sigma0 / Y; ``stress``: the 12^3 deviatoric sweep; ``-sc``: the simple-cubic cells), each point an ensemble
of 5 seeds.  For every protocol (a sweep and a value of its protocol columns) and every published point the
map gives the probability P that the protocol produces the published outcome, under each of the two
verdicts (:data:`beadpress.study.outcomes.VERDICTS`): **as-stopped** -- where the controller's test first
passed, what YADE reports and the paper tabulated -- and **certified** -- after an unstable stop was
followed down.

Writes ``DIR/protocol_map.md`` (the per-protocol score: published points with P >= 0.5 of those with data,
and the point-by-point table), ``DIR/protocol_map.csv`` (one row per protocol, point and verdict) and
``DIR/figures/protocol_map.png|pdf`` (the heat map: points down, protocols across, one panel per verdict).
Sweeps resume: rerunning runs only what is missing; ``--no-run`` maps whatever the sweep directories hold
(a partial sweep included, its missing runs counted).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from beadpress.errors import BeadpressError

#: the sweep files of the map, in paper/protocols/
FILES = ("cap", "cap-sc", "seed", "seed-sc", "stiffness", "stress")
#: the columns that name a protocol, and how a label shows them
PROTOCOL_COLUMNS = {"loading.max_strain_rate": "cap {:g}/s", "packing.perturbation": "A {:g} R",
                    "loading.sigma0": "σ0 {:.0e} Pa", "packing.noise_model": "{}"}
#: the symmetry breaking of each sweep, where its files fix it
BREAKING = {"cap": "YADE splitting", "cap-sc": "YADE splitting", "stiffness": "YADE splitting",
            "stress": "YADE splitting", "seed": "initial", "seed-sc": "initial"}


class ProtocolMapError(BeadpressError, ValueError):
    """Unusable input (one-line message)."""


def sweep_files(quick: bool = False) -> dict:
    """{name: path} of the packaged protocol sweeps (``quick``: their subsets in protocols/quick/)."""
    root = Path(__file__).resolve().parent / "paper" / "protocols"
    root = root / "quick" if quick else root
    return {n: root / f"{n}.toml" for n in FILES}


def points():
    """The published points the map can hold: (kind, lattice, column, value, published, match) for BCC
    N = 2..12, SC N = 2..8 and the deviatoric points, from :data:`beadpress.study.published.PUBLISHED`."""
    from beadpress.study.published import PUBLISHED

    out = []
    for kind, lat, col, values, pub, _how, match in PUBLISHED:
        if kind == "size":
            top = 12 if lat == "bcc" else 8
            every = range(2, top + 1)
            if values == "even":
                vals = [n for n in every if n % 2 == 0]
            elif values == "all":
                vals = list(every)
            else:
                vals = [v for v in values if v <= top]
            out += [("size", lat, "N", float(v), pub, match) for v in vals]
        else:
            out.append(("stress", lat, col, values, pub, match))
    return out


def _label(name: str, key: dict) -> str:
    parts = [BREAKING.get(name.split(":")[0], name)]
    for col, fmt in PROTOCOL_COLUMNS.items():
        if col in key and key[col] == key[col]:  # not NaN
            parts.append(fmt.format(key[col]))
    return ", ".join(parts)


def agreement(tables: dict, verdict: str = "certified"):
    """pandas DataFrame, one row per (protocol, published point) with data: protocol, sweep, point,
    published, k, n, p, lo, hi (Wilson 95 %), missing (runs not finished in that cell), verdict, and most:
    the most frequent outcome there with its count ("defect-free cI16 (3/5)"; "" without runs), what the
    protocol gives where it does not give the published one."""
    import pandas as pd

    from beadpress.study import outcomes as bo

    rows = []
    for name, df in tables.items():
        if df is None or not len(df):
            continue
        df = bo.as_verdict(df, verdict)
        kind = "stress" if name.startswith("stress") else "size"
        pcols = [c for c in PROTOCOL_COLUMNS if c in df.columns]  # grid keys: varied or not, they name it
        by = pcols + ["lattice", "N" if kind == "size" else "dsigma"]
        groups = bo.table(df, by=by)
        for k_, lat, col, value, pub, match in points():
            if k_ != kind:
                continue
            for g in groups:
                if g.key["lattice"] != lat:
                    continue
                v = float(g.key[col])
                if kind == "size" and v != value:
                    continue
                if kind == "stress" and not _in(value, v):
                    continue
                k = sum(o.count for o in g.outcomes if match(o.outcome))
                n = g.n
                lo, hi = bo.wilson(k, n) if n else (math.nan, math.nan)
                pkey = {c: g.key[c] for c in pcols}
                if kind == "size":
                    pname = f"{lat.upper()} {int(v)}³"
                else:
                    ns = "/".join(str(int(n)) for n in sorted(df["N"].dropna().unique()))
                    pname = f"{lat.upper()} {ns}³ Δσ0/σ0 {v:g}"
                top = g.outcomes[0] if g.outcomes else None  # outcomes come most frequent first
                most = f"{top.outcome} ({top.count}/{n})" if top is not None else ""
                rows.append(dict(protocol=_label(name, pkey), sweep=name, point=pname, published=pub, k=k, n=n,
                                 p=k / n if n else math.nan, lo=lo, hi=hi, missing=g.missing + g.failed,
                                 verdict=verdict, most=most))
    return pd.DataFrame(rows, columns=["protocol", "sweep", "point", "published", "k", "n", "p", "lo", "hi",
                                       "missing", "verdict", "most"])


def _in(values, v: float) -> bool:
    if isinstance(values, str) and values.startswith("≥"):
        return v >= float(values[1:]) - 1e-12
    return any(abs(v - float(x)) < 1e-12 for x in values)


def scores(agree) -> list:
    """[(protocol, verdict, reproduced, with data)] : published points with P >= 0.5, best first."""
    out = []
    for (prot, verdict), g in agree.groupby(["protocol", "verdict"], sort=False):
        d = g[g["n"] > 0]
        out.append((prot, verdict, int((d["p"] >= 0.5).sum()), len(d)))
    return sorted(out, key=lambda r: (r[1], -(r[2] / r[3] if r[3] else 0), r[0]))


def heatmap(agree, path=None):
    """The heat map (matplotlib Figure): published points down, protocols across, P as colour, one panel
    per verdict present; cells without data are left white."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if not len(agree):
        raise ProtocolMapError("no protocol-map results to draw (run the sweeps first)")
    verdicts = [v for v in ("as-stopped", "certified") if v in set(agree["verdict"])]
    pts = sorted(dict.fromkeys(f"{p} — {pub}" for p, pub in zip(agree["point"], agree["published"])), key=_order)
    prots = list(dict.fromkeys(agree["protocol"]))
    fig, axes = plt.subplots(1, len(verdicts), figsize=(2.2 + 0.55 * len(prots) * len(verdicts),
                                                         1.5 + 0.24 * len(pts)), squeeze=False,
                             constrained_layout=True)
    for ax, verdict in zip(axes[0], verdicts):
        m = np.full((len(pts), len(prots)), np.nan)
        d = agree[agree["verdict"] == verdict]
        for _, r in d.iterrows():
            if r["n"]:
                m[pts.index(f"{r['point']} — {r['published']}"), prots.index(r["protocol"])] = r["p"]
        im = ax.imshow(m, vmin=0, vmax=1, cmap="viridis", aspect="auto", interpolation="nearest")
        ax.set_xticks(range(len(prots)), prots, rotation=70, ha="right", fontsize=7)
        ax.set_yticks(range(len(pts)), pts if ax is axes[0][0] else [""] * len(pts), fontsize=7)
        ax.set_title(f"{verdict} verdict", fontsize=9)
    fig.colorbar(im, ax=list(axes[0]), shrink=0.6, label="P(published outcome), over seeds")
    if path is not None:
        fig.savefig(path, dpi=150)
    return fig


def _order(label: str):
    """Sort key of a heat-map row "BCC 3³ — stays BCC": BCC before SC, sizes before the deviatoric points,
    then by N or dsigma, then the published text."""
    import re

    point, _, pub = label.partition(" — ")
    lat = point.split()[0]
    nums = [float(x) for x in re.findall(r"[-+]?\d*\.?\d+(?:e[-+]?\d+)?", point.replace("³", " "))]
    stress = "Δσ0" in point
    return (lat != "BCC", stress, nums[-1] if stress else nums[0], pub)


def markdown(agree) -> str:
    """The score table and the point-by-point table (P with its Wilson interval, per protocol)."""
    lines = ["| protocol | verdict | published points reproduced (P ≥ 0.5) |", "|---|---|---|"]
    for prot, verdict, k, n in scores(agree):
        lines.append(f"| {prot} | {verdict} | {k}/{n} |")
    lines += ["", "| point | published | protocol | verdict | k/n | P [95 %] | most frequent here | runs missing |",
              "|---|---|---|---|---|---|---|---|"]
    for _, r in agree.sort_values(["point", "protocol", "verdict"]).iterrows():
        p = "–" if not r["n"] else f"{r['p']:.2f} [{r['lo']:.2f}, {r['hi']:.2f}]"
        lines.append(f"| {r['point']} | {r['published']} | {r['protocol']} | {r['verdict']} | {r['k']}/{r['n']} | "
                     f"{p} | {r['most']} | {r['missing']} |")
    return "\n".join(lines)


def tables_of(out, quick: bool = False) -> dict:
    """{name: results DataFrame} of the protocol sweeps under ``out/sweeps`` (a partial sweep's table is
    made from its run directories)."""
    from beadpress.study import sweep as bsw

    tables = {}
    for name, f in sweep_files(quick).items():
        d = Path(out) / "sweeps" / name
        if not (d / bsw.SWEEP_FILE).exists():
            continue
        pts = bsw.expand(bsw.load_sweep(f))
        tables[name] = bsw.results_table(d, pts)
    return tables


def run(out, only=None, workers=None, scheduler=None, progress=False, log=print, execute=True,
        quick: bool = False) -> dict:
    """Run (or resume) the protocol sweeps ``only`` (default all) into ``out/sweeps``, then write the map;
    returns {"tables", "agreement", "written"}."""
    import pandas as pd

    from beadpress import files as bfiles
    from beadpress.study import sweep as bsw

    out = Path(out)
    names = list(only) if only else list(FILES)
    bad = [n for n in names if n not in FILES]
    if bad:
        raise ProtocolMapError(f"--only {bad[0]!r}: must be among {', '.join(FILES)}")
    if execute:
        for n in names:
            log(f"protocol sweep {n}")
            bsw.run_sweep(sweep_files(quick)[n], out=out / "sweeps" / n, workers=workers, scheduler=scheduler,
                          progress=progress, log=log)
    tables = tables_of(out, quick)
    agree = pd.concat([agreement(tables, v) for v in ("as-stopped", "certified")], ignore_index=True)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    written = []
    if len(agree):
        fig = heatmap(agree)
        for ext in ("png", "pdf"):
            p = out / "figures" / f"protocol_map.{ext}"
            with bfiles.atomic_path(p) as tmp:
                fig.savefig(tmp, dpi=150, format=ext)
            written.append(p)
        import matplotlib.pyplot as plt

        plt.close(fig)
    with bfiles.atomic_path(out / "protocol_map.csv") as tmp:
        agree.to_csv(tmp, index=False)
    made = sorted({str(c)[:7] for df in tables.values() for c in df.get("prov_commit", []) if c})
    head = (f"# Protocol map\n\nRuns made by beadpress commits {', '.join(made) or '?'} (engine and structure "
            "classifier of those commits: the verdicts are their labels).\n\n")
    bfiles.atomic_write(out / "protocol_map.md", head + markdown(agree) + "\n")
    written += [out / "protocol_map.csv", out / "protocol_map.md"]
    return {"tables": tables, "agreement": agree, "written": written}


def main(argv=None) -> int:
    from beadpress.study.sweep import SweepError
    from beadpress.subcommand import OneLineParser, guarded, parse

    p = OneLineParser(prog="beadpress reproduce --protocols",
                      description="The protocol map: which protocol gives which published outcome.")
    p.add_argument("--out", type=Path, help="output directory (default reproduce-protocols[-quick])")
    p.add_argument("--quick", action="store_true", help="the subsets in paper/protocols/quick/ (under an hour)")
    p.add_argument("--only", help=f"comma-separated sweeps among {', '.join(FILES)} (default: all)")
    p.add_argument("--workers", type=int, help="local Dask workers (default: cores; 0: serial)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="existing Dask scheduler")
    p.add_argument("--no-run", action="store_true", help="map what the sweep directories hold; run nothing")
    args, rc = parse(p, argv)
    if args is None:
        return rc

    def go() -> int:
        only = [s.strip() for s in args.only.split(",")] if args.only else None
        out = args.out or Path("reproduce-protocols-quick" if args.quick else "reproduce-protocols")
        r = run(out, only=only, quick=args.quick, workers=args.workers, scheduler=args.scheduler,
                progress=sys.stderr.isatty(), log=lambda m: print(f"beadpress reproduce: {m}", file=sys.stderr),
                execute=not args.no_run)
        for prot, verdict, k, n in scores(r["agreement"]):
            print(f"{prot:40s} {verdict:10s} {k}/{n} published points")
        print(f"wrote {', '.join(str(w) for w in r['written'])}")
        return 0

    return guarded("beadpress reproduce", go, {ProtocolMapError: (2, "error: "), SweepError: (2, "error: ")})
