"""ArduPilot DataFlash reading, on logs written here from the DataFlash binary format.

The writer (tests/helpers.py, `write_dataflash`) follows ArduPilot's log format: every message is
``0xA3 0x95 <type> <payload>``, little endian, packed; type 128 ``FMT`` (``BBnNZ``: type,
length with the 3 header bytes, name char[4], format char[16], columns char[64]) defines
every other message before its first use. The corrected ``MAG`` values are made by an
independent copy of AP_Compass's ``correct_field`` (offsets added, ``COMPASS_SCALE``
multiplied, the symmetric DIA/ODI matrix applied, the motor offset added last), rounded
to int16 milligauss as ArduPilot logs them.
"""

from __future__ import annotations

from contextlib import closing

import numpy as np
import pytest

import magfit
from helpers import DEV_IDS, F_MG, DataflashWriter, ellipsoid_data, write_dataflash
from magfit.core.errors import InputError, MagfitWarning
from magfit.io.dataflash import read_dataflash, read_dataflash_instances
from magfit.io.tables import read_any, read_instances


def test_pymavlink_reads_the_written_log_back(tmp_path):
    dfreader = pytest.importorskip(
        "pymavlink.DFReader", reason="pymavlink (the independent oracle) is not installed"
    )

    path = tmp_path / "log.bin"
    _raws, t_us = write_dataflash(path, n=20)
    mags = []
    with closing(dfreader.DFReader_binary(str(path), zero_time_base=True)) as reader:
        while (msg := reader.recv_match(type=["MAG"])) is not None:
            mags.append((msg.TimeUS, msg.I, msg.MagX, msg.OfsX))
    assert len(mags) == 40
    assert mags[0][0] == t_us[0] and mags[0][1] == 0 and mags[0][3] == -120


def test_reader_undoes_ardupilot_correction(tmp_path):
    path = tmp_path / "log.bin"
    raws, t_us = write_dataflash(path)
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
    _raws, _ = write_dataflash(path)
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
    raws, _ = write_dataflash(path, motor=motor, throttle=throttle, current=30 * throttle)
    rec = read_dataflash(path)
    assert np.max(np.abs(rec.mag - raws[0])) < 1.5  # MOX..MOZ are int16 too
    np.testing.assert_allclose(rec.extra["throttle"], throttle.astype(np.float32), atol=1e-6)
    np.testing.assert_allclose(rec.extra["current"], 30 * throttle, rtol=1e-6)
    np.testing.assert_allclose(rec.extra["motor1"], np.round(1000 * throttle) / 1000, atol=1e-9)


def test_low_rate_is_refused_with_the_parameter(tmp_path):
    path = tmp_path / "slow.bin"
    write_dataflash(path, n=30, rate=2.0)
    with pytest.raises(InputError, match=r"2 Hz .*LOG_BITMASK"):
        read_dataflash(path)
    assert len(read_dataflash(path, min_rate_hz=0)) == 30


def test_errors(tmp_path):
    path = tmp_path / "log.bin"
    write_dataflash(path, n=20)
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


def test_truncated_and_damaged_logs(tmp_path, capfd):
    path = tmp_path / "log.bin"
    write_dataflash(path, n=300)
    data = path.read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.warns(MagfitWarning, match="torn last message"):
        assert 100 < len(read_dataflash(cut, min_rate_hz=0)) < 300  # read as far as it goes
    bad = tmp_path / "bad.bin"
    middle = len(data) // 2
    bad.write_bytes(data[:middle] + b"\xa3\x95\x82" + b"\xff" * 40 + data[middle:])
    with pytest.warns(MagfitWarning, match=r"skipped \d+ bytes of damaged data"):
        rec = read_dataflash(bad)
    assert len(rec) >= 299
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # nothing but the warning


def test_priority_parameters_pick_the_slot(tmp_path):
    path = tmp_path / "prio.bin"
    raws, _ = write_dataflash(path, swapped=True)
    first = read_dataflash(path)
    assert int(first.extra["device_id"]) == DEV_IDS["2"]
    assert np.max(np.abs(first.mag - raws[0])) <= 0.5 + 1e-9  # slot "2": no DIA, no SCALE
    second = read_dataflash(path, instance=1)
    assert int(second.extra["device_id"]) == DEV_IDS[""]
    assert np.max(np.abs(second.mag - raws[1])) < 1.0


def test_log_to_compensated_fit(tmp_path):
    # the motors' field is in the raw samples; ArduPilot's own (wrong) MOT term is logged
    # in MOX..MOZ and undone by the reader, so the fit sees the physical interference
    n = 1200
    throttle = 0.5 + 0.45 * np.sin(np.arange(n) / 37.0)
    k = np.array([40.0, -25.0, 60.0])  # mG at full throttle
    raws = {0: ellipsoid_data(n, seed=7) + np.outer(throttle, k)}
    old_mot = np.outer(throttle, [5.0, 5.0, -5.0])
    path = tmp_path / "flight.bin"
    write_dataflash(path, n=n, raws=raws, motor=old_mot, throttle=throttle)
    rec = read_dataflash(path)
    cal = magfit.fit(rec, "quadric", field_strength=F_MG, compensate="throttle")
    (term,) = cal.interference
    assert term.unit == "mG/throttle"
    assert np.linalg.norm(term.vector - k) < 0.05 * np.linalg.norm(k)
    assert term.delay_s < 0.010  # no delay was simulated


def test_damaged_log_is_read_with_one_warning(tmp_path):
    path = tmp_path / "log.bin"
    raws, _ = write_dataflash(path, n=100)
    data = path.read_bytes()
    middle = len(data) // 2
    path.write_bytes(data[:middle] + b"\x00" * 7 + data[middle:-3])
    with pytest.warns(MagfitWarning, match=r"skipped \d+ bytes of damaged data and a torn last"):
        rec = read_dataflash(path)
    assert len(rec) >= 98  # at most the message with the damage and the one before it
    index = np.round(rec.t * 50.0).astype(int)  # write_dataflash logs at 50 Hz from t[0]
    assert np.max(np.abs(rec.mag - raws[0][index])) < 1.0
    with pytest.warns(MagfitWarning, match="torn"):
        assert len(read_dataflash(path, instance=1)) < 100  # its last message was torn off
