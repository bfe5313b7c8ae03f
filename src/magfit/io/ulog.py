r"""Read PX4 ULog files (``.ulg``) into a :class:`~magfit.Recording`.

Through the optional dependency `pyulog <https://pypi.org/project/pyulog/>`_
(``pip install "magfit[ulog]"``). Topics used:

``sensor_mag``
    ``x, y, z`` in **gauss** (PX4's uORB definition), kept in gauss: unit label ``"G"``.
    This is the driver output before PX4's own calibration (``CAL_MAGn_*``), which is
    what a calibration needs. ``instance`` picks the magnetometer (``multi_id``); its
    ``device_id`` becomes ``extra["device_id"]`` (the value of ``CAL_MAGn_ID``).
``vehicle_magnetometer`` (the fallback)
    When ``sensor_mag`` is absent or logged too slowly and this topic is not. PX4's
    sensors module publishes, averaged over each publication interval, the corrected
    field in the **body** frame, ``v = R S ((y + p c) − o)`` (PX4's sensor calibration
    code, ``Correct``): ``y`` the ``sensor_mag`` sample, ``o`` = ``CAL_MAGn_{X,Y,Z}OFF``,
    ``S`` the symmetric matrix of ``CAL_MAGn_{X,Y,Z}SCALE`` and ``CAL_MAGn_{X,Y,Z}ODIAG``,
    ``c`` = ``CAL_MAGn_{X,Y,Z}COMP`` times the power ``p``, and ``R = L E``. ``E`` is
    ``CAL_MAGn_ROT`` for an external magnetometer (100, or any non-zero
    ``CAL_MAGn_ROLL/PITCH/YAW``: those Euler angles) and ``SENS_BOARD_ROT`` for an internal
    one (``CAL_MAGn_ROT`` −1); ``L`` is the level adjustment ``SENS_BOARD_{X,Y,Z}_OFF``
    (roll, pitch, yaw in degrees, 3-2-1), applied to both. The reader undoes it with the
    logged parameters of the slot whose ``CAL_MAGn_ID`` is the topic's ``device_id``
    (``CAL_MAG_PRIME`` in logs without it): ``y = S⁻¹ Rᵀ v + o``, the raw field in the
    sensor frame, where the ``CAL_MAGn_*`` offsets and scales apply. A parameter change
    logged during the flight starts a new correction at its time. Refused, with the
    reason: an unknown rotation enum (naming the parameter and value), an active power
    compensation (``CAL_MAG_COMP_TYP`` with non-zero ``COMP``) or thermal correction
    (``TC_M_ENABLE``). The recording says what was undone: ``extra["px4_cal_slot"]``,
    ``extra["px4_rotation_enum"]`` (the enum of ``E``, 100 for custom angles) and
    ``extra["px4_param_sets"]``.
``battery_status`` (instance 0), ``actuator_controls_0``, ``actuator_motors`` (optional)
    ``current_a`` → the column ``current`` (A); the throttle control (index 3) →
    ``throttle``; ``control[i]`` → ``motor<i+1>`` (0–1), interpolated onto the samples.
``sensor_accel``, ``sensor_gyro`` (optional)
    m/s² (specific force, FRD: a level vehicle at rest reads about −9.8 on z, +g on its
    up axis as magfit expects) and rad/s, interpolated linearly onto the magnetometer
    time line; ``imu_instance`` picks which.

A magnetometer stream below 10 Hz is refused (:mod:`magfit.io.logchecks`) with the
``SDLOG_PROFILE`` bits that log it faster (PX4's logger: bit 2 thermal calibration and
bit 6 sensor comparison log ``sensor_mag`` at 10 Hz, bit 11 high-rate sensors (newer
firmware) at its full rate; bit 1 estimator replay logs ``vehicle_magnetometer`` at its
full rate).

Logs of PX4 before 1.12 are refused unless the magnetometer's ``CAL_MAGn`` offsets are 0
and scales 1: their drivers applied the calibration before ``sensor_mag`` was logged
(in the real v1.11.2 sample log ``sensor_mag`` equals ``vehicle_magnetometer`` to
0.001 G while ``CAL_MAG1_YOFF`` is 0.56 G).

Time is ``timestamp_sample`` where the topic has it, else ``timestamp`` (µs since boot),
in seconds from the first magnetometer sample. Rows outside the IMU's time span are
dropped with a :class:`~magfit.core.errors.MagfitWarning`. A truncated file (its last
message cut short, as when logging stops at a power loss) or one pyulog flags as corrupt
is read as far as it goes, with a :class:`~magfit.core.errors.MagfitWarning`.
"""

from __future__ import annotations

import math
import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from magfit.core.autopilot_enums import CUSTOM, PX4, enum_matrix, euler_matrix
from magfit.core.errors import InputError, MagfitWarning
from magfit.core.files import message_text
from magfit.core.optional import require
from magfit.core.recording import Recording
from magfit.io.logchecks import LogOptions, check_indices, check_log_rate, log_rate_hz
from magfit.io.ros import interpolate_onto, keep_rows

__all__ = [
    "RATE_ADVICE",
    "Px4MagCorrection",
    "invert_vehicle_magnetometer",
    "px4_mag_correction",
    "read_ulog",
    "read_ulog_instances",
    "truncated_bytes",
]

_TOPICS = (
    "sensor_mag",
    "vehicle_magnetometer",
    "sensor_accel",
    "sensor_gyro",
    "battery_status",
    "actuator_controls_0",
    "actuator_motors",
)
#: What to set when the magnetometer is logged too slowly.
RATE_ADVICE = (
    "set SDLOG_PROFILE bit 6 (sensor comparison, add 64: sensor_mag at 10 Hz) or, on newer "
    "PX4, bit 11 (high-rate sensors, add 2048: sensor_mag at full rate), then log a "
    "calibration dance (see docs/drones.md)"
)


_HEADER_BYTES = 16  # "ULog" magic, version, timestamp


def truncated_bytes(path: str | os.PathLike) -> int:
    r"""Bytes missing from the last message of a ULog file (0 when it ends on a message).

    Every message after the 16-byte file header is ``uint16 size, uint8 type, payload``
    (ULog specification), so walking the sizes finds where the file was cut.
    """
    data = Path(path).read_bytes()
    pos, end = _HEADER_BYTES, len(data)
    unpack = struct.Struct("<H").unpack_from
    while pos + 3 <= end:
        pos += 3 + unpack(data, pos)[0]
    if pos == end:
        return 0
    return pos - end if pos > end else 3 - (end - pos)


def _xyz(dataset) -> tuple[np.ndarray, np.ndarray]:
    data = dataset.data
    tkey = "timestamp_sample" if "timestamp_sample" in data else "timestamp"
    t = np.asarray(data[tkey], dtype=float) * 1e-6
    return t, np.column_stack([np.asarray(data[k], dtype=float) for k in ("x", "y", "z")])


def _params(ulog) -> dict:
    """Parameters at the start of the log (logged changes: :func:`_param_sets`)."""
    return dict(getattr(ulog, "initial_parameters", {}) or {})


#: PX4's sensor calibration code keeps a calibration vector unless the logged one differs
#: from the value in use by more than this (Euclidean norm): offsets in gauss, scales and
#: off-diagonals dimensionless. A magnetometer starts from the reset values below.
_KEEP_WITHIN = {"OFF": 0.005, "SCALE": 0.01, "ODIAG": 0.01}
_RESET = {"OFF": (0.0, 0.0, 0.0), "SCALE": (1.0, 1.0, 1.0), "ODIAG": (0.0, 0.0, 0.0)}
#: ``CAL_MAGn_ROT`` of an internal magnetometer and of a custom rotation (``ROLL/PITCH/YAW``).
_INTERNAL, _CUSTOM = -1, CUSTOM["px4"][0]
#: Device-id bus types (the id's lowest 3 bits) PX4 always counts as external / internal:
#: UNKNOWN, UAVCAN, SERIAL, MAVLINK / SIMULATION. I2C and SPI depend on the board.
_EXTERNAL_BUS, _INTERNAL_BUS = {0, 3, 5, 6}, {4}
#: Below this float (FLT_EPSILON) PX4 treats a ``CAL_MAGn_ROLL/PITCH/YAW`` as unset.
_FLT_EPSILON = 1.1920929e-07
#: Older PX4 releases numbered the rotations from 26 up differently (today's list follows
#: MAVLink's); logs before 1.12 with such a value are refused rather than guessed.
_RENUMBERED_FROM = 26


@dataclass(frozen=True)
class Px4MagCorrection:
    r"""What PX4's sensors module applied to one magnetometer: ``v = R S (y − o)``.

    Attributes
    ----------
    slot : int
        The ``CAL_MAGn`` slot ``n`` whose ``CAL_MAGn_ID`` is the device id.
    rotation_enum : int
        The rotation enum whose matrix ``R`` holds: ``CAL_MAGn_ROT`` (external), or
        ``SENS_BOARD_ROT`` (internal), or 100 for ``CAL_MAGn_ROLL/PITCH/YAW``.
    rotation : ndarray, shape (3, 3)
        ``R = L E``: ``L`` the level adjustment ``SENS_BOARD_{X,Y,Z}_OFF``, ``E`` the enum's.
    offset, diag, odiag : ndarray, shape (3,)
        ``o`` (gauss), the diagonal and the off-diagonals ``S01, S02, S12`` of ``S``, as
        PX4 applied them.
    """

    slot: int
    rotation_enum: int
    rotation: np.ndarray
    offset: np.ndarray
    diag: np.ndarray
    odiag: np.ndarray

    @property
    def scale(self) -> np.ndarray:
        r"""The symmetric matrix ``S``; shape (3, 3)."""
        d, e = self.diag, self.odiag
        return np.array([[d[0], e[0], e[1]], [e[0], d[1], e[2]], [e[1], e[2], d[2]]])

    def invert(self, v: np.ndarray) -> np.ndarray:
        r"""``y = S⁻¹ Rᵀ v + o`` for rows ``v`` (gauss, shape (N, 3)): the ``sensor_mag``
        values (sensor frame) behind ``vehicle_magnetometer`` rows."""
        body = np.asarray(v, float) @ self.rotation  # Rᵀ v, row by row
        return np.linalg.solve(self.scale, body.T).T + self.offset


def _number(params: dict, name: str, default: float, source: str) -> float:
    value = params.get(name, default)
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{source}: parameter {name} is not a number ({value!r})") from None
    return value


def _enum_param(params: dict, name: str, default: int, source: str) -> int:
    value = _number(params, name, default, source)
    if not (math.isfinite(value) and value == int(value)):
        raise InputError(f"{source}: parameter {name}={value!r} is not an integer")
    return int(value)


def _px4_rotation(name: str, value: int, source: str) -> np.ndarray:
    try:
        return enum_matrix("px4", value)
    except InputError:
        raise InputError(
            f"{source}: {name}={value} is not a PX4 rotation enum value "
            f"(0-{PX4[-1][0]}, or {_CUSTOM} with the CAL_MAGn_ROLL/PITCH/YAW angles): the "
            "rotation in vehicle_magnetometer cannot be undone"
        ) from None


def _mounting(params: dict, n: int, external: bool | None, source: str) -> tuple[int, np.ndarray]:
    """The enum PX4 used for slot ``n`` and its matrix ``E`` (sensor → board/body)."""
    rot = _enum_param(params, f"CAL_MAG{n}_ROT", _INTERNAL, source)
    if external is None:  # the log does not say: PX4 stores -1 for an internal sensor
        external = rot != _INTERNAL
    if not external:  # an internal sensor follows the board, whatever CAL_MAGn_ROT says
        board = _enum_param(params, "SENS_BOARD_ROT", 0, source)
        return board, _px4_rotation("SENS_BOARD_ROT", board, source)
    names = [f"CAL_MAG{n}_{a}" for a in ("ROLL", "PITCH", "YAW")]
    angles = [_number(params, k, 0.0, source) for k in names]
    if rot == _CUSTOM or any(abs(a) > _FLT_EPSILON for a in angles):
        # ROTATION_CUSTOM, which PX4 also uses when any of the three angles is set
        if not all(k in params for k in names):
            raise InputError(
                f"{source}: CAL_MAG{n}_ROT={rot} selects custom angles, but the log has no "
                f"{'/'.join(names)} (firmware without custom rotations)"
            )
        if not all(math.isfinite(a) for a in angles):
            raise InputError(f"{source}: {'/'.join(names)} are not finite: {angles}")
        return _CUSTOM, euler_matrix(*angles)
    if rot == _INTERNAL:  # an external sensor with -1: PX4 resets it to no rotation
        rot = 0
    return rot, _px4_rotation(f"CAL_MAG{n}_ROT", rot, source)


def _kept(params: dict, n: int, kind: str, previous: np.ndarray | None, source: str) -> np.ndarray:
    """The vector PX4 applies: the logged one, unless it is invalid or too close to the
    one in use (``previous``, or the reset value), which PX4 then keeps."""
    now = np.array(_RESET[kind]) if previous is None else previous
    names = [f"CAL_MAG{n}_{a}{kind}" for a in "XYZ"]
    logged = np.array([_number(params, k, now[i], source) for i, k in enumerate(names)])
    valid = np.all(np.isfinite(logged)) and (kind != "SCALE" or np.all(logged > 0))
    moved = float(np.linalg.norm(logged - now)) > _KEEP_WITHIN[kind] if valid else False
    return logged if moved else now


def px4_mag_correction(
    params: dict,
    device_id: int | None,
    source: str,
    *,
    external: bool | None = None,
    previous: Px4MagCorrection | None = None,
) -> Px4MagCorrection:
    r"""PX4's correction of one magnetometer from a log's parameters.

    PX4's sensor calibration code computes ``v = R S ((y + p c) − o)`` (module
    docstring) with ``R = L E``. ``E`` is the ``CAL_MAGn_ROT`` enum for an external
    magnetometer (or, with the value 100 or any non-zero ``CAL_MAGn_ROLL/PITCH/YAW``, those
    Euler angles in degrees); an internal one follows ``SENS_BOARD_ROT`` instead. ``L``,
    the level adjustment ``SENS_BOARD_{X,Y,Z}_OFF`` (roll, pitch, yaw in degrees, 3-2-1),
    applies to both. A logged ``OFF``/``SCALE``/``ODIAG`` vector within
    :data:`_KEEP_WITHIN` of the value in use (or not finite, or a scale ≤ 0) is not
    applied, as in PX4.

    Parameters
    ----------
    params : dict
        Parameter values in force.
    device_id : int or None
        The topic's ``device_id`` (``None``: ``CAL_MAG_PRIME``).
    source : str
        File, for messages.
    external : bool or None
        Whether PX4 counts the magnetometer as external (``None``: unknown, then
        ``CAL_MAGn_ROT = -1`` means internal).
    previous : Px4MagCorrection or None
        The correction in use before these parameters (``None``: PX4's reset values).

    Returns
    -------
    Px4MagCorrection

    Raises
    ------
    InputError
        No slot for the device, an unknown rotation enum (naming the parameter and its
        value), an active power compensation or thermal correction (which the log's
        parameters cannot undo), or a singular ``S``.
    """
    if device_id is None:
        device_id = _enum_param(params, "CAL_MAG_PRIME", 0, source)
    slots = [n for n in range(4) if _enum_param(params, f"CAL_MAG{n}_ID", 0, source) == device_id]
    if not device_id or not slots:
        raise InputError(
            f"{source}: vehicle_magnetometer's device {device_id} has no CAL_MAGn_ID slot in the "
            "log's parameters: it cannot be turned back into raw samples"
        )
    n = slots[0]
    enum, mount = _mounting(params, n, external, source)
    level = [_number(params, f"SENS_BOARD_{a}_OFF", 0.0, source) for a in "XYZ"]
    if not all(math.isfinite(a) for a in level):
        raise InputError(f"{source}: SENS_BOARD_X/Y/Z_OFF are not finite: {level}")
    comp = [_number(params, f"CAL_MAG{n}_{a}COMP", 0.0, source) for a in "XYZ"]
    if _enum_param(params, "CAL_MAG_COMP_TYP", 0, source) != 0 and any(comp):
        raise InputError(
            f"{source}: vehicle_magnetometer includes PX4's power compensation (CAL_MAG_COMP_TYP, "
            f"CAL_MAG{n}_X/Y/ZCOMP), which magfit does not undo; {RATE_ADVICE}"
        )
    if _enum_param(params, "TC_M_ENABLE", 0, source) != 0:
        raise InputError(
            f"{source}: vehicle_magnetometer includes PX4's thermal correction (TC_M_ENABLE), "
            f"whose offsets are not in the log's parameters; {RATE_ADVICE}"
        )
    before = (
        (None, None, None) if previous is None else (previous.offset, previous.diag, previous.odiag)
    )
    correction = Px4MagCorrection(
        slot=n,
        rotation_enum=enum,
        rotation=euler_matrix(*level) @ mount,
        offset=_kept(params, n, "OFF", before[0], source),
        diag=_kept(params, n, "SCALE", before[1], source),
        odiag=_kept(params, n, "ODIAG", before[2], source),
    )
    if not abs(np.linalg.det(correction.scale)) > 1e-9:
        raise InputError(f"{source}: CAL_MAG{n}_*SCALE/ODIAG form a singular matrix")
    return correction


def _param_sets(ulog) -> list[tuple[float, dict]]:
    """``(start time in s, parameters)``: the initial parameters, then a new set at each
    logged change of a ``CAL_MAG*``/``SENS_BOARD_*``/``TC_M_ENABLE`` parameter."""
    sets = [(-math.inf, _params(ulog))]
    changes = sorted(getattr(ulog, "changed_parameters", None) or [], key=lambda c: c[0])
    for timestamp, name, value in changes:
        if not name.startswith(("CAL_MAG", "SENS_BOARD_", "TC_M_ENABLE")):
            continue
        if sets[-1][1].get(name) == value:
            continue
        t = float(timestamp) * 1e-6
        if t > sets[-1][0]:
            sets.append((t, dict(sets[-1][1])))
        sets[-1][1][name] = value
    return sets


def _external(found: dict, instance: int, device: int | None) -> bool | None:
    """Whether PX4 counts ``device`` as external: ``sensor_mag.is_external`` of the same
    device, else its bus type when that decides, else ``None``."""
    if device is None:
        return None
    if ("sensor_mag", instance) in found:
        data = found[("sensor_mag", instance)].data
        ids, flags = data.get("device_id"), data.get("is_external")
        if ids is not None and flags is not None and len(ids) and int(ids[0]) == device:
            return bool(flags[0])
    bus = device & 0x7
    return True if bus in _EXTERNAL_BUS else False if bus in _INTERNAL_BUS else None


def invert_vehicle_magnetometer(
    ulog,
    found: dict,
    instance: int,
    t: np.ndarray,
    v: np.ndarray,
    device: int | None,
    source: str,
) -> tuple[np.ndarray, list[Px4MagCorrection]]:
    r"""Raw ``sensor_mag`` values (sensor frame, gauss) from ``vehicle_magnetometer``.

    Each row is inverted (:meth:`Px4MagCorrection.invert`) with the parameters in force
    at its time ``t`` (seconds since boot): a logged parameter change starts a new
    correction from the one before, as PX4 applies it.

    Returns
    -------
    (ndarray, list of Px4MagCorrection)
        ``y`` (shape (N, 3)) and the corrections that applied to some row, in time order.
    """
    sets = _param_sets(ulog)
    release = _release(ulog)
    external = _external(found, instance, device)
    ends = [start for start, _ in sets[1:]] + [math.inf]
    out = np.empty_like(np.asarray(v, float))
    used: list[Px4MagCorrection] = []
    previous = None
    for (start, params), end in zip(sets, ends, strict=True):
        previous = px4_mag_correction(params, device, source, external=external, previous=previous)
        rows = (t > start) & (t <= end)  # a change is logged after the message before it
        if not np.any(rows):
            continue
        enum = previous.rotation_enum
        if release is not None and release < (1, 12) and _RENUMBERED_FROM <= enum < _CUSTOM:
            raise InputError(
                f"{source}: the log is from PX4 {release[0]}.{release[1]}, whose rotation enum "
                f"numbers from {_RENUMBERED_FROM} up differ from today's; rotation {enum} is not "
                "undone"
            )
        out[rows] = previous.invert(v[rows])
        used.append(previous)
    if len(used) > 1:
        warnings.warn(
            f"{message_text(source)}: the magnetometer's PX4 parameters change during the log "
            f"({len(used)} sets); each vehicle_magnetometer sample is inverted with the set "
            "in force at its time (the changes are timed to the nearest logged message)",
            MagfitWarning,
            stacklevel=4,
        )
    return out, used


def _release(ulog) -> tuple[int, int] | None:
    """PX4 (major, minor) from ``ver_sw_release`` (0xAABBCCTT), ``None`` when absent."""
    value = getattr(ulog, "msg_info_dict", {}).get("ver_sw_release")
    if isinstance(value, str):
        try:
            value = int(value, 0)
        except ValueError:
            return None
    if not isinstance(value, int) or value <= 0:
        return None
    return (value >> 24) & 0xFF, (value >> 16) & 0xFF


def _check_driver_calibration(ulog, device: int | None, source: str) -> None:
    """Refuse logs of PX4 before 1.12, whose drivers calibrated ``sensor_mag`` themselves."""
    release = _release(ulog)
    if release is None or release >= (1, 12):
        return
    params = _params(ulog)
    slots = [n for n in range(4) if device and int(params.get(f"CAL_MAG{n}_ID", 0) or 0) == device]
    identity = bool(slots) and all(
        float(params.get(f"CAL_MAG{slots[0]}_{a}OFF", 0.0) or 0.0) == 0.0
        and float(params.get(f"CAL_MAG{slots[0]}_{a}SCALE", 1.0) or 1.0) == 1.0
        for a in "XYZ"
    )
    if not identity:
        raise InputError(
            f"{source}: the log is from PX4 {release[0]}.{release[1]}, whose magnetometer drivers "
            "apply CAL_MAGn_* before sensor_mag is logged, so neither topic holds raw samples; "
            "log with PX4 1.12 or newer, or with CAL_MAGn offsets 0 and scales 1"
        )


def _columns(found: dict, t: np.ndarray) -> dict[str, np.ndarray]:
    """``current``, ``throttle`` and ``motor<k>`` interpolated onto ``t``."""
    out: dict[str, np.ndarray] = {}

    def column(topic: str, key: str) -> np.ndarray | None:
        data = found[(topic, 0)].data
        if key not in data:
            return None
        values = np.asarray(data[key], dtype=float)
        ts = np.asarray(data["timestamp"], dtype=float) * 1e-6
        keep = np.isfinite(values)
        if keep.sum() < 2:
            return None
        return interpolate_onto(t, ts[keep], values[keep][:, None])[:, 0]

    if ("battery_status", 0) in found and (c := column("battery_status", "current_a")) is not None:
        out["current"] = c
    if ("actuator_controls_0", 0) in found:
        throttle = column("actuator_controls_0", "control[3]")
        if throttle is not None:
            out["throttle"] = throttle
    if ("actuator_motors", 0) in found:
        for i in range(12):
            m = column("actuator_motors", f"control[{i}]")
            if m is not None:
                out[f"motor{i + 1}"] = m
    return out


def _open(path: str | os.PathLike):
    ULog = require("pyulog", "reading ULog files", "magfit[ulog]").ULog
    p = Path(path)
    source = str(path)
    if not p.is_file():
        raise InputError(f"ULog file not found: {p}")
    try:
        # opened here, so that it is closed when pyulog raises on a damaged file (given a
        # name, pyulog leaves its handle to the garbage collector)
        with open(p, "rb") as fh:
            ulog = ULog(fh, message_name_filter_list=list(_TOPICS))
    except Exception as exc:  # pyulog raises ULogException, struct.error, ...
        raise InputError(f"{source}: not a valid ULog file ({message_text(exc)})") from None
    missing = truncated_bytes(p)
    if missing or getattr(ulog, "file_corruption", False):
        what = f"truncated ({missing} bytes of its last message missing)" if missing else "corrupt"
        warnings.warn(
            f"{message_text(source)}: the log is {what}; read up to the damage",
            MagfitWarning,
            stacklevel=3,
        )
    return ulog, source


def _magnetometer(
    ulog, found: dict, instance: int, source: str, min_rate_hz: float
) -> tuple[np.ndarray, np.ndarray, int | None, str, dict]:
    """Times, raw samples (gauss), device id, topic of magnetometer ``instance`` and what
    was undone (``{}`` for ``sensor_mag``)."""
    mags = sorted(i for n, i in found if n == "sensor_mag")
    vehicle = ("vehicle_magnetometer", instance) in found
    if not mags and not vehicle:
        raise InputError(f"{source}: no sensor_mag topic in the log")
    if ("sensor_mag", instance) not in found and not vehicle:
        raise InputError(
            f"{source}: no sensor_mag instance {instance}; instances: {', '.join(map(str, mags))}"
        )
    rates = []
    if ("sensor_mag", instance) in found:
        dataset = found[("sensor_mag", instance)]
        t, mag = _xyz(dataset)
        if len(t) == 0:
            raise InputError(f"{source}: sensor_mag instance {instance} has no samples")
        rate = log_rate_hz(t)
        ids = dataset.data.get("device_id")
        device = int(ids[0]) if ids is not None and len(ids) else None
        if rate >= min_rate_hz or not vehicle:
            check_log_rate(t, source, f"sensor_mag instance {instance}", RATE_ADVICE, min_rate_hz)
            return t, mag, device, "sensor_mag", {}
        rates.append(f"sensor_mag {rate:.3g} Hz ({len(t)} samples)")
    data = found[("vehicle_magnetometer", instance)].data
    tkey = "timestamp_sample" if "timestamp_sample" in data else "timestamp"
    t = np.asarray(data[tkey], dtype=float) * 1e-6
    v = np.column_stack([np.asarray(data[f"magnetometer_ga[{i}]"], float) for i in range(3)])
    rate = log_rate_hz(t)
    if rate < min_rate_hz:
        rates.append(f"vehicle_magnetometer {rate:.3g} Hz ({len(t)} samples)")
        raise InputError(
            f"{source}: magnetometer {instance} is logged too slowly for a calibration "
            f"({'; '.join(rates)}; at least {min_rate_hz:g} Hz needed): {RATE_ADVICE}"
        )
    ids = data.get("device_id")
    device = int(ids[0]) if ids is not None and len(ids) else None
    mag, used = invert_vehicle_magnetometer(ulog, found, instance, t, v, device, source)
    if device is None:
        device = int(_params(ulog).get("CAL_MAG_PRIME", 0) or 0) or None
    undone = {
        "px4_cal_slot": used[0].slot,
        "px4_rotation_enum": used[0].rotation_enum,
        "px4_param_sets": len(used),
    }
    return t, mag, device, "vehicle_magnetometer", undone


def _recording(ulog, found: dict, instance: int, opts: LogOptions, source: str) -> Recording:
    t, mag, device, topic, undone = _magnetometer(ulog, found, instance, source, opts.min_rate_hz)
    _check_driver_calibration(ulog, device, source)
    order = np.argsort(t, kind="stable")
    t, mag = t[order], mag[order]
    imu = {}
    if opts.use_imu:
        for name in ("sensor_accel", "sensor_gyro"):
            if (name, opts.imu_instance) in found:
                imu[name] = _xyz(found[(name, opts.imu_instance)])
    if imu:
        lo = max(ts.min() for ts, _ in imu.values())
        hi = min(ts.max() for ts, _ in imu.values())
        inside = (t >= lo) & (t <= hi)
        if not np.any(inside):
            raise InputError(f"{source}: the IMU's time span does not overlap {topic}'s")
        t, mag = keep_rows(source, inside, f"{topic} samples outside the IMU's time span", t, mag)
    acc = interpolate_onto(t, *imu["sensor_accel"]) if "sensor_accel" in imu else None
    gyr = interpolate_onto(t, *imu["sensor_gyro"]) if "sensor_gyro" in imu else None
    extra = _columns(found, t)
    extra["instance"] = np.array(float(instance))
    extra.update({k: np.array(float(v)) for k, v in undone.items()})
    if device is not None:
        extra["device_id"] = np.array(float(device))
    return Recording(
        mag=mag, t=t - t[0], acc=acc, gyr=gyr, unit="G", extra=extra, source=source, stream=topic
    )


def read_ulog(path: str | os.PathLike, instance: int = 0, **options: Any) -> Recording:
    r"""Read the magnetometer (and accelerometer/gyro) of a PX4 ULog file.

    Parameters
    ----------
    path : str or path-like
        ``.ulg`` file.
    instance : int
        ``sensor_mag`` instance (``multi_id``), 0 for the first magnetometer.
    **options
        ``imu_instance``, ``use_imu`` and ``min_rate_hz``, as
        :class:`~magfit.io.logchecks.LogOptions` takes them.

    Returns
    -------
    Recording
        ``mag`` in gauss (unit ``"G"``), ``t`` in s from the first sample, ``acc``
        (m/s²) and ``gyr`` (rad/s) when logged, the columns of the module docstring,
        ``extra["instance"]``, ``extra["device_id"]`` when known, ``stream`` the topic.

    Raises
    ------
    InputError
        Missing or invalid file, no ``sensor_mag`` (instance), no data, a stream below
        ``min_rate_hz`` (naming the ``SDLOG_PROFILE`` bits to set).
    MagfitError
        pyulog is not installed.
    """
    opts = LogOptions.of(options)
    check_indices(instance=instance)
    ulog, source = _open(path)
    found = {(d.name, d.multi_id): d for d in ulog.data_list}
    return _recording(ulog, found, instance, opts, source)


def read_ulog_instances(path: str | os.PathLike, **options: Any) -> list[Recording]:
    r"""Every magnetometer of a ULog file (``sensor_mag`` instances, else
    ``vehicle_magnetometer`` ones), one recording each (see :func:`read_ulog`)."""
    opts = LogOptions.of(options)
    ulog, source = _open(path)
    found = {(d.name, d.multi_id): d for d in ulog.data_list}
    ids = sorted(i for n, i in found if n == "sensor_mag") or sorted(
        i for n, i in found if n == "vehicle_magnetometer"
    )
    if not ids:
        raise InputError(f"{source}: no sensor_mag topic in the log")
    return [_recording(ulog, found, i, opts, source) for i in ids]
