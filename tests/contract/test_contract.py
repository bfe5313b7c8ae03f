"""Contract suite: every registered method (keys and aliases) obeys the same rules.

Every method must recover the simulated truth within a stated tolerance, reject bad
shapes and NaN, be deterministic, be invariant to sample order, be equivariant to
translation and scaling of the raw data, survive a JSON round trip. The data come from
``tests/helpers.py`` (the model equation written out directly), not from magfit.studies.simulate.
"""

from __future__ import annotations

import numpy as np
import pytest

import magfit
from helpers import inertial_data
from magfit.core.errors import InputError
from magfit.core.recording import Recording
from magfit.methods.registry import resolve

NAMES = magfit.available_methods(include_aliases=True)

#: Noise-free recovery tolerance (offset / F and singular values of W·T·F − 1).
DEFAULT_TOL = 1e-6
TOLERANCE = {"ekf": 1e-4, "de": 1e-4}
#: Methods whose published form is not translation equivariant on noisy data, and why.
NOT_TRANSLATION_EQUIVARIANT = {
    "A": "the paper's raw j = 1 normalisation is not translation invariant (docs/theory.md §2.2)",
}

T_BY_KIND = {
    "ellipsoid": np.array([[1.10, 0.06, -0.04], [0.02, 0.92, 0.05], [-0.04, 0.07, 1.04]]),
    "diagonal": np.diag([1.12, 0.9, 1.03]),
    "sphere": np.eye(3) * 1.07,
    "none": np.array([[1.10, 0.06, -0.04], [0.02, 0.92, 0.05], [-0.04, 0.07, 1.04]]),
}
OFFSET = np.array([120.0, -80.0, 45.0])
FIELD = 500.0
N = 600


def _data(kind: str, noise: float = 0.0, seed: int = 3) -> Recording:
    d = inertial_data(N, T=T_BY_KIND[kind], offset=OFFSET, field=FIELD, noise=noise, seed=seed)
    mag, acc = d["mag"], d["acc"]
    if kind == "sphere":
        # hard-iron-only methods such as min/max need every axis extreme to be visited
        axes = np.vstack((np.eye(3), -np.eye(3))) * FIELD
        mag = np.vstack((mag, axes @ T_BY_KIND[kind].T + OFFSET))
        acc = np.vstack((acc, np.tile([0.0, 0.0, 9.81], (6, 1))))
    return Recording(mag=mag, acc=acc, unit="mG")


def _fit(name: str, rec: Recording) -> magfit.Calibration:
    return magfit.fit(rec, name)


@pytest.fixture(params=NAMES)
def name(request) -> str:
    return request.param


def test_recovers_truth(name):
    spec, _ = resolve(name)
    cal = _fit(name, _data(spec.recovers))
    assert isinstance(cal, magfit.Calibration)
    if spec.recovers == "none":
        assert np.all(np.isfinite(cal.hard_iron_offset))
        return
    tol = TOLERANCE.get(spec.key, DEFAULT_TOL)
    assert cal.success, cal.message
    assert np.abs(cal.hard_iron_offset - OFFSET).max() / FIELD < tol
    sv = np.linalg.svd(cal.soft_iron_matrix @ T_BY_KIND[spec.recovers] * FIELD, compute_uv=False)
    np.testing.assert_allclose(sv / cal.field_strength, 1.0, atol=tol)
    assert cal.residual_rms < 10 * tol


def test_deterministic(name):
    rec = _data(resolve(name)[0].recovers, noise=2.0)
    a, b = _fit(name, rec), _fit(name, rec)
    # equal to rounding: multithreaded BLAS may sum in another order from call to call
    np.testing.assert_allclose(a.hard_iron_offset, b.hard_iron_offset, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.soft_iron_matrix, b.soft_iron_matrix, rtol=1e-10, atol=1e-15)


def _same_ellipsoid(a, b, rtol, offset_scale=FIELD):
    np.testing.assert_allclose(a.hard_iron_offset, b.hard_iron_offset, atol=rtol * offset_scale)
    ma = a.soft_iron_matrix.T @ a.soft_iron_matrix
    mb = b.soft_iron_matrix.T @ b.soft_iron_matrix
    np.testing.assert_allclose(ma, mb, atol=rtol * np.abs(ma).max())


def test_sample_order_invariant(name):
    spec, _ = resolve(name)
    if not spec.order_invariant:
        pytest.skip(f"{spec.key} is a one-pass online estimator (order_invariant=False)")
    rec = _data(spec.recovers, noise=2.0)
    perm = np.random.default_rng(5).permutation(len(rec))
    _same_ellipsoid(_fit(name, rec), _fit(name, rec.select(perm)), 1e-6)


@pytest.mark.parametrize("shift", [np.array([300.0, -150.0, 1000.0])])
def test_translation_equivariant(name, shift):
    if name in NOT_TRANSLATION_EQUIVARIANT:
        pytest.skip(NOT_TRANSLATION_EQUIVARIANT[name])
    spec, _ = resolve(name)
    rec = _data(spec.recovers, noise=2.0)
    moved = Recording(mag=rec.mag + shift, acc=rec.acc, unit=rec.unit)
    a, b = _fit(name, rec), _fit(name, moved)
    tol = max(TOLERANCE.get(spec.key, DEFAULT_TOL), 1e-6)
    np.testing.assert_allclose(b.hard_iron_offset, a.hard_iron_offset + shift, atol=tol * FIELD)
    ma = a.soft_iron_matrix.T @ a.soft_iron_matrix
    mb = b.soft_iron_matrix.T @ b.soft_iron_matrix
    np.testing.assert_allclose(mb, ma, atol=tol * np.abs(ma).max())


@pytest.mark.parametrize("scale", [1e-3, 40.0])
def test_scale_equivariant(name, scale):
    spec, _ = resolve(name)
    rec = _data(spec.recovers, noise=2.0)
    scaled = Recording(mag=rec.mag * scale, acc=rec.acc, unit=rec.unit)
    a, b = _fit(name, rec), _fit(name, scaled)
    tol = max(TOLERANCE.get(spec.key, DEFAULT_TOL), 1e-6)
    np.testing.assert_allclose(
        b.hard_iron_offset, a.hard_iron_offset * scale, atol=tol * FIELD * scale
    )
    ma = a.soft_iron_matrix.T @ a.soft_iron_matrix
    mb = (b.soft_iron_matrix.T @ b.soft_iron_matrix) * scale**2
    np.testing.assert_allclose(mb, ma, atol=tol * np.abs(ma).max())


def test_json_round_trip(name, tmp_path):
    cal = _fit(name, _data(resolve(name)[0].recovers, noise=2.0))
    path = tmp_path / "cal.json"
    cal.to_json(path)
    back = magfit.Calibration.from_json(path)
    np.testing.assert_array_equal(back.hard_iron_offset, cal.hard_iron_offset)
    np.testing.assert_array_equal(back.soft_iron_matrix, cal.soft_iron_matrix)
    for attr in ("field_strength", "unit", "frame", "method", "n_samples", "success", "message"):
        assert getattr(back, attr) == getattr(cal, attr)
    assert back.options == cal.to_dict()["options"]
    # re-fitting with the recorded method and options reproduces the result
    again = magfit.fit(_data(resolve(name)[0].recovers, noise=2.0), back.method, **back.options)
    np.testing.assert_allclose(again.hard_iron_offset, cal.hard_iron_offset, rtol=1e-12)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.ones((50, 2)), r"shape \(N, 3\)"),
        (np.ones((50, 3, 1)), r"shape \(N, 3\)"),
        ("abc", "shape|numeric"),
    ],
)
def test_rejects_bad_shapes(name, bad, match):
    with pytest.raises(InputError, match=match):
        magfit.fit(bad, name)


def test_rejects_nan(name):
    rec = _data(resolve(name)[0].recovers)
    mag = rec.mag.copy()
    mag[7, 1] = np.nan
    with pytest.raises(InputError, match="NaN or infinite"):
        magfit.fit(mag, name)
