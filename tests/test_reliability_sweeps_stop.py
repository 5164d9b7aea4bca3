"""Sweeps under concurrency and signals: two sweeps on one directory lose no run's
files, a sweep directory is bound to its sweep file, a silent scheduler is given up on, and SIGINT/SIGTERM
checkpoint every run in flight and write the table of what finished.  See docs/reliability.md."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from beadpress.engine import rundir
from beadpress.study import sweep as bsw

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}

# four runs of about a second each: long enough for two sweeps to overlap
SHORT = """[base.packing]
lattice = "sc"
cells = 3
[base.output]
identify = false
stability = false
[base.loading]
max_steps = 80000
[grid]
"packing.seed" = [0, 1, 2, 3]
"""
# runs that never converge: stopped only by a signal
ENDLESS = """[base.packing]
lattice = "sc"
cells = 4
[base.output]
identify = false
stability = false
checkpoint_every = 0
[base.loading]
max_steps = 100000000
max_unbalanced = 1e-14
rel_stress_tol = 1e-14
[grid]
"packing.seed" = [0, 1, 2]
"""


def _sweep(f, out, *extra):
    return [sys.executable, "-m", "beadpress.cli", "sweep", str(f), "--out", str(out), "--quiet", *extra]


def _files(out):
    return {p.name: sorted(q.name for q in p.iterdir()) for p in (out / "runs").iterdir()}


def test_two_sweeps_on_one_directory_lose_nothing(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(SHORT)
    out = tmp_path / "sw"
    a = subprocess.Popen(_sweep(f, out, "--workers", "0"), env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    t0 = time.monotonic()
    while not (out / "runs").exists() and time.monotonic() - t0 < 60:
        time.sleep(0.05)
    time.sleep(1.5)
    b = subprocess.run(_sweep(f, out, "--workers", "0"), env=ENV, capture_output=True, text=True, timeout=300)
    a_err = a.communicate(timeout=300)[1]
    for rc, err in ((a.returncode, a_err), (b.returncode, b.stderr)):
        assert rc in (0, 1), err
        assert "Traceback" not in err
        if rc == 1:  # a run the other sweep held is named, not failed
            assert "in use by another process" in err and "failed:" not in err, err
    want = ["config.toml", "final.extxyz", "summary.json", "timeseries.csv"]
    assert _files(out) == {f"seed={i}": want for i in range(4)}
    c = subprocess.run(_sweep(f, out, "--workers", "0"), env=ENV, capture_output=True, text=True, timeout=300)
    assert c.returncode == 0 and "4/4 runs done (0 run now" in c.stdout, c.stderr
    assert all(rundir.status(out / "runs" / f"seed={i}")["state"] == "done" for i in range(4))


def test_a_run_locked_by_another_holder_is_left_untouched(tmp_path):
    rd = tmp_path / "sw" / "runs" / "x"
    rd.mkdir(parents=True)
    (rd / "config.toml").write_text("precious")
    held = threading.Event()
    release = threading.Event()

    def hold():
        with rundir.lock(rd):
            held.set()
            release.wait(30)

    t = threading.Thread(target=hold)
    t.start()
    held.wait(10)
    try:
        r = bsw.run_point({}, str(rd))
    finally:
        release.set()
        t.join()
    assert r["busy"] and not r["ok"]
    assert sorted(p.name for p in rd.iterdir()) == ["config.toml"] and (rd / "config.toml").read_text() == "precious"


def test_a_different_sweep_is_refused_in_a_sweep_directory(tmp_path, capsys):
    tiny = SHORT.replace("max_steps = 80000", "max_steps = 200").replace("[0, 1, 2, 3]", "[0]")
    f = tmp_path / "a.toml"
    f.write_text(tiny)
    out = tmp_path / "sw"
    assert bsw.main([str(f), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    kept = (out / "sweep.toml").read_text()
    g = tmp_path / "b.toml"
    g.write_text(tiny.replace('"packing.seed" = [0]', '"packing.cells" = [2]'))
    capsys.readouterr()
    assert bsw.main([str(g), "--out", str(out), "--workers", "0", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds another sweep" in err[0], err
    assert (out / "sweep.toml").read_text() == kept
    g.write_text(tiny.replace("[0]", "[0, 1]"))  # the same sweep grown by a seed is the same sweep
    assert bsw.main([str(g), "--out", str(out), "--workers", "0", "--quiet"]) == 0


def test_a_failed_run_is_named_in_the_exit_message(tmp_path, capsys, monkeypatch):
    f = tmp_path / "a.toml"
    f.write_text(SHORT.replace("max_steps = 80000", "max_steps = 200"))
    real = bsw.run_point

    def flaky(config, rd):
        if rd.endswith("seed=2"):
            Path(rd).mkdir(parents=True, exist_ok=True)
            (Path(rd) / "error.txt").write_text("boom\n")
            return {"name": Path(rd).name, "ok": False, "error": "RuntimeError: boom", "wall_s": 0.0}
        return real(config, rd)

    monkeypatch.setattr(bsw, "run_point", flaky)
    assert bsw.main([str(f), "--out", str(tmp_path / "sw"), "--workers", "0", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "1 run(s) failed: seed=2" in err


def _silent_server():
    """A socket that accepts connections and never sends a byte."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    conns = []

    def serve():
        while True:
            try:
                conns.append(srv.accept()[0])
            except OSError:
                return

    threading.Thread(target=serve, daemon=True).start()
    return srv, conns


def test_a_scheduler_that_accepts_and_never_answers_exits_2(tmp_path):
    srv, conns = _silent_server()
    f = tmp_path / "s.toml"
    f.write_text(SHORT)
    out = tmp_path / "new" / "sw"
    try:
        t0 = time.monotonic()
        p = subprocess.run(_sweep(f, out, "--scheduler", f"tcp://127.0.0.1:{srv.getsockname()[1]}", "--timeout",
                                  "3"), env=ENV, capture_output=True, text=True, timeout=60)
        took = time.monotonic() - t0
    finally:
        srv.close()
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "sent nothing in 3 s" in lines[0], p.stderr
    assert took < 60 and not (tmp_path / "new").exists()


def test_tls_scheduler_without_security_is_one_line(tmp_path, capsys):
    srv, _ = _silent_server()
    f = tmp_path / "s.toml"
    f.write_text(SHORT)
    try:
        rc = bsw.main([str(f), "--out", str(tmp_path / "sw"), "--quiet", "--timeout", "2", "--scheduler",
                       f"tls://127.0.0.1:{srv.getsockname()[1]}"])
    finally:
        srv.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot connect" in err[0], err


@pytest.mark.parametrize("workers,sig", [("0", signal.SIGTERM), ("1", signal.SIGINT)],
                         ids=["serial-sigterm", "dask-ctrl-c-to-the-group"])
def test_a_stopped_sweep_checkpoints_its_runs_and_writes_the_table(tmp_path, workers, sig):
    f = tmp_path / "s.toml"
    f.write_text(ENDLESS)
    out = tmp_path / "sw"
    p = subprocess.Popen(_sweep(f, out, "--workers", workers), env=ENV, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    t0 = time.monotonic()
    while not list(out.glob("runs/*/timeseries.csv")) or \
            not any(len(t.read_text().splitlines()) > 3 for t in out.glob("runs/*/timeseries.csv")):
        assert p.poll() is None and time.monotonic() - t0 < 120, p.communicate()
        time.sleep(0.1)
    # Ctrl-C in a terminal reaches every process of the group (the Dask workers too); SIGTERM the driver only
    os.killpg(p.pid, sig) if sig == signal.SIGINT else p.send_signal(sig)
    _, err = p.communicate(timeout=150)
    assert p.returncode == 128 + sig, err
    assert "Traceback" not in err and f"stopped by {signal.Signals(sig).name}" in err, err
    started = [d for d in (out / "runs").iterdir()]
    assert started and all((d / "checkpoint.npz").exists() for d in started), _files(out)
    assert (out / "results.parquet").exists() and (out / "results.csv").exists()
    df = bsw.read_results(out)
    assert len(df) == 3 and (df["status"] == "done").sum() == 0
    from beadpress.study import outcomes

    assert outcomes.main([str(out)]) == 0


def test_outcomes_reads_a_sweep_without_a_table(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(SHORT.replace("max_steps = 80000", "max_steps = 200").replace("[0, 1, 2, 3]", "[0, 1]"))
    out = tmp_path / "sw"
    bsw.main([str(f), "--out", str(out), "--workers", "0", "--quiet"])
    for name in ("results.parquet", "results.csv"):
        (out / name).unlink()
    import shutil

    shutil.rmtree(out / "runs" / "seed=1")  # as if it had not run yet
    from beadpress.study import outcomes

    capsys.readouterr()
    assert outcomes.main([str(out)]) == 0
    cap = capsys.readouterr()
    assert "1 of 2 runs are not finished" in cap.err and "1 missing" in cap.out


def test_a_table_older_than_a_run_is_not_read(tmp_path):
    """A results table written by an invocation that stopped before a run finished (or by another one) must
    not hide that run: a sweep directory is read from its runs when one of them is newer than its table."""
    f = tmp_path / "s.toml"
    f.write_text(SHORT.replace("max_steps = 80000", "max_steps = 200").replace("[0, 1, 2, 3]", "[0, 1]"))
    out = tmp_path / "sw"
    bsw.main([str(f), "--out", str(out), "--workers", "0", "--quiet"])
    assert (bsw.read_results(out)["status"] == "done").sum() == 2
    (out / "runs" / "seed=1").rename(tmp_path / "aside")
    table = bsw.results_table(out)  # the table of an invocation that stopped before seed=1 finished
    (tmp_path / "aside").rename(out / "runs" / "seed=1")
    table.to_parquet(out / "results.parquet")
    table.to_csv(out / "results.csv", index=False)
    old = min(f.stat().st_mtime for f in out.glob("runs/*/summary.json")) - 10
    for name in ("results.parquet", "results.csv"):
        os.utime(out / name, (old, old))
    df = bsw.read_results(out)
    assert (df["status"] == "done").sum() == 2 and set(df["name"]) == {"seed=0", "seed=1"}
    for name in ("results.parquet", "results.csv"):  # the table newer than every run again: it is read
        os.utime(out / name)
    assert (bsw.read_results(out)["status"] == "done").sum() == 1
