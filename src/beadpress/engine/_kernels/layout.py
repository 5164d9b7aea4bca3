"""The named structures the step kernel takes, and the one flat array they view.

A kernel call passes four named tuples (numba compiles attribute access on them to plain loads):

* :class:`System`  -- the beads, the cell and the material: what a step moves and the constants it uses;
* :class:`Pairs`   -- the Verlet list and its validity bookkeeping;
* :class:`Control` -- the PeriTriax parameters and its memory (views into ``State.controller``);
* :class:`Work`    -- scratch: per-thread force buffers and accumulators, and their sums.

The controller memory lives in one flat float64 array (so a checkpoint stores it as one field and a
resumed run continues bit for bit); :func:`memory` gives named views into it.  Nothing outside
``_kernels`` needs an offset.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# offsets of the controller memory (State.controller) -- private to the kernels
_M_STRESS = 0  # 3: stress as YADE keeps it (recomputed every global_update steps, predicted between)
_M_STIFF = 3  # 3: mean contact stiffness per axis
_M_PREV = 6  # 3: previous strain rates (prevGrow)
_M_STRAIN = 9  # 3
_M_UNB = 12  # current unbalanced force (NaN until first computed, as YADE's currUnbalanced)
_M_RATE = 13  # 3: strain rates (velGrad diagonal) now in force
MEMORY_SIZE = 16


class Memory(NamedTuple):
    """PeriTriaxController's memory, each a view (3,) [or (1,)] into the flat ``State.controller``."""

    stress: np.ndarray  # Pa, as YADE keeps it (exact every global_update steps, predicted between)
    stiffness: np.ndarray  # N/m, mean contact stiffness per axis
    prev_rate: np.ndarray  # 1/s, YADE's prevGrow
    strain: np.ndarray  # ln(L/L0) as the controller integrates it
    unbalanced: np.ndarray  # (1,) YADE's currUnbalanced, NaN until first computed
    rate: np.ndarray  # 1/s, strain rates (velocity-gradient diagonal) now in force


def new_memory() -> np.ndarray:
    """A fresh controller memory (flat, zeros, unbalanced force NaN)."""
    m = np.zeros(MEMORY_SIZE)
    m[_M_UNB] = np.nan
    return m


def memory(flat: np.ndarray) -> Memory:
    """Named views into the flat controller memory ``flat`` (MEMORY_SIZE,)."""
    if flat.shape != (MEMORY_SIZE,) or flat.dtype != np.float64:
        raise ValueError(f"controller memory must be float64 of shape ({MEMORY_SIZE},), got {flat.dtype} "
                         f"{flat.shape}")
    return Memory(flat[_M_STRESS:_M_STRESS + 3], flat[_M_STIFF:_M_STIFF + 3], flat[_M_PREV:_M_PREV + 3],
                  flat[_M_STRAIN:_M_STRAIN + 3], flat[_M_UNB:_M_UNB + 1], flat[_M_RATE:_M_RATE + 3])


class System(NamedTuple):
    """Beads, cell and material as the step kernel sees them (SI)."""

    s: np.ndarray  # (K, 3) scaled positions (x = s L)
    u: np.ndarray  # (K, 3) fluctuating velocities, m/s
    L: np.ndarray  # (3,) cell edges, m (updated in place)
    Lref: np.ndarray  # (3,) cell edges at zero strain, m
    radius: float  # m
    k: float  # contact-law constant (Hertz: N m^-1.5)
    kso: float  # Mindlin shear-stiffness constant (the controller's stiffness estimate)
    mass: float  # kg
    dt: float  # s
    damping: float  # Cundall local damping
    max_overlap: float  # m: a larger overlap is a blow-up
    min_cell: float  # m: a shorter cell edge is a blow-up
    ids: np.ndarray  # (K,) int64 original bead index (keys the persistent noise, so re-sorting keeps it)
    noise: float  # m: amplitude of the persistent random displacement per bead, component and step (0: none)
    noise_model: int  # 0: keyed by bead id ("bead"); 1: keyed by the bead's net force bits ("roundoff"); 2: as 1,
    # in ulps of the absolute coordinate ("ulp", noise then counts ulps, not metres)
    seed: int  # seed of the persistent noise (a counter-based hash of (seed, step, id, component))


class Pairs(NamedTuple):
    """The Verlet list as the force pass takes it (constant-offset runs and the other pairs, sorted by i) and
    what decides when it must be rebuilt."""

    i: np.ndarray  # (P,) uint32, the pairs in no run
    j: np.ndarray  # (P,) uint32
    shift: np.ndarray  # (P, 3) int8 image shifts n
    runs: np.ndarray  # (M, 3) uint32 rows (i0, j0, n): the pairs (i0 + t, j0 + t), t < n (nearest images)
    drift: np.ndarray  # (1,) bound on any bead's displacement since the build, m (updated in place)
    lengths: np.ndarray  # (3,) cell edges at the build, m
    rlist: float  # list radius, m
    minimum_image: bool  # every listed pair is its nearest image (see PairList.minimum_image)
    spans: np.ndarray  # (S, 3) int64 which beads each thread kicks (engine.kick_spans of this list and T threads)
    sp0: np.ndarray  # (T + 1,) int64 thread t's spans are rows sp0[t] to sp0[t + 1]


class Control(NamedTuple):
    """PeriTriaxController: parameters (goal vector with mask, tolerances) and memory views."""

    goal: np.ndarray  # (3,) Pa (stress-controlled axes) or ln strain (strain-controlled)
    mask: np.ndarray  # (3,) 1.0 = stress-controlled, 0.0 = strain-controlled
    max_rate: np.ndarray  # (3,) 1/s
    rel_tol: float
    abs_tol: float  # Pa
    max_unbalanced: float
    grow_damping: float
    global_update: int  # steps between exact stress/stiffness evaluations
    memory: Memory


class Work(NamedTuple):
    """Scratch of the step kernel: per-thread force buffers and accumulators and their sums."""

    fbuf: np.ndarray  # (T, 3, K) N, one row per component
    acc: np.ndarray  # (T, NACC) per-thread sums (engine.py names the entries)
    tot: np.ndarray  # (NACC,) the sums of the last force pass
    s: np.ndarray  # (3, K) the scaled positions as the kernel steps them (component rows; System.s on return)
    u: np.ndarray  # (3, K) the fluctuating velocities, likewise
    primed: np.ndarray  # (1,) int64: 1 while fbuf / acc hold the full pass of the rows s (Simulation.sample's)


def control(goal, mask, max_rate, rel_tol, abs_tol, max_unbalanced, grow_damping, global_update,
            flat_memory) -> Control:
    """The Control tuple from PeriTriax parameters and the flat memory array it updates in place."""
    return Control(np.asarray(goal, dtype=np.float64), np.asarray([1.0 if m else 0.0 for m in mask]),
                   np.broadcast_to(np.asarray(max_rate, dtype=np.float64), (3,)).copy(), float(rel_tol),
                   float(abs_tol), float(max_unbalanced), float(grow_damping), int(global_update),
                   memory(flat_memory))
