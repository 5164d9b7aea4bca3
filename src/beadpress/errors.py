"""The base class of every error beadpress raises on purpose.

Each carries a one-line message meant for the user (the command line prints it, exits with status 2 for
bad input, 3 for a numerical failure, 4 for an output that could not be written); anything else reaching
the top is a bug.  Catch :class:`BeadpressError` to catch them all.
"""


class BeadpressError(Exception):
    """Base of beadpress's own errors; ``str()`` is one line that says what is wrong and what to do."""


class ConfigError(BeadpressError, ValueError):
    """Bad input: the message names the key, the value and what is allowed (a run's config, its size limits;
    re-exported by :mod:`beadpress.engine.config`, which raises it)."""


class SimulationError(BeadpressError, RuntimeError):
    """The run blew up (NaN, overlap > 0.2 R, collapsed cell); the message says how to fix it (re-exported by
    :mod:`beadpress.engine.simulate`, which raises it)."""


#: The most characters of a user's value that an error message echoes.
SHORT = 60


def short(value, limit: int = SHORT) -> str:
    """``repr(value)`` cut to about ``limit`` characters (a 2 MB string is never echoed in full), on one line."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 4 * limit * 4:
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"  # repr() refuses > 4300 digits
    try:
        r = repr(value) if not isinstance(value, str) or len(value) <= 4 * limit else repr(value[:4 * limit])
    except ValueError:  # a container holding a huge integer
        return f"a {type(value).__name__} holding an integer too long to print"
    r = " ".join(r.split())
    if len(r) > limit:
        n = len(value) if isinstance(value, (str, bytes, list, tuple, dict)) else None
        r = r[:limit] + "..." + (f" ({n} long)" if n is not None else "")
    return r


def one_line(message, limit: int = 2000) -> str:
    """``message`` on one line, at most ``limit`` characters (the command line's last guard)."""
    s = " ".join(str(message).split())
    return s if len(s) <= limit else s[:limit] + f"... ({len(s)} characters)"


def clip(text: str, limit: int = SHORT) -> str:
    """``text`` (a name, not a repr) cut to ``limit`` characters."""
    text = str(text)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} long)"
