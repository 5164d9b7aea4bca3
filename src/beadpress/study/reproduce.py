"""The whole study in one command: ``beadpress reproduce [--quick] [--out DIR] [--workers N] [--scheduler ADDR]``.

Runs the sweeps of ``beadpress/study/paper/`` (``--quick``: its ``quick/``, a subset that finishes in a
few minutes on two cores; ``--sweeps DIR`` any directory with the same files), then writes

* ``DIR/sweeps/<size|stress|seeds|evolution>/`` -- the sweep directories (resumable: rerunning the command
  only runs what is missing);
* ``DIR/figures/`` -- outcome maps (outcome probabilities over seeds against N and against dsigma),
  size-sweep and stress-sweep figures with mean ± sd over seeds, the evolution figure with its structure
  fractions, renders of the evolution run's initial and final state coloured by structure class and by
  non-affine speed, its movie (``evolution.mp4``) (PNG and PDF);
* ``RUN/structure_timeseries.csv`` for every run with trajectory frames (the stress sweep's and the
  evolution run), :mod:`beadpress.study.structure_timeseries`;
* ``DIR/phases.txt`` -- the reference-crystal table of ``beadpress phases``;
* ``DIR/outcomes.json`` -- the outcome probabilities of every sweep (as ``beadpress outcomes --json``);
* ``DIR/report.md`` -- a short paper (:mod:`beadpress.study.report`): findings first (is each published
  outcome reproduced, with its probability over seeds), method, figures with captions, the point-by-point
  comparison, the tables (per N, per dsigma, per seed ensemble, per deviatoric run whether it passed through
  cI16 on its way to FCC), timing and provenance, limitations last.

Every point of the sweeps is an ensemble over the perturbation seed (``packing.seed`` in ``[grid]``: 5 seeds
in ``beadpress/study/paper/`` and its ``quick/``).

``beadpress reproduce --protocols`` runs the protocol map instead (:mod:`beadpress.study.protocol_map`).

Sweep files: ``size.toml`` (SC and BCC against N), ``stress.toml`` (BCC against dsigma), ``evolution.toml``
(one run with trajectory frames) and, optional, ``seeds.toml`` (ensembles over the perturbation seed) and
``size-yade.toml`` (the size sweep under YADE's own protocol; the report then compares the published points
under both protocols and both verdicts, :func:`beadpress.study.report.protocol_table`).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from pathlib import Path

from beadpress import files as bfiles
from beadpress.errors import BeadpressError
from beadpress.study.published import PUBLISHED, REQUIRED, SWEEPS, default_sweeps  # noqa: F401 (the study's API)
from beadpress.study.report import provenance_lines  # noqa: F401 (the study's API)


class ReproduceError(BeadpressError, ValueError):
    """Unusable input (one-line message)."""


def published_table(results) -> tuple:
    """Markdown table: each published outcome point by point with the probability beadpress gives it, one
    reading per point (:func:`beadpress.study.report.published_table`)."""
    from beadpress.study import report

    return report.published_table(results)


# ------------------------------------------------------------------------------- structure over time
def structure_series(sweep_dir, df, log=print) -> list:
    """Compute structure_timeseries.csv of every finished run of a sweep that has trajectory frames;
    returns [(row, passage dict)] (row: the results row)."""
    from beadpress.engine.rundir import TRAJECTORY
    from beadpress.study import structure_timeseries as sts
    from beadpress.study.sweep import run_dir

    out = []
    for _, row in df[df["status"] == "done"].iterrows():
        rd = run_dir(sweep_dir, row["name"])
        if not (rd / TRAJECTORY).exists():
            continue
        try:
            st = sts.load(rd)
            out.append((row, sts.passage(st, via="ci16", to="fcc", final_phase=row["phase"] or None), st))
        except sts.StructureSeriesError as e:
            log(f"structure time series of {rd.name}: {e}")
    return out


def reproduce(out, quick=False, sweeps=None, workers=None, scheduler=None, progress=False, log=print) -> dict:
    """Run everything; returns {"report": Path, "wall_s": float, "steps": {name: seconds}}."""
    from beadpress.study import figures, movie, render
    from beadpress.study import outcomes as bo
    from beadpress.study import phases as bph
    from beadpress.study import structure_timeseries as sts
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
        client.register_worker_callbacks(bsw._worker_signals)  # a Ctrl-C checkpoints its runs, as in a sweep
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
                       "run_wall_s": float(r["table"]["wall_s"].fillna(0).sum()),
                       # core-seconds: the runs' own CPU time (runs of a version before it was kept have none)
                       "run_cpu_s": float(r["table"]["cpu_s"].fillna(0).sum()),
                       "cpu_runs": int(r["table"]["cpu_s"].notna().sum())}
            results[n] = r["table"]
    finally:
        stack.close()
    written = []

    def step(name, fn):
        t0 = time.perf_counter()
        try:
            fn()
        except (figures.FigureError, render.RenderError, sts.StructureSeriesError) as e:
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
    ev_run = bsw.run_dir(out / "sweeps" / "evolution", ev_done.iloc[0]["name"]) if len(ev_done) else None
    series = {}
    step("structure time series", lambda: series.update(
        stress=structure_series(out / "sweeps" / "stress", results["stress"], log),
        evolution=structure_series(out / "sweeps" / "evolution", ev, log)))
    step("outcomes", lambda: bfiles.atomic_write(out / "outcomes.json", json.dumps(
        {n: [g.to_dict() for g in bo.table(results[n])] for n in results if n != "evolution"}, indent=1) + "\n"))
    step("figure outcome-map size", lambda: fig("outcome-map", out / "sweeps" / "size", "outcome-map-size"))
    step("figure outcome-map stress", lambda: fig("outcome-map", out / "sweeps" / "stress", "outcome-map-stress"))
    if "seeds" in results:
        step("figure outcome-map seeds", lambda: fig("outcome-map", out / "sweeps" / "seeds", "outcome-map-seeds"))
    step("figure size-sweep", lambda: fig("size-sweep", out / "sweeps" / "size", "size-sweep"))
    step("figure stress-sweep", lambda: fig("stress-sweep", out / "sweeps" / "stress", "stress-sweep"))
    dev_run = _deviatoric_example(out, series.get("stress", []))
    if dev_run is not None:
        step("figure evolution (deviatoric)", lambda: fig("evolution", dev_run, "evolution-deviatoric"))
    if ev_run is not None:
        step("figure evolution", lambda: fig("evolution", ev_run, "evolution"))

        def renders():
            import matplotlib.pyplot as plt

            for colour in ("class", "speed"):
                f = render.render(ev_run, colour=colour)
                written.append(figures.save(f, figdir / f"render-{colour}.png"))
                plt.close(f)
            if dev_run is not None:
                f = render.render(dev_run, colour="class")
                written.append(figures.save(f, figdir / "render-class-deviatoric.png"))
                plt.close(f)

        step("renders", renders)
        step("movie", lambda: movie.make_movie(ev_run, figdir / "evolution.mp4", colour="class"))
    t0 = time.perf_counter()
    from beadpress.engine.config import Config

    base = Config()
    refs = bph.table(base.loading.sigma0)
    phases_txt = bph.format_table(refs)
    bfiles.atomic_write(out / "phases.txt", phases_txt + "\n")  # a full disk leaves no partial file
    timing["phases"] = time.perf_counter() - t0
    wall = time.perf_counter() - t_all
    report = _report(out, quick, src, results, timing, info, phases_txt, wall, ev_run, series, dev_run)
    bfiles.atomic_write(out / "report.md", report)
    return {"report": out / "report.md", "wall_s": wall, "steps": timing, "info": info, "results": results}


def _deviatoric_example(out, items):
    """The run directory of the deviatoric run to show over time: the first that passed through cI16 to FCC,
    else the first that ended FCC, else the run of the largest dsigma."""
    if not items:
        return None
    pick = next((it for it in items if it[1]["passed"]), None) or next((it for it in items if it[1]["ends_in_to"]),
                                                                         None)
    if pick is None:
        pick = max(items, key=lambda it: float(it[0]["dsigma"]))
    return out / "sweeps" / "stress" / "runs" / str(pick[0]["name"])


def _report(out, quick, src, results, timing, info, phases_txt, wall, ev_run, series, dev_run) -> str:
    from beadpress.study import report

    return report.write(out, quick, src, results, timing, info, phases_txt, wall, ev_run, series, dev_run)


def main(argv=None) -> int:
    from beadpress.subcommand import OneLineParser, parse

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--protocols" in argv:  # the protocol map is its own part (beadpress.study.protocol_map)
        from beadpress.study import protocol_map

        return protocol_map.main([a for a in argv if a != "--protocols"])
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
