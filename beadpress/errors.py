"""The base class of every error beadpress raises on purpose.

Each carries a one-line message meant for the user (the command line prints it, exits with status 2 for
bad input, 3 for a numerical failure, 4 for an output that could not be written); anything else reaching
the top is a bug.  Catch :class:`BeadpressError` to catch them all.
"""


class BeadpressError(Exception):
    """Base of beadpress's own errors; ``str()`` is one line that says what is wrong and what to do."""
