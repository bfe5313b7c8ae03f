"""The fleet report: sections, figures, escaped text from the data."""

from __future__ import annotations

import html
import re

import pytest

from magfit.batch.report import build_fleet_report, write_fleet_report
from magfit.batch.stats import fleet_stats
from magfit.batch.table import frame

pytest.importorskip("matplotlib")


def test_the_fleet_report_lists_the_planted_units_and_the_errors(serial_table, fleet, tmp_path):
    _, manifest = fleet
    out = tmp_path / "fleet.html"
    write_fleet_report(serial_table, out)
    text = out.read_text(encoding="utf-8")
    for heading in ("Verdicts", "Distributions", "Flagged units", "Devices over time"):
        assert f"<h2>{heading}" in text
    for path in manifest["planted"]:
        assert html.escape(path) in text
    stats = fleet_stats(serial_table)
    assert f"Files that failed ({len(stats.errors)})" in text
    assert f"Flagged units ({len(stats.flagged)})" in text
    assert len(re.findall(r'src="data:image/png;base64,', text)) >= 2
    assert "<script" not in text


def test_text_from_the_data_is_escaped():
    rows = [
        {
            "path": f"<script>alert({i})</script>.csv",
            "success": True,
            "verdict": "good",
            "unit": "mG",
            "offset_x": float(i),
            "device_id": "<b>dev</b>",
        }
        for i in range(6)
    ]
    rows.append({"path": "<img src=x onerror=alert(1)>", "error": "bad <b>\x1b[31m"})
    text = build_fleet_report(frame(rows))
    assert "<script>alert" not in text and "<img src=x" not in text and "<b>" not in text
    assert "&lt;script&gt;" in text and "\x1b" not in text
