"""A run-loop writer that identifies the structure as the run goes: ``structure_timeseries.csv``.

Pass it with the default writers::

    from beadpress.engine.writers import default_writers
    from beadpress.study.structure_writer import StructureFractionsWriter, add_to

    ws = add_to(default_writers(cfg, out, beads, progress=False), StructureFractionsWriter(out, period=1000))
    beadpress.run(cfg, out=out, writers=ws)

Every ``period`` steps (from step 0) and after the last step it classifies the beads with
:class:`beadpress.structure.Classifier` and appends a row (step, time, frac_<class>, dominant; the columns of
:mod:`beadpress.study.structure_timeseries`) to ``structure_timeseries.csv``; the file is flushed at every
checkpoint; on resume it is cut back to the rows up to the checkpoint's step.
"""

from __future__ import annotations

from pathlib import Path

from beadpress.engine.writers import Periodic, Run, Writer
from beadpress.study import structure_timeseries as sts


class StructureFractionsWriter(Writer):
    """structure_timeseries.csv: the class fractions every ``period`` steps and at the end."""

    def __init__(self, outdir, period: int):
        if int(period) <= 0:
            raise ValueError(f"period {period!r}: must be > 0")
        self.path = Path(outdir) / sts.FILE
        self.trigger = Periodic(int(period))
        self._fh = None
        self._columns = None
        self._last = None

    def _header(self, r: dict) -> None:
        self._columns = list(r)
        self._fh.write(",".join(self._columns) + "\n")

    def start(self, run: Run) -> None:
        keep = []
        if run.resumed is not None and self.path.exists():
            lines = self.path.read_text().splitlines()
            if lines:
                keep = [lines[0]] + [ln for ln in lines[1:] if ln and int(ln.split(",", 1)[0]) <= run.step]
        self._fh = open(self.path, "w")  # noqa: SIM115 -- appended to through the run
        if keep:
            self._fh.write("\n".join(keep) + "\n")
            self._columns = keep[0].split(",")
            self._last = int(keep[-1].split(",", 1)[0]) if len(keep) > 1 else None

    def _row(self, run: Run) -> None:
        if self._last == run.step:
            return
        st = run.sim.state
        r = sts.row(st.step, st.time, st.lengths, st.positions)
        if self._columns is None:
            self._header(r)
        self._fh.write(",".join(_fmt(r.get(c, 0.0)) for c in self._columns) + "\n")
        self._fh.flush()
        self._last = run.step

    def write(self, run: Run) -> None:
        self._row(run)

    def finish(self, run: Run) -> None:
        self._row(run)

    def sync(self, run: Run) -> dict:
        import os

        self._fh.flush()
        os.fsync(self._fh.fileno())
        return {}

    def close(self) -> None:
        if self._fh:
            self._fh.close()


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, int):
        return str(v)
    return f"{float(v):.10g}"


def add_to(writers: list, writer: Writer) -> list:
    """``writers`` with ``writer`` inserted before the summary writer (whose file, written last, means the
    run is complete), so that the last row is on disk when summary.json appears."""
    from beadpress.engine.writers import SummaryWriter

    ws = list(writers)
    for i, w in enumerate(ws):
        if isinstance(w, SummaryWriter):
            return ws[:i] + [writer] + ws[i:]
    return ws + [writer]
