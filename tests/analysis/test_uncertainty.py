"""Fisher information, covariance and predicted heading error (magfit.analysis.uncertainty).

Oracles: finite differences of an independently written residual and heading function
(Euler form H2 of docs/theory.md §5.1), the closed-form noise floor σ/H (eq. F1) and the
rule of thumb 2.5·σ/(H√N) of §6.2. The Monte Carlo checks are in test_methods_ml.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers import F_MG, O_GEN, T_SYM, ellipsoid_data, unit_vectors
from magfit import Calibration
from magfit.analysis.uncertainty import (
    DEFAULT_INCLINATION,
    PARAM_NAMES,
    attitude_matrices,
    attitude_set,
    estimate_noise,
    fisher_information,
    heading_gradient,
    parameter_covariance,
    parameter_std,
    predicted_heading_error,
)
from magfit.core.calibration import spd_part
from magfit.core.errors import InputError

PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def truth(T=T_SYM, rotation=None):
    w = np.linalg.inv(T)  # y = F·T h + o  →  |W (y − o)| = F
    if rotation is not None:
        w = rotation @ w
    return Calibration(O_GEN.copy(), w, field_strength=F_MG)


def perturbed(cal, theta_delta):
    """Calibration with θ = (o, P) moved by theta_delta; the rotation R of W = R P kept."""
    p = spd_part(cal.soft_iron_matrix)
    r = cal.soft_iron_matrix @ np.linalg.inv(p)
    p = p.copy()
    for i, (a, b) in enumerate(PAIRS):
        p[a, b] += theta_delta[3 + i]
        if a != b:
            p[b, a] += theta_delta[3 + i]
    return Calibration(cal.hard_iron_offset + theta_delta[:3], r @ p, cal.field_strength)


def heading_h2(m, d):
    """Tilt-compensated heading, Euler form (H2), NED/FRD; radians."""
    phi = np.arctan2(d[:, 1], d[:, 2])
    theta = np.arcsin(-d[:, 0])
    mhx = (
        m[:, 0] * np.cos(theta)
        + m[:, 1] * np.sin(theta) * np.sin(phi)
        + m[:, 2] * np.sin(theta) * np.cos(phi)
    )
    mhy = m[:, 1] * np.cos(phi) - m[:, 2] * np.sin(phi)
    return np.arctan2(-mhy, mhx)


def test_param_names_order():
    assert PARAM_NAMES[:3] == ("o_x", "o_y", "o_z")
    assert len(PARAM_NAMES) == 9


def test_fisher_matches_finite_difference_residuals():
    cal = truth()
    mag = ellipsoid_data(400, T=T_SYM, noise=0.0, seed=4)
    sigma = 2.0
    info = fisher_information(cal, mag, sigma)

    def f(theta_delta):
        c = perturbed(cal, theta_delta)
        return np.linalg.norm(c.apply(mag), axis=1) - c.field_strength

    eps = 1e-6
    jac = np.empty((len(mag), 9))
    for i in range(9):
        e = np.zeros(9)
        e[i] = eps * (1.0 if i < 3 else 1e-3)
        jac[:, i] = (f(e) - f(-e)) / (2 * e[i])
    # |∇_y f|: numerical gradient with respect to the sample
    grad_y = np.empty((len(mag), 3))
    for a in range(3):
        e = np.zeros(3)
        e[a] = 1e-5
        grad_y[:, a] = (
            np.linalg.norm(cal.apply(mag + e), axis=1) - np.linalg.norm(cal.apply(mag - e), axis=1)
        ) / 2e-5
    w = 1.0 / (sigma**2 * np.sum(grad_y**2, axis=1))
    expected = (jac * w[:, None]).T @ jac
    np.testing.assert_allclose(info, expected, rtol=1e-5, atol=1e-8 * np.abs(expected).max())


def test_fisher_frame_independent():
    rot = Rotation.from_rotvec([0.02, -0.03, 0.05]).as_matrix()
    mag = ellipsoid_data(300, T=T_SYM, noise=1.0, seed=2)
    a = fisher_information(truth(), mag, 1.0)
    b = fisher_information(truth(rotation=rot), mag, 1.0)
    c = fisher_information(truth().as_frame("sensor"), mag, 1.0)
    np.testing.assert_allclose(b, a, rtol=1e-9)
    np.testing.assert_allclose(c, a, rtol=1e-9)


def test_covariance_scales_with_noise_and_samples():
    cal = truth()
    mag = ellipsoid_data(2000, T=T_SYM, seed=1)
    c1 = parameter_covariance(cal, mag, 1.0)
    c2 = parameter_covariance(cal, mag, 2.0)
    np.testing.assert_allclose(c2, 4.0 * c1, rtol=1e-12)
    # same directions twice: information doubles
    c3 = parameter_covariance(cal, np.vstack([mag, mag]), 1.0)
    np.testing.assert_allclose(c3, 0.5 * c1, rtol=1e-9, atol=1e-12 * np.abs(c1).max())
    off, mat = parameter_std(cal, mag, 1.0)
    np.testing.assert_allclose(off, np.sqrt(np.diag(c1)[:3]))
    np.testing.assert_allclose(mat, mat.T)
    assert mat[0, 1] == pytest.approx(math.sqrt(c1[4, 4]))


def test_sphere_offset_variance_closed_form():
    # unit sphere, W = I, uniform directions: F_oo = Σ ĥĥᵀ/σ²; offset and radius part
    # decouple for a symmetric design, so var(o_x) ≈ 3σ²/N.
    rng = np.random.default_rng(7)
    h = unit_vectors(20000, rng)
    cal = Calibration(np.zeros(3), np.eye(3))
    off, _ = parameter_std(cal, h, 0.01)
    np.testing.assert_allclose(off, math.sqrt(3 * 0.01**2 / 20000), rtol=0.03)


def test_heading_gradient_matches_finite_differences():
    rot = Rotation.from_rotvec([0.05, -0.04, 0.3]).as_matrix()
    cal = truth(rotation=rot)
    inc = math.radians(60.0)
    rots = attitude_set("random", 20, seed=3)
    g = heading_gradient(cal, rots, inc)
    m_n = F_MG * np.array([math.cos(inc), 0.0, math.sin(inc)])
    m_body = rots.inv().apply(m_n)
    d = rots.inv().apply([0.0, 0.0, 1.0])
    y = cal.hard_iron_offset + m_body @ np.linalg.inv(cal.soft_iron_matrix).T
    fd = np.empty_like(g)
    for i in range(9):
        e = np.zeros(9)
        e[i] = 1e-4 if i < 3 else 1e-8
        plus = heading_h2(perturbed(cal, e).apply(y), d)
        minus = heading_h2(perturbed(cal, -e).apply(y), d)
        fd[:, i] = np.angle(np.exp(1j * (plus - minus))) / (2 * e[i])
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())


def test_noise_floor_is_sigma_over_h():
    # W = I: the per-sample term is exactly (σ/H)² on level attitudes (eq. F1).
    rng = np.random.default_rng(0)
    h = unit_vectors(3000, rng)
    cal = Calibration(np.zeros(3), np.eye(3))
    inc = math.radians(53.7)
    sigma = 0.004
    base = predicted_heading_error(cal, h, sigma, inc)
    total = predicted_heading_error(cal, h, sigma, inc, include_noise_floor=True)
    floor = math.sqrt(total**2 - base**2)
    assert floor == pytest.approx(math.degrees(sigma / math.cos(inc)), rel=1e-9)
    total4 = predicted_heading_error(cal, h, sigma, inc, include_noise_floor=True, n_average=4)
    assert math.sqrt(total4**2 - base**2) == pytest.approx(floor / 2, rel=1e-9)


def test_rule_of_thumb_uniform_coverage():
    # §6.2: ≈ 2.5·σ/(H√N) rad for uniform full coverage (a rule of thumb, so ±15 %)
    rng = np.random.default_rng(1)
    n, sigma, inc = 2300, 2.0, math.radians(53.7)
    h = unit_vectors(n, rng) * F_MG
    cal = Calibration(np.zeros(3), np.eye(3), field_strength=F_MG)
    err = predicted_heading_error(cal, h, sigma, inc, attitudes="random")
    rule = math.degrees(2.5 * sigma / (F_MG * math.cos(inc) * math.sqrt(n)))
    assert err == pytest.approx(rule, rel=0.15)


def test_default_inclination_used():
    cal = truth()
    mag = ellipsoid_data(500, T=T_SYM, seed=1)
    a = predicted_heading_error(cal, mag, 2.0)
    b = predicted_heading_error(cal, mag, 2.0, DEFAULT_INCLINATION)
    c = predicted_heading_error(cal, mag, 2.0, math.radians(70.0))
    assert a == b
    assert c > a  # smaller horizontal field → larger heading error
    assert DEFAULT_INCLINATION == pytest.approx(math.radians(53.70))


def test_covariance_argument_equivalent():
    cal = truth()
    mag = ellipsoid_data(500, T=T_SYM, seed=1)
    cov = parameter_covariance(cal, mag, 2.0)
    a = predicted_heading_error(cal, mag, 2.0, attitudes="random", n_attitudes=50)
    b = predicted_heading_error(cal, covariance=cov, attitudes="random", n_attitudes=50)
    assert a == pytest.approx(b, rel=1e-12)


def test_estimate_noise():
    mag = ellipsoid_data(3000, T=T_SYM, noise=2.0, seed=8)
    assert estimate_noise(truth(), mag) == pytest.approx(2.0, rel=0.05)
    # the estimate is used when noise is omitted
    a = predicted_heading_error(truth(), mag)
    b = predicted_heading_error(truth(), mag, estimate_noise(truth(), mag))
    assert a == b


def test_planar_data_give_infinite_error():
    rng = np.random.default_rng(2)
    ang = rng.uniform(0, 2 * np.pi, 500)
    ring = np.c_[np.cos(ang), np.sin(ang), np.zeros_like(ang)]
    cal = Calibration(np.zeros(3), np.eye(3))
    assert np.all(np.isinf(parameter_covariance(cal, ring, 0.01)))
    assert predicted_heading_error(cal, ring, 0.01) == math.inf


def test_attitude_matrices_are_scipys_random_and_level_rotations():
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(
        attitude_matrices("random", 300, seed=4),
        Rotation.random(300, rng=np.random.default_rng(4)).as_matrix(),
        atol=2e-15,
    )
    yaw = np.radians(np.arange(12) * 30.0)
    np.testing.assert_allclose(
        attitude_matrices("level", 12),
        Rotation.from_euler("z", yaw[:, None]).as_matrix(),
        atol=1e-15,
    )
    rots = attitude_set("random", 50, seed=2)
    cal = Calibration(np.array([1.0, -2.0, 0.5]), np.diag([1.1, 0.9, 1.0]), field_strength=50.0)
    np.testing.assert_allclose(
        heading_gradient(cal, rots, 0.9),
        heading_gradient(cal, attitude_matrices("random", 50, seed=2), 0.9),
        atol=1e-12,
    )


def test_attitude_sets():
    level = attitude_set("level", 8)
    d = level.inv().apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(d, np.tile([0.0, 0.0, 1.0], (8, 1)), atol=1e-15)
    yaw = level.as_euler("zyx", degrees=True)[:, 0]
    np.testing.assert_allclose(np.sort(np.mod(yaw, 360)), np.arange(8) * 45.0, atol=1e-9)
    assert len(attitude_set("random")) == 500
    assert len(attitude_set("level")) == 36


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda c, m: fisher_information("cal", m, 1.0), "Calibration"),
        (lambda c, m: fisher_information(c, m, -1.0), "`noise` must be a positive"),
        (lambda c, m: fisher_information(c, m, True), "`noise` must be a positive"),
        (lambda c, m: fisher_information(c, m[:, :2], 1.0), r"shape \(N, 3\)"),
        (lambda c, m: predicted_heading_error(c, m, 1.0, attitudes="up"), "'level' or 'random'"),
        (lambda c, m: predicted_heading_error(c, m, 1.0, n_attitudes=0), "n_attitudes"),
        (lambda c, m: predicted_heading_error(c, m, 1.0, n_average=0), "n_average"),
        (lambda c, m: predicted_heading_error(c, m, 1.0, n_average=1.5), "n_average"),
        (lambda c, m: predicted_heading_error(c), "`mag` is needed"),
        (lambda c, m: predicted_heading_error(c, covariance=np.eye(3)), r"shape \(9, 9\)"),
        (
            lambda c, m: predicted_heading_error(c, covariance=np.eye(9), include_noise_floor=True),
            "noise floor needs",
        ),
        (lambda c, m: estimate_noise(c, m[:9]), "more than 9 samples"),
        (lambda c, m: fisher_information(c, np.vstack([m, c.hard_iron_offset]), 1.0), "offset"),
    ],
)
def test_errors(call, match):
    cal = truth()
    mag = ellipsoid_data(50, T=T_SYM, noise=1.0, seed=1)
    with pytest.raises(InputError, match=match):
        call(cal, mag)


def test_rejects_bad_calibrations():
    mag = ellipsoid_data(50, T=T_SYM, seed=1)
    reflect = Calibration(O_GEN, np.diag([1.0, 1.0, -1.0]) / F_MG, success=False)
    with pytest.raises(InputError, match="positive determinant"):
        fisher_information(reflect, mag, 1.0)
    nan = Calibration(O_GEN, np.full((3, 3), np.nan), success=False)
    with pytest.raises(InputError, match="non-finite"):
        fisher_information(nan, mag, 1.0)
    with pytest.raises(InputError, match="pass `noise` explicitly"):
        fisher_information(truth(), mag)
