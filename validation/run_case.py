"""One beadpress run with --set style overrides, write=False; prints a JSON line of the outcome.

usage: python validation/run_case.py OUT.jsonl KEY=VALUE ...   (e.g. packing.cells=12 packing.perturbation=1e-12)
"""
import json
import sys
import time

from beadpress.engine.config import Config
from beadpress.engine.simulate import run

cfg = Config().with_overrides(sys.argv[2:])
t = time.time()
s = run(cfg, write=False).summary
st = s.get("stability", {})
row = dict(overrides=sys.argv[2:], steps=s["steps"], status=s["status"], kicks=s.get("kicks"), phi=s["phi"],
           strain=[float(x) for x in s["strain"]], phase=s.get("phase"), coordination=s["coordination"],
           stable=st.get("stable"), lowest=st.get("relative", [None])[:3], negative=st.get("negative_modes"),
           wave_vector=st.get("wave_vector"), wall=round(time.time() - t, 1))
with open(sys.argv[1], "a") as fh:
    fh.write(json.dumps(row) + "\n")
print(json.dumps(row), flush=True)
