r"""``magfit report``: write a self-contained HTML report of a calibration."""

from __future__ import annotations

import argparse
import sys

from magfit.cli.common import passed_through, read_recording
from magfit.cli.exitcodes import EXIT_OK
from magfit.core.calibration import Calibration
from magfit.core.files import message_text
from magfit.outputs.report import write_report

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Read the calibration, its data and the tests; write ``-o`` (reported on stderr).

    Exit code 0.
    """
    cal = Calibration.from_json(args.calibration)
    cal.require_usable("report", force=True)
    data = read_recording(args.data, args)
    tests = [read_recording(path, args) for path in args.tests]
    write_report(
        cal,
        data,
        args.output,
        tests,
        **passed_through(args, "world", "forward", "gravity_sign"),
    )
    print(f"wrote {message_text(args.output)}", file=sys.stderr)
    return EXIT_OK
