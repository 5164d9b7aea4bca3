"""beadpress outcomes: Wilson intervals, grouping, probabilities per group, JSON = text, bad input."""

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from beadpress.study import outcomes as bo


def _bp(*args, **kw):
    return subprocess.run([sys.executable, "-m", "beadpress.cli", *args], capture_output=True, text=True,
                          timeout=300, check=False, **kw)


def _formula(k, n, z=1.959963984540054):
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return c - h, c + h


@pytest.mark.parametrize("k,n", [(0, 1), (1, 1), (0, 5), (5, 5), (3, 5), (6, 10), (9, 10), (1, 10), (17, 40),
                                 (250, 1000)])
def test_wilson_against_formula_and_scipy(k, n):
    from scipy.stats import binomtest

    lo, hi = bo.wilson(k, n)
    flo, fhi = _formula(k, n)
    assert lo == pytest.approx(max(flo, 0.0), abs=1e-12) and hi == pytest.approx(min(fhi, 1.0), abs=1e-12)
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert lo == pytest.approx(ci.low, abs=1e-9) and hi == pytest.approx(ci.high, abs=1e-9)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_known_values():
    # 6 of 10 (the study's BCC 12^3 defect-free cI16): p = 0.6, [0.3127, 0.8318]
    lo, hi = bo.wilson(6, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.3127, 0.8318)
    lo, hi = bo.wilson(5, 5)
    assert hi == 1.0 and round(lo, 4) == 0.5655
    with pytest.raises(ValueError):
        bo.wilson(3, 0)
    with pytest.raises(ValueError):
        bo.wilson(4, 3)


def _table():
    rng = np.random.default_rng(1)
    rows = []
    plan = {("bcc", 4): ["defect-free cI16"] * 5,
            ("bcc", 8): ["defect-free cI16"] * 3 + ["defective cI16"] * 2,
            ("sc", 4): ["other crystal"] * 4 + ["defect-free hcp"]}
    for (lat, n), phases in plan.items():
        for seed, ph in enumerate(phases):
            rows.append({"packing.lattice": lat, "packing.cells": n, "packing.seed": seed, "lattice": lat, "N": n,
                         "sigma0": 1e6, "dsigma": 0.0, "status": "done", "converged": True, "phase": ph,
                         "phi": 0.7 + 0.01 * rng.random(), "E/E0": 1.4 + 0.1 * rng.random(),
                         "H/H0": 0.97 + 0.01 * rng.random()})
    rows.append({"packing.lattice": "bcc", "packing.cells": 8, "packing.seed": 9, "lattice": "bcc", "N": 8,
                 "sigma0": 1e6, "dsigma": 0.0, "status": "failed", "converged": False, "phase": "",
                 "phi": np.nan, "E/E0": np.nan, "H/H0": np.nan})
    return pd.DataFrame(rows)


def _frequencies(df):
    """Each group's outcome frequencies counted directly from the table (pandas), the check of bo.table."""
    done = df[df.status == "done"]
    return {(lat, n): (done[(done.lattice == lat) & (done["N"] == n)].phase.value_counts() /
                       ((done.lattice == lat) & (done["N"] == n)).sum()).to_dict()
            for lat, n in {(r.lattice, r.N) for r in df.itertuples()}}


def test_groups_probabilities_are_the_frequencies_and_stats(tmp_path):
    df = _table()
    groups = bo.table(df)
    assert [tuple(g.key.values()) for g in groups] == [("bcc", 4, 0.0, 1e6), ("bcc", 8, 0.0, 1e6),
                                                       ("sc", 4, 0.0, 1e6)]
    assert list(groups[0].key) == ["lattice", "N", "dsigma", "sigma0"]  # seed is what the ensemble runs over
    freq = _frequencies(df)
    for g in groups:
        assert {o.outcome: o.p for o in g.outcomes} == pytest.approx(freq[(g.key["lattice"], g.key["N"])])
    b8 = groups[1]
    assert b8.n == 5 and b8.failed == 1
    assert [(o.outcome, o.count) for o in b8.outcomes] == [("defect-free cI16", 3), ("defective cI16", 2)]
    assert b8.outcomes[0].ci == bo.wilson(3, 5)
    d = df[(df.N == 8) & (df.phase == "defective cI16")]
    m, s = b8.outcomes[1].stats["phi"]
    assert m == pytest.approx(d.phi.mean()) and s == pytest.approx(d.phi.std(ddof=1))
    # a single run: a mean, no sd
    m, s = groups[2].outcomes[1].stats["H/H0"]
    assert not math.isnan(m) and math.isnan(s)
    # --by a subset pools the groups
    pooled = bo.table(df, by=["lattice"])
    assert [g.n for g in pooled] == [10, 5]
    assert bo.probability(groups, lambda o: "cI16" in o, lattice="bcc") == (10, 10, 1.0, bo.wilson(10, 10))
    assert bo.probability(groups, lambda o: o == "defect-free cI16", lattice="bcc")[:2] == (8, 10)
    assert bo.probability(groups, lambda o: True, lattice="fcc") is None


def test_protocol_columns_and_not_converged_and_stability():
    df = _table()
    df["packing.perturbation"] = [1e-6] * 8 + [1e-3] * 8
    df.loc[0, "converged"] = False
    groups = bo.table(df)
    assert "packing.perturbation" in groups[0].key and len(groups) > 3
    labs = [o.outcome for g in groups for o in g.outcomes]
    assert "defect-free cI16 (not converged)" in labs
    # a certified-stable end state is named by its verdict alone; an unstable one is its own outcome
    df["stability"] = ["stable"] * len(df)
    assert {o.outcome for g in bo.table(df) for o in g.outcomes} == set(labs)
    df.loc[1, "stability"] = "unstable"
    labs2 = {o.outcome for g in bo.table(df) for o in g.outcomes}
    assert any(lab.endswith(" / unstable") for lab in labs2) and labs2 - set(labs) == \
        {lab for lab in labs2 if "unstable" in lab}


def test_cli_text_json_same_numbers(tmp_path):
    df = _table()
    df.to_parquet(tmp_path / "results.parquet", index=False)
    p = _bp("outcomes", str(tmp_path))
    assert p.returncode == 0, p.stderr
    assert "lattice = bcc, N = 8, dsigma = 0, sigma0 = 1e+06: 5 runs, 1 failed" in p.stdout
    assert "defective cI16" in p.stdout and "[0.118, 0.769]" in p.stdout  # wilson(2, 5)
    j = _bp("outcomes", str(tmp_path / "results.parquet"), "--json")
    assert j.returncode == 0, j.stderr
    data = json.loads(j.stdout)
    assert len(data) == 3
    freq = _frequencies(df)
    for g in data:
        assert {o["outcome"]: o["p"] for o in g["outcomes"]} == \
            pytest.approx(freq[(g["group"]["lattice"], g["group"]["N"])])
    g8 = data[1]
    assert g8["group"] == {"lattice": "bcc", "N": 8, "dsigma": 0.0, "sigma0": 1e6} and g8["failed"] == 1
    o = g8["outcomes"][1]
    assert o["outcome"] == "defective cI16" and o["count"] == 2 and o["p"] == 0.4
    assert o["ci95"] == pytest.approx(list(bo.wilson(2, 5)))
    assert f"[{o['ci95'][0]:.3f}, {o['ci95'][1]:.3f}]" in p.stdout
    assert f"{o['phi']['mean']:.4f} ± {o['phi']['sd']:.4f}" in p.stdout
    j2 = _bp("outcomes", str(tmp_path), "--by", "lattice", "--json")
    assert [g["runs"] for g in json.loads(j2.stdout)] == [10, 5]
    # repeated options add up ("--by lattice --by N" is "--by lattice N"), they do not replace each other
    j3 = _bp("outcomes", str(tmp_path), "--by", "lattice", "--by", "N", "--json")
    assert j3.stdout == _bp("outcomes", str(tmp_path), "--by", "lattice", "N", "--json").stdout
    assert [g["group"] for g in json.loads(j3.stdout)][0] == {"lattice": "bcc", "N": 4}


@pytest.mark.parametrize("args,word", [
    (["{tmp}/nope"], "do not exist"),
    (["{tmp}"], "results.parquet"),
    (["{tmp}/bad.csv"], "not a results table"),
    (["{tmp}/good.csv", "--by", "colour"], "'colour'"),
    (["{tmp}/good.csv", "--outcome", "verdict"], "'verdict'"),
    (["--json"], "required"),
])
def test_bad_input_one_line_exit_2(tmp_path, args, word):
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    _table().to_csv(tmp_path / "good.csv", index=False)
    p = _bp("outcomes", *[a.format(tmp=tmp_path) for a in args])
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and word in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_missing_results_answer_before_pandas_loads(tmp_path):
    code = ("import sys\nfrom beadpress.study import outcomes\nrc = outcomes.main(sys.argv[1:])\n"
            "print(rc, 'pandas' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "nope.csv")], capture_output=True, text=True)
    assert p.stdout.split() == ["2", "False"], (p.stdout, p.stderr)
    assert "do not exist" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_verdict_as_stopped_selects_the_controllers_state(tmp_path):
    df = _table()
    df["stability"] = "stable"
    # BCC 4: the controller stopped on ideal BCC, the certified end is cI16 (kicked down from the saddle)
    df["as_stopped_phase"] = np.where(df["N"] == 4, "defect-free bcc", df["phase"])
    df["as_stopped_step"] = np.where(df["status"] == "done", 1796, -1)
    df.loc[df.index[-2], "as_stopped_step"] = -1  # the test never passed in this run (sc 4, last seed)
    for c in ("phi", "E/E0", "H/H0"):
        df["as_stopped_" + c] = df[c] - 0.01
    cert = {g.key["N"] if g.key["lattice"] == "bcc" else "sc": g for g in bo.table(df)}
    stop = {g.key["N"] if g.key["lattice"] == "bcc" else "sc": g for g in bo.table(bo.as_verdict(df, "as-stopped"))}
    assert [o.outcome for o in cert[4].outcomes] == ["defect-free cI16"]
    assert [o.outcome for o in stop[4].outcomes] == ["defect-free bcc"]
    assert stop[4].outcomes[0].stats["phi"][0] == pytest.approx(cert[4].outcomes[0].stats["phi"][0] - 0.01)
    assert any(o.outcome.endswith("(not converged)") for o in stop["sc"].outcomes)
    assert bo.as_verdict(df) is df
    df.to_parquet(tmp_path / "results.parquet", index=False)
    p = _bp("outcomes", str(tmp_path), "--verdict", "as-stopped", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)[0]["outcomes"][0]["outcome"] == "defect-free bcc"
    bad = _bp("outcomes", str(tmp_path), "--verdict", "yade")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--verdict" in bad.stderr
    old = df.drop(columns=[c for c in df.columns if c.startswith("as_stopped")])
    with pytest.raises(bo.OutcomesError, match="as_stopped"):
        bo.as_verdict(old, "as-stopped")
