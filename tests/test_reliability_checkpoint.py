"""Crafted and corrupted checkpoints: every field is checked before anything reaches a kernel (exit 2, one
line, nothing changed).  See docs/reliability.md, "Checkpoints and exact resume"."""

import io
import json
import subprocess
import sys

import numpy as np
import pytest

from beadpress import cli, files
from beadpress.engine import checkpoint as bck
from beadpress.engine.config import Config
from beadpress.engine.simulate import Simulation, resume

CFG = Config().with_overrides(["packing.cells=2", "output.identify=false"])


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """(arrays, meta) of a real checkpoint after 200 steps of BCC 2x2x2."""
    sim = Simulation.from_config(CFG)
    sim.advance(200)
    ck = bck.Checkpoint(state=sim.state, pairs=sim.pairs, rebuilds=sim.rebuilds, samples=[sim.sample()],
                        config=CFG.to_dict(), wall_s=0.5, threads=sim.threads, trajectory_bytes=0,
                        index_spread=sim.index_spread)
    with np.load(io.BytesIO(bck.encode(ck)), allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"][()]))
    return arrays, meta


def _write(d, arrays, meta):
    d.mkdir(exist_ok=True)
    files.write_toml(d / "config.toml", CFG.to_dict())
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta)), **arrays)
    (d / "checkpoint.npz").write_bytes(buf.getvalue())
    return d / "checkpoint.npz"


def _arr(name, fn):
    def craft(a, m):
        a[name] = fn(a[name])
    return craft


def _meta(key, value):
    def craft(a, m):
        m[key] = value
    return craft


def _del(name):
    def craft(a, m):
        del a[name]
    return craft


def _set_item(name, index, value):
    def craft(a, m):
        a[name] = a[name].copy()
        a[name][index] = value
    return craft


def _sample(key, value):
    def craft(a, m):
        m["samples"] = [dict(m["samples"][0], **{key: value})]
    return craft


# (id, craft(arrays, meta), text the message must contain)
CRAFTED = [
    ("controller-length-1", _arr("controller", lambda x: x[:1]), "controller has shape"),
    ("controller-float32", _arr("controller", lambda x: x.astype(np.float32)), "controller has dtype"),
    ("controller-inf", _set_item("controller", 0, np.inf), "controller memory"),
    ("controller-2d", _arr("controller", lambda x: x.reshape(4, 4)), "controller has shape"),
    ("pair-index-1e6", _set_item("pair_i", 0, 10**6), "pair index 1000000"),
    ("pair-j-out-of-range", _set_item("pair_j", -1, 16), "pair index 16"),
    ("pair-i-int64", _arr("pair_i", lambda x: x.astype(np.int64)), "pair_i has dtype"),
    ("pair-j-short", _arr("pair_j", lambda x: x[:-1]), "pair_j has shape"),
    ("pair-shift-2-columns", _arr("pair_shift", lambda x: x[:, :2]), "pair_shift has shape"),
    ("pair-shift-int64", _arr("pair_shift", lambda x: x.astype(np.int64)), "pair_shift has dtype"),
    ("pair-drift-nan", _set_item("pair_drift", 0, np.nan), "pair_drift holds NaN"),
    ("pair-drift-negative", _set_item("pair_drift", 0, -1.0), "pair_drift is negative"),
    ("pair-lengths-zero", _set_item("pair_lengths", 1, 0.0), "pair_lengths"),
    ("scaled-nan", _set_item("scaled", (3, 1), np.nan), "scaled holds NaN"),
    ("scaled-far-outside", _set_item("scaled", (0, 0), 1e12), "outside [-1, 2]"),
    ("scaled-transposed", _arr("scaled", lambda x: np.ascontiguousarray(x.T)), "shape"),
    ("scaled-empty", _arr("scaled", lambda x: x[:0]), "shape"),
    ("velocity-one-row-short", _arr("velocity", lambda x: x[:-1]), "velocity has shape"),
    ("velocity-inf", _set_item("velocity", (0, 2), -np.inf), "velocity holds NaN or inf"),
    ("lengths-negative", _set_item("lengths", 0, -1.0), "lengths"),
    ("lengths-4", _arr("lengths", lambda x: np.append(x, 1.0)), "lengths has shape"),
    ("reference-nan", _set_item("reference", 2, np.nan), "reference holds NaN"),
    ("ids-all-zero", _arr("ids", np.zeros_like), "ids are not a permutation"),
    ("ids-out-of-range", _set_item("ids", 0, 99), "ids are not a permutation"),
    ("ids-negative", _set_item("ids", 0, -1), "ids are not a permutation"),
    ("ids-float", _arr("ids", lambda x: x.astype(float)), "ids has dtype"),
    ("array-missing", _del("pair_shift"), "'pair_shift' is missing"),
    ("step-negative", _meta("step", -5), "step = -5"),
    ("step-float", _meta("step", 1.5), "step = 1.5"),
    ("step-string", _meta("step", "x" * 2_000_000), "step = 'xxx"),
    ("step-missing", lambda a, m: m.pop("step"), "'step' is missing"),
    ("time-nan", _meta("time", float("nan")), "time = nan"),
    ("rlist-zero", _meta("rlist", 0.0), "rlist"),
    ("threads-zero", _meta("threads", 0), "threads = 0"),
    ("trajectory-bytes-negative", _meta("trajectory_bytes", -1), "trajectory_bytes"),
    ("builds-negative", _meta("builds", -1), "builds"),
    ("samples-not-a-list", _meta("samples", {"a": 1}), "samples"),
    ("sample-missing-column", lambda a, m: m["samples"][0].pop("phi"), "sample 0"),
    ("sample-step-after-checkpoint", _sample("step", 10**9), "sample 0 has step"),
    ("config-not-a-table", _meta("config", [1, 2]), "config"),
    ("cpu-negative", _meta("cpu_s", -1.0), "cpu_s = -1"),
    ("cpu-nan", _meta("cpu_s", float("nan")), "cpu_s = nan"),
    ("cpu-string", _meta("cpu_s", "1"), "cpu_s = '1'"),
]


@pytest.mark.parametrize("craft,text", [c[1:] for c in CRAFTED], ids=[c[0] for c in CRAFTED])
def test_crafted_checkpoint_is_refused_before_any_kernel(tmp_path, good, monkeypatch, capsys, craft, text):
    arrays = {k: v.copy() for k, v in good[0].items()}
    meta = json.loads(json.dumps(good[1]))
    craft(arrays, meta)
    path = _write(tmp_path / "run", arrays, meta)
    before = {p.name: p.read_bytes() for p in path.parent.iterdir()}
    with pytest.raises(bck.CheckpointError) as ei:
        bck.load(path)
    msg = str(ei.value)
    assert text in msg and "\n" not in msg and len(msg) < 1000, msg

    def no_kernel(*a, **k):
        raise AssertionError("a kernel was reached")

    monkeypatch.setattr(Simulation, "advance", no_kernel)
    monkeypatch.setattr(Simulation, "restore", no_kernel)
    assert cli.main(["run", "--resume", str(path.parent), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[0] and "Traceback" not in err[0], err
    assert {p.name: p.read_bytes() for p in path.parent.iterdir()} == before


def test_the_real_checkpoint_passes(tmp_path, good):
    path = _write(tmp_path / "run", *good)
    ck = bck.load(path)
    assert ck.step == 200 and ck.state.controller.shape == (16,)


def test_array_header_claiming_more_than_the_file_is_refused(tmp_path, good):
    """An .npy header claiming 10**15 ids (8 PB) is refused from the header, without allocating."""
    import zipfile

    path = _write(tmp_path / "run", *good)
    with zipfile.ZipFile(path, "w") as zf:
        for name, arr in dict(good[0], meta=np.array(json.dumps(good[1]))).items():
            with zf.open(f"{name}.npy", "w") as fh:
                if name == "ids":
                    np.lib.format.write_array_header_1_0(fh, {"descr": "<i8", "fortran_order": False,
                                                              "shape": (10**15,)})
                    fh.write(arr.tobytes())
                else:
                    np.lib.format.write_array(fh, arr)
    with pytest.raises(bck.CheckpointError, match="claims shape") as ei:
        bck.load(path)
    assert "ids" in str(ei.value)


@pytest.mark.parametrize("name", ["controller-length-1", "pair-index-1e6"])
def test_crafted_checkpoint_on_the_command_line_exits_2(tmp_path, good, name):
    """The two files that once segfaulted (exit 139), in a real process."""
    craft = dict((c[0], c[1]) for c in CRAFTED)[name]
    arrays = {k: v.copy() for k, v in good[0].items()}
    meta = json.loads(json.dumps(good[1]))
    craft(arrays, meta)
    path = _write(tmp_path / "run", arrays, meta)
    p = subprocess.run([sys.executable, "-m", "beadpress.cli", "run", "--resume", str(path.parent), "--quiet"],
                       capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "invalid" in lines[0], p.stderr


def test_resume_of_the_real_checkpoint_completes(tmp_path, good):
    path = _write(tmp_path / "run", *good)
    res = resume(path.parent)
    assert res.summary["steps"] > 200 and not path.exists()


def test_cpu_time_is_kept_by_a_checkpoint_and_resumed_on(tmp_path, good):
    """cpu_s (the run's core-seconds so far) goes through a checkpoint; a checkpoint written before it was
    kept reads as 0; a resumed run reports the time before the resume plus its own."""
    arrays, meta = {k: v.copy() for k, v in good[0].items()}, json.loads(json.dumps(good[1]))
    assert meta["cpu_s"] == 0.0
    meta["cpu_s"] = 1234.5
    assert bck.load(_write(tmp_path / "a", arrays, meta)).cpu_s == 1234.5
    del meta["cpu_s"]  # a checkpoint of an earlier version
    path = _write(tmp_path / "b", arrays, meta)
    assert bck.load(path).cpu_s == 0.0
    meta["cpu_s"] = 1e6
    path = _write(tmp_path / "c", arrays, meta)
    res = resume(path.parent, progress=False)
    assert res.summary["cpu_s"] > 1e6 and res.summary["wall_s"] > 0.5
