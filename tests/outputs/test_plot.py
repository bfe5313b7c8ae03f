"""Figures: each plot builds, has the panels it promises, and renders to a valid PNG."""

from __future__ import annotations

import io

import numpy as np
import pytest

import magfit
from helpers import ellipsoid_data
from magfit.core.errors import InputError

plot = pytest.importorskip("magfit.outputs.plot")
Image = pytest.importorskip("PIL.Image")


@pytest.fixture(scope="module")
def fitted():
    y = ellipsoid_data(1500, noise=2.0, seed=2)
    return y, magfit.fit(y, "quadric", unit="mG")


def _png_ok(fig) -> tuple[int, int]:
    data = plot.figure_png(fig)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    img = Image.open(io.BytesIO(data))
    img.load()
    pixels = np.asarray(img.convert("L"))
    assert pixels.std() > 5  # not a blank canvas
    return img.size


def test_clouds(fitted):
    y, cal = fitted
    fig = plot.plot_clouds(y, cal)
    assert len(fig.axes) == 8
    calibrated = fig.axes[4].collections[0].get_offsets()
    # the calibrated xy projection lies inside the unit circle drawn beside it
    assert np.max(np.hypot(calibrated[:, 0], calibrated[:, 1])) < 1.05
    _png_ok(fig)


def test_residuals(fitted):
    y, cal = fitted
    fig = plot.plot_residuals(y, cal)
    assert len(fig.axes) == 2
    assert "calibrated" in fig.axes[1].get_title()
    _png_ok(fig)


def test_coverage_counts_cells(fitted):
    y, cal = fitted
    fig = plot.plot_coverage(y, cal)
    assert "%" in fig.axes[0].get_title()
    # uniform directions fill nearly every cell; a hemisphere fills about half
    full = float(fig.axes[0].get_title().split("coverage: ")[1].split("%")[0])
    upper = y[cal.apply(y)[:, 2] > 0]
    half = plot.plot_coverage(upper, cal).axes[0].get_title()
    assert full > 90 and 40 < float(half.split("coverage: ")[1].split("%")[0]) < 60
    _png_ok(fig)


def test_heading_errors():
    from magfit.analysis.evaluate import evaluate
    from magfit.studies.simulate import simulate_scenario

    sc = simulate_scenario("paper-b", seed=4)
    cal = magfit.fit(sc.recordings["calib"])
    evs = [evaluate(cal, sc.recordings["test1"]), evaluate(None, sc.recordings["test1"])]
    fig = plot.plot_heading_errors(evs)
    assert len(fig.axes) == 2 and len(fig.axes[0].lines) == 2
    _png_ok(fig)
    with pytest.raises(InputError, match="at least one evaluation"):
        plot.plot_heading_errors([])
