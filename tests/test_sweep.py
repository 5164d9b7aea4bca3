"""beadpress sweep: grid expansion, a tiny sweep on a real LocalCluster (2 workers), resume after a kill."""

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from beadpress.study.sweep import expand, load_sweep, run_name, run_sweep

TINY = """
[base.packing]
perturbation = 1e-6
[base.output]
sample_every = 200
[grid]
"packing.lattice" = ["sc", "bcc"]
"packing.cells" = [2]
"loading.dsigma" = [0.0]
"packing.seed" = [0, 1]
"""


def _bp(*args, **kw):
    return subprocess.run([sys.executable, "-m", "beadpress.cli", *args], capture_output=True, text=True,
                          timeout=300, check=False, **kw)


def test_names_and_expansion(tmp_path):
    assert run_name({"packing.lattice": "bcc", "packing.cells": 4, "loading.dsigma": 0.0, "packing.seed": 0}) \
        == "lattice=bcc_cells=4_dsigma=0_seed=0"
    assert run_name({"packing.cells": [2, 2, 3], "loading.dsigma": 0.03}) == "cells=2x2x3_dsigma=0.03"
    f = tmp_path / "s.toml"
    f.write_text(TINY)
    pts = expand(load_sweep(f))
    assert len(pts) == 4 and len({p.name for p in pts}) == 4
    assert all(p.config["engine"]["threads"] == 1 for p in pts)
    assert {p.beads for p in pts} == {8, 16}


@pytest.mark.parametrize("text,word", [
    ('[grid]\n"packing.lattise" = ["sc"]\n', "packing.lattise"),
    ('[grid]\n"packing.cells" = 3\n', "non-empty list"),
    ('[grid]\n"packing.cells" = [0]\n', "packing.cells"),
    ('[base.packing]\nlattice = "diamond"\n', "packing.lattice"),
    ('[grids]\n', "[grids]"),
    ('[grid\n', "not valid TOML"),
])
def test_bad_sweep_files(tmp_path, text, word):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    p = _bp("sweep", str(f), "--out", str(tmp_path / "out"))
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and word in p.stderr, p.stderr
    assert not (tmp_path / "out").exists()


def test_missing_sweep_file(tmp_path):
    p = _bp("sweep", str(tmp_path / "nope.toml"))
    assert p.returncode == 2 and "does not exist" in p.stderr


def test_local_cluster_keeps_a_silent_worker():
    """A paused machine (no heartbeats for minutes) must not make the local scheduler drop its workers: Dask's
    default worker-ttl of 5 minutes restarted every run in flight from its last checkpoint."""
    import dask

    from beadpress.study.sweep import dask_client

    with dask_client(0) as client:  # a scheduler and no worker process: the setting is the scheduler's
        assert client.cluster.scheduler.worker_ttl is None
    assert dask.config.get("distributed.scheduler.worker-ttl") not in (None, False)  # not changed for others


def _housekeeping():
    import dask

    return {k: dask.config.get(k) for k in ("distributed.worker.profile.enabled", "distributed.admin.tick.interval",
                                            "distributed.worker.memory.monitor-interval")}


def test_local_cluster_workers_run_without_the_profiler_and_with_slow_ticks():
    """The worker processes (where a run's CPU time is counted) get the local cluster's settings, not Dask's
    defaults (a profiler sampling every 10 ms, a tick every 20 ms: ~5 % of a core per worker)."""
    import dask

    from beadpress.study.sweep import LOCAL_CLUSTER_CONFIG, dask_client

    with dask_client(1) as client:
        (seen,) = client.run(_housekeeping).values()
    assert seen == {k: LOCAL_CLUSTER_CONFIG[k] for k in seen}
    assert dask.config.get("distributed.worker.profile.enabled") is True  # not changed for others


def test_tiny_sweep_local_cluster_two_workers(tmp_path):
    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    out = tmp_path / "sw"
    # one run made to fail: its config.toml path is taken by a directory
    bad = out / "runs" / "lattice=sc_cells=2_dsigma=0_seed=1" / "config.toml"
    bad.mkdir(parents=True)
    r = run_sweep(f, out=out, workers=2)
    assert r["failed"] == ["lattice=sc_cells=2_dsigma=0_seed=1"]
    err = (bad.parent / "error.txt").read_text()
    assert len(err.strip().splitlines()) == 1 and not (bad.parent / "summary.json").exists()
    df = pd.read_parquet(out / "results.parquet")
    csv = pd.read_csv(out / "results.csv")
    assert len(df) == len(csv) == 4 and df["name"].is_unique
    assert (out / "sweep.toml").read_text() == TINY
    for col in ["packing.lattice", "packing.cells", "loading.dsigma", "packing.seed", "steps", "converged", "phi",
                "E", "H", "E0", "H0", "phi0", "E/E0", "H/H0", "ex", "ey", "ez", "sxx", "syy", "szz", "phase",
                "frac_ci16", "wall_s"]:
        assert col in df.columns, col
    done = df[df.status == "done"]
    assert len(done) == 3
    b = done[done["packing.lattice"] == "bcc"]
    assert (b.phase == "defect-free cI16").all() and (b["phi"].round(4) == 0.7354).all()
    assert (b["H/H0"] < 1).all() and (b["E/E0"] > 1).all()
    row = done.iloc[0]
    assert row["E/E0"] == pytest.approx(row["E"] / row["E0"])
    s = json.loads((out / "runs" / row["name"] / "summary.json").read_text())
    assert row["phi"] == s["phi"] and row["steps"] == s["steps"]
    # retry: the failed run is rerun (once the obstacle is gone), the finished ones are not
    bad.rmdir()
    mtimes = {n: (out / "runs" / n / "summary.json").stat().st_mtime_ns for n in done["name"]}
    r2 = run_sweep(f, out=out, workers=0)
    assert r2["ran"] == 1 and not r2["failed"]
    assert {n: (out / "runs" / n / "summary.json").stat().st_mtime_ns for n in mtimes} == mtimes
    df2 = pd.read_parquet(out / "results.parquet")
    assert len(df2) == 4 and (df2.status == "done").all() and df2["name"].is_unique
    assert not (bad.parent / "error.txt").exists()


KILL = """
[base.packing]
lattice = "bcc"
cells = 2
[base.output]
identify = false
[grid]
"packing.seed" = [0, 1, 2, 3, 4, 5, 6, 7]
"""


@pytest.mark.slow
def test_killed_sweep_resumes_missing_runs_only(tmp_path):
    f = tmp_path / "kill.toml"
    f.write_text(KILL)
    out = tmp_path / "sw"
    proc = subprocess.Popen([sys.executable, "-m", "beadpress.cli", "sweep", str(f), "--out", str(out),
                             "--workers", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        while proc.poll() is None and len(list(out.glob("runs/*/summary.json"))) < 2:  # wait on the files
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGSTOP)  # frozen at once: no further run finishes while it is counted
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its Dask workers (same new session)
        proc.wait()
    before = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("runs/*/summary.json")}
    assert 2 <= len(before) < 8, "the sweep finished before it could be killed"
    assert not (out / "results.parquet").exists()
    p = _bp("sweep", str(f), "--out", str(out), "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert f"({8 - len(before)} run now" in p.stdout
    after = {q.parent.name: q.stat().st_mtime_ns for q in out.glob("runs/*/summary.json")}
    assert len(after) == 8 and all(after[n] == t for n, t in before.items())
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 8 and df["name"].is_unique and sorted(df["packing.seed"]) == list(range(8))
    assert (df.status == "done").all()


def test_results_table_carries_a_stability_certificate(tmp_path):
    """A summary with a stability certificate (newer engines) gives a column that outcomes groups by."""
    from beadpress.study import outcomes
    from beadpress.study.sweep import results_table

    f = tmp_path / "s.toml"
    f.write_text('[grid]\n"packing.seed" = [0, 1, 2]\n')
    pts = expand(load_sweep(f))
    out = tmp_path / "sw"
    (out / "runs").mkdir(parents=True)
    (out / "sweep.toml").write_text(f.read_text())
    certs = [{"stable": True, "negative_modes": 0}, {"stable": False, "negative_modes": 2}, None]
    for pt, cert in zip(pts, certs):
        rd = out / "runs" / pt.name
        rd.mkdir()
        s = {"steps": 10, "converged": True, "phi": 0.7, "energy_per_bead": 0.1, "enthalpy_per_bead": 5.0,
             "phase": "defect-free cI16"}
        if cert is not None:
            s["stability"] = cert  # the engine's certificate (engine.stability)
        (rd / "summary.json").write_text(json.dumps(s))
    df = results_table(out, pts)
    assert df["stability"].tolist()[:2] == ["stable", "unstable"] and pd.isna(df["stability"].iloc[2])
    labels = sorted(o.outcome for g in outcomes.table(df) for o in g.outcomes)
    assert labels == ["defect-free cI16", "defect-free cI16 / not certified", "defect-free cI16 / unstable"]
