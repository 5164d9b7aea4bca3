"""The study that ``beadpress reproduce`` reproduces: its sweep files and its published outcomes.

* :data:`SWEEPS` -- the sweep files (``<name>.toml``) of the package data ``beadpress/study/paper/``
  (:func:`default_sweeps`; ``quick/`` the subset that finishes in minutes), :data:`REQUIRED` those without
  which there is no report;
* :data:`PUBLISHED` -- each published outcome: (sweep, lattice, point column, values, published outcome,
  how it is read here, match), ``match(label) -> bool`` telling whether a run's verdict label is that outcome.

Read by :mod:`beadpress.study.reproduce` (which runs the sweeps), :mod:`beadpress.study.report` (which
compares) and :mod:`beadpress.study.protocol_map`; it imports none of them.
"""

from __future__ import annotations

from pathlib import Path

SWEEPS = ("size", "size-yade", "stress", "seeds", "evolution")
REQUIRED = ("size", "stress", "evolution")


def default_sweeps(quick: bool) -> Path:
    root = Path(__file__).resolve().parent / "paper"  # package data: a wheel has it too
    return root / "quick" if quick else root


def _has(*words, exclude=()):
    def match(label: str) -> bool:
        low = label.lower().split(" (not converged)")[0]
        return all(w in low for w in words) and not any(w in low for w in exclude)
    return match


def _is(phase):
    return lambda label: label.split(" / ")[0] == phase


#: (sweep, lattice, point column, values, published outcome, how it is read here, match)
PUBLISHED = [
    ("size", "bcc", "N", [3, 4, 5, 6, 7], "stays BCC", "verdict names bcc", _has("bcc")),
    ("size", "bcc", "N", [2, 8, 10, 12, 14, 16, 20, 24], "defect-free cI16", "verdict = defect-free cI16",
     _is("defect-free cI16")),
    ("size", "bcc", "N", [11, 13, 15, 17, 18, 19, 23, 25, 27, 29, 30], "defective cI16",
     "verdict = defective cI16", _is("defective cI16")),
    ("size", "bcc", "N", [22, 26], "defective FCC", "verdict names fcc, not defect-free",
     _has("fcc", exclude=("defect-free",))),
    ("size", "bcc", "N", [21, 28], "SH grains", "verdict names sh", _has("sh")),
    ("size", "sc", "N", [4], "defect-free HCP", "verdict = defect-free hcp", _is("defect-free hcp")),
    ("size", "sc", "N", "even", "HCP likely at even N", "verdict names hcp", _has("hcp")),
    ("size", "sc", "N", "all", "amorphous, φ ≈ 0.70", "verdict names amorphous", _has("amorphous")),
    ("stress", "bcc", "dsigma", "≥0.03", "12³: FCC from Δσ0/σ0 ≈ 0.03 (E −35 %)", "verdict names fcc",
     _has("fcc")),
    ("stress", "bcc", "dsigma", [0.0], "12³: BCC → cI16 (E +37 %)", "verdict names cI16", _has("ci16")),
]
