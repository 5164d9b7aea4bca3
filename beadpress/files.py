"""Writing files so that a crash or a full disk never leaves a half-written one.

Whole files are written atomically: to a temporary name in the same directory, flushed and fsynced,
renamed over the target, then the directory is fsynced.  A failed write removes the temporary file,
leaves the previous version intact and raises :class:`OutputError`.  Every whole-file write of beadpress
goes through :func:`atomic_path` (directly, or via :func:`atomic_write`, :func:`write_json`,
:func:`write_toml`).
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np

from beadpress.errors import BeadpressError


class OutputError(BeadpressError, OSError):
    """A file could not be written (disk full, permissions, ...); ``str()`` is one line that names the file
    and the reason."""

    def __str__(self) -> str:
        return str(self.strerror)


def output_error(path, e: OSError, what: str = "cannot write") -> OutputError:
    """OutputError naming ``path`` and the reason of ``e``."""
    return OutputError(e.errno, f"{what} {str(path)!r}: {e.strerror or e}")


@contextlib.contextmanager
def atomic_path(path, keep_suffix: bool = False, synced: bool = False):
    """Context manager yielding a temporary path beside ``path`` (``.NAME.tmp``, or ``.STEM.tmp.SUFFIX``
    with ``keep_suffix`` for writers that choose the format by the suffix); on normal exit the file written
    there is fsynced and renamed to ``path`` (and the directory fsynced), on any error it is removed.
    OSErrors become :class:`OutputError`.  ``synced``: the caller fsyncs the temporary file itself."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}" if keep_suffix else f".{path.name}.tmp")
    try:
        yield tmp
        if not synced:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if isinstance(e, OSError) and not isinstance(e, OutputError):
            raise output_error(path, e) from None
        raise
    fsync_dir(path.parent)


def atomic_write(path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path, synced=True) as tmp, open(tmp, "wb" if isinstance(data, bytes) else "w") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def fsync_dir(directory) -> None:
    """Make a rename in ``directory`` durable (best effort: some file systems refuse directory fsync)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def sync(fh) -> None:
    """Flush and fsync an open file (an appended log) so that what it holds survives a crash."""
    try:
        fh.flush()
        os.fsync(fh.fileno())
    except OSError as e:
        raise output_error(getattr(fh, "name", "?"), e) from None


def jsonable(o):
    """``json.dumps`` default for numpy arrays and scalars."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(type(o))


def write_json(path, obj) -> None:
    atomic_write(path, json.dumps(obj, indent=2, default=jsonable) + "\n")


def write_toml(path, data: dict) -> None:
    import tomli_w

    atomic_write(path, tomli_w.dumps(data))
