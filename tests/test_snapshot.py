"""Writers read one snapshot per step (engine/writers.Snapshot): the frame of a step is computed once, however
many writers write it (the trajectory's last frame and final.extxyz), and what they write is unchanged."""

from beadpress.engine import simulate
from beadpress.engine.config import Config


def test_one_frame_per_step_whatever_the_writers(tmp_path, monkeypatch):
    calls = []
    real = simulate.Simulation.frame_data

    def counted(self, state=None, pairs=None, note=""):
        calls.append(int((state if state is not None else self.state).step))
        return real(self, state, pairs, note)

    monkeypatch.setattr(simulate.Simulation, "frame_data", counted)
    cfg = Config().with_overrides(["packing.cells=2", "output.frame_every=4000", "output.identify=true"])
    res = simulate.run(cfg, out=tmp_path / "r")
    last = res.summary["steps"]
    frames = (tmp_path / "r" / "trajectory.extxyz").read_text().count("Lattice=")
    assert calls.count(last) == 1 and len(calls) == len(set(calls)) == frames  # the last frame is final.extxyz's
    final = (tmp_path / "r" / "final.extxyz").read_text()
    traj = (tmp_path / "r" / "trajectory.extxyz").read_text()
    assert traj.endswith(final)  # the same text: the trajectory's last frame is the final state
