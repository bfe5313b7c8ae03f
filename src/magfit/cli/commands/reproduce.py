r"""``magfit reproduce``: re-run the paper's Table 2 and planar experiment on simulation."""

from __future__ import annotations

import argparse
import sys

from magfit.cli.common import passed_through, print_json
from magfit.cli.exitcodes import EXIT_OK
from magfit.studies import reproduce as study

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Print the report (``--json``: the whole document); a bar on a terminal's stderr.

    Exit code 0.
    """
    bar = None
    if not args.json and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=1, unit="run", file=sys.stderr, leave=False, desc="reproduce")

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        # Called through the module, so a replaced ``magfit.studies.reproduce.reproduce``
        # is used.
        result = study.reproduce(
            **passed_through(args, "quick", "runs", "seed", "methods"),
            progress=progress if bar is not None else None,
        )
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        print_json(result)
    else:
        print(study.format_report(result))
    return EXIT_OK
