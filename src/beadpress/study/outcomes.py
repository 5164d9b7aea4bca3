"""The study as probabilities: ``beadpress outcomes RESULTS [RESULTS ...] [--by KEY ...] [--outcome COL ...] [--json]``.

A collapse amplifies round-off, and at a given cell size the random perturbation decides between outcomes,
so one run per point is an anecdote.  This module aggregates the runs of one or more sweeps (their
``results.parquet`` / ``results.csv``, or the sweep directories) into outcome probabilities per group:

* **groups** (``--by``, default: every column present of ``lattice``, ``N``, ``dsigma``, ``sigma0`` and the
  *protocol* columns -- the sweep's grid keys other than the seed, e.g. ``packing.perturbation``,
  ``loading.max_strain_rate`` or a noise model --, each only where it is in the table);
* **outcome** of a run (``--outcome``, default: the structure verdict ``phase``, joined with a stability
  column ``stability`` / ``certificate`` / ``certified`` / ``stable`` where the table has one, and marked
  ``(not converged)`` when the run stopped at ``max_steps``);
* **verdict** (``--verdict``): ``certified`` (default; the end state, after any instability the stability
  certificate found was followed down) or ``as-stopped`` (where the controller's test first passed: what
  YADE's controller reports and the published table gives);
* per outcome: the count ``k`` of the ``n`` finished runs of the group, the probability ``p = k / n``
  with its **Wilson score 95 % interval** (:func:`wilson`), and the mean and sample standard deviation
  (``ddof = 1``; none for a single run) of phi, E/E0 and H/H0 over the runs with that outcome.

Failed and missing runs are not outcomes (they did not finish): they are counted per group
(``failed``, ``missing``) and left out of ``n``, so the probabilities of a group sum to 1.

``--json`` prints the same numbers as a JSON list of groups.  Bad input: one line naming what is wrong,
exit status 2.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

#: z of the two-sided 95 % interval (the 0.975 quantile of the standard normal)
Z95 = 1.959963984540054
GROUP_DEFAULT = ("lattice", "N", "dsigma", "sigma0")
#: grid keys that are already in GROUP_DEFAULT under another name, or that are what an ensemble runs over
_NOT_PROTOCOL = {"packing.lattice", "packing.cells", "loading.dsigma", "loading.sigma0", "packing.seed"}
STABILITY_COLUMNS = ("stability", "certificate", "certified", "stable")
QUANTITIES = (("phi", "phi"), ("E/E0", "E/E0"), ("H/H0", "H/H0"))


class OutcomesError(ValueError):
    """Unusable input (one-line message)."""


def wilson(k: int, n: int, z: float = Z95) -> tuple:
    """Wilson score interval (lo, hi) of a binomial proportion with ``k`` successes in ``n`` trials::

        p = k / n,   centre = (p + z^2 / 2n) / (1 + z^2 / n),
        half = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / 4n^2)

    (E. B. Wilson, JASA 22, 209 (1927)); the same as ``scipy.stats.binomtest(k, n).proportion_ci(
    method="wilson")``.  Unlike the normal (Wald) interval it stays inside [0, 1] and is not empty at
    k = 0 or k = n: 5 of 5 gives [0.566, 1]."""
    if n <= 0:
        raise ValueError(f"n = {n}: the interval needs at least one trial")
    if not 0 <= k <= n:
        raise ValueError(f"k = {k} outside 0 .. n = {n}")
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z / den * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
    lo, hi = centre - half, centre + half
    # exact ends at k = 0 / k = n (the formula gives them up to round-off)
    return (0.0 if k == 0 else max(0.0, lo), 1.0 if k == n else min(1.0, hi))


@dataclass
class Outcome:
    outcome: str
    count: int
    p: float
    ci: tuple
    stats: dict  # quantity -> (mean, sd)

    def to_dict(self) -> dict:
        return {"outcome": self.outcome, "count": self.count, "p": self.p, "ci95": list(self.ci),
                **{q: {"mean": _num(m), "sd": _num(s)} for q, (m, s) in self.stats.items()}}


@dataclass
class Group:
    key: dict  # group column -> value
    n: int
    failed: int
    missing: int
    outcomes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"group": {k: _num(v) for k, v in self.key.items()}, "runs": self.n, "failed": self.failed,
                "missing": self.missing, "outcomes": [o.to_dict() for o in self.outcomes]}


def _num(v):
    """JSON-friendly scalar: NaN -> None, numpy -> Python."""
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def read(sources):
    """One DataFrame of the rows of every results source (sweep directory or results file)."""
    from beadpress.study.sweep import SweepError, read_results

    if isinstance(sources, (str, Path)):
        sources = [sources]
    frames = []
    for s in sources:
        try:
            frames.append(read_results(s))
        except SweepError as e:
            raise OutcomesError(str(e)) from None
    if not frames:
        raise OutcomesError("no results given")
    import pandas as pd

    df = pd.concat(frames, ignore_index=True, sort=False)
    need = {"status", "phase", "lattice"}
    if not need <= set(df.columns):
        raise OutcomesError(f"{', '.join(map(str, sources))}: not a results table (lacks the columns "
                            f"{', '.join(sorted(need - set(df.columns)))})")
    return df


def default_groups(df) -> list:
    """lattice, N, dsigma, sigma0 and the protocol grid keys, those present and (but lattice) not all-NaN."""
    keys = [k for k in GROUP_DEFAULT if k in df.columns]
    keys += [c for c in df.columns if "." in c and c not in _NOT_PROTOCOL and c not in keys]
    return keys


def outcome_labels(df, columns=None) -> list:
    """The outcome of every row: ``columns`` joined by " / " (default: the verdict, a stability column if
    any), "(not converged)" appended for a run that did not converge."""
    if columns is None:
        columns = ["phase"] + [c for c in STABILITY_COLUMNS if c in df.columns][:1]
    out = []
    conv = df["converged"].tolist() if "converged" in df.columns else [True] * len(df)
    for (_, row), c in zip(df[list(columns)].iterrows(), conv):
        parts = []
        for col in columns:
            v = row[col]
            if col in STABILITY_COLUMNS:
                # a certified-stable end state is its verdict alone; an unstable or uncertified one is marked
                if any(v is u or (isinstance(v, str) and v == u) for u in (False, "unstable")) \
                        or (type(v).__name__ == "bool_" and not v):
                    parts.append("unstable")
                elif v is None or (isinstance(v, float) and math.isnan(v)):
                    parts.append("not certified")
                continue
            if isinstance(v, str):
                parts.append(v or "not identified")
            elif v is None or (isinstance(v, float) and math.isnan(v)):
                parts.append("not identified" if col == "phase" else f"no {col}")
            elif isinstance(v, (bool,)) or type(v).__name__ == "bool_":
                parts.append(col if v else f"not {col}")
            else:
                parts.append(f"{col} {v}")
        lab = " / ".join(parts)
        if not bool(c):
            lab += " (not converged)"
        out.append(lab)
    return out


def _stats(values) -> tuple:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (float("nan"), float("nan"))
    return (float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan"))


def table(df, by=None, outcome=None) -> list:
    """[Group] of ``df`` grouped by ``by`` (default :func:`default_groups`), outcomes by count, most first."""
    df = df.copy()
    by = list(by) if by else default_groups(df)
    missing_cols = [k for k in by if k not in df.columns]
    if missing_cols:
        raise OutcomesError(f"--by {missing_cols[0]!r}: no such column; the table has "
                            f"{', '.join(c for c in df.columns if not c.startswith('frac_'))}")
    if outcome:
        bad = [c for c in outcome if c not in df.columns]
        if bad:
            raise OutcomesError(f"--outcome {bad[0]!r}: no such column")
    df["_outcome"] = outcome_labels(df, outcome) if len(df) else []
    groups = []
    if not by:
        parts = [((), df)]
    else:
        parts = df.groupby(by, dropna=False, sort=True)
    for key, g in parts:
        key = key if isinstance(key, tuple) else (key,)
        done = g[g["status"] == "done"]
        grp = Group(key=dict(zip(by, key)), n=len(done), failed=int((g["status"] == "failed").sum()),
                    missing=int((~g["status"].isin(["done", "failed"])).sum()))
        counts = done["_outcome"].value_counts(sort=False)
        order = sorted(counts.index, key=lambda o: (-counts[o], o))
        for o in order:
            k = int(counts[o])
            d = done[done["_outcome"] == o]
            stats = {name: _stats(d[col]) if col in d.columns else (float("nan"),) * 2 for name, col in QUANTITIES}
            grp.outcomes.append(Outcome(outcome=o, count=k, p=k / len(done), ci=wilson(k, len(done)), stats=stats))
        groups.append(grp)
    return groups


#: the verdicts a run has (``--verdict``): "certified" -- the end state, after an instability found by the
#: stability certificate was followed down (the summary's phase, phi, E, H, joined with the certificate);
#: "as-stopped" -- the state where the controller's test first passed, what YADE's controller reports and
#: the paper tabulated (``as_stopped_*``; a run whose test never passed is "(not converged)").
VERDICTS = ("certified", "as-stopped")


def as_verdict(df, verdict: str = "certified"):
    """``df`` with the columns of ``verdict`` (:data:`VERDICTS`) under the names the tables use (phase, phi,
    E/E0, H/H0, converged); "certified" returns ``df`` itself."""
    if verdict not in VERDICTS:
        raise OutcomesError(f"--verdict {verdict!r}: must be one of {', '.join(VERDICTS)}")
    if verdict == "certified":
        return df
    if "as_stopped_phase" not in df.columns:
        raise OutcomesError("--verdict as-stopped: the table has no as_stopped_* columns (made before beadpress "
                            "recorded the as-stopped state; rerun the sweep to add them)")
    df = df.drop(columns=[c for c in STABILITY_COLUMNS if c in df.columns]).copy()
    for col in ("phase", "phi", "E/E0", "H/H0"):
        df[col] = df["as_stopped_" + col]
    df["converged"] = df["as_stopped_step"] >= 0
    return df


def outcomes(sources, by=None, outcome=None, verdict: str = "certified") -> list:
    """:func:`table` of the rows read from ``sources``, for the verdict ``verdict`` (:data:`VERDICTS`)."""
    return table(as_verdict(read(sources), verdict), by=by, outcome=outcome)


def probability(groups, match, **key) -> tuple:
    """(k, n, p, (lo, hi)) of the runs in the group ``key`` whose outcome satisfies ``match(label)``;
    None when no such group has finished runs.  ``key`` names group columns (others are summed over)."""
    k = n = 0
    for g in groups:
        if all(_same(g.key.get(c), v) for c, v in key.items()):
            n += g.n
            k += sum(o.count for o in g.outcomes if match(o.outcome))
    if n == 0:
        return None
    return k, n, k / n, wilson(k, n)


def _same(a, b) -> bool:
    try:
        return a == b or abs(float(a) - float(b)) <= 1e-12 * max(1.0, abs(float(b)))
    except (TypeError, ValueError):
        return False


# ----------------------------------------------------------------------------------------------- text
def _fmt_key(v) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return f"{int(v)}" if v.is_integer() and abs(v) < 1e6 else f"{v:g}"
    return str(v)


def _pm(m, s, spec=".4f") -> str:
    if math.isnan(m):
        return "–"
    return f"{m:{spec}}" + ("" if math.isnan(s) else f" ± {s:{spec}}")


def format_text(groups) -> str:
    """Plain-text table: a header line per group, one line per outcome."""
    lines = []
    for g in groups:
        head = ", ".join(f"{k} = {_fmt_key(v)}" for k, v in g.key.items()) or "all runs"
        extra = "".join([f", {g.failed} failed" if g.failed else "", f", {g.missing} missing" if g.missing else ""])
        lines.append(f"{head}: {g.n} runs{extra}")
        if not g.outcomes:
            lines.append("  (no finished runs)")
        w = max([len(o.outcome) for o in g.outcomes] + [7])
        if g.outcomes:
            lines.append(f"  {'outcome':<{w}}  {'k/n':>7}  {'p':>5}  {'95 % (Wilson)':<13}  {'phi':<17}  "
                         f"{'E/E0':<17}  {'H/H0':<17}")
        for o in g.outcomes:
            st = o.stats
            lines.append(f"  {o.outcome:<{w}}  {f'{o.count}/{g.n}':>7}  {o.p:5.3f}  "
                         f"[{o.ci[0]:.3f}, {o.ci[1]:.3f}]  {_pm(*st['phi']):<17}  {_pm(*st['E/E0']):<17}  "
                         f"{_pm(*st['H/H0']):<17}")
    return "\n".join(ln.rstrip() for ln in lines)


def format_markdown(groups, columns=None) -> str:
    """Markdown table, one row per (group, outcome)."""
    by = list(groups[0].key) if groups else []
    names = {"lattice": "lattice", "N": "N", "dsigma": "Δσ0/σ0", "sigma0": "σ0 [Pa]"}
    head = [names.get(k, k) for k in by] + ["runs", "outcome", "k", "p", "95 % CI (Wilson)", "φ", "E/E0", "H/H0"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g in groups:
        keys = [_fmt_key(v).upper() if k == "lattice" else _fmt_key(v) for k, v in g.key.items()]
        runs = f"{g.n}" + (f" (+{g.failed} failed)" if g.failed else "") + (f" (+{g.missing} missing)" if g.missing
                                                                             else "")
        if not g.outcomes:
            out.append("| " + " | ".join(keys + [runs, "–", "–", "–", "–", "–", "–", "–"]) + " |")
        for o in g.outcomes:
            st = o.stats
            out.append("| " + " | ".join(keys + [runs, o.outcome, str(o.count), f"{o.p:.2f}",
                                                 f"[{o.ci[0]:.2f}, {o.ci[1]:.2f}]", _pm(*st["phi"]),
                                                 _pm(*st["E/E0"], ".3f"), _pm(*st["H/H0"])]) + " |")
    return "\n".join(out)


# ----------------------------------------------------------------------------------------------- CLI
def main(argv=None) -> int:
    from beadpress.subcommand import OneLineParser, guarded, parse

    argv = list(sys.argv[1:] if argv is None else argv)
    p = OneLineParser(prog="beadpress outcomes",
                      description="Outcome probabilities (Wilson 95 % intervals) and mean ± sd of phi, E/E0, H/H0 "
                                  "per outcome, per group of a seed sweep.")
    p.add_argument("results", nargs="+", help="sweep directory or results.parquet / results.csv (several: pooled)")
    # action="extend": "--by A --by B" groups by both (with the default "store" the last one alone silently won)
    p.add_argument("--by", nargs="+", action="extend", metavar="KEY",
                   help="group columns (default: lattice N dsigma sigma0 and the protocol grid keys present)")
    p.add_argument("--outcome", nargs="+", action="extend", metavar="COL",
                   help="columns that make the outcome (default: phase and a stability column if present)")
    p.add_argument("--verdict", choices=VERDICTS, default="certified",
                   help="certified: the end state after an instability was followed down (default); as-stopped: "
                        "where the controller's test first passed (what YADE reports)")
    p.add_argument("--json", action="store_true", help="print the same numbers as JSON")
    args, rc = parse(p, argv)
    if args is None:
        return rc

    def show() -> int:
        from beadpress.study.sweep import unfinished_note

        groups = outcomes(args.results, by=args.by, outcome=args.outcome, verdict=args.verdict)
        if not groups:
            raise OutcomesError(f"{', '.join(map(str, args.results))}: the results table has no runs")
        note = unfinished_note(read(args.results))
        if note:  # after the table is made: an error stays one line
            print(f"beadpress outcomes: note: {note}", file=sys.stderr)
        print(json.dumps([g.to_dict() for g in groups], indent=2) if args.json else format_text(groups))
        return 0

    return guarded("beadpress outcomes", show, {OutcomesError: (2, "error: ")})


if __name__ == "__main__":
    raise SystemExit(main())
