"""Split per-bead work over threads: compiled kernels ``kernel(lo, hi, *args)`` (numba ``nogil=True``) run on
bead ranges [lo, hi) in a small thread pool, so the kernels stay plain serial functions (no parfor compile cost)
and every bead's result is the same as in a serial call, bit for bit.

The number of threads is numba's (``numba.get_num_threads()``, i.e. ``NUMBA_NUM_THREADS`` or
``numba.set_num_threads``); below ``MIN_PARALLEL`` beads everything runs in the calling thread.
"""

from __future__ import annotations

import concurrent.futures
import os
import threading

import numba

#: fewer beads than this: one thread (the pool's overhead would not pay)
MIN_PARALLEL = 4096
#: ranges per thread (more than one, so that a thread slowed by other load does not hold up the rest)
CHUNKS_PER_THREAD = 4

_pool = None
_pool_size = 0
_pool_pid = 0
_lock = threading.Lock()


def n_threads() -> int:
    return max(1, int(numba.get_num_threads()))


def _get_pool(nt: int):
    """The pool for nt threads; a new one after a fork (a forked child has the pool but not its threads)."""
    global _pool, _pool_size, _pool_pid
    with _lock:
        if _pool is None or _pool_size != nt or _pool_pid != os.getpid():
            if _pool is not None and _pool_pid == os.getpid():
                _pool.shutdown(wait=False)
            _pool = concurrent.futures.ThreadPoolExecutor(max_workers=nt, thread_name_prefix="beadpress-structure")
            _pool_size = nt
            _pool_pid = os.getpid()
        return _pool


def run(kernel, n: int, *args, min_n: int = MIN_PARALLEL):
    """kernel(lo, hi, *args) over [0, n) in ranges, on numba's number of threads (serially for n < min_n)."""
    nt = n_threads()
    if nt <= 1 or n < min_n:
        kernel(0, n, *args)
        return
    parts = nt * CHUNKS_PER_THREAD
    bounds = [n * p // parts for p in range(parts + 1)]
    pool = _get_pool(nt)
    futs = [pool.submit(kernel, bounds[p], bounds[p + 1], *args) for p in range(parts) if bounds[p + 1] > bounds[p]]
    for f in futs:
        f.result()


def map_threads(fn, items):
    """[fn(x) for x in items] on numba's number of threads (for numpy work that releases the GIL)."""
    items = list(items)
    nt = n_threads()
    if nt <= 1 or len(items) < 2:
        return [fn(x) for x in items]
    return list(_get_pool(nt).map(fn, items))
