r"""``magfit field``: the local geomagnetic field from the World Magnetic Model."""

from __future__ import annotations

import argparse

from magfit.attitude.field import earth_field
from magfit.cli.common import print_json
from magfit.cli.exitcodes import EXIT_OK

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    r"""Print the model's field strength, inclination and declination (or ``--json``).

    Exit code 0.
    """
    e = earth_field(args.lat, args.lon, args.alt, args.date)
    if args.json:
        print_json(e.to_dict())
        return EXIT_OK
    print(f"model           {e.model} ({e.decimal_year:.3f})")
    print(f"location        {e.latitude_deg:g}, {e.longitude_deg:g}, {e.altitude_km:g} km")
    print(
        f"field strength  {e.field_strength_nT:.1f} nT = {e.field_strength_nT / 1000:.3f} uT "
        f"= {e.field_strength_nT / 100:.1f} mG"
    )
    print(f"horizontal      {e.horizontal_nT:.1f} nT")
    print(f"inclination     {e.inclination_deg:.2f} deg (positive down)")
    print(f"declination     {e.declination_deg:.2f} deg (positive east)")
    return EXIT_OK
