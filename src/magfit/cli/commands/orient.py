r"""``magfit orient``: the mounting rotation of a calibrated magnetometer, from a dance."""

from __future__ import annotations

import argparse
import sys

from magfit.attitude.orientation import detect_orientation, oriented_calibration
from magfit.cli.common import print_json, read_recording
from magfit.cli.exitcodes import EXIT_FAILED, EXIT_OK
from magfit.core.calibration import Calibration
from magfit.core.files import message_text

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Print the orientation (``--json``: the numbers) and write ``-o`` when determined.

    Exit code 0, or 1 when the data do not determine the rotation (nothing written).
    """
    cal = Calibration.from_json(args.calibration)
    rec = read_recording(args.data, args, args.time_range)
    found = detect_orientation(cal, rec, source=args.source, gravity_sign=args.gravity_sign)
    if args.json:
        print_json(found.to_dict())
    else:
        print(found.summary())
    if not found.determined:
        return EXIT_FAILED
    if args.output:
        oriented_calibration(cal, found).to_json(args.output)
        print(f"wrote {message_text(args.output)}", file=sys.stderr)
    return EXIT_OK
