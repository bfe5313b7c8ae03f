r"""``magfit apply``: apply a calibration to a CSV recording."""

from __future__ import annotations

import argparse
import sys

from magfit.cli.exitcodes import EXIT_OK
from magfit.core.calibration import Calibration
from magfit.core.files import message_text
from magfit.io.tables import apply_to_csv

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Write the calibrated CSV; report the row count on stderr.

    Exit code 0.
    """
    cal = Calibration.from_json(args.calibration)
    cal.require_usable("apply", force=args.force)
    n = apply_to_csv(cal, args.data, args.output, mag_columns=args.mag_columns, unit=args.unit)
    print(f"wrote {n} rows to {message_text(args.output)}", file=sys.stderr)
    return EXIT_OK
