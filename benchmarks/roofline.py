"""The machine's limits for the step kernel, and how far the kernel is from them (one core, CPU time).

    python benchmarks/roofline.py [--cells 30] [--probe PATH/hertz_roofline.py] [--skip-asm]

Measures, on one core, with ``time.thread_time`` (CPU time of this thread: on a shared machine a process that
is descheduled does not count the time it waits, which wall-clock rates do):

1. the peaks: packed FMA throughput (GFLOP/s), packed sqrt and division throughput (ns per double) and a
   STREAM-like copy (GB/s, read + write) for arrays that sit in L2, in L3 and in memory;
2. the kernel at BCC N^3 (default N = 30, 54 000 beads): the forces-only pass, the full pass (energy, virial,
   stiffness sums), the kick-drift, and whole steps of ``run_chunk`` (CPU ns per bead-step);
3. with ``--probe``: the same for the bare probe's step (force + damped Verlet over a fixed full list);
4. the roofline: flops, divider operations and bytes per bead-step of the kernel (counted from its source,
   per pair and per bead, below) against those peaks, i.e. the fastest the kernel could be if one resource
   alone limited it, and the measured step as a fraction of that;
5. unless ``--skip-asm``: a census of the packed (ymm/xmm "pd") and scalar ("sd") floating-point instructions
   in the compiled force pass, compiled afresh in a subprocess (a cached kernel keeps no assembly).

Counts per bead-step (p pairs per bead, each listed once; g = global_update, the full pass every g steps):
  forces-only pass, per pair: gather 3 sub; law: 3 sub (nearest image), 3 mul, |d|^2 5, 2 sqrt, 1 div,
  5 more (delta, max, k delta sqrt(delta) / r); scatter 3 mul + 6 add  -> 33 flops, of which 3 divider ops;
  full pass, per pair, on top: energy, contacts, contact force, virial (18), YADE stiffness (13)  -> +39;
  kick-drift, per bead: 13 per component + 1  -> 40 flops.
  Bytes moved beyond L1 (one thread): pair indices 8 p, s 24 (read in the gather), force buffer 48
  (scatter: read + write), kick: force 48 (read, zeroed), u 48 and s 48 (read + write)  -> 8 p + 216 B.
  (Pairs taken as constant-offset runs, PairList.runs, read no indices: 8 p is an upper bound.)
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter

import numpy as np
from numba import njit

FM = {"reassoc", "contract", "nsz"}


@njit(fastmath=FM)
def _fma8(y, b, c, n):
    # 8 dependent FMAs per element, 256 independent elements: the two FMA pipes stay busy
    for _ in range(n):
        for q in range(y.shape[0]):
            v = y[q]
            v = v * b + c
            v = v * b + c
            v = v * b + c
            v = v * b + c
            v = v * b + c
            v = v * b + c
            v = v * b + c
            v = v * b + c
            y[q] = v
    return y[0]


@njit(fastmath=FM, error_model="numpy")
def _sqrt(x, y, n):
    for _ in range(n):
        for q in range(x.shape[0]):
            y[q] = np.sqrt(x[q])


@njit(fastmath=FM, error_model="numpy")
def _div(x, y, n):
    for _ in range(n):
        for q in range(x.shape[0]):
            y[q] = 1.0 / x[q]


@njit
def _copy(a, b, n):
    for _ in range(n):
        for q in range(a.shape[0]):
            b[q] = a[q]
    return b[0]


def _best(fn, reps=7):
    """Smallest CPU time of ``reps`` calls of fn()."""
    fn()
    best = float("inf")
    for _ in range(reps):
        t = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t)
    return best


def peaks() -> dict:
    y = np.ones(256)
    n = 200_000
    t = _best(lambda: _fma8(y, 0.9999999, 1e-9, n))
    out = {"fma_gflops": 256 * 8 * 2 * n / t / 1e9}
    x = np.random.default_rng(0).random(256) + 1.0
    z = np.empty(256)
    n = 20_000
    out["sqrt_ns"] = _best(lambda: _sqrt(x, z, n)) / (256 * n) * 1e9
    out["div_ns"] = _best(lambda: _div(x, z, n)) / (256 * n) * 1e9
    for name, mb in (("L2", 0.25), ("L3", 4.0), ("memory", 128.0)):
        size = int(mb * 1e6 / 8)
        a = np.random.default_rng(1).random(size)
        b = np.empty(size)
        reps = max(1, int(4e8 / (16 * size)))
        t = _best(lambda a=a, b=b, reps=reps: _copy(a, b, reps), reps=5)
        out[f"copy_{name}_gbs"] = 16 * size * reps / t / 1e9
    return out


def kernel(cells: int) -> dict:
    from beadpress.engine._kernels import engine as _k
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import Simulation

    sim = Simulation.from_config(Config().with_overrides([f"packing.cells={cells}", "engine.threads=1"]))
    sim.advance(5)
    kern = _k.variants(sim.material.law, False)
    sy, pr, ctl, wk = sim._kernel_args()
    K = sim.beads
    w2 = _k.new_work(1, K)
    _k.to_rows(sy.s, w2.s)
    _k.to_rows(sy.u, w2.u)
    s2, u2 = w2.s.copy(), w2.u.copy()

    def passes(full):
        return lambda: [kern["force_pass"](w2.s, sy.L, pr.i, pr.j, pr.shift, pr.runs, sy.radius, sy.k, sy.kso, w2.fbuf,
                                           w2.acc, full, pr.minimum_image, sy.max_overlap, False)
                        for _ in range(10)]

    spans = _k.even_spans(1, K)
    kick = lambda: [kern["kick_drift"](s2, u2, w2.fbuf, sy.L, 1.0 / sy.mass, 0.0, sy.damping, sy.mass, w2.acc, *spans)
                    for _ in range(10)]
    per = 1e9 / (10 * K)
    out = {"beads": K, "pairs_per_bead": len(sim.pairs) / K, "global_update": sim.controller.global_update,
           "lean_ns": _best(passes(False)) * per, "full_ns": _best(passes(True)) * per, "kick_ns": _best(kick) * per}
    out["step_ns"] = _best(lambda: sim.advance(100)) * 1e9 / (100 * K)
    return out


def probe(path: str, cells: int) -> dict:
    import numba

    spec = importlib.util.spec_from_file_location("hertz_probe", path)
    hr = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hr)
    numba.set_num_threads(1)
    a = 4 / np.sqrt(3) * 0.99
    x = hr.bcc(cells, a)
    L = np.array([cells * a] * 3)
    x += np.random.default_rng(0).normal(scale=1e-4, size=x.shape)
    start, nbr = hr.nlist(x, L, 2.2)
    v = np.zeros_like(x)
    f = np.zeros_like(x)
    t = _best(lambda: hr.step(x, v, f, start, nbr, L, 1.0, 1e-3, 1.0, 0.9, 10))
    return {"probe_step_ns": t * 1e9 / (10 * len(x)), "probe_neighbours": len(nbr) / len(x)}


_CENSUS = """
import numpy as np
from beadpress.engine._kernels import engine as _k
from beadpress.engine.contact import Hertz
from beadpress.engine.lattice import build
from beadpress.engine.neighbours import PairList
M = Hertz()
box, x = build("bcc", 4, M.radius)
s = np.mod(x / box, 1.0)
pl = PairList.build(s, box * 0.98, 2.15 * M.radius)
_k.force_sums(s, box * 0.98, (pl.i, pl.j, pl.shift), M.radius, M.k, M.kso, mic=True)
for asm in _k.SERIAL["force_pass"].inspect_asm().values():
    print(asm)
"""


def census() -> Counter:
    """Floating-point instructions in the compiled serial force pass, by mnemonic and register width."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        asm = subprocess.run([sys.executable, "-c", _CENSUS], capture_output=True, text=True, env=env,
                             check=True).stdout
    c = Counter()
    for line in asm.splitlines():
        m = re.match(r"\s+(v(?:sqrt|div|fn?m(?:add|sub)\d*|mul|add|sub|max|round|gather)\w*)\s+(.*)", line)
        if m and (m.group(1).endswith(("pd", "sd")) or "gather" in m.group(1)):
            c[(m.group(1), "ymm" if "ymm" in m.group(2) else "xmm")] += 1
    return c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=30)
    ap.add_argument("--probe", default="", help="path of the bare probe hertz_roofline.py (optional)")
    ap.add_argument("--skip-asm", action="store_true")
    args = ap.parse_args(argv)
    pk = peaks()
    print(f"one core: packed FMA {pk['fma_gflops']:.1f} GFLOP/s; packed sqrt {pk['sqrt_ns']:.3f} ns, division "
          f"{pk['div_ns']:.3f} ns per double; copy (read + write) {pk['copy_L2_gbs']:.1f} GB/s (0.25 MB), "
          f"{pk['copy_L3_gbs']:.1f} GB/s (4 MB), {pk['copy_memory_gbs']:.1f} GB/s (128 MB)")
    kn = kernel(args.cells)
    p, g = kn["pairs_per_bead"], kn["global_update"]
    flops = p * (33 + 39 / g) + 40
    divs = 3 * p
    nbytes = 8 * p + 216
    t_div = p * (2 * pk["sqrt_ns"] + pk["div_ns"])
    t_fma = (flops - divs) / pk["fma_gflops"]
    t_l3 = nbytes / pk["copy_L3_gbs"]
    t_mem = nbytes / pk["copy_memory_gbs"]
    print(f"kernel, BCC {args.cells}^3 ({kn['beads']} beads, {p:.2f} pairs per bead), CPU ns per bead: forces-only "
          f"pass {kn['lean_ns']:.1f}, full pass {kn['full_ns']:.1f}, kick-drift {kn['kick_ns']:.1f}; whole step "
          f"{kn['step_ns']:.1f} ns = {1e9 / kn['step_ns']:.3g} bead-steps/s per core")
    print(f"per bead-step: {flops:.0f} flops ({divs:.0f} sqrt/div), {nbytes:.0f} B beyond L1; "
          f"{flops / nbytes:.2f} flop/B")
    print(f"floors per bead-step (one core): divider {t_div:.1f} ns, FMA pipes {t_fma:.1f} ns, L3 bandwidth "
          f"{t_l3:.1f} ns, memory bandwidth {t_mem:.1f} ns")
    bound = max(t_div, t_fma, t_l3)
    print(f"roofline (working set in L3): {bound:.1f} ns per bead-step = {1e9 / bound:.3g} bead-steps/s per core; "
          f"the step runs at {bound / kn['step_ns']:.0%} of it")
    if args.probe:
        pr = probe(args.probe, args.cells)
        print(f"probe ({pr['probe_neighbours']:.0f} neighbours per bead, full list): {pr['probe_step_ns']:.1f} CPU "
              f"ns per bead-step; kernel step / probe step = {pr['probe_step_ns'] / kn['step_ns']:.2f}x")
    if not args.skip_asm:
        c = census()
        print("force pass FP instructions (mnemonic, width: count): "
              + ", ".join(f"{m} {w}: {n}" for (m, w), n in sorted(c.items(), key=lambda kv: (-kv[1], kv[0]))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
