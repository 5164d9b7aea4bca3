"""Run configuration: TOML sections [packing], [material], [loading], [output], [engine].

Every key has a default (the study's defaults); validation names the key, the value and what is allowed
(:class:`ConfigError`).  ``Config.from_toml`` / ``Config.from_dict`` / ``Config.with_overrides`` build a
validated config; ``Config.to_dict`` gives the fully resolved one written as ``config.toml``.
"""

from __future__ import annotations

import contextvars
import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from beadpress.engine.contact import Hertz
from beadpress.engine.controller import PeriTriax
from beadpress.engine.integrator import MAX_DT_FACTOR
from beadpress.engine.lattice import LATTICES

# ConfigError lives in beadpress.errors (the size limits raise it too, without importing this module); it is
# re-exported here, where it is raised most
from beadpress.errors import ConfigError, clip, short


class _Section:
    """A config section: every field is coerced and checked on construction (the same rules and messages
    for the Python API, TOML files and ``--set``)."""

    section: ClassVar[str] = ""

    def __post_init__(self):
        _validate(self, self.section)


@dataclass(frozen=True)
class Packing(_Section):
    section: ClassVar[str] = "packing"
    lattice: str = "bcc"
    cells: tuple = (4, 4, 4)
    perturbation: float = 1e-6
    seed: int = 0
    ci16_x: float = 0.05
    noise: float = 0.0
    noise_model: str = "bead"
    start: str = ""
    start_frame: int = -1

    def __post_init__(self):
        super().__post_init__()
        if self.noise_model not in COUNTED_NOISE and self.noise > 1e-3:
            raise ConfigError(f"packing.noise = {self.noise!r}: must be 0 or a number in (0, 1e-3] (units of R, per "
                              f"bead, component and step) with noise_model = {self.noise_model!r} (\"ulp\" and "
                              f"\"splitting\" count ulps or a factor, up to {MAX_NOISE_ULPS:g})")


@dataclass(frozen=True)
class Material(_Section, Hertz):
    """[material]: the Hertz material (fields and defaults of :class:`~beadpress.engine.contact.Hertz`)."""

    section: ClassVar[str] = "material"


@dataclass(frozen=True)
class Loading(_Section):
    section: ClassVar[str] = "loading"
    sigma0: float = 1e6
    dsigma: float = 0.0
    # the controller's parameters default to PeriTriax's own (one set of defaults)
    max_strain_rate: float = PeriTriax.max_strain_rate
    max_unbalanced: float = PeriTriax.max_unbalanced
    rel_stress_tol: float = PeriTriax.rel_stress_tol
    abs_stress_tol: float = PeriTriax.abs_stress_tol
    damping: float = 0.9
    dt_factor: float = 0.5
    global_update: int = PeriTriax.global_update
    grow_damping: float = PeriTriax.grow_damping
    max_steps: int = 2_000_000
    allow_high_stress: bool = False
    on_unstable: str = "kick"
    kick: float = 1e-3
    max_kicks: int = 10
    kick_steps: int = 20_000

    def __post_init__(self):
        super().__post_init__()
        # built alone (Python API), a loading is checked against the default material; Config.from_dict,
        # which knows the material, and Config itself check it against the config's own material
        if not _MATERIAL_KNOWN.get():
            _check_stress(self, Hertz.young)

    @property
    def goal(self):
        """The goal stress (3,) [Pa] of this loading (:func:`beadpress.engine.controller.triaxial_goal`)."""
        from beadpress.engine.controller import triaxial_goal

        return triaxial_goal(self.sigma0, self.dsigma)

    def kick_size(self, perturbation: float) -> float:
        """The kick [units of R]: ``kick``, or with ``kick = 0`` the symmetry-breaking amplitude
        ``perturbation`` (packing.perturbation; :data:`TIED_KICK` when it is 0), so that one amplitude sets
        both how a run leaves the exact lattice and how it leaves a saddle."""
        if self.kick:
            return self.kick
        return perturbation if perturbation > 0 else TIED_KICK

    def controller(self) -> PeriTriax:
        """The PeriTriax controller of this loading: goal (-sigma0 + dsigma sigma0, -sigma0, -sigma0)."""
        return PeriTriax.triaxial(self.sigma0, self.dsigma, max_strain_rate=self.max_strain_rate,
                                  rel_stress_tol=self.rel_stress_tol, abs_stress_tol=self.abs_stress_tol,
                                  max_unbalanced=self.max_unbalanced, grow_damping=self.grow_damping,
                                  global_update=self.global_update)


@dataclass(frozen=True)
class Output(_Section):
    section: ClassVar[str] = "output"
    sample_every: int = 100
    frame_every: int = 0
    checkpoint_every: int = 100_000
    checkpoint_wall_s: float = 600.0
    identify: bool = True
    trajectory_format: str = "extxyz"
    stability: bool = True
    stability_relax_steps: int = 20_000


@dataclass(frozen=True)
class Engine(_Section):
    section: ClassVar[str] = "engine"
    skin: float = 0.15
    threads: int = 0
    memory_check: bool = True  # refuse a run whose estimated memory exceeds what is available (engine/limits.py)


#: what the run does when the stability certificate finds the converged state unstable (docs/validation.md):
#: "kick" -- displace the beads along the softest mode by ``loading.kick`` R and keep running (at most
#: ``loading.max_kicks`` times, then end as "unstable"), accepting no convergence for ``loading.kick_steps``
#: steps after a kick (time for a weakly unstable mode to grow) or until the unbalanced force has risen above
#: ``loading.max_unbalanced`` (the mode has grown); "stop" -- end at once as "unstable".
ON_UNSTABLE = ("kick", "stop")
#: loading.kick = 0 without an initial perturbation: a kick of this size (units of R)
TIED_KICK = 1e-6
#: persistent noise models (packing.noise_model): "bead" -- an independent random displacement of every bead,
#: keyed by (seed, step, bead id, component); "roundoff" -- keyed by (seed, step, the bit pattern of the
#: bead's net force component, component), so beads in bitwise identical environments move alike, as
#: round-off treats equal numbers alike (exact symmetries are kept, broken ones fed); "ulp" -- keyed as
#: "roundoff", with ``packing.noise`` counting ulps of each bead's absolute coordinate (YADE's round-off,
#: which grows with the cell; kernel ``add_ulp_noise``); "splitting" -- not noise: the residues of YADE's
#: first-order splitting of the homothetic motion (kernel ``add_splitting_residue``), times ``packing.noise``
#: (1 = YADE's), YADE's own, deterministic symmetry breaking.
NOISE_MODELS = ("bead", "roundoff", "ulp", "splitting")
#: the models whose packing.noise is a pure number (ulps, or a factor), not a length in R
COUNTED_NOISE = ("ulp", "splitting")
#: largest packing.noise of the "ulp" model (ulps per component and step)
MAX_NOISE_ULPS = 1000.0
#: A displacement below this fraction of the cell edge cannot be represented in scaled coordinates: it is
#: machine epsilon, 2^-52 = 2.2e-16, i.e. 2 ulp of a scaled coordinate in [0.5, 1) (smaller ones are rounded
#: to 0 or to whole ulps there, so the requested distribution is not what the beads get).
MIN_PERTURBATION_OVER_CELL = 2.0**-52

#: The most threads a run may ask for (the engine uses at most the cores numba sees).
MAX_THREADS = 1024
#: The largest magnitude of an integer key: the kernels take 64-bit integers, and steps are added to it.
MAX_INT = 2**62
#: Bounds of every derived scale of a config (bead mass, contact stiffness, time step, force and cell size):
#: outside them the kernels' double arithmetic underflows to 0 or overflows to inf.
_SCALE_RANGE = (1e-250, 1e250)

SECTIONS = {"packing": Packing, "material": Material, "loading": Loading, "output": Output, "engine": Engine}

# (kind, check, allowed-text) per key; kind in float, int, bool, str, cells
_POS = (lambda v: v > 0, "a number > 0")
_RULES = {
    ("packing", "lattice"): ("str", lambda v: v in LATTICES, "one of " + ", ".join(LATTICES)),
    ("packing", "cells"): ("cells", None, "an integer >= 1 or a list of three integers >= 1"),
    ("packing", "perturbation"): ("float", lambda v: 0 <= v < 0.5, "a number in [0, 0.5) (units of R)"),
    ("packing", "seed"): ("int", lambda v: v >= 0, "an integer >= 0"),
    ("packing", "ci16_x"): ("float", lambda v: 0 <= v < 0.125, "a number in [0, 0.125)"),
    ("packing", "start"): ("path", None, "a path to a structure file or run directory, or \"\" (build the lattice)"),
    ("packing", "start_frame"): ("int", lambda v: True, "an integer (Python index of the frame; -1 = last)"),
    ("packing", "noise_model"): ("str", lambda v: v in NOISE_MODELS, "one of " + ", ".join(NOISE_MODELS)),
    ("packing", "noise"): ("float", lambda v: 0 <= v <= MAX_NOISE_ULPS,
                           "0 or a number in (0, 1e-3] (units of R, per bead, component and step; with "
                           f"noise_model = \"ulp\" or \"splitting\": in (0, {MAX_NOISE_ULPS:g}], ulps or a "
                           "factor)"),
    ("material", "radius"): ("float",) + _POS,
    ("material", "young"): ("float",) + _POS,
    ("material", "poisson"): ("float", lambda v: -1 < v < 0.5, "a number in (-1, 0.5)"),
    ("material", "density"): ("float",) + _POS,
    ("loading", "sigma0"): ("float",) + _POS,
    ("loading", "dsigma"): ("float", lambda v: -10 < v < 1, "a number in (-10, 1) (dsigma >= 1 would be tension)"),
    ("loading", "max_strain_rate"): ("float",) + _POS,
    ("loading", "max_unbalanced"): ("float",) + _POS,
    ("loading", "rel_stress_tol"): ("float",) + _POS,
    ("loading", "abs_stress_tol"): ("float",) + _POS,
    ("loading", "damping"): ("float", lambda v: 0 <= v < 1, "a number in [0, 1)"),
    ("loading", "dt_factor"): ("float", lambda v: 0 < v <= MAX_DT_FACTOR,
                               f"a number in (0, {MAX_DT_FACTOR:g}] (larger time steps are unstable)"),
    ("loading", "global_update"): ("int", lambda v: v >= 1, "an integer >= 1"),
    ("loading", "grow_damping"): ("float", lambda v: 0 <= v <= 1, "a number in [0, 1]"),
    ("loading", "max_steps"): ("int", lambda v: v >= 1, "an integer >= 1"),
    ("loading", "allow_high_stress"): ("bool", None, "true or false"),
    ("loading", "on_unstable"): ("str", lambda v: v in ON_UNSTABLE, "one of " + ", ".join(ON_UNSTABLE)),
    ("loading", "kick"): ("float", lambda v: v == 0 or 1e-12 <= v <= 0.05,
                          "0 (tied to the symmetry breaking: packing.perturbation, or 1e-6 without one) or a number "
                          "in [1e-12, 0.05] (units of R)"),
    ("loading", "max_kicks"): ("int", lambda v: v >= 0, "an integer >= 0"),
    ("loading", "kick_steps"): ("int", lambda v: v >= 0, "an integer >= 0 (steps)"),
    ("output", "sample_every"): ("int", lambda v: v >= 1, "an integer >= 1"),
    ("output", "frame_every"): ("int", lambda v: v >= 0, "an integer >= 0 (0: final frame only)"),
    ("output", "checkpoint_every"): ("int", lambda v: v >= 0, "an integer >= 0 (0: never)"),
    ("output", "checkpoint_wall_s"): ("float", lambda v: v >= 0,
                                      "a number >= 0 (seconds of wall time between checkpoints; 0: never)"),
    ("output", "stability_relax_steps"): ("int", lambda v: 0 <= v <= 10**9, "an integer in [0, 1e9] (steps)"),
    ("output", "identify"): ("bool", None, "true or false"),
    ("output", "trajectory_format"): ("str", lambda v: v in ("extxyz", "gsd", "lammps-dump"),
                                      "one of extxyz, gsd, lammps-dump"),
    ("output", "stability"): ("bool", None, "true or false"),
    ("engine", "skin"): ("float", lambda v: 0 < v <= 2, "a number in (0, 2] (units of R)"),
    ("engine", "threads"): ("int", lambda v: 0 <= v <= MAX_THREADS,
                            f"an integer >= 0 and <= {MAX_THREADS} (0: all cores)"),
    ("engine", "memory_check"): ("bool", None, "true or false"),
}


class _Underflow(float):
    """A TOML float literal with nonzero digits that double precision rounds to 0 (e.g. 1e-400)."""

    text: str = ""


def _parse_float(text: str) -> float:
    """TOML float parser that marks literals underflowing to 0 (so validation can refuse them)."""
    v = float(text)
    if v == 0.0 and any(c in "123456789" for c in text.lower().split("e")[0]):
        u = _Underflow(0.0)
        u.text = text
        return u
    return v


def _coerce(section: str, key: str, value):
    kind, check, allowed = _RULES[(section, key)]
    name = f"{section}.{key}"
    if isinstance(value, _Underflow):
        raise ConfigError(f"{name} = {value.text}: underflows to 0 in double precision; must be {allowed}")
    bad = ConfigError(f"{name} = {short(value)}: must be {allowed}")
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad
        return value
    if kind == "path":
        if not isinstance(value, str):
            raise bad
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise bad
        if not check(value):
            # a case variant ("FCC") is not silently taken for the name it resembles
            hint = f" (did you mean {value.lower()!r}?)" if check(value.lower()) else ""
            raise ConfigError(f"{name} = {short(value)}: must be {allowed}{hint}")
        return value
    if kind == "cells":
        if isinstance(value, bool):
            raise bad
        if isinstance(value, int):
            value = [value] * 3
        if not isinstance(value, (list, tuple)) or len(value) != 3 or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value):
            raise bad
        return tuple(int(v) for v in value)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        if not -MAX_INT <= value <= MAX_INT:
            raise ConfigError(f"{name} = {short(value)}: must be {allowed}, of magnitude at most 2**62")
        if not check(value):
            raise bad
        return int(value)
    # float
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise bad
    value = float(value)
    if not math.isfinite(value) or not check(value):
        raise bad
    return value


#: set while Config.from_dict builds the sections (the material is then checked with the loading)
_MATERIAL_KNOWN = contextvars.ContextVar("beadpress_material_known", default=False)


def _validate(section_obj, section: str) -> None:
    """Coerce and check every field of a config section in place (frozen dataclass): ConfigError naming
    ``section.key``, the value and what is allowed."""
    for f in dataclasses.fields(section_obj):
        object.__setattr__(section_obj, f.name, _coerce(section, f.name, getattr(section_obj, f.name)))


def _check_stress(ld, young: float) -> None:
    """sigma0 within Hertz theory's range for a material of Young's modulus ``young``."""
    if ld.sigma0 > 1e-2 * young and not ld.allow_high_stress:
        raise ConfigError(f"loading.sigma0 = {ld.sigma0:g}: must be <= 1e-2 * material.young = "
                          f"{1e-2 * young:g} Pa (Hertz theory stops being valid); "
                          "set loading.allow_high_stress = true to override")
    if ld.sigma0 > 0.1 * young:
        raise ConfigError(f"loading.sigma0 = {ld.sigma0:g}: must be <= 0.1 * material.young = {0.1 * young:g} Pa "
                          "even with allow_high_stress (overlaps would exceed 0.2 R)")


def read_toml(path, what: str = "config file", error=None):
    """(text, table) of a TOML file; ``error`` (default ConfigError) with a one-line message otherwise."""
    error = error or ConfigError
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise error(f"{what} {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{what} {str(p)!r} cannot be read: {e}") from None
    try:
        return text, tomllib.loads(text, parse_float=_parse_float)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{what} {str(p)!r} is not valid TOML: {e}") from None
    except RecursionError:
        raise error(f"{what} {str(p)!r}: an array or table nested thousands of levels deep") from None
    except ValueError as e:  # an integer of more than 4300 digits
        raise error(f"{what} {str(p)!r} holds a value Python refuses to read ({clip(e, 120)})") from None


def _parse_value(text: str):
    """A ``--set`` value as people type it: TOML (``4``, ``[4, 4, 8]``, ``'sc'``, ``true``), a bare comma list
    (``4,4,8``), or else the text itself as a string."""
    def one(s):
        try:
            return tomllib.loads(f"v = {s}", parse_float=_parse_float)["v"]
        except tomllib.TOMLDecodeError:
            return s
    v = one(text)
    if isinstance(v, str) and "," in text and not text.startswith(("'", '"')):
        return [one(s.strip()) for s in text.split(",")]
    return v


def _suggest(word: str, options) -> str:
    m = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


@dataclass(frozen=True)
class Config:
    packing: Packing = field(default_factory=Packing)
    material: Material = field(default_factory=Material)
    loading: Loading = field(default_factory=Loading)
    output: Output = field(default_factory=Output)
    engine: Engine = field(default_factory=Engine)

    @classmethod
    def from_dict(cls, data: dict) -> Config:
        if not isinstance(data, dict):
            raise ConfigError(f"config must be a table of sections, got {type(data).__name__}")
        parts = {}
        token = _MATERIAL_KNOWN.set(True)
        try:
            cls._sections_from(data, parts)
        finally:
            _MATERIAL_KNOWN.reset(token)
        return cls(**parts)

    @staticmethod
    def _sections_from(data: dict, parts: dict) -> None:
        for sec, body in data.items():
            if sec not in SECTIONS:
                raise ConfigError(f"unknown section [{clip(sec)}]{_suggest(sec, SECTIONS)}; "
                                  f"allowed: {', '.join(SECTIONS)}")
            if not isinstance(body, dict):
                raise ConfigError(f"[{sec}] must be a table of keys, got {short(body)}")
            keys = {f.name for f in dataclasses.fields(SECTIONS[sec])}
            vals = {}
            for key, value in body.items():
                if key not in keys:
                    raise ConfigError(f"unknown key {sec}.{clip(key)}{_suggest(key, keys)}; "
                                      f"allowed in [{sec}]: {', '.join(sorted(keys))}")
                vals[key] = _coerce(sec, key, value)
            parts[sec] = SECTIONS[sec](**vals)

    @classmethod
    def from_toml(cls, path) -> Config:
        return cls.from_dict(read_toml(path)[1])

    def to_dict(self) -> dict:
        out = {}
        for sec in SECTIONS:
            d = dataclasses.asdict(getattr(self, sec))
            out[sec] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
        return out

    def with_overrides(self, assignments) -> Config:
        """Apply ``section.key=value`` strings (value parsed as TOML, else taken as a string)."""
        data = self.to_dict()
        for a in assignments:
            if "=" not in a:
                raise ConfigError(f"--set {short(a)}: expected section.key=value")
            lhs, rhs = a.split("=", 1)
            if lhs.count(".") != 1:
                raise ConfigError(f"--set {short(a)}: expected section.key=value with one dot in the key")
            sec, key = lhs.strip().split(".")
            try:
                value = _parse_value(rhs.strip())
            except RecursionError:
                raise ConfigError(f"--set {clip(lhs.strip())}=...: nested thousands of levels deep") from None
            except ValueError:
                raise ConfigError(f"--set {clip(lhs.strip())}=...: an integer of more than 4300 digits") from None
            data.setdefault(sec, {})[key] = value
        return Config.from_dict(data)

    def __post_init__(self):
        for sec, cls in SECTIONS.items():
            if not isinstance(getattr(self, sec), cls):
                got = type(getattr(self, sec)).__name__
                raise ConfigError(f"Config({sec}=...) must be a {cls.__name__}, got {got}")
        self._check_scales()  # before anything divides by them
        from beadpress.engine.limits import check_indexable

        check_indexable(self)  # before the perturbation check, whose cell edge would be absurd
        _check_stress(self.loading, self.material.young)
        self._check_perturbations()

    def _check_scales(self) -> None:
        """ConfigError unless every scale the kernels compute from this config is a normal double: the bead
        mass rho 4/3 pi R^3, the Hertz constant k, the time step, the force sigma0 R^2 and the cell edge (a
        radius of 1e-300 m makes the mass 0 and the time step a division by zero; 1e300 m overflows)."""
        m, ld, p = self.material, self.loading, self.packing
        lo, hi = _SCALE_RANGE
        try:
            from beadpress.engine.integrator import time_step

            scales = {"bead mass": m.mass, "Hertz constant k": m.k, "force sigma0 R^2": ld.sigma0 * m.radius**2,
                      "cell edge": 2.0 * m.radius * max(p.cells),
                      "time step": time_step(m.radius, m.young, m.density, ld.dt_factor)}
        except (ArithmeticError, ValueError):
            scales = {"material scales": math.inf}
        for what, v in scales.items():
            if not (math.isfinite(v) and lo <= abs(v) <= hi):
                raise ConfigError(f"material.radius = {m.radius:g}, material.young = {m.young:g}, material.density = "
                                  f"{m.density:g}, loading.sigma0 = {ld.sigma0:g}: the {what} ({v:.3g}) is outside "
                                  f"[{lo:g}, {hi:g}] (double precision cannot run it; beadpress is SI: metres, Pa, "
                                  "kg/m^3)")

    def _check_perturbations(self) -> None:
        m, p = self.material, self.packing
        for key, top in (("perturbation", "0.5)"), ("noise", "1e-3]")):
            value = getattr(p, key)
            if not value or (p.start and key == "perturbation") or (key == "noise" and p.noise_model in COUNTED_NOISE):
                # a start structure is not perturbed; ulps are representable by definition
                continue
            from beadpress.engine.lattice import unit_cell

            edge = float(max(unit_cell(p.lattice, m.radius, x=p.ci16_x)[0] * p.cells))
            low = MIN_PERTURBATION_OVER_CELL * edge / m.radius
            if value < low:
                raise ConfigError(f"packing.{key} = {value!r}: must be 0 or in [{low:.2g}, {top} for this cell "
                                  f"(units of R; a displacement below {MIN_PERTURBATION_OVER_CELL:.2g} of the cell "
                                  f"edge {edge:g} m is lost to round-off in scaled coordinates)")
