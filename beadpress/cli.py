"""Command line: ``beadpress run``, ``beadpress identify``, ``beadpress bench``.

Bad input exits with status 2 and a one-line message (no traceback); a numerical blow-up exits with 3; a
file that cannot be written (full disk) with 4; a run that ends in a state its stability certificate finds
unstable (``loading.on_unstable = "stop"``, or ``max_kicks`` used up) with 5; SIGINT/SIGTERM write a
checkpoint and exit with 128 + signal.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr (no usage block) and exit status 2: every subcommand's
    parser."""

    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def parse(parser: argparse.ArgumentParser, argv):
    """``(args, None)``, or ``(None, status)`` when argparse stopped (``--help``: 0, bad arguments: 2), so that
    a subcommand's ``main(argv)`` returns its exit status instead of raising."""
    try:
        return parser.parse_args(argv), None
    except SystemExit as e:
        return None, (int(e.code) if isinstance(e.code, int) else 2)


def _cmd_run(args) -> int:
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import AlreadyComplete, Interrupted, resume, run
    from beadpress.files import OutputError

    progress = sys.stderr.isatty() and not args.quiet
    try:
        if args.resume is not None:
            if args.config or args.set or args.out or args.start:
                print("beadpress: error: --resume DIR takes no CONFIG, --set or --out (the run directory's "
                      "config.toml is used)", file=sys.stderr)
                return 2
            try:
                res = resume(args.resume, progress=progress)
            except AlreadyComplete as e:
                print(f"beadpress: {e}", file=sys.stderr)
                print((args.resume / "summary.json").read_text(), end="")
                return 0
        else:
            cfg = Config.from_toml(args.config) if args.config else Config()
            cfg = cfg.with_overrides(args.set or [])
            res = run(cfg, out=args.out, progress=progress, start=args.start, frame=args.frame)
    except Interrupted as e:
        print(f"beadpress: {e}", file=sys.stderr)
        return 128 + e.signum
    except OutputError as e:
        print(f"beadpress: error: {e}", file=sys.stderr)
        return 4
    s = res.summary
    print(json.dumps(s, indent=2))
    print(f"wrote {res.outdir}/summary.json", file=sys.stderr)
    return 5 if s.get("unstable") else 0  # 5: ended in an unstable state (loading.on_unstable)


def _cmd_identify(argv) -> int:
    from beadpress.structure.cli import main as identify_main

    return identify_main(argv)


def _cmd_bench(args) -> int:
    from beadpress.study.bench import main as bench_main

    return bench_main(args)


#: subcommand -> module whose ``main(argv) -> int`` implements it
_DELEGATED = {"sweep": "beadpress.study.sweep", "phases": "beadpress.study.phases", "status": "beadpress.study.status",
              "figure": "beadpress.study.figures", "render": "beadpress.study.render", "movie": "beadpress.study.movie",
              "reproduce": "beadpress.study.reproduce", "stability": "beadpress.engine.stability"}


def main(argv=None) -> int:
    from beadpress.engine.config import ConfigError
    from beadpress.engine.simulate import SimulationError

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "identify":
        return _cmd_identify(argv[1:])
    if argv and argv[0] in _DELEGATED:
        # subcommands with their own parser: module.main(argv) -> exit status
        import importlib

        return importlib.import_module(_DELEGATED[argv[0]]).main(argv[1:])
    p = OneLineParser(prog="beadpress", description="Compress periodic crystals of frictionless Hertzian beads.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=OneLineParser)
    r = sub.add_parser("run", help="run one compression (default: BCC 4x4x4, hydrostatic, 1e-3 Y)")
    r.add_argument("config", nargs="?", help="TOML config file ([packing] [material] [loading] [output] [engine])")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a config key")
    r.add_argument("--out", type=Path, help="run directory (default runs/<lattice>_<cells>_ds<dsigma>_seed<seed>)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--resume", type=Path, metavar="DIR",
                   help="continue the killed or interrupted run in DIR from its checkpoint")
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
    sub.add_parser("stability", help="stability certificate of a packing at the goal stress (see stability --help)")
    b = sub.add_parser("bench", help="bead-steps/s of the real run loop for BCC N x N x N")
    b.add_argument("--sizes", default="4,8,16,30", help="comma-separated N (default 4,8,16,30)")
    b.add_argument("--steps", type=int, default=0, help="steps per size (default: scaled to ~5 s per size)")
    b.add_argument("--threads", type=int, default=0, help="threads (0: all cores)")
    b.add_argument("--json", type=Path, help="write the results as a JSON list")
    b.add_argument("--skip-cold-start", action="store_true", help="do not measure the cold-start compile time")
    args = p.parse_args(argv)
    try:
        if args.cmd == "run":
            return _cmd_run(args)
        if args.cmd == "bench":
            return _cmd_bench(args)
    except ConfigError as e:
        print(f"beadpress: error: {e}", file=sys.stderr)
        return 2
    except SimulationError as e:
        print(f"beadpress: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("beadpress: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
