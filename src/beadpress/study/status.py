"""``beadpress status DIR [--json]``: what a run directory or a sweep directory holds.

A run directory (``config.toml``) is

- **done**: ``summary.json`` exists (it is written last and atomically, so it means "complete");
- **failed**: ``error.txt`` (one line) and no summary.json;
- **incomplete**: neither; resumable from ``checkpoint.npz`` (its step is shown) or, without a checkpoint,
  restarted from step 0 by ``beadpress run --resume DIR``.

A sweep directory (``sweep.toml`` and ``runs/<name>/``) lists each run with its state, and counts the grid
points without a directory as **not started**: the product of the lengths of the ``[grid]`` lists minus the
run directories present.  Exit status 0 when the directory could be described, 2 when it is neither a run nor
a sweep (one-line message).
"""

from __future__ import annotations

import json
import math
import sys
import tomllib
from pathlib import Path


def run_status(d: Path) -> dict:
    """State of one run directory (:func:`beadpress.engine.rundir.status`)."""
    from beadpress.engine import rundir

    return rundir.status(d)


def _describe(st: dict) -> str:
    s = st["state"]
    if s == "done":
        conv = "converged" if st.get("converged") else "not converged"
        phase = st.get("phase") or "phase not identified"
        return f"done: {phase}, {st.get('steps')} steps, {conv}"
    if s == "failed":
        return f"failed: {st['error']}"
    if s == "incomplete":
        if st.get("error"):
            return f"incomplete: {st['error']}"
        if st.get("checkpoint_step") is None:
            return "incomplete: no checkpoint yet (--resume restarts it from step 0)"
        return f"incomplete: resumable from the checkpoint at step {st['checkpoint_step']}"
    if s == "corrupt":
        return f"corrupt: {st['error']}"
    return s


def grid_size(sweep_toml: Path) -> int:
    """Number of grid points of a sweep file: product of the lengths of its [grid] lists."""
    try:
        data = tomllib.loads(Path(sweep_toml).read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{str(sweep_toml)!r} cannot be read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{str(sweep_toml)!r} is not valid TOML: {e}") from None
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise ValueError(f"{str(sweep_toml)!r}: [grid] must be a table")
    sizes = [len(v) if isinstance(v, list) else 1 for v in grid.values()]
    return math.prod(sizes) if sizes else 1


def sweep_status(d: Path) -> dict:
    """{"runs": {name: status}, "counts": {...}, "grid_points": n} of a sweep directory."""
    from beadpress.study.sweep import RUNS, SWEEP_FILE

    d = Path(d)
    n = grid_size(d / SWEEP_FILE)
    runs = {}
    rd = d / RUNS
    if rd.is_dir():
        for sub in sorted(p for p in rd.iterdir() if p.is_dir()):
            st = run_status(sub)
            if st["state"] == "not a run":
                st = {"state": "incomplete", "checkpoint_step": None, "error": "no config.toml yet"}
            runs[sub.name] = st
    counts = {k: 0 for k in ("done", "failed", "incomplete", "corrupt")}
    for st in runs.values():
        counts[st["state"]] += 1
    counts["not started"] = max(0, n - len(runs))
    return {"grid_points": n, "counts": counts, "runs": runs}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from beadpress.subcommand import OneLineParser, parse

    p = OneLineParser(prog="beadpress status",
                                description="State of a run directory or a sweep directory.")
    p.add_argument("dir", type=Path, metavar="DIR")
    p.add_argument("--json", action="store_true", help="print the state as JSON")
    args, rc = parse(p, argv)
    if args is None:
        return rc
    d = args.dir
    if not d.is_dir():
        print(f"beadpress status: error: {str(d)!r} is not a directory", file=sys.stderr)
        return 2
    from beadpress.study.sweep import SWEEP_FILE

    if (d / SWEEP_FILE).is_file():
        try:
            sw = sweep_status(d)
        except ValueError as e:
            print(f"beadpress status: error: {e}", file=sys.stderr)
            return 2
        if args.json:
            print(json.dumps({"kind": "sweep", **sw}, indent=2))
            return 0
        c = sw["counts"]
        extra = f", {c['corrupt']} corrupt" if c["corrupt"] else ""
        print(f"{d}: sweep of {sw['grid_points']} runs: {c['done']} done, {c['failed']} failed, "
              f"{c['incomplete']} incomplete, {c['not started']} not started{extra}")
        for name, st in sw["runs"].items():
            print(f"  {name}: {_describe(st)}")
        return 0
    st = run_status(d)
    if st["state"] == "not a run":
        print(f"beadpress status: error: {str(d)!r} is not a run directory (no config.toml) nor a sweep "
              "directory (no sweep.toml)", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"kind": "run", **st}, indent=2))
        return 0
    line = f"{d}: {_describe(st)}"
    if st["state"] == "incomplete":
        line += f"; continue with: beadpress run --resume {d}"
    print(line)
    return 0
