"""Seeds that change nothing before a kick: a run continued from another seed's first stop (simulate.branch)
equals the run made from step 0, bit for bit; a sweep branches such points from their lowest seed's run."""

import dataclasses
import json

import numpy as np
import pytest

from beadpress.engine import simulate as S
from beadpress.engine.checkpoint import CheckpointError
from beadpress.engine.config import Config, ConfigError
from beadpress.study.sweep import expand, load_sweep, run_sweep, trunks

# BCC 4^3 at 1/s under YADE's splitting residues: stops on the unstable ideal BCC, is kicked (seeded), collapses
YADE_FAST = {"packing": {"lattice": "bcc", "cells": 4, "perturbation": 0.0, "noise_model": "splitting", "noise": 1.0},
             "loading": {"max_strain_rate": 1.0, "kick": 0.0}, "output": {"frame_every": 1000}}


def _cfg(seed, **packing):
    c = Config.from_dict(YADE_FAST)
    return dataclasses.replace(c, packing=dataclasses.replace(c.packing, seed=seed, **packing))


def _arrays(res):
    st = res.state
    return [np.ascontiguousarray(getattr(st, f)) for f in ("scaled", "velocity", "lengths", "controller", "ids")]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    t = tmp_path_factory.mktemp("branch")
    trunk = S.run(_cfg(0), out=t / "s0", branch_point=True)
    alone = S.run(_cfg(1), out=t / "s1")
    branched = S.branch(t / "s0", _cfg(1), t / "b1")
    return t, trunk, alone, branched


def test_a_branch_is_the_run_from_step_zero_bit_for_bit(runs):
    t, trunk, alone, branched = runs
    assert trunk.summary["kicks"] >= 1 and (t / "s0" / "branch.npz").exists()  # the seed acted: a kick
    for a, b in zip(_arrays(alone), _arrays(branched)):
        assert a.tobytes() == b.tobytes()
    assert any(a.tobytes() != b.tobytes() for a, b in zip(_arrays(trunk), _arrays(alone)))  # another kick
    for f in ("timeseries.csv", "trajectory.extxyz", "final.extxyz"):
        assert (t / "b1" / f).read_bytes() == (t / "s1" / f).read_bytes(), f
    skip = {"wall_s", "cpu_s", "provenance", "bead_steps_per_s", "branched_from"}
    assert {k: v for k, v in branched.summary.items() if k not in skip} == \
        {k: v for k, v in alone.summary.items() if k not in skip}
    step = trunk.summary["as_stopped"]["step"]
    assert branched.summary["branched_from"] == {"run": "s0", "step": step} and 0 < step < alone.summary["steps"]
    assert not (t / "b1" / "branch.npz").exists() and not (t / "b1" / "checkpoint.npz").exists()
    assert (t / "s0" / "branch-certificate.npz").exists() and not (t / "b1" / "branch-certificate.npz").exists()
    assert json.loads((t / "b1" / "summary.json").read_text())["branched_from"]["step"] == step


def test_a_branch_takes_its_trunks_certificate_of_the_branch_point(runs, monkeypatch):
    """The first stop's certificate is the trunk's (stored beside branch.npz), not computed again by every
    seed; without that file the branch computes it, and both branches end bit for bit alike."""
    import shutil

    from beadpress.engine import stability

    t, trunk, alone, _ = runs
    made = []
    real = stability.certify
    monkeypatch.setattr(stability, "certify", lambda *a, **k: made.append(1) or real(*a, **k))
    shared = S.branch(t / "s0", _cfg(3), t / "c3")
    with_file = len(made)
    bare = t / "s0-bare"
    shutil.copytree(t / "s0", bare)
    (bare / "branch-certificate.npz").unlink()
    made.clear()
    computed = S.branch(bare, _cfg(3), t / "d3")
    assert shared.summary["kicks"] >= 1 and with_file < len(made)  # the branch point's certificate not made
    for a, b in zip(_arrays(shared), _arrays(computed)):
        assert a.tobytes() == b.tobytes()
    for f in ("timeseries.csv", "final.extxyz"):
        assert (t / "c3" / f).read_bytes() == (t / "d3" / f).read_bytes(), f


def test_a_stored_certificate_is_taken_only_for_its_own_state(tmp_path):
    """A certificate file of another state (another step, or moved beads) is not used."""
    import numpy as np

    from beadpress.engine import checkpoint as bck

    sim = S.Simulation.from_config(_cfg(0))
    sim.advance(50)
    cert = sim.certify()
    path = tmp_path / "c.npz"
    bck.save_certificate(path, cert, sim.state_key())
    back = bck.load_certificate(path, sim.state_key())
    assert back.to_dict() == cert.to_dict()
    assert np.array_equal(back.modes, cert.modes) and np.array_equal(back.mode, cert.mode)
    key = sim.state_key()
    sim.state.scaled[0, 0] = np.nextafter(sim.state.scaled[0, 0], 1.0)
    assert sim.state_key() != key and bck.load_certificate(path, sim.state_key()) is None
    assert bck.load_certificate(tmp_path / "absent.npz", key) is None


def test_branch_refuses_what_it_cannot_continue(runs):
    t = runs[0]
    with pytest.raises(ConfigError, match="draws from packing.seed"):  # a seeded initial perturbation
        S.branch(t / "s0", _cfg(2, perturbation=1e-6), t / "x1")
    with pytest.raises(ConfigError, match="not only packing.seed"):
        S.branch(t / "s0", _cfg(2, cells=3), t / "x2")
    with pytest.raises(CheckpointError, match="does not exist"):
        S.branch(t / "s1", _cfg(2), t / "x3")  # s1 ran without a branch point
    assert not any((t / n).exists() for n in ("x1", "x2")) and not (t / "x3" / "summary.json").exists()


def test_trunks_group_seed_free_points_by_everything_but_the_seed(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[base.packing]\nperturbation = 0.0\nnoise_model = "splitting"\nnoise = 1.0\n'
                 '[grid]\n"packing.cells" = [2, 3]\n"packing.seed" = [4, 1, 7]\n')
    pts = expand(load_sweep(f))
    tr = trunks(pts)
    assert {n: t.name for n, t in tr.items()} == {p.name: f"cells={p.params['packing.cells']}_seed=1"
                                                  for p in pts}
    f.write_text('[base.packing]\nperturbation = 1e-6\n[grid]\n"packing.seed" = [0, 1]\n')  # seeded: none
    assert trunks(expand(load_sweep(f))) == {}


def test_a_sweep_branches_its_seed_free_seeds(tmp_path, runs):
    _, _, alone, _ = runs
    f = tmp_path / "s.toml"
    f.write_text('[base.packing]\nlattice = "bcc"\ncells = 4\nperturbation = 0.0\nnoise_model = "splitting"\n'
                 'noise = 1.0\n[base.loading]\nmax_strain_rate = 1.0\nkick = 0.0\n[base.output]\nframe_every = 1000\n'
                 '[grid]\n"packing.seed" = [0, 1, 2]\n')
    r = run_sweep(f, out=tmp_path / "sw", workers=0)
    assert r["failed"] == [] and r["ran"] == 3
    runs_dir = tmp_path / "sw" / "runs"
    s = {k: json.loads((runs_dir / f"seed={k}" / "summary.json").read_text()) for k in range(3)}
    assert "branched_from" not in s[0] and (runs_dir / "seed=0" / "branch.npz").exists()
    for k in (1, 2):
        assert s[k]["branched_from"] == {"run": "seed=0", "step": s[0]["as_stopped"]["step"]}
    # seed 1 of the sweep is the run of seed 1 from step 0 (the module's fixture)
    assert (runs_dir / "seed=1" / "final.extxyz").read_bytes() == \
        (alone.outdir / "final.extxyz").read_bytes()


def test_a_run_that_never_stops_is_shared_whole(tmp_path):
    short = {"loading.max_steps": 1500}  # the ramp is not over: the controller's test never passes

    def cfg(seed):
        c = _cfg(seed)
        return dataclasses.replace(c, loading=dataclasses.replace(c.loading, max_steps=short["loading.max_steps"]))

    trunk = S.run(cfg(0), out=tmp_path / "s0", branch_point=True)
    assert trunk.summary["as_stopped"] is None and (tmp_path / "s0" / "branch.npz").exists()
    alone = S.run(cfg(3), out=tmp_path / "s3")
    branched = S.branch(tmp_path / "s0", cfg(3), tmp_path / "b3")
    assert branched.summary["branched_from"] == {"run": "s0", "step": 1500}
    for a, b in zip(_arrays(alone), _arrays(branched)):
        assert a.tobytes() == b.tobytes()
    for f in ("timeseries.csv", "final.extxyz"):
        assert (tmp_path / "b3" / f).read_bytes() == (tmp_path / "s3" / f).read_bytes(), f


def test_a_trunk_resumed_before_its_first_stop_still_keeps_it(tmp_path, runs):
    """A sweep's trunk interrupted during its ramp and resumed writes its branch point all the same."""
    import os
    import signal

    from beadpress.engine.writers import Periodic, Writer, default_writers

    class SigtermAt(Writer):  # SIGTERM to this process at step 1000: the run checkpoints and stops
        def __init__(self):
            self.trigger, self.sent = Periodic(500), False

        def write(self, run):
            if run.step >= 1000 and not self.sent:
                self.sent = True
                os.kill(os.getpid(), signal.SIGTERM)

    cfg, rd = _cfg(0), tmp_path / "s0"
    with pytest.raises(S.Interrupted):
        S.run(cfg, out=rd, writers=[*default_writers(cfg, rd, 128, False, True), SigtermAt()])
    assert (rd / "checkpoint.npz").exists() and not (rd / "branch.npz").exists()
    S.resume(rd, branch_point=True)
    assert (rd / "branch.npz").exists()
    branched = S.branch(rd, _cfg(1), tmp_path / "b1")
    for a, b in zip(_arrays(runs[2]), _arrays(branched)):  # seed 1 from step 0 (the module's fixture)
        assert a.tobytes() == b.tobytes()


def test_a_trunk_that_cannot_store_its_certificate_still_runs(tmp_path, monkeypatch, capsys):
    """The shared certificate is an economy, not an output: failing to write it warns and the run goes on."""
    import errno

    from beadpress import files
    from beadpress.engine import checkpoint as bck

    def full(*a, **k):
        raise files.OutputError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(bck, "save_certificate", full)
    res = S.run(_cfg(0), out=tmp_path / "s0", branch_point=True)
    assert res.summary["kicks"] >= 1 and (tmp_path / "s0" / "branch.npz").exists()
    assert not (tmp_path / "s0" / "branch-certificate.npz").exists()
    assert "certify its first stop themselves" in capsys.readouterr().err
