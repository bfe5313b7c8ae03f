"""HTML report: self-contained, valid figures, and renders in headless Chromium cleanly."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
import tempfile

import pytest

import magfit
from magfit.cli.main import main

pytest.importorskip("matplotlib")
Image = pytest.importorskip("PIL.Image")


@pytest.fixture(scope="module")
def report_path(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    assert main(["simulate", "paper-cb", "-o", str(d / "s"), "--seed", "2"]) == 0
    assert main(["fit", str(d / "s_calib.csv"), "--unit", "mG", "-o", str(d / "c.json")]) == 0
    out = d / "r.html"
    code = main(
        [
            "report",
            str(d / "c.json"),
            str(d / "s_calib.csv"),
            str(d / "s_test1.csv"),
            str(d / "s_test2.csv"),
            "--unit",
            "mG",
            "-o",
            str(out),
        ]
    )
    assert code == 0
    return out


def test_self_contained_with_valid_images(report_path):
    text = report_path.read_text()
    assert text.startswith("<!DOCTYPE html>")
    assert not re.search(r"""(src|href)=["']?(https?:|//)""", text)  # nothing external
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', text)
    assert len(images) == 4  # clouds, residuals, coverage, heading errors
    for data in images:
        Image.open(io.BytesIO(base64.b64decode(data))).load()
    assert "Verdict" in text and "Heading accuracy on the test recordings" in text
    assert "s_test1.csv" in text and "s_test2.csv" in text


def test_numbers_match_evaluate(report_path):
    from magfit.analysis.evaluate import evaluate

    d = report_path.parent
    cal = magfit.Calibration.from_json(d / "c.json")
    ev = evaluate(cal, magfit.read_csv(d / "s_test1.csv", unit="mG"))
    assert f"<td>{ev.heading_rmse_deg:.3g}</td>" in report_path.read_text()


def test_unwritable_report(tmp_path, report_path):
    d = report_path.parent
    target = tmp_path / "missing" / "r.html"
    assert main(["report", str(d / "c.json"), str(d / "s_calib.csv"), "-o", str(target)]) == 2
    assert not target.parent.exists()


def _browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def test_renders_in_headless_chromium(report_path):
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium installed (Debian package `chromium`); .ci/run installs it")
    shot = report_path.parent / "shot.png"
    cmd = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tempfile.mkdtemp()}",
        "--enable-logging=stderr",
        "--v=0",
        "--window-size=1200,2000",
        f"--screenshot={shot}",
        report_path.as_uri(),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    console = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]
    assert console == [], console
    img = Image.open(shot)
    img.load()
    assert img.size == (1200, 2000)
    import numpy as np

    assert len(np.unique(np.asarray(img.convert("L")))) > 20  # something was drawn


def test_predicted_error_is_shown_next_to_the_measured_one(report_path):
    from magfit.analysis.diagnostics import assess

    d = report_path.parent
    cal = magfit.Calibration.from_json(d / "c.json")
    q = assess(cal, magfit.read_csv(d / "s_calib.csv", unit="mG"))
    text = report_path.read_text()
    assert "<th>predicted [°]</th>" in text
    assert f"<td>{q.predicted_heading_error_deg:.3g}</td>" in text
    assert f"{q.predicted_heading_error_deg:.3g}° against the target" in text


def test_report_with_interference_terms():
    import numpy as np

    from magfit.core.errors import InputError
    from magfit.outputs.report import build_report
    from magfit.studies.flight import simulate_flight
    from magfit.studies.simulate import SensorModel, hand_trajectory, record

    rng = np.random.default_rng(8)
    clean = record(hand_trajectory(rng, 2500), SensorModel().with_distortion("Cb"), rng)
    flight = simulate_flight(clean, rng, current_vector=[0.8, -0.5, 1.2], delay_s=0.02)
    cal = magfit.fit(flight, "quadric", compensate="current")
    text = build_report(cal, flight, [flight])
    assert "Interference" in text and "mG/A" in text
    reduction = 100 * cal.diagnostics["compensation"]["correlated_residual_reduction"]
    assert f"reduced by {reduction:.3g} %" in text
    bare = magfit.Recording(mag=flight.mag, t=flight.t, unit=flight.unit)
    with pytest.raises(InputError, match="lack the column"):
        build_report(cal, bare)
