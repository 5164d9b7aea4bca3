import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

# One OpenBLAS thread in the test processes (the xdist workers inherit it, and every process a test starts):
# the two workers already keep the two cores busy, and a second BLAS thread in each only spins against the other
# worker (tests/test_stability.py alone, -n 0, on a busy two-core machine: 29 CPU-s with two threads, 5 with one).
# Set before NumPy is imported here; a value already set is kept.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

#: The suite's longest tests (node id prefixes), longest first, as measured on two cores: they are started
#: first (``pytest_collection_modifyitems``) so that no core is left alone with one of them at the end of the
#: run (with ``--dist loadgroup`` a worker takes the next test when it runs short).  Order only: a stale or
#: missing entry costs balance, never a test.  Grouped tests (``xdist_group``: a module fixture that must run
#: once, in one worker) are handed out before all others by pytest-xdist itself, largest group first.
LONG = (
    "tests/test_reliability_sweeps_stop.py::test_two_sweeps_on_one_directory_lose_nothing",
    "tests/test_sweep.py::test_killed_sweep_resumes_missing_runs_only",
    "tests/test_reliability_rundir.py::test_trajectory_over_ulimit_f_in_a_real_process",
    "tests/test_tutorial.py::test_tutorial_runs",
    "tests/structure/test_structure_templates.py::test_the_wide_search_from_the_first_fits_equals_the_whole_search",
    "tests/test_reliability_sweeps_stop.py::test_a_stopped_sweep_checkpoints_its_runs_and_writes_the_table",
    "tests/test_sweep.py::test_tiny_sweep_local_cluster_two_workers",
    "tests/test_bench.py::test_bench_json",
    "tests/structure/test_structure_classify.py::test_displaced_bead_is_other",
    "tests/structure/test_structure_benchmark.py::test_noisy_crystals_per_bead_accuracy_and_verdict",
    "tests/test_reliability_rundir.py::test_not_converged_has_its_own_exit_status_and_one_line",
    "tests/test_outcomes.py::test_cli_text_json_same_numbers",
    "tests/test_reliability_rundir.py::test_final_write_under_ulimit_f_in_a_real_process",
    "tests/test_reliability_rundir.py::test_two_concurrent_runs_on_one_directory",
)


def pytest_collection_modifyitems(config, items):
    """The LONG tests first, in LONG's order; the others after them, in collection order."""
    def rank(item):
        return next((k for k, p in enumerate(LONG) if item.nodeid.startswith(p)), len(LONG))

    items.sort(key=rank)  # stable: the same order in every worker (pytest-xdist checks it)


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
