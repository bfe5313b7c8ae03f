"""Fleet statistics: hand-computed robust 3σ, one vote per device, the planted units."""

from __future__ import annotations

import numpy as np
import pytest

from magfit.batch.stats import K_SIGMA, MAD_TO_SIGMA, MIN_UNITS, fleet_stats
from magfit.batch.table import frame


def _table(values, *, devices=None, metric="offset_x", unit="mG", **extra):
    rows = []
    for i, v in enumerate(values):
        rows.append(
            {
                "path": f"f{i}.csv",
                "device_id": None if devices is None else devices[i],
                "success": True,
                "verdict": "good",
                "unit": unit,
                "file_time": float(i),
                metric: float(v),
                **extra,
            }
        )
    return frame(rows)


def test_median_mad_and_the_3_sigma_flag_by_hand():
    values = [0, 1, 2, 3, 4, 5, 6, 7, 8, 100]
    stats = fleet_stats(_table(values))
    m = next(m for m in stats.metrics if m.metric == "offset_x")
    # median 4.5; |x − 4.5| sorted: .5 .5 1.5 1.5 2.5 2.5 3.5 3.5 4.5 95.5 → MAD 2.5
    assert m.center == 4.5
    assert m.sigma == pytest.approx(MAD_TO_SIGMA * 2.5)
    assert list(stats.flagged["path"]) == ["f9.csv"]
    z = (100 - 4.5) / (MAD_TO_SIGMA * 2.5)
    assert f"{z:.1f}σ above" in stats.flagged.loc[0, "reasons"]
    assert "100 mG" in stats.flagged.loc[0, "reasons"]
    lo, hi = m.bounds
    assert hi == pytest.approx(4.5 + K_SIGMA * MAD_TO_SIGMA * 2.5)
    assert lo < 0 < 8 < hi  # the others are inside


def test_a_device_with_many_logs_counts_once():
    # nine units near 0 and one device with 30 logs at 10: the centre stays near 0
    values = [-2, -1, 0, 1, 2, -1.5, 1.5, 0.5, -0.5] + [10.0] * 30
    devices = [f"u{i}" for i in range(9)] + ["big"] * 30
    stats = fleet_stats(_table(values, devices=devices))
    m = next(m for m in stats.metrics if m.metric == "offset_x")
    assert m.n_units == 10
    assert abs(m.center) <= 0.5
    assert set(stats.flagged["device_id"]) == {"big"}
    assert len(stats.series) == 30 and list(stats.series["file_time"]) == sorted(
        stats.series["file_time"]
    )


def test_too_few_units_or_no_spread_flag_nothing():
    assert fleet_stats(_table([0, 0, 0, 50][: MIN_UNITS - 1])).flagged.empty
    assert fleet_stats(_table([1.0] * 10 + [5.0])).flagged.empty  # MAD 0: not estimated


def test_units_are_compared_within_their_unit_label():
    a = _table([50.0 + d for d in (-1, 0, 1, 0.5, -0.5, 0.2)], unit="uT")
    b = _table([500.0 + d for d in (-10, 0, 10, 5, -5, 2)], unit="mG")
    both = frame([*a.to_dict("records"), *b.to_dict("records")])
    assert fleet_stats(both).flagged.empty


def test_failed_fits_and_errors_are_counted_not_used():
    rows = _table([0, 1, 2, 3, 4, 5, 6, 7]).to_dict("records")
    rows.append(
        {
            **rows[0],
            "path": "failed.csv",
            "success": False,
            "offset_x": 1e6,
            "verdict": "insufficient",
        }
    )
    rows.append({"path": "bad.csv", "error": "corrupt"})
    stats = fleet_stats(frame(rows))
    assert stats.flagged.empty
    assert stats.verdicts == {"good": 8, "insufficient": 1, "error": 1}
    assert stats.n_failed == 1
    assert list(stats.errors["path"]) == ["bad.csv"]


def test_the_planted_units_of_the_fleet_are_flagged(serial_table, fleet):
    _, manifest = fleet
    stats = fleet_stats(serial_table)
    flagged = set(stats.flagged["path"])
    assert set(manifest["planted"]) <= flagged
    assert list(stats.flagged["distance_sigma"]) == sorted(stats.flagged["distance_sigma"])[::-1]
    assert (stats.flagged["distance_sigma"] > 3).all()
    reasons = dict(zip(stats.flagged["path"], stats.flagged["reasons"], strict=True))
    offset_unit, scale_unit = manifest["planted"]
    assert "hard-iron offset x" in reasons[offset_unit]
    assert "relative scale y" in reasons[scale_unit]
    # ordinary units: false alarms at about the normal rate (7 metrics × 0.27 %)
    kinds = manifest["kinds"]
    ordinary = [p for p, k in kinds.items() if k == "good" and p not in manifest["planted"]]
    false = flagged & set(ordinary)
    devices = {manifest["devices"][p] for p in false}
    assert len(devices) <= 0.05 * len({manifest["devices"][p] for p in ordinary})
    # nothing disturbed passes as a good, unflagged calibration
    for path in (p for p, k in kinds.items() if k == "disturbed"):
        row = serial_table[serial_table["path"] == path].iloc[0]
        assert path in flagged or row["verdict"] != "good" or not row["success"]


def test_the_fleet_verdicts_and_errors(serial_table, fleet):
    _, manifest = fleet
    stats = fleet_stats(serial_table)
    corrupt = sorted(p for p, k in manifest["kinds"].items() if k == "corrupt")
    assert sorted(stats.errors["path"]) == corrupt
    assert all(isinstance(e, str) and e and "\n" not in e for e in stats.errors["error"])
    assert sum(stats.verdicts.values()) == stats.n_rows == 200
    assert stats.verdicts["error"] == len(corrupt)
    wrong = serial_table[serial_table["path"].map(manifest["kinds"]) == "wrong-unit"]
    assert not wrong["success"].any()
    assert wrong["message"].str.contains("wrong unit").all()
    planar = serial_table[serial_table["path"].map(manifest["kinds"]) == "planar"]
    assert (planar["verdict"] == "insufficient").all()
    devices = stats.series.groupby("device_id").size()
    assert len(devices) == 20 and (devices == 3).all()
    assert np.all(np.diff(stats.series[stats.series["device_id"] == "000"]["file_time"]) > 0)
