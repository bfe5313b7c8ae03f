r"""``magfit simulate``: write a simulated scenario as CSV files and a truth JSON."""

from __future__ import annotations

import argparse

from magfit.cli.exitcodes import EXIT_OK
from magfit.studies.simulate import write_scenario

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Write ``PREFIX_<part>.csv`` and ``PREFIX_truth.json``; print each path.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``magfit simulate`` arguments (the scenario name is checked by the parser).

    Returns
    -------
    int
        The exit code, 0.
    """
    for path in write_scenario(args.scenario, args.output, seed=args.seed):
        print(f"wrote {path}")
    return EXIT_OK
