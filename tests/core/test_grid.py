"""The equal-area direction grid (magfit.core.grid) and everything that counts its cells."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import magfit
from helpers import F_MG, ellipsoid_data, unit_vectors
from magfit.analysis.diagnostics import assess, coverage_fraction, motioncal_metrics
from magfit.core.errors import InputError
from magfit.core.grid import COVERAGE_GRID, REGION_GRID, EqualAreaGrid
from magfit.methods.online.rls import GATE_GRID, RLSCalibrator


def _cell_by_latitude(u: np.ndarray, n_bands: int, n_sectors: int) -> np.ndarray:
    """Independent cell index: band from the latitude against asin of the band edges."""
    lat = np.arcsin(u[:, 2] / np.linalg.norm(u, axis=1))
    lat_edges = np.arcsin(np.linspace(-1.0, 1.0, n_bands + 1))
    band = np.clip(np.searchsorted(lat_edges, lat, side="right") - 1, 0, n_bands - 1)
    lon_edges = np.linspace(-180.0, 180.0, n_sectors + 1)
    lon = np.degrees(np.arctan2(u[:, 1], u[:, 0]))
    sector = np.clip(np.searchsorted(lon_edges, lon, side="right") - 1, 0, n_sectors - 1)
    return band * n_sectors + sector


@pytest.mark.parametrize(("bands", "sectors"), [(12, 24), (5, 20), (1, 1), (7, 3)])
def test_cell_index_matches_a_latitude_based_computation(bands, sectors):
    u = unit_vectors(20000, np.random.default_rng(bands * 100 + sectors)) * 3.7
    grid = EqualAreaGrid(bands, sectors)
    cells = grid.cell_index(u)
    assert cells.dtype == np.int64 and cells.min() >= 0 and cells.max() < grid.n_cells
    np.testing.assert_array_equal(cells, _cell_by_latitude(u, bands, sectors))


def test_cells_have_equal_area_analytically_and_by_monte_carlo():
    grid = COVERAGE_GRID
    # analytic: the area element of the unit sphere is dz dφ (Archimedes)
    dz = np.diff(grid.z_edges)
    dphi = np.diff(grid.longitude_edges)
    areas = np.outer(dz, dphi).ravel()
    np.testing.assert_allclose(areas, 4 * math.pi / 288, rtol=1e-12)
    assert grid.cell_area == pytest.approx(4 * math.pi / 288, rel=1e-15)
    # in latitude the bands are not equal: the polar band is the tallest
    lat = np.degrees(np.arcsin(grid.z_edges))
    assert np.diff(lat)[0] > 3 * np.diff(lat)[6]
    # Monte Carlo: uniform directions fall in every cell with probability 1/288
    n = 576_000
    counts = grid.counts(unit_vectors(n, np.random.default_rng(7)))
    assert counts.sum() == n
    expected = n / 288
    sigma = math.sqrt(expected * (1 - 1 / 288))
    assert np.max(np.abs(counts - expected)) < 5 * sigma
    # chi-square with 287 degrees of freedom: mean 287, s.d. 24
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    assert 287 - 5 * 24 < chi2 < 287 + 5 * 24


def test_centres_are_unit_vectors_inside_their_own_cells_halving_them():
    for grid in (COVERAGE_GRID, REGION_GRID, EqualAreaGrid(3, 5)):
        c = grid.centres()
        assert c.shape == (grid.n_cells, 3)
        np.testing.assert_allclose(np.linalg.norm(c, axis=1), 1.0, rtol=1e-14)
        np.testing.assert_array_equal(grid.cell_index(c), np.arange(grid.n_cells))
    # the centre halves its cell's area in z and in longitude (uniform samples in one cell)
    u = unit_vectors(400_000, np.random.default_rng(3))
    grid = COVERAGE_GRID
    cells = grid.cell_index(u)
    k = 5 * 24 + 17
    inside, centre = u[cells == k], grid.centres()[k]
    assert np.mean(inside[:, 2] < centre[2]) == pytest.approx(0.5, abs=0.05)
    lon = np.arctan2(inside[:, 1], inside[:, 0])
    assert np.mean(lon < math.atan2(centre[1], centre[0])) == pytest.approx(0.5, abs=0.05)


def test_boundaries_and_invalid_vectors():
    grid = COVERAGE_GRID
    d = np.array(
        [
            [0.0, 0.0, 1.0],  # north pole: last band
            [0.0, 0.0, -1.0],  # south pole: first band
            [-1.0, 0.0, 0.0],  # longitude +π: last sector
            [-1.0, -0.0, 0.0],  # longitude −π: first sector
            [1e-300, 0.0, 0.0],  # tiny but valid
            [1e300, 1e300, 0.0],  # huge but valid
            [0.0, 0.0, 0.0],
            [np.nan, 0.0, 1.0],
            [np.inf, 0.0, 0.0],
        ]
    )
    cells = grid.cell_index(d)
    assert cells.tolist() == [11 * 24 + 12, 12, 6 * 24 + 23, 6 * 24, 156, 6 * 24 + 15, -1, -1, -1]
    assert grid.counts(d).sum() == 6
    assert grid.cell_index(np.zeros((0, 3))).shape == (0,)
    assert grid.coverage(np.zeros((0, 3))) == 0.0


def test_coverage_of_caps_and_single_directions():
    u = unit_vectors(50000, np.random.default_rng(1))
    assert COVERAGE_GRID.coverage(u) == 1.0
    assert COVERAGE_GRID.coverage(u[u[:, 2] > 0]) == 0.5  # 6 of 12 bands, exactly
    assert COVERAGE_GRID.coverage(u[u[:, 2] > 1 - 2 / 12]) == pytest.approx(1 / 12)
    assert COVERAGE_GRID.coverage(np.tile([0.3, -0.2, 0.1], (9, 1))) == pytest.approx(1 / 288)
    counts = COVERAGE_GRID.counts(u).reshape(12, 24)
    assert counts[6:].sum() == np.count_nonzero(u[:, 2] >= 0)  # bands run from −z to +z


def test_bad_grid_sizes():
    for bands, sectors in ((0, 24), (12, -1), (1.5, 2), (True, 3)):
        with pytest.raises(InputError, match="grid"):
            EqualAreaGrid(bands, sectors)
    with pytest.raises(InputError, match="directions"):
        COVERAGE_GRID.cell_index(np.zeros((4, 2)))
    assert EqualAreaGrid(np.int64(4), 6).n_cells == 24


def _legacy_coverage(u: np.ndarray) -> float:
    """The coverage_fraction of magfit ≤ 0.1 (12 × 24), written out as the reference."""
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    lat = np.clip(((u[:, 2] + 1.0) * 0.5 * 12).astype(int), 0, 11)
    lon = np.arctan2(u[:, 1], u[:, 0])
    lon = np.clip(((lon + math.pi) / (2 * math.pi) * 24).astype(int), 0, 23)
    return len(np.unique(lat * 24 + lon)) / 288


def test_coverage_fraction_is_unchanged_so_auto_decides_as_before():
    rng = np.random.default_rng(5)
    for n, cap in ((40, -1.0), (300, 0.2), (2000, 0.7), (5000, -0.5)):
        u = unit_vectors(n, rng)
        u = u[u[:, 2] > cap]
        assert coverage_fraction(u) == _legacy_coverage(u)


def test_assess_plot_and_report_show_the_same_coverage():
    plot = pytest.importorskip("magfit.outputs.plot")
    from magfit.outputs.report import build_report

    y = ellipsoid_data(900, noise=2.0, seed=4)
    cal = magfit.fit(y, "quadric", field_strength=F_MG)
    y = y[cal.apply(y)[:, 2] > -0.4 * F_MG]  # a partial sphere
    cover = assess(cal, y).metrics["coverage_fraction"]
    assert 0.5 < cover < 0.9
    assert cover == COVERAGE_GRID.coverage(cal.apply(y))
    title = plot.plot_coverage(y, cal).axes[0].get_title()
    assert f"{100 * cover:.1f} %" in title
    html = build_report(cal, magfit.Recording(mag=y))  # the map is a PNG; the table:
    row = re.search(r"quality\.coverage_fraction</th><td class=\"l\">([0-9.]+)<", html)
    assert row is not None and float(row.group(1)) == pytest.approx(cover, rel=1e-3)


def test_motioncal_gaps_use_the_same_grid_at_100_cells():
    assert REGION_GRID == EqualAreaGrid(5, 20) and REGION_GRID.n_cells == 100
    u = unit_vectors(20000, np.random.default_rng(2))
    cal = magfit.Calibration(np.zeros(3), np.eye(3), field_strength=1.0)
    assert motioncal_metrics(cal, u)["gaps_percent"] == 0.0
    # z > 0 touches bands 2 (half), 3 and 4 of the 5: 40 % of the regions stay empty
    assert motioncal_metrics(cal, u[u[:, 2] > 0])["gaps_percent"] == pytest.approx(40.0)
    one_cell = u[REGION_GRID.cell_index(u) == 57]
    assert motioncal_metrics(cal, one_cell)["gaps_percent"] == pytest.approx(99.0)


def test_rls_gating_bins_are_the_coverage_cells():
    assert GATE_GRID is COVERAGE_GRID
    rng = np.random.default_rng(11)
    h = unit_vectors(3000, rng)
    h = np.vstack([h[:200], np.repeat(h[200:205], 100, axis=0), h[200:]])  # dwell
    y = F_MG * h + [30.0, -20.0, 10.0]
    rls = RLSCalibrator(F_MG, gating=True, centre=[30.0, -20.0, 10.0], scale=F_MG)
    rls.update(y)
    d = rls.solution().diagnostics
    # with λ = 1 every cell is used once: the used samples are the occupied cells
    occupied = int(np.count_nonzero(COVERAGE_GRID.counts(h)))
    assert d["bins_filled"] == d["samples_used"] == occupied
