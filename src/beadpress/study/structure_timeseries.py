"""Structure along the trajectory: the class fractions of every frame of a run's ``trajectory.extxyz``.

``structure_timeseries(RUN)`` identifies every frame of ``RUN/trajectory.extxyz`` (and ``final.extxyz``
when its step is not the last frame's) with :class:`beadpress.structure.Classifier` and writes
``RUN/structure_timeseries.csv``::

    step,time,frac_sc,frac_bcc,frac_fcc,frac_hcp,frac_sh,frac_ci16,frac_other,dominant

one row per frame (the class columns are those the classifier names; ``dominant`` the class with the
largest fraction).  The same file is written *during* a run by
:class:`beadpress.engine.writers.StructureFractionsWriter`.  :func:`load` returns the file, computing
it first when it is missing or older than the trajectory; :func:`passage` says whether a run passed through
one structure (by default cI16) on its way to another (by default FCC).
"""

from __future__ import annotations

import math
from pathlib import Path

from beadpress.engine import rundir as brd

FILE = brd.STRUCTURE_TIMESERIES
#: a run "passes through" a class when at least this fraction of its beads holds that class in some frame
PASSAGE_THRESHOLD = 0.25


class StructureSeriesError(ValueError):
    """Unusable input (one-line message)."""


def classes() -> list:
    from beadpress.structure import CLASSES

    return list(CLASSES)


def row(step, time, box, positions) -> dict:
    """One row of structure_timeseries.csv (the run loop's writer computes the same rows as it goes)."""
    from beadpress.engine.writers import structure_row

    return structure_row(step, time, box, positions)


def _frames(path):
    """(box 3x3, positions, info) of every frame of an extended XYZ file (:func:`beadpress.frames.read_frames`)."""
    from beadpress.frames import StructureFileError, read_frames

    try:
        frames = read_frames(path, ":", "extxyz")
    except StructureFileError as e:
        raise StructureSeriesError(f"{str(path)!r}: {e}") from None
    except Exception as e:
        msg = " ".join(str(e).split())[:120] or type(e).__name__
        raise StructureSeriesError(f"{str(path)!r}: cannot read as extended XYZ ({msg})") from None
    return [(f.box, f.positions, f.info) for f in frames]


def _paths(run):
    rd = Path(run)
    if not rd.exists():
        raise StructureSeriesError(f"run directory {str(run)!r} does not exist")
    if rd.is_dir():
        traj = rd / brd.TRAJECTORY
        if not traj.exists():
            raise StructureSeriesError(f"{str(run)!r} has no {brd.TRAJECTORY} (run it with output.frame_every > 0)")
        final = rd / brd.FINAL
        return rd, traj, final if final.exists() else None
    return rd.parent, rd, None


def structure_timeseries(run, *, write: bool = True, out=None):
    """DataFrame of the class fractions of every trajectory frame of ``run`` (a run directory or an
    extxyz trajectory file); written to ``RUN/structure_timeseries.csv`` (or ``out``) unless ``write`` is
    False."""
    import pandas as pd

    rd, traj, final = _paths(run)
    rows = []
    for box, pos, info in _frames(traj):
        rows.append(row(info.get("step", len(rows)), info.get("time", math.nan), box, pos))
    if not rows:
        raise StructureSeriesError(f"{str(traj)!r}: no frames")
    if final is not None:
        for box, pos, info in _frames(final):
            if info.get("step") is not None and int(info["step"]) != rows[-1]["step"]:
                rows.append(row(info["step"], info.get("time", math.nan), box, pos))
    df = pd.DataFrame(rows)
    if write:
        from beadpress.engine import io as bio

        dest = Path(out) if out is not None else rd / FILE
        bio.atomic_write(dest, df.to_csv(index=False, float_format="%.10g"))
    return df


def load(run, *, compute: bool = True):
    """The structure time series of a run directory: its ``structure_timeseries.csv`` when it is at
    least as new as the trajectory, else (``compute``) computed from the trajectory and written; None when
    the run has neither."""
    import pandas as pd

    rd = Path(run)
    f = rd / FILE
    traj = rd / brd.TRAJECTORY
    if f.exists() and (not traj.exists() or f.stat().st_mtime_ns >= traj.stat().st_mtime_ns):
        try:
            df = pd.read_csv(f)
        except Exception as e:
            raise StructureSeriesError(f"{str(f)!r} cannot be read ({' '.join(str(e).split())[:100]})") from None
        if "time" in df and any(c.startswith("frac_") for c in df.columns):
            return df
    if compute and traj.exists():
        return structure_timeseries(rd)
    return None


def passage(df, via: str = "ci16", to: str = "fcc", threshold: float = PASSAGE_THRESHOLD,
            final_phase: str | None = None) -> dict:
    """Did the run pass through ``via`` before it ended in ``to``?

    Returns {"max_via": largest fraction of ``via`` in a frame before the last, "time_max_via",
    "step_max_via", "final_to": fraction of ``to`` in the last frame, "final_dominant", "ends_in_to",
    "passed": ends_in_to and max_via >= threshold}.  ``ends_in_to``: the run's final verdict
    ``final_phase`` (e.g. "defect-free fcc", "mixed fcc + hcp") names ``to``; without a verdict, the last
    frame's dominant class is ``to`` (or ``to`` and hcp together, the close-packed stackings, hold most
    beads)."""
    cv, ct = f"frac_{via}", f"frac_{to}"
    if df is None or len(df) == 0 or cv not in df or ct not in df:
        raise StructureSeriesError(f"the structure time series lacks {cv} or {ct}")
    before = df.iloc[:-1] if len(df) > 1 else df
    i = int(before[cv].to_numpy().argmax())
    last = df.iloc[-1]
    close_packed = float(last[ct]) + float(last.get("frac_hcp", 0.0) if to == "fcc" else 0.0)
    if final_phase:
        ends = to.lower() in str(final_phase).lower()
    else:
        ends = str(last.get("dominant", "")) == to or (to == "fcc" and close_packed > 0.5 and float(last[ct]) > 0)
    mx = float(before[cv].iloc[i])
    return {"max_via": mx, "time_max_via": float(before["time"].iloc[i]), "step_max_via": int(before["step"].iloc[i]),
            "final_to": float(last[ct]), "final_dominant": str(last.get("dominant", "")), "ends_in_to": bool(ends),
            "passed": bool(ends and mx >= threshold)}
