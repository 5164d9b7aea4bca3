"""Size limits of a run, checked before anything is allocated or written.

``check(config)`` estimates the memory a run needs from its bead count and refuses (:class:`SizeError`, exit 2,
one line) a run that cannot fit in the memory available now, unless ``engine.memory_check = false``.  A bead
count the engine cannot index (pair indices are 32-bit) is refused even then.

The estimate, measured with ``ru_maxrss`` on BCC 30x30x30 (54 000 beads, one thread; see docs/reliability.md):

* the run itself: about 1 kB per bead at its peak (the state and pair-list arrays, ~116 B per bead as
  ``beadpress bench`` reports, plus the lattice build's temporaries and the text of an extended-XYZ frame),
  plus one force buffer of 24 B per bead per thread;
* structure identification of the final state (``output.identify``): about 4 kB per bead (measured 3.9 kB on
  the 54 000-bead BCC 30^3 file with the current classifier), budgeted at 5 kB.
"""

from __future__ import annotations

import math
import os

from beadpress.engine.lattice import beads_per_cell
from beadpress.errors import ConfigError

#: Peak bytes per bead of the run loop and its writers (measured, rounded up).
RUN_BYTES_PER_BEAD = 1100
#: Bytes per bead per thread of the force buffers.
THREAD_BYTES_PER_BEAD = 24
#: Peak bytes per bead of structure identification (measured, rounded up).
IDENTIFY_BYTES_PER_BEAD = 5_000
#: Most beads the engine can index (uint32 pair indices).
MAX_BEADS = 2**32 - 1


class SizeError(ConfigError):
    """A run too large for this machine (or for the engine); the message gives the estimate and the override."""


def beads(config) -> int:
    """Bead count of ``config``'s packing (exact, a Python int: no overflow)."""
    p = config.packing
    return beads_per_cell(p.lattice) * math.prod(int(c) for c in p.cells)


def estimate(config) -> int:
    """Peak bytes the run of ``config`` needs (see the module docstring)."""
    K = beads(config)
    threads = config.engine.threads or os.cpu_count() or 1
    per = RUN_BYTES_PER_BEAD + THREAD_BYTES_PER_BEAD * max(threads - 1, 0)
    if config.output.identify:
        per += IDENTIFY_BYTES_PER_BEAD
    return K * per


def available() -> int | None:
    """Bytes this process can still allocate: the least of MemAvailable, the cgroup's free limit and the
    address-space rlimit (None when none is known)."""
    found = []
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError, IndexError):
        pass
    if not found:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError, AttributeError):
            pass
    try:
        with open("/sys/fs/cgroup/memory.max") as fh:
            lim = fh.read().strip()
        if lim != "max":
            with open("/sys/fs/cgroup/memory.current") as fh:
                found.append(int(lim) - int(fh.read().strip()))
    except (OSError, ValueError):
        pass
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY:
            found.append(soft)  # an upper bound: what is mapped already counts against it too
    except (ImportError, OSError, ValueError):
        pass
    return max(min(found), 0) if found else None


def _gb(n: int) -> str:
    return f"{n / 1e9:.3g} GB"


def _cells(config) -> str:
    cells = "x".join(str(c) for c in config.packing.cells)
    return cells if len(cells) <= 40 else cells[:40] + "..."


def check_indexable(config) -> None:
    """SizeError unless the engine can index every bead of ``config`` (a property of the config alone, checked
    when a Config is built)."""
    K = beads(config)
    if K > MAX_BEADS:
        raise SizeError(f"packing.cells = {_cells(config)}: {K:.3g} beads, more than the engine's limit of "
                        f"{MAX_BEADS} (32-bit bead indices); choose fewer cells")


def check(config) -> None:
    """SizeError (one line) unless the run of ``config`` fits: a bead count the engine can index and, with
    ``engine.memory_check`` (the default), an estimated peak memory below what is available now."""
    K = beads(config)
    check_indexable(config)
    cells = _cells(config)
    if not getattr(config.engine, "memory_check", True):
        return
    need, have = estimate(config), available()
    if have is not None and need > have:
        ident = " (with output.identify, ~5 kB per bead; output.identify = false needs ~1 kB)" \
            if config.output.identify else ""
        raise SizeError(f"packing.cells = {cells}: {K} {config.packing.lattice} beads need about {_gb(need)} of "
                        f"memory{ident}, but only {_gb(have)} is available; choose fewer cells, or set "
                        "engine.memory_check = false to run anyway")
