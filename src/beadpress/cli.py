"""Command line: ``beadpress run``, ``beadpress identify``, ``beadpress bench``.

Bad input exits with status 2 and a one-line message (no traceback); a numerical blow-up exits with 3; a
file that cannot be written (full disk) with 4; a run that reached loading.max_steps without converging with 5
(its summary.json is written); a run that ends in a state its stability certificate finds unstable
(``loading.on_unstable = "stop"``, or ``max_kicks`` used up) with 6; SIGINT/SIGTERM write a checkpoint and exit
with 128 + signal.
"""

from __future__ import annotations

import sys
from pathlib import Path

# every subcommand's parser scaffolding; re-exported here, where it was first defined
from beadpress.subcommand import OneLineParser, guarded, parse

#: Exit status of ``beadpress run`` when it stopped at loading.max_steps without converging (summary written).
NOT_CONVERGED = 5
#: Exit status of ``beadpress run`` when the final state is unstable (``loading.on_unstable``; summary written).
UNSTABLE = 6


def _cmd_run(args) -> int:
    from beadpress.engine.config import Config

    if args.resume is not None and (args.config or args.set or args.out or args.force or args.start):
        print("beadpress: error: --resume DIR takes no CONFIG, --set, --out, --force or --from (the run "
              "directory's config.toml is used)", file=sys.stderr)
        return 2
    # the config (or the run directory to resume and its config) is checked before the engine (numba) is
    # loaded: bad input answers fast
    cfg = None
    if args.resume is None:
        cfg = Config.from_toml(args.config) if args.config else Config()
        cfg = cfg.with_overrides(args.set or [])
    else:
        from beadpress.engine.rundir import RunDir

        RunDir(args.resume).config()
    from beadpress.engine.simulate import AlreadyComplete, Interrupted, resume, run
    from beadpress.files import OutputError

    # a terminal gets a progress line; a file or pipe (a batch job) log lines every few samples
    progress = False if args.quiet else (True if sys.stderr.isatty() else "log")
    try:
        if cfg is None:
            try:
                res = resume(args.resume, progress=progress)
            except AlreadyComplete as e:
                return _already_complete(e, args.resume, args.json)
        else:
            res = run(cfg, out=args.out, progress=progress, force=args.force, start=args.start, frame=args.frame)
            if res.reused:  # a finished run is never redone without --force (run() said so on stderr)
                if args.json:
                    _print_json(res.summary)
                else:
                    print(human_summary(res.summary, res.outdir, res.config.loading.sigma0))
                return 0
    except Interrupted as e:
        print(f"beadpress: {e}", file=sys.stderr)
        return 128 + e.signum
    except OutputError as e:
        from beadpress.errors import one_line

        print(f"beadpress: error: {one_line(e)}", file=sys.stderr)
        return 4
    s = res.summary
    if args.json:
        _print_json(s)
    else:
        print(human_summary(s, res.outdir, res.config.loading.sigma0))
    if s.get("unstable"):
        st = s.get("stability") or {}
        print(f"beadpress: unstable: the final state has {st.get('negative_modes', '?')} unstable mode(s) "
              f"(lowest eigenvalue {(st.get('lowest') or [float('nan')])[0]:.3g} N/m); see loading.on_unstable",
              file=sys.stderr)
        return UNSTABLE
    if not res.converged:
        print(f"beadpress: not converged: loading.max_steps = {res.config.loading.max_steps} reached "
              f"(unbalanced {s.get('unbalanced', float('nan')):.3g}); summary.json is written; raise "
              f"loading.max_steps and run again with --force for a converged result", file=sys.stderr)
        return NOT_CONVERGED
    return 0


def _already_complete(e, outdir: Path, as_json: bool) -> int:
    """A finished run asked for again: say so, print its summary (JSON or human), exit 0."""
    from beadpress.engine.config import ConfigError
    from beadpress.engine.rundir import RunDir

    print(f"beadpress: {e}", file=sys.stderr)
    rd = RunDir(outdir)
    s = rd.summary()
    try:
        sigma0 = rd.config().loading.sigma0
    except ConfigError:
        sigma0 = None
    print(s.to_json(), end="") if as_json else print(human_summary(s.to_dict(), outdir, sigma0))
    return 0


def _print_json(summary: dict) -> None:
    """Print a run's summary as summary.json holds it."""
    from beadpress.engine.rundir import Summary

    print(Summary.from_dict(summary).to_json(), end="")


def human_summary(s: dict, outdir, sigma0: float | None = None) -> str:
    """A one-screen summary of a run's summary.json dict (``beadpress run`` without ``--json``): at most 16
    lines of at most 80 columns (a long run directory name aside), no Python repr.  ``sigma0`` [Pa] (the
    config's loading.sigma0) puts the largest off-diagonal stress in units of sigma0."""
    from beadpress.engine.stability_cli import certificate_line

    nx, ny, nz = s["cells"]
    st = s.get("stability") or {}
    start = (s.get("start") or {}).get("source")
    what = f"start structure {start}" if start else f"{s['lattice'].upper()} {nx}x{ny}x{nz}"
    kicks = int(s.get("kicks", 0) or 0)
    kick = f", {kicks} kick{'s' if kicks != 1 else ''}" if kicks else ""
    off = [abs(float(v)) for v in s.get("stress_offdiag") or []]
    shear = ""
    if off:
        big = max(off)
        shear = f"{big / sigma0:.2g} sigma0 ({big:.3g} Pa)" if sigma0 else f"{big:.3g} Pa"
    lines = [
        f"{what} ({s['beads']} beads), dsigma/sigma0 = {s['dsigma']:g}, seed {s['seed']}",
        f"  status       {_status_word(s)} after {s['steps']:,} steps{kick}",
        f"  wall time    {s['wall_s']:.1f} s ({s['bead_steps_per_s']:.3g} bead-steps/s, "
        f"{s['threads']} thread{'s' if s['threads'] != 1 else ''})",
        f"  structure    {_tail(s.get('phase') or 'not identified', 64)}",
        *([f"  as stopped   {_as_stopped_line(s['as_stopped'])}"]
          if s.get("as_stopped") and s["as_stopped"]["step"] != s["steps"] else []),
        f"  phi          {s['phi']:.6f}      coordination {s['coordination']:.3f}",
        f"  E per bead   {s['energy_per_bead']:.6g} J   H per bead {s['enthalpy_per_bead']:.6g} J",
        "  stress [Pa]  " + "  ".join(f"{v:.5g}" for v in s["stress"]),
        *([f"  shear        largest |off-diagonal stress| {shear}"] if shear else []),
        "  strain ln    " + "  ".join(f"{v:+.6f}" for v in s["strain"]),
        f"  unbalanced   {s['unbalanced']:.3g}",
    ]
    if "stability" in s:
        lines.append(f"  stability    {certificate_line(st)}")
    fr = s.get("phase_fractions") or {}
    if fr:
        top = [kv for kv in sorted(fr.items(), key=lambda kv: -kv[1]) if kv[1] > 0]
        shown = "  ".join(f"{k} {v:.1%}" for k, v in top[:5])
        lines.append("  classes      " + shown + ("  ..." if len(top) > 5 else ""))
    if outdir is not None:
        lines.append(f"  wrote        {outdir}/")
        lines.append("               (summary.json has every number; --json prints it)")
    return "\n".join(lines)


def _as_stopped_line(a: dict) -> str:
    """Where the controller's test first passed (what YADE reports), when the run went on from there."""
    return _tail(f"step {a['step']:,}: {a.get('phase') or 'not identified'}, phi {a['phi']:.5f}", 64)


def _status_word(s: dict) -> str:
    """The summary's status in a few words (summary.json's ``status`` explains more)."""
    if s.get("converged"):
        return "converged"
    if s.get("unstable"):
        return "UNSTABLE (converged, but the certificate has negative modes)"
    return "NOT converged (loading.max_steps reached)"


def _tail(text, limit: int) -> str:
    """``text`` cut from the left to ``limit`` characters (a path's end is what tells it apart)."""
    text = str(text)
    return text if len(text) <= limit else "..." + text[-(limit - 3):]


def _cmd_identify(argv) -> int:
    from beadpress.structure.cli import main as identify_main

    return identify_main(argv)


def _cmd_bench(args) -> int:
    from beadpress.study.bench import main as bench_main

    return bench_main(args)


#: subcommand -> module whose ``main(argv) -> int`` implements it
_DELEGATED = {"sweep": "beadpress.study.sweep", "phases": "beadpress.study.phases", "status": "beadpress.study.status",
              "figure": "beadpress.study.figures", "render": "beadpress.study.render", "movie": "beadpress.study.movie",
              "reproduce": "beadpress.study.reproduce", "stability": "beadpress.engine.stability_cli",
              "outcomes": "beadpress.study.outcomes"}


def exit_status(e: BaseException):
    """The exit status of an exception that reached the top of a command, or None for one that is a bug
    (re-raised, with its traceback): 4 for an output that cannot be written (OutputError, or an OSError of
    a full disk / file-size limit / read-only file system, also one raised while a library cleaned up after
    it), 3 for a numerical failure, 2 for bad input (every BeadpressError, any other OSError: a name too
    long, a loop of links, no permission; input nested too deep or too large)."""
    from beadpress.errors import BeadpressError
    from beadpress.files import OutputError, write_failure

    if isinstance(e, OutputError) or write_failure(e) is not None:
        return 4
    if type(e).__name__ == "SimulationError":
        return 3
    if isinstance(e, (BeadpressError, OSError, RecursionError, MemoryError)):
        return 2
    if isinstance(e, ValueError) and "integer string conversion" in str(e):  # a number of over 4300 digits
        return 2
    return None


def error_line(prog: str, e: BaseException) -> str:
    """The one line that names what went wrong (``PROG: error: ...``)."""
    from beadpress.errors import BeadpressError, clip, one_line
    from beadpress.files import OutputError, write_failure

    if isinstance(e, (BeadpressError, OutputError)):
        text = str(e)
    elif isinstance(e, OSError) or write_failure(e) is not None:
        os_e = e if isinstance(e, OSError) else write_failure(e)
        where = f" {clip(os_e.filename, 120)!r}" if os_e.filename else ""
        text = f"cannot use{where}: {os_e.strerror or type(os_e).__name__}"
        if write_failure(e) is not None:
            text = f"cannot write{where}: {os_e.strerror}"
    elif isinstance(e, RecursionError):
        text = "input nested too deeply (an array or table thousands of levels deep)"
    elif isinstance(e, MemoryError):
        text = "not enough memory for this input"
    elif isinstance(e, ValueError):
        text = "a number with more than 4300 digits (use a smaller value)"
    else:
        text = f"{type(e).__name__}: {e}"
    prefix = "" if text.startswith(("stopped by", "numerical failure")) else "error: "
    return f"{prog}: {prefix}{one_line(text, 600)}"


def main(argv=None) -> int:
    """``beadpress`` on the command line: the exit status (a closed output pipe, as in ``| head``, is 141 with
    no traceback).  The error boundary of every command: an exception that reaches here is one line on stderr
    and its :func:`exit_status` (a bug, which has none, keeps its traceback)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    prog = f"beadpress {argv[0]}" if argv and (argv[0] in _DELEGATED or argv[0] == "identify") \
        else "beadpress"
    try:
        return _main(argv)
    except BrokenPipeError:
        import os

        # the reader went away: say nothing more (Python would complain again when flushing stdout at exit)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        status = exit_status(e)
        if status is None:
            raise
        print(error_line(prog, e), file=sys.stderr)
        return status


def _main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["--version"], ["-V"]):
        from beadpress import __version__

        print(f"beadpress {__version__}")
        return 0
    if argv and argv[0] == "identify":
        return _cmd_identify(argv[1:])
    if argv and argv[0] in _DELEGATED:
        # subcommands with their own parser: module.main(argv) -> exit status
        import importlib

        return importlib.import_module(_DELEGATED[argv[0]]).main(argv[1:])
    p = OneLineParser(prog="beadpress", description="Compress periodic crystals of frictionless Hertzian beads.")
    p.add_argument("-V", "--version", action="store_true", help="print the version and exit")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=OneLineParser)
    r = sub.add_parser("run", help="run one compression (default: BCC 4x4x4, hydrostatic, 1e-3 Y)")
    r.add_argument("config", nargs="?", help="TOML config file ([packing] [material] [loading] [output] [engine])")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a config key")
    r.add_argument("--out", type=Path, help="run directory (default runs/<lattice>_<cells>_ds<dsigma>_seed<seed>)")
    r.add_argument("--quiet", action="store_true", help="no progress line (terminal) or log lines (file, pipe)")
    r.add_argument("--json", action="store_true", help="print summary.json instead of the human summary")
    r.add_argument("--resume", type=Path, metavar="DIR",
                   help="continue the killed or interrupted run in DIR from its checkpoint")
    r.add_argument("--force", action="store_true",
                   help="redo the run even if the output directory holds it finished")
    r.add_argument("--from", dest="start", type=Path, metavar="FILE",
                   help="start from this structure (extended XYZ, LAMMPS dump, GSD, or a run directory's final "
                        "state) instead of the lattice; strains are measured from its cell")
    r.add_argument("--frame", type=int, default=-1, metavar="K", help="frame of --from FILE (default -1: last)")
    sub.add_parser("identify", help="identify the crystal structure of particle files (see identify --help)")
    sub.add_parser("sweep", help="run a grid of runs on Dask (see sweep --help)")
    sub.add_parser("phases", help="energy, enthalpy and density of the ideal reference crystals at sigma0")
    sub.add_parser("status", help="state of a run or sweep directory")
    sub.add_parser("figure", help="figures of a sweep or run (size-sweep, evolution, stress-sweep)")
    sub.add_parser("render", help="picture of a packing coloured by structure or speed")
    sub.add_parser("movie", help="movie of a run's trajectory")
    sub.add_parser("reproduce", help="run the whole study and write figures and report.md")
    sub.add_parser("outcomes", help="outcome probabilities of a seed sweep, with Wilson 95 %% intervals")
    sub.add_parser("stability", help="stability certificate of a packing at the goal stress (see stability --help)")
    b = sub.add_parser("bench", help="bead-steps/s of the real run loop for BCC N x N x N")
    b.add_argument("--sizes", default="4,8,16,30", help="comma-separated N (default 4,8,16,30)")
    b.add_argument("--steps", type=int, default=0, help="steps per size (default: scaled to ~5 s per size)")
    b.add_argument("--threads", type=int, default=0, help="threads (0: all cores)")
    b.add_argument("--json", type=Path, help="write the results as a JSON list")
    b.add_argument("--skip-cold-start", action="store_true", help="do not measure the cold-start compile time")
    b.add_argument("--study", action="store_true", help="profile a slice of the study instead: per run, bead-steps, "
                   "wall and core-seconds split into kernel, certificate, identification, I/O, rest; efficiency")
    b.add_argument("--large", action="store_true",
                   help="with --study: a larger slice (up to BCC 30^3; about an hour on 2 cores)")
    args, rc = parse(p, argv)
    if args is None:
        return rc
    # imported only now: --help and usage errors answer without loading numba (nor do bad configs: _cmd_run)
    from beadpress.errors import ConfigError, SimulationError

    command = _cmd_run if args.cmd == "run" else _cmd_bench
    return guarded("beadpress", lambda: command(args), {ConfigError: (2, "error: "), SimulationError: (3, "")})


if __name__ == "__main__":
    raise SystemExit(main())
