"""What made a result: beadpress version and commit, Python/numpy/numba versions, CPU, threads, date.

Bit-identity of a run depends on the engine version, the numba/LLVM build, the CPU's instruction set and
the thread count, so every summary.json, results table and report carries this record.
"""

from __future__ import annotations

import datetime
import functools
import platform
import subprocess
from pathlib import Path


@functools.cache
def _static() -> dict:
    import numba
    import numpy

    from beadpress import __version__

    return {"beadpress": __version__, "commit": _commit(), "python": platform.python_version(),
            "numpy": numpy.__version__, "numba": numba.__version__, "cpu": _cpu_model(),
            "machine": platform.machine(), "system": f"{platform.system()} {platform.release()}"}


def provenance(threads: int | None = None) -> dict:
    """{beadpress, commit, python, numpy, numba, cpu, machine, system, threads, date (UTC, ISO 8601)}.
    ``commit`` is the git commit of the source tree when it is a git checkout ("+dirty" if it has local
    changes), else None."""
    out = dict(_static())
    out["threads"] = threads
    out["date"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    return out


def _commit() -> str | None:
    # the checkout holding the package: src/beadpress/ in a clone (the src/ layout), beadpress/ in an older one
    src = next((d for d in Path(__file__).resolve().parents[1:3] if (d / ".git").exists()), None)
    if src is None:
        return None
    try:
        # -C SRC with an absolute git path: never a program from the working directory
        head = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
