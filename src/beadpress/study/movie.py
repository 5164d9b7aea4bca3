"""Movie of a run: ``beadpress movie RUN -o OUT.mp4 [--colour class|speed] [--fps 12] [--max-frames 300]``.

Frames are the run's ``trajectory.extxyz`` (written every ``output.frame_every`` steps; set it > 0 in the
run's config) followed by ``final.extxyz``, each drawn as by ``beadpress render`` (side projection, beads at
50 % of their radius in a thin slab, ``--slab``) with fixed axes and, for ``speed`` (the non-affine speed,
:func:`beadpress.study.render.nonaffine_velocity`), a fixed colour scale; below it, the structure fractions
of every frame against time with a cursor at the frame shown; H.264 through the ffmpeg
that imageio-ffmpeg ships (also .gif through imageio).  The output is written to a temporary file and
renamed, so a failure leaves no partial movie.
"""

from __future__ import annotations

import contextlib
import errno
import sys
from pathlib import Path

import numpy as np

from beadpress import files
from beadpress.study.render import (
    RenderError,
    _guess_radius,
    classify,
    draw,
    nonaffine_velocity,
    read_frames,
)


def load_frames(run, max_frames: int = 300):
    from beadpress.engine.rundir import FINAL, TRAJECTORY

    rd = Path(run)
    if not rd.exists():
        raise RenderError(f"run directory {str(run)!r} does not exist")
    traj = rd / TRAJECTORY if rd.is_dir() else rd
    if rd.is_dir() and not traj.exists():
        raise RenderError(f"{str(run)!r} has no trajectory.extxyz (run it with output.frame_every > 0)")
    frames = read_frames(traj)
    final = rd / FINAL if rd.is_dir() else None
    if final is not None and final.exists():
        last = read_frames(final, index="-1")[-1]
        if last[4].get("step") != frames[-1][4].get("step"):
            frames.append(last)
    if len(frames) > max_frames:
        keep = np.unique(np.linspace(0, len(frames) - 1, max_frames).round().astype(int))
        frames = [frames[i] for i in keep]
    return frames


def make_movie(run, out, *, colour="class", fps: int = 12, max_frames: int = 300, view="y", progress=False,
               slab: float = 2.0) -> int:
    """Write the movie; returns the number of frames."""
    import imageio.v2 as imageio

    from beadpress.study.plotting import pyplot

    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".gif", ".mkv", ".avi", ".mov"):
        raise RenderError(f"-o {str(out)!r}: the file must end in .mp4 (or .gif, .mkv, .avi, .mov)")
    frames = load_frames(run, max_frames)
    plt = pyplot()
    r0 = frames[0][3] or _guess_radius(frames[0][0], frames[0][1])
    vmax = None
    if colour == "speed":
        if any(f[2] is None for f in frames):
            raise RenderError("the trajectory has no velocities; use --colour class")
        vmax = float(np.percentile([np.linalg.norm(nonaffine_velocity(f[1], f[2], info=f[4]), axis=1).max()
                                    for f in frames],
                                   99)) or 1.0
    # per-frame classes (drawn in class mode) and the structure fractions over time (the strip below)
    classes = [classify(f[0], f[1]) for f in frames]
    times = np.array([float(f[4].get("time", i)) for i, f in enumerate(frames)])
    # fixed limits: the largest projected cell over the frames
    from beadpress.study.render import _AXES

    h, v, _ = _AXES[view]
    ext = np.array([[np.abs(np.asarray(f[0])[:, k]).sum() for k in (h, v)] for f in frames]).max(0)
    fig = plt.figure(figsize=(8.0, 7.6), dpi=100)
    ax = fig.add_axes([0.1, 0.33, 0.62, 0.62])
    cax = fig.add_axes([0.76, 0.33, 0.03, 0.62]) if colour == "speed" else None
    sax = fig.add_axes([0.1, 0.06, 0.62, 0.17])
    from beadpress.study.plotting import CLASS_COLOURS, CLASS_NAMES

    names = [c for c in CLASS_COLOURS if any(fr.get(c, 0) > 0 for _, fr in classes)]
    sax.stackplot(times, [[fr.get(c, 0.0) for _, fr in classes] for c in names],
                  colors=[CLASS_COLOURS[c] for c in names], labels=[CLASS_NAMES[c] for c in names])
    sax.set_ylim(0, 1)
    sax.set_xlim(times.min(), times.max() if times.max() > times.min() else times.min() + 1)
    sax.set_xlabel("time $t$ [s]")
    sax.set_ylabel("fractions")
    sax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=7, borderaxespad=0)
    cursor = sax.axvline(times[0], color="k", lw=1.5)
    out.parent.mkdir(parents=True, exist_ok=True)
    kw = {"fps": fps}
    if out.suffix.lower() != ".gif":
        kw.update(codec="libx264", macro_block_size=8, quality=7, pixelformat="yuv420p", ffmpeg_log_level="quiet")
    bar = None
    if progress:
        from rich.progress import Progress

        bar = Progress()
        bar.start()
        task = bar.add_task("movie", total=len(frames))
    try:
        with files.atomic_path(out, keep_suffix=True) as tmp, _encoder_errors(out):
            with (_GifWriter(tmp, fps) if out.suffix.lower() == ".gif" else imageio.get_writer(str(tmp), **kw)) as w:
                _draw_frames(w, frames, classes, times, ax, cax, fig, cursor, colour, r0, view, vmax, slab, ext,
                             bar, task if bar else None)
            _verify(tmp, len(frames))  # a movie that is not all there never gets the final name
    finally:
        if bar:
            bar.stop()
        plt.close(fig)
    return len(frames)


class _GifWriter:
    """An animated GIF written by PIL in one call at close (imageio's pillow writer, failing on a full disk,
    retries its save from ``__del__`` and prints a second traceback)."""

    def __init__(self, path, fps: int):
        self.path, self.duration, self.images = Path(path), 1000.0 / fps, []

    def append_data(self, rgb) -> None:
        from PIL import Image

        self.images.append(Image.fromarray(rgb))

    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        if kind is None and self.images:
            with open(self.path, "wb") as fh:  # the temporary file atomic_path made for it
                self.images[0].save(fh, format="GIF", save_all=True, append_images=self.images[1:],
                                    duration=self.duration, loop=0)
        self.images = []
        return False


@contextlib.contextmanager
def _encoder_errors(out):
    """An encoder failure (ffmpeg's broken pipe on a full disk, PIL's ENOSPC) as one-line OutputError."""
    try:
        yield
    except files.OutputError:
        raise
    except Exception as e:
        text = " ".join(str(e).split())
        why = next((w for w in ("No space left on device", "File too large", "Read-only file system",
                                "Disk quota exceeded") if w in text), None)
        cause = files.write_failure(e)
        if cause is not None:
            why = cause.strerror
        elif why is None and _disk_full(out):  # ffmpeg died on the full disk: its pipe broke, it said nothing
            why = "No space left on device"
        if why is None and not isinstance(e, (OSError, RuntimeError)):
            raise
        raise files.OutputError(errno.EIO, f"cannot write {str(out)!r}: the encoder failed "
                                           f"({why or text[:160] or type(e).__name__})") from None


def _disk_full(out) -> bool:
    import os

    try:
        st = os.statvfs(Path(out).parent)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < 1 << 20


def _verify(path, n: int) -> None:
    """OutputError unless the movie at ``path`` holds its ``n`` frames (a full disk can leave a stub that
    the encoder did not report)."""
    try:
        if str(path).lower().endswith(".gif"):
            from PIL import Image

            with Image.open(path) as im:
                got = getattr(im, "n_frames", 1)
        else:
            import imageio_ffmpeg

            got = imageio_ffmpeg.count_frames_and_secs(str(path))[0]
    except Exception as e:
        raise files.OutputError(errno.EIO, f"cannot write {str(path)!r}: the movie written is unreadable "
                                           f"({' '.join(str(e).split())[:120] or type(e).__name__})") from None
    if got != n:
        raise files.OutputError(errno.EIO, f"cannot write {str(path)!r}: the movie written holds {got} of its "
                                           f"{n} frames (disk full?)")


def _draw_frames(w, frames, classes, times, ax, cax, fig, cursor, colour, r0, view, vmax, slab, ext, bar, task):
    for (box, pos, vel, r, info), (labels, fractions), t_now in zip(frames, classes, times):
                ax.clear()
                mp = draw(ax, box, pos, r or r0, colour=colour, velocities=vel, labels=labels, fractions=fractions,
                          info=info,
                          view=view, vmax=vmax, legend=colour == "class", slab=slab)
                cursor.set_xdata([t_now, t_now])
                if cax is not None:
                    cax.clear()
                    fig.colorbar(mp, cax=cax, label="non-affine speed |v − ε̇x| [m/s]")
                pad = r0
                ax.set_xlim(-pad, ext[0] + pad)
                ax.set_ylim(-pad, ext[1] + pad)
                t = info.get("time")
                ax.set_title(f"step {info.get('step', '?')}" + (f", t = {float(t):.4g} s" if t is not None else ""),
                             fontsize=10)
                fig.canvas.draw()
                w.append_data(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
                if bar:
                    bar.update(task, advance=1)


def main(argv=None) -> int:
    from beadpress.subcommand import OneLineParser, parse

    argv = list(sys.argv[1:] if argv is None else argv)
    p = OneLineParser(prog="beadpress movie", description="Movie of a run's trajectory frames.")
    p.add_argument("run", help="run directory with trajectory.extxyz (or a trajectory file)")
    p.add_argument("-o", "--out", default="movie.mp4", help="output .mp4 (or .gif) (default movie.mp4)")
    p.add_argument("--colour", "--color", dest="colour", default="class", choices=["class", "speed"])
    p.add_argument("--fps", type=int, default=12)
    p.add_argument("--max-frames", type=int, default=300, help="subsample to at most this many frames")
    p.add_argument("--view", default="y", choices=["x", "y", "z"])
    p.add_argument("--slab", type=float, default=2.0, help="slab thickness in bead radii (default 2; 0: all beads)")
    args, rc = parse(p, argv)
    if args is None:
        return rc
    try:
        if args.fps < 1 or args.max_frames < 1:
            raise RenderError("--fps and --max-frames must be >= 1")
        n = make_movie(args.run, args.out, colour=args.colour, fps=args.fps, max_frames=args.max_frames,
                       view=args.view, progress=sys.stderr.isatty(), slab=max(args.slab, 0.0))
    except RenderError as e:
        print(f"beadpress movie: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({n} frames)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
