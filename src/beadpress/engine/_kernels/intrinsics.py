"""LLVM operations numba does not expose, as numba intrinsics (usable in ``@njit`` code, vectorised like
arithmetic).

``fma(a, b, c)``: a * b + c rounded once (``llvm.fma.f64``; one ``vfmadd`` on x86-64 with FMA).  Under
``fastmath={"contract"}`` LLVM fuses a multiply into an add where it sees fit, and which of two products
it fuses depends on the surrounding loop; where a kernel must round as another loop does, it writes the fused
form out with this (``_kernels.engine._distance_full``).
"""

import llvmlite.ir as llir
from numba import types
from numba.extending import intrinsic

_F64 = llir.DoubleType()


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c [float64] with one rounding."""

    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.fma", [_F64], llir.FunctionType(_F64, [_F64] * 3))
        return builder.call(fn, args)

    return types.float64(types.float64, types.float64, types.float64), codegen
