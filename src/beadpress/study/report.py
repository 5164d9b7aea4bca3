"""``report.md`` of ``beadpress reproduce``, written as a short paper.

Sections, in order: **Findings** (whether the study's published outcomes are reproduced, point by point
summarised, each with the probability over seeds and its Wilson 95 % interval), **Method** (protocol, seeds,
engine version), **Figures** (numbered, with captions), **Point by point** (the published outcomes, one
reading per published point), **Tables** (outcomes and means against N, against Δσ0/σ0, per seed
ensemble; structure along the deviatoric trajectories; the reference crystals), **Timing and provenance**,
and last **Limitations**.

A published point is *reproduced* when beadpress gives its outcome a probability P >= 0.5 over the seeds,
*partly* when 0 < P < 0.5, *not reproduced* when no seed gives it.  Each (sweep, lattice, point) is read
once, under the most specific published statement that names it (a list of values before "even N",
before "all N" or a range), so no point is counted twice.
"""

from __future__ import annotations

import math
import os
import platform
from pathlib import Path

from beadpress.study.published import PUBLISHED, SWEEPS, default_sweeps

#: a published outcome is reproduced at a point when P >= this, partly when 0 < P < this
AGREES = 0.5


# ------------------------------------------------------------------------------- the tables
def replace_block(doc, tag: str, name: str, text: str) -> None:
    """Rewrite, in the markdown file ``doc``, the text between ``<!-- tag:name -->`` and ``<!-- /tag:name -->``
    with ``text``: how the scripts of ``benchmarks/`` and ``validation/`` render their stored results into docs/."""
    doc = Path(doc)
    s = doc.read_text()
    start, end = f"<!-- {tag}:{name} -->", f"<!-- /{tag}:{name} -->"
    i, j = s.index(start) + len(start), s.index(end)
    doc.write_text(s[:i] + "\n" + text + "\n" + s[j:])


def table_main(argv, description: str, source: str, tag: str, table) -> int:
    """The command line of a script that renders a stored result as a markdown table: ``SOURCE`` (a path; the
    argument is named ``source``), printed as ``table(path)``, or with ``--docs DOC NAME`` written into DOC's
    block ``tag:NAME`` (:func:`replace_block`).  Returns the exit status."""
    import argparse

    ap = argparse.ArgumentParser(description=description)
    ap.add_argument(source, type=Path)
    ap.add_argument("--docs", nargs=2, metavar=("DOC", "NAME"))
    a = ap.parse_args(argv)
    emit(table(getattr(a, source)), a.docs, tag)
    return 0


def emit(text: str, docs, tag: str) -> None:
    """A rendered table printed, or with ``docs`` = (DOC, NAME) written into DOC's block ``tag:NAME``
    (:func:`replace_block`): the ``--docs DOC NAME`` option of the table scripts."""
    if docs:
        replace_block(docs[0], tag, docs[1], text)
    else:
        print(text)


def _fmt(v, spec=".4f"):
    try:
        if isinstance(v, float) and math.isnan(v):
            return "–"
        return format(v, spec)
    except (TypeError, ValueError):
        return str(v)


def _md_table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _outcome_cell(groups, **key) -> str:
    gs = [g for g in groups if all(_same(g.key.get(k), v) for k, v in key.items())]
    if not gs or not sum(g.n for g in gs):
        return "–"
    g = gs[0]
    return "; ".join(f"{o.outcome} {o.count}/{g.n}" for o in g.outcomes)


def _same(a, b) -> bool:
    from beadpress.study.outcomes import _same as same

    return same(a, b)


def _pm(d, col, spec=".4f") -> str:
    v = d[col].astype(float).dropna()
    if not len(v):
        return "–"
    sd_spec = spec.lstrip("+")
    return f"{v.mean():{spec}} ± {v.std(ddof=1):{sd_spec}}" if len(v) > 1 else f"{v.iloc[0]:{spec}}"


def size_table(df) -> str:
    """Per N and lattice: the outcomes over the seeds (k/n), mean ± sd of phi and H/H0."""
    from beadpress.study import outcomes as bo

    groups = bo.table(df, by=["lattice", "N"])
    done = df[df["status"] == "done"]
    rows = []
    for n in sorted(df["N"].dropna().unique()):
        row = [int(n)]
        for lat in ("sc", "bcc"):
            d = done[(done["lattice"] == lat) & (done["N"] == n)]
            row += [_outcome_cell(groups, lattice=lat, N=n), _pm(d, "phi"), _pm(d, "H/H0")]
        rows.append(row)
    return _md_table(["N", "SC outcomes (k/n seeds)", "SC φ", "SC H/H0", "BCC outcomes (k/n seeds)", "BCC φ",
                      "BCC H/H0"], rows)


def stress_table(df) -> str:
    """Per dsigma: the outcomes over the seeds, mean ± sd of phi, E/E0, H/H0 and the log strains."""
    from beadpress.study import outcomes as bo

    groups = bo.table(df, by=["dsigma"])
    done = df[df["status"] == "done"]
    rows = []
    for ds in sorted(df["dsigma"].unique()):
        d = done[done["dsigma"] == ds]
        rows.append([_fmt(ds, "g"), _outcome_cell(groups, dsigma=ds), _pm(d, "phi"), _pm(d, "E/E0", ".3f"),
                     _pm(d, "H/H0"), _pm(d, "ex", "+.4f"), _pm(d, "ey", "+.4f"), _pm(d, "ez", "+.4f"),
                     f"{int(d['steps'].mean())}" if len(d) else "–"])
    return _md_table(["Δσ0/σ0", "outcomes (k/n seeds)", "φ", "E/E0", "H/H0", "ln(Lx/Lx0)", "ln(Ly/Ly0)",
                      "ln(Lz/Lz0)", "mean steps"], rows)


def seeds_table(df) -> str:
    from beadpress.study import outcomes as bo

    return bo.format_markdown(bo.table(df, by=["lattice", "N"]))


def passage_table(items) -> str:
    rows = []
    for row, p, st in sorted(items, key=lambda t: (float(t[0]["dsigma"]), str(t[0]["name"]))):
        seed = row.get("packing.seed", "–")
        way = ("yes" if p["passed"] else
               (f"no (max cI16 fraction {p['max_via']:.2f})" if p["ends_in_to"] else
                "– (does not end in FCC)"))
        rows.append([_fmt(row["dsigma"], "g"), seed, row["phase"] or "–", len(st),
                     f"{p['max_via']:.2f} (t = {p['time_max_via']:.3g} s)", p["final_dominant"],
                     f"{p['final_to']:.2f}", way])
    return _md_table(["Δσ0/σ0", "seed", "verdict", "frames", "max cI16 fraction before the end", "final dominant",
                      "final FCC fraction", "through cI16 on the way to FCC"], rows)


def provenance_lines(results: dict) -> list:
    """The report's provenance section: this process's versions and machine, and every distinct
    (version, commit, numba) that made the runs (the ``prov_*`` columns of the results tables)."""
    from beadpress.provenance import provenance

    p = provenance(None)
    commit = p["commit"] or "unknown: not a git checkout"
    out = ["## Provenance", "", f"Report written {p['date']} by beadpress {p['beadpress']} (commit {commit}), "
           f"Python {p['python']}, numpy {p['numpy']}, numba {p['numba']}, on {p['cpu']} ({p['system']}).", ""]
    cols = ["prov_beadpress", "prov_commit", "prov_numba", "prov_cpu", "threads"]
    made = set()
    for df in results.values():
        if df is not None and all(c in df for c in cols[:3]):
            # str() of each value: a missing one (no git checkout: commit None, NaN in the table) prints as such
            made |= {tuple("-" if v is None or v != v or v == "" else str(v) for v in r)
                     for r in df[[c for c in cols if c in df]].itertuples(index=False)}
    if made:
        out += ["Runs made by (version, commit, numba, CPU, threads):", ""]
        out += [f"- {', '.join(m)}" for m in sorted(made)] + [""]
    return out


def _specificity(values) -> int:
    """Order of precedence of a PUBLISHED entry's values: explicit lists first, then "even", then the rest."""
    if isinstance(values, (list, tuple)):
        return 0
    return 1 if values == "even" else 2


def published_rows(results) -> tuple:
    """([row dict], [names of points not run]) of the study's published outcomes
    (:data:`beadpress.study.published.PUBLISHED`), one row per published point: point, published outcome,
    reading, k, n, p, ci, most probable outcome here, its count, extra (means of the matching runs where the
    statement quotes a number), verdict ("yes", "partly", "no")."""
    from beadpress.study import outcomes as bo

    rows, missing, seen = [], [], set()
    for sweep, lat, col, values, pub, how, match in sorted(PUBLISHED, key=lambda e: _specificity(e[3])):
        df = results.get(sweep)
        if df is None:
            continue
        groups = bo.table(df, by=["lattice", col])
        have = sorted({float(g.key[col]) for g in groups if g.key["lattice"] == lat and g.n})
        if values == "even":
            pts = [v for v in have if v % 2 == 0]
        elif values == "all":
            pts = have
        elif isinstance(values, str) and values.startswith("≥"):
            pts = [v for v in have if v >= float(values[1:]) - 1e-12]
        else:
            pts = [float(v) for v in values]
        for v in pts:
            if (sweep, lat, v) in seen:  # read already under a more specific statement
                continue
            seen.add((sweep, lat, v))
            if col == "N":
                pname = f"{lat.upper()} {int(v)}³"
            else:
                ns = sorted({int(n) for n in df.loc[df["lattice"] == lat, "N"].dropna()})
                pname = f"{lat.upper()} {'/'.join(map(str, ns))}³ Δσ0/σ0 = {v:g}"
            r = bo.probability(groups, match, lattice=lat, **{col: v})
            if r is None:
                missing.append(pname)
                continue
            k, n, p, ci = r
            g = next(g for g in groups if g.key["lattice"] == lat and _same(g.key[col], v))
            top = g.outcomes[0]
            d = df[(df["status"] == "done") & (df["lattice"] == lat) & (df[col].astype(float) == v)]
            d = d[[match(o) for o in bo.outcome_labels(d)]] if len(d) else d
            extra = ""
            if len(d) and ("E" in pub or "φ" in pub):
                extra = f"φ {_pm(d, 'phi')}, E/E0 {_pm(d, 'E/E0', '.3f')}"
            verdict = "yes" if p >= AGREES else ("partly" if k else "no")
            rows.append(dict(point=pname, published=pub, reading=how, k=k, n=n, p=p, ci=ci, top=top.outcome,
                             top_count=top.count, extra=extra, verdict=verdict, sweep=sweep))
    return rows, missing


def published_table(results) -> tuple:
    """(markdown table of :func:`published_rows`, [points not run])."""
    rows, missing = published_rows(results)
    body = [[r["point"], r["published"], r["reading"], f"{r['k']}/{r['n']}",
             f"{r['p']:.2f} [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}]" + (f"; those: {r['extra']}" if r["extra"] else ""),
             f"{r['top']} ({r['top_count']}/{r['n']})", r["verdict"]] for r in rows]
    table = _md_table(["point", "published outcome", "read here as", "k/n", "P (Wilson 95 %)",
                       "most probable here", "agrees (P ≥ 0.5)"], body)
    return table, missing


#: the protocols the comparison is read under: (column title, results key, verdict)
PROTOCOLS = (("default protocol, certified", "size", "certified"),
             ("YADE's protocol, as-stopped", "size-yade", "as-stopped"),
             ("YADE's protocol, certified", "size-yade", "certified"))


def protocol_rows(results) -> tuple:
    """([(point, published outcome, {column title: row of :func:`published_rows` or None})], {column title:
    (points reproduced, points with data)}) of the published size points under each protocol and verdict of
    :data:`PROTOCOLS` that ``results`` has (``size-yade``: :file:`beadpress/study/paper/size-yade.toml`)."""
    from beadpress.study import outcomes as bo

    cols = {}
    for title, key, verdict in PROTOCOLS:
        if key not in results:
            continue
        try:
            df = bo.as_verdict(results[key], verdict)
        except bo.OutcomesError:  # a table made before the as-stopped state was recorded
            continue
        cols[title] = {r["point"]: r for r in published_rows({"size": df})[0]}
    order = []
    for rows in cols.values():
        order += [p for p in rows if p not in order]
    table = []
    for point in order:
        pub = next(rows[point]["published"] for rows in cols.values() if point in rows)
        table.append((point, pub, {t: rows.get(point) for t, rows in cols.items()}))
    score = {t: (sum(r["verdict"] == "yes" for r in rows.values()), len(rows)) for t, rows in cols.items()}
    return table, score


def protocol_table(results) -> str | None:
    """Markdown: each published size point with its probability under each protocol and verdict
    (:func:`protocol_rows`); None unless ``results`` has a second protocol (``size-yade``)."""
    if "size-yade" not in results:
        return None
    table, score = protocol_rows(results)
    titles = list(score)

    def cell(r):
        return "–" if r is None else f"{r['k']}/{r['n']} ({r['p']:.2f}){' ✓' if r['verdict'] == 'yes' else ''}"

    body = [[point, pub] + [cell(cols[t]) for t in titles] for point, pub, cols in table]
    body.append(["**reproduced (P ≥ 0.5)**", ""] + [f"**{score[t][0]} of {score[t][1]}**" for t in titles])
    return _md_table(["point", "published outcome"] + titles, body)


def _p(r) -> str:
    return f"P = {r['p']:.2f} [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}], {r['k']}/{r['n']}"


def findings(rows, missing, series=None) -> list:
    """The Findings section: the overall answer first, then per published statement what holds and what
    does not, with probabilities."""
    yes = [r for r in rows if r["verdict"] == "yes"]
    part = [r for r in rows if r["verdict"] == "partly"]
    no = [r for r in rows if r["verdict"] == "no"]
    n = len(rows)
    out = ["## Findings", ""]
    if not n:
        out += ["No published point was run here, so nothing can be said about the study from this report.", ""]
        return out
    whole = ("The study is reproduced at every point run here" if len(yes) == n else
             "The study is not reproduced at any point run here" if not yes else
             f"The study is reproduced at {len(yes)} of the {n} published points run here")
    out += [f"**{whole}** ({len(yes)} reproduced with P ≥ {AGREES:g}, {len(part)} partly, {len(no)} not; P is the "
            "fraction of perturbation seeds that end in the published outcome, with its Wilson 95 % interval"
            + (f"; {len(missing)} published points not run" if missing else "") + ").", ""]
    by_pub: dict = {}
    for r in rows:
        by_pub.setdefault((r["sweep"], r["published"]), []).append(r)
    for (_, pub), rs in by_pub.items():
        ok = [r for r in rs if r["verdict"] == "yes"]
        word = "holds" if len(ok) == len(rs) else ("does not hold" if not any(r["k"] for r in rs) else
                                                  f"holds at {len(ok)} of {len(rs)} points")
        pts = "; ".join(f"{r['point']}: {_p(r)}" + ("" if r["verdict"] == "yes" else f", here mostly {r['top']}")
                        for r in rs)
        out.append(f"- *{pub}* ({rs[0]['reading']}) **{word}** — {pts}.")
    out.append("")
    items = (series or {}).get("stress", [])
    if items:
        n_fcc = sum(1 for _, p, _ in items if p["ends_in_to"])
        n_pass = sum(1 for _, p, _ in items if p["passed"])
        out += [f"- Deviatoric runs: {n_pass} of the {n_fcc} that end in FCC passed through cI16 on the way "
                f"({len(items)} runs with trajectory frames).", ""]
    return out


def method(out, mode, src, results, info, wall) -> list:
    """The Method section: protocol (from a run's config.toml), seeds per point, engine and machine."""
    from beadpress.engine.config import Config, ConfigError
    from beadpress.engine.rundir import CONFIG
    from beadpress.provenance import provenance
    from beadpress.study.sweep import run_dir

    cfg = None
    for n in ("size", "stress", "seeds", "evolution"):
        df = results.get(n)
        if df is None or not len(df):
            continue
        for name in df["name"]:
            f = run_dir(Path(out) / "sweeps" / n, name) / CONFIG
            if f.exists():
                try:
                    cfg = Config.from_toml(f)
                    break
                except ConfigError:
                    continue
        if cfg is not None:
            break
    cfg = cfg or Config()
    p, ld, m = cfg.packing, cfg.loading, cfg.material
    from beadpress.study import outcomes as bo

    per_point = [g.n for n_, df in results.items() if n_ != "evolution" and df is not None and len(df)
                 for g in bo.table(df) if g.n]
    lo, hi = (min(per_point), max(per_point)) if per_point else (0, 0)
    seeds_txt = f"{lo}" if lo == hi else f"{lo} to {hi}"
    pv = provenance(None)
    workers = f"{info['workers']} Dask workers" if "workers" in info else "serial or on a given Dask scheduler"
    total_runs = sum(i["points"] for k, i in info.items() if isinstance(i, dict) and "points" in i)
    return ["## Method", "",
            (f"Sweeps: the {mode} (`{src}`), {total_runs} runs.  Each run compresses a periodic crystal of "
             f"frictionless Hertzian beads (R = {m.radius:g} m, Young's modulus {m.young:g} Pa, Poisson ratio "
             f"{m.poisson:g}, density {m.density:g} kg/m³) perturbed by a seeded uniform displacement of "
             f"{p.perturbation:g} R, with a PeriTriaxController (strain rate at most {ld.max_strain_rate:g} /s, "
             f"local damping {ld.damping:g}, time step {ld.dt_factor:g} of the P-wave step) to σ0 = "
             f"{ld.sigma0:g} Pa on y and z and (1 − Δσ0/σ0) σ0 on x, until the stress is within "
             f"{ld.rel_stress_tol:g} σ0 and the unbalanced force below {ld.max_unbalanced:g}; a converged state "
             f"is certified by the lowest eigenvalues of its enthalpy Hessian (an unstable one is kicked along "
             f"its softest mode, at most {ld.max_kicks} times)."),
            "",
            (f"Every point is an ensemble over the perturbation seed ({seeds_txt} finished runs per point); "
             "outcomes are the verdicts "
             "of `beadpress.structure` (per-bead classes, grains, symmetry), counted as k/n and given as "
             "probabilities with Wilson 95 % intervals; φ, E/E0, H/H0 are means ± sample sd over the seeds, "
             "E0, H0, φ0 those of the ideal initial crystal at the same stress (`beadpress phases`).  Strains are "
             "log strains ln(L/L0)."),
            "",
            (f"Engine: beadpress {pv['beadpress']} (commit {pv['commit'] or 'unknown'}), numba {pv['numba']}, "
             f"on {platform.node()} ({os.cpu_count()} cores, {workers}); total wall time {wall:.0f} s."),
            ""]


#: figure file -> (title, caption) in the report's order (alt texts: :data:`ALT`)
FIGURES = [
    ("outcome-map-size", "Outcomes against cell size",
     "Probability of each outcome over the seeds against N, one panel per initial lattice; the number above a bar "
     "is the count of finished runs, the error bar the Wilson 95 % interval of the bottom segment's outcome."),
    ("size-sweep", "Energy, enthalpy and density against cell size",
     "E/E0, H/H0 and φ against N for SC and BCC (mean ± sd over the seeds; markers: single runs by verdict; "
     "dotted: the ideal crystals)."),
    ("outcome-map-stress", "Outcomes against the deviatoric load",
     "Probability of each outcome over the seeds against Δσ0/σ0 (colours as in every figure: one per outcome)."),
    ("stress-sweep", "The deviatoric sweep",
     "E/E0, principal log strains and φ against Δσ0/σ0 (mean ± sd over the seeds), with the rigid-bead Bain "
     "path strains, and φ(t) of every run coloured by Δσ0/σ0."),
    ("evolution-deviatoric", "One deviatoric run over time",
     "Energy, principal stresses, φ, log strains and the per-bead structure fractions against time."),
    ("render-class-deviatoric", "That run's initial and final state",
     "Beads at 50 % radius in a slab one bead diameter thick, coloured by structure class, paler with depth."),
    ("outcome-map-seeds", "Seed ensembles", "Outcome probabilities of the seed ensembles."),
    ("evolution", "The example transformation over time",
     "Energy, principal stresses, φ, log strains and structure fractions of the evolution run."),
    ("render-class", "Its initial and final state by structure class",
     "Periodic images drawn on every side; the depth cue's legend is below the panels."),
    ("render-speed", "Its initial and final state by non-affine speed",
     "|v − ε̇x|: the velocity relative to the cell's homogeneous deformation."),
]


#: figure file -> its image's alt text
ALT = {"outcome-map-size": "outcome map, size", "size-sweep": "size sweep", "outcome-map-stress": "outcome map, stress",
       "stress-sweep": "stress sweep", "evolution-deviatoric": "evolution, deviatoric",
       "render-class-deviatoric": "render, deviatoric", "outcome-map-seeds": "outcome map, seeds",
       "evolution": "evolution", "render-class": "render class", "render-speed": "render speed"}


def figures_section(out) -> list:
    lines, k = ["## Figures", ""], 0
    figdir = Path(out) / "figures"
    for stem, title, caption in FIGURES:
        if not (figdir / f"{stem}.png").exists():
            continue
        k += 1
        lines += [f"![{ALT.get(stem, title)}](figures/{stem}.png)", "", f"*Figure {k}. {title}.* {caption}", ""]
    if (figdir / "evolution.mp4").exists():
        lines += ["Movie of the evolution run: [figures/evolution.mp4](figures/evolution.mp4).", ""]
    return lines


def limitations(quick, rows, missing, info, results) -> list:
    """The Limitations section (the report's last)."""
    ns = sorted({int(n) for df in results.values() if df is not None and "N" in df for n in df["N"].dropna()})
    widest = max((r["ci"][1] - r["ci"][0] for r in rows), default=0.0)
    out = ["## Limitations", ""]
    if quick:
        out.append(f"- This is the quick subset (N ≤ {max(ns) if ns else '?'}): most published points are not run "
                   "here, and a few seeds per point give wide intervals.")
    out.append(f"- Probabilities rest on few seeds per point: the widest Wilson 95 % interval here spans "
               f"{widest:.2f}; a point read as reproduced (P ≥ {AGREES:g}) may not be at more seeds.")
    out.append("- A published statement is read here as a condition on the structure verdict (the \"read here "
               "as\" column): a point can disagree because of that reading, not of the physics.")
    out.append("- Randomness enters through the initial perturbation seed only, at one protocol (strain-rate cap, "
               "damping, tolerances of the Method); outcomes near a transition may depend on the protocol, "
               "which is not varied here.")
    out.append("- The deviatoric part of the goal is a dead load at the present volume in the stability "
               "certificate; it differs from the Cauchy-stress goal at second order in the deviatoric strain.")
    if missing:
        out.append(f"- Not run here (no finished runs): {', '.join(missing)}.")
    for s in info.get("skipped", []):
        out.append(f"- Skipped: {s}.")
    failed = sum(len(i.get("failed", [])) for i in info.values() if isinstance(i, dict))
    if failed:
        out.append(f"- {failed} runs failed and are not counted.")
    out.append("")
    return out


def write(out, quick, src, results, timing, info, phases_txt, wall, ev_run, series, dev_run) -> str:
    """The text of report.md (see the module docstring)."""
    from beadpress.study import structure_timeseries as sts

    mode = "quick subset" if quick else ("full study" if src == default_sweeps(False) else "custom sweeps")
    rows, missing = published_rows(results)
    lines = [f"# Does beadpress reproduce the study? ({mode})", ""]
    lines += findings(rows, missing, series)
    lines += method(out, mode, src, results, info, wall)
    lines += figures_section(out)
    lines += ["## Comparison with the study's published outcomes", "",
              "Point by point, one reading per published point (the most specific statement that names it):", ""]
    table, _ = published_table(results)
    lines += [table, ""]
    if missing:
        lines += [f"Not run here (no finished runs): {', '.join(missing)}.", ""]
    ptable = protocol_table(results)
    if ptable:
        lines += ["### The size sweep under YADE's own protocol", "",
                  ("The same published points under the protocol that reproduces YADE case by case (exact lattice, "
                   "YADE's integrator-splitting residues, 0.1/s; `size-yade.toml`), read at the state where YADE's "
                   "controller stops (*as-stopped*: what the paper tabulated) and after an unstable stop is followed "
                   "down (*certified*), beside the default protocol.  k/n (P); ✓: P ≥ 0.5."), "", ptable, ""]
    lines += ["## Tables", "", "### Outcomes against cell size N (hydrostatic σ0)", "", size_table(results["size"]),
              "", "### Outcomes against Δσ0/σ0", "", stress_table(results["stress"]), "",
              ("Rigid-bead Bain path (BCC → FCC): ln(L/L0) = ln(√6/2) = +0.2027 along the reduced stress, "
               "ln(√3/2) = −0.1438 across."), ""]
    items = series.get("stress", [])
    if items:
        lines += ["### Structure along the trajectory of every deviatoric run", "",
                  (f"Class fractions of every trajectory frame (`structure_timeseries.csv` in each run directory).  "
                   f"A run *passed through cI16 on the way to FCC* when at least "
                   f"{100 * sts.PASSAGE_THRESHOLD:.0f} % of its beads were cI16 in a frame before the last and its "
                   "last frame is FCC (its final verdict names fcc)."), "", passage_table(items), ""]
    if dev_run is not None:
        lines += [f"The deviatoric run of Figures on its own: `{dev_run.relative_to(out)}`.", ""]
    if "seeds" in results:
        lines += ["### Ensembles over the perturbation seed", "", seeds_table(results["seeds"]), ""]
    if ev_run is not None:
        lines += [f"The evolution run: `{ev_run.relative_to(out)}`.", ""]
    lines += ["### Reference crystals at σ0 (`beadpress phases`)", "", "```", phases_txt, "```", ""]
    lines += ["## Timing and provenance", ""]
    total_runs = sum(i["points"] for n, i in info.items() if n in SWEEPS)
    core_s = sum(i["run_wall_s"] for n, i in info.items() if n in SWEEPS)
    cpu_s = sum(i.get("run_cpu_s", 0.0) for n, i in info.items() if n in SWEEPS)
    cpu_runs = sum(i.get("cpu_runs", 0) for n, i in info.items() if n in SWEEPS)
    lines += [(f"Total wall time: **{wall:.0f} s** ({wall / 60:.1f} min); {total_runs} runs, summed run wall time "
               f"{core_s:.0f} s ({core_s / 3600:.2f} core-hours, one thread per run); summed run CPU time "
               f"{cpu_s:.0f} s ({cpu_s / 3600:.2f} core-hours, of the {cpu_runs} runs that record it: the runs' "
               "own core-seconds, which on a shared machine are what they cost, where wall time also counts "
               "other processes' turns)."), "",
              "| step | wall time [s] | runs (run now / total, failed) | summed run wall time [s] | "
              "summed run CPU time [s] |",
              "|---|---|---|---|---|"]
    for k, v in timing.items():
        n = k.split(" ", 1)[-1]
        if k.startswith("sweep ") and n in info:
            i = info[n]
            extra = (f"{i['ran']} / {i['points']}, {len(i['failed'])} | {i['run_wall_s']:.0f} | "
                     f"{i.get('run_cpu_s', 0.0):.0f}")
        else:
            extra = " | | "
        lines.append(f"| {k} | {v:.1f} | {extra} |")
    lines.append("")
    lines += ["#" + ln if ln.startswith("## ") else ln for ln in provenance_lines(results)]
    lines += limitations(quick, rows, missing, info, results)
    return "\n".join(lines)
