r"""``magfit evaluate``: heading and azimuth RMSE of a calibration on test recordings."""

from __future__ import annotations

import argparse

import numpy as np

from magfit.analysis.evaluate import evaluate_files
from magfit.cli.common import field_choice, passed_through, print_json
from magfit.cli.exitcodes import EXIT_OK
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError, MagfitError
from magfit.core.files import message_text

__all__ = ["run"]


def _deg(x: float | None) -> str:
    """An angle in degrees for the table, ``n/a`` when missing."""
    return "   n/a" if x is None else f"{x:6.2f}"


def run(args: argparse.Namespace) -> int:
    r"""Print one table row per test file (``--json``: the whole document).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``magfit evaluate`` arguments; ``calibration`` may be ``none`` (raw data).

    Returns
    -------
    int
        The exit code, 0.

    Raises
    ------
    MagfitError
        ``--true-north`` without ``--lat``/``--lon``.
    """
    cal = None
    if args.calibration.lower() != "none":
        cal = Calibration.from_json(args.calibration)
        cal.require_usable("evaluate", force=args.force)
    declination = None
    if args.true_north:
        choice = field_choice(args, None)
        if choice.declination_deg is None:
            raise MagfitError("--true-north needs --lat and --lon (for the declination)")
        declination = np.deg2rad(choice.declination_deg)
    doc = evaluate_files(
        cal,
        args.tests,
        **passed_through(args, "world", "forward", "time_range", "static_only", "gravity_sign"),
        declination=declination,
    )
    for f in doc["files"]:
        if f["heading_rmse_deg"] is None and f["azimuth_rmse_deg"] is None:
            raise InputError(
                f"{message_text(f['path'])}: no reference to evaluate against: the heading "
                "and azimuth metrics need a reference quaternion (columns qw,qx,qy,qz; "
                "ax,ay,az too for the heading)"
            )
    if args.json:
        print_json(doc)
        return EXIT_OK
    print(f"{'file':<40} {'samples':>8} {'heading':>8} {'azimuth':>8} {'offset':>8}")
    for f in doc["files"]:
        print(
            f"{f['path'][-40:]:<40} {f['n_samples']:>8d}   {_deg(f['heading_rmse_deg'])}"
            f"   {_deg(f['azimuth_rmse_deg'])}   {_deg(f['heading_offset_deg'])}"
        )
    print("RMSE and offset in degrees; offset = circular mean removed (heading metric)")
    return EXIT_OK
