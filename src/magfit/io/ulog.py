r"""Read PX4 ULog files (``.ulg``) into a :class:`~magfit.Recording`.

Through the optional dependency `pyulog <https://pypi.org/project/pyulog/>`_
(``pip install "magfit[ulog]"``). Topics used:

``sensor_mag``
    ``x, y, z`` in **gauss** (PX4's uORB definition), kept in gauss: unit label ``"G"``.
    This is the driver output before PX4's own calibration (``CAL_MAGn_*``), which is
    what a calibration needs. ``instance`` picks the magnetometer (``multi_id``).
``sensor_accel``, ``sensor_gyro`` (optional)
    m/s² (specific force, FRD: a level vehicle at rest reads about −9.8 on z, +g on its
    up axis as magfit expects) and rad/s, interpolated linearly onto the magnetometer
    time line; ``imu_instance`` picks which.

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
from magfit.io.ros import interpolate_onto, keep_rows

__all__ = ["read_ulog", "truncated_bytes"]

_TOPICS = ("sensor_mag", "sensor_accel", "sensor_gyro")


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


def read_ulog(
    path: str | os.PathLike,
    instance: int = 0,
    *,
    imu_instance: int = 0,
    use_imu: bool = True,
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

    Returns
    -------
    Recording
        ``mag`` in gauss (unit ``"G"``), ``t`` in s from the first sample, ``acc``
        (m/s²) and ``gyr`` (rad/s) when logged.

    Raises
    ------
    InputError
        Missing or invalid file, no ``sensor_mag`` (instance), no data.
    MagfitError
        pyulog is not installed.
    """
    try:
        from pyulog import ULog
    except ImportError:
        raise MagfitError(
            "reading ULog files needs the optional package pyulog: pip install 'magfit[ulog]'"
        ) from None
    for name, value in (("instance", instance), ("imu_instance", imu_instance)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise InputError(f"`{name}` must be a non-negative integer, got {value!r}")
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
            stacklevel=2,
        )
    found = {(d.name, d.multi_id): d for d in ulog.data_list}
    mags = sorted(i for n, i in found if n == "sensor_mag")
    if not mags:
        raise InputError(f"{source}: no sensor_mag topic in the log")
    if ("sensor_mag", instance) not in found:
        raise InputError(
            f"{source}: no sensor_mag instance {instance}; instances: {', '.join(map(str, mags))}"
        )
    t, mag = _xyz(found[("sensor_mag", instance)])
    if len(t) == 0:
        raise InputError(f"{source}: sensor_mag instance {instance} has no samples")
    order = np.argsort(t, kind="stable")
    t, mag = t[order], mag[order]
    imu = {}
    if use_imu:
        for topic in ("sensor_accel", "sensor_gyro"):
            if (topic, imu_instance) in found:
                imu[topic] = _xyz(found[(topic, imu_instance)])
    if imu:
        lo = max(ts.min() for ts, _ in imu.values())
        hi = min(ts.max() for ts, _ in imu.values())
        inside = (t >= lo) & (t <= hi)
        if not np.any(inside):
            raise InputError(f"{source}: the IMU's time span does not overlap sensor_mag's")
        t, mag = keep_rows(source, inside, "sensor_mag samples outside the IMU's time span", t, mag)
    acc = interpolate_onto(t, *imu["sensor_accel"]) if "sensor_accel" in imu else None
    gyr = interpolate_onto(t, *imu["sensor_gyro"]) if "sensor_gyro" in imu else None
    return Recording(mag=mag, t=t - t[0], acc=acc, gyr=gyr, unit="G", source=source)
