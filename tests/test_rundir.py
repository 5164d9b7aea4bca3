"""The run directory's one owner: every file name defined once, summary.json read and written only through
:class:`~beadpress.engine.rundir.Summary`, unchanged bytes for old and new files."""

import ast
import json
import pathlib

import pytest

import beadpress
from beadpress.engine import rundir
from beadpress.engine.config import Config, ConfigError
from beadpress.engine.rundir import RunDir, Summary
from beadpress.engine.simulate import load, run
from beadpress.study import sweep as bsw

PKG = pathlib.Path(beadpress.__file__).parent
DATA = pathlib.Path(__file__).parent / "data"
#: a summary.json written by an earlier commit (a 54,000-bead BCC run of the size sweep)
OLD = DATA / "summary-bcc30.json"
RUN_NAMES = [rundir.CONFIG, rundir.SUMMARY, rundir.TIMESERIES, rundir.FINAL, rundir.START,
             *rundir.TRAJECTORY_FILES.values(), rundir.STRUCTURE_TIMESERIES, rundir.CHECKPOINT, rundir.BRANCH,
             rundir.BRANCH_CERTIFICATE, rundir.ERROR,
             rundir.LAST_GOOD, rundir.LOCK, rundir.WRITE_PROBE]
SWEEP_NAMES = [bsw.SWEEP_FILE, bsw.RESULTS_PARQUET, bsw.RESULTS_CSV]


def _string_constants():
    """(value, "file:line") of every string literal in the package (f-string pieces included; docstrings and
    messages never equal a bare file name)."""
    for p in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                yield node.value, f"{p.relative_to(PKG.parent)}:{node.lineno}"


def test_every_file_name_is_written_once_by_its_owner():
    where = {}
    for value, at in _string_constants():
        where.setdefault(value, []).append(at)
    for name in RUN_NAMES:
        assert len(where.get(name, [])) == 1 and where[name][0].startswith("beadpress/engine/rundir.py:"), \
            (name, where.get(name))
    for name in SWEEP_NAMES:
        assert len(where.get(name, [])) == 1 and where[name][0].startswith("beadpress/study/sweep.py:"), \
            (name, where.get(name))
    assert len(set(RUN_NAMES)) == len(RUN_NAMES)


def test_summary_json_is_parsed_only_by_summary():
    """No module but rundir turns text into JSON next to the name summary.json (the checkpoint's metadata is
    its own format)."""
    bad = []
    for p in PKG.rglob("*.py"):
        if p.name in ("rundir.py", "checkpoint.py"):
            continue
        text = p.read_text()
        if "json.load" in text:
            bad.append(str(p.relative_to(PKG)))
    assert not bad


def test_an_old_summary_reads_and_writes_back_byte_for_byte():
    s = Summary.read(OLD)
    assert s.to_json() == OLD.read_text()
    assert s.phase == "polycrystalline hcp" and s.beads == 54000 and s.stress[0] == pytest.approx(-1.0e6, rel=1e-3)
    assert s.as_stopped["step"] == s.steps == 55296 and s.extra == {}


def test_unknown_and_missing_keys_are_kept_as_they_were():
    d = json.loads(OLD.read_text(), object_pairs_hook=dict)
    items = list(d.items())
    items.insert(5, ("from_the_future", {"x": [1, 2]}))  # a key a newer version may add, mid-table
    newer = dict(items)
    del newer["kicks"], newer["as_stopped"]  # keys an older version did not write
    s = Summary.from_dict(newer)
    assert s.extra == {"from_the_future": {"x": [1, 2]}} and s.kicks is None and s.as_stopped is None
    assert list(s.to_dict()) == list(newer) and s.to_dict() == newer
    assert s.get("from_the_future") == {"x": [1, 2]} and s.get("kicks", "none") == "none"
    assert Summary.from_dict(json.loads(s.to_json())) == s
    s.phase = "changed"  # a field changed after reading stays where the file had it
    assert list(s.to_dict()) == list(newer) and s.to_dict()["phase"] == "changed"


def test_a_summary_built_here_leaves_out_the_unset_optional_keys():
    s = Summary(lattice="sc", steps=3, as_stopped=None)
    d = s.to_dict()
    assert "phase" not in d and "stability" not in d and "start" not in d and d["as_stopped"] is None
    assert list(d)[:2] == ["lattice", "cells"] and list(d)[-1] == "as_stopped"
    assert Summary.from_dict(d).to_dict() == d


def test_a_run_writes_the_keys_of_the_old_files_in_their_order(tmp_path):
    cfg = Config().with_overrides(["packing.cells=2", "loading.max_steps=3000"])
    res = run(cfg, out=tmp_path / "r")
    f = tmp_path / "r" / rundir.SUMMARY
    keys, old = list(json.loads(f.read_text())), list(json.loads(OLD.read_text()))
    # same options: the same keys in the same order, and cpu_s (new since that file) right after wall_s
    assert [k for k in keys if k != "cpu_s"] == old and "cpu_s" not in old
    assert keys.index("cpu_s") == keys.index("wall_s") + 1
    s = RunDir(tmp_path / "r").summary()
    assert s.to_json() == f.read_text() and s.to_dict() == res.summary
    back = load(tmp_path / "r")
    assert back.summary == res.summary and back.samples == res.samples
    assert RunDir(tmp_path / "r").status() == {"state": "done", "phase": res.summary["phase"],
                                               "steps": res.summary["steps"], "converged": res.converged}


@pytest.mark.parametrize("text, why", [("[1, 2]", "not a JSON table"), ("{", "JSONDecodeError")])
def test_a_corrupt_summary_is_refused_in_one_line(tmp_path, text, why):
    d = tmp_path / "r"
    d.mkdir()
    (d / rundir.CONFIG).write_text("")  # status() asks only that it exists
    (d / rundir.SUMMARY).write_text(text)
    with pytest.raises(ConfigError) as e:
        RunDir(d).summary()
    assert "corrupt summary.json" in str(e.value) and why in str(e.value) and "\n" not in str(e.value)
    assert RunDir(d).status()["state"] == "corrupt"


def test_rundir_names_the_paths():
    rd = RunDir("some/run")
    assert rd.summary_file == pathlib.Path("some/run") / rundir.SUMMARY
    assert rd.trajectory_file("gsd").suffix == ".gsd" and rd.trajectory_file().suffix == ".extxyz"
    assert set(rundir.RUN_FILES) <= set(RUN_NAMES) and rundir.CONFIG not in rundir.RUN_FILES
    assert bsw.run_dir("sw", "a=1") == pathlib.Path("sw") / bsw.RUNS / "a=1"
