"""Sphere (hard iron only) fit: closed-form vectors and its known bias with soft iron."""

from __future__ import annotations

import numpy as np

import magfit
from helpers import O_GEN, ellipsoid_data


def test_exact_on_pure_hard_iron():
    y = ellipsoid_data(500, T=np.eye(3) * 1.3, field=40.0)
    cal = magfit.fit(y, "sphere", field_strength=40.0)
    np.testing.assert_allclose(cal.hard_iron_offset, O_GEN, rtol=1e-12)
    np.testing.assert_allclose(cal.soft_iron_matrix, np.eye(3) / 1.3, rtol=1e-12)
    assert (
        cal.diagnostics["radius"] == np.float64(52.0)
        or abs(cal.diagnostics["radius"] - 52.0) < 1e-9
    )
    assert cal.diagnostics["fit_error_percent"] < 1e-9


def test_four_points_hand_computed():
    # a tetrahedron on the sphere of radius 2 around (1, 1, 1)
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / np.sqrt(3) * 2 + 1
    cal = magfit.fit(v, "sphere")
    np.testing.assert_allclose(cal.hard_iron_offset, [1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(cal.soft_iron_matrix, np.eye(3) / 2, atol=1e-12)


def test_biased_with_soft_iron():
    y = ellipsoid_data(2300)
    sphere, quadric = magfit.fit(y, "sphere"), magfit.fit(y, "quadric")
    assert np.abs(sphere.hard_iron_offset - O_GEN).max() > 1.0
    assert np.abs(quadric.hard_iron_offset - O_GEN).max() < 1e-8
    assert sphere.residual_rms > 100 * max(quadric.residual_rms, 1e-12)
    assert sphere.diagnostics["fit_error_percent"] > 1.0
