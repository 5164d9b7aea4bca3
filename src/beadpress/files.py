"""Writing files so that a crash or a full disk never leaves a half-written one.

Whole files are written atomically: to a temporary name in the same directory, flushed and fsynced,
renamed over the target, then the directory is fsynced.  A failed write removes the temporary file,
leaves the previous version intact and raises :class:`OutputError`.  Every whole-file write of beadpress
goes through :func:`atomic_path` (directly, or via :func:`atomic_write`, :func:`write_json`,
:func:`write_toml`).  The temporary file gets a fresh random name and is created with ``O_EXCL |
O_NOFOLLOW``, so a link planted under a temporary name is never written through, and two processes writing
the same file never share a temporary file; the rename replaces a link planted under the final name instead
of following it.  Files appended to (trajectories, logs) are opened with :func:`open_nofollow`.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import secrets
from pathlib import Path

import numpy as np

from beadpress.errors import BeadpressError


class OutputError(BeadpressError, OSError):
    """A file could not be written (disk full, permissions, ...); ``str()`` is one line that names the file
    and the reason."""

    def __str__(self) -> str:
        return str(self.strerror)


def write_failure(e: BaseException):
    """The OSError with a "cannot write" errno (disk full, file too large, read-only) that ``e`` is or was
    raised while handling (a library that fails again cleaning up: zlib's "inconsistent stream state" after
    ENOSPC), else None."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in WRITE_ERRNOS:
            return e
        e = e.__cause__ or e.__context__
    return None


def output_error(path, e: OSError, what: str = "cannot write") -> OutputError:
    """OutputError naming ``path`` and the reason of ``e``."""
    return OutputError(e.errno, f"{what} {str(path)!r}: {e.strerror or e}")


#: errno values that mean "the output cannot be written here" (exit status 4 on the command line)
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO})
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def temp_name(path, keep_suffix: bool = False) -> Path:
    """A fresh temporary name beside ``path``: ``.NAME.tmp-XXXXXXXX`` (``.STEM.tmp-XXXXXXXX.SUFFIX`` with
    ``keep_suffix``, for writers that choose the format by the suffix)."""
    path = Path(path)
    tag = secrets.token_hex(4)
    return path.with_name(f".{path.stem}.tmp-{tag}{path.suffix}" if keep_suffix else f".{path.name}.tmp-{tag}")


def stale_temps(path) -> list:
    """Temporary files that :func:`atomic_path` may have left beside ``path`` (a process killed mid-write)."""
    path = Path(path)
    try:
        return [p for p in path.parent.glob(f".{path.name}.tmp*")] + \
            [p for p in path.parent.glob(f".{path.stem}.tmp-*{path.suffix}")]
    except OSError:
        return []


def _create_exclusive(tmp: Path) -> None:
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o644)
    os.close(fd)


@contextlib.contextmanager
def atomic_path(path, keep_suffix: bool = False, synced: bool = False):
    """Context manager yielding a temporary path beside ``path`` (see :func:`temp_name`), already created
    (empty, ``O_EXCL | O_NOFOLLOW``); on normal exit the file written there is fsynced and renamed to ``path``
    (and the directory fsynced), on any error it is removed.  OSErrors become :class:`OutputError`.
    ``synced``: the caller fsyncs the temporary file itself."""
    path = Path(path)
    tmp = None
    try:
        for _ in range(8):  # a name collision (1 in 4e9) is retried
            tmp = temp_name(path, keep_suffix)
            try:
                _create_exclusive(tmp)
                break
            except FileExistsError:
                tmp = None
        if tmp is None:
            raise OSError(errno.EEXIST, "no free temporary name")
        yield tmp
        if not synced:
            fd = os.open(tmp, os.O_RDONLY | _NOFOLLOW)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
        if isinstance(e, OSError) and not isinstance(e, OutputError):
            raise output_error(path, e) from None
        raise
    fsync_dir(path.parent)


def open_nofollow(path, mode: str = "a", truncate: int | None = None):
    """``open(path, mode)`` for a file appended to through a run ("w" or "a", text), refusing a symbolic link
    (``O_NOFOLLOW``) or anything but a regular file; ``truncate``: cut the file to that many bytes first.
    OSError (ELOOP for a link) as ``os.open`` raises it."""
    import stat

    flags = os.O_WRONLY | os.O_CREAT | _NOFOLLOW | (os.O_TRUNC if mode == "w" else os.O_APPEND)
    fd = os.open(path, flags | getattr(os, "O_NONBLOCK", 0), 0o644)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        if truncate is not None:
            os.ftruncate(fd, truncate)
        os.set_blocking(fd, True)
        fh = os.fdopen(fd, mode)
    except BaseException:
        os.close(fd)
        raise
    fh.buffer.raw.name = str(path)  # as open() names it (error messages name the file, not its descriptor)
    return fh


def is_link(path) -> bool:
    """``path`` is a symbolic link (not followed: a planted link is never written through)."""
    try:
        return Path(path).is_symlink()
    except OSError:
        return False


def atomic_write(path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    # tmp was just created by atomic_path (O_EXCL, a random name): opening it by name is opening our own file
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
