"""Compiling a kernel template for one contact law: a clone of the template with its own name and globals.

A template is a plain Python function whose body names the law's functions as free globals (``contact_law``,
``contact_force``, ...).  :func:`clone` copies it with a namespace ``ns`` in which those names are bound to
one law's numba functions; numba then compiles (and inlines) them as if they were written there.  Each clone
has its own name, so numba's on-disk cache keeps one entry per variant.  Both the step kernel
(:func:`beadpress.engine._kernels.engine.variants`) and the Hessian's pair terms
(:func:`beadpress.engine._kernels.hessian.pair_law`) are compiled this way, so they evaluate one law.
"""

import types


def clone(template, ns: dict, name: str):
    """A copy of the function ``template`` named ``name`` that resolves its globals in ``ns`` (not compiled)."""
    c = types.FunctionType(template.__code__, ns, name, template.__defaults__)
    c.__qualname__ = name
    c.__doc__ = template.__doc__
    c.__module__ = template.__module__
    return c


def law_suffix(law, default) -> str:
    """``""`` for the ``default`` law (the variants' historical names), ``"_" + law.name`` otherwise."""
    return "" if law is default else "_" + law.name
