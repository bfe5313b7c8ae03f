"""Coverage and quality diagnostics (magfit.analysis.diagnostics) and the `magfit fit` verdict."""

from __future__ import annotations

import json

import numpy as np
import pytest

import magfit
from helpers import F_MG, ellipsoid_data, near_planar_data, unit_vectors
from magfit.analysis.diagnostics import (
    assess,
    condition_number,
    coverage_fraction,
    hemisphere_shares,
    motioncal_metrics,
    planarity_index,
)
from magfit.cli.main import main
from magfit.core.errors import InputError


def test_planarity_closed_forms():
    circle = np.c_[np.cos(np.linspace(0, 6, 50)), np.sin(np.linspace(0, 6, 50)), np.zeros(50)]
    assert planarity_index(circle) == 0.0
    # axis-aligned box corners: covariance diag(1, 4, 9)·const → sqrt(1/9)
    corners = np.array([[x, 2 * y, 3 * z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    assert planarity_index(corners) == pytest.approx(1 / 3, rel=1e-12)


def test_coverage_and_hemispheres_hand_computed():
    up = np.tile([0.0, 0.0, 1.0], (10, 1))
    assert coverage_fraction(up) == pytest.approx(1 / 288)
    shares = hemisphere_shares(np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, 1.0]]))
    assert shares == {"+x": 0.25, "-x": 0.0, "+y": 0.0, "-y": 0.25, "+z": 0.5, "-z": 0.0}
    u = unit_vectors(20000, np.random.default_rng(0))
    assert coverage_fraction(u) == 1.0
    with pytest.raises(InputError, match="grid"):
        coverage_fraction(u, n_lat=0)


def test_condition_number_matches_numpy():
    y = ellipsoid_data(500, noise=1.0)
    u = (y - y.mean(0)) / np.sqrt(np.mean(np.sum((y - y.mean(0)) ** 2, axis=1)))
    x, yy, z = u.T
    a = np.column_stack([x * x, yy * yy, z * z, x * yy, x * z, yy * z, x, yy, z])
    assert condition_number(y) == pytest.approx(np.linalg.cond(a), rel=1e-9)
    assert condition_number(near_planar_data()[0]) > 20 * condition_number(ellipsoid_data(2300))


def test_motioncal_metrics_of_a_perfect_sphere():
    u = unit_vectors(5000, np.random.default_rng(1))
    cal = magfit.Calibration(np.zeros(3), np.eye(3) * 2.0, field_strength=2.0)
    m = motioncal_metrics(cal, u)
    assert m["gaps_percent"] == 0.0
    assert m["variance_percent"] == pytest.approx(0.0, abs=1e-9)
    assert m["fit_error_percent"] == pytest.approx(0.0, abs=1e-9)
    assert m["wobble_percent"] < 2.0
    half = u[u[:, 2] > 0]
    assert 30 < motioncal_metrics(cal, half)["gaps_percent"] < 60  # boundary regions count


def test_full_sphere_is_good():
    y = ellipsoid_data(2300, noise=2.0)
    q = assess(magfit.fit(y, "quadric", field_strength=F_MG), y)
    assert q.verdict == "good", q.reasons
    assert q.metrics["planarity_index"] > 0.3 and q.metrics["coverage_fraction"] > 0.9
    assert q.metrics["predicted_heading_error_deg"]["random"] < 0.1
    json.dumps(q.to_dict())


def test_near_planar_is_insufficient_with_advice():
    y = near_planar_data()[0]
    with pytest.warns(magfit.MagfitWarning):
        cal = magfit.fit(y, "quadric", field_strength=F_MG)
    q = assess(cal, y)
    assert q.verdict == "insufficient"
    assert q.metrics["planarity_index"] < 0.1
    assert any("x and y axes" in a for a in q.advice)
    assert q.metrics["predicted_heading_error_deg"]["random"] > 1.0


def test_xio_partial_coverage(data_dir):
    rec = magfit.read_csv(data_dir / "xio/sensor_data.csv.gz")
    for method in ("quadric", "sphere"):
        q = assess(magfit.fit(rec, method), rec)
        assert q.verdict != "good"
        assert q.metrics["hemispheres"]["+z"] < 0.01
        assert any("+z hemisphere" in a for a in q.advice)


def test_assess_errors():
    with pytest.raises(InputError, match="`calibration`"):
        assess("cal.json", np.zeros((10, 3)))
    cal = magfit.Calibration(np.zeros(3), np.eye(3))
    with pytest.raises(InputError, match="`data`"):
        assess(cal, np.zeros((10, 2)))


def test_cli_fit_prints_verdict_and_stores_quality(tmp_path, capsys):
    y = ellipsoid_data(600, noise=2.0)
    path = tmp_path / "d.csv"
    magfit.write_csv(magfit.Recording(mag=y), path)
    assert main(["fit", str(path)]) == 0
    out = capsys.readouterr().out
    assert "quality         good" in out
    assert main(["fit", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["diagnostics"]["quality"]["verdict"] == "good"
    assert doc["diagnostics"]["quality"]["coverage_fraction"] > 0.5


def test_rotation_advice_names_an_axis_only_when_one_is_missing():
    from magfit.analysis.diagnostics import _rotation_advice

    rng = np.random.default_rng(0)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    tip, _ = _rotation_advice(u)
    assert tip.startswith("fill the gaps")
    flat = u * [1.0, 1.0, 0.05]
    tip, normal = _rotation_advice(flat / np.linalg.norm(flat, axis=1, keepdims=True))
    assert "sensor z axis" in tip and "x and y axes" in tip and abs(normal[2]) > 0.9
