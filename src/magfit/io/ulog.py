r"""Read PX4 ULog files (``.ulg``) into a :class:`~magfit.Recording`.

Through the optional dependency `pyulog <https://pypi.org/project/pyulog/>`_
(``pip install "magfit[ulog]"``). Topics used:

``sensor_mag``
    ``x, y, z`` in **gauss** (PX4's uORB definition), kept in gauss: unit label ``"G"``.
    This is the driver output before PX4's own calibration (``CAL_MAGn_*``), which is
    what a calibration needs. ``instance`` picks the magnetometer (``multi_id``); its
    ``device_id`` becomes ``extra["device_id"]`` (the value of ``CAL_MAGn_ID``).
``vehicle_magnetometer`` (the fallback)
    When ``sensor_mag`` is absent or logged too slowly and this topic is not: PX4's
    calibrated field ``v = R S (y + p c − o)`` (``calibration::Magnetometer::Correct``:
    ``o`` = ``CAL_MAGn_{X,Y,Z}OFF``, ``S`` the symmetric matrix of ``CAL_MAGn_{X,Y,Z}SCALE``
    and ``CAL_MAGn_{X,Y,Z}ODIAG``, ``c`` = ``CAL_MAGn_{X,Y,Z}COMP`` times the power ``p``,
    ``R`` the rotation), inverted with the logged parameters of the slot whose
    ``CAL_MAGn_ID`` is the topic's ``device_id`` (``CAL_MAG_PRIME`` in logs without it):
    ``y = S⁻¹ Rᵀ v + o``, with ``R`` the board level adjustment (``SENS_BOARD_{X,Y,Z}_OFF``,
    Euler roll, pitch, yaw in degrees, 3-2-1). Refused, with the reason, when the rotation
    enum is not 0 (``CAL_MAGn_ROT``, or ``SENS_BOARD_ROT`` for an internal magnetometer)
    or a power compensation was active (``CAL_MAG_COMP_TYP`` with non-zero ``COMP``).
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

import os
import struct
import warnings
from pathlib import Path

import numpy as np

from magfit.core.errors import InputError, MagfitError, MagfitWarning
from magfit.core.files import message_text
from magfit.core.recording import Recording
from magfit.io.logchecks import MIN_RATE_HZ, check_indices, check_log_rate, log_rate_hz
from magfit.io.ros import interpolate_onto, keep_rows

__all__ = [
    "RATE_ADVICE",
    "invert_vehicle_magnetometer",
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
    """Parameters at the start of the log (changes in flight are not applied)."""
    return dict(getattr(ulog, "initial_parameters", {}) or {})


def invert_vehicle_magnetometer(
    v: np.ndarray, params: dict, device_id: int | None, source: str
) -> tuple[np.ndarray, int]:
    r"""Raw ``sensor_mag`` values from PX4's calibrated ``vehicle_magnetometer``.

    Parameters
    ----------
    v : ndarray, shape (N, 3)
        ``magnetometer_ga`` (gauss).
    params : dict
        The log's parameters.
    device_id : int or None
        The topic's ``device_id`` (``None``: ``CAL_MAG_PRIME``).
    source : str
        File, for messages.

    Returns
    -------
    (ndarray, int)
        ``y = S⁻¹ v + o`` (gauss, shape (N, 3)) and the calibration slot used.

    Raises
    ------
    InputError
        No slot for the device, a rotation or power compensation that cannot be undone,
        or a singular matrix.
    """
    if device_id is None:
        device_id = int(params.get("CAL_MAG_PRIME", 0) or 0)
    slots = [n for n in range(4) if int(params.get(f"CAL_MAG{n}_ID", 0) or 0) == device_id]
    if not device_id or not slots:
        raise InputError(
            f"{source}: vehicle_magnetometer's device {device_id} has no CAL_MAGn_ID slot in the "
            "log's parameters: it cannot be turned back into raw samples"
        )
    n = slots[0]
    rot = int(params.get(f"CAL_MAG{n}_ROT", 0) or 0)
    board = int(params.get("SENS_BOARD_ROT", 0) or 0)
    level = [float(params.get(f"SENS_BOARD_{a}_OFF", 0.0) or 0.0) for a in "XYZ"]
    enum = rot if rot >= 0 else board  # an internal magnetometer (ROT -1) follows the board
    if enum != 0:
        which = f"CAL_MAG{n}_ROT={rot}" if rot >= 0 else f"SENS_BOARD_ROT={board}"
        raise InputError(
            f"{source}: vehicle_magnetometer is rotated by the enum {which}, which the reader "
            f"does not undo; {RATE_ADVICE}"
        )
    # the board level adjustment SENS_BOARD_{X,Y,Z}_OFF: Euler roll, pitch, yaw (3-2-1)
    from scipy.spatial.transform import Rotation  # SciPy on use: start-up time

    level_matrix = Rotation.from_euler("ZYX", level[::-1], degrees=True).as_matrix()
    comp = [float(params.get(f"CAL_MAG{n}_{a}COMP", 0.0) or 0.0) for a in "XYZ"]
    if int(params.get("CAL_MAG_COMP_TYP", 0) or 0) != 0 and any(comp):
        raise InputError(
            f"{source}: vehicle_magnetometer includes PX4's power compensation (CAL_MAG_COMP_TYP, "
            f"CAL_MAG{n}_X/Y/ZCOMP), which magfit does not undo; {RATE_ADVICE}"
        )
    offset = np.array([float(params.get(f"CAL_MAG{n}_{a}OFF", 0.0) or 0.0) for a in "XYZ"])
    diag = [float(params.get(f"CAL_MAG{n}_{a}SCALE", 1.0) or 1.0) for a in "XYZ"]
    odiag = [float(params.get(f"CAL_MAG{n}_{a}ODIAG", 0.0) or 0.0) for a in "XYZ"]
    scale = np.array(
        [
            [diag[0], odiag[0], odiag[1]],
            [odiag[0], diag[1], odiag[2]],
            [odiag[1], odiag[2], diag[2]],
        ]
    )
    if not abs(np.linalg.det(scale)) > 1e-9:
        raise InputError(f"{source}: CAL_MAG{n}_*SCALE/ODIAG form a singular matrix")
    body = np.asarray(v, float) @ level_matrix  # Rᵀ v, row by row
    return np.linalg.solve(scale, body.T).T + offset, n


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
    try:
        from pyulog import ULog
    except ImportError:
        raise MagfitError(
            "reading ULog files needs the optional package pyulog: pip install 'magfit[ulog]'"
        ) from None
    p = Path(path)
    source = str(path)
    if not p.is_file():
        raise InputError(f"ULog file not found: {p}")
    try:
        ulog = ULog(str(p), message_name_filter_list=list(_TOPICS))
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
) -> tuple[np.ndarray, np.ndarray, int | None, str]:
    """Times, raw samples (gauss), device id and topic of magnetometer ``instance``."""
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
            return t, mag, device, "sensor_mag"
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
    mag, _ = invert_vehicle_magnetometer(v, _params(ulog), device, source)
    if device is None:
        device = int(_params(ulog).get("CAL_MAG_PRIME", 0) or 0) or None
    return t, mag, device, "vehicle_magnetometer"


def _recording(
    ulog,
    found: dict,
    instance: int,
    imu_instance: int,
    use_imu: bool,
    min_rate_hz: float,
    source: str,
) -> Recording:
    t, mag, device, topic = _magnetometer(ulog, found, instance, source, min_rate_hz)
    _check_driver_calibration(ulog, device, source)
    order = np.argsort(t, kind="stable")
    t, mag = t[order], mag[order]
    imu = {}
    if use_imu:
        for name in ("sensor_accel", "sensor_gyro"):
            if (name, imu_instance) in found:
                imu[name] = _xyz(found[(name, imu_instance)])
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
    if device is not None:
        extra["device_id"] = np.array(float(device))
    return Recording(
        mag=mag, t=t - t[0], acc=acc, gyr=gyr, unit="G", extra=extra, source=source, stream=topic
    )


def read_ulog(
    path: str | os.PathLike,
    instance: int = 0,
    *,
    imu_instance: int = 0,
    use_imu: bool = True,
    min_rate_hz: float = MIN_RATE_HZ,
) -> Recording:
    r"""Read the magnetometer (and accelerometer/gyro) of a PX4 ULog file.

    Parameters
    ----------
    path : str or path-like
        ``.ulg`` file.
    instance : int
        ``sensor_mag`` instance (``multi_id``), 0 for the first magnetometer.
    imu_instance : int
        ``sensor_accel``/``sensor_gyro`` instance.
    use_imu : bool
        ``False`` ignores the accelerometer and gyro.
    min_rate_hz : float
        Refuse a magnetometer stream slower than this (Hz; 0 accepts any rate).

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
    check_indices(instance=instance, imu_instance=imu_instance)
    ulog, source = _open(path)
    found = {(d.name, d.multi_id): d for d in ulog.data_list}
    return _recording(ulog, found, instance, imu_instance, use_imu, min_rate_hz, source)


def read_ulog_instances(
    path: str | os.PathLike,
    *,
    imu_instance: int = 0,
    use_imu: bool = True,
    min_rate_hz: float = MIN_RATE_HZ,
) -> list[Recording]:
    r"""Every magnetometer of a ULog file (``sensor_mag`` instances, else
    ``vehicle_magnetometer`` ones), one recording each (see :func:`read_ulog`)."""
    check_indices(imu_instance=imu_instance)
    ulog, source = _open(path)
    found = {(d.name, d.multi_id): d for d in ulog.data_list}
    ids = sorted(i for n, i in found if n == "sensor_mag") or sorted(
        i for n, i in found if n == "vehicle_magnetometer"
    )
    if not ids:
        raise InputError(f"{source}: no sensor_mag topic in the log")
    return [_recording(ulog, found, i, imu_instance, use_imu, min_rate_hz, source) for i in ids]
