"""Exact energies of the ideal reference crystals at the goal stress: ``beadpress phases``.

E0, H0, phi0 of a crystal are those of the *ideal* crystal (no perturbation) compressed to the goal stress
(-sigma0 + dsigma*sigma0, -sigma0, -sigma0) without collapsing.  They are solved for, not simulated:

* the crystal is built by :func:`beadpress.engine.lattice.build` with touching beads (the same start as a run, so
  the strains below are the strains a non-collapsing run would reach), as a small periodic cell;
* the cell edges are scaled by factors (s_x, s_y, s_z) and the Love-Weber stress sigma = W / V is taken
  from one force pass (:func:`beadpress.engine.observables.evaluate`);
* hydrostatic goal on a crystal whose stress is isotropic under uniform scaling (sc, bcc, fcc, ideal hcp,
  cI16): one scale factor s, found with ``brentq`` on -tr(sigma)/3 = sigma0 (to 1e-15);
* otherwise (simple hexagonal, whose axial and in-plane contacts differ; any deviatoric goal): the three
  factors from ``scipy.optimize.root`` on sigma_ii = goal_i, started from the hydrostatic solution;
* positions stay affine when every bead is a centre of inversion of the crystal (sc, bcc, fcc, sh), so the
  net force on every bead vanishes for any orthorhombic scaling.  hcp (site symmetry -6m2) stays affine
  only under a goal that is isotropic in its hexagonal (x, y) plane, which the engine's x-reduced goal is
  not, and cI16 (site symmetry 3) never is: for those the bead positions are relaxed too (``root`` on the net
  forces of beads 1..K-1 and the three stresses, bead 0 fixed against the translation);
* cI16 additionally has its Wyckoff parameter x relaxed: x minimises the enthalpy H(x) at the goal
  pressure (bounded scalar minimisation; at the minimum the symmetric internal force vanishes).

H = E + sigma0 * V_p / phi per bead (:func:`beadpress.engine.observables.enthalpy_per_bead`, also a run's
``enthalpy_per_bead``); the crystal with the lowest H is the stable one at that stress (frictionless Hertz
beads at zero temperature).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field

import numpy as np

from beadpress.engine import lattice as blat
from beadpress.engine.contact import Hertz
from beadpress.errors import BeadpressError

#: reference crystals of ``beadpress phases`` (the engine's lattices)
REFERENCE_LATTICES = blat.LATTICES
#: lattices whose every bead is an inversion centre: affine under any orthorhombic strain
AFFINE = {"sc", "bcc", "fcc", "sh"}
#: supercell (conventional cells per edge) used for the force passes; small but no self-image trouble
_CELLS = {"sc": 2, "bcc": 2, "fcc": 2, "hcp": 2, "sh": 2, "ci16": 1}
_FORCE_TOL = 1e-9  # residual |net force| / mean |contact force| accepted as balanced


class PhaseError(BeadpressError, ValueError):
    """Bad input to the reference calculation (one-line message)."""


@dataclass
class Reference:
    """The ideal crystal at the goal stress.  Energies in J per bead, stress in Pa (compression < 0)."""

    lattice: str
    sigma0: float
    dsigma: float
    phi: float
    energy_per_bead: float
    enthalpy_per_bead: float
    stress: list
    strain: list
    coordination: float
    scale: list
    relaxed: bool
    ci16_x: float | None = None
    max_overlap_over_R: float = 0.0
    residual_force: float = 0.0
    beads: int = 0
    notes: str = ""
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("extra")
        return d


def goal_stress(sigma0: float, dsigma: float = 0.0) -> np.ndarray:
    """The engine's goal (-sigma0 + dsigma*sigma0, -sigma0, -sigma0) [Pa]
    (:func:`beadpress.engine.controller.triaxial_goal`)."""
    from beadpress.engine.controller import triaxial_goal

    return triaxial_goal(sigma0, dsigma)


class _Cell:
    """A small ideal periodic cell and its force passes at scaled edges."""

    def __init__(self, lattice: str, mat: Hertz, x: float = 0.05, cells: int | None = None):
        self.lattice = lattice
        self.mat = mat
        n = _CELLS[lattice] if cells is None else cells
        box, pos = blat.build(lattice, n, mat.radius, perturbation=0.0, x=x)
        self.box0 = box
        self.s0 = np.mod(pos / box, 1.0)
        self.K = len(pos)

    def evaluate(self, scale, ds=None):
        from beadpress.engine.observables import evaluate

        box = self.box0 * np.asarray(scale, dtype=float)
        s = self.s0 if ds is None else self.s0 + ds
        return evaluate(box, s, self.mat.radius, self.mat.k, law=self.mat.law), box

    def stress(self, scale, ds=None) -> np.ndarray:
        fp, box = self.evaluate(scale, ds)
        return np.diag(fp.virial) / float(np.prod(box))

    def state(self, scale, sigma0, ds=None) -> dict:
        from beadpress.engine.observables import enthalpy_per_bead

        fp, box = self.evaluate(scale, ds)
        V = float(np.prod(box))
        phi = self.K * self.mat.volume / V
        E = fp.energy / self.K
        resid = 0.0
        if fp.contacts:
            resid = float(np.abs(fp.forces).max() / (fp.sum_contact_force / fp.contacts))
        H = enthalpy_per_bead(E, sigma0, self.mat.volume, phi)
        return {"phi": phi, "energy_per_bead": E, "enthalpy_per_bead": H,
                    "stress": (np.diag(fp.virial) / V).tolist(), "coordination": 2.0 * fp.contacts / self.K,
                    "max_overlap_over_R": fp.max_overlap / self.mat.radius, "residual_force": resid}


def _uniform_scale(cell: _Cell, sigma0: float) -> float:
    """Uniform scale factor s < 1 at which the mean pressure -tr(sigma)/3 equals sigma0 (brentq)."""
    from scipy.optimize import brentq

    def f(s):
        return -cell.stress([s, s, s]).mean() / sigma0 - 1.0

    lo = 1.0 - 1e-6
    while f(lo) > 0:  # sigma0 tiny: pressure already above it a hair below contact
        lo = 1.0 - (1.0 - lo) / 10.0
        if 1.0 - lo < 1e-15:
            raise PhaseError(f"sigma0 = {sigma0:g} Pa is too small to resolve")
    hi = 0.7
    if f(hi) < 0:
        raise PhaseError(f"sigma0 = {sigma0:g} Pa is beyond the contact model's range (overlap > 0.3 R)")
    return brentq(f, hi, lo, xtol=1e-16, rtol=4 * np.finfo(float).eps, maxiter=500)


def _triaxial_scale(cell: _Cell, goal: np.ndarray, start, ds=None) -> np.ndarray:
    """Three scale factors with sigma_ii = goal_i (scipy.optimize.root on log scales)."""
    from scipy.optimize import root

    sig0 = float(np.abs(goal).max())

    def resid(u):
        return (cell.stress(np.exp(u), ds) - goal) / sig0

    sol = root(resid, np.log(np.asarray(start, dtype=float)), method="hybr", options={"xtol": 1e-15})
    r = np.abs(resid(sol.x)).max()
    if r > 1e-9:
        raise PhaseError(f"{cell.lattice}: no affine state at the goal stress {goal.tolist()} Pa "
                         f"(residual {r:.2g}); the crystal does not support that load")
    return np.exp(sol.x)


def _relax_positions(cell: _Cell, goal: np.ndarray, scale, ds0=None):
    """Relax bead positions (bead 0 fixed) and the three scale factors to zero net force at the goal."""
    from scipy.optimize import root

    K = cell.K
    sig0 = float(np.abs(goal).max())
    ds0 = np.zeros((K, 3)) if ds0 is None else ds0
    fref = None

    def unpack(v):
        ds = np.zeros((K, 3))
        ds[1:] = v[3:].reshape(K - 1, 3) + ds0[1:]
        return np.exp(v[:3]), ds

    def resid(v):
        nonlocal fref
        sc, ds = unpack(v)
        fp, box = cell.evaluate(sc, ds)
        if fref is None:
            fref = fp.sum_contact_force / max(fp.contacts, 1)
        sig = np.diag(fp.virial) / float(np.prod(box))
        return np.concatenate([(sig - goal) / sig0, fp.forces[1:].ravel() / fref])

    v0 = np.concatenate([np.log(np.asarray(scale, dtype=float)), np.zeros(3 * (K - 1))])
    sol = root(resid, v0, method="lm", options={"xtol": 1e-15, "ftol": 1e-15, "maxiter": 20000})
    sc, ds = unpack(sol.x)
    return sc, ds, float(np.abs(resid(sol.x)).max())


def _ci16_enthalpy(x: float, mat: Hertz, sigma0: float) -> float:
    cell = _Cell("ci16", mat, x=x)
    s = _uniform_scale(cell, sigma0)
    return cell.state([s, s, s], sigma0)["enthalpy_per_bead"]


def relax_ci16_x(mat: Hertz, sigma0: float) -> float:
    """Wyckoff x of cI16 minimising the enthalpy at hydrostatic pressure sigma0."""
    from scipy.optimize import minimize_scalar

    xs = np.linspace(0.005, 0.12, 24)
    hs = [_ci16_enthalpy(x, mat, sigma0) for x in xs]
    i = int(np.argmin(hs))
    lo, hi = xs[max(i - 1, 0)], xs[min(i + 1, len(xs) - 1)]
    res = minimize_scalar(lambda x: _ci16_enthalpy(x, mat, sigma0), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-10})
    return float(res.x)


def reference(lattice: str, sigma0: float = 1e6, dsigma: float = 0.0, material: Hertz | None = None,
              *, ci16_x: float | None = None, goal=None) -> Reference:
    """E0, H0, phi0 (and stress, strain, coordination) of the ideal ``lattice`` at the goal stress.

    ``ci16_x``: for cI16, None relaxes x (default); a number keeps it fixed.  ``goal``: three principal
    stresses [Pa] to solve for instead of the engine's goal (e.g. the stress a run actually reached, which
    is within ``loading.rel_stress_tol`` of its goal); H still uses ``sigma0``.
    """
    mat = material or Hertz()
    if lattice not in REFERENCE_LATTICES:
        raise PhaseError(f"lattice {lattice!r}: must be one of {', '.join(REFERENCE_LATTICES)}")
    if not (sigma0 > 0 and math.isfinite(sigma0)):
        raise PhaseError(f"sigma0 = {sigma0!r}: must be a number > 0 (Pa)")
    if not (-10 < dsigma < 1):
        raise PhaseError(f"dsigma = {dsigma!r}: must be in (-10, 1)")
    notes = []
    x = None
    if lattice == "ci16":
        x = relax_ci16_x(mat, sigma0) if ci16_x is None else float(ci16_x)
        notes.append("x relaxed at sigma0" if ci16_x is None else "x fixed")
    cell = _Cell(lattice, mat, x=0.05 if x is None else x)
    aniso = dsigma != 0.0
    if goal is None:
        goal = goal_stress(sigma0, dsigma)
    else:
        goal = np.asarray(goal, dtype=float).reshape(3)
        aniso = bool(np.ptp(goal) > 0)
    s = _uniform_scale(cell, float(-goal.mean()))
    scale = np.array([s, s, s])
    ds = None
    if lattice == "sh" or aniso:
        scale = _triaxial_scale(cell, goal, scale)
    relaxed = False
    st = cell.state(scale, sigma0)
    if lattice not in AFFINE and aniso and st["residual_force"] > _FORCE_TOL:
        scale, ds, r = _relax_positions(cell, goal, scale)
        relaxed = True
        notes.append("positions relaxed (not affine under this goal)")
        if r > 1e-7:
            notes.append(f"relaxation residual {r:.1g}")
    st = cell.state(scale, sigma0, ds)
    return Reference(lattice=lattice, sigma0=float(sigma0), dsigma=float(dsigma), phi=st["phi"],
                     energy_per_bead=st["energy_per_bead"], enthalpy_per_bead=st["enthalpy_per_bead"],
                     stress=st["stress"], strain=np.log(scale).tolist(), coordination=st["coordination"],
                     scale=scale.tolist(), relaxed=relaxed, ci16_x=x,
                     max_overlap_over_R=st["max_overlap_over_R"], residual_force=st["residual_force"],
                     beads=cell.K, notes="; ".join(notes))


def table(sigma0: float = 1e6, dsigma: float = 0.0, material: Hertz | None = None,
          lattices=REFERENCE_LATTICES) -> list:
    """References of ``lattices``, most stable (lowest enthalpy) first."""
    refs = [reference(lat, sigma0, dsigma, material) for lat in lattices]
    return sorted(refs, key=lambda r: r.enthalpy_per_bead)


def format_table(refs) -> str:
    lines = [(f"{'rank':>4}  {'lattice':<7} {'phi':>9} {'E [J/bead]':>12} {'H [J/bead]':>12} "
             f"{'H-Hmin':>10} {'Z':>5}  notes")]
    hmin = refs[0].enthalpy_per_bead
    for i, r in enumerate(refs, 1):
        note = r.notes + (f" (x={r.ci16_x:.5f})" if r.ci16_x is not None else "")
        lines.append(f"{i:>4}  {r.lattice:<7} {r.phi:9.6f} {r.energy_per_bead:12.6f} "
                     f"{r.enthalpy_per_bead:12.6f} {r.enthalpy_per_bead - hmin:10.3e} {r.coordination:5.2f}  {note}")
    return "\n".join(lines)


def _material_from(args) -> tuple:
    from beadpress.engine.config import Config, ConfigError

    try:
        cfg = Config.from_toml(args.config) if args.config else Config()
        cfg = cfg.with_overrides(args.set or [])
    except ConfigError as e:
        raise PhaseError(str(e)) from None
    m = cfg.material
    return Hertz(m.radius, m.young, m.poisson, m.density), cfg


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from beadpress.subcommand import OneLineParser, guarded, parse

    p = OneLineParser(prog="beadpress phases",
                                description="Energy E, enthalpy H = E + sigma0 V_p / phi and density phi per bead "
                                            "of the ideal reference crystals at the goal stress, most stable first.")
    p.add_argument("--sigma0", type=float, help="goal stress in Pa (default: the config's, 1e6 = 1e-3 Y)")
    p.add_argument("--dsigma", type=float, help="deviatoric fraction (goal x stress -sigma0 + dsigma sigma0)")
    p.add_argument("--lattices", default=",".join(REFERENCE_LATTICES),
                   help=f"comma-separated subset of {','.join(REFERENCE_LATTICES)}")
    p.add_argument("--config", help="take the material (and sigma0, dsigma) from this run config")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a config key")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of the table")
    args, rc = parse(p, argv)
    if args is None:
        return rc

    def show() -> int:
        mat, cfg = _material_from(args)
        sigma0 = cfg.loading.sigma0 if args.sigma0 is None else args.sigma0
        dsigma = cfg.loading.dsigma if args.dsigma is None else args.dsigma
        lats = [s.strip().lower() for s in args.lattices.split(",") if s.strip()]
        if not lats:
            raise PhaseError("--lattices: give at least one lattice")
        for lat in lats:
            if lat not in REFERENCE_LATTICES:
                raise PhaseError(f"--lattices: {lat!r} is not one of {', '.join(REFERENCE_LATTICES)}")
        if not (math.isfinite(sigma0) and sigma0 > 0):
            raise PhaseError(f"--sigma0 {sigma0!r}: must be a number > 0 (Pa)")
        if sigma0 > 0.1 * mat.young:
            raise PhaseError(f"--sigma0 {sigma0:g}: must be <= 0.1 * young = {0.1 * mat.young:g} Pa "
                             "(overlaps would exceed 0.2 R)")
        refs = table(sigma0, dsigma, mat, lats)
        if args.json:
            print(json.dumps([r.to_dict() for r in refs], indent=2))
        else:
            print(f"sigma0 = {sigma0:g} Pa ({sigma0 / mat.young:g} Y), dsigma = {dsigma:g}; "
                  f"R = {mat.radius:g} m, Y = {mat.young:g} Pa, nu = {mat.poisson:g}")
            print(format_table(refs))
        return 0

    return guarded("beadpress phases", show, {PhaseError: (2, "error: ")})


if __name__ == "__main__":
    raise SystemExit(main())
