"""Where a two-thread step of BCC N^3 goes, and the divider's floor under its passes.

    python benchmarks/step_budget.py [--cells 30] [--rounds 3]

1. The step kernel's passes on two threads (wall, best of 7 x 40 calls each, per bead): the forces-only pass,
   the full pass (energy, virial and stiffness sums: one step in ``global_update``), the kick-drift, and whole
   steps of ``Simulation.advance(200)`` (best of 5); their weighted sum (1 - 1/g) lean + (1/g) full + kick
   against the step says what the step spends outside its passes (region start-ups, the controller, Python).
2. The divider, on one core (CPU time, packed loops over 256 doubles, best of 7): a square root, a division, and
   the lean pass's law alone (r = sqrt(r2), delta = max(2 - r, 0), delta sqrt(delta) / r: two square roots and
   one division per pair), whose time is the sum of its three divider operations when the divider alone sets
   it; and a correctly rounded square root without the divider (a bit-trick seed of 1/sqrt(x), four
   Newton-Raphson steps, one Markstein correction and an exact +-1 ulp fix-up from the FMA residual
   x - s^2), checked bit for bit against the hardware's on 4 x 10^6 values, and in the law loop in place of
   the law's square root (the FMA pipes would run it beside the divider).

Compare numbers of one invocation only (this host's speed moves by a third between minutes).
"""

from __future__ import annotations

import argparse
import math
import time

import llvmlite.ir as llir
import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from beadpress.engine._kernels.intrinsics import fma as _fma
from beadpress.engine._kernels.specialise import NoAlias

FM = {"reassoc", "contract", "nsz"}


@intrinsic
def _bits(typingctx, a):
    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], llir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _float(typingctx, a):
    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], llir.DoubleType())
    return types.float64(types.int64), codegen


_SEED = np.int64(0x5FE6EB50C7B537A9)  # 1/sqrt(x) ~ float(SEED - bits(x) / 2), ~3.4 % (Lomont 2003)
_EXP = np.int64(0x7FF0000000000000)
_ULP = np.int64(52 << 52)


@njit(inline="always")
def _sqrt_fma(x):
    """sqrt(x) correctly rounded, for normal x > 0, from multiplies and FMAs only."""
    y = _float(_SEED - (_bits(x) >> 1))
    hx = 0.5 * x
    for _ in range(4):  # 3.4e-2 -> 1.7e-3 -> 4.5e-6 -> 3e-11 -> below the double's precision
        y = y * _fma(-hx * y, y, 1.5)
    s = x * y
    s = _fma(_fma(-s, s, x), 0.5 * y, s)  # Markstein's correction: within one ulp
    # s is the rounded root iff -s ulp(s) < x - s^2 <= s ulp(s) (no ties: a root is never a midpoint)
    u = _float((_bits(s) & _EXP) - _ULP)
    e = _fma(-s, s, x)
    a = s * u
    return s + (u if e > a else 0.0) - (u if e <= -a else 0.0)


_opts = dict(fastmath=FM, error_model="numpy", pipeline_class=NoAlias)


@njit(**_opts)
def _sqrt_loop(x, o, n):
    for _ in range(n):
        for q in range(x.shape[0]):
            o[q] = math.sqrt(x[q])


@njit(**_opts)
def _div_loop(x, a, o, n):
    for _ in range(n):
        for q in range(x.shape[0]):
            o[q] = a[q] / x[q]


@njit(**_opts)
def _sqrt_fma_loop(x, o, n):
    for _ in range(n):
        for q in range(x.shape[0]):
            o[q] = _sqrt_fma(x[q])


def _law(root):
    """The lean law's loop (two square roots and a division per pair) with ``root`` for the law's own root."""
    @njit(**_opts)
    def loop(x, o, n):
        for _ in range(n):
            for q in range(x.shape[0]):
                r = math.sqrt(x[q])
                d = max(2.0 - r, 0.0)
                o[q] = d * root(d) / r
    return loop


_law_loop = _law(njit(inline="always")(lambda d: math.sqrt(d)))
_law_fma_loop = _law(_sqrt_fma)


def _best(fn, reps=7, clock=time.thread_time):
    fn()
    best = float("inf")
    for _ in range(reps):
        t = clock()
        fn()
        best = min(best, clock() - t)
    return best


def divider() -> dict:
    rng = np.random.default_rng(1)
    x = 4.0 * (1.0 - 0.02 * rng.random(256))  # r^2 of pairs in contact (2R = 2)
    a = rng.random(256)
    o = np.empty(256)
    n = 20_000
    per = 1e9 / (256 * n)
    out = {"sqrt": _best(lambda: _sqrt_loop(x, o, n)) * per, "div": _best(lambda: _div_loop(x, a, o, n)) * per,
           "sqrt_fma": _best(lambda: _sqrt_fma_loop(x, o, n)) * per, "law": _best(lambda: _law_loop(x, o, n)) * per,
           "law_fma": _best(lambda: _law_fma_loop(x, o, n)) * per}
    xs = np.concatenate([rng.random(10**6) * 4.0, 4.0 * (1.0 - 0.3 * rng.random(10**6)), rng.random(10**6) * 1e-3,
                         np.exp(rng.uniform(-700.0, 700.0, 10**6))])
    got = np.empty_like(xs)
    _sqrt_fma_loop(xs, got, 1)
    out["sqrt_fma_mismatches"] = int(np.count_nonzero(got != np.sqrt(xs)))
    out["sqrt_fma_checked"] = xs.size
    return out


def split(cells: int, rounds: int) -> dict:
    from beadpress.engine._kernels import engine as _k
    from beadpress.engine.config import Config
    from beadpress.engine.simulate import Simulation

    sim = Simulation.from_config(Config().with_overrides([f"packing.cells={cells}", "engine.threads=2"]))
    sim.advance(5)
    sy, pr, _, _ = sim._kernel_args()
    K = sim.beads
    kern = _k.variants(sim.material.law, sim.threads > 1)
    wk = _k.new_work(sim.threads, K)
    _k.to_rows(sy.s, wk.s)
    _k.to_rows(sy.u, wk.u)
    s2, u2 = wk.s.copy(), wk.u.copy()
    R = 40

    def passes(full):
        return lambda: [kern["force_pass"](wk.s, sy.L, pr.i, pr.j, pr.shift, pr.runs, sy.radius, sy.k, sy.kso,
                                           wk.fbuf, wk.acc, full, pr.minimum_image, sy.max_overlap, False)
                        for _ in range(R)]

    def kick():
        return [kern["kick_drift"](s2, u2, wk.fbuf, sy.L, 1.0 / sy.mass, 0.0, sy.damping, sy.mass, wk.acc,
                                   pr.spans, pr.sp0) for _ in range(R)]

    per = 1e9 / (R * K)
    out = {"lean": [], "full": [], "kick": [], "step": [], "beads": K, "threads": sim.threads,
           "global_update": sim.controller.global_update}
    for _ in range(rounds):
        out["lean"].append(_best(passes(False), clock=time.perf_counter) * per)
        out["full"].append(_best(passes(True), clock=time.perf_counter) * per)
        out["kick"].append(_best(kick, clock=time.perf_counter) * per)
        out["step"].append(_best(lambda: sim.advance(200), 5, clock=time.perf_counter) * 1e9 / (200 * K))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    s = split(args.cells, args.rounds)
    g = s["global_update"]
    print(f"BCC {args.cells}^3, {s['beads']} beads, {s['threads']} threads, wall ns per bead (best of 7), "
          f"{args.rounds} rounds:")
    for key in ("lean", "full", "kick", "step"):
        print(f"  {key:5s} " + ", ".join(f"{v:.2f}" for v in s[key]))
    lean, full, kick, step = (min(s[k]) for k in ("lean", "full", "kick", "step"))
    parts = (1 - 1 / g) * lean + full / g + kick
    print(f"  passes (1 - 1/{g}) lean + full / {g} + kick = {parts:.2f}; step {step:.2f}; outside the passes "
          f"{step - parts:.2f} ns per bead-step")
    d = divider()
    print(f"divider, one core, CPU ns per double (packed): sqrt {d['sqrt']:.3f}, division {d['div']:.3f}; "
          f"law loop (2 sqrt + 1 div) {d['law']:.3f} against their sum {2 * d['sqrt'] + d['div']:.3f}")
    print(f"  sqrt from FMAs {d['sqrt_fma']:.3f} ({d['sqrt_fma_mismatches']} of {d['sqrt_fma_checked']} values "
          f"differ from the hardware's); law loop with it {d['law_fma']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
