"""Command line: ``beadpress run``, ``beadpress identify``, ``beadpress bench``.

Bad input exits with status 2 and a one-line message (no traceback); a numerical blow-up exits with 3; a
file that cannot be written (full disk) with 4; SIGINT/SIGTERM write a checkpoint and exit with 128 + signal.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        print(f"beadpress: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _cmd_run(args) -> int:
    from beadpress.engine.config import Config
    from beadpress.engine.io import OutputError
    from beadpress.engine.simulate import AlreadyComplete, Interrupted, resume, run

    progress = sys.stderr.isatty() and not args.quiet
    try:
        if args.resume is not None:
            if args.config or args.set or args.out:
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
            res = run(cfg, out=args.out, progress=progress)
    except Interrupted as e:
        print(f"beadpress: {e}", file=sys.stderr)
        return 128 + e.signum
    except OutputError as e:
        print(f"beadpress: error: {e}", file=sys.stderr)
        return 4
    s = res.summary
    print(json.dumps(s, indent=2))
    print(f"wrote {res.outdir}/summary.json", file=sys.stderr)
    return 0


def _cmd_identify(argv) -> int:
    from beadpress.structure.cli import main as identify_main

    return identify_main(argv)


def _cmd_bench(args) -> int:
    from beadpress.study.bench import main as bench_main

    return bench_main(args)


#: subcommand -> module whose ``main(argv) -> int`` implements it
_DELEGATED = {"sweep": "beadpress.study.sweep", "phases": "beadpress.study.phases", "status": "beadpress.study.status",
              "figure": "beadpress.study.figures", "render": "beadpress.study.render", "movie": "beadpress.study.movie",
              "reproduce": "beadpress.study.reproduce", "outcomes": "beadpress.study.outcomes"}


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
    p = _Parser(prog="beadpress", description="Compress periodic crystals of frictionless Hertzian beads.")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run one compression (default: BCC 4x4x4, hydrostatic, 1e-3 Y)")
    r.add_argument("config", nargs="?", help="TOML config file ([packing] [material] [loading] [output] [engine])")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a config key")
    r.add_argument("--out", type=Path, help="run directory (default runs/<lattice>_<cells>_ds<dsigma>_seed<seed>)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--resume", type=Path, metavar="DIR",
                   help="continue the killed or interrupted run in DIR from its checkpoint")
    sub.add_parser("identify", help="identify the crystal structure of particle files (see identify --help)")
    sub.add_parser("sweep", help="run a grid of runs on Dask (see sweep --help)")
    sub.add_parser("phases", help="energy, enthalpy and density of the ideal reference crystals at sigma0")
    sub.add_parser("status", help="state of a run or sweep directory")
    sub.add_parser("figure", help="figures of a sweep or run (size-sweep, evolution, stress-sweep)")
    sub.add_parser("render", help="picture of a packing coloured by structure or speed")
    sub.add_parser("movie", help="movie of a run's trajectory")
    sub.add_parser("reproduce", help="run the whole study and write figures and report.md")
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
