"""ArduPilot DataFlash reading, on logs written here from the DataFlash binary format.

The writer below follows ArduPilot's log format (AP_Logger): every message is
``0xA3 0x95 <type> <payload>``, little endian, packed; type 128 ``FMT`` (``BBnNZ``: type,
length with the 3 header bytes, name char[4], format char[16], columns char[64]) defines
every other message before its first use. The corrected ``MAG`` values are made by an
independent copy of AP_Compass's ``correct_field`` (offsets added, ``COMPASS_SCALE``
multiplied, the symmetric DIA/ODI matrix applied, the motor offset added last), rounded
to int16 milligauss as ArduPilot logs them.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

import magfit
from helpers import F_MG, ellipsoid_data
from magfit.core.errors import InputError

pytest.importorskip("pymavlink")

from magfit.io.dataflash import read_dataflash, read_dataflash_instances
from magfit.io.tables import read_any, read_instances

_STRUCT = {"Q": "Q", "B": "B", "h": "h", "I": "I", "f": "f", "N": "16s", "Z": "64s", "n": "4s"}
_FORMATS = {
    "PARM": (129, "QNf", "TimeUS,Name,Value"),
    "MAG": (130, "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
    "IMU": (131, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "BAT": (132, "QBff", "TimeUS,Inst,Volt,Curr"),
    "CTUN": (133, "Qff", "TimeUS,ThI,ThO"),
    "RCOU": (134, "QHHHH", "TimeUS,C1,C2,C3,C4"),
}
_STRUCT["H"] = "H"


def _layout(fmt: str) -> str:
    return "<" + "".join(_STRUCT[c] for c in fmt)


class DataflashWriter:
    """Messages in ArduPilot's binary DataFlash layout."""

    def __init__(self) -> None:
        self.out = bytearray()
        self._fmt(128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")
        for name, (kind, fmt, cols) in _FORMATS.items():
            self._fmt(kind, name, fmt, cols)

    def _fmt(self, kind: int, name: str, fmt: str, cols: str) -> None:
        length = 3 + struct.calcsize(_layout(fmt))
        body = struct.pack("<BB4s16s64s", kind, length, name.encode(), fmt.encode(), cols.encode())
        self.out += bytes([0xA3, 0x95, 128]) + body

    def write(self, name: str, *values) -> None:
        kind, fmt, _ = _FORMATS[name]
        packed = [v.encode() if isinstance(v, str) else v for v in values]
        self.out += bytes([0xA3, 0x95, kind]) + struct.pack(_layout(fmt), *packed)


# an independent copy of AP_Compass::correct_field, for the oracle
def ardupilot_correct(raw, ofs, dia, odi, scale, motor):
    if not any(dia):  # correct_field: zero diagonals are set to 1 first
        dia = [1.0, 1.0, 1.0]
    m = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]], [odi[1], odi[2], dia[2]]])
    out = []
    for r, mot in zip(raw, motor, strict=True):
        v = np.asarray(r, float) + ofs
        if 0.85 <= scale <= 1.4:
            v = v * scale
        out.append(m @ v + mot)
    return np.array(out)


PARAMS = {
    "": dict(ofs=[-120.0, 45.0, 80.0], dia=[1.05, 0.97, 1.01], odi=[0.02, -0.01, 0.03], scale=1.1),
    "2": dict(ofs=[30.0, -60.0, 10.0], dia=[0.0, 0.0, 0.0], odi=[0.0, 0.0, 0.0], scale=0.0),
}
DEV_IDS = {"": 97539, "2": 131874}


def _write_log(path, n=400, rate=50.0, raws=None, motor=None, throttle=None, current=None):
    raws = (
        raws if raws is not None else {0: ellipsoid_data(n, seed=1), 1: ellipsoid_data(n, seed=2)}
    )
    w = DataflashWriter()
    for suffix, values in PARAMS.items():
        for axis, a in enumerate("XYZ"):
            w.write("PARM", 1000, f"COMPASS_OFS{suffix}_{a}", values["ofs"][axis])
            w.write("PARM", 1000, f"COMPASS_DIA{suffix}_{a}", values["dia"][axis])
            w.write("PARM", 1000, f"COMPASS_ODI{suffix}_{a}", values["odi"][axis])
        w.write("PARM", 1000, f"COMPASS_SCALE{suffix}", values["scale"])
        w.write("PARM", 1000, f"COMPASS_DEV_ID{suffix}", float(DEV_IDS[suffix]))
    for ch in range(1, 5):
        w.write("PARM", 1000, f"SERVO{ch}_FUNCTION", float(32 + ch))
    t_us = 2_000_000 + (np.arange(n) * 1e6 / rate).astype(np.int64)
    motor = np.zeros((n, 3)) if motor is None else motor
    logged = {}
    for inst, raw in raws.items():
        p = PARAMS[("", "2")[inst]]
        mot = motor if inst == 0 else np.zeros((n, 3))
        f = ardupilot_correct(raw, np.array(p["ofs"]), p["dia"], p["odi"], p["scale"], mot)
        logged[inst] = np.round(f)
    for k in range(n):
        t = int(t_us[k])
        w.write("IMU", t - 100, 0, 0.1, 0.0, 0.0, 0.0, 0.0, -9.8)
        w.write("IMU", t + 100, 0, 0.1, 0.0, 0.0, 0.0, 0.0, -9.8)
        thr = 0.0 if throttle is None else float(throttle[k])
        w.write("CTUN", t, thr, thr)
        w.write("BAT", t, 0, 16.0, 0.0 if current is None else float(current[k]))
        pwm = round(1000 + 1000 * thr)
        w.write("RCOU", t, pwm, pwm, pwm, pwm)
        for inst in raws:
            p = PARAMS[("", "2")[inst]]
            mot = motor[k] if inst == 0 else np.zeros(3)
            w.write(
                "MAG",
                t,
                inst,
                *[int(v) for v in logged[inst][k]],
                *[round(v) for v in p["ofs"]],
                *[round(v) for v in mot],
                1,
                t,
            )
    path.write_bytes(bytes(w.out))
    return raws, t_us


def test_pymavlink_reads_the_written_log_back(tmp_path):
    from pymavlink import DFReader

    path = tmp_path / "log.bin"
    _raws, t_us = _write_log(path, n=20)
    reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
    mags = []
    while (msg := reader.recv_match(type=["MAG"])) is not None:
        mags.append((msg.TimeUS, msg.I, msg.MagX, msg.OfsX))
    assert len(mags) == 40
    assert mags[0][0] == t_us[0] and mags[0][1] == 0 and mags[0][3] == -120


def test_reader_undoes_ardupilot_correction(tmp_path):
    path = tmp_path / "log.bin"
    raws, t_us = _write_log(path)
    rec = read_dataflash(path)
    assert rec.unit == "mG" and len(rec) == len(raws[0]) and rec.stream == "MAG"
    # int16 rounding of the corrected value is the only loss: below 1 mG after inversion
    assert np.max(np.abs(rec.mag - raws[0])) < 1.0
    np.testing.assert_allclose(rec.t, (t_us - t_us[0]) * 1e-6, atol=1e-9)
    assert int(rec.extra["instance"]) == 0 and int(rec.extra["device_id"]) == DEV_IDS[""]
    np.testing.assert_allclose(rec.acc[:, 2], -9.8, atol=1e-5)
    # instance 1: zero DIA means identity, zero SCALE is not applied
    second = read_dataflash(path, instance=1)
    assert np.max(np.abs(second.mag - raws[1])) <= 0.5 + 1e-9
    assert int(second.extra["device_id"]) == DEV_IDS["2"]


def test_read_instances_and_fit_device_ids(tmp_path):
    path = tmp_path / "log.bin"
    _raws, _ = _write_log(path)
    recs = read_instances(path)
    assert [int(r.extra["instance"]) for r in recs] == [0, 1]
    cal = magfit.fit(recs[1], "quadric", field_strength=F_MG)
    assert cal.diagnostics["device"] == {"id": DEV_IDS["2"], "instance": 1, "source": "MAG"}
    assert read_any(path, instance=1).mag.shape == recs[1].mag.shape
    norms = np.linalg.norm(cal.apply(recs[1]), axis=1)
    assert np.sqrt(np.mean((norms - F_MG) ** 2)) < 1.0


def test_motor_offset_is_undone_and_columns_are_read(tmp_path):
    n = 400
    throttle = 0.5 + 0.4 * np.sin(np.arange(n) / 20.0)
    k = np.array([20.0, -10.0, 35.0])  # mG per unit throttle
    motor = np.outer(throttle, k)
    path = tmp_path / "mot.bin"
    raws, _ = _write_log(path, motor=motor, throttle=throttle, current=30 * throttle)
    rec = read_dataflash(path)
    assert np.max(np.abs(rec.mag - raws[0])) < 1.5  # MOX..MOZ are int16 too
    np.testing.assert_allclose(rec.extra["throttle"], throttle.astype(np.float32), atol=1e-6)
    np.testing.assert_allclose(rec.extra["current"], 30 * throttle, rtol=1e-6)
    np.testing.assert_allclose(rec.extra["motor1"], np.round(1000 * throttle) / 1000, atol=1e-9)


def test_low_rate_is_refused_with_the_parameter(tmp_path):
    path = tmp_path / "slow.bin"
    _write_log(path, n=30, rate=2.0)
    with pytest.raises(InputError, match=r"2 Hz .*LOG_BITMASK"):
        read_dataflash(path)
    assert len(read_dataflash(path, min_rate_hz=0)) == 30


def test_errors(tmp_path):
    path = tmp_path / "log.bin"
    _write_log(path, n=20)
    with pytest.raises(InputError, match="no MAG instance 5; instances: 0, 1"):
        read_dataflash(path, instance=5)
    with pytest.raises(InputError, match="non-negative integer"):
        read_dataflash(path, instance=-1)
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"hello, not a log")
    with pytest.raises(InputError, match="not a DataFlash binary log"):
        read_dataflash(bad)
    with pytest.raises(InputError, match="not found"):
        read_dataflash(tmp_path / "missing.bin")
    empty = tmp_path / "nomag.bin"
    w = DataflashWriter()
    w.write("PARM", 1000, "COMPASS_OFS_X", 1.0)
    empty.write_bytes(bytes(w.out))
    with pytest.raises(InputError, match="no MAG messages"):
        read_dataflash(empty)
    assert len(read_dataflash_instances(path, min_rate_hz=0)) == 2
