"""The stability certificate for people: one line for a run's summary, a short text for ``beadpress stability``.

The certificate itself (what is computed, its units, its sources) is :mod:`beadpress.engine.stability`; this
module only words its ``to_dict()`` (the ``stability`` entry of summary.json).  Eigenvalues are stiffnesses
[N/m]; "x k" is an eigenvalue over the certificate's ``scale``, the mean diagonal stiffness of a bead (the
sum of its contact stiffnesses along one axis), so -1e-3 k is a soft mode whatever the material.
"""

from __future__ import annotations


def _modes(d: dict) -> str:
    n = int(d.get("negative_modes", 0))
    more = "" if d.get("negative_modes_complete", True) else " or more"
    return f"{n}{more} negative mode{'' if n == 1 and not more else 's'}"


def certificate_line(d: dict) -> str:
    """One line (<= 72 characters) of a certificate dict: verdict, negative modes, lowest eigenvalue [N/m]
    and relative to the contact stiffness k, e.g. ``stable, 0 negative modes, lowest 1.2e+03 N/m =
    3.4e-03 k``."""
    if not d:
        return "not certified (output.stability = false)"
    low = (d.get("lowest") or [float("nan")])[0]
    rel = (d.get("relative") or [float("nan")])[0]
    verdict = "stable" if d.get("stable") else "UNSTABLE"
    return f"{verdict}, {_modes(d)}, lowest {low:.2e} N/m = {rel:+.1e} k"


def describe(d: dict, what: str = "", beads: int | None = None) -> str:
    """The certificate dict ``d`` as a few labelled lines (``beadpress stability`` without ``--json``)."""
    low = d.get("lowest") or []
    rel = d.get("relative") or []
    goal = ", ".join(f"{g:.4g}" for g in d.get("goal", []))
    head = what or "packing"
    if beads is not None:
        head += f" ({beads} beads)"
    n = d.get("wave_vector") or [0, 0, 0]
    lines = [
        f"{head}, at the goal stress ({goal}) Pa",
        f"  verdict      {'stable' if d.get('stable') else 'UNSTABLE'}: {_modes(d)}, "
        f"{int(d.get('zero_modes', 0))} zero modes",
        f"  lowest       {low[0]:.3e} N/m = {rel[0]:+.2e} k" if low else "  lowest       none computed",
        f"  k            {d.get('scale', float('nan')):.3e} N/m (mean diagonal contact stiffness of a bead)",
        "  next         " + "  ".join(f"{x:+.2e}" for x in rel[1:6]) + " k" if len(rel) > 1 else "",
        f"  softest mode wave vector n = ({', '.join(str(int(x)) for x in n)}), "
        f"{100 * float(d.get('strain_fraction', 0.0)):.1f} % cell strain",
        f"  solver       {str(d.get('method', '?')).split(' (')[0]}, {int(d.get('dof', 0))} degrees of freedom",
        "  (--json prints every number)",
    ]
    return "\n".join(x for x in lines if x)


def main(argv=None) -> int:
    """``beadpress stability FILE [--frame K] [CONFIG] [--set ...] [--json]``: the certificate of any packing,
    as a few lines of text (``--json``: the certificate dict as JSON).

    Material and goal stress come from CONFIG/--set (a run directory: its config.toml); exit 0 when stable,
    6 when unstable (as ``beadpress run``), 2 on bad input."""
    import json
    import sys
    from pathlib import Path

    import numpy as np

    from beadpress.engine import rundir
    from beadpress.engine import start as bstart
    from beadpress.engine.config import Config, ConfigError
    from beadpress.engine.stability import certify, goal_of
    from beadpress.subcommand import OneLineParser, parse

    ap = OneLineParser(prog="beadpress stability", description="Lowest eigenvalues of the enthalpy Hessian of a "
                       "packing at the goal stress (beadpress.engine.stability).")
    ap.add_argument("file", type=Path, help="structure file (extended XYZ, LAMMPS dump, GSD) or run directory")
    ap.add_argument("config", nargs="?", type=Path, help="TOML config for material and loading (default: the "
                    "run directory's config.toml, else the defaults)")
    ap.add_argument("--frame", type=int, default=-1, help="frame of FILE (default -1: the last)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a key")
    ap.add_argument("--json", action="store_true", help="print the certificate as JSON instead of text")
    args, rc = parse(ap, argv)
    if args is None:
        return rc
    try:
        src = args.file
        if args.config is not None:
            cfg = Config.from_toml(args.config)
        else:
            rd = src if src.is_dir() else src.parent
            cfg = Config.from_toml(rd / rundir.CONFIG) if (rd / rundir.CONFIG).exists() else Config()
        cfg = cfg.with_overrides(args.set)
        box, pos = bstart.read(src, args.frame)
        m = cfg.material
        bstart.check_cell(box, m.radius, f"{str(src)!r}")
        c = certify(box, pos, m.radius, m.k, goal_of(cfg))
    except ConfigError as e:
        from beadpress.errors import one_line

        print(f"beadpress stability: error: {one_line(e)}", file=sys.stderr)
        return 2
    except (np.linalg.LinAlgError, ArithmeticError) as e:
        print(f"beadpress stability: error: {str(src)!r}: the Hessian cannot be analysed ({type(e).__name__}: "
              f"{' '.join(str(e).split())[:120]}); is it a packing of touching beads in metres?", file=sys.stderr)
        return 2
    d = c.to_dict()
    print(json.dumps(d, indent=2) if args.json else describe(d, str(src), len(pos)))
    return 0 if c.stable else 6
