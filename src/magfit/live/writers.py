r"""Send a calibration to the device: MotionCal's binary packet, or a user's line template.

A writer turns a :class:`~magfit.core.calibration.Calibration` into the bytes the live
engine writes to the device (:meth:`LiveEngine.send`). Two writers exist:

``motioncal``
    The 68-byte packet that MotionCal's "Send Cal" button writes and that boards running
    the NXP/PJRC motion-sensor or Adafruit sensor-calibration sketches accept. Layout
    (all numbers little-endian IEEE-754 ``float32``):

    ====== ======= =========================================================
    bytes  count   content
    ====== ======= =========================================================
    0–1    2       signature ``117, 84`` (``"uT"`` in ASCII)
    2–13   3       accelerometer offsets, written as 0 (magfit fits no accelerometer)
    14–25  3       gyroscope offsets, written as 0
    26–37  3       hard-iron offset ``V``, µT
    38–41  1       field strength ``B``, µT
    42–65  6       soft-iron matrix ``invW``: ``[0][0] [1][1] [2][2] [0][1] [0][2] [1][2]``
    66–67  2       CRC-16 (reflected polynomial 0xA001, initial value 0xFFFF, i.e.
                   CRC-16/MODBUS) of bytes 0–65, low byte first
    ====== ======= =========================================================

    The board computes ``Bc = invW (x − V)`` with ``x`` in µT and expects ``|Bc| ≈ B``.
    magfit's model is ``m = W (y − o)`` in the calibration's unit, so with ``k`` µT per
    unit: ``V = k·o``; ``invW = s·W`` and ``B = k·s·F`` (``F`` the field strength), where
    ``s = 1`` for a physical calibration and ``s = |det W|^{-1/3}`` (the raw ellipsoid's
    geometric-mean radius, a uniform scale that leaves heading unchanged) for a normalised
    one (``F = 1``). The packet holds only a symmetric ``invW``: a ``"sensor"`` or
    ``"full"`` matrix is sent as its symmetric positive definite part (the same
    ellipsoid; magnitude data fix ``W`` only up to a rotation, docs/theory.md §2), an
    ``"aligned"`` matrix that is not symmetric is refused.
``template``
    One line of text built from a user template such as
    ``"CAL {ox:.3f} {oy:.3f} {oz:.3f} {w00} {w01} {w02} {w10} {w11} {w12} {w20} {w21} {w22}"``.
    Fields come from :data:`TEMPLATE_FIELDS` only (an allow-list: no attribute or index
    access, no conversions, no ``eval``); a format spec is a plain numeric one
    (``.3f``, ``+10.4e``, ``g``). The literal text must be printable ASCII (checked with
    the escaper of :mod:`magfit.outputs.escape`); the line ends with ``"\n"``.

Both writers refuse what the export gate refuses (a failed fit, an insufficient quality
verdict) unless ``force`` is given, and a calibration without a physical unit for the
packet.
"""

from __future__ import annotations

import math
import re
import string
import struct
from collections.abc import Callable

import numpy as np

from magfit.core.calibration import Calibration, spd_part
from magfit.core.errors import InputError
from magfit.outputs import escape
from magfit.outputs.export import to_gauss_factor

__all__ = [
    "MOTIONCAL_PACKET_SIZE",
    "TEMPLATE_FIELDS",
    "WRITERS",
    "crc16",
    "line_template",
    "motioncal_packet",
    "write_for_device",
]

#: Bytes in MotionCal's calibration packet.
MOTIONCAL_PACKET_SIZE = 68
_SIGNATURE = bytes((117, 84))
_SYMMETRY_TOL = 1e-9
#: Longest template and longest line the template writer accepts / produces (characters).
MAX_TEMPLATE = 512
MAX_LINE = 2048
_SPEC = re.compile(r"[+\- ]?\d{0,2}(\.\d{1,2})?[eEfFgG]?\Z")


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    r"""CRC-16 with the reflected polynomial 0xA001 (CRC-16/MODBUS for the default start).

    Parameters
    ----------
    data : bytes
    crc : int
        Start value, 0xFFFF for MotionCal's packet.

    Returns
    -------
    int
        0..65535.

    Examples
    --------
    >>> hex(crc16(b"123456789"))
    '0x4b37'
    """
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def _check_sendable(cal: Calibration, what: str, force: bool) -> None:
    """The export gate's rules for a device: usable parameters, not an insufficient fit."""
    if not isinstance(cal, Calibration):
        raise InputError(f"no calibration to send yet ({what})")
    cal.require_usable(f"send to the device ({what})", force=force)
    quality = cal.diagnostics.get("quality")
    verdict = quality.get("verdict") if isinstance(quality, dict) else None
    if verdict == "insufficient" and not force:
        raise InputError(
            f"cannot send to the device ({what}): the quality verdict is 'insufficient'; "
            "keep rotating, or force the send"
        )


def _symmetric(cal: Calibration) -> np.ndarray:
    w = cal.soft_iron_matrix
    if np.max(np.abs(w - w.T)) <= _SYMMETRY_TOL * float(np.max(np.abs(w))):
        return 0.5 * (w + w.T)
    if cal.frame == "aligned":
        raise InputError(
            "MotionCal's packet holds only a symmetric soft-iron matrix; this calibration "
            "(frame 'aligned') includes a rotation the packet cannot express"
        )
    return spd_part(w)


def motioncal_packet(calibration: Calibration, *, force: bool = False) -> bytes:
    r"""MotionCal's 68-byte calibration packet (layout in the module docstring).

    Parameters
    ----------
    calibration : Calibration
        With a physical unit label (``"uT"``, ``"mG"``, ``"G"``, ``"nT"``).
    force : bool
        Send a failed fit or an insufficient one anyway.

    Returns
    -------
    bytes
        68 bytes.

    Raises
    ------
    InputError
        No physical unit, a matrix the packet cannot hold, a value outside ``float32``,
        or a calibration refused by the gate.
    """
    _check_sendable(calibration, "MotionCal packet", force)
    k = to_gauss_factor(calibration.unit, "the calibration") * 100.0  # µT per unit
    w = _symmetric(calibration)
    s = 1.0
    if calibration.field_strength == 1.0:
        s = abs(float(np.linalg.det(w))) ** (-1.0 / 3.0)
    offset = k * calibration.hard_iron_offset
    inv_w = s * w
    values = [0.0] * 6 + [*offset, k * s * calibration.field_strength]
    values += [inv_w[0, 0], inv_w[1, 1], inv_w[2, 2], inv_w[0, 1], inv_w[0, 2], inv_w[1, 2]]
    big = float(np.finfo(np.float32).max)
    if not all(math.isfinite(v) and abs(v) < big for v in values):
        raise InputError("the calibration has a value outside the float32 range of the packet")
    body = _SIGNATURE + struct.pack("<16f", *values)
    return body + struct.pack("<H", crc16(body))


def _template_values(cal: Calibration) -> dict[str, float]:
    o, w = cal.hard_iron_offset, cal.soft_iron_matrix
    values = {"ox": o[0], "oy": o[1], "oz": o[2], "field": cal.field_strength}
    values.update({f"w{i}{j}": w[i, j] for i in range(3) for j in range(3)})
    return {k: float(v) for k, v in values.items()}


#: Fields a line template may use: the offset ``o`` (calibration unit), ``W`` row-major
#: (``w01`` is row 0, column 1) and the field strength.
TEMPLATE_FIELDS = ("ox", "oy", "oz", *(f"w{i}{j}" for i in range(3) for j in range(3)), "field")


def line_template(calibration: Calibration, template: str, *, force: bool = False) -> bytes:
    r"""One ASCII line from ``template`` with fields of :data:`TEMPLATE_FIELDS`.

    Parameters
    ----------
    calibration : Calibration
    template : str
        Printable ASCII, at most 512 characters, ``{field}`` or ``{field:spec}`` with a
        numeric spec; ``{{`` and ``}}`` are literal braces. A field without a spec is
        written as the shortest decimal that reads back to the same float.
    force : bool
        Send a failed fit or an insufficient one anyway.

    Returns
    -------
    bytes
        The line, ASCII, ending with ``b"\n"``.

    Raises
    ------
    InputError
        A template that is not printable ASCII or too long, an unknown field, a
        conversion (``!r``), a spec that is not numeric, or a calibration refused by the
        gate.

    Examples
    --------
    >>> cal = Calibration([1.0, 2.0, 3.0], np.eye(3), unit="uT")
    >>> line_template(cal, "OFS {ox:.2f},{oy:.2f},{oz:.2f} F={field}")
    b'OFS 1.00,2.00,3.00 F=1.0\n'
    """
    if not isinstance(template, str) or not template:
        raise InputError("the line template is empty")
    if len(template) > MAX_TEMPLATE:
        raise InputError(f"the line template is longer than {MAX_TEMPLATE} characters")
    if escape.one_line(template, MAX_TEMPLATE) != template:
        raise InputError("the line template must be one line of printable ASCII")
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise InputError(f"the line template is malformed: {exc}") from None
    _check_sendable(calibration, "line template", force)
    values = _template_values(calibration)
    out = []
    for literal, name, spec, conversion in parts:
        out.append(literal)
        if name is None:
            continue
        if name not in values:
            raise InputError(
                f"unknown template field {escape.one_line(name, 40)!r}; "
                f"expected one of {', '.join(TEMPLATE_FIELDS)}"
            )
        if conversion is not None or not _SPEC.match(spec or ""):
            raise InputError(
                f"template field {name!r}: only a numeric format spec is allowed (.3f, +10.4e, g)"
            )
        out.append(format(values[name], spec) if spec else repr(values[name]))
    line = "".join(out)
    if len(line) > MAX_LINE:
        raise InputError(f"the filled template is longer than {MAX_LINE} characters")
    return (line + "\n").encode("ascii")


#: Writer name → ``(calibration, options) -> bytes``; ``options`` holds ``template`` and
#: ``force`` as the page sends them.
WRITERS: dict[str, Callable[[Calibration, dict], bytes]] = {
    "motioncal": lambda cal, opts: motioncal_packet(cal, force=bool(opts.get("force"))),
    "template": lambda cal, opts: line_template(
        cal, opts.get("template", ""), force=bool(opts.get("force"))
    ),
}


def write_for_device(calibration: Calibration | None, writer: str, options: dict) -> bytes:
    r"""The bytes of writer ``writer`` (a key of :data:`WRITERS`) for ``calibration``.

    Raises
    ------
    InputError
        An unknown writer, no calibration yet, or the writer's own refusals.
    """
    if writer not in WRITERS:
        raise InputError(f"unknown device writer {writer!r}; expected one of {', '.join(WRITERS)}")
    if calibration is None:
        raise InputError("no calibration to send yet: keep rotating the board")
    return WRITERS[writer](calibration, options)
