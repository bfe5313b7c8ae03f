"""The generated fleet of the batch tests (200 small recordings), written once per session."""

from __future__ import annotations

import pytest

import magfit.batch
from helpers import write_fleet

#: The fit options every fleet test uses (mG data at the simulator's site, Anseong 2017).
FLEET_OPTIONS = {
    "unit": "mG",
    "lat": 37.0,
    "lon": 127.3,
    "date": "2017-06-01",
    "device_pattern": r"dev(\d+)",
}


@pytest.fixture(scope="session")
def fleet_options():
    """The fit options of the fleet tests, as keywords of ``magfit.batch.run``."""
    return dict(FLEET_OPTIONS)


@pytest.fixture(scope="session")
def fleet(tmp_path_factory):
    """``(folder, manifest)`` of the generated fleet (helpers.write_fleet)."""
    folder = tmp_path_factory.mktemp("fleet")
    return folder, write_fleet(folder)


@pytest.fixture(scope="session")
def fleet_inputs(fleet):
    """The batch inputs that name every file of the fleet (two globs with ``**``)."""
    folder, _ = fleet
    return [str(folder / "**" / "*.csv*"), str(folder / "**" / "*.ulg")]


@pytest.fixture(scope="session")
def serial_table(fleet_inputs):
    """The fleet's table from the serial engine (the reference of the engine tests)."""
    return magfit.batch.run(fleet_inputs, workers=1, **FLEET_OPTIONS)
