"""Compiling a kernel template for one contact law: a clone of the template with its own name and globals.

A template is a plain Python function whose body names the law's functions as free globals (``contact_law``,
``contact_force``, ...).  :func:`clone` copies it with a namespace ``ns`` in which those names are bound to
one law's numba functions; numba then compiles (and inlines) them as if they were written there.  Each clone
has its own name (:func:`law_suffix`), so numba's on-disk cache keeps one entry per variant and law.  Both
the step kernel (:func:`beadpress.engine._kernels.engine.variants`) and the Hessian's pair terms
(:func:`beadpress.engine._kernels.hessian.pair_law`) are compiled this way, so they evaluate one law.
"""

import types
import zlib

from numba.core.compiler import CompilerBase, DefaultPassBuilder


class NoAlias(CompilerBase):
    """numba's default nopython pipeline with every pointer argument marked ``noalias`` (numba's own
    ``flags.noalias``, which its parallel lowering sets for the gufuncs it proves alias-free, but which
    ``@njit`` does not expose): ``@njit(pipeline_class=NoAlias)``.  The function's caller promises that no
    memory is reached through two of its array arguments; LLVM may then vectorise loops over several
    read-modify-write arrays without run-time alias checks (``_kernels.engine._run_lean_py``)."""

    def define_pipelines(self):
        self.state.flags.noalias = True
        return [DefaultPassBuilder.define_nopython_pipeline(self.state)]


def clone(template, ns: dict, name: str):
    """A copy of the function ``template`` named ``name`` that resolves its globals in ``ns`` (not compiled)."""
    c = types.FunctionType(template.__code__, ns, name, template.__defaults__)
    c.__qualname__ = name
    c.__doc__ = template.__doc__
    c.__module__ = template.__module__
    return c


def law_suffix(law) -> str:
    """``"_" + law.name + "_" + fingerprint``: the CRC-32 of the code of the law's functions (bytecode, constants
    other than docstrings, names).  numba's cache checks only the file that defines a clone's template, not the
    law's file, so a clone named after the law's code is compiled afresh when the law's formulas change instead
    of being loaded stale from the cache."""
    h = 0
    for f in (law.force, law.stiffness, law.energy, law.overlap, law.pair):
        code = getattr(f, "py_func", f).__code__
        consts = tuple(c for c in code.co_consts if not (isinstance(c, str) and c == (f.__doc__ or "")))
        h = zlib.crc32(code.co_code + repr((consts, code.co_names)).encode(), h)
    return f"_{law.name}_{h:08x}"
