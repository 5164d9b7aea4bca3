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
