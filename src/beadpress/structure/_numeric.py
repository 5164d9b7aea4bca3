"""Scalar helpers for the compiled kernels that give numpy's bits: the kernels replace numpy steps bead by bead,
and where the arithmetic is the same the numbers stay the same.

* :func:`pairwise_sum`: ``ndarray.sum`` over a short contiguous row (numpy's pairwise summation: 8 partial sums
  from 8 elements on);
* :func:`cabs`: ``numpy.abs`` of a complex number as numpy's SIMD loop computes it (larger * sqrt(fma(r, r, 1)),
  r = smaller / larger), not libm's hypot (which differs in the last bit for about a third of all inputs).
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c with one rounding (llvm.fma)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, [context.cast(builder, v, t, types.float64) for v, t in zip(args, signature.args)])

    return sig, codegen


@numba.njit(cache=True, nogil=True, error_model="numpy")
def cabs(z):
    """|z| for finite complex z, as numpy.abs."""
    a = abs(z.real)
    b = abs(z.imag)
    hi = max(a, b)
    lo = min(a, b)
    if hi == 0.0:
        return 0.0
    r = lo / hi
    return hi * np.sqrt(fma(r, r, 1.0))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def pairwise_sum(a, n):
    """sum(a[:n]) in numpy's order."""
    if n < 8:
        s = 0.0
        for j in range(n):
            s += a[j]
        return s
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    m = n - n % 8
    for j in range(8, m, 8):
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for j in range(m, n):
        s += a[j]
    return 0.0 + s
