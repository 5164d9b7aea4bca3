"""``beadpress bench``: bead-steps per second of the real run loop for BCC N x N x N.

For each size: build the default hydrostatic run (BCC, sigma0 = 1e-3 Y), warm up (numba compilation and a few
steps, excluded), then time a fixed number of steps of the run loop with everything on: controller (stress and
stiffness sums every ``global_update`` steps, as in a run), pair-list upkeep, a sample every
``output.sample_every`` steps. Reports beads, steps, wall time, bead-steps/s, peak memory (process RSS and
array bytes per bead), threads, and the split of the time between pair-list rebuilds, the compiled step loop
(of which the force pass is estimated by timing it alone) and the rest (samples, Python). A cold-start compile
time is measured once in a subprocess with an empty numba cache.

``beadpress bench --study [--large]``: the study profile (:func:`study_profile`): a slice of the study's runs
(small, medium and large N, hydrostatic and deviatoric, trajectory frames with their identification, the
stability certificate and its kicks, every writer of a sweep's run), each with its bead-steps, wall time and
core-seconds split into kernel, certificate, identification, I/O and the rest, and the study's efficiency
against the kernel alone: on the ideal lattice of the same size (``efficiency``) and on the run's own end
state (``efficiency_end``, :func:`bench_state`).  Sweep scheduling (Dask) is not in it.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


def bench_size(n: int, steps: int = 0, threads: int = 0, overrides=()) -> dict:
    """The run loop's rate on the default hydrostatic run of N x N x N cells (``overrides``: more config
    settings, e.g. the lattice) from its start: see the module docstring."""
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import Simulation

    cfg = Config().with_overrides([f"packing.cells={n}", f"engine.threads={threads}", *overrides])
    return dict(_time_steps(Simulation.from_config(cfg), steps), cells=n)


def bench_state(run_dir, steps: int = 0, threads: int = 0) -> dict:
    """The run loop's rate on the end state of the finished run ``run_dir`` (as :func:`bench_size`, same
    keys): its packing (final.extxyz; a lattice start's beads put back in the order the run stepped them, site
    by site, see ``Simulation.from_arrays``), its config, ``threads`` threads, and no convergence stop (the
    state is converged).  The kernel's own rate on the structure a run ends in: a collapsed packing has more
    listed pairs per bead and fewer of them in constant-offset runs than the ideal lattice of ``bench_size``."""
    import numpy as np

    from beadpress.engine import lattice as blat
    from beadpress.engine.simulate import Simulation, load

    res = load(run_dir)
    cfg = res.config.with_overrides([f"engine.threads={threads}"])
    p, m = cfg.packing, cfg.material
    sites = 1 if p.start else blat.unit_cell(p.lattice, m.radius, x=p.ci16_x)[1].shape[0]
    st = res.state
    sim = Simulation.from_arrays(cfg, st.lengths.copy(), st.positions, m, cfg.loading.controller(), sites=sites)
    sim.state.velocity[:] = st.velocity[sim.state.ids]
    sim.hold_until = np.iinfo(np.int64).max  # stepping on, never stopping on the converged state
    out = _time_steps(sim, steps)
    out["cells"] = int(res.summary["cells"][0])
    return out


def _time_steps(sim, steps: int) -> dict:
    """Time ``steps`` steps of ``sim`` (0: a size-dependent default), with a sample every
    ``output.sample_every`` steps, after a warm-up; the force pass alone timed to split the step loop."""
    K = sim.beads
    if not steps:
        steps = int(min(20000, max(200, 1.5e8 / K)))
    sim.advance(3)  # warm-up: compiles (or loads) the kernels
    sim.sample()
    every = sim.config.output.sample_every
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
    return {"beads": K, "steps": steps, "wall_s": wall, "bead_steps_per_s": K * steps / wall,
            "peak_memory_mb": rss_mb, "array_bytes_per_bead": _array_bytes(sim) / K, "threads": sim.threads,
            "rebuilds": sim.rebuilds - r0, "rebuild_s": sim.timers["rebuild"], "step_loop_s": sim.timers["steps"],
            "force_pass_s_est": min(force_s, sim.timers["steps"]), "sample_s": sim.timers["sample"],
            "other_s": wall - sim.timers["rebuild"] - sim.timers["steps"] - sim.timers["sample"],
            "pairs_per_bead": len(pl) / K, "in_runs": pl.in_runs}


# ------------------------------------------------------------------------------------------ the study profile
#: The study's run settings (beadpress/study/paper/: size.toml, stress.toml, evolution.toml).
STUDY_BASE = ("packing.perturbation=1e-6", "loading.sigma0=1e6")
#: The default slice: (name, overrides) -- small, medium and large N, hydrostatic and deviatoric, with
#: trajectory frames (and their identification) as the stress and evolution sweeps write them.
SLICE = [
    ("sc 4^3", ["packing.lattice='sc'", "packing.cells=4"]),
    ("bcc 4^3", ["packing.lattice='bcc'", "packing.cells=4"]),
    ("bcc 4^3 dsigma 0.1", ["packing.lattice='bcc'", "packing.cells=4", "loading.dsigma=0.1",
                            "output.sample_every=200", "output.frame_every=5000"]),
    ("bcc 8^3", ["packing.lattice='bcc'", "packing.cells=8"]),
    ("bcc 12^3 frames", ["packing.lattice='bcc'", "packing.cells=12", "output.frame_every=1000"]),
    ("bcc 16^3", ["packing.lattice='bcc'", "packing.cells=16"]),
]
#: Added by ``--large``: the stress sweep's own cell, and larger size-sweep cells.
LARGE = [
    ("bcc 12^3 dsigma 0.1", ["packing.lattice='bcc'", "packing.cells=12", "loading.dsigma=0.1",
                             "output.sample_every=500", "output.frame_every=5000"]),
    ("sc 16^3", ["packing.lattice='sc'", "packing.cells=16"]),
    ("bcc 20^3", ["packing.lattice='bcc'", "packing.cells=20"]),
    ("bcc 30^3", ["packing.lattice='bcc'", "packing.cells=30"]),
]
#: The parts of a run's wall time (kernel: the compiled steps and pair-list upkeep; certificate: the stability
#: certificates; identification: structure of frames and of the end state; io: every other writer; rest).
PARTS = ("kernel", "certificate", "identification", "io", "rest")


class _Timed:
    """A writer wrapped to add its time to ``totals[part]`` (outermost calls only: a checkpoint's sync of the
    other writers is the checkpoint's time)."""

    _depth = [0]

    def __init__(self, writer, part: str, totals: dict, seen: dict):
        self._w, self._part, self._totals, self._seen = writer, part, totals, seen
        self.trigger = writer.trigger

    def _call(self, name, *a):
        if self._depth[0]:
            return getattr(self._w, name)(*a)
        self._depth[0] += 1
        t0 = time.perf_counter()
        try:
            return getattr(self._w, name)(*a)
        finally:
            self._depth[0] -= 1
            self._totals[self._part] += time.perf_counter() - t0

    def start(self, run):
        self._seen["sim"] = run.sim
        return self._call("start", run)

    def __getattr__(self, name):
        # every other hook of the wrapped writer (write, sync, stepped, branch_point, finish, ...), timed: a
        # hook added to Writer is timed without a line here
        if name.startswith("_") or not callable(getattr(self._w, name, None)):
            raise AttributeError(name)
        return lambda *a: self._call(name, *a)


def profile_run(name: str, overrides, outdir) -> dict:
    """One run of the study (its default writers into ``outdir``, as a sweep runs it) with its wall time split
    into :data:`PARTS` [s] and core-seconds = wall x the threads the run holds (a run keeps its cores for its
    whole wall time); ``cpu_s``: the process's CPU time over the run (all threads) for comparison."""
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import run
    from beadpress.engine.writers import StructureFractionsWriter, default_writers

    cfg = Config().with_overrides([*STUDY_BASE, *overrides])
    totals = {"identification": 0.0, "io": 0.0}
    seen: dict = {}
    ws = [_Timed(w, "identification" if isinstance(w, StructureFractionsWriter) else "io", totals, seen)
          for w in default_writers(cfg, Path(outdir), 0, False)]
    c0, t0 = time.process_time(), time.perf_counter()
    res = run(cfg, out=outdir, writers=ws, force=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim = seen["sim"]
    tm = sim.timers
    parts = {"kernel": tm["steps"] + tm["rebuild"], "certificate": tm.get("certify", 0.0),
             "identification": totals["identification"] + tm.get("identify", 0.0), "io": totals["io"]}
    parts["rest"] = wall - sum(parts.values())
    s = res.summary
    return {"name": name, "lattice": s["lattice"], "cells": s["cells"][0], "beads": s["beads"],
            "dsigma": s["dsigma"], "steps": s["steps"], "kicks": s["kicks"], "threads": sim.threads,
            "bead_steps": s["beads"] * s["steps"], "wall_s": wall, "cpu_s": cpu,
            "parts_s": parts, "core_s": {k: v * sim.threads for k, v in parts.items()},
            "status": s["status"], "phase": s.get("phase")}


def _warm_up(outdir) -> None:
    """Compile (or load) every kernel a study run uses, outside the profile: a small run with frames,
    identification and a certificate, and the certificate's sparse path."""
    import numpy as np

    from beadpress.engine import lattice as blat
    from beadpress.engine import stability
    from beadpress.engine.contact import Hertz

    profile_run("warm-up", ["packing.cells=2", "output.frame_every=100"], outdir)
    m = Hertz()
    box, pos = blat.build("bcc", 3, m.radius)
    stability.certify(box * 0.99, pos * 0.99, m.radius, m.k, np.full(3, -1e6), dense_max=0)


def study_profile(large: bool = False, slice_=None, reference_steps: int = 0, log=print) -> dict:
    """The study profile (``beadpress bench --study``): every run of the slice (:data:`SLICE`, plus
    :data:`LARGE` with ``large``) profiled by :func:`profile_run`, and the efficiency

        efficiency = (sum bead-steps / sum core-seconds) / (kernel bead-steps per core-second at the same size),

    the kernel's rate from :func:`bench_size` (same lattice, size and threads; per core-second: / threads),
    summed over runs as the core-seconds the kernel would need for the same bead-steps.  That rate is the
    ideal lattice's; ``efficiency_end`` takes instead the kernel's rate on the run's own end state
    (:func:`bench_state`), the structure most of a collapsing run's steps are spent in (at BCC 30^3: 5.6 listed
    pairs per bead instead of 4.0, 80 % of them in runs instead of 99 %), so that it measures the work around
    the kernel and not the kernel's speed on another structure."""
    import tempfile

    runs = []
    with tempfile.TemporaryDirectory(prefix="beadpress-study-") as tmp:
        _warm_up(Path(tmp) / "warm-up")
        for i, (name, ov) in enumerate(slice_ if slice_ is not None else SLICE + (LARGE if large else [])):
            r = profile_run(name, ov, Path(tmp) / f"run{i}")
            lat = [o for o in ov if o.startswith("packing.lattice")]
            ref = bench_size(r["cells"], reference_steps, r["threads"], overrides=lat)
            r["kernel_bead_steps_per_core_s"] = ref["bead_steps_per_s"] / ref["threads"]
            r["ideal_core_s"] = r["bead_steps"] / r["kernel_bead_steps_per_core_s"]
            r["efficiency"] = r["ideal_core_s"] / sum(r["core_s"].values())
            end = bench_state(Path(tmp) / f"run{i}", reference_steps, r["threads"])
            r["kernel_end"] = {k: end[k] for k in ("bead_steps_per_s", "pairs_per_bead", "in_runs", "rebuilds")}
            r["kernel_end_bead_steps_per_core_s"] = end["bead_steps_per_s"] / end["threads"]
            r["ideal_end_core_s"] = r["bead_steps"] / r["kernel_end_bead_steps_per_core_s"]
            r["efficiency_end"] = r["ideal_end_core_s"] / sum(r["core_s"].values())
            runs.append(r)
            log(_profile_line(r))
    tot_core = {k: sum(r["core_s"][k] for r in runs) for k in PARTS}
    total = {"runs": len(runs), "bead_steps": sum(r["bead_steps"] for r in runs),
             "wall_s": sum(r["wall_s"] for r in runs), "cpu_s": sum(r["cpu_s"] for r in runs),
             "parts_s": {k: sum(r["parts_s"][k] for r in runs) for k in PARTS}, "core_s": tot_core,
             "efficiency": sum(r["ideal_core_s"] for r in runs) / sum(tot_core.values()),
             "efficiency_end": sum(r["ideal_end_core_s"] for r in runs) / sum(tot_core.values())}
    log(_profile_line(dict(total, name="total", beads=0, threads=0)))
    return {"runs": runs, "total": total}


def _profile_header() -> str:
    return (f"{'run':<20} {'beads':>6} {'thr':>3} {'bead-steps':>10} {'wall s':>7} {'core-s':>7} "
            + " ".join(f"{p[:8]:>8}" for p in PARTS) + f" {'eff':>5} {'eff@end':>7}")


def _profile_line(r: dict) -> str:
    core = sum(r["core_s"].values())
    return (f"{r['name']:<20} {r['beads']:>6} {r['threads']:>3} {r['bead_steps']:>10.3e} {r['wall_s']:>7.1f} "
            f"{core:>7.1f} " + " ".join(f"{r['core_s'][p] / core:>8.1%}" for p in PARTS)
            + f" {r['efficiency']:>5.2f} {r['efficiency_end']:>7.2f}")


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
    if getattr(args, "study", False):
        print("study profile: core-seconds split (kernel = compiled steps + pair-list upkeep); eff = study "
              "bead-steps per core-s / the kernel's at the same size", file=sys.stderr)
        print(_profile_header(), flush=True)
        out = study_profile(large=args.large, log=lambda line: print(line, flush=True))
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(out, fh, indent=2)
        return 0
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
