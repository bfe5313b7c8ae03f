"""PX4 ULog reading, on small files written here from the ULog format specification.

The writer below follows PX4's "ULog File Format" documentation (docs.px4.io, "ULog
File Format"): a 16-byte header (magic ``ULog\\x01\\x12\\x35``, version, start time in
µs), then messages ``uint16 msg_size, uint8 msg_type, payload``: ``B`` flag bits,
``F`` formats (``name:type field;...``), ``A`` add-logged-message
(``uint8 multi_id, uint16 msg_id, name``) and ``D`` data (``uint16 msg_id, fields``,
little endian, packed, trailing ``_padding`` fields not written). It is independent of
pyulog's own reader and writer.
"""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest

import magfit
from helpers import F_MG, ellipsoid_data, euler_by_hand
from magfit.core.errors import InputError, MagfitWarning

pytest.importorskip("pyulog")

from magfit.io.ulog import px4_mag_correction, read_ulog, truncated_bytes

MAG_FMT = (
    "sensor_mag:uint64_t timestamp;uint64_t timestamp_sample;uint32_t device_id;"
    "float x;float y;float z;float temperature;uint32_t error_count;bool is_external;"
    "uint8_t[7] _padding0;"
)
IMU_FMT = (
    "{name}:uint64_t timestamp;uint64_t timestamp_sample;uint32_t device_id;"
    "float x;float y;float z;float temperature;uint32_t error_count;"
)
RAW_G = ellipsoid_data(300, seed=5) * 1e-3  # mG -> gauss


def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _write_ulog(path, *, mags, accel=None, gyro=None, start_us=1_000_000) -> None:
    """``mags`` = {multi_id: (t_us, xyz)}; ``accel``/``gyro`` = (t_us, xyz) or None."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", start_us))
    out += _msg("B", bytes(8) + bytes(8) + bytes(24))  # no flags, no appended data
    out += _msg("F", MAG_FMT.encode())
    topics = [("sensor_accel", accel), ("sensor_gyro", gyro)]
    for name, series in topics:
        if series is not None:
            out += _msg("F", IMU_FMT.format(name=name).encode())
    subs = []
    for msg_id, (multi_id, series) in enumerate(sorted(mags.items())):
        subs.append((msg_id, "sensor_mag", multi_id, series))
    for name, series in topics:
        if series is not None:
            subs.append((len(subs), name, 0, series))
    for msg_id, name, multi_id, _ in subs:
        out += _msg("A", struct.pack("<BH", multi_id, msg_id) + name.encode())
    rows = []
    for msg_id, name, _, (t_us, xyz) in subs:
        for t, (x, y, z) in zip(t_us, xyz, strict=True):
            body = struct.pack("<QQIffff", t, t - 50, 0x10000 + msg_id, x, y, z, 25.0)
            body += struct.pack("<I", 0)
            if name == "sensor_mag":
                body += struct.pack("<B", 1)  # trailing _padding0 is not logged (as PX4)
            rows.append((t, _msg("D", struct.pack("<H", msg_id) + body)))
    for _, data in sorted(rows, key=lambda r: r[0]):
        out += data
    path.write_bytes(bytes(out))


def _accel_line(t_s: np.ndarray) -> np.ndarray:
    """Linear in time, so linear interpolation is exact."""
    return np.column_stack([0.1 + 0.5 * t_s, -0.2 * t_s, -9.81 + 0.01 * t_s])


@pytest.fixture
def ulog_file(tmp_path):
    n = len(RAW_G)
    t_mag = 2_000_000 + np.arange(n, dtype=np.int64) * 20_000  # 50 Hz
    t_imu = 1_990_000 + np.arange(4 * n + 8, dtype=np.int64) * 5_000  # 200 Hz, wider span
    acc = _accel_line((t_imu - 50) * 1e-6)
    gyr = np.column_stack([np.sin(t_imu * 1e-6), 0 * t_imu, 0.01 + 0 * t_imu])
    path = tmp_path / "log.ulg"
    _write_ulog(
        path,
        mags={0: (t_mag, RAW_G), 1: (t_mag[:10], RAW_G[:10] * 2)},
        accel=(t_imu, acc),
        gyro=(t_imu, gyr),
    )
    return path, t_mag


def test_read_ulog_values_units_and_time(ulog_file):
    path, t_mag = ulog_file
    rec = read_ulog(path)
    assert rec.unit == "G" and len(rec) == len(RAW_G)
    np.testing.assert_allclose(rec.mag, RAW_G.astype(np.float32), rtol=0, atol=0)
    # timestamp_sample (t - 50 µs) is used, relative to the first sample
    np.testing.assert_allclose(rec.t, (t_mag - t_mag[0]) * 1e-6, atol=1e-12)
    t_abs = (t_mag - 50) * 1e-6
    np.testing.assert_allclose(rec.acc, _accel_line(t_abs), atol=2e-6)
    assert rec.gyr.shape == (len(RAW_G), 3)
    second = read_ulog(path, instance=1, use_imu=False)
    assert len(second) == 10 and second.acc is None
    np.testing.assert_allclose(second.mag, (RAW_G[:10] * 2).astype(np.float32))


def test_ulog_fit_recovers_the_field_in_gauss(ulog_file):
    path, _ = ulog_file
    cal = magfit.fit(magfit.io.read_any(path), "quadric", field_strength=F_MG * 1e-3)
    assert cal.unit == "G"
    norms = np.linalg.norm(cal.apply(RAW_G), axis=1)
    np.testing.assert_allclose(norms, F_MG * 1e-3, rtol=1e-5)  # float32 storage


def test_samples_outside_imu_span_are_dropped(tmp_path):
    t_mag = 1_000_000 + np.arange(20, dtype=np.int64) * 20_000
    t_imu = t_mag[5:15]
    path = tmp_path / "short_imu.ulg"
    _write_ulog(path, mags={0: (t_mag, RAW_G[:20])}, accel=(t_imu, np.zeros((10, 3))))
    with pytest.warns(MagfitWarning, match="dropped 10 of 20 sensor_mag samples"):
        rec = read_ulog(path)
    assert len(rec) == 10 and rec.gyr is None


def test_errors(tmp_path, ulog_file):
    path, _ = ulog_file
    with pytest.raises(InputError, match="no sensor_mag instance 3; instances: 0, 1"):
        read_ulog(path, instance=3)
    with pytest.raises(InputError, match="`instance` must be a non-negative integer"):
        read_ulog(path, instance=-1)
    with pytest.raises(InputError, match="`imu_instance` must be a non-negative integer"):
        read_ulog(path, imu_instance=True)
    with pytest.raises(InputError, match="ULog file not found"):
        read_ulog(tmp_path / "missing.ulg")
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"not a ulog file at all")
    with pytest.raises(InputError, match="not a valid ULog file"):
        read_ulog(bad)
    no_mag = tmp_path / "no_mag.ulg"
    _write_ulog(no_mag, mags={}, accel=(np.array([1000, 2000]), np.zeros((2, 3))))
    with pytest.raises(InputError, match="no sensor_mag topic"):
        read_ulog(no_mag)
    apart = tmp_path / "apart.ulg"
    _write_ulog(
        apart,
        mags={0: (np.array([1000, 2000]), RAW_G[:2])},
        accel=(np.array([10_000, 20_000]), np.zeros((2, 3))),
    )
    with pytest.raises(InputError, match="does not overlap"):
        read_ulog(apart)


def test_cli_fit_reads_ulog(ulog_file, capsys):
    from magfit.cli.main import main

    path, _ = ulog_file
    assert main(["fit", str(path), "--json", "--time-range", "0:3"]) == 0
    doc = __import__("json").loads(capsys.readouterr().out)
    assert doc["unit"] == "G" and doc["n_samples"] == 150


def test_missing_pyulog_is_one_clear_error(monkeypatch, tmp_path):
    import sys

    from magfit.core.errors import MagfitError

    monkeypatch.setitem(sys.modules, "pyulog", None)
    with pytest.raises(MagfitError, match=r"pip install 'magfit\[ulog\]'"):
        read_ulog(tmp_path / "x.ulg")


def test_complete_log_has_no_truncation(ulog_file):
    path, _ = ulog_file
    assert truncated_bytes(path) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", MagfitWarning)
        read_ulog(path)


@pytest.mark.parametrize("cut", [1, 2, 5])
def test_truncated_log_warns(tmp_path, ulog_file, cut):
    path, _ = ulog_file
    short = tmp_path / "short.ulg"
    short.write_bytes(path.read_bytes()[:-cut])
    assert truncated_bytes(short) > 0
    with pytest.warns(MagfitWarning, match="truncated"):
        rec = read_ulog(short, use_imu=False)
    assert len(rec) >= len(RAW_G) - 1


# ---------------------------------------------------------------------- drone logs
VMAG_FMT = (
    "vehicle_magnetometer:uint64_t timestamp;uint64_t timestamp_sample;uint32_t device_id;"
    "float[3] magnetometer_ga;uint8_t calibration_count;uint8_t[3] _padding0;"
)


def _param(name: str, value) -> bytes:
    kind = "int32_t" if isinstance(value, int) else "float"
    key = f"{kind} {name}".encode()
    data = struct.pack("<i" if kind == "int32_t" else "<f", value)
    return _msg("P", struct.pack("<B", len(key)) + key + data)


def _write_drone_ulog(
    path,
    *,
    t_mag,
    raw,
    t_vmag=None,
    vmag=None,
    params=None,
    device=4242,
    external=True,
    changes=(),
):
    """sensor_mag (device id ``device``, ``is_external``) and optionally
    vehicle_magnetometer, with params; ``changes`` = [(t_us, name, value)]: a parameter
    message written after the data messages stamped up to ``t_us``."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 1_000_000))
    out += _msg("B", bytes(8) + bytes(8) + bytes(24))
    out += _msg("F", MAG_FMT.encode())
    out += _msg("F", VMAG_FMT.encode())
    for name, value in (params or {}).items():
        out += _param(name, value)
    out += _msg("A", struct.pack("<BH", 0, 0) + b"sensor_mag")
    if vmag is not None:
        out += _msg("A", struct.pack("<BH", 0, 1) + b"vehicle_magnetometer")
    rows = []
    for t, (x, y, z) in zip(t_mag, raw, strict=True):
        body = struct.pack("<QQIffff", t, t, device, x, y, z, 25.0)
        body += struct.pack("<IB", 0, int(external))
        rows.append((t, _msg("D", struct.pack("<H", 0) + body)))
    if vmag is not None:
        for t, (x, y, z) in zip(t_vmag, vmag, strict=True):
            body = struct.pack("<QQIfffB", t, t, device, x, y, z, 1)
            rows.append((t, _msg("D", struct.pack("<H", 1) + body)))
    rows += [(t, _param(name, value)) for t, name, value in changes]  # after equal stamps
    for _, data in sorted(rows, key=lambda r: r[0]):
        out += data
    path.write_bytes(bytes(out))


# an independent copy of PX4's Magnetometer::Correct without the power term:
# rotation @ (S @ (raw - offset)), S symmetric from the diagonal and XODIAG=S01,
# YODIAG=S02, ZODIAG=S12
def px4_correct(raw, offset, diag, odiag, rotation=None):
    s = np.array(
        [
            [diag[0], odiag[0], odiag[1]],
            [odiag[0], diag[1], odiag[2]],
            [odiag[1], odiag[2], diag[2]],
        ]
    )
    r = np.eye(3) if rotation is None else rotation
    return np.array([r @ (s @ (np.asarray(x, float) - offset)) for x in raw])


CAL = {
    "CAL_MAG0_ID": 4242,
    "CAL_MAG0_ROT": 0,
    "CAL_MAG0_XOFF": 0.12,
    "CAL_MAG0_YOFF": -0.05,
    "CAL_MAG0_ZOFF": 0.31,
    "CAL_MAG0_XSCALE": 1.04,
    "CAL_MAG0_YSCALE": 0.97,
    "CAL_MAG0_ZSCALE": 1.01,
    "CAL_MAG0_XODIAG": 0.02,
    "CAL_MAG0_YODIAG": -0.01,
    "CAL_MAG0_ZODIAG": 0.015,
    "SENS_BOARD_ROT": 0,
}


def test_device_id_instance_and_stream(ulog_file):
    path, _ = ulog_file
    rec = read_ulog(path)
    assert int(rec.extra["device_id"]) == 0x10000 and int(rec.extra["instance"]) == 0
    assert rec.stream == "sensor_mag"
    cal = magfit.fit(rec, "quadric")
    assert cal.diagnostics["device"] == {"id": 0x10000, "instance": 0, "source": "sensor_mag"}
    from magfit.io.tables import read_instances

    recs = read_instances(path)
    assert [int(r.extra["instance"]) for r in recs] == [0, 1]


def test_low_rate_is_refused_naming_sdlog_profile(tmp_path):
    path = tmp_path / "slow.ulg"
    t = 1_000_000 + np.arange(40, dtype=np.int64) * 500_000  # 2 Hz
    _write_drone_ulog(path, t_mag=t, raw=RAW_G[:40])
    with pytest.raises(InputError, match=r"2 Hz \(40 samples in 20 s\).*SDLOG_PROFILE bit 6"):
        read_ulog(path)
    assert len(read_ulog(path, min_rate_hz=0)) == 40


def test_vehicle_magnetometer_fallback_inverts_cal_mag(tmp_path):
    offset = np.array([CAL[f"CAL_MAG0_{a}OFF"] for a in "XYZ"])
    diag = [CAL[f"CAL_MAG0_{a}SCALE"] for a in "XYZ"]
    odiag = [CAL[f"CAL_MAG0_{a}ODIAG"] for a in "XYZ"]
    n = len(RAW_G)
    t_fast = 1_000_000 + np.arange(n, dtype=np.int64) * 20_000  # 50 Hz
    vmag = px4_correct(RAW_G, offset, diag, odiag).astype(np.float32)
    path = tmp_path / "fallback.ulg"
    t_slow = 1_000_000 + np.arange(6, dtype=np.int64) * 1_000_000
    _write_drone_ulog(path, t_mag=t_slow, raw=RAW_G[:6], t_vmag=t_fast, vmag=vmag, params=CAL)
    rec = read_ulog(path)
    assert rec.stream == "vehicle_magnetometer" and len(rec) == n
    np.testing.assert_allclose(rec.mag, RAW_G, atol=2e-6)  # float32 storage
    assert int(rec.extra["device_id"]) == 4242
    assert int(rec.extra["px4_cal_slot"]) == 0 and int(rec.extra["px4_rotation_enum"]) == 0
    orphan = tmp_path / "orphan.ulg"
    _write_drone_ulog(
        orphan, t_mag=t_slow, raw=RAW_G[:6], t_vmag=t_fast, vmag=vmag, params=CAL, device=7
    )
    with pytest.raises(InputError, match="device 7 has no CAL_MAGn_ID slot"):
        read_ulog(orphan)


H = np.sqrt(0.5)
#: The mounting matrices E (sensor -> body) of the cases below, written independently of
#: magfit: PX4's rotate_3 statements as matrices (YAW_45: x' = H(x - y), y' = H(x + y);
#: ROLL_180_YAW_90: x' = y, y' = x, z' = -z) or elementary rotations of rot_lookup's
#: roll/pitch/yaw degrees.
ROTATION_CASES = {
    # name: (parameters, sensor_mag.is_external, E, enum undone, level X/Y/Z_OFF degrees)
    "yaw_45": ({"CAL_MAG0_ROT": 1}, True, [[H, -H, 0], [H, H, 0], [0, 0, 1]], 1, (0, 0, 0)),
    "roll_180_yaw_90": (
        {"CAL_MAG0_ROT": 10},
        True,
        [[0, 1, 0], [1, 0, 0], [0, 0, -1]],
        10,
        (1.5, -2.25, 0.75),
    ),
    "pitch_45": ({"CAL_MAG0_ROT": 45}, True, euler_by_hand(0, 45, 0), 45, (0, 0, 0)),
    "roll_90_pitch_68_yaw_293": (
        {"CAL_MAG0_ROT": 38},
        True,
        euler_by_hand(90, 68, 293),
        38,
        (0, 0, 0),
    ),
    "internal_board_roll_90_yaw_45": (
        {"CAL_MAG0_ROT": -1, "SENS_BOARD_ROT": 17},
        False,
        euler_by_hand(90, 0, 45),
        17,
        (0.5, -1.0, 2.0),
    ),
    "custom_angles": (
        {"CAL_MAG0_ROT": 100, "CAL_MAG0_ROLL": 10.0, "CAL_MAG0_PITCH": -20.0, "CAL_MAG0_YAW": 33.5},
        True,
        euler_by_hand(10, -20, 33.5),
        100,
        (0, 0, 0),
    ),
    "yaw_set_means_custom": (  # PX4 switches to ROTATION_CUSTOM when an angle is set
        {"CAL_MAG0_ROT": 2, "CAL_MAG0_ROLL": 0.0, "CAL_MAG0_PITCH": 0.0, "CAL_MAG0_YAW": 30.0},
        True,
        euler_by_hand(0, 0, 30),
        100,
        (0, 0, 0),
    ),
}


def _f32(params: dict) -> dict:
    """Parameter values as the log stores them (float32)."""
    return {k: float(np.float32(v)) if isinstance(v, float) else v for k, v in params.items()}


def _slot0(p: dict) -> tuple[np.ndarray, list, list]:
    return (
        np.array([p[f"CAL_MAG0_{a}OFF"] for a in "XYZ"]),
        [p[f"CAL_MAG0_{a}SCALE"] for a in "XYZ"],
        [p[f"CAL_MAG0_{a}ODIAG"] for a in "XYZ"],
    )


def _read_params_file(text: str) -> dict:
    """QGroundControl .params lines ``1 1 NAME VALUE TYPE`` (tab-separated) as a dict."""
    rows = (line.split("\t") for line in text.splitlines() if line and line[0] != "#")
    return {name: float(value) for _, _, name, value, _ in rows}


def _rotated_log(tmp_path, params, external, rotation, changes=()):
    """A log whose vehicle_magnetometer is PX4's correction of RAW_G under ``params``."""
    offset, diag, odiag = _slot0(_f32(params))
    vmag = px4_correct(RAW_G, offset, diag, odiag, rotation).astype(np.float32)
    n = len(RAW_G)
    t_fast = 1_000_000 + np.arange(n, dtype=np.int64) * 20_000  # 50 Hz
    t_slow = 1_000_000 + np.arange(6, dtype=np.int64) * 1_000_000
    path = tmp_path / "rotated.ulg"
    _write_drone_ulog(
        path,
        t_mag=t_slow,
        raw=RAW_G[:6],
        t_vmag=t_fast,
        vmag=vmag,
        params=params,
        external=external,
        changes=changes,
    )
    return path, vmag.astype(float), t_fast


@pytest.mark.parametrize("case", sorted(ROTATION_CASES))
def test_vehicle_magnetometer_rotation_is_undone(tmp_path, case):
    extra, external, mount, enum, level = ROTATION_CASES[case]
    params = dict(CAL, **extra)
    params.update({f"SENS_BOARD_{a}_OFF": float(v) for a, v in zip("XYZ", level, strict=True)})
    p32 = _f32(params)
    rotation = euler_by_hand(*(p32[f"SENS_BOARD_{a}_OFF"] for a in "XYZ")) @ np.array(mount)
    path, logged, _ = _rotated_log(tmp_path, params, external, rotation)
    rec = read_ulog(path)
    assert rec.stream == "vehicle_magnetometer" and len(rec) == len(RAW_G)
    # the recovered sensor-frame field gives back the logged body-frame values ...
    offset, diag, odiag = _slot0(p32)
    np.testing.assert_allclose(
        px4_correct(rec.mag, offset, diag, odiag, rotation), logged, rtol=0, atol=1e-9
    )
    np.testing.assert_allclose(rec.mag, RAW_G, rtol=0, atol=3e-6)  # float32 storage
    assert int(rec.extra["px4_rotation_enum"]) == enum and int(rec.extra["px4_cal_slot"]) == 0
    assert int(rec.extra["px4_param_sets"]) == 1
    # ... and the fit's CAL_MAG0_* make PX4's equation (rotation kept) give unit fields
    cal = magfit.fit(rec, "quadric")
    exported = _read_params_file(magfit.export_calibration(cal, "px4", field_strength=1.0))
    assert "CAL_MAG0_ROT" not in exported and int(exported["CAL_MAG0_ID"]) == 4242
    body = px4_correct(RAW_G, *_slot0(exported), rotation)
    np.testing.assert_allclose(np.linalg.norm(body, axis=1), 1.0, rtol=0, atol=2e-5)


def test_unknown_or_unusable_rotation_is_refused(tmp_path):
    cases = [
        ({"CAL_MAG0_ROT": 77}, True, r"CAL_MAG0_ROT=77 is not a PX4 rotation enum value"),
        ({"CAL_MAG0_ROT": -1, "SENS_BOARD_ROT": 48}, False, "SENS_BOARD_ROT=48 is not a PX4"),
        ({"CAL_MAG0_ROT": 100}, True, r"CAL_MAG0_ROT=100 selects custom angles, but the log"),
        ({"CAL_MAG0_ROT": 3.5}, True, r"CAL_MAG0_ROT=3\.5 is not an integer"),
        ({"TC_M_ENABLE": 1}, True, r"thermal correction \(TC_M_ENABLE\)"),
    ]
    for k, (extra, external, message) in enumerate(cases):
        folder = tmp_path / str(k)
        folder.mkdir()
        path, _, _ = _rotated_log(folder, dict(CAL, **extra), external, np.eye(3))
        with pytest.raises(InputError, match=message):
            read_ulog(path)


def test_internal_follows_the_board_and_external_minus_one_is_no_rotation(tmp_path):
    # PX4: an internal magnetometer ignores CAL_MAGn_ROT; an external one with -1 has none
    stale = dict(CAL, CAL_MAG0_ROT=4, SENS_BOARD_ROT=2)
    path, _, _ = _rotated_log(tmp_path, stale, False, euler_by_hand(0, 0, 90))
    rec = read_ulog(path)
    np.testing.assert_allclose(rec.mag, RAW_G, atol=3e-6)
    assert int(rec.extra["px4_rotation_enum"]) == 2
    other = tmp_path / "ext"
    other.mkdir()
    path, _, _ = _rotated_log(other, dict(CAL, CAL_MAG0_ROT=-1, SENS_BOARD_ROT=2), True, np.eye(3))
    np.testing.assert_allclose(read_ulog(path).mag, RAW_G, atol=3e-6)


def test_parameter_change_during_the_log(tmp_path):
    # a new XOFF and CAL_MAG0_ROT after sample 149; then a 0.003 G change of XOFF after
    # sample 219, below PX4's 0.005 G threshold: PX4 keeps the offset in use, so must we
    first = dict(CAL, CAL_MAG0_ROT=1)
    second = dict(first, CAL_MAG0_XOFF=0.2, CAL_MAG0_ROT=10)
    yaw_45 = np.array(ROTATION_CASES["yaw_45"][2], float)
    roll_180_yaw_90 = np.array(ROTATION_CASES["roll_180_yaw_90"][2], float)
    logged = np.vstack(
        [
            px4_correct(RAW_G[:150], *_slot0(_f32(first)), yaw_45),
            px4_correct(RAW_G[150:], *_slot0(_f32(second)), roll_180_yaw_90),
        ]
    ).astype(np.float32)
    t_fast = 1_000_000 + np.arange(len(RAW_G), dtype=np.int64) * 20_000
    path = tmp_path / "changed.ulg"
    _write_drone_ulog(
        path,
        t_mag=1_000_000 + np.arange(6, dtype=np.int64) * 1_000_000,
        raw=RAW_G[:6],
        t_vmag=t_fast,
        vmag=logged,
        params=first,
        changes=[
            (int(t_fast[149]), "CAL_MAG0_XOFF", 0.2),
            (int(t_fast[149]), "CAL_MAG0_ROT", 10),
            (int(t_fast[219]), "CAL_MAG0_XOFF", 0.203),
        ],
    )
    with pytest.warns(MagfitWarning, match=r"change during the log \(3 sets\)"):
        rec = read_ulog(path)
    np.testing.assert_allclose(rec.mag, RAW_G, rtol=0, atol=3e-6)
    assert int(rec.extra["px4_param_sets"]) == 3 and int(rec.extra["px4_rotation_enum"]) == 1
    # had the 0.203 been applied, the last 80 samples would be 0.003 G off in x
    assert np.max(np.abs(rec.mag[220:, 0] - RAW_G[220:, 0])) < 1e-5


def test_vectors_px4_would_not_apply_are_not_undone():
    # PX4 applies a logged OFF/SCALE/ODIAG vector only when it differs from the one in
    # use (from reset: 0, 1, 0) by more than 0.005 G / 0.01 / 0.01, and is valid
    small = dict(
        CAL,
        CAL_MAG0_XOFF=0.004,
        CAL_MAG0_YOFF=0.0,
        CAL_MAG0_ZOFF=0.0,
        CAL_MAG0_XSCALE=1.005,
        CAL_MAG0_YSCALE=1.0,
        CAL_MAG0_ZSCALE=1.0,
        CAL_MAG0_XODIAG=0.004,
        CAL_MAG0_YODIAG=-0.003,
        CAL_MAG0_ZODIAG=0.002,
    )
    c = px4_mag_correction(small, 4242, "log", external=True)
    assert c.offset.tolist() == [0, 0, 0] and c.diag.tolist() == [1, 1, 1]
    assert c.odiag.tolist() == [0, 0, 0]
    bad = dict(CAL, CAL_MAG0_XOFF=float("nan"), CAL_MAG0_YSCALE=0.0)
    c = px4_mag_correction(bad, 4242, "log", external=True, previous=c)
    assert c.offset.tolist() == [0, 0, 0] and c.diag.tolist() == [1, 1, 1]  # both refused
    assert c.odiag.tolist() == pytest.approx([0.02, -0.01, 0.015])
    flat = {f"CAL_MAG0_{a}SCALE": 1.0 for a in "XYZ"} | {"CAL_MAG0_YODIAG": 0.0}
    singular = dict(CAL, **flat, CAL_MAG0_XODIAG=1.0, CAL_MAG0_ZODIAG=0.0)  # rows 0, 1 equal
    with pytest.raises(InputError, match=r"CAL_MAG0_\*SCALE/ODIAG form a singular matrix"):
        px4_mag_correction(singular, 4242, "log", external=True)


def test_real_px4_logs(data_dir):
    folder = data_dir / "px4-ulog"
    if not (folder / "sample_log_small.ulg").is_file():
        pytest.skip("px4-ulog sample logs not present")
    from pyulog import ULog

    from magfit.io.logchecks import check_log_rate
    from magfit.io.ulog import RATE_ADVICE

    # PX4 1.11: the driver calibrated sensor_mag; no raw samples can be had
    small = folder / "sample_log_small.ulg"
    with pytest.raises(InputError, match=r"PX4 1\.11, whose magnetometer drivers apply CAL_MAGn"):
        read_ulog(small)
    with pytest.raises(InputError, match=r"PX4 1\.11"):
        read_ulog(small, instance=1, min_rate_hz=0)
    # PX4 1.15 SITL: sensor_mag at 1 Hz is too slow ...
    events = folder / "sample_px4_events.ulg"
    log = ULog(str(events), message_name_filter_list=["sensor_mag", "vehicle_magnetometer"])
    raw = log.get_dataset("sensor_mag")
    with pytest.raises(InputError, match=r"at 1 Hz \(31 samples in 30 s\).*SDLOG_PROFILE bit 6"):
        check_log_rate(raw.data["timestamp"] * 1e-6, "log", "sensor_mag 0", RATE_ADVICE)
    # ... so the 15 Hz vehicle_magnetometer is inverted with the logged CAL_MAG0_*
    rec = read_ulog(events, use_imu=False)
    assert rec.stream == "vehicle_magnetometer" and len(rec) == 459
    assert int(rec.extra["device_id"]) == int(raw.data["device_id"][0])
    assert int(rec.extra["device_id"]) == log.initial_parameters["CAL_MAG0_ID"]
    assert {"current", "motor1", "instance"} <= set(rec.extra)
    # SITL's magnetometer is internal (bus type SIMULATION, CAL_MAG0_ROT -1): SENS_BOARD_ROT 0
    assert int(rec.extra["px4_rotation_enum"]) == 0 and int(rec.extra["px4_cal_slot"]) == 0
    # the inverted stream agrees with the raw 1 Hz samples at their times (SITL noise)
    vmag = log.get_dataset("vehicle_magnetometer")
    t0 = vmag.data["timestamp_sample"][0] * 1e-6
    ts = raw.data["timestamp_sample"] * 1e-6 - t0
    inside = (ts >= 0) & (ts <= rec.t[-1])
    xyz = np.column_stack([raw.data[k] for k in "xyz"])[inside]
    back = np.column_stack([np.interp(ts[inside], rec.t, rec.mag[:, j]) for j in range(3)])
    assert inside.sum() >= 25 and np.max(np.abs(back - xyz)) < 0.03  # 0.48 G field


def test_a_garbage_file_is_refused_without_leaving_its_handle_open(tmp_path):
    # pyulog, given a name, leaves its file to the garbage collector when it raises: the
    # ResourceWarning then lands in whatever code runs next (a batch row's warnings)
    import gc

    path = tmp_path / "garbage.ulg"
    path.write_bytes(b"\x00not a ulog file at all" * 40)
    gc.collect()  # what earlier tests left to the collector is not this test's business
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(InputError, match="not a valid ULog file"):
            read_ulog(path)
        gc.collect()
    leaked = [
        w for w in caught if issubclass(w.category, ResourceWarning) and path.name in str(w.message)
    ]
    assert not leaked
