"""The whole study in one command: ``beadpress reproduce [--quick] [--out DIR] [--workers N] [--scheduler ADDR]``.

Runs the sweeps of ``beadpress/study/paper/`` (``--quick``: its ``quick/``, a subset that finishes in a
few minutes on two cores; ``--sweeps DIR`` any directory with the same files), then writes

* ``DIR/sweeps/<size|stress|seeds|evolution>/`` -- the sweep directories (resumable: rerunning the command
  only runs what is missing);
* ``DIR/figures/`` -- size-sweep, stress-sweep and evolution figures (PNG and PDF), renders of the
  evolution run's final state coloured by structure class and by speed, its movie (``evolution.mp4``);
* ``DIR/phases.txt`` -- the reference-crystal table of ``beadpress phases``;
* ``DIR/report.md`` -- outcome tables per N, per dsigma and per seed ensemble, with the figures embedded and
  the wall time of every step.

Sweep files: ``size.toml`` (SC and BCC against N), ``stress.toml`` (BCC against dsigma), ``evolution.toml``
(one run with trajectory frames) and, optional, ``seeds.toml`` (ensembles over the perturbation seed).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path

from beadpress.errors import BeadpressError

SWEEPS = ("size", "stress", "seeds", "evolution")
REQUIRED = ("size", "stress", "evolution")


class ReproduceError(BeadpressError, ValueError):
    """Unusable input (one-line message)."""


def default_sweeps(quick: bool) -> Path:
    root = Path(__file__).resolve().parent / "paper"  # package data: a wheel has it too
    return root / "quick" if quick else root


def _fmt(v, spec=".4f"):
    try:
        if v != v:  # NaN
            return "–"
        return format(v, spec)
    except (TypeError, ValueError):
        return str(v)


def _md_table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def size_table(df) -> str:
    rows = []
    for n in sorted(df["N"].dropna().unique()):
        row = [int(n)]
        for lat in ("sc", "bcc"):
            d = df[(df["lattice"] == lat) & (df["N"] == n)]
            if d.empty:
                row += ["–"] * 5
                continue
            r = d.iloc[0]
            if r["status"] != "done":
                row += [r["status"]] + ["–"] * 4
                continue
            row += [r["phase"] or "–", _fmt(r["phi"]), _fmt(r["E/E0"]), _fmt(r["H/H0"]),
                    "yes" if r["converged"] else "no"]
        rows.append(row)
    return _md_table(["N", "SC verdict", "SC φ", "SC E/E0", "SC H/H0", "SC conv.", "BCC verdict", "BCC φ",
                      "BCC E/E0", "BCC H/H0", "BCC conv."], rows)


def stress_table(df) -> str:
    rows = []
    for _, r in df.sort_values("dsigma").iterrows():
        if r["status"] != "done":
            rows.append([_fmt(r["dsigma"], "g"), r["status"]] + ["–"] * 7)
            continue
        rows.append([_fmt(r["dsigma"], "g"), r["phase"] or "–", _fmt(r["phi"]), _fmt(r["E/E0"]), _fmt(r["H/H0"]),
                     _fmt(r["ex"], "+.4f"), _fmt(r["ey"], "+.4f"), _fmt(r["ez"], "+.4f"), int(r["steps"])])
    return _md_table(["Δσ0/σ0", "verdict", "φ", "E/E0", "H/H0", "ln(Lx/Lx0)", "ln(Ly/Ly0)", "ln(Lz/Lz0)", "steps"],
                     rows)


def seeds_table(df) -> str:
    rows = []
    for (lat, n), g in df.groupby(["lattice", "N"]):
        d = g[g["status"] == "done"]
        counts = d["phase"].replace("", "–").value_counts()
        rows.append([lat.upper(), int(n), len(g), "; ".join(f"{k} ×{v}" for k, v in counts.items()),
                     f"{d['phi'].mean():.4f} ± {d['phi'].std(ddof=0):.4f}" if len(d) else "–",
                     f"{d['H/H0'].mean():.4f} ± {d['H/H0'].std(ddof=0):.4f}" if len(d) else "–"])
    return _md_table(["lattice", "N", "runs", "verdicts", "φ (mean ± sd)", "H/H0 (mean ± sd)"], rows)


def reproduce(out, quick=False, sweeps=None, workers=None, scheduler=None, progress=False, log=print) -> dict:
    """Run everything; returns {"report": Path, "wall_s": float, "steps": {name: seconds}}."""
    from beadpress.study import figures, movie, render
    from beadpress.study import phases as bph
    from beadpress.study import sweep as bsw

    src = Path(sweeps) if sweeps else default_sweeps(quick)
    files = {n: src / f"{n}.toml" for n in SWEEPS if (src / f"{n}.toml").exists()}
    missing = [n for n in REQUIRED if n not in files]
    if missing:
        raise ReproduceError(f"sweep directory {str(src)!r} lacks {', '.join(m + '.toml' for m in missing)}")
    for f in files.values():  # validate every sweep file before running anything
        try:
            bsw.expand(bsw.load_sweep(f))
        except bsw.SweepError as e:
            raise ReproduceError(f"{f}: {e}") from None
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ReproduceError(f"--out {str(out)!r} exists and is not a directory")
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    timing, info = {}, {}
    stack = contextlib.ExitStack()
    if scheduler is None and workers != 0:
        # one cluster for all the sweeps (each sweep connects to it by address)
        nw = workers or max(1, os.cpu_count() or 1)
        client = stack.enter_context(bsw.dask_client(nw))
        scheduler = client.scheduler_info()["address"]
        info["workers"] = nw
    try:
        results = {}
        for n, f in files.items():
            log(f"sweep {n}: {f}")
            t0 = time.perf_counter()
            r = bsw.run_sweep(f, out=out / "sweeps" / n, workers=workers, scheduler=scheduler, progress=progress)
            timing[f"sweep {n}"] = time.perf_counter() - t0
            info[n] = {"points": r["points"], "ran": r["ran"], "failed": r["failed"],
                       "run_wall_s": float(r["table"]["wall_s"].fillna(0).sum())}
            results[n] = r["table"]
    finally:
        stack.close()
    written = []

    def step(name, fn):
        t0 = time.perf_counter()
        try:
            fn()
        except (figures.FigureError, render.RenderError) as e:
            log(f"{name}: skipped ({e})")
            info.setdefault("skipped", []).append(f"{name}: {e}")
        timing[name] = time.perf_counter() - t0

    def fig(kind, src_, stem):
        f = figures.KINDS[kind](src_)
        for ext in ("png", "pdf"):
            written.append(figures.save(f, figdir / f"{stem}.{ext}"))
        import matplotlib.pyplot as plt

        plt.close(f)

    ev = results["evolution"]
    ev_done = ev[ev["status"] == "done"]
    ev_run = out / "sweeps" / "evolution" / "runs" / str(ev_done.iloc[0]["name"]) if len(ev_done) else None
    step("figure size-sweep", lambda: fig("size-sweep", out / "sweeps" / "size", "size-sweep"))
    step("figure stress-sweep", lambda: fig("stress-sweep", out / "sweeps" / "stress", "stress-sweep"))
    if ev_run is not None:
        step("figure evolution", lambda: fig("evolution", ev_run, "evolution"))

        def renders():
            import matplotlib.pyplot as plt

            for colour in ("class", "speed"):
                f = render.render(ev_run / "final.extxyz", colour=colour)
                written.append(figures.save(f, figdir / f"render-{colour}.png"))
                plt.close(f)

        step("renders", renders)
        step("movie", lambda: movie.make_movie(ev_run, figdir / "evolution.mp4", colour="class"))
    t0 = time.perf_counter()
    from beadpress.engine.config import Config

    base = Config()
    refs = bph.table(base.loading.sigma0)
    phases_txt = bph.format_table(refs)
    (out / "phases.txt").write_text(phases_txt + "\n")
    timing["phases"] = time.perf_counter() - t0
    wall = time.perf_counter() - t_all
    report = _report(out, quick, src, results, timing, info, phases_txt, wall, ev_run)
    (out / "report.md").write_text(report)
    return {"report": out / "report.md", "wall_s": wall, "steps": timing, "info": info, "results": results}


def _report(out, quick, src, results, timing, info, phases_txt, wall, ev_run) -> str:
    import platform

    mode = "quick subset" if quick else ("full study" if src == default_sweeps(False) else "custom sweeps")
    lines = [f"# beadpress reproduction report ({mode})", ""]
    lines += [f"Sweep files: `{src}`.  Machine: {platform.node()} ({os.cpu_count()} cores), "
              f"{info.get('workers', 'given scheduler / serial')} Dask workers.  Total wall time: "
              f"**{wall:.0f} s** ({wall / 60:.1f} min).", ""]
    lines += ["| step | wall time [s] | runs (run now / total, failed) | summed run wall time [s] |",
              "|---|---|---|---|"]
    for k, v in timing.items():
        n = k.split(" ", 1)[-1]
        extra = ""
        if k.startswith("sweep ") and n in info:
            i = info[n]
            extra = f"{i['ran']} / {i['points']}, {len(i['failed'])} | {i['run_wall_s']:.0f}"
        else:
            extra = " | "
        lines.append(f"| {k} | {v:.1f} | {extra} |")
    lines += ["", "E0, H0, φ0: the ideal initial crystal compressed to the same goal stress without collapsing "
              "(solved exactly, `beadpress phases`).  Verdicts from `beadpress.structure`.", ""]
    lines += ["## Outcomes against cell size N (hydrostatic σ0)", "", size_table(results["size"]), "",
              "![size sweep](figures/size-sweep.png)", ""]
    lines += ["## Outcomes against Δσ0/σ0", "", stress_table(results["stress"]), "",
              "Rigid-bead Bain path (BCC → FCC): L/L0 − 1 = +√6/2 − 1 = +0.2247 along the reduced stress "
              "(ln = +0.2027), √3/2 − 1 = −0.1340 across (ln = −0.1438).", "",
              "![stress sweep](figures/stress-sweep.png)", ""]
    if "seeds" in results:
        lines += ["## Ensembles over the perturbation seed", "", seeds_table(results["seeds"]), ""]
    if ev_run is not None:
        lines += [f"## Evolution of one run (`{ev_run.relative_to(out)}`)", "", "![evolution](figures/evolution.png)",
                  "", "Final state, beads at 50 % radius, by structure class and by speed:", "",
                  "![render class](figures/render-class.png) ![render speed](figures/render-speed.png)", "",
                  "Movie: [figures/evolution.mp4](figures/evolution.mp4)", ""]
    lines += ["## Reference crystals at σ0 (`beadpress phases`)", "", "```", phases_txt, "```", ""]
    if info.get("skipped"):
        lines += ["## Skipped", ""] + [f"- {s}" for s in info["skipped"]] + [""]
    return "\n".join(lines)


def main(argv=None) -> int:
    from beadpress.cli import OneLineParser, parse

    argv = list(sys.argv[1:] if argv is None else argv)
    p = OneLineParser(prog="beadpress reproduce", description="Run the study's sweeps; write figures, renders, "
                                                              "a movie and report.md.")
    p.add_argument("--quick", action="store_true", help="the quick subset (a few minutes on two cores)")
    p.add_argument("--out", type=Path, help="output directory (default reproduce-quick or reproduce)")
    p.add_argument("--sweeps", type=Path, help="directory of size/stress/seeds/evolution.toml (default: the packaged "
                                                "beadpress/study/paper)")
    p.add_argument("--workers", type=int, help="local Dask workers (default: cores; 0: serial)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="existing Dask scheduler")
    args, rc = parse(p, argv)
    if args is None:
        return rc
    out = args.out or Path("reproduce-quick" if args.quick else "reproduce")

    def log(msg):
        print(f"beadpress reproduce: {msg}", file=sys.stderr)

    from beadpress.study.sweep import SweepError

    try:
        if args.workers is not None and args.workers < 0:
            raise ReproduceError(f"--workers {args.workers}: must be >= 0")
        r = reproduce(out, quick=args.quick, sweeps=args.sweeps, workers=args.workers, scheduler=args.scheduler,
                      progress=sys.stderr.isatty(), log=log)
    except (ReproduceError, SweepError) as e:
        print(f"beadpress reproduce: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("beadpress reproduce: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    print(f"wrote {r['report']} in {r['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
