"""Send-to-device writers: MotionCal's packet decoded by an independent copy of the board's
equation, and the line template's allow-list."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.live.writers import (
    MOTIONCAL_PACKET_SIZE,
    TEMPLATE_FIELDS,
    crc16,
    line_template,
    motioncal_packet,
    write_for_device,
)

T_SPD = np.array([[1.2, 0.1, -0.05], [0.1, 0.9, 0.08], [-0.05, 0.08, 1.1]])


def _cal(T=T_SPD, *, field=F_MG, unit="mG", frame="spd", data=F_MG, **kw) -> Calibration:
    # data y = data·T h + o  →  W = (field/data) T⁻¹ maps y − o onto a sphere of radius field
    w = np.linalg.inv(T) * (field / data)
    return Calibration(O_GEN, w, field_strength=field, unit=unit, frame=frame, **kw)


def _board(packet: bytes, raw_ut: np.ndarray) -> tuple[np.ndarray, float]:
    """What a board does with the packet, written from its layout: Bc = invW (x − V), µT."""
    assert packet[:2] == b"uT"
    values = struct.unpack("<16f", packet[2:66])
    assert values[:6] == (0.0,) * 6
    v = np.array(values[6:9])
    b = values[9]
    d = values[10:16]  # [0][0] [1][1] [2][2] [0][1] [0][2] [1][2]
    inv_w = np.array([[d[0], d[3], d[4]], [d[3], d[1], d[5]], [d[4], d[5], d[2]]])
    return (raw_ut - v) @ inv_w.T, b


def test_crc_is_crc16_modbus():
    assert crc16(b"123456789") == 0x4B37  # the catalogued check value of CRC-16/MODBUS
    assert crc16(b"") == 0xFFFF


def test_packet_layout_and_crc():
    packet = motioncal_packet(_cal())
    assert len(packet) == MOTIONCAL_PACKET_SIZE == 68
    assert struct.unpack("<H", packet[66:])[0] == crc16(packet[:66])
    assert crc16(packet) == 0  # CRC appended low byte first: the whole packet checks to 0


def test_physical_calibration_reproduced_by_the_board():
    cal = _cal()
    y = ellipsoid_data(200, T=T_SPD, offset=O_GEN, field=F_MG, seed=3)
    bc, b = _board(motioncal_packet(cal), 0.1 * y)  # mG → µT
    assert b == pytest.approx(0.1 * F_MG, rel=1e-6)
    np.testing.assert_allclose(bc, 0.1 * cal.apply(y), rtol=0, atol=1e-5 * b)


def test_normalised_calibration_is_rescaled_to_the_raw_radius():
    cal = _cal(field=1.0, unit="uT", data=F_MG / 10)
    y = ellipsoid_data(200, T=T_SPD, offset=O_GEN, field=F_MG / 10, seed=4)  # µT data
    bc, b = _board(motioncal_packet(cal), y)
    radius = abs(np.linalg.det(cal.soft_iron_matrix)) ** (-1 / 3)
    assert b == pytest.approx(radius, rel=1e-6)
    assert radius == pytest.approx(F_MG / 10 * np.linalg.det(T_SPD) ** (1 / 3), rel=1e-12)
    m = cal.apply(y)
    np.testing.assert_allclose(bc, radius * m, rtol=0, atol=1e-5 * b)
    np.testing.assert_allclose(np.linalg.norm(bc, axis=1), b, rtol=1e-5)


def test_full_frame_matrix_sent_as_its_symmetric_part():
    cal = _cal(T_GEN, frame="full")
    y = ellipsoid_data(300, T=T_GEN, offset=O_GEN, field=F_MG, seed=5)
    bc, b = _board(motioncal_packet(cal), 0.1 * y)
    # the same ellipsoid: every sample lands on the sphere of radius B
    np.testing.assert_allclose(np.linalg.norm(bc, axis=1), b, rtol=1e-5)


def test_refusals():
    with pytest.raises(InputError, match="rotation"):
        motioncal_packet(_cal(T_GEN, frame="aligned"))
    with pytest.raises(InputError, match="unit"):
        motioncal_packet(_cal(unit="LSB"))
    with pytest.raises(InputError, match="unit"):
        motioncal_packet(_cal(unit=None))
    failed = _cal(success=False, message="did not converge")
    with pytest.raises(InputError, match="failed fit"):
        motioncal_packet(failed)
    assert len(motioncal_packet(failed, force=True)) == 68
    poor = _cal(diagnostics={"quality": {"verdict": "insufficient"}})
    with pytest.raises(InputError, match="insufficient"):
        line_template(poor, "{ox}")
    assert line_template(poor, "{ox}", force=True) == b"450.0\n"
    huge = Calibration([1e39, 0, 0], np.eye(3), field_strength=50.0, unit="uT")
    with pytest.raises(InputError, match="float32"):
        motioncal_packet(huge)


def test_template_fills_every_field_exactly():
    cal = _cal(T_GEN, frame="full")
    line = line_template(cal, " ".join(f"{{{f}}}" for f in TEMPLATE_FIELDS))
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    got = [float(t) for t in line.decode().split()]
    w = cal.soft_iron_matrix
    assert got == [*cal.hard_iron_offset, *w.ravel(), cal.field_strength]


def test_template_specs_and_braces():
    cal = _cal()
    line = line_template(cal, "{{cal}} {ox:.2f} {oy:+10.3e} {field:g};")
    assert line == f"{{cal}} {O_GEN[0]:.2f} {O_GEN[1]:+10.3e} {F_MG:g};\n".encode()


@pytest.mark.parametrize(
    "template, match",
    [
        ("{ox.__class__}", "unknown template field"),
        ("{ox[0]}", "unknown template field"),
        ("{}", "unknown template field"),
        ("{0}", "unknown template field"),
        ("{unit}", "unknown template field"),
        ("{ox!r}", "numeric format spec"),
        ("{ox:{oy}}", "numeric format spec"),
        ("{ox:>1000}", "numeric format spec"),
        ("{ox:%}", "numeric format spec"),
        ("a\nb {ox}", "printable ASCII"),
        ("µT {ox}", "printable ASCII"),
        ("{ox", "malformed"),
        ("", "empty"),
        ("x" * 600, "longer"),
    ],
)
def test_template_refuses(template, match):
    with pytest.raises(InputError, match=match):
        line_template(_cal(), template)


def test_write_for_device_dispatch():
    cal = _cal()
    assert write_for_device(cal, "motioncal", {}) == motioncal_packet(cal)
    assert write_for_device(cal, "template", {"template": "{oz}"}) == b"250.0\n"
    with pytest.raises(InputError, match="unknown device writer"):
        write_for_device(cal, "eval", {})
    with pytest.raises(InputError, match="no calibration"):
        write_for_device(None, "motioncal", {})
    with pytest.raises(InputError, match="empty"):
        write_for_device(cal, "template", {"template": 5})


@settings(max_examples=300, deadline=None)
@given(
    st.text(max_size=80)
    | st.lists(st.sampled_from([*TEMPLATE_FIELDS, "x"])).map(
        lambda names: " ".join("{" + n + "}" for n in names)
    )
)
def test_template_output_is_one_ascii_line_or_refused(template):
    cal = _cal()
    try:
        line = line_template(cal, template)
    except InputError:
        return
    text = line.decode("ascii")
    assert text.endswith("\n") and text.count("\n") == 1
    assert all(32 <= ord(c) < 127 for c in text[:-1])
