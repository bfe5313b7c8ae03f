"""Line formats: hand-computed values, detection, skipped lines, hostile lines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import BOOT_LINES
from magfit.core.errors import InputError
from magfit.live import formats
from magfit.live.formats import (
    DETECT_LINES,
    MAX_LINE,
    LineDecoder,
    Samples,
    decode_line,
    parse_columns,
)
from magfit.live.names import LINE_FORMATS


def test_motioncal_raw_scales_by_hand():
    # 8192 counts = 9.8 m/s²; 16 counts = 1 °/s; 10 counts = 1 µT (MotionCal's imuread.h)
    row = decode_line(b"Raw:8192,-4096,0,16,-32,160,123,-456,7890\r\n", "raw")
    assert row.acc == pytest.approx((9.8, -4.9, 0.0))
    assert row.gyr == pytest.approx(tuple(math.radians(v) for v in (1.0, -2.0, 10.0)))
    assert row.mag == pytest.approx((12.3, -45.6, 789.0))
    assert row.t is None


@pytest.mark.parametrize(
    "line",
    [
        "Raw:1,2,3,4,5,6,7,8",  # torn: eight fields
        "Raw:1,2,3,4,5,6,7,8,9,10",  # two lines run together
        "Raw:1,2,3,4,5,6,7,8,40000",  # beyond int16, as MotionCal refuses
        "Raw:1,2,3,4,5,6,7,8,9.5",  # not an integer
        "Raw:1,2,3,4,5,6,7,,9",
        "Cal1:0.1,0.2,0.3,1,2,3,4,5,6,7",  # a calibration echo, not a sample
    ],
)
def test_motioncal_raw_refuses(line):
    assert decode_line(line, "raw") is None


def test_uni_is_in_si_units():
    row = decode_line("Uni: 0.10, -9.81, 0.2, 0.01, 0.02, -0.03, 25.5, -3.25, 40", "uni")
    assert row.acc == (0.10, -9.81, 0.2)
    assert row.gyr == (0.01, 0.02, -0.03)
    assert row.mag == (25.5, -3.25, 40.0)


@pytest.mark.parametrize(
    ("line", "mag", "acc"),
    [
        ("X: 1.5 \tY: -2.25 \tZ: 3 uT", (1.5, -2.25, 3.0), None),
        ("mx=10 my=-20 mz=30.5", (10.0, -20.0, 30.5), None),
        ("ax:0.1, ay:0.2, az:9.8, mx:1, my:2, mz:3", (1.0, 2.0, 3.0), (0.1, 0.2, 9.8)),
        ("mag_x = 1e2 mag_y = -2E-1 mag_z = .5", (100.0, -0.2, 0.5), None),
    ],
)
def test_key_value(line, mag, acc):
    row = decode_line(line, "kv")
    assert row.mag == mag
    assert row.acc == acc


def test_key_value_skips_an_accelerometer_line_and_boot_messages():
    assert decode_line("X: 0.1 Y: 0.2 Z: 9.8 m/s^2", "kv") is None
    for line in BOOT_LINES:
        assert decode_line(line, "kv") is None


def test_json_lines():
    row = decode_line('{"t": 1.5, "mag": [1, 2, 3], "acc": [0, 0, 9.8]}', "json")
    assert (row.t, row.mag, row.acc) == (1.5, (1.0, 2.0, 3.0), (0.0, 0.0, 9.8))
    assert decode_line('{"mx": 1, "my": 2, "mz": 3}', "json").mag == (1.0, 2.0, 3.0)
    for bad in ('{"mx": 1, "my": 2}', '{"mx": NaN, "my": 2, "mz": 3}', "[1, 2, 3]", '{"mx": '):
        assert decode_line(bad, "json") is None
    assert decode_line('{"mx": true, "my": 2, "mz": 3}', "json") is None


@pytest.mark.parametrize(
    ("line", "mag", "acc", "t"),
    [
        ("1,2,3", (1.0, 2.0, 3.0), None, None),
        ("0.5; 1; 2; 3", (1.0, 2.0, 3.0), None, 0.5),
        ("0.1 0.2 9.8 4 5 6", (4.0, 5.0, 6.0), (0.1, 0.2, 9.8), None),
        ("0.1\t0.2\t9.8\t0\t0\t0\t4\t5\t6", (4.0, 5.0, 6.0), (0.1, 0.2, 9.8), None),
    ],
)
def test_csv_default_columns(line, mag, acc, t):
    row = decode_line(line, "csv")
    assert (row.mag, row.acc, row.t) == (mag, acc, t)


def test_csv_with_columns_and_with_a_header():
    cols = parse_columns("mz,my,mx,-,t")
    assert decode_line("3,2,1,99,0.25", "csv", cols).mag == (1.0, 2.0, 3.0)
    dec = LineDecoder()
    rows = dec.decode(["time,mag_x,mag_y,mag_z,temp", *[f"{i},1,{i},3,20" for i in range(8)]])
    assert dec.format == "csv"
    assert [r.mag[1] for r in rows] == list(range(8))
    assert [r.t for r in rows] == list(range(8))


@pytest.mark.parametrize("text", ["mx,my", "mx,my,mx", "ax,ay,az", "t,mx,my,q"])
def test_columns_refused(text):
    with pytest.raises(InputError):
        parse_columns(text)


def test_detection_prefers_raw_when_a_sketch_prints_raw_and_uni():
    lines = []
    for i in range(10):
        lines += [f"Raw:0,0,8192,0,0,0,{i},20,30", f"Uni:0,0,9.8,0,0,0,{i / 10},2,3"]
    dec = LineDecoder()
    rows = dec.decode(BOOT_LINES + tuple(lines))
    assert dec.format == "raw" and dec.unit == "uT"
    assert [r.mag[0] for r in rows] == pytest.approx([i / 10 for i in range(10)])
    assert dec.n_rows == 10
    assert dec.n_skipped == len(BOOT_LINES) + 10  # the banners and the Uni: lines
    assert dec.n_lines == dec.n_rows + dec.n_skipped


def test_detection_needs_several_lines_and_keeps_them():
    dec = LineDecoder()
    assert dec.decode(["1,2,3"] * (DETECT_LINES - 1)) == []
    assert dec.format is None
    rows = dec.decode(["4,5,6"])
    assert dec.format == "csv" and len(rows) == DETECT_LINES


def test_detection_at_the_end_of_a_short_stream():
    dec = LineDecoder()
    assert dec.decode(["x=1 y=2 z=3", "hello", "x=4 y=5 z=6"]) == []
    rows = dec.finish()
    assert dec.format == "kv" and [r.mag for r in rows] == [(1, 2, 3), (4, 5, 6)]
    assert dec.n_skipped == 1


def test_a_torn_line_among_the_first_cannot_set_the_layout():
    full = "0.1,0.2,9.8,0.01,0.02,0.03,{},2,3"
    dec = LineDecoder()
    rows = dec.decode(["0.1,0.2,9.8", *[full.format(i) for i in range(6)]])  # torn first
    assert dec.format == "csv" and dec.layout == (True, True, False)
    assert [r.mag[0] for r in rows] == list(range(6)) and dec.n_skipped == 1


def test_layout_change_and_torn_lines_are_skipped_and_counted():
    dec = LineDecoder("csv")
    rows = dec.decode(["1,2,3", "1,2,3,4,5,6", "1,2", "1,2,3,", "1,2,3e", "7,8,9"])
    assert [r.mag for r in rows] == [(1, 2, 3), (1, 2, 3), (7, 8, 9)]  # "1,2,3," is whole
    assert dec.n_skipped == 3


def test_hostile_lines_are_skipped():
    dec = LineDecoder("csv")
    junk = [
        b"1,2,3" + b" " * MAX_LINE,  # too long
        b"1,2,\x003",  # NUL
        b"\xff\xfe1,2,3",  # not UTF-8
        b"nan,1,2",
        b"inf,1,2",
        b"1e999,1,2",  # overflows to inf
        "1,2,3".encode("utf-16"),
    ]
    assert dec.decode(junk) == []
    assert dec.n_skipped == len(junk)


def test_forced_format_and_bad_arguments():
    assert LineDecoder(columns="mx,my,mz").format == "csv"
    with pytest.raises(InputError):
        LineDecoder("motioncal")
    with pytest.raises(InputError):
        LineDecoder("raw", columns="mx,my,mz")
    with pytest.raises(InputError):
        decode_line("1,2,3", "yaml")


def test_samples_from_rows_and_select():
    dec = LineDecoder("raw")
    rows = dec.decode(["Raw:0,0,8192,0,0,16,10,20,30", "Raw:0,0,8192,0,0,0,-10,0,5"])
    block = Samples.from_rows(rows, read_time=12.5)
    assert block.mag.shape == (2, 3) and block.acc.shape == (2, 3) and block.t is None
    np.testing.assert_allclose(block.mag, [[1, 2, 3], [-1, 0, 0.5]])
    picked = block.select(np.array([False, True]))
    assert len(picked) == 1 and picked.read_time == 12.5
    np.testing.assert_allclose(picked.gyr, [[0, 0, 0]])


def test_every_format_name_has_a_decoder():
    assert tuple(formats._PARSERS) == LINE_FORMATS
