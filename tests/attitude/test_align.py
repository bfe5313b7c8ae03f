"""Inertial alignment (magfit.attitude.align, method ``aligned``, ``fit(align=...)``)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magfit
from helpers import F_MG, INCLINATION_DEG, O_GEN, T_GEN, inertial_data
from magfit.attitude.align import (
    Alignment,
    _integrate,
    align_calibration,
    dot_product_alignment,
    down_vectors,
    gyro_alignment,
    gyro_calibration,
    static_mask,
)
from magfit.core.calibration import spd_part
from magfit.core.errors import InputError

INC = math.radians(INCLINATION_DEG)


def _true_rotation(t_matrix: np.ndarray) -> np.ndarray:
    """Rotation R0 of the polar decomposition T⁻¹ = R0 P0 (what SPD fits leave out)."""
    w = np.linalg.inv(t_matrix)
    return w @ np.linalg.inv(spd_part(w))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(Rotation.from_matrix(a @ b.T).magnitude())


def test_dp_noise_free_exact():
    d = inertial_data(300)
    m_hat = (d["mag"] - O_GEN) @ np.linalg.inv(T_GEN).T  # true body-frame field
    r_inj = Rotation.from_rotvec([0.02, -0.03, 0.01]).as_matrix()
    al = dot_product_alignment(m_hat @ r_inj.T, down_vectors(d["acc"]))
    assert _angle_deg(al.rotation @ r_inj, np.eye(3)) < 1e-8
    assert al.kappa == pytest.approx(math.sin(INC), abs=1e-12)
    assert al.inclination_deg == pytest.approx(INCLINATION_DEG, abs=1e-9)


def test_dp_recovers_misalignment_sigma_2mg():
    # §8.8: < 0.05° with σ = 2 mG, N = 2300; the truth also includes a 2° accelerometer tilt.
    d = inertial_data(2300, noise=2.0, seed=1)
    r_acc = Rotation.from_rotvec(np.radians([1.5, -1.0, 0.8])).as_matrix()
    acc = d["acc"] @ r_acc.T  # accelerometer frame = r_acc · body frame
    cal = magfit.fit(d["mag"], "quadric", field_strength=F_MG)
    al = dot_product_alignment(cal.apply(d["mag"]), down_vectors(acc))
    truth = r_acc @ _true_rotation(T_GEN)
    assert _angle_deg(al.rotation, truth) < 0.05
    assert np.all(al.rotation_std_deg < 0.05)
    assert abs(al.inclination_deg - INCLINATION_DEG) < 0.1


def test_align_calibration_applies_and_improves_rotation():
    d = inertial_data(2300, noise=2.0, seed=2)
    cal = magfit.fit(d["mag"], "quadric", acc=d["acc"], inclination=INC, align=True)
    assert cal.frame == "aligned"
    info = cal.diagnostics["alignment"]
    assert info["applied"] and info["source"] == "acc"
    w_true = np.linalg.inv(T_GEN) / 1.0
    r_left = cal.rotation_to(magfit.Calibration(O_GEN, w_true))
    assert math.degrees(Rotation.from_matrix(r_left).magnitude()) < 0.05
    spd = magfit.fit(d["mag"], "quadric")
    r_spd = spd.rotation_to(magfit.Calibration(O_GEN, w_true))
    assert math.degrees(Rotation.from_matrix(r_spd).magnitude()) > 3.0


def _level_only(n=1500, seed=0):
    rng = np.random.default_rng(seed)
    rot = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi, n)[:, None])
    m_n = F_MG * np.array([math.cos(INC), 0.0, math.sin(INC)])
    y = rot.inv().apply(m_n) @ T_GEN.T + O_GEN + rng.normal(scale=2.0, size=(n, 3))
    return y, rot.inv().apply([0.0, 0.0, -9.81])


def test_refused_on_level_only_data():
    y, acc = _level_only()
    cal = magfit.fit(inertial_data(2300)["mag"], "quadric", field_strength=F_MG)
    out = align_calibration(cal, y, acc=acc)
    assert out.frame == cal.frame == "spd"
    np.testing.assert_array_equal(out.soft_iron_matrix, cal.soft_iron_matrix)
    assert "diversity" in out.message and "two axes" in out.message
    assert out.diagnostics["alignment"]["applied"] is False


def test_refused_on_dynamic_data():
    d = inertial_data(2300, noise=2.0, seed=3)
    rng = np.random.default_rng(5)
    t = np.arange(2300) / 100.0
    acc = d["acc"] + rng.normal(scale=3.0, size=(2300, 3))  # strong hand accelerations
    cal = magfit.fit(d["mag"], "quadric")
    out = align_calibration(cal, d["mag"], acc=acc, t=t)
    assert out.frame == "spd"
    assert "static samples" in out.message


def test_refused_on_inclination_mismatch():
    d = inertial_data(2300, noise=2.0, seed=4)
    cal = magfit.fit(d["mag"], "quadric")
    out = align_calibration(cal, d["mag"], acc=d["acc"], inclination=math.radians(60.0))
    assert out.frame == "spd" and "inclination" in out.message


def test_static_detector_on_holds():
    # 4 holds of 2 s at 100 Hz separated by 1-s rotations with 2 m/s² accelerations.
    rng = np.random.default_rng(0)
    segs, truth = [], []
    att = Rotation.identity()
    for _ in range(4):
        segs.append(np.tile(att.inv().apply([0, 0, 9.81]), (200, 1)))
        truth.append(np.ones(200, bool))
        rate = rng.normal(size=3)
        rate *= 1.5 / np.linalg.norm(rate)
        steps = Rotation.from_rotvec(np.outer(np.arange(1, 101) * 0.01, rate))
        moving = (att * steps).inv().apply([0, 0, 9.81]) + rng.normal(scale=2.0, size=(100, 3))
        segs.append(moving)
        truth.append(np.zeros(100, bool))
        att = att * steps[-1]
    acc = np.vstack(segs) + rng.normal(scale=0.03, size=(1200, 3))
    truth = np.concatenate(truth)
    gyr = np.where(truth[:, None], 0.0, 1.5) + rng.normal(scale=0.01, size=(1200, 3))
    t = np.arange(1200) / 100.0
    mask = static_mask(acc, gyr, t)
    # the whole 0.2-s window must pass: holds lose 0.1 s (10 rows) at each end
    interior = truth & np.roll(truth, 10) & np.roll(truth, -10)
    assert mask[interior].mean() > 0.99 and mask[truth].mean() > 0.9
    assert not mask[~truth].any()
    perm = rng.permutation(1200)  # row order does not matter when `t` is given
    np.testing.assert_array_equal(static_mask(acc[perm], gyr[perm], t[perm]), mask[perm])
    # without a gyro the quiet-window test does the work
    mask2 = static_mask(acc, None, t)
    interior = truth & np.roll(truth, 10) & np.roll(truth, -10)
    assert mask2[interior].mean() > 0.9 and mask2[~truth].mean() < 0.05


def _as_rotation(quat: np.ndarray) -> Rotation:
    """SciPy rotations of scalar-first quaternions."""
    return Rotation.from_quat(np.c_[quat[:, 1:], quat[:, :1]])


def _smooth_trajectory(seed=3, duration=60.0):
    rng = np.random.default_rng(seed)
    tf = np.arange(0, duration, 0.001)
    freqs = rng.uniform(0.05, 0.3, (3, 3))
    amps = rng.uniform(0.5, 1.5, (3, 3))
    ph = rng.uniform(0, 2 * np.pi, (3, 3))
    w = np.stack(
        [
            sum(amps[i, j] * np.sin(2 * np.pi * freqs[i, j] * tf + ph[i, j]) for j in range(3))
            for i in range(3)
        ],
        1,
    )
    rot = _as_rotation(_integrate(w, tf))  # 1 kHz truth, sampled at 100 Hz below
    sub = slice(0, None, 10)
    m_n = F_MG * np.array([math.cos(INC), 0.0, math.sin(INC)])
    h = rot[sub].inv().apply(m_n)
    y = h @ T_GEN.T + O_GEN + rng.normal(scale=2.0, size=h.shape)
    return y, w[sub], tf[sub]


def test_gyro_form_recovers_rotation():
    y, gyr, t = _smooth_trajectory()
    o, w, n = gyro_calibration(y, gyr, t, field_strength=F_MG)
    assert n > 5000
    assert np.max(np.abs(o - O_GEN)) < 0.5
    np.testing.assert_allclose(np.linalg.svd(w @ T_GEN, compute_uv=False), 1.0, atol=1e-3)
    cal = magfit.fit(y, "quadric", field_strength=F_MG)
    al = gyro_alignment(cal, y, gyr, t)
    assert _angle_deg(al.rotation, _true_rotation(T_GEN)) < 0.05
    out = magfit.fit(y, "aligned", gyr=gyr, field_strength=F_MG)  # no t → cannot use gyro
    assert out.frame == "spd"
    rec = magfit.Recording(mag=y, gyr=gyr, t=t)
    out = magfit.fit(rec, "aligned", field_strength=F_MG)
    assert out.frame == "aligned" and out.diagnostics["alignment"]["source"] == "gyro"


def test_aligned_without_inertial_data_falls_back():
    y = inertial_data(500)["mag"]
    cal = magfit.fit(y, "aligned")
    assert cal.success and cal.frame == "spd" and "no accelerometer or gyro" in cal.message
    np.testing.assert_allclose(cal.soft_iron_matrix, magfit.fit(y, "quadric").soft_iron_matrix)


def test_aligned_order_invariant_with_time():
    d = inertial_data(1500, noise=2.0, seed=7)
    gyr = np.random.default_rng(2).normal(scale=0.01, size=(1500, 3))  # held still
    rec = magfit.Recording(mag=d["mag"], acc=d["acc"], gyr=gyr, t=np.arange(1500) / 100.0)
    perm = np.random.default_rng(1).permutation(1500)
    a = magfit.fit(rec, "aligned")
    b = magfit.fit(rec.select(perm), "aligned")
    assert a.frame == b.frame == "aligned"
    np.testing.assert_allclose(a.soft_iron_matrix, b.soft_iron_matrix, rtol=1e-9, atol=1e-12)


def test_aligned_json_round_trip():
    d = inertial_data(800, noise=1.0)
    cal = magfit.fit(d["mag"], "aligned", acc=d["acc"])
    back = magfit.Calibration.from_json_text(cal.to_json())
    assert back.frame == "aligned"
    np.testing.assert_allclose(back.soft_iron_matrix, cal.soft_iron_matrix)


def test_errors():
    d = inertial_data(100)
    cal = magfit.fit(d["mag"], "quadric")
    with pytest.raises(InputError, match="`source`"):
        align_calibration(cal, d["mag"], acc=d["acc"], source="mocap")
    with pytest.raises(InputError, match="needs `acc`"):
        align_calibration(cal, d["mag"], source="acc")
    with pytest.raises(InputError, match="needs `gyr` and `t`"):
        align_calibration(cal, d["mag"], gyr=d["acc"], source="gyro")
    with pytest.raises(InputError, match="`down` has"):
        dot_product_alignment(d["mag"], d["acc"][:50])
    with pytest.raises(InputError, match="at least 4"):
        dot_product_alignment(d["mag"][:3], d["acc"][:3])
    t = np.arange(100) / 100.0
    with pytest.raises(InputError, match="strictly increasing"):
        gyro_calibration(d["mag"], d["acc"], t[::-1])
    with pytest.raises(InputError, match="`lag_s`"):
        gyro_calibration(d["mag"], d["acc"], t, lag_s=0.0)
    with pytest.raises(InputError, match="5 sample pairs"):
        gyro_calibration(d["mag"], d["acc"], t, lag_s=5.0)
    with pytest.raises(InputError, match="same number of rows"):
        gyro_calibration(d["mag"], d["acc"][:10], t)
    with pytest.raises(InputError, match="`acc_tol`"):
        static_mask(d["acc"], acc_tol=0.0)
    with pytest.raises(InputError, match="`gravity`"):
        static_mask(d["acc"], gravity=-1.0)
    with pytest.raises(InputError, match="`gyr` has"):
        static_mask(d["acc"], d["acc"][:5])
    with pytest.raises(InputError, match="`t` to have shape"):
        static_mask(d["acc"], t=np.arange(5.0))
    with pytest.raises(InputError, match="`align`"):
        magfit.fit(d["mag"], "quadric", align="yes")
    with pytest.raises(InputError, match="option 'base'"):
        magfit.fit(d["mag"], "aligned", base="auto")
    with pytest.raises(InputError, match="option 'source'"):
        magfit.fit(d["mag"], "aligned", source="mocap")
    with pytest.raises(InputError, match="unknown method"):
        magfit.fit(d["mag"], "aligned", base="nope")


def test_tyrex_hand_tumbling_not_worse(data_dir):
    from magfit.analysis.evaluate import evaluate

    calib = magfit.read_csv(data_dir / "tyrex/calib_mag_Nexus5_d1.csv.gz")
    test = magfit.read_csv(data_dir / "tyrex/Thibaud_Nexus5_NoDist_AR.csv.gz")
    quad = magfit.fit(calib, "quadric")
    al = magfit.fit(calib, "aligned")
    e_q = evaluate(quad, test, world="enu", forward="y")
    e_a = evaluate(al, test, world="enu", forward="y")
    # the gyro form, with its time offset estimated, measures a rotation of about 0.1°
    # and applies it; a rotation by θ moves no heading by more than θ
    turn = al.diagnostics["alignment"].get("rotation_angle_deg", 0.0)
    assert turn < 0.3
    assert e_a.azimuth_rmse_deg <= e_q.azimuth_rmse_deg + turn + 1e-9
    assert e_a.heading_rmse_deg <= e_q.heading_rmse_deg + turn + 1e-9
    # a naive DP on every (dynamic) sample is worse: the gates are what protect the user
    naive = dot_product_alignment(quad.apply(calib.mag), down_vectors(calib.acc))
    worse = quad.replace(soft_iron_matrix=naive.rotation @ quad.soft_iron_matrix)
    assert evaluate(worse, test, world="enu", forward="y").azimuth_rmse_deg > e_q.azimuth_rmse_deg


def test_integrate_matches_scipy_sequential_product():
    rng = np.random.default_rng(0)
    gyr = rng.normal(size=(700, 3))
    t = np.cumsum(rng.uniform(0.005, 0.015, 700))
    steps = Rotation.from_rotvec(0.5 * (gyr[:-1] + gyr[1:]) * np.diff(t)[:, None])
    cur, ref = Rotation.identity(), [Rotation.identity()]
    for k in range(699):
        cur = cur * steps[k]
        ref.append(cur)
    err = (Rotation.concatenate(ref).inv() * _as_rotation(_integrate(gyr, t))).magnitude()
    assert np.degrees(err).max() < 1e-9


def _gyro_form_oracle(mag, gyr, t, lag_s, field_strength):
    """The gyro form of docs/theory.md §4.6.2 written independently, on SciPy's rotations.

    Orientation by a sequential product of ``exp([ω̄ Δt]×)``, ``Φ = R_jᵀ R_k`` by SciPy,
    one row block per pair by Kronecker products, pre-conditioning by the mean and the RMS
    distance to it, the smallest right singular vector, ``det W > 0`` and the mean field
    scaled to ``field_strength``.
    """
    steps = Rotation.from_rotvec(0.5 * (gyr[:-1] + gyr[1:]) * np.diff(t)[:, None])
    cur, orient = Rotation.identity(), [Rotation.identity()]
    for k in range(len(steps)):
        cur = cur * steps[k]
        orient.append(cur)
    orient = Rotation.concatenate(orient)
    mu = mag.mean(axis=0)
    scale = math.sqrt(np.sum((mag - mu) ** 2) / len(mag))
    u = (mag - mu) / scale
    rows = []
    for k in range(len(t)):
        j = int(np.searchsorted(t, t[k] + lag_s))
        if j >= len(t):
            break
        phi = (orient[j].inv() * orient[k]).as_matrix()
        rows.append(
            np.hstack([np.kron(np.eye(3), u[j]) - phi @ np.kron(np.eye(3), u[k]), phi - np.eye(3)])
        )
    x = np.linalg.svd(np.vstack(rows))[2][-1]
    w, c = x[:9].reshape(3, 3), x[9:]
    if np.linalg.det(w) < 0:
        w, c = -w, -c
    offset = mu + scale * np.linalg.solve(w, c)
    w = w / scale
    w *= field_strength / np.mean(np.linalg.norm((mag - offset) @ w.T, axis=1))
    return offset, w, len(rows)


def test_gyro_form_equals_an_independent_implementation():
    y, gyr, t = _smooth_trajectory(seed=5, duration=12.0)
    cal = magfit.fit(y, "quadric", field_strength=F_MG)
    # the system itself, at the rates' own times (no offset estimated)
    al = gyro_alignment(cal, y, gyr, t, estimate_offset=False)
    for lag in (0.5, 0.25):  # the two lags gyro_alignment solves on one integration
        o, w, n = gyro_calibration(y, gyr, t, lag_s=lag, field_strength=F_MG)
        o_ref, w_ref, n_ref = _gyro_form_oracle(y, gyr, t, lag, F_MG)
        assert n == n_ref
        np.testing.assert_allclose(o, o_ref, rtol=1e-9)
        np.testing.assert_allclose(w, w_ref, rtol=1e-9, atol=1e-12 * np.abs(w_ref).max())
        u, _, vt = np.linalg.svd(w_ref @ np.linalg.inv(cal.soft_iron_matrix))
        rot = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
        if lag == 0.5:
            assert al.n_used == n_ref
            np.testing.assert_allclose(al.rotation, rot, atol=1e-10)
            np.testing.assert_allclose(
                al.rotation_vector_deg, np.degrees(Rotation.from_matrix(rot).as_rotvec()), atol=1e-9
            )
            first = rot
        else:
            spread = np.degrees(Rotation.from_matrix(rot @ first.T).as_rotvec())
            np.testing.assert_allclose(al.rotation_std_deg, np.abs(spread), atol=1e-9)


# ---------------------------------------------------------------------- the guard
def _dp_samples(rot_deg, inc_deg=60.0, n=400, noise=0.003, seed=0):
    from scipy.spatial.transform import Rotation as Rot

    rng = np.random.default_rng(seed)
    att = Rot.random(n, random_state=rng)
    inc = np.radians(inc_deg)
    h_world = np.array([np.cos(inc), 0.0, np.sin(inc)])
    down = att.inv().apply([0.0, 0.0, 1.0])
    m_acc = att.inv().apply(h_world)
    mis = Rot.from_rotvec(np.radians(rot_deg)).as_matrix()
    m_hat = m_acc @ mis + rng.normal(scale=noise, size=(n, 3))  # R = mis maps m̂ → acc frame
    return m_hat, down


def test_guard_accepts_a_real_rotation():
    from magfit.attitude.align import _guard

    a = dot_product_alignment(*_dp_samples([2.0, -1.0, 3.0]))
    assert _guard(a) == ""
    np.testing.assert_allclose(a.rotation_vector_deg, [2.0, -1.0, 3.0], atol=0.1)


def test_guard_refuses_a_rotation_that_explains_nothing():
    from magfit.attitude.align import _guard

    a = dot_product_alignment(*_dp_samples([0.0, 0.0, 0.0], noise=0.01))
    assert "significantly" in _guard(a) or "does not lower" in _guard(a)


def test_guard_refuses_a_rotation_that_moves_the_inclination():
    import dataclasses

    from magfit.attitude.align import _guard

    a = dot_product_alignment(*_dp_samples([2.0, -1.0, 3.0]))
    # the spurious case of a steep inclination: a 37° rotation whose inclination is far
    # from the pre-rotation estimate, and whose residual still falls
    spurious = dataclasses.replace(
        a,
        rotation_vector_deg=np.array([37.0, 0.0, 0.0]),
        inclination_deg=a.extra["inclination_identity_deg"] + 12.0,
    )
    assert "spurious" in _guard(spurious)


def test_the_time_offset_is_estimated_alone():
    from magfit.attitude.align import estimate_gyro_bias_and_offset, estimate_time_offset
    from magfit.studies.simulate import simulate_scenario

    rec = simulate_scenario("paper-cb", seed=1).recordings["calib"]
    dt = float(np.median(np.diff(rec.t)))
    # the simulator's rate is the mean over the following interval: half a sample early
    # for the trapezoidal integration, so the offset found is -dt/2
    offset, info = estimate_time_offset(rec.mag, rec.gyr, rec.t)
    assert abs(offset + 0.5 * dt) < 0.1 * dt
    assert info["residual_after"] < info["residual_before"]
    late = np.vstack([rec.gyr[3:], rec.gyr[-3:]])  # gyro clock 3 samples (0.03 s) off
    offset, _ = estimate_time_offset(rec.mag, late, rec.t)
    assert abs(offset - (-3.0 * dt - 0.5 * dt)) < 0.1 * dt
    # the joint estimate with the bias agrees (no bias here)
    _, joint, _ = estimate_gyro_bias_and_offset(rec.mag, late, rec.t)
    assert abs(joint - offset) < 0.3 * dt
    # applied by default, it brings the gyro solution onto the magnitude fit's shape
    cal = magfit.fit(rec, "quadric")
    raw = gyro_alignment(cal, rec.mag, late, rec.t, estimate_offset=False)
    fixed = gyro_alignment(cal, rec.mag, late, rec.t)
    assert fixed.extra["time_offset_s"] == offset
    assert fixed.extra["shape_mismatch"] < 0.2 * raw.extra["shape_mismatch"]
    with pytest.raises(InputError, match="max_offset_s"):
        estimate_time_offset(rec.mag, rec.gyr, rec.t, max_offset_s=0.0)
    with pytest.raises(InputError, match="strictly increasing"):
        estimate_time_offset(rec.mag, rec.gyr, rec.t[::-1])


def test_gyro_bias_and_time_offset_are_estimated_jointly():
    from magfit.attitude.align import estimate_gyro_bias_and_offset
    from magfit.studies.simulate import simulate_scenario

    rec = simulate_scenario("paper-cb", seed=1).recordings["calib"]
    bias = np.array([0.02, -0.01, 0.015])  # rad/s, ≈ 1°/s
    late = np.vstack([rec.gyr[3:], rec.gyr[-3:]]) + bias  # gyro clock 0.03 s off
    got_bias, got_offset, info = estimate_gyro_bias_and_offset(rec.mag, late, rec.t)
    np.testing.assert_allclose(got_bias, bias, atol=1e-3)
    # trapezoidal integration puts the zero-offset estimate half a sample (5 ms) early
    assert abs(got_offset - (-0.03 - 0.005)) < 0.003
    assert info["residual_after"] < 0.05 * info["residual_before"]
    cal = magfit.fit(rec, "quadric")
    plain = gyro_alignment(cal, rec.mag, late, rec.t, estimate_offset=False)
    fixed = gyro_alignment(cal, rec.mag, late, rec.t, estimate_bias=True)
    assert fixed.extra["shape_mismatch"] < 0.01 < plain.extra["shape_mismatch"]
    # the refusal names the mismatch; with the bias removed nothing is held against it
    from magfit.attitude.align import MAX_SHAPE_MISMATCH, gyro_shape_refusal

    assert "differs from the fit by" in gyro_shape_refusal(plain, MAX_SHAPE_MISMATCH, 0.3)
    assert gyro_shape_refusal(fixed, MAX_SHAPE_MISMATCH, 0.3) == ""


def test_gyro_bias_shows_in_the_jackknife_noise_does_not():
    """Bias-free gyro on noisy samples: the ellipsoids differ by noise only, the Hotelling
    test keeps quiet and the rotation's block jackknife std stays small, so nothing is held
    against the rotation. A gyro bias of about 6°/s makes the blocks disagree: the
    jackknife std exceeds the 0.3° gate on every seed, and a mismatch above 1 % is refused
    (the Hotelling test is weak here: the bias does not make it significant)."""
    from magfit.attitude.align import MAX_SHAPE_MISMATCH, gyro_shape_refusal, shape_test
    from magfit.studies.simulate import simulate_scenario

    for seed in range(4):
        rec = simulate_scenario("paper-cb", seed=seed).recordings["calib"]
        cal = magfit.fit(rec, "quadric")
        clean = gyro_alignment(cal, rec.mag, rec.gyr, rec.t, test_above=0.0)
        assert clean.extra["shape_test"]["significant"] == 0.0
        assert max(clean.extra["rotation_jackknife_std_deg"]) < 0.3
        assert gyro_shape_refusal(clean, MAX_SHAPE_MISMATCH, 0.3) == ""
        bias = np.array([0.1, -0.05, 0.075])  # rad/s
        biased = gyro_alignment(cal, rec.mag, rec.gyr + bias, rec.t, test_above=0.0)
        # by default the test is made only where the refusal needs it (above 1 %)
        plain = gyro_alignment(cal, rec.mag, rec.gyr, rec.t)
        assert ("shape_test" in plain.extra) == (plain.extra["shape_mismatch"] > 0.01)
        assert max(biased.extra["rotation_jackknife_std_deg"]) > 0.3
        if biased.extra["shape_mismatch"] > MAX_SHAPE_MISMATCH:
            assert "jackknife std" in gyro_shape_refusal(biased, MAX_SHAPE_MISMATCH, 0.3)
    # shape_test by hand: a full solution equal to the reference gives F = 0
    w = cal.soft_iron_matrix
    same = shape_test(w, [w * (1 + 1e-3 * k) for k in range(-10, 10)], w)
    assert same["f"] == 0.0 and same["significant"] == 0.0
    # and one far outside its replicates' spread is significant
    far = shape_test(1.1 * w, [w * (1 + 1e-4 * k) for k in range(-10, 10)], w)
    assert far["significant"] == 1.0 and far["f"] > far["limit"]


def test_a_noisy_shape_mismatch_is_forgiven_only_with_a_determined_rotation():
    import dataclasses

    from magfit.attitude.align import gyro_shape_refusal

    base = Alignment(
        rotation=np.eye(3),
        rotation_vector_deg=np.zeros(3),
        rotation_std_deg=np.full(3, 0.05),
        diversity=math.nan,
        n_used=500,
        source="gyro",
        extra={"shape_mismatch": 0.02},
    )
    assert "2.0 %" in gyro_shape_refusal(base, 0.01, 0.3)  # no test: the 1 % rule
    noisy = dataclasses.replace(
        base,
        extra={
            "shape_mismatch": 0.02,
            "shape_test": {"f": 1.0, "limit": 7.4, "blocks": 20.0, "significant": 0.0},
            "rotation_jackknife_std_deg": [0.1, 0.2, 0.1],
        },
    )
    assert gyro_shape_refusal(noisy, 0.01, 0.3) == ""
    assert "jackknife std 0.200 deg > 0.1" in gyro_shape_refusal(noisy, 0.01, 0.1)
    small = dataclasses.replace(base, extra={"shape_mismatch": 0.005})
    assert gyro_shape_refusal(small, 0.01, 0.3) == ""


def _steep_cap(seed, *, inc_deg=70.0, cap_deg=22.0, n=2500, true_deg=(1.5, -2.0, 1.0)):
    """A steep inclination, no inclination given, hand-held down vectors (smooth 3 % errors).

    ``cap_deg`` limits the attitudes to a cap about level. Returns the unit calibrated
    field in the magnetometer frame, the down vectors and the true rotation R (m̂ → acc).
    """
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(seed)
    att = Rotation.from_rotvec(Rotation.random(n, random_state=rng).as_rotvec() * cap_deg / 180)
    inc = math.radians(inc_deg)
    h = att.inv().apply([math.cos(inc), 0.0, math.sin(inc)])
    down = att.inv().apply([0.0, 0.0, 1.0])
    err = gaussian_filter1d(rng.normal(size=(n, 3)), 5, axis=0)
    down = down + err * (0.03 / err.std())
    true = Rotation.from_rotvec(np.radians(true_deg)).as_matrix()
    return h @ true + rng.normal(scale=0.005, size=h.shape), down, true


def _angular_rms_deg(m_hat, down, rot):
    """RMS dot-product residual at ``rot`` as an angle, e/|d × R m̂| (degrees)."""
    v = m_hat @ rot.T
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    d = down / np.linalg.norm(down, axis=1, keepdims=True)
    e = np.einsum("ij,ij->i", d, v)
    e -= e.mean()
    return math.degrees(float(np.sqrt(np.mean(e * e / np.sum(np.cross(d, v) ** 2, axis=1)))))


def test_guard_rejects_the_spurious_rotation_of_a_steep_inclination():
    # the case: with a steep inclination and none given, the dot-product solution
    # is a large spurious rotation that turns the field towards the down vector; its
    # residual is higher than at the true rotation, and its uncertainty passes the gate
    m_hat, down, true = _steep_cap(1)
    a = dot_product_alignment(m_hat, down)
    assert _angle_deg(a.rotation, true) > 15.0
    assert max(a.rotation_std_deg) <= 0.3  # the std gate alone would accept it
    assert a.inclination_deg > 80.0  # the truth is 70°
    assert _angular_rms_deg(m_hat, down, a.rotation) > 1.5 * _angular_rms_deg(m_hat, down, true)
    acc = -9.81 * down / np.linalg.norm(down, axis=1, keepdims=True)
    out = align_calibration(magfit.Calibration(np.zeros(3), np.eye(3)), m_hat, acc=acc)
    assert out.frame != "aligned"
    assert "does not lower the dot-product residual" in out.diagnostics["alignment"]["reason"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_guard_keeps_a_helpful_rotation_at_a_steep_inclination(seed):
    # the same inclination and down-vector errors on diverse attitudes: the true 2.7°
    # rotation is found and applied
    m_hat, down, true = _steep_cap(seed, cap_deg=180.0, n=1500, true_deg=(2.0, -1.5, 1.0))
    acc = -9.81 * down / np.linalg.norm(down, axis=1, keepdims=True)
    out = align_calibration(magfit.Calibration(np.zeros(3), np.eye(3)), m_hat, acc=acc)
    assert out.frame == "aligned", out.diagnostics["alignment"]["reason"]
    assert _angle_deg(out.soft_iron_matrix, true) < 0.5


def test_jackknife_covariance_of_the_mean_is_the_classical_one():
    from magfit.attitude.align import jackknife_covariance

    np.testing.assert_array_equal(jackknife_covariance([[1.0], [3.0]]), [[1.0]])  # by hand
    x = np.random.default_rng(4).normal(size=(30, 2))
    loo = [(x.sum(0) - row) / (len(x) - 1) for row in x]  # leave-one-out means
    # for the mean, the jackknife variance is the sample covariance over n (Quenouille)
    np.testing.assert_allclose(jackknife_covariance(loo), np.cov(x.T) / len(x), rtol=1e-12)


def test_the_gyro_form_leaves_out_the_samples_a_robust_fit_distrusted():
    # a disturbance burst of 60 samples: robust-quadric down-weights it, the plain gyro
    # system does not, so its ellipsoid disagrees with the fit and its rotation is pulled.
    # Left out of the gyro system, the two agree and the rotation is the clean data's.
    from magfit.attitude.align import distrusted_samples
    from magfit.studies.simulate import simulate_scenario

    for seed in (1, 2, 3):
        rec = simulate_scenario("paper-cb", seed=seed).recordings["calib"]
        mag = rec.mag.copy()
        mag[100:160] += [150.0, -80.0, 60.0]  # mG
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            robust = magfit.fit(mag, "robust-quadric")
            clean = gyro_alignment(magfit.fit(rec.mag, "quadric"), rec.mag, rec.gyr, rec.t)
        mask = distrusted_samples(robust, len(mag))
        assert mask[100:160].mean() > 0.8 and mask.sum() < 70
        plain = gyro_alignment(robust, mag, rec.gyr, rec.t)
        kept = gyro_alignment(robust, mag, rec.gyr, rec.t, exclude=mask)
        assert kept.extra["shape_mismatch"] < 0.5 * plain.extra["shape_mismatch"]
        assert kept.n_used < plain.n_used
        near = _angle_deg(kept.rotation, clean.rotation)
        assert near < 0.3 < _angle_deg(plain.rotation, clean.rotation), near
        # and through a fit: aligned on the robust base uses the same samples
        rec_burst = magfit.Recording(mag=mag, gyr=rec.gyr, t=rec.t)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = magfit.fit(rec_burst, "aligned", base="robust-quadric", source="gyro")
        assert out.diagnostics["alignment"]["n_used"] == kept.n_used


def test_distrusted_samples_only_for_a_robust_fit_of_the_same_samples():
    from magfit.attitude.align import distrusted_samples

    y = inertial_data(400, noise=2.0, seed=3)["mag"]
    y[50:70] += [200.0, 0.0, 0.0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        robust = magfit.fit(y, "robust-quadric")
        plain = magfit.fit(y, "quadric")
    mask = distrusted_samples(robust, len(y))
    assert mask is not None and mask[50:70].all()
    assert distrusted_samples(plain, len(y)) is None  # no robust weights
    assert distrusted_samples(robust, len(y) + 1) is None  # another set of samples
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        on_robust = magfit.fit(y, "aligned", base="robust-quadric")
    np.testing.assert_array_equal(distrusted_samples(on_robust, len(y)), mask)  # its base


@pytest.mark.parametrize("bad", [np.zeros(5, bool), np.zeros(300), [1, 0, 1]])
def test_gyro_alignment_refuses_an_exclusion_mask_of_the_wrong_kind(bad):
    y, gyr, t = _smooth_trajectory(duration=3.0)
    cal = magfit.fit(y, "quadric", field_strength=F_MG)
    with pytest.raises(InputError, match="`exclude` must be a boolean array"):
        gyro_alignment(cal, y, gyr, t, exclude=bad)


def test_the_shape_test_counts_the_fits_own_variation():
    # the gyro solution and the magnitude fit are both estimates from the same samples:
    # a difference far outside the gyro replicates' spread alone is significant, but not
    # when the fit's own block changes are as large as the difference
    from magfit.attitude.align import shape_test

    w = np.diag([1.0, 1.2, 0.9])
    gyro = 1.02 * w
    reps = [gyro * (1 + 1e-4 * k) for k in range(-10, 10)]
    alone = shape_test(gyro, reps, w)
    assert alone["significant"] == 1.0
    rng = np.random.default_rng(3)
    changes = []
    for _ in range(20):
        c = rng.normal(scale=0.03, size=(3, 3))
        changes.append(0.5 * (c + c.T))
    paired = shape_test(gyro, reps, w, changes)
    assert paired["significant"] == 0.0 and paired["f"] < alone["f"]


def test_the_shape_test_is_paired_with_the_magnitude_fit_on_real_disturbed_data(data_dir):
    # BROAD 34 (a magnet attached 3 cm away): leaving out 0.6 % of the samples moves the
    # magnitude fit's shape by 1.5 %; against the gyro replicates alone the 1.8 % mismatch
    # looked significant, with the fit's own block variation it is not
    rec = magfit.read_csv(
        data_dir / "broad/34_disturbed_attached_magnet_3cm.csv.gz", unit="uT"
    ).time_slice((45.0, 70.0))
    cal = magfit.fit(rec, "auto")
    assert cal.diagnostics["auto"]["choice"]["robust"]  # refitted without 0.6 %
    al = cal.diagnostics["alignment"]
    assert cal.frame == "aligned" and al["source"] == "gyro"
    assert al["shape_mismatch"] > 0.01  # above the 1 % rule: the test decided
    assert al["shape_test"]["paired"] == 1.0 and al["shape_test"]["significant"] == 0.0


def test_align_calibration_leaves_out_the_excluded_samples():
    from magfit.attitude.align import align_calibration
    from magfit.studies.simulate import simulate_scenario

    rec = simulate_scenario("paper-cb", seed=1).recordings["calib"]
    cal = magfit.fit(rec, "quadric")
    none = np.zeros(len(rec.mag), bool)
    a = align_calibration(cal, rec.mag, gyr=rec.gyr, t=rec.t, source="gyro")
    b = align_calibration(cal, rec.mag, gyr=rec.gyr, t=rec.t, source="gyro", exclude=none)
    np.testing.assert_array_equal(a.soft_iron_matrix, b.soft_iron_matrix)
    # a burst the fit left out: excluded, the rotation is that of the clean samples
    y = rec.mag.copy()
    y[600:660] += np.array([0.2, -0.1, 0.15]) * np.linalg.norm(y, axis=1).mean()
    burst = np.zeros(len(y), bool)
    burst[600:660] = True
    kept = align_calibration(cal, y, gyr=rec.gyr, t=rec.t, source="gyro", exclude=burst)
    used = gyro_alignment(cal, y, rec.gyr, rec.t)
    assert kept.frame == "aligned"
    turn = np.asarray(kept.diagnostics["alignment"]["rotation_vector_deg"])
    clean = np.asarray(a.diagnostics["alignment"]["rotation_vector_deg"])
    assert np.linalg.norm(turn - clean) < 0.5 * np.linalg.norm(used.rotation_vector_deg - clean)
    with pytest.raises(InputError, match="`exclude`"):
        align_calibration(cal, y, gyr=rec.gyr, t=rec.t, source="gyro", exclude=burst[:-1])


def test_the_bias_estimate_leaves_out_the_excluded_samples():
    from magfit.attitude.align import estimate_gyro_bias_and_offset
    from magfit.studies.simulate import simulate_scenario

    rec = simulate_scenario("paper-cb", seed=1).recordings["calib"]
    bias = np.array([0.02, -0.01, 0.015])
    y = rec.mag.copy()
    y[600:700] += np.array([0.2, -0.1, 0.15]) * np.linalg.norm(y, axis=1).mean()
    burst = np.zeros(len(y), bool)
    burst[600:700] = True
    through, _, _ = estimate_gyro_bias_and_offset(y, rec.gyr + bias, rec.t)
    outside, _, _ = estimate_gyro_bias_and_offset(y, rec.gyr + bias, rec.t, exclude=burst)
    assert np.linalg.norm(outside - bias) < 0.5 * np.linalg.norm(through - bias)
    np.testing.assert_allclose(outside, bias, atol=1e-3)
