r"""Command line: ``magfit COMMAND ...`` (contract in ``DESIGN.md`` "Command line").

This module parses, dispatches and turns errors into exit codes; it holds no logic of a
command. The arguments are declared in :mod:`magfit.cli.parser`; each command is run by
``run(args)`` of its own module ``magfit.cli.commands.<name>``, imported only when that
command is given (so ``magfit --help`` loads none of them). Exit codes: 0 success; 1 the
fit ran but ``success`` is false; 2 bad usage or bad input (one line on stderr; a
traceback only with ``--debug``). Warnings of magfit are shown once each, as
``magfit: warning: ...`` on stderr.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from collections.abc import Sequence
from typing import TextIO

from magfit.cli.exitcodes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from magfit.cli.parser import build_parser
from magfit.core.errors import MagfitError, MagfitWarning

__all__ = ["EXIT_FAILED", "EXIT_OK", "EXIT_USAGE", "build_parser", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    r"""Run the command line.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after the program name; default ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit code: 0, 1, 2 (or 130 when interrupted). Usage errors found by argparse
        (and ``--help``, ``--version``) raise :class:`SystemExit` instead.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    with warnings.catch_warnings():
        warnings.simplefilter("always", MagfitWarning)
        warnings.showwarning = _show_warning
        try:
            command = importlib.import_module(f"magfit.cli.commands.{args.command}")
            return command.run(args)
        except MagfitError as exc:
            if args.debug:
                raise
            print(f"magfit: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("magfit: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except Exception as exc:  # pragma: no cover - the safety net of a CLI
            if args.debug:
                raise
            print(
                f"magfit: internal error: {type(exc).__name__}: {exc} (rerun with --debug)",
                file=sys.stderr,
            )
            return EXIT_USAGE


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """Show a warning as one line, ``magfit: warning: MESSAGE``, on stderr."""
    print(f"magfit: warning: {message}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
