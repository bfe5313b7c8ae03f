"""ArduPilot and PX4 exports with mounting orientation, motor/power compensation and device
ids, re-applied through independent copies of the firmware's equations.

ArduPilot (AP_Compass_Backend): ``accumulate_sample`` → ``rotate_field`` (COMPASS_ORIENT,
or a custom Euler rotation for 101/102) → ``correct_field``: ``+= OFS``; ``*= SCALE``
(if in range); ``= M ·``; ``+= MOT × (throttle | current)`` by COMPASS_MOTCT.
PX4 (Magnetometer::Correct): ``ROT · (S · ((raw + p · COMP) − OFF))`` with ``p`` the
throttle (CAL_MAG_COMP_TYP 1) or the battery current in kA (2, 3), ROT the enum or, for
100, the Euler angles CAL_MAGn_ROLL/PITCH/YAW.

The enum rotations used are written below as axis permutations (vector3.cpp / rotate_3),
the custom ones with elementary matrices: nothing comes from magfit.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers import F_MG, ellipsoid_data, euler_by_hand
from magfit.attitude.orientation import detect_orientation, oriented_calibration
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.interference import Interference
from magfit.core.recording import Recording
from magfit.methods.fitting import fit
from magfit.outputs.export import export_calibration
from magfit.studies.flight import simulate_flight
from magfit.studies.simulate import SensorModel, hand_trajectory, random_holds_trajectory, record

RAW = ellipsoid_data(200, noise=0.0, seed=5)  # mG
PERMUTATIONS = {  # ArduPilot and PX4 use the same values for these
    0: lambda x, y, z: (x, y, z),
    2: lambda x, y, z: (-y, x, z),  # YAW_90
    8: lambda x, y, z: (x, -y, -z),  # ROLL_180
    25: lambda x, y, z: (-z, y, x),  # PITCH_270
}


def _perm_matrix(value: int) -> np.ndarray:
    return np.array([PERMUTATIONS[value](*e) for e in np.eye(3)]).T


def _spd_base(unit: str = "mG") -> Calibration:
    """A symmetric calibration (W = P): a physical field strength, unit ``unit``."""
    p = np.array([[1.05, 0.03, -0.02], [0.03, 0.97, 0.01], [-0.02, 0.01, 1.01]])
    scale = {"mG": 1.0, "uT": 10.0, "G": 1000.0}[unit]
    return Calibration(
        np.array([40.0, -25.0, 60.0]) / scale, p, F_MG / scale, unit=unit, frame="spd"
    )


def _mounted(rot: np.ndarray, **kw) -> Calibration:
    base = _spd_base(kw.pop("unit", "mG"))
    return base.replace(soft_iron_matrix=rot @ base.soft_iron_matrix, frame="aligned", **kw)


def _ardupilot_params(text: str) -> dict[str, float]:
    out = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.split(",")
            assert name not in out
            out[name] = float(value)
    return out


def _apply_ardupilot(text: str, raw_mg: np.ndarray, i: int = 0, x=None) -> np.ndarray:
    p = _ardupilot_params(text)
    n = "" if i == 0 else str(i + 1)
    orient = int(p.get(f"COMPASS_ORIENT{n}", 0))
    if orient in (101, 102):
        assert p["CUST_ROT_ENABLE"] == 1
        k = orient - 100
        rot = euler_by_hand(p[f"CUST_ROT{k}_ROLL"], p[f"CUST_ROT{k}_PITCH"], p[f"CUST_ROT{k}_YAW"])
    else:
        rot = _perm_matrix(orient)
    mag = raw_mg @ rot.T  # rotate_field (external compass)
    mag = mag + np.array([p[f"COMPASS_OFS{n}_{a}"] for a in "XYZ"])
    scale = p[f"COMPASS_SCALE{n}"]
    if 1 / 1.5 <= scale <= 1.5:
        mag = mag * scale
    d = [p[f"COMPASS_DIA{n}_{a}"] for a in "XYZ"]
    o = [p[f"COMPASS_ODI{n}_{a}"] for a in "XYZ"]
    mat = np.array([[d[0], o[0], o[1]], [o[0], d[1], o[2]], [o[1], o[2], d[2]]])
    mag = mag @ mat.T
    if p.get("COMPASS_MOTCT", 0) in (1, 2):  # throttle (0-1) or current (A)
        mot = np.array([p[f"COMPASS_MOT{n}_{a}"] for a in "XYZ"])
        mag = mag + np.outer(x, mot)
    return mag


def _px4_params(text: str) -> dict[str, tuple[float, str]]:
    out = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            _, _, name, value, kind = line.split("\t")
            out[name] = (float(value), kind)
    return out


def _apply_px4(text: str, raw_g: np.ndarray, i: int = 0, current_a=None, thr=None):
    q = _px4_params(text)
    p = {k: v for k, (v, _) in q.items()}
    c = f"CAL_MAG{i}_"
    rot_value = int(p.get(c + "ROT", 0))
    if rot_value == 100:
        rot = euler_by_hand(p[c + "ROLL"], p[c + "PITCH"], p[c + "YAW"])
    else:
        rot = _perm_matrix(rot_value)
    off = np.array([p[c + a + "OFF"] for a in "XYZ"])
    s = np.diag([p[c + a + "SCALE"] for a in "XYZ"])
    s[0, 1] = s[1, 0] = p[c + "XODIAG"]
    s[0, 2] = s[2, 0] = p[c + "YODIAG"]
    s[1, 2] = s[2, 1] = p[c + "ZODIAG"]
    comp_type = int(p.get("CAL_MAG_COMP_TYP", 0))
    power = np.zeros(len(raw_g))
    if comp_type == 1:
        power = thr
    elif comp_type in (2, 3):
        power = current_a * 0.001  # VehicleMagnetometer: current in kA
    comp = np.array([p.get(c + a + "COMP", 0.0) for a in "XYZ"])
    data = raw_g + np.outer(power, comp)
    return (data - off) @ s.T @ rot.T


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _rel(a, b) -> float:
    return float(np.max(np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)))


# ------------------------------------------------------------------ orientation
@pytest.mark.parametrize("value", [0, 2, 8, 25])
def test_enum_mount_is_exact(value):
    cal = _mounted(_perm_matrix(value))
    text = export_calibration(cal, "ardupilot")
    assert int(_ardupilot_params(text)["COMPASS_ORIENT"]) == value
    assert _rel(_apply_ardupilot(text, RAW), cal.apply(RAW)) < 1e-9
    text = export_calibration(cal, "px4", instance=1)
    q = _px4_params(text)
    assert q["CAL_MAG1_ROT"] == (value, "6")  # an INT32 parameter
    assert _rel(_apply_px4(text, RAW * 1e-3, 1), cal.apply(RAW) * 1e-3) < 1e-9


def test_near_enum_snaps_and_states_the_dropped_angle():
    small = Rotation.from_rotvec(np.radians([0.0, 1.2, 0.9])).as_matrix()  # 1.5 deg
    cal = _mounted(_perm_matrix(8) @ small)
    for fmt, apply in (
        ("ardupilot", lambda t: _apply_ardupilot(t, RAW)),
        ("px4", lambda t: _apply_px4(t, RAW * 1e-3) * 1e3),
    ):
        text = export_calibration(cal, fmt)
        assert re.search(r"1\.500 deg from it .*dropped", text)
        err = _angle_deg(apply(text), cal.apply(RAW))
        assert 0.3 < err.max() <= 1.5 + 1e-6  # what is dropped, no more


def test_arbitrary_mount_uses_custom_angles():
    rot = euler_by_hand(30.0, -12.0, 75.0)
    cal = _mounted(rot)
    text = export_calibration(cal, "ardupilot")
    p = _ardupilot_params(text)
    assert p["COMPASS_ORIENT"] == 101 and p["CUST_ROT_ENABLE"] == 1
    assert (p["CUST_ROT1_ROLL"], p["CUST_ROT1_PITCH"], p["CUST_ROT1_YAW"]) == pytest.approx(
        (30.0, -12.0, 75.0), abs=1e-9
    )
    assert _rel(_apply_ardupilot(text, RAW), cal.apply(RAW)) < 1e-9
    text = export_calibration(cal, "ardupilot", instance=1)
    assert _ardupilot_params(text)["COMPASS_ORIENT2"] == 102
    assert _rel(_apply_ardupilot(text, RAW, 1), cal.apply(RAW)) < 1e-9
    text = export_calibration(cal, "px4", instance=3)
    assert _px4_params(text)["CAL_MAG3_ROT"] == (100, "6")
    assert _rel(_apply_px4(text, RAW * 1e-3, 3), cal.apply(RAW) * 1e-3) < 1e-9


def test_third_ardupilot_compass_has_no_custom_slot():
    cal = _mounted(euler_by_hand(0.0, 0.0, 30.0))
    with pytest.raises(InputError, match=r"compass 3: the mounting rotation is 15\.00 deg from"):
        export_calibration(cal, "ardupilot", instance=2)
    # an enum mounting is fine on the third compass
    text = export_calibration(_mounted(_perm_matrix(2)), "ardupilot", instance=2)
    assert _ardupilot_params(text)["COMPASS_ORIENT3"] == 2


def test_spd_frame_writes_no_orientation():
    text = export_calibration(_spd_base(), "ardupilot")
    assert not [k for k in _ardupilot_params(text) if k.startswith("COMPASS_ORIENT")]
    assert "COMPASS_ORIENT is not changed" in text
    assert "CAL_MAG0_ROT is not changed" in export_calibration(_spd_base(), "px4")


def test_approximate_is_refused_for_flight_stacks():
    with pytest.raises(InputError, match="ros-madgwick format only"):
        export_calibration(_spd_base(), "px4", approximate=True)


# ------------------------------------------------------------------ interference
def _with_term(source: str, vector, delay: float = 0.0, rot=None, unit="mG") -> Calibration:
    base = _mounted(_perm_matrix(25) if rot is None else rot, unit=unit)
    per = "A" if source == "current" else "throttle"
    term = Interference(source, source, np.asarray(vector, float), f"{unit}/{per}", delay)
    return base.replace(interference=(term,))


@pytest.mark.parametrize("rot", [None, euler_by_hand(10.0, 20.0, 30.0)])
def test_current_compensation(rot):
    cal = _with_term("current", [0.8, -0.5, 1.6], rot=rot)  # mG per A
    current = np.linspace(0.0, 40.0, len(RAW))
    rec = Recording(mag=RAW, unit="mG", extra={"current": current})
    expected = cal.apply(rec)
    text = export_calibration(cal, "ardupilot")
    p = _ardupilot_params(text)
    assert p["COMPASS_MOTCT"] == 2
    assert _rel(_apply_ardupilot(text, RAW, x=current), expected) < 1e-9
    text = export_calibration(cal, "px4")
    assert _px4_params(text)["CAL_MAG_COMP_TYP"] == (2, "6")
    out = _apply_px4(text, RAW * 1e-3, current_a=current)
    assert _rel(out, expected * 1e-3) < 1e-9
    # and the compensation matters: without it the field is off by the term
    plain = export_calibration(cal.replace(interference=()), "ardupilot")
    assert _rel(_apply_ardupilot(plain, RAW), expected) > 1e-3


def test_throttle_compensation_units_and_delay_note():
    cal = _with_term("throttle", [3.0, 0.0, -9.0], delay=0.04, unit="uT")  # uT per throttle
    thr = np.linspace(0.0, 1.0, len(RAW))
    raw_ut = RAW / 10
    rec = Recording(mag=raw_ut, unit="uT", extra={"throttle": thr})
    undelayed = Interference("throttle", "throttle", cal.interference[0].vector, "uT/throttle")
    expected_ut = cal.replace(interference=(undelayed,)).apply(rec)  # firmware: no delay
    text = export_calibration(cal, "ardupilot")
    p = _ardupilot_params(text)
    assert p["COMPASS_MOTCT"] == 1
    assert "delay of 0.040 s is not applied by ArduPilot" in text
    assert _rel(_apply_ardupilot(text, RAW, x=thr), expected_ut * 10) < 1e-9
    text = export_calibration(cal, "px4")
    assert _px4_params(text)["CAL_MAG_COMP_TYP"] == (1, "6")
    assert _rel(_apply_px4(text, RAW * 1e-3, thr=thr), expected_ut * 1e-2) < 1e-9


def test_interference_that_cannot_be_written():
    base = _spd_base()
    two = base.replace(
        interference=(
            Interference("current", "current", np.ones(3), "mG/A"),
            Interference("throttle", "throttle", np.ones(3), "mG/throttle"),
        )
    )
    with pytest.raises(InputError, match=r"one compensation source; .* 2 interference terms"):
        export_calibration(two, "ardupilot")
    motor = base.replace(
        interference=(Interference("throttle", "motor1", np.ones(3), "mG/throttle"),)
    )
    with pytest.raises(InputError, match="per-motor column 'motor1'"):
        export_calibration(motor, "px4")


# ------------------------------------------------------------------ device ids
def test_device_id_and_instance_from_the_log():
    cal = _spd_base()
    cal.diagnostics["device"] = {"id": 97539, "instance": 1, "source": "log"}
    text = export_calibration(cal, "ardupilot")  # instance from the log: COMPASS_*2
    p = _ardupilot_params(text)
    assert p["COMPASS_DEV_ID2"] == 97539 and "COMPASS_OFS2_X" in p
    assert re.search(r"^COMPASS_DEV_ID2,97539$", text, re.M)
    q = _px4_params(export_calibration(cal, "px4"))
    assert q["CAL_MAG1_ID"] == (97539, "6")
    q = _px4_params(export_calibration(cal, "px4", instance=0))  # explicit wins
    assert "CAL_MAG0_ID" in q
    cal.diagnostics["device"] = {"id": 2**32 - 5, "instance": None, "source": "log"}
    q = _px4_params(export_calibration(cal, "px4"))
    assert q["CAL_MAG0_ID"] == (-5, "6")  # stored as a signed 32-bit parameter
    cal.diagnostics["device"] = {"id": 2**40, "instance": None, "source": "log"}
    with pytest.raises(InputError, match="not a 32-bit"):
        export_calibration(cal, "px4")


# ------------------------------------------------------------------ end to end
def test_flight_to_parameters_end_to_end():
    """Simulated flight (compass upside down, current interference) → ``fit --compensate
    current`` → orientation from still holds → ArduPilot and PX4 parameters → their
    equations: the firmware's field is magfit's, and its magnitude no longer follows
    the current."""
    sensor = SensorModel(misalignment_deg=[180.0, 0.0, 0.0])  # ROLL_180, enum 8
    rng = np.random.default_rng(31)
    flight = simulate_flight(
        record(hand_trajectory(rng), sensor, rng), rng, current_vector=[4.0, -2.5, 6.0], delay_s=0.0
    )
    cal = fit(flight, "quadric", compensate="current")
    assert cal.interference and cal.interference[0].source == "current"
    dance = record(random_holds_trajectory(rng), sensor, rng)  # motors off: no current
    dance.extra["current"] = np.zeros(len(dance.mag))
    found = detect_orientation(cal, dance)
    oriented = oriented_calibration(cal, found)
    term = oriented.interference[0]
    undelayed = oriented.replace(
        interference=(Interference("current", "current", term.vector, term.unit),)
    )
    expected = undelayed.apply(flight)
    current = flight.extra["current"]
    ardu = export_calibration(oriented, "ardupilot")
    p = _ardupilot_params(ardu)
    assert p["COMPASS_ORIENT"] == 8 and p["COMPASS_MOTCT"] == 2
    # normalised fit: the firmware's field is scaled by the ellipsoid's radius, and the
    # enum drops the sensor's own 0.6 deg (stated in the file): no more than that differs
    radius = abs(np.linalg.det(oriented.soft_iron_matrix)) ** (-1 / 3)
    dropped = found.nearest["ardupilot"].angle_deg
    assert 0.1 < dropped < 2.0 and f"{dropped:.3f} deg from it" in ardu
    out = _apply_ardupilot(ardu, flight.mag, x=current)
    np.testing.assert_allclose(
        np.linalg.norm(out, axis=1), radius * np.linalg.norm(expected, axis=1), rtol=1e-9
    )
    assert _angle_deg(out, expected).max() <= dropped + 1e-6
    px4 = export_calibration(oriented, "px4")
    assert _px4_params(px4)["CAL_MAG0_ROT"] == (8, "6")
    out4 = _apply_px4(px4, flight.mag * 1e-3, current_a=current) * 1e3
    np.testing.assert_allclose(out4, out, rtol=1e-9, atol=1e-9)  # the same field, in gauss
    # the magnitude does not follow the current any more; without the term it does
    plain = _apply_ardupilot(ardu, flight.mag, x=np.zeros_like(current))
    corr = [abs(np.corrcoef(np.linalg.norm(v, axis=1), current)[0, 1]) for v in (out, plain)]
    assert corr[0] < 0.1 < corr[1]
