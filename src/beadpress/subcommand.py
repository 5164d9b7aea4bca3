"""The scaffolding every ``beadpress`` subcommand's ``main(argv) -> int`` is built on.

One-line argparse errors with exit status 2 (:class:`OneLineParser`), ``--help``/bad arguments as a returned
status instead of ``SystemExit`` (:func:`parse`), and the error-exit wrapper that turns the subcommand's own
errors into one line on stderr and an exit status (:func:`guarded`).  It imports nothing of the engine or the
study, so every package's command-line entry point can use it without importing ``beadpress.cli`` (the
dispatcher, which imports them).
"""

from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr (no usage block) and exit status 2: every subcommand's
    parser."""

    def error(self, message):
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def parse(parser: argparse.ArgumentParser, argv):
    """``(args, None)``, or ``(None, status)`` when argparse stopped (``--help``: 0, bad arguments: 2), so that
    a subcommand's ``main(argv)`` returns its exit status instead of raising."""
    try:
        return parser.parse_args(argv), None
    except SystemExit as e:
        return None, (int(e.code) if isinstance(e.code, int) else 2)


def guarded(prog: str, call, errors: dict, interrupted: str = "interrupted") -> int:
    """``call()``'s exit status, or: for an exception of a type in ``errors`` (type -> (status, prefix)), one
    line ``PROG: PREFIX message`` on stderr and that status; for Ctrl-C, ``PROG: INTERRUPTED`` and 130."""
    from beadpress.files import OutputError

    errors = {OutputError: (4, "error: "), **errors}
    try:
        return call()
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return 130
    except tuple(errors) as e:
        from beadpress.errors import one_line

        status, prefix = next(v for cls, v in errors.items() if isinstance(e, cls))
        print(f"{prog}: {prefix}{one_line(e)}", file=sys.stderr)
        return status
