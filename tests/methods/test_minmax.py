"""minmax / swing (docs/theory.md §10.1): exact on the data it is made for, flagged otherwise.

Data are built directly from the model ``y = T h + o`` with the six axis extremes put in
by hand, so the expected offsets and matrices are closed forms.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import magfit
from helpers import F_MG, O_GEN, T_GEN, unit_vectors
from magfit.core.errors import InputError, MagfitWarning
from magfit.methods.minmax import GAP_WARN_DEG, extreme_gaps

AXES = np.vstack((np.eye(3), -np.eye(3)))


def _fit_quiet(data, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("error", MagfitWarning)
        return magfit.fit(data, "minmax", **options)


def _extreme_points(T: np.ndarray, offset: np.ndarray, field: float) -> np.ndarray:
    """The six samples of ``y = field·T h + o`` (|h| = 1) with extreme x, y, z."""
    out = []
    for sign in (1.0, -1.0):
        for i in range(3):
            h = sign * T[i] / np.linalg.norm(T[i])  # maximises ±e_iᵀ T h over |h| = 1
            out.append(field * T @ h + offset)
    return np.array(out)


def _with_extremes(n: int, T: np.ndarray, offset: np.ndarray, field: float, seed: int = 0):
    h = unit_vectors(n, np.random.default_rng(seed))
    y = field * h @ T.T + offset
    return np.vstack((y, _extreme_points(T, offset, field)))


def test_hand_computed_vector():
    # ±axis points of a radius-2 sphere about (1, −2, 3) plus interior-direction points
    centre = np.array([1.0, -2.0, 3.0])
    pts = centre + 2.0 * np.vstack((AXES, unit_vectors(20, np.random.default_rng(1))))
    cal = _fit_quiet(pts, field_strength=5.0)
    np.testing.assert_allclose(cal.hard_iron_offset, [1.0, -2.0, 3.0], atol=1e-15)
    np.testing.assert_allclose(cal.soft_iron_matrix, np.eye(3) * 2.5, atol=1e-15)
    np.testing.assert_allclose(cal.diagnostics["axis_radius"], [2.0, 2.0, 2.0])
    assert cal.diagnostics["extremes_visited"] is True
    assert cal.residual_rms < 1e-12


def test_pure_hard_iron_exact_when_every_extreme_is_visited():
    y = _with_extremes(2000, np.eye(3), O_GEN, F_MG)
    cal = _fit_quiet(y, field_strength=F_MG)
    np.testing.assert_allclose(cal.hard_iron_offset, O_GEN, atol=1e-12 * F_MG)
    np.testing.assert_allclose(cal.soft_iron_matrix, np.eye(3), atol=1e-12)
    assert cal.diagnostics["model_misfit"] is False
    assert cal.message == ""


def test_scale_option_exact_for_axis_aligned_scale():
    T = np.diag([1.2, 0.85, 1.05])
    y = _with_extremes(1500, T, O_GEN, F_MG)
    cal = _fit_quiet(y, field_strength=F_MG, scale=True)
    np.testing.assert_allclose(cal.hard_iron_offset, O_GEN, atol=1e-12 * F_MG)
    np.testing.assert_allclose(cal.soft_iron_matrix @ T, np.eye(3), atol=1e-12)
    # without scale the matrix is isotropic: F / mean radius
    with pytest.warns(MagfitWarning, match="residual"):
        iso = magfit.fit(y, "minmax", field_strength=F_MG)
    r_bar = F_MG * np.mean([1.2, 0.85, 1.05])
    np.testing.assert_allclose(iso.soft_iron_matrix, np.eye(3) * (F_MG / r_bar), rtol=1e-12)


def test_soft_iron_offset_unbiased_but_matrix_biased_and_flagged():
    # an ellipsoid is centrally symmetric: the midpoints stay exact, W cannot
    y = _with_extremes(2000, T_GEN, O_GEN, F_MG)
    with pytest.warns(MagfitWarning, match="soft iron"):
        cal = magfit.fit(y, "minmax", field_strength=F_MG, scale=True)
    np.testing.assert_allclose(cal.hard_iron_offset, O_GEN, atol=1e-9 * F_MG)
    sv = np.linalg.svd(cal.soft_iron_matrix @ T_GEN, compute_uv=False)
    assert np.abs(sv - 1).max() > 0.1  # far from inverting T (quadric gets 1e-12)
    assert cal.diagnostics["model_misfit"] is True
    assert cal.diagnostics["relative_residual"] > 0.05
    assert "soft iron" in cal.message
    quad = magfit.fit(y, "quadric", field_strength=F_MG)
    assert quad.residual_rms < 1e-9 * cal.residual_rms


def test_missing_extreme_warns_names_the_axis_and_biases_the_offset():
    h = unit_vectors(3000, np.random.default_rng(2))
    h = h[h[:, 0] > 0.0]  # the −x extreme is never visited
    y = F_MG * h + O_GEN
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always", MagfitWarning)
        cal = magfit.fit(y, "minmax", field_strength=F_MG)
    text = " ".join(str(w.message) for w in record)
    assert "not visited" in text and "-x" in text
    assert cal.diagnostics["extremes_visited"] is False
    gaps = dict(
        zip(["+x", "+y", "+z", "-x", "-y", "-z"], cal.diagnostics["extreme_gap_deg"], strict=True)
    )
    assert gaps["-x"] > GAP_WARN_DEG > max(v for k, v in gaps.items() if k != "-x")
    assert abs(cal.hard_iron_offset[0] - O_GEN[0]) > 0.4 * F_MG  # midpoint of [o, o + F]


def test_extreme_gaps_closed_form():
    # one sample at 30° from +x in the x–y plane and the other five axis points
    pts = np.vstack(([np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0], AXES[1:]))
    gaps = extreme_gaps(pts, np.zeros(3), np.ones(3))
    np.testing.assert_allclose(gaps, [30.0, 0.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_percentile_ignores_spikes():
    y = _with_extremes(2000, np.eye(3), O_GEN, F_MG, seed=4)
    spiky = y.copy()
    spiky[[10, 20, 30]] += [[8 * F_MG, 0, 0], [0, -6 * F_MG, 0], [0, 0, 9 * F_MG]]
    with pytest.warns(MagfitWarning):
        plain = magfit.fit(spiky, "minmax", field_strength=F_MG)
    assert np.abs(plain.hard_iron_offset - O_GEN).max() > F_MG
    with pytest.warns(MagfitWarning, match="residual"):  # the spikes stay in the residual
        robust = magfit.fit(spiky, "minmax", field_strength=F_MG, percentile=1.0)
    low, high = np.percentile(spiky, [1.0, 99.0], axis=0)  # numpy as the oracle
    np.testing.assert_allclose(robust.hard_iron_offset, (low + high) / 2, rtol=1e-15)
    assert np.abs(robust.hard_iron_offset - O_GEN).max() < 0.01 * F_MG


def test_alias_swing_is_minmax():
    y = _with_extremes(500, np.eye(3), O_GEN, F_MG)
    a = _fit_quiet(y)
    b = magfit.fit(y, "swing")
    np.testing.assert_array_equal(a.hard_iron_offset, b.hard_iron_offset)
    assert b.method == "minmax" and b.diagnostics["alias"] == "swing"


@pytest.mark.parametrize("bad", [-1.0, 50.0, 75.0, float("nan")])
def test_bad_percentile(bad):
    with pytest.raises(InputError, match="percentile"):
        magfit.fit(_with_extremes(100, np.eye(3), O_GEN, F_MG), "minmax", percentile=bad)


def test_axis_without_spread_is_a_failed_fit():
    # 96 % of the samples share one z value: the 5th–95th percentile range of z is empty
    rng = np.random.default_rng(3)
    y = np.c_[rng.normal(size=(500, 2)), np.zeros(500)]
    y[:20, 2] = rng.normal(size=20)
    cal = magfit.fit(y, "minmax", percentile=5.0)
    assert not cal.success
    assert "axis z has no spread" in cal.message


def test_real_recording_near_quadric(data_dir):
    rec = magfit.read_csv(data_dir / "tyrex" / "calib_mag_Nexus5_d1.csv.gz", unit="uT")
    quad = magfit.fit(rec, "quadric", field_strength=47.0)
    with pytest.warns(MagfitWarning, match="residual"):  # the phone has some soft iron
        cal = magfit.fit(rec, "minmax", field_strength=47.0)
    assert cal.unit == "uT"
    assert cal.diagnostics["extremes_visited"] is True
    assert np.abs(cal.hard_iron_offset - quad.hard_iron_offset).max() < 2.0  # µT
    assert cal.residual_rms > quad.residual_rms  # the price of the simpler model
