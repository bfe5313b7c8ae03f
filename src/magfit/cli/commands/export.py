r"""``magfit export``: write a calibration for firmware or another tool."""

from __future__ import annotations

import argparse
import sys

from magfit.cli.common import passed_through
from magfit.cli.exitcodes import EXIT_OK
from magfit.core.calibration import Calibration
from magfit.core.files import message_text
from magfit.outputs.export import write_export

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Write the export to ``-o`` (reported on stderr) or to standard output.

    Exit code 0.
    """
    text = write_export(
        Calibration.from_json(args.calibration),
        args.format,
        args.output,
        **passed_through(
            args,
            "approximate",
            "field_strength",
            "name",
            "instance",
            "force",
            "fusion_version",
        ),
    )
    if args.output and args.output != "-":
        print(f"wrote {message_text(args.output)}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return EXIT_OK
