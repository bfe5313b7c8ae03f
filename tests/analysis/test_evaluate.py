"""evaluate(): heading/azimuth RMSE, selection, noise floor, real recordings, CLI."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

import magfit
from helpers import F_MG, INCLINATION_DEG, O_GEN, T_GEN, inertial_data
from magfit.analysis.evaluate import Evaluation, evaluate, evaluate_files, static_mask
from magfit.cli.main import main
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError, UnitMismatchError
from magfit.core.recording import Recording

H_MG = F_MG * math.cos(math.radians(INCLINATION_DEG))


def _true_cal(unit=None) -> Calibration:
    return Calibration(O_GEN, np.linalg.inv(T_GEN) / F_MG, unit=unit, method="truth")


def _test_recording(noise=0.0, n=3000, seed=1, **kw) -> Recording:
    d = inertial_data(n, noise=noise, seed=seed, **kw)
    return Recording(
        mag=d["mag"], acc=d["acc"], quat=d["quat"], t=np.arange(n) * 0.01, source="synthetic"
    )


def test_true_calibration_is_exact_on_noise_free_data():
    ev = evaluate(_true_cal(), _test_recording(), world="ned")
    assert ev.n_samples == 3000
    assert ev.heading_rmse_deg < 1e-9 and ev.azimuth_rmse_deg < 1e-9
    assert abs(ev.heading_offset_deg) < 1e-9
    assert ev.magnitude_rms_residual < 1e-12 and ev.magnitude_mean == pytest.approx(1.0)
    # forward axis near vertical is left out of the heading metric only
    assert 0.8 * 3000 < ev.n_heading_samples < 3000


def test_noise_floor_is_sigma_over_h():
    sigma = 2.0  # isotropic in the calibrated frame: T = I
    d = inertial_data(20000, T=np.eye(3), noise=sigma, seed=5)
    cal = Calibration(O_GEN, np.eye(3) / F_MG)
    ev = evaluate(cal, Recording(mag=d["mag"], acc=d["acc"], quat=d["quat"]), world="ned")
    floor = math.degrees(sigma / H_MG)  # docs/theory.md (F1): 0.38°
    assert ev.azimuth_rmse_deg == pytest.approx(floor, rel=0.05)
    assert ev.heading_rmse_deg == pytest.approx(floor, rel=0.05)


def test_declination_shows_as_offset():
    # magnetic north 10° east of the reference north: rotate the field about the vertical
    from scipy.spatial.transform import Rotation

    d = inertial_data(500, T=np.eye(3), offset=np.zeros(3), seed=2)
    turn = Rotation.from_euler("z", 10.0, degrees=True)  # NED: positive = toward east
    mag = (d["rot"].inv() * turn).apply(F_MG * np.array([0.6, 0.0, 0.8]))
    rec = Recording(mag=mag, acc=d["acc"], quat=d["quat"])
    ev = evaluate(None, rec, world="ned")
    assert ev.heading_offset_deg == pytest.approx(-10.0, abs=1e-9)
    assert ev.azimuth_offset_deg == pytest.approx(-10.0, abs=1e-9)
    assert ev.heading_rmse_deg < 1e-9


def test_raw_distorted_data_are_far_off():
    ev = evaluate(None, _test_recording(), world="ned")
    assert ev.method == "before" and ev.heading_rmse_deg > 40.0


def test_wrong_world_frame_is_detected_by_large_error():
    ev = evaluate(_true_cal(), _test_recording(), world="enu")
    assert ev.heading_rmse_deg > 20.0
    # the field azimuth in the world is still constant: the azimuth metric only shifts
    assert ev.azimuth_rmse_deg < 1e-9


def test_ref_valid_rows_only():
    rec = _test_recording(noise=2.0, n=2000)
    valid = np.arange(2000) % 3 != 0
    rec.quat[~valid] = [0.0, 1.0, 0.0, 0.0]  # garbage reference where invalid
    rec.ref_valid = valid
    a = evaluate(_true_cal(), rec, world="ned")
    b = evaluate(_true_cal(), rec.select(valid), world="ned")
    assert a.n_samples == int(valid.sum())
    assert a.heading_rmse_deg == b.heading_rmse_deg
    assert a.azimuth_rmse_deg == b.azimuth_rmse_deg


def test_time_range_and_arrays():
    rec = _test_recording(noise=2.0, n=1000)
    ev = evaluate(_true_cal(), rec, world="ned", time_range="2:5")
    assert ev.n_samples == 300 and ev.t[0] == pytest.approx(2.0)
    assert ev.t.shape == ev.heading_error_deg.shape == ev.azimuth_error_deg.shape == (300,)
    e = ev.azimuth_error_deg
    assert math.sqrt(np.mean(e * e)) == pytest.approx(ev.azimuth_rmse_deg)


def test_forward_vector_equals_axis_name():
    rec = _test_recording(noise=2.0, n=800)
    a = evaluate(_true_cal(), rec, world="ned", forward="y")
    b = evaluate(_true_cal(), rec, world="ned", forward=[0.0, 2.0, 0.0])
    assert a.heading_rmse_deg == b.heading_rmse_deg


def test_gravity_sign():
    rec = _test_recording(noise=2.0, n=800)
    flipped = Recording(mag=rec.mag, acc=-rec.acc, quat=rec.quat)
    a = evaluate(_true_cal(), rec, world="ned")
    b = evaluate(_true_cal(), flipped, world="ned", gravity_sign=-1.0)
    c = evaluate(_true_cal(), flipped, world="ned")
    assert b.heading_rmse_deg == pytest.approx(a.heading_rmse_deg, rel=1e-12)
    assert c.heading_rmse_deg > 10 * a.heading_rmse_deg


def test_without_reference_only_magnitudes():
    rec = Recording(mag=_test_recording().mag)
    ev = evaluate(_true_cal(), rec)
    assert math.isnan(ev.heading_rmse_deg) and math.isnan(ev.azimuth_rmse_deg)
    d = ev.to_dict()
    assert d["heading_rmse_deg"] is None and d["magnitude_mean"] == pytest.approx(1.0)


def test_without_accelerometer_azimuth_only():
    r = _test_recording(n=300)
    ev = evaluate(_true_cal(), Recording(mag=r.mag, quat=r.quat), world="ned")
    assert ev.n_heading_samples == 0 and math.isnan(ev.heading_rmse_deg)
    assert ev.azimuth_rmse_deg < 1e-9


def test_to_dict_keys():
    d = evaluate(_true_cal(), _test_recording(n=200), world="ned").to_dict()
    for key in ("path", "n_samples", "heading_rmse_deg", "azimuth_rmse_deg", "heading_offset_deg"):
        assert key in d
    json.dumps(d, allow_nan=False)


def test_static_mask_on_holds_and_slews():
    n = 1000
    t = np.arange(n) * 0.01
    gyr = np.zeros((n, 3))
    gyr[300:400, 2] = 1.0  # a slew
    acc = np.tile([0.0, 0.0, 9.81], (n, 1))
    acc[700:720] *= 1.3  # a bump
    mask = static_mask(Recording(mag=np.ones((n, 3)), t=t, acc=acc, gyr=gyr))
    assert not mask[300:400].any() and not mask[700:720].any()
    # window 0.2 s: the whole window must pass, so each event widens by 10 rows a side
    assert mask[:290].all() and mask[410:680].all() and mask[740:].all()
    # acc only: the bump is found, the slew (no accelerometer change) is not
    only_acc = static_mask(Recording(mag=np.ones((n, 3)), t=t, acc=acc))
    assert not only_acc[700:720].any() and only_acc[300:400].all()


def test_static_only_selects_holds():
    rec = _test_recording(noise=2.0, n=600)
    rec.acc = np.tile([0.0, 0.0, 9.81], (600, 1))  # attitude changes seen by the gyro only
    rec.gyr = np.zeros((600, 3))
    rec.gyr[100:200] = 0.5
    ev = evaluate(_true_cal(), rec, world="ned", static_only=True)
    assert ev.static_only and ev.n_samples == 600 - 100 - 20


def test_unit_mismatch():
    rec = _test_recording(n=50)
    rec.unit = "uT"
    with pytest.raises(UnitMismatchError, match="mG"):
        evaluate(_true_cal(unit="mG"), rec, world="ned")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"world": "xyz"}, "world"),
        ({"forward": "q"}, "forward"),
        ({"gravity_sign": 0.5}, "gravity_sign"),
        ({"time_range": "5:1"}, "empty"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(InputError, match=match):
        evaluate(_true_cal(), _test_recording(n=50), **kwargs)


def test_bad_inputs():
    with pytest.raises(InputError, match="`recording` must be"):
        evaluate(None, np.zeros((5, 3)))
    with pytest.raises(InputError, match="`calibration` must be"):
        evaluate(42, _test_recording(n=20))
    rec = _test_recording(n=20)
    rec.ref_valid = np.zeros(20, dtype=bool)
    with pytest.raises(InputError, match="no rows with a valid reference"):
        evaluate(None, rec)
    with pytest.raises(InputError, match="static detection needs"):
        evaluate(None, Recording(mag=np.ones((5, 3))), static_only=True)
    with pytest.raises(InputError, match="acc_tol"):
        static_mask(_test_recording(n=20), acc_tol=-1)
    with pytest.raises(InputError, match="no test files"):
        evaluate_files(None, [])


def test_real_recording_tyrex_quadric(data_dir):
    tyrex = data_dir / "tyrex"
    cal = magfit.fit(magfit.read_csv(tyrex / "calib_mag_Nexus5_d1.csv.gz"), "quadric")
    test = magfit.read_csv(tyrex / "Thibaud_Nexus5_NoDist_AR.csv.gz")
    after = evaluate(cal, test, world="enu", forward="y")
    before = evaluate(None, test, world="enu", forward="y")
    assert isinstance(after, Evaluation)
    assert after.azimuth_rmse_deg < 4.0
    assert 90.0 < before.azimuth_rmse_deg < 110.0
    assert after.heading_rmse_deg < 6.0 < before.heading_rmse_deg


# ---------------------------------------------------------------------- CLI
@pytest.fixture
def cal_and_test(tmp_path):
    cal_path = tmp_path / "cal.json"
    _true_cal().to_json(cal_path)
    rec = _test_recording(noise=2.0, n=400)
    csv = tmp_path / "test.csv"
    magfit.write_csv(rec, csv)
    return cal_path, csv


def test_cli_json(cal_and_test, capsys):
    cal_path, csv = cal_and_test
    code = main(["evaluate", str(cal_path), str(csv), str(csv), "--world", "ned", "--json"])
    out = capsys.readouterr().out
    doc = json.loads(out)
    assert code == 0 and len(doc["files"]) == 2
    f = doc["files"][0]
    assert f["path"] == str(csv) and f["n_samples"] == 400
    direct = evaluate(Calibration.from_json(cal_path), str(csv), world="ned")
    assert f["heading_rmse_deg"] == pytest.approx(direct.heading_rmse_deg, rel=1e-12)
    assert f["azimuth_rmse_deg"] < 1.0


def test_cli_human_and_raw(cal_and_test, tmp_path, capsys):
    _, csv = cal_and_test
    # the test recording's rows are separate still poses (static); shaken by a vibration
    # of 3 m/s² per axis, none is
    rec = _test_recording(noise=2.0, n=400)
    shaken = tmp_path / "shaken.csv"
    acc = rec.acc + np.random.default_rng(0).normal(scale=3.0, size=rec.acc.shape)
    magfit.write_csv(dataclasses.replace(rec, acc=acc), shaken)
    assert main(["evaluate", "none", str(shaken), "--world", "ned", "--static-only"]) == 2
    assert "no static rows" in capsys.readouterr().err
    assert main(["evaluate", "none", str(csv), "--world", "ned", "--static-only"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "none", str(csv), "--world", "ned"]) == 0
    out = capsys.readouterr().out
    assert "heading" in out and "test.csv" in out


def test_cli_bad_input(cal_and_test, tmp_path, capsys):
    cal_path, _ = cal_and_test
    assert main(["evaluate", str(cal_path), str(tmp_path / "missing.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "file not found" in err
    assert main(["evaluate", str(tmp_path / "nope.json"), str(tmp_path / "x.csv")]) == 2
    assert "calibration file not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", str(cal_path), "x.csv", "--world", "nwu"])
    assert exc.value.code == 2 and capsys.readouterr().err.count("\n") == 1
