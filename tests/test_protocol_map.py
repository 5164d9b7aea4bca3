"""The protocol map (beadpress.study.protocol_map): agreement with the published points per protocol and
verdict, the heat map and tables, and the packaged sweep files."""

import numpy as np
import pandas as pd
import pytest

from beadpress.study import protocol_map as pm
from beadpress.study.sweep import expand, load_sweep


def _table():
    rows = []
    for cap in (0.1, 1.0):
        for n in (3, 4, 8):
            for seed in range(5):
                # at 1/s the controller stops on ideal BCC (as-stopped), which the kick takes down to cI16
                stopped = "defect-free bcc" if cap == 1.0 else "defect-free cI16"
                final = "defect-free cI16" if (n != 3 or seed < 2) else "defective cI16"
                rows.append({"loading.max_strain_rate": cap, "packing.cells": n, "packing.seed": seed,
                             "lattice": "bcc", "N": n, "sigma0": 1e6, "dsigma": 0.0, "status": "done",
                             "converged": True, "phase": final, "stability": "stable", "phi": 0.735, "E/E0": 1.4,
                             "H/H0": 0.97, "as_stopped_phase": stopped, "as_stopped_step": 1796,
                             "as_stopped_phi": 0.708, "as_stopped_E/E0": 1.0, "as_stopped_H/H0": 1.0})
    return pd.DataFrame(rows)


def test_agreement_per_protocol_and_verdict():
    df = _table()
    stop = pm.agreement({"cap": df}, "as-stopped")
    cert = pm.agreement({"cap": df}, "certified")
    row = lambda a, prot, point, pub: a[(a.protocol == prot) & (a.point == point) & (a.published == pub)].iloc[0]
    # published "BCC 3-7 stay BCC": only the fast cap's as-stopped state gives it
    assert row(stop, "YADE splitting, cap 1/s", "BCC 3³", "stays BCC")[["k", "n"]].tolist() == [5, 5]
    assert row(stop, "YADE splitting, cap 0.1/s", "BCC 3³", "stays BCC")["k"] == 0
    assert row(cert, "YADE splitting, cap 1/s", "BCC 3³", "stays BCC")["k"] == 0
    # published "8: defect-free cI16": both caps once certified
    r = row(cert, "YADE splitting, cap 1/s", "BCC 8³", "defect-free cI16")
    assert r["k"] == 5 and r["p"] == 1.0 and r["lo"] == pytest.approx(0.5655, abs=1e-4)
    assert row(cert, "YADE splitting, cap 0.1/s", "BCC 3³", "stays BCC")["missing"] == 0
    sc = {(p, v): (k, n) for p, v, k, n in pm.scores(pd.concat([stop, cert]))}
    assert sc[("YADE splitting, cap 1/s", "as-stopped")] == (2, 3)  # 3 and 4 stay BCC; 8 is not cI16
    assert sc[("YADE splitting, cap 0.1/s", "as-stopped")] == (1, 3)  # only 8 (cI16)
    assert sc[("YADE splitting, cap 1/s", "certified")] == (1, 3)
    assert set(stop.point) == {"BCC 3³", "BCC 4³", "BCC 8³"}
    # where a protocol does not give the published outcome, the map says what it gives instead
    assert row(stop, "YADE splitting, cap 0.1/s", "BCC 3³", "stays BCC")["most"] == "defect-free cI16 (5/5)"


def test_heatmap_and_markdown(tmp_path):
    df = _table()
    a = pd.concat([pm.agreement({"cap": df}, v) for v in ("as-stopped", "certified")])
    fig = pm.heatmap(a, tmp_path / "m.png")
    assert (tmp_path / "m.png").stat().st_size > 1000 and len(fig.axes) == 3  # two panels and a colour bar
    md = pm.markdown(a)
    assert "| YADE splitting, cap 1/s | as-stopped |" in md and "| BCC 3³ | stays BCC |" in md
    with pytest.raises(pm.ProtocolMapError):
        pm.heatmap(a.iloc[:0])


@pytest.mark.parametrize("quick", [False, True])
def test_packaged_protocol_sweeps_expand(quick):
    files = pm.sweep_files(quick)
    assert list(files) == list(pm.FILES)
    for name, f in files.items():
        pts = expand(load_sweep(f))
        seeds = {p.params["packing.seed"] for p in pts}
        assert len(seeds) >= 5, name  # every point an ensemble of >= 5 seeds
        cfg = pts[0].config
        assert cfg["loading"]["kick"] == 0.0  # the kick tied to the symmetry breaking
    assert np.isclose(len(expand(load_sweep(pm.sweep_files()["cap"]))), 4 * 11 * 5)
