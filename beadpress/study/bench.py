"""``beadpress bench``: bead-steps per second of the real run loop for BCC N x N x N.

For each size: build the default hydrostatic run (BCC, sigma0 = 1e-3 Y), warm up (numba compilation and a few
steps, excluded), then time a fixed number of steps of the run loop with everything on: controller (stress and
stiffness sums every ``global_update`` steps, as in a run), pair-list upkeep, a sample every
``output.sample_every`` steps. Reports beads, steps, wall time, bead-steps/s, peak memory (process RSS and
array bytes per bead), threads, and the split of the time between pair-list rebuilds, the compiled step loop
(of which the force pass is estimated by timing it alone) and the rest (samples, Python). A cold-start compile
time is measured once in a subprocess with an empty numba cache.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time

_COLD = """
import time
t0 = time.perf_counter()
from beadpress.engine.config import Config
from beadpress.engine.simulate import Simulation
sim = Simulation.from_config(Config().with_overrides(["packing.cells=2"]))
sim.advance(2)
sim.sample()
print(time.perf_counter() - t0)
"""


def cold_start_seconds() -> float:
    """Seconds from import to the first steps with an empty numba cache (compilation included)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        # -P: the working directory is not put on sys.path (a numpy.py there must never run)
        out = subprocess.run([sys.executable, "-P", "-c", _COLD], capture_output=True, text=True, env=env,
                             check=True)
    return float(out.stdout.strip().splitlines()[-1])


def _array_bytes(sim) -> int:
    st, pl = sim.state, sim.pairs
    arrays = [st.scaled, st.velocity, pl.i, pl.j, pl.shift, *sim.work_arrays]
    return int(sum(a.nbytes for a in arrays))


def bench_size(n: int, steps: int = 0, threads: int = 0) -> dict:
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import Simulation

    cfg = Config().with_overrides([f"packing.cells={n}", f"engine.threads={threads}"])
    sim = Simulation.from_config(cfg)
    K = sim.beads
    if not steps:
        steps = int(min(20000, max(200, 1.5e8 / K)))
    sim.advance(3)  # warm-up: compiles (or loads) the kernels
    sim.sample()
    every = cfg.output.sample_every
    for key in sim.timers:
        sim.timers[key] = 0.0
    r0 = sim.rebuilds
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        n_adv = min(every - sim.state.step % every, steps - done)
        sim.advance(n_adv)
        done += n_adv
        if sim.state.step % every == 0:
            sim.sample()
    wall = time.perf_counter() - t0
    # force pass alone, to split the compiled loop
    pl = sim.pairs
    reps = max(3, min(50, steps // 10))
    lean = sim.lean_force_pass()
    tf = time.perf_counter()
    for _ in range(reps):
        lean()
    force_s = (time.perf_counter() - tf) / reps * steps
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"cells": n, "beads": K, "steps": steps, "wall_s": wall, "bead_steps_per_s": K * steps / wall,
                "peak_memory_mb": rss_mb, "array_bytes_per_bead": _array_bytes(sim) / K, "threads": sim.threads,
                "rebuilds": sim.rebuilds - r0, "rebuild_s": sim.timers["rebuild"], "step_loop_s": sim.timers["steps"],
                "force_pass_s_est": min(force_s, sim.timers["steps"]), "sample_s": sim.timers["sample"],
                "other_s": wall - sim.timers["rebuild"] - sim.timers["steps"] - sim.timers["sample"],
                "pairs_per_bead": len(pl) / K}


def main(args) -> int:
    from beadpress.engine.config import ConfigError

    try:
        sizes = [int(v) for v in str(args.sizes).split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--sizes {args.sizes!r}: must be comma-separated integers >= 1") from None
    if not sizes or min(sizes) < 1:
        raise ConfigError(f"--sizes {args.sizes!r}: must be comma-separated integers >= 1")
    if args.steps < 0:
        raise ConfigError(f"--steps {args.steps}: must be >= 0")
    if args.json:
        try:
            with open(args.json, "a"):
                pass
        except OSError as e:
            raise ConfigError(f"--json {str(args.json)!r}: cannot be written ({e.strerror})") from None
    cold = None if args.skip_cold_start else cold_start_seconds()
    if cold is not None:
        print(f"cold start (compile, empty numba cache): {cold:.1f} s", file=sys.stderr)
    rows = []
    hdr = (f"{'N':>4} {'beads':>9} {'steps':>7} {'wall s':>8} {'bead-steps/s':>13} {'peak MB':>8} {'B/bead':>7} "
           f"{'thr':>3} {'rebuild s':>9} {'forces s':>9} {'loop s':>8} {'rest s':>7}")
    print(hdr)
    for n in sizes:
        r = bench_size(n, args.steps, args.threads)
        r["cold_start_s"] = cold
        rows.append(r)
        print(f"{r['cells']:>4} {r['beads']:>9} {r['steps']:>7} {r['wall_s']:>8.2f} {r['bead_steps_per_s']:>13.3e} "
              f"{r['peak_memory_mb']:>8.0f} {r['array_bytes_per_bead']:>7.0f} {r['threads']:>3} "
              f"{r['rebuild_s']:>9.3f} {r['force_pass_s_est']:>9.3f} {r['step_loop_s']:>8.3f} "
              f"{r['sample_s'] + r['other_s']:>7.3f}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return 0
