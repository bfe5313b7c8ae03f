r"""Command line: ``magfit COMMAND ...`` (contract: docs/contracts.md "Command line").

This module parses, dispatches and turns errors into exit codes; it holds no logic of a
command. The arguments are declared in :mod:`magfit.cli.parser`; each command is run by
``run(args)`` of its own module ``magfit.cli.commands.<name>``, imported only when that
command is given (so ``magfit --help`` loads none of them). Exit codes: 0 success; 1 the
fit ran but ``success`` is false; 2 bad usage or bad input (one line on stderr; a
traceback only with ``--debug``). Warnings of magfit are shown once each, as
``magfit: warning: ...`` on stderr.

Every command runs under :func:`magfit.core.files.protect_inputs` with its input files
(``data``, ``calibration``, ``tests``, ``calib``), so no writer can overwrite an input.
Messages are one line with control characters escaped. A closed standard output (``magfit
methods | head -1``) ends the command quietly with code 141, as a Unix tool killed by
SIGPIPE; Ctrl-C ends it with 130 and leaves no partial file.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Sequence
from typing import TextIO

from magfit.cli.exitcodes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_PIPE, EXIT_USAGE
from magfit.cli.parser import build_parser
from magfit.core.errors import MagfitError, MagfitWarning
from magfit.core.files import check_not_input, message_text, protect_inputs

__all__ = ["EXIT_FAILED", "EXIT_OK", "EXIT_USAGE", "build_parser", "main"]

#: Longest message printed (characters, after escaping).
_MAX_MESSAGE = 2000
#: Argument names that hold input files of a command.
_INPUT_ARGS = ("data", "calibration", "tests", "calib")


def _inputs(args: argparse.Namespace) -> list[str]:
    """The input files named on the command line (``none`` as CAL.json is not a file)."""
    found: list[str] = []
    for name in _INPUT_ARGS:
        value = getattr(args, name, None)
        values = value if isinstance(value, list) else [value]
        found += [v for v in values if isinstance(v, str) and v.lower() != "none"]
    return found


def _quiet_stdout() -> None:
    """After EPIPE: point stdout at /dev/null so the interpreter's final flush is silent."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # pragma: no cover - stdout replaced
        pass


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
            with protect_inputs(_inputs(args)):
                output = getattr(args, "output", None)
                if isinstance(output, str) and args.command != "simulate":  # simulate: a prefix
                    check_not_input(output)  # before any work, not only at the write
                code = command.run(args)
            sys.stdout.flush()
            return code
        except BrokenPipeError:
            _quiet_stdout()
            return EXIT_PIPE
        except MagfitError as exc:
            if args.debug:
                raise
            print(f"magfit: error: {message_text(exc, _MAX_MESSAGE)}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("magfit: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except Exception as exc:  # pragma: no cover - the safety net of a CLI
            if args.debug:
                raise
            text = message_text(f"{type(exc).__name__}: {exc}", _MAX_MESSAGE)
            print(f"magfit: internal error: {text} (rerun with --debug)", file=sys.stderr)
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
    print(f"magfit: warning: {message_text(message, _MAX_MESSAGE)}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
