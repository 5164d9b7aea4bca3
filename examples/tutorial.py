"""beadpress in a few minutes: run a small crystal, look at it, run a small ensemble, read its outcomes.

A literate script: read it top to bottom, or run it (about half a minute on two cores)::

    python examples/tutorial.py [WORKDIR]         # WORKDIR default: ./tutorial-runs

Every number beadpress handles is SI: metres, pascals, seconds, joules.  Stress is negative in compression
(as in YADE).  The test suite runs this file (tests/test_tutorial.py), so what it shows stays true.
"""

import sys
from pathlib import Path

import beadpress

work = Path(sys.argv[1] if len(sys.argv) > 1 else "tutorial-runs")
work.mkdir(parents=True, exist_ok=True)

# --------------------------------------------------------------------------------------------------------------
# 1. One run.  A Config holds every setting ([packing], [material], [loading], [output], [engine], as in a TOML
#    file); with_overrides takes the same "section.key=value" strings as `beadpress run --set`.  BCC with 2x2x2
#    conventional cells is 16 beads: it compresses to sigma0 = 1e6 Pa in about a second.
cfg = beadpress.Config().with_overrides(["packing.lattice='bcc'", "packing.cells=2", "output.frame_every=5000"])
res = beadpress.run(cfg, out=work / "bcc2")
print("status:", res.summary["status"], "after", res.summary["steps"], "steps")

# Running the same cell again (a notebook re-running its cell) does not run it again: it returns the finished
# result from the run directory and says so on stderr.  force=True would discard it and run afresh.
again = beadpress.run(cfg, out=work / "bcc2")
assert again.reused and again.summary["steps"] == res.summary["steps"]

# --------------------------------------------------------------------------------------------------------------
# 2. Look at it.  The summary (summary.json) has every number; the one-screen text is what `beadpress run` prints.
from beadpress.cli import human_summary  # noqa: E402 (imports where they are first needed, as in a notebook)

print(human_summary(res.summary, res.outdir, cfg.loading.sigma0))

# The time series (timeseries.csv) as a pandas DataFrame: one row per sample, stresses in Pa, log strains.
ts = res.timeseries
print(ts[["step", "sxx", "phi", "unbalanced"]].tail(3).to_string(index=False))
assert ts["step"].iloc[-1] == res.summary["steps"]

# The final state: positions in metres in the periodic cell, as ASE Atoms (or res.state for the arrays).
atoms = res.atoms()
print(len(atoms), "beads, cell edges", atoms.cell.lengths(), "m")

# What structure is it?  beadpress.structure takes any (box, positions): here the final state.
from beadpress.structure import identify  # noqa: E402

verdict = identify(atoms.cell.lengths(), atoms.get_positions(), radius=cfg.material.radius)
print("verdict:", verdict.phase, "| fractions:", {k: round(v, 2) for k, v in verdict.fractions.items() if v > 0})
assert verdict.phase == res.summary["phase"]

# Is it mechanically stable at the goal stress?  The certificate's lowest eigenvalue is in N/m and relative to
# the contact stiffness k; stable means no negative mode.
from beadpress.engine.stability_cli import certificate_line  # noqa: E402

print("stability:", certificate_line(res.summary["stability"]))

# A picture: initial and final state side by side, beads coloured by their structure class.
from beadpress.study import figures, render  # noqa: E402

figures.save(render.render(res.outdir), work / "bcc2.png")

# --------------------------------------------------------------------------------------------------------------
# 3. A small ensemble.  The outcome of a collapse depends on the random perturbation of the start (its seed), so
#    every point of the study is an ensemble over seeds.  A sweep file names a base config and a grid; here SC
#    and BCC 2x2x2 with three seeds each, run one after the other (workers=0: no Dask cluster).
from beadpress.study import outcomes  # noqa: E402
from beadpress.study.sweep import run_sweep  # noqa: E402

(work / "ensemble.toml").write_text("""
[sweep]
name = "tutorial"

[base.packing]
cells = 2
perturbation = 1e-3

[grid]
"packing.lattice" = ["sc", "bcc"]
"packing.seed" = [0, 1, 2]
""")
sweep = run_sweep(work / "ensemble.toml", out=work / "ensemble", workers=0)
print(sweep["points"], "runs,", len(sweep["failed"]), "failed")

# --------------------------------------------------------------------------------------------------------------
# 4. Read its outcomes: per lattice, the probability of each outcome over the seeds with its Wilson 95 %
#    interval (what `beadpress outcomes DIR` prints).
groups = outcomes.table(sweep["table"], by=["lattice"])
print(outcomes.format_text(groups))
for g in groups:
    best = g.outcomes[0]
    print(f"{g.key['lattice'].upper()}: most probable {best.outcome!r}, P = {best.p:.2f} "
          f"[{best.ci[0]:.2f}, {best.ci[1]:.2f}] over {g.n} seeds")
    assert g.n == 3 and abs(sum(o.p for o in g.outcomes) - 1.0) < 1e-12

# The same outcomes as a figure: one colour per outcome, the same in every figure beadpress draws.
figures.save(figures.outcome_map(work / "ensemble"), work / "ensemble-outcomes.png")
print("wrote", work / "bcc2.png", "and", work / "ensemble-outcomes.png")
