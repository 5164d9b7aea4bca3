"""`beadpress bench` reports the documented fields (no timing assertions: speed lives in docs/performance.md)."""

import json
import subprocess
import sys
import time


def test_bench_json(tmp_path):
    out = tmp_path / "b.json"
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "beadpress.cli", "bench", "--sizes", "2,3", "--steps", "200",
                        "--skip-cold-start", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    outer = time.perf_counter() - t0
    rows = json.loads(out.read_text())
    assert [r["cells"] for r in rows] == [2, 3]
    assert [r["beads"] for r in rows] == [16, 54]  # BCC 2^3 and 3^3, counted by hand
    for r in rows:
        assert {"cells", "beads", "steps", "wall_s", "bead_steps_per_s", "peak_memory_mb", "threads"} <= set(r)
        assert r["steps"] == 200
        # the timed window lies inside the process's lifetime, so the reported rate cannot be overstated
        assert 0 < r["wall_s"] < outer and r["bead_steps_per_s"] >= r["beads"] * r["steps"] / outer
        assert r["array_bytes_per_bead"] < 2048


def test_bench_bad_sizes():
    p = subprocess.run([sys.executable, "-m", "beadpress.cli", "bench", "--sizes", "4,x"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "--sizes" in p.stderr and "Traceback" not in p.stderr


def test_vs_probe_table_reads_a_stored_log(tmp_path):
    """benchmarks/vs_probe_table.py renders each window of a stored vs_probe log: its time, commit, rounds and
    median (the docs' probe tables are made by it, not typed)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "vs_probe_table.py"
    spec = importlib.util.spec_from_file_location("vs_probe_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    log = tmp_path / "w.log"
    log.write_text("== window 1 22:37:11 commit 68c47e9\n"
                   "round  beadpress bead-steps/s  probe bead-steps/s  ratio\n"
                   "    1               9.000e+07           4.000e+07   2.25\n"
                   "    2               1.000e+08           4.000e+07   2.50\n"
                   "    3               8.000e+07           2.000e+07   4.00\n"
                   "median ratio beadpress / probe: 2.50 over 3 rounds\n"
                   "== window 23:09:50 d9ffbb3, no study running\n"
                   "    1               5.000e+07           2.500e+07   2.00\n")
    ws = mod.windows(log)
    assert [(w["time"], w["commit"], len(w["rounds"])) for w in ws] == [("22:37:11", "68c47e9", 3),
                                                                     ("23:09:50", "d9ffbb3", 1)]
    text = mod.table(log)
    assert "| 22:37 | 68c47e9 | 2.25, 2.50, 4.00 | 2.50 | 8.00–10.00 | 2.00–4.00 |" in text
    assert "2 windows: medians 2.00–2.50" in text
