r"""``magfit methods``: list the calibration methods and their aliases."""

from __future__ import annotations

import argparse

from magfit.cli.common import print_json
from magfit.cli.exitcodes import EXIT_OK
from magfit.methods.registry import describe

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Print one line per method (``--json``: ``{"methods": [...]}``).

    Exit code 0.
    """
    rows = describe()
    if args.json:
        print_json({"methods": rows})
        return EXIT_OK
    width = max(len(r["name"]) for r in rows)
    for r in rows:
        alias = f" (alias of {r['alias_of']})" if r["alias_of"] else ""
        print(f"{r['name']:<{width}}  {r['summary']}{alias}")
    return EXIT_OK
