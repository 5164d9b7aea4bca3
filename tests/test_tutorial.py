"""The tutorial (examples/tutorial.py) runs as it is, end to end, and writes what it says it writes."""

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_tutorial_runs(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "tutorial.py"), str(tmp_path / "work")],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    for f in ("bcc2/summary.json", "bcc2.png", "ensemble/results.parquet", "ensemble-outcomes.png"):
        assert (tmp_path / "work" / f).stat().st_size > 0, f
    assert "already complete" in p.stderr and "most probable" in p.stdout and "P = " in p.stdout
