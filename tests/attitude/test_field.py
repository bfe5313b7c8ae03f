"""The World Magnetic Model wrapper against NOAA's official WMM2025 test values.

The table is ``WMM2025_TEST_VALUES.txt``, published by NOAA NCEI with the WMM2025
coefficients (WMM2025COF.zip, also printed in the WMM2025 technical report, Chulliat et
al. 2024/2025). Columns: decimal year, height above the WGS-84 ellipsoid (km), geodetic
latitude and longitude (deg), X, Y, Z, H, F (nT), I, D (deg). Values are rounded to
0.1 nT and 0.01 deg, so the tolerances are half a unit of the last digit (plus float slack).
"""

from __future__ import annotations

import datetime as dt
import json

import numpy as np
import pytest

from magfit.core.errors import InputError, MagfitWarning

pytest.importorskip("pygeomag")

from magfit.attitude.field import decimal_year, earth_field, field_in_unit

# year, alt km, lat, lon, X, Y, Z, H, F, I, D
WMM2025_TEST_VALUES = [
    (2025.0, 0.0, 80.0, 0.0, 6521.6, 145.9, 54791.5, 6523.2, 55178.5, 83.21, 1.28),
    (2025.0, 0.0, 0.0, 120.0, 39677.8, -109.6, -10580.2, 39677.9, 41064.3, -14.93, -0.16),
    (2025.0, 0.0, -80.0, 240.0, 6117.5, 15751.9, -52022.5, 16898.1, 54698.2, -72.00, 68.78),
    (2025.0, 100.0, 80.0, 0.0, 6216.0, 92.4, 52598.8, 6216.7, 52964.9, 83.26, 0.85),
    (2025.0, 100.0, 0.0, 120.0, 37688.6, -96.2, -10152.1, 37688.7, 39032.1, -15.08, -0.15),
    (2025.0, 100.0, -80.0, 240.0, 5907.6, 14780.3, -49540.7, 15917.1, 52035.0, -72.19, 68.21),
    (2027.5, 0.0, 80.0, 0.0, 6500.8, 294.5, 54869.4, 6507.5, 55253.9, 83.24, 2.59),
    (2027.5, 0.0, 0.0, 120.0, 39701.6, -167.4, -10381.8, 39702.0, 41036.9, -14.65, -0.24),
    (2027.5, 0.0, -80.0, 240.0, 6200.7, 15730.3, -51783.7, 16908.3, 54474.2, -71.92, 68.49),
    (2027.5, 100.0, 80.0, 0.0, 6196.7, 233.8, 52670.5, 6201.1, 53034.3, 83.29, 2.16),
    (2027.5, 100.0, 0.0, 120.0, 37711.5, -148.7, -9969.8, 37711.8, 39007.4, -14.81, -0.23),
    (2027.5, 100.0, -80.0, 240.0, 5984.0, 14760.1, -49317.7, 15927.0, 51825.7, -72.10, 67.93),
]


@pytest.mark.parametrize("row", WMM2025_TEST_VALUES)
def test_wmm2025_official_test_values(row):
    year, alt, lat, lon, x, y, z, h, f, inc, dec = row
    e = earth_field(lat, lon, alt, year)
    assert e.model == "WMM-2025"
    got = [e.north_nT, e.east_nT, e.down_nT, e.horizontal_nT, e.field_strength_nT]
    np.testing.assert_allclose(got, [x, y, z, h, f], atol=0.051 + 1e-9)
    assert e.inclination_deg == pytest.approx(inc, abs=0.0051)
    assert e.declination_deg == pytest.approx(dec, abs=0.0051)
    # internal consistency of the components (closed form)
    assert np.hypot(e.north_nT, e.east_nT) == pytest.approx(e.horizontal_nT, rel=1e-9)
    assert np.degrees(np.arctan2(e.down_nT, e.horizontal_nT)) == pytest.approx(
        e.inclination_deg, abs=1e-9
    )


def test_dates_units_and_older_models():
    assert decimal_year("2024-07-02") == 2024.5  # leap year: day 183 of 366
    assert decimal_year(dt.date(2025, 1, 1)) == 2025.0
    assert decimal_year(dt.datetime(2026, 1, 1, 12)) == 2026.0
    today = dt.datetime.now(dt.timezone.utc).date()
    assert decimal_year(None) == pytest.approx(
        today.year + (today.timetuple().tm_yday - 1) / 365, abs=0.003
    )
    e = earth_field(50.0, 10.0, 0.0, "2022-06-01")
    assert e.model == "WMM-2020"
    assert e.strength_in("uT") == pytest.approx(e.field_strength_nT / 1000)
    assert field_in_unit(50_000.0, "mG") == 500.0
    assert field_in_unit(50_000.0, "G") == pytest.approx(0.5)
    assert set(e.to_dict()) == {"field_strength_nT", "inclination_deg", "declination_deg", "model"}
    # longitude 240 E is 120 W
    a, b = earth_field(-80, 240, 0, 2025.0), earth_field(-80, -120, 0, 2025.0)
    assert a.field_strength_nT == b.field_strength_nT


def test_pole_warning():
    with pytest.warns(MagfitWarning, match="blackout zone"):
        earth_field(86.0, 150.0, 0.0, 2025.5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lat": 91.0, "lon": 0.0}, r"`lat` must be within -90"),
        ({"lat": 0.0, "lon": -181.0}, r"`lon` must be within"),
        ({"lat": 0.0, "lon": 0.0, "alt_km": 900.0}, r"`alt_km` must be within"),
        ({"lat": "north", "lon": 0.0}, r"`lat` must be a number"),
        ({"lat": float("nan"), "lon": 0.0}, r"`lat` must be within"),
        ({"lat": 0.0, "lon": 0.0, "date": "2031-01-01"}, r"outside the World Magnetic Model"),
        ({"lat": 0.0, "lon": 0.0, "date": 2009.9}, r"outside the World Magnetic Model"),
        ({"lat": 0.0, "lon": 0.0, "date": "13/12/2026"}, r"YYYY-MM-DD"),
        ({"lat": 0.0, "lon": 0.0, "date": True}, r"`date` must be a date"),
        ({"lat": 0.0, "lon": 0.0, "date": [2025]}, r"`date` must be a date"),
        ({"lat": 0.0, "lon": 0.0, "date": float("inf")}, r"`date` must be finite"),
    ],
)
def test_errors(kwargs, match):
    with pytest.raises(InputError, match=match):
        earth_field(**kwargs)


def test_unknown_unit():
    with pytest.raises(InputError, match="cannot express a field in unit 'LSB'"):
        field_in_unit(1.0, "LSB")


def test_cli_field(capsys):
    from magfit.cli.main import main

    assert main(["field", "--lat", "0", "--lon", "120", "--date", "2025-01-01", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"field_strength_nT", "inclination_deg", "declination_deg", "model"}
    assert doc["field_strength_nT"] == pytest.approx(41064.3, abs=0.06)
    assert main(["field", "--lat", "80", "--lon", "0", "--alt", "100", "--date", "2025-01-01"]) == 0
    out = capsys.readouterr().out
    assert "52964.9 nT" in out and "WMM-2025" in out
    assert main(["field", "--lat", "95", "--lon", "0"]) == 2
    assert "`lat` must be within" in capsys.readouterr().err


# ---------------------------------------------------------------------- fit/compare options
def test_choose_field_rules():
    from magfit.attitude.field import choose_field

    plain = choose_field()
    assert (plain.field_strength, plain.inclination, plain.earth, plain.note) == (
        1.0,
        None,
        None,
        "",
    )
    assert choose_field(field_strength=50.0, inclination_deg=60.0).inclination == pytest.approx(
        np.radians(60.0)
    )
    c = choose_field(lat=0.0, lon=120.0, date="2025-01-01", unit="mG")
    assert c.field_strength == pytest.approx(410.643, abs=6e-4)  # 41064.3 nT = 410.643 mG
    assert c.inclination == pytest.approx(np.radians(-14.93), abs=1e-4)
    assert c.declination_deg == pytest.approx(-0.16, abs=0.0051)
    assert "WMM-2025" in c.note and "410.6" in c.note
    # explicit values win over the model
    c = choose_field(
        lat=0.0, lon=120.0, date=2025.0, unit="uT", field_strength=7.0, inclination_deg=10.0
    )
    assert c.field_strength == 7.0 and c.inclination == pytest.approx(np.radians(10.0))
    assert c.note == ""
    # a unit that cannot be converted keeps the fit normalised, and says why
    c = choose_field(lat=0.0, lon=120.0, date=2025.0, unit="LSB")
    assert c.field_strength == 1.0 and "give --unit" in c.note
    with pytest.raises(InputError, match="--lat and --lon must be given together"):
        choose_field(lat=10.0)
    with pytest.raises(InputError, match="--alt and --date need --lat and --lon"):
        choose_field(date="2025-01-01")
    with pytest.raises(InputError, match="`field_strength` must be a positive number"):
        choose_field(field_strength=0.0)


def test_cli_fit_takes_the_field_from_the_model(tmp_path, capsys):
    import pandas as pd

    from helpers import ellipsoid_data
    from magfit.cli.main import main

    csv = tmp_path / "log.csv"
    pd.DataFrame(ellipsoid_data(300) / 10, columns=["mx", "my", "mz"]).to_csv(csv, index=False)
    args = ["fit", str(csv), "--json", "--lat", "0", "--lon", "120", "--date", "2025-01-01"]
    assert main([*args, "--unit", "uT"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["field_strength"] == pytest.approx(41.0643, abs=6e-5)
    assert "WMM-2025" in captured.err and "inclination -14.93 deg" in captured.err
    assert main(args) in (0, 1)  # no unit: stays normalised
    captured = capsys.readouterr()
    assert json.loads(captured.out)["field_strength"] == 1.0 and "give --unit" in captured.err
    assert main(["fit", str(csv), "--lat", "10"]) == 2
    assert "--lat and --lon must be given together" in capsys.readouterr().err


def test_cli_compare_gets_the_field_strength(monkeypatch, capsys):
    import magfit.studies.compare
    from magfit.cli.main import main

    seen = {}

    class _Result:
        results = ()

        def to_dict(self):
            return {"results": []}

    def fake_compare(calib, tests, **kwargs):
        seen.update(kwargs)
        return _Result()

    monkeypatch.setattr(magfit.studies.compare, "compare", fake_compare)
    argv = ["compare", "a.csv", "b.csv", "--unit", "nT", "--json"]
    assert main([*argv, "--lat", "0", "--lon", "120", "--date", "2025-01-01"]) == 0
    assert seen["field_strength"] == pytest.approx(41064.3, abs=0.06)
    assert main(argv) == 0
    assert seen["field_strength"] == 1.0
    capsys.readouterr()


def test_missing_package_is_one_clear_error(monkeypatch):
    import sys

    from magfit.core.errors import MagfitError

    monkeypatch.setitem(sys.modules, "pygeomag.wmm.wmm_2010", None)
    with pytest.raises(MagfitError, match=r"pip install 'magfit\[wmm\]'"):
        earth_field(0.0, 0.0, 0.0, 2025.0)
