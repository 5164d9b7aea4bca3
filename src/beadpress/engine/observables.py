"""Observables of a packing: stress, energy, density, enthalpy, coordination, unbalanced force.

Definitions (SI; K beads of volume V_p in a cell of volume V_c):
  Love-Weber stress  sigma = (1/V_c) sum_contacts f (x) l   (f the force on one bead, l the branch vector to
                     it from the other, through the right periodic image; compression negative, YADE's
                     convention: Shop::getStress);
  E = (1/K) sum_contacts 2/5 k delta^(5/2)  elastic energy per bead [J];
  phi = K V_p / V_c  packing fraction;  H = E + sigma0 V_p / phi  enthalpy per bead [J];
  Z = 2 N_contacts / K  mean coordination;  unbalanced = mean |net force| / mean |contact force|;
  kinetic = (1/K) sum 1/2 M |u|^2 (fluctuating velocities) [J per bead].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from beadpress.engine._kernels import engine as _k
from beadpress.engine._kernels import neighbors as _nb
from beadpress.engine.contact import HERTZ

#: Column order of timeseries.csv.
COLUMNS = ("step", "time", "sxx", "syy", "szz", "syz", "sxz", "sxy", "ex", "ey", "ez", "volume",
           "energy_per_bead", "phi", "enthalpy_per_bead", "kinetic_per_bead", "unbalanced", "coordination",
           "max_overlap_over_R")


@dataclass
class ForcePass:
    """Result of one force evaluation: forces (K, 3) [N], energy [J, total], virial W (3, 3) [N m] with
    sigma = W / V, contacts (number with overlap > 0), max_overlap [m], stiffness (3,) summed YADE
    stiffness per axis [N/m], sum_contact_force [N], sum_net_force [N]."""

    forces: np.ndarray
    energy: float
    virial: np.ndarray
    contacts: int
    max_overlap: float
    stiffness: np.ndarray
    sum_contact_force: float
    sum_net_force: float

    @property
    def unbalanced(self) -> float:
        K = self.forces.shape[0]
        if self.contacts == 0 or self.sum_contact_force <= 0:
            return float("inf")
        return (self.sum_net_force / K) / (self.sum_contact_force / self.contacts)


def _tensor(v) -> np.ndarray:
    xx, yy, zz, yz, xz, xy = v
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def evaluate(box, scaled, radius, k, kso=0.0, pairs=None, threads: int = 1, law=HERTZ, runs=None,
             mic: bool = False, parallel: bool = False) -> ForcePass:
    """Forces, energy and virial of beads at scaled positions ``scaled`` (K, 3) in the cell ``box`` (3,).

    ``pairs`` = (i, j, shift) may be given; otherwise all pairs within 2R are listed afresh.  ``law``: the
    contact law (a :class:`beadpress.engine.contact.ScalarLaw`) the force pass is compiled with.  ``runs``,
    ``mic``, ``parallel``, ``threads``: the step kernel's pair runs (then ``pairs`` are the pairs in no run),
    minimum image and ``threads`` chunks run in parallel (see ``_kernels.engine.force_sums``); the sums are then
    those of that split, equal to the serial pass's to round-off.
    """
    box = np.asarray(box, dtype=np.float64)
    if pairs is None:
        s_use = np.ascontiguousarray(np.mod(scaled, 1.0), dtype=np.float64)
        pairs = _nb.build_pairs(s_use, box, 2.0 * radius * (1.0 + 1e-9))
    else:  # the pairs' image shifts refer to the positions as they are (not wrapped)
        s_use = np.ascontiguousarray(scaled, dtype=np.float64)
    return from_sums(_k.force_sums(s_use, box, pairs, radius, k, kso, law=law, threads=threads, runs=runs, mic=mic,
                                   parallel=parallel))


def from_sums(r: dict) -> ForcePass:
    """The ForcePass of a kernel pass's dict (``_kernels.engine.force_sums``, ``primed_full_pass``)."""
    return ForcePass(forces=r["forces"], energy=r["energy"], virial=_tensor(r["virial"]), contacts=r["contacts"],
                     max_overlap=r["max_overlap"], stiffness=r["stiffness"], sum_contact_force=r["sum_contact_force"],
                     sum_net_force=r["sum_net_force"])


def enthalpy_per_bead(energy_per_bead: float, sigma0: float, bead_volume: float, phi: float) -> float:
    """H = E + sigma0 V_p / phi [J per bead]: the elastic energy per bead E [J] plus the work sigma0 V [Pa m^3] of
    the hydrostatic goal pressure sigma0 > 0 on the cell's volume per bead V_c / K = V_p / phi (V_p the bead
    volume [m^3], phi the packing fraction).  The crystal with the lowest H is the stable one at that pressure
    (zero temperature); a run's ``enthalpy_per_bead`` and :mod:`beadpress.study.phases`' H0 are this."""
    return energy_per_bead + sigma0 * bead_volume / phi


def sample(state, fp: ForcePass, radius: float, sigma0: float, mass: float) -> dict:
    """One row of observables (keys = COLUMNS) for ``state`` and its force pass ``fp``."""
    K = state.scaled.shape[0]
    V = state.cell.volume
    vp = 4.0 / 3.0 * np.pi * radius**3
    sig = fp.virial / V
    eps = state.strain
    E = fp.energy / K
    phi = K * vp / V
    return dict(step=state.step, time=state.time, sxx=sig[0, 0], syy=sig[1, 1], szz=sig[2, 2], syz=sig[1, 2],
                sxz=sig[0, 2], sxy=sig[0, 1], ex=eps[0], ey=eps[1], ez=eps[2], volume=V, energy_per_bead=E,
                phi=phi, enthalpy_per_bead=enthalpy_per_bead(E, sigma0, vp, phi),
                kinetic_per_bead=0.5 * mass * float((state.velocity**2).sum()) / K,
                unbalanced=fp.unbalanced, coordination=2.0 * fp.contacts / K,
                max_overlap_over_R=fp.max_overlap / radius)
