r"""Exit codes of the ``magfit`` command (contract: docs/contracts.md "Command line").

``EXIT_OK`` (0) success; ``EXIT_FAILED`` (1) the work ran but its result is a failure
(``fit``: ``success`` is false; ``compare``: every fit failed; ``orient``: the rotation is
not determined); ``EXIT_USAGE`` (2) bad usage or bad input, reported in one line on
standard error.
"""

from __future__ import annotations

__all__ = ["EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_PIPE", "EXIT_USAGE"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
#: Interrupted by the user (Ctrl-C), as shells report SIGINT.
EXIT_INTERRUPTED = 130
#: Standard output was closed by its reader (SIGPIPE), as shells report it.
EXIT_PIPE = 141
