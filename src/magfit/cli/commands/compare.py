r"""``magfit compare``: fit several methods on one recording, compare them on others."""

from __future__ import annotations

import argparse

from magfit.cli.common import field_choice, passed_through, print_json
from magfit.cli.exitcodes import EXIT_FAILED, EXIT_OK
from magfit.studies import compare as study

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Print the comparison table (``--json``: the whole result).

    Exit code: 1 when every fit failed, else 0.
    """
    choice = field_choice(args, args.unit)
    # Called through the module, so a replaced ``magfit.studies.compare.compare`` is used.
    result = study.compare(
        args.calib,
        args.tests,
        **passed_through(
            args,
            "methods",
            "world",
            "forward",
            "fit_range",
            "test_range",
            "static_only",
            "gravity_sign",
            "baseline_offset_columns",
            "unit",
        ),
        field_strength=choice.field_strength,
        show_progress=False if args.json else None,
    )
    if args.json:
        print_json(result.to_dict())
    else:
        print(result.table(metric=args.metric))
    fitted = [r for r in result.results if r.key is not None]
    return EXIT_FAILED if fitted and not any(r.success for r in fitted) else EXIT_OK
