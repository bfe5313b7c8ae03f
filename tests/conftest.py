"""Shared fixtures: the real recordings in ../shared/data and synthetic data."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


def _data_dir() -> Path | None:
    env = os.environ.get("MAGFIT_DATA")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve()
    candidates += [
        here.parents[1].parent / "shared" / "data",
        Path.cwd().parent / "shared" / "data",
    ]
    for c in candidates:
        if c.is_dir():
            return c
    return None


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """Folder of the real recordings (``MAGFIT_DATA`` or ``../shared/data``)."""
    d = _data_dir()
    if d is None:
        pytest.skip("real recordings not found: set MAGFIT_DATA or place ../shared/data")
    return d


# ---------------------------------------------------------------- the fleet (tests/batch)
#: Fit options of the fleet tests: mG data at the simulator's site (Anseong 2017).
FLEET_OPTIONS = {
    "unit": "mG",
    "lat": 37.0,
    "lon": 127.3,
    "date": "2017-06-01",
    "device_pattern": r"dev(\d+)",
}


@pytest.fixture(scope="session")
def fleet_options() -> dict:
    """The fit options of the fleet tests, as keywords of ``magfit.batch.run``."""
    return dict(FLEET_OPTIONS)


@pytest.fixture(scope="session")
def fleet(tmp_path_factory):
    """``(folder, manifest)`` of the generated fleet of 200 recordings (helpers.write_fleet)."""
    from helpers import write_fleet

    folder = tmp_path_factory.mktemp("fleet")
    return folder, write_fleet(folder)


@pytest.fixture(scope="session")
def fleet_inputs(fleet) -> list:
    """The batch inputs that name every file of the fleet (two globs with ``**``)."""
    folder, _ = fleet
    return [str(folder / "**" / "*.csv*"), str(folder / "**" / "*.ulg")]


@pytest.fixture(scope="session")
def serial_table(fleet_inputs):
    """The fleet's table from the serial engine (the reference of the engine tests)."""
    import magfit.batch

    return magfit.batch.run(fleet_inputs, workers=1, **FLEET_OPTIONS)


@pytest.fixture()
def log_csv(tmp_path):
    """A small magfit CSV (``t,mx,my,mz``, 300 ellipsoid samples) for the command tests."""
    from helpers import ellipsoid_data

    mag = ellipsoid_data(300, noise=0.5)
    path = tmp_path / "data.csv"
    rows = "\n".join(f"{i * 0.01:.2f},{x:.6f},{y:.6f},{z:.6f}" for i, (x, y, z) in enumerate(mag))
    path.write_text("t,mx,my,mz\n" + rows + "\n")
    return path
