import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def pytest_sessionstart(session):
    """On the pytest-xdist controller, before its workers start: compile the numba kernels into the on-disk
    cache once, two disjoint sets side by side (see precompile.py), instead of once in every worker."""
    config = session.config
    if not config.pluginmanager.has_plugin("dsession") or config.option.collectonly:
        return
    import beadpress  # the package under test (pytest's pythonpath), not the engine: cheap

    src = str(Path(beadpress.__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])]))
    script = str(Path(__file__).with_name("precompile.py"))
    procs = [subprocess.Popen([sys.executable, script, name], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) for name in ("structure", "engine")]
    for p in procs:
        err = p.communicate()[1]
        if p.returncode:  # not fatal: the tests compile what they need (and show what is wrong)
            print(f"tests/precompile.py {p.args[-1]} failed (exit {p.returncode}):\n{err[-2000:]}", file=sys.stderr)
