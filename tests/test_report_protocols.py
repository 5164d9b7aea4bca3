"""The report's comparison under two protocols and both verdicts (report.protocol_table)."""

import pandas as pd

from beadpress.study import report


def _rows(n_cells, phases, as_stopped=None):
    rows = []
    for seed, ph in enumerate(phases):
        r = {"packing.lattice": "bcc", "packing.cells": n_cells, "packing.seed": seed, "lattice": "bcc",
             "N": n_cells, "sigma0": 1e6, "dsigma": 0.0, "status": "done", "converged": True, "phase": ph,
             "phi": 0.73, "E/E0": 1.4, "H/H0": 0.97, "stability": "stable"}
        if as_stopped is not None:
            r.update(as_stopped_phase=as_stopped[seed], as_stopped_phi=0.708, **{"as_stopped_E/E0": 1.0},
                     **{"as_stopped_H/H0": 1.0}, as_stopped_step=30000)
        rows.append(r)
    return rows


def test_each_published_point_under_each_protocol_and_verdict():
    ci16, bcc = "defect-free cI16", "defect-free bcc"
    default = pd.DataFrame(_rows(4, [ci16] * 5) + _rows(8, [ci16] * 4 + ["defective cI16"]))
    yade = pd.DataFrame(_rows(4, [ci16] * 3 + ["defective cI16"] * 2, as_stopped=[bcc] * 5)
                        + _rows(8, [ci16] * 5, as_stopped=[ci16] * 5))
    assert report.protocol_table({"size": default}) is None  # one protocol: the main table says it all
    table, score = report.protocol_rows({"size": default, "size-yade": yade})
    by = {point: cols for point, _, cols in table}
    d, a, c = (t for t, _, _ in report.PROTOCOLS)
    # BCC 4^3 "stays BCC": only YADE's as-stopped state is BCC; BCC 8^3 "defect-free cI16" everywhere
    assert (by["BCC 4³"][d]["k"], by["BCC 4³"][a]["k"], by["BCC 4³"][c]["k"]) == (0, 5, 0)
    assert (by["BCC 8³"][d]["k"], by["BCC 8³"][a]["k"], by["BCC 8³"][c]["k"]) == (4, 5, 5)
    assert score == {d: (1, 2), a: (2, 2), c: (1, 2)}
    md = report.protocol_table({"size": default, "size-yade": yade})
    row = next(ln for ln in md.splitlines() if ln.startswith("| BCC 4³"))
    assert row.split("|")[3:6] == [" 0/5 (0.00) ", " 5/5 (1.00) ✓ ", " 0/5 (0.00) "]
    assert "**2 of 2**" in md


def test_a_table_without_as_stopped_columns_drops_that_column():
    df = pd.DataFrame(_rows(8, ["defect-free cI16"] * 2))
    table, score = report.protocol_rows({"size": df, "size-yade": df})
    assert list(score) == [report.PROTOCOLS[0][0], report.PROTOCOLS[2][0]]
